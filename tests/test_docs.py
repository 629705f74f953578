"""Every code block of README.md and docs/ runs as written.

The rules, which the Markdown follows visibly:

* Fenced blocks tagged ``bash``, ``sh``, ``console`` or ``python`` run; any other tag (``yaml``,
  ``text``, none) does not.
* A block whose nearest non-blank line above is an HTML comment ``<!-- no-test: REASON -->`` does
  not run; the reason is required (long runs: the full paper set, studies; a SLURM cluster).
* The files run in reading order — README.md, then the pages of ``mkdocs.yml``'s nav in nav
  order — in ONE temporary directory, so a page may use what an earlier one made (the docs say so
  where they do: "the run of the first experiment"). Within a file the blocks run in order;
  the Python blocks of a file share one namespace.
* ``bash``/``sh`` blocks run command by command (a command: a line and its ``\\`` continuation
  lines; blank and comment lines aside), each by ``bash -euo pipefail`` with the installed
  ``conncbf`` first on PATH, and must exit 0. In a ``console`` block the lines starting ``$ `` (and
  their continuation lines) are the commands; the other lines are output and are not compared.
* Placeholders are ``<name>`` tokens (lower-case letters, digits, ``-``); just before each command
  each is replaced by the value :func:`placeholders` derives from what the earlier commands stored
  under ``results/``
  (``<run-id>``: the newest single run; ``<sweep-id>``: the newest sweep; ``<run>``, ``<run-a>``,
  ``<run-b>``: the first and second run of that sweep, as ``<sweep-id>/<key=value>/…``). A
  placeholder not in that table fails the test.
* Snippet lines (``--8<-- "README.md:first"``) are not expanded: the included text runs where it
  is written.
"""

from __future__ import annotations

import importlib
import os
import re
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest
import yaml

from tests.helpers import REPO

RUN = {"bash", "sh", "console", "python"}
FENCE = re.compile(r"^```(\S*)\s*$")
NO_TEST = re.compile(r"^<!--\s*no-test:\s*(\S.*?)\s*-->\s*$")
PLACEHOLDER = re.compile(r"<([a-z][a-z0-9-]*)>")


@dataclass
class Block:
    path: str
    line: int  # 1-based line of the opening fence
    lang: str
    code: str
    skip: str | None  # the no-test reason, or None


def blocks(text: str, path: str = "<text>") -> list[Block]:
    """The fenced blocks of ``text`` with their language and no-test reason."""
    out: list[Block] = []
    lines = text.splitlines()
    i = 0
    while i < len(lines):
        m = FENCE.match(lines[i])
        if not m:
            i += 1
            continue
        start, lang = i, m.group(1).lower()
        j = i + 1
        while j < len(lines) and lines[j].strip() != "```":
            j += 1
        prev = next((ln.strip() for ln in reversed(lines[:start]) if ln.strip()), "")
        reason = NO_TEST.match(prev)
        if prev.startswith("<!--") and "no-test" in prev and not reason:
            raise AssertionError(f"{path}:{start}: a no-test marker needs a reason: {prev}")
        out.append(Block(path, start + 1, lang, "\n".join(lines[start + 1:j]), reason.group(1) if reason else None))
        i = j + 1
    return out


def commands(code: str, console: bool = False) -> list[str]:
    """The commands of a shell block: each line with its ``\\`` continuation lines; in a console
    block only the ``$ `` lines (and their continuations), the rest being output."""
    cmds: list[str] = []
    cont = False
    for ln in code.splitlines():
        if cont:
            cmds[-1] += "\n" + ln
        elif console and ln.startswith("$ "):
            cmds.append(ln[2:])
        elif not console and ln.strip() and not ln.lstrip().startswith("#"):
            cmds.append(ln)
        else:
            continue
        cont = ln.rstrip().endswith("\\")
    return cmds


