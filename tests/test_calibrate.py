"""``cabletree calibrate gripper | tactile | landmark`` against the emulators, the operator's
answers given on stdin; and the in-place YAML edit they write with (comments kept)."""

from __future__ import annotations

import shutil
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from cabletree.config_edit import render, set_values
from cabletree.errors import ConfigError

ROOT = Path(__file__).resolve().parents[1]
HOST = "127.0.0.64"


def cabletree(*args: str, stdin: str = "") -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cabletree.cli", *args], input=stdin,
                          capture_output=True, text=True, timeout=90, cwd=ROOT)


class Operator:
    """Drives an interactive command: waits for a prompt, acts, answers with a line."""

    def __init__(self, *args: str):
        self.proc = subprocess.Popen([sys.executable, "-m", "cabletree.cli", *args],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True, bufsize=1, cwd=ROOT)
        self.seen: list[str] = []

    def wait_for(self, text: str) -> str:
        while True:
            line = self.proc.stdout.readline()
            if not line:
                raise AssertionError(f"ended before {text!r}: {self.seen} "
                                     f"{self.proc.stderr.read()}")
            self.seen.append(line)
            if text in line:
                return line

    def answer(self, line: str = "") -> None:
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()

    def finish(self) -> tuple[int, str, str]:
        out, err = self.proc.communicate(timeout=60)
        return self.proc.returncode, "".join(self.seen) + out, err

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.communicate()


# ----------------------------------------------------------------------------- YAML edit


def test_set_values_keeps_comments_layout_and_other_values(tmp_path):
    p = tmp_path / "hardware.yaml"
    shutil.copyfile(ROOT / "examples" / "hardware.yaml", p)
    before = p.read_text()
    set_values(p, {"moving_gripper.zero_offset_ticks": 71.5,
                   "moving_gripper.m_per_tick": 3e-05,
                   "landmarks.jack": [0.4, 0.1, 0.2, 0.0, 3.14159, 0.0]})
    after = p.read_text()
    comments = [line.split("#", 1)[1] for line in before.splitlines() if "#" in line]
    assert all(c in after for c in comments)
    assert len(after.splitlines()) == len(before.splitlines())
    assert "  zero_offset_ticks: 71.5   # servo position with the fingers" in after
    data = yaml.safe_load(after)
    assert data["moving_gripper"]["m_per_tick"] == 3e-05  # a float, not the string "3e-05"
    assert data["landmarks"]["jack"][4] == 3.14159
    assert data["fixed_gripper"] == yaml.safe_load(before)["fixed_gripper"]


def test_set_values_adds_missing_keys_to_flow_and_block_mappings(tmp_path):
    p = tmp_path / "h.yaml"
    p.write_text("# the lab\narm: {host: x}  # the arm\ngripper: {port: /dev/x, id: 1}\n"
                 "landmarks:\n  jack:\n    - 1\n    - 2\n  # keep me\n")
    set_values(p, {"gripper.m_per_tick": -2.5e-5, "landmarks.jack": [1.5, 2.5],
                   "landmarks.fixed_gripper": [3.0], "sensors.moving.calibration": "c.npz"})
    text = p.read_text()
    assert "# the lab" in text and "# the arm" in text and "# keep me" in text
    assert "gripper: {port: /dev/x, id: 1, m_per_tick: -2.5e-05}" in text
    data = yaml.safe_load(text)
    assert data["landmarks"] == {"jack": [1.5, 2.5], "fixed_gripper": [3.0]}
    assert data["sensors"]["moving"]["calibration"] == "c.npz"


def test_set_values_names_the_file_and_key_it_cannot_set(tmp_path):
    p = tmp_path / "h.yaml"
    p.write_text("arm: 3\n")
    with pytest.raises(ConfigError, match=r"h\.yaml.*arm"):
        set_values(p, {"arm.host": "x"})
    assert p.read_text() == "arm: 3\n"
    assert render(3e-5) == "3.0e-05" and render([1, 2.0]) == "[1, 2.0]"


# ----------------------------------------------------------------------------- gripper

GRIPPER_FILE = """\
# gripper on the arm: calibrated by 'cabletree calibrate gripper'
moving_gripper:
  port: {port}
  id: 1
  zero_offset_ticks: 50     # measured with the fingers touching
  m_per_tick: 2.4e-5        # finger opening per tick
  max_width_m: 0.08
"""
TRUE_ZERO, TRUE_M_PER_TICK = 120.0, 2.5e-5


