"""Feeling the plug: the contact width rising above the cable's own width.

While the gripper slides along the cable the imprint keeps the cable's width; when the plug's
housing (thicker than the cable) reaches the pad centre the median width over the imprint jumps.
The detector learns the cable's baseline width from the first frames, follows it slowly while
nothing is detected (the width changes a little with the grip force), and reports the plug once
the width stays above the baseline by both a ratio and a margin for a few frames in a row.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from cabletree.types import CableEstimate

__all__ = ["PlugDetector", "PlugParams"]


@dataclass(frozen=True)
class PlugParams:
    """Plug detection thresholds.

    Args:
        ratio: the width must exceed the baseline times this ...
        margin_m: ... and the baseline plus this.
        baseline_frames: valid frames that set the initial baseline (their median).
        confirm_frames: consecutive wide frames needed (one noisy frame is not a plug).
        follow: weight of a new narrow frame in the running baseline.
    """

    ratio: float = 1.35
    margin_m: float = 0.5e-3
    baseline_frames: int = 8
    confirm_frames: int = 2
    follow: float = 0.05


class PlugDetector:
    """A stateful plug detector over a stream of :class:`CableEstimate`.

    Args:
        params: thresholds.
    """

    def __init__(self, params: PlugParams = PlugParams()):
        self.params = params
        self.reset()

    def reset(self) -> None:
        """Start over: forget the baseline and any detection."""
        self._first: deque[float] = deque(maxlen=self.params.baseline_frames)
        self.baseline_width_m: float | None = None
        self._run = 0
        self.detected = False

    def threshold_m(self) -> float:
        """Width above which a frame counts as wide (inf before the baseline is known)."""
        if self.baseline_width_m is None:
            return float("inf")
        b = self.baseline_width_m
        return max(self.params.ratio * b, b + self.params.margin_m)

    def update(self, estimate: CableEstimate) -> bool:
        """Feed one estimate.

        Args:
            estimate: the newest frame's estimate; invalid ones are skipped.

        Returns:
            True once the plug has been felt (and from then on, until :meth:`reset`).
        """
        if self.detected or not estimate.valid or estimate.quality <= 0.0:
            return self.detected
        w = float(estimate.width)
        if self.baseline_width_m is None:
            self._first.append(w)
            if len(self._first) == self.params.baseline_frames:
                self.baseline_width_m = float(np.median(self._first))
            return False
        if w > self.threshold_m():
            self._run += 1
            if self._run >= self.params.confirm_frames:
                self.detected = True
        else:
            self._run = 0
            f = self.params.follow
            self.baseline_width_m = (1.0 - f) * self.baseline_width_m + f * w
        return self.detected
