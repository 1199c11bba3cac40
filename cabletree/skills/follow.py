"""Following the cable: grip control and pose control on tactile estimates, one cycle a step.

Each :meth:`FollowSkill.step` is one arm control cycle (the runner's rate, 125 Hz):

1. poll the moving sensor; on a new frame update the state ``x = [y, theta, alpha]`` (alpha
   from the TCP pose, the measured y and the calibrated fixed-gripper pose; theta against
   the fixed gripper's axis, which is the measured theta unless a regrasp left the gripper
   turned) and the about-to-fall check (on the measured theta);
2. every grip period (60 Hz) integrate the grip controller's finger-opening velocity into the
   width target; while the fingers stand open past the cable's diameter (a stiff cable
   tilted between the pads, or an opening that left the cable) close them instead, with the
   full current (:data:`PRY_MARGIN_M`; on a cable with a plug only once this has lasted
   :data:`PRY_PERSIST_S`);
3. send the pose controller's TCP twist.

The skill never reads the simulator's truth. It holds still (RUNNING) once it has travelled
``max_travel_m`` — the tree's workspace-bound condition then starts a regrasp — and ends when
the imprint is lost: SUCCESS if the robot has slid about the cable's length (its end passed
through the fingers), FAILURE otherwise (the cable was dropped).
"""

from __future__ import annotations

import dataclasses
import math
from typing import TYPE_CHECKING

import numpy as np

from cabletree.control.conditions import FallCheck, FallLimits
from cabletree.control.grip import GripConfig, GripController
from cabletree.control.model import load_default_model
from cabletree.control.pose import (
    LowPass,
    LQRController,
    PoseController,
    alpha_from_measurements,
    cable_theta,
    make_pose_controller,
)
from cabletree.skills.context import SkillStatus, register_skill
from cabletree.types import Pose

if TYPE_CHECKING:
    from cabletree.skills.context import RobotContext
    from cabletree.skills.tactile import TactileReader
    from cabletree.types import CableEstimate

__all__ = ["DEFAULT_FIXED_GRIPPER", "FollowSkill"]

DEFAULT_FIXED_GRIPPER = Pose(0.0, 0.0, 0.30)
"""docs/frames.md's fixed-gripper pose, for backends without a calibrated landmark."""

END_FRACTION = 0.9
"""Share of the followable length (the cable beyond the first grasp) slid after which losing
the imprint means "the end"."""

FALL_WATCH_END_M = 0.05
"""Cable left to slide (by the robot's own slide distance) below which the about-to-fall
check is off on a cable without a plug: the end is that near, and losing the imprint means
it passed. Before, the check was off over the last tenth (:data:`END_FRACTION`); traced on
``bench cables``, hdmi_rubber, seed 2103035329: the cable drifted 10 mm across the pad over
that stretch, with no emergency regrasp, and fell out 4 cm before its end (followed 0.96).
With 3 cm, an emergency regrasp 2.4 cm before the end (``bench controllers``, open loop with
emergency regrasps, seed 232179425) left the short, light tail at 40 deg on the pad, and it
slipped out of the fixed jaws at the next regrasp (0.98)."""

START_SQUEEZE_M = 1.0e-3
"""How far inside the fingers' resting width on the cable the width target starts."""

LOST_FRAMES = 8
"""Consecutive frames without a valid imprint after which the cable counts as gone."""

MAX_PHI_RAD = math.radians(30.0)
"""Bound on the LQR's pulling angle: just after a regrasp (the cable bent across the short
stretch from the fixed gripper) the gain asked for 60 deg, dragging the cable sideways off the
pad instead of sliding along it."""

REACH_MARGIN_M = 0.01
"""Distance kept from the arm's workspace limit along +x."""

END_OVERSHOOT_M = 0.02
"""Travel beyond the cable's computed end allowed for (the cable stretches and slips)."""

