"""RealBackend end to end: the real ur_rtde and dynamixel-sdk clients against the emulators,
cameras on generated video files, configured from a hardware file."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import py_trees
import pytest

pytest.importorskip("rtde_control")
pytest.importorskip("dynamixel_sdk")

from peers.camera_emulator import write_videos
from peers.dynamixel_emulator import DynamixelBus, Servo, patient_sdk, wait_until

from cabletree.backends.real import RealBackend, open_real_backend
from cabletree.backends.real.gripper import ADDR
from cabletree.errors import HardwareError, SafetyError
from cabletree.hil.ur import EmulatorProcess, ports_free

HOST = "127.0.0.44"
ROOT = Path(__file__).resolve().parents[1]

HARDWARE = """\
arm:
  host: {host}
  frequency_hz: 125
  connect_timeout_s: 3
moving_gripper: {{port: {port}, id: 1, zero_offset_ticks: 500, m_per_tick: 3.0e-5,
                 max_current_ma: 500}}
fixed_gripper: {{port: {port}, id: 2, zero_offset_ticks: 500, m_per_tick: 3.0e-5}}
sensors:
  moving: {{source: moving.avi, crop_px: 10, reference_frames: 3}}
  fixed: {{source: fixed.avi, reference_frames: 3}}
landmarks:
  jack: [0.32, 0.02, 0.40, 0.0, 3.141592653589793, 0.0]
