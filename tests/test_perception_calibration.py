"""Ball-press calibration on a made-up sensor model, save/load, and the pipeline end to end.

The sensor here is a simple analytic shading model defined in the test helpers, not the
simulator's renderer: the calibration must learn whatever colour -> slope map it is shown.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from cabletree.errors import ConfigError
from cabletree.perception.calibration import Calibration, calibrate, downsample, estimate_press
from cabletree.perception.pipeline import TactilePipeline
from cabletree.types import BallPress, SensorGeometry, TactileFrame
from tests.test_perception_shapes import ball, cylinder, flat_reference, pad_grid, shade

GEOM = SensorGeometry()
REF = flat_reference(GEOM)
X, Y = pad_grid(GEOM)


def _presses(n: int, seed: int) -> list[tuple[np.ndarray, BallPress]]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        depth = rng.uniform(0.2e-3, 0.6e-3)
        press = BallPress(rng.uniform(-7e-3, 7e-3), rng.uniform(-5e-3, 5e-3), 2e-3, depth)
        _, gx, gy, _ = ball(X, Y, press.radius_m, depth, press.x_m, press.y_m)
        out.append((shade(REF, gx, gy, rng), press))
    return out


@pytest.fixture(scope="module")
def calibration() -> Calibration:
    return calibrate(_presses(25, seed=0), REF, GEOM)


def test_learned_slopes_match_a_new_press(calibration):
    """On a press it has not seen, inside 0.9 of the contact radius (steepest slope 0.75).

    Bound 0.06 rms: a table cell spans 0.06 in log ratio, which the model maps to ~0.05 of
    slope near zero; noise (sigma 4, halved by the 2x2 average) adds ~0.02.
    """
    image, press = _presses(1, seed=99)[0]
    Xs, Ys = pad_grid(GEOM, scale=2)
    _, gx, gy, a = ball(Xs, Ys, press.radius_m, press.depth_m, press.x_m, press.y_m)
    ex, ey = calibration.slopes(downsample(image, 2))
    inside = (Xs - press.x_m) ** 2 + (Ys - press.y_m) ** 2 < (0.9 * a) ** 2
    flat = (Xs - press.x_m) ** 2 + (Ys - press.y_m) ** 2 > (1.5 * a) ** 2
    rms = math.sqrt(np.mean((ex - gx)[inside] ** 2 + (ey - gy)[inside] ** 2))
    assert rms < 0.06
    assert np.sqrt(np.mean(ex[flat] ** 2 + ey[flat] ** 2)) < 0.03


def test_unknown_centre_and_depth_are_measured():
    """A user who only knows the ball radius: centre within 2 px, depth within 25 %.

    The visible changed region ends where the slope is too small to beat the noise, inside
    the true rim; the depth follows the square of the contact radius, hence the looser bound.
    """
    image, press = _presses(1, seed=7)[0]
    found = estimate_press(image, REF, press.radius_m, GEOM)
    assert math.hypot(found.x_m - press.x_m, found.y_m - press.y_m) < 2 * GEOM.m_per_px
    assert found.depth_m == pytest.approx(press.depth_m, rel=0.25)


def test_calibration_from_presses_with_unknown_poses(calibration):
    unknown = [(img, BallPress(math.nan, math.nan, p.radius_m, math.nan))
               for img, p in _presses(25, seed=0)]
    cal = calibrate(unknown, REF, GEOM)
    image, _ = _presses(1, seed=99)[0]
    small = downsample(image, 2)
    a = np.stack(cal.slopes(small))
    b = np.stack(calibration.slopes(small))
    assert np.sqrt(np.mean((a - b) ** 2)) < 0.05


def test_save_and_load_round_trip(calibration, tmp_path):
    path = tmp_path / "moving.npz"
    calibration.save(path)
    loaded = Calibration.load(path)
    image, _ = _presses(1, seed=3)[0]
    small = downsample(image, 2)
    for a, b in zip(loaded.slopes(small), calibration.slopes(small), strict=True):
        assert np.array_equal(a, b)
    assert loaded.geometry == calibration.geometry
    assert np.array_equal(loaded.reference, calibration.reference)


def test_load_errors_name_the_file(tmp_path):
    with pytest.raises(ConfigError, match=r"missing\.npz"):
        Calibration.load(tmp_path / "missing.npz")
    other = tmp_path / "other.npz"
    np.savez(other, something=np.zeros(3))
    with pytest.raises(ConfigError, match=r"other\.npz"):
        Calibration.load(other)


def test_save_error_names_the_file(calibration, tmp_path):
    with pytest.raises(ConfigError, match="nowhere"):
        calibration.save(tmp_path / "nowhere" / "cal.npz")


def test_marker_tracking_needs_markers(calibration):
    with pytest.raises(ConfigError, match="0 markers"):
        TactilePipeline(calibration)


def test_calibrate_refuses_bad_input():
    with pytest.raises(ConfigError, match="at least one"):
        calibrate([], REF, GEOM)
    with pytest.raises(ConfigError, match="press 0"):
        calibrate([(REF[:100], BallPress(0, 0, 2e-3, 3e-4))], REF, GEOM)


def test_pipeline_end_to_end_on_the_model_sensor(calibration):
    """Cable 3.5 mm pressed 0.35 mm at y = 2 mm, 25 deg, through the whole pipeline.

    Bounds: y 0.1 mm and theta 1 deg (the bench's targets are 0.3 mm and 2 deg rms on the
    simulator); contact width within 20 % (the region is cut at 20 % of the peak depth, which
    for a parabolic profile keeps sqrt(0.8) = 89 % of the width).
    """
    pipeline = TactilePipeline(calibration, markers=None)
    theta = math.radians(25.0)
    _, gx, gy, a = cylinder(X, Y, 1.75e-3, 0.35e-3, 2e-3, theta)
    image = shade(REF, gx, gy, np.random.default_rng(4))
    est = pipeline.estimate(TactileFrame(image, 1.5, 3, "moving"))
    assert est.valid and est.quality == 1.0 and est.stamp_s == 1.5
    assert est.y == pytest.approx(2e-3, abs=0.1e-3)
    assert math.degrees(est.theta - theta) == pytest.approx(0.0, abs=1.0)
    assert est.width == pytest.approx(2 * a, rel=0.2)
    assert est.friction_d == 0.0
    assert 0.1e-3 < est.depth < 0.35e-3


def test_pipeline_without_contact(calibration):
    pipeline = TactilePipeline(calibration, markers=None)
    image = shade(REF, np.zeros(X.shape), np.zeros(X.shape), np.random.default_rng(8))
    est = pipeline.estimate(TactileFrame(image, 0.0, 0))
    assert not est.valid and est.quality == 0.0


def test_pipeline_refuses_a_frame_of_another_size(calibration):
    pipeline = TactilePipeline(calibration, markers=None)
    with pytest.raises(ConfigError, match="240x320x3"):
        pipeline.estimate(TactileFrame(np.zeros((120, 160, 3), np.uint8), 0.0, 0, "moving"))
