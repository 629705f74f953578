"""What the per-robot QPs (``filter.mode=per_robot``) cost against the centralized optimum.

For each task (the disconnecting input, eq. disgregative; Lloyd coverage with the density of the
``global_vs_local`` study), team size and seed, the same start runs twice through the one filter —
``filter.mode=centralized`` and ``filter.mode=per_robot`` (exact estimate) — with the settings of
the ``global_vs_local`` study (R = 4, ε = 0.1, d_min = 0.8, dt = 0.01, random starts inside C).
Per run: the mean over steps of the team's ``‖u − u_des‖`` (the QP's objective, its square root),
the task metric (coverage: the final locational cost H, eq. locational_cost; disgregative: the
final mean distance of the robots to their centroid [m], larger = more of the task done), min λ2
and min distance (the guarantee), steps with a relaxed robot, and the solve time per step
(centralized: the QP; per_robot: the slowest robot's QP and the sum over robots, wall clock),
the steps where the sampled-data fallback scaled or held the input, and the whole step's cost.
Team figures are means over the seeds, min λ2 and min d the least over them, counts summed; the
"Δ" column is the mean over seeds of the per-seed ratio of the mean deviation (paired by start).

    python -m benchmarks.bench_per_robot                  # N = 4, 10; seeds 1-3; T = 6 s
    python -m benchmarks.bench_per_robot --sizes 4 --seeds 1 --T 1 --markdown
"""

from __future__ import annotations

import argparse
import math
import platform
import subprocess
from dataclasses import dataclass

import numpy as np

from conncbf.core.sim import SimResult, simulate
from conncbf.pipeline.build import build
from conncbf.pipeline.config import compose_many

#: the global_vs_local study's settings (conncbf/experiments/studies/global_vs_local.yaml)
STUDY = ["robots.R=4.0", "robots.layout=random", "filter.eps=0.1", "filter.d_min=0.8", "sim.dt=0.01",
         "task.density.base=0.2", "+task.density.bumps=[{mean: [8.0, 8.0], std: 1.5, weight: 5.0}]"]
TASKS = ("disgregative", "coverage")
MODES = ("centralized", "per_robot")


@dataclass(frozen=True)
class Row:
    task: str
    N: int
    seed: int
    mode: str
    dev_mean: float  # mean over steps of ‖u − u_des‖ (team vector) [m/s]
    task_metric: float
    min_lambda2: float
    min_distance: float
    relaxed_steps: int
    fallback_steps: int  # steps the sampled-data fallback scaled or held the team's input
    step_ms: float  # whole step (desired input, filter, recording): SimResult.wall_s / steps
    solve_ms: float  # median per step: centralized QP / slowest robot
    solve_sum_ms: float  # median per step: sum over robots (per_robot), the QP (centralized)


def task_metric(task: str, r: SimResult) -> float:
    """Coverage: the final H(x); disgregative: the final mean distance to the centroid [m]."""
    if task == "coverage":
        return float(r.locational_cost[-1])
    x = r.x[-1]
    return float(np.linalg.norm(x - x.mean(axis=0), axis=1).mean())


def run(task: str, N: int, seed: int, mode: str, T: float) -> Row:
    (cfg,) = compose_many([[f"task={task}", "controller=global", f"robots.n={N}", f"seed={seed}", f"sim.T={T}",
                            f"filter.mode={mode}", *STUDY]])
    spec = build(cfg)
    r = simulate(spec.x0, spec.task, spec.filter(), spec.dt, spec.T)
    K = r.n_steps
    dev = np.linalg.norm((r.u - r.u_des).reshape(K, -1), axis=1)
    per = mode == "per_robot"
    return Row(task, N, seed, mode, float(dev.mean()), task_metric(task, r), float(r.lambda2.min()),
               float(r.min_distance.min()), int(np.sum(r.qp_status == "relaxed")),
               int(np.sum(np.isin(r.qp_status, ("scaled", "held")))), 1e3 * r.wall_s / K,
               1e3 * float(np.median(r.robot_solve_max_s if per else r.qp_solve_s)),
               1e3 * float(np.median(r.qp_solve_s)))


def _git() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                              check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "?"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="4,10")
    ap.add_argument("--seeds", default="1,2,3")
    ap.add_argument("--T", type=float, default=6.0)
    ap.add_argument("--markdown", action="store_true")
    a = ap.parse_args(argv)
    commit = _git()  # the code that runs (read before the runs)
    rows = [run(task, int(N), int(s), mode, a.T) for task in TASKS for N in a.sizes.split(",")
            for s in a.seeds.split(",") for mode in MODES]
    cols = ("task", "N", "mode", "runs", "mean ‖u − u_des‖", "Δ vs centralized", "task metric",
            "min λ2", "min d", "relaxed steps", "fallback steps", "step ms", "solve ms/step (max robot)",
            "solve ms/step (sum)")
    print(f"machine: {platform.processor() or platform.machine()}, commit {commit}, T = {a.T} s, seeds {a.seeds}")
    print("| " + " | ".join(cols) + " |")
    print("|" + "---|" * len(cols))
    for task in TASKS:
        for N in sorted({r.N for r in rows}):
            base = [r for r in rows if r.task == task and r.N == N and r.mode == "centralized"]
            for mode in MODES:
                g = [r for r in rows if r.task == task and r.N == N and r.mode == mode]
                # paired by seed: the per-seed ratio of the mean deviation to the centralized one
                ratio = [r.dev_mean / b.dev_mean if b.dev_mean > 0 else math.nan for r, b in zip(g, base)]
                print(f"| {task} | {N} | {mode} | {len(g)} | {np.mean([r.dev_mean for r in g]):.4g} | "
                      f"×{np.nanmean(ratio):.3f} | {np.mean([r.task_metric for r in g]):.4g} | "
                      f"{min(r.min_lambda2 for r in g):.4g} | {min(r.min_distance for r in g):.4g} | "
                      f"{sum(r.relaxed_steps for r in g)} | {sum(r.fallback_steps for r in g)} | "
                      f"{np.mean([r.step_ms for r in g]):.2f} | {np.mean([r.solve_ms for r in g]):.3f} | "
                      f"{np.mean([r.solve_sum_ms for r in g]):.3f} |")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
