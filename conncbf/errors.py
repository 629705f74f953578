"""Exception types of the package.

Every error a user can cause (bad parameter, bad layout, bad file) is a subclass of
:class:`ConnCBFError`, so the CLI can print it as one line and exit non-zero.
"""

from __future__ import annotations


class ConnCBFError(Exception):
    """Base class of all errors raised on purpose by conncbf."""


class ParameterError(ConnCBFError, ValueError):
    """A parameter is out of its allowed range; the message names it and the range."""

    def __init__(self, name: str, value: object, allowed: str) -> None:
        self.name = name
        self.value = value
        self.allowed = allowed
        super().__init__(f"{name}={value!r} is invalid: {allowed}")


class InfeasibleError(ConnCBFError, RuntimeError):
    """The safety-filter QP has no solution and the policy is ``raise``."""


def check_positive(name: str, value: float, *, strict: bool = True) -> float:
    """Return ``value`` as float if finite and > 0 (or >= 0 with ``strict=False``)."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ParameterError(name, value, "must be a real number") from None
    if not (v == v) or v in (float("inf"), float("-inf")):
        raise ParameterError(name, value, "must be finite")
    if strict and v <= 0:
        raise ParameterError(name, value, "must be > 0")
    if not strict and v < 0:
        raise ParameterError(name, value, "must be >= 0")
    return v
