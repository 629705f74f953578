"""The safety filter: graph maths + CBF rows + row selection + the QP front-end, one step at a time.

``SafetyFilter(kind, R, params, initial_x=x0)`` is the object a user builds and the object
:func:`conncbf.core.sim.simulate` runs (Gymnasium style: ``reset(x0)``, then ``step(x, u_des)``).
Any object with the :class:`Filter` protocol can be run instead.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Protocol, runtime_checkable

import numpy as np

from conncbf.core.cbf import Constraints, PairRows, below, class_k, local_pair_rows, spectral_constraints
from conncbf.core.cbf import compile_kernels as compile_constraint_kernels
from conncbf.core.control.backoff import Backoff
from conncbf.core.control.params import CONTROLLERS, FilterParams
from conncbf.core.control.per_robot import belief_rows, solve_per_robot
from conncbf.core.control.rows import VIOLATION_RTOL, RowGenerator, WarmStart, speed
from conncbf.core.discrete import discrete_cbf_margin, initial_margin, secant_curvature
from conncbf.core.dynamics import SINGLE_INTEGRATOR, Dynamics, Transition
from conncbf.core.eigenspace import psd_triangle_rows, soc_rows, svec_index
from conncbf.core.estimation import (
    Estimate,
    Estimator,
    TeamRitz,
    adjacency,
    estimate_spread,
    estimated_gradient,
    exact_estimate,
    neighbourhood_quotients,
    team_ritz,
    team_ritz_value,
)
from conncbf.core.graph import GraphState, check_positions, default_sigma, edges
from conncbf.core.obstacles import Obstacles, ObstacleState, obstacle_constraints
from conncbf.core.qp import STRATEGIES, ConeBlock, QPProblem, QPResult, QPStatus, solve_problem
from conncbf.errors import ParameterError, check_positive

#: constraint-generation rounds before the safety net (every row that could bind)
MAX_GENERATION_ROUNDS = 12
#: speed-bound guesses of the active-set path before giving up the step to constraint generation
MAX_SPEED_GUESSES = 8
#: the active-set path's first speed bound: this factor times the larger of max ‖u_des,i‖ and
#: last step's max ‖u_i‖
SPEED_GUESS_MARGIN = 1.1
#: the next speed bound after a solution that exceeded the guess: this factor times its speed
SPEED_GUESS_GROWTH = 1.1
#: re-solves of the sampled-data check (``filter.discrete=verify``) per step
MAX_DISCRETE_RETRIES = 4
#: a discrete CBF margin ≥ −DISCRETE_TOL (barrier units) counts as satisfied: round-off of λ2 and
#: of d² at the next state, three orders below the 1e-9 of the guarantee
DISCRETE_TOL = 1e-12
#: the first solve of a step carries the tightening the last step needed, times this factor
#: (:meth:`SafetyFilter._carry`): the curvature of h changes little from step to step, so the
#: sampled-data check's re-solves become the exception
CARRY_FACTOR = 1.25
#: the fallback's line search on ``s ∈ [0, 1]`` ends when its bracket is this narrow (2⁻²⁰:
#: twenty bisection steps' resolution) ...
FALLBACK_WIDTH = 2.0**-20
#: ... or after this many checks (a bisection alone needs 20)
FALLBACK_STEPS = 40
#: the row kinds :attr:`FilterStep.holding` names, in its order
HOLDING_KINDS = ("connectivity", "local", "collision", "obstacle", "limit")
#: the per-step ``fallback`` labels: the QP's input applied, the largest safe ``s·u`` (s < 1),
#: or ``u = 0`` (x⁺ = x, which meets every discrete condition at a state of the safe set)
FALLBACKS = ("", "scaled", "held")


@dataclass
class FilterStep:
    """What one filter step computed: the filtered input and the figures behind it."""

    u: np.ndarray
    lambda2: float
    h: float
    degenerate: bool
    result: QPResult | None  # None: no QP ran (kind "off")
    n_collision_rows: int
    discrete_margin: float = math.nan  # smallest discrete CBF margin at x + dt·u (NaN: not checked)
    discrete_retries: int = 0  # re-solves of the sampled-data check
    eig_dim: int = 0  # dimension m of the eigenspace condition (0: no connectivity condition)
    collision_binding: int = 0  # collision rows with a positive multiplier at the solution
    fallback: str = ""  # "" | "scaled" | "held" (FALLBACKS): the sampled-data fallback of this step
    fallback_scale: float = 1.0  # s of the applied s·u (1: the QP's input; 0: held)
    holding: str = ""  # the row kinds with a positive multiplier, "+"-joined in HOLDING_KINDS order
    min_clearance: float = math.nan  # smallest body clearance to an obstacle [m] (NaN: no obstacles)
    per_robot_infeasible: int = 0  # filter.mode=per_robot: robots whose hard QP was infeasible
    robot_solve_max_s: float = math.nan  # filter.mode=per_robot: the slowest robot's QP wall time [s]
    #: the robots' estimate (None: no estimator, the exact λ2 of the dense eigen-solve is used)
    estimate: Estimate | None = None
    lambda2_hat_min: float = math.nan  # min_i λ̂2,i (NaN: no estimator)
    lambda2_hat_max: float = math.nan  # max_i λ̂2,i
    estimate_error: float = math.nan  # max_i |λ̂2,i − λ2|
    gradient_error: float = math.nan  # ‖∇̂λ2 − ∇λ2‖/‖∇λ2‖ of the connectivity row's gradient
    silent_violation: bool = False  # λ2 < ε while every robot's barrier λ̂2,i − margin said ≥ ε
    estimate_flags: str = ""  # Estimate.flags of this step (the estimator's failure modes)
    #: the motion model's step under ``u`` that the sampled-data check evaluated (None: not
    #: checked); the simulator steps to its state instead of computing the arc again
    transition: Transition | None = None


@runtime_checkable
class Filter(Protocol):
    """What :func:`~conncbf.core.sim.simulate` needs from a safety filter."""

    R: float  # communication range: the simulator records which initial edges stay within it

    def reset(self, x0: np.ndarray, dt: float | None = None) -> None:
        """Start an episode at the robot state ``x0`` ((N, n) positions for single integrators) with
        step ``dt`` (None: unknown, no sampled-data check): forget warm starts, fix initial edges.
        :func:`~conncbf.core.sim.simulate` passes dt."""
        ...

    def step(self, x: np.ndarray, u_des: np.ndarray) -> FilterStep:
        """The safe point input (N, n) at the robot state ``x`` for the desired point input ``u_des``."""
        ...


def check_hold(dynamics: Dynamics, kind: str, estimated: bool) -> bool:
    """Whether the filter holds the centres' λ2 (``robots.hold=centres``), which needs the global
    kind (the λ2 barrier) and the exact eigen-solve (``estimated``: an estimator's λ̂2 instead)."""
    if getattr(dynamics, "hold", "points") != "centres":
        return False
    if kind != "global":
        raise ParameterError("robots.hold", "centres", f"holds the lambda2 barrier: needs controller=global, not {kind}")
    if estimated:
        raise ParameterError("robots.hold", "centres", "needs the exact eigen-solve (estimator.kind=exact)")
    return True


def check_filter_setup(kind: str, R: float, params: FilterParams) -> None:
    """The cross-key checks of a filter (each key's own range is checked by its dataclass)."""
    check_positive("robots.R", R)
    if kind not in CONTROLLERS:
        raise ParameterError("controller", kind, "must be one of " + "|".join(CONTROLLERS))
    if params.d_min >= R:
        raise ParameterError("filter.d_min", params.d_min, f"must be < robots.R = {R}")


@dataclass
class _Tightening:
    """Sampled-data tightening of one step's rows (row units, ≥ 0): the connectivity row / LMI
    (``M(u) ⪰ μI``), each local edge, each collision pair, each (robot, obstacle) row."""

    conn: float = 0.0
    local: np.ndarray = field(default_factory=lambda: np.zeros(0))
    pairs: dict[tuple[int, int], float] = field(default_factory=dict)
    obst: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def any(self) -> bool:
        return self.conn > 0.0 or bool(self.local.any()) or bool(self.pairs) or bool(self.obst.size and self.obst.any())

    def cleared(self) -> _Tightening:
        """No tightening, with this one's row counts."""
        return _Tightening(local=np.zeros_like(self.local), obst=np.zeros_like(self.obst))


#: no row indices (a shared, read-only empty array)
_NO_INDICES = np.zeros(0, dtype=np.intp)
_NO_INDICES.flags.writeable = False

#: no margins (a shared, read-only empty array)
_NO_MARGINS = np.zeros(0)
_NO_MARGINS.flags.writeable = False


@dataclass
class _Check:
    """The discrete CBF conditions of one Euler step ``x⁺ = x + dt·u``: the smallest margin
    (barrier units) and each family's margins (connectivity; local edges; collision pairs closer
    than d_min at x⁺; every obstacle row's ``h(x⁺)``), with the state's graph for the next step."""

    margin: float
    conn: float
    local: np.ndarray
    pairs: dict[tuple[int, int], float]
    state: GraphState | None
    obst: np.ndarray = field(default_factory=lambda: _NO_MARGINS)
    obst_state: ObstacleState | None = None
    move: Transition | None = None  # the motion model's step the check evaluated


class SafetyFilter:
    """The safety filter of eq. (qp) for one of :data:`CONTROLLERS`: one implementation of the step
    for every kind, row family and team size.

    ``initial_x`` fixes the edge set of the ``local`` filter (the initial graph); ``reset(x0)``
    fixes it anew. Rows: global kind, the connectivity condition of the eigenvalues within
    ``eig_band`` of λ2 (``crossing``: ``lmi`` -- one cone ``Vᵀ L̇(u) V + α(Λ_V − εI) ⪰ 0``, which with
    one eigenvalue in the band is the paper's row eq. (full_constraint); ``rows`` -- one row per
    eigenvalue; ``none`` -- the λ2 row alone); local kind, one row per initial edge (Sec. VI-C);
    collision rows of eq. (cbf_collision) for ``d_min > 0``; rows by constraint generation
    (:mod:`conncbf.core.control.rows`); each QP by the strategy ``filter.solver`` of
    :data:`conncbf.core.qp.STRATEGIES`.

    Per state one :class:`~conncbf.core.graph.GraphState` (pairs, weights, Laplacian, eigenpairs)
    serves the rows, the cone and the sampled-data check; the state the check evaluates at
    ``x + dt·u`` is kept, and :func:`~conncbf.core.sim.simulate` steps to exactly that array, so
    the next step reads it instead of recomputing it.

    Sampled-data check (``discrete=verify`` and a known ``dt``): the conditions of
    :mod:`conncbf.core.discrete` at ``x + dt·u``; a failing row is tightened and the QP solved
    again (:meth:`_verify`); when that does not meet them — the retries run out, or a tightened
    QP is infeasible — the fallback applies the largest ``s·u``, ``s ∈ [0, 1)``, that meets every
    condition, or ``u = 0`` (:meth:`_fallback`). Guarantee: from a state where every barrier is
    ≥ 0 (λ2 ≥ ε, every pair at d ≥ d_min, every initial edge within R), every applied input keeps
    each barrier ≥ −DISCRETE_TOL at the next sampling instant (u = 0 keeps x⁺ = x). A relaxed QP
    (``infeasible=relax``) is solved only when the nominal QP is infeasible.

    Motion models (``dynamics``, :mod:`conncbf.core.dynamics`): the rows act on the points
    ``p = dynamics.points(x)`` of the robot state ``x`` with ``ṗ = u``; for a unicycle those are
    the look-ahead points, the collision distance on them is ``d_min + 2l`` (the bodies keep
    ``d_min``), the obstacles' body radius grows by ``l``, the limit rows
    (:meth:`~conncbf.core.dynamics.Unicycle.limit_rows`, kind ``limit``, hard) are in every QP,
    and the sampled-data check evaluates the actual next points after the arc
    (:meth:`~conncbf.core.dynamics.Unicycle.next_points`), not ``p + dt·u``. The fallback's
    argument holds unchanged: the limit rows are symmetric about 0, so ``s·u`` meets them when
    ``u`` does, and ``u = 0`` gives ``v = ω = 0``, ``x⁺ = x``. What is held is λ2 of the points
    (``robots.hold=points``); λ2 of the robot centres is within
    :func:`~conncbf.core.dynamics.centre_lambda2_gap` ``Δ(p)`` of it. ``robots.hold=centres``
    (global kind, exact eigen-solve): the connectivity barrier is ``h = λ2(p) − ε − Δ(p)``, its
    rows ``λ_k − Δ − ε`` with Δ of the step's state, the sampled-data check's ``h(x⁺)`` with
    ``Δ(p⁺)``; the guarantee above for this h (a start with ``λ2(p) ≥ ε + Δ(p)``) then gives
    ``λ2(centres) ≥ λ2(p) − Δ(p) ≥ ε`` at every sampling instant. A start below ``ε + Δ`` is run
    as a start outside C: the rows ask h to rise.
    """

    def __init__(
        self,
        kind: str,
        R: float,
        params: FilterParams | None = None,
        initial_x: np.ndarray | None = None,
        sigma: float | None = None,
        obstacles: Obstacles | None = None,
        robot_radius: float = 0.0,
        dynamics: Dynamics | None = None,
        estimator: Estimator | None = None,
        estimate_margin: float = 0.0,
        seed: int = 0,
        margin_mode: str = "fixed",
    ) -> None:
        params = FilterParams() if params is None else params
        compile_constraint_kernels()  # before the first step: loading them is not a step's cost
        #: the motion model (:mod:`conncbf.core.dynamics`): the rows act on its points, the
        #: sampled-data check evaluates its actual next points, its limit rows are in every QP
        self.dynamics = SINGLE_INTEGRATOR if dynamics is None else dynamics
        pad = self.dynamics.pad
        #: the parameters as given (``params`` below holds the points' collision distance)
        self.robot_params = params
        if pad and params.d_min > 0:
            # bodies ≥ d_min apart when their points are ≥ d_min + 2l apart (triangle inequality)
            params = replace(params, d_min=params.d_min + pad)
        check_filter_setup(kind, R, params)
        #: static obstacles (:mod:`conncbf.core.obstacles`) and the robots' body radius they keep
        #: clear of: hard rows of every kind but ``off`` (on the points: radius + l covers the body)
        self.obstacles = obstacles if obstacles is not None and obstacles.m else None
        self.robot_radius = check_positive("world.robot_radius", robot_radius, strict=False) + self.dynamics.lookahead
        #: robots.hold=centres: the connectivity barrier keeps the margin Δ of
        #: ``dynamics.lambda2_margin`` (λ2 of the points ≥ ε + Δ, so λ2 of the centres ≥ ε)
        self._margined = check_hold(self.dynamics, kind, estimator is not None)
        #: the robot state of the current step (the sampled-data check advances it)
        self._robot: np.ndarray | None = None
        #: the motion model's step of the last accepted input (its points serve the next step)
        self._moved: Transition | None = None
        self.kind = kind
        self.R = float(R)
        self.sigma = default_sigma(R) if sigma is None else check_positive("sigma", sigma)
        self.params = params
        #: the robots' decentralized estimator of λ2 and v2 (:mod:`conncbf.core.estimation`; None:
        #: the exact eigen-solve), the margin its barrier keeps for the estimation error
        #: (``estimator.margin``) and the seed of its messages' losses
        self.estimator = estimator
        self.estimate_margin = check_positive("estimator.margin", estimate_margin, strict=False)
        if margin_mode not in ("fixed", "bound"):
            raise ParameterError("estimator.margin_mode", margin_mode, "must be one of fixed|bound")
        self.margin_mode = margin_mode
        self.seed = int(seed)
        if kind == "local" and initial_x is None:
            raise ParameterError("initial_x", None, "the local controller needs the initial positions")
        self.initial_edges = np.zeros((0, 2), dtype=np.intp)
        self.warm = WarmStart()
        self.backoff = Backoff()
        self.dt: float | None = None
        #: eigenpairs each state's graph computes: λ1..λ_{eig_max+2} for the global kind's rows,
        #: λ1..λ3 else (with an estimator the eigen-solve is the recorded truth: λ2, v2 and λ3
        #: for the degeneracy flag; 3 pairs cost 89 against 130 µs for 6 at N = 40)
        self._k_hi = params.eig_max + 1 if kind == "global" and estimator is None else 2
        #: graphs (and obstacle geometry) of the states the last step's sampled-data check
        #: evaluated, by the state's bytes
        self._next: dict[bytes, GraphState] = {}
        self._next_obst: dict[bytes, ObstacleState] = {}
        self._carried = _Tightening()
        #: with an estimator: what the robots hold (v̂, or their two iterates and the robots that
        #: read the pencil), the team Ritz value of the two at x and the check's barrier at x
        self._est_check: tuple[np.ndarray, np.ndarray | None, float, float] | None = None
        self._barrier_cache: tuple[Estimate, float] | None = None
        #: filter.mode=per_robot with an estimator: the connectivity rows are the robots' beliefs
        self._beliefs = False
        #: the start (x0, seed) the estimator was last reset at, None once it has stepped
        self._estimator_start: tuple[bytes, int] | None = None
        if initial_x is not None:
            self.reset(initial_x)

    def reset(self, x0: np.ndarray, dt: float | None = None) -> None:
        """Start an episode at ``x0`` with Euler step ``dt``: initial edges from ``x0``, no warm
        start, no back-off, no carried tightening. ``dt`` enables the sampled-data check
        (``filter.discrete=verify``); None (e.g. a filter stepped by hand) leaves it off."""
        x0 = self.dynamics.points(self.dynamics.check_state(x0))
        if self.obstacles is not None and self.obstacles.dim != x0.shape[1]:
            raise ParameterError("world.obstacles", f"{self.obstacles.dim}-D obstacles",
                                 f"must have the robots' dimension {x0.shape[1]}")
        self.initial_edges = edges(x0, self.R)
        self.warm = WarmStart()
        self.backoff.reset()
        self._next.clear()
        self._next_obst.clear()
        self._moved = None
        self._carried = _Tightening(
            local=np.zeros(len(self.initial_edges)) if self.kind == "local" else np.zeros(0),
            obst=np.zeros(x0.shape[0] * self.obstacles.m if self.obstacles is not None else 0),
        )
        self.dt = None if dt is None else check_positive("sim.dt", dt)
        if self.estimator is not None:
            key = (x0.tobytes(), self.seed)
            # the reset is a function of (x0, seed): a second one at the same start with no step
            # in between (a filter built with initial_x, then reset by simulate) would redo the
            # same warm-up rounds to the same states
            if key != self._estimator_start:
                st0 = GraphState(x0, self.R, self.sigma, self._k_hi)
                self.estimator.reset(adjacency(st0), np.random.default_rng(self.seed))
                self._estimator_start = key

    # -- the step ---------------------------------------------------------------------------------
    def step(self, x: np.ndarray, u_des: np.ndarray) -> FilterStep:
        """The safe input at the robot state ``x`` for the point input ``u_des``: the rows act on
        the points ``dynamics.points(x)`` (single integrator: ``x`` itself)."""
        dyn = self.dynamics
        if dyn is SINGLE_INTEGRATOR:
            if not (type(x) is np.ndarray and x.dtype == np.float64 and x.ndim == 2):
                x = check_positions(x)
            self._robot = x
        else:
            # as for the single integrator: a float64 array of the right shape is taken as it is
            ok = type(x) is np.ndarray and x.dtype == np.float64 and x.ndim == 2 and x.shape[1] == 3 and x.shape[0] >= 2
            self._robot = x if ok else dyn.check_state(x)
            moved, self._moved = self._moved, None
            # the state last step's check stepped to (the simulator's next state): its points are known
            same = moved is not None and (moved.state is self._robot or (
                moved.state.shape == self._robot.shape and moved.state.tobytes() == self._robot.tobytes()))
            x = moved.points if same and moved is not None else dyn.points(self._robot)
        u_des = np.asarray(u_des, dtype=float)
        if u_des.shape != x.shape:
            raise ParameterError("u_des", f"array of shape {u_des.shape}", f"must have shape {x.shape}")
        st = self._state(x)
        ost = self._obstacle_state(x)
        clear = ost.min_clearance() if ost is not None else math.nan
        lam = st.lambda2
        gap = self._gap(x)
        h = lam - self.params.eps - gap
        if self.kind == "off":
            return FilterStep(u_des.copy(), lam, h, st.degenerate, None, 0, min_clearance=clear)
        est = self._estimate(st) if self.estimator is not None else None
        self._estimator_start = None  # the estimator has left its reset state
        # the team's Rayleigh–Ritz pair of the robots' two iterates (where they hold two): the
        # centralized row's vectors and the sampled-data check's baseline, computed once
        team = team_ritz(st, est.basis) if est is not None and est.basis is not None else None
        blocks, cones = self._connectivity(st, u_des, est, gap, team)
        self._est_check = None
        if est is not None and not est.exact and self.params.discrete == "verify" and self.dt is not None:
            if team is not None and est.basis is not None:
                # the check's barrier at x is the row's (the robots' min λ̂2,i − margin: each
                # robot's neighbourhood Ritz value of the span, the pencil_reading rule)
                self._est_check = (est.basis, est.pencil, team.theta1, self._barrier_lambda(est) - self.params.eps)
            else:
                # one vector: the robots' own neighbourhood quotients of v̂ at x
                self._est_check = (est.vector, None, math.nan, float(neighbourhood_quotients(st, est.vector).min())
                                   - self.estimate_margin - self.params.eps)
        # hard (not a soft kind); every one is checked on every solution (RowGenerator.new_limits)
        limits = dyn.limit_rows(self._robot) if dyn is not SINGLE_INTEGRATOR else None
        p = self.params
        # the robots' beliefs (per_robot with an estimator): N rows of one λ2 row
        eig_dim = int(bool(blocks)) if self._beliefs else sum(b.m for b in blocks) + sum(c.m for c in cones)
        local = local_pair_rows(x, self.initial_edges, self.R, p.alpha, p.gain) if self.kind == "local" else None
        obst = None
        if ost is not None:
            assert self.obstacles is not None
            obst = obstacle_constraints(x, self.obstacles, self.robot_radius, p.alpha, p.k_collision, state=ost)
        gen = RowGenerator(x, p, local, obst, geometry=st.geo, limit=limits)
        verify = p.discrete == "verify" and self.dt is not None
        res = None
        mu = self._carried if verify else _Tightening()
        if mu.any():
            # the carried tightening first; when that QP is infeasible the nominal one below
            res = self._rows_qp(gen, u_des, blocks, cones, mu, relax=False)
            if not res.found:
                res, mu = None, mu.cleared()
        if res is None:
            res = self._rows_qp(gen, u_des, blocks, cones, mu, relax=True)
        margin, retries, fb, scale, move = math.nan, 0, "", 1.0, None
        if verify and res.found:
            res, margin, retries, fb, scale, move = self._verify(st, u_des, h, gen, blocks, cones, res, mu)
        holding = res.holding(HOLDING_KINDS) if res.found else ""
        sub = res.sub_solve_s
        out = FilterStep(
            res.u, lam, h, st.degenerate, res, res.rows_of_kind("collision"), margin, retries, eig_dim,
            int(res.binding("collision").size), fb, scale, holding, clear, res.sub_infeasible,
            float(sub.max()) if sub is not None and sub.size else math.nan, transition=move,
        )
        if est is not None:
            self._record_estimate(out, st, est, blocks, cones)
        return out

    # -- the robots' estimate ---------------------------------------------------------------------
    def _estimate(self, st: GraphState) -> Estimate:
        """This step's estimate of λ2 and v2: the estimator's message rounds on the graph of ``st``
        (its weights a_ij), or :func:`~conncbf.core.estimation.exact_estimate` without one. Called
        once per control step (each call runs the step's rounds)."""
        if self.estimator is None:
            return exact_estimate(st)
        return self.estimator.update(adjacency(st))

    def _barrier_lambda(self, est: Estimate) -> float:
        """The λ of the team's connectivity barrier ``h = λ − ε`` from the robots' estimates:
        ``min_i λ̂2,i − margin`` (the most demanding robot's value; a silent violation then needs
        every robot to be optimistic); ``margin_mode=bound``: ``min_i (λ̂2,i − bound_i) − margin``
        with the estimate's own error bound. No robot with an estimate yet: ε (h = 0, the row
        asks ``λ̇2 ≥ 0``)."""
        cached = self._barrier_cache
        if cached is not None and cached[0] is est:  # one value per step's estimate (rows, check, record)
            return cached[1]
        lam = self._barrier_lambdas(est)
        lam = lam[np.isfinite(lam)]
        value = self.params.eps if lam.size == 0 else float(lam.min())
        self._barrier_cache = (est, value)
        return value

    def _barrier_lambdas(self, est: Estimate) -> np.ndarray:
        """Each robot's λ of its barrier: ``λ̂2,i − margin`` (``margin_mode=bound``: also minus its
        estimate's error bound); NaN where a robot has no estimate yet."""
        lam = est.lambda2
        if self.margin_mode == "bound":
            if est.error_bound is None:
                raise ParameterError("estimator.margin_mode", "bound", "this step's estimate has no error bound")
            lam = lam - est.error_bound
        return lam - self.estimate_margin

    def _estimated_rows(
        self, st: GraphState, u_des: np.ndarray, est: Estimate, team: TeamRitz | None = None
    ) -> tuple[list[Constraints], list[ConeBlock]]:
        """The connectivity condition eq. (full_constraint) from the estimate: robot i's gradient
        component ``Σ_j ∂a_ij/∂x_i (v̂_i − v̂_j)²`` (eq. der_conn; the slopes are the robots' own
        geometry, only v̂ is estimated) and ``h = λ − ε`` of :meth:`_barrier_lambda`.

        Where the robots hold two iterates, v̂ is the team's Ritz vector of their span (``team``,
        :func:`~conncbf.core.estimation.team_ritz`): the centralized QP holds every robot's
        iterates, and that vector's row is θ1's gradient, the value the sampled-data check moves
        (the barrier robot's own neighbourhood Ritz vector, which ``filter.mode=per_robot`` uses,
        left that check failing on 59 % of the steps of ``paper=disgregative_40``). When the
        span's second Ritz value is within the band of the first (:meth:`_band`), or the robots
        flag a repeated pair, the span is treated as the exact path treats an eigenspace
        (``filter.crossing``): the LMI over the two orthonormal Ritz vectors, or a row each, the
        second at ``λ + θ2 − θ1``; ``crossing=none``: the first row only. Without the team pair
        (one vector), the estimate's own vector, and at a repeated pair its second Ritz vector's
        row at ``min_i θ2,i − margin``."""
        p = self.params
        lam = self._barrier_lambda(est)
        if team is not None:
            near = team.vector2 is not None and (
                team.theta2 - team.theta1 <= self._band(st, u_des) or est.vector3 is not None)
            if not near or p.crossing == "none":
                return [spectral_constraints(np.array([lam]), estimated_gradient(st, team.vector1)[None], p.eps,
                                             p.alpha, p.gain)], []
            assert team.vector2 is not None
            lams = np.array([lam, lam + team.theta2 - team.theta1])
            if p.crossing == "lmi":
                return [], [lmi_block(st.coefficients_of(np.column_stack([team.vector1, team.vector2])), lams, p)]
            grad = np.stack([estimated_gradient(st, v) for v in (team.vector1, team.vector2)])
            return [spectral_constraints(lams, grad, p.eps, p.alpha, p.gain)], []
        lams_l = [lam]
        vecs = [est.vector]
        if est.vector3 is not None and est.lambda3 is not None and np.isfinite(est.lambda3).any():
            lams_l.append(float(np.nanmin(est.lambda3)) - self.estimate_margin)
            vecs.append(est.vector3)
        grad = np.stack([estimated_gradient(st, v) for v in vecs])
        return [spectral_constraints(np.array(lams_l), grad, p.eps, p.alpha, p.gain)], []

    def _record_estimate(
        self, out: FilterStep, st: GraphState, est: Estimate, blocks: list[Constraints], cones: list[ConeBlock]
    ) -> None:
        """The step's estimation figures against the exact eigen-solve of ``st`` (recorded only:
        the robots never see them)."""
        lam = est.lambda2
        out.estimate = est
        out.estimate_flags = est.flags
        out.lambda2_hat_min, out.lambda2_hat_max, out.estimate_error = estimate_spread(lam, st.lambda2)
        g_hat = None
        if blocks and blocks[0].m:
            g_hat = blocks[0].dense()[0]
        elif cones:
            g_hat = cones[0].C[0, 0]  # the LMI's C[0, 0] = w1ᵀ(∂L/∂x)w1: its first vector's gradient
        if g_hat is not None:
            g = st.gradient_of(st.vecs[:, 1])  # eq. (der_conn) at the unit v2
            ng = math.sqrt(float(g @ g))
            e = g_hat - g
            out.gradient_error = math.sqrt(float(e @ e)) / ng if ng > 0.0 else math.nan
        # the single row's h is λ − ε with λ = _barrier_lambda (x − y ≥ 0 iff x ≥ y in floats)
        h_row = float(blocks[0].h[0]) if blocks and blocks[0].m == 1 and not self._beliefs else None
        believed = h_row >= 0.0 if h_row is not None else self._barrier_lambda(est) >= self.params.eps
        out.silent_violation = bool(st.lambda2 < self.params.eps and believed)

    def _state(self, x: np.ndarray) -> GraphState:
        """The graph of ``x``: that of last step's sampled-data check when ``x`` is its checked
        state (:func:`~conncbf.core.sim.simulate` steps to exactly ``x + dt·u``), else computed."""
        st = None
        if self._next:
            st = self._next.get(x.tobytes())
            if st is not None and st.x.shape != x.shape:
                st = None
            self._next.clear()
        return st if st is not None else GraphState(x, self.R, self.sigma, self._k_hi)

    def _obstacle_state(self, x: np.ndarray) -> ObstacleState | None:
        """The obstacle geometry of ``x``: last step's check's when ``x`` is its checked state."""
        if self.obstacles is None:
            return None
        ost = self._next_obst.pop(x.tobytes(), None) if self._next_obst else None
        self._next_obst.clear()
        return ost if ost is not None else self.obstacles.state(x, self.robot_radius)

    def _band(self, st: GraphState, u_des: np.ndarray) -> float:
        """The band of eigenvalues in the connectivity condition: ``eig_band``, or with
        ``band_mode=step`` (and a known dt) ``2·dt·B(U)``: an eigenvalue farther than that from λ2
        cannot reach it within one step, when both move at most at the rate bound ``B``
        (:meth:`~conncbf.core.graph.GraphState.rate_bound`) for speeds ≤ U — ``u_max``, else
        :data:`SPEED_GUESS_MARGIN` × the larger of ``max ‖u_des,i‖`` and last step's speed."""
        p = self.params
        if p.band_mode == "fixed" or self.dt is None:
            return p.eig_band
        U = p.u_max if p.u_max is not None else SPEED_GUESS_MARGIN * max(speed(u_des), self.warm.speed)
        return 2.0 * self.dt * st.rate_bound(U)

    def _gap(self, x: np.ndarray) -> float:
        """The margin Δ the connectivity barrier keeps at the points ``x`` (0 unless
        ``robots.hold=centres``: :meth:`~conncbf.core.dynamics.Unicycle.lambda2_margin`)."""
        return self.dynamics.lambda2_margin(x, self.R, self.sigma) if self._margined else 0.0

    def _connectivity(
        self, st: GraphState, u_des: np.ndarray, est: Estimate | None = None, gap: float = 0.0,
        team: TeamRitz | None = None,
    ) -> tuple[list[Constraints], list[ConeBlock]]:
        """The connectivity rows or cone of the global kind (none for the other kinds). With an
        estimate (a decentralized estimator), :meth:`_estimated_rows`: with one estimated vector
        its row (``crossing`` is then ``none`` in effect), with two iterates the team's Ritz pair
        of their span (``team``) as an eigenspace. ``gap``: the margin Δ of :meth:`_gap`, each
        eigenvalue's barrier is ``λ_k − Δ − ε`` (eq. full_constraint with ε + Δ; Δ is held fixed
        within the step, the sampled-data check evaluates it at the next state)."""
        if self.kind != "global":
            return [], []
        p = self.params
        if p.mode == "per_robot":
            # the robots' own beliefs of the λ2 row (an estimator), each with its own barrier
            # value; with the eigen-solve itself (no estimator) the centralized condition below,
            # which the per-robot QPs split (per_robot module)
            self._beliefs = est is not None and not est.exact
            if self._beliefs:
                assert est is not None
                return [belief_rows(st, replace(est, lambda2=self._barrier_lambdas(est)), p)], []
        elif est is not None:
            return self._estimated_rows(st, u_des, est, team)
        band = self._band(st, u_des)
        if p.crossing == "lmi":
            ks = st.band(band, p.eig_max)
            if len(ks) > 1:
                return [], [lmi_block(st.coefficients(ks), np.maximum(st.vals[ks], 0.0) - gap, p)]
        ks = [1] if p.crossing == "none" else st.band(band, p.eig_max, clip=True)
        rows = spectral_constraints(np.maximum(st.vals[ks], 0.0) - gap, st.gradients(ks), p.eps, p.alpha, p.gain)
        return [rows], []

    # -- the QP of one state ----------------------------------------------------------------------
    def _rows_qp(
        self,
        gen: RowGenerator,
        u_des: np.ndarray,
        blocks: list[Constraints],
        cones: list[ConeBlock],
        mu: _Tightening,
        relax: bool,
    ) -> QPResult:
        """eq. (qp) at this state with the tightening ``mu``: every candidate pair in one QP
        (``filter.solver=active_set``, :meth:`_solve_with_candidates`) or constraint generation
        (:meth:`_solve_lazily`). ``relax=False``: an infeasible QP comes back not found."""
        if mu.any():
            if mu.conn:
                blocks = [Constraints(b.kind, b.rows, b.cols, b.vals, b.b + mu.conn, b.h, b.n_vars, b.pairs)
                          if b.kind == "connectivity" else b for b in blocks]
                cones = [c.tightened(mu.conn) for c in cones]
            gen.pair_mu = mu.pairs
            base = gen.base_local
            if base is not None and mu.local.any():
                gen.local = replace(base, b=base.b + mu.local)
            ob = gen.base_obstacle
            if ob is not None and mu.obst.any():
                gen.obstacle = replace(ob, b=ob.b + mu.obst)
        else:
            gen.local = gen.base_local
            gen.obstacle = gen.base_obstacle
            gen.pair_mu = {}
        if self.params.mode == "per_robot":
            res = solve_per_robot(gen, u_des, blocks, cones, self._beliefs, self.params, self.warm.u, relax)
            if res.found:
                self.warm.solved(res)
            return res
        if all(c.cone == "soc" for c in cones) and self._attempt_active_set():
            return self._solve_with_candidates(gen, u_des, blocks, cones, relax)
        return self._solve_lazily(gen, u_des, blocks, cones, relax)

    def _attempt_active_set(self) -> bool:
        p = self.params
        if STRATEGIES[p.solver].candidates and p.u_max is None and self.warm.ready and self.backoff.ready():
            return True
        self.backoff.tick()
        return False

    def _solve_with_candidates(
        self, gen: RowGenerator, u_des: np.ndarray, blocks: list[Constraints], cones: list[ConeBlock], relax: bool
    ) -> QPResult:
        """``filter.solver=active_set``: every pair closer than ``d*(U)`` is a row, in one QP.

        Rows outside the working set cost the active-set method one residual evaluation, not a
        factorisation, so instead of constraint generation it gets all local rows and all
        candidate pairs (implicit :class:`~conncbf.core.cbf.PairRows`) for a guessed bound ``U`` on
        the speeds (:data:`SPEED_GUESS_MARGIN` × the larger of ``max ‖u_des,i‖`` and last step's
        ``max ‖u_i‖``). If the solution is faster than ``U`` the guess grows and the QP is solved
        again; otherwise every pair left out is beyond ``d*(U)`` and cannot be violated, so ``u``
        is the optimum over all pairs. When the active-set method does not certify its answer, the
        step goes to constraint generation and :class:`~conncbf.core.control.backoff.Backoff`
        schedules the next attempt.
        """
        fixed: list[Constraints | PairRows] = [*blocks, *([gen.local] if gen.local is not None else []),
                                               *([gen.obstacle] if gen.obstacle is not None else []),
                                               *([gen.limit] if gen.limit is not None else [])]
        n_conn = sum(blk.m for blk in blocks)
        warm_rows = self.warm.fixed_rows(n_conn, gen.local.m if gen.local is not None else 0)
        res, cand = self._guess_speed_bound(gen, u_des, fixed, warm_rows, cones)
        if not res.found:
            self.backoff.failure()
            return self._solve_lazily(gen, u_des, blocks, cones, relax)
        self.backoff.success()
        self.warm.remember(res, cand, None, None)
        return res

    def _guess_speed_bound(
        self, gen: RowGenerator, u_des: np.ndarray, fixed: list, warm_rows: np.ndarray, cones: list[ConeBlock]
    ) -> tuple[QPResult, np.ndarray]:
        """Solve with the candidate pairs of a growing speed bound until the solution respects it.

        The first guess is :data:`SPEED_GUESS_MARGIN` × the larger of ``max ‖u_des,i‖`` and last
        step's ``max ‖u_i‖``, warm-started from last step's binding rows and the candidate rows last
        step's input violates at this state; a solution faster than its guess sets the next guess
        to :data:`SPEED_GUESS_GROWTH` × its speed, and the next solve starts from its binding rows (the
        candidates of a larger bound include the previous ones). When :data:`MAX_SPEED_GUESSES`
        guesses all fall short the result is not found (the caller generates rows instead)."""
        N = u_des.shape[0]
        n_fixed = sum(blk.m for blk in fixed)
        last = self.warm.pairs[:, 0] * N + self.warm.pairs[:, 1]
        hint = self.warm.u if self.warm.u is not None and self.warm.u.shape == u_des.shape else None
        U = SPEED_GUESS_MARGIN * max(speed(u_des), self.warm.speed)
        cand = np.zeros((0, 2), dtype=np.intp)
        res = None
        for _ in range(MAX_SPEED_GUESSES):
            extra: list = []
            was = np.zeros(0, dtype=np.intp)
            if gen.with_collision:
                cand = gen.candidates(U, sort=False)
                rows = gen.pair_rows(cand)
                extra = [rows]
                if last.size:
                    was = np.flatnonzero(np.isin(cand[:, 0] * N + cand[:, 1], last, kind="table"))
                if hint is not None:
                    bad = below(rows.residual(hint), rows.b, VIOLATION_RTOL).nonzero()[0]
                    was = np.union1d(was, bad)
                    hint = None
            res = self._solve(
                u_des, fixed + extra, cones, np.concatenate([warm_rows, n_fixed + was]),
                backends=STRATEGIES[self.params.solver].candidates,
            )
            if not res.found or not gen.with_collision or speed(res.u) <= U:
                return res, cand
            U = SPEED_GUESS_GROWTH * speed(res.u)
            warm_rows = res.binding("connectivity")
            if gen.local is not None:
                warm_rows = np.concatenate([warm_rows, res.binding("local")])
            if gen.obstacle is not None:
                warm_rows = np.concatenate([warm_rows, res.binding("obstacle")])
            hit = cand[res.binding("collision") - res.offset("collision")]
            last = hit[:, 0] * N + hit[:, 1]
        # every guess fell short: a pair beyond the last d*(U) may be violated, nothing certified
        assert res is not None
        return replace(res, found=False, status=QPStatus.FAILED, message="speed-bound guesses ran out"), cand

    def _solve_lazily(
        self,
        gen: RowGenerator,
        u_des: np.ndarray,
        blocks: list[Constraints],
        cones: list[ConeBlock],
        relax: bool = True,
    ) -> QPResult:
        """Constraint generation over collision pairs and local edges (exact, see
        :mod:`conncbf.core.control.rows`): start from last step's binding rows, add the violated
        ones after each solve, stop when none is violated. The cone blocks (eigenspace LMI) are in
        every solve; the residual checks use each solve's u. Limit rows (unicycles) are generated
        the same way: every one is evaluated on each solution."""
        active, loc, obs = gen.start(u_des, self.warm)
        limited = gen.limit is not None
        lim = gen.limit_start(u_des, self.warm) if limited else _NO_INDICES
        seen: set[tuple[int, int]] = {(int(a), int(b)) for a, b in active.tolist()}
        for _ in range(MAX_GENERATION_ROUNDS):
            rows = blocks + gen.blocks(active, loc, obs)
            res = self._solve(u_des, rows + gen.limit_blocks(lim) if limited else rows, cones, relax=relax)
            if not res.found:
                break
            new, new_loc, new_obs = gen.new_rows(res.u, seen, loc, obs)
            new_lim = gen.new_limits(res.u, lim) if limited else _NO_INDICES
            if new_lim.size:  # disjoint from lim (new_limits skips it), both ascending
                lim = np.sort(np.concatenate([lim, new_lim]))
            if not new and not new_loc.size and not new_obs.size and not new_lim.size:
                break
            seen.update(tuple(q) for q in new)
            if new:
                active = np.vstack([active.reshape(-1, 2), np.asarray(new)])
            loc = np.union1d(loc, new_loc)
            if new_obs.size:
                obs = np.union1d(obs, new_obs)
        else:  # pragma: no cover - safety net: every row that could ever bind
            p = self.params
            U = p.u_max if p.u_max is not None else 2.0 * speed(res.u)
            active = gen.candidates(U) if gen.with_collision else active
            loc = np.arange(gen.local.m) if gen.local is not None else loc
            obs = np.arange(gen.obstacle.m) if gen.obstacle is not None else obs
            lim = np.arange(gen.limit.m) if gen.limit is not None else lim
            res = self._solve(u_des, blocks + gen.blocks(active, loc, obs) + gen.limit_blocks(lim), cones, relax=relax)
        if res.found:
            self.warm.remember(res, active, loc, obs)
            if limited:
                b_lim = res.binding("limit")
                self.warm.limit = lim[b_lim - res.offset("limit")] if b_lim.size else lim[:0]
        return res

    def _solve(
        self,
        u_des: np.ndarray,
        blocks: list,
        cones: list[ConeBlock],
        warm: np.ndarray | None = None,
        relax: bool = True,
        backends: tuple[str, ...] | None = None,
    ) -> QPResult:
        """One QP by the backends of the strategy ``filter.solver``, or by ``backends`` alone."""
        p = self.params
        problem = QPProblem(
            u_des, tuple(blocks), u_max=p.u_max, policy=p.infeasible, penalty=p.slack_penalty, tol=p.tol,
            warm=self.warm.fixed if warm is None else warm, cones=tuple(cones),
        )
        res = solve_problem(problem, STRATEGIES[p.solver].backends if backends is None else backends, relax=relax)
        if res.found:
            self.warm.solved(res)
        return res

    # -- the sampled-data check -------------------------------------------------------------------
    def _check(self, st: GraphState, u: np.ndarray, h0: float, gen: RowGenerator) -> _Check:
        """The discrete CBF conditions of ``x⁺ = x + dt·u`` (:mod:`conncbf.core.discrete`): the
        connectivity margin ``h(x⁺) − (h − dt·α(h))`` of ``h = λ2 − ε`` (global kind), the local
        edges' (``h = R² − d²``, same condition) and ``d(x⁺)² − d_min²`` of the pairs closer than
        d_min at x⁺. Margins in barrier units; the smallest is the step's discrete margin."""
        p = self.params
        dt = self.dt
        assert dt is not None
        assert self._robot is not None
        # exactly the simulator's step (eq. sinint; a unicycle's arc): the next step finds this state
        move = self.dynamics.transition(self._robot, u, dt)
        x1 = move.points
        margins = [math.inf]
        conn = math.inf
        nxt = None
        if np.isfinite(x1).all():
            nxt = GraphState(x1, self.R, self.sigma, self._k_hi)
        if self.kind == "global" and self.estimator is None:
            lam1 = nxt.lambda2 - self._gap(x1) if nxt is not None else -math.inf
            conn = float(discrete_cbf_margin(lam1 - p.eps, h0, dt, p.alpha, p.gain))
            margins.append(conn)
        elif self.kind == "global" and self._est_check is not None:
            # with an estimator the robots cannot evaluate λ2 at x⁺; they evaluate their
            # barrier's estimate there (docs/design.md#decentralized-connectivity)
            held, pencil, ritz, h0_est = self._est_check
            if nxt is None:
                lam1 = -math.inf
            elif held.ndim == 2:
                # two iterates: the barrier at x moved by the change of the team's Ritz value of
                # their span at fixed iterates, whose first-order change is the row's prediction
                # (team_ritz; the min of the robots' pencils at x⁺ was biased low by their spread)
                lam1 = h0_est + p.eps + team_ritz_value(nxt, held) - ritz
            else:
                # one vector: the robots' neighbourhood quotients of v̂ on the graph of x⁺,
                # against the same at x
                lam1 = float(neighbourhood_quotients(nxt, held, pencil).min()) - self.estimate_margin
            conn = float(discrete_cbf_margin(lam1 - p.eps, h0_est, dt, p.alpha, p.gain))
            margins.append(conn)
        loc = np.zeros(0)
        if gen.base_local is not None and gen.base_local.m:
            i, j = gen.base_local.i, gen.base_local.j
            d = x1[i] - x1[j]
            loc = discrete_cbf_margin(self.R**2 - np.einsum("pk,pk->p", d, d), gen.base_local.h, dt, p.alpha, p.gain)
            margins.append(float(loc.min()))
        pairs: dict[tuple[int, int], float] = {}
        if gen.with_collision:
            close = nxt.within(p.d_min) if nxt is not None else None
            if close is not None and close.i.size:
                g = close.d2 - p.d_min**2
                margins.append(float(g.min()))
                pairs = dict(zip(zip(close.i.tolist(), close.j.tolist()), g.tolist()))
            elif nxt is None:
                margins.append(-math.inf)
        obst = _NO_MARGINS
        ost = None
        if gen.base_obstacle is not None:
            assert self.obstacles is not None
            # h(x⁺) of every obstacle row (robot-major, as the rows); only the negative ones are
            # margins (a body inside an obstacle), as for the collision pairs
            if np.isfinite(x1).all():
                ost = self.obstacles.state(x1, self.robot_radius)
                obst = ost.h.ravel()
            else:
                obst = np.full(gen.base_obstacle.m, -math.inf)
            low = float(obst.min())
            if low < 0.0:
                margins.append(low)
        return _Check(min(margins), conn, loc, pairs, nxt, obst, ost, move)

    def _verify(
        self,
        st: GraphState,
        u_des: np.ndarray,
        h0: float,
        gen: RowGenerator,
        blocks: list[Constraints],
        cones: list[ConeBlock],
        res: QPResult,
        mu: _Tightening,
    ) -> tuple[QPResult, float, int, str, float, Transition | None]:
        """Sampled-data check of ``res``: evaluate the discrete CBF conditions at ``x + dt·u``; while
        one fails, raise the failing rows' right-hand sides and solve again (at most
        :data:`MAX_DISCRETE_RETRIES` times, each tightened QP without relaxation).

        A failing row's first margin (row units) is ``½·M·dt·‖u‖²`` with ``M`` the secant
        curvature of the failed step (:func:`~conncbf.core.discrete.initial_margin`; = deficit/dt),
        after a further failure ``max(2μ, μ + deficit/dt)``. When no solve meets the conditions
        the fallback (:meth:`_fallback`) scales the last input. The tightening the accepted input
        needed is carried to the next step (:meth:`_carry`). Returns the result, the discrete
        margin, the retries, the fallback label and scale, and the motion model's step under the
        returned input."""
        dt = self.dt
        assert dt is not None
        chk = self._check(st, res.u, h0, gen)
        retries = 0
        mu = _Tightening(mu.conn, mu.local.copy(), dict(mu.pairs), mu.obst.copy())
        while chk.margin < -DISCRETE_TOL and retries < MAX_DISCRETE_RETRIES:
            u = res.u

            def grow(m: float, deficit: float, u: np.ndarray = u) -> float:
                first = initial_margin(secant_curvature(deficit, u, dt), u, dt) if np.any(u) else deficit / dt
                return first if m == 0.0 else max(2.0 * m, m + first)

            if chk.conn < -DISCRETE_TOL:
                mu.conn = grow(mu.conn, -chk.conn)
            for k in np.flatnonzero(chk.local < -DISCRETE_TOL):
                mu.local[k] = grow(float(mu.local[k]), float(-chk.local[k]))
            for q, g in chk.pairs.items():
                if g < -DISCRETE_TOL:
                    mu.pairs[q] = grow(mu.pairs.get(q, 0.0), -g)
            for k in np.flatnonzero(chk.obst < -DISCRETE_TOL):
                mu.obst[k] = grow(float(mu.obst[k]), float(-chk.obst[k]))
            new = self._rows_qp(gen, u_des, blocks, cones, mu, relax=False)
            retries += 1
            if not new.found:
                break  # the tightened QP is infeasible: the fallback, not the slack
            res = new
            chk = self._check(st, res.u, h0, gen)
        fb, scale = "", 1.0
        if chk.margin < -DISCRETE_TOL:
            res, chk, fb, scale = self._fallback(st, h0, gen, res, chk)
        else:
            self._carry(res, chk, mu, dt)
        if chk.state is not None:
            self._next[chk.state.x.tobytes()] = chk.state
            if chk.obst_state is not None:
                self._next_obst[chk.state.x.tobytes()] = chk.obst_state
        self._moved = chk.move
        return res, chk.margin, retries, fb, scale, chk.move

    def _fallback(
        self, st: GraphState, h0: float, gen: RowGenerator, res: QPResult, chk: _Check
    ) -> tuple[QPResult, _Check, str, float]:
        """The largest ``s ∈ [0, 1)`` whose step ``x + dt·s·u`` meets every discrete condition
        (to :data:`FALLBACK_WIDTH`), or ``u = 0`` (``x⁺ = x``: every barrier keeps its value,
        which meets each condition at a state of the safe set). The result is relabelled
        ``scaled`` / ``held`` with its scale. At a state outside the safe set (``u = 0`` fails
        too) the QP's input stays.

        The search keeps a bracket ``[lo, hi]``: ``lo`` passes (``f = margin + DISCRETE_TOL ≥
        0``), ``hi`` fails (s = 1: the QP's input). Its next point is where the chord through the
        two ends meets ``f = 0`` (regula falsi, with the Illinois rule: the end kept twice in a row
        has its ``f`` halved, so both ends converge), kept half the final width from either end
        (a root at an end is then closed in on by the next check); the midpoint instead when an
        end's margin is not finite (a next state that is not), and as every third point when the
        bracket has not halved since. At most :data:`FALLBACK_STEPS` checks (twice a bisection's),
        typically far fewer on these smooth margins (λ2 and d² at ``x + dt·s·u``: 4420 → 1464
        checks in a power run at N = 10, ``benchmarks/README.md``). The input applied is always
        one that passed."""
        lo, hi = 0.0, 1.0
        u = np.zeros_like(res.u)
        best = self._check(st, u, h0, gen)
        if best.margin < -DISCRETE_TOL:
            # x itself is outside the safe set (some barrier < 0): no input meets the conditions
            # here, and holding still would not bring the team back; the QP's input (which asks
            # every barrier to grow, e.g. λ2 from D \ C) is applied and its margin recorded
            return res, chk, "", 1.0
        f_lo, f_hi = best.margin + DISCRETE_TOL, chk.margin + DISCRETE_TOL
        kept, width = 0, 1.0  # kept: +k the lower end moved k times in a row, −k the upper end
        for n in range(FALLBACK_STEPS):
            if hi - lo <= FALLBACK_WIDTH:
                break
            mid = 0.5 * (lo + hi)
            s = mid
            halved = n % 3 != 2 or hi - lo <= 0.5 * width  # else this point bisects
            if halved and math.isfinite(f_lo) and math.isfinite(f_hi) and f_lo > f_hi:
                chord = lo + (hi - lo) * f_lo / (f_lo - f_hi)
                # at least half the final width from either end (the bracket is wider than
                # that): a root at an end is then closed in on by the next check
                s = min(max(chord, lo + 0.5 * FALLBACK_WIDTH), hi - 0.5 * FALLBACK_WIDTH)
            if n % 3 == 2:
                width = hi - lo
            c = self._check(st, s * res.u, h0, gen)
            f = c.margin + DISCRETE_TOL
            if f >= 0.0:
                lo, f_lo, best, u = s, f, c, s * res.u
                kept = kept + 1 if kept > 0 else 1
                if kept >= 2:
                    f_hi *= 0.5
            else:
                hi, f_hi = s, f
                kept = kept - 1 if kept < 0 else -1
                if kept <= -2:
                    f_lo *= 0.5
        fb = "scaled" if lo > 0.0 else "held"
        self._carried = self._carried.cleared()
        self.warm.u = u
        out = replace(res, u=u, status=QPStatus.SCALED if lo > 0.0 else QPStatus.HELD, found=True,
                      message=f"sampled-data fallback: {fb} s={lo:.6g} (QP input margin {chk.margin:.3g})")
        return out, best, fb, lo

    def _carry(self, res: QPResult, chk: _Check, mu: _Tightening, dt: float) -> None:
        """Carry the tightening the accepted input needed to the next step's first solve:
        ``CARRY_FACTOR·max(0, μ − m/dt)`` per row, with ``m`` its discrete margin at the accepted
        input (the row's rate ``μ`` minus the slack it left is what it needed)."""
        c = CARRY_FACTOR
        conn = c * max(0.0, mu.conn - chk.conn / dt) if mu.conn and math.isfinite(chk.conn) else 0.0
        loc = mu.local
        if loc.size and loc.any():
            loc = c * np.maximum(0.0, loc - chk.local / dt)
        pairs = {}
        for q, m in mu.pairs.items():
            g = chk.pairs.get(q)
            if g is not None and (need := m - g / dt) > 0.0:
                pairs[q] = c * need
        obst = mu.obst
        if obst.size and obst.any():
            obst = np.where(obst > 0.0, c * np.maximum(0.0, obst - chk.obst / dt), 0.0)
        self._carried = _Tightening(conn, loc, pairs, obst)


def lmi_block(C: np.ndarray, lambdas: np.ndarray, p: FilterParams, cone: str | None = None) -> ConeBlock:
    """``M(u) = Σ C u + diag(α(λ_j − ε)) ⪰ 0`` (C of shape (m, m, N·n), m ≥ 2) as a cone block:
    m = 2 the exact second-order cone ``(M11 + M22, M11 − M22, 2 M12) ∈ SOC(3)``
    (:func:`~conncbf.core.eigenspace.soc_rows`), m ≥ 3 (or ``cone="psd"``) Clarabel's PSD triangle
    (:func:`~conncbf.core.eigenspace.psd_triangle_rows`)."""
    lambdas = np.asarray(lambdas, dtype=float)
    m = lambdas.size
    d = np.atleast_1d(np.asarray(class_k(lambdas - p.eps, p.alpha, p.gain), dtype=float))
    if m == 2 and cone != "psd":
        A, b = soc_rows(C, lambdas, p.eps, p.alpha, p.gain)
        return ConeBlock("connectivity", -A, b, "soc", 3, np.array([2.0, 0.0, 0.0]), C, d)
    A, b = psd_triangle_rows(C, lambdas, p.eps, p.alpha, p.gain)
    r, c = svec_index(m)
    return ConeBlock("connectivity", -A, b, "psd", m, (r == c).astype(float), C, d)
