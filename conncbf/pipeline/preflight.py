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
    """The constants the estimates assume about the machine.

    Measured 2026-12-18 on this 2-core machine (under load from other jobs), filtered runs
    (``task=disgregative controller=global``, dt = 0.01, MCAP off, tables on), wall time per step
    after the run's fixed cost (~0.3 s: manifest, provenance, files): N = 4: 1.06 ms, 10: 1.23 ms,
    40: 3.55 ms, 100: ~8 ms, 150: ~15 ms, 200: ~24 ms; an older measurement of step 0 at N = 1000:
    ~290 s. Peak RSS: 171 MB at N = 4 × 201 steps, 185 MB at 2001 steps, 261 MB at N = 40 × 2001
    steps, 237 MB at N = 100 × 201 steps; ~138 MB of it is the interpreter and libraries.
    """

    #: (N, wall seconds per filtered step) as measured; interpolated in log-log, ∝ N³ beyond the last
    step_s_filter: tuple[tuple[int, float], ...] = ((4, 1.06e-3), (10, 1.23e-3), (40, 3.55e-3), (100, 8e-3),
                                                    (150, 1.5e-2), (200, 2.4e-2), (1000, 290.0))
    #: per-step cost without a filter: the filtered cost, at most this constant + λ2 (∝ N³)
    step_s_base: float = 1.0e-3
    #: wall time of λ2 alone per step per N³ [s]
    step_s_lambda: float = 1e-8
    #: fixed cost of one run [s] (manifest, provenance, merging the tables)
    run_s: float = 0.3
    #: resident memory of a run before its per-step data (interpreter, libraries, one step's state)
    rss_base: float = 175e6
    #: memory kept per step [bytes]: a constant plus this much per robot coordinate (StepRecords)
    step_bytes: float = 6e3
    step_bytes_per_coord: float = 400.0
    #: refuse (unless checks.force) above this estimated wall time [h]
    max_hours: float = 24.0
    #: rows of one streamed Parquet table held in memory at a time (at most)
    rows_in_flight: int = 1_000_000
    #: steps per streamed chunk (runner.TABLE_CHUNK_STEPS)
    chunk_steps: int = 500
    #: a run estimated above this many seconds says so before it starts
    say_above_s: float = 120.0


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


def step_seconds(n: int, controller: str, machine: Machine = MACHINE) -> float:
    """Estimated wall seconds of one step of ``n`` robots (:attr:`Machine.step_s_filter`)."""
    import itertools
    import math

    pts = machine.step_s_filter
    if n <= pts[0][0]:
        filtered = pts[0][1]
    elif n >= pts[-1][0]:
        filtered = pts[-1][1] * (n / pts[-1][0]) ** 3
    else:
        for (n0, s0), (n1, s1) in itertools.pairwise(pts):
            if n0 <= n <= n1:
                w = math.log(n / n0) / math.log(n1 / n0)
                filtered = math.exp(math.log(s0) + w * math.log(s1 / s0))
                break
    if controller in ("none", "off"):
        return min(filtered, machine.step_s_base + machine.step_s_lambda * n**3)
    return filtered


def estimate(n: int, dim: int, dt: float, T: float, controller: str, distances: bool,
             distances_max_rows: int = 5_000_000, machine: Machine = MACHINE) -> tuple[float, float]:
    """Rough ``(bytes, seconds)`` of one run on this machine (:class:`Machine`: measured).

    Memory: the interpreter and libraries, the per-step records the simulation keeps, the initial
    edges kept (N(N-1)/2 flags per step), N×N work arrays, and the Parquet chunk in flight (the
    tables are streamed, :class:`~conncbf.pipeline.store.TableStream`). Time: the run's fixed
    cost plus the measured per-step cost (:func:`step_seconds`)."""
    K = round(T / dt) + 1
    pairs = n * (n - 1) / 2
    mem = machine.rss_base + K * (machine.step_bytes + machine.step_bytes_per_coord * n * dim)
    mem += K * pairs + 20 * n * n * 8
    rows = min(min(K, machine.chunk_steps) * max(n, pairs if distances else n), machine.rows_in_flight)
    mem += rows * (60 + (29 if distances else 0))
    return mem, machine.run_s + K * step_seconds(n, controller, machine)


def run_estimate(cfg: DictConfig) -> tuple[float, float]:
    """:func:`estimate` of a composed config."""
    r, s = cfg.robots, cfg.sim
    distances = bool(cfg.output.distances) if "output" in cfg else True
    cap = int(cfg.output.get("distances_max_rows", 5_000_000)) if "output" in cfg else 5_000_000
    return estimate(int(r.n), int(r.dim), float(s.dt), float(s.T), str(cfg.controller.name), distances, cap)


def estimate_line(cfg: DictConfig) -> str | None:
    """``estimated 5.2 min and 0.31 GB for 6000 steps of 40 robots``, for a run estimated above
    :attr:`Machine.say_above_s`, else None."""
    mem, secs = run_estimate(cfg)
    if secs <= MACHINE.say_above_s:
        return None
    took = f"{secs / 60:.2g} min" if secs < 3600 else f"{secs / 3600:.3g} h"
    return f"estimated {took} and {_gb(mem)} for {round(float(cfg.sim.T) / float(cfg.sim.dt))} steps of {int(cfg.robots.n)} robots"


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

    mem, secs = run_estimate(cfg)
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
