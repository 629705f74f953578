"""The package face: ``import conncbf`` loads nothing heavy (every public name is imported on first
use), lazy ``load``/``catalog`` that do not recurse, and a core without import cycles."""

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


SOLVERS = ("clarabel", "daqp")


def _loaded(code: str, names: tuple[str, ...]) -> str:
    return _run(f"{code}\nimport sys\n"
                f"print(','.join(m for m in {names!r} if any(k == m or k.startswith(m + '.') for k in sys.modules)))")


def test_importing_a_pipeline_module_loads_no_solver():
    """``conncbf/__init__`` imported the maths layer eagerly: ``import conncbf.pipeline.manifest``
    loaded SciPy and Clarabel."""
    assert _loaded("import conncbf.pipeline.manifest", (*SOLVERS, "scipy")) == ""
    assert _loaded("import conncbf", (*SOLVERS, "scipy", "numpy", *HEAVY)) == ""


def test_a_public_name_loads_its_module_on_first_use():
    assert _loaded("import conncbf\nconncbf.ParameterError", SOLVERS) == ""
    assert _loaded("import conncbf\nconncbf.SafetyFilter", SOLVERS) == "clarabel"  # daqp: on first solve


def test_public_surface_resolves_to_its_modules():
    import importlib

    import conncbf

    assert sorted(conncbf.__all__) == sorted(conncbf._PUBLIC)
    for name, module in conncbf._PUBLIC.items():
        assert getattr(conncbf, name) is getattr(importlib.import_module(module), name), name
    assert set(conncbf.__all__) <= set(dir(conncbf))
    star: dict = {}
    exec("from conncbf import *", star)
    assert set(conncbf.__all__) <= set(star)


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


def _core_imports() -> dict[str, set[str]]:
    """Every ``conncbf.core`` module and the ``conncbf.core`` modules it imports anywhere in its
    body (function-local imports included), read from the source with ``ast``."""
    import ast
    from pathlib import Path

    root = Path(__file__).resolve().parents[1] / "conncbf" / "core"
    mods: dict[str, Path] = {}
    for f in root.rglob("*.py"):
        parts = ["conncbf", "core", *f.relative_to(root).with_suffix("").parts]
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        mods[name] = f
    out: dict[str, set[str]] = {}
    for name, f in mods.items():
        deps: set[str] = set()
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("conncbf.core"):
                deps.add(node.module)
                deps.update(f"{node.module}.{a.name}" for a in node.names if f"{node.module}.{a.name}" in mods)
            elif isinstance(node, ast.Import):
                deps.update(a.name for a in node.names if a.name.startswith("conncbf.core"))
        out[name] = {d for d in deps if d in mods and d != name}
    return out


def test_no_import_cycle_inside_core():
    """``conncbf.core`` imports (function-local ones included) form a DAG: no module depends on
    itself through others."""
    graph = _core_imports()
    assert "conncbf.core.control.safety_filter" in graph and "conncbf.core.qp.dense" in graph
    state: dict[str, int] = {}

    def visit(m: str, path: list[str]) -> None:
        state[m] = 1
        for d in sorted(graph[m]):
            if state.get(d) == 1:
                raise AssertionError("import cycle: " + " -> ".join([*path, m, d]))
            if d not in state:
                visit(d, [*path, m])
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [])
