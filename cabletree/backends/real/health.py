"""The set-up check behind ``cabletree hardware check``: every part reached, nothing moved.

One :class:`Check` per part of the hardware file, each independent of the others: a part that
fails is reported and the next one is still checked, and every device a check opens is closed
again before the next starts.

- ``arm``: the controller answers on its three ports; on an e-series (5.6 and later) it is in
  remote control; the robot mode is RUNNING and the safety mode normal (or reduced); where the
  file gives ``tcp_offset`` or ``payload``, the controller's own match them (read back, never
  set: reading the TCP offset uploads ur_rtde's control script, which moves nothing).
- ``moving_gripper``, ``fixed_gripper``: the servo answers a ping at the file's rate; its
  model, baud rate, Return Delay Time, Hardware Error Status (decoded), torque and present
  position against the calibrated range, and the USB serial adapter's latency timer (Linux
  sysfs) where there is one. Only reads: no torque, no goal.
- ``sensor.moving``, ``sensor.fixed``: the camera opens and delivers; its resolution, the frame
  rate measured over a short spell, the age of the newest frame, and its calibration.
- ``files``: the hardware file loads, the files it names (calibrations, video sources) exist
  and parse, and both landmarks (``jack``, ``fixed_gripper``) are given.

Parts of a plugin's kind are built through the kind's factory and closed again.
"""

from __future__ import annotations

import contextlib
import re
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cabletree.backends.real.config import (
    ArmConfig,
    GripperConfig,
    HardwareConfig,
    PluginDevice,
    SensorConfig,
    load_hardware,
    parse_arm,
    parse_gripper,
    parse_sensor,
)
from cabletree.errors import CabletreeError, HardwareError

__all__ = ["CHECK_NAMES", "LANDMARKS", "Check", "check_arm", "check_files", "check_gripper",
           "check_hardware", "check_sensor"]

CHECK_NAMES = ("arm", "moving_gripper", "fixed_gripper", "sensor.moving", "sensor.fixed",
               "files")
"""The checks :func:`check_hardware` reports, in order."""

LANDMARKS = ("jack", "fixed_gripper")
"""The fixture poses the demo's trees move to."""

TCP_OFFSET_TOLERANCE = 1e-4
"""The controller's TCP offset must match the file's to this (m, rad)."""
PAYLOAD_TOLERANCE_KG = 1e-3
"""The controller's payload mass must match the file's to this."""
SENSOR_SAMPLE_S = 0.6
"""How long a sensor check watches the frames (its measured rate and the newest frame's age)."""
DXL_BAUD_CODES = {0: 9600, 1: 57600, 2: 115200, 3: 1000000, 4: 2000000, 5: 3000000,
                  6: 4000000, 7: 4500000}
"""The XM430's Baud Rate register (8): code -> bits per second."""
DXL_MODELS = {1020: "XM430-W350", 1030: "XM430-W210", 1120: "XM540-W290",
              1130: "XM540-W150"}
"""Servo models with the control table the gripper drives."""
_DXL_READ_ATTEMPTS = 3


@dataclass(frozen=True)
class Check:
    """The outcome of checking one part.

    Args:
        name: the part (:data:`CHECK_NAMES`).
        ok: whether it passed.
        detail: what was found, problems first.
    """

    name: str
    ok: bool
    detail: str

    def to_json(self) -> dict[str, Any]:
        """``{"name", "ok", "detail"}``."""
        return {"name": self.name, "ok": self.ok, "detail": self.detail}

    def line(self) -> str:
        """``PASS name: detail`` or ``FAIL name: detail``."""
        return f"{'PASS' if self.ok else 'FAIL'} {self.name}: {self.detail}"


def _outcome(name: str, problems: list[str], facts: list[str]) -> Check:
    return Check(name, not problems, "; ".join([*problems, *facts]) or "ok")


def _guarded(name: str, run: Callable[[], Check]) -> Check:
    """Run one check; a user-level error becomes its failure, so the next check still runs."""
    try:
        return run()
    except CabletreeError as exc:
        return Check(name, False, str(exc))
    except (RuntimeError, OSError, ValueError) as exc:  # a client library's own failure
        return Check(name, False, f"{type(exc).__name__}: {exc}")


# ----------------------------------------------------------------------------- arm


def _polyscope(text: str) -> tuple[int, int]:
    found = re.search(r"(\d+)\.(\d+)", text)
    return (int(found.group(1)), int(found.group(2))) if found else (0, 0)


