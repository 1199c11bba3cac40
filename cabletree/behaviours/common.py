"""The behaviours tree files name: thin py_trees nodes over skills.

Each behaviour asks the robot context for a skill, starts it in ``initialise``, steps it once
per tick in ``update`` (skill status -> py_trees status) and stops it in ``terminate``. They
never touch the backend. Two groups:

- ready now, over the backend contract alone: :class:`GraspCable`, :class:`OpenGripper`,
  :class:`MoveToJack`, :class:`AtWorkspaceBound`, :class:`Wait`;
- skill-backed, whose skills (``follow``, ``regrasp``, ``plug``, ``align``, ``insert``) come
  with perception and control: :class:`FollowCable`, :class:`CableAboutToFall`,
  :class:`FeedToFixedGripper`, :class:`EmergencyRegrasp`, :class:`PlugFelt`,
  :class:`AlignPlug`, :class:`InsertPlug`. They are registered (so trees validate and
  ``cabletree list`` shows them) and follow the generic skill protocol of
  :mod:`cabletree.skills.context`; a run refuses to build them until their skill is registered.

Counts the run summary reports are kept here, where the tree says a thing has happened:
a successful :class:`FeedToFixedGripper` is one regrasp, a successful :class:`EmergencyRegrasp`
one emergency regrasp, a successful :class:`PlugFelt` sets ``plug_detected``.
"""

from __future__ import annotations

from typing import Any, ClassVar

from py_trees.common import Status
from py_trees.ports import PortInformation

from cabletree.behaviours.registry import Param, RobotBehaviour, register, status_of
from cabletree.skills.context import CONTROLLERS, SkillStatus
from cabletree.types import Pose

__all__ = [
    "AlignPlug",
    "AtWorkspaceBound",
    "CableAboutToFall",
    "EmergencyRegrasp",
    "FeedToFixedGripper",
    "FollowCable",
    "GraspCable",
    "InsertPlug",
    "MoveBy",
    "MoveToJack",
    "OpenGripper",
    "PlugFelt",
    "SkillAction",
    "SkillCondition",
    "Wait",
]

Ports = dict[str, PortInformation]

_STATUS = {SkillStatus.RUNNING: Status.RUNNING, SkillStatus.SUCCESS: Status.SUCCESS,
           SkillStatus.FAILURE: Status.FAILURE}

_GRIPPER = Param("gripper", str, "moving", "which gripper", choices=("moving", "fixed"))


class SkillAction(RobotBehaviour):
    """An action driving one skill: start on entry, step per tick, stop on exit.

    Subclasses set ``SKILL`` (or override :meth:`skill_name`) and may override :meth:`begin`
    (default: ``skill.start(**params)``) and :meth:`on_step` (write outputs).
    """

    SKILL = ""

    def skill_name(self) -> str:
        """The skill this node drives."""
        return self.SKILL

    def begin(self, skill: Any) -> None:
        """Start the skill with this node's parameters."""
        skill.start(**self.params)

    def on_step(self, skill: Any, status: Status) -> None:
        """Hook after each step (write output ports, count things)."""

    def initialise(self) -> None:
        """Fetch the skill and start it."""
        self.skill = self.require_context().skill(self.skill_name())
        self.begin(self.skill)

    def update(self) -> Status:
        """One step of the skill."""
        status = _STATUS[self.skill.step()]
        self.feedback_message = str(getattr(self.skill, "message", ""))
        self.on_step(self.skill, status)
        return status

    def terminate(self, new_status: Status) -> None:
        """Stop the skill when this node finishes or is interrupted.

        A node that already finished (and stopped its skill then) and is later reset to
        INVALID leaves the skill alone: a sibling may be driving the same skill by then.
        py_trees' composites with memory reset their finished children on later ticks, so a
        selector whose failed GraspCable is followed by an OpenGripper on the same gripper
        had the opening stopped under it ("not started").
        """
        skill = getattr(self, "skill", None)
        if skill is None:
            return
        if new_status == Status.INVALID and self.status in (Status.SUCCESS, Status.FAILURE):
            return
        skill.stop()


