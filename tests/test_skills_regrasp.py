"""RegraspSkill's re-centring and straightening on the kinematic robot, fed scripted
tactile estimates.

The moving sensor's reading is scripted against the finger opening: the cable lies at one
offset while gripped and springs to another once the fingers open (it still rests on the
lower pad, so the sensor sees it).
"""

from __future__ import annotations

import math

import pytest
from scipy.spatial.transform import Rotation

from cabletree.cables import load_cable
from cabletree.control.pose import cable_theta
from cabletree.skills.context import RobotContext, RunConfig, SkillStatus
from cabletree.skills.regrasp import RegraspConfig
from cabletree.testing import KinematicBackend, run_skill
from cabletree.types import CableEstimate, Pose


class SpringingCable:
    """The moving reader: ``gripped_y`` with the fingers on the cable, ``released_y`` once
    they opened more than half the regrasp's release width beyond it (unreadable for
    ``unreadable_s`` after the opening, as a fast spring blurs the imprint); after the
    move across, the cable lies at the pad centre less the part of the move that dragged
    it along (none here)."""

    def __init__(self, backend: KinematicBackend, gripped_y: float, released_y: float,
                 unreadable_s: float = 0.0):
        self.backend = backend
        self.gripped_y, self.released_y = gripped_y, released_y
        self.unreadable_s = unreadable_s
        self.tcp_y_at_release: float | None = None
        self.released_at: float | None = None
        self.latest = CableEstimate()

    def _y(self) -> float:
        width = self.backend.moving_gripper.width()
        tcp_y = self.backend.arm.tcp_pose().y
        if width > self.backend.cable.diameter_m + RegraspConfig.release_width_m / 2:
            if self.tcp_y_at_release is None:
                self.tcp_y_at_release = tcp_y
                self.released_at = self.backend.clock.now()
            # the cable stays where it sprang to while the pad moves under it
            return self.released_y - (tcp_y - self.tcp_y_at_release)
        if self.tcp_y_at_release is not None:
            return self.released_y - (tcp_y - self.tcp_y_at_release)
        return self.gripped_y

    def poll(self) -> CableEstimate:
        y = self._y()
        springing = (self.released_at is not None
                     and self.backend.clock.now() - self.released_at < self.unreadable_s)
        self.latest = CableEstimate(y=y, theta=0.0, quality=1.0, valid=not springing,
                                    width=0.0035, contact_area=2e-5, friction_d=1e-4)
        return self.latest

    def reset(self) -> None:
        self.latest = CableEstimate()


def _regrasp_springing(gripped_y: float, released_y: float, unreadable_s: float = 0.0,
                       ) -> tuple[SpringingCable, KinematicBackend, list[str], SkillStatus, str]:
    """Run an emergency regrasp on a :class:`SpringingCable`; return the reader, the robot,
    the phases in order, the status and the regrasp's message."""
    spec = load_cable("usb_nylon")
    backend = KinematicBackend(spec)
    ctx = RobotContext(backend, RunConfig(cable=spec, seed=0))
    reader = SpringingCable(backend, gripped_y, released_y, unreadable_s)
    ctx._skills["tactile.moving"] = reader  # the skills take this as the moving reader
    regrasp = ctx.skill("regrasp")
    phases: list[str] = []

    def note_phase() -> None:
        if regrasp._phase_name not in phases[-1:]:
            phases.append(regrasp._phase_name)

    regrasp.start("emergency")
    status = run_skill(backend, regrasp, 40.0, ctx.config.control_rate_hz, note_phase)
    return reader, backend, phases, status, regrasp.message


def test_the_move_across_waits_for_the_springing_cable_to_be_read():
    # the released cable springs from 3 to 5 mm, unreadable for 0.4 s: one move by the
    # settled 5 mm, not by the 3 mm read before the release
    reader, backend, phases, status, message = _regrasp_springing(0.003, 0.005, 0.4)
    with backend:
        assert status == SkillStatus.SUCCESS, message
        assert phases.count("re-centre") == 1, phases
        assert abs(reader.latest.y) < 3e-4, reader.latest.y


@pytest.mark.parametrize("released_y", [
    # sprung 9 mm off, beyond a plausible reading: the move by the 3 mm read before the
    # release leaves it 6 mm off; gripped again, it is read there and re-centred once more
    0.009,
    # sprung 10.7 mm off (unreadable), the same move leaves its centre 7.7 mm off, past the
    # follow skill's bound of 7.5 mm but still pressing the pad: read there while the fixed
    # gripper holds the cable, and moved across once more
    0.0107,
])
def test_a_cable_that_springs_past_a_readable_imprint_gets_another_round(released_y):
    reader, backend, phases, status, message = _regrasp_springing(0.003, released_y)
    with backend:
        assert status == SkillStatus.SUCCESS, message
        assert phases.count("re-centre") == 2, phases
        assert abs(reader.latest.y) < 3e-4, reader.latest.y


