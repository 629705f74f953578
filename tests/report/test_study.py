"""The study report on a tiny real sweep (2 controllers x 2 seeds, short T), the deadlock metric
and the safety verdict on fabricated series, and the paper/study routing of build_report."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from conncbf.pipeline.config import compose
from conncbf.pipeline.metrics import deadlock_time
from conncbf.pipeline.runner import execute
from conncbf.report.build import build_report
from conncbf.report.study.runs import is_paper_set, swept_keys

FAST = ["task=disgregative", "robots.layout=disgregative_4", "sim.dt=0.05", "sim.T=0.5", "filter.d_min=1.0",
        "output.mcap=false", "output.distances=false"]


@pytest.fixture(scope="module")
def sweep(tmp_path_factory) -> Path:
    """results/sweep-t/controller=C/seed=S, as `conncbf sweep controller=global,local seed=1,2` lays it out."""
    d = tmp_path_factory.mktemp("results") / "sweep-t"
    d.mkdir()
    (d / "sweep.json").write_text(json.dumps({"overrides": [*FAST, "controller=global,local", "seed=1,2"]}))
    for c in ("global", "local"):
        for s in (1, 2):
            o = [*FAST, f"controller={c}", f"seed={s}"]
            m = execute(compose(o), d / f"controller={c}" / f"seed={s}", f"sweep-t/controller={c}/seed={s}", o)
            assert m["status"] == "completed"
    return d


def test_deadlock_time_counts_stuck_steps_team_wide():
    t = np.arange(6) * 0.1
    u = np.zeros((6, 2, 2))
    u[3:, 0, 0] = 0.5  # moving from step 3
    ud = np.full((6, 2, 2), 0.2)
    ud[1] = 0.0  # step 1: nothing asked
    # stuck: steps 0, 2 (u = 0, ||u_des|| = 0.4 > 0.1); step 5 is the last sample (never applied)
    assert deadlock_time(t, u, ud) == pytest.approx(0.2)
    assert deadlock_time(t[:1], u[:1], ud[:1]) == 0.0


def test_manifest_carries_deadlock_and_verdict(sweep):
    for mf in sweep.rglob("manifest.json"):
        s = json.loads(mf.read_text())["summary"]
        assert set(s["verdict"]) == {"h_held", "starts_in_C", "d_min_held", "clearance_held", "limits_held", "relaxed_steps",
                                    "solver_failures", "ok"}
        # the deadlock time recomputed from robots.parquet (read with pyarrow)
        rb = pq.read_table(mf.parent / "robots.parquet").sort_by([("step", "ascending"), ("robot", "ascending")])
        col = {c: rb.column(c).to_numpy() for c in ("step", "t", "ux", "uy", "ux_des", "uy_des")}
        K = len(np.unique(col["step"]))
        u = np.stack([col["ux"], col["uy"]], axis=1).reshape(K, -1)
        ud = np.stack([col["ux_des"], col["uy_des"]], axis=1).reshape(K, -1)
        tt = col["t"].reshape(K, -1)[:, 0]
        stuck = (np.linalg.norm(u, axis=1) < 1e-3) & (np.linalg.norm(ud, axis=1) > 0.1)
        assert s["deadlock_time"] == pytest.approx(float(np.sum(np.diff(tt)[stuck[:-1]])))


def test_swept_keys_come_from_the_sweep_record_and_hive_path(sweep):
    runs = [(p.parent, json.loads(p.read_text())) for p in sweep.rglob("manifest.json")]
    assert set(swept_keys(runs)) == {"controller", "seed"}


def test_study_report_groups_by_controller_with_seed_statistics(sweep, tmp_path):
    res = build_report(sweep, tmp_path / "rep", png=True)
    assert res.kind == "study" and res.study.group_keys == ["controller"]
    assert [len(v) for v in res.study.groups.values()] == [2, 2]
    rows = list(csv.DictReader((tmp_path / "rep" / "summary.csv").open()))
    # min lambda2 per run, read independently from steps.parquet with pyarrow
    per = {c: [float(np.min(pq.read_table(sweep / f"controller={c}" / f"seed={s}" / "steps.parquet")
                            .column("lambda2").to_numpy())) for s in (1, 2)] for c in ("global", "local")}
    for c in ("global", "local"):
        (r,) = [r for r in rows if r["controller"] == c and r["metric"] == "min_lambda2"]
        assert int(r["n"]) == 2
        assert float(r["mean"]) == pytest.approx(np.mean(per[c]))
        assert float(r["min"]) == pytest.approx(min(per[c])) and float(r["max"]) == pytest.approx(max(per[c]))
        assert r["ci_method"] in ("BCa", "percentile", "exact")
    pairs = list(csv.DictReader((tmp_path / "rep" / "pairs.csv").open()))
    (p,) = [p for p in pairs if p["metric"] == "min_lambda2"]
    assert (p["A"], p["B"], p["n"]) == ("global", "local", "2")
    assert float(p["mean_diff"]) == pytest.approx(np.mean(np.array(per["global"]) - np.array(per["local"])))
    rates = list(csv.DictReader((tmp_path / "rep" / "rates.csv").open()))
    assert {r["event"] for r in rates} >= {"violation", "relaxed", "disconnected", "verdict_ok"}
    assert all(r["n"] == "2" for r in rates)
    md = (tmp_path / "rep" / "summary.md").read_text()
    assert "Safety verdict per group" in md and "Paired by seed" in md and "bootstrap" in md
    tex = (tmp_path / "rep" / "figures.tex").read_text()
    for stem in ("lambda2", "min_distance", "strip"):
        assert f"\\input{{fig_study_{stem}.tex}}" in tex
        assert (tmp_path / "rep" / f"fig_study_{stem}.png").stat().st_size > 0
    with (tmp_path / "rep" / "data" / "study_lambda2_0.csv").open() as fh:
        header = next(csv.reader(fh))
    # 2 seeds per controller (< SMALL_N): each run is drawn, no interval
    assert header == ["t", "global_seed1", "global_seed2", "local_seed1", "local_seed2"]


def test_a_changed_paper_experiment_is_flagged_and_reported_as_a_study(tmp_path):
    o = ["paper=disgregative_4", "sim.T=0.3", "output.mcap=false", "output.distances=false"]
    execute(compose(o), tmp_path / "changed", "changed", o)
    only_paper, notes = is_paper_set(tmp_path)
    assert not only_paper and len(notes) == 1 and "sim.T" in notes[0] and "study" in notes[0]
    res = build_report(tmp_path, tmp_path / "rep", png=False)
    assert res.kind == "study" and any("sim.T" in n for n in res.notes)


def test_an_unmodified_paper_experiment_keeps_the_paper_report(tmp_path):
    o = ["paper=disgregative_4", "output.mcap=false"]
    execute(compose(o), tmp_path / "same", "same", o)
    assert is_paper_set(tmp_path) == (True, [])
    res = build_report(tmp_path, tmp_path / "rep", png=False)
    assert res.kind == "paper" and "disgregative_4" in res.runs_used


def test_a_mixed_set_keeps_the_paper_figure_for_unchanged_runs_only(tmp_path):
    same = ["paper=disgregative_4", "output.mcap=false"]
    changed = ["paper=disgregative_4", "sim.T=0.3", "output.mcap=false"]
    execute(compose(same), tmp_path / "runs" / "same", "same", same)
    execute(compose(changed), tmp_path / "runs" / "changed", "changed", changed)
    res = build_report(tmp_path / "runs", tmp_path / "rep", png=False)
    assert res.kind == "paper" and res.companion is not None and res.companion.out == tmp_path / "rep" / "study"
    assert res.runs_used == {"disgregative_4": str((tmp_path / "runs" / "same").resolve())}
    md = (tmp_path / "rep" / "study" / "summary.md").read_text()
    assert "1 completed runs" in md and "sim.T" in md


def test_study_command_overrides_and_unknown_study():
    from typer.testing import CliRunner

    from conncbf.cli.app import _study_overrides, app

    ov = _study_overrides("global_vs_local", ["seed=1,2", "sim.T=1"])
    assert ov[0] == "+studies=global_vs_local"
    assert "seed=1,2" in ov and "sim.T=1" in ov and not any(o.startswith("seed=range") for o in ov)
    assert {"task=consensus,disgregative,coverage", "controller=global,local,none", "robots.n=4,8,16"} <= set(ov)
    r = CliRunner().invoke(app, ["study", "nope"])
    assert r.exit_code == 2 and "global_vs_local" in r.output and "Traceback" not in r.output


# --------------------------------------------------------------- small n and the quantity's range
def _seeds(root: Path, n: int) -> Path:
    """n seeds x 2 controllers of a non-paper experiment, hive layout; λ2 is 0 for every seed but
    the last, which is far above (so a t-interval of the mean reaches below 0)."""
    from tests.report.fabricated import write_run

    for c in ("global", "local"):
        for s in range(1, n + 1):
            high = 2.0 if c == "global" else 1.0
            write_run(root, f"controller={c}/seed={s}", "probe", n=4, dt=0.05, T=2.0, seed=s, controller=c, d_min=0.5,
                      lam=(lambda t, h=high: h + 0 * t) if s == n else (lambda t: 0.0 * t))
    return root


def _header(path: Path) -> list[str]:
    with path.open() as fh:
        return next(csv.reader(fh))


def test_two_seeds_draw_each_run_and_warn(tmp_path):
    from conncbf.report.study.summary import WARN

    res = build_report(_seeds(tmp_path / "sweep", 2), tmp_path / "rep", png=True, pdf=False)
    assert res.kind == "study"
    data = tmp_path / "rep" / "data"
    assert _header(data / "study_lambda2_0.csv") == ["t", "global_seed1", "global_seed2", "local_seed1", "local_seed2"]
    tex = (tmp_path / "rep" / "fig_study_lambda2.tex").read_text()
    assert "fill between" not in tex and "global: each run (n = 2)" in tex
    assert "$\\epsilon = 0.1$" in tex  # the ε reference line
    dist = (tmp_path / "rep" / "fig_study_min_distance.tex").read_text()
    assert "$d_{min} = 0.5$" in dist
    md = (tmp_path / "rep" / "summary.md").read_text()
    assert f"{WARN} Small samples (n = 2 < 5)" in md and "0.5 at n = 2" in md
    row = next(ln for ln in md.splitlines() if ln.startswith("| global |"))
    assert f"(2 {WARN})" in row
    pair = next(ln for ln in md.splitlines() if "| global | local | min_lambda2" in ln)
    assert f"| 2 {WARN} |" in pair


def test_twenty_seeds_draw_a_band_inside_the_range(tmp_path):
    import polars as pl
    from scipy import stats as sps

    from conncbf.report.study.summary import WARN

    res = build_report(_seeds(tmp_path / "sweep", 20), tmp_path / "rep", png=True, pdf=False)
    a = pl.read_csv(tmp_path / "rep" / "data" / "study_lambda2_0.csv")
    assert a.columns == ["t", "global_mean", "global_lo", "global_hi", "local_mean", "local_lo", "local_hi"]
    # by hand: 19 zeros and one 2.0 -> mean 0.1, t-interval 0.1 -/+ t(0.975, 19) sd / sqrt(20)
    vals = np.r_[np.zeros(19), 2.0]
    half = sps.t.ppf(0.975, 19) * vals.std(ddof=1) / np.sqrt(20)
    assert 0.1 - half < 0  # the plain t-interval leaves the range of λ2 ...
    assert np.allclose(a["global_mean"], 0.1) and np.allclose(a["global_hi"], 0.1 + half)
    assert np.allclose(a["global_lo"], 0.0)  # ... the band does not
    for f in ("study_lambda2_0.csv", "study_min_distance_0.csv"):
        lo = pl.read_csv(tmp_path / "rep" / "data" / f).select(pl.col("^.*_lo$")).to_numpy()
        assert np.nanmin(lo) >= 0.0, f
    tex = (tmp_path / "rep" / "fig_study_lambda2.tex").read_text()
    assert "fill between" in tex and "global: mean, 95\\% CI (n = 20)" in tex
    md = (tmp_path / "rep" / "summary.md").read_text()
    assert WARN not in md
    assert res.study is not None and all(r["n"] == 20 for r in res.study.pairs)


@pytest.mark.latex
def test_study_figures_compile(tmp_path):
    """Bands (fill between, from the one preamble) and per-run lines compile with the paper's toolchain."""
    from conncbf.report import latex_toolchain

    if latex_toolchain() is None:
        pytest.fail("no LaTeX toolchain on PATH (texlive-latex-base texlive-pictures texlive-latex-extra latexmk)")
    res = build_report(_seeds(tmp_path / "sweep", 5), tmp_path / "rep", png=False, pdf=True)
    assert res.pdf is not None and res.pdf.read_bytes()[:5] == b"%PDF-", "\n".join(res.notes)


