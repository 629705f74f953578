"""A composed config -> :class:`RunSpec` (the library objects :func:`conncbf.simulate` takes),
range-checking every key first: the start layouts, the step count, the start's distances, and
the warnings a valid config runs with."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np
from omegaconf import DictConfig, OmegaConf

from conncbf.core import layouts
from conncbf.core.control import FilterParams, SafetyFilter, check_hold
from conncbf.core.dynamics import DYNAMICS, SINGLE_INTEGRATOR, Dynamics, Unicycle, make_dynamics
from conncbf.core.estimation import CommParams, EstimatorParams, make_estimator
from conncbf.core.obstacles import Obstacles
from conncbf.core.sim import MAX_STEPS, validate_setup
from conncbf.core.tasks import Task, make_task
from conncbf.errors import ParameterError, check_positive
from conncbf.pipeline.preflight import check_sizes

LAYOUTS = ("random", "grid", "circle", "explicit", *layouts.PAPER_LAYOUTS)


@dataclass
class RunSpec:
    """Everything :func:`conncbf.simulate` needs, built and range-checked from a config."""

    x0: np.ndarray
    task: Task
    controller: str
    R: float
    params: FilterParams
    dt: float
    T: float
    obstacles: Obstacles | None = None
    robot_radius: float = 0.0
    #: world=passage: a robot whose first coordinate exceeds this is through (its body past the wall)
    crossing: float | None = None
    #: the motion model; ``x0`` is its state ((N, 3) x, y, θ for a unicycle)
    dynamics: Dynamics = SINGLE_INTEGRATOR
    #: the robots' estimator and messages (``estimator``, ``comm``; kind exact: the eigen-solve)
    estimator: EstimatorParams = field(default_factory=EstimatorParams)
    comm: CommParams = field(default_factory=CommParams)
    seed: int = 0

    @property
    def positions(self) -> np.ndarray:
        """The robot centres at the start (N, n)."""
        return self.dynamics.centres(self.x0)

    def filter(self) -> SafetyFilter:
        """The run's safety filter (its kind, range, parameters, initial edges, obstacles, dynamics
        and the robots' estimator, its message losses seeded by the run's seed)."""
        e = self.estimator
        return SafetyFilter(self.controller, self.R, self.params, initial_x=self.x0, obstacles=self.obstacles,
                            robot_radius=self.robot_radius, dynamics=self.dynamics,
                            estimator=make_estimator(e, self.comm), estimate_margin=e.margin, seed=self.seed,
                            margin_mode=e.margin_mode)


#: the start headings' seed stream (``robots.heading=null``): independent of the layout's draws
HEADING_STREAM = 0x7EAD


def robot_dynamics(r: Any) -> Dynamics:
    """The motion model of the ``robots`` group (keys range-checked by :func:`make_dynamics`)."""
    if r.dynamics not in DYNAMICS:
        raise ParameterError("robots.dynamics", r.dynamics, "must be one of " + "|".join(DYNAMICS))
    if r.dynamics == "unicycle" and int(r.dim) != 2:
        raise ParameterError("robots.dim", r.dim, "robots.dynamics=unicycle needs dim = 2")
    if r.dynamics != "unicycle" and r.heading is not None:
        raise ParameterError("robots.heading", r.heading, "is used only with robots.dynamics=unicycle")
    return make_dynamics(str(r.dynamics), float(r.lookahead), r.v_max, r.omega_max, r.wheels, str(r.hold))


def start_state(points: np.ndarray, dyn: Dynamics, heading: float | None, seed: int) -> np.ndarray:
    """The robot state whose points are the layout's ``points``: for a unicycle the centres
    ``l`` behind them at ``robots.heading`` (null: uniform in [−π, π), seeded by ``seed``)."""
    if not isinstance(dyn, Unicycle):
        return points
    N = points.shape[0]
    if heading is None:
        th = np.asarray(np.random.default_rng([int(seed), HEADING_STREAM]).uniform(-math.pi, math.pi, N))
    else:
        h = float(heading)
        if not math.isfinite(h):
            raise ParameterError("robots.heading", heading, "must be finite (radians) or null")
        th = np.full(N, h)
    return Unicycle.from_points(points, th, dyn.lookahead)


WORLDS = ("open", "passage")
#: world=passage: the default wall line lies this far beyond the rightmost robot at the start [m]
PASSAGE_STANDOFF = 1.0
#: task=passage: the default goal centre lies this far beyond the wall [m]
GOAL_BEYOND = 2.5
#: task=passage: the default aim point before the wall lies this far beyond it, in the gap's line
#: (aiming at the mouth itself, the proportional law would slow to a stop short of it) [m]
VIA_BEYOND = 1.0


def world_obstacles(w: Any, x0: np.ndarray, d_min: float) -> tuple[Obstacles | None, float, tuple[float, float, float]]:
    """The world's obstacles, the robots' body radius and the passage's exit and crossing line
    (wall_x + depth, gap_y, wall_x + depth + thickness/2 + body radius; NaN without a passage)."""
    n = x0.shape[1]
    if w.name not in WORLDS:
        raise ParameterError("world", w.name, "must be one of " + "|".join(WORLDS))
    rr = float(d_min) / 2.0 if w.robot_radius is None else float(w.robot_radius)
    if not (math.isfinite(rr) and rr >= 0):
        raise ParameterError("world.robot_radius", w.robot_radius, "must be >= 0")
    walls = [list(v) for v in (w.walls or [])]
    gap_at = (math.nan, math.nan, math.nan)
    if w.name == "passage":
        if n != 2:
            raise ParameterError("world", "passage", "needs robots.dim = 2")
        gap, th, length, depth = float(w.gap), float(w.thickness), float(w.length), float(w.depth)
        for key, v in (("world.gap", gap), ("world.thickness", th), ("world.length", length)):
            if not (math.isfinite(v) and v > 0):
                raise ParameterError(key, v, "must be > 0")
        if not (math.isfinite(depth) and depth >= 0):
            raise ParameterError("world.depth", depth, "must be >= 0")
        if gap <= 2.0 * rr:
            raise ParameterError("world.gap", gap, f"must be wider than one body (2 × world.robot_radius = {2.0 * rr:g} m): "
                                 "no robot could pass")
        wx = float(x0[:, 0].max()) + PASSAGE_STANDOFF if w.wall_x is None else float(w.wall_x)
        gy = float(x0[:, 1].mean()) if w.gap_y is None else float(w.gap_y)
        e = 0.5 * gap + 0.5 * th  # the capsules' axis ends: their rounded surfaces leave `gap` free
        walls += [[wx, gy + e, wx, gy + e + length, th], [wx, gy - e, wx, gy - e - length, th]]
        if depth > 0:
            # a channel of that length beyond the gap: two walls along x from the gap's ends (the
            # capsules join the wall's at their axis ends, so the free width stays `gap` throughout)
            walls += [[wx, gy + e, wx + depth, gy + e, th], [wx, gy - e, wx + depth, gy - e, th]]
        wx += depth  # the passage's exit: targets and the crossing line are beyond it
        gap_at = (wx, gy, wx + 0.5 * th + rr)
    discs = [list(v) for v in (w.discs or [])]
    obs = Obstacles.of(discs, walls, n)
    return (obs if obs.m else None), rr, gap_at


def check_clear_start(x0: np.ndarray, obstacles: Obstacles | None, rr: float, allow: bool) -> None:
    """No robot's body starts inside an obstacle (unless ``checks.allow_collision_start=true``)."""
    if allow or obstacles is None:
        return
    c = obstacles.clearance(x0, rr)
    if c.min() < 0:
        i, m = np.unravel_index(int(np.argmin(c)), c.shape)
        raise ParameterError(
            "robots.positions", f"robot {i} {c.min():.4g} m into obstacle {m}",
            "a body starts inside an obstacle (world.*; checks.allow_collision_start=true to run anyway)",
        )



