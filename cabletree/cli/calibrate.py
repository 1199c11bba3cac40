"""``cabletree calibrate gripper | tactile | landmark``: a new set-up's calibrations, written
into its hardware file (comments kept, :mod:`cabletree.config_edit`).

- ``gripper``: the fingers close at a low current on gauge blocks of known widths; a least
  squares line through (width, ticks) gives ``zero_offset_ticks`` and ``m_per_tick``, which
  must map the file's width range into one servo turn (0..4095).
- ``tactile``: the no-contact reference, then ball presses of a known radius; the
  colour -> slope table (:mod:`cabletree.perception.calibration`) is saved, its file named in
  the sensor's section, and its residual on the presses reported.
- ``landmark``: freedrive; the operator places the TCP at the fixture and presses Enter; the
  TCP pose is written under ``landmarks:``.

Every step the operator does is prompted on stdout and confirmed on stdin (Enter), so a
script can drive the commands through a pipe; ``--widths`` and ``--frames`` replace the
prompts' input.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from cabletree.errors import ConfigError, HardwareError

__all__ = ["add_parser", "fit_gripper"]

GAUGE_CURRENT_MA = 150.0
"""The current the fingers close on a gauge with (a light squeeze)."""
SETTLE_TICKS = 1
SETTLE_S = 0.25
SETTLE_TIMEOUT_S = 10.0
TICKS_PER_TURN = 4096
TACTILE_PRESSES = 8
LANDMARK_SETTLE_S = 0.1
"""Wait after the operator's Enter before the pose is read (a dozen RTDE packages)."""


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register ``calibrate`` and its subcommands."""
    p = subparsers.add_parser(
        "calibrate", help="calibrate a gripper, a tactile sensor or a landmark",
        description="Calibrations of a new set-up, each written into the hardware file with "
        "its comments kept. The operator's steps are prompted; Enter confirms each. Exit 0 "
        "when written, 2 on a bad input, an unreachable part or a fit that does not hold.")
    sub = p.add_subparsers(title="calibrations", metavar="WHAT")
    g = sub.add_parser(
        "gripper", help="fit zero_offset_ticks and m_per_tick from gauge widths",
        description="For each gauge block: the fingers open, the operator places the gauge, "
        "the fingers close on it at a low current and the servo position is read. A least "
        "squares line through (width, ticks) gives zero_offset_ticks and m_per_tick.")
    g.add_argument("--hardware", metavar="FILE", required=True, help="hardware file")
    g.add_argument("--which", choices=("moving", "fixed"), required=True, help="which gripper")
    g.add_argument("--widths", metavar="M,M,...",
                   help="the gauge widths in metres, comma-separated (default: asked for)")
    g.add_argument("--current-ma", type=float, default=GAUGE_CURRENT_MA, metavar="MA",
                   help=f"closing current on a gauge (default {GAUGE_CURRENT_MA:g})")
    g.set_defaults(func=_gripper)
    t = sub.add_parser(
        "tactile", help="ball-press calibration of a GelSight sensor",
        description="Capture the no-contact reference, then ball presses (prompted; or "
        "recorded frames with --frames DIR: reference.png and press_*.png), fit the colour -> "
        "slope table, save it and name it in the sensor's section; report the residual.")
    t.add_argument("--hardware", metavar="FILE", required=True, help="hardware file")
    t.add_argument("--which", choices=("moving", "fixed"), required=True, help="which sensor")
    t.add_argument("--ball-radius", type=float, required=True, metavar="M",
                   help="radius of the calibration ball, m")
    t.add_argument("--frames", metavar="DIR", help="recorded frames instead of the camera")
    t.add_argument("--presses", type=int, default=TACTILE_PRESSES, metavar="N",
                   help=f"presses to capture from the camera (default {TACTILE_PRESSES})")
    t.add_argument("--output", metavar="FILE.npz",
                   help="calibration file (default: the section's, or calibration/NAME.npz "
                        "beside the hardware file)")
    t.set_defaults(func=_tactile)
    m = sub.add_parser(
        "landmark", help="record a fixture pose by hand-guiding the arm",
        description="Freedrive the arm (teach mode); the operator places the TCP at the "
        "fixture; Enter records the TCP pose into the file's landmarks.")
    m.add_argument("--hardware", metavar="FILE", required=True, help="hardware file")
    m.add_argument("--name", choices=("jack", "fixed_gripper"), required=True,
                   help="which landmark")
    m.set_defaults(func=_landmark)
    p.set_defaults(func=lambda args: (p.print_help(), 0)[1])


def _say(text: str) -> None:
    print(text, flush=True)


def _ask(prompt: str) -> str:
    """Prompt on stdout and read one line of stdin.

    Raises:
        ConfigError: stdin ended before an answer.
    """
    _say(prompt)
    line = sys.stdin.readline()
    if not line:
        raise ConfigError(f"no answer on stdin to: {prompt}")
    return line.strip()


# ----------------------------------------------------------------------------- gripper


def fit_gripper(widths_m: list[float], ticks: list[float]) -> tuple[float, float, float]:
    """Least squares ``ticks = zero_offset_ticks + width / m_per_tick``.

    Args:
        widths_m: gauge widths.
        ticks: the servo positions closed on them.

    Returns:
        ``(zero_offset_ticks, m_per_tick, rms_residual_m)``.

    Raises:
        ConfigError: fewer than two distinct widths, or positions that do not change.
    """
    w, t = np.asarray(widths_m, float), np.asarray(ticks, float)
    if len(set(widths_m)) < 2:
        raise ConfigError("a gripper calibration needs at least two different gauge widths")
    a = np.column_stack([t, np.ones_like(t)])  # width = m_per_tick * ticks + b
    (m_per_tick, b), *_ = np.linalg.lstsq(a, w, rcond=None)
    if not (math.isfinite(m_per_tick) and abs(m_per_tick) > 1e-12):
        raise ConfigError(f"the servo positions {ticks} do not change with the widths "
                          f"{widths_m}: is the servo coupled to the fingers?")
    residual = float(np.sqrt(np.mean((a @ [m_per_tick, b] - w) ** 2)))
    return float(-b / m_per_tick), float(m_per_tick), residual


class _GaugeServo:
    """One servo driven directly for the calibration: current-based position mode, a low
    goal current, goals and present positions; torque off at the end."""

    def __init__(self, port: str, baudrate: int, dxl_id: int, current_ma: float):
        from cabletree.backends.real.gripper import open_bus

        self.where = f"Dynamixel id {dxl_id} on {port}"
        self.id = dxl_id
        self.bus = open_bus(port, baudrate)
        self.ph, self.port = self.bus.ph, self.bus.handler
        self.current_ma = current_ma

    def _do(self, what: str, call: Any) -> Any:
        from dynamixel_sdk import COMM_SUCCESS

        for _ in range(3):
            out = call()
            if out[-2] == COMM_SUCCESS and out[-1] & 0x7F == 0:
                if out[-1] & 0x80:
                    raise HardwareError(f"{self.where}: hardware error latched (Alert bit) "
                                        f"during {what}; see 'cabletree hardware check'")
                return out[0] if len(out) == 3 else None
        raise HardwareError(f"{self.where}: {what} failed: "
                            f"{self.ph.getTxRxResult(out[-2]).strip()}")

    def start(self) -> None:
        from cabletree.backends.real.gripper import (
            ADDR,
            CURRENT_MA_PER_UNIT,
            OPERATING_MODE_CURRENT_POSITION,
        )

        ph, port, i = self.ph, self.port, self.id
        self._do("ping", lambda: ph.ping(port, i))
        units = max(1, round(self.current_ma / CURRENT_MA_PER_UNIT))
        self._do("torque off", lambda: ph.write1ByteTxRx(port, i, ADDR.torque_enable, 0))
        self._do("operating mode", lambda: ph.write1ByteTxRx(
            port, i, ADDR.operating_mode, OPERATING_MODE_CURRENT_POSITION))
        self._do("goal current", lambda: ph.write2ByteTxRx(port, i, ADDR.goal_current, units))
        self._do("profile velocity", lambda: ph.write4ByteTxRx(port, i, ADDR.profile_velocity,
                                                               200))
        self._do("goal position", lambda: ph.write4ByteTxRx(port, i, ADDR.goal_position,
                                                            self.position()))
        self._do("torque on", lambda: ph.write1ByteTxRx(port, i, ADDR.torque_enable, 1))

    def position(self) -> int:
        from cabletree.backends.real.gripper import ADDR

        raw = int(self._do("present position", lambda: self.ph.read4ByteTxRx(
            self.port, self.id, ADDR.present_position)))
        return raw - (1 << 32) if raw >= 1 << 31 else raw

    def go(self, ticks: int) -> int:
        """Send a goal and wait until the fingers stop (at it, or on a gauge)."""
        from cabletree.backends.real.gripper import ADDR

        goal = int(min(TICKS_PER_TURN - 1, max(0, ticks)))
        self._do("goal position", lambda: self.ph.write4ByteTxRx(self.port, self.id,
                                                                 ADDR.goal_position, goal))
        t0 = time.monotonic()
        last, since = self.position(), time.monotonic()
        while time.monotonic() - t0 < SETTLE_TIMEOUT_S:
            time.sleep(0.02)
            now = self.position()
            if abs(now - last) > SETTLE_TICKS:
                last, since = now, time.monotonic()
            elif time.monotonic() - since >= SETTLE_S:
                return now
        raise HardwareError(f"{self.where}: the fingers did not come to rest within "
                            f"{SETTLE_TIMEOUT_S:g} s")

    def close(self) -> None:
        from cabletree.backends.real.gripper import ADDR

        try:
            self.ph.write1ByteTxRx(self.port, self.id, ADDR.torque_enable, 0)
        finally:
            self.bus.release()


def _widths(args: argparse.Namespace) -> list[float] | None:
    if args.widths is None:
        return None
    try:
        widths = [float(w) for w in args.widths.split(",") if w.strip()]
    except ValueError:
        raise ConfigError(f"--widths: expected metres separated by commas, got "
                          f"{args.widths!r}") from None
    if len(widths) < 2 or not all(math.isfinite(w) and 0.0 <= w < 0.5 for w in widths):
        raise ConfigError(f"--widths: expected at least two widths in metres (0 .. 0.5), got "
                          f"{args.widths!r}")
    return widths


def _number(value: Any, default: float) -> float:
    ok = isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
    return float(value) if ok else default


def _gripper(args: argparse.Namespace) -> int:
    from cabletree.backends.real.config import parse_gripper
    from cabletree.config import load_mapping
    from cabletree.config_edit import set_values

    if not (math.isfinite(args.current_ma) and 0.0 < args.current_ma <= 1000.0):
        raise ConfigError(f"--current-ma must be in (0, 1000], got {args.current_ma:g}")
    given = _widths(args)
    key = f"{args.which}_gripper"
    data, _ = load_mapping(args.hardware, what="hardware file")
    section = data.get(key)
    if not isinstance(section, dict):
        raise ConfigError("missing (required section)", args.hardware, key)
    if section.get("kind") not in (None, "dynamixel"):
        raise ConfigError("calibrate gripper drives a Dynamixel servo", args.hardware,
                          f"{key}.kind")
    base = Path(args.hardware).resolve().parent
    # the calibration is being made: the section's own may not fit one turn yet, so the rest
    # of the section is validated with a placeholder, and its values only guide the fingers
    probe = {k: v for k, v in section.items() if k not in ("zero_offset_ticks", "m_per_tick")}
    probe.update(zero_offset_ticks=0.0,
                 m_per_tick=max(_number(section.get("max_width_m"), 0.1), 1e-3) / 4000.0)
    cfg = parse_gripper(probe, args.which, base, args.hardware)
    lim = cfg.limits
    zero_guess = _number(section.get("zero_offset_ticks"), 50.0)
    m_guess = _number(section.get("m_per_tick"), 2.5e-5) or 2.5e-5
    open_ticks = round(zero_guess + lim.max_width_m / m_guess)
    closed_ticks = round(zero_guess + lim.min_width_m / m_guess
                         - 0.02 * (open_ticks - zero_guess))
    servo = _GaugeServo(cfg.port, cfg.baudrate, cfg.id, args.current_ma)
    widths: list[float] = []
    ticks: list[float] = []
    try:
        servo.start()
        _say(f"{args.which} gripper ({servo.where}): closing at {args.current_ma:g} mA on "
             "each gauge")
        i = 0
        while True:
            if given is not None:
                if i >= len(given):
                    break
                width = given[i]
            else:
                answer = _ask(f"gauge {i + 1}: its width in mm (an empty line when done):")
                if not answer:
                    break
                try:
                    width = float(answer) / 1000.0
                except ValueError:
                    raise ConfigError(f"gauge {i + 1}: not a width in mm: {answer!r}") from None
            servo.go(open_ticks)
            _ask(f"place the {width * 1e3:g} mm gauge between the fingers, then press Enter")
            at = servo.go(closed_ticks)
            _say(f"  {width * 1e3:g} mm: {at} ticks")
            widths.append(width)
            ticks.append(float(at))
            i += 1
        servo.go(open_ticks)
        _say("fingers open: remove the gauge")
    finally:
        servo.close()
    zero, m_per_tick, residual = fit_gripper(widths, ticks)
    lo = zero + lim.min_width_m / m_per_tick
    hi = zero + lim.max_width_m / m_per_tick
    if abs(hi - lo) > TICKS_PER_TURN - 1 or min(lo, hi) < 0 or max(lo, hi) > TICKS_PER_TURN - 1:
        raise ConfigError(
            f"the fit (zero_offset_ticks {zero:.1f}, m_per_tick {m_per_tick:.6g}) maps "
            f"{lim.min_width_m:g}..{lim.max_width_m:g} m to ticks {lo:.0f}..{hi:.0f}, not "
            f"within one turn 0..{TICKS_PER_TURN - 1}: remount the servo horn or lower "
            f"max_width_m; the file was not changed", args.hardware, key)
    values = {f"{key}.zero_offset_ticks": round(zero, 1),
              f"{key}.m_per_tick": float(f"{m_per_tick:.6g}")}
    set_values(args.hardware, values)
    _say(f"{key}: zero_offset_ticks {values[f'{key}.zero_offset_ticks']:g}, m_per_tick "
         f"{values[f'{key}.m_per_tick']:.6g} from {len(widths)} gauges (rms residual "
         f"{residual * 1e6:.1f} um); widths {lim.min_width_m:g}..{lim.max_width_m:g} m are "
         f"ticks {lo:.0f}..{hi:.0f}; written to {args.hardware}")
    return 0


# ----------------------------------------------------------------------------- tactile


def _read_rgb(path: Path) -> np.ndarray:
    import cv2

    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise ConfigError("cannot read the image", str(path))
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def _recorded(frames: str, shape: tuple[int, int, int]) -> tuple[np.ndarray, list[np.ndarray]]:
    d = Path(frames)
    ref = d / "reference.png"
    presses = sorted(d.glob("press_*.png"))
    if not ref.is_file():
        raise ConfigError("no reference.png (the no-contact frame)", str(d))
    if not presses:
        raise ConfigError("no press_*.png (the ball presses)", str(d))
    images = [_read_rgb(ref), *(_read_rgb(p) for p in presses)]
    for p, image in zip([ref, *presses], images, strict=True):
        if image.shape != shape:
            raise ConfigError(f"expected {shape[1]} x {shape[0]} frames (as the sensor gives "
                              f"them), got {image.shape[1]} x {image.shape[0]}", str(p))
    return images[0], images[1:]


def _captured(s: Any, name: str, n: int) -> tuple[np.ndarray, list[np.ndarray]]:
    from cabletree.backends.real.tactile import GelSightCamera
    from cabletree.types import SensorGeometry

    if n < 1:
        raise ConfigError(f"--presses must be at least 1, got {n}")
    cam = GelSightCamera(s.source, name, geometry=SensorGeometry(mm_per_px=s.mm_per_px),
                         crop_px=s.crop_px, reference_frames=0, width=s.width, height=s.height,
                         fps=s.fps, fourcc=s.fourcc, exposure=s.exposure,
                         white_balance=s.white_balance, open_timeout_s=s.open_timeout_s,
                         read_timeout_s=s.read_timeout_s, unplugged_after_s=s.unplugged_after_s)
    try:
        _ask("keep the gel untouched, then press Enter (the reference)")
        reference = cam.capture_reference(max(s.reference_frames, 5)).image
        presses = []
        for i in range(n):
            _ask(f"press {i + 1} of {n}: press the ball into the gel (a new place and depth "
                 "each time, inside the pad), hold it, then press Enter")
            presses.append(cam.read_next(s.read_timeout_s).image)
        return reference, presses
    finally:
        cam.close()


def _tactile(args: argparse.Namespace) -> int:
    from cabletree.backends.real.config import parse_sensor
    from cabletree.config import load_mapping
    from cabletree.config_edit import set_values
    from cabletree.perception.calibration import calibrate, downsample, press_slopes
    from cabletree.perception.calibration import estimate_press as measure
    from cabletree.types import BallPress, SensorGeometry

    radius = args.ball_radius
    if not (math.isfinite(radius) and 0.0 < radius <= 0.05):
        raise ConfigError(f"--ball-radius must be in (0, 0.05] m, got {radius:g}")
    data, _ = load_mapping(args.hardware, what="hardware file")
    section = (data.get("sensors") or {}).get(args.which)
    if not isinstance(section, dict):
        raise ConfigError("missing (required section)", args.hardware, f"sensors.{args.which}")
    base = Path(args.hardware).resolve().parent
    # the calibration is being made: the section's own (perhaps missing) file is not needed
    s = parse_sensor({k: v for k, v in section.items() if k != "calibration"}, args.which,
                     base, args.hardware)
    geometry = SensorGeometry(mm_per_px=s.mm_per_px)
    shape = (geometry.height_px, geometry.width_px, 3)
    if args.frames:
        reference, images = _recorded(args.frames, shape)
    else:
        reference, images = _captured(s, args.which, args.presses)
    unknown = BallPress(math.nan, math.nan, radius, math.nan)
    calib = calibrate([(image, unknown) for image in images], reference, geometry)
    errors, pixels = 0.0, 0
    for image in images:
        press = measure(image, reference, radius, geometry)
        small = downsample(image, calib.scale)
        known, gx, gy = press_slopes(press, small.shape[:2], calib.step_m)
        ex, ey = calib.slopes(small)
        errors += float(np.sum((ex - gx)[known] ** 2 + (ey - gy)[known] ** 2))
        pixels += int(np.count_nonzero(known))
    residual = math.sqrt(errors / max(pixels, 1))
    rel = args.output or section.get("calibration") or f"calibration/{args.which}.npz"
    out = Path(rel) if Path(rel).is_absolute() else base / rel
    out.parent.mkdir(parents=True, exist_ok=True)
    calib.save(out)
    set_values(args.hardware, {f"sensors.{args.which}.calibration": str(rel)})
    _say(f"sensors.{args.which}: calibration from {len(images)} presses of a "
         f"{radius * 1e3:g} mm ball: rms slope residual {residual:.3f} on the presses' known "
         f"pixels; saved to {out}, named in {args.hardware}")
    return 0


# ----------------------------------------------------------------------------- landmark


def _landmark(args: argparse.Namespace) -> int:
    from cabletree.backends.real.arm import URArm
    from cabletree.backends.real.config import parse_arm
    from cabletree.config import load_mapping
    from cabletree.config_edit import set_values

    data, _ = load_mapping(args.hardware, what="hardware file")
    section = data.get("arm")
    if not isinstance(section, dict):
        raise ConfigError("missing (required section)", args.hardware, "arm")
    if section.get("kind") not in (None, "ur"):
        raise ConfigError("calibrate landmark hand-guides a UR arm (teach mode)", args.hardware,
                          "arm.kind")
    a = parse_arm(section, Path(args.hardware).resolve().parent, args.hardware)
    arm = URArm(a.host, a.frequency_hz, connect_timeout_s=a.connect_timeout_s,
                watchdog_min_hz=a.watchdog_min_hz, stale_data_s=a.stale_data_s,
                unsafe_no_watchdog=a.unsafe_no_watchdog, tcp_offset=a.tcp_offset,
                payload_kg=a.payload_kg, payload_cog_m=a.payload_cog_m)
    try:
        arm.teach_mode()
        try:
            _ask(f"freedrive on: guide the TCP to the {args.name.replace('_', ' ')} by hand, "
                 "then press Enter to record its pose")
            time.sleep(LANDMARK_SETTLE_S)  # the pose of data streamed after the Enter
            pose = arm.tcp_pose()
        finally:
            arm.end_teach_mode()
    finally:
        arm.close()
    values = [round(float(v), 6) for v in pose.to_array()]
    set_values(args.hardware, {f"landmarks.{args.name}": values})
    _say(f"landmarks.{args.name}: {values} (TCP pose in the base frame) written to "
         f"{args.hardware}")
    return 0
