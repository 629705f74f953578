"""setuptools hook (the rest of the build is in pyproject.toml): record the git commit the package is
built from, so that ``pip install .`` (not a checkout once installed) still knows it.

``build_py`` writes ``conncbf/_build_info.py`` (``GIT_SHA``, ``GIT_DIRTY``) into the build tree only;
the source tree never holds it. :func:`conncbf.pipeline.manifest.git_state` reads it when the
imported package is not inside a git checkout.
"""

from __future__ import annotations

import subprocess
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py


def _git(src: Path, *args: str) -> str | None:
    try:
        r = subprocess.run(["git", *args], cwd=src, capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return r.stdout.strip() if r.returncode == 0 else None


def build_info(src: Path) -> str:
    """The text of ``_build_info.py`` for the checkout at ``src`` (None values outside git)."""
    sha = _git(src, "rev-parse", "HEAD")
    status = _git(src, "status", "--porcelain", "--untracked-files=no") if sha else None
    dirty = None if status is None else bool(status)
    return (
        '"""Written by setup.py at build time: the commit this package was built from."""\n\n'
        f"GIT_SHA = {sha!r}\nGIT_DIRTY = {dirty!r}\n"
    )


class BuildPyWithInfo(build_py):
    def run(self) -> None:
        super().run()
        target = Path(self.build_lib) / "conncbf" / "_build_info.py"
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_text(build_info(Path(__file__).resolve().parent))


setup(cmdclass={"build_py": BuildPyWithInfo})
