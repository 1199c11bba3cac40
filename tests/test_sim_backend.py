"""The sim backend against the contract: arm, grippers, clock, landmarks, contacts, sensors."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from cabletree.backends.base import Backend
from cabletree.backends.pybullet import SIM_LIMITS, SimBackend
from cabletree.backends.pybullet.backend import FIXED_GRIPPER_POSE, JACK_POSE
from cabletree.backends.pybullet.truth import CONTACT_MARGIN_M
from cabletree.errors import BackendError, SafetyError
from cabletree.types import Pose, SensorGeometry


@pytest.fixture(scope="module")
def sim():
    backend = SimBackend("usb_nylon", seed=0, randomise=False)
    yield backend
    backend.close()


def test_is_a_backend_with_calibrated_landmarks(sim):
    assert isinstance(sim, Backend)
    marks = sim.landmarks()
    assert marks["fixed_gripper"] == FIXED_GRIPPER_POSE
    assert marks["jack"] == JACK_POSE


def test_jack_pose_error_is_seeded_and_hidden_from_landmarks():
    poses = []
    for seed in (4, 4, 5):
        with SimBackend("headphone", seed=seed, tactile=False, jack_pose_error_m=1e-3) as s:
            assert s.landmarks()["jack"] == JACK_POSE
            poses.append(s.jack_true_pose.position)
    assert np.array_equal(poses[0], poses[1])
    assert not np.array_equal(poses[0], poses[2])
    assert 0 < np.linalg.norm(poses[0][:2] - JACK_POSE.position[:2]) < 5e-3


def test_sim_workspace_contains_fixed_gripper_neighbourhood_and_the_travel():
    arm = SIM_LIMITS.arm
    assert arm.contains([0.0, 0.0, 0.30]) and arm.contains([0.04 + 0.45, 0.0, 0.30])
    assert arm.contains(JACK_POSE.position + np.array([0.0, 0.0, 0.05]))


def test_clock_advances_in_physics_steps(sim):
    dt = sim.world.dt
    t0 = sim.clock.now()
    sim.clock.sleep_until(t0 + 10.5 * dt)  # rounds up to whole steps
    assert sim.clock.now() == pytest.approx(t0 + 11 * dt, abs=1e-12)
    sim.clock.sleep_until(t0)  # in the past: no step
    assert sim.clock.now() == pytest.approx(t0 + 11 * dt, abs=1e-12)


def test_tcp_follows_velocity_commands_with_an_acceleration_ramp(sim):
    sim.reset(0)
    x0 = sim.arm.tcp_pose().x
    sim.arm.set_tcp_velocity([0.05, 0, 0, 0, 0, 0], 0.016)
    sim.clock.sleep(0.002)
    # the UR-like ramp: 1 m/s^2 -> after 2 ms at most 2 mm/s
    assert sim.arm.tcp_velocity()[0] <= SIM_LIMITS.arm.max_linear_accel_m_s2 * 0.002 + 1e-9
    for _ in range(125):
        sim.arm.set_tcp_velocity([0.05, 0, 0, 0, 0, 0], 0.016)
        sim.clock.sleep(0.008)
    # 1 s at 0.05 m/s minus the ramp (v^2 / 2a = 1.25 mm)
    assert sim.arm.tcp_pose().x - x0 == pytest.approx(0.05 - 0.00125, abs=5e-4)
    sim.clock.sleep(0.2)  # the command ran out: the arm brakes to rest
    assert np.allclose(sim.arm.tcp_velocity(), 0.0)


def test_workspace_wall_stops_the_tcp_and_moves_outside_are_refused(sim):
    sim.reset(0)
    with pytest.raises(SafetyError):
        sim.arm.move_to(Pose(0.9, 0.0, 0.3))
    sim.moving_gripper.open()
    sim.arm.move_to(Pose(0.50, 0.02, 0.32), speed_m_s=0.25)
    pose = sim.arm.tcp_pose()
    assert np.allclose(pose.position, [0.50, 0.02, 0.32], atol=1e-3)
    for _ in range(200):
        sim.arm.set_tcp_velocity([0.25, 0, 0, 0, 0, 0], 0.016)
        sim.clock.sleep(0.008)
    # the arm ramps at its acceleration limit (like the UR), so braking commands issued at
    # 125 Hz near the wall can overshoot it by about v * tick = 2 mm at full speed
    assert sim.arm.tcp_pose().x <= SIM_LIMITS.arm.workspace_max[0] + 3e-3


def _drive_a_finger_into_the_jack(limit_n: float) -> tuple[np.ndarray, int]:
    """The lower finger driven sideways into the jack's top ring at 10 mm/s for 2 s; the
    tool force magnitude at every cycle, and how many commands the force limit shaped."""
    from dataclasses import replace

    limits = replace(SIM_LIMITS, arm=replace(SIM_LIMITS.arm, max_tcp_force_n=limit_n))
    backend = SimBackend("usb_nylon", seed=0, randomise=False, limits=limits)
    with backend:
        backend.moving_gripper.command_width(0.006)
        backend.clock.sleep(0.3)
        jack = backend.landmarks()["jack"]
        tcp = backend.arm.tcp_pose()
        backend.arm.move_to(Pose(jack.x - 0.025, jack.y, jack.z + 0.0015, tcp.rx, tcp.ry,
                                 tcp.rz), speed_m_s=0.1)
        forces = []
        for _ in range(250):
            backend.arm.set_tcp_velocity([0.01, 0, 0, 0, 0, 0], 0.016)
            backend.clock.sleep(0.008)
            forces.append(float(np.linalg.norm(backend.arm.tcp_force())))
        return np.array(forces), backend.arm.force_limited


def test_a_finger_driven_into_the_jack_stays_at_the_force_limit():
    limit = SIM_LIMITS.arm.max_tcp_force_n
    forces, limited = _drive_a_finger_into_the_jack(limit)
    assert forces[:50].max() < 1.0  # free air at first: the reading is the contact force
    assert limited > 0
    # one cycle's overshoot on contact, then held at the limit (it backs off the preload)
    assert np.median(forces[-50:]) == pytest.approx(limit, rel=0.1)
    unguarded, _ = _drive_a_finger_into_the_jack(1e4)
    assert np.median(unguarded[-50:]) > 3 * limit  # the arm's motors would press on


def test_move_to_rotates_the_tcp(sim):
    sim.reset(0)
    sim.moving_gripper.open()
    target = Pose(0.2, 0.0, 0.35, 0.0, 0.0, 0.3)
    sim.arm.move_to(target)
    got = sim.arm.tcp_pose()
    assert np.allclose(got.to_array(), target.to_array(), atol=2e-3)


def test_grip_normal_force_follows_the_width_target(sim):
    sim.reset(0)
    d = sim.cable.diameter_m
    k = sim.servo_options.stiffness_n_per_m
    for force in (0.5, 1.5):
        sim.moving_gripper.command_width(d - 2.0 * force / k)
        sim.clock.sleep(0.3)
        # each finger's servo force balances its pad's normal force; the dangling cable
        # levers extra load onto the lower pad and off the upper one, so compare the mean
        normal = np.mean([np.mean(sim.truth.grip_normal_forces_n()) for _ in range(5)
                          if sim.clock.sleep(0.01) is None])
        assert normal == pytest.approx(force, rel=0.1)
        assert sim.moving_gripper.width() == pytest.approx(d, abs=2e-4)
        assert sim.moving_gripper.current_ma() == pytest.approx(
            force / sim.servo_options.newton_per_ma, rel=0.1)


def test_gripper_opens_to_its_limit_at_the_servo_speed(sim):
    sim.reset(0)
    sim.moving_gripper.open()
    sim.clock.sleep(0.2)
    mid = sim.moving_gripper.width()
    sim.clock.sleep(0.6)
    assert 0.02 < mid < 0.09  # limited finger speed: not there at once
    assert sim.moving_gripper.width() == pytest.approx(0.100, abs=1e-3)
    sim.fixed_gripper.open()
    sim.clock.sleep(1.0)
    assert sim.fixed_gripper.width() == pytest.approx(0.100, abs=1e-3)
    assert sim.truth.pad_contact("fixed").normal_force_n == 0.0


def test_pad_contact_is_a_smooth_centreline_in_the_pad_frame(sim):
    sim.reset(0)
    pc = sim.truth.pad_contact("moving")
    assert pc.in_contact and pc.normal_force_n > 0
    pts = pc.centreline_m
    assert pts.shape[0] >= 20 and pts.shape[1] == 2
    lx, ly = SensorGeometry().size_m
    assert np.all(np.abs(pts[:, 0]) <= lx / 2 + CONTACT_MARGIN_M + 1e-9)
    assert np.all(np.abs(pts[:, 1]) <= ly / 2 + CONTACT_MARGIN_M + 1e-9)
    assert np.ptp(pts[:, 0]) > lx  # the cable crosses the whole pad along X
    assert np.allclose(pc.radius_m, sim.cable.radius_m)
    d = np.diff(pts, axis=0)
    turn = np.abs(np.diff(np.unwrap(np.arctan2(d[:, 1], d[:, 0]))))
    assert np.max(turn) < 0.05  # smooth: no capsule corners
    fixed = sim.truth.pad_contact("fixed")
    assert fixed.in_contact and fixed.normal_force_n > 0


def test_true_cable_state_matches_the_geometry():
    with SimBackend("usb_nylon", seed=2, tactile=False) as s:
        for _ in range(60):
            s.arm.set_tcp_velocity([0.025, 0.01, 0, 0, 0, 0], 0.016)
            s.clock.sleep(0.008)
        st = s.truth.cable_state()
        tcp = s.arm.tcp_pose()
        # the cable point at the pad centre, from y: alpha is its bearing from the fixed pad
        point = np.array([tcp.x, tcp.y + st.y])
        assert st.alpha == pytest.approx(math.atan2(point[1], point[0]), abs=0.02)
        assert abs(st.y) < SensorGeometry().size_m[1] / 2


def test_headphone_cable_has_a_plug_with_housing_and_pin():
    with SimBackend("headphone", seed=0, tactile=False, randomise=False) as s:
        plug = s.truth.plug_state()
        assert plug is not None and not plug.seated
        assert plug.radial_offset_m > 0.1  # hanging far from the jack
        _, arc, radius = s.rope.centreline()
        spec = s.cable.plug
        assert radius[-1] == pytest.approx(spec.diameter_m / 2)
        assert np.any(np.isclose(radius, spec.housing_diameter_m / 2))
        assert arc[-1] == pytest.approx(s.cable.length_m + spec.housing_length_m
                                        + spec.length_m)
        # the housing is still ahead of the moving pad, by less than the cable's length
        ahead = s.truth.housing_ahead_m()
        assert 0.3 < ahead < s.cable.length_m
    with SimBackend("usb_nylon", seed=0, tactile=False, randomise=False) as s:
        assert s.truth.housing_ahead_m() is None


def test_run_metrics_report_where_the_plug_ended():
    from cabletree.metrics import truth_metrics

    with SimBackend("headphone", seed=0, tactile=False, randomise=False) as s:
        plug = s.truth.plug_state()
        out = truth_metrics(s, s.cable.length_m)["plug"]
    assert out == {"depth_m": pytest.approx(plug.depth_m),
                   "radial_offset_m": pytest.approx(plug.radial_offset_m),
                   "tilt_rad": pytest.approx(plug.tilt_rad), "seated": False}
    assert out["radial_offset_m"] > 0.1
    with SimBackend("usb_nylon", seed=0, tactile=False, randomise=False) as s:
        assert truth_metrics(s, s.cable.length_m)["plug"] is None


def test_sensors_are_built_lazily_and_render_frames(sim):
    sim.reset(0)
    sensors = sim.sensors
    assert set(sensors) == {"moving", "fixed"}
    sim.clock.sleep(0.05)
    frame = sensors["moving"].read()
    assert frame.image.shape == (240, 320, 3) and frame.seq >= 0
    assert not np.array_equal(frame.image, sensors["moving"].reference().image)
    with SimBackend("usb_nylon", tactile=False, randomise=False) as bare, \
            pytest.raises(BackendError, match="tactile=False"):
        _ = bare.sensors


def test_gui_without_display_falls_back_to_direct(monkeypatch, capsys):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with SimBackend("usb_nylon", gui=True, tactile=False, randomise=False) as s:
        assert not s.world.gui
    assert "no display" in capsys.readouterr().err


def test_bench_speed_cli_prints_json(capsys):
    from cabletree.cli import main

    assert main(["bench", "speed", "--duration", "0.5", "--no-tactile", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["real_time_factor"] > 0 and out["steps_per_s"] > 0
    assert out["sim_time_s"] == pytest.approx(0.5, abs=0.01)
    assert out["max_chain_stretch"] < 0.01
    assert out["grip_contact_checked_steps"] == 2000  # 1 s of sliding, two pads, 1 ms steps
    assert out["grip_contact_lost_steps"] == 0


@pytest.mark.parametrize("option, value, says", [
    ("--time-step", "-0.001", "--time-step"),   # would never advance the clock
    ("--time-step", "0.5", "--time-step"),
    ("--solver-iterations", "0", "--solver-iterations"),
    ("--duration", "0", "--duration"),
    ("--speed", "-0.02", "--speed"),
    ("--repeats", "0", "--repeats"),
])
def test_bench_speed_cli_refuses_bad_options_with_exit_2(capsys, option, value, says):
    from cabletree.cli import main

    assert main(["bench", "speed", "--no-tactile", "--duration", "0.1", option, value]) == 2
    err = capsys.readouterr().err
    assert says in err and value in err and "Traceback" not in err


def test_bench_speed_solver_iterations_reach_the_world(capsys):
    from cabletree.cli import main

    args = ["bench", "speed", "--duration", "0.2", "--no-tactile", "--json"]
    assert main([*args, "--solver-iterations", "7"]) == 0
    assert json.loads(capsys.readouterr().out)["solver_iterations"] == 7
    assert main(args) == 0
    assert json.loads(capsys.readouterr().out)["solver_iterations"] == 20


def test_physics_options_refuse_a_step_that_cannot_advance():
    from cabletree.backends.pybullet.world import PhysicsOptions
    from cabletree.errors import ConfigError

    for bad in ({"time_step_s": 0.0}, {"time_step_s": float("nan")},
                {"solver_iterations": 0}, {"solver_iterations": 2.5},
                {"gravity_m_s2": -9.81}):
        with pytest.raises(ConfigError):
            PhysicsOptions(**bad)
    assert PhysicsOptions(time_step_s=0.002, solver_iterations=5).solver_iterations == 5


def test_fixed_gripper_takes_the_cable_when_its_fingers_reach_it(sim):
    sim.reset(0)
    body = sim.fixed_body
    sim.fixed_gripper.open()
    sim.clock.sleep(1.0)
    assert not body.holding() and body.width_m() == pytest.approx(0.100)
    moving_width = sim.moving_gripper.width()
    sim.fixed_gripper.close(600.0)
    sim.clock.sleep(0.2)
    # the fingers close at the servo speed (0.1 m/s each): not on the cable yet
    assert not body.holding() and 0.03 < body.width_m() < 0.08
    sim.clock.sleep(0.6)
    assert body.holding() and body.width_m() == pytest.approx(sim.cable.diameter_m)
    # taken where the cable lay in the jaws' plane: nothing yanked, the moving grip unchanged
    assert abs(body._weld_local[2]) <= body.FLAT_TOLERANCE_M
    assert sim.moving_gripper.width() == pytest.approx(moving_width, abs=5e-4)
