"""Go to goals beyond a wall (beyond the paper: the narrow passage its Sec. I argues from).

Robot ``i`` is driven to a target ``p_i`` with a saturated proportional law,
``u_des,i = k (p_i − x_i) · min(1, v_max / (k ‖p_i − x_i‖))``: speed ``k·‖e‖`` near the target, at
most ``v_max`` far from it. The target is the aim point ``via`` (in the gap's line, a little beyond
the wall) while the robot is short of it (its first coordinate below ``via``'s), then its goal
``g_i``. Robots off the gap's line meet the wall on the way, and the obstacle rows turn the push
into a slide along it towards the gap; a straight line to the goals instead would press robots
flat against the wall. The goals form a grid of ``spacing`` around ``goal`` (robot ``i`` at cell ``i``,
row-major, ``ceil(√N)`` columns), so a team that gets through the gap can settle without a
collision. The obstacles themselves are the world's (``world.*``), seen by the filter only: the
desired input drives straight at the goals, the filter makes it safe.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from conncbf.errors import ParameterError, check_positive


def grid_goals(N: int, n: int, centre: np.ndarray, spacing: float) -> np.ndarray:
    """``N`` goals on a centred grid of ``spacing`` (``ceil(√N)`` columns) in the first two
    coordinates; the others at ``centre``."""
    cols = math.ceil(math.sqrt(N))
    rows = math.ceil(N / cols)
    k = np.arange(N)
    g = np.tile(np.asarray(centre, dtype=float), (N, 1))
    g[:, 0] += (k // cols - (rows - 1) / 2.0) * spacing  # rows of the grid go along x (into the goal region)
    g[:, 1] += (k % cols - (cols - 1) / 2.0) * spacing
    return g


@dataclass
class Passage:
    goal: list[float] = field(default_factory=lambda: [3.0, 0.0])
    #: the passage's mouth (None: straight to the goals)
    via: list[float] | None = field(default_factory=lambda: [0.0, 0.0])
    spacing: float = 0.6
    gain: float = 1.0
    v_max: float = 1.0
    name: str = "passage"

    def __post_init__(self) -> None:
        check_positive("task.spacing", self.spacing)
        check_positive("task.gain", self.gain)
        check_positive("task.v_max", self.v_max)
        self._goals: np.ndarray | None = None

    def goals(self, N: int, n: int) -> np.ndarray:
        if len(self.goal) != n:
            raise ParameterError("task.goal", self.goal, f"must have the robots' dimension {n}")
        if self.via is not None and len(self.via) != n:
            raise ParameterError("task.via", self.via, f"must have the robots' dimension {n}")
        if self._goals is None or self._goals.shape != (N, n):
            self._goals = grid_goals(N, n, np.asarray(self.goal, dtype=float), self.spacing)
        return self._goals

    def desired(self, x: np.ndarray, t: float) -> np.ndarray:
        target = self.goals(*x.shape)
        if self.via is not None:
            via = np.asarray(self.via, dtype=float)
            before = x[:, 0] < via[0]
            target = np.where(before[:, None], via[None, :], target)
        e = target - x
        speed = self.gain * np.linalg.norm(e, axis=1, keepdims=True)
        scale = np.minimum(1.0, self.v_max / np.maximum(speed, 1e-300))
        return self.gain * e * scale

    def locational_cost(self, x: np.ndarray) -> float:
        return float("nan")
