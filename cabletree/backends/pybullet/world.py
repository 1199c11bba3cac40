"""The PyBullet client, the physics settings and the per-step loop.

One :class:`World` owns one PyBullet client. Parts of the scene that need work every physics
step (the rope's bending springs, the gripper servos, the arm's acceleration ramp) register a
callback with :meth:`World.add_pre_step`; :meth:`World.step` runs them and then
``stepSimulation``. Everything else (contact queries, ground truth) is read only when asked.
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Callable
from dataclasses import dataclass

import pybullet as p

from cabletree.errors import BackendError, ConfigError

__all__ = ["MAX_TIME_STEP_S", "PhysicsOptions", "World", "gui_available"]

MAX_TIME_STEP_S = 0.01
"""The longest physics step accepted, ten times the default (the measured rope frontier in
docs/concepts/simulator.md stops at 2 ms)."""


@dataclass(frozen=True)
class PhysicsOptions:
    """Solver settings (1 ms steps: docs/concepts/simulator.md; the reduced-coordinate rope needs
    few iterations because only contacts are solved iteratively).

    Friction is PyBullet's cone (isotropic Coulomb) model, its default, set explicitly here
    because the following depends on it: a cable that already slides along the pad also slips
    across it under any sideways force, as a real one does. The pyramid approximation clamps
    the two directions separately: measured with 0.09 mu * N sideways while sliding at
    25 mm/s, the cable drifted 0.35 mm in 3 s with the pyramid and 6.2 mm with the cone
    (Coulomb: 6.7 mm); at rest both hold.

    Args:
        time_step_s: physics step.
        solver_iterations: constraint solver iterations per step. Measured on the bench:
            15 instead of 20 runs the scripted following episode 10-20 % faster, but
            ``bench all`` then loses one open-loop-with-regrasps, one P and one insertion
            trial (the grip holds with a little less normal force), so the default is 20.
        gravity_m_s2: gravity along -z.

    Raises:
        ConfigError: a step outside (0, :data:`MAX_TIME_STEP_S`], fewer than one
            iteration, or a negative gravity.
    """

    time_step_s: float = 1e-3
    solver_iterations: int = 20
    gravity_m_s2: float = 9.81

    def __post_init__(self) -> None:
        # a step <= 0 never advances the sim clock (a run would hang), and PyBullet takes
        # a non-positive iteration count without complaint
        if not (0.0 < self.time_step_s <= MAX_TIME_STEP_S):
            raise ConfigError(f"physics time step must be in (0, {MAX_TIME_STEP_S}] s, got "
                              f"{self.time_step_s}", field="time_step_s")
        if isinstance(self.solver_iterations, bool) or not isinstance(
                self.solver_iterations, int) or self.solver_iterations < 1:
            raise ConfigError(f"solver iterations must be an integer >= 1, got "
                              f"{self.solver_iterations!r}", field="solver_iterations")
        if not (self.gravity_m_s2 >= 0.0):
            raise ConfigError(f"gravity must be >= 0 m/s^2, got {self.gravity_m_s2}",
                              field="gravity_m_s2")


def gui_available() -> bool:
    """Whether a display exists for the PyBullet GUI (``$DISPLAY`` set, or not on X11)."""
    if sys.platform.startswith("linux"):
        return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    return True


class World:
    """A PyBullet client with the cabletree physics settings.

    Args:
        options: solver settings.
        gui: open the PyBullet GUI if a display exists (DIRECT otherwise, with a note on
            stderr).
    """

    def __init__(self, options: PhysicsOptions = PhysicsOptions(), gui: bool = False):
        self.options = options
        self.gui = bool(gui and gui_available())
        if gui and not self.gui:
            print("cabletree: no display ($DISPLAY unset): running PyBullet without a GUI",
                  file=sys.stderr)
        try:
            self.client = p.connect(p.GUI if self.gui else p.DIRECT)
        except p.error as exc:  # e.g. the GUI could not open
            raise BackendError(f"cannot start PyBullet ({exc})") from None
        if self.client < 0:
            raise BackendError("cannot start PyBullet: connect() returned no client")
        self._pre_step: list[Callable[[], None]] = []
        self.steps = 0
        self.configure()

    def configure(self) -> None:
        """Apply the physics settings (again after a reset)."""
        c = self.client
        o = self.options
        p.setGravity(0, 0, -o.gravity_m_s2, physicsClientId=c)
        p.setPhysicsEngineParameter(fixedTimeStep=o.time_step_s,
                                    numSolverIterations=o.solver_iterations,
                                    numSubSteps=0, deterministicOverlappingPairs=1,
                                    enableConeFriction=1, physicsClientId=c)
        if self.gui:
            p.configureDebugVisualizer(p.COV_ENABLE_GUI, 0, physicsClientId=c)
            p.resetDebugVisualizerCamera(0.7, 30, -25, [0.2, 0, 0.2], physicsClientId=c)

    @property
    def dt(self) -> float:
        """The physics step, seconds."""
        return self.options.time_step_s

    def add_pre_step(self, fn: Callable[[], None]) -> None:
        """Run ``fn`` before every physics step (in registration order)."""
        self._pre_step.append(fn)

    def step(self, n: int = 1) -> None:
        """Advance the physics by ``n`` steps."""
        hooks = self._pre_step
        c = self.client
        for _ in range(n):
            for fn in hooks:
                fn()
            p.stepSimulation(physicsClientId=c)
            self.steps += 1  # hooks read the clock: keep it exact within a multi-step call

    def close(self) -> None:
        """Disconnect; safe to call twice."""
        if self.client is not None and self.client >= 0:
            with contextlib.suppress(p.error):
                p.disconnect(physicsClientId=self.client)
            self.client = -1
