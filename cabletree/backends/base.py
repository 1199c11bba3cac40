"""The backend contract: Arm, Gripper, TactileSensor, Clock and Backend.

Each role is an abstract class with a sim implementation (``backends/pybullet/``) and a real one
(``backends/real/``). The public methods of :class:`Arm` and :class:`Gripper` are final: they
apply the safety envelope (:mod:`cabletree.backends.envelope`, whose module documentation states
the limit policy) and then call the backend's ``_send_*`` hooks, so no backend can skip the
limits.
"""

from __future__ import annotations

import abc
import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Protocol

import numpy as np

from cabletree.backends.envelope import (
    ArmLimits,
    GripperLimits,
    SafetyLimits,
    braked_twist,
    limit_current,
    limit_twist,
    limit_width,
)
from cabletree.errors import SafetyError
from cabletree.types import Pose, SensorGeometry, TactileFrame

__all__ = [
    "Arm",
    "ArmLimits",
    "Backend",
    "Clock",
    "Gripper",
    "GripperLimits",
    "Rate",
    "RunProbe",
    "SafetyLimits",
    "TactileSensor",
    "limit_twist",
]


# ----------------------------------------------------------------------------- clock


class Clock(abc.ABC):
    """Time as the backend keeps it: sim time in the simulator, wall time on hardware.

    Trees, skills and timeouts use this clock, never ``time.monotonic()`` directly.
    """

    @abc.abstractmethod
    def now(self) -> float:
        """Seconds since the backend's epoch (its last reset)."""

    @abc.abstractmethod
    def sleep_until(self, t: float) -> None:
        """Wait until time ``t``: advances the physics in the sim, sleeps on hardware."""

    def sleep(self, dt: float) -> None:
        """Wait ``dt`` seconds on this clock."""
        self.sleep_until(self.now() + max(0.0, dt))


class Rate:
    """Keeps a loop at a fixed rate on a backend clock.

    Args:
        clock: the backend's clock.
        rate_hz: loop frequency.
    """

    def __init__(self, clock: Clock, rate_hz: float):
        if not rate_hz > 0:
            raise ValueError(f"rate_hz must be > 0, got {rate_hz}")
        self.clock = clock
        self.period_s = 1.0 / rate_hz
        self._next = clock.now() + self.period_s

    def sleep(self) -> None:
        """Wait for the next period; skips missed periods instead of bursting."""
        self.clock.sleep_until(self._next)
        now = self.clock.now()
        self._next += self.period_s
        if self._next < now:
            missed = math.ceil((now - self._next) / self.period_s)
            self._next += missed * self.period_s


# ----------------------------------------------------------------------------- arm


