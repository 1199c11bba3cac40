"""Feeling the plug: the imprint of something thicker than the cable.

While the gripper slides along the cable the imprint keeps the cable's shape; when the plug's
housing (thicker than the cable) reaches the pad centre the imprint changes. Its width alone
also grows with the grip force (a cylinder of radius r pressed a depth d leaves a strip of
width ``2 sqrt(2 r d)``), so the detector watches the imprint's radius of curvature across its
axis (:attr:`CableEstimate.radius`), which is the pressed body's radius whatever the force.
It learns the cable's baseline from the first good frames, follows it slowly while nothing is
detected, and reports the plug once the radius stays above the baseline by both a ratio and a
margin for a few frames in a row.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from cabletree.types import CableEstimate

__all__ = ["PlugDetector", "PlugParams", "imprint_radius"]


def imprint_radius(estimate: CableEstimate) -> float:
    """Radius of the pressed body seen in an estimate, metres (0 if unknown).

    The fitted profile curvature when perception measured it, else ``width**2 / (8 depth)``
    (a parabolic profile; biased upward at light loads by the rim's blur).
    """
    if not estimate.valid:
        return 0.0
    if estimate.radius > 0.0:
        return estimate.radius
    if estimate.depth <= 0.0:
        return 0.0
    return estimate.width ** 2 / (8.0 * estimate.depth)


@dataclass(frozen=True)
class PlugParams:
    """Plug detection thresholds.

    Args:
        ratio: the imprint radius must exceed the baseline times this ...
        margin_m: ... and the baseline plus this. The defaults suit a 3.5 mm plug's housing
            (6 mm) on a 2.2 mm cable: over 0.3-3 N the simulated cable reads 0.86-1.5 mm,
            the housing 2.7-7 mm.
        width_ratio: ... and the width must exceed the cable's running width times this. At
            the same load the housing's imprint is 1.3-1.7 times wider than the cable's; a
            light grip flattens the cable's shallow profile (its fitted radius grows) while its
            imprint gets narrower, so the two tests do not fail together.
        baseline_frames: good frames that set the initial baselines (their median).
        confirm_frames: consecutive frames above the thresholds needed (one noisy frame is
            not a plug).
        follow: weight of a new frame below the thresholds in the running baselines.
    """

    ratio: float = 1.6
    margin_m: float = 0.8e-3
    width_ratio: float = 1.15
    baseline_frames: int = 8
    confirm_frames: int = 2
    follow: float = 0.05


class PlugDetector:
    """A stateful plug detector over a stream of :class:`CableEstimate`.

    Args:
        params: thresholds (default: :class:`PlugParams`'s).
    """

    def __init__(self, params: PlugParams | None = None):
        self.params = params or PlugParams()
        self.reset()

    def reset(self) -> None:
        """Start over: forget the baselines and any detection."""
        self._first: deque[tuple[float, float]] = deque(maxlen=self.params.baseline_frames)
        self.baseline_m: float | None = None
        self.baseline_width_m: float | None = None
        self._run = 0
        self.detected = False

    def threshold_m(self) -> float:
        """Imprint radius above which a frame counts (inf before the baseline is known)."""
        if self.baseline_m is None:
            return float("inf")
        b = self.baseline_m
        return max(self.params.ratio * b, b + self.params.margin_m)

    def width_threshold_m(self) -> float:
        """Width above which a frame counts (inf before the baseline is known)."""
        if self.baseline_width_m is None:
            return float("inf")
        return self.params.width_ratio * self.baseline_width_m

    def update(self, estimate: CableEstimate) -> bool:
        """Feed one estimate.

        Args:
            estimate: the newest frame's estimate; invalid or poor-quality ones are skipped.

        Returns:
            True once the plug has been felt (and from then on, until :meth:`reset`).
        """
        if self.detected or not estimate.valid or estimate.quality <= 0.0:
            return self.detected
        r = imprint_radius(estimate)
        w = float(estimate.width)
        if r <= 0.0 or w <= 0.0:
            self._run = 0  # nothing measurable at the pad centre breaks a run of wide frames
            return False
        if self.baseline_m is None or self.baseline_width_m is None:
            self._first.append((r, w))
            if len(self._first) == self.params.baseline_frames:
                self.baseline_m, self.baseline_width_m = (
                    float(v) for v in np.median(np.asarray(self._first), axis=0))
            return False
        if r > self.threshold_m() and w > self.width_threshold_m():
            self._run += 1
            if self._run >= self.params.confirm_frames:
                self.detected = True
        else:
            self._run = 0
            f = self.params.follow
            self.baseline_m = (1.0 - f) * self.baseline_m + f * r
            self.baseline_width_m = (1.0 - f) * self.baseline_width_m + f * w
        return self.detected
