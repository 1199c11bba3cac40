"""Model-data strokes (``cabletree.skills.collect.follow_stroke``: the following skill with a
given pose controller) on a small kinematic fake of the backend contract.

The fake plant: the TCP moves as commanded; the cable's offset y and angle theta in the grip
follow a known linear law in phi (the pulling direction relative to alpha, alpha computed from
the TCP position and y as a robot does). A stroke must log frames at the tactile rate, send
grip commands at the grip rate, stop at the travel bound or when the cable is about to fall,
and its log must let the fitter recover the known law.
"""

import math

import numpy as np
import pytest

from cabletree.backends.base import (
    Arm,
    ArmLimits,
    Backend,
    Clock,
    Gripper,
    GripperLimits,
    SafetyLimits,
    TactileSensor,
)
from cabletree.control.model import fit_linear_model
from cabletree.control.pose import LQRController, OpenLoopController, PController
from cabletree.skills.collect import follow_stroke
from cabletree.skills.context import RobotContext, RunConfig
from cabletree.skills.tactile import TactileReader
from cabletree.types import CableEstimate, Pose, SensorGeometry, TactileFrame

A2 = np.array([[-0.5, 0.004], [-4.0, -1.0]])  # rows y, theta; columns y, theta
B2 = np.array([0.004, 0.5])  # per radian of phi


class World:
    def __init__(self, y0=0.001, theta0=0.1, step_s=1e-3):
        self.t = 0.0
        self.step_s = step_s
        self.tcp = np.array([0.04, 0.0, 0.3])
        self.v = np.zeros(3)
        self.cable = np.array([y0, theta0])
        self.width = 0.003
        self.width_commands = []

    def alpha(self):
        return math.atan2(self.tcp[1] + self.cable[0], self.tcp[0])

    def advance(self, t):
        while self.t < t - 1e-12:
            speed = math.hypot(self.v[0], self.v[1])
            phi = math.atan2(self.v[1], self.v[0]) - self.alpha() if speed > 0 else 0.0
            self.cable = self.cable + self.step_s * (A2 @ self.cable + B2 * phi) \
                * (speed / 0.025)
            self.tcp = self.tcp + self.step_s * self.v
            self.t += self.step_s


class FakeClock(Clock):
    def __init__(self, world):
        self.world = world

    def now(self):
        return self.world.t

    def sleep_until(self, t):
        self.world.advance(t)


class FakeArm(Arm):
    def __init__(self, world):
        super().__init__(ArmLimits(), lambda: world.t)
        self.world = world

    def _read_tcp_pose(self):
        return Pose(*self.world.tcp)

    def _send_tcp_velocity(self, twist, accel_m_s2, duration_s):
        self.world.v = np.asarray(twist[:3], float)

    def _send_move(self, pose, speed_m_s, accel_m_s2):
        self.world.tcp = pose.position

    def _send_stop(self):
        self.world.v = np.zeros(3)


class FakeGripper(Gripper):
    def __init__(self, world):
        super().__init__(GripperLimits(), "moving")
        self.world = world

    def _send_width(self, width_m, current_ma):
        self.world.width_commands.append((self.world.t, width_m))

    def _read_width(self):
        return self.world.width

    def _read_current_ma(self):
        return 100.0


class FakeSensor(TactileSensor):
    rate_hz = 30.0

    def __init__(self, world):
        super().__init__("moving", SensorGeometry())
        self.world = world

    def read(self):
        k = math.floor(self.world.t * self.rate_hz + 1e-6)
        return TactileFrame(np.zeros((2, 2, 3), np.uint8), k / self.rate_hz, k, "moving")

    def reference(self):
        return TactileFrame(np.zeros((2, 2, 3), np.uint8), 0.0, -1, "moving")


class FakeBackend(Backend):
    name = "fake"

    def __init__(self, world):
        super().__init__(SafetyLimits())
        self.world = world
        self._arm, self._grip = FakeArm(world), FakeGripper(world)
        self._clock, self._sensor = FakeClock(world), FakeSensor(world)

    arm = property(lambda self: self._arm)
    moving_gripper = property(lambda self: self._grip)
    fixed_gripper = property(lambda self: self._grip)
    sensors = property(lambda self: {"moving": self._sensor})
    clock = property(lambda self: self._clock)

    def reset(self, seed):
        pass

    def close(self):
        pass


