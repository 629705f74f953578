"""Round-off sensitivity of the metrics of record: is a stored tolerance wider than the spread
that a perturbation at round-off level (another CPU's BLAS kernels, another solver tolerance)
causes?

Each experiment of the paper set is simulated as stored and with its start ``x0`` moved by
``delta`` times a seeded standard normal draw (seeds ``0 .. runs − 1``, ``numpy.random
.default_rng(seed)``), every other setting unchanged. For each metric of record the table gives
the stored value, the range over the perturbed runs, the largest deviation from the stored value
and whether the stored tolerance (``metrics.csv``) covers it.

    python -m conncbf.experiments.paper.sensitivity disgregative_40_l2only --runs 16
    python -m conncbf.experiments.paper.sensitivity --runs 2          # every experiment

A perturbation of 1e-12 m is below the 1e-9 tolerances of the filter and of the guarantee: a
metric it moves beyond its tolerance is not reproducible across machines at that tolerance.
Measured (2026-12-18, AMD EPYC, OpenBLAS Haswell kernels): the minimum of λ2 of
``disgregative_40_l2only`` (the paper's QP as written at N = 40, whose λ2 row jumps at every
eigenvalue crossing) is 0.05091 at the stored start and 0.0481 .. 0.0514 over ``--runs 16`` at
1e-12 m; 0.0557 with ``--runs 1 --delta 1e-9``; stored 0.04559, recorded on a machine with
AVX-512 kernels. Its other metrics stay within their tolerances (min distance within 2.2e-13);
with ``--runs 2`` (every experiment, 1 min) every other metric of every experiment moves by at
most 4.3e-11.
"""

from __future__ import annotations

import argparse
import math
from typing import Any

import numpy as np


def perturbed_run(name: str, delta: float, seed: int | None) -> dict[str, Any]:
    """The metrics of record of experiment ``name`` with ``x0 + delta·N(0, 1)`` (seed ``seed``;
    None: the stored start)."""
    from dataclasses import replace

    from conncbf.core.sim import simulate
    from conncbf.paper.claims import RECORD_METRICS
    from conncbf.pipeline.build import build
    from conncbf.pipeline.config import compose_many
    from conncbf.pipeline.metrics import metrics

    (cfg,) = compose_many([[f"paper={name}"]])
    spec = build(cfg)
    x0 = spec.x0 if seed is None else spec.x0 + delta * np.random.default_rng(seed).standard_normal(spec.x0.shape)
    flt = replace(spec, x0=x0).filter()
    m = metrics(simulate(x0, spec.task, flt, spec.dt, spec.T), spec.params.eps, spec.params.d_min).as_dict()
    return {k: m.get(k) for k in RECORD_METRICS}


def _num(v: Any) -> float:
    return math.nan if v is None else float(v)


def sensitivity(name: str, runs: int, delta: float) -> list[dict[str, Any]]:
    """One row per metric of record of ``name``: stored value and tolerance, the range over
    ``runs`` perturbed starts (and the stored start), the largest deviation, covered or not."""
    import polars as pl

    from conncbf.paper import record

    table = record.stored().filter(pl.col("experiment") == name)
    got = [perturbed_run(name, delta, None)] + [perturbed_run(name, delta, s) for s in range(runs)]
    rows = []
    for r in table.iter_rows(named=True):
        vals = [_num(g[r["metric"]]) for g in got]
        want = _num(r["value"])
        dev = max((abs(v - want) for v in vals), default=0.0) if not math.isnan(want) else math.nan
        tol = r["abs_tol"] + r["rel_tol"] * (0.0 if math.isnan(want) else abs(want))
        rows.append({
            "experiment": name, "metric": r["metric"], "stored": want,
            "min": min(vals), "max": max(vals), "max_dev": dev, "tol": tol,
            "covered": all(record.within(g[r["metric"]], r["value"], r["abs_tol"], r["rel_tol"]) for g in got),
        })
    return rows


def main(argv: list[str] | None = None) -> int:
    from conncbf.paper import EXPERIMENTS

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("experiments", nargs="*", help="experiments of the paper set (default: all)")
    ap.add_argument("--runs", type=int, default=8, help="perturbed starts per experiment")
    ap.add_argument("--delta", type=float, default=1e-12, help="size of the perturbation of x0 [m]")
    a = ap.parse_args(argv)
    names = a.experiments or list(EXPERIMENTS)
    unknown = sorted(set(names) - set(EXPERIMENTS))
    if unknown:
        ap.error(f"unknown experiment(s) {', '.join(unknown)}; known: {', '.join(EXPERIMENTS)}")
    print(f"perturbation {a.delta:g} m, {a.runs} seeded starts + the stored one")
    print("| experiment | metric | stored | min | max | max deviation | tolerance | covered |")
    print("|---|---|---|---|---|---|---|---|")
    bad = 0
    for n in names:
        for r in sensitivity(n, a.runs, a.delta):
            bad += not r["covered"]
            print(f"| {r['experiment']} | {r['metric']} | {r['stored']:.6g} | {r['min']:.6g} | {r['max']:.6g} "
                  f"| {r['max_dev']:.3g} | {r['tol']:.3g} | {'yes' if r['covered'] else 'NO'} |", flush=True)
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
