"""The plug: feeling it, aligning it over the jack by touch, and inserting it.

- :class:`PlugSkill` answers "is the plug in the grip?" from the moving sensor's plug detector
  (an imprint markedly rounder than the cable's, :mod:`cabletree.perception.plug`).
- :class:`AlignSkill` measures the plug's pose in the grip from tactile estimates (offset y and
  angle theta of the housing's imprint), turns the gripper so the pin points straight down,
  and places the pin's tip over the jack's calibrated bore; it re-measures after turning
  (the plug can shift in the grip) and corrects until the tilt left is below a bound.
- :class:`InsertSkill` pushes the pin down into the bore, watching the shear of the markers:
  a blocked pin pushes back on the gel, and the skill stops instead of forcing it, lifts off
  and searches round the aligned place by touch; the housing seating on the jack is felt the
  same way.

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
:class:`AlignSkill` reaches it by turning about world z (the pin's heading to +x), then about
world y (pin down), steering the measured pin direction rather than a full orientation: a
round pin may turn freely about its own axis.
"""

from __future__ import annotations

import math
from collections import deque
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial.transform import Rotation

from cabletree.cables import PlugSpec
from cabletree.skills.context import SkillStatus, register_skill
from cabletree.types import CableEstimate, Pose

if TYPE_CHECKING:
    from cabletree.skills.context import RobotContext
    from cabletree.skills.tactile import TactileReader

__all__ = ["SEAT_FEEL_M", "SEAT_TOLERANCE_M", "AlignSkill", "InsertSkill", "PlugSkill",
           "pin_direction", "search_pattern", "tip_position", "tip_target"]

HOVER_M = 0.004
"""Height of the pin's tip above the bore's top when aligned."""

SLOW_M = 0.008
"""The last stretch of the push, taken at :data:`SLOW_M_S` so the seat is felt in time."""

SLOW_M_S = 0.001
"""Descent speed over the last :data:`SLOW_M` of the push."""

SEAT_TOLERANCE_M = 0.002
"""A push stopped by the gel's shear this close to the full depth counts as seated (the
housing resting on the jack's top stops it there)."""

SEAT_FEEL_M = 0.0005
"""The light seat test (:attr:`InsertSkill.SEAT_FORCE_N`) applies from this far short of the
planned depth on; nearer the jack's top only the full jam load or a stall stops the push. The
plug detector fires after the housing's start has passed the pad centre, so the true seat lies
at or past the planned depth (20 bench trials: -0.1 to +2.0 mm); with the test from
:data:`SEAT_TOLERANCE_M` short, the pin rubbing in the bore's last millimetres changed the
load by 1 N 2.6 mm short of the seat and was taken for it in 3 of those 20 trials."""


def _plug(context: RobotContext) -> PlugSpec:
    cable = context.config.cable
    return cable.plug if cable is not None and cable.plug is not None else PlugSpec()


def pin_direction(tcp: Pose, theta_rad: float) -> np.ndarray:
    """The plug axis (housing toward pin) in the world, for a plug at ``theta`` in the grip."""
    rot = Rotation.from_rotvec([tcp.rx, tcp.ry, tcp.rz])
    return rot.apply([math.cos(theta_rad), math.sin(theta_rad), 0.0])


def tip_position(tcp: Pose, y_m: float, theta_rad: float, tip_distance_m: float) -> np.ndarray:
    """World position of the pin's tip for a plug at ``(y, theta)`` in the grip."""
    rot = Rotation.from_rotvec([tcp.rx, tcp.ry, tcp.rz])
    axis = np.array([math.cos(theta_rad), math.sin(theta_rad), 0.0])
    return tcp.position + rot.apply(np.array([0.0, y_m, 0.0]) + tip_distance_m * axis)


def tip_target(jack: Pose, y_m: float, theta_rad: float, tip_distance_m: float,
               hover_m: float = HOVER_M, rotation: Rotation | None = None) -> Pose:
    """The TCP pose that puts the pin's tip ``hover_m`` above the bore.

    Args:
        jack: calibrated pose of the bore's top centre (bore axis +z).
        y_m: the plug axis' offset across the pad, as measured.
        theta_rad: the plug axis' angle to sensor X, as measured.
        tip_distance_m: distance along the axis from the pad centre to the tip.
        hover_m: height of the tip above the bore's top.
        rotation: the TCP rotation to keep (default ``Ry(90 deg) Rz(-theta)``, which points
            the pin straight down).

    Returns:
        The TCP target pose.
    """
    rot = rotation if rotation is not None else \
        Rotation.from_euler("y", math.pi / 2) * Rotation.from_euler("z", -theta_rad)
    axis = np.array([math.cos(theta_rad), math.sin(theta_rad), 0.0])
    tip_local = np.array([0.0, y_m, 0.0]) + tip_distance_m * axis
    tip_world = np.array([jack.x, jack.y, jack.z + hover_m])
    tcp = tip_world - rot.apply(tip_local)
    return Pose(*tcp, *rot.as_rotvec())


