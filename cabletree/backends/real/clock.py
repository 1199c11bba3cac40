"""Wall-clock time for the hardware backend (the backend's Clock on a real robot)."""

from __future__ import annotations

import time
from collections.abc import Callable

from cabletree.backends.base import Clock, Rate

__all__ = ["WallClock"]


class WallClock(Clock):
    """``time.monotonic`` with an epoch at the last reset, and a rate keeper.

    Args:
        sleep: the sleep function (injectable for tests of callers; defaults to ``time.sleep``).
    """

    KEEPALIVE_PERIOD_S = 0.02
    """Longest sleep between two keep-alive calls."""

    def __init__(self, sleep: Callable[[float], None] = time.sleep):
        self._sleep = sleep
        self._epoch = time.monotonic()
        self.keepalive: Callable[[], None] | None = None
        """Called while waiting (at least every :attr:`KEEPALIVE_PERIOD_S`): the hardware
        backend checks the arm and kicks its watchdog here, so a loop that waits on this clock
        keeps the robot alive and a stalled loop lets the watchdog stop it."""

    def reset(self) -> None:
        """Start a new epoch: ``now()`` reads 0 right after."""
        self._epoch = time.monotonic()

    def now(self) -> float:
        """Seconds since the last reset."""
        return time.monotonic() - self._epoch

    def sleep_until(self, t: float) -> None:
        """Sleep until ``now() >= t``; returns at once if ``t`` has passed."""
        if self.keepalive is not None:
            self.keepalive()
        remaining = t - self.now()
        # sleep() may return a little early; loop so the deadline is kept.
        while remaining > 0:
            self._sleep(min(remaining, self.KEEPALIVE_PERIOD_S))
            if self.keepalive is not None:
                self.keepalive()
            remaining = t - self.now()

    def rate(self, rate_hz: float) -> Rate:
        """A rate keeper for a loop at ``rate_hz`` on this clock."""
        return Rate(self, rate_hz)