def test_fit_gripper_recovers_the_line():
    from cabletree.cli.calibrate import fit_gripper

    widths = [0.01, 0.02, 0.04]
    ticks = [TRUE_ZERO + w / TRUE_M_PER_TICK for w in widths]
    zero, m, residual = fit_gripper(widths, ticks)
    assert zero == pytest.approx(TRUE_ZERO) and m == pytest.approx(TRUE_M_PER_TICK)
    assert residual < 1e-9
    with pytest.raises(ConfigError, match="two different"):
        fit_gripper([0.01, 0.01], [500.0, 501.0])


@pytest.fixture
def bus():
    pytest.importorskip("dynamixel_sdk")
    from peers.dynamixel_emulator import DynamixelBus, Servo

    b = DynamixelBus([Servo(1, 1000)])
    yield b
    b.close()


def test_calibrate_gripper_fits_gauges_given_on_stdin(tmp_path, bus):
    p = tmp_path / "hardware.yaml"
    p.write_text(GRIPPER_FILE.format(port=bus.port))
    op = Operator("calibrate", "gripper", "--hardware", str(p), "--which", "moving")
    servo = bus.servos[1]
    try:
        for width_mm in (10, 20, 40):
            op.wait_for("its width in mm")
            op.answer(str(width_mm))
            op.wait_for(f"place the {width_mm:g} mm gauge")
            servo.block_at_ticks = TRUE_ZERO + width_mm / 1000.0 / TRUE_M_PER_TICK
            op.answer()
        op.wait_for("its width in mm")
        op.answer("")  # done
        status, out, err = op.finish()
    finally:
        op.kill()
    assert status == 0, out + err
    assert "3 gauges" in out and "written to" in out
    data = yaml.safe_load(p.read_text())["moving_gripper"]
    assert data["zero_offset_ticks"] == pytest.approx(TRUE_ZERO, abs=2.0)
    assert data["m_per_tick"] == pytest.approx(TRUE_M_PER_TICK, rel=0.01)
    assert "# measured with the fingers touching" in p.read_text()
    assert "# gripper on the arm" in p.read_text()
    assert bus.read(1, 64, 1) == 0  # torque left off


def test_calibrate_gripper_refuses_a_fit_beyond_one_turn(tmp_path, bus):
    p = tmp_path / "hardware.yaml"
    p.write_text(GRIPPER_FILE.format(port=bus.port).replace("max_width_m: 0.08",
                                                            "max_width_m: 0.12"))
    before = p.read_text()
    op = Operator("calibrate", "gripper", "--hardware", str(p), "--which", "moving",
                  "--widths", "0.01,0.03")
    servo = bus.servos[1]
    try:
        for width in (0.01, 0.03):
            op.wait_for("place the")
            servo.block_at_ticks = TRUE_ZERO + width / TRUE_M_PER_TICK
            op.answer()
        status, _out, err = op.finish()
    finally:
        op.kill()
    assert status == 2 and "one turn" in err and "Traceback" not in err
    assert p.read_text() == before


def test_calibrate_gripper_rejects_bad_widths(tmp_path):
    p = tmp_path / "hardware.yaml"
    p.write_text(GRIPPER_FILE.format(port="/dev/null"))
    proc = cabletree("calibrate", "gripper", "--hardware", str(p), "--which", "moving",
                     "--widths", "0.01,abc")
    assert proc.returncode == 2 and "--widths" in proc.stderr
    assert "Traceback" not in proc.stderr


# ----------------------------------------------------------------------------- tactile


def _write_presses(d: Path, n: int, radius: float) -> None:
    from cabletree.types import SensorGeometry
    from tests.test_perception_shapes import ball, flat_reference, pad_grid, shade

    g = SensorGeometry()
    ref = flat_reference(g)
    X, Y = pad_grid(g)
    rng = np.random.default_rng(3)
    d.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(d / "reference.png"), cv2.cvtColor(ref, cv2.COLOR_RGB2BGR))
    for i in range(n):
        depth = rng.uniform(0.25e-3, 0.6e-3)
        _, gx, gy, _ = ball(X, Y, radius, depth, rng.uniform(-6e-3, 6e-3),
                            rng.uniform(-4e-3, 4e-3))
        image = shade(ref, gx, gy, rng)
        cv2.imwrite(str(d / f"press_{i:02d}.png"), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))


