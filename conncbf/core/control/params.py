"""Parameters of the safety filter: the one source of their defaults and range checks.

The defaults equal the CLI's (``conf/filter/default.yaml``; a test compares them) and every key is
range-checked here, in :meth:`FilterParams.__post_init__`, and nowhere else.
"""

from __future__ import annotations

from dataclasses import dataclass

from conncbf.core.cbf import CLASS_K
from conncbf.core.qp import POLICIES, STRATEGIES
from conncbf.errors import ParameterError, check_positive

#: kinds of safety filter: global (λ2 CBF, eq. cbf), local (initial edges, Sec. VI-C),
#: none (collision rows only), off (no filter: u = u_des)
CONTROLLERS = ("global", "local", "none", "off")
#: how the global filter treats eigenvalues within ``eig_band`` of λ2 (docs/design.md#eigenvalue-crossings):
#: lmi -- the eigenspace condition Vᵀ L̇(u) V + α(Λ_V − εI) ⪰ 0 (one PSD/SOC cone; with only λ2 in
#: the band it is the paper's single row); rows -- one row per eigenvalue (its diagonal);
#: none -- the paper's QP as written, the λ2 row only
CROSSINGS = ("lmi", "rows", "none")
#: how the band of eigenvalues in the connectivity condition is chosen: fixed -- ``eig_band``;
#: step -- every eigenvalue that can reach λ2 within one step, ``λ_k − λ2 ≤ 2·dt·B(U)`` with
#: ``B(U) ≥ |λ̇_k|`` a Gershgorin bound on ‖L̇(u)‖ for speeds ≤ U (:func:`conncbf.core.graph.rate_bound`)
BAND_MODES = ("fixed", "step")
#: sampled-data check of each Euler step (docs/design.md#sampled-data-check): verify -- check x + dt·u, tighten and
#: re-solve on failure; off -- the continuous-time rows only
DISCRETE = ("verify", "off")
#: strategies of the filter's QPs (``filter.solver``): the keys of the one strategy table,
#: :data:`conncbf.core.qp.STRATEGIES` (auto -- closed form, exact dense dual, Clarabel; clarabel --
#: closed form, Clarabel; active_set -- every candidate pair as an implicit row of one QP, the
#: sparse active-set method, Clarabel)
FILTER_SOLVERS = tuple(STRATEGIES)
#: who solves the QP (docs/design.md#per-robot-qps): centralized -- one QP over the team's input
#: (eq. qp); per_robot -- each robot one QP over its own input with its share of every team row
#: (:mod:`conncbf.core.control.per_robot`)
MODES = ("centralized", "per_robot")


@dataclass(frozen=True)
class FilterParams:
    """Parameters of the safety filter (config group ``filter``)."""

    eps: float = 0.1  # connectivity threshold ε of h = λ2 − ε (paper: 0.1)
    gain: float = 1.0  # class-K gain k of α(h)
    alpha: str = "linear"  # linear: k h | cubic: k h³
    d_min: float = 0.5  # collision distance [m] of eq. (cbf_collision); 0 disables collision CBFs
    collision_gain: float | None = None  # gain of the collision CBFs (None: same as gain)
    u_max: float | None = None  # per-robot speed limit ‖u_i‖ ≤ u_max [m/s] (None: none)
    infeasible: str = "relax"  # relax | stop | raise
    slack_penalty: float = 1e6  # ρ of the relaxed connectivity rows
    tol: float = 1e-9  # Clarabel tolerances (active set: feasibility tolerance)
    eig_band: float = 0.05  # also constrain every eigenvalue within this band of λ2
    band_mode: str = "fixed"  # fixed: eig_band | step: the eigenvalues that can reach λ2 within one step
    eig_max: int = 4  # at most this many eigenvalue rows
    solver: str = "auto"  # auto | clarabel | active_set (FILTER_SOLVERS)
    crossing: str = "lmi"  # lmi: eigenspace LMI | rows: one row per eigenvalue | none: λ2 row only
    discrete: str = "verify"  # verify: check x + dt·u and tighten on failure | off
    mode: str = "centralized"  # centralized: one team QP | per_robot: one QP per robot over its own input

    def __post_init__(self) -> None:
        if self.solver not in FILTER_SOLVERS:
            raise ParameterError("filter.solver", self.solver, "must be one of " + "|".join(FILTER_SOLVERS))
        check_positive("filter.eig_band", self.eig_band, strict=False)
        if not (isinstance(self.eig_max, int) and self.eig_max >= 1):
            raise ParameterError("filter.eig_max", self.eig_max, "must be an integer >= 1")
        for key in ("eps", "gain", "slack_penalty", "tol"):
            check_positive(f"filter.{key}", getattr(self, key))
        check_positive("filter.d_min", self.d_min, strict=False)
        for key in ("collision_gain", "u_max"):
            if getattr(self, key) is not None:
                check_positive(f"filter.{key}", getattr(self, key))
        if self.alpha not in CLASS_K:
            raise ParameterError("filter.alpha", self.alpha, "must be one of " + "|".join(CLASS_K))
        if self.crossing not in CROSSINGS:
            raise ParameterError("filter.crossing", self.crossing, "must be one of " + "|".join(CROSSINGS))
        if self.band_mode not in BAND_MODES:
            raise ParameterError("filter.band_mode", self.band_mode, "must be one of " + "|".join(BAND_MODES))
        if self.discrete not in DISCRETE:
            raise ParameterError("filter.discrete", self.discrete, "must be one of " + "|".join(DISCRETE))
        if self.mode not in MODES:
            raise ParameterError("filter.mode", self.mode, "must be one of " + "|".join(MODES))
        if self.infeasible not in POLICIES:
            raise ParameterError("filter.infeasible", self.infeasible, "must be one of " + "|".join(POLICIES))

    @property
    def k_collision(self) -> float:
        """Gain of the collision CBFs."""
        return self.gain if self.collision_gain is None else self.collision_gain
