"""Issue 11: hostile and careless use of the pipeline (paths, locks, damaged files, statuses, checks)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from conncbf.cli.app import app
from typer.testing import CliRunner

from conncbf.errors import ConnCBFError
from conncbf.pipeline.hydra_app import check_folder_names, check_inside

runner = CliRunner()
FAST = ["task=disgregative", "robots.layout=disgregative_4", "sim.T=0.3", "sim.dt=0.05"]


@pytest.fixture
def in_tmp(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    return tmp_path


def one_line_error(r, code: int = 2) -> str:
    text = r.output.strip()
    assert r.exit_code == code, text
    assert text.startswith("error:") and "Traceback" not in text, text
    assert len(text.splitlines()) <= 2, text  # may wrap once
    return text


# ----------------------------------------------------------------- 1. paths stay inside the root


@pytest.mark.parametrize(
    "value, needle",
    [
        ("../../../../../../tmp/x", "may not contain '/'"),
        ("a\\b", "may not contain"),
        ("x" * 300, "bytes"),
    ],
)
def test_unsafe_sweep_value_is_refused_before_launch(in_tmp, value, needle):
    r = runner.invoke(app, ["sweep", *FAST, f"experiment={value},ok", "--no-progress"])
    assert needle in one_line_error(r)
    assert not (in_tmp / "results").exists()
    assert not list(in_tmp.parent.glob("**/experiment=*"))


def test_folder_name_check_accepts_the_ordinary_values():
    check_folder_names([["robots.positions=[[0,0],[3.99,0]]", "filter.eps=0.1", "task=coverage"]])
    check_folder_names([["experiment=" + "y" * (255 - len("experiment="))]])  # exactly 255 bytes
    with pytest.raises(ConnCBFError):
        check_folder_names([["experiment=" + "y" * (256 - len("experiment="))]])


def test_check_inside(tmp_path):
    check_inside(tmp_path / "a" / "b", tmp_path)
    with pytest.raises(ConnCBFError, match="outside the results root"):
        check_inside(tmp_path / "a" / ".." / ".." / "x", tmp_path)
    (tmp_path / "link").symlink_to("/tmp")
    with pytest.raises(ConnCBFError):
        check_inside(tmp_path / "link" / "x", tmp_path)
