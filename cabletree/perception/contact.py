"""Contact region of a depth map and the cable pose read off it by PCA.

The contact region is where the gel is pressed in deeper than a threshold. Its principal axis is
the cable's direction (theta), its centroid a point on the cable axis (y is where that axis
crosses the pad's centre line x = 0), its area the grasp quality S, and its extent across the
axis the contact width (the plug housing is wider than the cable).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

__all__ = ["ContactParams", "ContactShape", "contact_mask", "measure_contact", "wrap_half_turn"]


@dataclass(frozen=True)
class ContactParams:
    """Thresholds of the contact analysis.

    Args:
        min_depth_m: pixels pressed in deeper than this belong to the contact.
        depth_fraction: ... or deeper than this fraction of the deepest point, whichever is
            larger; this follows the imprint's rim as the load changes.
        keep_fraction: pieces of the region smaller than this fraction of the largest piece are
            noise and are dropped.
        min_pixels: fewer contact pixels than this is no contact (noise specks).
        quality_area_m2: contact area from which the imprint is good (S = 1). A cable held
            across the pad leaves 20-60 mm^2; below ~0.1-0.2 N the imprint breaks into
            fragments of 2-16 mm^2 (measured on the simulated sensor). 5 mm^2 still gives a
            pose within ~0.1 mm and 1 deg, e.g. a cable that leaves the pad plane after a few
            millimetres; smaller regions are specks.
        width_bin_m: length of the slices along the axis in which the width is measured.
        centre_window_m: the width is the median over slices of the band of the pad within
            this distance of its centre line x = 0.
        top_fraction: the profile's curvature is fitted where it is deeper than this fraction
            of its deepest point.
    """

    min_depth_m: float = 0.03e-3
    depth_fraction: float = 0.2
    keep_fraction: float = 0.2
    min_pixels: int = 30
    quality_area_m2: float = 5e-6
    width_bin_m: float = 0.5e-3
    centre_window_m: float = 2e-3
    top_fraction: float = 0.4


@dataclass(frozen=True)
class ContactShape:
    """What the contact region says.

    Args:
        y: cable axis offset across the pad where it crosses x = 0, metres.
        theta: axis angle to sensor X, radians in ``(-pi/2, pi/2]``.
        centroid_m: ``(x, y)`` centroid of the region, metres.
        area_m2: region area.
        width_m: extent across the axis in the band around the pad's centre line x = 0 (median
            over slices); 0 when the region does not reach the band.
        max_depth_m: deepest indentation in the region.
        mean_depth_m: mean indentation over the slices the width is measured in.
        radius_m: radius of curvature of the depth profile across the axis in those slices
            (the pressed body's radius; 0 when it cannot be fitted).
        valid: False when there is no contact.
    """

    y: float = 0.0
    theta: float = 0.0
    centroid_m: tuple[float, float] = (0.0, 0.0)
    area_m2: float = 0.0
    width_m: float = 0.0
    max_depth_m: float = 0.0
    mean_depth_m: float = 0.0
    radius_m: float = 0.0
    valid: bool = False


def wrap_half_turn(angle_rad: float) -> float:
    """An axis direction wrapped to ``(-pi/2, pi/2]`` (an axis has no sign)."""
    a = math.fmod(angle_rad, math.pi)
    if a <= -math.pi / 2:
        a += math.pi
    elif a > math.pi / 2:
        a -= math.pi
    return a


def contact_mask(depth_m: np.ndarray, params: ContactParams = ContactParams()) -> np.ndarray:
    """Boolean mask of the pixels in contact.

    Args:
        depth_m: ``H x W`` indentation depth, metres, zero where the gel is untouched.
        params: thresholds.

    Returns:
        ``H x W`` bool mask.
    """
    peak = float(depth_m.max())
    mask = (depth_m > max(params.min_depth_m, params.depth_fraction * peak)).astype(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStatsWithAlgorithm(
        mask, 8, cv2.CV_32S, cv2.CCL_GRANA)
    if n <= 2:
        return mask.astype(bool)
    # drop noise specks, keep every sizeable piece (a bent cable may leave two)
    area = stats[1:, cv2.CC_STAT_AREA]
    keep = np.zeros(n, dtype=bool)
    keep[1:] = area >= params.keep_fraction * area.max()
    return keep[labels]


def measure_contact(depth_m: np.ndarray, step_m: float,
                    params: ContactParams = ContactParams(),
                    mask: np.ndarray | None = None) -> ContactShape:
    """PCA pose, area and width of the contact region of a depth map.

    Args:
        depth_m: ``h x w`` indentation depth, metres; may be a downsampled image of the sensor.
        step_m: pixel size of ``depth_m``, metres. The image centre is the pad-frame origin
            (as in :meth:`cabletree.types.SensorGeometry.to_pixels`).
        params: thresholds.
        mask: precomputed contact mask (default: :func:`contact_mask`).

    Returns:
        The contact's shape; ``valid`` is False without a contact.
    """
    if mask is None:
        mask = contact_mask(depth_m, params)
    rows, cols = np.nonzero(mask)
    n = rows.size
    if n < params.min_pixels:
        return ContactShape()
    h, w = depth_m.shape
    # pixel centres in pad metres; the image centre is the pad origin at any scale
    x = (cols - (w - 1) / 2.0) * step_m
    y = (rows - (h - 1) / 2.0) * step_m
    cx = float(x.mean())
    cy = float(y.mean())
    dx = x - cx
    dy = y - cy
    sxx = float(dx @ dx) / n
    syy = float(dy @ dy) / n
    sxy = float(dx @ dy) / n
    # major axis direction of the 2x2 covariance in closed form
    theta = wrap_half_turn(0.5 * math.atan2(2.0 * sxy, sxx - syy))
    c, s = math.cos(theta), math.sin(theta)
    along = dx * c + dy * s
    bin_m = max(params.width_bin_m, step_m)
    lo = float(along.min())
    idx = ((along - lo) * (1.0 / bin_m)).astype(np.int64)
    counts = np.bincount(idx)
    full = counts >= 0.8 * float(np.median(counts[counts > 0]))
    # Refine the axis by a line through the slices' mid-points: the frame clips the imprint
    # obliquely, which tilts the plain PCA axis by ~(width/length)^2 * tan(theta).
    if np.count_nonzero(full) >= 3:
        across = dy * c - dx * s
        wgt = counts[full].astype(float)
        mid = np.bincount(idx, weights=across)[full] / wgt
        at = (np.flatnonzero(full) + 0.5) * bin_m + lo
        wsum = wgt.sum()
        am, mm = (wgt @ at) / wsum, (wgt @ mid) / wsum
        var = wgt @ ((at - am) ** 2)
        slope = float(wgt @ ((at - am) * (mid - mm)) / var) if var > 0 else 0.0
        offset = float(mm - slope * am)
        cx, cy = cx - offset * s, cy + offset * c
        theta = wrap_half_turn(theta + math.atan(slope))
        c, s = math.cos(theta), math.sin(theta)
    # where the axis crosses x = 0; |theta| near pi/2 has no such crossing, keep the centroid
    y0 = cy - cx * s / c if abs(c) > 1e-3 else cy
    # Width, depth and profile radius in the band |x| < centre_window_m across the pad: what
    # lies between the fingers at the TCP, which changes when the plug housing gets there.
    # Slices of the band along x; a strip of width W at angle theta fills W * bin / cos(theta)
    # of a slice.
    half = params.centre_window_m
    nb = max(round(2.0 * half / bin_m), 1)
    at_band = x + half
    near = (at_band >= 0.0) & (at_band < nb * bin_m)
    width = 0.0
    mean_depth = 0.0
    radius = 0.0
    if near.any():
        slice_counts = np.bincount((at_band[near] * (1.0 / bin_m)).astype(np.int64),
                                   minlength=nb)[:nb]
        width = float(np.median(slice_counts)) * step_m * step_m / bin_m * abs(c)
        z = depth_m[rows[near], cols[near]]
        mean_depth = float(z.mean())
        if width > 0.0:  # the body fills most of the band, its profile means something
            radius = _profile_radius(((y - cy) * c - (x - cx) * s)[near], z,
                                     params.top_fraction)
    inside = depth_m[rows, cols]
    return ContactShape(y=y0, theta=theta, centroid_m=(cx, cy), area_m2=n * step_m * step_m,
                        width_m=width, max_depth_m=float(inside.max()),
                        mean_depth_m=mean_depth, radius_m=radius, valid=True)


def _profile_radius(across_m: np.ndarray, depth_m: np.ndarray, top_fraction: float) -> float:
    """Radius of curvature of the depth profile across the axis, from its top part.

    A cylinder of radius r leaves z = d - t^2 / (2 r) near its axis; the gel's (Gaussian)
    smoothing shifts such a parabola down but keeps its curvature, so a quadratic fitted to
    the top of the profile measures r without the rim's blur.
    """
    top = depth_m >= top_fraction * float(depth_m.max())
    if np.count_nonzero(top) < 6:
        return 0.0
    t = across_m[top].astype(float)
    z = depth_m[top].astype(float)
    t = t - t.mean()
    t2 = t * t
    # normal equations of z = c0 + c1 t + c2 t^2 (3 x 3; t is centred, so sum t = 0)
    s2, s3, s4 = t2.sum(), (t2 * t).sum(), (t2 * t2).sum()
    m = np.array([[t.size, 0.0, s2], [0.0, s2, s3], [s2, s3, s4]])
    rhs = np.array([z.sum(), t @ z, t2 @ z])
    try:
        c2 = np.linalg.solve(m, rhs)[2]
    except np.linalg.LinAlgError:
        return 0.0
    return float(-0.5 / c2) if c2 < 0 else 0.0
