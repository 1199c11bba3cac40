"""The cable model: a reduced-coordinate chain of capsules with bending springs.

Measured: a chain of free capsules joined by point-to-point constraints cannot
give both < 1 % stretch and >= 5x real time: the constraint solver lets the chain stretch
under the grip's friction. This model keeps the capsules but joins them in *reduced
coordinates*: one PyBullet multibody whose links are the capsules, each joined to the previous
one by a universal joint (two revolute joints, pitch then yaw, about the node between them).
Links cannot separate, so the chain is inextensible by construction (the stretch the ground
truth reports is ~2e-6, the float32 precision of link states), and the solver only works on
contacts.
Torsion: a universal joint passes the turn about the cable's own axis on whole, so a chain
of them is rigid in torsion. A round cable's twist does not change its imprint, but with a
rigid chain the sideways lean of a stiff dangling part reaches the moving grip whole, as a
roll torque, once the fixed gripper lets go. Traced on hdmi_rubber (``bench cables``): it
turned the cable in the pads by up to 74 deg within 0.5 s. Stiff cables (bending stiffness
>= ``RopeOptions.twist_min_stiffness_nm2``; of the presets, hdmi_rubber) therefore get a third
revolute joint about the segment's axis at every ``twist_every``-th node, a lumped torsion
spring ``GJ / (twist_every * segment)`` with ``GJ = torsion_ratio * EI``. The lighter chains
stay rigid in torsion: with the same joints they go unstable (usb_rubber while
settling, usb_nylon as the fixed gripper lets go), and their dangling part is too light to
carry a roll torque that matters.

Bending: a spring torque ``-k (q - q_rest) - c dq`` on every bending joint with
``k = EI / segment`` (a discrete elastica), and the same law with the torsion spring and
``q_rest = 0`` on the twist joints, applied as joint torques before every physics step
(:meth:`Rope.apply_springs`, registered with the world's pre-step hooks). PyBullet's explicit
``PD_CONTROL`` motor computes the same law bit for bit, but its server-side loop cost 0.14 ms
a step on the 48 joints (half of ``stepSimulation`` in a still scene), against 0.065 ms for
the read, the arithmetic and the write from Python (measured).
``q_rest`` carries the cable's natural (plastic) curvature:
seeded random curvature and twist of the rest shape is what makes an open-loop slide lose the
cable. The capsules' rotational inertia is scaled up (x ``inertia_scale``) so the explicit
springs stay stable at a 1 ms step for the stiffest preset.

The chain has a floating base (its first segment); the fixed gripper holds the cable with a
fixed constraint on the capsule under its pad (``gripper.py``). ``fixed_base=True`` clamps the
first segment instead (used by the beam test).

The optional plug (headphone cable) is one more rigid link: a housing cylinder then the pin.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pybullet as p
from scipy.interpolate import PchipInterpolator
from scipy.spatial.transform import Rotation

from cabletree.cables import CableSpec

__all__ = ["FIXTURE_GROUP", "ROPE_GROUP", "Rope", "RopeOptions", "along_x"]

ROPE_GROUP = 1
"""Collision group of the cable's links."""
FIXTURE_GROUP = 2
"""Collision group of what the cable can touch (pads, jack)."""

_Y_TO_X = p.getQuaternionFromEuler([0.0, math.pi / 2.0, 0.0])  # capsule axis z -> x


@dataclass(frozen=True)
class RopeOptions:
    """Numerical choices of the rope model.

    Args:
        segment_m: target capsule length; the cable gets ``round(length / segment_m)``
            capsules.
        inertia_scale: factor on each capsule's rotational inertia about its centre.
        damping_ratio: bending damping ``c`` as a fraction of ``k`` times 1 s (c = ratio * k).
        joint_damping: PyBullet joint damping on every joint (N m s / rad), stabilises fast
            modes of the light links.
        intermediate_mass_kg: mass of the massless-in-spirit link between pitch and yaw joints.
        drag_per_s: PyBullet's linear and angular damping of the chain (air drag and the
            cable's internal friction). Without it a released loop of cable whips: measured
            at a regrasp, the falling 0.85 m of cable behind the grip pulled on it with more
            than mu * N (over 4 N from 22 g of cable) and tore it out of a 600 mA grip; at 1.0
            the peak stays below 0.6 mu * N.
        twist_every: on a stiff cable, every this many nodes gets a third revolute joint about
            the segment's axis: a lumped torsion spring ``GJ / (twist_every * segment)``.
        twist_min_stiffness_nm2: only cables at least this stiff in bending get the twist
            joints (of the presets, hdmi_rubber). The lighter chains went unstable with them
            (measured: usb_rubber while settling, usb_nylon as the fixed gripper let go),
            and a light cable's dangling part carries too little roll torque for the rigid
            torsion to matter.
        torsion_ratio: GJ / EI of the twist springs (0.7: about that of a solid round
            rubber or PVC jacket, G = E / (2 (1 + nu)) and J = 2 I).
    """

    def __post_init__(self) -> None:
        if self.twist_every < 1:
            raise ValueError(f"RopeOptions.twist_every must be >= 1, got {self.twist_every}")

    segment_m: float = 0.04
    inertia_scale: float = 30.0
    damping_ratio: float = 0.01
    joint_damping: float = 2e-6
    intermediate_mass_kg: float = 1e-6
    drag_per_s: float = 1.0
    twist_every: int = 5
    twist_min_stiffness_nm2: float = 1e-3
    torsion_ratio: float = 0.7


