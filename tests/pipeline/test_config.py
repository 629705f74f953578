"""The structured config: one source of defaults, one-line range errors, hash, build()."""

from __future__ import annotations

import dataclasses
import hashlib
import json
from importlib import resources

import numpy as np
import pytest
from omegaconf import OmegaConf

from conncbf import FilterParams
from conncbf.errors import ConnCBFError, ParameterError
from conncbf.pipeline.build import build
from conncbf.pipeline.config import compose, compose_many, config_hash, recorded_config, science_dict

#: The CLI defaults of the filter group (conf/filter/default.yaml at 0c2711e, plus crossing and
#: discrete, docs/design.md#eigenvalue-crossings and #sampled-data-check, and solver, docs/design.md#solvers), written out.
CLI_FILTER_DEFAULTS = {
    "eps": 0.1, "gain": 1.0, "alpha": "linear", "d_min": 0.5, "collision_gain": None, "u_max": None,
    "infeasible": "relax", "slack_penalty": 1e6, "eig_band": 0.05, "band_mode": "fixed", "eig_max": 4, "tol": 1e-9,
    "solver": "auto", "crossing": "lmi", "discrete": "verify",  # docs/design.md: #solvers; #eigenvalue-crossings, #sampled-data-check
    "mode": "centralized",  # docs/design.md#per-robot-qps
}  # fmt: skip


def conf_file(*parts: str):
    return resources.files("conncbf.conf").joinpath(*parts)


def test_filter_group_is_filter_params():
    """The composed `filter` group has FilterParams' keys, and its defaults are FilterParams()."""
    cfg = compose()
    assert list(cfg.filter) == [f.name for f in dataclasses.fields(FilterParams)]
    assert OmegaConf.to_container(cfg.filter) == dataclasses.asdict(FilterParams())


def test_filter_defaults_are_the_documented_cli_defaults():
    """FilterParams() (the library default) is what the CLI used to default to."""
    assert OmegaConf.to_container(compose().filter) == CLI_FILTER_DEFAULTS
    assert dataclasses.asdict(FilterParams()) == CLI_FILTER_DEFAULTS


@pytest.mark.parametrize("group", ["filter/default.yaml", "sim/default.yaml", "robots/default.yaml", "output/default.yaml"])
def test_group_yaml_restates_no_default(group):
    """The defaults live in the dataclasses; the YAML files only document the keys."""
    loaded = OmegaConf.load(str(conf_file(*group.split("/"))))
    assert OmegaConf.to_container(loaded) in ({}, None)


@pytest.mark.parametrize("task", ["consensus", "coverage", "disgregative"])
def test_task_yaml_sets_only_its_name(task):
    assert OmegaConf.to_container(OmegaConf.load(str(conf_file("task", f"{task}.yaml")))) == {"name": task}


def test_other_defaults():
    cfg = compose()
    assert (cfg.sim.dt, cfg.sim.T) == (0.01, 20.0)
    assert (cfg.robots.n, cfg.robots.dim, cfg.robots.R, cfg.robots.layout) == (4, 2, 4.0, "random")
    assert cfg.task.name == "consensus" and cfg.task.gain == 1.0 and cfg.task.weighting == "weighted"
    cov = compose(["task=coverage"]).task
    assert list(cov.domain) == [0.0, 10.0, 0.0, 10.0] and cov.resolution == 100 and cov.density.base == 1.0
    assert (cfg.output.mcap, cfg.output.distances, cfg.output.flush_every, cfg.output.mcap_hz) == (True, True, 50, 20.0)


def test_overrides_reach_the_library_objects():
    spec = build(compose(["filter.eps=0.2", "filter.u_max=1.5", "filter.alpha=cubic", "sim.dt=0.02", "sim.T=3"]))
    assert isinstance(spec.params, FilterParams)
    assert (spec.params.eps, spec.params.u_max, spec.params.alpha) == (0.2, 1.5, "cubic")
    assert (spec.dt, spec.T) == (0.02, 3.0)


