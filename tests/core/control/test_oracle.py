"""The safety filter held to an independent reference implementation of one step.

:mod:`tests.oracles.filter_oracle` rebuilds one step from the paper's equations (dense Laplacian,
``numpy.linalg.eigh``, every row written out, cvxpy + Clarabel at tight tolerances, then a KKT-checked
polish). Here the filter's public API (``SafetyFilter(kind, R, params, initial_x).step(x, u_des)``)
is compared with it state by state, with ``discrete="off"`` (the sampled-data tightening is not
part of the per-state QP):

* ``‖u_filter − u_oracle‖∞ ≤ 1e-9·(1 + ‖u_des‖∞)`` for QPs with rows only (the exact answer),
  ``1e-7·(1 + ‖u_des‖∞)`` where the filter runs an interior-point method (eigenspace LMI, speed
  limit, relaxed QP);
* λ2 and h to 1e-12; relaxed ⇔ relaxed (and the largest slack); infeasible ⇔ infeasible (stop).

Every hand-built case also asserts that the constraint it is built for binds at the oracle's answer.
The cases the current filter misses at its default ``tol=1e-9`` are listed with their measured
errors (:data:`KNOWN_MISSES`, strict xfail) and pass at ``tol=1e-12``. The slow tests step the
filter along three paper runs and compare sampled states (:data:`LOCKSTEP`).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, replace

import numpy as np
import pytest

from conncbf.core.control import FilterParams, SafetyFilter
from conncbf.core.sim import SimResult, simulate
from conncbf.pipeline.build import RunSpec, build
from conncbf.pipeline.config import compose_many
from tests.helpers import connected_layout
from tests.oracles.filter_oracle import (
    default_sigma,
    eigenvalue_gradient,
    laplacian,
    lmi_linear_part,
    oracle_step,
)

#: ‖u − u_oracle‖∞ / (1 + ‖u_des‖∞) of a QP with rows only / of an interior-point solve
EXACT_TOL = 1e-9
IPM_TOL = 1e-7
LAMBDA_TOL = 1e-12
R = 2.0


def params(**kw) -> FilterParams:
    return FilterParams(discrete="off", **kw)


@dataclass(frozen=True)
class Case:
    kind: str
    x: np.ndarray
    u_des: np.ndarray
    p: FilterParams
    binds: tuple[str, ...] = ()  # kinds that must bind at the oracle's answer
    status: str = "solved"  # oracle status: solved | relaxed | infeasible
    initial_x: np.ndarray | None = None
    R: float = R


# -- states ----------------------------------------------------------------------------------------
def polygon(N: int, side: float) -> np.ndarray:
    """Regular N-gon (cycle graph for side ≤ R < next diagonal): λ2 = λ3."""
    r = side / (2.0 * math.sin(math.pi / N))
    t = 2.0 * math.pi * np.arange(N) / N
    return np.c_[r * np.cos(t), r * np.sin(t)]


def star(k: int, r: float) -> np.ndarray:
    """A hub and k leaves at distance r (leaves out of each other's range): λ2 = … = λk."""
    t = 2.0 * math.pi * np.arange(k) / k
    return np.vstack([[0.0, 0.0], np.c_[r * np.cos(t), r * np.sin(t)]])


def tetrahedron(side: float) -> np.ndarray:
    """Regular tetrahedron (complete graph K4): λ2 = λ3 = λ4."""
    v = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], dtype=float)
    return v * side / math.sqrt(8.0)


def barbell(gap: float, side: float) -> np.ndarray:
    """Two squares of side ``side`` joined through a middle robot ``gap`` away: λ2 ≪ ε."""
    sq = np.array([[0, 0], [side, 0], [0, side], [side, side]], dtype=float)
    left, right = sq - np.array([side + gap, side / 2]), sq + np.array([gap, -side / 2])
    return np.vstack([left, [[0.0, 0.0]], right])


def expansion(rng: np.random.Generator, x: np.ndarray, c: float, noise: float = 0.1) -> np.ndarray:
    """``u_des = c (x − x̄) + noise``: pushes the team apart (connectivity and local rows bind)."""
    return c * (x - x.mean(axis=0)) + noise * rng.normal(size=x.shape)


