"""The CLI in-process (Typer's CliRunner): run, bad input, catalog."""

from __future__ import annotations

import json
from pathlib import Path

import polars as pl
import pytest
from typer.testing import CliRunner

from conncbf.cli.app import app
from conncbf.pipeline.catalog import catalog, load
from tests.helpers import FAST

runner = CliRunner()


def _only_run(root: Path) -> Path:
    (m,) = list(root.rglob("manifest.json"))
    return m.parent


COMMANDS = ([], ["run"], ["sweep"], ["runs"], ["runs", "list"], ["runs", "show"], ["runs", "compare"], ["report"],
            ["reproduce"], ["study"], ["regress"])


@pytest.mark.parametrize("cmd", COMMANDS, ids=lambda c: " ".join(c) or "conncbf")
def test_help_on_every_command_as_h_and_help(cmd):
    long = runner.invoke(app, [*cmd, "--help"])
    short = runner.invoke(app, [*cmd, "-h"])
    assert long.exit_code == 0 and "Usage" in long.output
    assert short.exit_code == 0 and short.output == long.output


@pytest.mark.parametrize("args,says", [
    (["run", "--version"], "--version is an option of conncbf, not of run: conncbf --version"),
    (["sweep", "--version"], "--version is an option of conncbf, not of sweep"),
    (["run", "-p", "filter"], "-p goes with --cfg"),
    (["run", "--bogus"], "run: unknown option --bogus"),
    (["sweep", "seed=1,2", "-x"], "sweep: unknown option -x"),
    (["study", "global_vs_local", "--nope"], "study: unknown option --nope"),
])
def test_a_dash_argument_hydra_would_not_parse_is_one_line(in_tmp, args, says):
    r = runner.invoke(app, args)
    assert r.exit_code == 2 and says in r.output
    assert "Lexer" not in r.output and "Traceback" not in r.output
    assert len([ln for ln in r.output.splitlines() if ln.strip()]) == 1
    assert not (in_tmp / "results").exists()


def test_hydra_package_flag_still_goes_with_cfg():
    r = runner.invoke(app, ["run", "--cfg", "job", "-p", "filter"])
    assert r.exit_code == 0 and "eps:" in r.output


def test_run_writes_a_complete_run(in_tmp):
    r = runner.invoke(app, ["run", *FAST, "seed=3"])
    assert r.exit_code == 0, r.output
    d = _only_run(in_tmp / "results")
    m = json.loads((d / "manifest.json").read_text())
    assert m["status"] == "completed" and m["steps"] == 7
    assert m["config"]["seed"] == 3 and m["config"]["task"]["name"] == "disgregative"
    assert m["overrides"][:4] == FAST and len(m["config_hash"]) == 16
    assert m["versions"]["numpy"] and m["versions"]["python"] and m["host"]["host"]
    for f in ("steps.parquet", "robots.parquet", "distances.parquet", "run.mcap"):
        assert (d / f).exists()
    steps = pl.read_parquet(d / "steps.parquet")
    assert steps.height == 7 and steps["lambda2"].min() == pytest.approx(m["summary"]["min_lambda2"])


@pytest.mark.parametrize("group, option", [("world", "passage"), ("task", "passage"), ("controller", "local")])
def test_every_config_group_is_selectable_from_the_command_line(in_tmp, group, option):
    # a group the override planner did not know was applied as a value ("world: Invalid type
    # assigned: str is not a subclass of WorldConf"); the passage is the scenario's own command
    args = ["world=passage", "task=passage", "robots.n=4", "filter.d_min=0.3", "sim.T=0.2", "sim.dt=0.05"]
    r = runner.invoke(app, ["run", *args, f"{group}={option}"])
    assert r.exit_code == 0, r.output
    m = json.loads((_only_run(in_tmp / "results") / "manifest.json").read_text())
    assert m["status"] == "completed" and m["config"][group]["name"] == option


