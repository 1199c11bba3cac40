"""Regrasping: feeding the cable to the fixed gripper and gripping again next to it.

The paper's regrasp, used both at the workspace bound (``kind="regular"``) and when the cable
is about to fall (``kind="emergency"``). One step per control cycle through these phases:

1. ``hold``: the moving gripper squeezes the cable firmly (it must not slide now);
2. ``open fixed``: the fixed gripper lets go of the cable's earlier part;
3. ``return``: the moving gripper carries its part of the cable back beside the fixed
   gripper, placing the cable (by its measured offset y) on the fixed gripper's pad centre;
   in an emergency regrasp it also turns about the vertical by the cable's measured angle
   theta (at most 6 deg from the fixed gripper's axis) so that the cable it holds runs
   along the fixed gripper's axis. Otherwise the fixed jaws pinch it turned and the turn
   outlives the regrasp: pulled along the axis, a cable leaving it at theta slides across
   the pad by about theta times the distance pulled (traced in ``bench faults``: 4 mm
   within 35 mm, four emergency regrasps in a row). The gripper stays turned while
   following; the pose state takes theta against the fixed gripper's axis
   (:func:`cabletree.control.pose.cable_theta`);
4. ``close fixed``: the fixed gripper pinches the cable there;
5. ``sense``: once the dangling part has calmed, the moving sensor measures where the cable
   lies in the moving pad (carrying the cable never re-centres it: friction drags it along);
6. ``release``: only if the cable lies off the moving pad's centre: the moving gripper
   opens a little (the fixed gripper, a few centimetres behind, keeps the cable in place);
7. ``resettle``: the released cable springs toward its natural place; the moving sensor
   (the cable still rests on its pad) reads where it settles;
8. ``re-centre``: the gripper moves across by that offset so the cable runs through its pad
   centre;
9. ``grip``: the moving gripper closes with the following grasp force; the follow skill
   starts a new grasp.

A regrasp asked for before the cable has slid ``min_progress_m`` since the previous one fails
at once: regrasping in place again and again would never end. A regular regrasp also fails at
once, leaving the follow skill sliding on, when the cable's end passes the fingers within the
arm's reach (:meth:`FollowSkill.end_within_reach`): carried back, the short tail slipped out.
Each phase has a time limit; any failure (a gripper that closes on nothing, a move that does
not arrive) ends the regrasp with FAILURE and a message saying which phase.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial.transform import Rotation

from cabletree.control.pose import cable_point_world, cable_theta
from cabletree.skills.context import SkillStatus, register_skill
from cabletree.skills.follow import DEFAULT_FIXED_GRIPPER, MAX_PLAUSIBLE_Y_M
from cabletree.types import Pose

if TYPE_CHECKING:
    from cabletree.skills.context import RobotContext

__all__ = ["RegraspConfig", "RegraspSkill"]


_RECENTRE_PHASES = ("release", "resettle", "re-centre")
"""Phases run only when the cable lies off the moving pad's centre."""


