"""The conformance kit (``cabletree.conformance``) on cabletree's own backends and devices: the
sim backend, ``KinematicBackend`` and the real backend against the device emulators; and the
kit catching devices that break the contract."""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from cabletree.backends.base import Arm, Backend, Clock, Gripper, TactileSensor
from cabletree.backends.pybullet import SimBackend
from cabletree.conformance import (
    ConformanceError,
    check_arm_keeps_command_duration,
    check_arm_reads,
    check_arm_refuses_bad_velocity_commands,
    check_arm_refuses_moves_outside_workspace,
    check_arm_respects_speed_limits,
    check_backend_landmarks,
    check_backend_parts,
    check_clock_is_monotonic,
    check_gripper_clamps_width,
    check_gripper_reads,
    check_gripper_refuses_non_finite_targets,
    check_sensor_frames,
    check_sensor_reference,
)
from cabletree.testing import (
    ArmConformance,
    BackendConformance,
    ClockConformance,
    GripperConformance,
    KinematicBackend,
    TactileSensorConformance,
    check_backend,
)
from cabletree.types import TactileFrame


def open_sim() -> SimBackend:
    return SimBackend("usb_nylon", seed=0, randomise=False)


# ----------------------------------------------------------------------------- sim backend


class TestSimBackend(BackendConformance):
    def make_backend(self) -> Backend:
        return open_sim()


# ----------------------------------------------------------------------------- kinematic


class TestKinematicBackend(BackendConformance):
    def make_backend(self) -> Backend:
        return KinematicBackend()


class TestKinematicArm(ArmConformance):
    def make_arm(self) -> tuple[Arm, Clock]:
        backend = KinematicBackend()
        return backend.arm, backend.clock


class TestKinematicGripper(GripperConformance):
    def make_gripper(self) -> tuple[Gripper, Clock]:
        backend = KinematicBackend(holding=())
        return backend.fixed_gripper, backend.clock


class TestKinematicTactileSensor(TactileSensorConformance):
    def make_sensor(self) -> tuple[TactileSensor, Clock]:
        backend = KinematicBackend()
        return backend.sensors["moving"], backend.clock


class TestKinematicClock(ClockConformance):
    def make_clock(self) -> Clock:
        return KinematicBackend().clock


class _ResetKeepsCommand(KinematicBackend):
    """A backend whose reset restarts the clock only: the arm's command runs on, and the
    base Arm's record of it stays stamped on the old epoch."""

    def reset(self, seed: int) -> None:
        self._clock.t = 0.0


def test_check_backend_lists_what_fails():
    assert check_backend(KinematicBackend) == []
    failures = check_backend(_ResetKeepsCommand)
    assert [f.split(":")[0] for f in failures] == ["backend_reset_stops_arm",
                                                   "backend_commands_after_reset"], failures


# ----------------------------------------------------------------------------- real backend

HOST = "127.0.0.48"
HARDWARE = """\
arm:
  host: {host}
  frequency_hz: 125
  connect_timeout_s: 3
moving_gripper: {{port: {port}, id: 1, zero_offset_ticks: 500, m_per_tick: 3.0e-5,
                 max_current_ma: 500}}
fixed_gripper: {{port: {port}, id: 2, zero_offset_ticks: 500, m_per_tick: 3.0e-5}}
sensors:
  moving: {{source: moving.avi, reference_frames: 3}}
  fixed: {{source: fixed.avi, reference_frames: 3}}
landmarks:
  jack: [0.32, 0.02, 0.40, 0.0, 3.141592653589793, 0.0]
"""


@pytest.fixture(scope="module")
def ur_emulator():
    pytest.importorskip("rtde_control")
    pytest.importorskip("dynamixel_sdk")
    from cabletree.hil.ur import EmulatorProcess, ports_free

    if not ports_free(HOST):
        pytest.skip(f"UR ports on {HOST} are in use")
    emu = EmulatorProcess(HOST, lifetime_s=600.0)
    yield emu
    emu.kill()


@pytest.fixture(scope="module")
def camera_videos(tmp_path_factory) -> Path:

    from peers.camera_emulator import write_videos

    return write_videos(tmp_path_factory.mktemp("conformance_hw"))


@pytest.fixture
def servo_bus(monkeypatch):
    """Two emulated XM430s on one port, given time to answer (as in test_real_gripper)."""
    from peers.dynamixel_emulator import DynamixelBus, Servo, patient_sdk

    with patient_sdk(monkeypatch):
        bus = DynamixelBus([Servo(1, 1800), Servo(2, 1800)])
        yield bus
        bus.close()