def test_the_move_across_uses_where_the_released_cable_settled():
    spec = load_cable("usb_nylon")
    with KinematicBackend(spec) as backend:
        ctx = RobotContext(backend, RunConfig(cable=spec, seed=0))
        reader = SpringingCable(backend, gripped_y=0.003, released_y=0.005)
        ctx._skills["tactile.moving"] = reader  # the skills take this as the moving reader
        regrasp = ctx.skill("regrasp")
        phases = []

        def note_phase() -> None:
            if regrasp._phase_name not in phases[-1:]:
                phases.append(regrasp._phase_name)

        regrasp.start("emergency")
        status = run_skill(backend, regrasp, 40.0, ctx.config.control_rate_hz, note_phase)
        assert status == SkillStatus.SUCCESS, regrasp.message
        assert "resettle" in phases and phases.index("resettle") < phases.index("re-centre")
        assert phases.count("re-centre") == 1, phases  # one move was enough
        # moved across by the settled 5 mm, not the 3 mm read before the release: the cable
        # now runs through the pad centre
        assert reader.tcp_y_at_release is not None
        moved = backend.arm.tcp_pose().y - reader.tcp_y_at_release
        assert abs(moved - 0.005) < 3e-4, moved
        assert abs(reader.latest.y) < 3e-4


class TurnedCable:
    """The moving reader: a centred cable at ``theta`` to the sensor X axis. The held cable
    turns with the gripper, so the reading does not change while it is carried."""

    def __init__(self, theta_rad: float):
        self.theta_rad = theta_rad
        self.latest = CableEstimate()
        self.invalid_run = 0

    def poll(self) -> CableEstimate:
        self.latest = CableEstimate(y=0.0, theta=self.theta_rad, quality=1.0, valid=True,
                                    width=0.0035, contact_area=2e-5, friction_d=1e-4)
        return self.latest

    def reset(self) -> None:
        self.latest = CableEstimate()


def _regrasp_turned(theta_deg: float, start_yaw_deg: float = 0.0, kind: str = "emergency",
                    ) -> tuple[KinematicBackend, RobotContext, float]:
    """Regrasp a cable measured at ``theta_deg`` by a gripper turned ``start_yaw_deg`` about
    the vertical; return the robot, its context and the TCP's turn afterwards, degrees."""
    spec = load_cable("usb_nylon")
    start = Pose(0.3, 0.0, 0.3, 0.0, 0.0, math.radians(start_yaw_deg))
    backend = KinematicBackend(spec, start_pose=start)
    ctx = RobotContext(backend, RunConfig(cable=spec, seed=0))
    reader = TurnedCable(math.radians(theta_deg))
    ctx._skills["tactile.moving"] = reader
    reader.poll()
    regrasp = ctx.skill("regrasp")
    regrasp.start(kind)
    status = run_skill(backend, regrasp, 40.0, ctx.config.control_rate_hz)
    assert status == SkillStatus.SUCCESS, regrasp.message
    pose = backend.arm.tcp_pose()
    yaw = Rotation.from_rotvec([pose.rx, pose.ry, pose.rz]).as_euler("ZXY", degrees=True)[0]
    return backend, ctx, float(yaw)


def test_the_return_turns_a_turned_cable_onto_the_fixed_gripper_axis():
    backend, _, yaw = _regrasp_turned(5.0)
    assert abs(yaw + 5.0) < 0.6, yaw  # the cable it carried now runs along the fixed axis
    # the gripper stays turned; the pose state measures theta against the fixed gripper
    fixed = backend.landmarks()["fixed_gripper"]
    theta = cable_theta(backend.arm.tcp_pose(), math.radians(5.0), fixed)
    assert abs(math.degrees(theta)) < 0.6, math.degrees(theta)
    backend.close()


def test_a_regular_regrasp_does_not_turn_the_gripper():
    backend, _, yaw = _regrasp_turned(5.0, kind="regular")
    assert abs(yaw) < 1e-6, yaw
    backend.close()


def test_a_nearly_straight_cable_is_not_turned_and_a_large_turn_is_bounded():
    backend, _, yaw = _regrasp_turned(0.5)
    assert abs(yaw) < 1e-6, yaw
    backend.close()
    backend, ctx, yaw = _regrasp_turned(45.0)
    limit = math.degrees(ctx.skill("regrasp").config.max_straighten_rad)
    assert abs(yaw + limit) < 0.6, yaw
    backend.close()


