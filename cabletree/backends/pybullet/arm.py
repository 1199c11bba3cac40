"""The simulated arm: the moving gripper's TCP driven like ur_rtde ``speedL``.

The TCP rides on six joints of :class:`~cabletree.backends.pybullet.gripper.MovingGripperBody`
(x, y, z prismatic; ZXY Euler revolute) driven by stiff velocity motors, so the TCP follows
the commanded twist exactly (a UR5 under ``speedL`` tracks its TCP velocity within a few mm/s;
its joints are not modelled). Like the controller box, the arm ramps to each new velocity at
the acceleration given with the command and brakes to rest when a command's duration runs out.
Limits (workspace, speed, acceleration, contact force) are enforced once, in
``backends/base.py``; the force at the tool is the sum of the contact forces on the gripper.
"""

from __future__ import annotations

import math

import numpy as np
import pybullet as p
from scipy.spatial.transform import Rotation

from cabletree.backends.base import Arm, ArmLimits
from cabletree.backends.pybullet.clock import SimClock
from cabletree.backends.pybullet.gripper import MovingGripperBody
from cabletree.types import Pose

__all__ = ["SimArm"]

CONTROL_RATE_HZ = 125.0
"""Rate of the UR5's controller (CB3), used for blocking moves."""
ARM_NOISE_TAU_S = 0.1
"""Correlation time of the injected TCP velocity error (:class:`~cabletree.faults.SimFaults`)."""