# -- cases -----------------------------------------------------------------------------------------
def random_cases() -> dict[str, Case]:
    out = {}
    for kind in ("global", "local", "none"):
        for N in (3, 4, 6, 9):
            for dim in (2, 3):
                for alpha in ("linear", "cubic"):
                    seed = 1000 * N + 100 * dim + 10 * ("global", "local", "none").index(kind) + (alpha == "cubic")
                    rng = np.random.default_rng(seed)
                    x = connected_layout(rng, N, dim, R)
                    ud = expansion(rng, x, rng.uniform(0.5, 3.0), noise=1.0)
                    out[f"random-{kind}-N{N}-d{dim}-{alpha}"] = Case(kind, x, ud, params(alpha=alpha))
    return out


def crossing_cases() -> dict[str, Case]:
    """Repeated λ2 (exact: the LMI only, whose answer is basis-free) and split by 1e-3 (all three
    crossings, eigenvectors well defined)."""
    shapes = {
        "square": polygon(4, 1.6),  # m = 2
        "hexagon": polygon(6, 1.6),  # m = 2
        "star5": star(4, 1.7),  # m = 3
        "tetra": tetrahedron(1.7),  # m = 3, 3-D
    }
    out = {}
    for s, (name, x0) in enumerate(shapes.items()):
        for c in (0.3, 1.0):
            for split in (0.0, 1e-3):
                rng = np.random.default_rng(7 + 10 * s + (c == 1.0) + 2 * (split > 0))
                x = x0 + split * rng.normal(size=x0.shape)
                ud = expansion(rng, x, c)
                tag = f"{name}-c{c}-{'exact' if split == 0 else 'split'}"
                out[f"crossing-{tag}-lmi"] = Case("global", x, ud, params(), ("lmi",))
                if split:
                    for cr in ("rows", "none"):
                        out[f"crossing-{tag}-{cr}"] = Case("global", x, ud, params(crossing=cr), ("connectivity",))
    rng = np.random.default_rng(71)
    x = star(4, 1.7) + 1e-3 * rng.normal(size=(5, 2))
    ud = expansion(rng, x, 0.3)
    out["crossing-star5-split-eigmax2"] = Case("global", x, ud, params(eig_max=2), ("lmi",))
    out["crossing-star5-split-cubic"] = Case("global", x, ud, params(alpha="cubic", gain=20.0), ("lmi",))
    out["crossing-star5-split-band0"] = Case("global", x, ud, params(eig_band=0.0), ("connectivity",))
    return out


def collision_cases() -> dict[str, Case]:
    """A robot added at 1.1 d_min from robot 0 (its first neighbour), u_des driving the two together."""
    out = {}
    for kind in ("global", "local", "none"):
        for dim in (2, 3):
            rng = np.random.default_rng(300 + 10 * dim + ("global", "local", "none").index(kind))
            p = params(d_min=0.5)
            x = connected_layout(rng, 5, dim, R)
            e = rng.normal(size=dim)
            x = np.vstack([x, x[0] + 1.1 * p.d_min * e / np.linalg.norm(e)])
            ud = 0.3 * rng.normal(size=x.shape)
            ud[0] += 2.0 * (x[5] - x[0])
            ud[5] -= 2.0 * (x[5] - x[0])
            out[f"collision-{kind}-d{dim}"] = Case(kind, x, ud, p, ("collision",))
            if kind == "global":
                kc = replace(p, collision_gain=3.0)
                out[f"collision-{kind}-d{dim}-gain3"] = Case(kind, x, ud, kc, ("collision",))
    return out


def local_cases() -> dict[str, Case]:
    """A chain at 0.95 R pulled apart: the initial edges' rows bind."""
    out = {}
    for dim in (2, 3):
        for alpha in ("linear", "cubic"):
            rng = np.random.default_rng(400 + dim + 10 * (alpha == "cubic"))
            x = np.zeros((5, dim))
            x[:, 0] = 0.95 * R * np.arange(5)
            x[:, 1:] = 0.1 * rng.normal(size=(5, dim - 1))
            ud = expansion(rng, x, 1.0)
            out[f"local-chain-d{dim}-{alpha}"] = Case("local", x, ud, params(alpha=alpha), ("local",))
    # edges of the initial state stretched past what they were (x ≠ initial_x)
    rng = np.random.default_rng(411)
    x0 = connected_layout(rng, 6, 2, R)
    x = 1.15 * x0
    out["local-stretched"] = Case("local", x, expansion(rng, x, 1.0), params(), ("local",), initial_x=x0)
    return out


