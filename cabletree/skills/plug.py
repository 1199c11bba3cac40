"""The plug: feeling it, aligning it over the jack by touch, and inserting it.

- :class:`PlugSkill` answers "is the plug in the grip?" from the moving sensor's plug detector
  (an imprint markedly rounder than the cable's, :mod:`cabletree.perception.plug`).
- :class:`AlignSkill` measures the plug's pose in the grip from tactile estimates (offset y and
  angle theta of the housing's imprint), turns the gripper so the pin points straight down,
  and places the pin's tip over the jack's calibrated bore; it re-measures after turning
  (the plug can shift in the grip) and corrects until the tilt left is below a bound.
- :class:`InsertSkill` pushes the pin down into the bore, watching the shear of the markers:
  a jammed pin pushes back on the gel, and the skill stops instead of forcing it.

Geometry (the plug was felt as its housing reached the pad centre; the pin follows the housing
along +X of the sensor)::

      pad (sensor frame, seen from above)          after turning (seen from the side)
     +-------------------------+                       TCP
     |          housing  pin   |                        |  gripper
     |  cable ====#####|-----> tip (s = L_h + L_p)     ##  housing
     +-------------------------+                        |  pin
               ^ pad centre (s = 0), axis at y, theta   v  tip -> bore

The tip in the TCP frame is ``c + s a`` with ``c = (0, y, 0)`` and ``a = (cos theta,
sin theta, 0)``; the TCP rotation ``Ry(+90 deg) Rz(-theta)`` maps ``a`` to world ``-z``.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial.transform import Rotation

from cabletree.cables import PlugSpec
from cabletree.skills.context import SkillStatus, register_skill
from cabletree.types import Pose

if TYPE_CHECKING:
    from cabletree.skills.context import RobotContext
    from cabletree.skills.tactile import TactileReader

__all__ = ["AlignSkill", "InsertSkill", "PlugSkill", "tip_target"]

HOVER_M = 0.004
"""Height of the pin's tip above the bore's top when aligned."""


def _plug(context: RobotContext) -> PlugSpec:
    cable = context.config.cable
    return cable.plug if cable is not None and cable.plug is not None else PlugSpec()


def tip_target(jack: Pose, y_m: float, theta_rad: float, tip_distance_m: float,
               hover_m: float = HOVER_M) -> Pose:
    """The TCP pose that puts the pin's tip ``hover_m`` above the bore, pin pointing down.

    Args:
        jack: calibrated pose of the bore's top centre (bore axis +z).
        y_m: the plug axis' offset across the pad, as measured.
        theta_rad: the plug axis' angle to sensor X, as measured.
        tip_distance_m: distance along the axis from the pad centre to the tip.
        hover_m: height of the tip above the bore's top.

    Returns:
        The TCP target pose.
    """
    rot = Rotation.from_euler("y", math.pi / 2) * Rotation.from_euler("z", -theta_rad)
    axis = np.array([math.cos(theta_rad), math.sin(theta_rad), 0.0])
    tip_local = np.array([0.0, y_m, 0.0]) + tip_distance_m * axis
    tip_world = np.array([jack.x, jack.y, jack.z + hover_m])
    tcp = tip_world - rot.apply(tip_local)
    return Pose(*tcp, *rot.as_rotvec())


class PlugSkill:
    """Whether the plug is in the moving gripper (see the module docstring).

    Args:
        context: the robot.
    """

    def __init__(self, context: RobotContext):
        self.context = context
        self.reader: TactileReader = context.skill("tactile.moving")

    def plug_felt(self, min_width_m: float | None = None) -> bool:
        """True once the plug has been felt.

        Args:
            min_width_m: if given, also count any valid imprint at least this wide.
        """
        if self.reader.plug.detected:
            return True
        est = self.reader.latest
        return bool(min_width_m is not None and est.valid and est.width >= min_width_m)


class AlignSkill:
    """Turn the pin down and bring its tip over the bore, by touch (module docstring).

    Args:
        context: the robot.
    """

    def __init__(self, context: RobotContext):
        backend = context.backend
        assert backend is not None
        self.context = context
        self.backend = backend
        self.reader: TactileReader = context.skill("tactile.moving")
        self.motion = context.skill("motion")
        self.message = ""
        self.tilt_rad = math.nan
        self._jack = Pose()
        self._phase = ""
        self._samples: list[tuple[float, float]] = []
        self._max_angle = 0.09
        self._start_s = 0.0
        self._timeout_s = 10.0
        self._rounds = 0
        self._theta_used = 0.0

    def start(self, jack_pose: Pose, max_angle_rad: float = 0.09,
              timeout_s: float = 10.0) -> None:
        """Begin aligning over ``jack_pose`` (calibrated bore top centre)."""
        self._jack = jack_pose
        self._max_angle = max_angle_rad
        self._timeout_s = timeout_s
        self._start_s = self.backend.clock.now()
        self._rounds = 0
        self._measure()

    def _measure(self) -> None:
        self._phase = "measure"
        self._samples = []
        self.message = "measuring the plug in the grip"

    def step(self) -> SkillStatus:
        """One control cycle."""
        if self.backend.clock.now() - self._start_s > self._timeout_s:
            self.motion.stop()
            self.message = f"alignment timed out in phase '{self._phase}'"
            return SkillStatus.FAILURE
        if self._phase == "measure":
            est = self.reader.poll()
            if est is not None and est.valid:
                self._samples.append((est.y, est.theta))
            if len(self._samples) < 5:
                return SkillStatus.RUNNING
            y, theta = np.median(np.array(self._samples), axis=0)
            plug = _plug(self.context)
            # the housing's start sits at the pad centre when the plug is felt
            tip = plug.housing_length_m + plug.length_m
            if self._rounds > 0:
                # after turning, theta is the tilt of the pin away from vertical
                self.tilt_rad = abs(float(theta - self._theta_used))
                if self.tilt_rad <= self._max_angle:
                    self.message = (f"aligned: tilt {math.degrees(self.tilt_rad):.1f} deg, "
                                    f"offset {y * 1e3:.2f} mm")
                    return SkillStatus.SUCCESS
            self._theta_used = float(theta)
            target = tip_target(self._jack, float(y), float(theta), tip)
            self.motion.start_move(target, speed_m_s=0.03, tolerance_m=2e-4, timeout_s=8.0,
                                   keep_orientation=False)
            self._phase = "move"
            self._rounds += 1
            return SkillStatus.RUNNING
        status = self.motion.step()
        if status == SkillStatus.FAILURE:
            self.message = f"alignment move failed: {self.motion.message}"
            return SkillStatus.FAILURE
        if status == SkillStatus.SUCCESS:
            self._measure()
        return SkillStatus.RUNNING

    def stop(self) -> None:
        """Stop moving."""
        self.motion.stop()


class InsertSkill:
    """Push the pin into the bore, stopping when the gel feels it jam (module docstring).

    Args:
        context: the robot.
    """

    def __init__(self, context: RobotContext):
        backend = context.backend
        assert backend is not None
        self.context = context
        self.backend = backend
        self.reader: TactileReader = context.skill("tactile.moving")
        self.period_s = 1.0 / context.config.control_rate_hz
        self.message = ""
        self._active = False
        self._z0 = 0.0
        self._depth = 0.012
        self._speed = 0.005
        self._start_s = 0.0
        self._timeout_s = 10.0
        self._d0: float | None = None
        self._d_limit = 0.0

    def start(self, jack_pose: Pose, depth_m: float = 0.012, speed_m_s: float = 0.005,
              max_force_n: float = 5.0, timeout_s: float = 10.0) -> None:
        """Begin pushing down by ``depth_m`` plus the hover height.

        Args:
            jack_pose: the bore (only its height is used: the plug is already over it).
            depth_m: how deep the pin must go.
            speed_m_s: descent speed.
            max_force_n: push-back that counts as jammed; felt as marker shear, with the
                sensor's shear compliance taken as 0.1 mm of mean displacement per newton.
            timeout_s: give up after this long.
        """
        self._z0 = self.backend.arm.tcp_pose().z
        self._depth = depth_m + HOVER_M
        self._speed = speed_m_s
        self._start_s = self.backend.clock.now()
        self._timeout_s = timeout_s
        self._d0 = None
        self._d_limit = max_force_n * 1e-4
        self._active = True
        self.message = f"inserting {depth_m * 1e3:.1f} mm"

    def step(self) -> SkillStatus:
        """One control cycle of the descent."""
        arm = self.backend.arm
        now = self.backend.clock.now()
        est = self.reader.poll()
        if est is not None and est.valid:
            if self._d0 is None:
                self._d0 = est.friction_d
            elif est.friction_d - self._d0 > self._d_limit:
                self.stop()
                self.message = (f"jammed: marker shear rose by "
                                f"{(est.friction_d - self._d0) * 1e3:.2f} mm")
                return SkillStatus.FAILURE
        descended = self._z0 - arm.tcp_pose().z
        if descended >= self._depth:
            self.stop()
            self.message = f"pushed {descended * 1e3:.1f} mm down: seated"
            return SkillStatus.SUCCESS
        if now - self._start_s > self._timeout_s:
            self.stop()
            self.message = f"insertion timed out after {descended * 1e3:.1f} mm"
            return SkillStatus.FAILURE
        arm.set_tcp_velocity([0.0, 0.0, -self._speed, 0.0, 0.0, 0.0], 2 * self.period_s)
        return SkillStatus.RUNNING

    def stop(self) -> None:
        """Stop the arm."""
        if self._active:
            self.backend.arm.stop()
            self._active = False


register_skill("plug", PlugSkill)
register_skill("align", AlignSkill)
register_skill("insert", InsertSkill)
