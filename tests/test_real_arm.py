"""URArm through the real ur_rtde client against the RTDE controller emulator (tests/peers).

The emulator runs in its own process (the ur_rtde bindings hold the GIL while they block) on a
loopback address of its own, on the standard UR ports; tests skip if those are taken.
"""

from __future__ import annotations

import os
import socket
import time

import numpy as np
import pytest

from cabletree.backends.envelope import MAX_FORCE_BACKOFF_M_S, ArmLimits
from cabletree.backends.real.arm import URArm
from cabletree.errors import HardwareError, SafetyError
from cabletree.types import Pose

pytest.importorskip("rtde_control")
from peers.dynamixel_emulator import wait_until

from cabletree.hil.ur import (
    DASHBOARD_PORT,
    RTDE_PORT,
    SCRIPT_PORT,
    EmulatorProcess,
    ports_free,
)

HOST = "127.0.0.41"
START_POSE = [0.3, 0.0, 0.4, 0.0, np.pi, 0.0]
PERIOD_S = 0.008  # 125 Hz, the CB3 controller rate


def start_emulator(host: str) -> EmulatorProcess:
    if not ports_free(host):
        pytest.skip(f"UR ports 29999/30003/30004 on {host} are in use")
    verbose = os.environ.get("CABLETREE_EMU_VERBOSE") == "1"  # protocol log on stderr
    return EmulatorProcess(host, lifetime_s=90.0, verbose=verbose)


