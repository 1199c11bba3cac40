"""Decorators that keep time on the backend clock.

py_trees' own :class:`~py_trees.decorators.Timeout` reads ``time.monotonic()``: in the
simulator, where sim time runs faster or slower than the wall, a tree's timeouts must follow
sim time instead. :class:`BackendTimeout` is py_trees' Timeout with the clock swapped.
"""

from __future__ import annotations

from collections.abc import Callable

import py_trees
from py_trees.common import Status

__all__ = ["BackendTimeout"]


class BackendTimeout(py_trees.decorators.Timeout):
    """Fail (and stop the child) when the child is still RUNNING after ``duration`` seconds.

    Args:
        name: the decorator's name.
        child: the decorated behaviour.
        duration: the timeout, seconds on the backend clock.
        now: the backend clock's ``now``; None for trees that are only shown or checked.
    """

    def __init__(self, name: str, child: py_trees.behaviour.Behaviour, duration: float,
                 now: Callable[[], float] | None):
        super().__init__(name=name, child=child, duration=duration)
        self._now = now

    def _clock(self) -> float:
        if self._now is None:
            raise RuntimeError(f"timeout '{self.name}' has no backend clock (built for "
                               "'check'/'show' only)")
        return self._now()

    def initialise(self) -> None:
        """Start the countdown."""
        self.finish_time = self._clock() + self.duration
        self.feedback_message = ""

    def update(self) -> Status:
        """The child's status, or FAILURE once the time is up while it still runs."""
        now = self._clock()
        if self.decorated.status == Status.RUNNING and now > self.finish_time:
            self.feedback_message = f"timed out after {self.duration:g} s"
            self.decorated.stop(Status.INVALID)
            return Status.FAILURE
        if self.decorated.status == Status.RUNNING:
            self.feedback_message = f"{self.finish_time - now:.2f} s left"
        else:
            self.feedback_message = "child finished before the timeout"
        return self.decorated.status