def along_x(quat, length: float) -> np.ndarray:
    """``length`` times the x axis of the unit quaternion ``(x, y, z, w)``'s rotation.

    Plain float arithmetic: this runs for every chain read and was the largest Python cost
    of the ground-truth sampling as a numpy cross product.
    """
    x, y, z, w = quat
    return np.array([length * (1.0 - 2.0 * (y * y + z * z)), length * 2.0 * (x * y + z * w),
                     length * 2.0 * (x * z - y * w)])


class Rope:
    """One cable in a PyBullet world.

    The cable's beginning (arc length 0) is the base link; arc length grows along the chain.
    Link ``i`` of :attr:`segment_links` is segment ``i`` (base = ``-1``).
    The bending springs act only while :meth:`apply_springs` runs before every physics step
    (``world.add_pre_step(rope.apply_springs)``; the backend registers it).

    Args:
        client: PyBullet client id.
        spec: the cable.
        start: world position of the cable's beginning.
        options: numerical choices.
        fixed_base: the first segment is fixed in the world (a clamp, as in the beam test);
            the backend uses a free cable held by the fixed gripper's weld.
        time_step_s: the physics step (stiff cables get more rotational inertia, see
            :attr:`inertia_scale`).
    """

    def __init__(self, client: int, spec: CableSpec, start: np.ndarray,
                 options: RopeOptions = RopeOptions(), fixed_base: bool = True,
                 time_step_s: float = 1e-3):
        self.client = client
        self.spec = spec
        self.options = options
        n = max(3, round(spec.length_m / options.segment_m))
        self.n_segments = n
        self.segment_m = spec.length_m / n
        self.radius_m = spec.radius_m
        seg = self.segment_m
        self.segment_mass_kg = spec.linear_density_kg_per_m * seg
        self.stiffness = spec.bending_stiffness_nm2 / seg
        self.damping = options.damping_ratio * self.stiffness
        # Explicit springs go unstable (a period-2 zigzag, measured) once k dt^2 / (m seg^2)
        # exceeds ~0.1 at inertia x30; keep that ratio's bound with a larger scale if needed.
        ratio = self.stiffness * time_step_s ** 2 / (self.segment_mass_kg * seg * seg)
        self.inertia_scale = max(options.inertia_scale, 400.0 * ratio)
        plug = spec.plug
        self.has_plug = plug is not None
        self.plug_length_m = (plug.housing_length_m + plug.length_m) if plug else 0.0
        self.fixed_base = fixed_base
        self.stamp: Callable[[], int] | None = None
        self._frames_key = None
        self._frames = (np.zeros((0, 3)), np.zeros((0, 4)))
        self._spline: tuple[PchipInterpolator, np.ndarray, np.ndarray] | None = None
        self._build(np.asarray(start, float))
        self.set_rest_angles(np.zeros(self.n_joints))

    # ------------------------------------------------------------------ building

    def _build(self, start: np.ndarray) -> None:
        c = self.client
        seg, r, m = self.segment_m, self.radius_m, self.segment_mass_kg
        half = max(seg / 2.0 - r, 1e-4)
        col = p.createCollisionShape(p.GEOM_CAPSULE, radius=r, height=2.0 * half,
                                     collisionFramePosition=[seg / 2.0, 0, 0],
                                     collisionFrameOrientation=_Y_TO_X, physicsClientId=c)
        vis = p.createVisualShape(p.GEOM_CAPSULE, radius=r, length=2.0 * half,
                                  visualFramePosition=[seg / 2.0, 0, 0],
                                  visualFrameOrientation=_Y_TO_X,
                                  rgbaColor=[0.15, 0.15, 0.2, 1], physicsClientId=c)
        masses, cols, viss, lpos, inpos, axes = [], [], [], [], [], []
        n_nodes = self.n_segments - 1 + (1 if self.has_plug else 0)
        plug_col = plug_vis = -1
        if self.has_plug:
            plug_col, plug_vis = self._plug_shapes()
        twist = self.spec.bending_stiffness_nm2 >= self.options.twist_min_stiffness_nm2
        every = self.options.twist_every
        self.pitch_joints: list[int] = []
        self.yaw_joints: list[int] = []
        self.twist_joints: list[int] = []
        self.segment_links = [-1]
        mid = self.options.intermediate_mass_kg
        for k in range(n_nodes):
            is_plug = self.has_plug and k == n_nodes - 1
            # pitch (y) and yaw (z) about the node, then, every few nodes of a stiff cable,
            # twist about the next segment's axis; the last joint's link is the capsule
            kinds = ["pitch", "yaw"]
            if twist and not is_plug and (k + 1) % every == 0:
                kinds.append("twist")
            for i, kind in enumerate(kinds):
                j = len(masses)
                {"pitch": self.pitch_joints, "yaw": self.yaw_joints,
                 "twist": self.twist_joints}[kind].append(j)
                axes.append({"pitch": [0, 1, 0], "yaw": [0, 0, 1], "twist": [1, 0, 0]}[kind])
                lpos.append([seg, 0, 0] if i == 0 else [0, 0, 0])
                if i < len(kinds) - 1:
                    masses.append(mid)
                    cols.append(-1)
                    viss.append(-1)
                    inpos.append([0, 0, 0])
                    continue
                masses.append(self._plug_mass() if is_plug else m)
                cols.append(plug_col if is_plug else col)
                viss.append(plug_vis if is_plug else vis)
                inpos.append([self.plug_length_m / 2.0 if is_plug else seg / 2.0, 0, 0])
                if not is_plug:
                    self.segment_links.append(j)
        parents = list(range(len(masses)))  # link j hangs from link j - 1 (0: the base)
        nl = len(masses)
        self.body = p.createMultiBody(
            baseMass=0.0 if self.fixed_base else m, baseCollisionShapeIndex=col,
            baseVisualShapeIndex=vis,
            basePosition=start.tolist(), baseInertialFramePosition=[seg / 2.0, 0, 0],
            linkMasses=masses, linkCollisionShapeIndices=cols, linkVisualShapeIndices=viss,
            linkPositions=lpos, linkOrientations=[[0, 0, 0, 1]] * nl,
            linkInertialFramePositions=inpos, linkInertialFrameOrientations=[[0, 0, 0, 1]] * nl,
            linkParentIndices=parents, linkJointTypes=[p.JOINT_REVOLUTE] * nl,
            linkJointAxis=axes, physicsClientId=c)
        self.n_joints = nl
        self.joints = list(range(nl))
        self.plug_link = nl - 1 if self.has_plug else None
        self.twist_stiffness = (self.options.torsion_ratio * self.spec.bending_stiffness_nm2
                                / (every * seg))
        gains = np.full(nl, self.stiffness)
        gains[self.twist_joints] = self.twist_stiffness
        self._gains = gains.tolist()
        self._dampings = (gains * self.options.damping_ratio).tolist()
        p.setJointMotorControlArray(self.body, self.joints, p.VELOCITY_CONTROL,
                                    forces=[0.0] * nl, physicsClientId=c)
        # the cable touches only the gripper pads and the jack (no self-contact: it would
        # cost broadphase pairs between every pair of neighbouring capsules)
        for link in [-1, *range(nl)]:
            p.setCollisionFilterGroupMask(self.body, link, ROPE_GROUP, FIXTURE_GROUP,
                                          physicsClientId=c)
        i_axial = m * r * r / 2.0 * self.inertia_scale
        i_trans = m * (seg * seg / 12.0 + r * r / 4.0) * self.inertia_scale
        mu = self.spec.friction
        drag = self.options.drag_per_s
        dyn = {"lateralFriction": mu, "linearDamping": drag, "angularDamping": drag,
               "jointDamping": self.options.joint_damping, "physicsClientId": c}
        p.changeDynamics(self.body, -1, localInertiaDiagonal=[i_axial, i_trans, i_trans], **dyn)
        bodies = set(self.segment_links) | ({self.plug_link} - {None})
        for j in range(nl):
            if j not in bodies:
                p.changeDynamics(self.body, j, localInertiaDiagonal=[1e-12] * 3, **dyn)
            elif j == self.plug_link:
                mp = self._plug_mass()
                lp = self.plug_length_m
                rp = self.spec.plug.housing_diameter_m / 2.0
                it = mp * (lp * lp / 12.0 + rp * rp / 4.0) * self.inertia_scale
                p.changeDynamics(self.body, j, localInertiaDiagonal=[
                    mp * rp * rp / 2.0 * self.inertia_scale, it, it], **dyn)
            else:
                p.changeDynamics(self.body, j, localInertiaDiagonal=[i_axial, i_trans, i_trans],
                                 **dyn)

    def _plug_mass(self) -> float:
        plug = self.spec.plug
        # brass pin and plastic housing, roughly: 1.5 g for a 3.5 mm TRS plug
        vol = (math.pi / 4 * plug.housing_diameter_m ** 2 * plug.housing_length_m
               + math.pi / 4 * plug.diameter_m ** 2 * plug.length_m)
        return max(vol * 1500.0, 1e-4)

    def _plug_shapes(self) -> tuple[int, int]:
        plug, c = self.spec.plug, self.client
        h_len, pin_len = plug.housing_length_m, plug.length_m
        shapes = [p.GEOM_CYLINDER, p.GEOM_CYLINDER]
        radii = [plug.housing_diameter_m / 2.0, plug.diameter_m / 2.0]
        lengths = [h_len, pin_len]
        frames = [[h_len / 2.0, 0, 0], [h_len + pin_len / 2.0, 0, 0]]
        col = p.createCollisionShapeArray(shapes, radii=radii, lengths=lengths,
                                          collisionFramePositions=frames,
                                          collisionFrameOrientations=[_Y_TO_X, _Y_TO_X],
                                          physicsClientId=c)
        vis = p.createVisualShapeArray(shapes, radii=radii, lengths=lengths,
                                       visualFramePositions=frames,
                                       visualFrameOrientations=[_Y_TO_X, _Y_TO_X],
                                       rgbaColors=[[0.1, 0.1, 0.1, 1], [0.8, 0.7, 0.3, 1]],
                                       physicsClientId=c)
        return col, vis

    # ------------------------------------------------------------------ dynamics

    def set_rest_angles(self, angles: np.ndarray) -> None:
        """The joint angles of the cable's natural shape, one per joint (the bends at node k
        are joints ``pitch_joints[k]`` and ``yaw_joints[k]``)."""
        a = np.asarray(angles, float).reshape(self.n_joints)
        self._rest_list = a.tolist()

    def apply_springs(self) -> None:
        """Apply this step's bending torques ``k (q_rest - q) - c dq`` (call before every
        physics step: :meth:`cabletree.backends.pybullet.world.World.add_pre_step`)."""
        c = self.client
        st = p.getJointStates(self.body, self.joints, physicsClientId=c)
        if self.twist_joints:
            forces = [k * (q0 - s[0]) - d * s[1] for s, q0, k, d
                      in zip(st, self._rest_list, self._gains, self._dampings, strict=True)]
        else:  # one gain for every joint: the cheaper loop (this runs every physics step)
            k, d = self.stiffness, self.damping
            forces = [k * (q0 - s[0]) - d * s[1] for s, q0 in zip(st, self._rest_list,
                                                                    strict=True)]
        p.setJointMotorControlArray(self.body, self.joints, p.TORQUE_CONTROL, forces=forces,
                                    physicsClientId=c)

    def set_configuration(self, base_position: np.ndarray, base_quat: np.ndarray,
                          angles: np.ndarray, velocities: np.ndarray | None = None) -> None:
        """Place the chain: base pose of the cable's beginning, then every joint angle."""
        c = self.client
        seg = self.segment_m
        self._frames_key = None
        rot = Rotation.from_quat(base_quat)
        com = np.asarray(base_position) + rot.apply([seg / 2.0, 0, 0])
        p.resetBasePositionAndOrientation(self.body, com.tolist(), list(base_quat),
                                          physicsClientId=c)
        p.resetBaseVelocity(self.body, [0, 0, 0], [0, 0, 0], physicsClientId=c)
        vel = np.zeros(self.n_joints) if velocities is None else velocities
        for j in self.joints:
            p.resetJointState(self.body, j, float(angles[j]), float(vel[j]), physicsClientId=c)

    # ------------------------------------------------------------------ geometry

    def link_frames(self) -> tuple[np.ndarray, np.ndarray]:
        """Node positions ``(n_segments + 1) x 3`` along the cable and segment rotations.

        Cached per physics step when :attr:`stamp` is set (the backend sets it).

        Returns:
            ``(nodes, quats)``: nodes[k] is the cable axis point at arc length
            ``k * segment_m``; quats[i] the orientation (x along the cable) of segment i.
        """
        key = self.stamp() if self.stamp is not None else None
        if key is not None and self._frames_key == key:
            return self._frames
        c = self.client
        seg = self.segment_m
        pos, orn = p.getBasePositionAndOrientation(self.body, physicsClientId=c)
        quats = [orn]
        nodes = [np.asarray(pos) - along_x(orn, seg / 2.0)]
        links = self.segment_links[1:]
        if links:
            for st in p.getLinkStates(self.body, links, physicsClientId=c):
                nodes.append(np.asarray(st[4]))
                quats.append(st[5])
        nodes.append(nodes[-1] + along_x(quats[-1], seg))
        self._frames = (np.asarray(nodes), np.asarray(quats))
        self._frames_key = key
        self._spline = None  # built from these frames when first asked (smooth_axis)
        return self._frames

    def plug_frame(self) -> tuple[np.ndarray, np.ndarray] | None:
        """World position of the plug's root (housing start) and its orientation quaternion."""
        if self.plug_link is None:
            return None
        st = p.getLinkState(self.body, self.plug_link, physicsClientId=self.client)
        return np.asarray(st[4]), np.asarray(st[5])

    def centreline(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The whole axis, cable then plug: points, arc lengths and radii (at the points).

        Returns:
            ``(points M x 3, s M, radius M)``: the nodes of the chain (plus the plug's housing
            end and pin tip), with their arc length from the cable's beginning.
        """
        nodes, _ = self.link_frames()
        s = np.arange(len(nodes)) * self.segment_m
        radius = np.full(len(nodes), self.radius_m)
        pf = self.plug_frame()
        if pf is not None:
            plug = self.spec.plug
            root, quat = pf
            axis = along_x(quat, 1.0)
            extra = [root + axis * 1e-4,
                     root + axis * plug.housing_length_m,
                     root + axis * (plug.housing_length_m + 1e-4),
                     root + axis * self.plug_length_m]
            s_root = s[-1]
            s_extra = s_root + np.array([1e-4, plug.housing_length_m,
                                         plug.housing_length_m + 1e-4, self.plug_length_m])
            r_extra = np.array([plug.housing_diameter_m, plug.housing_diameter_m,
                                plug.diameter_m, plug.diameter_m]) / 2.0
            nodes = np.vstack([nodes, extra])
            s = np.concatenate([s, s_extra])
            radius = np.concatenate([radius, r_extra])
        return nodes, s, radius

    def total_length_m(self) -> float:
        """Cable plus plug length."""
        return self.spec.length_m + self.plug_length_m

    def smooth_axis(self, s_query: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Points and radii of a smooth centreline through the nodes.

        A shape-preserving (PCHIP) cubic per coordinate: a global cubic spline overshoots by
        millimetres next to a sharp bend (measured 2.7 mm above a 1.75 mm cable in the grip),
        PCHIP stays on the straight capsules there and rounds the corners.

        Args:
            s_query: arc lengths from the cable's beginning.

        Returns:
            ``(points K x 3, radius K)``.
        """
        self.link_frames()  # a new step's frames drop the previous step's spline
        if self._spline is None:
            # both sensors and the truth's samples of one step share the spline: building
            # unshared it is half of a tactile frame's contact query (0.5 ms, measured)
            pts, s, radius = self.centreline()
            self._spline = (PchipInterpolator(s, pts, axis=0), s, radius)
        spline, s, radius = self._spline
        sq = np.clip(np.asarray(s_query, float), s[0], s[-1])
        out = spline(sq)
        # the plug's radius changes in steps: pick the radius of the piece the point lies on
        idx = np.clip(np.searchsorted(s, sq, side="right") - 1, 0, len(s) - 1)
        return out, radius[idx]

    def stretch(self) -> float:
        """Largest relative error of a segment's length (node distance / nominal - 1)."""
        nodes, _ = self.link_frames()
        d = np.linalg.norm(np.diff(nodes[:-1], axis=0), axis=1)
        if len(d) == 0:
            return 0.0
        return float(np.max(np.abs(d / self.segment_m - 1.0)))

    def total_stretch(self) -> float:
        """Relative change of the whole chain's length (sum of node distances / nominal - 1)."""
        nodes, _ = self.link_frames()
        d = np.linalg.norm(np.diff(nodes[:-1], axis=0), axis=1)
        return float(np.sum(d) / (self.segment_m * len(d)) - 1.0) if len(d) else 0.0