def check_clear_targets(task: Any, x0: np.ndarray, obstacles: Obstacles, rr: float) -> None:
    """No goal of the passage task, nor its aim point, puts a body inside an obstacle (the task
    would push the team into a wall it can never reach through)."""
    N, n = x0.shape
    for key, pts in (("task.goal", task.goals(N, n)), ("task.via", None if task.via is None else np.asarray([task.via], float))):
        if pts is None:
            continue
        c = obstacles.clearance(pts, rr)
        if c.min() < 0:
            i, m = np.unravel_index(int(np.argmin(c)), c.shape)
            where = f"goal {i} at {np.round(pts[i], 3).tolist()}" if key == "task.goal" else f"{np.round(pts[0], 3).tolist()}"
            raise ParameterError(key, where, f"puts a body {-c.min():.3g} m inside obstacle {m} (world.*)")


def initial_positions(r: Any, seed: int, d_min: float) -> np.ndarray:
    n, dim = int(r.n), int(r.dim)
    if n < 2:
        raise ParameterError("robots.n", n, "must be >= 2")
    if dim < 2:
        raise ParameterError("robots.dim", dim, "must be 2 or 3")
    if dim > 3:
        raise ParameterError("robots.dim", dim, "must be 2 or 3")
    if r.layout not in LAYOUTS:
        raise ParameterError("robots.layout", r.layout, "must be one of " + "|".join(LAYOUTS))
    if r.positions is not None and r.layout != "explicit":
        raise ParameterError("robots.positions", "[...]", f"is used only with robots.layout=explicit (not {r.layout})")
    if r.layout == "random":
        return layouts.random_connected(n, float(r.R), dim, r.box, d_min, seed, float(r.min_lambda2))
    if r.layout == "grid":
        return layouts.grid(n, float(r.spacing), dim, float(r.jitter), seed)
    if r.layout == "circle":
        return layouts.circle(n, float(r.radius), dim)
    if r.layout == "explicit":
        if r.positions is None:
            raise ParameterError("robots.positions", None, "layout=explicit needs a list of N points")
        try:
            x = np.asarray(OmegaConf.to_container(r.positions) if OmegaConf.is_config(r.positions) else r.positions,
                           dtype=float)
        except (TypeError, ValueError):
            raise ParameterError("robots.positions", "[...]", f"must be robots.n = {n} points of robots.dim = {dim} "
                                 "numbers each (ragged or not numbers)") from None
        if x.shape != (n, dim):
            raise ParameterError("robots.positions", f"shape {x.shape}", f"must be robots.n x robots.dim = ({n}, {dim})")
        return x
    x = layouts.named(r.layout)
    if x.shape[0] != n or x.shape[1] != dim:
        raise ParameterError("robots.n", n, f"layout {r.layout} has {x.shape[0]} robots in {x.shape[1]}-D")
    return x



