"""The hardware backend: a UR arm, two Dynamixel grippers and GelSight cameras.

Each part may instead be of a device kind a plugin provides (``kind:`` in the hardware file,
:mod:`cabletree.backends.real.config`); :func:`build_ur_arm`, :func:`build_dynamixel_gripper`
and :func:`build_gelsight_sensor` are cabletree's own kinds' factories, with the signature
every kind's factory has.
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import replace
from pathlib import Path
from typing import IO, Any

from cabletree.backends.base import (
    Arm,
    ArmLimits,
    Backend,
    Clock,
    Gripper,
    GripperLimits,
    TactileSensor,
)
from cabletree.backends.real.arm import URArm, set_speed_slider
from cabletree.backends.real.clock import WallClock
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
from cabletree.backends.real.dry import DryArm
from cabletree.backends.real.gripper import DynamixelGripper
from cabletree.backends.real.tactile import GelSightCamera
from cabletree.errors import BackendError, CabletreeError, ConfigError, Location
from cabletree.plugins import PluginError
from cabletree.types import Pose, SensorGeometry

__all__ = ["RealBackend", "build_dynamixel_gripper", "build_gelsight_sensor", "build_ur_arm"]


def _ur_arm(a: ArmConfig, limits: ArmLimits, now: Callable[[], float]) -> URArm:
    return URArm(a.host, a.frequency_hz, limits=limits, now=now,
                 connect_timeout_s=a.connect_timeout_s, watchdog_min_hz=a.watchdog_min_hz,
                 stale_data_s=a.stale_data_s, unsafe_no_watchdog=a.unsafe_no_watchdog,
                 tcp_offset=a.tcp_offset, payload_kg=a.payload_kg, payload_cog_m=a.payload_cog_m)


def _gripper(cfg: GripperConfig, name: str) -> DynamixelGripper:
    return DynamixelGripper(cfg.port, cfg.baudrate, cfg.id, cfg.limits, name,
                            zero_offset_ticks=cfg.zero_offset_ticks, m_per_tick=cfg.m_per_tick,
                            retries=cfg.retries)


def _camera(s: SensorConfig, name: str, now: Callable[[], float]) -> GelSightCamera:
    return GelSightCamera(
        s.source, name, geometry=SensorGeometry(mm_per_px=s.mm_per_px), crop_px=s.crop_px,
        reference_frames=s.reference_frames, now=now, calibration=s.calibration,
        width=s.width, height=s.height, fps=s.fps, fourcc=s.fourcc, exposure=s.exposure,
        white_balance=s.white_balance, open_timeout_s=s.open_timeout_s,
        read_timeout_s=s.read_timeout_s, unplugged_after_s=s.unplugged_after_s)


def build_ur_arm(section: dict[str, Any], limits: ArmLimits, base_dir: Path, *,
                 now: Callable[[], float] = time.monotonic) -> URArm:
    """The ``ur`` arm kind: a UR arm through ur_rtde, connected.

    Every arm kind's factory is called as ``factory(section, limits, base_dir) -> Arm``.

    Args:
        section: the ``arm`` mapping of the hardware file without ``kind``; validated as the
            file loader validates it (:func:`~cabletree.backends.real.config.parse_arm`).
        limits: the arm's envelope (the file's ``limits:``).
        base_dir: the hardware file's directory.
        now: the clock the envelope's acceleration limit reads (the real backend gives its
            own).

    Returns:
        The connected arm.

    Raises:
        ConfigError: the section is invalid.
        HardwareError: the robot cannot be reached or configured.
        SafetyError: the arm is in a safety stop.
    """
    return _ur_arm(parse_arm(section, base_dir), limits, now)


def build_dynamixel_gripper(section: dict[str, Any], limits: GripperLimits, name: str,
                            base_dir: Path) -> DynamixelGripper:
    """The ``dynamixel`` gripper kind: an XM430 gripper, connected.

    Every gripper kind's factory is called as
    ``factory(section, limits, name, base_dir) -> Gripper``.

    Args:
        section: the gripper's mapping of the hardware file without ``kind``; validated as the
            file loader validates it (:func:`~cabletree.backends.real.config.parse_gripper`).
        limits: the gripper's envelope; its widths must lie within one servo turn of the
            section's calibration.
        name: ``"moving"`` or ``"fixed"``.
        base_dir: the hardware file's directory.

    Returns:
        The connected gripper.

    Raises:
        ConfigError: the section is invalid, or ``limits`` do not fit its calibration.
        HardwareError: the servo cannot be reached or configured.
    """
    cfg = replace(parse_gripper(section, name, base_dir), limits=limits)
    try:
        return _gripper(cfg, name)
    except ValueError as exc:
        raise ConfigError(str(exc), Location(f"the {name}_gripper section"),
                          f"{name}_gripper") from None


def build_gelsight_sensor(section: dict[str, Any], name: str, base_dir: Path, *,
                          now: Callable[[], float] = time.monotonic) -> GelSightCamera:
    """The ``gelsight`` tactile sensor kind: a GelSight camera, opened.

    Every tactile sensor kind's factory is called as
    ``factory(section, name, base_dir) -> TactileSensor``.

    Args:
        section: the sensor's mapping of the hardware file without ``kind``; validated as the
            file loader validates it (:func:`~cabletree.backends.real.config.parse_sensor`).
        name: ``"moving"`` or ``"fixed"``.
        base_dir: the hardware file's directory (relative calibration and video paths).
        now: the clock that stamps the frames (the real backend gives its own).

    Returns:
        The opened camera.

    Raises:
        ConfigError: the section is invalid or names a missing file.
        HardwareError: the camera cannot be opened.
    """
    return _camera(parse_sensor(section, name, base_dir), name, now)


def _factory(part: PluginDevice) -> Callable[..., Any]:
    try:
        return part.kind.load()
    except PluginError as exc:
        raise ConfigError(str(exc), part.where, f"{part.field}.kind") from None


def _build(part: PluginDevice, factory: Callable[..., Any], contract: type, *args: Any) -> Any:
    """Call a plugin kind's factory and check that it made a device of the contract."""
    try:
        made = factory(copy.deepcopy(part.section), *args)
    except CabletreeError:
        raise
    except Exception as exc:  # a plugin's own failure, named by its kind and origin
        raise BackendError(f"{part.field}: {part.label} failed: {type(exc).__name__}: "
                           f"{exc}") from exc
    if not isinstance(made, contract):
        raise BackendError(f"{part.field}: {part.label} returned {type(made).__name__}, not "
                           f"a {contract.__module__}.{contract.__qualname__}")
    return made