def wait_for_ports(host: str, timeout_s: float = 5.0) -> None:
    """Wait until the emulator accepts connections on the RTDE port again."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        try:
            socket.create_connection((host, RTDE_PORT), timeout=0.2).close()
            return
        except OSError:
            time.sleep(0.05)


@pytest.fixture(scope="module")
def emulator():
    emu = start_emulator(HOST)
    yield emu
    emu.kill()


@pytest.fixture
def arm(emulator):
    """A fresh arm for a test that faults it (a faulted URArm is spent)."""
    emulator.request("clear")
    emulator.request("set_pose", pose=START_POSE)
    a = URArm(HOST, 125.0, connect_timeout_s=5.0, watchdog_min_hz=10.0)
    yield a
    a.close()


@pytest.fixture(scope="class")
def shared(emulator):
    """One arm for the tests of a class that leave it healthy (each connection costs ~1 s to
    close); closed before the fault tests run."""
    emulator.request("clear")
    a = URArm(HOST, 125.0, connect_timeout_s=5.0, watchdog_min_hz=10.0)
    yield a
    a.close()


@pytest.fixture
def healthy_arm(shared, emulator):
    """The shared arm, at rest at the start pose."""
    shared.stop()
    emulator.request("set_pose", pose=START_POSE)
    time.sleep(0.02)
    yield shared
    assert shared.fault is None, "a test using the shared arm faulted it"


def log_of(emulator, cmd: str) -> list[dict]:
    return [e for e in emulator.state()["log"] if e["cmd"] == cmd]


def _await_log(emulator, cmd: str, count: int, timeout_s: float = 2.0) -> list[dict]:
    """The emulator's log of ``cmd`` once it holds ``count`` entries (or after ``timeout_s``):
    ur_rtde returns from a speedL before the controller has read it from its registers, and a
    loaded machine delays that read (a log read at once once missed the last command)."""
    wait_until(lambda: len(log_of(emulator, cmd)) >= count, timeout_s)
    return log_of(emulator, cmd)


def test_connects_and_reads_the_emulated_pose(arm, emulator):
    pose = arm.tcp_pose()
    assert np.allclose(pose.to_array(), START_POSE)
    assert emulator.state()["program_running"]
    wd = log_of(emulator, "setWatchdog")
    assert wd and wd[-1]["min_frequency"] == pytest.approx(10.0)  # armed at connect
    time.sleep(0.5)  # five watchdog periods without a command: the supervisor kicks
    assert emulator.state()["program_running"]
    assert arm.watchdog_kicks >= 4


class TestMotionOnAHealthyArm:
    """speedL, servoL, moveL and stop on one connection."""

    def test_speedl_moves_the_tcp_and_limits_apply(self, healthy_arm, emulator):
        before = healthy_arm.tcp_pose().position
        t_end = time.monotonic() + 0.4
        while time.monotonic() < t_end:
            healthy_arm.set_tcp_velocity([1.0, 0, 0, 0, 0, 0], 0.05)  # far above the limit
            time.sleep(PERIOD_S)
        healthy_arm.stop()
        after = healthy_arm.tcp_pose().position
        speeds = [e["xd"][0] for e in log_of(emulator, "speedL")]
        assert max(speeds) <= healthy_arm.limits.max_linear_speed_m_s + 1e-9
        # the acceleration limit shapes the ramp: the first command is far below the request
        assert speeds[0] < 0.1
        assert np.all(np.diff(speeds[:20]) >= -1e-12)
        assert after[0] - before[0] > 0.01
        assert abs(after[1] - before[1]) < 1e-9
        assert log_of(emulator, "speedStop")


    def test_servol_tracks_a_target_and_refuses_outside_the_box(self, healthy_arm, emulator):
        target = Pose(0.32, 0.02, 0.4, 0.0, np.pi, 0.0)
        for _ in range(60):
            healthy_arm.servo_to(target, PERIOD_S)
            time.sleep(PERIOD_S)
        assert np.allclose(healthy_arm.tcp_pose().position, target.position, atol=2e-3)
        n = len(log_of(emulator, "servoL"))
        with pytest.raises(SafetyError, match="outside the workspace"):
            healthy_arm.servo_to(Pose(2.0, 0.0, 0.4), PERIOD_S)
        assert len(log_of(emulator, "servoL")) == n
        healthy_arm.stop()
        assert log_of(emulator, "servoStop")


    def test_movel_blocks_until_there_and_refuses_outside_the_box(self, healthy_arm, emulator):
        target = Pose(0.35, -0.03, 0.38, 0.0, np.pi, 0.0)
        t0 = time.monotonic()
        healthy_arm.move_to(target, speed_m_s=0.2, accel_m_s2=1.0)
        took = time.monotonic() - t0
        # the pose streams separately from the move's progress: on a loaded machine the last
        # packet read may still be one from before the arrival (the arm checks 1 mm)
        assert np.allclose(healthy_arm.tcp_pose().position, target.position, atol=1e-3)
        deadline = time.monotonic() + 0.5
        while (not np.allclose(healthy_arm.tcp_pose().to_array(), target.to_array(), atol=1e-6)
               and time.monotonic() < deadline):
            time.sleep(0.01)
        assert np.allclose(healthy_arm.tcp_pose().to_array(), target.to_array(), atol=1e-6)
        dist = float(np.linalg.norm(target.position - np.array(START_POSE[:3])))
        assert took >= 0.8 * dist / 0.2  # blocking: it took the travel time
        moves = log_of(emulator, "moveL")
        assert moves[-1]["v"] == pytest.approx(0.2)
        with pytest.raises(SafetyError, match="outside the workspace"):
            healthy_arm.move_to(Pose(0.3, 0.0, -1.0))
        assert len(log_of(emulator, "moveL")) == len(moves)


    def test_a_move_stopped_short_of_its_target_raises(self, healthy_arm, emulator):
        # an obstacle ends the move 5 mm early, reported done: the arm waits for the streamed
        # pose to show the arrival, then names where it stopped
        target = Pose(0.33, 0.02, 0.38, 0.0, np.pi, 0.0)
        emulator.request("obstruct", short_m=0.005)
        try:
            with pytest.raises(HardwareError, match=r"moveL stopped at .* short of"):
                healthy_arm.move_to(target, speed_m_s=0.2, accel_m_s2=1.0)
            assert not np.allclose(healthy_arm.tcp_pose().position, target.position, atol=1e-3)
        finally:
            emulator.request("clear")
        healthy_arm.move_to(target, speed_m_s=0.2, accel_m_s2=1.0)  # unobstructed: arrives
        assert np.allclose(healthy_arm.tcp_pose().position, target.position, atol=1e-3)

    def test_a_contact_force_over_the_limit_stops_the_push_into_it(self, healthy_arm, emulator):
        limit = healthy_arm.limits.max_tcp_force_n
        try:
            # the environment pushes the tool up (+z) harder than the limit, as a fixture
            # under the fingers would: the downward part of the command becomes a slow lift,
            # the rest stays
            emulator.request("set_force", force=[0.0, 0.0, 1.5 * limit, 0.0, 0.0, 0.0])
            _await_force(healthy_arm, 1.5 * limit)
            assert healthy_arm.tcp_force() == pytest.approx([0.0, 0.0, 1.5 * limit])
            n = len(log_of(emulator, "speedL"))
            before = healthy_arm.force_limited
            for _ in range(10):
                healthy_arm.set_tcp_velocity([0.01, 0.0, -0.02, 0, 0, 0], 0.05)
                time.sleep(PERIOD_S)
            sent = [e["xd"] for e in _await_log(emulator, "speedL", n + 10)[n:]]
            assert len(sent) == 10 and healthy_arm.force_limited == before + 10
            assert all(0.0 < v[2] <= MAX_FORCE_BACKOFF_M_S + 1e-12 for v in sent)  # backs off
            assert sent[-1][0] > 0.0  # along the contact: still allowed
            # below the limit the same command pushes down again
            emulator.request("set_force", force=[0.0, 0.0, 0.5 * limit, 0.0, 0.0, 0.0])
            _await_force(healthy_arm, 0.5 * limit)
            time.sleep(0.05)  # the acceleration ramp: time to turn from the lift to a push
            n = len(log_of(emulator, "speedL"))
            out = healthy_arm.set_tcp_velocity([0.01, 0.0, -0.02, 0, 0, 0], 0.05)
            assert out[2] < 0.0
            assert _await_log(emulator, "speedL", n + 1)[n]["xd"][2] == pytest.approx(out[2])
        finally:
            emulator.request("set_force", force=[0.0] * 6)
            healthy_arm.stop()

    def test_stop_brings_the_arm_to_rest(self, healthy_arm, emulator):
        for _ in range(40):
            healthy_arm.set_tcp_velocity([0.0, 0.05, 0, 0, 0, 0], 0.05)
            time.sleep(PERIOD_S)
        assert emulator.state()["twist"][1] > 0.01
        n = len(log_of(emulator, "speedStop"))
        healthy_arm.stop()
        assert len(_await_log(emulator, "speedStop", n + 1)) == n + 1  # stop() sent the brake
        # braking from 0.05 m/s at the default deceleration takes ~0.1 s of the emulator's
        # time, which a loaded machine stretches: wait for rest, 2 s at most
        wait_until(lambda: np.allclose(emulator.state()["twist"], 0.0), timeout_s=2.0)
        assert np.allclose(emulator.state()["twist"], 0.0)


def _await_force(arm, fz_n: float, timeout_s: float = 2.0) -> None:
    """Wait until the arm's streamed force reading shows ``fz_n`` upward (the emulator's
    state reaches the client with the next RTDE packet; a loaded machine delays it: a fixed
    50 ms wait once read the previous force)."""
    wait_until(lambda: abs(arm.tcp_force()[2] - fz_n) <= 1e-6, timeout_s)


_STALLING_CHILD = """
import sys, time
sys.path.insert(0, {tests!r})
from cabletree.backends.real.arm import URArm
arm = URArm({host!r}, 125.0, watchdog_min_hz=10.0)
arm.set_tcp_velocity([0.02, 0, 0, 0, 0, 0], 0.05)
while True:  # a control loop that keeps commanding, until the test freezes the process
    arm.set_tcp_velocity([0.02, 0, 0, 0, 0, 0], 5.0)
    print("COMMANDING", flush=True)
    time.sleep(0.008)