class Arm(abc.ABC):
    """The moving gripper's arm, commanded at its TCP (like ur_rtde).

    Subclasses implement the ``_read_*`` and ``_send_*`` hooks; the public methods enforce
    :class:`ArmLimits` first.

    Args:
        limits: the envelope.
        now: the backend clock's ``now`` (for acceleration limiting).
    """

    def __init__(self, limits: ArmLimits, now: Callable[[], float]):
        self.limits = limits
        self._now = now
        self._last_twist = np.zeros(6)
        self._last_time = -math.inf
        self._last_until = -math.inf
        self.commands_sent = 0
        self.force_limited = 0
        """Velocity commands sent while the tool force exceeded ``max_tcp_force_n`` (their
        push into the contact replaced by a retreat)."""
        self.max_force_n: float | None = None
        """The largest tool force magnitude :meth:`tcp_force` has read, N (None: none read,
        or the arm does not measure it)."""

    # public API (final) -------------------------------------------------------

    def tcp_pose(self) -> Pose:
        """The present TCP pose in the base frame."""
        return self._read_tcp_pose()

    @property
    def commanded_twist(self) -> np.ndarray:
        """The last TCP velocity command sent, inside the envelope (zeros before the first)."""
        return self._last_twist.copy()

    def tcp_velocity(self) -> np.ndarray:
        """The present TCP twist ``[vx, vy, vz, wx, wy, wz]`` as the arm reports it."""
        return self._read_tcp_velocity()

    def tcp_force(self) -> np.ndarray | None:
        """The force the environment exerts on the tool, ``[fx, fy, fz]`` in N (base frame),
        or None where the arm cannot measure it."""
        force = self._read_tcp_force()
        if force is None:
            return None
        force = np.asarray(force, dtype=float).reshape(-1)[:3]
        n = float(np.linalg.norm(force))
        if math.isfinite(n) and (self.max_force_n is None or n > self.max_force_n):
            self.max_force_n = n
        return force

    def set_tcp_velocity(self, twist: np.ndarray | list[float], duration_s: float) -> np.ndarray:
        """Command a TCP velocity for ``duration_s`` (like ``speedL``), inside the envelope.

        Args:
            twist: ``[vx, vy, vz, wx, wy, wz]`` in the base frame.
            duration_s: how long the command holds if not replaced (> 0).

        Returns:
            The twist actually sent (clamped).

        Raises:
            SafetyError: non-finite command or tool force reading.
        """
        if not (math.isfinite(duration_s) and duration_s > 0):
            raise SafetyError(f"refused a TCP velocity command with duration {duration_s}")
        t = self._now()
        # Once the previous command's duration has run out the arm brakes at the acceleration
        # limit; the velocity it may still have is the reference for the next ramp.
        previous = self._last_twist
        overtime = t - self._last_until
        if overtime > 0:
            previous = braked_twist(previous, overtime, self.limits)
        elapsed = t - self._last_time if math.isfinite(self._last_time) else duration_s
        position = self.tcp_pose().position
        force = self.tcp_force()
        sent = limit_twist(twist, position, previous, elapsed, duration_s, self.limits, force)
        if force is not None and float(np.linalg.norm(force)) > self.limits.max_tcp_force_n:
            self.force_limited += 1
        self._send_tcp_velocity(sent, self.limits.max_linear_accel_m_s2, duration_s)
        self._last_twist, self._last_time, self._last_until = sent, t, t + duration_s
        self.commands_sent += 1
        return sent

    def move_to(self, pose: Pose, speed_m_s: float = 0.05, accel_m_s2: float = 0.5) -> None:
        """Move the TCP to ``pose`` and return when there (blocking, like ``moveL``).

        Args:
            pose: target pose in the base frame.
            speed_m_s: tool speed, clamped to the limit.
            accel_m_s2: tool acceleration, clamped to the limit.

        Raises:
            SafetyError: the target lies outside the workspace box or is not finite.
        """
        target = pose.to_array()
        if not np.all(np.isfinite(target)):
            raise SafetyError(f"refused a move to a non-finite pose {target.tolist()}")
        if not self.limits.contains(target[:3]):
            raise SafetyError(
                f"refused a move to {np.round(target[:3], 4).tolist()}: outside the workspace "
                f"box {list(self.limits.workspace_min)} .. {list(self.limits.workspace_max)}")
        if not (math.isfinite(speed_m_s) and speed_m_s > 0 and math.isfinite(accel_m_s2)
                and accel_m_s2 > 0):
            raise SafetyError(f"refused a move with speed {speed_m_s} / accel {accel_m_s2}")
        speed = min(speed_m_s, self.limits.max_linear_speed_m_s)
        accel = min(accel_m_s2, self.limits.max_linear_accel_m_s2)
        self._send_move(pose, speed, accel)
        self._last_twist, self._last_time, self._last_until = np.zeros(6), self._now(), -math.inf
        self.commands_sent += 1

    def zero_force_sensor(self) -> None:
        """Zero the tool force reading, where the arm has a force sensor to zero (a UR
        e-series' wrist sensor); nothing may touch the tool meanwhile. A no-op elsewhere."""
        self._zero_force_sensor()

    def stop(self) -> None:
        """Decelerate the arm to rest (like ``speedStop``)."""
        self._send_stop()
        self._last_twist = np.zeros(6)

    def restart(self) -> None:
        """Stop, and forget the last command (a backend's ``reset``: its clock starts over,
        and a command stamped on the old epoch would hold the acceleration limit's history
        in the clock's future)."""
        self.stop()
        self._last_twist = np.zeros(6)
        self._last_time = -math.inf
        self._last_until = -math.inf

    def close(self) -> None:
        """Stop and release the connection; safe to call twice."""
        self._close()

    # hooks ---------------------------------------------------------------------

    @abc.abstractmethod
    def _read_tcp_pose(self) -> Pose: ...

    def _read_tcp_velocity(self) -> np.ndarray:
        return self._last_twist.copy()

    def _read_tcp_force(self) -> np.ndarray | None:
        return None

    def _zero_force_sensor(self) -> None:
        return None

    @abc.abstractmethod
    def _send_tcp_velocity(self, twist: np.ndarray, accel_m_s2: float, duration_s: float) -> None:
        ...

    @abc.abstractmethod
    def _send_move(self, pose: Pose, speed_m_s: float, accel_m_s2: float) -> None: ...

    @abc.abstractmethod
    def _send_stop(self) -> None: ...

    def _close(self) -> None:
        self._send_stop()


# ----------------------------------------------------------------------------- gripper


