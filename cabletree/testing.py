"""Test helpers and pytest fixtures for testing behaviours, skills and trees.

Enable the fixtures with ``pytest_plugins = ["cabletree.testing"]`` in your top-level
``conftest.py``. Then::

    def test_my_tree(load_tree, sim_context):
        root = load_tree('''
            cabletree: 1
            trees:
              t: {behaviour: GraspCable, params: {gripper: moving}}
        ''', context=sim_context)
        assert run_tree(root, sim_context, max_time_s=5).status == "success"

Fixtures:

- ``cabletree_seed`` (0) and ``cabletree_cable`` (the ``headphone`` preset): override them in
  your own conftest or test module to change the episode.
- ``sim_backend``: the PyBullet backend with that cable and seed, closed after the test
  (the test is skipped when the simulator backend is not available).
- ``sim_context``: a :class:`~cabletree.skills.context.RobotContext` on ``sim_backend``.
- ``kinematic_backend`` / ``kinematic_context``: :class:`KinematicBackend`, a physics-free
  implementation of the backend contract (arm integrates velocity commands, grippers close
  onto a held object) for fast tests of tree logic.
- ``load_tree``: build a tree from YAML text or a file.

:func:`run_skill` steps one skill at the control rate until it ends or a time budget runs out.

The blackboard is cleared before and after every test that uses ``load_tree``.
"""

from __future__ import annotations

import math
import textwrap
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path

import numpy as np
import py_trees
import pytest
from scipy.spatial.transform import Rotation

from cabletree.backends.base import (
    Arm,
    Backend,
    Clock,
    Gripper,
    Rate,
    SafetyLimits,
    TactileSensor,
)
from cabletree.cables import CableSpec, load_cable
from cabletree.errors import BackendError
from cabletree.skills.context import RobotContext, RunConfig, SkillStatus
from cabletree.types import Pose, SensorGeometry, TactileFrame

__all__ = [
    "KinematicBackend",
    "cabletree_cable",
    "cabletree_seed",
    "kinematic_backend",
    "kinematic_context",
    "load_tree",
    "run_skill",
    "sim_backend",
    "sim_context",
]


# ----------------------------------------------------------------------------- kinematic robot


class _KinematicClock(Clock):
    def __init__(self, backend: KinematicBackend):
        self._backend = backend
        self.t = 0.0

    def now(self) -> float:
        return self.t

    def sleep_until(self, t: float) -> None:
        while self.t < t - 1e-12:
            dt = min(self._backend.dt_s, t - self.t)
            self._backend._advance(dt)
            self.t += dt


class _KinematicArm(Arm):
    def __init__(self, backend: KinematicBackend):
        super().__init__(backend.limits.arm, lambda: backend.clock.now())
        self._backend = backend
        self.pose = backend.start_pose
        self.twist = np.zeros(6)
        self.until_s = -math.inf
        self.force_n = np.zeros(3)
        """The force on the tool the arm reports, N (a test sets it; nothing touches)."""

    def _read_tcp_pose(self) -> Pose:
        return self.pose

    def _read_tcp_force(self) -> np.ndarray:
        return np.asarray(self.force_n, float).copy()

    def _read_tcp_velocity(self) -> np.ndarray:
        return self.twist.copy()

    def _send_tcp_velocity(self, twist: np.ndarray, accel_m_s2: float, duration_s: float) -> None:
        self.twist = np.asarray(twist, float).copy()
        self.until_s = self._backend.clock.now() + duration_s

    def _send_move(self, pose: Pose, speed_m_s: float, accel_m_s2: float) -> None:
        distance = float(np.linalg.norm(pose.position - self.pose.position))
        self._backend.clock.sleep(distance / speed_m_s)
        self.pose, self.twist = pose, np.zeros(6)

    def _send_stop(self) -> None:
        self.twist = np.zeros(6)
        self.until_s = -math.inf

    def advance(self, dt: float) -> None:
        if self._backend.clock.now() >= self.until_s:
            self.twist = np.zeros(6)
        p = self.pose.to_array()
        p[:3] += self.twist[:3] * dt
        if np.any(self.twist[3:]):
            p[3:] = (Rotation.from_rotvec(self.twist[3:] * dt)
                     * Rotation.from_rotvec(p[3:])).as_rotvec()
        self.pose = Pose.from_array(p)


