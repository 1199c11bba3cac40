"""Ground truth of the simulated scene. For tests, metrics and benchmarks only.

Perception, skills and behaviours must never read this: they see what a real robot sees
(tactile frames, TCP pose, gripper width and current, calibrated landmarks).

What it gives: the true cable state ``[y, theta, alpha]`` in the moving gripper, the true
contact on each lower pad (:class:`~cabletree.types.PadContact`, also what the tactile
renderer draws), the arc length of the cable at the moving gripper and the arc length followed,
the plug's pose and insertion depth, and the rope's stretch.

Followed fraction (the paper's metric): the arc length of cable that passed through the moving
gripper, divided by the length that can pass (the cable's length minus the arc length at which
the moving gripper first grasped it), so the ideal value is 1. It is tracked by
:meth:`GroundTruth.sample`, which the backend calls at :data:`SAMPLE_RATE_HZ` on the sim clock:
the largest arc length seen at the moving pad centre while the moving pads touch the cable.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pybullet as p
from scipy.spatial.transform import Rotation

from cabletree.types import CableState, PadContact, SensorGeometry

__all__ = ["SAMPLE_RATE_HZ", "GroundTruth", "PlugState"]

SAMPLE_RATE_HZ = 50.0
"""How often the backend samples the followed arc length."""

CONTACT_MARGIN_M = 0.003
"""Extra margin around the pad footprint for the reported centreline."""


@dataclass(frozen=True)
class PlugState:
    """Where the plug is, relative to the jack.

    Args:
        tip_m: pin tip, world.
        axis: unit vector from the housing toward the pin tip, world.
        depth_m: how far the tip is below the jack's top face along the bore axis (< 0 above).
        radial_offset_m: distance of the tip from the bore axis.
        tilt_rad: angle between the pin axis and the bore axis (pin pointing into the bore = 0).
        seated: pushed to the seat depth, centred within the clearance plus contact slop.
    """

    tip_m: np.ndarray
    axis: np.ndarray
    depth_m: float
    radial_offset_m: float
    tilt_rad: float
    seated: bool


class GroundTruth:
    """Reads the true state of a :class:`~cabletree.backends.pybullet.backend.SimBackend`.

    Args:
        scene: the backend's scene (world, rope, grippers, jack).
    """

    def __init__(self, scene):
        self.scene = scene
        self.geometry = SensorGeometry()
        self.reset_tracking()

    # ---------------------------------------------------------------- tracking

    def reset_tracking(self) -> None:
        """Forget the followed arc length (a new episode)."""
        self.s_start_m: float | None = None
        self.s_max_m: float | None = None
        self.lost = False
        self.samples: list[tuple[float, float, bool]] = []

    def sample(self) -> None:
        """Record the arc length at the moving gripper (called by the backend)."""
        s, held = self.arc_at_moving_gripper()
        t = self.scene.clock.now()
        self.samples.append((t, s, held))
        if held:
            if self.s_start_m is None:
                self.s_start_m = s
                self.s_max_m = s
            self.s_max_m = max(self.s_max_m, s)

    def followed_length_m(self) -> float:
        """Arc length that has passed through the moving gripper."""
        if self.s_start_m is None:
            return 0.0
        return float(self.s_max_m - self.s_start_m)

    def followed_fraction(self) -> float:
        """Followed length over the followable length (ideal 1; see the module notes)."""
        if self.s_start_m is None:
            return 0.0
        total = self.scene.rope.spec.length_m - self.s_start_m
        return float(np.clip(self.followed_length_m() / total, 0.0, 1.0)) if total > 0 else 0.0

    # ---------------------------------------------------------------- cable in the gripper

    def _axis_samples(self, step_m: float = 0.001, near: np.ndarray | None = None,
                      span_m: float = 0.05):
        """Samples of the smooth axis: all of it, or the arc within ``span_m`` of the cable
        point nearest ``near`` (the tactile sensors ask 30 times a second per pad)."""
        rope = self.scene.rope
        lo, hi = 0.0, rope.total_length_m()
        if near is not None:
            pts, arc, _ = rope.centreline()
            a, ab = pts[:-1], np.diff(pts, axis=0)
            t = np.clip(np.einsum("ij,ij->i", near - a, ab)
                        / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-12), 0.0, 1.0)
            d = np.sum((a + ab * t[:, None] - near) ** 2, axis=1)
            k = int(np.argmin(d))
            s_c = arc[k] + t[k] * (arc[k + 1] - arc[k])
            lo, hi = max(lo, s_c - span_m), min(hi, s_c + span_m)
        s = np.arange(lo, hi + 1e-9, step_m)
        pts, radius = rope.smooth_axis(s)
        return s, pts, radius

    def _to_pad(self, pts: np.ndarray, which: str) -> np.ndarray:
        pos, quat = self._pad_frame(which)
        rot = np.reshape(p.getMatrixFromQuaternion(list(quat)), (3, 3))
        return (pts - pos) @ rot

    def _pad_frame(self, which: str):
        return (self.scene.moving_body if which == "moving" else self.scene.fixed_body).pad_frame()

    def normal_force_n(self, which: str = "moving") -> float:
        """Total normal force between the cable and the lower pad of a gripper."""
        return self.pad_contact(which).normal_force_n

    def grip_normal_forces_n(self) -> tuple[float, float]:
        """Normal forces on the moving gripper's lower and upper pads."""
        body = self.scene.moving_body
        c = self.scene.world.client
        out = []
        for link in (body.LOWER, body.UPPER):
            cps = p.getContactPoints(body.body, self.scene.rope.body, link, physicsClientId=c)
            out.append(float(sum(cp[9] for cp in cps)))
        return out[0], out[1]

    def _pad_touches(self, link: int) -> bool:
        """Whether the moving gripper's pad ``link`` has a contact point with the cable."""
        body = self.scene.moving_body
        return bool(p.getContactPoints(body.body, self.scene.rope.body, link,
                                       physicsClientId=self.scene.world.client))

    def pads_touching(self) -> tuple[bool, bool]:
        """Whether the moving gripper's lower and upper pad each have a contact point with the
        cable after the last physics step (a closed grip that chatters loses them for steps).

        Returns:
            ``(lower, upper)``.
        """
        body = self.scene.moving_body
        return self._pad_touches(body.LOWER), self._pad_touches(body.UPPER)

    def held(self) -> bool:
        """Whether the moving gripper's pads touch the cable."""
        body = self.scene.moving_body
        return self._pad_touches(body.LOWER) or self._pad_touches(body.UPPER)

    def arc_at_moving_gripper(self) -> tuple[float, bool]:
        """Arc length of the cable point nearest the moving pad centre, and whether held.

        Projects the pad centre on the straight capsules (no spline: this runs at
        :data:`SAMPLE_RATE_HZ` during every episode).
        """
        rope = self.scene.rope
        nodes, _ = rope.link_frames()
        centre = self.scene.moving_body.tcp_state()[0]
        a, b = nodes[:-1], nodes[1:]
        ab = b - a
        t = np.clip(np.einsum("ij,ij->i", centre - a, ab) / np.einsum("ij,ij->i", ab, ab),
                    0.0, 1.0)
        d = np.sum((a + ab * t[:, None] - centre) ** 2, axis=1)
        k = int(np.argmin(d))
        return float((k + t[k]) * rope.segment_m), self.held()

    def cable_state(self) -> CableState:
        """True ``[y, theta, alpha]`` (docs/frames.md)."""
        _, pts, _ = self._axis_samples(0.001, near=self._pad_frame("moving")[0])
        local = self._to_pad(pts, "moving")
        k = int(np.argmin(local[:, 0] ** 2 + 4.0 * local[:, 2] ** 2
                          + np.where(np.abs(local[:, 1]) < 0.05, 0.0, 1.0)))
        k0, k1 = max(k - 3, 0), min(k + 3, len(pts) - 1)
        tangent = local[k1] - local[k0]
        theta = math.atan2(tangent[1], tangent[0])
        theta = (theta + math.pi / 2) % math.pi - math.pi / 2  # modulo pi, like perception
        fixed = self.scene.fixed_body.pose
        axis = Rotation.from_rotvec([fixed.rx, fixed.ry, fixed.rz]).apply([1.0, 0, 0])
        d = pts[k] - fixed.position
        alpha = math.atan2(d[1], d[0]) - math.atan2(axis[1], axis[0])
        alpha = (alpha + math.pi) % (2 * math.pi) - math.pi
        return CableState(float(local[k, 1]), float(theta), float(alpha))

    # ---------------------------------------------------------------- contacts

    def pad_contact(self, which: str) -> PadContact:
        """The true contact on the lower pad of ``"moving"`` or ``"fixed"``, in its frame.

        The centreline is a PCHIP curve through the capsule nodes, sampled every 0.5 mm over
        the pad footprint plus :data:`CONTACT_MARGIN_M`, where the cable is near the gel.
        """
        normal, friction = self._pad_forces(which)
        _, pts, radius = self._axis_samples(0.0005, near=self._pad_frame(which)[0])
        local = self._to_pad(pts, which)
        lx, ly = self.geometry.size_m
        m = CONTACT_MARGIN_M
        near = ((np.abs(local[:, 0]) <= lx / 2 + m) & (np.abs(local[:, 1]) <= ly / 2 + m)
                & (local[:, 2] <= radius + 0.002) & (local[:, 2] >= -0.002))
        if not np.any(near) or normal <= 0.0:
            return PadContact(normal_force_n=max(normal, 0.0),
                              friction_force_n=friction if normal > 0 else (0.0, 0.0),
                              in_contact=False)
        idx = np.flatnonzero(near)
        # the contiguous run nearest the pad centre (a looping cable may cross twice)
        centre = idx[np.argmin(np.sum(local[idx, :2] ** 2, axis=1))]
        breaks = np.flatnonzero(np.diff(idx) > 1)
        starts = np.concatenate([[0], breaks + 1])
        ends = np.concatenate([breaks, [len(idx) - 1]])
        run = next(idx[a:b + 1] for a, b in zip(starts, ends, strict=True)
                   if idx[a] <= centre <= idx[b])
        if len(run) < 20:  # keep >= 20 points even for a cable crossing a corner
            run = np.linspace(run[0], run[-1], 20).round().astype(int)
        return PadContact(centreline_m=local[run, :2].copy(), radius_m=radius[run].copy(),
                          normal_force_n=float(normal), friction_force_n=friction,
                          in_contact=True)

    def _pad_forces(self, which: str) -> tuple[float, tuple[float, float]]:
        scene = self.scene
        if which == "fixed":
            # the weld holds the cable: the squeeze is modelled, the friction is not
            return float(scene.fixed_body.squeeze_n), (0.0, 0.0)
        body = scene.moving_body
        c = scene.world.client
        cps = p.getContactPoints(body.body, scene.rope.body, body.LOWER, physicsClientId=c)
        if not cps:
            return 0.0, (0.0, 0.0)
        _, quat = body.pad_frame()
        rot = np.reshape(p.getMatrixFromQuaternion(list(quat)), (3, 3))
        normal = 0.0
        fric = np.zeros(3)
        for cp in cps:
            normal += cp[9]
            # lateral friction impulses act on body B (the cable) along +dir; the pad (A)
            # gets the opposite, and the cable exerts on the pad what the pad gets
            fric -= cp[10] * np.asarray(cp[11]) + cp[12] * np.asarray(cp[13])
        f = fric @ rot
        return float(normal), (float(f[0]), float(f[1]))

    # ---------------------------------------------------------------- plug and jack

    def plug_state(self) -> PlugState | None:
        """The plug relative to the jack, or None for a cable without a plug."""
        rope, jack = self.scene.rope, self.scene.jack
        frame = rope.plug_frame()
        if frame is None:
            return None
        root, quat = frame
        axis = Rotation.from_quat(quat).apply([1.0, 0, 0])
        tip = root + axis * rope.plug_length_m
        local = jack.to_local(tip)
        depth = float(-local[2])
        radial = float(math.hypot(local[0], local[1]))
        tilt = float(math.acos(np.clip(-axis @ jack.axis(), -1.0, 1.0)))
        seat = min(rope.spec.plug.length_m, jack.options.depth_m) - 0.001
        seated = depth >= seat and radial <= jack.options.clearance_m + 3e-4
        return PlugState(tip, axis, depth, radial, tilt, bool(seated))

    def housing_ahead_m(self) -> float | None:
        """How far the plug's housing starts ahead of the moving pad centre, along the plug's
        axis (positive: not reached yet; negative: already past); None without a plug."""
        frame = self.scene.rope.plug_frame()
        if frame is None:
            return None
        start, quat = frame
        axis = Rotation.from_quat(quat).apply([1.0, 0, 0])
        centre = self.scene.moving_body.tcp_state()[0]
        return float(np.dot(np.asarray(start) - centre, axis))

    # ---------------------------------------------------------------- model soundness

    def chain_stretch(self) -> float:
        """Largest relative segment length error of the rope."""
        return self.scene.rope.stretch()