class Gripper(abc.ABC):
    """A parallel gripper commanded by finger-opening position with a current (force) limit.

    The paper modulates grip force through position control: closing the target below the
    cable's width presses harder. Subclasses implement the hooks; the public methods clamp.

    Args:
        limits: the envelope.
        name: ``"moving"`` or ``"fixed"``.
    """

    def __init__(self, limits: GripperLimits, name: str):
        self.limits = limits
        self.name = name
        self.last_target_m: float | None = None
        self.last_current_ma: float | None = None

    def command_width(self, width_m: float, current_ma: float | None = None) -> float:
        """Set the finger opening target.

        Args:
            width_m: opening target, clamped to the width limits.
            current_ma: motor current limit for this move, clamped to ``(0, max_current_ma]``;
                None keeps the last one (initially the maximum).

        Returns:
            The width target actually sent.

        Raises:
            SafetyError: non-finite values.
        """
        width = limit_width(width_m, self.limits, self.name)
        if current_ma is None:
            current_ma = self.last_current_ma or self.limits.max_current_ma
        current = limit_current(current_ma, self.limits, self.name)
        self._send_width(width, current)
        self.last_target_m, self.last_current_ma = width, current
        return width

    def width(self) -> float:
        """The present finger opening, metres."""
        return self._read_width()

    def current_ma(self) -> float:
        """The present motor current (effort), milliamperes."""
        return self._read_current_ma()

    def open(self, width_m: float | None = None) -> float:
        """Open to ``width_m`` (default: the maximum)."""
        return self.command_width(self.limits.max_width_m if width_m is None else width_m)

    def close(self, current_ma: float | None = None) -> float:
        """Close fully with a current limit: the fingers stop on whatever they hold."""
        return self.command_width(self.limits.min_width_m, current_ma)

    def hold(self) -> None:
        """Keep the present target (the safe state: whatever is held stays held)."""
        if self.last_target_m is not None:
            self.command_width(self.last_target_m, self.last_current_ma)

    def shutdown(self) -> None:
        """Release the connection; the gripper keeps its last target."""
        self._shutdown()

    @abc.abstractmethod
    def _send_width(self, width_m: float, current_ma: float) -> None: ...

    @abc.abstractmethod
    def _read_width(self) -> float: ...

    @abc.abstractmethod
    def _read_current_ma(self) -> float: ...

    def _shutdown(self) -> None:
        return None


# ----------------------------------------------------------------------------- tactile


class TactileSensor(abc.ABC):
    """A GelSight fingertip camera.

    Args:
        name: the sensor's name (``"moving"``, ``"fixed"``).
        geometry: image size and scale.
    """

    def __init__(self, name: str, geometry: SensorGeometry):
        self.name = name
        self.geometry = geometry

    @abc.abstractmethod
    def read(self) -> TactileFrame:
        """The latest frame (its ``seq`` tells whether it is new)."""

    @abc.abstractmethod
    def reference(self) -> TactileFrame:
        """The no-contact reference frame."""

    def close(self) -> None:
        """Release the camera."""
        return None


# ----------------------------------------------------------------------------- backend


class RunProbe(Protocol):
    """Something a backend measures of a run beyond the robot's own senses
    (:meth:`Backend.probes`; the simulator's ground truth)."""

    def tick_record(self) -> dict[str, Any]:
        """Fields to add to each full run-log record."""

    def result_fields(self, cable_length_m: float | None) -> dict[str, Any]:
        """Summary fields the probe knows (``followed_fraction``, ``followed_m``,
        ``inserted``, ``plug``; None where it does not)."""


class Backend(abc.ABC):
    """A whole robot set-up: arm, two grippers, tactile sensors and a clock.

    Use as a context manager: leaving the ``with`` block (normally, on an exception or on
    Ctrl-C) brings the robot to the safe state and closes it.

    Attributes:
        name: ``"sim"`` or ``"real"``.
        limits: the safety limits in force.
    """

    name: str = "abstract"

    def __init__(self, limits: SafetyLimits):
        self.limits = limits

    @property
    @abc.abstractmethod
    def arm(self) -> Arm: ...

    @property
    @abc.abstractmethod
    def moving_gripper(self) -> Gripper: ...

    @property
    @abc.abstractmethod
    def fixed_gripper(self) -> Gripper: ...

    @property
    @abc.abstractmethod
    def sensors(self) -> Mapping[str, TactileSensor]: ...

    @property
    @abc.abstractmethod
    def clock(self) -> Clock: ...

    def landmarks(self) -> Mapping[str, Pose]:
        """Calibrated poses of fixtures the tasks need (e.g. ``"jack"``, ``"fixed_gripper"``).

        These are what the user calibrated, not the simulator's truth.
        """
        return {}

    @abc.abstractmethod
    def reset(self, seed: int) -> None:
        """Start a new episode; in the sim, every random choice follows from ``seed``."""

    def probes(self) -> Sequence[RunProbe]:
        """What the backend itself measures of a run beyond the robot's own senses (the
        simulator: its ground truth, :class:`cabletree.metrics.TruthProbe`); a real robot
        has none. The runner adds their fields to the run log and the summary."""
        return ()

    def safe_stop(self) -> None:
        """Arm stopped, grippers holding. Never raises for a second fault during a fault."""
        errors: list[BaseException] = []
        for action in (self.arm.stop, self.moving_gripper.hold, self.fixed_gripper.hold):
            try:
                action()
            except Exception as exc:  # keep going: the other parts must still be made safe
                errors.append(exc)
        if errors:
            raise errors[0]

    @abc.abstractmethod
    def close(self) -> None:
        """Release everything; safe to call twice."""

    def __enter__(self) -> Backend:
        return self

    def __exit__(self, *exc_info: object) -> None:
        try:
            self.safe_stop()
        finally:
            self.close()
