"""Reproducible search for the consensus start of Sec. VI-A (Fig. consensus, snapshots (a)-(c)).

The paper shows a 9-robot start where consensus disconnects the group (after Ji & Egerstedt). Its
coordinates are not published, so we search, seeded: candidate k is 9 positions uniform in
``[0, box]²`` (one ``rng.uniform`` call per try, rounded to 1 mm; the stored start IS the rounded
one). It is a hit when, with the paper's ε = 0.1 and ``d_min = 1.5``:

1. every distance ``≥ d_min + 0.3`` and ``λ2(0) ≥ ε + 0.05`` (x(0) ∈ C, no collision at t = 0);
2. "h(x) disabled" (collision CBFs only) disconnects (λ2 ≤ 1e-9) by ``--t-disc`` = 0.5 s
   (the paper's snapshot (b) shows it disconnected at 0.5 s);
3. "h(x) enabled" over 20 s keeps ``λ2 ≥ ε − 1e-3``, every distance ``≤ 15.5`` (the paper's
   distance axis ends at 16), the collision distance binds (``min d ≤ d_min + 1e-3``) and
   ``λ2 ≤ --lam-max``.

The stored start ``conncbf.core.layouts.CONSENSUS_9`` is the first hit of::

    python conncbf/experiments/paper/search_consensus.py --seed 0

(defaults: R = 7, box 14, weighted law, task gain 5, collision gain 10, lam-max inf; try 8943;
``--start 8940`` gets there in a second: the tries before it are drawn but not tested).
``tests/test_search_scripts.py`` runs that command and compares with the stored start exactly.

Measured (why these settings; all with d_min = 1.5, ε = 0.1, dt = 0.01):

* The standard (binary) law of Ji & Egerstedt never disconnected a start in C within the time
  budget: ``--weighting binary --R 4 --box 8 --gain 3`` and ``--R 3.5 --box 7 --gain 5``: no start
  in C among 5000 tries each; hand-built barbells at R = 4 (9 of them with λ2(0) ≥ 0.11,
  collision gain 10): λ2 never decreased in 1 s. With the collision CBFs off the same barbells
  disconnect in 0.1-0.15 s: the collision rows (α = k_c h_safety) stop the bridge robots from
  running into their clusters. So the weighted law ``u = −k L x`` (``task.weighting=weighted``)
  is used, where the bridge's weak edge barely pulls on it.
* Collision gain 1 (same settings otherwise): 444 starts in C, none disconnects by 0.5 s. The
  paper does not give α of h_safety; the Robotarium barrier certificates it cites use 100; we use
  10 (k_c·dt = 0.1).
* λ2 with h(x): the jammed 9-robot cluster at R = 7 ends at λ2 ≈ 4.7, above the paper's axis
  (1.05). A hexagonal 3 × 3 cluster at 1.5 m has λ2 = 0.98, 1.08, 1.19, 1.74, 3.0, 5.1 at
  R = 3.3, 3.4, 3.5, 4, 5, 7, so only R ≤ 3.3 can end on the axis. Uniform draws almost never
  give a start in C at small R (no start in C among 5000 tries at R = 4, box 8), hence
  ``--sampler grow``; with it and ``--lam-max 1.05 --tries 20000`` (``--R/--box`` 3.2/8, 3.3/8,
  3.5/9, 4/9, 4.5/10): 176, 367, 610, 4402, 7628 starts in C, of which 0, 0, 0, 0, 1 disconnect by
  0.5 s, none also on the axis; uniform at R = 7 with ``--lam-max 1.05 --tries 40000``: 886 in C,
  5 disconnect, none on the axis (with ``--gain 2 --t-disc 0.6``: 8 disconnect by 0.6 s, none on the
  axis; ``--R 6 --box 12``: 403 in C, 2 disconnect, none on the axis). The stored start keeps λ2 off the axis and the report says so
  (summary.md note, comment in the .tex).

Prints the hit as a Python array after a comment line with its numbers, or "no hit (...)".
"""

from __future__ import annotations

import argparse

import numpy as np

from conncbf import FilterParams, SafetyFilter, fiedler, make_task, simulate
from conncbf.core.graph import min_pairwise_distance

N = 9
EPS = 0.1
#: candidates passing criterion 1 / criteria 1-2 (printed with "no hit")
STAGES = {"in C": 0, "disconnects": 0}


def candidate(rng: np.random.Generator, box: float) -> np.ndarray:
    """9 positions uniform in ``[0, box]²`` (one ``rng.uniform`` call), rounded to 1 mm."""
    return np.round(rng.uniform(0.0, box, size=(N, 2)), 3)