"""


def test_the_watchdog_stops_the_arm_when_the_whole_process_stalls(emulator):
    """A frozen process sends nothing, not even the supervisor thread's kicks: the controller's
    watchdog stops the control script, and the arm with it."""
    import signal
    import subprocess
    import sys

    emulator.request("clear")
    emulator.request("set_pose", pose=START_POSE)
    tests = os.path.dirname(os.path.abspath(__file__))
    child = subprocess.Popen([sys.executable, "-c", _STALLING_CHILD.format(tests=tests,
                                                                           host=HOST)],
                             stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline().strip() == "COMMANDING"
        time.sleep(0.2)
        assert emulator.state()["program_running"]
        assert np.linalg.norm(emulator.state()["twist"][:3]) > 0.01
        child.send_signal(signal.SIGSTOP)
        frozen = time.monotonic()
        wait_until(lambda: not emulator.state()["program_running"], 2.0)
        stopped_after = time.monotonic() - frozen
        state = emulator.state()
        assert not state["program_running"]
        assert any("watchdog" in e for e in state["events"])
        # the 10 Hz watchdog's period, the emulator's slack for a loaded machine, one cycle
        assert stopped_after < 0.1 + 0.15 + 0.1
        wait_until(lambda: np.allclose(emulator.state()["twist"], 0.0), 1.0)
        assert np.allclose(emulator.state()["twist"], 0.0)
    finally:
        child.kill()
        child.wait(timeout=5.0)


def test_protective_stop_raises_within_a_cycle_and_no_motion_follows(arm, emulator):
    raised_at = None
    trigger = 30
    with pytest.raises(SafetyError, match=f"{HOST} is protective-stopped") as info:
        for i in range(200):
            if i == trigger:
                emulator.request("protective_stop")
            raised_at = i
            arm.set_tcp_velocity([0.03, 0, 0, 0, 0, 0], 0.05)
            time.sleep(PERIOD_S)
    assert info.value is not None
    # the fault shows in the robot's data one stream period later: the next cycle raises
    assert raised_at - trigger <= 2
    during = [e for e in log_of(emulator, "speedL") if e["protective"]]
    assert len(during) <= 2
    n = len(log_of(emulator, "speedL"))
    for _ in range(5):
        with pytest.raises(SafetyError, match="refusing to move after a fault"):
            arm.set_tcp_velocity([0.03, 0, 0, 0, 0, 0], 0.05)
        with pytest.raises(SafetyError):
            arm.move_to(Pose(0.3, 0.0, 0.4, 0.0, np.pi, 0.0))
    assert len(log_of(emulator, "speedL")) == n
    assert not log_of(emulator, "moveL") or all(not e["protective"]
                                                 for e in log_of(emulator, "moveL"))
    assert np.allclose(emulator.state()["twist"], 0.0)
    arm.stop()  # stopping stays allowed after a fault


def _until_raised(call, timeout_s: float = 2.0) -> None:
    """Call ``call`` every 10 ms until it raises, for at most ``timeout_s`` (the emulator's
    new state reaches the client with a later RTDE packet; on a loaded machine, later than a
    fixed wait). Returns normally if it never raised."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        call()
        time.sleep(0.01)