def test_run_per_robot_records_the_robots_qps(in_tmp):
    r = runner.invoke(app, ["run", *FAST, "filter.mode=per_robot"])
    assert r.exit_code == 0, r.output
    d = _only_run(in_tmp / "results")
    m = json.loads((d / "manifest.json").read_text())
    assert m["config"]["filter"]["mode"] == "per_robot"
    steps = pl.read_parquet(d / "steps.parquet")
    assert steps["robot_solve_max_s"].min() > 0 and steps["per_robot_infeasible"].dtype == pl.Int32
    assert m["summary"]["per_robot_infeasible"] == steps["per_robot_infeasible"].sum()
    assert m["summary"]["robot_solve_max_s_median"] == pytest.approx(steps["robot_solve_max_s"].median())


@pytest.mark.parametrize(
    "args, needle",
    [
        (["robots.n=abc"], "robots.n"),
        (["task=nope"], "task=nope: unknown option"),
        (["controller=centralised"], "controller=centralised"),
        (["filter.eps=-1"], "filter.eps"),
        (["filter.d_min=9", "robots.R=4"], "filter.d_min"),
        (["sim.dt=0"], "sim.dt"),
        (["robots.n=1"], "robots.n"),
        (["filter.infeasible=ignore"], "filter.infeasible"),
        (["filter.mode=decentralised"], "filter.mode"),
        (["robots.bogus=1"], "robots.bogus"),
        (["robots.layout=consensus_9"], "robots.n"),
        (["robots.dynamics=bicycle"], "robots.dynamics"),
        (["robots.dynamics=unicycle", "robots.v_max=-1"], "robots.v_max"),
        (["robots.dynamics=unicycle", "robots.wheels=roomba"], "robots.wheels"),
        (["robots.wheels=gritsbot"], "robots.wheels"),
        (["task=coverage", "robots.dim=3"], "robots.dim"),
        (["world=passage", "task=passage", "filter.d_min=0.3", "world.gap=0.2"], "world.gap"),
        (["world=passage", "task=passage", "task.goal=[10,0]", "task.via=[5,0]", "world.discs=[[10.0,0.0,1.0]]"],
         "task.goal"),
        (["estimator.kind=power", "estimator.margin_mode=bound"], "estimator.margin_mode"),
        (["comm.loss=2"], "comm.loss"),
        (["==="], ""),
    ],
)
def test_bad_input_is_one_line_and_nonzero(in_tmp, args, needle):
    r = runner.invoke(app, ["run", *args])
    assert r.exit_code == 2
    text = r.output.strip()
    assert text.startswith("error:") and needle in text
    assert "Traceback" not in text and len(text.splitlines()) <= 2  # may wrap once
    assert not (in_tmp / "results").exists()  # nothing ran, nothing written


def test_catalog_list_filters_and_formats(in_tmp):
    for seed in (1, 2):
        assert runner.invoke(app, ["run", *FAST, f"seed={seed}"]).exit_code == 0
    assert runner.invoke(app, ["run", *FAST, "seed=1", "controller=none"]).exit_code == 0
    r = runner.invoke(app, ["runs", "list", "--where", "controller=global", "--csv"])
    assert r.exit_code == 0
    df = pl.read_csv(r.output.encode())
    assert sorted(df["seed"].to_list()) == [1, 2] and set(df["controller"]) == {"global"}
    r = runner.invoke(app, ["runs", "list", "--where", "filter.eps=0.1", "--where", "seed=1", "--json"])
    rows = [json.loads(line) for line in r.output.splitlines()]
    assert len(rows) == 2 and {x["controller"] for x in rows} == {"global", "none"}
    assert runner.invoke(app, ["runs", "list"]).exit_code == 0
    lf = load(in_tmp / "results")
    assert isinstance(lf, pl.LazyFrame)
    df = lf.collect()
    assert df.height == 3 * 7 and {"lambda2", "controller", "seed", "run"} <= set(df.columns)
    cat = catalog("results")
    a = cat.filter(pl.col("controller") == "none")["run"][0]
    b = cat.filter((pl.col("controller") == "global") & (pl.col("seed") == 1))["run"][0]
    r = runner.invoke(app, ["runs", "compare", a, b])
    assert r.exit_code == 0 and "controller.name" in r.output
    r = runner.invoke(app, ["runs", "show", a])
    assert r.exit_code == 0 and json.loads(r.output)["run_id"]


