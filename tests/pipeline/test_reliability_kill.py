"""docs/cli.md#locks: kill -9 of the sweep's own process (only its PID): no worker survives; locks."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conncbf.pipeline.locks import LockedError, locked

CONNCBF = [sys.executable, "-m", "conncbf.cli.app"]
# about 10 s per run on this machine: long enough to be killed midway
SLOW = ["task=disgregative", "robots.layout=disgregative_4", "sim.dt=0.01", "sim.T=150",
        "output.distances=false", "output.mcap=false"]


def _children(pid: int) -> set[int]:
    """Live (non-zombie) descendants of ``pid``, read from /proc."""
    ppid: dict[int, int] = {}
    for st in Path("/proc").glob("[0-9]*/stat"):
        try:
            text = st.read_text()
        except OSError:
            continue
        rest = text.rsplit(")", 1)[1].split()
        if rest[0] != "Z":
            ppid[int(st.parent.name)] = int(rest[1])
    out, todo = set(), [pid]
    while todo:
        p = todo.pop()
        for c, pp in ppid.items():
            if pp == p and c not in out:
                out.add(c)
                todo.append(c)
    return out


def _alive(pid: int) -> bool:
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return text.rsplit(")", 1)[1].split()[0] != "Z"


def _running(root: Path) -> list[dict]:
    out = []
    for p in root.rglob("manifest.json"):
        try:
            m = json.loads(p.read_text())
        except (OSError, ValueError):
            continue
        if m["status"] == "running":
            out.append(m)
    return out


def test_kill_main_pid_only_leaves_no_worker_and_locks_the_sweep(tmp_path):
    p = subprocess.Popen([*CONNCBF, "sweep", *SLOW, "seed=1,2,3,4", "-j", "2", "--no-progress"], cwd=tmp_path,
                         start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    root = tmp_path / "results"
    workers: set[int] = set()
    try:
        deadline = time.time() + 300
        while time.time() < deadline and len(_running(root) if root.exists() else []) < 2:
            time.sleep(0.1)
        running = _running(root)
        assert len(running) == 2, "two runs must be under way in two workers"
        workers = _children(p.pid)
        assert {m["host"]["pid"] for m in running} <= workers
        (sweep,) = list(root.iterdir())
        # while it runs: a second sweep on the same folder is refused, naming the holder
        r = subprocess.run([*CONNCBF, "sweep", "--resume", sweep.name, "--no-progress"], cwd=tmp_path,
                           capture_output=True, text=True, timeout=300)
        assert r.returncode == 2, r.stderr
        assert f"is in use by pid {p.pid} on host" in r.stderr and "Traceback" not in r.stderr
        assert len(r.stderr.strip().splitlines()) <= 2
        os.kill(p.pid, signal.SIGKILL)  # the main process only, not its group
        p.wait()
        deadline = time.time() + 20
        while time.time() < deadline and any(_alive(w) for w in workers):
            time.sleep(0.1)
        assert not [w for w in workers if _alive(w)], "a worker outlived the sweep"
        # the lock went with its holder: resume reruns the interrupted runs and completes the sweep
        r = subprocess.run([*CONNCBF, "sweep", "--resume", sweep.name, "--no-progress", "-j", "2"], cwd=tmp_path,
                           capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, r.stderr
        ms = [json.loads(q.read_text()) for q in sweep.rglob("manifest.json")]
        assert len(ms) == 4 and {m["status"] for m in ms} == {"completed"}
    finally:
        for w in [p.pid, *workers]:
            if _alive(w):
                os.kill(w, signal.SIGKILL)
        p.wait()


def test_lock_names_its_holder_and_is_released(tmp_path):
    with locked(tmp_path, "run"):
        code = (
            "import sys; from conncbf.pipeline.locks import locked, LockedError\n"
            "try:\n    with locked(sys.argv[1], 'run'): print('got it')\n"
            "except LockedError as e: print(e)\n"
        )
        r = subprocess.run([sys.executable, "-c", code, str(tmp_path)], capture_output=True, text=True, timeout=60)
        assert f"is in use by pid {os.getpid()} on host" in r.stdout
    r = subprocess.run([sys.executable, "-c", code, str(tmp_path)], capture_output=True, text=True, timeout=60)
    assert r.stdout.strip() == "got it"


def test_a_run_folder_in_use_is_not_touched(tmp_path):
    from conncbf.pipeline.config import compose
    from conncbf.pipeline.runner import execute

    cfg = compose(["task=disgregative", "robots.layout=disgregative_4", "sim.T=0.1", "sim.dt=0.05",
                   "output.run_id=x", "output.sweep_id=s"])
    code = (
        "import sys, time; from conncbf.pipeline.locks import locked\n"
        "with locked(sys.argv[1], 'run'):\n    print('held', flush=True); time.sleep(60)\n"
    )
    q = subprocess.Popen([sys.executable, "-c", code, str(tmp_path)], stdout=subprocess.PIPE, text=True)
    try:
        assert q.stdout.readline().strip() == "held"
        m = execute(cfg, tmp_path, "x", [])
        assert m["status"] == "locked" and f"pid {q.pid}" in m["error"]
        assert not (tmp_path / "manifest.json").exists()
        with pytest.raises(LockedError), locked(tmp_path, "run"):
            pass
    finally:
        q.kill()
        q.wait()
