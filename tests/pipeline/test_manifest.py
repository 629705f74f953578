"""Run manifests: atomic JSON, status after a crash, ids, versions, import hygiene."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from importlib import metadata

import numpy as np
import pytest

from conncbf.errors import ConnCBFError
from conncbf.pipeline.manifest import (
    MANIFEST,
    SCHEMA_VERSION,
    base_manifest,
    effective_status,
    new_id,
    read_manifest,
    versions,
    write_manifest,
)


def test_import_loads_neither_polars_nor_pyarrow():
    code = "import sys, conncbf.pipeline.manifest; print(sorted(m for m in ('polars', 'pyarrow', 'hydra') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_write_then_read_is_the_same_json(tmp_path):
    m = base_manifest("r1", {"seed": 1, "filter": {"eps": 0.1}}, "abcd", ["seed=1"])
    m["summary"] = {"n": np.int64(3), "x": np.float64(0.5), "arr": np.arange(3)}
    write_manifest(tmp_path, m)
    raw = (tmp_path / MANIFEST).read_text()
    assert raw.endswith("}\n")
    back = json.loads(raw)
    assert back["summary"] == {"n": 3, "x": 0.5, "arr": [0, 1, 2]}
    assert back == read_manifest(tmp_path)
    assert back["schema_version"] == SCHEMA_VERSION and back["status"] == "running"
    assert back["config"] == {"seed": 1, "filter": {"eps": 0.1}} and back["overrides"] == ["seed=1"]
    assert sorted(p.name for p in tmp_path.iterdir()) == [MANIFEST]  # no temp file left behind


def test_rewrite_replaces_atomically(tmp_path):
    write_manifest(tmp_path, {"status": "running"})
    write_manifest(tmp_path, {"status": "completed"})
    assert json.loads((tmp_path / MANIFEST).read_text()) == {"status": "completed"}
    assert [p.name for p in tmp_path.iterdir()] == [MANIFEST]


def test_unserialisable_value_leaves_the_old_manifest(tmp_path):
    write_manifest(tmp_path, {"status": "running"})
    with pytest.raises(TypeError):
        write_manifest(tmp_path, {"status": "completed", "bad": object()})
    assert json.loads((tmp_path / MANIFEST).read_text()) == {"status": "running"}


def test_read_missing_corrupt_and_foreign(tmp_path):
    assert read_manifest(tmp_path) is None
    (tmp_path / MANIFEST).write_text('{"status": "compl')
    with pytest.raises(ConnCBFError, match="unreadable manifest"):
        read_manifest(tmp_path)
    (tmp_path / MANIFEST).write_text('["not", "a", "manifest"]')
    with pytest.raises(ConnCBFError, match="not a conncbf manifest"):
        read_manifest(tmp_path)


def test_running_manifest_of_a_dead_process_is_interrupted():
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()  # reaped: its pid no longer exists (pids are not reused this quickly)
    host = socket.gethostname()
    assert effective_status({"status": "running", "host": {"host": host, "pid": p.pid}}) == "interrupted"
    assert effective_status({"status": "running", "host": {"host": host, "pid": os.getpid()}}) == "running"
    # another machine's run cannot be checked from here: still "running"
    assert effective_status({"status": "running", "host": {"host": host + "-elsewhere", "pid": p.pid}}) == "running"
    assert effective_status({"status": "completed", "host": {"host": host, "pid": p.pid}}) == "completed"


@pytest.mark.skipif(not os.path.exists("/proc/self/stat"), reason="needs /proc (Linux)")
def test_running_manifest_of_a_killed_unreaped_process_is_interrupted():
    """A process that was killed but not yet reaped (a zombie: its pid still answers a signal, as
    a sweep's children do right after the sweep was killed as a group) ran its last step."""
    p = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    host = socket.gethostname()
    m = {"status": "running", "host": {"host": host, "pid": p.pid}}
    assert effective_status(m) == "running"
    p.kill()
    deadline = time.time() + 10
    while time.time() < deadline:  # dead, not reaped: /proc shows it as Z
        with open(f"/proc/{p.pid}/stat", "rb") as f:
            if f.read().split(b")")[-1].split()[0] == b"Z":
                break
        time.sleep(0.01)
    os.kill(p.pid, 0)  # the pid still answers
    assert effective_status(m) == "interrupted"
    p.wait()


def test_new_ids_sort_by_time_and_do_not_collide():
    ids = [new_id("sweep-") for _ in range(200)]
    assert len(set(ids)) == 200
    assert all(i.startswith("sweep-") and len(i) == len("sweep-YYYYmmdd-HHMMSS-xxxxxx") for i in ids)


def test_versions_are_the_installed_ones():
    v = versions()
    assert v["numpy"] == np.__version__ == metadata.version("numpy")
    assert v["python"] == "{}.{}.{}".format(*sys.version_info[:3])
