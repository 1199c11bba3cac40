"""Run logs: incremental, atomic, readable after SIGKILL."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from cabletree.errors import ConfigError
from cabletree.runlog import RunLog, read_log


def test_round_trip_with_numpy_and_non_finite_values(tmp_path):
    with RunLog(tmp_path / "log", flush_every=3, meta={"seed": 7}) as log:
        for i in range(10):
            log.tick({"t": i * 0.008, "y": np.float32(0.001 * i),
                      "cmd": np.array([1.0, 2.0]), "bad": math.nan, "ok": True})
        log.frame("moving", 3, np.full((24, 32, 3), 100, np.uint8))
        log.summary({"status": "SUCCESS"})
    out = read_log(tmp_path / "log")
    assert out.meta == {"seed": 7} and out.complete
    assert len(out.ticks) == 10
    assert out.ticks[4]["cmd"] == [1.0, 2.0] and out.ticks[4]["bad"] is None
    np.testing.assert_allclose(out.column("y"), 0.001 * np.arange(10), rtol=1e-6)
    assert out.frames[0][:2] == ("moving", 3)


def test_unflushed_records_are_not_visible_until_flush(tmp_path):
    log = RunLog(tmp_path / "log", flush_every=100)
    log.tick({"t": 0.0})
    assert read_log(tmp_path / "log").ticks == []
    log.flush()
    assert len(read_log(tmp_path / "log").ticks) == 1
    assert not read_log(tmp_path / "log").complete


def test_not_a_log(tmp_path):
    with pytest.raises(ConfigError, match="not a cabletree run log"):
        read_log(tmp_path)


def test_sigkill_leaves_a_readable_partial_log(tmp_path):
    """A writer killed mid-run leaves every chunk it finished, and no broken file."""
    logdir = tmp_path / "log"
    script = textwrap.dedent(f"""
        import sys, time
        from cabletree.runlog import RunLog
        log = RunLog({str(logdir)!r}, flush_every=10, meta={{"what": "kill test"}})
        i = 0
        while True:
            log.tick({{"i": i, "payload": "x" * 200}})
            if i == 35:
                print("ready", flush=True)
            i += 1
            if i > 35:
                time.sleep(0.0005)
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONPATH": os.getcwd()})
    try:
        assert proc.stdout.readline().strip() == "ready"
        time.sleep(0.3)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    out = read_log(logdir)
    assert not out.complete
    n = len(out.ticks)
    assert n >= 30 and n % 10 == 0
    assert [t["i"] for t in out.ticks] == list(range(n))


def test_atomic_writes_replace_whole_files_with_the_umask_mode(tmp_path, monkeypatch):
    from cabletree import runlog

    current = os.umask(0)
    os.umask(current)
    assert current == runlog._UMASK  # read on import
    path = tmp_path / "sub" / "f.json"
    runlog.atomic_write_text(path, "première\n")  # the directory is made
    assert path.read_bytes() == "première\n".encode()
    assert path.stat().st_mode & 0o777 == 0o666 & ~current  # not mkstemp's 0600
    monkeypatch.setattr(runlog, "_UMASK", 0o027)
    runlog.atomic_write_bytes(path, b"\x00\x01")
    assert path.read_bytes() == b"\x00\x01"
    assert path.stat().st_mode & 0o777 == 0o640
    with pytest.raises(IsADirectoryError):
        runlog.atomic_write_bytes(tmp_path / "sub", b"x")  # a directory is never replaced
    assert sorted(p.name for p in (tmp_path / "sub").iterdir()) == ["f.json"]  # no temporary
