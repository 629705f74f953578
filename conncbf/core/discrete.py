"""Sampled-data check of the CBF conditions, as pure functions.

The paper's guarantee, eq. (derivative) ``ḣ ≥ −α(h)``, is continuous-time; the simulator applies
u over a step dt by explicit Euler, eq. (sinint) ``x_{k+1} = x_k + dt·u_k``. The discrete
counterpart of eq. (derivative) is the explicit-Euler discretisation of ``ḣ = −α(h)``:

* linear α (``α(h) = k·h``):  ``h(x_{k+1}) ≥ (1 − k·dt)·h(x_k)``;
* cubic α (``α(h) = k·h³``):  ``h(x_{k+1}) ≥ h(x_k) − k·dt·h(x_k)³ = (1 − k·dt·h(x_k)²)·h(x_k)``,
  i.e. ``(h_{k+1} − h_k)/dt ≥ −k·h_k³``.

Both read ``h_{k+1} ≥ h_k − dt·α(h_k)``, with the target clamped so that it never has the
other sign than ``h_k`` (:func:`discrete_target`):

* linear α:  ``h_{k+1} ≥ max(0, 1 − k·dt)·h_k``;
* cubic α:   ``h_{k+1} ≥ max(0, 1 − k·dt·h_k²)·h_k``.

Why the clamp: forward invariance of ``C = {h ≥ 0}`` at the sampling instants needs the target to
be ≥ 0 whenever ``h_k ≥ 0``. The unclamped Euler target ``h_k − dt·α(h_k)`` is that only while
``dt·α(h_k) ≤ h_k``, i.e. ``k·dt ≤ 1`` (linear) or ``k·dt·h_k² ≤ 1`` (cubic); beyond it the target
is negative and a step may leave C with every margin ≥ 0. The continuous-time rate ``−α(h)``
cannot be followed in one step there (it would overshoot 0), so the target is 0: the step may use
all of ``h_k`` but not change its sign. Where ``k·dt ≤ 1`` (and for cubic α ``k·dt·h_k² ≤ 1``) the
clamp changes nothing. A config with ``k·dt > 1`` and linear α is run with the clamp and a warning
(:func:`conncbf.pipeline.build.config_warnings`).

Outside C (``h_k < 0``) the target is ``max(0, ·)·h_k`` as well, in ``[h_k, 0]``: h must rise by at
least the fraction ``k·dt`` (linear) of its distance to 0, and with ``k·dt ≥ 1`` the step must reach
C (``h_{k+1} ≥ 0``) -- it is never asked to overshoot into C's interior, which the unclamped target
``(1 − k·dt)·h_k > 0`` would demand.

Why the continuous row is not enough: ``h(x + dt·u) = h + dt·∇h·u + ½ dt² uᵀ∇²h u + …``. The row
``∇h·u ≥ −α(h)`` makes the first two terms meet the target; the second-order term can be
negative. For λ2 (eq. cbf) its size grows like ``1/(λ3 − λ2)`` near crossings, so no a-priori
Taylor margin is safe: evaluate the next state and tighten on failure (the filter's check,
:meth:`conncbf.core.control.safety_filter.SafetyFilter._verify`).
For the collision barrier ``h_ij = d_ij² − d_min²`` (eq. cbf_collision) the Euler step is exact
to second order, ``h(x + dt·u) = h + dt·∇h·u + dt²‖u_i − u_j‖²``, with a non-negative remainder:
a satisfied collision row with ``k·dt ≤ 1`` always satisfies the discrete condition (with
``k·dt > 1`` the row alone lets ``h(x + dt·u)`` go negative to first order: the check's
``d_ij(x_{k+1}) ≥ d_min`` then does the work). For the local
connectivity barrier ``R² − d²`` the remainder is ``−dt²‖u_i − u_j‖²``: exactly the case the
tightening covers (with the exact curvature M = 2 for the relative input).

Tightening (:func:`initial_margin`): a row ``g·u ≥ b`` is raised to
``g·u ≥ b + μ``. The curvature estimate M is the *secant* curvature of h along u measured by the
failed step itself, ``M = 2·deficit/(dt²‖u‖²)`` with ``deficit = target − h_{k+1} > 0``
(:func:`secant_curvature`; exact for a quadratic h). The Euler step falls short by the h-amount
``½·M·dt²·‖u‖²``; the row is multiplied by dt in the step, so the first margin in the row's
(rate) units is ``μ₁ = ½·M·dt·‖u‖²`` (= deficit/dt when the row was active and the target is
not clamped); after a further failure the filter raises it to ``max(2μ, μ + μ₁)``.
"""

