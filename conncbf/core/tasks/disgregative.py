"""The disconnecting input of eq. (disgregative).

``u_des^i = k [cos(2π i/(N+1)), sin(2π i/(N+1))]ᵀ`` for robots ``i = 1..N``: every robot is pushed
in its own constant direction. In more than 2 dimensions the extra components are zero.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from conncbf.errors import ParameterError, check_positive


@dataclass
class Disgregative:
    gain: float = 1.0
    name: str = "disgregative"

    def __post_init__(self) -> None:
        check_positive("task.gain", self.gain)
        self._cache: tuple[tuple[int, int, float], np.ndarray] | None = None

    def desired(self, x: np.ndarray, t: float) -> np.ndarray:
        N, n = x.shape
        key = (N, n, self.gain)
        if self._cache is None or self._cache[0] != key:
            self._cache = (key, self._input(N, n))
        return self._cache[1].copy()  # constant in x and t: computed once per shape

    def _input(self, N: int, n: int) -> np.ndarray:
        if n < 2:
            raise ParameterError("robots.dim", n, "the disconnecting input needs dim >= 2")
        i = np.arange(1, N + 1)
        ang = 2.0 * np.pi * i / (N + 1)
        u = np.zeros((N, n))
        u[:, 0] = self.gain * np.cos(ang)
        u[:, 1] = self.gain * np.sin(ang)
        return u

    def locational_cost(self, x: np.ndarray) -> float:
        return float("nan")