def test_catalog_bad_inputs(in_tmp):
    assert runner.invoke(app, ["runs", "list", "nowhere"]).exit_code == 2
    assert runner.invoke(app, ["runs", "show", "nowhere"]).exit_code == 2
    (in_tmp / "results" / "junk").mkdir(parents=True)
    (in_tmp / "results" / "junk" / "manifest.json").write_text("{not json")
    r = runner.invoke(app, ["runs", "list", "--csv"])
    assert r.exit_code == 0 and "corrupt" in r.output


def test_runs_list_takes_a_bare_sweep_id(in_tmp):
    """`runs list ID` finds results/ID, as `sweep --resume ID` does (catalog.find_runs)."""
    assert runner.invoke(app, ["run", *FAST, "output.root=results/sweep-x"]).exit_code == 0
    assert runner.invoke(app, ["run", *FAST, "output.root=results/other"]).exit_code == 0
    r = runner.invoke(app, ["runs", "list", "sweep-x", "--csv"])
    assert r.exit_code == 0, r.output
    df = pl.read_csv(r.output.encode())
    (run_dir,) = [p.parent for p in (in_tmp / "results" / "sweep-x").rglob("manifest.json")]
    assert df["run"].to_list() == [run_dir.name]


def test_k_dt_above_one_warns_once_before_the_run_and_the_manifest_keeps_it(in_tmp):
    r = runner.invoke(app, ["run", *FAST, "filter.gain=30"])  # k·dt = 30·0.05 = 1.5, linear α
    assert r.exit_code == 0, r.output  # runs, with the clamped discrete target
    warnings = [line for line in r.output.splitlines() if line.startswith("warning:")]
    assert len(warnings) == 1 and "filter.gain × sim.dt = 1.5 > 1" in warnings[0]
    m = json.loads((_only_run(in_tmp / "results") / "manifest.json").read_text())
    assert m["warnings"] == [warnings[0].removeprefix("warning: ")]
    r = runner.invoke(app, ["run", *FAST])
    assert r.exit_code == 0 and "warning:" not in r.output


#: starts in C (random layout redrawn until λ2(0) ≥ 0.2 > ε = 0.1) and, without the sampled-data
#: check at dt = 0.5, takes Euler steps that end below ε (7 steps, < 1 s)
LOSES = ["task=disgregative", "robots.n=4", "robots.min_lambda2=0.2", "seed=1", "sim.dt=0.5", "sim.T=3"]


def test_a_run_that_loses_the_guarantee_says_so_and_exits_0(in_tmp):
    r = runner.invoke(app, ["run", *LOSES, "filter.discrete=off"])
    assert r.exit_code == 0, r.output  # the run completed and its data are valid: exit 0, line marked
    (line,) = [x for x in r.output.splitlines() if x.startswith("completed")]
    d = _only_run(in_tmp / "results")
    steps = pl.read_parquet(d / "steps.parquet")  # the counts, again from the stored table
    assert steps["lambda2"][0] >= 0.1 and steps.height == 7  # started in C
    below = int((steps["lambda2"] < 0.1 - 1e-9).sum())
    collisions = int((steps["min_distance"] < 0.5 - 1e-9).sum())
    relaxed = int((steps["qp_status"] == "relaxed").sum())
    assert (below, collisions, relaxed) == (1, 0, 0)
    assert line.endswith("  — GUARANTEE LOST: 1 step below eps, 0 steps with a collision, 0 steps relaxed, 0 steps with a safety fallback")
    m = json.loads((d / "manifest.json").read_text())
    g = m["summary"]["guarantee"]
    assert g["lost"] and g["claims"] == ["connectivity", "collision"] and g["steps_below_eps"] == below
    assert not m["summary"]["verdict"]["h_held"]  # the same verdict, not a second one
    assert catalog(in_tmp / "results")["guarantee_lost"].to_list() == [True]


def test_a_run_that_keeps_the_guarantee_has_an_unmarked_closing_line(in_tmp):
    r = runner.invoke(app, ["run", *LOSES])  # filter.discrete=verify (default): stays in C
    assert r.exit_code == 0 and "GUARANTEE" not in r.output, r.output
    m = json.loads((_only_run(in_tmp / "results") / "manifest.json").read_text())
    assert m["summary"]["guarantee"]["lost"] is False and m["summary"]["guarantee"]["steps_below_eps"] == 0