class RegraspConfig:
    """Settings of the regrasp (class attributes; override on an instance to tune).

    Attributes:
        hold_current_ma: moving gripper current while the fixed gripper lets go and the
            cable is carried back: 1000 mA, the simulated gripper's full current (a gripper
            with a lower limit clamps the command to it; traced on ``bench cables``,
            hdmi_rubber, seed 2103035329: at 600 mA the stiff cable turned in the pads from
            -9 to -31 deg as the fixed gripper opened, and was lost after the regrasp).
        fixed_current_ma: fixed gripper current when pinching.
        grip_current_ma: moving gripper current for the new grasp (as GraspCable's default).
        return_offset_m: TCP x beside the fixed gripper's pad centre when handing over
            (pad edges 5 mm apart; at 40 mm the cable's earlier part, now a hanging loop,
            bent the short stretch down ~18 mm at the fixed jaws, and the jaws yanked it up
            when closing, forcing the moving fingers open).
        release_width_m: moving gripper opening above its grip width while re-centring.
        move_speed_m_s: speed of the return and re-centring moves.
        settle_s: time the fingers must be still to count as settled.
        calm_s: wait after the fixed gripper closes, before sensing.
        min_progress_m: a regrasp asked for before the cable has slid this far since the
            previous one fails at once (regrasping again would loop without progress).
        recentre_above_m: re-centre (release, move across, grip again) only when the cable
            lies further than this from the moving pad's centre (the moving sensor's reading
            after the hand-over); sliding does not centre it: the pad drags the cable along.
        max_recentre_rounds: sense/release/re-centre/grip rounds at most (the opened fingers
            still drag the cable, which rests on the lower pad, part of the way).
        sense_max_y_m: while the fixed gripper holds the cable, moving-sensor readings up to
            this far off centre are taken as where the cable lies (the follow skill's bound,
            :data:`~cabletree.skills.follow.MAX_PLAUSIBLE_Y_M`, is the pad's half-width):
            a cable whose centre has just left the pad still presses its side into it. Traced
            on ``bench cables``, usb_rubber, seed 1334266808: released, the cable sprang to
            9 mm and -40 deg, the move by the reading taken before left it 8.05 mm off, read
            as 7.74 mm; rejected as implausible, it was gripped there and lost 3.5 s later.
        resettle_s: after the release, how long the moving sensor watches where the cable
            settles before the move across, at least (traced in lost runs of ``bench
            faults``: a released cable sprang from 3.5 to 6.9 mm off centre, and the move by
            the reading taken before the release left it there).
        resettle_max_s: how long at most; the watch ends earlier once the last
            ``resettle_frames`` readings lie within ``resettle_spread_m`` of each other
            (traced: a cable held straight against its curl sprang from 4.5 to 9.3 mm in
            0.1 s, the frames in between unreadable; after 0.15 s the readings still mixed
            before and after, and the move went 4.5 mm of the 9).
        resettle_frames: readings that must agree.
        resettle_spread_m: how closely.
        straighten_kinds: the regrasps whose return turns the gripper (measured with
            ``cabletree bench``, 5 trials a case, against no turn: emergency regrasps only
            kept image noise sigma 10 at 1.00 (0.86) and hdmi_rubber at 0.40 (0.30), and
            lost one usb_rubber trial (0.89 against 0.975); turning on regular regrasps
            too lost one LQR usb_nylon trial of the controllers suite and two usb_rubber
            ones (0.80): a cable with a stored curl comes back to its own angle within a
            few centimetres, and held straight against it, it sprang out when the fingers
            opened to re-centre it).
        straighten_above_rad: the return turns the gripper only when the cable it holds
            lies further than this from the fixed gripper's axis.
        max_straighten_rad: the gripper never stands turned further than this from the
            fixed gripper's axis (a curled cable comes back to its own angle after the
            regrasp, so each regrasp found it turned further on the pad and turned the
            gripper further: -8, -14, -25, -29 deg in one traced run; with 20 deg, a cable
            straightened by 11 deg sprang to 24 deg on the pad when the fingers opened to
            re-centre it, and was lost: ``bench faults``, 10 % drops, seed 865835247).
        min_gain_m: a further round only if the last one brought the cable at least this
            much nearer the pad centre than where its move started from (the settled
            reading after the release; near the cable's end the opened fingers dragged the
            short, light remainder along and turned it: each round left it further off, and
            after three it lay at 60 deg, 15 mm off, and was lost at the next grasp).
        handover_retries: when the fixed gripper closes on nothing, open it again, move so
            that the cable's line (the moving sensor's y and theta) crosses the fixed pad's
            centre, and close again, this many times (traced on ``bench cables``,
            usb_rubber, seed 1334266808: a cable at -40 deg on the pad left it 10 mm to the
            side of the fixed jaws, the regrasp failed, and the follow then carried the
            unanchored cable along for 54 s to the workspace bound).
        max_handover_shift_m: the retry's sideways move at most.
    """

    hold_current_ma = 1000.0
    fixed_current_ma = 600.0
    grip_current_ma = 300.0
    return_offset_m = 0.025
    release_width_m = 0.002
    move_speed_m_s = 0.12
    settle_s = 0.15
    calm_s = 0.3
    min_progress_m = 0.005
    recentre_above_m = 0.0015
    max_recentre_rounds = 3
    sense_max_y_m = 0.009
    min_gain_m = 0.0003
    resettle_s = 0.15
    resettle_max_s = 0.6
    resettle_frames = 3
    resettle_spread_m = 0.0004
    straighten_above_rad = math.radians(1.0)
    max_straighten_rad = math.radians(6.0)
    straighten_kinds: tuple[str, ...] = ("emergency",)
    handover_retries = 1
    max_handover_shift_m = 0.03