def estimator(world, noise=0.0, seed=0):
    rng = np.random.default_rng(seed)

    def estimate(frame):
        y, theta = world.cable + rng.normal(0.0, noise, 2) * [1e-4, 1e-2]
        ok = abs(world.cable[0]) < 0.007
        return CableEstimate(y=float(y), theta=float(theta), quality=1.0, valid=ok,
                             friction_d=1.5e-4)
    return estimate


class _Perception:
    """Perception that reads the fake plant (anything with ``estimate`` and ``reset``)."""

    def __init__(self, world, noise=0.0, seed=0):
        self.estimate = estimator(world, noise, seed)

    def reset(self):
        pass


def stroke(world, controller, name="p", max_travel_m=0.45, stop_on_fall=True):
    backend = FakeBackend(world)
    context = RobotContext(backend, RunConfig(controller=name))
    context.add_skill("tactile.moving",
                      TactileReader(backend.sensors["moving"], pipeline=_Perception(world)))
    context.skill("follow").use_controller(controller, name)
    return follow_stroke(context, max_travel_m=max_travel_m, stop_on_fall=stop_on_fall)


def test_stroke_ends_at_the_travel_bound_and_logs_at_the_frame_rate():
    world = World()
    res = stroke(world, OpenLoopController(), "open-loop", max_travel_m=0.1)
    assert res.reason == "travel"
    # the bound is along +x from the fixed gripper (at x = 0); the TCP starts at 0.04 m
    assert res.travel_m == pytest.approx(0.06, abs=0.002)
    assert res.duration_s == pytest.approx(0.06 / 0.025, rel=0.05)
    assert len(res.stamp_s) == pytest.approx(res.duration_s * 30, abs=2)
    assert len(res.phi) == len(res.state) == len(res.valid) == len(res.probes)
    # Open loop pulls along +x: phi = -alpha at every frame.
    alpha = np.array(res.state)[:, 2]
    np.testing.assert_allclose(np.array(res.phi[1:-1]), -alpha[1:-1], atol=2e-3)
    times = np.array([t for t, _ in world.width_commands])
    assert np.median(np.diff(times)) == pytest.approx(1 / 60, abs=2e-3)
    assert np.all(world.v == 0.0)  # stopped at the end


def test_about_to_fall_stops_the_stroke():
    world = World(y0=0.0052, theta0=0.3)  # beyond the 4 mm limit at the start
    res = stroke(world, PController(2.0, 0.0))
    assert res.reason.startswith("about to fall: |y|")
    assert res.travel_m < 0.01
    assert len(res.phi) == len(res.state)


def test_collected_strokes_let_the_fit_recover_the_law():
    states, phis, trajs = [], [], []
    for i, (y0, th0) in enumerate([(0.002, 0.2), (-0.002, -0.1), (0.0, 0.25), (0.001, -0.2)]):
        world = World(y0, th0)
        res = stroke(world, PController(2.0, 0.01, seed=i), max_travel_m=0.24)
        assert res.reason == "travel"
        states += res.state
        phis += res.phi
        trajs += [i] * len(res.state)
    fit = fit_linear_model(np.array(states), np.array(phis), np.array(trajs), 1 / 30)
    assert fit.r2["y"] > 0.8 and fit.r2["theta"] > 0.8, fit.r2
    # The y and theta rows: the law in y, theta and phi, with no alpha term (alpha only enters
    # through phi, which is measured relative to it).
    np.testing.assert_allclose(fit.A[:2, :2], A2, atol=0.15 * np.abs(A2).max())
    np.testing.assert_allclose(fit.B[:2, 0], B2, rtol=0.15)


def test_lqr_on_the_fitted_law_keeps_the_cable_centred():
    world = World(0.003, 0.25)
    res = stroke(world, LQRController([[60.0, 1.0, -0.5]]), "lqr", max_travel_m=0.24)
    assert res.reason == "travel"
    assert abs(res.state[-1][0]) < 0.001 and abs(res.state[-1][1]) < 0.05
