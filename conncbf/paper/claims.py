"""The paper's claims (Capelli & Sabattini, ICRA 2020, Sec. VI) and the metrics of record: ONE table.

Every consumer reads this module: ``conncbf report`` (claims on stored runs), ``conncbf regress``
(claims on in-process runs, plus the metrics of record against ``conncbf/experiments/paper/metrics.csv``)
and the tests. A claim is evaluated on the per-run metrics of :mod:`conncbf.pipeline.metrics`,
which are computed the same way from a ``SimResult`` and from a stored ``steps.parquet``, so
report and regress cannot disagree on a verdict. :func:`tally` / :func:`headline` are the one place
verdicts are counted: out of the *tested* claims (PASS or FAIL), a not-binding claim counted apart.

numpy-free and Polars-free: importing this module is cheap.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from conncbf.core.record import EDGE_TOL
from conncbf.pipeline.metrics import IN_C_TOL, ZERO_TOL

#: every run with d_min > 0 (the collision-avoidance CBFs, Eq. 15, are active)
ALL_WITH_D_MIN = "*"


@dataclass(frozen=True)
class Claim:
    """One claim of the paper, checked on one experiment's metrics (or on every run).

    * ``value`` -- the metric shown (:meth:`conncbf.pipeline.metrics.RunMetrics.as_dict` key).
    * ``op`` -- ``">="``: value >= threshold; ``"<"``: value < threshold; ``"exists"``: the value is
      defined (e.g. the graph did disconnect); ``"holds"``: the boolean metric ``decides`` is true.
    * ``threshold`` -- ``"eps"`` / ``"d_min"`` (of that run's config) minus ``tol``, ``"zero"``
      (:data:`ZERO_TOL`, which is then ``tol``), or ``"<metric>"`` / ``"<metric>@<experiment>"``: a
      metric of this run / of another experiment's run (compared strictly, ``tol`` 0).
    * ``tol`` -- the tolerance the test applies (the verdict's ``tolerance``): subtracted from eps /
      d_min, the zero level itself, the band of a ``"holds"`` claim, or the metric's own tolerance
      (an edge is kept while d <= R + :data:`EDGE_TOL`).
    * ``statement`` -- the claim with its tolerance, in words (documentation and summary detail).
    * ``compared`` -- for ``"exists"`` / ``"holds"``: the test in words, a template of ``eps``,
      ``d_min``, ``tol`` (formatted as ``1e-9``); ``">="`` / ``"<"`` claims get theirs from ``threshold`` (:func:`compared_text`).
    * ``binding`` -- a count metric (e.g. ``collision_binding_steps``): when it is 0 the CBF the
      claim is about never shaped u, and the verdict is ``"not binding"`` instead of PASS (a value
      on the failing side stays FAIL).

    A verdict's ``verdict`` is ``"PASS"``, ``"FAIL"`` or ``"not binding"``; ``pass`` is True only
    for PASS (a not-binding claim has not failed, but it has not been tested either: it is neither
    counted as a pass nor as a failure, see :func:`tally`).
    """

    name: str
    experiments: tuple[str, ...]
    value: str
    op: str
    threshold: str
    tol: float
    statement: str
    decides: str | None = None
    detail: str = ""
    binding: str | None = None
    compared: str = ""


TOL = IN_C_TOL
NOT_BINDING = "not binding"

CLAIMS: tuple[Claim, ...] = (
    Claim(
        "min lambda2 with h(x) stays >= eps", ("consensus_global",), "min_lambda2", ">=", "eps", TOL,
        f"Fig. consensus (a): with h(x) (Eq. 7), lambda2(t) >= eps - {TOL:g} for all t",
        detail="eps = {eps:g}",
    ),
    Claim(
        "lambda2 reaches 0 without h(x) (disconnection)", ("consensus_none",), "disconnect_time",
        "exists", "zero", ZERO_TOL,
        f"Fig. consensus (a): without h(x) consensus disconnects: lambda2(t) <= {ZERO_TOL:g} at some t",
        detail="value = first t [s] with lambda2 <= threshold; min lambda2 = {min_lambda2:.4g}",
        compared="exists: a t with lambda2 ≤ 0 + {tol}",
    ),
    Claim(
        "min inter-robot distance stays >= d_min", ("consensus_global", ALL_WITH_D_MIN), "min_distance",
        ">=", "d_min", TOL,
        f"Fig. consensus (b), Eq. 15: every pair keeps d_ij(t) >= d_min - {TOL:g} (every run with d_min > 0); "
        "'not binding' when no collision row ever had a positive multiplier",
        detail="d_min = {d_min:g}; collision rows in the QP at {collision_rows_steps} step(s), binding at "
        "{collision_binding_steps}",
        binding="collision_binding_steps",
    ),
    Claim(
        "N=4 starting below eps approaches eps", ("disgregative_4",), "time_to_eps_1e-3", "holds",
        "eps", 1e-3,
        "Fig. disgregative (a), Theorem 2: from lambda2(0) < eps, lambda2 reaches eps - 1e-3 and later "
        "eps - 1e-6 and never leaves either band again; with linear alpha h(t) = h0 e^(-t), so eps is "
        "approached asymptotically and never reached (value: time to eps - 1e-3)",
        decides="approaches_eps",
        compared="holds: lambda2 reaches eps − {tol} = {eps} − {tol}, later eps − 1e-6, and stays",
        detail="t(eps - 1e-3) = {time_to_eps_1e-3} s, t(eps - 1e-6) = {time_to_eps_1e-6} s, "
        "max(lambda2 - eps) = {max_h:.3g}; lambda2(0) = {lambda2_initial:.4g}",
    ),
    Claim(
        "min lambda2 (N=40, starts in C) stays >= eps", ("disgregative_40",), "min_lambda2", ">=", "eps",
        TOL, f"Fig. disgregative (b): N = 40 from inside C, lambda2(t) >= eps - {TOL:g} for all t",
        detail="eps = {eps:g}",
    ),
    Claim(
        "coverage with h(x): min lambda2 stays >= eps", ("coverage_global",), "min_lambda2", ">=", "eps",
        TOL, f"Fig. coverage (a): with h(x), lambda2(t) >= eps - {TOL:g} for all t",
        detail="eps = {eps:g}",
    ),
    Claim(
        "coverage with h_local keeps every initial edge", ("coverage_local",), "edges_kept_min", "holds",
        "edges_kept_initial", EDGE_TOL,
        f"Sec. VI, h_local (Eq. 16): no initial edge is ever lost (an edge is kept while d_ij <= R + {EDGE_TOL:g} m, "
        "the QP's tolerance). Finding: with the weights of Eq. (weight) an edge at d = R has weight 0, so "
        "h_local can keep every edge while lambda2 = 0",
        decides="edges_kept_unchanged",
        compared="holds: edges_kept = edges_kept at step 0, every step (kept while d ≤ R + {tol} m)",
        detail="value = min edges_kept, threshold = edges_kept at step 0; {edges_kept_changes} step(s) differ; "
        "min lambda2 = {min_lambda2:.3g}",
    ),
    Claim(
        "final locational cost H: h(x) < h_local", ("coverage_global", "coverage_local"), "final_H", "<",
        "final_H@coverage_local", 0.0,
        "Fig. coverage (b): the global h(x) ends with a lower locational cost H(x) than h_local (strict)",
        detail="value = final H with h(x), threshold = final H with h_local",
    ),
    # --- added by the paperfig helper (scenarios on the paper's axes, docs/design.md#claims-and-tolerances)
    Claim(
        "coverage with h_local stays connected", ("coverage_local",), "min_lambda2", ">=", "zero", ZERO_TOL,
        f"Fig. coverage (a): with h_local the group stays connected, lambda2(t) >= {ZERO_TOL:g} for all t",
        detail="value = min lambda2 with h_local",
    ),
    Claim(
        "coverage: h_local at a lower lambda2 than h(x)", ("coverage_local", "coverage_global"),
        "min_lambda2", "<", "min_lambda2@coverage_global", 0.0,
        "Fig. coverage (a): h_local keeps the group connected 'but with a lower value of lambda2' "
        "(min over the run, strict)",
        detail="value = min lambda2 with h_local, threshold = min lambda2 with h(x)",
    ),
    # --- end of the paperfig helper's claims ------------------------------------------------------
)

#: The metrics of record (``conncbf/experiments/paper/metrics.csv``): metric -> (absolute tolerance, relative
#: tolerance). Runs are deterministic on one machine; the tolerances absorb BLAS/eigensolver rounding
#: across machines, amplified over 2000 steps.
RECORD_TOLERANCES: dict[str, tuple[float, float]] = {
    "min_lambda2": (1e-4, 1e-4),
    "min_distance": (1e-4, 1e-4),
    "final_H": (1e-2, 1e-3),
    "time_to_enter_C": (0.021, 0.0),  # two steps of dt = 0.01
    "time_to_eps_1e-3": (0.021, 0.0),
    "time_to_eps_1e-6": (0.021, 0.0),
    "disconnect_time": (0.021, 0.0),
    "steps": (0.0, 0.0),
}
RECORD_METRICS = tuple(RECORD_TOLERANCES)
#: (experiment, metric) whose round-off sensitivity exceeds the metric's tolerance, with the
#: tolerance that covers it. The minimum of λ2 of the paper's QP as written at N = 40 (the λ2 row
#: only, whose gradient jumps at every eigenvalue crossing) is 0.04559 as recorded (AVX-512 BLAS
#: kernels) and 0.05091 on a machine with Haswell kernels; from there, starts perturbed by 1e-12 m
#: give 0.0481 .. 0.0514 (``python -m conncbf.experiments.paper.sensitivity disgregative_40_l2only
#: --runs 16``) and by 1e-9 m 0.0557 (``... --runs 1 --delta 1e-9``): deviations up to 0.0101
#: from the first recorded value; stored now 0.05121 (``filter.solver=auto``). The tolerance is
#: twice that deviation, still far below ε = 0.1 (the finding the run is kept for: the QP as
#: written leaves C).
SENSITIVE_TOLERANCES: dict[tuple[str, str], tuple[float, float]] = {
    ("disgregative_40_l2only", "min_lambda2"): (0.02, 0.0),
}


def record_tolerance(experiment: str, metric: str) -> tuple[float, float]:
    """(abs_tol, rel_tol) of a metric of record: :data:`SENSITIVE_TOLERANCES` where it lists the
    pair, else :data:`RECORD_TOLERANCES` of the metric."""
    return SENSITIVE_TOLERANCES.get((experiment, metric), RECORD_TOLERANCES[metric])


@dataclass
class ClaimRun:
    """What a claim needs of one run: its experiment, id, parameters and the dict form of its
    :class:`~conncbf.pipeline.metrics.RunMetrics`."""

    experiment: str
    run_id: str
    eps: float
    d_min: float
    metrics: Mapping[str, Any]
    label: str = ""  # experiment column of the verdict (default: the experiment)


def within(got: float | None, want: float | None, abs_tol: float, rel_tol: float) -> bool:
    """|got - want| <= abs_tol + rel_tol |want|; an undefined stored value matches only undefined."""
    if want is None or (isinstance(want, float) and math.isnan(want)):
        return got is None or (isinstance(got, float) and math.isnan(got))
    if got is None or (isinstance(got, float) and math.isnan(got)):
        return False
    return abs(got - want) <= abs_tol + rel_tol * abs(want)


def _num(v: Any) -> float:
    return math.nan if v is None else float(v)


def _metric(run: ClaimRun, key: str) -> Any:
    if key == "edges_kept_unchanged":
        ch = run.metrics.get("edges_kept_changes")
        return ch is not None and ch == 0
    return run.metrics.get(key)


def _threshold(c: Claim, run: ClaimRun, by_exp: Mapping[str, ClaimRun]) -> float:
    if c.threshold == "eps":
        return run.eps - c.tol
    if c.threshold == "d_min":
        return run.d_min - c.tol
    if c.threshold == "zero":
        return ZERO_TOL
    key, _, exp = c.threshold.partition("@")
    return _num(_metric(by_exp[exp] if exp else run, key))


def _nominal(c: Claim, run: ClaimRun) -> float | None:
    """The bound the paper states (eps, d_min) where the test compares with it minus ``tol``."""
    return {"eps": run.eps, "d_min": run.d_min}.get(c.threshold)


def _g(x: float, spec: str = "g") -> str:
    """``format(x, spec)`` with the exponent as written in the claims (``1e-9``, not ``1e-09``)."""
    return re.sub(r"e([+-])0*(\d)", lambda m: f"e{'-' if m[1] == '-' else ''}{m[2]}", format(x, spec))


def compared_text(c: Claim, run: ClaimRun, threshold: float) -> str:
    """The test a verdict applies, with its tolerance, e.g. ``"≥ d_min − 1e-9 = 1.5 − 1e-9"``."""
    if c.compared:
        return c.compared.format(eps=_g(run.eps), d_min=_g(run.d_min), tol=_g(c.tol))
    sym = {">=": "≥", "<": "<"}[c.op]
    nominal = _nominal(c, run)
    if nominal is not None:
        return f"{sym} {c.threshold} − {_g(c.tol)} = {_g(nominal)} − {_g(c.tol)}" if c.tol else f"{sym} {_g(nominal)}"
    if c.threshold == "zero":
        return f"{sym} 0 + {_g(ZERO_TOL)}"
    return f"{sym} {c.threshold} = {threshold:.6g} ({'strict, ' if sym == '<' else ''}no tolerance)"


def _margin(c: Claim, v: float, thr: float) -> float:
    """How far the value is on the passing side of the compared threshold (>= 0 passes for ``">="``,
    > 0 for ``"<"``); nan for ``"exists"`` / ``"holds"``."""
    if c.op == ">=":
        return v - thr
    if c.op == "<":
        return thr - v
    return math.nan


def _verdict(c: Claim, run: ClaimRun, by_exp: Mapping[str, ClaimRun]) -> dict[str, Any]:
    v = _num(_metric(run, c.value))
    thr = _threshold(c, run, by_exp)
    if c.op == ">=":
        ok = math.isfinite(v) and v >= thr
    elif c.op == "<":
        ok = math.isfinite(v) and math.isfinite(thr) and v < thr
    elif c.op == "exists":
        ok = math.isfinite(v)
    elif c.op == "holds":
        ok = bool(_metric(run, c.decides or c.value))
    else:
        raise ValueError(f"claim {c.name!r}: unknown comparison {c.op!r}")
    fields = {"eps": run.eps, "d_min": run.d_min, **{k: _fmtv(x) for k, x in run.metrics.items()}}
    detail = c.detail.format_map(_Fields(fields))
    if c.decides == "stays_in_C_after_entry" and not ok and math.isfinite(v):
        detail += "; left C again afterwards"
    nominal = _nominal(c, run)
    if ok and c.op == ">=" and nominal is not None and v < nominal:
        detail += (f"; within tolerance: value − {c.threshold} = {_g(v - nominal, '.2g')} (passes only by "
                   f"the {_g(c.tol)} tolerance)")
    label = run.label or run.experiment
    if len(c.experiments) > 1 and c.threshold.partition("@")[2]:
        label = " vs ".join(c.experiments)
    verdict = "PASS" if ok else "FAIL"
    if c.binding is not None and _metric(run, c.binding) == 0:
        # the constraint never shaped u: a value on the passing side tested nothing; one on the
        # failing side is still a failure of the claim
        verdict = NOT_BINDING if ok else "FAIL"
        detail = f"{NOT_BINDING}: {detail}" if ok else f"fails although never binding: {detail}"
    return {"claim": c.name, "experiment": label, "value": v, "threshold": float(thr), "tolerance": c.tol,
            "margin": _margin(c, v, float(thr)), "compared": compared_text(c, run, float(thr)),
            "pass": verdict == "PASS", "verdict": verdict, "run_id": run.run_id, "detail": detail}


@dataclass(frozen=True)
class Tally:
    """The counts of a list of verdicts (:func:`tally`): a not-binding claim was not tested, so it
    is neither a pass nor a failure and is not in ``tested``."""

    passed: int
    failed: tuple[str, ...]  # "claim (experiment, ...)" per failing claim
    not_binding: tuple[str, ...]  # the same, per claim whose constraint never shaped u
    n_failed: int
    n_not_binding: int

    @property
    def tested(self) -> int:
        return self.passed + self.n_failed

    @property
    def all_passed(self) -> bool:
        """At least one claim was tested and no tested claim failed."""
        return self.tested > 0 and self.n_failed == 0


def _grouped(verdicts: Sequence[Mapping[str, Any]]) -> tuple[str, ...]:
    """``"claim (exp1, exp2)"`` per claim, in the order the claims first appear."""
    by: dict[str, list[str]] = {}
    for v in verdicts:
        by.setdefault(v["claim"], []).append(v["experiment"])
    return tuple(f"{c} ({', '.join(es)})" for c, es in by.items())


def tally(verdicts: Iterable[Mapping[str, Any]]) -> Tally:
    """Count verdicts by their ``verdict`` (PASS / FAIL / not binding): the ONE place claims are
    counted (summary.md's headline, ``report``'s and ``reproduce``'s exit status, ``regress``)."""
    vs = list(verdicts)
    failed = [v for v in vs if v["verdict"] == "FAIL"]
    nb = [v for v in vs if v["verdict"] == NOT_BINDING]
    unknown = {v["verdict"] for v in vs} - {"PASS", "FAIL", NOT_BINDING}
    if unknown:
        raise ValueError(f"unknown claim verdict(s): {', '.join(map(repr, sorted(unknown)))}")
    return Tally(passed=sum(v["verdict"] == "PASS" for v in vs), failed=_grouped(failed),
                 not_binding=_grouped(nb), n_failed=len(failed), n_not_binding=len(nb))


def headline(verdicts: Iterable[Mapping[str, Any]], *, bold: bool = False) -> str:
    """One line: passes out of the *tested* claims, the failures by name, the not-binding ones by
    name, e.g. ``"13/13 tested claims pass; 4 not binding (...): <claim> (<experiments>)."``."""
    t = tally(verdicts)
    count = f"{t.passed}/{t.tested} tested claims pass"
    if t.n_failed:
        count += f", {t.n_failed} FAIL"
    line = f"**{count}**" if bold else count
    if t.n_failed:
        line += ": " + "; ".join(t.failed)
    if t.n_not_binding:
        line += (f"; {t.n_not_binding} not binding (the constraint never shaped u, so nothing was tested): "
                 + "; ".join(t.not_binding))
    if not t.tested:
        line += " (no claim was tested)"
    return line + "."


class _Fields(dict):
    """Detail fields; a metric the run does not have (e.g. an older stored run) shows as nan."""

    def __missing__(self, key: str) -> float:
        return math.nan


def _fmtv(x: Any) -> Any:
    if x is None:
        return math.nan
    return x


def evaluate(
    runs: Sequence[ClaimRun],
    notes: list[str] | None = None,
    claims: Iterable[Claim] = CLAIMS,
    *,
    all_runs: Sequence[ClaimRun] | None = None,
) -> list[dict[str, Any]]:
    """One verdict dict per checked claim: claim, experiment, value, threshold (the number compared
    with, tolerance included), tolerance, margin (value - threshold, >= 0 passes; for ``"<"``
    threshold - value, > 0 passes; nan for exists/holds), compared (the test in words, e.g.
    ``"≥ eps − 1e-9 = 0.1 − 1e-9"``), verdict (PASS | FAIL | not binding), pass (verdict == PASS),
    run_id, detail (ends ``"within tolerance: ..."`` for a pass that only the tolerance decides).

    ``runs`` holds one run per experiment; ``all_runs`` (default ``runs``) every run, for the claims
    that apply to every run with d_min > 0. A claim whose experiment is missing is not listed; a
    line saying so goes to ``notes``."""
    notes = [] if notes is None else notes
    everyone = list(runs if all_runs is None else all_runs)
    by_exp = {r.experiment: r for r in runs}
    out: list[dict[str, Any]] = []
    for c in claims:
        named = [e for e in c.experiments if e != ALL_WITH_D_MIN]
        if ALL_WITH_D_MIN in c.experiments:
            targets: list[ClaimRun] = []
            for e in named:
                if e in by_exp:
                    targets.append(by_exp[e])
                else:
                    notes.append(f"claim '{c.name}' for {e} skipped: no completed run of {e}")
            seen = {id(r) for r in targets}
            targets += [r for r in everyone if r.d_min > 0 and id(r) not in seen]
            out += [_verdict(c, r, by_exp) for r in targets]
            continue
        absent = [e for e in named if e not in by_exp]
        if absent:
            notes.append(f"claim '{c.name}' skipped: no completed run of {', '.join(absent)}")
            continue
        out.append(_verdict(c, by_exp[named[0]], by_exp))
    return out