def _after_colon(text: str) -> str:
    return text.split(":", 1)[-1].strip() or text.strip()


def check_arm(a: ArmConfig) -> Check:
    """Check the UR arm without moving it.

    Args:
        a: the arm's section.

    Returns:
        The ``arm`` check; an unreachable robot's detail names its host.
    """
    from cabletree.backends.real.arm import (
        ROBOT_MODE_RUNNING,
        ROBOT_MODES,
        SAFETY_MODES,
        URArm,
        probe_ur,
    )
    from cabletree.errors import SafetyError

    host = a.host
    try:
        version = probe_ur(host, min(a.connect_timeout_s, 2.0))
    except HardwareError as exc:
        return Check("arm", False, str(exc))
    problems: list[str] = []
    facts = [f"UR robot at {host}: controller {version} "
             f"({'e-series' if version.e_series else 'CB3'})"]
    from dashboard_client import DashboardClient

    dash = DashboardClient(host)
    try:
        dash.connect()
        poly = _polyscope(dash.polyscopeVersion())
        if poly >= (5, 6):
            if dash.isInRemoteControl():
                facts.append("remote control on")
            else:
                problems.append(f"UR robot at {host} is in local control: switch it to remote "
                                "control on the pendant (it ignores external scripts otherwise)")
        else:
            facts.append("remote control: not applicable (no remote/local switch before "
                         "PolyScope 5.6)")
        dash_mode = _after_colon(dash.robotmode())
        dash_safety = _after_colon(dash.safetystatus())
    except RuntimeError as exc:
        return Check("arm", False, f"UR robot at {host}: dashboard server: {exc}")
    finally:
        with contextlib.suppress(RuntimeError):
            dash.disconnect()
    import rtde_receive

    try:
        r = rtde_receive.RTDEReceiveInterface(host, -1.0, ["timestamp", "robot_mode",
                                                           "safety_mode"])
    except RuntimeError as exc:
        return Check("arm", False, f"UR robot at {host}: RTDE receive interface: {exc}")
    try:
        deadline = time.monotonic() + a.connect_timeout_s
        while r.getTimestamp() <= 0.0 and time.monotonic() < deadline:
            time.sleep(0.01)
        robot_mode, safety_mode = int(r.getRobotMode()), int(r.getSafetyMode())
    finally:
        with contextlib.suppress(RuntimeError):
            r.disconnect()
    mode_name = ROBOT_MODES.get(robot_mode, str(robot_mode))
    safety_name = SAFETY_MODES.get(safety_mode, str(safety_mode))
    if robot_mode != ROBOT_MODE_RUNNING:
        problems.append(f"robot mode {mode_name} (dashboard: {dash_mode}), not RUNNING: power "
                        "the arm on and release its brakes on the pendant")
    else:
        facts.append("robot mode RUNNING")
    if safety_mode not in (1, 2):
        problems.append(f"safety mode {safety_name} (dashboard: {dash_safety}): clear it on the "
                        "pendant ('cabletree hardware unlock' for a protective stop)")
    else:
        facts.append(f"safety mode {safety_name}")
    if a.tcp_offset is None and a.payload_kg is None:
        facts.append("TCP offset and payload: not in the file, not checked")
        return _outcome("arm", problems, facts)
    if problems:
        facts.append("TCP offset and payload: not checked (the robot is not ready)")
        return _outcome("arm", problems, facts)
    try:
        arm = URArm(host, a.frequency_hz, connect_timeout_s=a.connect_timeout_s,
                    watchdog_min_hz=a.watchdog_min_hz, stale_data_s=a.stale_data_s,
                    unsafe_no_watchdog=a.unsafe_no_watchdog)
    except (HardwareError, SafetyError) as exc:
        problems.append(str(exc))
        return _outcome("arm", problems, facts)
    try:
        offset, payload = arm.read_tool()
    finally:
        arm.close()
    _compare_tool(a, offset, payload, problems, facts)
    return _outcome("arm", problems, facts)


