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

``--variant OVERRIDES`` (repeatable; space-separated Hydra overrides, e.g. ``robots=unicycle``)
adds the working tree with those overrides appended to every experiment, interleaved with the
rest; its rows' commit reads ``<commit> [OVERRIDES]``.

``--markdown`` prints the table as benchmarks/README.md holds it: one row per (code, experiment,
solver) with the machine (CPU model, cores), the date (UTC) and the commit of the code measured
(``+dirty`` for a working tree with uncommitted changes), so a row can be pasted as it is.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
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
exps, solvers, calls, cvx, extra = json.loads(sys.argv[1])
out = []
for name in exps:
    for solver_path in solvers:
        solver = solver_path
        over = [f"paper={name}", f"filter.solver={solver}", *extra]
        (cfg,) = compose_many([over])
        spec = build(cfg)
        if extra:  # a variant (robots=unicycle, ...): the run's own filter, with its dynamics
            mk = spec.filter
        else:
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


def machine() -> str:
    """The CPU model and core count, e.g. ``AMD EPYC, 2 cores``."""
    model = ""
    try:
        with open("/proc/cpuinfo") as f:
            model = next((ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name")), "")
    except OSError:
        pass
    return f"{model or platform.processor() or platform.machine()}, {os.cpu_count()} cores"


def commit(rev: str | None) -> str:
    """The short commit of ``rev``; of the working tree (``rev=None``) HEAD, ``+dirty`` if it has
    uncommitted changes to tracked files."""
    git = ["git", "-C", str(ROOT)]
    sha = subprocess.run([*git, "rev-parse", "--short", rev or "HEAD"], capture_output=True, text=True,
                         check=False).stdout.strip() or (rev or "unknown")
    if rev is None:
        dirty = subprocess.run([*git, "status", "--porcelain", "--untracked-files=no"], capture_output=True,
                               text=True, check=False).stdout.strip()
        sha += "+dirty" if dirty else ""
    return sha


#: the columns of the table (``--markdown`` prints them as a Markdown table)
COLUMNS = ("machine", "date", "commit", "experiment", "filter.solver", "min ms/step", "median ms/step",
           "re-solves/step", "Python calls/step", "cvxpy typical ms (ratio)")


def table_rows(samples: dict[tuple[str, str, str], list[dict]], commits: dict[str, str], where: str,
               day: str) -> list[list[str]]:
    """One row of :data:`COLUMNS` per (code, experiment, solver): min and median over the samples."""
    out = []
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
        out.append([where, day, commits[label], exp, solver, f"{min(ms):.3f}", f"{statistics.median(ms):.3f}",
                    rs, calls, ratio])
    return out


def render(rows: list[list[str]], markdown: bool) -> str:
    """:data:`COLUMNS` and ``rows`` as a Markdown table, or as aligned plain text."""
    if markdown:
        sep = "|" + "---|" * len(COLUMNS)
        return "\n".join(["| " + " | ".join(COLUMNS) + " |", sep, *("| " + " | ".join(r) + " |" for r in rows)])
    width = [max(len(r[i]) for r in [COLUMNS, *rows]) for i in range(len(COLUMNS))]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(r, width)).rstrip() for r in [COLUMNS, *rows])


def _sample(tree: Path, exps: list[str], solvers: list[str], calls: bool, cvx: int,
            extra: list[str] | None = None) -> list[dict]:
    env = {**os.environ, "PYTHONPATH": f"{tree}{os.pathsep}{ROOT}", "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
    p = subprocess.run(
        [sys.executable, "-c", _CHILD, json.dumps([exps, solvers, calls, cvx, extra or []])],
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
    ap.add_argument("--variant", action="append", default=[],
                    help="the working tree with these space-separated overrides appended (repeatable)")
    ap.add_argument("--markdown", action="store_true",
                    help="print the table in Markdown, as benchmarks/README.md holds it")
    a = ap.parse_args(argv)
    if a.repeats < 1:
        print("bench_steps: --repeats must be >= 1", file=sys.stderr)
        return 2
    exps = [e for e in a.experiments.split(",") if e]
    solvers = [s for s in a.solvers.split(",") if s]
    samples: dict[tuple[str, str, str, str], list[dict]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        trees: list[tuple[str, Path, list[str], list[str]]] = [("new", ROOT, solvers, [])]
        if a.baseline:
            trees.insert(0, (a.baseline, _tree(a.baseline, Path(tmp)), ["auto"], []))
        trees += [(v, ROOT, solvers, v.split()) for v in a.variant]
        for rep in range(a.repeats):
            for label, tree, solv, extra in trees:
                first = rep == 0
                for row in _sample(tree, exps, solv, a.calls and first, a.cvxpy_states if label == "new" else 0, extra):
                    samples.setdefault((label, row["experiment"], row["solver"]), []).append(row)
    commits = {"new": commit(None), **({a.baseline: commit(a.baseline)} if a.baseline else {}),
               **{v: f"{commit(None)} [{v}]" for v in a.variant}}
    day = datetime.datetime.now(datetime.UTC).date().isoformat()
    print(render(table_rows(samples, commits, machine(), day), a.markdown))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