def test_sweep_summary_counts_the_runs_that_lost_the_guarantee(in_tmp):
    r = runner.invoke(app, ["sweep", *LOSES, "filter.discrete=off,verify", "-j", "1", "--no-progress"])
    assert r.exit_code == 0, r.output  # every run completed
    (line,) = [x for x in r.output.splitlines() if "lost the guarantee" in x]
    assert line.startswith("1 of 2 runs lost the guarantee: filter.discrete=off/")
    assert line.endswith("(1 step below eps, 0 steps with a collision, 0 steps relaxed, 0 steps with a safety fallback)")
    assert "filter.discrete=verify" not in line


def test_an_estimated_run_that_loses_the_guarantee_counts_its_silent_steps(in_tmp):
    """With an estimator the closing line also says how many of the steps below ε the robots'
    barrier missed: the count of the stored table's ``silent_violation``."""
    # LOSES with start 3: at start 1 the power row (the team's Ritz pair) holds C
    loses = [a if a != "seed=1" else "seed=3" for a in LOSES]
    r = runner.invoke(app, ["run", *loses, "filter.discrete=off", "estimator.kind=power"])
    assert r.exit_code == 0, r.output
    (line,) = [x for x in r.output.splitlines() if x.startswith("completed")]
    steps = pl.read_parquet(_only_run(in_tmp / "results") / "steps.parquet")
    below = int((steps["lambda2"] < 0.1 - 1e-9).sum())
    silent = int(steps["silent_violation"].sum())
    assert below >= 1
    assert f"{below} step{'' if below == 1 else 's'} below eps, {silent} step{'' if silent == 1 else 's'} silent " \
           "(every robot's barrier said λ2 ≥ eps)" in line


def test_closing_line_parts_of_a_guarantee_record():
    import conncbf.cli.app as cli

    g = {"claims": ["connectivity", "collision"], "lost": True, "starts_in_C": False, "disconnect_time": 1.5,
         "steps_below_eps": 9, "c_violations": 2, "edge_loss_steps": None, "collision_steps": 1,
         "relaxed_steps": 3, "solver_failures": 1, "fallback": {"held": 1, "scaled": 2}}
    assert cli._losses(g) == ("2 steps with λ2 falling back below eps (start outside C), disconnected at t=1.5 s, "
                              "1 step with a collision, 3 steps relaxed, 1 step with a solver failure, "
                              "3 steps with a safety fallback (held 1, scaled 2)")
    assert cli._losses({**g, "starts_in_C": True, "silent_steps": 4, "disconnect_time": None}).startswith(
        "9 steps below eps, 4 steps silent (every robot's barrier said λ2 ≥ eps), 1 step with a collision")
    held = {**g, "lost": False}
    assert cli._fallbacks_used(held) == "  — guarantee held; 3 steps with a safety fallback (held 1, scaled 2)"
    assert cli._fallbacks_used({**held, "fallback": {}}) == cli._fallbacks_used({**held, "fallback": None}) == ""
    local = {**g, "claims": ["edges"], "steps_below_eps": None, "c_violations": None, "edge_loss_steps": 4,
             "collision_steps": None, "solver_failures": 0, "fallback": None}
    assert cli._losses(local) == "4 steps with an initial edge lost, 3 steps relaxed"


def _catalog_frame(k: int):
    from conncbf.pipeline.catalog import SCHEMA

    rows = [{c: None for c in SCHEMA} | {
        "run": f"sweep-20261218-101010-abcdef/task=coverage,controller={'global' if i % 2 else 'local'},seed={i}",
        "task": "coverage", "controller": "global" if i % 2 else "local", "n": 8, "seed": i,
        "status": ("completed", "interrupted", "failed")[i % 3], "min_lambda2": 0.1 + i / 7,
        "min_distance": 0.5 + i / 11, "final_H": 540.0 + i, "wall_s": 12.0 + i} for i in range(k)]
    return pl.DataFrame(rows, schema=SCHEMA, strict=False)


