"""Backends: the contract (:mod:`cabletree.backends.base`), the PyBullet simulation
(:mod:`cabletree.backends.pybullet`) and real hardware (:mod:`cabletree.backends.real`)."""

from cabletree.backends.base import (
    Arm,
    ArmLimits,
    Backend,
    Clock,
    Gripper,
    GripperLimits,
    Rate,
    SafetyLimits,
    TactileSensor,
)

__all__ = [
    "Arm",
    "ArmLimits",
    "Backend",
    "Clock",
    "Gripper",
    "GripperLimits",
    "Rate",
    "SafetyLimits",
    "TactileSensor",
]
