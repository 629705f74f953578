"""Reproducible search for a consensus start that disconnects without h(x) (Sec. VI-A).

The paper shows a 9-robot start where plain consensus disconnects the group (after Ji &
Egerstedt). Its coordinates are not published, so we search: random layouts (seeded), kept when
λ2(0) ≥ ε + margin and every distance ≥ d_min + margin, then simulated with the ``none`` controller
(collision CBFs only) until λ2 hits 0. Usage::

    python experiments/paper/search_consensus.py --seed 0 --tries 400

prints the first hit as a YAML list of positions (the one stored in conf/robots/paper_consensus.yaml).
"""

from __future__ import annotations

import argparse

import numpy as np

from conncbf import FilterParams, SafetyFilter, fiedler, make_task, simulate
from conncbf.core.graph import min_pairwise_distance


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--tries", type=int, default=400)
    ap.add_argument("--R", type=float, default=5.0)
    ap.add_argument("--d-min", type=float, default=1.5)
    ap.add_argument("--box", type=float, default=12.0)
    ap.add_argument("--weighting", default="binary")
    a = ap.parse_args()
    rng = np.random.default_rng(a.seed)
    task = make_task("consensus", R=a.R, weighting=a.weighting)
    fp = FilterParams(eps=0.1, d_min=a.d_min)
    for k in range(a.tries):
        x = rng.uniform(0, a.box, size=(9, 2))
        lam = fiedler(x, a.R).lambda2
        if lam < 0.15 or min_pairwise_distance(x) < a.d_min + 0.3:
            continue
        off = simulate(x, task, SafetyFilter("off", a.R, fp), dt=0.02, T=4.0)
        if off.lambda2.min() > 1e-9:
            continue
        none = simulate(x, task, SafetyFilter("none", a.R, fp), dt=0.01, T=4.0)
        hit = np.flatnonzero(none.lambda2 <= 1e-9)
        if hit.size == 0:
            continue
        print(f"# try {k}: lambda2(0)={lam:.4f}, none disconnects at t={none.t[hit[0]]:.2f}s")
        for p in np.round(x, 3):
            print(f"- [{p[0]}, {p[1]}]")
        return
    print("no hit")


if __name__ == "__main__":
    main()