def search_pattern(step_m: float, rings: int) -> list[tuple[float, float]]:
    """Places round an aligned position to try when a push is blocked, nearest first.

    Ring ``k`` (1..rings) holds ``6 k`` places at radius ``k * step_m``, so neighbouring places
    are about ``step_m`` apart everywhere; odd rings are turned by half a place.

    Args:
        step_m: radial spacing of the rings.
        rings: how many rings.

    Returns:
        ``(dx, dy)`` offsets.
    """
    places = []
    for k in range(1, rings + 1):
        n = 6 * k
        for i in range(n):
            a = 2.0 * math.pi * (i + 0.5 * (k % 2)) / n
            places.append((k * step_m * math.cos(a), k * step_m * math.sin(a)))
    return places


class PlugSkill:
    """Whether the plug is in the moving gripper, seated along the pad (module docstring).

    The tactile detector fires as the housing's start reaches the pad centre. Two things a
    real robot also measures then make the answer robust and the grip on the plug good:

    - the finger opening must confirm it: the housing is thicker than the cable and pushes
      the fingers apart (a detection without that is forgotten and the detector starts over;
      the radius alone fired far from the plug after regrasps);
    - the gripper keeps sliding ``seat_advance_m`` so the housing fills the pad (a housing
      held on half the pad turned in the grip when the pin was turned down).

    Args:
        context: the robot.
        seat_advance_m: how far to slide on after the housing's start reached the pad centre.
    """

    OPENING_PERSIST_S = 0.3
    """While following a cable with a plug, the fingers standing open wider than the housing
    (:data:`OPENING_MARGIN_M`) this long mean the housing is wedged between them (traced in
    ``bench insertion``: a housing that came in tilted held the fingers at 7-9 mm for 1.5 s;
    its imprint read as a narrow cable or as one 20 mm off the centre, and the plug passed
    unfelt). With the sim's truth on two such runs, the housing's start lay 1-4 mm ahead of
    the pad centre then and stayed there while the gripper slid on (the pads push the wedged
    housing along), so the plug counts as felt at once, its start at the centre. A housing
    that slides in straight opens the fingers that wide about 0.1 s before its imprint is
    felt (2-3 mm ahead of the centre, five of the 20 trials); that detection, with its seat
    advance, must come first: after 0.1 s the opening fired first on those five and the plug
    then turned in the grip (13 inserted against 15)."""

    OPENING_MARGIN_M = 5e-4
    """How much wider than the housing's diameter the fingers must stand (a housing squeezed
    straight leaves them just under it: 5.96 mm for the 6 mm housing when the imprint fired,
    traced; wedged ones held them at 7.4 and 9.4 mm)."""

    def __init__(self, context: RobotContext, seat_advance_m: float = 0.008):
        self.context = context
        self.reader: TactileReader = context.skill("tactile.moving")
        self.seat_advance_m = seat_advance_m
        self.felt_by = ""
        """What felt the plug: ``"imprint"`` (the tactile detector, confirmed by the
        opening), ``"opening"`` (the fingers held open by the housing) or ``"snag"`` (the
        housing met the fingers' edge, and they closed on it once let in)."""
        self._felt = False
        self._open_since: float | None = None
        self._detected_at_m: float | None = None
        self.advance_m = 0.0
        """How far the housing's start lies behind the pad centre (slid since detection)."""

    def _opening_confirms(self) -> bool:
        cable = self.context.config.cable
        backend = self.context.backend
        if cable is None or backend is None:
            return True
        return backend.moving_gripper.width() >= cable.housing_opening_m(_plug(self.context))

    def _held_open_by_housing(self) -> bool:
        """Whether the fingers have stood open past the housing for
        :data:`OPENING_PERSIST_S` while following a cable with a plug."""
        if not (self.held_open() and self.context.skill("follow").following):
            self._open_since = None
            return False
        now = self.context.backend.clock.now()
        if self._open_since is None:
            self._open_since = now
        return now - self._open_since >= self.OPENING_PERSIST_S

    def _snag_confirms(self) -> bool:
        """Whether the follow let the housing in after a snag (the tool force against the
        slide) and the fingers, closed again, stand at the housing's width."""
        follow = self.context.existing("follow")
        return (follow is not None and follow.snag_slid_m is not None
                and self._opening_confirms())

    def held_open(self) -> bool:
        """Whether the fingers stand open past the housing (:data:`OPENING_MARGIN_M`) on a
        cable with a plug: what is between them then is the housing, not a falling cable."""
        cable = self.context.config.cable
        backend = self.context.backend
        if cable is None or cable.plug is None or backend is None:
            return False
        return (backend.moving_gripper.width()
                >= cable.plug.housing_diameter_m + self.OPENING_MARGIN_M)

    def plug_felt(self, min_width_m: float | None = None) -> bool:
        """True once the plug has been felt and the housing slid into the pad.

        Args:
            min_width_m: if given, also count any valid imprint at least this wide.
        """
        if self._felt:
            return True
        slid = self.context.stats.follow_distance_m
        if self._detected_at_m is None and self.reader.plug.detected:
            if self._opening_confirms():
                self._detected_at_m = slid
                self.felt_by = "imprint"
            else:
                self.reader.plug.reset()
        if self._detected_at_m is None and self._snag_confirms():
            # the housing met the fingers' leading edge, they let it in and closed on it:
            # its start reached the pad centre half a pad's length after the snag. The
            # imprint, where it fires, places the housing better; this answers once the
            # housing has slid the seat advance past the centre without it (traced: a housing
            # that came in 2.7 mm off the pad's centre line was never felt by its imprint,
            # and passed through the fingers)
            follow = self.context.skill("follow")
            half_pad = 0.5 * self.reader.sensor.geometry.size_m[0]
            start_at = follow.snag_slid_m + half_pad
            if slid - start_at >= self.seat_advance_m:
                self._detected_at_m = start_at
                self.felt_by = "snag"
        if self._detected_at_m is None and self._held_open_by_housing():
            # the housing pried in at the pad centre and is pushed along there: felt now,
            # its start at the centre (it does not slide on)
            self._detected_at_m = slid
            self.advance_m = 0.0
            self.felt_by = "opening"
            self._felt = True
            return True
        if self._detected_at_m is not None:
            self.advance_m = slid - self._detected_at_m
            self._felt = self.advance_m >= self.seat_advance_m
            return self._felt
        est = self.reader.latest
        return bool(min_width_m is not None and est.valid and est.width >= min_width_m)

    @property
    def detected(self) -> bool:
        """The plug was felt (confirmed), though perhaps not yet slid into the pad."""
        return self._detected_at_m is not None

    def tip_distance_m(self) -> float:
        """Distance along the plug axis from the pad centre to the pin's tip."""
        plug = _plug(self.context)
        return plug.housing_length_m + plug.length_m - self.advance_m


