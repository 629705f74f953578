"""The table of the ``unicycle`` study (docs/studies/unicycle.md): single integrator vs unicycle
per task and N, from the runs' manifests.

    python -m conncbf.experiments.studies.unicycle_table results/<sweep-id>

Per (task, N, dynamics): the task metric (final H for coverage, min λ2 of the points otherwise)
as mean [95 % CI], the smallest λ2 of the points (held by the filter) and of the robot centres
(recorded) over the runs, the limit violations summed over runs (``limit_violations``: |v|, |ω|,
wheel speeds beyond (1 + 1e-6)× their limit), the runs whose bodies came closer than d_min − 1e-9,
the runs starting in C whose λ2 fell below ε − 1e-9, and the simulation's wall time per step
(``summary.sim_wall_s / steps``: desired input, filter, recording). Paired by (task, N, seed) (the
same seed; the start is the same only where the seed's random draw keeps the unicycle's spacing
d_min + 2l, docs/studies/unicycle.md): the mean difference unicycle − single integrator
of the task metric and the mean ratio of the per-step times, each with a 95 % bootstrap CI of the
mean (``scipy.stats.bootstrap``, 9999 resamples, seed 0; percentile where BCa is undefined).
"""

from __future__ import annotations

import argparse
import json
import math
import warnings
from pathlib import Path

import numpy as np

IN_C_TOL = 1e-9  # conncbf.pipeline.metrics.IN_C_TOL
D_MIN_TOL = 1e-9  # conncbf.pipeline.metrics.D_MIN_TOL


def _runs(root: Path) -> list[dict]:
    out = []
    for p in sorted(root.rglob("manifest.json")):
        m = json.loads(p.read_text())
        if m.get("status") != "completed":
            continue
        c, s = m["config"], m["summary"]
        task = c["task"]["name"]
        out.append({
            "task": task, "n": int(c["robots"]["n"]), "dyn": c["robots"]["dynamics"], "seed": int(c["seed"]),
            "metric": s["final_H"] if task == "coverage" else s["min_lambda2"],
            "lam": s["min_lambda2"], "lam_c": s.get("min_lambda2_centres"), "lim": s.get("limit_violations") or 0,
            "collide": s["min_distance"] < float(c["filter"]["d_min"]) - D_MIN_TOL,
            "left_C": bool(s["verdict"]["starts_in_C"]) and s["min_lambda2"] < float(c["filter"]["eps"]) - IN_C_TOL,
            "ms": 1e3 * s["sim_wall_s"] / m["steps"],
        })
    return out


def _ci(x: np.ndarray) -> tuple[float, float, float]:
    from scipy.stats import bootstrap

    mean = float(np.mean(x))
    if x.size < 2 or np.ptp(x) == 0:
        return mean, mean, mean
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for method in ("BCa", "percentile"):
            r = bootstrap((x,), np.mean, n_resamples=9999, method=method, random_state=0)
            lo, hi = r.confidence_interval
            if math.isfinite(lo) and math.isfinite(hi):
                return mean, float(lo), float(hi)
    return mean, math.nan, math.nan


def _fmt(v: tuple[float, float, float]) -> str:
    return f"{v[0]:.4g} [{v[1]:.4g}, {v[2]:.4g}]"


def table(root: Path) -> str:
    """The study's table (Markdown) from the completed runs under ``root``."""
    runs = _runs(root)
    head = ("| task | N | dynamics | runs | task metric | min λ2 points | min λ2 centres | limit violations "
            "| body collisions | left C | ms/step |\n|---|---|---|---|---|---|---|---|---|---|---|")
    lines = [head]
    paired = ["| task | N | pairs | Δ task metric (unicycle − SI) | step-time ratio (unicycle / SI) |",
              "|---|---|---|---|---|"]
    for task in sorted({r["task"] for r in runs}):
        for n in sorted({r["n"] for r in runs if r["task"] == task}):
            group = {d: {r["seed"]: r for r in runs if r["task"] == task and r["n"] == n and r["dyn"] == d}
                     for d in ("single_integrator", "unicycle")}
            for d, rs in group.items():
                if not rs:
                    continue
                v = list(rs.values())
                lam_c = [r["lam_c"] for r in v if r["lam_c"] is not None]
                lines.append(
                    f"| {task} | {n} | {d} | {len(v)} | {_fmt(_ci(np.array([r['metric'] for r in v])))} "
                    f"| {min(r['lam'] for r in v):.6g} | {(min(lam_c) if lam_c else math.nan):.6g} "
                    f"| {sum(r['lim'] for r in v)} | {sum(r['collide'] for r in v)} | {sum(r['left_C'] for r in v)} "
                    f"| {_fmt(_ci(np.array([r['ms'] for r in v])))} |")
            seeds = sorted(set(group["single_integrator"]) & set(group["unicycle"]))
            if seeds:
                si, un = group["single_integrator"], group["unicycle"]
                dm = np.array([un[s]["metric"] - si[s]["metric"] for s in seeds])
                ratio = np.array([un[s]["ms"] / si[s]["ms"] for s in seeds])
                paired.append(f"| {task} | {n} | {len(seeds)} | {_fmt(_ci(dm))} | {_fmt(_ci(ratio))} |")
    return "\n".join(lines) + "\n\n" + "\n".join(paired) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m conncbf.experiments.studies.unicycle_table", description=__doc__.split("\n\n")[0])
    ap.add_argument("root", type=Path, help="a sweep folder of the unicycle study")
    a = ap.parse_args(argv)
    if not a.root.is_dir():
        print(f"error: {a.root}: not a folder")
        return 2
    print(table(a.root), end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