def _compare_tool(a: ArmConfig, offset: tuple[float, ...],
                  payload: tuple[float, tuple[float, ...]] | None, problems: list[str],
                  facts: list[str]) -> None:
    shown = [round(v, 5) for v in offset]
    if a.tcp_offset is not None:
        if all(abs(x - y) <= TCP_OFFSET_TOLERANCE for x, y in zip(offset, a.tcp_offset,
                                                                    strict=True)):
            facts.append(f"TCP offset {shown} as in the file")
        else:
            problems.append(f"the controller's TCP offset is {shown}, the file's arm.tcp_offset "
                            f"{list(a.tcp_offset)} (a run sets the file's)")
    if a.payload_kg is not None:
        if payload is None:
            facts.append("payload: the controller does not report it")
        elif abs(payload[0] - a.payload_kg) <= PAYLOAD_TOLERANCE_KG:
            facts.append(f"payload {payload[0]:g} kg as in the file")
        else:
            problems.append(f"the controller's payload is {payload[0]:g} kg, the file's "
                            f"arm.payload.mass_kg {a.payload_kg:g} kg (a run sets the file's)")


# ----------------------------------------------------------------------------- grippers


def check_gripper(g: GripperConfig, name: str, hardware_file: str = "FILE",
                  sysfs_root: str | Path = "/sys") -> Check:
    """Check one Dynamixel gripper by reading its servo (no torque, no goal).

    Args:
        g: the gripper's section.
        name: ``"moving"`` or ``"fixed"``.
        hardware_file: named in the advice of a failure.
        sysfs_root: where to look for the adapter's latency timer.

    Returns:
        The ``NAME_gripper`` check.
    """
    from dynamixel_sdk import COMM_SUCCESS

    from cabletree.backends.real.gripper import (
        ADDR,
        CALIBRATION_MARGIN,
        LOOP_PERIOD_S,
        _calibrated_ticks,
        adapter_latency_timer_ms,
        describe_hardware_error,
        grip_cycle_estimate_s,
        open_bus,
    )

    check = f"{name}_gripper"
    where = f"Dynamixel id {g.id} on {g.port}"
    bus = open_bus(g.port, g.baudrate)
    ph, handler = bus.ph, bus.handler

    def read(what: str, size: int, addr: int) -> int:
        fn = {1: ph.read1ByteTxRx, 2: ph.read2ByteTxRx, 4: ph.read4ByteTxRx}[size]
        result = 0
        for _ in range(_DXL_READ_ATTEMPTS):
            value, result, _error = fn(handler, g.id, addr)
            if result == COMM_SUCCESS:  # the Alert bit: Hardware Error Status says why
                return int(value)
        raise HardwareError(f"{where}: no answer reading {what}: "
                          f"{ph.getTxRxResult(result).strip()}")

    problems: list[str] = []
    facts: list[str] = []
    try:
        model = result = 0
        for _ in range(_DXL_READ_ATTEMPTS):
            model, result, _error = ph.ping(handler, g.id)
            if result == COMM_SUCCESS:
                break
        if result != COMM_SUCCESS:
            return Check(check, False, f"{where}: no answer to a ping at {g.baudrate} baud "
                         f"({ph.getTxRxResult(result).strip()}): check the id, the baud rate, "
                         "the cable and the servo's power")
        if model in DXL_MODELS:
            facts.append(f"{where}: {DXL_MODELS[model]} (model {model})")
        else:
            problems.append(f"{where}: model {model} is not one the gripper drives "
                            f"({', '.join(DXL_MODELS.values())})")
        baud_code = read("the baud rate", 1, 8)
        facts.append(f"baud rate {DXL_BAUD_CODES.get(baud_code, f'code {baud_code}')}")
        delay_us = 2 * read("the return delay time", 1, ADDR.return_delay_time)
        facts.append(f"return delay {delay_us} us")
        status = read("the hardware error status", 1, ADDR.hardware_error_status)
        if status:
            problems.append(
                f"hardware error {describe_hardware_error(status)} (Hardware Error Status "
                f"0x{status:02x}): remove the cause, then 'cabletree hardware reboot --hardware "
                f"{hardware_file} --gripper {name}'")
        else:
            facts.append("hardware error status none")
        torque = read("torque enable", 1, ADDR.torque_enable)
        facts.append(f"torque {'on' if torque else 'off'}")
        raw = read("the present position", 4, ADDR.present_position)
        present = raw - (1 << 32) if raw >= 1 << 31 else raw
        lo, hi = _calibrated_ticks(g.zero_offset_ticks, g.m_per_tick, g.limits)
        margin = CALIBRATION_MARGIN * (hi - lo)
        width = (present - g.zero_offset_ticks) * g.m_per_tick
        if lo - margin <= present <= hi + margin:
            facts.append(f"position {present} ticks ({width * 1e3:.1f} mm) inside the calibrated "
                         f"{lo:.0f}..{hi:.0f}")
        else:
            problems.append(
                f"position {present} ticks ({width * 1e3:.1f} mm by the file's calibration) "
                f"outside the calibrated range {lo:.0f}..{hi:.0f} ticks: check "
                f"{check}.zero_offset_ticks and m_per_tick ('cabletree calibrate gripper "
                f"--hardware {hardware_file} --which {name}') and that the horn has not slipped")
        latency = adapter_latency_timer_ms(g.port, sysfs_root)
        cycle = grip_cycle_estimate_s(g.baudrate, latency, delay_us)
        if latency is None:
            facts.append("latency timer: not applicable (not a USB serial adapter in "
                         "/sys/bus/usb-serial)")
        else:
            facts.append(f"adapter latency timer {latency} ms")
        if cycle > LOOP_PERIOD_S:
            facts.append(f"warning: one grip cycle takes about {cycle * 1e3:.1f} ms, more than a "
                         f"60 Hz loop's {LOOP_PERIOD_S * 1e3:.1f} ms (docs/hardware_bus_timing.md)")
    finally:
        bus.release()
    return _outcome(check, problems, facts)


