"""Former home of the safety filter; it now lives in :mod:`conncbf.core.control` (re-exported here
so existing imports keep working)."""

from __future__ import annotations

from conncbf.core.control import (
    CONTROLLERS,
    ControlStep,
    FilterParams,
    FilterStep,
    SafetyController,
    SafetyFilter,
    safe_radius,
)

__all__ = ["CONTROLLERS", "ControlStep", "FilterParams", "FilterStep", "SafetyController", "SafetyFilter", "safe_radius"]