class SkillCondition(RobotBehaviour):
    """A condition asking a skill a yes/no question each tick: SUCCESS if yes, else FAILURE.

    Subclasses set ``SKILL`` and ``METHOD`` (called with this node's parameters).
    """

    SKILL = ""
    METHOD = ""

    def update(self) -> Status:
        """Ask the skill."""
        skill = self.require_context().skill(self.SKILL)
        answer = bool(getattr(skill, self.METHOD)(**self.params))
        self.feedback_message = f"{self.METHOD}: {answer}"
        return status_of(answer)


# ----------------------------------------------------------------------------- ready now


@register(params=[
    _GRIPPER,
    Param("current_ma", float, 300.0, "motor current limit (squeeze force bound)",
          minimum=1.0, maximum=2000.0),
    Param("width_m", float, 0.0, "finger opening target (below the cable's width)",
          minimum=0.0, maximum=0.1),
    Param("settle_s", float, 0.1, "fingers still this long = grasped", minimum=0.0),
    Param("timeout_s", float, 3.0, "give up after this long", minimum=0.0),
    Param("min_object_width_m", float, 0.0005, "settling narrower than this = nothing held",
          minimum=0.0),
    Param("ramp_s", float, 0.0, "change the current from the last one over this long",
          minimum=0.0, maximum=10.0),
], skills=["gripper.moving", "gripper.fixed"])
class GraspCable(SkillAction):
    """Close a gripper on the cable with a current limit; SUCCESS once settled on something."""

    INPUT_PORTS: ClassVar[Ports] = {}
    OUTPUT_PORTS: ClassVar[Ports] = {"width_m": PortInformation(float, required=False,
                                               description="finger opening once settled")}

    def skill_name(self) -> str:
        """``gripper.<which>``."""
        return f"gripper.{self.params['gripper']}"

    def begin(self, skill: Any) -> None:
        """Start a current-limited close."""
        p = dict(self.params)
        p.pop("gripper")
        skill.start_grasp(**p)

    def on_step(self, skill: Any, status: Status) -> None:
        """Publish the settled width."""
        if status == Status.SUCCESS:
            self._set_output("width_m", float(skill.gripper.width()))


@register(params=[
    Param("gripper", str, doc="which gripper (required)", choices=("moving", "fixed")),
    Param("width_m", float, None, "opening target (default: fully open)",
          minimum=0.0, maximum=0.1),
    Param("timeout_s", float, 3.0, "give up after this long", minimum=0.0),
], skills=["gripper.moving", "gripper.fixed"])
class OpenGripper(SkillAction):
    """Open a gripper (releasing what it holds); SUCCESS once at the target opening."""

    INPUT_PORTS: ClassVar[Ports] = {}
    OUTPUT_PORTS: ClassVar[Ports] = {}

    def skill_name(self) -> str:
        """``gripper.<which>``."""
        return f"gripper.{self.params['gripper']}"

    def begin(self, skill: Any) -> None:
        """Start opening."""
        skill.start_open(width_m=self.params["width_m"], timeout_s=self.params["timeout_s"])


@register(params=[
    Param("landmark", str, "jack", "calibrated landmark to move to"),
    Param("offset_m", float, (0.0, 0.0, 0.03), "(dx, dy, dz) added to the landmark position",
          minimum=-0.5, maximum=0.5, length=3),
    Param("speed_m_s", float, 0.05, "cruise speed", minimum=1e-4, maximum=0.25),
    Param("tolerance_m", float, 5e-4, "position error that counts as arrived", minimum=1e-5),
    Param("timeout_s", float, 30.0, "give up after this long", minimum=0.0),
], skills=["motion"])
class MoveToJack(SkillAction):
    """Move the TCP over a calibrated landmark (the jack by default) plus an offset."""

    INPUT_PORTS: ClassVar[Ports] = {}
    OUTPUT_PORTS: ClassVar[Ports] = {"jack_pose": PortInformation(Pose, required=False,
                                                 description="the landmark's calibrated pose")}

    SKILL = "motion"

    def begin(self, skill: Any) -> None:
        """Start the move and publish the landmark pose."""
        p = dict(self.params)
        landmark = p.pop("landmark")
        skill.start_move_to_landmark(landmark, **p)
        self._set_output("jack_pose", skill.landmark(landmark))