def grown(rng: np.random.Generator, box: float, R: float, gap: float) -> np.ndarray:
    """9 positions grown one by one (``--sampler grow``), rounded to 1 mm: robot 0 uniform in
    ``[0, box]²``; robot k at distance ``uniform(gap, R)`` and a uniform angle from a uniformly
    chosen earlier robot, redrawn (at most 200 times, then the try starts over) until inside the
    box and at least ``gap`` from every earlier robot -- connected by construction, which uniform
    draws almost never are once the disks of radius ``gap/2`` fill a sixth of the box."""
    while True:
        x = np.empty((N, 2))
        x[0] = rng.uniform(0.0, box, size=2)
        for k in range(1, N):
            for _ in range(200):
                j = int(rng.integers(k))
                r, th = rng.uniform(gap, R), rng.uniform(0.0, 2.0 * np.pi)
                p = x[j] + r * np.array([np.cos(th), np.sin(th)])
                if np.all((p >= 0.0) & (p <= box)) and np.min(np.hypot(*(x[:k] - p).T)) >= gap:
                    x[k] = p
                    break
            else:
                break
        else:
            return np.round(x, 3)


def check(x: np.ndarray, a: argparse.Namespace) -> str | None:
    """The hit's description, or None (criteria 1-3 of the module docstring)."""
    if min_pairwise_distance(x) < a.d_min + 0.3 - 1e-9:
        return None
    try:
        lam0 = fiedler(x, a.R).lambda2
    except np.linalg.LinAlgError:  # LAPACK evr "Internal Error" seen on a few far-apart layouts: skip
        return None
    if lam0 < EPS + 0.05:
        return None
    STAGES["in C"] += 1
    task = make_task("consensus", R=a.R, weighting=a.weighting, gain=a.gain)
    fp = FilterParams(eps=EPS, d_min=a.d_min, collision_gain=a.collision_gain)
    none = simulate(x, task, SafetyFilter("none", a.R, fp, initial_x=x), dt=0.01, T=a.t_disc)
    hit = np.flatnonzero(none.lambda2 <= 1e-9)
    if hit.size == 0:
        return None
    STAGES["disconnects"] += 1
    glob = simulate(x, task, SafetyFilter("global", a.R, fp, initial_x=x), dt=0.01, T=20.0)
    diff = glob.x[:, :, None, :] - glob.x[:, None, :, :]
    dmax = float(np.sqrt((diff**2).sum(-1)).max())
    if glob.lambda2.min() < EPS - 1e-3 or glob.lambda2.max() > a.lam_max or dmax > 15.5:
        return None
    if glob.min_distance.min() > a.d_min + 1e-3:
        return None
    return (f"lambda2(0)={lam0:.4f}; h(x) disabled disconnects at t={none.t[hit[0]]:.2f}s; "
            f"h(x) enabled: lambda2 in [{glob.lambda2.min():.4f}, {glob.lambda2.max():.4f}], "
            f"min d={glob.min_distance.min():.4f}, max d={dmax:.2f}")


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--tries", type=int, default=20000)
    ap.add_argument("--box", type=float, default=14.0)
    ap.add_argument("--R", type=float, default=7.0)
    ap.add_argument("--d-min", type=float, default=1.5)
    ap.add_argument("--weighting", default="weighted", choices=("binary", "weighted"))
    ap.add_argument("--gain", type=float, default=5.0, help="task.gain (consensus k)")
    ap.add_argument("--collision-gain", type=float, default=10.0, help="filter.collision_gain")
    ap.add_argument("--t-disc", type=float, default=0.5, help="h(x) disabled must disconnect by this t [s]")
    ap.add_argument("--lam-max", type=float, default=float("inf"),
                    help="h(x) enabled: max lambda2 (the paper's axis ends at 1.05; see the module docstring)")
    ap.add_argument("--sampler", default="uniform", choices=("uniform", "grow"),
                    help="candidate starts: uniform in the box, or grown connected (see grown())")
    ap.add_argument("--start", type=int, default=0,
                    help="draw but do not test the tries before this one (same stream: a shortcut to a known hit)")
    return ap


def main(argv: list[str] | None = None) -> int:
    a = parser().parse_args(argv)
    rng = np.random.default_rng(a.seed)
    for k in range(a.tries):
        x = candidate(rng, a.box) if a.sampler == "uniform" else grown(rng, a.box, a.R, a.d_min + 0.3)
        if k < a.start:
            continue
        msg = check(x, a)
        if msg is None:
            continue
        print(f"# seed {a.seed}, try {k}: {msg}")
        print("np.array([")
        for p in x:
            print(f"    [{float(p[0])!r}, {float(p[1])!r}],")
        print("])")
        return 0
    print(f"no hit ({STAGES['in C']} in C, {STAGES['disconnects']} of them disconnect by t_disc)")
    return 1


if __name__ == "__main__":
    raise SystemExit(main())