"""


@pytest.fixture(autouse=True)
def patient_bus(monkeypatch):
    """As in test_real_gripper: give the in-process servo emulator time to answer."""
    with patient_sdk(monkeypatch):
        yield


@pytest.fixture(scope="module")
def emulator():
    if not ports_free(HOST):
        pytest.skip(f"UR ports on {HOST} are in use")
    emu = EmulatorProcess(HOST, lifetime_s=90.0)
    yield emu
    emu.kill()


@pytest.fixture
def bus():
    b = DynamixelBus([Servo(1, 1800), Servo(2, 1800)])
    yield b
    b.close()


@pytest.fixture(scope="module")
def videos(tmp_path_factory) -> Path:
    return write_videos(tmp_path_factory.mktemp("hw"), 340, 260)


@pytest.fixture
def hardware_file(videos, bus, emulator) -> Path:
    emulator.request("clear")
    emulator.request("set_pose", pose=[0.3, 0.0, 0.4, 0.0, np.pi, 0.0])
    p = videos / "hardware.yaml"
    p.write_text(HARDWARE.format(host=HOST, port=bus.port))
    return p


def log_of(emulator, cmd: str) -> list[dict]:
    return [e for e in emulator.state()["log"] if e["cmd"] == cmd]


def test_opens_every_part_and_closes_safely(hardware_file, emulator, bus):
    with open_real_backend(str(hardware_file)) as backend:
        assert backend.name == "real"
        assert np.allclose(backend.arm.tcp_pose().position, [0.3, 0.0, 0.4])
        assert backend.landmarks()["jack"].x == pytest.approx(0.32)
        backend.moving_gripper.command_width(0.02, 300.0)
        backend.fixed_gripper.command_width(0.01)
        assert wait_until(lambda: abs(backend.moving_gripper.width() - 0.02) < 5e-5, 3.0)
        frame = backend.sensors["moving"].read()
        assert frame.image.shape == (240, 320, 3) and frame.sensor == "moving"
        assert backend.sensors["fixed"].reference().image.shape == (240, 320, 3)
        t0 = backend.clock.now()
        backend.clock.sleep(0.05)
        assert backend.clock.now() - t0 >= 0.05
        backend.reset(seed=3)
        assert backend.clock.now() < 0.05
        for _ in range(10):
            backend.arm.set_tcp_velocity([0.02, 0, 0, 0, 0, 0], 0.05)
            time.sleep(0.008)
        goal = bus.read(1, ADDR.goal_position, 4)
    # leaving the block: arm stopped, control script stopped, grippers kept their targets
    assert log_of(emulator, "speedStop") and log_of(emulator, "stopScript")
    assert not emulator.state()["program_running"]
    assert bus.read(1, ADDR.goal_position, 4) == goal == 500 + round(0.02 / 3.0e-5)


def test_a_failing_part_closes_the_parts_already_open(hardware_file, emulator):
    text = hardware_file.read_text().replace("fixed_gripper: {port: ", "fixed_gripper: {port: "
                                             "/dev/nonexistent-")
    hardware_file.write_text(text)
    n_stop = len(log_of(emulator, "stopScript"))
    with pytest.raises(HardwareError, match="/dev/nonexistent-"):
        open_real_backend(str(hardware_file))
    assert len(log_of(emulator, "stopScript")) == n_stop + 1  # the arm was released again


def test_unreachable_robot_fails_within_30s_naming_the_host(videos):
    p = videos / "unreachable.yaml"  # next to the videos it names: the loader checks them
    # nothing listens on 127.0.0.2; the gripper ports do not exist either: the arm comes first
    p.write_text(HARDWARE.format(host="127.0.0.2", port="/dev/nonexistent-bus"))
    t0 = time.monotonic()
    with pytest.raises(HardwareError, match=r"UR robot at 127\.0\.0\.2"):
        RealBackend.from_file(p)
    assert time.monotonic() - t0 < 30.0


def test_protective_stop_fails_a_tree_cleanly(hardware_file, emulator):
    from cabletree.behaviours import registry
    from cabletree.skills.context import RobotContext, RunConfig

    with open_real_backend(str(hardware_file)) as backend:
        context = RobotContext(backend, RunConfig(control_rate_hz=125.0))
        spec = registry.get("MoveToJack")
        node = spec.cls(name="to jack", context=context, landmark="jack",
                        offset_m=(0.0, 0.0, 0.0), speed_m_s=0.02, tolerance_m=5e-4,
                        timeout_s=30.0)
        node.setup_ports(port_remappings={"jack_pose": "/jack_pose"})
        root = py_trees.composites.Sequence("task", memory=True, children=[node])
        tree = py_trees.trees.BehaviourTree(root)
        with pytest.raises(SafetyError, match=f"{HOST} is protective-stopped"):
            for i in range(300):
                if i == 20:
                    emulator.request("protective_stop")
                tree.tick()
                time.sleep(0.008)
        assert i <= 22
        moving_before = len(log_of(emulator, "speedL"))
    # the context manager made the robot safe without a second error
    assert len(log_of(emulator, "speedL")) == moving_before
    assert np.allclose(emulator.state()["twist"], 0.0)


def test_cli_run_with_an_unreachable_robot_exits_2_naming_the_host(videos):
    from cabletree.cli import build_parser

    sub = next(a for a in build_parser()._actions if a.dest == "==SUPPRESS==" or
               getattr(a, "choices", None))
    if "run" not in (sub.choices or {}):
        pytest.skip("the 'cabletree run' command is not available yet")
    p = videos / "unreachable.yaml"  # next to the videos it names: the loader checks them
    p.write_text(HARDWARE.format(host="127.0.0.2", port="/dev/nonexistent-bus"))
    t0 = time.monotonic()
    proc = subprocess.run(
        [sys.executable, "-m", "cabletree.cli", "run", str(ROOT / "trees" / "follow_cable.yaml"),
         "--backend", "real", "--hardware", str(p)],
        capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert time.monotonic() - t0 < 30.0
    assert proc.returncode == 2, proc.stderr
    assert "127.0.0.2" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_a_loop_that_hangs_after_a_command_leaves_the_arm_stopped(hardware_file, emulator):
    with open_real_backend(str(hardware_file)) as backend:
        backend.clock.sleep(0.8)  # a long wait in a tree (e.g. a Wait behaviour)
        assert emulator.state()["program_running"]
        backend.arm.set_tcp_velocity([0.01, 0, 0, 0, 0, 0], 0.05)
        # a behaviour hung outside the clock: the command ends with its duration, and the
        # control script keeps running for the next one
        time.sleep(0.8)
        state = emulator.state()
        assert state["program_running"]
        assert np.allclose(state["twist"], 0.0)
        assert backend.arm.expired_commands == 1
        backend.arm.set_tcp_velocity([0.01, 0, 0, 0, 0, 0], 0.05)


def test_wall_clock_keeps_deadlines_and_calls_keepalive():
    from cabletree.backends.real.clock import WallClock

    calls = []
    clock = WallClock()
    clock.keepalive = lambda: calls.append(clock.now())
    t0 = clock.now()
    clock.sleep_until(t0 + 0.1)
    assert clock.now() >= t0 + 0.1
    assert len(calls) >= 0.1 / WallClock.KEEPALIVE_PERIOD_S
    assert max(np.diff(calls)) < 3 * WallClock.KEEPALIVE_PERIOD_S
    rate = clock.rate(50.0)
    start = clock.now()
    for _ in range(5):
        rate.sleep()
    assert 0.1 - 1e-3 <= clock.now() - start < 0.2
    clock.reset()
    assert clock.now() < 0.01


TREE_TO_JACK = """\
cabletree: 1
main: to_jack
trees:
  to_jack:
    sequence:
      name: go to the jack
      memory: true
      children:
        - behaviour: MoveToJack
          name: over the jack
          params: {landmark: jack, offset_m: [0.0, 0.0, 0.0], speed_m_s: 0.01}
