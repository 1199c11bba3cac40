"""What a skill needs to act: the robot (backend), the run's settings and shared skills.

A :class:`RobotContext` is made once per run and handed to every behaviour the tree loader
builds. Behaviours ask it for skills by name (``context.skill("gripper.moving")``); skills are
created lazily from :data:`SKILL_FACTORIES` and shared, so that, for instance, a condition and
an action about the same cable see the same estimate. Skills talk to ``context.backend`` only
through the backend contract, and never import py_trees.

Adding a skill: write a factory ``(context) -> skill`` and call :func:`register_skill` in the
skill's module, then list that module in :data:`SKILL_MODULES` (one line) so it is imported
when a context looks for skills.

Skill protocol (what the generic skill-driven behaviours call):

- actions: ``start(**params)``, then ``step() -> SkillStatus`` once per control cycle, and
  ``stop()`` when interrupted or finished;
- conditions: a method returning ``bool``, named by the behaviour (e.g. ``about_to_fall()``).
"""

from __future__ import annotations

import enum
import importlib
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from cabletree.errors import UnknownNameError, did_you_mean

if TYPE_CHECKING:
    from cabletree.backends.base import Backend
    from cabletree.cables import CableSpec

__all__ = [
    "CONTROLLERS",
    "SKILL_FACTORIES",
    "SKILL_MODULES",
    "RobotContext",
    "RunConfig",
    "RunStats",
    "SkillStatus",
    "available_skills",
    "register_skill",
]

CONTROLLERS: tuple[str, ...] = ("lqr", "p", "open-loop", "open-loop-regrasp")
"""Pose controllers a run can ask for (docs/concepts/control.md)."""

SKILL_MODULES: tuple[str, ...] = (
    "cabletree.skills.gripper",
    "cabletree.skills.motion",
    "cabletree.skills.tactile",
    "cabletree.skills.follow",
    "cabletree.skills.regrasp",
    "cabletree.skills.plug",
)
"""Modules that register skill factories when imported (add yours here, one line)."""

SKILL_FACTORIES: dict[str, Callable[[RobotContext], Any]] = {}
"""Skill name -> factory ``(context) -> skill``."""


class SkillStatus(enum.Enum):
    """What one step of a skill reports (mapped 1:1 onto py_trees' Status by behaviours)."""

    RUNNING = "running"
    SUCCESS = "success"
    FAILURE = "failure"


def register_skill(name: str, factory: Callable[[RobotContext], Any]) -> None:
    """Make a skill available to behaviours under ``name``.

    Args:
        name: the skill's name, e.g. ``"follow"``.
        factory: builds the skill for a context (called at most once per context).
    """
    SKILL_FACTORIES[name] = factory


def _import_skill_modules() -> None:
    for module in SKILL_MODULES:
        importlib.import_module(module)


def available_skills() -> list[str]:
    """Names of every registered skill (after importing :data:`SKILL_MODULES`)."""
    _import_skill_modules()
    return sorted(SKILL_FACTORIES)


@dataclass(frozen=True)
class RunConfig:
    """Settings of one run that skills consult (from the command line or the caller).

    Args:
        controller: pose controller for following (one of :data:`CONTROLLERS`).
        speed_m_s: commanded following speed along the cable.
        cable: the cable being handled, if known (a real robot knows what it was given).
        seed: the run's seed (skills that randomise, e.g. exploration noise, derive from it).
        control_rate_hz: the rate the runner ticks the tree at (the paper's arm rate).
    """

    controller: str = "lqr"
    speed_m_s: float = 0.025
    cable: CableSpec | None = None
    seed: int = 0
    control_rate_hz: float = 125.0


@dataclass
class RunStats:
    """Counts and measurements skills report during a run, read by the runner's summary.

    Attributes:
        regrasps: regular regrasps (feeding the cable to the fixed gripper at the bound).
        emergency_regrasps: regrasps triggered by "cable about to fall".
        follow_distance_m: TCP travel while following, as the robot measures it.
        follow_time_s: backend-clock time spent following.
        plug_detected: whether a skill felt the plug.
        inserted: whether the insertion skill reports the plug seated (its own judgement).
        extra: anything else a skill wants in the summary (JSON-able values).
    """

    regrasps: int = 0
    emergency_regrasps: int = 0
    follow_distance_m: float = 0.0
    follow_time_s: float = 0.0
    plug_detected: bool = False
    inserted: bool | None = None
    extra: dict[str, Any] = field(default_factory=dict)


class RobotContext:
    """The robot as behaviours see it: the backend, the run's settings and shared skills.

    Args:
        backend: the robot (sim or real); None for trees that are only shown or checked.
        config: the run's settings.
    """

    def __init__(self, backend: Backend | None, config: RunConfig | None = None):
        self.backend = backend
        self.config = config or RunConfig()
        self.stats = RunStats()
        self._skills: dict[str, Any] = {}

    def require_backend(self) -> Backend:
        """The backend, for a skill that needs one.

        Raises:
            UnknownNameError: this context has none (a tree only shown or checked).
        """
        if self.backend is None:
            raise UnknownNameError("skills need a backend; this context has none")
        return self.backend

    def now(self) -> float:
        """The robot's time (the backend clock: sim time in the simulator, wall time on
        hardware), seconds.

        Raises:
            UnknownNameError: this context has no backend.
        """
        if self.backend is None:
            raise UnknownNameError("the robot's clock needs a backend; this context has none")
        return self.backend.clock.now()

    def has_skill(self, name: str) -> bool:
        """Whether a skill of that name is registered."""
        _import_skill_modules()
        return name in SKILL_FACTORIES

    def skill(self, name: str) -> Any:
        """The shared instance of a skill, created on first use.

        Args:
            name: a registered skill name.

        Returns:
            The skill.

        Raises:
            UnknownNameError: no such skill is registered.
        """
        if name not in self._skills:
            _import_skill_modules()
            if name not in SKILL_FACTORIES:
                raise UnknownNameError(
                    f"no skill named '{name}' is available"
                    f"{did_you_mean(name, SKILL_FACTORIES)}")
            if self.backend is None:
                raise UnknownNameError(f"skill '{name}' needs a backend; this context has none")
            self._skills[name] = SKILL_FACTORIES[name](self)
        return self._skills[name]

    def add_skill(self, name: str, skill: Any) -> None:
        """Use ``skill`` as this run's instance of ``name`` (e.g. a tactile reader with its
        own perception); it must be added before anything creates the skill.

        Raises:
            ValueError: the skill already exists in this run.
        """
        if name in self._skills:
            raise ValueError(f"skill '{name}' already exists in this run")
        self._skills[name] = skill

    def messages(self) -> dict[str, str]:
        """Each created skill's last non-empty ``message``, by skill name."""
        out = {}
        for name, skill in self._skills.items():
            message = getattr(skill, "message", "")
            if isinstance(message, str) and message:
                out[name] = message
        return out

    def existing(self, name: str) -> Any | None:
        """The skill of that name if this run has created it, else None (never creates)."""
        return self._skills.get(name)

    def stop_all(self) -> None:
        """Stop every skill created so far (the runner calls this when a run ends)."""
        for skill in self._skills.values():
            stop = getattr(skill, "stop", None)
            if callable(stop):
                stop()