@register(params=[
    Param("offset_m", float, doc="(dx, dy, dz) from where the TCP stands, world frame",
          minimum=-0.5, maximum=0.5, length=3),
    Param("speed_m_s", float, 0.01, "cruise speed", minimum=1e-4, maximum=0.25),
    Param("tolerance_m", float, 1e-4, "position error that counts as arrived", minimum=1e-5),
    Param("timeout_s", float, 10.0, "give up after this long", minimum=0.0),
], skills=["motion"])
class MoveBy(SkillAction):
    """Move the TCP by an offset from where it stands (orientation kept); SUCCESS on arrival,
    FAILURE if it has not arrived within the time limit (something held it)."""

    INPUT_PORTS: ClassVar[Ports] = {}
    OUTPUT_PORTS: ClassVar[Ports] = {}

    SKILL = "motion"

    def begin(self, skill: Any) -> None:
        """Start the move from the present TCP pose."""
        p = dict(self.params)
        skill.start_move_by(p.pop("offset_m"), **p)


@register(params=[
    Param("travel_m", float, 0.45, "workspace along the cable, from the fixed gripper",
          minimum=0.0, maximum=1.0),
    Param("margin_m", float, 0.0, "report the bound this much early", minimum=0.0),
], skills=["motion"], kind="condition")
class AtWorkspaceBound(RobotBehaviour):
    """SUCCESS when the moving gripper has travelled its workspace along the cable."""

    INPUT_PORTS: ClassVar[Ports] = {}
    OUTPUT_PORTS: ClassVar[Ports] = {"travelled_m": PortInformation(float, required=False,
                                                   description="TCP travel beyond the fixed "
                                                   "gripper along +x")}

    def update(self) -> Status:
        """Compare the TCP's travel with the bound."""
        travelled = float(self.require_context().skill("motion").travel_along_cable_m())
        self._set_output("travelled_m", travelled)
        at_bound = travelled >= self.params["travel_m"] - self.params["margin_m"]
        self.feedback_message = f"travelled {travelled:.3f} m"
        return status_of(at_bound)


@register(params=[Param("duration_s", float, doc="how long to wait", minimum=0.0)],
          skills=[])
class Wait(RobotBehaviour):
    """RUNNING for ``duration_s`` on the backend clock, then SUCCESS."""

    INPUT_PORTS: ClassVar[Ports] = {}
    OUTPUT_PORTS: ClassVar[Ports] = {}

    def initialise(self) -> None:
        """Note the start time."""
        self._until = self.require_context().now() + self.params["duration_s"]

    def update(self) -> Status:
        """Done once the time has come."""
        left = self._until - self.require_context().now()
        self.feedback_message = f"{max(left, 0.0):.2f} s left"
        return Status.SUCCESS if left <= 1e-12 else Status.RUNNING


# ----------------------------------------------------------------------------- skill-backed

_SPEED = Param("speed_m_s", float, None, "following speed (default: the run's --speed)",
               minimum=1e-4, maximum=0.25)
_CONTROLLER = Param("controller", str, None, "pose controller (default: the run's --controller)",
                    choices=CONTROLLERS)


@register(params=[_SPEED, _CONTROLLER,
                  Param("max_travel_m", float, 0.45, "stop sliding after this travel",
                        minimum=0.0, maximum=1.0)],
          skills=["follow"])
class FollowCable(SkillAction):
    """Slide along the cable under grip and pose control: RUNNING while sliding, SUCCESS at the
    cable's end, FAILURE when the cable is lost."""

    INPUT_PORTS: ClassVar[Ports] = {}
    OUTPUT_PORTS: ClassVar[Ports] = {"followed_m": PortInformation(float, required=False,
                                                  description="cable length slid so far, as "
                                                  "the robot measures it")}
    SKILL = "follow"

    def on_step(self, skill: Any, status: Status) -> None:
        """Publish the distance followed, when the skill reports it."""
        followed = getattr(skill, "followed_m", None)
        if followed is not None:
            self._set_output("followed_m", float(followed))


@register(skills=["follow"], kind="condition")
class CableAboutToFall(SkillCondition):
    """SUCCESS when the tactile estimate says the cable is about to slip out of the grip."""

    INPUT_PORTS: ClassVar[Ports] = {}
    OUTPUT_PORTS: ClassVar[Ports] = {}
    SKILL, METHOD = "follow", "about_to_fall"


