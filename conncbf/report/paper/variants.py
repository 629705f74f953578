"""Finding: the paper's QP as written (λ2's row only, Eq. 12) against the defaults (the eigenspace
condition over the eigenvalues near λ2, ``filter.crossing=lmi``, and the sampled-data check), on the
paper's global scenarios (Sec. VI-B, VI-C).

For each pair (:data:`PAIRS`) of stored runs: min λ2, the time spent below ε (λ2 < ε − 1e-9, each
step counted with its dt), and the number of input sign reversals (steps k ≥ 1 where the stacked
applied input turns back, ``⟨u_k, u_{k−1}⟩ < 0``: λ2 and λ3 trading places flips the gradient of
λ2). :func:`markdown` is the section of ``summary.md``; the λ2(t) figure is ``fig_l2only`` of
:mod:`conncbf.report.paper.specs`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from conncbf.report.loading import RunData, RunSet

#: (the defaults, the same scenario with λ2's row only)
PAIRS: tuple[tuple[str, str], ...] = (
    ("coverage_global", "coverage_global_l2only"),
    ("disgregative_40", "disgregative_40_l2only"),
)
BELOW_TOL = 1e-9


def sign_reversals(u: np.ndarray) -> int:
    """Steps k ≥ 1 with ``⟨u_k, u_{k−1}⟩ < 0`` (``u``: (K+1, N, n) or (K+1, N·n))."""
    u = np.asarray(u, dtype=float).reshape(len(u), -1)
    if len(u) < 2:
        return 0
    return int(np.count_nonzero(np.einsum("kp,kp->k", u[1:], u[:-1]) < 0.0))


def time_below(t: np.ndarray, lam: np.ndarray, eps: float, tol: float = BELOW_TOL) -> float:
    """Σ dt_k over steps k with λ2(t_k) < ε − tol (dt_k = t_{k+1} − t_k; the last step uses the previous dt)."""
    t, lam = np.asarray(t, dtype=float), np.asarray(lam, dtype=float)
    if t.size < 2:
        return 0.0
    dt = np.diff(t)
    dt = np.append(dt, dt[-1])
    return float(dt[lam < eps - tol].sum())


def _inputs(run: RunData) -> np.ndarray | None:
    import polars as pl

    path = run.path / "robots.parquet"
    if not path.is_file():
        return None
    cols = pl.read_parquet_schema(path)
    ucols = [c for c in ("ux", "uy", "uz") if c in cols]
    if not ucols:
        return None
    df = pl.read_parquet(path, columns=["step", "robot", *ucols]).sort("step", "robot")
    n = df["robot"].n_unique()
    return df.select(ucols).to_numpy().reshape(-1, n * len(ucols))


def row(run: RunData, qp: str) -> dict[str, Any]:
    """The comparison numbers of one stored run."""
    t, lam = run.t, run.col("lambda2")
    u = _inputs(run)
    return {"experiment": run.experiment, "qp": qp, "min_lambda2": float(np.nanmin(lam)),
            "time_below_eps_s": time_below(t, lam, run.eps),
            "sign_reversals": sign_reversals(u) if u is not None else None, "steps": int(t.size)}


def comparison(rs: RunSet) -> tuple[list[dict[str, Any]], list[str]]:
    """Rows for every pair whose two runs are present, and notes for the pairs that are not."""
    rows: list[dict[str, Any]] = []
    notes: list[str] = []
    ex = rs.by_experiment
    for base, only in PAIRS:
        if base not in ex or only not in ex:
            missing = ", ".join(e for e in (base, only) if e not in ex)
            notes.append(f"lambda2-row-only comparison for {base} skipped: no completed run of {missing}")
            continue
        rows.append(row(ex[base], "eigenspace condition + sampled-data check (defaults)"))
        rows.append(row(ex[only], "lambda2 row only, no sampled-data check (crossing=none, discrete=off)"))
    return rows, notes


def markdown(rows: list[dict[str, Any]]) -> list[str]:
    """The summary.md section (empty when no pair was run)."""
    if not rows:
        return []
    md = ["", "## Finding: the paper's QP as written (lambda2's row only)", "",
          "The paper's QP (Eq. 12) constrains lambda2's derivative only. Where lambda2 and lambda3 cross "
          "or nearly cross, that row follows whichever eigenvector `eigh` returns: the input can turn back "
          "and forth and lambda2 can leave C. Where they stay apart the two QPs coincide. Same scenarios, "
          "same starts; `fig_l2only.png` / `fig_l2only.tex` show lambda2(t) of both at N = 40 (on the coverage "
          "domain lambda2 and lambda3 separate right after t = 0: the two runs coincide, see the table).", "",
          "| experiment | QP | min lambda2 | time below eps [s] | input sign reversals (steps) |",
          "|---|---|---|---|---|"]
    for r in rows:
        rev = "n/a" if r["sign_reversals"] is None else f"{r['sign_reversals']} of {r['steps'] - 1}"
        md.append(f"| {r['experiment']} | {r['qp']} | {r['min_lambda2']:.4g} | {r['time_below_eps_s']:.2f} "
                  f"| {rev} |")
    md += ["", "Time below eps: steps with lambda2 < eps - 1e-9, each counted with its dt. Sign reversal: "
           "a step whose stacked input u_k has <u_k, u_(k-1)> < 0.", ""]
    return md


__all__ = ["PAIRS", "comparison", "markdown", "row", "sign_reversals", "time_below"]
