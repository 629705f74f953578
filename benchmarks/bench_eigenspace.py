"""Per-call cost of the eigenspace (crossing) LMI versus today's diagonal band rows (docs/design.md#eigenvalue-crossings).

Both methods start from the same eigen-decomposition (``V``, ``Λ_V``; its cost is printed
separately, it is common to both) and solve ``min ½‖u − u_des‖²`` with Clarabel:

``band_rows``  one row per eigenvector, ``∂λ_k/∂x · u ≥ −α(λ_k − ε)`` (``graph.gradient_from_pairs``
               + a NonnegativeConeT(m) problem, as ``filter.eig_band`` builds them today);
``lmi_soc``    ``eigenspace_coefficients`` + the filter's ``lmi_block`` (SOC(3), m = 2 only) by Clarabel;
``lmi_psd``    ``eigenspace_coefficients`` + ``lmi_block(cone="psd")`` by Clarabel;
``band_dense`` / ``lmi_dense``  the same two problems as the filter's ``filter.solver=auto``
               strategy solves them (``QPProblem`` + ``solve_problem(..., ("dense", "clarabel"))``: the exact
               dense backend, Clarabel when it does not certify; the LMI as
               ``safety_filter.lmi_block`` builds it, SOC for m = 2, PSD triangle for m ≥ 3).

Scenarios: ``conn`` (connectivity only) and ``conn+coll`` (plus the collision row of every in-range pair,
``2(x_i − x_j)ᵀ(u_i − u_j) ≥ −(d_ij² − d_min²)``, as a dense block: the shape of the full QP).
States: N = 4 the square of docs/design.md#eigenvalue-crossings (R = 4, side 3, λ2 = λ3), N = 40 a jittered grid; u_des
alternates between a push that makes the connectivity condition bind and plain noise.

Run: ``.venv/bin/python -m benchmarks.bench_eigenspace [--reps 300]``. Prints min, median and p90
µs per call, the ratios of min and median to ``band_rows`` and the mean Clarabel iterations. On a
shared machine the minimum is the robust statistic (other processes only ever add time).
"""

from __future__ import annotations

import argparse
import time

import clarabel
import numpy as np
import scipy.sparse as sp

from conncbf.core.cbf import Constraints
from conncbf.core.control import FilterParams
from conncbf.core.control.safety_filter import lmi_block
from conncbf.core.eigenspace import eigenspace_basis, eigenspace_coefficients
from conncbf.core.graph import default_sigma, gradient_from_pairs, pairs_within
from conncbf.core.layouts import grid
from conncbf.core.qp import QPProblem, solve_problem

R = 4.0
EPS = 0.1
D_MIN = 1.0


def _settings() -> clarabel.DefaultSettings:
    s = clarabel.DefaultSettings()
    s.verbose = False
    s.tol_gap_abs = s.tol_gap_rel = s.tol_feas = 1e-10
    return s


def band_rows(x, u_des, lams, V, extra, sig):
    p = pairs_within(x, R, sort=False)
    G = gradient_from_pairs(x, p, V, R, sig).reshape(V.shape[1], -1)
    b = -(lams - EPS)
    A, rhs = [sp.csc_matrix(-G)], [-b]
    if extra is not None:
        A.insert(0, sp.csc_matrix(-extra[0]))
        rhs.insert(0, -extra[1])
    A_ = sp.vstack(A, format="csc")
    rhs_ = np.concatenate(rhs)
    P = sp.identity(u_des.size, format="csc")
    sol = clarabel.DefaultSolver(P, -u_des, A_, rhs_, [clarabel.NonnegativeConeT(rhs_.size)], _settings()).solve()
    return int(sol.iterations)


def lmi(x, u_des, lams, V, extra, sig, cone):
    """The filter's cone block (``lmi_block``, SOC(3) or PSD triangle) by Clarabel alone."""
    C = eigenspace_coefficients(x, R, sig, V)
    block = lmi_block(C, lams, FilterParams(eps=EPS), cone=cone)
    blocks = (_block(extra[0], extra[1], "collision"),) if extra is not None else ()
    return solve_problem(QPProblem(_shape(u_des), blocks, cones=(block,)), ("clarabel",)).iterations


def _block(G: np.ndarray, b: np.ndarray, kind: str) -> Constraints:
    r, c = np.nonzero(G)
    return Constraints(kind, r, c, G[r, c], b, b.copy(), G.shape[1])


def _shape(ud: np.ndarray) -> np.ndarray:
    return ud.reshape(-1, 2)


def band_dense(x, u_des, lams, V, extra, sig):
    p = pairs_within(x, R, sort=False)
    G = gradient_from_pairs(x, p, V, R, sig).reshape(V.shape[1], -1)
    blocks = [_block(G, -(lams - EPS), "connectivity")]
    if extra is not None:
        blocks.append(_block(extra[0], extra[1], "collision"))
    return solve_problem(QPProblem(_shape(u_des), tuple(blocks)), ("dense", "clarabel")).iterations


