"""Perception on the simulated GelSight, calibrated from its ball presses like a real sensor.

Benchmark-style accuracy lives in ``cabletree bench perception``; these are quick checks that
the pieces fit the simulator's frames and that the bench reports its fields.
"""

from __future__ import annotations

import itertools
import json
import math

import numpy as np
import pytest

from cabletree.cli import main
from cabletree.perception.calibration import calibrate
from cabletree.perception.pipeline import TactilePipeline
from cabletree.types import PadContact, SensorGeometry, TactileFrame

tactile = pytest.importorskip("cabletree.backends.pybullet.tactile")


@pytest.fixture(scope="module")
def sim():
    renderer = tactile.GelSightRenderer(SensorGeometry(), markers=(7, 9), seed=3)
    cal = calibrate(renderer.calibration_set(20, radius_m=0.002, seed=3), renderer.reference())
    return renderer, cal


def _cable(y, theta, radius, normal, friction=(0.0, 0.0)):
    s = np.arange(-0.026, 0.026, 0.5e-3)
    pts = np.stack([s * math.cos(theta), y + s * math.sin(theta)], axis=1)
    return PadContact(pts, np.full(len(s), radius), normal, friction, True)


@pytest.mark.parametrize("y_mm, theta_deg, radius_mm, load", [
    (2.0, 25.0, 1.75, 1.0), (-4.0, -40.0, 1.1, 0.6), (0.5, 5.0, 3.5, 2.5)])
def test_pose_on_simulated_frames(sim, y_mm, theta_deg, radius_mm, load):
    """Bounds at the bench's targets (0.3 mm, 2 deg): a single frame, not an rms."""
    renderer, cal = sim
    pipeline = TactilePipeline(cal)
    contact = _cable(y_mm * 1e-3, math.radians(theta_deg), radius_mm * 1e-3, load)
    est = pipeline.estimate(TactileFrame(renderer.render(contact, frame_index=1), 0.0, 1))
    assert est.valid and est.quality == 1.0
    assert est.y == pytest.approx(y_mm * 1e-3, abs=0.3e-3)
    assert math.degrees(est.theta) == pytest.approx(theta_deg, abs=2.0)


def test_mean_marker_displacement_follows_friction(sim):
    """D grows with the friction force, from zero, as the pull builds up frame by frame."""
    renderer, cal = sim
    pipeline = TactilePipeline(cal)
    d = []
    for k in range(7):
        contact = _cable(0.0, 0.1, 1.75e-3, 1.5, friction=(0.15 * k, 0.0))
        d.append(pipeline.estimate(TactileFrame(renderer.render(contact, frame_index=k),
                                                k / 30, k)).friction_d)
    assert d[0] < 0.02e-3
    assert all(b > a for a, b in itertools.pairwise(d))
    r = np.corrcoef(0.15 * np.arange(7), d)[0, 1]
    assert r > 0.98


def test_same_frames_same_estimates(sim):
    renderer, cal = sim
    frames = [renderer.render(_cable(1e-3, 0.2, 1.75e-3, 1.0, (0.1 * k, 0.0)), frame_index=k)
              for k in range(3)]
    runs = []
    for _ in range(2):
        pipeline = TactilePipeline(cal)
        runs.append([pipeline.estimate(TactileFrame(f, 0.0, i)) for i, f in enumerate(frames)])
    assert runs[0] == runs[1]


def test_bench_perception_json(capsys):
    code = main(["bench", "perception", "--json", "--conditions", "1", "--ramp-frames", "2",
                 "--presses", "10", "--plug-sweeps", "1", "--follow-length-m", "0.03",
                 "--timing-frames", "5"])
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("frames_per_s", "y_rms_mm", "theta_rms_deg", "contact_iou", "friction_r2",
                "plug_detect_error_mm", "false_plug_detections"):
        assert key in out
    assert out["conditions"] == 6 and out["frames_per_s"] > 0
    assert 0.0 <= out["contact_iou"] <= 1.0


def test_bench_refuses_bad_options(capsys):
    assert main(["bench", "perception", "--conditions", "0"]) == 2
    assert "--conditions" in capsys.readouterr().err


def test_quality_drops_for_a_light_grip(sim):
    """A 7 mm cable barely touched (0.1 N) leaves no usable imprint; 1 N does."""
    renderer, cal = sim
    pipeline = TactilePipeline(cal)
    light = pipeline.estimate(TactileFrame(
        renderer.render(_cable(1e-3, 0.3, 3.5e-3, 0.1), frame_index=1), 0.0, 1))
    firm = pipeline.estimate(TactileFrame(
        renderer.render(_cable(1e-3, 0.3, 3.5e-3, 1.0), frame_index=2), 0.0, 2))
    assert light.quality == 0.0
    assert firm.quality == 1.0 and firm.contact_area > 2 * light.contact_area
