"""Cable pose controllers: open loop, P (the paper's data-collection law) and LQR.

All controllers share one interface, :class:`PoseController`: ``command(state, speed_m_s)``
takes the estimated cable state ``x = [y, theta, alpha]`` (docs/frames.md) and the following speed
and returns a TCP twist ``[vx, vy, vz, wx, wy, wz]`` in the world (robot base) frame, with the
TCP kept level (vz and the angular part are zero). The emergency-regrasp baseline is open loop
plus the "cable about to fall" condition (:mod:`cabletree.control.conditions`) in the tree.

Pulling geometry (docs/frames.md), the horizontal plane seen from above, z out of the page::

        +y                                     v: the TCP velocity, |v| = following speed
         ^                                  ^
         |                                 /
         |                                / ) phi   (pulling direction relative to alpha)
         |                               c - - - - - - -   (the line F -> c, extended)
         |                        _..-'''
         |                 _..-'''
         |          _..-''' ) alpha
         F ----------------------------------------------> +x  (the fixed gripper's axis)

    F = fixed gripper pad centre (calibrated), c = cable point at the moving pad centre
        = TCP position + y * (sensor Y axis);  alpha = atan2(c_y - F_y, c_x - F_x)
    v = speed * (cos(alpha + phi), sin(alpha + phi))

So ``phi = 0`` pulls straight away from the fixed gripper along the cable's chord, and a
positive phi turns the pull counter-clockwise (toward +y). The LQR law is ``phi = -K x``
(clamped to ``+-max_phi_rad`` so the gripper always makes progress along the cable).
"""

from __future__ import annotations

import math
from typing import Protocol, runtime_checkable

import numpy as np
from scipy.spatial.transform import Rotation

from cabletree.errors import UnknownNameError, did_you_mean
from cabletree.types import Pose

__all__ = [
    "CONTROLLERS",
    "LQRController",
    "LowPass",
    "OpenLoopController",
    "PController",
    "PoseController",
    "alpha_from_measurements",
    "cable_point_world",
    "cable_theta",
    "make_pose_controller",
    "phi_from_velocity",
    "pulling_velocity",
    "wrap_angle",
]

CONTROLLERS = ("lqr", "p", "open-loop", "open-loop-regrasp")
"""Controller names the command line accepts (``open-loop-regrasp`` is open loop here)."""


def wrap_angle(angle_rad: float) -> float:
    """An angle wrapped into ``[-pi, pi)``."""
    return (float(angle_rad) + math.pi) % (2.0 * math.pi) - math.pi


def pulling_velocity(alpha_rad: float, phi_rad: float, speed_m_s: float) -> np.ndarray:
    """The horizontal TCP velocity for a pull at ``phi`` relative to ``alpha`` (module figure).

    Args:
        alpha_rad: the cable's alpha.
        phi_rad: pulling direction relative to alpha.
        speed_m_s: following speed (>= 0).

    Returns:
        ``[vx, vy]`` in the world frame, m/s.
    """
    direction = alpha_rad + phi_rad
    return speed_m_s * np.array([math.cos(direction), math.sin(direction)])


def phi_from_velocity(vx_m_s: float, vy_m_s: float, alpha_rad: float) -> float:
    """The pulling direction relative to alpha of a horizontal TCP velocity (inverse map).

    Args:
        vx_m_s, vy_m_s: horizontal TCP velocity in the world frame.
        alpha_rad: the cable's alpha.

    Returns:
        phi in ``[-pi, pi)``.
    """
    return wrap_angle(math.atan2(vy_m_s, vx_m_s) - alpha_rad)


def cable_point_world(tcp_pose: Pose, y_m: float) -> np.ndarray:
    """World position of the cable at the moving pad centre, from the TCP pose and measured y.

    Args:
        tcp_pose: the moving gripper's TCP pose (the pad centre lies on the TCP's z line).
        y_m: measured cable offset along the sensor Y axis.

    Returns:
        ``[x, y, z]`` in metres.
    """
    sensor_y_axis = Rotation.from_rotvec([tcp_pose.rx, tcp_pose.ry, tcp_pose.rz]).apply(
        [0.0, 1.0, 0.0])
    return tcp_pose.position + y_m * sensor_y_axis


def alpha_from_measurements(tcp_pose: Pose, y_m: float, fixed_gripper: Pose) -> float:
    """alpha as a robot measures it: from its TCP pose, the measured y and the calibrated
    fixed-gripper pose (docs/frames.md), never from the simulator's truth.

    Args:
        tcp_pose: the moving gripper's TCP pose.
        y_m: measured cable offset across the moving pad (sensor Y).
        fixed_gripper: calibrated pose of the fixed gripper's pad centre; its axis is its
            local +x projected onto the horizontal plane.

    Returns:
        alpha in ``[-pi, pi)``, radians.
    """
    c = cable_point_world(tcp_pose, y_m)
    chord = c[:2] - fixed_gripper.position[:2]
    axis = Rotation.from_rotvec([fixed_gripper.rx, fixed_gripper.ry, fixed_gripper.rz]).apply(
        [1.0, 0.0, 0.0])
    return wrap_angle(math.atan2(chord[1], chord[0]) - math.atan2(axis[1], axis[0]))