def test_the_gripper_turns_no_further_than_its_bound_when_already_turned():
    # turned to the bound by an earlier regrasp, the curled cable is back at 10 deg on the
    # pad: the gripper stays at the bound instead of turning further
    backend, _, yaw = _regrasp_turned(10.0, start_yaw_deg=-6.0)
    assert abs(yaw + 6.0) < 0.1, yaw
    backend.close()
    # a cable turned the other way brings the gripper back toward the axis
    backend, _, yaw = _regrasp_turned(-3.0, start_yaw_deg=-6.0)
    assert abs(yaw - 3.0) < 0.6, yaw
    backend.close()


def test_the_moving_gripper_squeezes_with_its_full_current_while_the_fixed_one_lets_go():
    # traced on the stiff HDMI cable: at 600 mA the cable turned in the pads when the fixed
    # gripper opened; the hand-over holds with the gripper's full current
    spec = load_cable("usb_nylon")
    backend = KinematicBackend(spec)
    ctx = RobotContext(backend, RunConfig(cable=spec, seed=0))
    ctx._skills["tactile.moving"] = SpringingCable(backend, 0.0, 0.0)
    regrasp = ctx.skill("regrasp")
    currents: dict[str, set[float]] = {}

    def note_current() -> None:
        current = backend.moving_gripper.last_current_ma
        currents.setdefault(regrasp._phase_name, set()).add(current)

    with backend:
        regrasp.start("regular")
        status = run_skill(backend, regrasp, 40.0, ctx.config.control_rate_hz, note_current)
        assert status == SkillStatus.SUCCESS, regrasp.message
        full = backend.moving_gripper.limits.max_current_ma
        for phase in ("open fixed", "return", "close fixed"):
            assert currents[phase] == {full}, (phase, currents[phase])


def _handover_of_a_turned_cable(theta_deg: float, retries: int
                                ) -> tuple[KinematicBackend, SkillStatus, str, list[str]]:
    """A regular regrasp of a centred cable at ``theta_deg`` on the moving pad, whose fixed
    jaws catch the cable only where its line crosses their centre within 3 mm."""
    spec = load_cable("usb_nylon")
    backend = KinematicBackend(spec, start_pose=Pose(0.3, 0.0, 0.3))
    ctx = RobotContext(backend, RunConfig(cable=spec, seed=0))
    reader = TurnedCable(math.radians(theta_deg))
    ctx._skills["tactile.moving"] = reader
    reader.poll()
    regrasp = ctx.skill("regrasp")
    regrasp.config.handover_retries = retries
    fixed_pose = backend.landmarks()["fixed_gripper"]
    phases: list[str] = []

    def jaws_see_the_cable_line() -> None:
        if not phases or phases[-1] != regrasp._phase_name:
            phases.append(regrasp._phase_name)
        fingers = backend.fixed_gripper
        if fingers.width() <= spec.diameter_m + 1e-6:
            return  # closed: what it holds stays held
        tcp = backend.arm.tcp_pose()
        line_y = tcp.y + (fixed_pose.x - tcp.x) * math.tan(math.radians(theta_deg))
        backend._fixed.object_width_m = (spec.diameter_m if abs(line_y - fixed_pose.y) < 0.003
                                         else 0.0)

    with backend:
        regrasp.start("regular")
        status = run_skill(backend, regrasp, 40.0, ctx.config.control_rate_hz,
                           jaws_see_the_cable_line)
    return backend, status, regrasp.message, phases


def test_a_handover_that_misses_the_fixed_jaws_moves_the_cable_line_onto_them_and_closes_again():
    # at 30 deg the cable leaves the pad 25 mm before the fixed jaws 14 mm to the side
    backend, status, message, phases = _handover_of_a_turned_cable(30.0, retries=1)
    assert status == SkillStatus.SUCCESS, message
    assert phases.count("close fixed") == 2 and "re-place" in phases, phases
    assert phases.index("reopen fixed") < phases.index("re-place"), phases
    # the TCP stands where the cable's line runs through the fixed pad's centre
    fixed_pose = backend.landmarks()["fixed_gripper"]
    tcp = backend.arm.tcp_pose()
    line_y = tcp.y + (fixed_pose.x - tcp.x) * math.tan(math.radians(30.0))
    assert abs(line_y - fixed_pose.y) < 1e-3, line_y
    assert backend.fixed_gripper.width() > backend.cable.diameter_m / 2


def test_without_retries_a_missed_handover_fails_in_the_close():
    _, status, message, phases = _handover_of_a_turned_cable(30.0, retries=0)
    assert status == SkillStatus.FAILURE
    assert "close fixed" in message and "re-place" not in phases, message


def test_a_straight_cable_is_handed_over_at_once():
    _, status, message, phases = _handover_of_a_turned_cable(0.0, retries=1)
    assert status == SkillStatus.SUCCESS, message
    assert "re-place" not in phases and phases.count("close fixed") == 1, phases