def relaxed_cases() -> dict[str, Case]:
    """9 robots in a barbell, λ2 < ε, d_min close to the squares' side: the hard QP is infeasible."""
    out = {}
    for gap, d_min in ((1.8, 1.0), (1.8, 1.2), (1.8, 1.4)):
        x = barbell(gap, 1.05 * d_min)
        ud = np.zeros_like(x)
        ud[:4, 0] -= 1.0
        ud[5:, 0] += 1.0
        for cr in ("lmi", "none"):
            p = params(d_min=d_min, crossing=cr)
            out[f"relaxed-barbell-{d_min}-{cr}"] = Case("global", x, ud, p, (), "relaxed")
    x = barbell(1.8, 1.05)
    ud = np.zeros_like(x)
    out["stop-barbell"] = Case("global", x, ud, params(d_min=1.0, infeasible="stop"), (), "infeasible")
    return out


def speed_cases() -> dict[str, Case]:
    out = {}
    for kind in ("global", "local", "none"):
        for N, dim in ((4, 2), (6, 3)):
            rng = np.random.default_rng(500 + 10 * N + ("global", "local", "none").index(kind))
            x = connected_layout(rng, N, dim, R)
            ud = expansion(rng, x, 2.0, noise=1.0)
            out[f"speed-{kind}-N{N}-d{dim}"] = Case(kind, x, ud, params(u_max=0.3), ("speed",))
    rng = np.random.default_rng(520)
    x = polygon(4, 1.6)
    ud = expansion(rng, x, 1.0)
    out["speed-square-lmi"] = Case("global", x, ud, params(u_max=0.1), ("lmi", "speed"))
    return out


def other_cases() -> dict[str, Case]:
    rng = np.random.default_rng(600)
    x = connected_layout(rng, 5, 2, R)
    ud = expansion(rng, x, 2.0)
    return {
        "global-no-collision": Case("global", x, ud, params(d_min=0.0), ("connectivity",)),
        "off": Case("off", x, ud, params()),
    }


CASES = {
    **random_cases(),
    **crossing_cases(),
    **collision_cases(),
    **local_cases(),
    **relaxed_cases(),
    **speed_cases(),
    **other_cases(),
}


# -- comparison ------------------------------------------------------------------------------------
def tolerance(o, p: FilterParams) -> float:
    """1e-9 for a hard QP with rows only (the oracle's answer is then KKT-certified), else 1e-7."""
    return EXACT_TOL if (o.status == "solved" and not o.lmi and p.u_max is None) else IPM_TOL


def compare(case: Case, oracle_params: FilterParams | None = None) -> tuple[float, float]:
    """Run filter and oracle on ``case``; assert everything but ``u``; return the scaled error of
    ``u`` and its tolerance."""
    x0 = case.x if case.initial_x is None else case.initial_x
    st = SafetyFilter(case.kind, case.R, params=case.p, initial_x=x0).step(case.x, case.u_des)
    o = oracle_step(case.kind, case.R, case.x, case.u_des, oracle_params or case.p, initial_x=x0)
    assert abs(st.lambda2 - o.lambda2) <= LAMBDA_TOL
    assert abs(st.h - o.h) <= LAMBDA_TOL
    if case.kind == "off":
        assert st.result is None
        return float(np.abs(st.u - o.u).max()), 0.0
    assert o.status == case.status, "the case is not the one it is built to be"
    assert set(case.binds) <= set(o.binding), f"not binding at the oracle's answer: {case.binds} vs {o.binding}"
    status = st.result.status
    assert (status == "relaxed") == (o.status == "relaxed"), status
    assert (status == "infeasible") == (o.status == "infeasible"), status
    if o.status == "relaxed":
        assert abs(st.result.slack - o.slack) <= IPM_TOL * (1.0 + o.slack)
    tol = tolerance(o, case.p)
    if tol == EXACT_TOL:
        assert o.exact, "the oracle did not certify its rows-only answer"
    return float(np.abs(st.u - o.u).max() / (1.0 + np.abs(case.u_des).max())), tol


