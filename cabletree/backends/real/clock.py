"""Wall-clock time for the hardware backend (DESIGN §4: the backend's Clock on a real robot)."""

from __future__ import annotations

import time

from cabletree.backends.base import Clock, Rate

__all__ = ["WallClock"]


class WallClock(Clock):
    """``time.monotonic`` with an epoch at the last reset, and a rate keeper.

    Args:
        sleep: the sleep function (injectable for tests of callers; defaults to ``time.sleep``).
    """

    def __init__(self, sleep=time.sleep):
        self._sleep = sleep
        self._epoch = time.monotonic()

    def reset(self) -> None:
        """Start a new epoch: ``now()`` reads 0 right after."""
        self._epoch = time.monotonic()

    def now(self) -> float:
        """Seconds since the last reset."""
        return time.monotonic() - self._epoch

    def sleep_until(self, t: float) -> None:
        """Sleep until ``now() >= t``; returns at once if ``t`` has passed."""
        remaining = t - self.now()
        # sleep() may return a little early; loop so the deadline is kept.
        while remaining > 0:
            self._sleep(remaining)
            remaining = t - self.now()

    def rate(self, rate_hz: float) -> Rate:
        """A rate keeper for a loop at ``rate_hz`` on this clock."""
        return Rate(self, rate_hz)
