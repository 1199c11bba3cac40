"""RegraspSkill's re-centring on the kinematic robot, fed scripted tactile estimates.

The moving sensor's reading is scripted against the finger opening: the cable lies at one
offset while gripped and springs to another once the fingers open (it still rests on the
lower pad, so the sensor sees it).
"""

from __future__ import annotations

from cabletree.backends.base import Rate
from cabletree.cables import load_cable
from cabletree.skills.context import RobotContext, RunConfig, SkillStatus
from cabletree.testing import KinematicBackend
from cabletree.types import CableEstimate


class SpringingCable:
    """The moving reader: ``gripped_y`` with the fingers on the cable, ``released_y`` once
    they opened more than 1 mm beyond it; after the move across, the cable lies at the pad
    centre less the part of the move that dragged it along (none here)."""

    def __init__(self, backend: KinematicBackend, gripped_y: float, released_y: float):
        self.backend = backend
        self.gripped_y, self.released_y = gripped_y, released_y
        self.tcp_y_at_release: float | None = None
        self.latest = CableEstimate()

    def _y(self) -> float:
        width = self.backend.moving_gripper.width()
        tcp_y = self.backend.arm.tcp_pose().y
        if width > self.backend.cable.diameter_m + 1e-3:
            if self.tcp_y_at_release is None:
                self.tcp_y_at_release = tcp_y
            # the cable stays where it sprang to while the pad moves under it
            return self.released_y - (tcp_y - self.tcp_y_at_release)
        if self.tcp_y_at_release is not None:
            return self.released_y - (tcp_y - self.tcp_y_at_release)
        return self.gripped_y

    def poll(self) -> CableEstimate:
        self.latest = CableEstimate(y=self._y(), theta=0.0, quality=1.0, valid=True,
                                    width=0.0035, contact_area=2e-5, friction_d=1e-4)
        return self.latest

    def reset(self) -> None:
        self.latest = CableEstimate()


def test_the_move_across_uses_where_the_released_cable_settled():
    spec = load_cable("usb_nylon")
    with KinematicBackend(spec) as backend:
        ctx = RobotContext(backend, RunConfig(cable=spec, seed=0))
        reader = SpringingCable(backend, gripped_y=0.003, released_y=0.005)
        ctx._skills["tactile.moving"] = reader  # the skills take this as the moving reader
        regrasp = ctx.skill("regrasp")
        rate = Rate(backend.clock, ctx.config.control_rate_hz)
        phases = []
        regrasp.start("emergency")
        status = SkillStatus.RUNNING
        for _ in range(5000):
            status = regrasp.step()
            if regrasp._phase_name not in phases[-1:]:
                phases.append(regrasp._phase_name)
            if status != SkillStatus.RUNNING:
                break
            rate.sleep()
        assert status == SkillStatus.SUCCESS, regrasp.message
        assert "resettle" in phases and phases.index("resettle") < phases.index("re-centre")
        assert phases.count("re-centre") == 1, phases  # one move was enough
        # moved across by the settled 5 mm, not the 3 mm read before the release: the cable
        # now runs through the pad centre
        assert reader.tcp_y_at_release is not None
        moved = backend.arm.tcp_pose().y - reader.tcp_y_at_release
        assert abs(moved - 0.005) < 3e-4, moved
        assert abs(reader.latest.y) < 3e-4
