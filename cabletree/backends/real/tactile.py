"""A GelSight fingertip camera through OpenCV (DESIGN §12), paired with
``backends/pybullet/tactile.py``.

One class for every source ``cv2.VideoCapture`` opens: a device index (the sensor's USB
camera), a video file (recorded frames; used by the tests), or a stream URL (a sensor served
over the network). Frames are converted to RGB, a border is cropped (the gel's edge and the
housing) and the rest resized to 320 x 240, the size perception works at.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from cabletree.backends.base import TactileSensor
from cabletree.errors import ConfigError, HardwareError
from cabletree.types import SensorGeometry, TactileFrame

__all__ = ["GelSightCamera"]


class GelSightCamera(TactileSensor):
    """A GelSight camera read with OpenCV.

    Args:
        source: device index, video file path, or stream URL.
        name: the sensor's name (``"moving"``, ``"fixed"``).
        geometry: output size and scale (default 240 x 320 at 0.0634 mm/px).
        crop_px: pixels cropped from each side before resizing.
        reference_frames: frames averaged into the reference at start (0 = capture later
            with :meth:`capture_reference`).
        loop: rewind a video file at its end instead of failing (replaying a recording).
        now: the backend clock's ``now`` for time stamps.
        calibration: path of a calibration file (``cabletree.perception.calibration``
            format), loaded on first use of :attr:`calibration`.

    Raises:
        HardwareError: the source cannot be opened or gives no frame.
    """

    def __init__(self, source: int | str, name: str = "moving", *,
                 geometry: SensorGeometry | None = None, crop_px: int = 0,
                 reference_frames: int = 5, loop: bool = True,
                 now: Callable[[], float] = time.monotonic, calibration: str | None = None):
        super().__init__(name, geometry or SensorGeometry())
        self.source = source
        self.crop_px = int(crop_px)
        self.loop = loop
        self._now = now
        self._seq = 0
        self._reference: TactileFrame | None = None
        self._calibration_path = calibration
        self._calibration = None
        self._is_file = isinstance(source, str) and "://" not in source
        if self._is_file and not Path(source).exists():
            raise HardwareError(f"{self.where}: video file not found")
        self._cap = cv2.VideoCapture(source)
        if not self._cap.isOpened():
            self._cap.release()
            raise HardwareError(f"{self.where}: OpenCV cannot open it")
        if reference_frames > 0:
            self.capture_reference(reference_frames)

    @property
    def where(self) -> str:
        """``"moving GelSight camera (device 0)"``, for messages."""
        kind = "device" if isinstance(self.source, int) else (
            "file" if self._is_file else "stream")
        return f"{self.name} GelSight camera ({kind} {self.source})"

    def _grab(self) -> np.ndarray:
        if self._cap is None:
            raise HardwareError(f"{self.where}: the camera is closed")
        ok, bgr = self._cap.read()
        if not ok and self._is_file and self.loop:
            self._cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
            ok, bgr = self._cap.read()
        if not ok or bgr is None:
            raise HardwareError(f"{self.where}: no frame (camera unplugged or stream ended)")
        return self.prepare(bgr)

    def prepare(self, bgr: np.ndarray) -> np.ndarray:
        """Camera image (BGR, any size) -> RGB uint8 at the sensor geometry, border cropped.

        Args:
            bgr: the frame as OpenCV delivers it.

        Returns:
            ``H x W x 3`` uint8 RGB.
        """
        c = self.crop_px
        h, w = bgr.shape[:2]
        if 2 * c >= min(h, w):
            raise HardwareError(f"{self.where}: crop of {c} px leaves nothing of a {w}x{h} image")
        core = bgr[c:h - c, c:w - c] if c else bgr
        size = (self.geometry.width_px, self.geometry.height_px)
        if core.shape[1] != size[0] or core.shape[0] != size[1]:
            core = cv2.resize(core, size, interpolation=cv2.INTER_AREA)
        return np.ascontiguousarray(cv2.cvtColor(core, cv2.COLOR_BGR2RGB))

    def read(self) -> TactileFrame:
        """Capture one frame."""
        image = self._grab()
        self._seq += 1
        return TactileFrame(image=image, stamp_s=self._now(), seq=self._seq, sensor=self.name)

    def capture_reference(self, frames: int = 5) -> TactileFrame:
        """Average ``frames`` frames into the no-contact reference (nothing may touch the gel).

        Args:
            frames: how many frames to average (noise drops with the square root).

        Returns:
            The new reference frame.
        """
        acc = np.zeros((self.geometry.height_px, self.geometry.width_px, 3), np.float64)
        for _ in range(max(1, frames)):
            acc += self._grab()
        image = np.clip(np.rint(acc / max(1, frames)), 0, 255).astype(np.uint8)
        self._reference = TactileFrame(image=image, stamp_s=self._now(), seq=0, sensor=self.name)
        return self._reference

    def reference(self) -> TactileFrame:
        """The no-contact reference frame (captured on first use if not yet)."""
        if self._reference is None:
            return self.capture_reference()
        return self._reference

    @property
    def calibration(self):
        """The sensor's calibration (``cabletree.perception.calibration.Calibration``), or None.

        Raises:
            ConfigError: the file is missing or not a calibration.
        """
        if self._calibration is None and self._calibration_path is not None:
            from cabletree.perception.calibration import Calibration

            if not Path(self._calibration_path).exists():
                raise ConfigError("calibration file not found", self._calibration_path)
            self._calibration = Calibration.load(self._calibration_path)
        return self._calibration

    def close(self) -> None:
        """Release the camera (idempotent)."""
        if self._cap is not None:
            self._cap.release()
            self._cap = None