def lmi_dense(x, u_des, lams, V, extra, sig):
    C = eigenspace_coefficients(x, R, sig, V)
    cone = lmi_block(C, lams, FilterParams(eps=EPS))
    blocks = (_block(extra[0], extra[1], "collision"),) if extra is not None else ()
    return solve_problem(QPProblem(_shape(u_des), blocks, cones=(cone,)), ("dense", "clarabel")).iterations


def collision_rows(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Collision rows of every in-range pair (d ≤ R), dense, as the filter's candidate set."""
    N, n = x.shape
    p = pairs_within(x, R)
    i, j = p.i, p.j
    G = np.zeros((i.size, N * n))
    diff = x[i] - x[j]
    for c in range(n):
        G[np.arange(i.size), i * n + c] = 2 * diff[:, c]
        G[np.arange(i.size), j * n + c] = -2 * diff[:, c]
    return G, -(np.einsum("pc,pc->p", diff, diff) - D_MIN**2)


def state(N: int) -> np.ndarray:
    if N == 4:
        return np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 3.0], [0.0, 3.0]])
    return grid(N, spacing=2.0, jitter=0.3, seed=0)


METHODS = {
    "band_rows": lambda x, ud, lams, V, e, sig: band_rows(x, ud, lams, V, e, sig),
    "lmi_soc": lambda x, ud, lams, V, e, sig: lmi(x, ud, lams, V, e, sig, "soc"),
    "lmi_psd": lambda x, ud, lams, V, e, sig: lmi(x, ud, lams, V, e, sig, "psd"),
    "band_dense": band_dense,
    "lmi_dense": lmi_dense,
}


def run_case(x, lams, V, extra, sig, inputs, names) -> dict[str, tuple[np.ndarray, float]]:
    """Per-call wall time (µs) and mean iterations of each method (Clarabel's; for the dense
    strategy its solves); the ``*_dense`` ratios are to ``band_dense``. The order rotates
    from input to input so that machine noise hits every method alike."""
    for k in names:  # warm-up
        METHODS[k](x, inputs[0], lams, V, extra, sig)
    out: dict[str, list[float]] = {k: [] for k in names}
    its: dict[str, list[int]] = {k: [] for k in names}
    for r, ud in enumerate(inputs):
        for k in names[r % len(names):] + names[: r % len(names)]:
            t = time.perf_counter()
            its[k].append(METHODS[k](x, ud, lams, V, extra, sig))
            out[k].append(time.perf_counter() - t)
    return {k: (np.array(v) * 1e6, float(np.mean(its[k]))) for k, v in out.items()}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.bench_eigenspace", description=__doc__.split("\n")[0])
    ap.add_argument("--reps", type=int, default=300, help="calls per method and case")
    ap.add_argument("--sizes", type=int, nargs="+", default=[4, 40])
    a = ap.parse_args(argv)
    if a.reps < 1 or any(n < 4 for n in a.sizes):
        print("error: --reps must be >= 1 and every size >= 4")
        return 2
    sig = default_sigma(R)
    print(f"{'N':>3} {'m':>2} {'scenario':<10} {'method':<10} {'min_us':>7} {'median_us':>10} {'p90_us':>8} "
          f"{'ratio_min':>9} {'ratio_med':>9} {'iters':>6}")
    for N in a.sizes:
        x = state(N)
        t = time.perf_counter()
        for _ in range(50):
            E = eigenspace_basis(x, R, sig, band=np.inf, k_max=4)
        t_eig = (time.perf_counter() - t) / 50 * 1e6
        print(f"{N:>3}  eigen-decomposition (common to all methods): {t_eig:.0f} us")
        rng = np.random.default_rng(N)
        for m in (2, 3) if N > 4 else (2,):
            lams, V = E.lambdas[:m], E.V[:, :m]
            C = eigenspace_coefficients(x, R, sig, V)
            push = -np.einsum("jjk->k", C)
            push /= np.linalg.norm(push)
            inputs = [(3.0 * push if k % 2 == 0 else 0.0) + rng.normal(size=x.size) for k in range(a.reps)]
            names = ["band_rows", "lmi_soc", "lmi_psd"] if m == 2 else ["band_rows", "lmi_psd"]
            names += ["band_dense", "lmi_dense"]
            for scen in ("conn", "conn+coll"):
                extra = collision_rows(x) if scen == "conn+coll" else None
                times = run_case(x, lams, V, extra, sig, inputs, names)
                for k, (tt, it) in times.items():
                    base = times["band_dense" if k.endswith("_dense") else "band_rows"][0]
                    med = np.median(tt)
                    print(f"{N:>3} {m:>2} {scen:<10} {k:<10} {tt.min():>7.0f} {med:>10.0f} {np.percentile(tt, 90):>8.0f} "
                          f"{tt.min() / base.min():>9.2f} {med / np.median(base):>9.2f} {it:>6.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