@pytest.mark.parametrize(
    "override, key",
    [
        ("filter.eps=-1", "filter.eps"),
        ("filter.gain=0", "filter.gain"),
        ("filter.alpha=quadratic", "filter.alpha"),
        ("filter.solver=osqp", "filter.solver"),
        ("filter.eig_max=0", "filter.eig_max"),
        ("filter.u_max=-2", "filter.u_max"),
        ("filter.infeasible=ignore", "filter.infeasible"),
        ("filter.d_min=5", "filter.d_min"),
        ("robots.R=-1", "robots.R"),
        ("robots.n=1", "robots.n"),
        ("robots.dim=4", "robots.dim"),
        ("robots.dynamics=bicycle", "robots.dynamics"),
        ("robots.v_max=1", "robots.v_max"),
        ("robots.heading=0", "robots.heading"),
        ("robots.hold=centres", "robots.hold"),  # single integrators: their points are the robots
        ("sim.dt=0", "sim.dt"),
        ("sim.T=-1", "sim.T"),
        ("output.mcap_hz=-1", "output.mcap_hz"),
        ("controller.name=centralised", "controller"),
        ("task.name=flocking", "task"),
        ("estimator.kind=gossip", "estimator.kind"),
        ("estimator.rounds=0", "estimator.rounds"),
        ("estimator.margin=-0.1", "estimator.margin"),
        ("estimator.margin_mode=guess", "estimator.margin_mode"),
        ("comm.loss=1.0", "comm.loss"),
        ("comm.delay=-1", "comm.delay"),
    ],
)
def test_bad_value_is_one_line_naming_the_key(override, key):
    with pytest.raises(ParameterError) as e:
        build(compose([override]))
    msg = str(e.value)
    assert msg.startswith(f"{key}=") and "\n" not in msg, msg


@pytest.mark.parametrize(
    "overrides, key",
    [
        (["robots.lookahead=0"], "robots.lookahead"),
        (["robots.lookahead=2"], "robots.lookahead"),  # d_min + 2l >= R
        (["robots.v_max=-1"], "robots.v_max"),
        (["robots.omega_max=0"], "robots.omega_max"),
        (["robots.wheels=roomba"], "robots.wheels"),
        (["robots.dim=3"], "robots.dim"),
        (["robots.heading=inf"], "robots.heading"),
        (["robots.hold=radios"], "robots.hold"),
        (["robots.hold=centres", "controller.name=local"], "robots.hold"),
        (["robots.hold=centres", "estimator.kind=power"], "robots.hold"),
    ],
)
def test_bad_unicycle_value_is_one_line_naming_the_key(overrides, key):
    with pytest.raises(ParameterError) as e:
        build(compose(["robots.dynamics=unicycle", *overrides]))
    msg = str(e.value)
    assert msg.startswith(f"{key}=") and "\n" not in msg, msg


def test_unicycle_start_puts_the_layout_at_the_look_ahead_points():
    """The layout's points are where the filter acts; the centres sit l behind them at the
    seeded headings (the same seed: the same headings)."""
    base = build(compose(["seed=4", "robots.n=5"]))
    uni = build(compose(["seed=4", "robots.n=5", "robots.dynamics=unicycle", "robots.v_max=0.3",
                         "robots.wheels=gritsbot"]))
    assert uni.x0.shape == (5, 3)
    th = uni.x0[:, 2]
    np.testing.assert_allclose(uni.x0[:, :2] + 0.05 * np.column_stack([np.cos(th), np.sin(th)]), base.x0,
                               atol=1e-14)
    again = build(compose(["seed=4", "robots.n=5", "robots.dynamics=unicycle"]))
    np.testing.assert_array_equal(again.x0[:, 2], th)
    fixed = build(compose(["seed=4", "robots.n=5", "robots.dynamics=unicycle", "robots.heading=1.5"]))
    np.testing.assert_array_equal(fixed.x0[:, 2], 1.5)
    assert uni.dynamics.wheels is not None and uni.dynamics.wheels.radius == 0.016


def test_type_errors_are_caught_at_compose():
    with pytest.raises(Exception, match="eig_max"):
        compose(["filter.eig_max=many"])


