"""A GelSight fingertip camera through OpenCV, paired with
``backends/pybullet/tactile.py``.

One class for every source ``cv2.VideoCapture`` opens: a device index (the sensor's USB
camera), a video file (recorded frames; used by the tests and by replay), or a stream URL (a
sensor served over the network, opened with the FFMPEG backend and bounded by open and read
timeouts). Frames are converted to RGB, a border is cropped (the gel's edge and the housing)
and the rest resized to 320 x 240, the size perception works at.

A grab thread per camera reads the device as fast as it delivers and keeps only the newest
frame, stamped on the backend clock when it was grabbed; :meth:`GelSightCamera.read` returns
that frame without waiting for the device, so a slow reader gets a fresh frame instead of the
oldest one queued in the driver's or the network's buffers. ``seq`` is the frame's number
since the camera was opened: the same ``seq`` is the same frame, and a gap means frames came
that nobody read. A video file is paced at its own frame rate (and rewound at its end when
``loop`` is set). A camera that stops delivering (read failures, or no new frame for
``unplugged_after_s``) makes :meth:`~GelSightCamera.read` raise :class:`HardwareError`.
"""

from __future__ import annotations

import threading
import time
import warnings
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np

from cabletree.backends.base import TactileSensor
from cabletree.errors import ConfigError, HardwareError
from cabletree.types import SensorGeometry, TactileFrame

if TYPE_CHECKING:
    from cabletree.perception.calibration import Calibration

__all__ = ["CameraSettingsWarning", "GelSightCamera"]

_DEVICE_RETRIES = 3
"""Consecutive failed reads of a device before it counts as unplugged."""
_RATE_WINDOW = 30
"""Grab times kept for :attr:`GelSightCamera.measured_fps`."""
_DEFAULT_FPS = 30.0


class CameraSettingsWarning(UserWarning):
    """A camera does not run with the settings asked of it (resolution, frame rate, format)."""


def _fourcc_text(code: float) -> str | None:
    value = int(code)
    if value <= 0:
        return None
    text = "".join(chr((value >> (8 * i)) & 0xFF) for i in range(4))
    return text if text.isprintable() else None


def _positive(value: float) -> float | None:
    return float(value) if value > 0 else None


def _reported(value: float) -> float | None:
    """A property OpenCV read back; None for its "not supported" answers (-1, 0, NaN)."""
    return float(value) if np.isfinite(value) and value not in (-1.0, 0.0) else None


