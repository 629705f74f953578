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


#: modules written at build time (setup.py), absent from the source tree
GENERATED = {"conncbf._build_info"}
#: the one cycle allowed: the Hydra launcher plugin and the module it calls (Hydra finds
#: launchers only in the ``hydra_plugins`` namespace)
PLUGIN_PAIR = {"hydra_plugins.conncbf_slurm_launcher.slurm_launcher", "conncbf.pipeline.slurm"}


def _imports() -> dict[str, set[str]]:
    """Every module of ``conncbf`` and ``hydra_plugins`` and the package modules it imports anywhere
    in its body (function-local imports included, relative ones resolved), read with ``ast``.
    ``from P import x`` depends on the module ``P.x`` when that is a module, else on ``P``."""
    import ast
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    mods: dict[str, Path] = {}
    for top in ("conncbf", "hydra_plugins"):
        for f in (root / top).rglob("*.py"):
            parts = f.relative_to(root).with_suffix("").parts
            mods[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = f
    known = set(mods) | GENERATED
    out: dict[str, set[str]] = {}
    for name, f in mods.items():
        pkg = name if f.name == "__init__.py" else name.rpartition(".")[0]
        deps: set[str] = set()
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    up = pkg.split(".")[: len(pkg.split(".")) - (node.level - 1)]
                    base = ".".join([*up, *([node.module] if node.module else [])])
                for a in node.names:
                    deps.add(f"{base}.{a.name}" if f"{base}.{a.name}" in known else base)
            elif isinstance(node, ast.Import):
                deps.update(a.name for a in node.names)
        out[name] = {d for d in deps if d in mods and d != name}
    return out


def _cycles(graph: dict[str, set[str]]) -> list[set[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    found: list[set[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = set()
            while True:
                w = stack.pop()
                on.discard(w)
                comp.add(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(comp)

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_no_import_cycle_in_the_package():
    """The modules' imports (function-local ones included) form a DAG but for the Hydra plugin
    pair: no module depends on itself through others."""
    graph = _imports()
    assert "conncbf.core.control.safety_filter" in graph and "conncbf.cli.app" in graph
    assert "conncbf.pipeline.slurm" in graph["hydra_plugins.conncbf_slurm_launcher.slurm_launcher"]
    cycles = [c for c in _cycles(graph) if c != PLUGIN_PAIR]
    assert not cycles, f"import cycles: {[sorted(c) for c in cycles]}"


def test_the_cycle_finder_finds_a_cycle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [{"a", "b", "c"}]
    assert _cycles({"a": {"b"}, "b": set()}) == []
