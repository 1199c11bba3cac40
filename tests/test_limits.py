"""The safety envelope of the backend contract, enforced in shared code for every backend."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cabletree.backends.base import Arm, Gripper
from cabletree.backends.envelope import (
    FORCE_BACKOFF_M_S_PER_N,
    MAX_FORCE_BACKOFF_M_S,
    ArmLimits,
    GripperLimits,
    limit_twist,
)
from cabletree.errors import SafetyError
from cabletree.types import Pose

LIMITS = ArmLimits(workspace_min=(0.0, -0.2, 0.1), workspace_max=(0.5, 0.2, 0.6),
                   max_linear_speed_m_s=0.2, max_angular_speed_rad_s=1.0,
                   max_linear_accel_m_s2=1.0, max_angular_accel_rad_s2=2.0)


class RecordingArm(Arm):
    """A kinematic arm that integrates what reaches it; records every command it receives."""

    def __init__(self, limits: ArmLimits, start: Pose):
        self.t = 0.0
        super().__init__(limits, now=lambda: self.t)
        self.pose = start.to_array()
        self.received: list[tuple[str, np.ndarray]] = []

    def _read_tcp_pose(self) -> Pose:
        return Pose.from_array(self.pose)

    def _send_tcp_velocity(self, twist, accel_m_s2, duration_s):
        self.received.append(("speed", twist.copy()))

    def _send_move(self, pose, speed_m_s, accel_m_s2):
        self.received.append(("move", np.array([speed_m_s, accel_m_s2])))
        self.pose = pose.to_array()

    def _send_stop(self):
        self.received.append(("stop", np.zeros(6)))

    def advance(self, dt: float) -> None:
        if self.received and self.received[-1][0] == "speed":
            self.pose[:3] += self.received[-1][1][:3] * dt
        self.t += dt


class RecordingGripper(Gripper):
    def __init__(self):
        super().__init__(GripperLimits(min_width_m=0.0, max_width_m=0.1, max_current_ma=500),
                         "moving")
        self.received: list[tuple[float, float]] = []

    def _send_width(self, width_m, current_ma):
        self.received.append((width_m, current_ma))

    def _read_width(self):
        return self.received[-1][0] if self.received else 0.1

    def _read_current_ma(self):
        return 0.0


def test_speed_above_limit_is_scaled_down_keeping_direction():
    arm = RecordingArm(LIMITS, Pose(0.25, 0.0, 0.3))
    for _ in range(100):  # ramp up under the acceleration limit
        sent = arm.set_tcp_velocity([3.0, 4.0, 0.0, 0, 0, 0], 0.008)
        arm.advance(0.008)
        arm.pose[:3] = [0.25, 0.0, 0.3]  # stay away from the walls
    assert np.linalg.norm(sent[:3]) == pytest.approx(0.2)
    assert sent[1] / sent[0] == pytest.approx(4.0 / 3.0)


def test_acceleration_limits_the_first_step_from_rest():
    arm = RecordingArm(LIMITS, Pose(0.25, 0.0, 0.3))
    sent = arm.set_tcp_velocity([0.2, 0, 0, 0, 0, 0], 0.008)
    assert sent[0] == pytest.approx(1.0 * 0.008)


def test_velocity_toward_a_wall_stops_at_the_wall():
    arm = RecordingArm(LIMITS, Pose(0.49, 0.0, 0.3))
    for _ in range(500):
        arm.set_tcp_velocity([0.2, 0, 0, 0, 0, 0], 0.008)
        arm.advance(0.008)
        assert arm.pose[0] <= 0.5 + 1e-12
    assert arm.pose[0] == pytest.approx(0.5, abs=1e-3)
    # moving away from the wall is allowed
    sent = arm.set_tcp_velocity([-0.05, 0, 0, 0, 0, 0], 0.008)
    assert sent[0] < 0


def test_outside_the_box_only_inward_motion_is_allowed():
    arm = RecordingArm(LIMITS, Pose(0.7, 0.0, 0.3))
    assert arm.set_tcp_velocity([0.1, 0, 0, 0, 0, 0], 0.008)[0] == 0.0
    arm.advance(0.008)
    assert arm.set_tcp_velocity([-0.1, 0, 0, 0, 0, 0], 0.008)[0] < 0.0


def test_non_finite_commands_are_refused_and_nothing_is_sent():
    arm = RecordingArm(LIMITS, Pose(0.25, 0.0, 0.3))
    with pytest.raises(SafetyError):
        arm.set_tcp_velocity([math.nan, 0, 0, 0, 0, 0], 0.008)
    with pytest.raises(SafetyError):
        arm.set_tcp_velocity([0, 0, 0, 0, 0, 0], math.inf)
    assert arm.received == []


def test_move_outside_the_workspace_is_refused():
    arm = RecordingArm(LIMITS, Pose(0.25, 0.0, 0.3))
    with pytest.raises(SafetyError, match="outside the workspace"):
        arm.move_to(Pose(0.25, 0.5, 0.3))
    assert arm.received == []
    arm.move_to(Pose(0.3, 0.1, 0.3), speed_m_s=5.0, accel_m_s2=50.0)
    kind, params = arm.received[-1]
    assert kind == "move"
    assert params[0] == pytest.approx(0.2) and params[1] == pytest.approx(1.0)


def test_gripper_targets_are_clamped():
    g = RecordingGripper()
    assert g.command_width(0.5) == pytest.approx(0.1)
    assert g.command_width(-0.01, current_ma=5000) == 0.0
    assert g.received[-1] == (0.0, 500)
    with pytest.raises(SafetyError):
        g.command_width(math.nan)
    g.hold()
    assert g.received[-1] == (0.0, 500)


finite = st.floats(min_value=-50, max_value=50, allow_nan=False)
twists = st.lists(finite, min_size=6, max_size=6)
positions = st.tuples(st.floats(-0.3, 0.8), st.floats(-0.5, 0.5), st.floats(-0.1, 0.9))


@settings(max_examples=300, deadline=None)
@given(st.lists(twists, min_size=1, max_size=40), positions,
       st.floats(min_value=1e-3, max_value=0.1))
def test_any_command_sequence_stays_inside_the_envelope(commands, start, dt):
    """Whatever a controller asks, what reaches the backend respects speed and workspace; the
    acceleration limit holds wherever no wall forces braking."""
    arm = RecordingArm(LIMITS, Pose(*start))
    inside_at_start = LIMITS.contains(arm.pose[:3])
    previous = np.zeros(6)
    for twist in commands:
        before = arm.pose[:3].copy()
        sent = arm.set_tcp_velocity(twist, dt)
        assert np.linalg.norm(sent[:3]) <= LIMITS.max_linear_speed_m_s + 1e-9
        assert np.linalg.norm(sent[3:]) <= LIMITS.max_angular_speed_rad_s + 1e-9
        far_from_walls = (np.all(before - np.array(LIMITS.workspace_min) > 0.05)
                          and np.all(np.array(LIMITS.workspace_max) - before > 0.05))
        if far_from_walls:
            assert np.linalg.norm(sent[:3] - previous[:3]) <= LIMITS.max_linear_accel_m_s2 * dt \
                + 1e-9
        arm.advance(dt)
        if inside_at_start:
            assert LIMITS.contains(arm.pose[:3], tol=1e-9)
        previous = sent


@settings(max_examples=200, deadline=None)
@given(twists, positions, st.floats(1e-3, 1.0), st.floats(1e-3, 1.0))
def test_limit_twist_never_leaves_the_box_within_the_duration(twist, pos, elapsed, duration):
    out = limit_twist(np.array(twist), np.array(pos), np.zeros(6), elapsed, duration, LIMITS)
    p = np.array(pos)
    end = p + out[:3] * duration
    lo, hi = np.array(LIMITS.workspace_min), np.array(LIMITS.workspace_max)
    # per axis: inside stays inside; outside never moves further out
    assert np.all((end <= hi + 1e-9) | (out[:3] <= 0))
    assert np.all((end >= lo - 1e-9) | (out[:3] >= 0))


forces = st.lists(st.floats(min_value=-500, max_value=500, allow_nan=False), min_size=3,
                  max_size=3)


@settings(max_examples=300, deadline=None)
@given(twists, positions, forces, st.floats(1e-3, 0.1))
def test_over_the_force_limit_nothing_pushes_into_the_contact(twist, pos, force, duration):
    """Above ``max_tcp_force_n`` no command has a linear component against the measured force
    (it backs away, or stands still at a wall), and the speed and workspace limits still hold;
    below it the force changes nothing."""
    f = np.array(force)
    out = limit_twist(np.array(twist), np.array(pos), np.zeros(6), duration, duration, LIMITS, f)
    free = limit_twist(np.array(twist), np.array(pos), np.zeros(6), duration, duration, LIMITS)
    n = float(np.linalg.norm(f))
    if n > LIMITS.max_tcp_force_n:
        assert float(out[:3] @ f) / n >= -1e-12
    else:
        assert np.array_equal(out, free)
    assert np.linalg.norm(out[:3]) <= LIMITS.max_linear_speed_m_s + 1e-9
    end = np.array(pos) + out[:3] * duration
    assert np.all((end <= np.array(LIMITS.workspace_max) + 1e-9) | (out[:3] <= 0))
    assert np.all((end >= np.array(LIMITS.workspace_min) - 1e-9) | (out[:3] >= 0))
    assert np.array_equal(out[3:], free[3:])  # turning is not limited by the force


class ForceArm(RecordingArm):
    """A recording arm whose tool feels a set force."""

    force: list[float] | None = None

    def _read_tcp_force(self):
        return self.force


def test_a_push_into_a_contact_over_the_limit_is_removed_and_counted():
    arm = ForceArm(LIMITS, Pose(0.25, 0.0, 0.3))
    arm.force = [0.0, 0.0, 80.0]  # under the default 100 N: the push goes on
    for _ in range(20):
        sent = arm.set_tcp_velocity([0.0, 0.01, -0.05, 0, 0, 0], 0.008)
        arm.advance(0.008)
    assert sent[2] < -0.01 and arm.force_limited == 0
    arm.force = [0.0, 0.0, 150.0]
    sent = arm.set_tcp_velocity([0.0, 0.01, -0.05, 0, 0, 0], 0.008)
    # not down: a slow retreat instead, 1e-4 m/s per newton over the limit
    assert sent[2] == pytest.approx(min(FORCE_BACKOFF_M_S_PER_N * 50.0, MAX_FORCE_BACKOFF_M_S))
    assert sent[1] > 0.0
    assert arm.force_limited == 1
    arm.advance(0.008)
    assert arm.set_tcp_velocity([0.0, 0.0, 0.05, 0, 0, 0], 0.008)[2] > 0.0  # away: allowed
    arm.force = [0.0, math.nan, 150.0]
    n = len(arm.received)
    with pytest.raises(SafetyError, match="force"):
        arm.set_tcp_velocity([0.0, 0.0, -0.05, 0, 0, 0], 0.008)
    assert len(arm.received) == n


def test_the_arm_keeps_the_largest_tool_force_it_read():
    arm = ForceArm(LIMITS, Pose(0.25, 0.0, 0.3))
    assert arm.max_force_n is None  # nothing read yet
    for f in ([0.0, 3.0, 4.0], [0.0, 0.0, 12.0], [1.0, 0.0, 0.0]):
        arm.force = f
        arm.tcp_force()
    assert arm.max_force_n == pytest.approx(12.0)
    arm.force = [0.0, 0.0, 20.0]
    arm.set_tcp_velocity([0.0, 0.0, 0.01, 0, 0, 0], 0.008)  # the envelope's read counts too
    assert arm.max_force_n == pytest.approx(20.0)
    arm.force = None  # an arm that stops measuring keeps what it saw
    arm.tcp_force()
    assert arm.max_force_n == pytest.approx(20.0)


def test_invalid_limits_are_rejected():
    with pytest.raises(ValueError, match="workspace"):
        ArmLimits(workspace_min=(0, 0, 0), workspace_max=(0, 1, 1))
    with pytest.raises(ValueError, match="max_linear_speed"):
        ArmLimits(max_linear_speed_m_s=-1)
    with pytest.raises(ValueError, match="max_tcp_force_n"):
        ArmLimits(max_tcp_force_n=0.0)
    with pytest.raises(ValueError):
        GripperLimits(min_width_m=0.2, max_width_m=0.1)
