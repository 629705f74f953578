"""``import conncbf``: the maths layer only, and lazy ``load``/``catalog`` that do not recurse."""

from __future__ import annotations

import subprocess
import sys

import pytest

HEAVY = ("hydra", "omegaconf", "polars", "pyarrow", "matplotlib", "mcap")


def _run(code: str) -> str:
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120)
    return out.stdout.strip()


def test_import_conncbf_loads_no_pipeline_dependency():
    code = (
        "import sys, conncbf\n"
        f"print(','.join(m for m in {HEAVY!r} if any(k == m or k.startswith(m + '.') for k in sys.modules)))"
    )
    assert _run(code) == ""


def test_lazy_catalog_is_the_function_even_after_importing_the_module():
    code = (
        "import conncbf, conncbf.pipeline.catalog as c\n"
        "print(conncbf.catalog is c.catalog, conncbf.load is c.load, callable(conncbf.catalog))"
    )
    assert _run(code) == "True True True"


def test_lazy_catalog_first_then_module():
    code = (
        "import conncbf\n"
        "f = conncbf.catalog\n"
        "import conncbf.pipeline.catalog as c\n"
        "print(f is c.catalog, conncbf.catalog is c.catalog)"
    )
    assert _run(code) == "True True"


def test_unknown_attribute_is_an_attribute_error():
    import conncbf

    with pytest.raises(AttributeError, match="no_such_thing"):
        conncbf.no_such_thing  # noqa: B018