def _yaw(pose: Pose) -> float:
    """Heading of the pose's X axis seen from above, radians."""
    v = Rotation.from_rotvec([pose.rx, pose.ry, pose.rz]).apply([1.0, 0.0, 0.0])
    return math.atan2(v[1], v[0])


def cable_theta(tcp_pose: Pose, measured_rad: float, fixed_gripper: Pose) -> float:
    """The pose state's theta: the cable's angle at the moving pad against the fixed
    gripper's axis (docs/frames.md), from the angle measured against the sensor X axis.

    The paper's gripper never turns, so there the two are the same; a regrasp may leave the
    moving gripper turned about the vertical (:class:`cabletree.skills.regrasp.RegraspSkill`),
    and the learned model is about the cable's direction against the pull, not against the
    pad.

    Args:
        tcp_pose: the moving gripper's TCP pose (sensor X along the TCP's X axis).
        measured_rad: the measured angle to the sensor X axis, radians.
        fixed_gripper: calibrated pose of the fixed gripper's pad centre.

    Returns:
        theta in ``[-pi, pi)``, radians; ``measured_rad`` itself while the TCP's X axis lies along
        the fixed gripper's.
    """
    offset = wrap_angle(_yaw(tcp_pose) - _yaw(fixed_gripper))
    return wrap_angle(measured_rad + offset) if offset != 0.0 else float(measured_rad)


def _planar_twist(vx: float, vy: float) -> np.ndarray:
    return np.array([vx, vy, 0.0, 0.0, 0.0, 0.0])


def _state(state: np.ndarray | list[float]) -> np.ndarray:
    x = np.asarray(state, dtype=float).reshape(-1)
    if x.shape != (3,):
        raise ValueError(f"the cable state is [y, theta, alpha], got {x.shape[0]} values")
    return x


@runtime_checkable
class PoseController(Protocol):
    """What every pose controller provides."""

    name: str

    def command(self, state: np.ndarray, speed_m_s: float) -> np.ndarray:
        """The TCP twist (6, world frame) for the estimated state ``[y, theta, alpha]``."""
        ...

    def reset(self) -> None:
        """Start a new run (re-seeds any noise)."""
        ...


class OpenLoopController:
    """Constant +x at the following speed, whatever the cable does."""

    name = "open-loop"

    def command(self, state: np.ndarray, speed_m_s: float) -> np.ndarray:
        """Returns ``[speed, 0, 0, 0, 0, 0]``; the state is checked but not used."""
        _state(state)
        return _planar_twist(speed_m_s, 0.0)

    def reset(self) -> None:
        """Nothing to forget."""


class PController:
    """The paper's data-collection law (eq. 4): ``v_y = Kp_v y + N``, ``v_x`` = speed.

    Moving the sensor toward +y drags a cable lying at +y back toward the pad centre, so the
    gain is positive.

    Args:
        kp_v_per_s: Kp_v, (m/s of TCP y velocity) per metre of cable offset y.
        noise_m_s: half-width of the uniform noise N ~ U[-noise, noise] (0 disables it).
        seed: seed of the noise; :meth:`reset` restarts the same sequence.
        noise_hold_calls: a new noise value is drawn every this many calls (1: every call;
            at a 125 Hz arm rate, 4 holds it for one 30 Hz tactile frame).
    """

    name = "p"

    def __init__(self, kp_v_per_s: float = 2.0, noise_m_s: float = 0.0, seed: int = 0,
                 noise_hold_calls: int = 1):
        if not math.isfinite(kp_v_per_s) or not (math.isfinite(noise_m_s) and noise_m_s >= 0):
            raise ValueError(f"PController needs finite kp_v and noise >= 0, got "
                             f"{kp_v_per_s}, {noise_m_s}")
        if noise_hold_calls < 1:
            raise ValueError(f"noise_hold_calls must be >= 1, got {noise_hold_calls}")
        self.kp_v_per_s = kp_v_per_s
        self.noise_m_s = noise_m_s
        self.seed = seed
        self.noise_hold_calls = int(noise_hold_calls)
        self.reset()

    def reset(self) -> None:
        """Restart the noise sequence from the seed."""
        self._rng = np.random.default_rng(self.seed)
        self.last_noise_m_s = 0.0
        self._calls = 0

    def command(self, state: np.ndarray, speed_m_s: float) -> np.ndarray:
        """``[speed, Kp_v y + N, 0, 0, 0, 0]``."""
        y = _state(state)[0]
        if self.noise_m_s > 0 and self._calls % self.noise_hold_calls == 0:
            self.last_noise_m_s = float(self._rng.uniform(-self.noise_m_s, self.noise_m_s))
        self._calls += 1
        return _planar_twist(speed_m_s, self.kp_v_per_s * y + self.last_noise_m_s)


