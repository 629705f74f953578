"""Packaging: the wheel that `pip install .` builds holds every module and data file of the tree.

Packages are discovered and package data is listed by pattern in pyproject.toml, so a data file of
a new kind (or a folder the patterns miss) would be missing from a non-editable install while every
editable test still passes. Building the wheel for
real and comparing its file list with the source tree catches that.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: source folder -> its import path inside the wheel
LAYOUT = {
    "conncbf": "conncbf",
    "hydra_plugins": "hydra_plugins",
}
SUFFIXES = {".py", ".yaml", ".csv"}
IGNORE = (".git", "build", "dist", "*.egg-info", ".venv", ".ci-venv", "results", "paper_report", "multirun", "outputs", "__pycache__", ".pytest_cache")


def source_files() -> set[str]:
    out = set()
    for src, dst in LAYOUT.items():
        for f in (ROOT / src).rglob("*"):
            if f.is_file() and f.suffix in SUFFIXES and "__pycache__" not in f.parts:
                out.add(f"{dst}/{f.relative_to(ROOT / src).as_posix()}")
    return out


@pytest.fixture(scope="module")
def wheel_files(tmp_path_factory) -> set[str]:
    pytest.importorskip("setuptools")
    out = tmp_path_factory.mktemp("wheel")
    # build from a clean copy: setuptools reuses a stale build/ folder of the checkout
    src = out / "src"
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(*IGNORE))
    r = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", str(src), "--no-deps", "--no-build-isolation", "-q", "-w", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    (whl,) = out.glob("conncbf-*.whl")
    with zipfile.ZipFile(whl) as z:
        return set(z.namelist())


def test_the_wheel_holds_every_module_and_data_file(wheel_files):
    missing = sorted(source_files() - wheel_files)
    assert not missing, f"not installed by `pip install .`: {missing[:10]}"


def test_the_source_tree_is_not_empty():
    # guards the comparison above against a LAYOUT that matches nothing
    files = source_files()
    assert "conncbf/core/graph.py" in files and "conncbf/conf/config.yaml" in files
    assert "conncbf/experiments/paper/metrics.csv" in files and "conncbf/cli/app.py" in files


def test_the_source_tree_composes_the_configs_without_the_install(tmp_path):
    # Python started in the checkout imports ./conncbf before any installed copy (sys.path[0]);
    # the Hydra launchers start their jobs that way. The source tree must then be the whole
    # package: configs and experiments found, the CLI's groups listed. Editable finders removed,
    # so only the tree on disk answers.
    code = (
        "import sys; sys.meta_path[:] = [f for f in sys.meta_path if 'editable' not in repr(f).lower()]\n"
        "import conncbf; assert conncbf.__file__.startswith(sys.argv[1]), conncbf.__file__\n"
        "from conncbf.pipeline.config import compose, paper_configs\n"
        "cfg = compose(['task=coverage'])\n"
        "print(cfg.task.name, len(paper_configs()))\n"
    )
    r = subprocess.run([sys.executable, "-c", code, str(ROOT)], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    name, n_paper = r.stdout.split()
    assert name == "coverage" and int(n_paper) >= 8
