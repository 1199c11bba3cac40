"""``cabletree run --backend real --dry-run`` and ``--speed-fraction`` against the emulators:
the grippers and cameras live, the arm read and never sent a motion; the speed slider set
through ur_rtde's IO interface and read back."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rtde_control")
pytest.importorskip("dynamixel_sdk")

from peers.camera_emulator import write_videos
from peers.dynamixel_emulator import DynamixelBus, Servo, patient_sdk

from cabletree.backends.real import open_real_backend
from cabletree.backends.real.arm import URArm, set_speed_slider
from cabletree.backends.real.gripper import ADDR
from cabletree.hil.ur import EmulatorProcess, ports_free
from cabletree.types import Pose

HOST = "127.0.0.63"
ROOT = Path(__file__).resolve().parents[1]
MOTION = {"speedL", "moveL", "servoL", "speedStop", "stopL", "servoStop", "setTcp"}
HARDWARE = """\
arm: {{host: {host}, connect_timeout_s: 3}}
moving_gripper: {{port: {port}, id: 1, zero_offset_ticks: 500, m_per_tick: 3.0e-5}}
fixed_gripper: {{port: {port}, id: 2, zero_offset_ticks: 500, m_per_tick: 3.0e-5}}
sensors:
  moving: {{source: moving.avi, reference_frames: 2}}
  fixed: {{source: fixed.avi, reference_frames: 2}}
landmarks:
  jack: [0.32, 0.02, 0.40, 0.0, 3.141592653589793, 0.0]
  fixed_gripper: [0.0, 0.0, 0.30, 0.0, 0.0, 0.0]
"""
TREE = """\
cabletree: 1
main: task
trees:
  task:
    sequence:
      name: task
      memory: true
      children:
        - behaviour: MoveToJack
          name: over the jack
          params: {landmark: jack, offset_m: [0.0, 0.0, 0.0], speed_m_s: 0.01}