@pytest.mark.parametrize("width", [80, 100, 200])
def test_catalog_tables_never_cut_a_cell_inside_a_word(monkeypatch, width):
    import io

    from rich.console import Console

    import conncbf.cli.app as cli

    df = _catalog_frame(6)
    buf = io.StringIO()
    monkeypatch.setattr(cli, "out", Console(width=width, file=buf, color_system=None))
    cli._print_catalog(df, title="runs")
    text = buf.getvalue()
    assert max(len(line) for line in text.splitlines()) <= width
    shown, constants, dropped = cli.catalog_layout({c: [cli._fmt(v) for v in df[c].to_list()] for c in cli.SHOWN}, width)
    assert constants == {"task": "coverage", "n": "8"}  # one value in every row: said once, in the caption
    assert "task=coverage" in text and "n=8" in text
    body = [ln.split("│")[1:-1] for ln in text.splitlines() if ln.startswith("│")]
    for c in shown:
        if c == "run":
            continue
        col = [cells[shown.index(c)].strip() for cells in body]
        # every value whole, on one line (no fold, no ellipsis)
        assert [v for v in col if v] == [cli._fmt(v) for v in df[c].to_list()], c
    runs = "".join(cells[shown.index("run")].strip() for cells in body)
    assert all(r in runs for r in df["run"].to_list())  # the run path folds, but all of it is there
    if dropped:
        assert f"not shown at {width} columns: {', '.join(dropped)}" in " ".join(text.split())
    assert width < 200 or not dropped


def test_study_reports_the_sweep_it_launched(in_tmp, monkeypatch):
    """Another writer's folder appears in the root as the study's sweep ends (newer than the
    study's own): the report is still on the study's sweep."""
    import types

    import conncbf.pipeline.catalog as cat_mod
    import conncbf.report as report_mod

    seen: dict = {}
    real = cat_mod.catalog

    def someone_else_writes_then_catalog(*a, **k):
        (in_tmp / "results" / "zz-someone-else").mkdir(exist_ok=True)
        return real(*a, **k)

    def fake_report(src, output, pdf, png, **kw):
        seen["src"] = Path(src)
        return types.SimpleNamespace(notes=[], out=in_tmp / "r", pdf=None, all_passed=True, kind="study",
                                     claims=[], companion=None)

    monkeypatch.setattr(cat_mod, "catalog", someone_else_writes_then_catalog)
    monkeypatch.setattr(report_mod, "build_report", fake_report)
    r = runner.invoke(app, ["study", "global_vs_local", "task=disgregative", "controller=global", "robots.n=4",
                            "seed=1", "sim.T=0.05", "-j", "1", "--no-pdf", "--no-progress"])
    assert r.exit_code == 0, r.output
    (mine,) = [p for p in (in_tmp / "results").iterdir() if p.name.startswith("sweep-")]
    assert (in_tmp / "results" / "zz-someone-else").is_dir()
    assert seen["src"].resolve() == mine.resolve() and (mine / "sweep.json").is_file()


def test_a_long_run_shows_a_progress_bar_on_a_terminal_only(monkeypatch):
    import io

    from rich.console import Console

    import conncbf.cli.app as cli

    buf = io.StringIO()
    monkeypatch.setattr(cli, "console", Console(file=buf, force_terminal=True, width=100))
    bar = cli._RunBar()
    bar(10, 1000)  # a run that has just started: nothing yet
    assert buf.getvalue() == "" and bar.prog is None
    bar.t0 -= cli.RUN_BAR_AFTER_S + 1
    bar.last = 0.0
    bar(500, 1000)
    assert bar.prog is not None and bar.prog.tasks[0].completed == 500 and bar.prog.tasks[0].total == 1000
    bar.close()
    assert "500/1000" in buf.getvalue()
    seen = {}

    def fake_run_single(overrides, say, progress):
        seen["progress"] = progress
        raise cli.ConnCBFError("stop here")

    monkeypatch.setattr("conncbf.pipeline.sweep.run_single", fake_run_single)
    monkeypatch.setattr(cli, "console", Console(file=io.StringIO()))  # not a terminal
    runner.invoke(app, ["run", *FAST])
    assert seen["progress"] is None
