"""Marker detection, matching and mean displacement on drawn marker images (no renderer)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from cabletree.perception.markers import MarkerTracker, detect_markers

H, W = 240, 320
ROWS, COLS = 7, 9


def _grid() -> np.ndarray:
    su, sv = W / COLS, H / ROWS
    vv, uu = np.mgrid[0:ROWS, 0:COLS]
    return np.stack([(uu.ravel() + 0.5) * su - 0.5, (vv.ravel() + 0.5) * sv - 0.5], axis=1)


def _image(points: np.ndarray, seed: int, radius_px: float = 5.0) -> np.ndarray:
    """Shaded background, dark antialiased dots at sub-pixel positions, noise sigma 7."""
    v, u = np.mgrid[0:H, 0:W]
    base = np.stack([130 + 0.1 * u, 150 - 0.1 * v, 140 + 0.05 * (u - v)], axis=-1)
    img = np.clip(base, 0, 255).astype(np.uint8)
    shift = 4
    for x, y in np.round(points * (1 << shift)).astype(np.int64):
        cv2.circle(img, (int(x), int(y)), int(radius_px * (1 << shift)), (28, 26, 30), -1,
                   cv2.LINE_AA, shift)
    noise = np.random.default_rng(seed).normal(0, 7, img.shape)
    return np.clip(img + noise, 0, 255).astype(np.uint8)


def _match(found: np.ndarray, truth: np.ndarray) -> np.ndarray:
    d = np.linalg.norm(found[:, None] - truth[None], axis=2)
    return d.min(axis=0)


def test_detects_every_marker_to_a_fraction_of_a_pixel():
    """Binary centroids of ~80-pixel dots: noise flips a few rim pixels, ~0.1 px; bound 0.3."""
    truth = _grid() + np.random.default_rng(1).uniform(-0.5, 0.5, (ROWS * COLS, 2))
    found = detect_markers(_image(truth, seed=2))
    assert len(found) == ROWS * COLS
    assert _match(found, truth).max() < 0.3


def test_tracks_a_growing_shear_and_reports_its_mean():
    """Shear builds up to 14 px (0.4 marker pitch) over 7 frames, plus a smooth dilation.

    Each step moves the markers 2 px, well inside the match gate; the tracked displacement
    must equal the drawn one to detection accuracy (0.3 px) and D its mean.
    """
    grid = _grid()
    found = detect_markers(_image(grid, seed=0))
    ref = grid[np.argmin(np.linalg.norm(found[:, None] - grid[None], axis=2), axis=1)]
    tracker = MarkerTracker(found)
    centre = np.array([W / 2, H / 2])
    for k in range(1, 8):
        shear = np.array([2.0 * k, -1.0 * k])
        dil = 0.02 * k * (ref - centre) * np.exp(-np.sum((ref - centre) ** 2, 1) / 8000)[:, None]
        moved = ref + shear + dil
        disp = tracker.update(detect_markers(_image(moved, seed=10 + k)))
    err = np.linalg.norm(disp - (moved - ref), axis=1)
    # dots cut by the frame edge have their centroids pulled inward: judged separately
    whole = ((moved[:, 0] > 6) & (moved[:, 0] < W - 7) & (moved[:, 1] > 6)
             & (moved[:, 1] < H - 7))
    assert whole.sum() > 40
    assert err[whole].max() < 0.4  # two detections, each within 0.3 px
    assert err.max() < 2.0
    assert np.allclose(tracker.mean_displacement_px(), (moved - ref).mean(axis=0), atol=0.2)


def test_missing_markers_take_their_neighbours_displacement():
    """Markers hidden or pushed out of the frame are filled from their neighbours."""
    ref = _grid()
    tracker = MarkerTracker(ref)
    shift = np.array([3.0, 1.5])
    visible = np.ones(len(ref), dtype=bool)
    visible[[0, 1, 9, 30, 31, 40]] = False  # a corner cluster and an interior pair
    disp = tracker.update((ref + shift)[visible])
    assert not tracker.found[~visible].any() and tracker.found[visible].all()
    assert np.allclose(disp, shift, atol=1e-9)


def test_a_spurious_blob_between_markers_is_not_matched():
    ref = _grid()
    tracker = MarkerTracker(ref)
    shift = np.array([2.0, 0.0])
    fake = (ref[10] + ref[11]) / 2 + np.array([0.0, 3.0])
    disp = tracker.update(np.vstack([ref + shift, fake]))
    assert np.allclose(disp, shift)


def test_matching_is_deterministic():
    ref = _grid()
    rng = np.random.default_rng(5)
    frames = [ref + k * np.array([1.5, 0.5]) + rng.normal(0, 0.2, ref.shape) for k in range(5)]
    results = []
    for _ in range(2):
        tracker = MarkerTracker(ref)
        results.append([tracker.update(f[::-1]) for f in frames])
    for a, b in zip(*results, strict=True):
        assert np.array_equal(a, b)


def test_reset_forgets_the_motion():
    ref = _grid()
    tracker = MarkerTracker(ref)
    tracker.update(ref + 3.0)
    tracker.reset()
    assert np.array_equal(tracker.displacement_px, np.zeros_like(ref))


def test_too_few_reference_markers():
    with pytest.raises(ValueError, match="at least 3"):
        MarkerTracker(np.zeros((2, 2)))