def test_config_hash_is_sha256_of_the_science_keys():
    cfg = compose(["seed=3", "robots.n=5"])
    d = OmegaConf.to_container(cfg, resolve=True)
    d.pop("output")
    d.pop("checks")  # pre-run check overrides (checks.force, ...) do not change the results
    # the estimator and comm groups at their defaults: the paper's filter, hashed as before they existed
    assert d.pop("estimator") == {"kind": "exact", "rounds": 20, "margin": 0.0, "margin_mode": "fixed"}
    assert d.pop("comm") == {"loss": 0.0, "delay": 0}
    blob = json.dumps(d, sort_keys=True, separators=(",", ":")).encode()
    assert config_hash(cfg) == hashlib.sha256(blob).hexdigest()[:16]
    assert "output" not in science_dict(cfg) and "checks" not in science_dict(cfg)


def test_config_hash_ignores_output_only():
    a, b, c = compose_many([["seed=1"], ["seed=1", "output.mcap=false", "output.root=elsewhere"], ["seed=2"]])
    assert config_hash(a) == config_hash(b) != config_hash(c)


def test_explicit_layout_is_used_verbatim():
    pts = [[0.0, 0.0], [2.0, 0.0], [2.0, 2.0]]
    spec = build(compose(["robots.n=3", "robots.layout=explicit", f"robots.positions={pts}"]))
    np.testing.assert_array_equal(spec.x0, np.array(pts))


def test_explicit_layout_of_the_wrong_shape():
    with pytest.raises(ConnCBFError, match=r"robots\.positions"):
        build(compose(["robots.n=4", "robots.layout=explicit", "robots.positions=[[0,0],[1,0]]"]))


def test_circle_layout_radius():
    spec = build(compose(["robots.layout=circle", "robots.radius=1.5", "robots.n=5"]))
    np.testing.assert_allclose(np.linalg.norm(spec.x0, axis=1), 1.5)


def test_coverage_needs_2d():
    with pytest.raises(ParameterError, match=r"robots\.dim"):
        build(compose(["task=coverage", "robots.dim=3"]))


@pytest.mark.parametrize("name", ["global", "local", "none", "off"])
def test_every_controller_option_composes_to_its_name(name):
    """`controller=off` once composed to the string 'False' (a bare `off` is a YAML 1.1 boolean)."""
    cfg = compose([f"controller={name}"])
    assert cfg.controller.name == name
    assert build(cfg).controller == name


@pytest.mark.parametrize(
    "controller, params, dt, needle",
    [
        ("global", FilterParams(gain=30.0), 0.05, "filter.gain × sim.dt = 1.5 > 1"),
        ("local", FilterParams(gain=30.0, d_min=0.0), 0.05, "filter.gain × sim.dt = 1.5 > 1"),
        ("global", FilterParams(collision_gain=40.0), 0.05, "filter.collision_gain × sim.dt = 2 > 1"),
        ("global", FilterParams(gain=30.0, collision_gain=40.0), 0.05,
         "filter.gain × sim.dt = 1.5, filter.collision_gain × sim.dt = 2 > 1"),
        ("none", FilterParams(gain=30.0), 0.05, "filter.gain × sim.dt = 1.5 > 1"),  # the collision rows' gain
        ("global", FilterParams(gain=30.0, discrete="off"), 0.05, "filter.discrete=off"),
        ("global", FilterParams(gain=1.0), 0.05, None),  # k·dt = 0.05
        ("global", FilterParams(gain=20.0), 0.05, None),  # k·dt = 1: the Euler target is 0, no clamp
        ("none", FilterParams(gain=30.0, d_min=0.0), 0.05, None),  # no row uses the gain
        ("global", FilterParams(collision_gain=40.0, d_min=0.0), 0.05, None),  # no collision rows
        ("off", FilterParams(gain=30.0), 0.05, None),
        ("global", FilterParams(gain=30.0, alpha="cubic"), 0.05, None),  # state-dependent rate
    ],
)
def test_config_warnings_name_each_gain_whose_k_dt_exceeds_one(controller, params, dt, needle):
    from conncbf.pipeline.build import RunSpec, config_warnings

    got = config_warnings(RunSpec(np.zeros((2, 2)), None, controller, 4.0, params, dt, 1.0))  # type: ignore[arg-type]
    if needle is None:
        assert got == []
    else:
        assert len(got) == 1 and needle in got[0] and "\n" not in got[0]
        assert ("discrete target is clamped at 0" in got[0]) == (params.discrete == "verify")


