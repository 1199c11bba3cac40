"""Replay figures from run logs, including a run killed with SIGKILL mid-way."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from cabletree.runlog import read_log
from cabletree.viz import replay

ROOT = Path(__file__).resolve().parent.parent


def _not_blank(path: Path) -> None:
    img = cv2.imread(str(path))
    assert img is not None, path
    assert img.shape[0] > 100 and img.shape[1] > 100
    assert img.std() > 15, f"{path.name} looks blank"
    # more than the white background and one colour: something was drawn
    assert len(np.unique(img.reshape(-1, 3) // 32, axis=0)) > 8


@pytest.fixture(scope="module")
def killed_log(tmp_path_factory) -> Path:
    """A sim run of the follow tree killed with SIGKILL after a few seconds of sim time."""
    logdir = tmp_path_factory.mktemp("killed") / "log"
    proc = subprocess.Popen(
        [sys.executable, "-m", "cabletree.cli", "run", str(ROOT / "trees" / "follow_cable.yaml"),
         "--cable", "usb_nylon", "--controller", "p", "--seed", "2", "--log", str(logdir)],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, stdin=subprocess.DEVNULL,
        env={**os.environ, "OMP_NUM_THREADS": "1"})
    try:
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline and proc.poll() is None:
            if len(list((logdir / "ticks").glob("*.jsonl"))) >= 3 and \
                    list((logdir / "frames").glob("moving-*.png")):
                break
            time.sleep(0.2)
        assert proc.poll() is None, "the run ended before it could be killed"
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    return logdir


def test_a_killed_run_leaves_a_readable_log(killed_log):
    log = read_log(killed_log)
    assert not log.complete
    assert len(log.ticks) >= 3 * 125 and len(log.ticks) % 125 == 0  # whole chunks only
    t = log.column("t")
    assert np.all(np.diff(t) > 0)
    tick = log.ticks[-1]
    for key in ("tcp", "cmd", "moving_width_m", "est_moving", "state", "d_target", "truth"):
        assert key in tick, key
    assert log.meta["cable"] == "usb_nylon"


def test_replay_draws_every_figure_from_the_killed_run(killed_log, tmp_path):
    figures = replay(killed_log, tmp_path)
    assert sorted(f.name for f in figures) == ["tactile.png", "time_series.png", "top_view.png"]
    for f in figures:
        _not_blank(f)


def test_replay_cli_on_a_non_log_is_a_clear_error(tmp_path):
    out = subprocess.run([sys.executable, "-m", "cabletree.cli", "replay", str(tmp_path),
                          "--out", str(tmp_path / "o")], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 2 and "not a cabletree run log" in out.stderr
    assert "Traceback" not in out.stderr


def test_record_and_verbose(tmp_path):
    video = tmp_path / "run.mp4"
    out = subprocess.run(
        [sys.executable, "-m", "cabletree.cli", "run", str(ROOT / "trees" / "follow_cable.yaml"),
         "--cable", "usb_nylon", "--controller", "p", "--seed", "2", "--max-time", "1.6",
         "--record", str(video), "--verbose", "--json", "--tactile-drop", "0.1"],
        capture_output=True, text=True, timeout=300, stdin=subprocess.DEVNULL)
    assert out.returncode in (0, 1), out.stderr[-2000:]
    assert out.stderr.count("--- t = ") == 2  # t = 0 and 1 s of backend time
    assert "FollowCable" in out.stderr
    cap = cv2.VideoCapture(str(video))
    frames = []
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        frames.append(frame)
    assert len(frames) >= 15  # 10 fps of sim time
    last = frames[-1]
    assert last.shape == (480, 800, 3)
    assert last[:, :480].std() > 5 and last[:, 480:].std() > 15  # scene and tactile drawn


def test_bad_fault_options_exit_2(tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "cabletree.cli", "run", str(ROOT / "trees" / "follow_cable.yaml"),
         "--tactile-drop", "1.5"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and "--tactile-drop" in out.stderr
    assert "Traceback" not in out.stderr
