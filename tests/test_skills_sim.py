"""Skills against the simulator: following, regrasping, the plug geometry."""

from __future__ import annotations

import ast
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from cabletree.backends.base import Rate
from cabletree.cables import load_cable
from cabletree.skills.context import RobotContext, RunConfig, SkillStatus
from cabletree.skills.plug import HOVER_M, tip_target
from cabletree.testing import run_skill
from cabletree.types import Pose

SKILLS = Path(__file__).resolve().parent.parent / "cabletree" / "skills"


def test_skills_import_neither_py_trees_nor_the_simulator():
    """Skills see the robot only through the backend contract."""
    for path in SKILLS.glob("*.py"):
        tree = ast.parse(path.read_text())
        names = [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
        names += [n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)]
        for name in names:
            assert not name.startswith(("py_trees", "pybullet", "cabletree.backends.pybullet")), \
                f"{path.name} imports {name}"


@pytest.mark.parametrize("theta_deg", [-20.0, 0.0, 15.0])
@pytest.mark.parametrize("y_mm", [-1.5, 0.0, 2.0])
def test_tip_target_puts_the_pin_tip_over_the_bore_pointing_down(theta_deg, y_mm):
    jack = Pose(0.3, -0.15, 0.15)
    theta, y, dist = math.radians(theta_deg), y_mm * 1e-3, 0.035
    target = tip_target(jack, y, theta, dist)
    rot = Rotation.from_rotvec([target.rx, target.ry, target.rz])
    axis_local = np.array([math.cos(theta), math.sin(theta), 0.0])
    tip = target.position + rot.apply(np.array([0.0, y, 0.0]) + dist * axis_local)
    np.testing.assert_allclose(tip, [0.3, -0.15, 0.15 + HOVER_M], atol=1e-12)
    np.testing.assert_allclose(rot.apply(axis_local), [0, 0, -1], atol=1e-12)


def _context(cable: str, seed: int, controller: str = "p"):
    from cabletree.backends.pybullet import SimBackend

    spec = load_cable(cable)
    backend = SimBackend(spec, seed=seed)
    return backend, RobotContext(backend, RunConfig(controller=controller, cable=spec, seed=seed))


def test_follow_slides_along_the_cable_on_perception_alone():
    backend, ctx = _context("usb_nylon", seed=2)
    with backend:
        grasp = ctx.skill("gripper.moving")
        grasp.start_grasp(300.0)
        assert run_skill(backend, grasp, 2.0) == SkillStatus.SUCCESS
        follow = ctx.skill("follow")
        follow.start(speed_m_s=0.025)
        x0 = backend.arm.tcp_pose().x
        assert run_skill(backend, follow, 3.0) == SkillStatus.RUNNING
        travelled = backend.arm.tcp_pose().x - x0
        assert 0.05 < travelled < 0.08  # ~3 s at 0.025 m/s after the ramp
        assert ctx.stats.follow_distance_m == pytest.approx(travelled, abs=2e-3)
        assert backend.truth.held()
        assert backend.truth.followed_length_m() > 0.04  # the cable slid, not dragged
        est, true = follow.reader.latest, backend.truth.cable_state()
        assert est.valid and abs(est.y - true.y) < 0.5e-3
        assert not follow.about_to_fall()


def test_regrasp_hands_the_cable_to_the_fixed_gripper_and_grips_again():
    backend, ctx = _context("usb_nylon", seed=2)
    with backend:
        grasp = ctx.skill("gripper.moving")
        grasp.start_grasp(300.0)
        assert run_skill(backend, grasp, 2.0) == SkillStatus.SUCCESS
        follow = ctx.skill("follow")
        follow.start(speed_m_s=0.025)
        run_skill(backend, follow, 3.0)
        assert backend.truth.held()
        slid_before = backend.truth.followed_length_m()
        regrasp = ctx.skill("regrasp")
        regrasp.start("regular")
        status = run_skill(backend, regrasp, 15.0)
        assert status == SkillStatus.SUCCESS, regrasp.message
        tcp = backend.arm.tcp_pose()
        fixed = backend.landmarks()["fixed_gripper"]
        assert tcp.x - fixed.x == pytest.approx(regrasp.config.return_offset_m, abs=2e-3)
        assert backend.truth.held()
        assert backend.fixed_gripper.width() < 2 * ctx.config.cable.diameter_m
        # nothing slid through the moving gripper while it carried the cable back
        assert backend.truth.followed_length_m() == pytest.approx(slid_before, abs=5e-3)
        # asking again without progress is refused instead of looping
        regrasp.start("emergency")
        assert regrasp.step() == SkillStatus.FAILURE and "refused" in regrasp.message
        assert not regrasp.stuck  # an emergency refusal leaves the follow to go on
        regrasp.start("regular")
        assert regrasp.step() == SkillStatus.FAILURE and regrasp.stuck
        # at the workspace bound with no regrasp possible, following fails instead of
        # holding still for ever
        follow.start(speed_m_s=0.025, max_travel_m=0.0)
        assert run_skill(backend, follow, 1.0) == SkillStatus.FAILURE
        assert "stuck at the workspace bound" in follow.message


def test_a_turn_of_the_simulated_arm_arrives_without_overshooting():
    """The motion skill brakes a rotation as it brakes a translation (a proportional turn
    under the arm's acceleration limit swung past a 5 deg target by another 5 deg)."""
    backend, ctx = _context("usb_nylon", seed=2)
    with backend:
        motion = ctx.skill("motion")
        start = backend.arm.tcp_pose()
        target = Rotation.from_rotvec([0.0, 0.0, math.radians(-5.0)]) * Rotation.from_rotvec(
            [start.rx, start.ry, start.rz])
        motion.start_move(Pose(start.x, start.y, start.z, *target.as_rotvec()),
                          keep_orientation=False)
        worst = 0.0

        def track() -> None:
            nonlocal worst
            pose = backend.arm.tcp_pose()
            off = (target.inv() * Rotation.from_rotvec([pose.rx, pose.ry, pose.rz])).as_rotvec()
            if off[2] < 0:  # beyond the target, turning clockwise
                worst = max(worst, -off[2])

        status = run_skill(backend, motion, 3.2, on_step=track)
        rate = Rate(backend.clock, 125.0)
        for _ in range(100):  # the arm brakes after arriving
            rate.sleep()
            track()
        assert status == SkillStatus.SUCCESS, motion.message
        assert math.degrees(worst) < 0.5, math.degrees(worst)


@pytest.mark.slow
def test_headphone_demo_follows_to_the_plug_and_seats_it():
    """End to end (minutes): the shipped headphone tree on the sim, judged by the sim's truth."""
    from cabletree.backends.pybullet import SimBackend
    from cabletree.runner import run_tree
    from cabletree.tree_loader import load_trees

    tree_file = Path(__file__).resolve().parent.parent / "trees" / "headphone_insertion.yaml"
    spec = load_cable("headphone")
    context = RobotContext(None, RunConfig(controller="lqr", cable=spec, seed=0))
    root = load_trees(tree_file).build(context, None)
    with SimBackend(spec, seed=0) as backend:
        context.backend = backend
        result = run_tree(root, context, max_time_s=240.0, tree_name="headphone_insertion")
        plug = backend.truth.plug_state()
    assert result.plug_detected, result
    # felt at the plug, not somewhere along the cable
    assert result.followed_fraction is not None and result.followed_fraction > 0.9
    assert result.status == "success", result
    assert result.inserted is True and plug.seated, plug
    assert result.to_json()["plug"]["seated"] is True
