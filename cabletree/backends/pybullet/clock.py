"""The simulation clock: time is the number of physics steps taken since the reset."""

from __future__ import annotations

import math

from cabletree.backends.base import Clock
from cabletree.backends.pybullet.world import World

__all__ = ["SimClock"]


class SimClock(Clock):
    """Sim time on a :class:`World`; :meth:`sleep_until` advances the physics.

    Control loops tick on this clock at their own rates (arm 125 Hz, gripper 60 Hz, tactile
    30 Hz); the physics runs in steps of ``world.dt`` (1 ms by default) in between.

    Args:
        world: the world whose steps are counted.
    """

    def __init__(self, world: World):
        self.world = world
        self._epoch_steps = world.steps

    def reset(self) -> None:
        """Make the present instant time 0 (a new episode)."""
        self._epoch_steps = self.world.steps

    def now(self) -> float:
        """Seconds of sim time since the last reset (a whole number of physics steps)."""
        return (self.world.steps - self._epoch_steps) * self.world.dt

    def sleep_until(self, t: float) -> None:
        """Step the physics until ``now() >= t`` (no step if ``t`` has passed)."""
        n = math.ceil((t - self.now()) / self.world.dt - 1e-6)
        if n > 0:
            self.world.step(n)