# ------------------------------------------------- random starts inside C, messages naming the key
def test_random_layout_starts_inside_C_by_default():
    """`conncbf run task=coverage seed=13` used to start at λ2(0) = 0.0082 < ε (robots.min_lambda2
    defaulted to 1e-6): its closing "min λ2" read like a CBF failure. The default is now filter.eps."""
    from conncbf.core.graph import fiedler

    for overrides in (["task=coverage", "seed=13"], ["seed=5", "robots.n=8"], ["seed=1", "filter.eps=0.3"]):
        cfg = compose(overrides)
        spec = build(cfg)
        assert cfg.robots.min_lambda2 == cfg.filter.eps
        assert fiedler(spec.x0, spec.R).lambda2 >= spec.params.eps, overrides
        np.testing.assert_array_equal(build(compose(overrides)).x0, spec.x0)  # the seed decides it
    old = build(compose(["task=coverage", "seed=13", "robots.min_lambda2=1e-6"]))
    assert 0 < fiedler(old.x0, old.R).lambda2 < old.params.eps  # what the old default drew


def test_random_layout_that_cannot_reach_min_lambda2_names_the_key():
    with pytest.raises(ParameterError) as e:
        build(compose(["robots.box=400", "seed=1"]))  # R = 4 in a 400 m box (a given box is kept): no layout
    assert str(e.value).startswith("robots.min_lambda2=") and "\n" not in str(e.value)


@pytest.mark.parametrize(
    "overrides, key",
    [
        (["seed=-1"], "seed"),
        (["robots.box=-5"], "robots.box"),
        (["robots.box=0"], "robots.box"),
        (["robots.n=2", "robots.layout=explicit", "robots.positions=[[0,0],[1]]"], "robots.positions"),
        (["robots.n=2", "robots.layout=explicit", "robots.positions=[[0,0],[1,a]]"], "robots.positions"),
        (["sim.dt=1e-300", "sim.T=1e300"], "sim.T"),  # T/dt = inf: an OverflowError in the step count before
        (["sim.dt=1e-6"], "sim.T"),
    ],
)
def test_bad_input_is_one_line_naming_its_key(overrides, key):
    with pytest.raises(ParameterError) as e:
        build(compose(overrides))
    msg = str(e.value)
    assert msg.startswith(f"{key}=") and "\n" not in msg, msg


@pytest.mark.parametrize(
    "overrides, key, avail",
    [
        (["sim.dt=0.0002", "sim.T=1000"], "sim.T", 1e9),  # 5e6 steps of 4 robots (~2 GB): the step count
        (["robots.n=20000", "robots.layout=grid", "sim.T=0.01"], "robots.n", 1e9),  # one step alone > 1 GB
        (["robots.n=3000", "robots.layout=grid", "output.distances=false", "sim.T=2"], "sim.T", 1e15),  # 200 x 2 h
        (["robots.n=10000", "robots.layout=grid", "output.distances=false", "sim.T=0.01"], "robots.n", 1e15),  # 72 h
    ],
)
def test_size_refusals_name_robots_n_or_the_step_count(monkeypatch, overrides, key, avail):
    from conncbf.pipeline import preflight

    monkeypatch.setattr(preflight, "mem_available", lambda: int(avail))  # this machine's memory, fixed
    with pytest.raises(ParameterError) as e:
        build(compose(overrides))
    msg = str(e.value)
    assert msg.startswith(f"{key}=") and "\n" not in msg and "estimated" in msg, msg