def test_calibrate_tactile_from_recorded_frames(tmp_path):
    from peers.camera_emulator import write_videos

    from cabletree.perception.calibration import Calibration

    write_videos(tmp_path)
    p = tmp_path / "hardware.yaml"
    p.write_text("sensors:\n  moving:   # the arm's finger\n    source: moving.avi\n"
                 "  fixed: {source: fixed.avi}\n")
    _write_presses(tmp_path / "frames", 12, 2e-3)
    proc = cabletree("calibrate", "tactile", "--hardware", str(p), "--which", "moving",
                     "--ball-radius", "0.002", "--frames", str(tmp_path / "frames"))
    assert proc.returncode == 0, proc.stderr
    assert "12 presses" in proc.stdout and "rms slope residual" in proc.stdout
    residual = float(proc.stdout.split("rms slope residual ")[1].split()[0])
    assert residual < 0.1
    assert "# the arm's finger" in p.read_text()
    assert yaml.safe_load(p.read_text())["sensors"]["moving"]["calibration"] == \
        "calibration/moving.npz"
    calib = Calibration.load(tmp_path / "calibration" / "moving.npz")
    assert calib.reference.shape == (240, 320, 3)


def test_calibrate_tactile_without_contact_is_a_clear_error(tmp_path):
    from peers.camera_emulator import write_videos

    write_videos(tmp_path)
    p = tmp_path / "hardware.yaml"
    p.write_text("sensors:\n  moving: {source: moving.avi}\n")
    # the video shows a plain, untouched gel: prompted presses find no contact
    proc = cabletree("calibrate", "tactile", "--hardware", str(p), "--which", "moving",
                     "--ball-radius", "0.002", "--presses", "2", stdin="\n\n\n")
    assert "keep the gel untouched" in proc.stdout and "press 2 of 2" in proc.stdout
    assert proc.returncode == 2 and "no contact" in proc.stderr
    assert "Traceback" not in proc.stderr
    bad = cabletree("calibrate", "tactile", "--hardware", str(p), "--which", "moving",
                    "--ball-radius", "-1")
    assert bad.returncode == 2 and "--ball-radius" in bad.stderr


# ----------------------------------------------------------------------------- landmark


@pytest.fixture(scope="module")
def emulator():
    pytest.importorskip("rtde_control")
    from cabletree.hil.ur import EmulatorProcess, ports_free

    if not ports_free(HOST):
        pytest.skip(f"UR ports on {HOST} are in use")
    emu = EmulatorProcess(HOST, lifetime_s=90.0)
    yield emu
    emu.kill()


def test_calibrate_landmark_records_the_hand_guided_pose(tmp_path, emulator):
    p = tmp_path / "hardware.yaml"
    p.write_text(f"arm: {{host: {HOST}, connect_timeout_s: 3}}  # the UR5\n"
                 "landmarks:\n  fixed_gripper: [0.0, 0.0, 0.3, 0.0, 0.0, 0.0]  # measured\n")
    jack = [0.42, 0.13, 0.21, 0.0, 3.1, 0.05]
    assert emulator.request("hand_guide", pose=jack)["ok"] is False  # no freedrive yet
    n0 = len(emulator.state()["log"])
    op = Operator("calibrate", "landmark", "--hardware", str(p), "--name", "jack")
    try:
        op.wait_for("freedrive on")
        assert emulator.request("hand_guide", pose=jack)["ok"] is True
        time.sleep(0.3)  # the operator lets go, then presses Enter
        op.answer()
        status, out, err = op.finish()
    finally:
        op.kill()
    assert status == 0, out + err
    data = yaml.safe_load(p.read_text())
    assert data["landmarks"]["jack"] == pytest.approx(jack, abs=1e-6)
    assert data["landmarks"]["fixed_gripper"] == [0.0, 0.0, 0.3, 0.0, 0.0, 0.0]
    assert "# the UR5" in p.read_text() and "# measured" in p.read_text()
    cmds = [e["cmd"] for e in emulator.state()["log"][n0:]]
    assert "teachMode" in cmds and "endTeachMode" in cmds
    assert not {"speedL", "moveL", "servoL"} & set(cmds)
    assert not emulator.state()["teach"]


def test_calibrate_landmark_of_an_unreachable_robot_names_it(tmp_path):
    p = tmp_path / "hardware.yaml"
    p.write_text("arm: {host: 127.0.0.6, connect_timeout_s: 1}\n")
    proc = cabletree("calibrate", "landmark", "--hardware", str(p), "--name", "jack")
    assert proc.returncode == 2 and "127.0.0.6" in proc.stderr
    assert "Traceback" not in proc.stderr
