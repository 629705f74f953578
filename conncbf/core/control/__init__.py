"""The safety filter as small units: parameters, row selection, the back-off scheduler and the
filter that composes them with the QP front-end (:mod:`conncbf.core.qp`)."""

from __future__ import annotations

from conncbf.core.control.backoff import Backoff
from conncbf.core.control.params import CONTROLLERS, FilterParams
from conncbf.core.control.rows import RowGenerator, WarmStart, safe_radius, speed
from conncbf.core.control.safety_filter import (
    FALLBACKS,
    Filter,
    FilterStep,
    SafetyFilter,
    check_filter_setup,
    check_hold,
)

__all__ = [
    "CONTROLLERS",
    "FALLBACKS",
    "Backoff",
    "Filter",
    "FilterParams",
    "FilterStep",
    "RowGenerator",
    "SafetyFilter",
    "WarmStart",
    "check_filter_setup",
    "check_hold",
    "safe_radius",
    "speed",
]