def check_steps(dt: float, T: float) -> None:
    """``sim.dt <= sim.T`` and ``sim.T`` a whole number of steps (the loop runs round(T/dt) steps)."""
    if not (math.isfinite(dt) and math.isfinite(T)) or dt <= 0 or T <= 0:
        return  # the range checks of check_run name it
    if not T / dt <= MAX_STEPS:  # also T / dt = inf (e.g. sim.dt=1e-300 sim.T=1e300)
        raise ParameterError("sim.T", T, f"gives {T / dt:.3g} steps with sim.dt={dt}; at most {MAX_STEPS:.0e}")
    if dt > T:
        raise ParameterError("sim.dt", dt, f"must be <= sim.T = {T}")
    k = T / dt
    if abs(k - round(k)) > 1e-6:
        raise ParameterError("sim.T", T, f"must be a multiple of sim.dt = {dt} (T/dt = {k:.6g})")


def check_start(x0: np.ndarray, d_min: float, allow: bool, pad: float = 0.0) -> None:
    """No two robots start closer than ``filter.d_min`` (the collision distance), nor on top of each
    other, unless ``checks.allow_collision_start=true``. ``x0`` are the filter's points and
    ``d_min`` their distance: for unicycles ``filter.d_min + pad`` (``pad = 2l``)."""
    if allow or x0.shape[0] < 2:
        return
    d = float(np.sqrt(min(((x0[i + 1:] - x0[i]) ** 2).sum(axis=1).min() for i in range(x0.shape[0] - 1))))
    if d <= 0 or d < d_min:
        raise ParameterError(
            "robots.positions", f"min distance {d:.4g}",
            f"two robots start inside the collision distance filter.d_min = {d_min - pad:g}"
            + (f" (+ 2 robots.lookahead: {d_min:g} between look-ahead points) " if pad else " ")
            + "(checks.allow_collision_start=true to run anyway)",
        )


