"""A camera on the simulated scene, for videos (``cabletree run --record``).

Uses PyBullet's CPU renderer (works in DIRECT mode, no display needed). The view looks at the
workspace between the fixed gripper and the jack from the front and slightly above.
"""

from __future__ import annotations

import numpy as np
import pybullet as p

__all__ = ["scene_image"]


def scene_image(client: int, width: int = 480, height: int = 360,
                target: tuple[float, float, float] = (0.2, -0.05, 0.26),
                distance_m: float = 0.6, yaw_deg: float = 20.0,
                pitch_deg: float = -25.0) -> np.ndarray:
    """Render the scene.

    Args:
        client: the PyBullet client of the world.
        width, height: image size in pixels.
        target: the point looked at (world frame).
        distance_m, yaw_deg, pitch_deg: camera placement around the target.

    Returns:
        ``height x width x 3`` uint8 RGB image.
    """
    view = p.computeViewMatrixFromYawPitchRoll(list(target), distance_m, yaw_deg, pitch_deg, 0.0,
                                               2, physicsClientId=client)
    proj = p.computeProjectionMatrixFOV(45.0, width / height, 0.02, 5.0,
                                        physicsClientId=client)
    _, _, rgba, _, _ = p.getCameraImage(width, height, view, proj,
                                        renderer=p.ER_TINY_RENDERER, physicsClientId=client)
    return np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)[:, :, :3].copy()