class LowPass:
    """First-order low-pass of a sampled signal, ``v += (1 - exp(-dt / tau)) (x - v)``.

    The LQR follower passes theta's estimate through one when its model asks for it
    (:attr:`cabletree.control.model.CableModel.theta_lowpass_s`): in the simulator, theta's
    estimate ripples as each capsule joint of the chain is drawn into the pads (0.6 Hz at
    25 mm/s), and a model whose gain weighs theta strongly turns that ripple into a pull that
    swings across the clamp. The first sample after :meth:`reset` passes unchanged.

    Args:
        time_constant_s: tau, seconds; 0 passes every sample through unchanged.

    Raises:
        ValueError: tau negative or not finite.
    """

    def __init__(self, time_constant_s: float):
        if not (math.isfinite(time_constant_s) and time_constant_s >= 0):
            raise ValueError(f"LowPass time_constant_s must be finite and >= 0, got "
                             f"{time_constant_s}")
        self.time_constant_s = float(time_constant_s)
        self.value: float | None = None
        self._stamp_s = 0.0

    def reset(self) -> None:
        """Forget the signal: the next sample starts the filter."""
        self.value = None

    def update(self, sample: float, stamp_s: float) -> float:
        """Filter one sample.

        Args:
            sample: the new value.
            stamp_s: its time stamp, seconds (no later than the previous one: the filtered
                value stays).

        Returns:
            The filtered value.
        """
        dt_s = stamp_s - self._stamp_s
        self._stamp_s = stamp_s
        if self.value is None or self.time_constant_s == 0.0:
            self.value = float(sample)
        elif dt_s > 0:
            self.value += -math.expm1(-dt_s / self.time_constant_s) * (float(sample) - self.value)
        return self.value


class LQRController:
    """``phi = -K x`` from a learned model; the TCP moves at ``alpha + phi`` at the speed.

    Args:
        gain: K, shape ``(1, 3)`` (or 3 numbers), e.g. ``CableModel.K``.
        max_phi_rad: |phi| is clamped to this, so the pull always has a forward component.
    """

    name = "lqr"

    def __init__(self, gain: np.ndarray | list[float], max_phi_rad: float = math.radians(60)):
        k = np.asarray(gain, dtype=float).reshape(-1)
        if k.shape != (3,) or not np.all(np.isfinite(k)):
            raise ValueError(f"the LQR gain K has 3 finite values, got {k.tolist()}")
        if not 0 < max_phi_rad <= math.pi / 2:
            raise ValueError(f"max_phi_rad must be in (0, pi/2], got {max_phi_rad}")
        self.gain = k
        self.max_phi_rad = max_phi_rad
        self.last_phi_rad = 0.0

    def phi(self, state: np.ndarray) -> float:
        """The clamped control input ``phi = -K x`` for a state."""
        raw = -float(self.gain @ _state(state))
        return min(max(raw, -self.max_phi_rad), self.max_phi_rad)

    def command(self, state: np.ndarray, speed_m_s: float) -> np.ndarray:
        """The twist pulling at ``alpha + phi`` (module figure)."""
        x = _state(state)
        self.last_phi_rad = self.phi(x)
        vx, vy = pulling_velocity(x[2], self.last_phi_rad, speed_m_s)
        return _planar_twist(vx, vy)

    def reset(self) -> None:
        """Nothing to forget (the law is static)."""
        self.last_phi_rad = 0.0


def make_pose_controller(name: str, *, gain: np.ndarray | None = None, kp_v_per_s: float = 2.0,
                         noise_m_s: float = 0.0, seed: int = 0) -> PoseController:
    """A pose controller by its command-line name (:data:`CONTROLLERS`).

    Args:
        name: ``lqr``, ``p``, ``open-loop`` or ``open-loop-regrasp``.
        gain: the LQR gain K (required for ``lqr``).
        kp_v_per_s: the P controller's gain.
        noise_m_s: the P controller's noise half-width.
        seed: the P controller's noise seed.

    Returns:
        The controller.

    Raises:
        UnknownNameError: an unknown name, or ``lqr`` without a gain.
    """
    if name == "lqr":
        if gain is None:
            raise UnknownNameError("controller 'lqr' needs a model with an LQR gain K")
        return LQRController(gain)
    if name == "p":
        return PController(kp_v_per_s, noise_m_s, seed)
    if name in ("open-loop", "open-loop-regrasp"):
        return OpenLoopController()
    raise UnknownNameError(f"unknown controller '{name}'{did_you_mean(name, CONTROLLERS)}; "
                           f"choose one of {', '.join(CONTROLLERS)}")
