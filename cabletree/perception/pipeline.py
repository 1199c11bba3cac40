"""The perception entry point: one tactile frame in, one :class:`CableEstimate` out.

Per frame: downsample; colour ratio to the reference frame -> slopes (calibration table), with
the markers' pixels filled from around them; slopes -> depth (free-boundary Poisson) and the
untouched gel's level removed; contact region -> pose, area, quality and width (PCA); markers
-> mean displacement D. Only the marker tracker keeps state between frames.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from cabletree.errors import ConfigError
from cabletree.perception.calibration import Calibration, downsample
from cabletree.perception.contact import (
    ContactParams,
    ContactShape,
    contact_mask,
    measure_contact,
)
from cabletree.perception.depth import PoissonSolver
from cabletree.perception.markers import (
    MarkerParams,
    MarkerTracker,
    marker_mask,
    markers_from_mask,
    scaled_params,
)
from cabletree.types import CableEstimate, TactileFrame

__all__ = ["Observation", "TactilePipeline"]

_DEFAULT_MARKERS = MarkerParams()
_CROSS = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))


@dataclass(frozen=True)
class Observation:
    """Everything one frame gave, for inspection and plots.

    Args:
        estimate: the cable estimate.
        depth_m: indentation depth at the pipeline's scale, metres.
        mask: contact region at the pipeline's scale.
        shape: the contact analysis.
        marker_displacement_px: ``N x 2`` displacement of each reference marker, full-res px.
        markers_found: which reference markers were detected in this frame.
    """

    estimate: CableEstimate
    depth_m: np.ndarray
    mask: np.ndarray
    shape: ContactShape
    marker_displacement_px: np.ndarray
    markers_found: np.ndarray


class TactilePipeline:
    """Tactile perception of one sensor.

    Args:
        calibration: the sensor's calibration (reference frame, slope table, geometry).
        contact: contact-region thresholds (default: :class:`ContactParams`'s).
        markers: marker detection and matching settings; None disables marker tracking
            (``friction_d`` is then 0; markers are still masked out of the shading).
        baseline_quantile: the untouched gel's depth is taken as this quantile of the depth
            map (the imprint covers well under this fraction of the pad).
        fill_px: side of the window whose unmasked pixels fill the slopes under a marker.
        flatten_m: side of the square window of the morphological top-hat that takes the
            untouched gel as depth zero; wider than the widest imprint (the plug housing, a
            7 mm cable at full load). None: use ``baseline_quantile`` instead.
        marker_scale: find the markers at full resolution (1) or on the downsampled image
            (the calibration's scale, default: 4x fewer pixels, and the same friction
            accuracy in the bench).
    """

    def __init__(self, calibration: Calibration, contact: ContactParams | None = None,
                 markers: MarkerParams | None = _DEFAULT_MARKERS, baseline_quantile: float = 0.3,
                 fill_px: int = 7, flatten_m: float | None = 6.5e-3, marker_scale: int = 2):
        self.calibration = calibration
        self.contact_params = contact or ContactParams()
        self.marker_params = markers or MarkerParams()
        self.track_markers = markers is not None
        self.baseline_quantile = baseline_quantile
        self.fill_px = fill_px
        self._flatten = None
        self._pool = 4
        self._pool_kernel = np.ones((self._pool, self._pool), np.uint8)
        if flatten_m:
            k = 2 * round(flatten_m / (calibration.step_m * self._pool) / 2) + 1
            self._flatten = cv2.getStructuringElement(cv2.MORPH_RECT, (k, k))
        h, w = calibration.reference_small.shape[:2]
        self._solver = PoissonSolver(h, w)
        if marker_scale not in (1, calibration.scale):
            raise ValueError(f"marker_scale must be 1 or the calibration's scale "
                             f"{calibration.scale}, got {marker_scale}")
        self.marker_scale = marker_scale
        self._marker_params_at_scale = scaled_params(self.marker_params, marker_scale)
        ref_dots, self._ref_marker_px = self._dots(calibration.reference,
                                                   calibration.reference_small)
        self._tracker: MarkerTracker | None = None
        if self.track_markers:
            ref_pts = self._centroids(ref_dots)
            if len(ref_pts) < 3:
                raise ConfigError(f"the calibration's reference frame shows {len(ref_pts)} "
                                  f"markers; track markers only on a sensor with a marker grid "
                                  f"(markers=None otherwise)")
            self._tracker = MarkerTracker(ref_pts, self.marker_params)

    def _dots(self, image: np.ndarray, small: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Marker mask at the marker scale, and the marker pixels at the depth scale."""
        s = self.calibration.scale
        if self.marker_scale == 1:
            dots = marker_mask(image, self.marker_params)
            return dots, cv2.dilate(downsample(dots, s), _CROSS) > 0
        dots = marker_mask(small, self._marker_params_at_scale)
        return dots, cv2.dilate(dots, _CROSS) > 0

    def _centroids(self, dots: np.ndarray) -> np.ndarray:
        """Marker centroids in full-resolution pixels."""
        pts = markers_from_mask(dots, self._marker_params_at_scale)
        f = self.marker_scale
        return pts * f + (f - 1) / 2.0 if f != 1 else pts

    @property
    def tracker(self) -> MarkerTracker | None:
        """The marker tracker (None when marker tracking is off)."""
        return self._tracker

    def reset(self) -> None:
        """Forget the marker motion history (call after the grip was released)."""
        if self._tracker is not None:
            self._tracker.reset()

    def depth(self, image: np.ndarray) -> np.ndarray:
        """Indentation depth of an image at the pipeline's scale, metres, ~0 off contact.

        Args:
            image: ``H x W x 3`` uint8 tactile image.
        """
        small = downsample(image, self.calibration.scale)
        return self._depth(small, self._dots(image, small)[1])

    def _depth(self, small: np.ndarray, marker_px: np.ndarray) -> np.ndarray:
        cal = self.calibration
        gx, gy = cal.slopes(small)
        # markers hide the shading: take their slopes from the pixels around them
        hidden = self._ref_marker_px | marker_px
        seen = (~hidden).astype(np.float32)
        k = (self.fill_px, self.fill_px)
        weight = cv2.boxFilter(seen, -1, k, normalize=False)
        np.maximum(weight, 1.0, out=weight)
        for g in (gx, gy):
            g *= seen
            filled = cv2.boxFilter(g, -1, k, normalize=False) / weight
            np.copyto(g, filled, where=hidden)
        depth = self._solver.solve(gx, gy, cal.step_m)
        if self._flatten is not None:
            # A small bias of the slopes integrates into a broad step or tilt across the pad
            # (the two sides of a cable that crosses the frame need not meet); the imprint is
            # narrower than the window, so the top-hat keeps it and drops the step.
            depth -= self._gel_level(depth)
            return depth
        sample = depth[::3, ::3].ravel()
        q = int(self.baseline_quantile * (sample.size - 1))
        depth -= np.partition(sample, q)[q]
        return depth

    def _gel_level(self, depth: np.ndarray) -> np.ndarray:
        """Morphological opening of the depth map on a 4x coarser grid (min-pooled first, so
        the level never rises above the fine map's), brought back to full size."""
        h, w = depth.shape
        f = self._pool
        coarse = cv2.erode(depth, self._pool_kernel)[f // 2::f, f // 2::f]
        level = cv2.morphologyEx(coarse, cv2.MORPH_OPEN, self._flatten,
                                 borderType=cv2.BORDER_REPLICATE)
        return cv2.resize(level, (w, h), interpolation=cv2.INTER_LINEAR)

    def observe(self, frame: TactileFrame) -> Observation:
        """Run the pipeline on a frame and keep the intermediate results.

        Args:
            frame: the tactile frame.
        """
        image = frame.image
        g = self.calibration.geometry
        if image.shape != (g.height_px, g.width_px, 3):
            raise ConfigError(f"frame from sensor '{frame.sensor}' is {image.shape}, the "
                              f"calibration is for {g.height_px}x{g.width_px}x3")
        small = downsample(image, self.calibration.scale)
        dots, marker_px = self._dots(image, small)
        depth = self._depth(small, marker_px)
        mask = contact_mask(depth, self.contact_params)
        shape = measure_contact(depth, self.calibration.step_m, self.contact_params, mask)
        d_m = 0.0
        if self._tracker is not None:
            disp = self._tracker.update(self._centroids(dots))
            d_m = float(np.hypot(*disp.mean(axis=0))) * g.m_per_px
            found = self._tracker.found.copy()
        else:
            disp = np.zeros((0, 2))
            found = np.zeros(0, dtype=bool)
        quality = 1.0 if shape.valid and shape.area_m2 >= self.contact_params.quality_area_m2 \
            else 0.0
        est = CableEstimate(y=shape.y, theta=shape.theta, contact_area=shape.area_m2,
                            quality=quality, width=shape.width_m, friction_d=d_m,
                            valid=shape.valid, stamp_s=frame.stamp_s,
                            depth=shape.mean_depth_m, radius=shape.radius_m)
        return Observation(est, depth, mask, shape, disp, found)

    def estimate(self, frame: TactileFrame) -> CableEstimate:
        """The cable estimate of one frame.

        Args:
            frame: the tactile frame.

        Returns:
            The estimate; ``valid`` is False when no contact was found.
        """
        return self.observe(frame).estimate