def test_emergency_stop_is_a_safety_error(arm, emulator):
    arm.tcp_pose()
    emulator.request("emergency_stop")
    with pytest.raises(SafetyError, match="emergency-stopped"):
        _until_raised(lambda: arm.set_tcp_velocity([0.01, 0, 0, 0, 0, 0], 0.05))


def test_a_safeguard_stop_is_a_safety_error(arm, emulator):
    arm.tcp_pose()
    emulator.request("safety_mode", mode=5)
    with pytest.raises(SafetyError, match="safety mode SAFEGUARD_STOP"):
        _until_raised(lambda: arm.set_tcp_velocity([0.01, 0, 0, 0, 0, 0], 0.05))


def test_a_robot_stopped_before_connecting_is_refused(emulator):
    emulator.request("clear")
    emulator.request("protective_stop")
    try:
        with pytest.raises(SafetyError, match=f"{HOST} is protective-stopped"):
            URArm(HOST, 125.0)
    finally:
        emulator.request("clear")


def test_frozen_data_is_detected_as_stale(arm, emulator):
    # (the watchdog is armed first: arming waits for the controller's answer, which a hung
    # controller never gives; see URArm._arm_watchdog)
    arm.set_tcp_velocity([0.0] * 6, 0.05)
    emulator.request("freeze")
    t0 = time.monotonic()
    with pytest.raises(HardwareError, match=f"{HOST}: no fresh data"):
        for _ in range(100):
            arm.set_tcp_velocity([0.01, 0, 0, 0, 0, 0], 0.05)
            time.sleep(PERIOD_S)
    assert time.monotonic() - t0 < arm.stale_data_s + 0.1
    t0 = time.monotonic()
    arm.close()  # a hung controller never answers stop commands: close must not wait on them
    assert time.monotonic() - t0 < 5.0


