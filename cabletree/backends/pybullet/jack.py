"""The headphone jack: a socket with a 3.5 mm bore, built of primitives.

The bore is a ring of boxes whose inner faces are tangent to a circle of radius
``pin_radius + clearance`` (primitives, no triangle meshes; boxes in a ring seat a 3.5 mm pin
reliably at 0.05-0.3 mm clearance). The chamfer is a second ring of boxes tilted by 45 deg whose
inner faces form a cone from the bore radius at ``chamfer_m`` below the top to
``bore + chamfer_m`` at the top: each tilted face meets the bore wall exactly at its lower
edge, so the lead-in cannot block the bore. A third ring, whose inner faces stand at the
chamfer's top radius, makes the solid top face the plug's housing rests on (without it the
housing slid down the outside of the tilted boxes and the pin went on into the bottom). A
plate closes the bottom.

The socket is the dearest contact in the simulator. With the pin in the bore it makes 57
contact points a step on average, three quarters of them speculative (within PyBullet's
breaking distance, not yet touching), and 134 while the pin settles, half of them
speculative; each is solved through the cable's whole chain. The push costs ~3 s of wall
time per simulated second against ~0.7 for a follow, and the five insertion trials take a
quarter of ``bench all``'s worker time. Three cheaper variants, measured with ``bench
insertion --trials 20``, each roughly halved that cost and lost seats: only
touching contacts in the solver (``contactProcessingThreshold`` 0: 13 of 20; 5e-5 m: 16 of 19
when it was stopped) and 12 boxes a ring (14 of 18 when stopped), against 18 of 20. The lost
trials ended with the pin off the bore's axis or short of the seat, one with the plug out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pybullet as p
from scipy.spatial.transform import Rotation

from cabletree.backends.pybullet.rope import FIXTURE_GROUP
from cabletree.types import Pose

__all__ = ["Jack", "JackOptions"]


@dataclass(frozen=True)
class JackOptions:
    """Socket geometry.

    Args:
        pin_diameter_m: nominal plug pin diameter.
        clearance_m: radial clearance between pin and bore.
        depth_m: bore depth (pin length plus a little, so the housing rests on the top).
        chamfer_m: lead-in size (radial = vertical, 45 deg).
        n_boxes: boxes in each ring.
        wall_m: radial wall thickness of the ring boxes.
    """

    pin_diameter_m: float = 0.0035
    clearance_m: float = 1e-4
    depth_m: float = 0.016
    chamfer_m: float = 5e-4
    n_boxes: int = 24
    wall_m: float = 0.004


class Jack:
    """A static socket whose bore axis is the pose's z axis, top face at the pose origin.

    Args:
        client: PyBullet client.
        pose: true pose of the bore's top centre (z axis = bore axis, pointing out).
        options: geometry.
    """

    MAX_CHILDREN = 16
    """PyBullet keeps only the first 16 shapes of ``createCollisionShapeArray`` (measured: a
    single compound of all the boxes left the bore open over three quarters of its
    circumference)."""
    TOP_RING_M = 0.003
    """Height of the ring that forms the top face (from the top down)."""

    def __init__(self, client: int, pose: Pose, options: JackOptions = JackOptions()):
        self.client = client
        self.pose = pose
        self.options = options
        self.bore_radius_m = options.pin_diameter_m / 2.0 + options.clearance_m
        halves, positions, orientations = self._boxes()
        rot = Rotation.from_rotvec([pose.rx, pose.ry, pose.rz])
        self.rotation = rot
        outer = self.bore_radius_m + options.wall_m + 0.004
        vis = p.createVisualShape(p.GEOM_CYLINDER, radius=outer, length=options.depth_m,
                                  visualFramePosition=[0, 0, -options.depth_m / 2 - 1e-4],
                                  rgbaColor=[0.2, 0.5, 0.2, 1], physicsClientId=client)
        self.bodies: list[int] = []
        """The static bodies the socket is made of (a compound shape holds at most
        :data:`MAX_CHILDREN` boxes)."""
        for k in range(0, len(halves), self.MAX_CHILDREN):
            part = slice(k, k + self.MAX_CHILDREN)
            col = p.createCollisionShapeArray([p.GEOM_BOX] * len(halves[part]),
                                              halfExtents=halves[part],
                                              collisionFramePositions=positions[part],
                                              collisionFrameOrientations=orientations[part],
                                              physicsClientId=client)
            body = p.createMultiBody(baseMass=0, baseCollisionShapeIndex=col,
                                     baseVisualShapeIndex=vis if k == 0 else -1,
                                     basePosition=pose.position.tolist(),
                                     baseOrientation=rot.as_quat().tolist(),
                                     physicsClientId=client)
            p.changeDynamics(body, -1, lateralFriction=0.3, collisionMargin=1e-5,
                             physicsClientId=client)
            p.setCollisionFilterGroupMask(body, -1, FIXTURE_GROUP, -1, physicsClientId=client)
            for other in self.bodies:
                # the parts overlap where they meet and never move: without this PyBullet
                # tested every box of one part against every box of another each step, 40 %
                # of a following episode's physics time (measured: 560 -> 330 us a step)
                p.setCollisionFilterPair(body, other, -1, -1, 0, physicsClientId=client)
            self.bodies.append(body)

    def _boxes(self):
        o = self.options
        rb, c, n = self.bore_radius_m, o.chamfer_m, o.n_boxes
        half_t = o.wall_m / 2.0
        tangential = (rb + c + o.wall_m) * math.tan(math.pi / n) * 1.05
        halves, positions, orientations = [], [], []
        wall_h = (o.depth_m - c) / 2.0
        for k in range(n):
            a = 2.0 * math.pi * k / n
            radial = np.array([math.cos(a), math.sin(a), 0.0])
            yaw = Rotation.from_euler("z", a)
            # straight wall: inner face at rb, from the chamfer's foot to the bottom
            halves.append([half_t, tangential, wall_h])
            positions.append((radial * (rb + half_t) + [0, 0, -c - wall_h]).tolist())
            orientations.append(yaw.as_quat().tolist())
            # chamfer: a box tilted 45 deg about the tangent, inner face on the cone
            face_len = c * math.sqrt(2.0)
            tilt = Rotation.from_euler("y", math.pi / 4.0)
            face_mid = radial * (rb + c / 2.0) + [0, 0, -c / 2.0]
            normal_out = (yaw * tilt).apply([1.0, 0, 0])  # away from the axis, and down
            halves.append([half_t, tangential, face_len / 2.0 + 1e-5])
            positions.append((face_mid + normal_out * half_t).tolist())
            orientations.append((yaw * tilt).as_quat().tolist())
            # top face: a ring standing outside the chamfer's cone, flush with the top
            halves.append([half_t, tangential, self.TOP_RING_M / 2.0])
            positions.append((radial * (rb + c + half_t) + [0, 0, -self.TOP_RING_M / 2.0])
                             .tolist())
            orientations.append(yaw.as_quat().tolist())
        # bottom plate
        halves.append([rb + o.wall_m, rb + o.wall_m, 0.001])
        positions.append([0, 0, -o.depth_m - 0.001])
        orientations.append([0, 0, 0, 1])
        return halves, positions, orientations

    def to_local(self, point: np.ndarray) -> np.ndarray:
        """A world point in the jack frame (origin bore top centre, z out of the bore)."""
        return self.rotation.inv().apply(np.asarray(point, float) - self.pose.position)

    def axis(self) -> np.ndarray:
        """The bore axis (out of the bore) in the world."""
        return self.rotation.apply([0, 0, 1.0])