def build(cfg: DictConfig) -> RunSpec:
    """Turn a composed config into a :class:`RunSpec`, checking every range first."""
    r, f, s, t = cfg.robots, cfg.filter, cfg.sim, cfg.task
    if not int(cfg.seed) >= 0:
        raise ParameterError("seed", int(cfg.seed), "must be >= 0 (it seeds NumPy's generator)")
    if "output" in cfg and not float(cfg.output.get("mcap_hz", 0.0)) >= 0:
        raise ParameterError("output.mcap_hz", cfg.output.mcap_hz, "must be >= 0 (0: every step)")
    if "output" in cfg and not int(cfg.output.get("flush_every", 1)) > 0:
        raise ParameterError("output.flush_every", cfg.output.flush_every, "must be >= 1 (steps)")
    if not math.isfinite(float(r.R)):
        raise ParameterError("robots.R", r.R, "must be finite")
    check_steps(float(s.dt), float(s.T))
    check_positive("sim.dt", s.dt)
    check_positive("sim.T", s.T)
    dyn = robot_dynamics(r)
    # the `filter` group's schema is FilterParams' (structured_from): its __post_init__ checks
    # every filter key; the controller name is checked by validate_setup, the task by make_task
    params = FilterParams(**{fld.name: f[fld.name] for fld in fields(FilterParams)})
    estimator, comm = EstimatorParams(), CommParams()
    if "estimator" in cfg:
        estimator = EstimatorParams(**{fld.name: cfg.estimator[fld.name] for fld in fields(EstimatorParams)})
    if "comm" in cfg:
        comm = CommParams(**{fld.name: cfg.comm[fld.name] for fld in fields(CommParams)})
    check_hold(dyn, str(cfg.controller.name), estimator.kind != "exact")
    # R and d_min < R are checked again by validate_setup (for library callers); here they guard
    # the random layout, which needs both before the setup can be validated
    if not float(r.R) > 0:
        raise ParameterError("robots.R", r.R, "must be > 0")
    if params.d_min >= float(r.R):
        raise ParameterError("filter.d_min", params.d_min, f"must be < robots.R = {r.R}")
    # the points' collision distance: d_min + 2l for unicycles (the bodies keep d_min)
    d_pts = params.d_min + dyn.pad if params.d_min > 0 else 0.0
    if d_pts >= float(r.R):
        raise ParameterError("robots.lookahead", dyn.lookahead,
                             f"filter.d_min + 2 l = {d_pts:g} must be < robots.R = {r.R}")
    if int(r.n) >= 2:
        check_sizes(cfg)  # before drawing a layout: that alone can take minutes at huge N
    x0 = initial_positions(r, int(cfg.seed), d_pts)
    task_params: dict[str, Any] = {"gain": t.gain}
    if t.name == "consensus":
        task_params["weighting"] = t.weighting
    if t.name == "coverage":
        if int(r.dim) != 2:
            raise ParameterError("robots.dim", r.dim, "task=coverage needs dim = 2")
        task_params.update(
            domain=tuple(t.domain),
            resolution=int(t.resolution),
            density=OmegaConf.to_container(t.density) if OmegaConf.is_config(t.density) else t.density,
        )
    allow = bool(cfg.checks.allow_collision_start) if "checks" in cfg else False
    x0 = np.asarray(x0, dtype=float)
    no_world: tuple[None, float, tuple[float, float, float]] = (None, 0.0, (math.nan, math.nan, math.nan))
    # x0 are the points the filter acts on (a unicycle's look-ahead points): the world is placed from them
    obstacles, rr, (wx, gy, cross) = world_obstacles(cfg.world, x0, params.d_min) if "world" in cfg else no_world
    if t.name == "passage":
        if not math.isfinite(wx) and (t.goal is None or t.via is None):
            raise ParameterError("task.goal", None, "task=passage needs world=passage, or task.goal and task.via")
        goal = [wx + GOAL_BEYOND, gy] if t.goal is None else list(t.goal)
        via = [wx + VIA_BEYOND, gy] if t.via is None else list(t.via)
        task_params.update(goal=goal, via=via, spacing=float(t.spacing), v_max=float(t.v_max))
    if t.name == "coverage" and obstacles is not None:
        task_params["obstacles"] = obstacles  # Lloyd over the free space
    task = make_task(t.name, float(r.R), **task_params)
    if t.name == "passage" and obstacles is not None:
        check_clear_targets(task, x0, obstacles, rr + dyn.lookahead)
    state = start_state(x0, dyn, r.heading, int(cfg.seed))
    validate_setup(state, float(r.R), params, float(s.dt), float(s.T), cfg.controller.name, dyn)
    check_start(x0, d_pts, allow, d_pts - params.d_min)
    check_clear_start(x0, obstacles, rr + dyn.lookahead, allow)
    return RunSpec(state, task, cfg.controller.name, float(r.R), params, float(s.dt), float(s.T), obstacles, rr,
                   cross if math.isfinite(cross) else None, dyn, estimator, comm, int(cfg.seed))


