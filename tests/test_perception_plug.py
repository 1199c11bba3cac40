"""The plug detector over streams of estimates (no renderer)."""

from __future__ import annotations

import math

import numpy as np

from cabletree.perception.plug import PlugDetector, PlugParams, imprint_radius
from cabletree.types import CableEstimate

K = 1.0e8  # gel foundation modulus used to turn loads into depths, Pa/m


def _estimate(radius_m: float, normal_n: float, rng: np.random.Generator,
              noise: float = 0.05, valid: bool = True, quality: float = 1.0,
              with_radius: bool = True) -> CableEstimate:
    """What perception would report for a cylinder pressed by a load over a 20 mm pad.

    Depth from the line load of a Winkler layer, q = (4/3) k sqrt(2 r) d^1.5; the region is
    cut at 20 % of the depth (width x 0.89, mean depth x 0.73); 5 % multiplicative noise
    (10 % on the fitted profile radius).
    """
    q = normal_n / 0.02
    d = (q / ((4 / 3) * K * math.sqrt(2 * radius_m))) ** (2 / 3)
    width = 2 * math.sqrt(2 * radius_m * d) * 0.89 * (1 + noise * rng.standard_normal())
    depth = 0.73 * d * (1 + noise * rng.standard_normal())
    fitted = radius_m * (1 + 2 * noise * rng.standard_normal()) if with_radius else 0.0
    return CableEstimate(y=0.0, theta=0.0, contact_area=width * 0.02, quality=quality,
                         width=width, depth=depth, radius=fitted, valid=valid)


def test_imprint_radius_prefers_the_fitted_radius():
    rng = np.random.default_rng(0)
    est = _estimate(1.1e-3, 1.0, rng, noise=0.0)
    assert imprint_radius(est) == est.radius
    assert imprint_radius(CableEstimate()) == 0.0


def test_imprint_radius_fallback_is_load_independent():
    """Without a fitted radius, width^2 / (8 depth) of a parabolic cut stays put."""
    rng = np.random.default_rng(0)
    r = [imprint_radius(_estimate(1.1e-3, n, rng, noise=0.0, with_radius=False))
         for n in (0.5, 1.0, 3.0)]
    assert max(r) / min(r) < 1.0001


def test_no_plug_over_a_long_follow_with_changing_grip():
    """1000 frames of cable while the load swings over 0.5-3 N: never a detection."""
    rng = np.random.default_rng(1)
    det = PlugDetector()
    for i in range(1000):
        load = 1.75 + 1.25 * math.sin(i / 15.0)
        assert not det.update(_estimate(1.1e-3, load, rng))
    assert det.baseline_m is not None


def test_housing_is_felt_after_the_confirm_frames():
    rng = np.random.default_rng(2)
    det = PlugDetector(PlugParams(confirm_frames=2))
    for _ in range(30):
        det.update(_estimate(1.1e-3, 1.0, rng))
    assert not det.update(_estimate(3.0e-3, 1.0, rng))
    assert det.update(_estimate(3.0e-3, 1.0, rng))
    assert det.update(_estimate(1.1e-3, 1.0, rng))  # latched until reset
    det.reset()
    assert not det.detected and det.baseline_m is None


def test_a_single_wide_frame_is_not_a_plug():
    rng = np.random.default_rng(3)
    det = PlugDetector()
    for i in range(60):
        r = 3.0e-3 if i % 10 == 9 else 1.1e-3
        assert not det.update(_estimate(r, 1.0, rng))


def test_invalid_and_poor_frames_are_skipped():
    rng = np.random.default_rng(4)
    det = PlugDetector(PlugParams(confirm_frames=1))
    for _ in range(20):
        det.update(_estimate(1.1e-3, 1.0, rng))
    assert not det.update(_estimate(3.0e-3, 1.0, rng, valid=False))
    assert not det.update(_estimate(3.0e-3, 1.0, rng, quality=0.0))
    assert det.update(_estimate(3.0e-3, 1.0, rng))


def test_no_detection_before_a_baseline():
    rng = np.random.default_rng(5)
    det = PlugDetector(PlugParams(baseline_frames=8))
    for _ in range(7):
        assert not det.update(_estimate(3.0e-3, 1.0, rng))
    assert det.threshold_m() == math.inf


def test_a_frame_without_a_radius_breaks_the_run():
    rng = np.random.default_rng(6)
    det = PlugDetector(PlugParams(confirm_frames=2))
    for _ in range(20):
        det.update(_estimate(1.1e-3, 1.0, rng))
    assert not det.update(_estimate(3.0e-3, 1.0, rng))
    assert not det.update(CableEstimate(valid=True, quality=1.0))  # nothing at the centre
    assert not det.update(_estimate(3.0e-3, 1.0, rng))
    assert det.update(_estimate(3.0e-3, 1.0, rng))


def test_a_flattened_light_imprint_is_not_a_plug():
    """At a light grip the cable's shallow profile reads flatter (larger radius), but its
    imprint gets narrower, never wider: both must grow for the plug."""
    rng = np.random.default_rng(7)
    det = PlugDetector()
    for _ in range(30):
        det.update(_estimate(1.1e-3, 2.0, rng))
    light = _estimate(1.1e-3, 0.4, rng)
    flattened = CableEstimate(y=0.0, theta=0.0, contact_area=light.contact_area, quality=1.0,
                              width=light.width, depth=light.depth, radius=2.5e-3, valid=True)
    before = det.baseline_width_m
    for _ in range(10):
        assert not det.update(flattened)
    assert det.baseline_width_m < before  # following the narrower imprint
