"""The task interface: a desired input ``u_des(x, t)`` (the controller the QP minimally changes)."""

from __future__ import annotations

from typing import Protocol

import numpy as np


class Task(Protocol):
    """A desired controller. ``desired`` maps positions (N, n) and time to inputs (N, n)."""

    name: str

    def desired(self, x: np.ndarray, t: float) -> np.ndarray: ...

    def locational_cost(self, x: np.ndarray) -> float:
        """eq. (locational_cost) for coverage tasks; NaN for the others."""
        ...
