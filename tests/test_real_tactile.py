"""GelSightCamera on a video file written with cv2.VideoWriter (the same class opens devices
and stream URLs)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from cabletree.backends.real.tactile import GelSightCamera
from cabletree.errors import ConfigError, HardwareError
from cabletree.types import SensorGeometry

W, H = 400, 300  # the "camera" delivers a larger frame than the sensor output
BORDER = 20


def frame(i: int) -> np.ndarray:
    """Frame ``i`` (BGR): a red border, a blue core, and a green square moving with ``i``."""
    img = np.zeros((H, W, 3), np.uint8)
    img[:] = (0, 0, 200)  # red border (BGR)
    img[BORDER:H - BORDER, BORDER:W - BORDER] = (200, 0, 0)  # blue core
    x = 60 + 10 * i
    img[100:160, x:x + 60] = (0, 200, 0)
    return img


@pytest.fixture(scope="module")
def video(tmp_path_factory) -> str:
    path = str(tmp_path_factory.mktemp("gelsight") / "frames.avi")
    # lossless codec so the test can compare colours exactly
    writer = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*"FFV1"), 25.0, (W, H))
    if not writer.isOpened():
        writer = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*"MJPG"), 25.0, (W, H))
    assert writer.isOpened(), "OpenCV cannot write a test video"
    for i in range(12):
        writer.write(frame(i))
    writer.release()
    return path


def test_frames_are_rgb_uint8_at_the_sensor_size(video):
    cam = GelSightCamera(video, "moving", crop_px=BORDER, reference_frames=0)
    try:
        f = cam.read()
        assert f.image.shape == (240, 320, 3) and f.image.dtype == np.uint8
        assert f.sensor == "moving" and f.seq == 1
        core = f.image[5:30, 5:30].reshape(-1, 3).mean(axis=0)
        assert core[2] > 150 and core[0] < 40  # blue core arrives as RGB blue
        assert cam.read().seq == 2
    finally:
        cam.close()


def test_the_border_is_cropped(video):
    cropped = GelSightCamera(video, crop_px=BORDER, reference_frames=0)
    uncropped = GelSightCamera(video, crop_px=0, reference_frames=0)
    try:
        a, b = cropped.read().image, uncropped.read().image
        red = (a[..., 0] > 150) & (a[..., 2] < 60)
        assert red.mean() < 0.01  # no border left
        red_b = (b[..., 0] > 150) & (b[..., 2] < 60)
        assert red_b.mean() > 0.1
    finally:
        cropped.close()
        uncropped.close()


def test_reference_is_the_average_of_the_first_frames(video):
    cam = GelSightCamera(video, crop_px=BORDER, reference_frames=4)
    try:
        ref = cam.reference().image.astype(float)
        direct = GelSightCamera(video, crop_px=BORDER, reference_frames=0)
        frames = [direct.read().image.astype(float) for _ in range(4)]
        direct.close()
        assert np.abs(ref - np.mean(frames, axis=0)).max() <= 1.0
        # the moving square is smeared: the average differs from any single frame
        assert np.abs(ref - frames[0]).max() > 50
        assert cam.read().seq == 1  # reference frames do not count as reads
    finally:
        cam.close()


def test_a_file_loops_and_time_stamps_follow_the_clock(video):
    t = [0.0]
    cam = GelSightCamera(video, reference_frames=0, now=lambda: t[0])
    try:
        stamps = []
        for _ in range(30):  # longer than the 12-frame file
            t[0] += 0.04
            stamps.append(cam.read().stamp_s)
        assert np.allclose(np.diff(stamps), 0.04)
    finally:
        cam.close()


def test_without_looping_the_end_of_a_file_is_a_clear_error(video):
    cam = GelSightCamera(video, reference_frames=0, loop=False)
    try:
        with pytest.raises(HardwareError, match=r"GelSight camera .*no frame"):
            for _ in range(20):
                cam.read()
    finally:
        cam.close()


def test_missing_sources_are_clear_errors(tmp_path):
    with pytest.raises(HardwareError, match=r"fixed GelSight camera .*not found"):
        GelSightCamera(str(tmp_path / "none.avi"), "fixed")
    with pytest.raises(HardwareError, match=r"device 97\)"):
        GelSightCamera(97)


def test_a_too_large_crop_is_refused(video):
    with pytest.raises(HardwareError, match="crop of 200 px"):
        GelSightCamera(video, crop_px=200)


def test_custom_geometry(video):
    cam = GelSightCamera(video, geometry=SensorGeometry(120, 160, 0.12), reference_frames=1)
    try:
        assert cam.read().image.shape == (120, 160, 3)
        assert cam.reference().image.shape == (120, 160, 3)
    finally:
        cam.close()


def test_calibration_file_is_loaded_on_use(video, tmp_path):
    from cabletree.perception.calibration import Calibration

    cam0 = GelSightCamera(video, crop_px=BORDER, reference_frames=2)
    bins = 4
    calib = Calibration(reference=cam0.reference().image,
                        table=np.zeros((bins ** 3, 2), np.float32), bins=bins)
    cam0.close()
    path = tmp_path / "moving_calibration.npz"
    calib.save(path)
    cam = GelSightCamera(video, reference_frames=0, calibration=str(path))
    try:
        loaded = cam.calibration
        assert loaded.bins == bins
        assert np.array_equal(loaded.reference, calib.reference)
    finally:
        cam.close()
    missing = GelSightCamera(video, reference_frames=0, calibration=str(tmp_path / "no.npz"))
    try:
        with pytest.raises(ConfigError, match=r"no\.npz"):
            _ = missing.calibration
    finally:
        missing.close()