"""


def test_cli_run_protective_stop_exits_2_and_the_arm_stays_stopped(hardware_file, emulator):
    tree = hardware_file.parent / "to_jack.yaml"
    tree.write_text(TREE_TO_JACK)
    n0 = len(emulator.state()["log"])
    proc = subprocess.Popen(
        [sys.executable, "-m", "cabletree.cli", "run", str(tree), "--backend", "real",
         "--hardware", str(hardware_file)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        moving = wait_until(lambda: sum(e["cmd"] == "speedL"
                                        for e in emulator.state()["log"][n0:]) >= 20, 30.0)
        assert moving, "the tree never commanded the arm"
        emulator.request("protective_stop")
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 2, err
    assert f"UR robot at {HOST} is protective-stopped" in err
    assert "Traceback" not in err
    log = emulator.state()["log"][n0:]
    assert sum(e["cmd"] == "speedL" and e["protective"] for e in log) <= 2
    assert np.allclose(emulator.state()["twist"], 0.0)


@pytest.mark.parametrize(("signame", "status"), [("SIGTERM", 143), ("SIGHUP", 129)])
def test_a_termination_signal_stops_the_arm_like_ctrl_c(hardware_file, emulator, signame, status):
    import signal

    tree = hardware_file.parent / "to_jack.yaml"
    tree.write_text(TREE_TO_JACK.replace("speed_m_s: 0.01", "speed_m_s: 0.005"))
    n0 = len(emulator.state()["log"])
    proc = subprocess.Popen(
        [sys.executable, "-m", "cabletree.cli", "run", str(tree), "--backend", "real",
         "--hardware", str(hardware_file), "--json"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        moving = wait_until(lambda: sum(e["cmd"] == "speedL"
                                        for e in emulator.state()["log"][n0:]) >= 20, 30.0)
        assert moving, "the tree never commanded the arm"
        sent = len(emulator.state()["log"])
        proc.send_signal(getattr(signal, signame))
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == status, err
    assert "Traceback" not in err
    after = [e["cmd"] for e in emulator.state()["log"][sent:]]
    assert "speedStop" in after
    assert "speedL" not in after[after.index("speedStop"):]
    assert np.allclose(emulator.state()["twist"], 0.0)
    import json

    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["status"] == "interrupted"
    assert summary["exit_signal"] == getattr(signal, signame)
