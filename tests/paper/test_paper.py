"""conncbf.paper: one experiment list, a light package import, and where `regress --update` writes."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import polars as pl
import pytest
from typer.testing import CliRunner

from conncbf import paper
from conncbf.cli.app import app
from conncbf.errors import ConnCBFError
from conncbf.paper import record
from tests.helpers import REPO

runner = CliRunner()


def test_experiments_are_the_shipped_configs():
    shipped = {p.stem for p in (REPO / "conncbf" / "experiments" / "paper").glob("*.yaml")}
    assert set(paper.EXPERIMENTS) == shipped and len(paper.EXPERIMENTS) == len(shipped)


def test_launch_order_is_the_same_set_longest_first():
    assert sorted(paper.LAUNCH_ORDER) == sorted(paper.EXPERIMENTS)
    wall = {e.name: e.wall_s for e in paper.PAPER_SET}
    w = [wall[n] for n in paper.LAUNCH_ORDER]
    assert w == sorted(w, reverse=True) and paper.LAUNCH_ORDER[0] == "disgregative_40"


def test_package_import_is_light():
    code = ("import sys, conncbf; before = set(sys.modules); import conncbf.paper, conncbf.paper.claims; "
            "new = set(sys.modules) - before; "
            "print(sorted(m for m in new if m.split('.')[0] in "
            "{'polars', 'pyarrow', 'hydra', 'omegaconf', 'matplotlib', 'clarabel', 'mcap'}))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def _fake_checkout(root: Path) -> Path:
    (root / "conncbf" / "experiments" / "paper").mkdir(parents=True)
    (root / "conncbf" / "experiments" / "paper" / "metrics.csv").write_text("experiment,metric\n")
    (root / "pyproject.toml").write_text("[project]\nname = 'conncbf'\n")
    return root / "conncbf"


def test_checkout_path_of_this_editable_install():
    assert record.checkout_metrics_path() == REPO / "conncbf" / "experiments" / "paper" / "metrics.csv"


def test_checkout_path_of_a_checkout_and_of_site_packages(tmp_path):
    pkg = _fake_checkout(tmp_path / "src")
    assert record.checkout_metrics_path(pkg) == tmp_path / "src" / "conncbf" / "experiments" / "paper" / "metrics.csv"
    site = tmp_path / "lib" / "site-packages" / "conncbf"
    (site / "experiments" / "paper").mkdir(parents=True)  # package data lives inside the package there
    (site / "experiments" / "paper" / "metrics.csv").write_text("x\n")
    with pytest.raises(ConnCBFError, match="not inside one"):
        record.checkout_metrics_path(site)


def test_regress_update_refuses_outside_a_checkout(tmp_path, monkeypatch):
    site = tmp_path / "site-packages" / "conncbf"
    site.mkdir(parents=True)
    monkeypatch.setattr(record, "package_dir", lambda: site)
    ran = []
    monkeypatch.setattr(record, "compute_metrics", lambda *a, **k: ran.append(1) or [])
    r = runner.invoke(app, ["regress", "--update"])
    assert r.exit_code == 2
    assert "not inside one" in r.output and "Traceback" not in r.output
    assert len([ln for ln in r.output.strip().splitlines() if ln.strip()]) <= 3  # one message (wrapped)
    assert ran == []  # refused before simulating


def test_regress_update_writes_the_checkout_table(tmp_path, monkeypatch):
    pkg = _fake_checkout(tmp_path / "src")
    monkeypatch.setattr(record, "package_dir", lambda: pkg)
    measured = [record.Measured(n, f"h{k}", {m: float(k) for m in record.RECORD_METRICS})
                for k, n in enumerate(paper.EXPERIMENTS)]
    monkeypatch.setattr(record, "compute_metrics", lambda names: measured)
    before = record.metrics_path().read_bytes()
    r = runner.invoke(app, ["regress", "--update"])
    assert r.exit_code == 0, r.output
    t = pl.read_csv(tmp_path / "src" / "conncbf" / "experiments" / "paper" / "metrics.csv")
    assert t.height == len(paper.EXPERIMENTS) * len(record.RECORD_METRICS)
    assert t.filter(pl.col("experiment") == paper.EXPERIMENTS[2])["value"].to_list() == [2.0] * len(record.RECORD_METRICS)
    assert record.metrics_path().read_bytes() == before  # the installed table is untouched