MAX_PLAUSIBLE_Y_M = 0.0075
"""Half the pad's width: an estimate further off centre is a misreading, taken as invalid."""

PRY_MARGIN_M = 0.5e-3
"""Finger opening beyond the cable's diameter from which the cable is prying the fingers
apart. The pads are horizontal, so a stiff cable's dangling part bends it across the pads;
a squeeze too weak to hold that moment lets it tilt between them and lift the upper finger
(the HDMI cable at 2.4 N opened the fingers to 8.4-9.9 mm, 7 mm cable), until only an edge
of the pad touches it and the imprint is gone. The grip controller's friction loop cannot
see this: the tilted cable still rubs, so it keeps asking for less squeeze."""

PRY_GAIN_PER_S = 5.0
"""Closing velocity of the width target per metre of opening past the pry margin, 1/s."""

PRY_PERSIST_S = 0.1
"""On a cable with a plug, how long the fingers must stand open past the margin before the
squeeze takes over. The housing sliding in opens them through the same band for about 50 ms
on its way to its own width; squeezing its leading edge at full current then turned the plug
in the grip (traced on the headphone cable). A prying cable holds them open far longer. On
a cable without a plug the squeeze starts at once: waiting 0.1 s there lost two of the 35
usb_nylon follows of ``bench all`` that the immediate squeeze finished."""

SNAG_N = 5.0
"""Tool force against the slide, above its level when the follow began, that means the plug's
housing has met the fingers (on a cable with a plug, within :data:`SNAG_WATCH_M` of its end).
Sliding on the headphone cable reads up to 4 N now and then (the cable bent between the
grippers); at the plug, traced, the housing's flat face pressed on the pads' edges and the
slide stretched the cable behind it, the force rising by about 9 N per mm of travel, until at
45 N the gel gave and the housing sprang in between the fingers."""

SNAG_WATCH_M = 0.10
"""Cable left to slide (by the robot's own slide distance, which runs ahead of the cable's
when it slips) within which a snag is taken for the plug."""

SNAG_OPEN_MARGIN_M = 3e-4
"""On a snag the fingers open to the housing's diameter plus this (under the plug skill's
"held open by the housing" width, which means a housing wedged in)."""

SNAG_SLIDE_M = 0.004
"""How far the gripper slides on with the fingers open, the housing entering between the pads,
before they close on it again."""

SNAG_RELEASED_N = 1.0
"""On a snag the arm backs off until the pull against the slide is below this."""

SNAG_BACK_OFF_M = 0.003
"""... but by this much at most (the cable's stretch at the snag force)."""

SNAG_BACK_OFF_M_S = 0.01
"""Backing-off speed."""

SNAG_TIMEOUT_S = 1.0
"""A snag not through by then (the fingers did not open, or the force stays) fails the follow."""

FALL_LIMITS = FallLimits(max_abs_y_m=0.004)
"""About to fall at |y| >= 4 mm: at 5 mm the emergency regrasp, which carries the cable back
to the fixed gripper, lost the cable over the pad's edge on the way."""


@dataclasses.dataclass
class _Snag:
    """A snag being handled: when it began, the grip's width target then, the slide distance
    and the TCP's x then, and where the slide on with the fingers open began (None: they are
    still opening)."""

    since_s: float
    width_target_m: float
    slid_m: float
    x0_m: float
    slide_from_m: float | None = None