@pytest.fixture
def real_backend(ur_emulator, servo_bus, camera_videos) -> Iterator[Backend]:
    """The real backend on the UR and Dynamixel emulators and two video files."""
    from cabletree.backends.real import open_real_backend

    ur_emulator.request("clear")
    ur_emulator.request("set_pose", pose=[0.3, 0.0, 0.4, 0.0, math.pi, 0.0])
    path = camera_videos / "hardware.yaml"
    path.write_text(HARDWARE.format(host=HOST, port=servo_bus.port))
    backend = open_real_backend(str(path))
    try:
        yield backend
    finally:
        backend.close()


@pytest.mark.slow  # about 3.5 s a test: connecting, and ur_rtde disconnecting (1 s an interface)
class TestRealBackendOnEmulators(BackendConformance):
    refuses_commands_after_close = True

    @pytest.fixture
    def conformance_backend(self, real_backend: Backend) -> Backend:
        return real_backend


def test_real_backend_on_emulators_passes_the_quick_checks(real_backend: Backend):
    clock = real_backend.clock
    for check in (check_backend_parts, check_backend_landmarks):
        check(real_backend)
    check_clock_is_monotonic(clock)
    for arm_check in (check_arm_reads, check_arm_refuses_bad_velocity_commands,
                      check_arm_refuses_moves_outside_workspace,
                      check_arm_keeps_command_duration):
        arm_check(real_backend.arm, clock)
    for gripper in (real_backend.moving_gripper, real_backend.fixed_gripper):
        check_gripper_reads(gripper, clock)
        check_gripper_refuses_non_finite_targets(gripper, clock)
    for sensor in real_backend.sensors.values():
        check_sensor_frames(sensor, clock)
        check_sensor_reference(sensor, clock)


# ----------------------------------------------------------------------------- broken devices


class _EndlessArm(KinematicBackend):
    """Its arm ignores the duration of velocity commands."""

    def __init__(self) -> None:
        super().__init__()
        arm = self._arm
        send = arm._send_tcp_velocity

        def endless(twist: np.ndarray, accel_m_s2: float, duration_s: float) -> None:
            send(twist, accel_m_s2, math.inf)

        arm._send_tcp_velocity = endless


def test_an_arm_that_ignores_the_duration_fails():
    with _EndlessArm() as backend, pytest.raises(ConformanceError, match="end with its duration"):
        check_arm_keeps_command_duration(backend.arm, backend.clock)


def test_an_arm_that_moves_faster_than_sent_fails():
    with KinematicBackend() as backend:
        arm = backend._arm
        send = arm._send_tcp_velocity
        arm._send_tcp_velocity = lambda twist, accel, duration: send(2 * twist, accel, duration)
        with pytest.raises(ConformanceError, match=r"never above the 0\.25 m/s limit"):
            check_arm_respects_speed_limits(arm, backend.clock)


def test_an_arm_that_skips_the_envelope_fails():
    with KinematicBackend() as backend:
        arm = backend._arm
        arm.set_tcp_velocity = lambda twist, duration_s: arm._send_tcp_velocity(
            np.asarray(twist, float), 1.0, duration_s)
        with pytest.raises(ConformanceError, match="expected SafetyError, nothing was raised"):
            check_arm_refuses_bad_velocity_commands(arm, backend.clock)


def test_a_gripper_that_opens_beyond_its_limit_fails():
    with KinematicBackend(holding=()) as backend:
        g = backend._moving
        g.command_width = lambda width_m, current_ma=None: g._send_width(width_m, 1.0) or width_m
        with pytest.raises(ConformanceError, match=r"clamped to 0\.1 m"):
            check_gripper_clamps_width(g, backend.clock)


def test_a_sensor_with_the_wrong_image_shape_fails():
    with KinematicBackend() as backend:
        sensor = backend.sensors["moving"]
        sensor.read = lambda: TactileFrame(np.zeros((10, 10, 3), np.uint8), 0.0, 0, "moving")
        with pytest.raises(ConformanceError, match=r"shape \(240, 320, 3\)"):
            check_sensor_frames(sensor, backend.clock)


def test_a_gripper_with_other_limits_than_the_backend_fails():
    from dataclasses import replace

    with KinematicBackend() as backend:
        g = backend._fixed
        g.limits = replace(g.limits, max_width_m=0.2)
        with pytest.raises(ConformanceError, match="fixed gripper to enforce"):
            check_backend_parts(backend)


def test_the_example_plugins_backend_conforms():
    kinematic = pytest.importorskip(
        "cabletree_example_plugin.kinematic",
        reason="install examples/plugin (pip install -e examples/plugin)")
    from cabletree.plugins import BackendOptions

    assert check_backend(lambda: kinematic.open_kinematic(BackendOptions())) == []