class RegraspSkill:
    """The regrasp of the module docstring.

    Args:
        context: the robot.
    """

    def __init__(self, context: RobotContext, config: RegraspConfig | None = None):
        backend = context.require_backend()
        self.context = context
        self.backend = backend
        self.config = config or RegraspConfig()
        self.moving = context.skill("gripper.moving")
        self.fixed = context.skill("gripper.fixed")
        self.motion = context.skill("motion")
        self.follow = context.skill("follow")
        self.fixed_pose = backend.landmarks().get("fixed_gripper", DEFAULT_FIXED_GRIPPER)
        self.message = ""
        self.kind = "regular"
        self._phases: list[tuple[str, Callable[[], None], Callable[[], SkillStatus]]] = []
        self._index = -1
        self._phase_start = 0.0
        self._timeout_s = math.inf
        self._start_s = 0.0
        self._moving_y = 0.0
        self._recentre = False
        self._rounds = 1
        self._sensed_y_m = math.inf
        self._settled_y: deque[float] = deque(maxlen=self.config.resettle_frames)
        self._stalled = False
        self._end_near = False
        self._last_slid: float | None = None
        self._handovers_left = 0
        self.stuck = False
        """A regular regrasp was refused for want of progress: following cannot go on (the
        arm is at its bound and the cable cannot be fed on)."""

    def start(self, kind: str = "regular", timeout_s: float = 20.0) -> None:
        """Begin a regrasp.

        Args:
            kind: ``"regular"`` (at the workspace bound) or ``"emergency"``.
            timeout_s: give up after this long on the backend clock.
        """
        self.kind = kind
        self._timeout_s = timeout_s
        self._end_near = kind == "regular" and self.follow.end_within_reach()
        if self._end_near:
            return  # keep following: the cable ends within the arm's reach
        slid = self.context.stats.follow_distance_m
        self._stalled = (self._last_slid is not None
                         and slid - self._last_slid < self.config.min_progress_m)
        self._last_slid = slid
        self.stuck = self.stuck and self._stalled
        self._start_s = self.backend.clock.now()
        self.follow.stop()
        cfg = self.config
        diameter = self.context.config.cable.diameter_m if self.context.config.cable else 0.004
        latest = self.follow.reader.latest
        moving_y = latest.y if latest.valid else 0.0
        tcp = self.backend.arm.tcp_pose()
        turn = (self._straightening_turn(tcp, latest.theta)
                if latest.valid and kind in cfg.straighten_kinds else 0.0)
        hand = (Rotation.from_rotvec([0.0, 0.0, turn])
                * Rotation.from_rotvec([tcp.rx, tcp.ry, tcp.rz])).as_rotvec()
        back = Pose(self.fixed_pose.x + cfg.return_offset_m, self.fixed_pose.y - moving_y,
                    tcp.z, *hand)
        self._phases = [
            ("hold", lambda: self.moving.start_grasp(cfg.hold_current_ma, settle_s=cfg.settle_s),
             self.moving.step),
            ("open fixed", lambda: self.fixed.start_open(settle_s=0.05), self.fixed.step),
            ("return", lambda: self.motion.start_move(back, speed_m_s=cfg.move_speed_m_s,
                                                      timeout_s=15.0,
                                                      keep_orientation=turn == 0.0),
             self.motion.step),
            ("close fixed", lambda: self.fixed.start_grasp(cfg.fixed_current_ma,
                                                           settle_s=cfg.settle_s),
             self.fixed.step),
            ("sense", self._start_sense, self._sense),
            ("release", lambda: self.moving.start_open(self.moving.gripper.width()
                                                       + cfg.release_width_m,
                                                       settle_s=cfg.settle_s,
                                                       min_release_m=cfg.release_width_m / 2),
             self.moving.step),
            ("resettle", self._start_resettle, self._resettle),
            ("re-centre", self._start_recentre, self.motion.step),
            ("grip", lambda: self.moving.start_grasp(cfg.grip_current_ma,
                                                     min_object_width_m=diameter / 4,
                                                     settle_s=cfg.settle_s),
             self.moving.step),
        ]
        self._index = -1
        self._rounds = 1
        self._sensed_y_m = math.inf
        self._handovers_left = cfg.handover_retries
        self._advance()

    def step(self) -> SkillStatus:
        """One control cycle of the current phase."""
        if self._end_near:
            self.message = ("no regular regrasp: the cable's end passes the fingers within the "
                            "arm's reach; following on")
            return SkillStatus.FAILURE
        if self._stalled:
            self._stalled = False
            self.stuck = self.kind == "regular"
            self.message = (f"{self.kind} regrasp refused: the cable slid less than "
                            f"{self.config.min_progress_m * 1e3:.0f} mm since the last regrasp")
            return SkillStatus.FAILURE
        if self._index < 0:
            self.message = "no regrasp started"
            return SkillStatus.FAILURE
        if self.backend.clock.now() - self._start_s > self._timeout_s:
            self.stop()
            self.message = f"{self.kind} regrasp timed out in phase '{self._phase_name}'"
            return SkillStatus.FAILURE
        name, _, stepper = self._phases[self._index]
        status = stepper()
        if status == SkillStatus.FAILURE and name == "close fixed" and self._retry_handover():
            return SkillStatus.RUNNING
        if status == SkillStatus.FAILURE:
            detail = getattr(self._owner(name), "message", "")
            self.stop()
            self.message = f"{self.kind} regrasp failed in phase '{name}': {detail}"
            return SkillStatus.FAILURE
        if status == SkillStatus.SUCCESS:
            if self._index + 1 >= len(self._phases):
                if self._recentre and self._rounds < self.config.max_recentre_rounds:
                    # the opened fingers still drag the cable resting on the lower pad part
                    # of the way: measure again and re-centre what is left
                    self._rounds += 1
                    self._index = [name for name, _, _ in self._phases].index("sense") - 1
                    self._advance()
                    return SkillStatus.RUNNING
                self._index = -1
                self.follow.new_grasp()
                self.message = f"{self.kind} regrasp done"
                return SkillStatus.SUCCESS
            self._advance()
        return SkillStatus.RUNNING

    def stop(self) -> None:
        """Stop moving; both grippers keep their targets."""
        if self._index >= 0:
            self.motion.stop()
            self._index = -1

    # ------------------------------------------------------------------ phases

    @property
    def _phase_name(self) -> str:
        return self._phases[self._index][0] if 0 <= self._index < len(self._phases) else "-"

    def _owner(self, phase: str) -> object:
        return {"return": self.motion, "re-centre": self.motion, "re-place": self.motion,
                "open fixed": self.fixed, "reopen fixed": self.fixed,
                "close fixed": self.fixed}.get(phase, self.moving)

    def _advance(self) -> None:
        self._index += 1
        while self._phases[self._index][0] in _RECENTRE_PHASES and not self._recentre:
            self._index += 1
        name, starter, _ = self._phases[self._index]
        self._phase_start = self.backend.clock.now()
        self.message = f"{self.kind} regrasp: {name}"
        starter()

    def _start_sense(self) -> None:
        self._moving_y = 0.0
        self._recentre = False
        self.follow.reader.poll()


    def _sense(self) -> SkillStatus:
        """Wait for the swing to calm, then read where the cable lies in the moving pad."""
        if self.backend.clock.now() - self._phase_start < self.config.calm_s:
            return SkillStatus.RUNNING  # let the dangling part's swing die down first
        est = self.follow.reader.poll()
        if est is not None and est.valid and abs(est.y) < self.config.sense_max_y_m:
            self._moving_y = est.y
            self._recentre = abs(est.y) > self.config.recentre_above_m
            if abs(est.y) > self._sensed_y_m - self.config.min_gain_m:
                # the last round dragged the cable along (or turned it) instead of centring
                # it: another would make it worse, so grip it where it lies
                self._recentre = False
            self._sensed_y_m = abs(est.y)
            return SkillStatus.SUCCESS
        if self.backend.clock.now() - self._phase_start > self.config.calm_s + 0.5:
            return SkillStatus.SUCCESS  # no imprint: keep the grip as it is
        return SkillStatus.RUNNING

    def _start_resettle(self) -> None:
        self._settled_y = deque(maxlen=self.config.resettle_frames)  # the latest readings
        self.follow.reader.poll()

    def _resettle(self) -> SkillStatus:
        """Released, the cable springs toward its natural place (it rests on the lower pad,
        whose sensor still sees it): re-read where it lies before moving across."""
        est = self.follow.reader.poll()
        if est is not None and est.valid and abs(est.y) < self.config.sense_max_y_m:
            self._settled_y.append(est.y)
        cfg = self.config
        elapsed = self.backend.clock.now() - self._phase_start
        if elapsed < cfg.resettle_s:
            return SkillStatus.RUNNING
        agreed = (len(self._settled_y) == cfg.resettle_frames
                  and np.ptp(self._settled_y) <= cfg.resettle_spread_m)
        if not agreed and elapsed < cfg.resettle_max_s:
            return SkillStatus.RUNNING  # still springing (or its frames unreadable)
        if self._settled_y:
            self._moving_y = float(np.median(self._settled_y))
            # the round's gain is judged against where the move starts from
            self._sensed_y_m = abs(self._moving_y)
        else:
            # it sprang beyond a readable imprint (off the pad's edge): where the move leaves
            # it is unknown, so the gripped reading after it decides on another round
            self._sensed_y_m = math.inf
        return SkillStatus.SUCCESS

    def _start_recentre(self) -> None:
        # With the fixed gripper pinching the cable a few centimetres behind, the opened
        # fingers leave it where the moving sensor last saw it: centre the pad on that line.
        tcp = self.backend.arm.tcp_pose()
        target = Pose(tcp.x, tcp.y + self._moving_y, tcp.z, tcp.rx, tcp.ry, tcp.rz)
        self.motion.start_move(target, speed_m_s=0.01, tolerance_m=1e-4, timeout_s=5.0)

    def _retry_handover(self) -> bool:
        """The fixed gripper closed on nothing: open it, move the moving gripper sideways
        so that the cable's line crosses the fixed pad's centre, and close it again.

        Returns:
            Whether a retry started (retries left and a readable cable in the moving pad).
        """
        if self._handovers_left <= 0:
            return False
        est = self.follow.reader.poll() or self.follow.reader.latest
        if not (est.valid and abs(est.y) < MAX_PLAUSIBLE_Y_M and math.isfinite(est.theta)):
            return False
        self._handovers_left -= 1
        tcp = self.backend.arm.tcp_pose()
        shift = self._handover_shift(tcp, est.y, est.theta)
        target = Pose(tcp.x, tcp.y + shift, tcp.z, tcp.rx, tcp.ry, tcp.rz)
        cfg = self.config
        retry = [
            ("reopen fixed", lambda: self.fixed.start_open(settle_s=0.05), self.fixed.step),
            ("re-place", lambda: self.motion.start_move(target, speed_m_s=cfg.move_speed_m_s,
                                                        timeout_s=5.0),
             self.motion.step),
        ]
        # the phases from "close fixed" on, after the retry's own
        rest = self._phases[self._index:]
        self._phases = self._phases[:self._index] + retry + rest
        self._index -= 1
        self._advance()
        return True

    def _handover_shift(self, tcp: Pose, y_m: float, theta_rad: float) -> float:
        """The sideways TCP move (world y, metres) that puts the cable's line, as the moving
        sensor sees it (offset ``y_m``, angle ``theta_rad`` to sensor X), through the fixed
        pad's centre, at most ``max_handover_shift_m``.

        Args:
            tcp: the moving gripper's TCP pose.
            y_m: the measured cable offset.
            theta_rad: the measured cable angle.

        Returns:
            The shift along world y.
        """
        px, py, _ = cable_point_world(tcp, y_m)
        world = cable_theta(tcp, theta_rad, self.fixed_pose)
        line_y = py + (self.fixed_pose.x - px) * math.tan(world)  # where it crosses the jaws
        limit = self.config.max_handover_shift_m
        return float(np.clip(self.fixed_pose.y - line_y, -limit, limit))

    def _straightening_turn(self, tcp: Pose, theta_rad: float) -> float:
        """The turn about the vertical (radians, counter-clockwise seen from above) that
        brings a cable held at ``theta_rad`` to the moving sensor's X axis onto the fixed
        gripper's axis, as far as the gripper may turn; 0 below ``straighten_above_rad``.

        Args:
            tcp: the moving gripper's TCP pose.
            theta_rad: the measured cable angle.

        Returns:
            The turn, leaving the gripper at most ``max_straighten_rad`` from the fixed
            gripper's axis.
        """
        cfg = self.config
        if not math.isfinite(theta_rad):
            return 0.0
        world = cable_theta(tcp, theta_rad, self.fixed_pose)  # the cable against the axis
        if abs(world) <= cfg.straighten_above_rad:
            return 0.0
        turned = world - theta_rad  # the gripper's own angle to the fixed gripper's axis
        # held along the axis the cable would lie at -theta_rad to the turned gripper
        after = float(np.clip(-theta_rad, -cfg.max_straighten_rad, cfg.max_straighten_rad))
        return after - turned


register_skill("regrasp", RegraspSkill)