class _Regrasp(SkillAction):
    SKILL = "regrasp"
    KIND = ""
    COUNTER = ""

    def begin(self, skill: Any) -> None:
        skill.start(kind=self.KIND, **self.params)

    def on_step(self, skill: Any, status: Status) -> None:
        if status == Status.SUCCESS:
            stats = self.require_context().stats
            setattr(stats, self.COUNTER, getattr(stats, self.COUNTER) + 1)


@register(params=[Param("timeout_s", float, 20.0, "give up after this long", minimum=0.0)],
          skills=["regrasp"])
class FeedToFixedGripper(_Regrasp):
    """The regular regrasp at the workspace bound: hand the cable to the fixed gripper and grip
    again next to it."""

    INPUT_PORTS: ClassVar[Ports] = {}
    OUTPUT_PORTS: ClassVar[Ports] = {}
    KIND, COUNTER = "regular", "regrasps"


@register(params=[Param("timeout_s", float, 20.0, "give up after this long", minimum=0.0)],
          skills=["regrasp"])
class EmergencyRegrasp(_Regrasp):
    """Regrasp at once because the cable is about to fall (fixed gripper pinches, re-grip)."""

    INPUT_PORTS: ClassVar[Ports] = {}
    OUTPUT_PORTS: ClassVar[Ports] = {}
    KIND, COUNTER = "emergency", "emergency_regrasps"


@register(params=[Param("min_width_m", float, None,
                        "contact width that means the plug (default: from the cable preset)",
                        minimum=0.0, maximum=0.05)],
          skills=["plug"], kind="condition")
class PlugFelt(SkillCondition):
    """SUCCESS when the moving gripper feels the plug (a contact wider than the cable)."""

    INPUT_PORTS: ClassVar[Ports] = {}
    OUTPUT_PORTS: ClassVar[Ports] = {}
    SKILL, METHOD = "plug", "plug_felt"

    def update(self) -> Status:
        """Ask the plug skill; remember a detection for the run summary."""
        status = super().update()
        if status == Status.SUCCESS:
            self.require_context().stats.plug_detected = True
        return status


@register(params=[Param("max_angle_rad", float, 0.09, "tilt left that counts as aligned",
                        minimum=0.0, maximum=1.0),
                  Param("timeout_s", float, 10.0, "give up after this long", minimum=0.0)],
          skills=["align"])
class AlignPlug(SkillAction):
    """Align the plug in the grip over the jack by touch (tactile pose of the plug)."""

    INPUT_PORTS: ClassVar[Ports] = {
        "jack_pose": PortInformation(Pose, description="where the jack is")}
    OUTPUT_PORTS: ClassVar[Ports] = {"plug_tilt_rad": PortInformation(float, required=False,
                                                     description="remaining tilt of the plug")}
    SKILL = "align"

    def begin(self, skill: Any) -> None:
        """Start aligning against the jack's pose."""
        skill.start(jack_pose=self.get_input("jack_pose"), **self.params)


@register(params=[Param("depth_m", float, 0.012, "insertion depth", minimum=0.0, maximum=0.05),
                  Param("speed_m_s", float, 0.005, "insertion speed", minimum=1e-4,
                        maximum=0.05),
                  Param("max_force_n", float, 5.0, "stop pushing above this force",
                        minimum=0.0, maximum=50.0),
                  Param("timeout_s", float, 60.0, "give up after this long", minimum=0.0),
                  Param("search", bool, True, "search round the aligned place when blocked"),
                  Param("centring", bool, True,
                        "centre the TCP over the bore from the plug's shift in the grip")],
          skills=["insert"])
class InsertPlug(SkillAction):
    """Push the aligned plug down into the jack; SUCCESS when the skill reports it seated."""

    INPUT_PORTS: ClassVar[Ports] = {
        "jack_pose": PortInformation(Pose, description="where the jack is")}
    OUTPUT_PORTS: ClassVar[Ports] = {"inserted": PortInformation(bool, required=False,
                                                description="the skill's judgement: seated")}
    SKILL = "insert"

    def begin(self, skill: Any) -> None:
        """Start the insertion over the jack."""
        skill.start(jack_pose=self.get_input("jack_pose"), **self.params)

    def on_step(self, skill: Any, status: Status) -> None:
        """Publish and remember the outcome."""
        if status != Status.RUNNING:
            done = status == Status.SUCCESS
            self._set_output("inserted", done)
            self.require_context().stats.inserted = done
