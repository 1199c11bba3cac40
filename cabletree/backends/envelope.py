"""The safety envelope: the limits of one robot set-up and the arithmetic that keeps every
command inside them.

The public methods of :class:`~cabletree.backends.base.Arm` and
:class:`~cabletree.backends.base.Gripper` call these functions before any backend's hook
sees a command, so no backend, controller or plugin can skip them.

Limit policy (decided once, tested in ``tests/test_limits.py``):

- TCP velocity commands are **clamped**: non-finite values are refused (:class:`SafetyError`);
  linear and angular speed are scaled down to their limits; the change from the previous command
  is limited by the acceleration limit times the elapsed time; any component that would carry
  the TCP out of the workspace box within the command's duration, or faster than it can brake
  before the wall, is reduced. Workspace wins over acceleration: when braking at the wall needs
  more than the acceleration limit, the wall is kept.
- Contact force: on an arm that measures the force at its tool (:meth:`Arm.tcp_force`), while
  that force exceeds ``max_tcp_force_n`` a velocity command may not push further into the
  contact: its linear component against the measured force is **replaced** by a slow retreat
  in proportion to the excess (motion along the contact stays allowed; the arm's controller
  brakes at its acceleration limit). Blocking moves rely on the robot's own protective stop.
- Blocking moves (:meth:`Arm.move_to`) to a target outside the workspace box are **refused**
  with :class:`SafetyError` (a move to an unreachable place is a planning mistake, not a
  saturation); their speed and acceleration are clamped.
- Gripper width targets are **clamped** to ``[min_width_m, max_width_m]`` and the current
  (force) limit to ``(0, max_current_ma]``; non-finite values are refused.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from cabletree.errors import SafetyError

__all__ = [
    "ArmLimits",
    "GripperLimits",
    "SafetyLimits",
    "braked_twist",
    "limit_current",
    "limit_twist",
    "limit_width",
]


@dataclass(frozen=True)
class ArmLimits:
    """The arm's safety envelope.

    Args:
        workspace_min: lower corner ``(x, y, z)`` of the TCP workspace box, metres (base frame).
        workspace_max: upper corner ``(x, y, z)``, metres.
        max_linear_speed_m_s: largest TCP linear speed.
        max_angular_speed_rad_s: largest TCP angular speed.
        max_linear_accel_m_s2: largest change of TCP linear velocity per second.
        max_angular_accel_rad_s2: largest change of TCP angular velocity per second.
        max_tcp_force_n: contact force at the tool above which velocity commands may not push
            further into the contact (module notes); below a UR's default protective-stop
            force, 150 N, so our own commands never trip it.
    """

    workspace_min: tuple[float, float, float] = (-0.10, -0.25, 0.05)
    workspace_max: tuple[float, float, float] = (0.60, 0.25, 0.80)
    max_linear_speed_m_s: float = 0.25
    max_angular_speed_rad_s: float = 1.0
    max_linear_accel_m_s2: float = 1.0
    max_angular_accel_rad_s2: float = 4.0
    max_tcp_force_n: float = 100.0

    def __post_init__(self) -> None:
        lo, hi = np.asarray(self.workspace_min, float), np.asarray(self.workspace_max, float)
        if lo.shape != (3,) or hi.shape != (3,) or not np.all(lo < hi):
            raise ValueError(f"workspace box must have min < max on x, y, z: {lo} / {hi}")
        for name in ("max_linear_speed_m_s", "max_angular_speed_rad_s",
                     "max_linear_accel_m_s2", "max_angular_accel_rad_s2", "max_tcp_force_n"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {value}")

    def contains(self, position: np.ndarray, tol: float = 1e-9) -> bool:
        """Whether a TCP position lies inside the workspace box."""
        p = np.asarray(position, float)[:3]
        return bool(np.all(p >= np.asarray(self.workspace_min) - tol)
                    and np.all(p <= np.asarray(self.workspace_max) + tol))


@dataclass(frozen=True)
class GripperLimits:
    """A gripper's safety envelope.

    Args:
        min_width_m: smallest finger opening commanded (0 = fingers touching).
        max_width_m: largest opening (the paper's gripper: 100 mm).
        max_current_ma: largest motor current (force) allowed.
    """

    min_width_m: float = 0.0
    max_width_m: float = 0.100
    max_current_ma: float = 1000.0

    def __post_init__(self) -> None:
        if not (0.0 <= self.min_width_m < self.max_width_m):
            raise ValueError(
                f"gripper width limits need 0 <= min < max, got {self.min_width_m}, "
                f"{self.max_width_m}")
        if not (math.isfinite(self.max_current_ma) and self.max_current_ma > 0):
            raise ValueError(f"max_current_ma must be > 0, got {self.max_current_ma}")


@dataclass(frozen=True)
class SafetyLimits:
    """All limits of one robot set-up.

    Args:
        arm: the arm's envelope.
        moving_gripper: limits of the gripper on the arm.
        fixed_gripper: limits of the gripper on the table.
    """

    arm: ArmLimits = field(default_factory=ArmLimits)
    moving_gripper: GripperLimits = field(default_factory=GripperLimits)
    fixed_gripper: GripperLimits = field(default_factory=GripperLimits)


def _scale_to_norm(v: np.ndarray, limit: float) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return v * (limit / n) if n > limit else v


def _shrink(v: np.ndarray, amount: float) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return v * (max(n - amount, 0.0) / n) if n > 0 else v


FORCE_BACKOFF_M_S_PER_N = 1e-4
"""Over the force limit, the tool backs away from the contact at this speed per newton of
excess (a command of zero velocity would hold the preload: measured in the sim, a finger
driven into the jack at 10 mm/s stayed pressed on it with 159 N under a 100 N limit)."""
MAX_FORCE_BACKOFF_M_S = 0.005
"""Bound on that backing-off speed."""


def _away_from_contact(lin: np.ndarray, force: np.ndarray, n: float, limit_n: float
                       ) -> np.ndarray:
    """``lin`` with no component against ``force`` (of magnitude ``n > limit_n``), backing
    away from the contact in proportion to the excess (:data:`FORCE_BACKOFF_M_S_PER_N`)."""
    away = force / n  # the direction in which the contact pushes the tool
    into = float(lin @ away)
    backoff = min(FORCE_BACKOFF_M_S_PER_N * (n - limit_n), MAX_FORCE_BACKOFF_M_S)
    return lin + (max(into, backoff) - into) * away


def limit_twist(
    twist: np.ndarray,
    position: np.ndarray,
    previous: np.ndarray,
    elapsed_s: float,
    duration_s: float,
    limits: ArmLimits,
    force: np.ndarray | None = None,
) -> np.ndarray:
    """Bring a TCP velocity command inside the arm's envelope (the policy in the module doc).

    Args:
        twist: requested ``[vx, vy, vz, wx, wy, wz]`` in the base frame (m/s, rad/s).
        position: present TCP position ``[x, y, z]``.
        previous: the twist in force now (zeros if the arm is at rest).
        elapsed_s: time since the previous command took effect (>= 0).
        duration_s: how long the new command will act if not replaced (> 0).
        limits: the envelope.
        force: the measured force on the tool ``[fx, fy, fz]`` (N, base frame), or None
            where the arm cannot measure it.

    Returns:
        The twist to send.

    Raises:
        SafetyError: the request, or the force reading, contains NaN or infinity.
    """
    v = np.asarray(twist, dtype=float).reshape(-1)
    if v.shape != (6,):
        raise ValueError(f"a twist has 6 values, got {v.shape[0]}")
    if not np.all(np.isfinite(v)):
        raise SafetyError(f"refused a non-finite TCP velocity command {v.tolist()}")
    p = np.asarray(position, dtype=float)[:3]
    prev = np.asarray(previous, dtype=float).reshape(6)
    lin = _scale_to_norm(v[:3].copy(), limits.max_linear_speed_m_s)
    ang = _scale_to_norm(v[3:].copy(), limits.max_angular_speed_rad_s)

    lo = np.asarray(limits.workspace_min, float)
    hi = np.asarray(limits.workspace_max, float)
    a = limits.max_linear_accel_m_s2

    def wall_cap(lin: np.ndarray) -> np.ndarray:
        # Per axis: never cross the wall within the duration, never faster than can brake.
        room_hi = np.maximum(hi - p, 0.0)
        room_lo = np.maximum(p - lo, 0.0)
        cap_hi = np.minimum(room_hi / duration_s, np.sqrt(2.0 * a * room_hi))
        cap_lo = np.minimum(room_lo / duration_s, np.sqrt(2.0 * a * room_lo))
        return np.clip(lin, -cap_lo, cap_hi)

    lin = wall_cap(lin)
    dt = max(float(elapsed_s), 0.0)
    lin = prev[:3] + _scale_to_norm(lin - prev[:3], a * dt)
    ang = prev[3:] + _scale_to_norm(ang - prev[3:], limits.max_angular_accel_rad_s2 * dt)
    lin = _scale_to_norm(lin, limits.max_linear_speed_m_s)
    ang = _scale_to_norm(ang, limits.max_angular_speed_rad_s)
    pushed_by = None  # the tool force, when it is over the limit
    if force is not None:
        f = np.asarray(force, dtype=float).reshape(-1)[:3]
        if not np.all(np.isfinite(f)):
            raise SafetyError(f"refused a TCP velocity command: the tool force reading "
                              f"{f.tolist()} is not finite")
        n = float(np.linalg.norm(f))
        if n > limits.max_tcp_force_n:
            pushed_by = f
            lin = _scale_to_norm(_away_from_contact(lin, f, n, limits.max_tcp_force_n),
                                 limits.max_linear_speed_m_s)
    lin = wall_cap(lin)  # the hard guarantee, after the acceleration ramp
    if pushed_by is not None and float(lin @ pushed_by) < 0.0:
        lin = np.zeros(3)  # at a wall the cap turned it back into the contact: stand still
    return np.concatenate([lin, ang])


def limit_width(width_m: float, limits: GripperLimits, name: str = "") -> float:
    """A gripper's width target inside its limits (clamped).

    Raises:
        SafetyError: a non-finite target.
    """
    if not math.isfinite(width_m):
        raise SafetyError(f"refused a non-finite width target {width_m} for the "
                          f"{name} gripper")
    return min(max(width_m, limits.min_width_m), limits.max_width_m)


def limit_current(current_ma: float, limits: GripperLimits, name: str = "") -> float:
    """A gripper's current limit inside ``(0, max_current_ma]`` (clamped).

    Raises:
        SafetyError: a non-finite current.
    """
    if not math.isfinite(current_ma):
        raise SafetyError(f"refused a non-finite current {current_ma} for the "
                          f"{name} gripper")
    return min(max(current_ma, 1e-3), limits.max_current_ma)


def braked_twist(previous: np.ndarray, overtime_s: float, limits: ArmLimits) -> np.ndarray:
    """The velocity an arm may still have ``overtime_s`` after its last command ran out,
    braking at the acceleration limits (the reference for the next command's ramp)."""
    previous = np.asarray(previous, dtype=float).reshape(6)
    return np.concatenate([
        _shrink(previous[:3], limits.max_linear_accel_m_s2 * overtime_s),
        _shrink(previous[3:], limits.max_angular_accel_rad_s2 * overtime_s)])
