"""The "cable about to fall" condition that triggers an emergency regrasp.

The paper regrasps "if it feels it is going to lose control of the cable". Here that is: the
estimated cable offset |y| or angle |theta| is near the limit beyond which the cable slips off
the pad, or the tactile imprint has been lost (quality S = 0 or no valid estimate) for a few
consecutive frames. The default limits follow the pad: the moving pad is 15.2 mm across
(sensor Y, docs/frames.md), so a cable centre 5 mm off centre has about 2.6 mm of pad left
beyond it, less the cable's radius; 0.5 rad (29 deg) is where the imprint starts to leave the
20.3 mm long pad over its length. One frame beyond a limit is treated as a perception
outlier, two in a row as real; one frame without a good imprint as noise, three in a row
(0.1 s at 30 Hz) as lost.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from cabletree.types import CableEstimate

__all__ = ["FallCheck", "FallLimits"]


@dataclass(frozen=True)
class FallLimits:
    """Thresholds of the about-to-fall condition.

    Args:
        max_abs_y_m: |y| at or beyond this means about to fall, metres.
        max_abs_theta_rad: |theta| at or beyond this means about to fall, radians.
        lost_frames: consecutive frames without a good imprint (invalid or S = 0) that count
            as lost contact.
        confirm_frames: consecutive valid frames beyond the |y| or |theta| limit needed.
    """

    max_abs_y_m: float = 0.005
    max_abs_theta_rad: float = 0.5
    lost_frames: int = 3
    confirm_frames: int = 2

    def __post_init__(self) -> None:
        if not (math.isfinite(self.max_abs_y_m) and self.max_abs_y_m > 0):
            raise ValueError(f"FallLimits.max_abs_y_m must be > 0, got {self.max_abs_y_m}")
        if not 0 < self.max_abs_theta_rad <= math.pi / 2:
            raise ValueError(
                f"FallLimits.max_abs_theta_rad must be in (0, pi/2], got {self.max_abs_theta_rad}")
        if self.lost_frames < 1 or self.confirm_frames < 1:
            raise ValueError(f"FallLimits.lost_frames and confirm_frames must be >= 1, got "
                             f"{self.lost_frames}, {self.confirm_frames}")


class FallCheck:
    """Stateful about-to-fall check, fed one estimate per new tactile frame.

    Args:
        limits: the thresholds.
    """

    def __init__(self, limits: FallLimits | None = None):
        self.limits = limits or FallLimits()
        self.reset()

    def reset(self) -> None:
        """New grasp: no bad frames counted, no reason."""
        self.bad_frames = 0
        self.edge_frames = 0
        self.reason = ""

    def update(self, estimate: CableEstimate) -> bool:
        """Whether the cable is about to fall after this estimate; :attr:`reason` says why.

        Args:
            estimate: the latest perception estimate of the moving sensor.

        Returns:
            True when |y| or |theta| has been at its limit for ``confirm_frames`` valid
            frames in a row, or the imprint has been lost for ``lost_frames`` frames in a row.
        """
        lim = self.limits
        good = estimate.valid and estimate.quality >= 0.5
        self.bad_frames = 0 if good else self.bad_frames + 1
        if self.bad_frames >= lim.lost_frames:
            self.reason = f"imprint lost for {self.bad_frames} frames"
            return True
        edge = ""
        if estimate.valid and abs(estimate.y) >= lim.max_abs_y_m:
            edge = f"|y| = {abs(estimate.y) * 1e3:.1f} mm >= {lim.max_abs_y_m * 1e3:.1f} mm"
        elif estimate.valid and abs(estimate.theta) >= lim.max_abs_theta_rad:
            edge = (f"|theta| = {math.degrees(abs(estimate.theta)):.0f} deg >= "
                    f"{math.degrees(lim.max_abs_theta_rad):.0f} deg")
        if estimate.valid:  # an invalid frame neither confirms nor clears an edge reading
            self.edge_frames = self.edge_frames + 1 if edge else 0
        if edge and self.edge_frames >= lim.confirm_frames:
            self.reason = edge
            return True
        self.reason = ""
        return False