class AlignSkill:
    """Turn the pin down and bring its tip over the bore, by touch (module docstring).

    Phases: ``measure`` (the arm still: median of several valid estimates of the housing's
    y and theta) -> ``heading`` (turn about world z until the pin points along +x) ->
    ``point`` (turn about the horizontal axis that brings the pin straight down) ->
    ``measure`` again (the plug can turn in the grip; a tilt left above ``max_angle_rad``
    points again, up to ``max_rounds``) -> ``place`` (tip ``turn_height_m`` over the bore)
    -> ``descend`` (straight down to the hover height). Turning happens with the TCP high
    over the jack, so the sweeping pin meets nothing.

    Args:
        context: the robot.
        turn_height_m: tip height over the bore while placing.
        max_rounds: measure-and-point rounds before giving up.
    """

    SAMPLES = 8
    """Valid estimates per measurement (their median is used)."""
    MAX_ABS_Y_M = 0.007
    """Estimates further off the pad centre than this are not the housing (rejected)."""
    TURN_GAIN_PER_S = 2.0
    """Angular velocity per radian of pointing error."""
    MAX_TURN_RAD_S = 0.5
    """Angular speed bound while turning."""
    POINTED_RAD = math.radians(0.3)
    """Pointing error at which a turn ends."""

    def __init__(self, context: RobotContext, turn_height_m: float = 0.02,
                 max_rounds: int = 3):
        backend = context.require_backend()
        self.context = context
        self.backend = backend
        self.reader: TactileReader = context.skill("tactile.moving")
        self.motion = context.skill("motion")
        self.plug = context.skill("plug")
        self.period_s = 1.0 / context.config.control_rate_hz
        self.turn_height_m = turn_height_m
        self.max_rounds = max_rounds
        self.message = ""
        self.tilt_rad = math.nan
        self.offset_m = math.nan
        self._jack = Pose()
        self._phase = ""
        self._samples: list[tuple[float, float]] = []
        self._max_angle = 0.09
        self._start_s = 0.0
        self._timeout_s = 10.0
        self._rounds = 0
        self._last = (0.0, 0.0)

    def start(self, jack_pose: Pose, max_angle_rad: float = 0.09,
              timeout_s: float = 10.0) -> None:
        """Begin aligning over ``jack_pose`` (calibrated bore top centre)."""
        self._jack = jack_pose
        self._max_angle = max_angle_rad
        self._timeout_s = timeout_s
        self._start_s = self.backend.clock.now()
        self._rounds = 0
        self.tilt_rad = math.nan
        self._measure()

    def _measure(self) -> None:
        self.backend.arm.stop()
        self._phase = "measure"
        self._samples = []
        self.reader.poll()  # skip a frame taken while moving
        self.message = "measuring the plug in the grip"

    def _place(self, phase: str, hover_m: float, speed_m_s: float) -> None:
        y, theta = self._last
        tcp = self.backend.arm.tcp_pose()
        rot = Rotation.from_rotvec([tcp.rx, tcp.ry, tcp.rz])
        target = tip_target(self._jack, y, theta, self.plug.tip_distance_m(), hover_m, rot)
        self.motion.start_move(target, speed_m_s=speed_m_s, tolerance_m=1e-4, timeout_s=8.0)
        self._phase = phase

    def _turn(self, axis_error: np.ndarray) -> bool:
        """Turn by the rotation vector ``axis_error``; True once it is small."""
        angle = float(np.linalg.norm(axis_error))
        if angle <= self.POINTED_RAD:
            self.backend.arm.stop()
            return True
        rate = min(self.TURN_GAIN_PER_S * angle, self.MAX_TURN_RAD_S)
        omega = axis_error / angle * rate
        self.backend.arm.set_tcp_velocity([0.0, 0.0, 0.0, *omega], 2 * self.period_s)
        return False

    def _pointing_error(self) -> np.ndarray:
        """Rotation vector (world) taking the pin's present direction to straight down."""
        pin = pin_direction(self.backend.arm.tcp_pose(), self._last[1])
        down = np.array([0.0, 0.0, -1.0])
        cross = np.cross(pin, down)
        sin, cos = float(np.linalg.norm(cross)), float(pin @ down)
        if sin < 1e-9:
            return np.zeros(3)
        return cross / sin * math.atan2(sin, cos)

    def step(self) -> SkillStatus:
        """One control cycle."""
        if self.backend.clock.now() - self._start_s > self._timeout_s:
            self.motion.stop()
            self.backend.arm.stop()
            self.message = f"alignment timed out in phase '{self._phase}'"
            return SkillStatus.FAILURE
        if self._phase == "measure":
            return self._step_measure()
        if self._phase == "heading":
            pin = pin_direction(self.backend.arm.tcp_pose(), self._last[1])
            heading = math.atan2(pin[1], pin[0])
            if self._turn(np.array([0.0, 0.0, -heading])):
                self._phase = "point"
            return SkillStatus.RUNNING
        if self._phase == "point":
            if self._turn(self._pointing_error()):
                self._measure()
            return SkillStatus.RUNNING
        status = self.motion.step()
        if status == SkillStatus.FAILURE:
            self.message = f"alignment {self._phase} failed: {self.motion.message}"
            return SkillStatus.FAILURE
        if status == SkillStatus.SUCCESS:
            if self._phase == "descend":
                self.message = (f"aligned: tilt {math.degrees(self.tilt_rad):.1f} deg, "
                                f"offset {self.offset_m * 1e3:.2f} mm")
                return SkillStatus.SUCCESS
            self._place("descend", HOVER_M, 0.01)
        return SkillStatus.RUNNING

    def _step_measure(self) -> SkillStatus:
        est = self.reader.poll()
        if est is not None and est.valid and abs(est.y) <= self.MAX_ABS_Y_M:
            self._samples.append((est.y, est.theta))
        if len(self._samples) < self.SAMPLES:
            return SkillStatus.RUNNING
        y, theta = (float(v) for v in np.median(np.array(self._samples), axis=0))
        self._last = (y, theta)
        if self._rounds == 0:
            self._rounds = 1
            self._phase = "heading"
            return SkillStatus.RUNNING
        down = np.array([0.0, 0.0, -1.0])
        pin = pin_direction(self.backend.arm.tcp_pose(), theta)
        self.tilt_rad = math.acos(float(np.clip(pin @ down, -1.0, 1.0)))
        self.offset_m = y
        if self.tilt_rad <= self._max_angle:
            self._place("place", self.turn_height_m, 0.02)
            return SkillStatus.RUNNING
        if self._rounds >= self.max_rounds:
            self.message = (f"plug still tilted {math.degrees(self.tilt_rad):.1f} deg after "
                            f"{self._rounds} turns")
            return SkillStatus.FAILURE
        self._rounds += 1
        self._phase = "point"
        return SkillStatus.RUNNING

    def stop(self) -> None:
        """Stop moving."""
        self.motion.stop()
        self.backend.arm.stop()


