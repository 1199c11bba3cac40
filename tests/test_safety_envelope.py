"""The safety envelope end to end: whatever a controller or a tree asks, what reaches a backend
stays inside the speed, acceleration, workspace, width and current limits."""

from __future__ import annotations

import math

import numpy as np
import py_trees
import yaml
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from cabletree.control.pose import LQRController, OpenLoopController, PController
from cabletree.errors import CabletreeError
from cabletree.runner import run_tree
from cabletree.skills.context import RobotContext, RunConfig
from cabletree.testing import KinematicBackend
from cabletree.tree_loader import load_trees
from cabletree.types import Pose


class Recorder:
    """Wraps a backend's hooks (the last step before the robot) and records what they get."""

    def __init__(self, backend: KinematicBackend):
        self.twists: list[tuple[np.ndarray, np.ndarray, float]] = []  # (twist, position, duration)
        self.moves: list[Pose] = []
        self.widths: list[tuple[str, float, float]] = []
        arm = backend.arm
        send_twist, send_move = arm._send_tcp_velocity, arm._send_move

        def twist_hook(twist, accel, duration):
            self.twists.append((np.array(twist, float), arm.tcp_pose().position, duration))
            send_twist(twist, accel, duration)

        def move_hook(pose, speed, accel):
            self.moves.append(pose)
            send_move(pose, speed, accel)

        arm._send_tcp_velocity, arm._send_move = twist_hook, move_hook
        for g in (backend.moving_gripper, backend.fixed_gripper):
            send_width = g._send_width

            def width_hook(width, current, _g=g, _send=send_width):
                self.widths.append((_g.name, width, current))
                _send(width, current)

            g._send_width = width_hook

    def check(self, backend: KinematicBackend) -> None:
        lim = backend.limits.arm
        lo, hi = np.array(lim.workspace_min), np.array(lim.workspace_max)
        for twist, pos, duration in self.twists:
            assert np.all(np.isfinite(twist))
            assert np.linalg.norm(twist[:3]) <= lim.max_linear_speed_m_s + 1e-9
            assert np.linalg.norm(twist[3:]) <= lim.max_angular_speed_rad_s + 1e-9
            # from inside the box, no command carries the TCP through a wall in its duration
            if lim.contains(pos):
                end = pos + twist[:3] * duration
                assert np.all(end <= hi + 1e-9) and np.all(end >= lo - 1e-9)
        for pose in self.moves:
            assert lim.contains(pose.position)
        assert lim.contains(backend.arm.tcp_pose().position, tol=1e-6)
        for name, width, current in self.widths:
            g = backend.limits.moving_gripper if name == "moving" else backend.limits.fixed_gripper
            assert g.min_width_m <= width <= g.max_width_m
            assert 0 < current <= g.max_current_ma


SUPPRESS = [HealthCheck.too_slow, HealthCheck.filter_too_much]
finite = st.floats(-1e3, 1e3, allow_nan=False)


@settings(max_examples=60, deadline=None, suppress_health_check=SUPPRESS)
@given(st.lists(st.tuples(finite, finite, finite), min_size=1, max_size=60),
       st.lists(st.floats(-1e4, 1e4, allow_nan=False), min_size=3, max_size=3),
       st.sampled_from(["lqr", "p", "open-loop"]), st.floats(0.0, 2.0))
def test_any_controller_output_is_kept_inside_the_envelope(states, gain, kind, speed):
    backend = KinematicBackend()
    rec = Recorder(backend)
    controller = {"lqr": LQRController(np.array([gain])), "p": PController(1e3, 0.5, seed=1),
                  "open-loop": OpenLoopController()}[kind]
    for y, theta, alpha in states:
        twist = controller.command(np.array([y * 1e-3, theta, alpha]), speed)
        backend.arm.set_tcp_velocity(twist, 0.016)
        backend.clock.sleep(0.008)
    rec.check(backend)


LEAVES = st.one_of(
    st.builds(lambda o, s: {"behaviour": "MoveToJack",
                            "params": {"offset_m": list(o), "speed_m_s": s}},
              st.tuples(*[st.floats(-0.6, 0.6)] * 3), st.floats(0.001, 0.25)),
    st.builds(lambda g, c, w: {"behaviour": "GraspCable",
                               "params": {"gripper": g, "current_ma": c, "width_m": w}},
              st.sampled_from(["moving", "fixed"]), st.floats(1.0, 1000.0),
              st.floats(0.0, 0.1)),
    st.builds(lambda g, w: {"behaviour": "OpenGripper", "params": {"gripper": g, "width_m": w}},
              st.sampled_from(["moving", "fixed"]), st.floats(0.0, 0.1)),
    st.builds(lambda d: {"behaviour": "Wait", "params": {"duration_s": d}},
              st.floats(0.0, 0.3)),
)
TREES = st.recursive(LEAVES, lambda inner: st.one_of(
    st.builds(lambda c: {"sequence": {"memory": True, "children": c}},
              st.lists(inner, min_size=1, max_size=4)),
    st.builds(lambda c: {"selector": {"memory": False, "children": c}},
              st.lists(inner, min_size=1, max_size=3)),
    st.builds(lambda c, n: {"retry": {"attempts": n, "child": c}}, inner, st.integers(1, 3)),
), max_leaves=8)


@settings(max_examples=25, deadline=None, suppress_health_check=SUPPRESS)
@given(TREES, st.tuples(st.floats(-0.05, 0.55), st.floats(-0.25, 0.25), st.floats(0.05, 0.6)))
def test_any_tree_keeps_the_robot_inside_the_envelope(tmp_path_factory, root, start):
    path = tmp_path_factory.mktemp("t") / "tree.yaml"
    path.write_text(yaml.safe_dump({"cabletree": 1, "trees": {"random": root}}))
    backend = KinematicBackend(start_pose=Pose(*start))
    rec = Recorder(backend)
    context = RobotContext(backend, RunConfig())
    py_trees.blackboard.Blackboard.clear()
    try:
        built = load_trees(path).build(context, None)
    except CabletreeError:
        assume(False)
    result = run_tree(built, context, max_time_s=2.0)
    assert result.status in ("success", "failure", "timeout", "error")
    if result.status == "error":
        assert isinstance(result.exception, CabletreeError), result.error
    rec.check(backend)
    assert math.isfinite(backend.clock.now())
