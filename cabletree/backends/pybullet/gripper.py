"""The two simulated grippers: the moving one on the arm and the fixed one on the table.

Finger drive (both grippers) models the XM430-W210 in current-based position mode behind the
paper's slide-crank linkage: the width target is followed with a limited finger speed (the
profile velocity), and each finger is pushed by a spring-damper force toward its reference,
``F = clip(K (q_ref - q) - D dq, +-F_max)``, with ``F_max`` proportional to the current limit.
So closing the target below the cable's width presses harder, up to the current limit, as on
the real gripper. ``K`` and the finger mass put the servo's bandwidth near 50 Hz.

Moving gripper: one PyBullet multibody with a fixed base at the world origin: three prismatic
and three revolute joints (x, y, z, then yaw, pitch, roll) carry the TCP (the arm, see
``arm.py``), and two prismatic fingers close along the TCP's z. Each finger ends in a gel pad
(a box the size of the GelSight sensing area, compliant contact) with friction 1.0: Bullet
multiplies friction coefficients, so the cable's own coefficient is the one that acts. The pads
use PyBullet's friction anchors (positional static friction): without them the cable crept
across a firmly closed pad in ~0.1 mm jumps each time the contact points were refreshed,
measured 1.7 mm in 0.8 s at rest with the friction below 0.3 mu * N, and walked out of a
600 mA grip during a regrasp.

Fixed gripper: a static body with two fingers (visual) whose grip is a weld: closing on the
cable fixes the capsule under its pad centre to the world, opening releases it, so the cable
can be fed to it for a regrasp. Its pads do not collide with the cable (the cable never slides
there, and the contacts would cost simulation time).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pybullet as p
from scipy.spatial.transform import Rotation

from cabletree.backends.base import Gripper, GripperLimits
from cabletree.backends.pybullet.rope import FIXTURE_GROUP
from cabletree.types import Pose, SensorGeometry

__all__ = [
    "FingerServo",
    "FixedGripperBody",
    "MovingGripperBody",
    "ServoOptions",
    "SimGripper",
]

PAD_THICKNESS_M = 0.003
"""Gel pad (box) thickness."""


RELEASE_MARGIN_M = 2e-4
"""The fixed gripper lets its cable go once its opening target stands this far past the
cable's diameter: a goal at the fingers' present opening (a servo told to hold where it is,
to within one position tick) keeps holding it."""


@dataclass(frozen=True)
class ServoOptions:
    """The finger drive model (XM430-W210 behind the linkage, per finger).

    Args:
        stiffness_n_per_m: position loop stiffness per finger.
        damping_n_s_per_m: velocity damping per finger.
        newton_per_ma: finger force per mA of current limit (1000 mA -> 8 N).
        max_speed_m_s: finger speed limit (profile velocity through the linkage).
        finger_mass_kg: moving mass of one finger.
        pad_stiffness_n_per_m: gel contact stiffness (PyBullet ``contactStiffness``).
        pad_damping: gel contact damping (PyBullet ``contactDamping``).
    """

    stiffness_n_per_m: float = 2000.0
    damping_n_s_per_m: float = 6.0
    newton_per_ma: float = 0.008
    max_speed_m_s: float = 0.10
    finger_mass_kg: float = 0.02
    pad_stiffness_n_per_m: float = 3.0e4
    pad_damping: float = 30.0


class FingerServo:
    """The finger drive of two prismatic joints ``q`` = half opening (module notes).

    The spring-damper force law is evaluated before every physics step (:meth:`step`) and
    applied as joint torques (``TORQUE_CONTROL``, a few microseconds a call). PyBullet's
    ``PD_CONTROL`` computes the same explicit law in the server, but each
    ``setJointMotorControlArray`` call in that mode costs about 1.6 ms (measured), and the
    reference moves at the profile speed between most grip commands: it cost 15 % of a
    following episode's wall time.

    Args:
        client: PyBullet client.
        body: multibody holding the finger joints.
        joints: the two finger joint indices (upper, lower).
        axes_local: each joint's axis in the TCP link frame.
        options: drive constants.
        dt: physics step.
        gravity: gravity magnitude (for the compensation).
    """

    def __init__(self, client: int, body: int, joints: tuple[int, int],
                 axes_local: tuple[np.ndarray, np.ndarray], options: ServoOptions, dt: float,
                 gravity: float):
        self.client, self.body, self.joints = client, body, list(joints)
        self.axes_local = np.asarray(axes_local, float)
        self.options = options
        self.dt = dt
        self.gravity = gravity
        self.target_half_m = 0.05
        self.reference_half_m = 0.05
        self.max_force_n = options.newton_per_ma * 1000.0
        self.gravity_comp_n = (0.0, 0.0)
        self.ramping = False
        self.update_orientation([0, 0, 0, 1.0])

    def set_target(self, width_m: float, current_ma: float) -> None:
        """New opening target and current limit."""
        self.target_half_m = width_m / 2.0
        self.max_force_n = self.options.newton_per_ma * current_ma
        self.ramping = self.target_half_m != self.reference_half_m

    def reset(self, half_m: float) -> None:
        """Put reference and target at ``half_m`` (the fingers are placed there)."""
        self.target_half_m = self.reference_half_m = half_m
        self.ramping = False

    def step(self) -> None:
        """Advance the reference at the profile speed and apply the finger forces (call
        before every physics step)."""
        if self.ramping:
            step = self.options.max_speed_m_s * self.dt
            err = self.target_half_m - self.reference_half_m
            if abs(err) <= step:
                self.reference_half_m = self.target_half_m
                self.ramping = False
            else:
                self.reference_half_m += step if err > 0 else -step
        # gravity compensation (the servo's integral term on the real gripper) inside the
        # clamp, as a target offset: k (ref + g / k - q) = k (ref - q) + g
        forces = self._law(self.gravity_comp_n)
        p.setJointMotorControlArray(self.body, self.joints, p.TORQUE_CONTROL, forces=forces,
                                    physicsClientId=self.client)

    def _law(self, offsets_n: tuple[float, float]) -> list[float]:
        """``clip(K (ref - q) + offset - D dq, +-F_max)`` per finger, at the present state."""
        o = self.options
        k, d, f_max = o.stiffness_n_per_m, o.damping_n_s_per_m, self.max_force_n
        ref = self.reference_half_m
        st = p.getJointStates(self.body, self.joints, physicsClientId=self.client)
        return [min(max(k * (ref - q) + g - d * v, -f_max), f_max)
                for (q, v, _, _), g in zip(st, offsets_n, strict=True)]

    def forces_n(self) -> tuple[float, float]:
        """Present drive force of each finger (positive closes), from the force law."""
        upper, lower = self._law((0.0, 0.0))
        return upper, lower

    def update_orientation(self, quat) -> None:
        """Recompute gravity compensation for a new TCP orientation (the arm calls this)."""
        m = np.asarray(p.getMatrixFromQuaternion(quat)).reshape(3, 3)
        axes = self.axes_local @ m.T
        comp = self.options.finger_mass_kg * self.gravity * axes[:, 2]
        self.gravity_comp_n = (float(comp[0]), float(comp[1]))

    def half_openings(self) -> np.ndarray:
        """Present joint positions (half openings) of both fingers."""
        st = p.getJointStates(self.body, self.joints, physicsClientId=self.client)
        return np.array([st[0][0], st[1][0]])


def _pad_shapes(client: int, geometry: SensorGeometry, collide: bool
                ) -> tuple[tuple[int, int], tuple[int, int]]:
    lx, ly = geometry.size_m
    half = [lx / 2.0, ly / 2.0, PAD_THICKNESS_M / 2.0]
    out = []
    for sign in (+1.0, -1.0):  # upper pad body above its surface, lower pad below
        centre = [0, 0, sign * PAD_THICKNESS_M / 2.0]
        col = (p.createCollisionShape(p.GEOM_BOX, halfExtents=half,
                                      collisionFramePosition=centre, physicsClientId=client)
               if collide else -1)
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half, visualFramePosition=centre,
                                  rgbaColor=[0.6, 0.7, 0.9, 0.8], physicsClientId=client)
        out.append((col, vis))
    return out[0], out[1]


class MovingGripperBody:
    """The arm's TCP joints and the moving gripper's fingers in one multibody.

    Joints 0-2: TCP x, y, z (prismatic, world axes); 3-5: revolute about z, then the turned
    x, then the turned y (intrinsic ZXY Euler angles of the TCP: singular only with the tool
    rolled 90 deg about x, a pose no task uses; ZYX was singular at the pin-down pose);
    6: upper finger; 7: lower finger (the sensor ``"moving"``).
    Finger joint position = distance of the pad surface from the TCP (half the opening).

    Args:
        client: PyBullet client.
        tcp_start: initial TCP position.
        geometry: sensor (pad) geometry.
        servo: finger drive constants.
        dt: physics step.
        gravity: gravity magnitude (for the servo's compensation).
    """

    ARM_JOINTS = (0, 1, 2, 3, 4, 5)
    TCP_LINK = 5
    UPPER, LOWER = 6, 7

    def __init__(self, client: int, tcp_start: np.ndarray, geometry: SensorGeometry,
                 servo: ServoOptions, dt: float, gravity: float):
        self.client = client
        (ucol, uvis), (lcol, lvis) = _pad_shapes(client, geometry, collide=True)
        housing = p.createVisualShape(p.GEOM_BOX, halfExtents=[0.02, 0.03, 0.01],
                                      visualFramePosition=[-0.03, 0, 0.03],
                                      rgbaColor=[0.3, 0.3, 0.3, 1], physicsClientId=client)
        mf = servo.finger_mass_kg
        masses = [0.5, 0.5, 0.5, 0.1, 0.1, 0.3, mf, mf]
        cols = [-1, -1, -1, -1, -1, -1, ucol, lcol]
        viss = [-1, -1, -1, -1, -1, housing, uvis, lvis]
        types = [p.JOINT_PRISMATIC] * 3 + [p.JOINT_REVOLUTE] * 3 + [p.JOINT_PRISMATIC] * 2
        axes = [[1, 0, 0], [0, 1, 0], [0, 0, 1], [0, 0, 1], [1, 0, 0], [0, 1, 0],
                [0, 0, 1], [0, 0, -1]]
        parents = [0, 1, 2, 3, 4, 5, 6, 6]
        n = len(masses)
        self.body = p.createMultiBody(
            baseMass=0, basePosition=[0, 0, 0], linkMasses=masses,
            linkCollisionShapeIndices=cols, linkVisualShapeIndices=viss,
            linkPositions=[[0, 0, 0]] * n, linkOrientations=[[0, 0, 0, 1]] * n,
            linkInertialFramePositions=[[0, 0, 0]] * n,
            linkInertialFrameOrientations=[[0, 0, 0, 1]] * n,
            linkParentIndices=parents, linkJointTypes=types, linkJointAxis=axes,
            physicsClientId=client)
        for j in (self.UPPER, self.LOWER):
            p.setCollisionFilterGroupMask(self.body, j, FIXTURE_GROUP, -1,
                                          physicsClientId=client)
            p.changeDynamics(self.body, j, lateralFriction=1.0,
                             contactStiffness=servo.pad_stiffness_n_per_m,
                             contactDamping=servo.pad_damping, frictionAnchor=1,
                             physicsClientId=client)
        p.setJointMotorControlArray(self.body, [self.UPPER, self.LOWER], p.VELOCITY_CONTROL,
                                    forces=[0, 0], physicsClientId=client)
        self.servo = FingerServo(client, self.body, (self.UPPER, self.LOWER),
                                 (np.array([0, 0, 1.0]), np.array([0, 0, -1.0])),
                                 servo, dt, gravity)
        self.place(np.asarray(tcp_start, float), np.zeros(3), 0.05)

    def place(self, tcp_position: np.ndarray, euler_zxy: np.ndarray, width_m: float) -> None:
        """Teleport TCP and fingers (episode reset only)."""
        c = self.client
        vals = list(tcp_position) + list(euler_zxy)
        for j, v in zip(self.ARM_JOINTS, vals, strict=True):
            p.resetJointState(self.body, j, float(v), 0.0, physicsClientId=c)
        for j in (self.UPPER, self.LOWER):
            p.resetJointState(self.body, j, width_m / 2.0, 0.0, physicsClientId=c)
        self.servo.reset(width_m / 2.0)
        self.servo.update_orientation(
            Rotation.from_euler("ZXY", np.asarray(euler_zxy, float)).as_quat())

    def tcp_state(self) -> tuple[np.ndarray, np.ndarray]:
        """TCP world position and orientation quaternion."""
        s = p.getLinkState(self.body, self.TCP_LINK, physicsClientId=self.client)
        return np.asarray(s[4]), np.asarray(s[5])

    def pad_frame(self) -> tuple[np.ndarray, np.ndarray]:
        """World position and quaternion of the lower pad's sensor frame (surface centre)."""
        s = p.getLinkState(self.body, self.LOWER, physicsClientId=self.client)
        return np.asarray(s[4]), np.asarray(s[5])

    def width_m(self) -> float:
        """Present opening (sum of both half openings)."""
        return float(np.sum(self.servo.half_openings()))


class FixedGripperBody:
    """The gripper on the table; grips by a weld (module notes).

    Closing on the cable (the target below the cable's width, the cable within the jaws)
    fixes it to the world with a ``JOINT_FIXED`` constraint once a closing finger meets it
    (where it lies in the jaws' plane nearest the pad centre, see :meth:`_under_pad`); the
    constraint's anchor then follows the fingers into the jaws' plane at their speed. Opening
    (target at or above the cable's width) removes it.
    The fingers move at the servo's speed and stop on the cable; the squeeze force follows
    the same law as the moving gripper's (``K (d - target) / 2``, clamped by the current).

    Args:
        client: PyBullet client.
        pose: pad centre pose (the TCP of this gripper).
        geometry: sensor (pad) geometry.
        servo: finger drive constants (force per mA, speed).
        rope: the cable.
    """

    UPPER, LOWER = 0, 1
    WELD_MAX_FORCE_N = 50.0
    """Strength of the weld (far above any friction the moving gripper can apply)."""
    CAPTURE_MARGIN_M = 0.006
    """The fingers are longer than the gel along x: cable this far beyond the pad is caught."""
    FLAT_TOLERANCE_M = 0.0005
    """A cable whose centreline is within this of the jaws' plane lies in it."""

    def __init__(self, client: int, pose: Pose, geometry: SensorGeometry,
                 servo: ServoOptions, rope):
        self.client = client
        self.pose = pose
        self.options = servo
        self.rope = rope
        self.geometry = geometry
        (_, uvis), (_, lvis) = _pad_shapes(client, geometry, collide=False)
        rot = Rotation.from_rotvec([pose.rx, pose.ry, pose.rz])
        self.rotation = rot
        self.body = p.createMultiBody(
            baseMass=0, basePosition=pose.position.tolist(), baseOrientation=rot.as_quat(),
            linkMasses=[0.01, 0.01], linkCollisionShapeIndices=[-1, -1],
            linkVisualShapeIndices=[uvis, lvis], linkPositions=[[0, 0, 0]] * 2,
            linkOrientations=[[0, 0, 0, 1]] * 2, linkInertialFramePositions=[[0, 0, 0]] * 2,
            linkInertialFrameOrientations=[[0, 0, 0, 1]] * 2, linkParentIndices=[0, 0],
            linkJointTypes=[p.JOINT_PRISMATIC] * 2, linkJointAxis=[[0, 0, 1], [0, 0, -1]],
            physicsClientId=client)
        p.setJointMotorControlArray(self.body, [0, 1], p.VELOCITY_CONTROL, forces=[0, 0],
                                    physicsClientId=client)
        self.target_m = 0.1
        self.max_force_n = servo.newton_per_ma * 1000.0
        self.width_now_m = 0.1
        self.squeeze_n = 0.0
        self.constraint: int | None = None
        self.held_segment: int | None = None
        self._weld_local: np.ndarray | None = None
        self._shown = -1.0

    def set_target(self, width_m: float, current_ma: float) -> None:
        """New opening target and current limit."""
        self.target_m = width_m
        self.max_force_n = self.options.newton_per_ma * current_ma

    def holding(self) -> bool:
        """Whether the weld holds the cable."""
        return self.constraint is not None

    def update(self, elapsed_s: float) -> None:
        """Move the fingers toward the target and make or break the weld."""
        d = self.rope.radius_m * 2.0
        step = self.options.max_speed_m_s * 2.0 * elapsed_s
        if self.constraint is not None:
            if self.target_m >= d + RELEASE_MARGIN_M:
                self.release()
            else:
                if self.width_now_m > d:  # still closing: sweep the cable into the jaws
                    self.width_now_m = max(self.width_now_m - step, d)
                    self._sweep()
                    self._show()
                self.squeeze_n = 0.0 if self.width_now_m > d else min(
                    self.options.stiffness_n_per_m * (d - self.target_m) / 2.0,
                    self.max_force_n)
                return
        goal = self.target_m
        if goal < self.width_now_m and goal < d and self.width_now_m > d:
            # closing: a finger meets a cable lying between the jaws once the opening has
            # shrunk to its offset from their plane, and sweeps it into that plane as it
            # closes on (at the fingers' speed: an instant snap yanked a cable that hung a
            # few mm below the jaws out of the moving gripper)
            after = max(self.width_now_m - step, d, goal)
            hit = self._under_pad()
            if hit is not None and abs(hit[3]) + self.rope.radius_m >= after / 2.0 - 1e-9:
                self.width_now_m = after
                self._weld(*hit[:3])
                if self.width_now_m <= d:
                    self.squeeze_n = min(self.options.stiffness_n_per_m * (d - goal) / 2.0,
                                         self.max_force_n)
                self._show()
                return
        self.width_now_m += min(max(goal - self.width_now_m, -step), step)
        self._show()

    def _anchor(self) -> np.ndarray:
        """World position of the weld's anchor: where the cable was taken, pushed toward the
        jaws' plane as far as the present opening forces it."""
        if self._weld_local is None:
            raise RuntimeError(f"{self.name} gripper: no weld to anchor")
        local = self._weld_local.copy()
        reach = max(self.width_now_m / 2.0 - self.rope.radius_m, 0.0)
        local[2] = min(max(local[2], -reach), reach)
        return self.pose.position + self.rotation.apply(local)

    def _sweep(self) -> None:
        """Move the weld's anchor with the closing fingers."""
        if self.constraint is None or self._weld_local is None:
            return
        p.changeConstraint(self.constraint, jointChildPivot=self._anchor().tolist(),
                           maxForce=self.WELD_MAX_FORCE_N, physicsClientId=self.client)

    def _show(self) -> None:
        if self.width_now_m != self._shown:  # only touch PyBullet when the fingers move
            for j in (self.UPPER, self.LOWER):
                p.resetJointState(self.body, j, self.width_now_m / 2.0,
                                  physicsClientId=self.client)
            self._shown = self.width_now_m

    def _under_pad(self) -> tuple[int, float, np.ndarray, float] | None:
        """Where the closing jaws take the cable: ``(segment, along_m, quat, z)`` (``z``: the
        cable's offset from the jaws' plane) or None when no cable lies between them.

        Of the cable between the jaws, the point nearest the pad centre among those already
        lying in the jaws' plane (within :data:`FLAT_TOLERANCE_M`), else the point nearest
        the centre. A cable handed over by the moving gripper often leaves its pads level
        and bends down a few mm within the jaws' reach (the rope bends at its joints, 4 cm
        apart); taking the bent-down part and lifting it into the plane levered the moving
        fingers open, where a real cable would bend over a few mm instead.
        """
        rope = self.rope
        nodes, quats = rope.link_frames()
        centre = self.pose.position
        a, ab = nodes[:-1], np.diff(nodes, axis=0)
        u = np.linspace(0.0, 1.0, max(2, round(rope.segment_m / 1e-3) + 1))
        points = a[:, None, :] + ab[:, None, :] * u[None, :, None]
        local = self.rotation.inv().apply((points - centre).reshape(-1, 3)).reshape(
            points.shape)
        lx, ly = self.geometry.size_m
        inside = ((np.abs(local[..., 0]) <= lx / 2.0 + self.CAPTURE_MARGIN_M)
                  & (np.abs(local[..., 1]) <= ly / 2.0)
                  & (np.abs(local[..., 2]) <= self.width_now_m / 2.0 + rope.radius_m))
        if not inside.any():
            return None
        flat = inside & (np.abs(local[..., 2]) <= self.FLAT_TOLERANCE_M)
        pick = flat if flat.any() else inside
        dist = np.where(pick, np.sum(local ** 2, axis=-1), np.inf)
        k, j = np.unravel_index(int(np.argmin(dist)), dist.shape)
        return int(k), float(u[j] * rope.segment_m), np.asarray(quats[k]), \
            float(local[k, j, 2])

    def _weld(self, segment: int, along_m: float, quat: np.ndarray) -> None:
        rope, c = self.rope, self.client
        nodes, _ = rope.link_frames()
        point = nodes[segment] + Rotation.from_quat(quat).apply([along_m, 0, 0])
        self._weld_local = self.rotation.inv().apply(point - self.pose.position)
        goal = self._anchor()  # the finger that met it pushes it in
        # createConstraint takes the pivot relative to the link's centre of mass, which is
        # half a segment along the capsule from its frame
        pivot = [along_m - rope.segment_m / 2.0, 0.0, 0.0]
        self.constraint = p.createConstraint(
            rope.body, rope.segment_links[segment], -1, -1, p.JOINT_FIXED, [0, 0, 0], pivot,
            goal.tolist(), [0, 0, 0, 1], quat.tolist(), physicsClientId=c)
        p.changeConstraint(self.constraint, maxForce=self.WELD_MAX_FORCE_N, physicsClientId=c)
        self.held_segment = segment

    def release(self) -> None:
        """Drop the weld."""
        if self.constraint is not None:
            p.removeConstraint(self.constraint, physicsClientId=self.client)
        self.constraint = None
        self.held_segment = None
        self._weld_local = None
        self.squeeze_n = 0.0

    def width_m(self) -> float:
        """Present opening."""
        return self.width_now_m

    def pad_frame(self) -> tuple[np.ndarray, np.ndarray]:
        """World position and quaternion of the lower pad's sensor frame."""
        pos = self.pose.position - self.rotation.apply([0, 0, self.width_now_m / 2.0])
        return pos, self.rotation.as_quat()


class SimGripper(Gripper):
    """:class:`~cabletree.backends.base.Gripper` on a simulated gripper body.

    Args:
        body: a :class:`MovingGripperBody` or :class:`FixedGripperBody`.
        limits: width/current envelope.
        name: ``"moving"`` or ``"fixed"``.
        now: the sim clock's ``now`` (needed only with a command lag).
        lag_s: delay before a command reaches the servo (fault injection: a slow bus).
    """

    def __init__(self, body, limits: GripperLimits, name: str,
                 now: Callable[[], float] | None = None, lag_s: float = 0.0):
        super().__init__(limits, name)
        self.body = body
        if lag_s > 0 and now is None:
            raise ValueError(f"gripper '{name}': a command lag needs the clock's now()")
        self.lag_s = float(lag_s)
        self._now = now
        self._pending: deque[tuple[float, float, float]] = deque()

    def _clock_now(self) -> float:
        if self._now is None:
            raise RuntimeError(f"gripper '{self.name}': a command lag needs the clock's now()")
        return self._now()

    def _send_width(self, width_m: float, current_ma: float) -> None:
        if self.lag_s > 0:
            self._pending.append((self._clock_now() + self.lag_s, width_m, current_ma))
            return
        self._deliver(width_m, current_ma)

    def _deliver(self, width_m: float, current_ma: float) -> None:
        if isinstance(self.body, MovingGripperBody):
            self.body.servo.set_target(width_m, current_ma)
        else:
            self.body.set_target(width_m, current_ma)

    def pre_step(self) -> None:
        """Hand lagged commands that are due to the servo (called every physics step)."""
        if not self._pending:
            return
        now = self._clock_now()
        while self._pending and self._pending[0][0] <= now:
            _, width, current = self._pending.popleft()
            self._deliver(width, current)

    def _read_width(self) -> float:
        return self.body.width_m()

    def _read_current_ma(self) -> float:
        opts = self.body.servo.options if isinstance(self.body, MovingGripperBody) \
            else self.body.options
        if isinstance(self.body, MovingGripperBody):
            force = float(np.mean(np.abs(self.body.servo.forces_n())))
        else:
            force = self.body.squeeze_n
        return force / opts.newton_per_ma if math.isfinite(force) else 0.0