class InsertSkill:
    """Push the pin into the bore, stopping when the gel feels it stop (module docstring).

    The push goes straight down: a pin in the bore is guided by it. (Turning about the
    estimated tip while pushing would make every error of the turn, and of the estimated tip,
    a sideways push of the pin against the bore's wall.) The push runs
    :data:`OVERTRAVEL_M` past the planned depth: the pin's tip is only known to within the
    plug detector's lag along the cable (~2 mm), and the seat is recognised by feel (the
    housing on the jack's top: the load on the gel changes, or the arm stalls) rather than by
    distance. A stop felt near the full depth is tried again (:data:`RESEAT_LIFT_M`): a pin
    tilted in the bore can jam short of the seat, with the load building as on the housing's
    stop (traced: 1.1 deg, 1.2 mm short); the seat is where two pushes stop alike. While it
    lifts, the gel watches the plug in the grip: a plug that stays behind, shifting or turning
    between the fingers (:data:`SLIP_Y_M`, :data:`SLIP_RAD`), has its pin held by the bore,
    so the stop was the seat, and the lift ends there.

    Args:
        context: the robot.
    """

    TURN_STOP_RAD = math.radians(1.0)
    """Near the full depth, the plug turning this much in the grip means the housing sits on
    the jack."""
    OVERTRAVEL_M = 0.004
    """How far past the planned depth the push may go while waiting to feel the seat."""
    SEAT_FORCE_N = 1.0
    """Near the full depth (within :data:`SEAT_FEEL_M`), a change of the load on the gel
    this large, from its level on entering that zone (up or down: the housing meeting the jack
    may relieve the plug's weight on the gel), counts as the seat."""
    CONFIRM_M = 6e-4
    """A light change (:data:`SEAT_FORCE_N`) in the seat zone is confirmed by pushing on up to
    this far: on the housing's stop the load keeps changing (half as much again, or the full
    ``max_force_n``) or the arm stalls; the pin rubbing in the bore (traced: a 1 N change
    0.7 mm short of the seat, taken for it) holds a steady load, which becomes the zone's new
    level."""
    SEARCH_STEP_M = 4e-4
    """Spacing of the search pattern (rings round the aligned place): under the chamfer's
    capture range, so some place of the pattern leads the pin in."""
    SEARCH_RINGS = 3
    """Rings of the search pattern (6, 12, 18 places: out to 1.2 mm from the aligned place)."""
    RELIEVE_M = 3e-4
    """Lift after the seat is felt, to take the push's preload off the fingers and the jack."""
    LIFT_M = 1e-3
    """Lift off the jack's top before shifting to the next place."""
    CENTRING_GAIN_PER_S = 2.0
    """TCP speed, per metre of the tip's shift in the grip, that centres the TCP over the
    bore while pushing (:meth:`_centring`)."""
    MAX_CENTRING_M_S = 0.002
    """Bound on that sideways speed."""
    STALL_S = 0.3
    """The arm descending less than a quarter of the slow speed over this long has stalled
    (something under the gripper holds it)."""
    RESEAT_LIFT_M = 1e-3
    """A stop felt near the full depth is tried again: lift this much, push again."""
    RESEAT_MATCH_M = 2e-4
    """The seat is where two pushes stop within this of each other (a pin jammed by its
    tilt short of the seat may go on once lifted off the jam)."""
    MAX_RESEATS = 2
    """Pushes again at most (then the last stop counts as the seat)."""
    SLIP_Y_M = 3e-4
    """Lifting to push again, the plug shifting this far across the pad from where it lay at
    the stop means the bore holds the pin and the fingers slide on the housing: the stop
    was the seat. Traced on ``bench insertion`` (seeds 627225148 and 1160017235): pins seated
    15.0 and 15.5 mm deep stayed in the bore through the whole 1 mm lift while the plug
    turned in the grip by 2.6 and 9 deg (1.2 and 3.7 mm across the pad); pushed again, or
    eased, the turned plug sprang out of the fingers and off the jack."""
    SLIP_RAD = math.radians(1.0)
    """The same for the plug's angle in the grip."""
    MAX_PUSH_FORCE_N = 10.0
    """Default bound on the push's tool force (``max_push_force_n``), measured from its level
    when the push began: the arm's wrist reading, the plug and the fingers' squeeze taken
    off. A 3.5 mm plug goes in with a newton or two of friction in the bore; a push that needs
    more has met the jack's top (the housing seated, or the pin off the bore) and stops there,
    judged by its depth like any other stop."""

    def __init__(self, context: RobotContext):
        backend = context.require_backend()
        self.context = context
        self.backend = backend
        self.reader: TactileReader = context.skill("tactile.moving")
        self.plug = context.skill("plug")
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
        self._d_seat = 0.0
        self._d_zone: float | None = None
        self._recent_d: list[float] = []
        self._confirm_from: float | None = None
        self._confirm_d = 0.0
        self._thetas: list[float] = []
        self._grip: deque[tuple[float, float]] = deque(maxlen=5)
        self._grip_at_stop: tuple[float, float] | None = None
        self._progress: list[tuple[float, float]] = []
        self._push_start_s = 0.0
        self._phase = "push"
        self._offsets: list[tuple[float, float]] = []
        self._search_next = 0
        self._xy0 = (0.0, 0.0)
        self._lift_to_z = 0.0
        self._free_pose: tuple[float, float] | None = None
        self._reseats = 0
        self._seat_descended: float | None = None
        self._seat_why = ""
        self._resume_at: float | None = None
        self.centring = True
        self.motion = context.skill("motion")
        self._max_push_n = self.MAX_PUSH_FORCE_N
        self._f0: np.ndarray | None = None
        self.max_push_n = 0.0
        """The largest push force (from each push's starting level) of the last insertion."""

    def start(self, jack_pose: Pose, depth_m: float | None = None, speed_m_s: float = 0.005,
              max_force_n: float = 5.0, timeout_s: float = 60.0, search: bool = True,
              centring: bool = True, max_push_force_n: float | None = None) -> None:
        """Begin pushing down by ``depth_m`` plus the hover height (and the overtravel).

        The push takes ``(depth + hover - SLOW_M) / speed + (SLOW_M + OVERTRAVEL_M) /
        SLOW_M_S`` at most: 14.2 s for the headphone plug's 15 mm at 5 mm/s. A push blocked
        short of the seat (the pin on the jack's top: the calibrated jack pose is off by more
        than the chamfer catches) lifts off and tries the next place of a search pattern
        (:data:`SEARCH_STEP_M`, :data:`SEARCH_RINGS`), about a second a place; the default
        time limit leaves room for the whole pattern.

        Args:
            jack_pose: the bore (only its height is used: the plug is already over it).
            depth_m: how deep the pin must go (None: the plug's pin length).
            speed_m_s: descent speed.
            max_force_n: push-back that counts as jammed; felt as the change of the mean
                marker displacement, with the sensor's shear compliance taken as 0.1 mm per
                newton (near the full depth :data:`SEAT_FORCE_N` already counts as seated).
            timeout_s: give up after this long.
            search: search round the aligned place when blocked (False: fail at once).
            centring: move the TCP sideways, from the plug's shift in the grip, to relieve
                the bore's side load on the pin (False: push straight down).
            max_push_force_n: the tool force that ends a push, N (None:
                :data:`MAX_PUSH_FORCE_N`); on an arm that does not measure it, the shear and
                the stall tests alone end it.

        Raises:
            ValueError: ``max_push_force_n`` not a positive number.
        """
        if max_push_force_n is None:
            max_push_force_n = self.MAX_PUSH_FORCE_N
        if not (math.isfinite(max_push_force_n) and max_push_force_n > 0):
            raise ValueError(f"insert: max_push_force_n must be a number of newtons > 0, got "
                             f"{max_push_force_n}")
        self._max_push_n = float(max_push_force_n)
        self.max_push_n = 0.0
        # the push is judged by the tool force: zero the wrist sensor (e-series) while the
        # plug hangs free over the jack
        self.backend.arm.zero_force_sensor()
        tcp = self.backend.arm.tcp_pose()
        self._z0 = tcp.z
        self._xy0 = (tcp.x, tcp.y)
        if depth_m is None:
            depth_m = _plug(self.context).length_m
        self._depth = depth_m + HOVER_M
        self._speed = speed_m_s
        self._start_s = self.backend.clock.now()
        self._timeout_s = timeout_s
        self._thetas = []
        self._grip.clear()
        self._grip_at_stop = None
        self._d_limit = max_force_n * 1e-4
        self._d_seat = min(self.SEAT_FORCE_N, max_force_n) * 1e-4
        self._offsets = search_pattern(self.SEARCH_STEP_M, self.SEARCH_RINGS) if search else []
        self._search_next = 0
        self._reseats = 0
        self._seat_descended = None
        self._resume_at = None
        self.centring = centring
        self._begin_push()
        self._active = True
        self.message = f"inserting {depth_m * 1e3:.1f} mm"

    def _begin_push(self, keep_free_pose: bool = False) -> None:
        """(Re)start a push from where the TCP is: fresh shear baselines and stall window."""
        self._phase = "push"
        self._d0 = None
        self._d_zone = None
        self._confirm_from = None
        self._recent_d = []
        self._progress = []
        self._push_start_s = self.backend.clock.now()
        self._f0 = self.backend.arm.tcp_force()
        if not keep_free_pose:
            self._free_pose = None

    def _descended(self) -> float:
        return self._z0 - self.backend.arm.tcp_pose().z

    def _seat_depth(self) -> float:
        """How far down the last push stopped near the seat (set with the stop that began a
        lift to push again)."""
        if self._seat_descended is None:
            raise RuntimeError("insert: no stop near the seat has been recorded")
        return self._seat_descended

    def _stopped(self, descended: float, why: str) -> SkillStatus:
        """The push met resistance: seated if deep enough, jammed otherwise."""
        self.stop()
        if descended >= self._depth - SEAT_TOLERANCE_M:
            deeper = (self._seat_descended is None
                      or descended > self._seat_descended + self.RESEAT_MATCH_M)
            if deeper and self._reseats < self.MAX_RESEATS:
                # lift off and push again: the seat stops the pin where it stopped before
                self._reseats += 1
                self._seat_descended = descended
                self._seat_why = why
                self._grip_at_stop = (tuple(float(v) for v in np.median(self._grip, axis=0))
                                      if self._grip else None)
                self._lift_to_z = self.backend.arm.tcp_pose().z + self.RESEAT_LIFT_M
                self._phase = "reseat"
                self._active = True
                return SkillStatus.RUNNING
            self.message = (f"seated: pushed {descended * 1e3:.1f} mm down, the housing "
                            f"stopped it ({why})")
            # back off the push's preload (the fingertips pressed on the jack's face could
            # not open), not the plug: the pin stays in to within the seat tolerance
            self._lift_to_z = self.backend.arm.tcp_pose().z + self.RELIEVE_M
            self._phase = "relieve"
            self._active = True
            return SkillStatus.RUNNING
        if self._search_next < len(self._offsets):
            self._begin_lift(descended)
            return SkillStatus.RUNNING
        self.message = f"jammed {descended * 1e3:.1f} mm down: {why}"
        if self._offsets:
            self.message += f" (searched {len(self._offsets)} places round the bore)"
        return SkillStatus.FAILURE

    def _begin_lift(self, descended: float) -> None:
        """Blocked above the seat: lift off (out of the bore if it went in) for the next try."""
        in_bore = descended > HOVER_M + 2 * SEAT_TOLERANCE_M
        self._lift_to_z = self._z0 if in_bore else min(self._z0, self.backend.arm.tcp_pose().z
                                                       + self.LIFT_M)
        self._phase = "lift"
        self._active = True

    def _step_search(self) -> SkillStatus:
        """The relief after the seat; or the lift, then the shift to the next place of the
        search pattern."""
        arm = self.backend.arm
        if self._phase == "reseat":
            slip = self._grip_slip()
            if slip is not None:
                # the bore holds the pin while the fingers slide up the housing: seated
                self.stop()
                self.message = (f"seated: pushed {self._seat_depth() * 1e3:.1f} mm down, "
                                f"the housing stopped it ({self._seat_why}); lifted to push "
                                f"again, the plug stayed in the bore ({slip})")
                return SkillStatus.SUCCESS
            if arm.tcp_pose().z >= self._lift_to_z - 2e-5:
                arm.stop()
                self._begin_push(keep_free_pose=True)
                # going down again the bore's friction on the pin turns round, which changes
                # the load on the gel: the seat tests resume near the last stop
                self._resume_at = self._seat_depth() - self.RESEAT_MATCH_M
                self.reader.poll()  # a frame taken while lifting is not a baseline
                return SkillStatus.RUNNING
            arm.set_tcp_velocity([0.0, 0.0, SLOW_M_S, 0.0, 0.0, 0.0], 2 * self.period_s)
            return SkillStatus.RUNNING
        if self._phase == "relieve":
            if arm.tcp_pose().z >= self._lift_to_z - 2e-5:
                self.stop()
                return SkillStatus.SUCCESS
            arm.set_tcp_velocity([0.0, 0.0, SLOW_M_S, 0.0, 0.0, 0.0], 2 * self.period_s)
            return SkillStatus.RUNNING
        if self._phase == "lift":
            if arm.tcp_pose().z >= self._lift_to_z - 5e-5:
                arm.stop()
                dx, dy = self._offsets[self._search_next]
                self._search_next += 1
                tcp = arm.tcp_pose()
                target = Pose(self._xy0[0] + dx, self._xy0[1] + dy, tcp.z, tcp.rx, tcp.ry, tcp.rz)
                self.motion.start_move(target, speed_m_s=0.005, tolerance_m=2e-5, timeout_s=2.0)
                self._phase = "shift"
                return SkillStatus.RUNNING
            arm.set_tcp_velocity([0.0, 0.0, self._speed, 0.0, 0.0, 0.0], 2 * self.period_s)
            return SkillStatus.RUNNING
        status = self.motion.step()
        if status == SkillStatus.RUNNING:
            return SkillStatus.RUNNING
        # arrived (or close enough: the move's own limit): push again from here
        self._begin_push()
        self.reader.poll()  # a frame taken while moving is not a baseline
        return SkillStatus.RUNNING

    def step(self) -> SkillStatus:
        """One control cycle of the descent (or of the search)."""
        now = self.backend.clock.now()
        if now - self._start_s > self._timeout_s:
            self.stop()
            self.message = (f"insertion timed out after {self._descended() * 1e3:.1f} mm "
                            f"({self._search_next} places searched)")
            return SkillStatus.FAILURE
        if self._phase != "push":
            return self._step_search()
        descended = self._descended()
        near_seat = descended >= self._depth - SEAT_TOLERANCE_M
        feel_seat = descended >= self._depth - SEAT_FEEL_M
        if self._resume_at is not None:
            if descended < self._resume_at:
                near_seat = feel_seat = False  # pushing again: back down to the last stop
            else:
                self._resume_at = None
                self._thetas = []  # the plug's angle before the lift is no baseline
        push_n = self._push_force()
        if push_n is not None and push_n > self._max_push_n:
            return self._stopped(descended, f"the tool force rose {push_n:.1f} N")
        est = self.reader.poll()
        if est is not None and est.valid and abs(est.y) <= AlignSkill.MAX_ABS_Y_M:
            self._thetas.append(est.theta)
            self._grip.append((est.y, est.theta))
            if len(self._thetas) > 6 and near_seat:
                turned = abs(est.theta - float(np.median(self._thetas[:-1])))
                if turned > self.TURN_STOP_RAD:
                    # the housing met the jack's top and tips the plug in the grip
                    return self._stopped(descended, f"the plug turned "
                                                    f"{math.degrees(turned):.1f} deg in the grip")
        if est is not None and est.valid:
            if self._d0 is None:
                self._d0 = est.friction_d
            elif feel_seat and self._d_zone is None:
                # entering the seat zone: the pin rubbing in the bore has loaded the gel
                # steadily; from here on only a change of that load counts
                self._d_zone = float(np.median(self._recent_d)) if self._recent_d else \
                    est.friction_d
            elif self._d_zone is None:
                change = est.friction_d - self._d0
                if abs(change) > self._d_limit:
                    # the load on the gel changed: the pin (or the housing) met the jack
                    return self._stopped(descended, f"marker shear changed by "
                                                    f"{change * 1e3:+.2f} mm")
            else:
                seated = self._feel_seat(est.friction_d, descended)
                if seated is not None:
                    return seated
            self._recent_d = [*self._recent_d, est.friction_d][-3:]
        self._progress.append((now, descended))
        while now - self._progress[0][0] > self.STALL_S:
            self._progress.pop(0)
        if now - self._push_start_s > 2.0 * self.STALL_S:
            moved = descended - self._progress[0][1]
            if moved < 0.25 * SLOW_M_S * self.STALL_S:
                return self._stopped(descended, f"the arm stalled ({moved * 1e3:.2f} mm in "
                                                f"{self.STALL_S:.1f} s)")
        if descended >= self._depth + self.OVERTRAVEL_M:
            self.stop()
            self.message = (f"pushed {descended * 1e3:.1f} mm down without feeling the "
                            f"housing seat: the pin is not in the bore")
            return SkillStatus.FAILURE
        speed = self._speed if descended < self._depth - SLOW_M else min(self._speed, SLOW_M_S)
        vx, vy = self._centring(self.reader.latest, descended)
        self.backend.arm.set_tcp_velocity([vx, vy, -speed, 0.0, 0.0, 0.0], 2 * self.period_s)
        return SkillStatus.RUNNING

    def _push_force(self) -> float | None:
        """The tool force's change since the push began, N (None: not measured)."""
        f = self.backend.arm.tcp_force()
        if f is None:
            return None
        if self._f0 is None:
            self._f0 = f
        n = float(np.linalg.norm(f - self._f0))
        self.max_push_n = max(self.max_push_n, n)
        return n

    def _grip_slip(self) -> str | None:
        """While lifting to push again: how the plug moved in the grip since the stop, if by
        more than :data:`SLIP_Y_M` or :data:`SLIP_RAD`; else None."""
        est = self.reader.poll()
        if self._grip_at_stop is None or est is None or not est.valid \
                or abs(est.y) > AlignSkill.MAX_ABS_Y_M:
            return None
        y0, theta0 = self._grip_at_stop
        dy, dtheta = est.y - y0, est.theta - theta0
        if abs(dy) <= self.SLIP_Y_M and abs(dtheta) <= self.SLIP_RAD:
            return None
        rise = self._seat_depth() - self._descended()
        return (f"the plug moved {dy * 1e3:+.2f} mm, {math.degrees(dtheta):+.1f} deg in the grip "
                f"as the TCP rose {rise * 1e3:.2f} mm")

    def _feel_seat(self, d: float, descended: float) -> SkillStatus | None:
        """The seat zone's test on one reading of the load ``d`` (:data:`CONFIRM_M`): the
        status if the push ends here, else None."""
        change = d - self._d_zone
        if abs(change) > self._d_limit:
            return self._stopped(descended, f"marker shear changed by {change * 1e3:+.2f} mm")
        light = abs(change) > self._d_seat
        if self._confirm_from is None:
            if light:  # push on to see whether the load keeps changing
                self._confirm_from, self._confirm_d = descended, d
            return None
        if light and abs(d - self._confirm_d) > 0.5 * self._d_seat:
            return self._stopped(descended, f"marker shear changed by {change * 1e3:+.2f} mm "
                                            f"and kept changing")
        if descended - self._confirm_from >= self.CONFIRM_M:
            if light:  # pushed on with a steady load: the pin rubbing, not the seat
                self._d_zone = float(np.median([*self._recent_d, d]))
            self._confirm_from = None
        return None

    def _tip_offset(self, tcp: Pose, y_m: float, theta_rad: float) -> np.ndarray:
        """The pin's tip relative to the TCP (world, horizontal) for a plug at (y, theta)."""
        tip = tip_position(tcp, y_m, theta_rad, self.plug.tip_distance_m())
        return (tip - tcp.position)[:2]

    def _centring(self, est: CableEstimate, descended: float) -> tuple[float, float]:
        """Sideways TCP velocity that relieves the bore's side load on the pin.

        Once the pin is in the bore the bore holds its tip; a TCP off the bore's axis then
        turns and shifts the plug in the grip, which the gel sees. Moving the TCP by the tip's
        shift relative to the TCP (from its place when the push began) brings the TCP back
        over the tip. Only the shift in the pad's plane is seen; the rest is left to the
        gel's compliance.
        """
        if not (self.centring and est.valid and abs(est.y) <= AlignSkill.MAX_ABS_Y_M):
            return 0.0, 0.0
        if self._free_pose is None or descended < HOVER_M:
            # not in contact yet: the plug's pose in the grip is its free pose
            self._free_pose = (est.y, est.theta)
            return 0.0, 0.0
        tcp = self.backend.arm.tcp_pose()
        shift = self._tip_offset(tcp, est.y, est.theta) - self._tip_offset(tcp, *self._free_pose)
        v = self.CENTRING_GAIN_PER_S * shift
        n = float(np.linalg.norm(v))
        if n > self.MAX_CENTRING_M_S:
            v *= self.MAX_CENTRING_M_S / n
        return float(v[0]), float(v[1])

    def stop(self) -> None:
        """Stop the arm."""
        if self._active:
            self.motion.stop()
            self.backend.arm.stop()
            self._active = False


register_skill("plug", PlugSkill)
register_skill("align", AlignSkill)
register_skill("insert", InsertSkill)
