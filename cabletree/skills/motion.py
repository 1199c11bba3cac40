"""Arm motion: servo the TCP to a pose (a calibrated landmark plus an offset), and where the arm
stands along the cable.

Skill ``"motion"``. Moves are velocity-servoed through
:meth:`~cabletree.backends.base.Arm.set_tcp_velocity` one control cycle at a time rather than
with the blocking ``move_to``, so a tree keeps ticking (timeouts, Ctrl-C and higher-priority
branches act during the move) and the shared safety limits clamp every command.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from scipy.spatial.transform import Rotation

from cabletree.errors import UnknownNameError, did_you_mean
from cabletree.skills.context import RobotContext, SkillStatus, register_skill
from cabletree.types import Pose

__all__ = ["MotionSkill"]


class MotionSkill:
    """Move the TCP to a target pose; measure the travel along the cable.

    Args:
        context: the robot.
    """

    def __init__(self, context: RobotContext):
        backend = context.require_backend()
        self.backend = backend
        self.arm = backend.arm
        self.clock = backend.clock
        self.period_s = 1.0 / context.config.control_rate_hz
        self._target: Pose | None = None
        self._keep_orientation = True
        self._speed_m_s = 0.05
        self._tolerance_m = 5e-4
        self._timeout_s = math.inf
        self._start_s = 0.0
        self.message = ""

    # ------------------------------------------------------------------ targets

    def landmark(self, name: str) -> Pose:
        """A calibrated landmark pose of the backend.

        Raises:
            UnknownNameError: the backend has no such landmark.
        """
        marks = self.backend.landmarks()
        if name not in marks:
            known = ", ".join(sorted(marks)) or "none"
            raise UnknownNameError(f"the {self.backend.name} backend has no landmark '{name}'"
                                   f"{did_you_mean(name, marks)} (known: {known})")
        return marks[name]

    def start_move_to_landmark(self, name: str, offset_m: Sequence[float] = (0.0, 0.0, 0.0),
                               **kwargs: float | bool) -> None:
        """Begin a move to a landmark's position plus an offset in the world frame.

        Args:
            name: the landmark (``"jack"``, ``"fixed_gripper"``, ...).
            offset_m: ``(dx, dy, dz)`` added to the landmark's position.
            **kwargs: as :meth:`start_move`.
        """
        mark = self.landmark(name)
        dx, dy, dz = (float(v) for v in offset_m)
        self.start_move(Pose(mark.x + dx, mark.y + dy, mark.z + dz, mark.rx, mark.ry, mark.rz),
                        **kwargs)

    def start_move_by(self, offset_m: Sequence[float], **kwargs: float | bool) -> None:
        """Begin a move by ``(dx, dy, dz)`` in the world frame from where the TCP stands now,
        keeping its orientation.

        Args:
            offset_m: the displacement, metres.
            **kwargs: as :meth:`start_move`.
        """
        dx, dy, dz = (float(v) for v in offset_m)
        tcp = self.arm.tcp_pose()
        self.start_move(Pose(tcp.x + dx, tcp.y + dy, tcp.z + dz, tcp.rx, tcp.ry, tcp.rz),
                        **kwargs)

    def start_move(self, target: Pose, speed_m_s: float = 0.05, tolerance_m: float = 5e-4,
                   timeout_s: float = 30.0, keep_orientation: bool = True) -> None:
        """Begin a move to ``target``.

        Args:
            target: the TCP pose to reach.
            speed_m_s: cruise speed (the arm's limits still apply).
            tolerance_m: position error that counts as arrived.
            timeout_s: give up (FAILURE) after this long on the backend clock.
            keep_orientation: keep the present TCP rotation instead of the target's.
        """
        self._target = target
        self._speed_m_s = speed_m_s
        self._tolerance_m = tolerance_m
        self._timeout_s = timeout_s
        self._keep_orientation = keep_orientation
        self._start_s = self.clock.now()
        self.message = f"moving to {np.round(target.position, 4).tolist()}"

    # ------------------------------------------------------------------ stepping

    def step(self) -> SkillStatus:
        """One control cycle of the move: RUNNING, SUCCESS on arrival, FAILURE on timeout."""
        if self._target is None:
            self.message = "no move started"
            return SkillStatus.FAILURE
        pose = self.arm.tcp_pose()
        error = self._target.position - pose.position
        distance = float(np.linalg.norm(error))
        rot_error = np.zeros(3)
        if not self._keep_orientation:
            rot_error = (Rotation.from_rotvec([self._target.rx, self._target.ry, self._target.rz])
                         * Rotation.from_rotvec([pose.rx, pose.ry, pose.rz]).inv()).as_rotvec()
        if distance <= self._tolerance_m and float(np.linalg.norm(rot_error)) < 1e-2:
            self.arm.stop()
            self._target = None
            self.message = f"arrived ({distance * 1e3:.2f} mm off)"
            return SkillStatus.SUCCESS
        if self.clock.now() - self._start_s > self._timeout_s:
            self.arm.stop()
            self._target = None
            self.message = (f"move timed out after {self._timeout_s:g} s, "
                            f"{distance * 1e3:.1f} mm short")
            return SkillStatus.FAILURE
        # Slow down near the goal: the speed that can brake within the remaining distance,
        # and a proportional approach so the last cycles do not overshoot.
        accel = self.arm.limits.max_linear_accel_m_s2
        speed = min(self._speed_m_s, math.sqrt(2.0 * accel * distance),
                    distance / (2 * self.period_s))
        linear = error / distance * speed if distance > 0 else np.zeros(3)
        angular = np.zeros(3)
        angle = float(np.linalg.norm(rot_error))
        if angle > 0:
            # the same braking profile for the rotation (a plain proportional turn overshot
            # under the arm's angular acceleration limit and swung the held cable)
            limits = self.arm.limits
            rate = min(limits.max_angular_speed_rad_s,
                       math.sqrt(2.0 * limits.max_angular_accel_rad_s2 * angle),
                       angle / (2 * self.period_s))
            angular = rot_error / angle * rate
        self.arm.set_tcp_velocity(np.concatenate([linear, angular]), 2 * self.period_s)
        return SkillStatus.RUNNING

    def stop(self) -> None:
        """Stop the arm if a move is under way."""
        if self._target is not None:
            self.arm.stop()
            self._target = None

    # ------------------------------------------------------------------ along the cable

    def travel_along_cable_m(self) -> float:
        """How far the TCP stands beyond the fixed gripper along +x (the following direction).

        Uses the calibrated ``"fixed_gripper"`` landmark when the backend has one, else x = 0.
        """
        origin = self.backend.landmarks().get("fixed_gripper")
        return self.arm.tcp_pose().x - (origin.x if origin is not None else 0.0)


register_skill("motion", MotionSkill)
