"""Turn any user-caused exception into one line (no traceback)."""

from __future__ import annotations

from collections.abc import Iterator

from hydra.errors import HydraException, MissingConfigException
from omegaconf.errors import OmegaConfBaseException

from conncbf.errors import ConnCBFError


def _chain(e: BaseException | None) -> Iterator[BaseException]:
    seen: set[int] = set()
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        yield e
        e = e.__cause__ or e.__context__


def one_line(e: BaseException) -> str:
    """A single-line message naming the key and what is allowed, where the error says so."""
    for c in _chain(e):
        if isinstance(c, MissingConfigException) and c.options is not None:
            group = (c.missing_cfg_file or "").rsplit("/", 1)
            name = group[-1]
            grp = group[0] if len(group) > 1 else "config"
            return f"{grp}={name}: unknown option; available: {', '.join(sorted(c.options))}"
    for c in _chain(e):
        key = getattr(c, "full_key", None)
        if isinstance(c, OmegaConfBaseException) and key:
            msg = str(getattr(c, "msg", None) or c).splitlines()[0]
            return f"{key}: {msg}"
    for c in _chain(e):
        if isinstance(c, ConnCBFError):
            return str(c).splitlines()[0]
    text = " ".join(line.strip() for line in str(e).splitlines() if line.strip())
    return text or type(e).__name__


USER_ERRORS = (ConnCBFError, HydraException, OmegaConfBaseException, ValueError, OSError)