def test_unicycle_start_too_close_names_the_points_distance():
    """Points 0.55 m apart: enough for single integrators at d_min = 0.5, not for unicycles, whose
    points must be d_min + 2l = 0.6 m apart."""
    pos = "robots.positions=[[0,0],[0.55,0],[1.1,0]]"
    base = ["robots.n=3", "robots.layout=explicit", pos, "filter.d_min=0.5"]
    build(compose(base))
    with pytest.raises(ParameterError) as e:
        build(compose([*base, "robots.dynamics=unicycle"]))
    assert str(e.value).startswith("robots.positions=") and "0.6 between look-ahead points" in str(e.value)


@pytest.mark.parametrize("kind", ["power", "yang"])
def test_bound_margin_is_refused_for_an_estimator_without_a_bound(kind):
    with pytest.raises(ParameterError) as e:
        build(compose([f"estimator.kind={kind}", "estimator.margin_mode=bound"]))
    assert str(e.value).startswith("estimator.margin_mode=") and f"estimator.kind={kind}" in str(e.value)


def test_estimator_config_builds_the_filter_estimator():
    spec = build(compose(["estimator.kind=power", "estimator.rounds=7", "comm.loss=0.1", "comm.delay=2", "seed=3"]))
    flt = spec.filter()
    assert flt.estimator is not None and flt.estimator.name == "power" and flt.estimator.rounds == 7
    assert (flt.estimator.channel.loss, flt.estimator.channel.delay, flt.seed) == (0.1, 2, 3)
    assert build(compose([])).filter().estimator is None  # exact: the paper's filter


def test_estimator_and_comm_at_defaults_leave_the_hash_as_before_they_existed():
    base = compose([])
    d = science_dict(base)
    assert "estimator" not in d and "comm" not in d
    assert config_hash(compose(["estimator.kind=power"])) != config_hash(base)
    assert config_hash(compose(["estimator.kind=power", "comm.loss=0.05"])) != config_hash(compose(["estimator.kind=power"]))
    assert "estimator" in science_dict(compose(["estimator.kind=power", "estimator.rounds=5"]))


@pytest.mark.parametrize("overrides", [["paper=disgregative_10"], ["robots.n=5", "paper=coverage"]])
def test_the_python_compose_refuses_an_unknown_experiment(overrides):
    """``compose`` (the Python API) refuses ``paper=<typo>`` as the CLI does: the group is
    optional, so Hydra alone would compose the defaults (a consensus of 4 robots) silently."""
    with pytest.raises(ConnCBFError, match=r"paper=\w+: unknown experiment; available: .*disgregative_40"):
        compose(overrides)
    assert compose(["paper=disgregative_40"]).robots.n == 40



def test_keys_an_exact_run_does_not_read_are_not_its_identity():
    """estimator.kind=exact reads no message and no estimator key but kind: its comm group and
    estimator.rounds/margin/margin_mode leave the hash (and the science config) as plain exact's;
    an estimator that reads them keeps them."""
    a, b, c, p, q, r = compose_many([
        ["estimator.kind=exact"],
        ["estimator.kind=exact", "comm.loss=0.05", "estimator.rounds=7"],
        ["estimator.margin=0.02", "estimator.margin_mode=bound", "comm.delay=3", "seed=0"],
        ["estimator.kind=power"], ["estimator.kind=power", "comm.loss=0.05"], ["estimator.kind=power", "estimator.margin=0.02"],
    ])
    assert config_hash(a) == config_hash(b) == config_hash(c) == config_hash(compose([]))
    assert science_dict(b) == science_dict(a) and "comm" not in science_dict(b) and "estimator" not in science_dict(b)
    assert len({config_hash(p), config_hash(q), config_hash(r)}) == 3
    assert science_dict(q)["comm"]["loss"] == 0.05
    # the manifest records every value an exact run was given (the reports read swept values there)
    assert recorded_config(b)["comm"]["loss"] == 0.05 and recorded_config(b)["estimator"]["rounds"] == 7
    assert "comm" not in recorded_config(a) and "estimator" not in recorded_config(a)
    # not read is not unchecked: an exact run's bad value still fails its build
    with pytest.raises(ParameterError):
        build(compose(["estimator.kind=exact", "comm.loss=2"]))
