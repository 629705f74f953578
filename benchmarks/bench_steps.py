"""Whole-step cost of the paper runs (desired input + filter + recording), old code vs new.

Each sample is one complete run of a paper experiment in a fresh interpreter, timed by
:func:`conncbf.core.sim.simulate` itself (``SimResult.wall_s / steps``: the loop with desired input,
filter and recording, no build and no file output), for the working tree and, with
``--baseline REV``, for the code of git revision REV (``git archive`` into a temporary directory,
same venv). Samples are interleaved (baseline, new, baseline, new, ...) so machine load hits both
alike; min and median over ``--repeats`` are reported. ``--calls`` adds the Python function calls
per step (cProfile, deterministic: load-independent evidence). For ``disgregative_40`` the typical
cvxpy implementation (``benchmarks.bench_filter.cvxpy_typical``: numpy ``eigh`` + one cvxpy
constraint per pair, rebuilt every step) is timed on states of the same run in the same call.

    PYTHONPATH=. python -m benchmarks.bench_steps --baseline e0e29e3 --repeats 5 --calls
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
EXPERIMENTS = ("disgregative_4", "coverage_global", "disgregative_40")

#: one sample: runs every (experiment, solver) once in this interpreter and prints JSON
_CHILD = r"""
import json, sys, cProfile, pstats
from conncbf.core.control import SafetyFilter, FilterParams
from conncbf.core.sim import simulate
try:
    from conncbf.pipeline.build import build
except ImportError:  # a baseline from before the config split
    from conncbf.pipeline.config import build
from conncbf.pipeline.config import compose_many
exps, solvers, calls, cvx = json.loads(sys.argv[1])
out = []
for name in exps:
    for solver_path in solvers:
        solver = solver_path
        over = [f"paper={name}", f"filter.solver={solver}"]
        (cfg,) = compose_many([over])
        spec = build(cfg)
        mk = lambda: SafetyFilter(spec.controller, spec.R, spec.params, initial_x=spec.x0)
        r = simulate(spec.x0, spec.task, mk(), spec.dt, spec.T)
        row = {"experiment": name, "solver": solver, "ms": 1e3 * r.wall_s / r.n_steps, "steps": r.n_steps,
               "retries_per_step": float(r.discrete_retries.mean())}
        if calls:
            pr = cProfile.Profile()
            pr.enable()
            simulate(spec.x0, spec.task, mk(), spec.dt, spec.T)
            pr.disable()
            row["calls_per_step"] = pstats.Stats(pr).total_calls / r.n_steps
        if cvx and name == "disgregative_40" and solver_path == "auto":
            import time, numpy as np
            from benchmarks.bench_filter import Ctx, Setup, cvxpy_typical
            setup = Setup(R=spec.R, d_min=spec.params.d_min, eps=spec.params.eps)
            ctx = Ctx.make(setup, "global", spec.x0)
            ks = np.linspace(0, r.n_steps - 1, cvx).astype(int)
            ts = []
            for k in ks:
                t0 = time.perf_counter()
                cvxpy_typical(r.x[k], r.u_des[k], ctx)
                ts.append(time.perf_counter() - t0)
            row["cvxpy_ms"] = 1e3 * float(np.median(ts))
        out.append(row)
print("RESULT" + json.dumps(out))
"""


def _tree(rev: str, dest: Path) -> Path:
    """The files of git revision ``rev`` under ``dest`` (``git archive``)."""
    tar = dest / "src.tar"
    subprocess.run(["git", "-C", str(ROOT), "archive", "-o", str(tar), rev], check=True)
    with tarfile.open(tar) as t:
        t.extractall(dest / "src", filter="data")
    return dest / "src"


def _sample(tree: Path, exps: list[str], solvers: list[str], calls: bool, cvx: int) -> list[dict]:
    env = {**os.environ, "PYTHONPATH": f"{tree}{os.pathsep}{ROOT}", "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
    p = subprocess.run(
        [sys.executable, "-c", _CHILD, json.dumps([exps, solvers, calls, cvx])],
        env=env, cwd=tempfile.gettempdir(), capture_output=True, text=True, check=False,
    )
    line = next((ln for ln in p.stdout.splitlines() if ln.startswith("RESULT")), None)
    if p.returncode != 0 or line is None:
        raise SystemExit(f"bench_steps: sample in {tree} failed:\n{p.stderr[-2000:]}")
    return json.loads(line[len("RESULT"):])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--baseline", help="git revision to compare against (old code)")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--experiments", default=",".join(EXPERIMENTS))
    ap.add_argument("--solvers", default="auto,clarabel", help="filter.solver values for the new code")
    ap.add_argument("--calls", action="store_true", help="also count Python calls per step (cProfile)")
    ap.add_argument("--cvxpy-states", type=int, default=15, help="disgregative_40 states for cvxpy (0: off)")
    a = ap.parse_args(argv)
    if a.repeats < 1:
        print("bench_steps: --repeats must be >= 1", file=sys.stderr)
        return 2
    exps = [e for e in a.experiments.split(",") if e]
    solvers = [s for s in a.solvers.split(",") if s]
    samples: dict[tuple[str, str, str, str], list[dict]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        trees = [("new", ROOT, solvers)]
        if a.baseline:
            trees.insert(0, (a.baseline, _tree(a.baseline, Path(tmp)), ["auto"]))
        for rep in range(a.repeats):
            for label, tree, solv in trees:
                first = rep == 0
                for row in _sample(tree, exps, solv, a.calls and first, a.cvxpy_states if label == "new" else 0):
                    samples.setdefault((label, row["experiment"], row["solver"]), []).append(row)
    print("| code | experiment | filter.solver | min ms/step | median ms/step | re-solves/step | Python calls/step | cvxpy typical ms (ratio) |")
    print("|---|---|---|---|---|---|---|---|")
    for (label, exp, solver), rows in samples.items():
        ms = [r["ms"] for r in rows]
        calls = next((f"{r['calls_per_step']:.0f}" for r in rows if "calls_per_step" in r), "")
        cv = [r["cvxpy_ms"] for r in rows if "cvxpy_ms" in r]
        ratio = ""
        if cv:
            c = statistics.median(cv)
            ratio = f"{c:.0f} ({c / statistics.median(ms):.0f}×)"
        rs = rows[0].get("retries_per_step")
        rs = "" if rs is None else f"{rs:.3f}"
        print(f"| {label} | {exp} | {solver} | {min(ms):.3f} | {statistics.median(ms):.3f} | {rs} | {calls} | {ratio} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
