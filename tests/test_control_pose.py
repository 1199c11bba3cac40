"""Pose controllers, the phi -> TCP velocity geometry and alpha from measurements."""

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from cabletree.control.pose import (
    LowPass,
    LQRController,
    OpenLoopController,
    PController,
    PoseController,
    alpha_from_measurements,
    cable_theta,
    make_pose_controller,
    phi_from_velocity,
    pulling_velocity,
)
from cabletree.errors import UnknownNameError
from cabletree.types import Pose

FIXED = Pose(0.0, 0.0, 0.30)
angles = st.floats(-1.5, 1.5)


def test_open_loop_moves_along_plus_x_whatever_the_state():
    ctl = OpenLoopController()
    for state in ([0.0, 0.0, 0.0], [0.004, -0.3, 0.2]):
        np.testing.assert_array_equal(ctl.command(np.array(state), 0.025),
                                      [0.025, 0, 0, 0, 0, 0])


def test_p_controller_without_noise_is_kp_times_y():
    ctl = PController(kp_v_per_s=3.0)
    twist = ctl.command(np.array([0.002, 0.4, -0.1]), 0.025)
    np.testing.assert_allclose(twist, [0.025, 0.006, 0, 0, 0, 0])


def test_p_controller_noise_is_uniform_bounded_and_seeded():
    a, b, c = (PController(2.0, 0.01, seed=s) for s in (7, 7, 8))
    state = np.array([0.001, 0.0, 0.0])
    na = np.array([a.command(state, 0.025)[1] - 0.002 for _ in range(2000)])
    nb = np.array([b.command(state, 0.025)[1] - 0.002 for _ in range(2000)])
    nc = np.array([c.command(state, 0.025)[1] - 0.002 for _ in range(2000)])
    np.testing.assert_array_equal(na, nb)
    assert not np.allclose(na, nc)
    assert na.min() >= -0.01 and na.max() <= 0.01
    assert na.min() < -0.009 and na.max() > 0.009  # spans the interval
    assert abs(na.mean()) < 0.001
    a.reset()
    assert a.command(state, 0.025)[1] - 0.002 == pytest.approx(na[0])


def test_lqr_pulls_at_alpha_plus_minus_k_x_at_the_speed():
    k = np.array([[20.0, 1.5, 0.8]])
    ctl = LQRController(k)
    x = np.array([0.002, -0.1, 0.05])
    phi = -float((k @ x)[0])
    twist = ctl.command(x, 0.03)
    assert ctl.last_phi_rad == pytest.approx(phi)
    assert math.hypot(twist[0], twist[1]) == pytest.approx(0.03)
    assert math.atan2(twist[1], twist[0]) == pytest.approx(x[2] + phi)
    np.testing.assert_array_equal(twist[2:], 0.0)


def test_lqr_clamps_phi():
    ctl = LQRController([100.0, 0.0, 0.0], max_phi_rad=0.5)
    assert ctl.phi(np.array([0.1, 0.0, 0.0])) == pytest.approx(-0.5)
    assert ctl.phi(np.array([-0.1, 0.0, 0.0])) == pytest.approx(0.5)


def test_every_controller_follows_the_protocol():
    for ctl in (OpenLoopController(), PController(), LQRController([1.0, 1.0, 1.0])):
        assert isinstance(ctl, PoseController)
        with pytest.raises(ValueError, match="y, theta, alpha"):
            ctl.command(np.zeros(2), 0.025)


@given(alpha=angles, phi=angles, speed=st.floats(0.001, 0.2))
def test_velocity_and_phi_are_inverse(alpha, phi, speed):
    vx, vy = pulling_velocity(alpha, phi, speed)
    assert math.hypot(vx, vy) == pytest.approx(speed)
    assert phi_from_velocity(vx, vy, alpha) == pytest.approx(phi, abs=1e-9)


def test_positive_phi_turns_the_pull_toward_plus_y():
    vx, vy = pulling_velocity(0.0, 0.3, 0.02)
    assert vx > 0 and vy > 0


