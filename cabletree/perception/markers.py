"""Gel markers: detection, frame-to-frame matching and the mean displacement D.

Detection thresholds each pixel against its local mean (markers are small dark dots on a
smoothly shaded background) and takes connected components: ~10x faster than OpenCV's
SimpleBlobDetector on a noisy frame (~25 ms). Matching assigns the detections to the
reference markers optimally (Hungarian method), first by the previous frame's displacement,
then again with a smoothness term that pulls each marker toward its neighbours' mean
displacement. Markers that are not found (covered, or pushed out of the frame) take their
neighbours' displacement. Everything is deterministic.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree
from scipy.spatial.distance import cdist

__all__ = ["MarkerParams", "MarkerTracker", "detect_markers", "marker_mask", "markers_from_mask",
           "scaled_params"]


@dataclass(frozen=True)
class MarkerParams:
    """Marker detection and matching settings.

    Args:
        block_px: side of the local-mean window (odd, several marker diameters).
        contrast: how much darker than the local mean (grey levels) a marker pixel is.
        min_area_px: smallest blob kept (noise specks are smaller).
        max_area_px: largest blob kept (shading of the imprint is larger).
        gate: largest match distance, as a fraction of the marker pitch.
        smoothness: weight of the neighbour-mean term against the previous-frame term.
        consistent: a matched field whose markers all differ from their neighbours' mean
            displacement by less than this fraction of the pitch needs no smoothing pass.
    """

    block_px: int = 21
    contrast: float = 12.0
    min_area_px: int = 6
    max_area_px: int = 400
    gate: float = 0.45
    smoothness: float = 1.0
    consistent: float = 0.1


def scaled_params(params: MarkerParams, scale: int) -> MarkerParams:
    """The same detection settings for an image downsampled by ``scale``."""
    if scale == 1:
        return params
    block = max(3, 2 * round(params.block_px / scale / 2) + 1)
    return replace(params, block_px=block,
                   min_area_px=max(1, round(params.min_area_px / scale ** 2)),
                   max_area_px=max(2, round(params.max_area_px / scale ** 2)))


def marker_mask(image: np.ndarray, params: MarkerParams = MarkerParams()) -> np.ndarray:
    """Pixels darker than their surroundings by the marker contrast (255) and others (0).

    Args:
        image: ``H x W x 3`` uint8 RGB image, or an ``H x W`` uint8 grey image.
        params: detection settings.

    Returns:
        ``H x W`` uint8 mask.
    """
    grey = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    grey = cv2.GaussianBlur(grey, (3, 3), 0)
    return cv2.adaptiveThreshold(grey, 255, cv2.ADAPTIVE_THRESH_MEAN_C, cv2.THRESH_BINARY_INV,
                                 params.block_px, params.contrast)


def markers_from_mask(mask: np.ndarray, params: MarkerParams = MarkerParams()) -> np.ndarray:
    """Centroids of the marker-sized blobs of a :func:`marker_mask`.

    Args:
        mask: ``H x W`` uint8 mask.
        params: detection settings.

    Returns:
        ``N x 2`` float array of ``(column, row)`` pixel centroids, in raster order of each
        blob's first pixel.
    """
    # Grana's block-based labelling computes the statistics ~2x faster than the default
    _, _, stats, centroids = cv2.connectedComponentsWithStatsWithAlgorithm(
        mask, 8, cv2.CV_32S, cv2.CCL_GRANA)
    area = stats[1:, cv2.CC_STAT_AREA]
    keep = (area >= params.min_area_px) & (area <= params.max_area_px)
    return centroids[1:][keep]


def detect_markers(image: np.ndarray, params: MarkerParams = MarkerParams()) -> np.ndarray:
    """Centroids of the dark markers of a tactile image.

    Args:
        image: ``H x W x 3`` uint8 RGB image, or an ``H x W`` uint8 grey image.
        params: detection settings.

    Returns:
        ``N x 2`` float array of ``(column, row)`` pixel centroids, in raster order of each
        blob's first pixel.
    """
    return markers_from_mask(marker_mask(image, params), params)


class MarkerTracker:
    """Tracks the markers of a reference frame through a stream of frames.

    Args:
        reference_px: ``N x 2`` marker centroids ``(column, row)`` in the no-contact frame.
        params: matching settings.
    """

    def __init__(self, reference_px: np.ndarray, params: MarkerParams = MarkerParams()):
        ref = np.asarray(reference_px, dtype=float).reshape(-1, 2)
        if ref.shape[0] < 3:
            raise ValueError(f"need at least 3 reference markers, found {ref.shape[0]}")
        self.reference_px = ref
        self.params = params
        tree = cKDTree(ref)
        nn, _ = tree.query(ref, k=2)
        self.pitch_px = float(np.median(nn[:, 1]))
        pairs = tree.query_pairs(1.5 * self.pitch_px, output_type="ndarray")
        # grid neighbours (incl. diagonals) as a 0/1 adjacency matrix
        n = ref.shape[0]
        adj = np.zeros((n, n))
        adj[pairs[:, 0], pairs[:, 1]] = 1.0
        adj[pairs[:, 1], pairs[:, 0]] = 1.0
        self._adj = adj
        self.displacement_px = np.zeros_like(ref)
        self.found = np.ones(n, dtype=bool)

    def reset(self) -> None:
        """Forget the motion history (e.g. after the gripper opened)."""
        self.displacement_px = np.zeros_like(self.reference_px)
        self.found = np.ones(self.reference_px.shape[0], dtype=bool)

    def _neighbour_mean(self, disp: np.ndarray, known: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        w = self._adj * known[None, :]
        cnt = w.sum(axis=1)
        mean = (w @ disp) / np.maximum(cnt, 1.0)[:, None]
        return mean, cnt > 0

    def _assign(self, cost: np.ndarray) -> np.ndarray:
        gate2 = (self.params.gate * self.pitch_px) ** 2
        big = 1e6 * gate2
        rows, cols = linear_sum_assignment(np.where(cost <= gate2, cost, big))
        match = np.full(self.reference_px.shape[0], -1, dtype=np.int64)
        ok = cost[rows, cols] <= gate2
        match[rows[ok]] = cols[ok]
        return match

    def update(self, detections_px: np.ndarray) -> np.ndarray:
        """Match one frame's detections and update the displacement field.

        Args:
            detections_px: ``M x 2`` centroids ``(column, row)`` from :func:`detect_markers`.

        Returns:
            ``N x 2`` displacement of every reference marker, pixels (filled where missing).
        """
        det = np.asarray(detections_px, dtype=float).reshape(-1, 2)
        ref = self.reference_px
        if det.shape[0] == 0:
            self.found = np.zeros(ref.shape[0], dtype=bool)
            return self.displacement_px.copy()
        pred = ref + self.displacement_px
        cost_prev = cdist(pred, det, "sqeuclidean")
        match = self._assign(cost_prev)
        known = match >= 0
        disp = np.zeros_like(ref)
        disp[known] = det[match[known]] - ref[known]
        nbr, has = self._neighbour_mean(disp, known)
        rough = known & has
        jump = np.abs(disp[rough] - nbr[rough]).max() if rough.any() else 0.0
        if not known.all() or jump > self.params.consistent * self.pitch_px:
            # Second pass: the smoothness term pulls each marker toward its neighbours' mean
            # displacement. Skipped when every marker was found and agrees with its
            # neighbours to a tenth of the pitch: there is nothing for it to correct.
            nbr[~has] = self.displacement_px[~has]
            lam = self.params.smoothness
            cost = (cost_prev + lam * cdist(ref + nbr, det, "sqeuclidean")) / (1.0 + lam)
            match = self._assign(cost)
            known = match >= 0
            disp = np.zeros_like(ref)
            disp[known] = det[match[known]] - ref[known]
        disp = self._fill(disp, known)
        self.displacement_px = disp
        self.found = known
        return disp.copy()

    def _fill(self, disp: np.ndarray, known: np.ndarray) -> np.ndarray:
        known = known.copy()
        # grow the known set inward from the found markers, a ring at a time
        for _ in range(4):
            if known.all():
                return disp
            nbr, has = self._neighbour_mean(disp, known)
            new = ~known & has
            if not new.any():
                break
            disp[new] = nbr[new]
            known |= new
        if not known.all():
            disp[~known] = disp[known].mean(axis=0) if known.any() else 0.0
        return disp

    def mean_displacement_px(self) -> np.ndarray:
        """Mean displacement vector of all markers, pixels ``(along columns, along rows)``."""
        return self.displacement_px.mean(axis=0)