# ----------------------------------------------------------------------------- sensors


def check_sensor(s: SensorConfig, name: str, hardware_file: str = "FILE") -> Check:
    """Check one GelSight camera: it opens and delivers, and has a calibration.

    Args:
        s: the sensor's section.
        name: ``"moving"`` or ``"fixed"``.
        hardware_file: named in the advice of a failure.

    Returns:
        The ``sensor.NAME`` check.
    """
    from cabletree.backends.real.tactile import GelSightCamera
    from cabletree.types import SensorGeometry

    check = f"sensor.{name}"
    problems: list[str] = []
    facts: list[str] = []
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        cam = GelSightCamera(
            s.source, name, geometry=SensorGeometry(mm_per_px=s.mm_per_px), crop_px=s.crop_px,
            reference_frames=0, calibration=s.calibration, width=s.width, height=s.height,
            fps=s.fps, fourcc=s.fourcc, exposure=s.exposure, white_balance=s.white_balance,
            open_timeout_s=s.open_timeout_s, read_timeout_s=s.read_timeout_s,
            unplugged_after_s=s.unplugged_after_s)
        try:
            facts.append(f"{cam.where}: opens, {cam.actual_width}x{cam.actual_height}")
            first = cam.read_next(s.open_timeout_s)
            time.sleep(SENSOR_SAMPLE_S)
            frame = cam.read()
            age = time.monotonic() - frame.stamp_s
            fps = cam.measured_fps
            if frame.seq <= first.seq:
                problems.append(f"no new frame within {SENSOR_SAMPLE_S:g} s")
            facts.append(f"measured {fps:.1f} fps" if fps else "frame rate not measured")
            if age > s.unplugged_after_s:
                problems.append(f"the newest frame is {age * 1e3:.0f} ms old (more than "
                                f"unplugged_after_s {s.unplugged_after_s:g} s)")
            else:
                facts.append(f"frame age {age * 1e3:.0f} ms")
            if s.calibration is None:
                problems.append(f"no calibration: 'cabletree calibrate tactile --hardware "
                                f"{hardware_file} --which {name} --ball-radius M'")
            else:
                calib = cam.calibration
                facts.append(f"calibration {s.calibration} ({calib.bins} bins)")
        finally:
            cam.close()
    facts += [f"warning: {w.message}" for w in caught if issubclass(w.category, UserWarning)]
    return _outcome(check, problems, facts)


# ----------------------------------------------------------------------------- files