def config_warnings(spec: RunSpec) -> list[str]:
    """What a valid config runs with but cannot follow exactly: at most one line (the CLI prints
    it before anything runs, the run's manifest keeps it under ``warnings``).

    With linear α and ``k·dt > 1`` for a gain the run's rows use (``filter.gain``: connectivity
    and local rows; ``filter.collision_gain``, or ``filter.gain`` when it is null: collision rows)
    one Euler step cannot follow the continuous-time rate ``−k·h``: it would take h past 0. The
    sampled-data check then holds the clamped target of :func:`conncbf.core.discrete.discrete_target`
    (h may use up its margin in one step but never changes sign); with ``filter.discrete=off``
    nothing checks the step. Cubic α is not flagged: its rate ``k·h³`` depends on the state (the
    clamp acts where ``k·dt·h² > 1``)."""
    p, dt = spec.params, spec.dt
    if p.alpha != "linear" or spec.controller == "off":
        return []
    gains: dict[str, float] = {}
    if spec.controller in ("global", "local"):
        gains["filter.gain"] = p.gain
    if p.d_min > 0:
        gains["filter.gain" if p.collision_gain is None else "filter.collision_gain"] = p.k_collision
    over = [f"{key} × sim.dt = {g * dt:.4g}" for key, g in gains.items() if g * dt > 1.0]
    if not over:
        return []
    if p.discrete == "verify":
        then = "the sampled-data check asks only that h keep its sign (the discrete target is clamped at 0)"
    else:
        then = "filter.discrete=off: nothing checks the Euler step, h may change sign"
    return [f"{', '.join(over)} > 1 with linear alpha: one Euler step cannot follow the rate -k·h; {then}"]