#: cases the current filter misses at its default ``tol=1e-9`` (scaled error measured on
#: 2026-12-18; each passes with ``tol=1e-12``, see test_missed_cases_pass_at_tight_tol). Strict: a
#: filter that meets the tolerance turns the entry into a failure, so delete it then.
KNOWN_MISSES = {
    "relaxed-barbell-1.4-none": "7.1e-7 > 1e-7: relaxed QP by Clarabel at tol 1e-9",
    "speed-global-N4-d2": "2.8e-7 > 1e-7: speed limit (SOC) by Clarabel at tol 1e-9",
    "speed-global-N6-d3": "1.4e-6 > 1e-7: speed limit (SOC) by Clarabel at tol 1e-9",
    "speed-local-N4-d2": "7.3e-7 > 1e-7: speed limit (SOC) by Clarabel at tol 1e-9",
    "speed-local-N6-d3": "1.5e-7 > 1e-7: speed limit (SOC) by Clarabel at tol 1e-9",
    "speed-none-N4-d2": "9.4e-7 > 1e-7: speed limit (SOC) by Clarabel at tol 1e-9",
    "speed-none-N6-d3": "3.3e-7 > 1e-7: speed limit (SOC) by Clarabel at tol 1e-9",
    "speed-square-lmi": "5.6e-7 > 1e-7: speed limit and LMI by Clarabel at tol 1e-9",
}


def with_known_misses(names, known):
    return [
        pytest.param(n, marks=pytest.mark.xfail(strict=True, reason=known[n])) if n in known else n
        for n in names
    ]


@pytest.mark.parametrize("name", with_known_misses(sorted(CASES), KNOWN_MISSES))
def test_filter_step_matches_oracle(name):
    err, tol = compare(CASES[name])
    assert err <= tol, f"{name}: scaled error {err:.3e} > {tol:.0e}"


@pytest.mark.parametrize("name", sorted(KNOWN_MISSES))
def test_missed_cases_pass_at_tight_tol(name):
    """The misses are the solver's tolerance, not the formulation: at ``tol=1e-12`` they pass."""
    case = CASES[name]
    err, tol = compare(replace(case, p=replace(case.p, tol=1e-12)))
    assert err <= tol, f"{name}: scaled error {err:.3e} > {tol:.0e} at tol=1e-12"


def scaled_error(case: Case, oracle_params: FilterParams, oracle_kind: str | None = None) -> float:
    x0 = case.x if case.initial_x is None else case.initial_x
    st = SafetyFilter(case.kind, case.R, params=case.p, initial_x=x0).step(case.x, case.u_des)
    o = oracle_step(oracle_kind or case.kind, case.R, case.x, case.u_des, oracle_params, initial_x=x0)
    return float(np.abs(st.u - o.u).max() / (1.0 + np.abs(case.u_des).max()))


@pytest.mark.parametrize(
    "name, change",
    [
        ("crossing-star5-c0.3-exact-lmi", {"crossing": "none"}),
        ("crossing-tetra-c0.3-split-lmi", {"crossing": "rows"}),
        ("collision-none-d2", {"d_min": 0.0}),
        ("collision-global-d2-gain3", {"collision_gain": None}),
        ("random-global-N6-d2-cubic", {"alpha": "linear"}),
        ("speed-global-N4-d2", {"u_max": None}),
        ("relaxed-barbell-1.0-lmi", {"slack_penalty": 1e3}),
        ("local-chain-d2-linear", {"kind": "none"}),
    ],
)
def test_comparison_detects_a_different_filter(name, change):
    """The comparison can fail: the oracle with one setting changed is far from the filter."""
    case = CASES[name]
    change = dict(change)
    kind = change.pop("kind", None)
    assert scaled_error(case, replace(case.p, **change), kind) > 1e3 * IPM_TOL


# -- the oracle's own maths ------------------------------------------------------------------------
def lambdas(x: np.ndarray) -> np.ndarray:
    return np.linalg.eigh(laplacian(x, R, default_sigma(R)))[0]


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("dim", [2, 3])
def test_eigenvalue_gradient_is_the_derivative(seed, dim):
    """eq. (der_conn) against a central finite difference of λ2 (and λ3) at a state where both are simple."""
    rng = np.random.default_rng(seed)
    x = connected_layout(rng, 6, dim, R)
    vals, vecs = np.linalg.eigh(laplacian(x, R, default_sigma(R)))
    assert min(vals[2] - vals[1], vals[3] - vals[2]) > 1e-3, "pick a state with simple λ2, λ3"
    step = 1e-6
    for k in (1, 2):
        g = eigenvalue_gradient(x, R, default_sigma(R), vecs[:, k])
        fd = np.zeros_like(x)
        for i in range(x.shape[0]):
            for c in range(dim):
                e = np.zeros_like(x)
                e[i, c] = step
                fd[i, c] = (lambdas(x + e)[k] - lambdas(x - e)[k]) / (2 * step)
        assert np.abs(g - fd).max() <= 1e-7 * (1.0 + np.abs(g).max())


