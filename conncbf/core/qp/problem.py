"""The QP of eq. (qp) as data: :class:`QPProblem` in, :class:`QPResult` out (never ``None``).

    u* = argmin_u ½‖u − u_des‖²   s.t.   G u ≥ b   (stacked CBF row blocks, :mod:`conncbf.core.cbf`)
                                         F u + f ∈ K   (cone blocks: the eigenspace LMI, docs/design.md#eigenvalue-crossings)
                                         ‖u_i‖ ≤ u_max  (optional speed limit)

In the mould of ``qpsolvers``: a problem type, a solution type with ``found`` and a status, and
one module per backend behind :mod:`conncbf.core.qp.registry`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

from conncbf.core.cbf import Constraints, PairRows
from conncbf.errors import ParameterError

POLICIES = ("relax", "stop", "raise")
#: row kinds the ``relax`` policy may soften (connectivity and local-connectivity rows)
SOFT_KINDS = ("connectivity", "local")

Block = Constraints | PairRows

#: cones a :class:`ConeBlock` may live in (Clarabel's ``PSDTriangleConeT`` / ``SecondOrderConeT``)
CONES = ("psd", "soc")


@dataclass(frozen=True)
class ConeBlock:
    """A conic constraint ``F u + f ∈ K`` of the QP (dense ``F``, shape (k, N·n)).

    ``cone="psd"``: ``K`` is Clarabel's ``PSDTriangleConeT(size)`` (``F u + f`` is the scaled upper
    triangle of a symmetric ``size × size`` matrix, see :func:`conncbf.core.eigenspace.svec`);
    ``cone="soc"``: ``SecondOrderConeT(k)``. ``relax_dir`` is the direction ``e`` of the relaxed
    form ``F u + f + t·e ∈ K``, ``t ≥ 0`` (for the LMI ``M(u) + t I ⪰ 0``: ``e = svec(I)``, or
    ``(2, 0, 0)`` in the m = 2 second-order-cone form); a tightening ``M(u) ⪰ μ I`` is
    ``F u + f − μ·e ∈ K`` (the same ``e``). ``matrix(u)`` returns ``M(u)``
    (for residual checks: ``λ_min(M(u)) ≥ 0`` where satisfied). ``m`` is the matrix dimension
    (counted as that many constraints)."""

    kind: str
    F: np.ndarray
    f: np.ndarray
    cone: str
    size: int
    relax_dir: np.ndarray
    C: np.ndarray  # (m, m, N·n) coefficients of M(u) = Σ C u + diag(d)
    d: np.ndarray  # (m,) diagonal offset α(λ_j − ε) (minus any tightening)

    def __post_init__(self) -> None:
        if self.cone not in CONES:
            raise ParameterError("cone", self.cone, "must be one of " + "|".join(CONES))

    @property
    def m(self) -> int:
        return int(self.C.shape[0])

    def matrix(self, u: np.ndarray) -> np.ndarray:
        """``M(u)`` (m, m)."""
        m = self.C.shape[0]
        M = (self.C.reshape(m * m, -1) @ np.ravel(u)).reshape(m, m)  # = tensordot over the inputs
        return 0.5 * (M + M.T) + np.diag(self.d)

    def min_eig(self, u: np.ndarray) -> float:
        """``λ_min(M(u))``: ≥ 0 where the cone constraint holds (m = 2: ``(tr − ‖(M11 − M22,
        2 M12)‖)/2``, the smaller root of the characteristic polynomial)."""
        M = self.matrix(u)
        if M.shape[0] == 2:
            a, b, d = float(M[0, 0]), float(M[0, 1]), float(M[1, 1])
            return 0.5 * (a + d - math.hypot(a - d, 2.0 * b))
        return float(np.linalg.eigvalsh(M)[0])

    def tightened(self, mu: float) -> ConeBlock:
        """The block of ``M(u) ⪰ μ I`` (``μ ≥ 0``)."""
        # psd: f = svec(diag d), e = svec(I); soc: f = (d1 + d2, d1 − d2, 0), e = (2, 0, 0): both f − μe
        return ConeBlock(self.kind, self.F, self.f - mu * self.relax_dir, self.cone, self.size,
                         self.relax_dir, self.C, self.d - mu)


class QPStatus(StrEnum):
    """Outcome of one QP; the per-step ``qp_status`` column holds these values."""

    SOLVED = "solved"  # hard QP optimal
    CLOSED_FORM = "closed_form"  # single half-space, projected analytically
    RELAXED = "relaxed"  # hard QP infeasible, slack QP optimal
    INFEASIBLE = "infeasible"
    FAILED = "failed"  # numerical trouble, or a backend that could not certify its answer
    OFF = "off"  # no filter ran
    SCALED = "scaled"  # sampled-data fallback: the largest safe s·u of the QP's input, 0 < s < 1
    HELD = "held"  # sampled-data fallback: u = 0


#: the statuses with ``found=True`` (a tuple: membership by identity, no Python-level hashing)
FOUND: tuple[QPStatus, ...] = (QPStatus.SOLVED, QPStatus.CLOSED_FORM, QPStatus.RELAXED, QPStatus.SCALED, QPStatus.HELD)


@dataclass(frozen=True)
class StackedRows:
    """All CBF rows stacked, as COO triplets (``m`` rows over ``n_vars`` inputs)."""

    rows: np.ndarray
    cols: np.ndarray
    vals: np.ndarray
    b: np.ndarray
    spans: tuple[tuple[str, int, int], ...]  # (kind, first row, end row) of each block
    m: int
    n_vars: int

    def rows_of(self, kinds: tuple[str, ...]) -> np.ndarray:
        """Indices of the rows whose kind is in ``kinds``."""
        idx = [np.arange(lo, hi) for kind, lo, hi in self.spans if kind in kinds]
        return np.concatenate(idx) if idx else np.zeros(0, dtype=np.intp)

    def times(self, u: np.ndarray) -> np.ndarray:
        """``G u`` without building a sparse matrix (hot path)."""
        return np.bincount(self.rows, weights=self.vals * u[self.cols], minlength=self.m)


def _cat(xs: list[np.ndarray], dtype: type = float) -> np.ndarray:
    return np.concatenate(xs) if xs else np.zeros(0, dtype=dtype)


def stack(blocks: list[Constraints], n_vars: int) -> StackedRows:
    """Stack explicit row blocks into one COO matrix."""
    rows, spans, off = [], [], 0
    for blk in blocks:
        rows.append(blk.rows + off)
        spans.append((blk.kind, off, off + blk.m))
        off += blk.m
    return StackedRows(
        _cat(rows, np.intp),
        _cat([blk.cols for blk in blocks], np.intp),
        _cat([blk.vals for blk in blocks]),
        _cat([blk.b for blk in blocks]),
        tuple(spans),
        off,
        n_vars,
    )


@dataclass(frozen=True)
class QPProblem:
    """One instance of eq. (qp). ``u_des`` has shape (N, n); ``blocks`` are the CBF row blocks
    (explicit :class:`~conncbf.core.cbf.Constraints` or implicit :class:`~conncbf.core.cbf.PairRows`).

    ``policy`` says what to do when the hard QP is infeasible (``relax``: soften the rows of
    ``soft_kinds`` with a slack penalised by ``penalty·(s + ½s²)``; ``stop``; ``raise``).
    ``warm`` are row indices to warm-start the active-set backend from. ``cones`` are conic
    blocks (:class:`ConeBlock`, the eigenspace LMI); a problem with one goes to Clarabel (the
    closed form and the active-set backend do not apply), and ``relax`` softens those of
    ``soft_kinds`` by ``M(u) + tI ⪰ 0``, ``t ≥ 0``, with the rows' penalty ``ρ(t + ½t²)``.
    """

    u_des: np.ndarray
    blocks: tuple[Block, ...]
    ud: np.ndarray = field(init=False, repr=False, compare=False)  # u_des stacked robot-major (N·n,)
    u_max: float | None = None
    policy: str = "relax"
    soft_kinds: tuple[str, ...] = SOFT_KINDS
    penalty: float = 1e6
    tol: float = 1e-9
    max_iter: int = 200
    active_tol: float = 1e-6
    warm: np.ndarray | None = None
    cones: tuple[ConeBlock, ...] = ()

    def __post_init__(self) -> None:
        if self.policy not in POLICIES:
            raise ParameterError("filter.infeasible", self.policy, "must be one of relax|stop|raise")
        if self.u_max is not None and not (self.u_max > 0):
            raise ParameterError("filter.u_max", self.u_max, "must be > 0 or null")
        u = np.asarray(self.u_des, dtype=float)
        if u.ndim != 2:
            raise ParameterError("u_des", f"array of shape {u.shape}", "must have shape (N, n)")
        # frozen: set the normalised fields and the lazy caches through __dict__
        d = self.__dict__
        d["u_des"] = u
        d["blocks"] = tuple(self.blocks)
        d["cones"] = tuple(self.cones)
        d["ud"] = u.ravel()  # u_des stacked robot-major, shape (N·n,)
        d["_explicit"] = None
        d["_rows"] = None

    @property
    def shape(self) -> tuple[int, int]:
        N, n = self.u_des.shape
        return int(N), int(n)

    @property
    def m(self) -> int:
        """Number of CBF rows over all (linear) blocks."""
        return int(sum(blk.m for blk in self.blocks))

    @property
    def m_cones(self) -> int:
        """Matrix dimensions of the cone blocks, summed (each counted as that many constraints)."""
        return int(sum(c.m for c in self.cones))

    @property
    def explicit_blocks(self) -> tuple[Constraints, ...]:
        """Every block as explicit COO rows (implicit pair rows made explicit; built on first use)."""
        out = self.__dict__["_explicit"]
        if out is None:
            out = tuple(blk.explicit() if isinstance(blk, PairRows) else blk for blk in self.blocks)
            self.__dict__["_explicit"] = out
        return out

    @property
    def rows(self) -> StackedRows:
        """The explicit rows stacked into one matrix (built on first use, shared by the backends)."""
        out = self.__dict__["_rows"]
        if out is None:
            out = stack(list(self.explicit_blocks), self.ud.size)
            self.__dict__["_rows"] = out
        return out


@dataclass(frozen=True)
class Solution:
    """What a backend returns (flat ``u``); the front-end turns it into a :class:`QPResult`."""

    u: np.ndarray
    duals: np.ndarray
    status: QPStatus
    solver_status: str
    iterations: int = 0
    solve_time: float = 0.0
    slack: np.ndarray | None = None
    residual: np.ndarray | None = None  # G u − b over all rows, when the backend has it


#: no rows (read-only: shared by every result)
_NO_ROWS = np.zeros(0, dtype=np.intp)
_NO_ROWS.flags.writeable = False


@dataclass
class QPResult:
    """Outcome of one filter step, in the spirit of ``scipy.optimize.OptimizeResult`` and
    ``qpsolvers.Solution``: ``found`` is True exactly for the statuses solved, closed_form and
    relaxed. ``u`` is zeros when nothing was found (``u_des`` is never handed back as safe)."""

    u: np.ndarray
    status: QPStatus
    found: bool
    solver_status: str
    iterations: int
    solve_time: float
    n_constraints: int
    active: dict[str, np.ndarray]
    slack: float
    duals: np.ndarray
    residual: np.ndarray
    message: str = ""
    spans: tuple[tuple[str, int, int], ...] = ()  # (kind, first row, end row) per block
    cone_min_eig: float = float("nan")  # smallest λ_min(M(u)) over the cone blocks (NaN: none)
    cone_dim: int = 0  # matrix dimension of the cone blocks (0: none)
    cone_active: int = 0  # cone blocks with λ_min(M(u)) at the boundary
    backend: str = ""  # the backend that answered (closed_form | dense | active_set | clarabel | relaxed_clarabel)
    #: a result assembled from independent sub-QPs (the per-robot QPs of ``filter.mode=per_robot``):
    #: each sub-QP's wall-clock solve time [s] (None: one QP), and how many of them had an
    #: infeasible hard QP (relaxed, or not found)
    sub_solve_s: np.ndarray | None = None
    sub_infeasible: int = 0

    @property
    def success(self) -> bool:
        """Alias of :attr:`found` (the name of ``scipy.optimize.OptimizeResult``)."""
        return self.found

    @property
    def kinds(self) -> list[str]:
        """The kind of every row."""
        return [kind for kind, lo, hi in self.spans for _ in range(hi - lo)]

    def rows_of_kind(self, kind: str) -> int:
        """How many rows of ``kind`` the QP had."""
        return int(sum(hi - lo for k, lo, hi in self.spans if k == kind))

    def offset(self, kind: str) -> int:
        """First row of the (first) block of ``kind``."""
        return next(lo for k, lo, _ in self.spans if k == kind)

    def binding(self, kind: str, rtol: float = 1e-7) -> np.ndarray:
        """Rows of ``kind`` with a positive multiplier (``> rtol·max(1, max λ)``): the rows that
        shape ``u``, unlike weakly active ones (zero residual, zero multiplier) of degenerate
        steps. Used to warm-start the next step. Computed for every kind at once per ``rtol``."""
        cache: dict[float, dict[str, np.ndarray]] = self.__dict__.setdefault("_binding", {})
        by_kind = cache.get(rtol)
        if by_kind is None:
            d = self.duals
            by_kind = cache[rtol] = {}
            if d.size:
                thr = rtol * max(1.0, float(d.max()))
                for k, lo, hi in self.spans:
                    if hi > lo and hi <= d.size:
                        hit = lo + (d[lo:hi] > thr).nonzero()[0]  # 1-D: = np.flatnonzero, one C call
                        by_kind[k] = np.concatenate([by_kind[k], hit]) if k in by_kind else hit
        out = by_kind.get(kind)
        return out if out is not None else _NO_ROWS

    def holding(self, kinds: tuple[str, ...], rtol: float = 1e-7) -> str:
        """The kinds among ``kinds`` with a binding row (:meth:`binding`), ``+``-joined in that
        order (cone blocks -- the eigenspace LMI, the speed limit -- are not rows and not counted)."""
        if not kinds:
            return ""
        self.binding(kinds[0], rtol)  # fills the per-kind cache
        by_kind = self.__dict__["_binding"][rtol]
        return "+".join(k for k in kinds if k in by_kind and by_kind[k].size)

    @property
    def n_active(self) -> int:
        return int(sum(len(v) for v in self.active.values())) + self.cone_active


def make_result(
    problem: QPProblem,
    sol: Solution,
    residual: np.ndarray,
    message: str = "",
    u: np.ndarray | None = None,
    backend: str = "",
) -> QPResult:
    """Assemble the :class:`QPResult` of ``sol`` (active rows: ``|G u − b| ≤ active_tol·(1+|b|)``)."""
    spans: list[tuple[str, int, int]] = []
    active: dict[str, np.ndarray] = {}
    off = 0
    for blk in problem.blocks:
        lo, hi = off, off + blk.m
        spans.append((blk.kind, lo, hi))
        if hi == lo:
            active.setdefault(blk.kind, _NO_ROWS)
            continue
        hit = lo + (np.abs(residual[lo:hi]) <= problem.active_tol * (1.0 + np.abs(blk.b))).nonzero()[0]
        active[blk.kind] = np.concatenate([active[blk.kind], hit]) if blk.kind in active else hit
        off = hi
    slack = sol.slack if sol.slack is not None else np.zeros(0)
    uu = sol.u if u is None else u
    cmin, cact, m_cones = float("nan"), 0, 0
    for cb in problem.cones:
        e = cb.min_eig(uu)
        cmin = float(np.fmin(cmin, e))  # fmin: NaN (no block yet) loses
        cact += int(abs(e) <= problem.active_tol * (1.0 + float(np.abs(cb.d).max())))
        m_cones += cb.m
    return QPResult(
        u=uu.reshape(problem.u_des.shape),
        status=sol.status,
        found=sol.status in FOUND,
        solver_status=sol.solver_status,
        iterations=sol.iterations,
        solve_time=sol.solve_time,
        n_constraints=off + m_cones,
        active=active,
        slack=float(slack.max()) if slack.size else 0.0,
        duals=np.asarray(sol.duals),
        residual=residual,
        message=message,
        spans=tuple(spans),
        cone_min_eig=cmin,
        cone_dim=m_cones,
        cone_active=cact,
        backend=backend,
    )


def not_found(problem: QPProblem, solver_status: str, message: str) -> QPResult:
    """A :class:`QPResult` with ``found=False`` (status failed, ``u`` zeros)."""
    sol = Solution(np.zeros(problem.ud.size), np.zeros(problem.m), QPStatus.FAILED, solver_status)
    return make_result(problem, sol, np.full(problem.m, np.nan), message)  # residual unknown: no active row
