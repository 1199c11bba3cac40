"""Grasping and releasing with one gripper: a current-limited close or an open, then a settle check.

Skills ``"gripper.moving"`` and ``"gripper.fixed"``. A grasp closes the fingers with a motor
current limit (the force bound) and succeeds once the fingers have stopped moving for
``settle_s`` on something at least ``min_object_width_m`` wide; closing onto nothing fails.
An open succeeds once the fingers have stayed within ``tolerance_m`` of the target for
``settle_s``, or have stopped short of it (blocked by a fixture) after opening by at least
``min_release_m``.
Everything goes through the backend's :class:`~cabletree.backends.base.Gripper`; time is the
backend clock's.
"""

from __future__ import annotations

import math

from cabletree.backends.base import Gripper
from cabletree.skills.context import RobotContext, SkillStatus, register_skill

__all__ = ["GRIPPERS", "GripperSkill"]

GRIPPERS: tuple[str, ...] = ("moving", "fixed")
"""The grippers of the set-up."""


class GripperSkill:
    """Close (grasp) or open one gripper and report when it has settled.

    Args:
        context: the robot.
        which: ``"moving"`` or ``"fixed"``.
    """

    def __init__(self, context: RobotContext, which: str):
        if which not in GRIPPERS:
            raise ValueError(f"gripper must be one of {GRIPPERS}, got {which!r}")
        backend = context.require_backend()
        self.gripper: Gripper = (backend.moving_gripper if which == "moving"
                                 else backend.fixed_gripper)
        self.clock = backend.clock
        self.which = which
        self._mode: str | None = None
        self._target_m = 0.0
        self._settle_s = 0.0
        self._timeout_s = math.inf
        self._tolerance_m = 0.0
        self._min_object_m = 0.0
        self._open_start_m = 0.0
        self._min_release_m = 0.0
        self._still_m = 0.0
        self._ramp: tuple[float, float, float] | None = None
        self._start_s = 0.0
        self._last_width_m = math.nan
        self._still_since_s = 0.0
        self.message = ""

    def start_grasp(self, current_ma: float, width_m: float = 0.0, settle_s: float = 0.1,
                    timeout_s: float = 2.0, min_object_width_m: float = 0.0005,
                    still_tolerance_m: float = 5e-5, ramp_s: float = 0.0) -> None:
        """Begin closing onto an object.

        With ``ramp_s`` the current goes from the one last commanded to ``current_ma``
        geometrically (the same fraction each cycle) over that time, and the settle check
        starts after it: a squeeze eased at once lets go of whatever load the fingers held
        back at once (traced on ``bench insertion``: a plug pressed 0.6-0.8 mm into the jack's
        top, eased from 800 to 150 mA in one command, sprang 2 mm up in the grip and out of the
        seat; ramped down over 0.4 s or 1 s, it rose to the top and stayed).

        Args:
            current_ma: motor current limit (bounds the squeeze force).
            width_m: width target (below the object's width to press on it).
            settle_s: the fingers must be still this long to count as settled.
            timeout_s: give up (FAILURE) after this long.
            min_object_width_m: a settled width below this means nothing is held.
            still_tolerance_m: width change per step that still counts as "still".
            ramp_s: change the current over this long (0: at once).
        """
        if not (math.isfinite(ramp_s) and ramp_s >= 0.0):
            raise ValueError(f"ramp_s must be finite and >= 0, got {ramp_s}")
        start = self.gripper.last_current_ma
        self._ramp = None
        if ramp_s > 0.0 and start is not None and start > 0.0 and current_ma > 0.0:
            self._ramp = (start, current_ma, ramp_s)
        self.gripper.command_width(width_m, start if self._ramp else current_ma)
        self._begin("grasp", width_m, settle_s, timeout_s + ramp_s, still_tolerance_m)
        self._min_object_m = min_object_width_m

    def start_open(self, width_m: float | None = None, settle_s: float = 0.05,
                   timeout_s: float = 2.0, tolerance_m: float = 5e-4,
                   min_release_m: float = 0.005, still_tolerance_m: float = 5e-5) -> None:
        """Begin opening.

        Args:
            width_m: opening target (None: fully open).
            settle_s: the fingers must be at the target (or stopped) this long.
            timeout_s: give up (FAILURE) after this long.
            tolerance_m: how close to the target counts as there.
            min_release_m: stopping short of the target counts as open once the fingers have
                opened this much (something blocks them; what they held is released).
            still_tolerance_m: width change per step that still counts as "stopped".
        """
        start = self.gripper.width()
        sent = self.gripper.open(width_m)
        self._ramp = None
        self._begin("open", sent, settle_s, timeout_s, tolerance_m)
        self._open_start_m = start
        self._min_release_m = min_release_m
        self._still_m = still_tolerance_m

    def _begin(self, mode: str, target_m: float, settle_s: float, timeout_s: float,
               tolerance_m: float) -> None:
        self._mode = mode
        self._target_m = target_m
        self._settle_s = max(settle_s, 0.0)
        self._timeout_s = timeout_s
        self._tolerance_m = tolerance_m
        self._start_s = self.clock.now()
        self._last_width_m = self.gripper.width()
        self._still_since_s = self._start_s
        self.message = f"{mode} {self.which} gripper"

    def step(self) -> SkillStatus:
        """One control cycle: RUNNING until settled, then SUCCESS or FAILURE."""
        if self._mode is None:
            self.message = "not started"
            return SkillStatus.FAILURE
        now = self.clock.now()
        width = self.gripper.width()
        if self._ramp is not None:
            start, end, duration = self._ramp
            f = min(1.0, (now - self._start_s) / duration)
            self.gripper.command_width(self._target_m, start * (end / start) ** f)
            if f >= 1.0:
                self._ramp = None
            self._still_since_s = now
            self._last_width_m = width
            return SkillStatus.RUNNING
        if self._mode == "grasp":
            moved = abs(width - self._last_width_m) > self._tolerance_m
        else:
            blocked = (abs(width - self._last_width_m) <= self._still_m
                       and width - self._open_start_m >= self._min_release_m)
            moved = abs(width - self._target_m) > self._tolerance_m and not blocked
        if moved:
            self._still_since_s = now
        self._last_width_m = width
        if now - self._still_since_s >= self._settle_s and now > self._start_s:
            if self._mode == "grasp" and width < self._min_object_m:
                self.message = (f"{self.which} gripper closed to {width * 1e3:.2f} mm: "
                                "nothing in the grip")
                return SkillStatus.FAILURE
            self.message = f"{self.which} gripper settled at {width * 1e3:.2f} mm"
            return SkillStatus.SUCCESS
        if now - self._start_s > self._timeout_s:
            self.message = (f"{self.which} gripper did not settle within {self._timeout_s:g} s "
                            f"(width {width * 1e3:.2f} mm)")
            return SkillStatus.FAILURE
        return SkillStatus.RUNNING

    def stop(self) -> None:
        """Keep the present target (holding what is held); nothing else to undo."""
        self._mode = None


register_skill("gripper.moving", lambda context: GripperSkill(context, "moving"))
register_skill("gripper.fixed", lambda context: GripperSkill(context, "fixed"))
