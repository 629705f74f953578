"""The decentralized λ2 estimators open-loop and in the loop.

Open loop: static random layouts (``conncbf.core.layouts.random_connected(N, R, seed=s)``, the
package's default box, graphs of eq. (weight)), each estimator from a random start without warm-up;
the median over graphs of the median over robots of ``|λ̂2,i − λ2|/λ2`` (λ2 by a dense
``numpy.linalg.eigvalsh``) after each checkpoint of rounds, and the first checkpoint at which it is
≤ 1 % and ≤ 5 %, per team size and message loss.

In the loop (``--loop``): whole-step cost (``SimResult.wall_s / steps``) of ``paper=disgregative_40``
with ``estimator.kind`` exact | power | yang at ``estimator.rounds`` (samples interleaved), and the
ratio to exact; per estimator the run's steps whose input the sampled-data fallback scaled or held,
and its re-solves (tightened QPs), the cost the safe action adds. Each sample is a fresh
interpreter; ``--baseline REV`` adds the code of git revision REV (``git archive``, same venv),
its samples interleaved with the working tree's.

    PYTHONPATH=. python -m benchmarks.bench_estimators --graphs 100 --sizes 10,40 --loss 0,0.05,0.2
    PYTHONPATH=. python -m benchmarks.bench_estimators --graphs 100 --sizes 10 --loss 0 --delay 0,1,2
    PYTHONPATH=. python -m benchmarks.bench_estimators --loop --rounds 20 --T 20 --repeats 5 --baseline d1f4c31
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from benchmarks.bench_steps import ROOT, _tree, machine
from benchmarks.bench_steps import commit as _commit
from conncbf.core.estimation import Channel, PowerEstimator, YangEstimator
from conncbf.core.estimation.base import adjacency
from conncbf.core.graph import GraphState, default_sigma
from conncbf.core.layouts import random_connected


def commit() -> str:
    return _commit(None)

R = 4.0
CHECKPOINTS = (50, 100, 200, 300, 500, 1000, 1500, 2000, 4000, 8000, 16000, 32000)


def make(kind: str, loss: float, step: int, delay: int = 0):
    channel = Channel(loss, delay)
    if kind == "power":
        return PowerEstimator(step, channel, warmup=0)
    return YangEstimator(step, channel, warmup=0)


def errors(kind: str, N: int, loss: float, graphs: int, max_rounds: int, delay: int = 0) -> dict[int, float]:
    """Median over graphs of the median over robots of the relative error, per checkpoint."""
    marks = [c for c in CHECKPOINTS if c <= max_rounds]
    out: dict[int, list[float]] = {c: [] for c in marks}
    for s in range(graphs):
        x = random_connected(N, R, seed=s)
        st = GraphState(x, R, default_sigma(R))
        W = adjacency(st)
        lam = float(np.linalg.eigvalsh(np.diag(W.sum(1)) - W)[1])
        done = 0
        est = make(kind, loss, 1, delay)
        est.reset(W, np.random.default_rng(1000 + s))
        with np.errstate(all="ignore"):
            for c in marks:
                est.rounds = c - done
                e = est.update(W)
                done = c
                rel = np.abs(e.lambda2 - lam) / lam
                out[c].append(float(np.median(np.where(np.isfinite(rel), rel, np.inf))))
    return {c: float(np.median(v)) for c, v in out.items()}


def first_below(errs: dict[int, float], level: float) -> str:
    hit = [c for c, e in errs.items() if e <= level]
    return str(hit[0]) if hit else f"> {max(errs)}"


def open_loop(args: argparse.Namespace) -> None:
    print(f"open loop: {args.graphs} graphs each, R = {R}, machine {machine()}, "
          f"{datetime.datetime.now(datetime.UTC):%Y-%m-%d}, commit {commit()}")
    print("| estimator | N | loss | delay | " + " | ".join(str(c) for c in CHECKPOINTS if c <= args.max_rounds)
          + " | rounds to 1 % | rounds to 5 % |")
    for kind in args.kinds.split(","):
        for N in (int(n) for n in args.sizes.split(",")):
            for loss in (float(v) for v in args.loss.split(",")):
                for delay in (int(v) for v in args.delay.split(",")):
                    e = errors(kind, N, loss, args.graphs, args.max_rounds, delay)
                    cells = " | ".join(f"{v:.2g}" for v in e.values())
                    print(f"| {kind} | {N} | {loss:g} | {delay} | {cells} | {first_below(e, 0.01)} "
                          f"| {first_below(e, 0.05)} |", flush=True)


#: one in-the-loop sample in a fresh interpreter: a 1 s run (loads the compiled kernels, not
#: counted: ≈ 0.3 ms a step of a 2000-step run when counted), then the timed run; prints JSON
_LOOP_CHILD = r"""
import json, sys
import numpy as np
from conncbf.core.sim import simulate
from conncbf.pipeline.build import build
from conncbf.pipeline.config import compose
kind, T, rounds = json.loads(sys.argv[1])
for t in (1.0, T):
    spec = build(compose(["paper=disgregative_40", f"sim.T={t}", f"estimator.kind={kind}", f"estimator.rounds={rounds}"]))
    with np.errstate(all="ignore"):
        res = simulate(spec.x0, spec.task, spec.filter(), dt=spec.dt, T=spec.T)