@pytest.mark.parametrize("x", [polygon(4, 1.6), star(4, 1.7), tetrahedron(1.7)], ids=["square", "star5", "tetra"])
def test_lmi_linear_part_is_the_derivative(x):
    """``Vᵀ L̇(u) V`` (the Laplacian of the weights ``ȧ_ab = ∂a_ab/∂x_a·(u_a − u_b)``) against a central
    finite difference of ``Vᵀ L(x + τu) V`` at a repeated λ2."""
    rng = np.random.default_rng(5)
    sig = default_sigma(R)
    vals, vecs = np.linalg.eigh(laplacian(x, R, sig))
    V = vecs[:, 1 : 1 + int(np.sum(vals[1:] - vals[1] <= 1e-9))]
    assert V.shape[1] >= 2
    u = rng.normal(size=x.shape)
    tau = 1e-6
    fd = V.T @ (laplacian(x + tau * u, R, sig) - laplacian(x - tau * u, R, sig)) @ V / (2 * tau)
    assert np.abs(lmi_linear_part(x, R, sig, V, u) - fd).max() <= 1e-7


# -- paper runs, lockstep --------------------------------------------------------------------------
#: sampled states of each paper run: every k-th step, or this many states evenly spread (N = 40)
LOCKSTEP = {"disgregative_4": ("every", 50), "coverage_global": ("every", 50), "disgregative_40": ("spread", 20)}
#: states of the paper runs the current filter misses at tol=1e-9 (measured 2026-12-18)
KNOWN_LOCKSTEP_MISSES: dict[tuple[str, int], str] = {}


@functools.cache
def paper_run(experiment: str) -> tuple[RunSpec, SimResult]:
    (cfg,) = compose_many([[f"paper={experiment}", "filter.discrete=off"]])
    spec = build(cfg)
    flt = SafetyFilter(spec.controller, spec.R, spec.params, initial_x=spec.x0)
    return spec, simulate(spec.x0, spec.task, flt, spec.dt, spec.T)


def lockstep_states() -> list:
    out = []
    for experiment, (how, k) in LOCKSTEP.items():
        steps = 2001  # T = 20 s at dt = 0.01 s, the paper runs (checked in the test)
        ks = range(0, steps, k) if how == "every" else np.linspace(0, steps - 1, k).astype(int).tolist()
        for step in ks:
            marks = ()
            if (experiment, step) in KNOWN_LOCKSTEP_MISSES:
                marks = pytest.mark.xfail(strict=True, reason=KNOWN_LOCKSTEP_MISSES[(experiment, step)])
            out.append(pytest.param(experiment, step, marks=marks, id=f"{experiment}-{step}"))
    return out


@pytest.mark.slow
@pytest.mark.parametrize("experiment, step", lockstep_states())
def test_paper_run_matches_oracle(experiment, step):
    """The filter stepped along a paper run (``filter.discrete=off``): its input at the sampled
    state against the oracle's at that state."""
    spec, run = paper_run(experiment)
    assert run.x.shape[0] == 2001 and not run.stopped
    x, ud = run.x[step], run.u_des[step]
    o = oracle_step(spec.controller, spec.R, x, ud, spec.params, initial_x=spec.x0)
    assert abs(run.lambda2[step] - o.lambda2) <= LAMBDA_TOL
    assert (run.qp_status[step] == "relaxed") == (o.status == "relaxed")
    tol = tolerance(o, spec.params)
    if tol == EXACT_TOL:
        assert o.exact
    err = float(np.abs(run.u[step] - o.u).max() / (1.0 + np.abs(ud).max()))
    assert err <= tol, f"{experiment} step {step}: scaled error {err:.3e} > {tol:.0e}"