"""


@pytest.fixture(autouse=True)
def patient_bus(monkeypatch):
    """As in test_real_backend: give the in-process servo emulator time to answer."""
    with patient_sdk(monkeypatch):
        yield


@pytest.fixture(scope="module")
def emulator():
    if not ports_free(HOST):
        pytest.skip(f"UR ports on {HOST} are in use")
    emu = EmulatorProcess(HOST, lifetime_s=120.0)
    yield emu
    emu.kill()


@pytest.fixture
def bus():
    b = DynamixelBus([Servo(1, 1000), Servo(2, 1000)])
    yield b
    b.close()


@pytest.fixture
def hardware_file(tmp_path, emulator, bus) -> Path:
    emulator.request("clear")
    emulator.request("set_pose", pose=[0.3, 0.0, 0.4, 0.0, np.pi, 0.0])
    write_videos(tmp_path, 340, 260)
    p = tmp_path / "hardware.yaml"
    p.write_text(HARDWARE.format(host=HOST, port=bus.port))
    return p


def test_a_dry_run_drives_the_grippers_and_never_the_arm(hardware_file, emulator, bus):
    n0 = len(emulator.state()["log"])
    before = emulator.state()["pose"]
    with open_real_backend(str(hardware_file), dry_run=True) as backend:
        arm = backend.arm
        assert np.allclose(arm.tcp_pose().position, [0.3, 0.0, 0.4])  # the robot's own state
        for _ in range(5):
            arm.set_tcp_velocity([0.02, 0.0, 0.0, 0.0, 0.0, 0.0], 0.05)
        arm.move_to(Pose(0.35, 0.0, 0.4, 0.0, np.pi, 0.0), 0.05)
        arm.stop()
        assert np.allclose(arm.tcp_pose().position, [0.3, 0.0, 0.4])  # not advanced
        backend.moving_gripper.command_width(0.02, 300.0)  # the grippers are live
        assert backend.sensors["moving"].read().image.shape == (240, 320, 3)
        cmds = [c["cmd"] for c in arm.commands]
        assert cmds.count("speedL") == 5 and "moveL" in cmds and "stop" in cmds
        assert arm.commands[0]["twist"][0] == pytest.approx(0.02, abs=0.02)
    state = emulator.state()
    assert not MOTION & {e["cmd"] for e in state["log"][n0:]}
    assert not state["program_running"] and state["pose"] == before
    assert bus.read(1, ADDR.goal_position, 4) == 500 + round(0.02 / 3.0e-5)


def test_cli_dry_run_watches_a_tree_without_moving_the_arm(hardware_file, emulator, tmp_path):
    tree = tmp_path / "to_jack.yaml"
    tree.write_text(TREE)
    n0 = len(emulator.state()["log"])
    started = sum("program started" in e for e in emulator.state()["events"])
    proc = subprocess.run(
        [sys.executable, "-m", "cabletree.cli", "run", str(tree), "--backend", "real",
         "--hardware", str(hardware_file), "--dry-run", "--max-time", "1.5", "--json",
         "--log", str(tmp_path / "log")],
        capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert "Traceback" not in proc.stderr, proc.stderr
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["dry_run"]["by_command"]["speedL"] > 10, out["dry_run"]
    lines = (tmp_path / "log" / "arm_commands.jsonl").read_text().splitlines()
    assert len(lines) == out["dry_run"]["withheld_commands"]
    assert json.loads(lines[0])["cmd"] in ("speedL", "stop")
    state = emulator.state()
    assert not MOTION & {e["cmd"] for e in state["log"][n0:]}
    assert sum("program started" in e for e in state["events"]) == started  # no script at all
    assert np.allclose(state["pose"][:3], [0.3, 0.0, 0.4]) and np.allclose(state["twist"], 0.0)


def test_the_speed_slider_scales_the_arms_motion(emulator):
    emulator.request("clear")
    assert set_speed_slider(HOST, 0.25) == pytest.approx(0.25)
    assert emulator.state()["speed_slider"] == pytest.approx(0.25)
    arm = URArm(HOST, None)
    try:
        start = emulator.state()["pose"][0]
        t0 = time.monotonic()
        arm.move_to(Pose(start + 0.01, 0.0, 0.4, 0.0, np.pi, 0.0), 0.05, 0.5)
        took = time.monotonic() - t0
        assert emulator.state()["pose"][0] == pytest.approx(start + 0.01, abs=1e-4)
        assert took > 0.6  # 0.01 m at 0.05 m/s is 0.2 s at full speed, 0.8 s at a quarter
    finally:
        arm.close()
    assert set_speed_slider(HOST, 1.0) == pytest.approx(1.0)
    with pytest.raises(ValueError, match=r"\(0, 1\]"):
        set_speed_slider(HOST, 1.5)


def test_cli_speed_fraction_sets_the_slider_and_rejects_bad_values(hardware_file, emulator,
                                                                   tmp_path):
    tree = tmp_path / "to_jack.yaml"
    tree.write_text(TREE)
    base = [sys.executable, "-m", "cabletree.cli", "run", str(tree), "--backend", "real",
            "--hardware", str(hardware_file), "--dry-run", "--max-time", "0.5", "--json"]
    proc = subprocess.run([*base, "--speed-fraction", "0.3"], capture_output=True, text=True,
                          timeout=60, cwd=ROOT)
    assert json.loads(proc.stdout.strip().splitlines()[-1])["speed_fraction"] == 0.3, proc.stderr
    assert emulator.state()["speed_slider"] == pytest.approx(0.3)
    for bad in ("0", "1.5", "nan"):
        proc = subprocess.run([*base, "--speed-fraction", bad], capture_output=True, text=True,
                              timeout=60, cwd=ROOT)
        assert proc.returncode == 2 and "--speed-fraction must be in (0, 1]" in proc.stderr
        assert "Traceback" not in proc.stderr
    sim = subprocess.run([sys.executable, "-m", "cabletree.cli", "run", str(tree), "--dry-run"],
                         capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert sim.returncode == 2 and "for the real backend" in sim.stderr
    set_speed_slider(HOST, 1.0)
