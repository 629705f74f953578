"""The unicycle study's table from fabricated manifests: counts, minima and paired differences
against the numbers written into the manifests."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from conncbf.experiments.studies.unicycle_table import main, table


def _manifest(d: Path, dyn: str, seed: int, *, lam: float, lam_c: float, lim: int, dmin: float, H: float,
              wall: float) -> None:
    d.mkdir(parents=True)
    m = {"status": "completed", "steps": 100,
         "config": {"task": {"name": "coverage"}, "robots": {"n": 4, "dynamics": dyn}, "seed": seed,
                    "filter": {"d_min": 0.8, "eps": 0.1}},
         "summary": {"final_H": H, "min_lambda2": lam, "min_lambda2_centres": lam_c, "limit_violations": lim,
                     "min_distance": dmin, "verdict": {"starts_in_C": True}, "sim_wall_s": wall}}
    (d / "manifest.json").write_text(json.dumps(m))


@pytest.fixture
def sweep(tmp_path: Path) -> Path:
    for seed in (1, 2):
        _manifest(tmp_path / f"si{seed}", "single_integrator", seed, lam=0.2, lam_c=0.2, lim=0, dmin=1.0,
                  H=100.0 + seed, wall=0.1)
        _manifest(tmp_path / f"uni{seed}", "unicycle", seed, lam=0.1 - 2e-9 * (seed == 2), lam_c=0.09, lim=seed,
                  dmin=0.8 - 1e-8 * (seed == 1), H=110.0 + 3 * seed, wall=0.3)
    return tmp_path


def test_table_counts_and_pairs(sweep):
    out = table(sweep)
    uni = next(ln for ln in out.splitlines() if "| unicycle |" in ln).split("|")
    # runs, min λ2 points, min λ2 centres, limit violations (1 + 2), collisions (seed 1), left C (seed 2)
    assert uni[4].strip() == "2" and float(uni[6]) == pytest.approx(0.1 - 2e-9) and float(uni[7]) == 0.09
    assert uni[8].strip() == "3" and uni[9].strip() == "1" and uni[10].strip() == "1"
    pair = next(ln for ln in out.splitlines() if ln.startswith("| coverage | 4 | 2 |")).split("|")
    # ΔH = (110 + 3s) − (100 + s) = 10 + 2s: mean 13; step-time ratio 3
    assert float(pair[4].split("[")[0]) == pytest.approx(13.0) and float(pair[5].split("[")[0]) == pytest.approx(3.0)


def test_not_a_folder_exits_2(tmp_path, capsys):
    assert main([str(tmp_path / "nope")]) == 2
    assert capsys.readouterr().out.startswith("error:")