def test_alpha_from_tcp_pose_and_measured_y():
    assert alpha_from_measurements(Pose(0.3, 0.0, 0.3), 0.0, FIXED) == pytest.approx(0.0)
    assert alpha_from_measurements(Pose(0.3, 0.02, 0.3), 0.0, FIXED) == pytest.approx(
        math.atan2(0.02, 0.3))
    # The measured offset adds to the TCP's y (sensor Y = world +y with identity rotation).
    assert alpha_from_measurements(Pose(0.3, 0.02, 0.3), -0.005, FIXED) == pytest.approx(
        math.atan2(0.015, 0.3))
    # TCP yawed by +90 deg: sensor Y points along world -x.
    yawed = Pose(0.3, 0.03, 0.3, 0.0, 0.0, math.pi / 2)
    assert alpha_from_measurements(yawed, 0.01, FIXED) == pytest.approx(math.atan2(0.03, 0.29))
    # A fixed gripper yawed by 0.1 rad measures alpha from its own axis.
    fixed_yawed = Pose(0.0, 0.0, 0.3, 0.0, 0.0, 0.1)
    assert alpha_from_measurements(Pose(0.3, 0.0, 0.3), 0.0, fixed_yawed) == pytest.approx(-0.1)


def test_cable_theta_is_measured_against_the_fixed_gripper_axis():
    # the gripper along the fixed gripper's axis: the measured angle itself
    assert cable_theta(Pose(0.3, 0.0, 0.3), 0.07, FIXED) == 0.07
    # a gripper turned by -0.07 rad about the vertical holds a cable measured at +0.07 rad
    # along the fixed gripper's axis
    turned = Pose(0.3, 0.0, 0.3, 0.0, 0.0, -0.07)
    assert cable_theta(turned, 0.07, FIXED) == pytest.approx(0.0, abs=1e-12)
    assert cable_theta(turned, 0.0, FIXED) == pytest.approx(-0.07)
    # a turned fixed gripper: its own axis is the reference
    fixed_yawed = Pose(0.0, 0.0, 0.3, 0.0, 0.0, 0.1)
    assert cable_theta(Pose(0.3, 0.0, 0.3), 0.02, fixed_yawed) == pytest.approx(-0.08)


def test_make_pose_controller_by_name():
    assert isinstance(make_pose_controller("open-loop-regrasp"), OpenLoopController)
    assert isinstance(make_pose_controller("p", noise_m_s=0.01), PController)
    assert isinstance(make_pose_controller("lqr", gain=np.ones((1, 3))), LQRController)
    with pytest.raises(UnknownNameError, match="did you mean 'lqr'"):
        make_pose_controller("lqrr")
    with pytest.raises(UnknownNameError, match="needs a model"):
        make_pose_controller("lqr")


def test_p_controller_noise_can_be_held_for_several_calls():
    ctl = PController(0.0, 0.01, seed=3, noise_hold_calls=4)
    vy = [ctl.command(np.zeros(3), 0.025)[1] for _ in range(12)]
    assert vy[0] == vy[1] == vy[2] == vy[3] != vy[4]
    assert vy[4] == vy[7] != vy[8]
    with pytest.raises(ValueError, match="noise_hold_calls"):
        PController(noise_hold_calls=0)


def test_low_pass_passes_its_first_sample_then_follows_a_step_with_its_time_constant():
    f = LowPass(0.5)
    assert f.update(0.2, 10.0) == 0.2  # the first sample after a reset starts the filter
    dt = 1.0 / 30.0
    values = [f.update(1.2, 10.0 + k * dt) for k in range(1, 16)]  # 0.5 s of a step of 1.0
    assert values == sorted(values) and all(0.2 < v < 1.2 for v in values)
    assert values[-1] == pytest.approx(0.2 + (1.0 - math.exp(-1.0)), rel=1e-9)
    assert f.update(5.0, 10.5) == values[-1]  # no time passed: nothing changes
    f.reset()
    assert f.update(-3.0, 10.6) == -3.0


def test_low_pass_with_no_time_constant_passes_every_sample():
    f = LowPass(0.0)
    assert [f.update(v, k / 30) for k, v in enumerate((0.1, -0.4, 0.3))] == [0.1, -0.4, 0.3]


@pytest.mark.parametrize("tau", [-0.1, math.inf, math.nan])
def test_low_pass_refuses_a_bad_time_constant(tau):
    with pytest.raises(ValueError, match="time_constant_s"):
        LowPass(tau)