def test_unicycle_sweep_reports_centres_and_limits(tmp_path):
    """robots.dynamics swept like any key: summary.md gains λ2 of the centres and the limits
    exceeded, with the values of the runs' own steps tables."""
    d = tmp_path / "sweep-u"
    d.mkdir()
    base = ["task=disgregative", "robots.n=4", "seed=1", "sim.dt=0.05", "sim.T=0.5", "output.mcap=false",
            "output.distances=false", "robots.v_max=0.5"]
    (d / "sweep.json").write_text(json.dumps({"overrides": [*base, "robots.dynamics=unicycle"]}))
    o = [*base, "robots.dynamics=unicycle"]
    assert execute(compose(o), d / "robots.dynamics=unicycle", "sweep-u/robots.dynamics=unicycle", o)["status"] == "completed"
    res = build_report(d, tmp_path / "rep", pdf=False, png=False, kind="study")
    md = (res.out / "summary.md").read_text()
    assert "min_lambda2_centres [1]" in md and "limit_violations [1]" in md
    steps = pq.read_table(d / "robots.dynamics=unicycle" / "steps.parquet").to_pydict()
    row = {r["metric"]: r for r in res.study.table}
    assert row["min_lambda2_centres"]["mean"] == pytest.approx(min(steps["lambda2_centres"]), rel=1e-12)
    assert row["limit_violations"]["mean"] == sum(steps["limit_violations"]) == 0