class _KinematicGripper(Gripper):
    def __init__(self, backend: KinematicBackend, name: str, object_width_m: float):
        limits = (backend.limits.moving_gripper if name == "moving"
                  else backend.limits.fixed_gripper)
        super().__init__(limits, name)
        self.object_width_m = object_width_m
        self.speed_m_s = backend.finger_speed_m_s
        self.width_m = limits.max_width_m
        self.target_m = self.width_m
        self.current = 0.0

    def _send_width(self, width_m: float, current_ma: float) -> None:
        self.target_m, self.current = width_m, current_ma

    def _read_width(self) -> float:
        return self.width_m

    def _read_current_ma(self) -> float:
        pressing = self.width_m <= self.object_width_m + 1e-9 and self.target_m < self.width_m
        return self.current if pressing else 0.0

    def advance(self, dt: float) -> None:
        # The fingers stop on the object: the target below its width only presses harder.
        goal = max(self.target_m, self.object_width_m) if self.width_m >= self.object_width_m \
            else self.target_m
        step = float(np.clip(goal - self.width_m, -self.speed_m_s * dt, self.speed_m_s * dt))
        self.width_m += step


class _FlatSensor(TactileSensor):
    def __init__(self, backend: KinematicBackend, name: str):
        super().__init__(name, SensorGeometry())
        self._backend = backend
        g = self.geometry
        self._image = np.full((g.height_px, g.width_px, 3), 128, np.uint8)

    def read(self) -> TactileFrame:
        t = self._backend.clock.now()
        return TactileFrame(self._image, t, int(t * 30), self.name)

    def reference(self) -> TactileFrame:
        return TactileFrame(self._image, 0.0, 0, self.name)


_START_POSE = Pose(0.04, 0.0, 0.30)
_JACK_POSE = Pose(0.30, 0.15, 0.10)


class KinematicBackend(Backend):
    """A physics-free robot that honours the backend contract (for fast tree tests).

    The arm integrates TCP velocity commands; each gripper's fingers move at
    ``finger_speed_m_s`` toward their target and stop on an object of ``object_width_m``
    (the cable) when one is in the grip; sensors return a flat grey frame. It has the
    landmarks ``fixed_gripper`` and ``jack`` and no ground truth.

    Args:
        cable: the cable in the grippers (its diameter is the held object's width).
        start_pose: the TCP's initial pose.
        jack_pose: where the jack landmark is.
        dt_s: integration step.
        finger_speed_m_s: finger closing speed.
        holding: which grippers have the cable between their fingers.
    """

    name = "kinematic"

    def __init__(self, cable: CableSpec | None = None,
                 start_pose: Pose = _START_POSE,
                 jack_pose: Pose = _JACK_POSE, dt_s: float = 1e-3,
                 finger_speed_m_s: float = 0.2,
                 holding: tuple[str, ...] = ("moving", "fixed")):
        super().__init__(SafetyLimits())
        self.cable = cable or load_cable("headphone")
        self.start_pose, self.jack_pose = start_pose, jack_pose
        self.dt_s, self.finger_speed_m_s = dt_s, finger_speed_m_s
        self._clock = _KinematicClock(self)
        self._arm = _KinematicArm(self)
        width = self.cable.diameter_m
        self._moving = _KinematicGripper(self, "moving", width if "moving" in holding else 0.0)
        self._fixed = _KinematicGripper(self, "fixed", width if "fixed" in holding else 0.0)
        self._sensors = {n: _FlatSensor(self, n) for n in ("moving", "fixed")}
        self.closed = False

    @property
    def arm(self) -> Arm:
        return self._arm

    @property
    def moving_gripper(self) -> Gripper:
        return self._moving

    @property
    def fixed_gripper(self) -> Gripper:
        return self._fixed

    @property
    def sensors(self) -> Mapping[str, TactileSensor]:
        return self._sensors

    @property
    def clock(self) -> Clock:
        return self._clock

    def landmarks(self) -> Mapping[str, Pose]:
        return {"fixed_gripper": Pose(0.0, 0.0, 0.30), "jack": self.jack_pose}

    def _advance(self, dt: float) -> None:
        self._arm.advance(dt)
        self._moving.advance(dt)
        self._fixed.advance(dt)

    def reset(self, seed: int) -> None:
        self._arm.restart()
        self._clock.t = 0.0
        self._arm.pose = self.start_pose

    def close(self) -> None:
        self.closed = True


