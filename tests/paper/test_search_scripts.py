"""The searched starts are regenerated bit for bit by the command documented next to them."""

from __future__ import annotations

import ast
import re
import subprocess
import sys

import numpy as np

from conncbf.core import layouts
from tests.helpers import REPO

ROOT = REPO
SCRIPT = ROOT / "conncbf" / "experiments" / "paper" / "search_consensus.py"


def _documented_command() -> list[str]:
    """The command in the CONSENSUS_9 comment of layouts.py (the one a reader would copy)."""
    src = (ROOT / "conncbf" / "core" / "layouts.py").read_text()
    m = re.search(r"#:\s+python (conncbf/experiments/paper/search_consensus\.py[^\n]*)", src)
    assert m, "layouts.py documents no search command next to CONSENSUS_9"
    return m.group(1).split()


def _printed_array(out: str) -> np.ndarray:
    body = out[out.index("np.array(") + len("np.array("): out.rindex(")")]
    return np.array(ast.literal_eval(body), dtype=float)


def test_consensus_start_is_regenerated_exactly():
    cmd = _documented_command()
    assert cmd[0].endswith("search_consensus.py") and (ROOT / cmd[0]).is_file()
    doc = SCRIPT.read_text()
    assert " ".join(cmd) in doc  # the script's docstring names the same command
    m = re.search(r"try (\d+)", doc)
    assert m, "the docstring states the try of the stored hit"
    k = int(m.group(1))
    # stored seed, small budget: the tries before the hit are drawn but not tested
    r = subprocess.run([sys.executable, str(ROOT / cmd[0]), *cmd[1:], "--start", str(k - 3),
                        "--tries", str(k + 1)], capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert r.returncode == 0, r.stdout + r.stderr
    assert r.stdout.startswith(f"# seed 0, try {k}:")
    x = _printed_array(r.stdout)
    assert x.shape == layouts.CONSENSUS_9.shape
    assert np.array_equal(x, layouts.CONSENSUS_9)  # bit for bit
    assert np.array_equal(layouts.named("consensus_9"), layouts.CONSENSUS_9)


def test_search_reports_no_hit_with_exit_1():
    r = subprocess.run([sys.executable, str(SCRIPT), "--seed", "0", "--tries", "3"],
                       capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert r.returncode == 1 and r.stdout.startswith("no hit")


def test_grown_candidates_are_connected_and_spaced():
    import importlib.util

    spec = importlib.util.spec_from_file_location("search_consensus", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    rng = np.random.default_rng(0)
    from tests.helpers import disk_graph_connected

    for _ in range(20):
        x = mod.grown(rng, 9.0, 4.0, 1.8)
        assert x.shape == (9, 2) and np.all((x >= 0) & (x <= 9.0))
        assert disk_graph_connected(x, 4.0 + 1e-3)  # rounded to 1 mm
        d = np.sqrt(((x[:, None] - x[None]) ** 2).sum(-1))[np.triu_indices(9, 1)]
        assert d.min() >= 1.8 - 2e-3
    a, b = np.random.default_rng(5), np.random.default_rng(5)
    assert np.array_equal(mod.grown(a, 9.0, 4.0, 1.8), mod.grown(b, 9.0, 4.0, 1.8))  # seeded