class GelSightCamera(TactileSensor):
    """A GelSight camera read with OpenCV by a grab thread (see the module docstring).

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
        width: capture width asked of the camera (None = the camera's own).
        height: capture height asked of the camera (None = the camera's own).
        fps: frame rate asked of the camera; a video file without a rate plays at it.
        fourcc: pixel format asked of the camera (``"MJPG"``, ``"YUYV"``).
        exposure: fixed exposure in the camera's units (V4L2: 100 us); None = automatic.
        white_balance: fixed white balance, kelvin; None = automatic.
        open_timeout_s: bound on opening a stream and on waiting for the first frame.
        read_timeout_s: bound on one read of a stream.
        unplugged_after_s: :meth:`read` fails when no new frame came for this long (for a
            video file, at least three of its frame periods).

    Attributes:
        actual_width, actual_height: the resolution the camera reports after configuring.
        actual_fps: the frame rate it reports (None if it reports none).
        actual_fourcc: the pixel format it reports (None if it reports none).
        actual_buffer_size: its driver's frame queue length (None where not supported).
        actual_exposure, actual_white_balance: what it reports (None if not reported or not
            asked for).
        frames: new frames returned by :meth:`read` and :meth:`read_next`.
        dropped: of those, frames older than two frame periods when read.
        grabbed: frames the grab thread received.

    Raises:
        HardwareError: the source cannot be opened or gives no frame.
    """

    def __init__(self, source: int | str, name: str = "moving", *,
                 geometry: SensorGeometry | None = None, crop_px: int = 0,
                 reference_frames: int = 5, loop: bool = True,
                 now: Callable[[], float] = time.monotonic, calibration: str | None = None,
                 width: int | None = None, height: int | None = None,
                 fps: float | None = None, fourcc: str | None = None,
                 exposure: float | None = None, white_balance: float | None = None,
                 open_timeout_s: float = 5.0, read_timeout_s: float = 1.0,
                 unplugged_after_s: float = 0.4):
        super().__init__(name, geometry or SensorGeometry())
        self.source = source
        self.crop_px = int(crop_px)
        self.loop = loop
        self._now = now
        self._reference: TactileFrame | None = None
        self._calibration_path = calibration
        self._calibration: Calibration | None = None
        self._is_file = isinstance(source, str) and "://" not in source
        self._is_stream = isinstance(source, str) and "://" in source
        for label, value in (("open_timeout_s", open_timeout_s),
                             ("read_timeout_s", read_timeout_s),
                             ("unplugged_after_s", unplugged_after_s)):
            if not value > 0:
                raise ValueError(f"{self.where}: {label} must be > 0, got {value!r}")
        if fourcc is not None and len(fourcc) != 4:
            raise ValueError(f"{self.where}: fourcc must have 4 characters, got {fourcc!r}")
        self.open_timeout_s = float(open_timeout_s)
        self.read_timeout_s = float(read_timeout_s)
        self.unplugged_after_s = float(unplugged_after_s)
        self.requested = {"width": width, "height": height, "fps": fps, "fourcc": fourcc,
                          "exposure": exposure, "white_balance": white_balance}
        self.frames = 0
        self.dropped = 0
        self.grabbed = 0
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._latest: TactileFrame | None = None
        self._latest_mono = 0.0
        self._grab_times: deque[float] = deque(maxlen=_RATE_WINDOW)
        self._failure: str | None = None
        self._last_read_seq = 0
        self._closed = False
        self._thread: threading.Thread | None = None
        self._cap = self._open()
        try:
            self._configure(self._cap)
            self._thread = threading.Thread(target=self._run, args=(self._cap,),
                                            name=f"gelsight-{name}", daemon=True)
            self._thread.start()
            if reference_frames > 0:
                self.capture_reference(reference_frames)
        except BaseException:
            self.close()
            raise

    # ------------------------------------------------------------------ opening
    @property
    def where(self) -> str:
        """``"moving GelSight camera (device 0)"``, for messages."""
        kind = "device" if isinstance(self.source, int) else (
            "file" if self._is_file else "stream")
        return f"{self.name} GelSight camera ({kind} {self.source})"

    def _open(self) -> cv2.VideoCapture:
        if self._is_file and not Path(self.source).is_file():
            raise HardwareError(f"{self.where}: video file not found")
        t0 = time.monotonic()
        if self._is_stream:
            params = [cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, round(self.open_timeout_s * 1000),
                      cv2.CAP_PROP_READ_TIMEOUT_MSEC, round(self.read_timeout_s * 1000)]
            cap = cv2.VideoCapture(self.source, cv2.CAP_FFMPEG, params)
        else:
            cap = cv2.VideoCapture(self.source)
        if not cap.isOpened():
            cap.release()
            waited = time.monotonic() - t0
            if self._is_stream and waited >= 0.9 * self.open_timeout_s:
                raise HardwareError(f"{self.where}: no answer within the open timeout of "
                                    f"{self.open_timeout_s:g} s")
            raise HardwareError(f"{self.where}: OpenCV cannot open it")
        return cap

    def _configure(self, cap: cv2.VideoCapture) -> None:
        """Apply the requested settings, read back what the camera reports, warn on mismatch."""
        req = self.requested
        device = isinstance(self.source, int)
        if req["fourcc"] is not None:
            cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter_fourcc(*req["fourcc"]))
        if req["width"] is not None:
            cap.set(cv2.CAP_PROP_FRAME_WIDTH, float(req["width"]))
        if req["height"] is not None:
            cap.set(cv2.CAP_PROP_FRAME_HEIGHT, float(req["height"]))
        if req["fps"] is not None and not self._is_file:
            cap.set(cv2.CAP_PROP_FPS, float(req["fps"]))
        cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)
        if device:
            v4l2 = cap.getBackendName() == "V4L2"
            manual, auto = (1.0, 3.0) if v4l2 else (0.25, 0.75)
            if req["exposure"] is None:
                cap.set(cv2.CAP_PROP_AUTO_EXPOSURE, auto)
            elif not (cap.set(cv2.CAP_PROP_AUTO_EXPOSURE, manual)
                      and cap.set(cv2.CAP_PROP_EXPOSURE, float(req["exposure"]))):
                self._warn(f"exposure {req['exposure']:g} not accepted")
            if req["white_balance"] is None:
                cap.set(cv2.CAP_PROP_AUTO_WB, 1.0)
            elif not (cap.set(cv2.CAP_PROP_AUTO_WB, 0.0)
                      and cap.set(cv2.CAP_PROP_WB_TEMPERATURE, float(req["white_balance"]))):
                self._warn(f"white balance {req['white_balance']:g} K not accepted")
        self.actual_width = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH))
        self.actual_height = int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        self.actual_fps = _positive(cap.get(cv2.CAP_PROP_FPS))
        self.actual_fourcc = _fourcc_text(cap.get(cv2.CAP_PROP_FOURCC))
        self.actual_buffer_size = _positive(cap.get(cv2.CAP_PROP_BUFFERSIZE))
        self.actual_exposure = _reported(cap.get(cv2.CAP_PROP_EXPOSURE)) if device else None
        self.actual_white_balance = (_positive(cap.get(cv2.CAP_PROP_WB_TEMPERATURE))
                                     if device else None)
        w, h = req["width"], req["height"]
        if (w is not None and w != self.actual_width) or (h is not None
                                                          and h != self.actual_height):
            self._warn(f"asked for {w or self.actual_width}x{h or self.actual_height}, the camera "
                       f"gives {self.actual_width}x{self.actual_height}")
        # a stream's rate is a guess of the demuxer: measured_fps is the stream's real rate
        if req["fps"] is not None and not self._is_stream:
            actual = self.actual_fps or 0.0
            if abs(actual - req["fps"]) > 0.01 * req["fps"]:
                self._warn(f"asked for {req['fps']:g} fps, the camera gives {actual:g} fps")
        if req["fourcc"] is not None and self.actual_fourcc != req["fourcc"] and not self._is_file:
            self._warn(f"asked for the {req['fourcc']} format, the camera gives "
                       f"{self.actual_fourcc or 'an unreported one'}")
        c = self.crop_px
        if self.actual_width > 0 and self.actual_height > 0 and (
                2 * c >= min(self.actual_width, self.actual_height)):
            raise HardwareError(f"{self.where}: crop of {c} px leaves nothing of a "
                                f"{self.actual_width}x{self.actual_height} image")

    def _warn(self, what: str) -> None:
        warnings.warn(f"{self.where}: {what}", CameraSettingsWarning, stacklevel=4)

    # ------------------------------------------------------------------ grab thread
    @property
    def _file_period_s(self) -> float:
        fps = self.actual_fps if self.actual_fps and self.actual_fps <= 1000 else (
            self.requested["fps"] or _DEFAULT_FPS)
        return 1.0 / fps

    def _run(self, cap: cv2.VideoCapture) -> None:
        period = self._file_period_s
        due = time.monotonic()
        failures = 0
        try:
            while not self._stop.is_set():
                if self._is_file:
                    wait = due - time.monotonic()
                    if wait > 0 and self._stop.wait(wait):
                        break
                ok, bgr = cap.read()
                if (not ok or bgr is None) and self._is_file and self.loop and self.grabbed:
                    cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
                    ok, bgr = cap.read()
                if not ok or bgr is None:
                    failures += 1
                    if isinstance(self.source, int) and failures < _DEVICE_RETRIES:
                        self._stop.wait(0.01)
                        continue
                    ended = "the file ended" if self._is_file else (
                        "camera unplugged or stream ended")
                    self._fail(f"{self.where}: no frame ({ended})")
                    return
                failures = 0
                t = time.monotonic()
                stamp = self._now()
                image = self.prepare(bgr)
                with self._cond:
                    self.grabbed += 1
                    self._latest = TactileFrame(image=image, stamp_s=stamp, seq=self.grabbed,
                                                sensor=self.name)
                    self._latest_mono = t
                    self._grab_times.append(t)
                    self._cond.notify_all()
                if self._is_file:
                    due = max(due + period, t - period)
        except HardwareError as exc:
            self._fail(str(exc))
        except Exception as exc:  # an OpenCV failure must reach the reader, not vanish
            self._fail(f"{self.where}: {type(exc).__name__}: {exc}")
        finally:
            cap.release()

    def _fail(self, message: str) -> None:
        with self._cond:
            if self._failure is None:
                self._failure = message
            self._cond.notify_all()

    # ------------------------------------------------------------------ reading
    @property
    def measured_fps(self) -> float | None:
        """Frame rate over the last grabs (None before two frames)."""
        with self._cond:
            times = list(self._grab_times)
        if len(times) < 2 or times[-1] <= times[0]:
            return None
        return (len(times) - 1) / (times[-1] - times[0])

    @property
    def frame_period_s(self) -> float:
        """The camera's frame period: measured once five frames came, else as reported."""
        with self._cond:
            enough = len(self._grab_times) >= 6
        measured = self.measured_fps if enough else None
        fps = measured or self.actual_fps or self.requested["fps"] or _DEFAULT_FPS
        return 1.0 / fps

    @property
    def _silence_limit_s(self) -> float:
        if self._is_file:
            return max(self.unplugged_after_s, 3.0 * self._file_period_s)
        return self.unplugged_after_s

    def _check(self) -> None:
        """Raise if the camera is closed, failed, or silent for too long (lock held)."""
        if self._closed:
            raise HardwareError(f"{self.where}: the camera is closed")
        if self._failure is not None:
            raise HardwareError(self._failure)
        if self._latest is not None:
            silent = time.monotonic() - self._latest_mono
            if silent > self._silence_limit_s:
                raise HardwareError(f"{self.where}: no new frame for {silent:.2f} s (camera "
                                    f"unplugged or stalled; limit {self._silence_limit_s:g} s)")

    def _wait(self, after_seq: int, timeout_s: float) -> TactileFrame:
        """The newest frame numbered above ``after_seq``, within ``timeout_s`` (lock held)."""
        deadline = time.monotonic() + timeout_s
        while True:
            self._check()
            if self._latest is not None and self._latest.seq > after_seq:
                return self._latest
            left = deadline - time.monotonic()
            if left <= 0:
                what = "no first frame" if self._latest is None else "no new frame"
                raise HardwareError(f"{self.where}: {what} within {timeout_s:g} s")
            self._cond.wait(min(left, 0.05))

    def _deliver(self, frame: TactileFrame) -> TactileFrame:
        if frame.seq != self._last_read_seq:
            self._last_read_seq = frame.seq
            self.frames += 1
            if time.monotonic() - self._latest_mono > 2.0 * self.frame_period_s:
                self.dropped += 1
        return frame

    def read(self) -> TactileFrame:
        """The newest frame, without waiting for the device.

        The first read waits for the first frame (up to ``open_timeout_s``). The same
        ``seq`` as the previous read means no new frame arrived in between.

        Raises:
            HardwareError: the camera is closed, failed, or sent no new frame for
                ``unplugged_after_s``.
        """
        with self._cond:
            if self._latest is None:
                return self._deliver(self._wait(0, self.open_timeout_s))
            self._check()
            return self._deliver(self._latest)

    def read_next(self, timeout_s: float | None = None) -> TactileFrame:
        """The next new frame: waits for a frame newer than the previous read.

        Args:
            timeout_s: bound on the wait (default: ``open_timeout_s`` for the first frame,
                else the unplugged limit).

        Raises:
            HardwareError: as :meth:`read`, or no new frame within the bound.
        """
        with self._cond:
            if timeout_s is None:
                timeout_s = (self.open_timeout_s if self._latest is None
                             else self._silence_limit_s)
            return self._deliver(self._wait(self._last_read_seq, timeout_s))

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

    def capture_reference(self, frames: int = 5) -> TactileFrame:
        """Average ``frames`` new frames into the no-contact reference (nothing may touch the gel).

        The frames do not count as reads (:attr:`frames`, the ``seq`` of the last read).

        Args:
            frames: how many frames to average (noise drops with the square root).

        Returns:
            The new reference frame.

        Raises:
            HardwareError: the camera gives no frame.
        """
        acc = np.zeros((self.geometry.height_px, self.geometry.width_px, 3), np.float64)
        n = max(1, frames)
        with self._cond:
            seq = self._latest.seq if self._latest is not None else 0
            for _ in range(n):
                first = self._latest is None
                frame = self._wait(seq, self.open_timeout_s if first else self._silence_limit_s)
                acc += frame.image
                seq = frame.seq
        image = np.clip(np.rint(acc / n), 0, 255).astype(np.uint8)
        self._reference = TactileFrame(image=image, stamp_s=self._now(), seq=0, sensor=self.name)
        return self._reference

    def reference(self) -> TactileFrame:
        """The no-contact reference frame (captured on first use if not yet)."""
        if self._reference is None:
            return self.capture_reference()
        return self._reference

    @property
    def calibration(self) -> Calibration | None:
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
        """Stop the grab thread and release the camera (idempotent).

        The grab thread releases the capture when it ends; a device hung inside a read is
        released when that read returns.
        """
        with self._cond:
            if self._closed:
                return
            self._closed = True
            self._stop.set()
            self._cond.notify_all()
        if self._thread is None:
            self._cap.release()
            return
        if self._thread is not threading.current_thread():
            self._thread.join(timeout=self.read_timeout_s + 1.0)

    def __enter__(self) -> GelSightCamera:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