print("RESULT" + json.dumps({"ms": res.wall_s / res.n_steps * 1e3, "steps": res.n_steps,
      "scaled": int(np.sum(np.asarray(res.fallback_scale) < 1.0)), "resolves": int(np.sum(res.discrete_retries))}))
"""


def _loop_sample(tree: Path, kind: str, T: float, rounds: int) -> dict:
    env = {**os.environ, "PYTHONPATH": f"{tree}{os.pathsep}{ROOT}", "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
    p = subprocess.run([sys.executable, "-c", _LOOP_CHILD, json.dumps([kind, T, rounds])], env=env,
                       cwd=tempfile.gettempdir(), capture_output=True, text=True, check=False)
    line = next((ln for ln in p.stdout.splitlines() if ln.startswith("RESULT")), None)
    if p.returncode != 0 or line is None:
        raise SystemExit(f"bench_estimators: sample {kind} in {tree} failed:\n{p.stderr[-2000:]}")
    return json.loads(line[len("RESULT"):])


def loop_cost(args: argparse.Namespace) -> None:
    """The whole-step cost of each estimator against ``exact``, samples interleaved over the
    estimators (and, with ``--baseline``, over the two codes): the ratio is of rows of one code."""
    kinds = ["exact", *[k for k in args.kinds.split(",") if k and k != "exact"]]
    with tempfile.TemporaryDirectory() as tmp:
        trees = [("new", ROOT)]
        if args.baseline:
            trees.insert(0, (args.baseline, _tree(args.baseline, Path(tmp))))
        got: dict[tuple[str, str], list[dict]] = {}
        for _ in range(args.repeats):
            for label, tree in trees:
                for k in kinds:
                    got.setdefault((label, k), []).append(_loop_sample(tree, k, args.T, args.rounds))
    names = {"new": commit(), **({args.baseline: _commit(args.baseline)} if args.baseline else {})}
    print(f"in the loop: paper=disgregative_40, sim.T={args.T}, estimator.rounds={args.rounds}, "
          f"{args.repeats} interleaved samples (a fresh interpreter each), machine {machine()}, "
          f"{datetime.datetime.now(datetime.UTC):%Y-%m-%d}")
    print("| commit | estimator | ms/step (median) | ms/step (min) | ratio to exact (medians) | ratio (mins) "
          "| steps scaled or held | re-solves |")
    print("|---|---|---|---|---|---|---|---|")
    for label, _ in trees:
        ms = {k: [r["ms"] for r in got[(label, k)]] for k in kinds}
        for k in kinds:
            last = got[(label, k)][-1]
            print(f"| {names[label]} | {k} | {statistics.median(ms[k]):.3f} | {min(ms[k]):.3f} "
                  f"| {statistics.median(ms[k]) / statistics.median(ms['exact']):.2f} "
                  f"| {min(ms[k]) / min(ms['exact']):.2f} | {last['scaled']} / {last['steps']} | {last['resolves']} |")


#: the filter steps of several estimators in lockstep, in one interpreter: step k of each run
#: back to back (the order rotating with k), so that the machine's speed, which drifts by tens of
#: per cent over seconds on this VM, is the same for every estimator's step k
_LOCKSTEP_CHILD = r"""
import json, time
import sys
import numpy as np
from threadpoolctl import threadpool_limits
from conncbf.core.sim import simulate
from conncbf.pipeline.build import build
from conncbf.pipeline.config import compose
kinds, T, rounds = json.loads(sys.argv[1])
def spec_of(kind, t):
    return build(compose(["paper=disgregative_40", f"sim.T={t}", f"estimator.kind={kind}", f"estimator.rounds={rounds}"]))
runs = []
for kind in kinds:
    with np.errstate(all="ignore"):
        simulate(*(lambda s: (s.x0, s.task, s.filter()))(spec_of(kind, 1.0)), dt=0.01, T=1.0)  # load the kernels
    s = spec_of(kind, T)
    f = s.filter()
    x = s.x0.copy()
    f.reset(x, dt=s.dt)
    runs.append([kind, s, f, x, 0.0])