def euler_rates(euler_zxy: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """Intrinsic ZXY Euler angle rates giving the world angular velocity ``omega``.

    Args:
        euler_zxy: present ``(a, b, c)``: about z, then the turned x, then the turned y.
        omega: world angular velocity.

    Returns:
        ``(a, b, c)`` rates.
    """
    a, b, _ = euler_zxy
    ca, sa, cb, sb = math.cos(a), math.sin(a), math.cos(b), math.sin(b)
    # omega = rate_a * ez + rate_b * Rz ex + rate_c * Rz Rx ey
    m = np.array([[0.0, ca, -sa * cb], [0.0, sa, ca * cb], [1.0, 0.0, sb]])
    # Damped least squares near the singular b = +-90 deg (the tool rolled onto its side,
    # where a and c turn about the same axis); away from it this is the exact solve.
    damping = 1e-6
    return m.T @ np.linalg.solve(m @ m.T + damping * np.eye(3), omega)


def _rotvec(quat) -> tuple[float, float, float]:
    """Rotation vector of a unit quaternion ``(x, y, z, w)`` (as scipy's ``as_rotvec``, at a
    fraction of its cost: the TCP pose is read several times every control cycle)."""
    x, y, z, w = (float(v) for v in quat)
    if w < 0.0:
        x, y, z, w = -x, -y, -z, -w
    n = math.sqrt(x * x + y * y + z * z)
    if n < 1e-12:
        return 2.0 * x, 2.0 * y, 2.0 * z
    k = 2.0 * math.atan2(n, w) / n
    return k * x, k * y, k * z


class SimArm(Arm):
    """:class:`~cabletree.backends.base.Arm` on the simulated TCP.

    Args:
        body: the moving gripper's multibody (its first six joints are the arm).
        clock: the sim clock (blocking moves advance it).
        limits: the envelope.
        speed_scale: share of the commanded twist realised (fault injection; 1 = exact).
        noise_m_s: std. dev. of a random linear velocity error while a speed command is in
            force (fault injection; per axis, correlation time :data:`ARM_NOISE_TAU_S`,
            renewed at the controller's 125 Hz).
        seed: seed of that error.
    """

    def __init__(self, body: MovingGripperBody, clock: SimClock, limits: ArmLimits,
                 speed_scale: float = 1.0, noise_m_s: float = 0.0, seed: int = 0):
        super().__init__(limits, clock.now)
        self.body = body
        self.clock = clock
        self.client = body.client
        if not (speed_scale > 0 and noise_m_s >= 0):
            raise ValueError(f"arm faults: speed_scale must be > 0 and noise_m_s >= 0, got "
                             f"{speed_scale} and {noise_m_s}")
        self.speed_scale = float(speed_scale)
        self.noise_m_s = float(noise_m_s)
        self._rng = np.random.default_rng([int(seed), 0xA53])
        self._noise = np.zeros(3)
        self._next_noise_s = -math.inf
        # The TCP's rotation links are massless placeholders; with zero inertia the joint
        # motors could not hold the orientation and the TCP tilted 5-20 deg whenever the arm
        # accelerated with a cable in the grip. A small inertia makes the motors hold it.
        for joint in MovingGripperBody.ARM_JOINTS[3:]:
            p.changeDynamics(body.body, joint, localInertiaDiagonal=[1e-3] * 3,
                             physicsClientId=body.client)
        self._twist = np.zeros(6)
        self._goal = np.zeros(6)
        self._accel = limits.max_linear_accel_m_s2
        self._until = -math.inf
        self._rotated = True
        self.reset()

    def reset(self) -> None:
        """At rest, no command in force (episode reset)."""
        self._twist = np.zeros(6)
        self._goal = np.zeros(6)
        self._until = -math.inf
        self._last_twist = np.zeros(6)
        self._last_time = -math.inf
        self._last_until = -math.inf
        self._steady = True
        self._at_rest = True
        self._noise = np.zeros(3)
        self._next_noise_s = -math.inf
        self._applied = np.zeros(6)
        self._apply(np.zeros(6))

    # --------------------------------------------------------------- per step

    def pre_step(self) -> None:
        """Ramp the TCP twist toward the command in force (called every physics step)."""
        if self.noise_m_s > 0:
            self._renew_noise()
        if self._steady and (self._at_rest or self.clock.now() < self._until):
            return  # nothing changes: keep the per-step cost near zero
        goal = self._goal if self.clock.now() < self._until else np.zeros(6)
        dt = self.clock.world.dt
        dv = goal - self._twist
        lin, ang = dv[:3], dv[3:]
        a_lin = self._accel * dt
        a_ang = self.limits.max_angular_accel_rad_s2 * dt
        n_lin, n_ang = float(np.linalg.norm(lin)), float(np.linalg.norm(ang))
        if n_lin > a_lin:
            lin = lin * (a_lin / n_lin)
        if n_ang > a_ang:
            ang = ang * (a_ang / n_ang)
        self._twist = self._twist + np.concatenate([lin, ang])
        self._apply(self._twist)
        rotating = bool(np.any(self._twist[3:]))
        self._steady = bool(np.array_equal(self._twist, goal)) and not rotating
        self._at_rest = not np.any(self._twist)

    def _renew_noise(self) -> None:
        now = self.clock.now()
        if now < self._next_noise_s:
            return
        period = 1.0 / CONTROL_RATE_HZ
        self._next_noise_s = now + period
        if self._at_rest and not np.any(self._goal):
            self._noise = np.zeros(3)  # a UR5 at rest holds its position
            return
        a = math.exp(-period / ARM_NOISE_TAU_S)
        self._noise = a * self._noise + math.sqrt(1.0 - a * a) * self.noise_m_s \
            * self._rng.standard_normal(3)
        self._steady = False  # re-apply this step

    def _apply(self, twist: np.ndarray) -> None:
        if self.speed_scale != 1.0 or self.noise_m_s > 0:
            twist = twist * self.speed_scale
            if np.any(twist[:3]):
                twist = twist + np.concatenate([self._noise, np.zeros(3)])
        self._applied = np.asarray(twist, float)
        euler = self._euler()
        rates = euler_rates(euler, twist[3:]) if np.any(twist[3:]) else np.zeros(3)
        vel = list(twist[:3]) + list(rates)
        forces = [500.0, 500.0, 500.0, 50.0, 50.0, 50.0]
        p.setJointMotorControlArray(self.body.body, list(MovingGripperBody.ARM_JOINTS),
                                    p.VELOCITY_CONTROL, targetVelocities=vel, forces=forces,
                                    physicsClientId=self.client)
        if np.any(twist[3:]) or self._rotated:
            self.body.servo.update_orientation(self.body.tcp_state()[1])
            self._rotated = bool(np.any(twist[3:]))

    def _euler(self) -> np.ndarray:
        st = p.getJointStates(self.body.body, [3, 4, 5], physicsClientId=self.client)
        return np.array([s[0] for s in st])

    # --------------------------------------------------------------- hooks

    def _read_tcp_pose(self) -> Pose:
        pos, quat = self.body.tcp_state()
        return Pose(*pos, *_rotvec(quat))

    def _read_tcp_velocity(self) -> np.ndarray:
        return self._applied.copy()

    def _read_tcp_force(self) -> np.ndarray:
        # A wrist force sensor's view: every contact on the gripper's links (pads on the
        # cable, fingers on the jack), summed. Only the normal forces: the squeeze on the
        # cable cancels between the two pads, and ramming a fixture is a normal force.
        force = np.zeros(3)
        own = self.body.body
        for cp in p.getContactPoints(bodyA=own, physicsClientId=self.client):
            if cp[2] != own:  # not the fingers on each other
                force += cp[9] * np.asarray(cp[7])  # normal force, on B's normal toward A
        return force

    def _send_tcp_velocity(self, twist: np.ndarray, accel_m_s2: float, duration_s: float) -> None:
        self._goal = np.asarray(twist, float).copy()
        self._accel = accel_m_s2
        self._until = self.clock.now() + duration_s
        self._steady = False

    def _send_stop(self) -> None:
        self._goal = np.zeros(6)
        self._until = -math.inf
        self._steady = False

    def _send_move(self, pose: Pose, speed_m_s: float, accel_m_s2: float) -> None:
        """Straight-line move with a trapezoidal speed profile, run on the sim clock."""
        self._send_stop()
        while np.any(self._twist):  # brake first, as the controller box does
            self.clock.sleep(self.clock.world.dt)
        start = self._read_tcp_pose()
        p0, p1 = start.position, pose.position
        e0 = self._euler()
        e1 = Rotation.from_rotvec([pose.rx, pose.ry, pose.rz]).as_euler("ZXY")
        de = (e1 - e0 + math.pi) % (2 * math.pi) - math.pi
        dist = float(np.linalg.norm(p1 - p0))
        t_lin = _trapezoid_time(dist, speed_m_s, accel_m_s2)
        rot = float(np.max(np.abs(de)))
        t_rot = _trapezoid_time(rot, self.limits.max_angular_speed_rad_s,
                                self.limits.max_angular_accel_rad_s2)
        total = max(t_lin, t_rot)
        period = 1.0 / CONTROL_RATE_HZ
        t0 = self.clock.now()
        q0 = np.concatenate([p0, e0])
        dq = np.concatenate([p1 - p0, de])
        while True:
            t = self.clock.now() - t0
            if t >= total:
                break
            s_next = _profile(min(t + period, total) / total) if total > 0 else 1.0
            target = q0 + dq * s_next
            st = p.getJointStates(self.body.body, list(MovingGripperBody.ARM_JOINTS),
                                  physicsClientId=self.client)
            q = np.array([s[0] for s in st])
            vel = (target - q) / period
            p.setJointMotorControlArray(self.body.body, list(MovingGripperBody.ARM_JOINTS),
                                        p.VELOCITY_CONTROL, targetVelocities=vel.tolist(),
                                        forces=[500.0] * 3 + [50.0] * 3,
                                        physicsClientId=self.client)
            self.clock.sleep(period)
        self._twist = np.zeros(6)
        self._apply(np.zeros(6))
        self._steady = self._at_rest = True
        self.clock.sleep(self.clock.world.dt)


def _trapezoid_time(dist: float, speed: float, accel: float) -> float:
    if dist <= 0:
        return 0.0
    if dist < speed * speed / accel:
        return 2.0 * math.sqrt(dist / accel)
    return dist / speed + speed / accel


def _profile(u: float) -> float:
    """Smooth 0 -> 1 progress (a cubic ease) for the blocking move's set points."""
    u = min(max(u, 0.0), 1.0)
    return u * u * (3.0 - 2.0 * u)