def check_files(path: str, config: HardwareConfig | None, load_error: str | None) -> Check:
    """The hardware file and the files and landmarks it names.

    Args:
        path: the hardware file.
        config: the loaded configuration, or None when it does not load.
        load_error: why it does not load.

    Returns:
        The ``files`` check.
    """
    if config is None:
        return Check("files", False, load_error or f"{path}: does not load")
    problems: list[str] = []
    facts = [f"{path} loads"]
    for name, s in sorted(config.sensors.items()):
        if isinstance(s, PluginDevice):
            continue
        if s.calibration is not None:
            facts.append(f"sensors.{name}.calibration {s.calibration} parses")
        if isinstance(s.source, str) and "://" not in s.source:
            facts.append(f"sensors.{name}.source {s.source} exists")
    for name in ("moving", "fixed"):
        if name not in config.sensors:
            problems.append(f"sensors.{name}: missing")
    for name in LANDMARKS:
        if name in config.landmarks:
            facts.append(f"landmarks.{name} given")
        else:
            problems.append(f"landmarks.{name} missing: 'cabletree calibrate landmark "
                            f"--hardware {path} --name {name}'")
    return _outcome("files", problems, facts)


# ----------------------------------------------------------------------------- plugin kinds


def _check_plugin(check: str, part: PluginDevice, build: Callable[[Any], Any]) -> Check:
    from cabletree.backends.real.backend import _build, _factory

    device = build(lambda contract, *args: _build(part, _factory(part), contract, *args))
    try:
        return Check(check, True, f"{part.label}: connected")
    finally:
        close = getattr(device, "close", None) or getattr(device, "shutdown", None)
        if close is not None:
            close()


# ----------------------------------------------------------------------------- all


def _sections(path: str) -> tuple[dict[str, Any], Path]:
    from cabletree.config import load_mapping

    data, _ = load_mapping(path, what="hardware file")
    return data, Path(path).resolve().parent


def check_hardware(path: str | Path) -> list[Check]:
    """Check every part a hardware file describes, each on its own.

    A file that does not load fails ``files``; its parts are then each validated on their own,
    and a part whose section is valid is still checked.

    Args:
        path: the hardware file.

    Returns:
        The checks, in the order of :data:`CHECK_NAMES`.
    """
    from cabletree.backends.base import Arm, Gripper, TactileSensor

    src = str(path)
    config: HardwareConfig | None = None
    load_error: str | None = None
    try:
        config = load_hardware(src)
    except CabletreeError as exc:
        load_error = str(exc)
    parts: dict[str, Any] = {}
    if config is not None:
        parts = {"arm": config.arm, "moving_gripper": config.moving_gripper,
                 "fixed_gripper": config.fixed_gripper,
                 **{f"sensor.{k}": v for k, v in config.sensors.items()}}
    else:
        try:
            data, base = _sections(src)
        except CabletreeError:
            data, base = {}, Path(src).resolve().parent
        for check, parse in (
                ("arm", lambda: parse_arm(data["arm"], base, src)),
                ("moving_gripper", lambda: parse_gripper(data["moving_gripper"], "moving",
                                                         base, src)),
                ("fixed_gripper", lambda: parse_gripper(data["fixed_gripper"], "fixed", base,
                                                        src)),
                ("sensor.moving", lambda: parse_sensor(data["sensors"]["moving"], "moving",
                                                       base, src)),
                ("sensor.fixed", lambda: parse_sensor(data["sensors"]["fixed"], "fixed", base,
                                                      src))):
            try:
                parts[check] = parse()
            except (KeyError, TypeError):
                parts[check] = f"not checked: no such section in {src}"
            except CabletreeError as exc:
                parts[check] = f"not checked: {exc}"
    limits = config.limits if config is not None else None
    base_dir = (config.base_dir if config is not None else None) or Path(src).resolve().parent

    def one(check: str) -> Check:
        part = parts.get(check)
        if part is None:
            return Check(check, False, f"not checked: no such section in {src}")
        if isinstance(part, str):
            return Check(check, False, part)
        if isinstance(part, PluginDevice):
            name = check.split(".")[-1].replace("_gripper", "")
            if check == "arm":
                return _check_plugin(check, part, lambda b: b(Arm, limits.arm, base_dir))
            if check.endswith("_gripper"):
                lim = getattr(limits, check)
                return _check_plugin(check, part, lambda b: b(Gripper, lim, name, base_dir))
            return _check_plugin(check, part, lambda b: b(TactileSensor, name, base_dir))
        if isinstance(part, ArmConfig):
            return check_arm(part)
        if isinstance(part, GripperConfig):
            return check_gripper(part, check.replace("_gripper", ""), src)
        return check_sensor(part, check.split(".")[-1], src)

    checks = [_guarded(c, lambda c=c: one(c)) for c in CHECK_NAMES[:-1]]
    checks.append(check_files(src, config, load_error))
    return checks