def placeholders(cwd: Path) -> dict[str, str]:
    """Values of the placeholders, from what is stored under ``cwd/results``."""
    root = cwd / "results"
    values: dict[str, str] = {}
    if not root.is_dir():
        return values
    singles = sorted((p for p in root.iterdir() if (p / "manifest.json").exists()),
                     key=lambda p: (p / "manifest.json").stat().st_mtime)
    if singles:
        values["run-id"] = singles[-1].name
    sweeps = sorted((p for p in root.iterdir() if (p / "sweep.json").exists()),
                    key=lambda p: (p / "sweep.json").stat().st_mtime)
    if sweeps:
        values["sweep-id"] = sweeps[-1].name
        runs = sorted(m.parent.relative_to(root).as_posix() for m in sweeps[-1].rglob("manifest.json"))
        for name, k in (("run", 0), ("run-a", 0), ("run-b", 1)):
            if k < len(runs):
                values[name] = runs[k]
    return values


def substitute(code: str, values: dict[str, str], where: str) -> str:
    unknown = sorted({m.group(1) for m in PLACEHOLDER.finditer(code)} - set(values))
    assert not unknown, f"{where}: no value for placeholder(s) {unknown} (known here: {sorted(values)})"
    return PLACEHOLDER.sub(lambda m: values[m.group(1)], code)


def nav_pages() -> list[str]:
    """The Markdown files of mkdocs.yml's nav, in order."""
    def walk(node) -> list[str]:
        if isinstance(node, str):
            return [node]
        if isinstance(node, list):
            return [p for item in node for p in walk(item)]
        if isinstance(node, dict):
            return [p for v in node.values() for p in walk(v)]
        return []

    nav = yaml.safe_load((REPO / "mkdocs.yml").read_text())["nav"]
    return [f"docs/{p}" for p in walk(nav)]


def doc_files() -> list[str]:
    return ["README.md", *nav_pages()]


# --------------------------------------------------------------------------- the rules themselves


def test_blocks_follow_the_stated_rules():
    text = "\n".join([
        "<!-- no-test: takes an hour -->", "", "```bash", "conncbf reproduce", "```",
        "```console", "$ conncbf run a=1 \\", "    b=2", "completed results/x", "$ conncbf runs list", "out", "```",
        "```yaml", "a: 1", "```",
    ])
    b = blocks(text)
    assert [(x.lang, x.skip) for x in b] == [("bash", "takes an hour"), ("console", None), ("yaml", None)]
    assert commands(b[1].code, console=True) == ["conncbf run a=1 \\\n    b=2", "conncbf runs list"]
    assert commands("# a comment\n\nconncbf run \\\n  x=1   # why\nconncbf runs list") == [
        "conncbf run \\\n  x=1   # why", "conncbf runs list"]
    assert substitute("conncbf runs show <run>", {"run": "s/x=1"}, "t") == "conncbf runs show s/x=1"
    with pytest.raises(AssertionError, match="no value for placeholder"):
        substitute("conncbf report <sweep-idd>", {"sweep-id": "s"}, "t")
    with pytest.raises(AssertionError, match="needs a reason"):
        blocks("<!-- no-test -->\n```bash\nls\n```")


def test_every_page_is_in_the_nav():
    pages = set(nav_pages())
    on_disk = {p.relative_to(REPO).as_posix() for p in (REPO / "docs").rglob("*.md")}
    assert on_disk == pages, f"not in mkdocs.yml's nav: {sorted(on_disk - pages)}; missing: {sorted(pages - on_disk)}"


def test_paper_to_code_table_names_exist():
    """Each ``conncbf.…`` name of the README's paper → code table is importable."""
    readme = (REPO / "README.md").read_text()
    table = readme.split("<!-- --8<-- [start:paper] -->", 1)[1].split("<!-- --8<-- [end:paper] -->", 1)[0]
    names = sorted(set(re.findall(r"`(conncbf(?:\.\w+)+)`", table)))
    assert len(names) >= 15
    missing = []
    for name in names:
        mod, _, attr = name.rpartition(".")
        try:
            if not hasattr(importlib.import_module(mod), attr):
                importlib.import_module(name)
        except ImportError:
            missing.append(name)
    assert not missing, f"README's paper → code table names what does not exist: {missing}"