from __future__ import annotations

import numpy as np

from conncbf.core.cbf import class_k
from conncbf.errors import check_positive

_INF = float("inf")


def discrete_target(h_now: np.ndarray | float, dt: float, alpha: str = "linear", gain: float = 1.0) -> np.ndarray:
    """``h_k − dt·α(h_k)`` clamped to the sign of ``h_k``: ``max(0, 1 − k·dt)·h_k`` (linear α) or
    ``max(0, 1 − k·dt·h_k²)·h_k`` (cubic α).

    For ``h_k ≥ 0`` the target is ≥ 0 (a step meeting it stays in C, whatever k·dt); for
    ``h_k < 0`` (outside C) it is in ``[h_k, 0]``: h must rise towards 0, and must reach it in one
    step where ``k·dt ≥ 1`` (linear). Unchanged from the plain Euler target where ``k·dt ≤ 1``
    (cubic: ``k·dt·h_k² ≤ 1``). NaN stays NaN."""
    if not (type(dt) is float and 0.0 < dt < _INF):  # a finite positive float needs no check
        check_positive("dt", dt)
    if type(h_now) is float and type(gain) is float and alpha in ("linear", "cubic") and 0.0 < gain < _INF:
        # one barrier (the connectivity one, every step): the same formula on Python floats
        t = h_now - dt * (gain * (h_now if alpha == "linear" else h_now**3))  # class_k's operations
        return np.asarray(max(t, 0.0) if h_now >= 0.0 else (min(t, 0.0) if t == t else t))
    h = np.asarray(h_now, dtype=float)
    target = h - dt * class_k(h, alpha, gain)
    # α is odd and sign-preserving, so target = h·(1 − c) with c ≥ 0: clamping the factor at 0 is
    # clamping the target at 0 on h's side (np.minimum / np.maximum keep a NaN)
    return np.where(h >= 0.0, np.maximum(target, 0.0), np.minimum(target, 0.0))


def discrete_cbf_margin(
    h_next: np.ndarray | float, h_now: np.ndarray | float, dt: float, alpha: str = "linear", gain: float = 1.0
) -> np.ndarray:
    """``h_{k+1} −`` :func:`discrete_target` ``(h_k)``: ≥ 0 where the discrete CBF condition holds (h units)."""
    return np.asarray(h_next, dtype=float) - discrete_target(h_now, dt, alpha, gain)


def secant_curvature(deficit: float, u: np.ndarray, dt: float) -> float:
    """``M = 2·deficit/(dt²‖u‖²)``: the curvature of h along u that explains the failed step's
    shortfall below its (linear) target. 0 when u = 0."""
    check_positive("dt", dt)
    uu = float(np.dot(np.ravel(u), np.ravel(u)))
    return 0.0 if uu == 0.0 else 2.0 * max(float(deficit), 0.0) / (dt * dt * uu)


def initial_margin(M: float, u: np.ndarray, dt: float) -> float:
    """First tightening of a row, in the row's (rate) units: ``½·M·dt·‖u‖²`` — the h-shortfall
    ``½·M·dt²·‖u‖²`` of one Euler step divided by dt."""
    check_positive("dt", dt)
    return 0.5 * float(M) * dt * float(np.dot(np.ravel(u), np.ravel(u)))
