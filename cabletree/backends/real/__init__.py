"""The hardware backend: UR5 via ur_rtde, Dynamixel grippers, GelSight cameras.

``open_real_backend(path)`` is what ``cabletree run --backend real --hardware FILE`` calls.
A part of the hardware file may name another device kind (``kind:``), which a plugin provides
(:mod:`cabletree.backends.real.config`).
"""

from __future__ import annotations

from cabletree.backends.real.arm import URArm, probe_ur
from cabletree.backends.real.backend import (
    RealBackend,
    build_dynamixel_gripper,
    build_gelsight_sensor,
    build_ur_arm,
)
from cabletree.backends.real.clock import WallClock
from cabletree.backends.real.config import (
    ArmConfig,
    GripperConfig,
    HardwareConfig,
    PluginDevice,
    SensorConfig,
    load_hardware,
)
from cabletree.backends.real.gripper import DynamixelGripper
from cabletree.backends.real.tactile import GelSightCamera

__all__ = [
    "ArmConfig",
    "DynamixelGripper",
    "GelSightCamera",
    "GripperConfig",
    "HardwareConfig",
    "PluginDevice",
    "RealBackend",
    "SensorConfig",
    "URArm",
    "WallClock",
    "build_dynamixel_gripper",
    "build_gelsight_sensor",
    "build_ur_arm",
    "load_hardware",
    "open_real_backend",
    "probe_ur",
]


def open_real_backend(hardware_file: str, dry_run: bool = False,
                      speed_fraction: float | None = None) -> RealBackend:
    """Validate a hardware file and connect to the robot it describes.

    Args:
        hardware_file: path of the hardware YAML file.
        dry_run: read the arm, send it no motion (:class:`~cabletree.backends.real.dry.DryArm`);
            grippers and sensors live.
        speed_fraction: set the robot's speed slider to this at connect (0 < F <= 1).

    Returns:
        The connected backend (use it as a context manager).

    Raises:
        ConfigError: the file is invalid.
        HardwareError: the robot (named by its host) or another part is unreachable; bounded
            by ``arm.connect_timeout_s`` per connection step.
    """
    return RealBackend.from_file(hardware_file, dry_run=dry_run, speed_fraction=speed_fraction)
