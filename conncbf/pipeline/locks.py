"""Advisory locks on sweep and run folders (``fcntl.flock`` on a ``.lock`` file).

A sweep folder is locked by the ``conncbf sweep`` process for the whole sweep (also with the SLURM
launcher: the submitting process holds it while it waits for the array), and each run folder by
the process that executes the run (a joblib worker, a SLURM job). A second ``--resume`` of the
same sweep, or a worker left over from a killed sweep still writing a run, is refused with one
line naming the holder (pid and host, written into the lock file).

``flock`` locks belong to the open file: the kernel drops them when the holder exits, however it
exits (``kill -9`` included), so a stale lock file never blocks anybody. The holder removes the
file when it is done (a killed holder leaves it, harmless). The file descriptor is
not inherited by child processes (PEP 446), so a worker does not keep its parent's lock alive.
"""

from __future__ import annotations

import fcntl
import json
import os
import socket
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from conncbf.errors import ConnCBFError

LOCK = ".lock"


class LockedError(ConnCBFError):
    """The folder is in use by another process (named in the message)."""


def holder(lock_path: Path) -> str:
    """``pid N on host H (since ...)`` from a lock file, or ``another process`` if unreadable."""
    try:
        h = json.loads(Path(lock_path).read_text() or "{}")
        return f"pid {h['pid']} on host {h['host']} (since {h.get('since', '?')})"
    except (OSError, ValueError, KeyError, TypeError):
        return "another process"


@contextmanager
def locked(folder: str | os.PathLike, what: str) -> Iterator[Path]:
    """Hold the lock of ``folder`` (created if needed) for the body; raise :class:`LockedError` at once
    (never wait) when another process holds it."""
    from conncbf.pipeline.manifest import now_iso

    path = Path(folder) / LOCK
    while True:
        # O_NOFOLLOW: a `.lock` planted as a symlink is an error, never a write through it
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise LockedError(f"{what} {folder} is in use by {holder(path)}; wait for it to end") from None
        try:  # the holder we waited on may have removed the file meanwhile: lock the file at `path`
            same = os.stat(path).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
    try:
        os.pwrite(fd, json.dumps({"pid": os.getpid(), "host": socket.gethostname(), "since": now_iso()}).encode(), 0)
        yield path
    finally:
        path.unlink(missing_ok=True)  # while still holding it (see the inode check above)
        os.close(fd)


__all__ = ["LOCK", "LockedError", "holder", "locked"]
