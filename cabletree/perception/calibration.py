"""Colour -> slope calibration from ball presses, saved to and loaded from a file.

The procedure a user runs on a real sensor: record the no-contact frame, press a ball of known
radius into the gel at several places and depths, and call :func:`calibrate`. Every press gives
pixels of known slope (the sphere's, inside the contact circle) and known flat pixels (well
outside it); each pixel's colour ratio to the no-contact frame (log, per channel) is binned
into a 3-D table whose cells hold the mean slope of the pixels that fell into them. Empty cells
take the nearest filled cell. Where a press's position or depth is unknown (NaN) it is
measured from the image: the outer contour of the changed region gives the centre and the
contact radius, and the contact radius and ball radius give the depth.

The table works on images downsampled by ``scale`` (area averaging halves the pixel noise
per factor of 2 and makes the rest of the pipeline 4x cheaper per factor of 2).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from scipy import ndimage

from cabletree.errors import ConfigError
from cabletree.perception.markers import MarkerParams, marker_mask
from cabletree.types import BallPress, SensorGeometry

__all__ = ["Calibration", "calibrate", "downsample", "estimate_press", "marker_pixels",
           "press_slopes"]

_FORMAT = "cabletree-tactile-calibration-1"


def downsample(image: np.ndarray, scale: int) -> np.ndarray:
    """Area-average an image by an integer factor (a no-op for 1)."""
    if scale == 1:
        return image
    h, w = image.shape[:2]
    return cv2.resize(image, (w // scale, h // scale), interpolation=cv2.INTER_AREA)


@dataclass
class Calibration:
    """A sensor's no-contact frame and colour -> slope table.

    A pixel's colour is compared with the no-contact frame channel by channel as a log ratio
    (the lights' fall-off and the vignetting multiply the shading, so the ratio does not depend
    on where on the pad the pixel is); the three log ratios pick a cell of the table.

    Args:
        reference: ``H x W x 3`` uint8 no-contact frame at full resolution.
        table: ``bins**3 x 2`` float32 slopes ``(d depth/dx, d depth/dy)`` per colour cell.
        bins: cells per colour channel.
        log_range: log ratios in ``[-log_range, log_range]`` are binned; larger ones are
            clipped into the end cells.
        scale: downsampling factor the table works at.
        geometry: the sensor's image size and pixel scale.
    """

    reference: np.ndarray
    table: np.ndarray
    bins: int = 40
    log_range: float = 1.2
    scale: int = 2
    geometry: SensorGeometry = field(default_factory=SensorGeometry)

    def __post_init__(self) -> None:
        g = self.geometry
        if self.reference.shape != (g.height_px, g.width_px, 3):
            raise ValueError(f"reference must be {g.height_px}x{g.width_px}x3, "
                             f"got {self.reference.shape}")
        self.table = np.ascontiguousarray(self.table, dtype=np.float32)
        self._gx = np.ascontiguousarray(self.table[:, 0])
        self._gy = np.ascontiguousarray(self.table[:, 1])
        # cell = floor((log(value / reference) + log_range) * bins / (2 log_range)), split
        # into a per-value table (cv2.LUT) minus a per-pixel reference term
        k = self.bins / (2.0 * self.log_range)
        self._log_of_value = (np.log(np.arange(256) + 0.5) * k).astype(np.float32)
        self.reference_small = downsample(self.reference, self.scale)
        self._log_of_reference = (np.log(self.reference_small.astype(np.float32) + 0.5) * k
                                  - self.bins / 2.0).astype(np.float32)

    @property
    def step_m(self) -> float:
        """Pixel size at the table's scale, metres."""
        return self.geometry.m_per_px * self.scale

    def cell_index(self, image_small: np.ndarray) -> np.ndarray:
        """Table cell of every pixel of a downsampled image (``h x w`` int32)."""
        n = self.bins
        code = cv2.LUT(image_small, self._log_of_value)
        cv2.subtract(code, self._log_of_reference, dst=code)
        np.clip(code, 0.0, n - 1.0, out=code)
        cell = code.astype(np.int32)  # truncation is floor here: code >= 0
        return (cell[..., 0] * n + cell[..., 1]) * n + cell[..., 2]

    def slopes(self, image_small: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Slopes ``(gx, gy)`` of the indentation depth of a downsampled image.

        Args:
            image_small: ``h x w x 3`` uint8 image at the table's scale.

        Returns:
            Two ``h x w`` float32 arrays (dimensionless).
        """
        idx = self.cell_index(image_small)
        return np.take(self._gx, idx), np.take(self._gy, idx)

    def save(self, path: str | Path) -> None:
        """Write the calibration to a ``.npz`` file.

        Raises:
            ConfigError: the file cannot be written.
        """
        g = self.geometry
        try:
            np.savez_compressed(
                Path(path), format=np.array(_FORMAT), reference=self.reference,
                table=self.table, bins=self.bins, log_range=self.log_range, scale=self.scale,
                geometry=np.array([g.height_px, g.width_px, g.mm_per_px], dtype=float))
        except OSError as exc:
            raise ConfigError(f"cannot write tactile calibration: {exc.strerror or exc}",
                              str(path)) from None

    @classmethod
    def load(cls, path: str | Path) -> Calibration:
        """Read a calibration written by :meth:`save`.

        Raises:
            ConfigError: the file is missing or is not a tactile calibration.
        """
        p = Path(path)
        try:
            with np.load(p, allow_pickle=False) as data:
                if str(data["format"]) != _FORMAT:
                    raise ConfigError(f"not a tactile calibration (format {data['format']})",
                                      str(p))
                h, w, mm = data["geometry"]
                return cls(reference=data["reference"], table=data["table"],
                           bins=int(data["bins"]), log_range=float(data["log_range"]),
                           scale=int(data["scale"]),
                           geometry=SensorGeometry(int(h), int(w), float(mm)))
        except FileNotFoundError:
            raise ConfigError("calibration file not found", str(p)) from None
        except (KeyError, ValueError, OSError) as exc:
            raise ConfigError(f"cannot read tactile calibration: {exc}", str(p)) from None


def marker_pixels(image: np.ndarray, scale: int, params: MarkerParams,
                  mask: np.ndarray | None = None) -> np.ndarray:
    """Pixels of the downsampled image that a marker touches (bool, one pixel of margin).

    Args:
        image: ``H x W x 3`` uint8 full-resolution image.
        scale: downsampling factor.
        params: marker detection settings.
        mask: the image's :func:`marker_mask`, if already computed.
    """
    if mask is None:
        mask = marker_mask(image, params)
    small = downsample(mask, scale)
    return cv2.dilate(small, _CROSS) > 0


_CROSS = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))


def estimate_press(image: np.ndarray, reference: np.ndarray, radius_m: float,
                   geometry: SensorGeometry, markers: MarkerParams | None = None,
                   noise_factor: float = 6.0) -> BallPress:
    """Centre and depth of a ball press measured from its image.

    The pressed region is where the colour ratio to the no-contact frame departs from 1 by
    more than ``noise_factor`` times the image's own noise level (markers left out); its outer
    contour, holes filled (the flat top of a deep press barely changes colour), gives the
    centre and the contact radius, and the contact radius and ball radius give the depth.

    Args:
        image: ``H x W x 3`` uint8 press frame.
        reference: ``H x W x 3`` uint8 no-contact frame.
        radius_m: the ball's radius.
        geometry: sensor geometry.
        markers: marker detection settings (default: :class:`MarkerParams`'s).
        noise_factor: threshold in units of the robust noise level.

    Returns:
        The press with centre and depth filled in.

    Raises:
        ConfigError: no pressed region is visible.
    """
    markers = markers or MarkerParams()
    change = np.abs(np.log((image.astype(np.float32) + 0.5) / (reference.astype(np.float32)
                                                                + 0.5))).sum(axis=2)
    hidden = cv2.dilate(cv2.bitwise_or(marker_mask(image, markers),
                                       marker_mask(reference, markers)), _CROSS) > 0
    change[hidden] = 0.0
    blur_px = 1.5
    change = cv2.GaussianBlur(change, (0, 0), blur_px)
    visible = change[~hidden]
    med = float(np.median(visible))
    noise = 1.4826 * float(np.median(np.abs(visible - med)))
    mask = (change > med + noise_factor * max(noise, 1e-3)).astype(np.uint8)
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        raise ConfigError("a calibration press shows no contact")
    outer = max(contours, key=cv2.contourArea)
    m = cv2.moments(outer)
    if m["m00"] <= 0:
        raise ConfigError("a calibration press shows no contact")
    u, v = m["m10"] / m["m00"], m["m01"] / m["m00"]
    area_m2 = m["m00"] * geometry.m_per_px ** 2
    # the blur moved the low threshold's crossing outward by about its width
    a = min(math.sqrt(area_m2 / math.pi) - blur_px * geometry.m_per_px, 0.99 * radius_m)
    x, y = geometry.to_metres(u, v)
    depth = radius_m - math.sqrt(radius_m ** 2 - a ** 2)
    return BallPress(float(x), float(y), radius_m, depth)


def press_slopes(press: BallPress, shape: tuple[int, int], step_m: float,
                 inner: float = 0.9, outer: float = 1.4) -> tuple[np.ndarray, ...]:
    """Known slopes of the pixels of a ball press.

    Args:
        press: a press with known centre and depth.
        shape: ``(h, w)`` of the image at this scale (centre = pad origin).
        step_m: pixel size at this scale.
        inner: pixels inside ``inner`` x contact radius carry the sphere's slope.
        outer: pixels outside ``outer`` x contact radius are flat. The ring between is left
            out: the gel rounds the imprint's rim.

    Returns:
        ``(mask, gx, gy)``: which pixels are known, and their slopes (``h x w``).
    """
    h, w = shape
    R, d = press.radius_m, press.depth_m
    a = math.sqrt(max(2 * R * d - d * d, 0.0))
    x = (np.arange(w) - (w - 1) / 2.0) * step_m - press.x_m
    y = (np.arange(h) - (h - 1) / 2.0) * step_m - press.y_m
    X, Y = np.meshgrid(x, y)
    r2 = X * X + Y * Y
    inside = r2 < (inner * a) ** 2
    flat = r2 > (outer * a) ** 2
    root = np.sqrt(np.maximum(R * R - r2, 1e-12))
    gx = np.where(inside, -X / root, 0.0)
    gy = np.where(inside, -Y / root, 0.0)
    return inside | flat, gx, gy


def calibrate(presses: Sequence[tuple[np.ndarray, BallPress]], reference: np.ndarray,
              geometry: SensorGeometry | None = None, scale: int = 2, bins: int = 40,
              log_range: float = 1.2, min_count: int = 3,
              markers: MarkerParams | None = None) -> Calibration:
    """Build the colour -> slope table from ball presses.

    Args:
        presses: ``(image, press)`` pairs; a press's NaN centre or depth is measured from its
            image (:func:`estimate_press`), its radius must be known.
        reference: the no-contact frame.
        geometry: sensor geometry (default: :class:`SensorGeometry`'s).
        scale: downsampling factor of the pipeline.
        bins: cells per colour channel.
        log_range: colour log-ratio range binned.
        min_count: cells with fewer training pixels are treated as empty (one noisy pixel
            should not decide a cell).
        markers: how to find the gel markers, whose pixels carry no shading and are left
            out (default: :class:`MarkerParams`'s).

    Returns:
        The calibration.

    Raises:
        ConfigError: no presses, or a press frame of the wrong size.
    """
    if not presses:
        raise ConfigError("calibration needs at least one ball press")
    geometry = geometry or SensorGeometry()
    shape = (geometry.height_px, geometry.width_px, 3)
    empty = np.zeros((bins ** 3, 2), dtype=np.float32)
    cal = Calibration(reference=np.ascontiguousarray(reference, dtype=np.uint8), table=empty,
                      bins=bins, log_range=log_range, scale=scale, geometry=geometry)
    markers = markers or MarkerParams()
    ref_markers = marker_pixels(reference, scale, markers)
    sums = np.zeros((2, bins ** 3))
    counts = np.zeros(bins ** 3)
    for i, (image, press) in enumerate(presses):
        if image.shape != shape:
            raise ConfigError(f"press {i}: image must be {shape}, got {image.shape}")
        if not (math.isfinite(press.x_m) and math.isfinite(press.y_m)
                and math.isfinite(press.depth_m)):
            press = estimate_press(image, reference, press.radius_m, geometry)
        small = downsample(image, scale)
        known, gx, gy = press_slopes(press, small.shape[:2], cal.step_m)
        known &= ~(ref_markers | marker_pixels(image, scale, markers))
        idx = cal.cell_index(small)[known]
        counts += np.bincount(idx, minlength=bins ** 3)
        sums[0] += np.bincount(idx, weights=gx[known], minlength=bins ** 3)
        sums[1] += np.bincount(idx, weights=gy[known], minlength=bins ** 3)
    filled = counts >= min_count
    table = np.zeros((bins ** 3, 2))
    table[filled] = (sums[:, filled] / counts[filled]).T
    # empty cells: nearest filled cell in colour space
    grid = filled.reshape(bins, bins, bins)
    _, nearest = ndimage.distance_transform_edt(~grid, return_indices=True)
    flat_nearest = ((nearest[0] * bins + nearest[1]) * bins + nearest[2]).reshape(-1)
    table = table[flat_nearest]
    return Calibration(reference=cal.reference, table=table.astype(np.float32), bins=bins,
                       log_range=log_range, scale=scale, geometry=geometry)