K = round(T / runs[0][1].dt)
with threadpool_limits(limits=1, user_api="blas"), np.errstate(all="ignore"):
    for k in range(K + 1):
        for r in range(len(runs)):
            run = runs[(k + r) % len(runs)]
            kind, s, f, x, _ = run
            u_des = np.asarray(s.task.desired(x, k * s.dt), dtype=float)
            t0 = time.perf_counter()
            step = f.step(x, u_des)
            run[4] += time.perf_counter() - t0
            move = step.transition
            if move is None or move.u is not step.u:
                move = f.dynamics.transition(x, step.u, s.dt)
            run[3] = move.state
# the loop is the simulator's: its last state is simulate's
check = {}
for kind, s, f, x, _ in runs:
    with np.errstate(all="ignore"):
        res = simulate(s.x0, s.task, s.filter(), dt=s.dt, T=s.T)
    check[kind] = bool(np.array_equal(res.x[-1] + s.dt * res.u[-1], x))
print("RESULT" + json.dumps({kind: {"ms": t / (K + 1) * 1e3, "same_as_simulate": check[kind]} for kind, _, _, _, t in runs}))
"""


def lockstep(args: argparse.Namespace) -> None:
    """The filter's step alone (``SafetyFilter.step``: the estimator's rounds, the rows, the QP,
    the sampled-data check and the recorded estimation figures), each estimator against ``exact``,
    in lockstep (:data:`_LOCKSTEP_CHILD`), ``--repeats`` fresh interpreters per code."""
    kinds = ["exact", *[k for k in args.kinds.split(",") if k and k != "exact"]]
    with tempfile.TemporaryDirectory() as tmp:
        trees = [("new", ROOT)]
        if args.baseline:
            trees.insert(0, (args.baseline, _tree(args.baseline, Path(tmp))))
        got: dict[str, list[dict]] = {}
        for _ in range(args.repeats):
            for label, tree in trees:
                env = {**os.environ, "PYTHONPATH": f"{tree}{os.pathsep}{ROOT}", "OMP_NUM_THREADS": "1",
                       "OPENBLAS_NUM_THREADS": "1"}
                p = subprocess.run([sys.executable, "-c", _LOCKSTEP_CHILD, json.dumps([kinds, args.T, args.rounds])],
                                   env=env, cwd=tempfile.gettempdir(), capture_output=True, text=True, check=False)
                line = next((ln for ln in p.stdout.splitlines() if ln.startswith("RESULT")), None)
                if p.returncode != 0 or line is None:
                    raise SystemExit(f"bench_estimators: lockstep sample in {tree} failed:\n{p.stderr[-2000:]}")
                got.setdefault(label, []).append(json.loads(line[len("RESULT"):]))
    names = {"new": commit(), **({args.baseline: _commit(args.baseline)} if args.baseline else {})}
    print(f"filter steps in lockstep: paper=disgregative_40, sim.T={args.T}, estimator.rounds={args.rounds}, "
          f"{args.repeats} samples (a fresh interpreter each), machine {machine()}, "
          f"{datetime.datetime.now(datetime.UTC):%Y-%m-%d}")
    print("| commit | estimator | filter ms/step (median) | ratio to exact (median of the samples' ratios) "
          "| ratio (min, max) | loop = simulate's |")
    print("|---|---|---|---|---|---|")
    for label, _ in trees:
        for k in kinds:
            ratios = [g[k]["ms"] / g["exact"]["ms"] for g in got[label]]
            same = all(g[k]["same_as_simulate"] for g in got[label])
            print(f"| {names[label]} | {k} | {statistics.median(g[k]['ms'] for g in got[label]):.3f} "
                  f"| {statistics.median(ratios):.3f} | {min(ratios):.3f}, {max(ratios):.3f} | {same} |")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.bench_estimators", description=__doc__.splitlines()[0])
    ap.add_argument("--graphs", type=int, default=100)
    ap.add_argument("--sizes", default="10,40")
    ap.add_argument("--loss", default="0,0.05,0.2")
    ap.add_argument("--delay", default="0", help="comm.delay values (rounds), e.g. 0,1,2")
    ap.add_argument("--kinds", default="power,yang", help="estimators (--loop: each against exact)")
    ap.add_argument("--baseline", help="--loop: also the code of this git revision, interleaved")
    ap.add_argument("--max-rounds", type=int, default=8000)
    ap.add_argument("--loop", action="store_true", help="the in-the-loop step cost instead")
    ap.add_argument("--lockstep", action="store_true",
                    help="the filter's step alone, the estimators' runs stepped in lockstep")
    ap.add_argument("--rounds", type=int, default=20)
    ap.add_argument("--T", type=float, default=2.0)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    if args.lockstep:
        lockstep(args)
    elif args.loop:
        loop_cost(args)
    else:
        open_loop(args)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