def test_bench_steps_table_is_the_one_the_benchmark_prints():
    """benchmarks/README.md's whole-step table has the header ``bench_steps --markdown`` prints."""
    from benchmarks import bench_steps

    header = bench_steps.render([], markdown=True).splitlines()
    text = (REPO / "benchmarks" / "README.md").read_text()
    assert f"{header[0]}\n{header[1]}\n" in text
    assert "bench_steps" in text and "--markdown" in text


def _conncbf() -> str:
    return str(Path(sys.executable).parent / "conncbf")


def _value(text: str):
    """A default as docs/configs.md writes it (`code` or plain, YAML-ish) as a Python value."""
    text = text.strip().strip("`")
    try:
        return float(text)
    except ValueError:
        return yaml.safe_load(text)


def _same(a, b) -> bool:
    if isinstance(a, bool) or isinstance(b, bool):
        return a is b
    if isinstance(a, int | float) and isinstance(b, int | float):
        return float(a) == float(b)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    return a == b


def test_configs_page_defaults_are_the_composed_defaults(tmp_path):
    """Every ``| `group.key` | default |`` row of docs/configs.md equals ``conncbf run --cfg job``."""
    out = subprocess.run([_conncbf(), "run", "--cfg", "job"], cwd=tmp_path, capture_output=True, text=True,
                         timeout=300, check=True).stdout
    composed = yaml.safe_load(out)
    rows = re.findall(r"^\| `([a-z_]+\.[a-z_0-9]+)` \| ([^|]+) \|", (REPO / "docs" / "configs.md").read_text(), re.M)
    assert len(rows) >= 30
    wrong = []
    for key, default in rows:
        if default.strip() == "–":  # no default (e.g. robots.positions)
            continue
        got = composed
        for part in key.split("."):
            got = got[part]
        if not _same(got, _value(default)):
            wrong.append(f"{key}: docs say {default.strip()}, the composed default is {got!r}")
    assert not wrong, "docs/configs.md: " + "; ".join(wrong)
    # and every key of every group is on the page (the group's own `name` is its option)
    text = (REPO / "docs" / "configs.md").read_text()
    keys = [f"{g}.{k}" for g, node in composed.items() if isinstance(node, dict) for k in node if k != "name"]
    undocumented = [k for k in keys if f"`{k}`" not in text]
    assert not undocumented, f"docs/configs.md does not name {undocumented}"


# --------------------------------------------------------------------------- the blocks, run


def _run_shell(code: str, cwd: Path, where: str) -> None:
    env = {**os.environ, "PATH": f"{Path(_conncbf()).parent}{os.pathsep}{os.environ.get('PATH', '')}",
           "COLUMNS": "200"}
    r = subprocess.run(["bash", "-euo", "pipefail", "-c", code], cwd=cwd, env=env, capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 0, f"{where} failed (exit {r.returncode}):\n{code}\n--- stderr\n{r.stderr[-3000:]}\n--- stdout\n{r.stdout[-2000:]}"


def test_code_blocks_run_as_written(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    ran = skipped = 0
    for path in doc_files():
        ns: dict = {"__name__": "__docs__"}
        for b in blocks((REPO / path).read_text(), path):
            where = f"{path}:{b.line}"
            if b.lang not in RUN:
                continue
            if b.skip is not None:
                skipped += 1
                continue
            if b.lang == "python":
                exec(compile(substitute(b.code, placeholders(tmp_path), where), where, "exec"), ns)
            else:
                for cmd in commands(b.code, console=b.lang == "console"):
                    _run_shell(substitute(cmd, placeholders(tmp_path), where), tmp_path, where)
            ran += 1
    assert ran >= 10, f"only {ran} blocks ran ({skipped} marked no-test)"
