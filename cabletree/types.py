"""Value types shared by every layer.

Conventions (docs/frames.md): SI units; the sensor frame of a fingertip has its origin at the pad
centre, X along the pad's long axis (the nominal sliding direction), Y across the pad and Z out
of the gel toward the cable. Images are ``H x W x 3`` uint8 with image columns along sensor X
and image rows along sensor Y.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "BallPress",
    "CableEstimate",
    "CableState",
    "PadContact",
    "Pose",
    "SensorGeometry",
    "TactileFrame",
]


@dataclass(frozen=True)
class Pose:
    """A TCP pose as UR controllers report it: position (m) and rotation vector (rad).

    Args:
        x, y, z: position in the robot base (world) frame, metres.
        rx, ry, rz: axis-angle rotation vector, radians.
    """

    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    rx: float = 0.0
    ry: float = 0.0
    rz: float = 0.0

    @classmethod
    def from_array(cls, values: np.ndarray | list[float] | tuple[float, ...]) -> Pose:
        """Build a pose from six numbers ``[x, y, z, rx, ry, rz]``."""
        arr = np.asarray(values, dtype=float).reshape(-1)
        if arr.shape != (6,):
            raise ValueError(f"a pose has 6 values, got {arr.shape[0]}")
        return cls(*(float(v) for v in arr))

    def to_array(self) -> np.ndarray:
        """The pose as ``[x, y, z, rx, ry, rz]``."""
        return np.array([self.x, self.y, self.z, self.rx, self.ry, self.rz], dtype=float)

    @property
    def position(self) -> np.ndarray:
        """``[x, y, z]`` in metres."""
        return np.array([self.x, self.y, self.z], dtype=float)


@dataclass(frozen=True)
class CableState:
    """The cable-gripper state of the paper's planar pulling model, ``x = [y, theta, alpha]``.

    Args:
        y: cable offset across the pad (sensor Y), metres.
        theta: cable angle to the sensor X axis, radians.
        alpha: angle between the line fixed gripper -> cable centre in the moving gripper and
            the fixed gripper's axis, radians.
    """

    y: float
    theta: float
    alpha: float

    def to_array(self) -> np.ndarray:
        """The state as ``[y, theta, alpha]``."""
        return np.array([self.y, self.theta, self.alpha], dtype=float)


@dataclass(frozen=True)
class SensorGeometry:
    """Image size and scale of a GelSight fingertip, and the pixel <-> pad-frame mapping.

    Args:
        height_px: image rows (along sensor Y).
        width_px: image columns (along sensor X).
        mm_per_px: size of one pixel on the gel surface, millimetres.
    """

    height_px: int = 240
    width_px: int = 320
    mm_per_px: float = 0.0634

    @property
    def m_per_px(self) -> float:
        """Size of one pixel on the gel surface, metres."""
        return self.mm_per_px * 1e-3

    @property
    def size_m(self) -> tuple[float, float]:
        """Pad extent ``(along X, along Y)`` in metres."""
        return self.width_px * self.m_per_px, self.height_px * self.m_per_px

    def to_pixels(self, x_m: np.ndarray | float, y_m: np.ndarray | float) -> tuple:
        """Pad-frame metres to pixel coordinates ``(u = column, v = row)``, sub-pixel."""
        u = (self.width_px - 1) / 2.0 + np.asarray(x_m) / self.m_per_px
        v = (self.height_px - 1) / 2.0 + np.asarray(y_m) / self.m_per_px
        return u, v

    def to_metres(self, u: np.ndarray | float, v: np.ndarray | float) -> tuple:
        """Pixel coordinates ``(u = column, v = row)`` to pad-frame metres ``(x, y)``."""
        x = (np.asarray(u) - (self.width_px - 1) / 2.0) * self.m_per_px
        y = (np.asarray(v) - (self.height_px - 1) / 2.0) * self.m_per_px
        return x, y


@dataclass(frozen=True)
class TactileFrame:
    """One GelSight image.

    Args:
        image: ``H x W x 3`` uint8 array (RGB).
        stamp_s: capture time on the backend clock, seconds.
        seq: sequence number, increasing by one per captured frame.
        sensor: the sensor's name (``"moving"``, ``"fixed"``, ...).
    """

    image: np.ndarray
    stamp_s: float
    seq: int
    sensor: str = ""

    def __post_init__(self) -> None:
        img = self.image
        if not isinstance(img, np.ndarray) or img.dtype != np.uint8:
            raise TypeError("TactileFrame.image must be a uint8 numpy array")
        if img.ndim != 3 or img.shape[2] != 3:
            raise ValueError(f"TactileFrame.image must be H x W x 3, got shape {img.shape}")


@dataclass(frozen=True)
class CableEstimate:
    """What perception reads off one tactile frame.

    Args:
        y: cable centre across the pad (sensor Y), metres.
        theta: cable angle to sensor X, radians in ``(-pi/2, pi/2]``.
        contact_area: contact region area on the gel, m^2.
        quality: grasp quality S, 1.0 (good imprint) or 0.0 (poor).
        width: contact width across the cable axis, metres (the plug is wider than the cable).
        friction_d: mean marker displacement D on the gel surface, metres; approximately
            proportional to the friction force.
        valid: False when no usable contact was found (the other values are then meaningless).
        stamp_s: time stamp of the frame the estimate came from, seconds.
        depth: mean indentation depth of the contact near the pad centre, metres.
        radius: radius of curvature of the imprint across its axis near the pad centre,
            metres: the pressed body's radius, nearly independent of the grip force, so it
            tells the plug housing from the cable (0 when it cannot be measured).
    """

    y: float = 0.0
    theta: float = 0.0
    contact_area: float = 0.0
    quality: float = 0.0
    width: float = 0.0
    friction_d: float = 0.0
    valid: bool = False
    stamp_s: float = 0.0
    depth: float = 0.0
    radius: float = 0.0


@dataclass(frozen=True)
class PadContact:
    """Ground truth of a cable pressed against one gel pad, in the pad's sensor frame.

    The simulator produces it; the tactile renderer turns it into an image; tests and
    benchmarks compare perception against it. Skills and perception never see it.

    Args:
        centreline_m: ``N x 2`` points ``(x, y)`` of the cable axis projected onto the pad
            plane, ordered along the cable, metres.
        radius_m: ``N`` radii of the cable (or plug) at those points, metres.
        normal_force_n: total normal force between cable and pad, newtons (>= 0).
        friction_force_n: ``(fx, fy)`` friction force the cable exerts on the pad, newtons.
        in_contact: False when the pad touches nothing.
    """

    centreline_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    radius_m: np.ndarray = field(default_factory=lambda: np.zeros(0))
    normal_force_n: float = 0.0
    friction_force_n: tuple[float, float] = (0.0, 0.0)
    in_contact: bool = False


@dataclass(frozen=True)
class BallPress:
    """A calibration press: a ball of known radius pressed into the gel.

    On a real sensor the user knows the radius; position and depth may be estimated from the
    image. In the simulator they are known exactly.

    Args:
        x_m, y_m: ball centre projected on the pad, sensor frame, metres (NaN if unknown).
        radius_m: ball radius, metres.
        depth_m: indentation depth at the centre, metres (NaN if unknown).
    """

    x_m: float
    y_m: float
    radius_m: float
    depth_m: float
