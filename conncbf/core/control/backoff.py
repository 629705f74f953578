"""Back-off scheduler of the active-set attempts.

A failed active-set attempt costs about one Clarabel step, and degenerate stretches (many more
tight rows than inputs) tend to last: after a failure the next 1, 2, 4, … 64 steps (doubling while
failures repeat) skip the attempt; a success resets the skip to 1.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class Backoff:
    """``ready()`` says whether to attempt this step; report the outcome with ``failure()`` /
    ``success()``, or call ``tick()`` on a step that did not attempt."""

    max_skip: int = 64
    skip: int = 0  # steps left before the next attempt
    next_skip: int = 1  # skip after the next failure

    def ready(self) -> bool:
        return self.skip == 0

    def tick(self) -> None:
        self.skip = max(0, self.skip - 1)

    def failure(self) -> None:
        self.skip = self.next_skip
        self.next_skip = min(self.max_skip, 2 * self.next_skip)

    def success(self) -> None:
        self.next_skip = 1

    def reset(self) -> None:
        self.skip, self.next_skip = 0, 1
