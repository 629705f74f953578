"""Fixtures only; shared helper functions live in tests/helpers/."""

from __future__ import annotations

import numpy as np
import pytest


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


@pytest.fixture
def in_tmp(tmp_path, monkeypatch):
    """Run the test inside its own temporary directory (CLI commands write under ./results)."""
    monkeypatch.chdir(tmp_path)
    return tmp_path