def test_dropped_connection_is_a_clear_error(arm, emulator):
    arm.tcp_pose()
    emulator.request("drop")
    time.sleep(0.3)
    with pytest.raises(HardwareError, match=HOST):
        for _ in range(50):
            arm.set_tcp_velocity([0.01, 0, 0, 0, 0, 0], 0.05)
            time.sleep(PERIOD_S)
    arm.close()
    wait_for_ports(HOST)  # the emulated cable is plugged back in after 2 s


def test_peer_death_is_a_clear_error_naming_the_host():
    host = "127.0.0.42"
    emu = start_emulator(host)
    try:
        a = URArm(host, 125.0)
        a.tcp_pose()
        emu.request("die")
        emu.proc.wait(timeout=5)
        t0 = time.monotonic()
        with pytest.raises(HardwareError, match=host):
            for _ in range(100):
                a.set_tcp_velocity([0.01, 0, 0, 0, 0, 0], 0.05)
                time.sleep(PERIOD_S)
        # A command sent in the instant the peer dies, before ur_rtde's threads see the closed
        # socket, waits out ur_rtde's own reconnect attempt (4.0 s measured) and returns; the
        # next call raises.
        assert time.monotonic() - t0 < 5.0
        a.close()  # closing a dead link must not raise
    finally:
        emu.kill()


def test_unreachable_host_fails_fast_naming_it():
    t0 = time.monotonic()
    with pytest.raises(HardwareError, match=r"127\.0\.0\.2.*port 29999"):
        URArm("127.0.0.2", 125.0, connect_timeout_s=2.0)
    assert time.monotonic() - t0 < 5.0


def test_silent_host_is_bounded_by_the_probe():
    """A host that accepts connections but never answers would block ur_rtde (and, through
    the GIL, every thread) forever; the probe turns it into an error within its timeout."""
    host = "127.0.0.43"
    if not ports_free(host):
        pytest.skip(f"UR ports on {host} are in use")
    listeners = []
    for port in (DASHBOARD_PORT, SCRIPT_PORT, RTDE_PORT):
        s = socket.socket()
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind((host, port))
        s.listen(4)
        listeners.append(s)
    try:
        t0 = time.monotonic()
        with pytest.raises(HardwareError, match=f"{host}.*no greeting"):
            URArm(host, 125.0, connect_timeout_s=0.5)
        assert time.monotonic() - t0 < 3.0
    finally:
        for s in listeners:
            s.close()


def test_limits_from_the_caller_are_enforced(emulator):
    emulator.request("clear")
    emulator.request("set_pose", pose=START_POSE)
    limits = ArmLimits(max_linear_speed_m_s=0.02)
    a = URArm(HOST, 125.0, limits=limits)
    try:
        for _ in range(50):
            a.set_tcp_velocity([0.0, 0.0, -0.5, 0, 0, 0], 0.05)
            time.sleep(PERIOD_S)
        a.stop()
        speeds = [np.linalg.norm(e["xd"][:3]) for e in log_of(emulator, "speedL")[-50:]]
        assert max(speeds) <= 0.02 + 1e-9
    finally:
        a.close()


def test_a_bounded_call_reports_one_that_never_returns_and_passes_on_errors():
    import threading

    from cabletree.backends.real.arm import _returns_within

    release = threading.Event()
    start = time.monotonic()
    assert not _returns_within(release.wait, 0.2, "stuck stop")  # a stop ur_rtde never ends
    assert time.monotonic() - start < 1.0
    release.set()
    assert _returns_within(lambda: None, 1.0, "quick stop")

    def fails():
        raise RuntimeError("Connection reset by peer")

    with pytest.raises(RuntimeError, match="reset by peer"):
        _returns_within(fails, 1.0, "failing stop")