class RealBackend(Backend):
    """The real robot set-up, connected on construction.

    The arm is connected first, so an unreachable robot is reported (naming its host) before
    anything else is touched. If any part fails, the parts already opened are closed again.
    Parts of a plugin's kind are made by the kind's factory (their factories are imported
    before anything is connected); an arm with a ``keepalive()`` method has it called while
    the backend's clock waits, as a UR arm checks its link there.

    Args:
        config: a validated hardware configuration.
        dry_run: the arm is a :class:`~cabletree.backends.real.dry.DryArm`: the robot's state
            is read, no motion is sent (each command recorded in ``arm.commands`` and written
            to ``dry_run_sink``); grippers and sensors are live.
        speed_fraction: set the robot's speed slider to this at connect (0 < F <= 1).
        dry_run_sink: where a dry arm writes its withheld commands (one JSON line each).

    Raises:
        ConfigError: a plugin kind's factory cannot be imported, or ``dry_run`` or
            ``speed_fraction`` with an arm of a plugin's kind, or ``speed_fraction`` outside
            (0, 1].
        BackendError: a plugin kind's factory fails or makes something other than the
            contract's device (the kind and its origin named).
        HardwareError: a part cannot be reached or configured.
        SafetyError: the arm is in a safety stop.
    """

    name = "real"

    def __init__(self, config: HardwareConfig, dry_run: bool = False,
                 speed_fraction: float | None = None, dry_run_sink: IO[str] | None = None):
        super().__init__(config.limits)
        self.config = config
        self.dry_run = bool(dry_run)
        self.speed_fraction: float | None = None
        """The speed slider the controller reported after it was set, or None."""
        if (dry_run or speed_fraction is not None) and isinstance(config.arm, PluginDevice):
            raise ConfigError(f"--dry-run and --speed-fraction drive a UR arm; the arm here is "
                              f"the {config.arm.label}", config.arm.where, "arm.kind")
        if speed_fraction is not None and not (math.isfinite(speed_fraction)
                                               and 0.0 < speed_fraction <= 1.0):
            raise ConfigError(f"--speed-fraction must be in (0, 1], got {speed_fraction:g}")
        self._clock = WallClock()
        self._closed = False
        self._arm: Arm | None = None
        self._grippers: dict[str, Gripper] = {}
        self._sensors: dict[str, TactileSensor] = {}
        base_dir = config.base_dir or Path(config.source).resolve().parent
        grippers = {"moving": (config.moving_gripper, config.limits.moving_gripper),
                    "fixed": (config.fixed_gripper, config.limits.fixed_gripper)}
        parts = [config.arm, *(g for g, _ in grippers.values()), *config.sensors.values()]
        factories = {id(p): _factory(p) for p in parts if isinstance(p, PluginDevice)}
        try:
            arm = config.arm
            if isinstance(arm, PluginDevice):
                self._arm = _build(arm, factories[id(arm)], Arm, config.limits.arm, base_dir)
            elif dry_run:
                self._arm = DryArm(arm.host, arm.frequency_hz, limits=config.limits.arm,
                                   now=self._clock.now, connect_timeout_s=arm.connect_timeout_s,
                                   stale_data_s=arm.stale_data_s, sink=dry_run_sink)
            else:
                self._arm = _ur_arm(arm, config.limits.arm, self._clock.now)
            if speed_fraction is not None:
                self.speed_fraction = set_speed_slider(arm.host, speed_fraction,
                                                       arm.connect_timeout_s)
            keepalive = getattr(self._arm, "keepalive", None)
            if callable(keepalive):
                self._clock.keepalive = keepalive
            for name, (g, limits) in grippers.items():
                if isinstance(g, PluginDevice):
                    self._grippers[name] = _build(g, factories[id(g)], Gripper, limits, name,
                                                  base_dir)
                else:
                    self._grippers[name] = _gripper(g, name)
            for name, s in config.sensors.items():
                if isinstance(s, PluginDevice):
                    self._sensors[name] = _build(s, factories[id(s)], TactileSensor, name,
                                                 base_dir)
                else:
                    self._sensors[name] = _camera(s, name, self._clock.now)
        except BaseException:
            self.close()
            raise

    @classmethod
    def from_file(cls, path: str | Path, **options: Any) -> RealBackend:
        """Load, validate and connect from a hardware configuration file.

        Args:
            path: the YAML file.
            **options: ``dry_run``, ``speed_fraction``, ``dry_run_sink`` (as the constructor).

        Returns:
            The connected backend.

        Raises:
            ConfigError: the file is invalid (file, line and field named).
            HardwareError: a part cannot be reached.
        """
        return cls(load_hardware(path), **options)

    @property
    def arm(self) -> Arm:
        return self._arm

    @property
    def moving_gripper(self) -> Gripper:
        return self._grippers["moving"]

    @property
    def fixed_gripper(self) -> Gripper:
        return self._grippers["fixed"]

    @property
    def sensors(self) -> Mapping[str, TactileSensor]:
        return dict(self._sensors)

    @property
    def clock(self) -> Clock:
        return self._clock

    def landmarks(self) -> Mapping[str, Pose]:
        """The fixture poses calibrated in the hardware file."""
        return dict(self.config.landmarks)

    def reset(self, seed: int) -> None:
        """Start an episode: the arm stopped, the clock's epoch restarted. The real world
        takes no seed."""
        del seed
        self._arm.restart()
        self._clock.reset()

    def close(self) -> None:
        """Stop and release everything, sensors first, the arm last; safe to call twice."""
        if self._closed:
            return
        self._closed = True
        errors: list[BaseException] = []
        releases = [*(s.close for s in self._sensors.values()),
                    *(g.shutdown for g in self._grippers.values())]
        for release in releases:
            try:
                release()
            except Exception as exc:  # every part must still be released
                errors.append(exc)
        if self._arm is not None:
            try:
                self._arm.close()
            except Exception as exc:
                errors.append(exc)
        if errors:
            raise errors[0]