class FollowSkill:
    """Slide along the cable under grip and pose control (see the module docstring).

    Args:
        context: the robot; its run config names the controller and speed.
        grip: grip controller settings.
    """

    def __init__(self, context: RobotContext, grip: GripConfig | None = None):
        backend = context.require_backend()
        self.context = context
        self.backend = backend
        self.reader: TactileReader = context.skill("tactile.moving")
        self.grip = GripController(grip or GripConfig())
        self.fall = FallCheck(FALL_LIMITS)
        self.fixed_pose = backend.landmarks().get("fixed_gripper", DEFAULT_FIXED_GRIPPER)
        self.period_s = 1.0 / context.config.control_rate_hz
        self.state = np.zeros(3)
        self.controller: PoseController | None = None
        self.controller_name = ""
        self._theta_filter = LowPass(0.0)
        """Theta's low-pass for the pose state (the LQR model's ``theta_lowpass_s``)."""
        self.speed_m_s = context.config.speed_m_s
        self.max_travel_m = 0.45
        self.message = ""
        self._active = False
        self._about = False
        self._width_target = 0.0
        self._latest: CableEstimate | None = None
        self._grasp_current_ma: float | None = None
        self._pry_cycles = 0
        self._pry_persist_cycles = 0
        self._next_grip = 0.0
        self._last_t = 0.0
        self._last_x = 0.0
        self._first_grasp_x_m: float | None = None
        self._f0: np.ndarray | None = None
        self._snag: _Snag | None = None
        self.snags = 0
        """How many times the housing met the fingers and they opened to let it in."""
        self.snag_slid_m: float | None = None
        """The slide distance (:attr:`followed_m`) at the last snag, once the fingers have
        closed again after it: the housing's start lay at the pads' leading edge then."""
        self.max_pull_n = 0.0
        """The largest tool force against the slide (from each follow's starting level), N."""
        self.at_bound = False
        """Whether the last step found the TCP at the workspace bound (and held it there)."""

    # ------------------------------------------------------------------ protocol

    def start(self, speed_m_s: float | None = None, controller: str | None = None,
              max_travel_m: float = 0.45) -> None:
        """Begin (or resume) following.

        Args:
            speed_m_s: following speed (None: the run's).
            controller: pose controller name (None: the run's).
            max_travel_m: travel along +x from the fixed gripper after which to hold still.
        """
        cfg = self.context.config
        name = controller or cfg.controller
        if self.controller is None or name != self.controller_name:
            if name == "lqr":
                model = load_default_model()
                self.controller = LQRController(model.K, max_phi_rad=MAX_PHI_RAD)
                self._theta_filter = LowPass(model.theta_lowpass_s)
            else:
                self.controller = make_pose_controller(name, noise_m_s=0.0, seed=cfg.seed)
                self._theta_filter = LowPass(0.0)
            self.controller_name = name
        self.speed_m_s = cfg.speed_m_s if speed_m_s is None else speed_m_s
        self.max_travel_m = max_travel_m
        # Grip force is set through position (the paper): start the width target a little
        # inside the width the fingers stopped at on the cable; the grip controller then
        # moves it.
        gripper = self.backend.moving_gripper
        self._width_target = max(gripper.width() - START_SQUEEZE_M, gripper.limits.min_width_m)
        self._latest = None
        self._grasp_current_ma = gripper.last_current_ma
        self._pry_cycles = 0
        cable = self.context.config.cable
        self._pry_persist_cycles = (round(PRY_PERSIST_S * self.grip.config.rate_hz)
                                    if cable is not None and cable.plug is not None else 0)
        now = self.backend.clock.now()
        self._next_grip = now
        self._last_t = now
        self._last_x = self.backend.arm.tcp_pose().x
        if self._first_grasp_x_m is None:
            self._first_grasp_x_m = self._last_x - self.fixed_pose.x
        self._f0 = self.backend.arm.tcp_force()
        self._snag = None
        self._active = True
        self.message = f"following with {name} at {self.speed_m_s:g} m/s"

    def use_controller(self, controller: PoseController, name: str,
                       theta_lowpass_s: float = 0.0) -> None:
        """Follow with this pose controller from the next :meth:`start` on (e.g. the P +
        noise controller that collects model data), instead of one made from a name.

        Args:
            controller: the pose controller.
            name: its name; :meth:`start` keeps it while the controller asked for (or the
                run's, :attr:`RunConfig.controller`) has this name.
            theta_lowpass_s: the low-pass on theta's estimate for the pose state.
        """
        self.controller = controller
        self.controller_name = name
        self._theta_filter = LowPass(theta_lowpass_s)

    @property
    def estimate(self) -> CableEstimate | None:
        """The latest estimate as following uses it (an offset off the pad made invalid)."""
        return self._latest

    def new_grasp(self) -> None:
        """Forget everything tied to the previous grasp (called by regrasps)."""
        self.grip.reset()
        self.fall.reset()
        self.snag_slid_m = None
        self.reader.reset()
        self._about = False
        self.state = np.zeros(3)
        self._theta_filter.reset()
        if self.controller is not None:
            self.controller.reset()

    def about_to_fall(self) -> bool:
        """Whether the latest estimates say the cable is about to slip out of the grip.

        Always False under the plain ``open-loop`` controller (the baseline without emergency
        regrasps), once all but :data:`FALL_WATCH_END_M` of the cable's length has been slid
        (losing the imprint there is the cable's end, not a fall) and once the plug has been
        felt. A cable that ends in a plug is watched to the plug: its end is the plug, felt
        before it could pass (without this, a cable drifting to the pad's edge over the last
        tenth carried the plug past the pad centre unfelt). False while the fingers stand open
        to let the plug's housing in.
        """
        if self.controller_name == "open-loop":
            return False
        cable = self.context.config.cable
        has_plug = cable is not None and cable.plug is not None
        if not has_plug and self.remaining_m() < FALL_WATCH_END_M:
            return False
        if self._snag is not None or self.snag_slid_m is not None:
            # the fingers stand open for the housing, or closed on it: its imprint reads
            # unlike the cable's
            return False
        plug = self.context.skill("plug")
        if plug.detected or plug.held_open():
            return False  # the housing in the grip reads unlike the cable: not a fall
        return self._about

    def _near_end(self) -> bool:
        cable = self.context.config.cable
        if cable is None:
            return False
        # what can pass through the fingers: the cable beyond the first grasp
        followable = cable.length_m - (self._first_grasp_x_m or 0.0)
        return self.context.stats.follow_distance_m >= END_FRACTION * followable

    def remaining_m(self) -> float:
        """Cable still to slide through the fingers, from the cable's length (inf if unknown)."""
        cable = self.context.config.cable
        if cable is None:
            return math.inf
        return cable.length_m - (self._first_grasp_x_m or 0.0) - \
            self.context.stats.follow_distance_m

    def reach_m(self) -> float:
        """Travel from the fixed gripper the arm can reach along +x (its workspace limit)."""
        limits = getattr(self.backend.arm, "limits", None)
        if limits is None:
            return self.max_travel_m
        return float(limits.workspace_max[0]) - self.fixed_pose.x - REACH_MARGIN_M

    def end_within_reach(self) -> bool:
        """Whether the cable's end passes the fingers before the arm's reach: then a regular
        regrasp at the workspace bound would only carry a short tail back (it slipped out on
        the way), and following on finishes the cable."""
        tcp = self.backend.arm.tcp_pose()
        return self.remaining_m() + END_OVERSHOOT_M < self.reach_m() - (tcp.x - self.fixed_pose.x)

    @property
    def followed_m(self) -> float:
        """Cable slid through the fingers so far, as the robot measures it (TCP travel)."""
        return self.context.stats.follow_distance_m

    def step(self) -> SkillStatus:
        """One arm control cycle (see the module docstring)."""
        if not self._active:
            self.start()
        backend, arm = self.backend, self.backend.arm
        now = backend.clock.now()
        tcp = arm.tcp_pose()
        est = self.reader.poll()
        if est is not None:
            if est.valid and abs(est.y) > MAX_PLAUSIBLE_Y_M:
                est = dataclasses.replace(est, valid=False)
            self._latest = est
            if est.valid:
                alpha = alpha_from_measurements(tcp, est.y, self.fixed_pose)
                theta = cable_theta(tcp, est.theta, self.fixed_pose)
                theta = self._theta_filter.update(theta, est.stamp_s)
                self.state = np.array([est.y, theta, alpha])
            self._about = self.fall.update(est)
            self.reader.plug.update(est)
            if self.reader.invalid_run >= LOST_FRAMES and self._snag is None:
                return self._lost()
        if self._snag is not None or self._snagged():
            return self._step_snag(now, tcp)
        self._grip_cycle(now)
        stats = self.context.stats
        bound = self.reach_m() if self.end_within_reach() else self.max_travel_m
        self.at_bound = tcp.x - self.fixed_pose.x >= bound
        if self.at_bound:
            arm.stop()
            regrasp = self.context.existing("regrasp")
            if regrasp is not None and regrasp.stuck:
                self.message = ("stuck at the workspace bound: the regular regrasp made no "
                                "progress")
                return SkillStatus.FAILURE
            self.message = "at the workspace bound"
        else:
            if self.controller is None:
                raise RuntimeError("follow: stepped without a pose controller (start() makes "
                                   "one)")
            twist = self.controller.command(self.state, self.speed_m_s)
            arm.set_tcp_velocity(twist, 2.0 * self.period_s)
            stats.follow_time_s += max(now - self._last_t, 0.0)
        stats.follow_distance_m += max(tcp.x - self._last_x, 0.0)
        self._last_t, self._last_x = now, tcp.x
        return SkillStatus.RUNNING

    @property
    def following(self) -> bool:
        """Whether the gripper is sliding along the cable now (started and not stopped)."""
        return self._active

    def stop(self) -> None:
        """Stop the arm; keep the grip as it is."""
        if self._active:
            self.backend.arm.stop()
            self._active = False

    # ------------------------------------------------------------------ internals

    def _snagged(self) -> bool:
        """Whether the tool force against the slide says the plug's housing met the fingers
        (:data:`SNAG_N`); on a cable with a plug, with an arm that measures the force."""
        cable = self.context.config.cable
        if cable is None or cable.plug is None:
            return False
        pull = self._pull_n()
        self.max_pull_n = max(self.max_pull_n, pull)
        return pull > SNAG_N and self.remaining_m() < SNAG_WATCH_M

    def _pull_n(self) -> float:
        """The tool force against the slide (along -x: the slide goes along +x), from the
        follow's starting level, N; 0 if not measured. The first reading after a start is
        that level."""
        f = self.backend.arm.tcp_force()
        if f is None:
            return 0.0
        if self._f0 is None:
            self._f0 = f
        return -float((f - self._f0)[0])

    def _step_snag(self, now: float, tcp: Pose) -> SkillStatus:
        """The housing at the fingers: back off until the cable's pull is gone while the
        fingers open past the housing, slide on :data:`SNAG_SLIDE_M` with them open, then
        close them again (on the housing)."""
        cable = self.context.config.cable
        if cable is None or cable.plug is None:
            raise RuntimeError("follow: a snag is only handled on a cable with a plug")
        gripper = self.backend.moving_gripper
        arm = self.backend.arm
        stats = self.context.stats
        if self._snag is None:
            self.snags += 1
            self._snag = _Snag(since_s=now, width_target_m=self._width_target,
                               slid_m=stats.follow_distance_m, x0_m=tcp.x)
            arm.stop()
            # open with the full current: the housing's face presses on the pads' edges
            gripper.command_width(cable.plug.housing_diameter_m + SNAG_OPEN_MARGIN_M,
                                  gripper.limits.max_current_ma)
            self.message = "the plug's housing met the fingers: opening them"
        snag = self._snag
        if snag.slide_from_m is None:
            if gripper.width() >= cable.plug.housing_diameter_m:
                snag.slide_from_m = tcp.x
            elif now - snag.since_s > SNAG_TIMEOUT_S:
                self.stop()
                self.message = (f"snagged: the fingers did not open past the plug's housing "
                                f"in {SNAG_TIMEOUT_S:g} s (width {gripper.width() * 1e3:.2f} mm)")
                return SkillStatus.FAILURE
            else:
                # the stretched cable holds the housing's face on the pads, and its friction
                # the fingers shut (traced: 9 N kept the fingers at 2.4 mm for 1 s): back off
                # until the pull is gone
                back = (self._pull_n() > SNAG_RELEASED_N
                        and snag.x0_m - tcp.x < SNAG_BACK_OFF_M)
                if back:
                    arm.set_tcp_velocity([-SNAG_BACK_OFF_M_S, 0.0, 0.0, 0.0, 0.0, 0.0],
                                         2.0 * self.period_s)
                else:
                    arm.stop()
                stats.follow_distance_m += tcp.x - self._last_x  # backing off: signed
                self._last_t, self._last_x = now, tcp.x
                return SkillStatus.RUNNING
        if tcp.x - snag.slide_from_m >= SNAG_SLIDE_M:
            # the housing is between the pads: close on it as the grip was, and follow on
            self._width_target = snag.width_target_m
            self._next_grip = now
            self.snag_slid_m = snag.slid_m
            self._snag = None
            self._f0 = arm.tcp_force()
            self.message = f"following with {self.controller_name} at {self.speed_m_s:g} m/s"
            self._grip_cycle(now)
        else:
            arm.set_tcp_velocity([self.speed_m_s, 0.0, 0.0, 0.0, 0.0, 0.0], 2.0 * self.period_s)
        stats.follow_time_s += max(now - self._last_t, 0.0)
        stats.follow_distance_m += tcp.x - self._last_x  # signed, as when backing off
        self._last_t, self._last_x = now, tcp.x
        return SkillStatus.RUNNING

    def _grip_cycle(self, now: float) -> None:
        cfg = self.grip.config
        if now + 1e-9 < self._next_grip:
            return
        period = 1.0 / cfg.rate_hz
        est = self._latest
        d, s = (est.friction_d, est.quality) if est is not None and est.valid else (0.0, 0.0)
        gripper = self.backend.moving_gripper
        lim = gripper.limits
        u = self.grip.update(d, s)
        current = self._grasp_current_ma  # the grasp's current limit (None: keep the last)
        excess = self._pry_excess_m(gripper.width())
        self._pry_cycles = self._pry_cycles + 1 if excess > 0.0 else 0
        if self._pry_cycles > self._pry_persist_cycles:
            # the cable is lifting the fingers: close, with the full current, whatever the
            # friction loop asks
            u = min(u, -min(PRY_GAIN_PER_S * excess, cfg.max_speed_m_s))
            current = lim.max_current_ma
        self._width_target += u * period
        self._width_target = min(max(self._width_target, lim.min_width_m), lim.max_width_m)
        gripper.command_width(self._width_target, current)
        self._next_grip += period * max(1, math.ceil((now - self._next_grip) / period + 1e-9))

    def _pry_excess_m(self, width_m: float) -> float:
        """How far the fingers stand open past the cable's diameter and the pry margin
        (0 when they do not, the cable is unknown, or the width is a plug's housing)."""
        cable = self.context.config.cable
        if cable is None:
            return 0.0
        if cable.plug is not None and width_m > cable.housing_opening_m():
            return 0.0
        return max(width_m - cable.diameter_m - PRY_MARGIN_M, 0.0)

    def _lost(self) -> SkillStatus:
        self.stop()
        slid = self.context.stats.follow_distance_m
        if self._near_end():
            self.message = f"the cable's end passed through the fingers after {slid:.2f} m"
            return SkillStatus.SUCCESS
        self.message = f"cable lost after {slid:.2f} m"
        return SkillStatus.FAILURE


register_skill("follow", FollowSkill)