def run_skill(backend: Backend, skill, max_s: float, rate_hz: float = 125.0,
              on_step: Callable[[], None] | None = None) -> SkillStatus:
    """Step ``skill`` once per control cycle until it ends or ``max_s`` of backend time pass.

    Args:
        backend: the robot whose clock paces the cycles.
        skill: anything with ``step() -> SkillStatus``.
        max_s: time budget on the backend clock, seconds.
        rate_hz: control rate.
        on_step: called after every step (e.g. to record the skill's phase).

    Returns:
        The last status: RUNNING if the budget ran out.
    """
    rate = Rate(backend.clock, rate_hz)
    t0 = backend.clock.now()
    status = SkillStatus.RUNNING
    while backend.clock.now() - t0 < max_s:
        status = skill.step()
        if on_step is not None:
            on_step()
        if status != SkillStatus.RUNNING:
            return status
        rate.sleep()
    return status


# ----------------------------------------------------------------------------- fixtures


@pytest.fixture
def cabletree_seed() -> int:
    """The episode seed (override to change it)."""
    return 0


@pytest.fixture
def cabletree_cable() -> CableSpec:
    """The cable of the episode (override to change it)."""
    return load_cable("headphone")


@pytest.fixture
def sim_backend(cabletree_cable: CableSpec, cabletree_seed: int) -> Iterator[Backend]:
    """The PyBullet backend with the cable and seed; skipped if the sim is not available."""
    from cabletree.backends.factory import open_backend

    try:
        backend = open_backend("sim", cable=cabletree_cable, seed=cabletree_seed)
    except BackendError as exc:
        pytest.skip(f"sim backend not available: {exc}")
    with backend:
        yield backend


@pytest.fixture
def sim_context(sim_backend: Backend, cabletree_cable: CableSpec,
                cabletree_seed: int) -> RobotContext:
    """A robot context on the sim backend."""
    return RobotContext(sim_backend, RunConfig(cable=cabletree_cable, seed=cabletree_seed))


@pytest.fixture
def kinematic_backend(cabletree_cable: CableSpec) -> Iterator[KinematicBackend]:
    """A :class:`KinematicBackend` holding the cable."""
    with KinematicBackend(cabletree_cable) as backend:
        yield backend


@pytest.fixture
def kinematic_context(kinematic_backend: KinematicBackend, cabletree_cable: CableSpec,
                      cabletree_seed: int) -> RobotContext:
    """A robot context on the kinematic backend."""
    return RobotContext(kinematic_backend, RunConfig(cable=cabletree_cable, seed=cabletree_seed))


@pytest.fixture
def load_tree(tmp_path: Path) -> Iterator[Callable[..., py_trees.behaviour.Behaviour]]:
    """``load_tree(text_or_path, context=None, name=None, files=None)`` -> built tree.

    ``text_or_path`` is YAML text (written to ``tree.yaml`` in a temporary directory) or a
    path. ``files`` maps further file names to YAML text written next to it (for imports).
    """
    from cabletree.trees import load_trees

    def load(text_or_path: str | Path, context: RobotContext | None = None,
             name: str | None = None,
             files: Mapping[str, str] | None = None) -> py_trees.behaviour.Behaviour:
        for rel, text in (files or {}).items():
            target = tmp_path / rel
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_text(textwrap.dedent(text), encoding="utf-8")
        if isinstance(text_or_path, Path) or "\n" not in str(text_or_path):
            path = Path(text_or_path)
        else:
            path = tmp_path / "tree.yaml"
            path.write_text(textwrap.dedent(str(text_or_path)), encoding="utf-8")
        return load_trees(path).build(context, name)

    py_trees.blackboard.Blackboard.clear()
    yield load
    py_trees.blackboard.Blackboard.clear()

from cabletree.conformance import (  # noqa: E402  (the conformance kits, for plugin authors)
    ArmConformance,
    BackendConformance,
    ClockConformance,
    GripperConformance,
    TactileSensorConformance,
    Tolerances,
    check_backend,
)

__all__ += [
    "ArmConformance",
    "BackendConformance",
    "ClockConformance",
    "GripperConformance",
    "TactileSensorConformance",
    "Tolerances",
    "check_backend",
]
