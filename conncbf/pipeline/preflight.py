"""Pre-run size and time estimates: refuse a run far beyond this machine before it starts.

The per-step costs and the wall-time limit are the named settings of :data:`MACHINE`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from omegaconf import DictConfig

from conncbf.errors import ParameterError


@dataclass(frozen=True)
class Machine:
    """The constants the estimates assume about the machine."""

    #: wall time of one filtered step per N³ [s] (measured on a 2-core machine: N = 100: 0.25 s,
    #: N = 1000: ~290 s for step 0)
    step_s_filter: float = 2.5e-7
    #: wall time of λ2 alone per step per N³ [s]
    step_s_lambda: float = 1e-8
    #: refuse (unless checks.force) above this estimated wall time [h]
    max_hours: float = 24.0
    #: rows of one streamed Parquet table held in memory at a time
    rows_in_flight: int = 1_000_000


#: The settings :func:`estimate` and :func:`check_sizes` use.
MACHINE = Machine()


def mem_available() -> int | None:
    """``MemAvailable`` of /proc/meminfo in bytes (None where there is no /proc)."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        return None
    return None


def estimate(n: int, dim: int, dt: float, T: float, controller: str, distances: bool,
             distances_max_rows: int = 5_000_000, machine: Machine = MACHINE) -> tuple[float, float]:
    """Rough ``(bytes, seconds)`` of one run. Memory: the per-step arrays the simulation keeps
    (x, u, u_des as lists and then arrays, the initial edges kept, at most N(N-1)/2 per step),
    N×N work arrays, and the Parquet chunks in flight (the tables are streamed,
    :class:`~conncbf.pipeline.store.TableStream`: at most ~1e6 rows per table at a time).
    Time: the measured per-step cost of λ2 and of the filtered QP (∝ N³)."""
    K = round(T / dt) + 1
    pairs = n * (n - 1) / 2
    mem = 2 * 3 * K * n * dim * 8 + K * pairs + 20 * n * n * 8
    mem += 2 * machine.rows_in_flight * (60 + (29 if distances else 0))
    per_step = machine.step_s_lambda * n**3 + (0 if controller in ("none", "off") else machine.step_s_filter * n**3)
    return mem, K * per_step


def _gb(b: float) -> str:
    return f"{b / 1e9:.3g} GB"


def check_sizes(cfg: DictConfig) -> None:
    """Refuse a run whose estimated memory or time is far beyond this machine (one line with the
    estimate), unless ``checks.force=true``. The line names ``robots.n`` when one step of that
    team alone is beyond the machine, else ``sim.T`` (the step count ``sim.T / sim.dt``)."""
    if "checks" in cfg and bool(cfg.checks.force):
        return
    r, s = cfg.robots, cfg.sim
    n, dt, T = int(r.n), float(s.dt), float(s.T)
    distances = bool(cfg.output.distances) if "output" in cfg else True
    cap = int(cfg.output.get("distances_max_rows", 5_000_000)) if "output" in cfg else 5_000_000

    def size(horizon: float) -> tuple[float, float]:
        return estimate(n, int(r.dim), dt, horizon, str(cfg.controller.name), distances, cap)

    mem, secs = size(T)
    one_mem, one_secs = size(dt)  # the team's cost of a single step
    steps = round(T / dt)
    avail = mem_available()
    if avail is not None and mem > avail:
        key, value = ("robots.n", n) if one_mem > avail else ("sim.T", T)
        raise ParameterError(
            key, value,
            f"estimated memory {_gb(mem)} for {steps} steps (sim.T / sim.dt) of {n} robots is more than the "
            f"{_gb(avail)} available (output.distances=false, a shorter sim.T, a larger sim.dt, fewer robots "
            "or checks.force=true)",
        )
    limit = MACHINE.max_hours * 3600
    if secs > limit:
        key, value = ("robots.n", n) if one_secs > limit else ("sim.T", T)
        raise ParameterError(
            key, value,
            f"estimated wall time {secs / 3600:.3g} h for {steps} steps (sim.T / sim.dt) of {n} robots is over "
            f"{MACHINE.max_hours:g} h (fewer robots, a shorter sim.T or a larger sim.dt, or checks.force=true)",
        )
