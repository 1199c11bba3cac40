"""Analytic indentation shapes shared by the perception tests (no renderer), and their checks."""

from __future__ import annotations

import math

import numpy as np

from cabletree.types import SensorGeometry


def pad_grid(geometry: SensorGeometry, scale: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Pixel-centre coordinates (x, y) in pad metres of an image downsampled by ``scale``."""
    h, w = geometry.height_px // scale, geometry.width_px // scale
    step = geometry.m_per_px * scale
    x = (np.arange(w) - (w - 1) / 2.0) * step
    y = (np.arange(h) - (h - 1) / 2.0) * step
    return np.meshgrid(x, y)


def ball(X, Y, radius, depth, xc, yc):
    """Depth map and exact slopes of a sphere pressed ``depth`` into the gel; contact radius."""
    r2 = (X - xc) ** 2 + (Y - yc) ** 2
    a2 = 2 * radius * depth - depth * depth
    inside = r2 < a2
    root = np.sqrt(np.maximum(radius * radius - r2, 1e-30))
    z = np.where(inside, root - (radius - depth), 0.0)
    gx = np.where(inside, -(X - xc) / root, 0.0)
    gy = np.where(inside, -(Y - yc) / root, 0.0)
    return z, gx, gy, math.sqrt(a2)


def cylinder(X, Y, radius, depth, y0, theta):
    """Depth map and exact slopes of a straight cylinder through (0, y0) at angle theta."""
    nx, ny = -math.sin(theta), math.cos(theta)
    t = X * nx + (Y - y0) * ny
    a2 = 2 * radius * depth - depth * depth
    inside = t * t < a2
    root = np.sqrt(np.maximum(radius * radius - t * t, 1e-30))
    z = np.where(inside, root - (radius - depth), 0.0)
    dz = np.where(inside, -t / root, 0.0)
    return z, dz * nx, dz * ny, math.sqrt(a2)


LIGHTS = np.array([[math.cos(a), math.sin(a)] for a in np.radians([90.0, 210.0, 330.0])])


def shade(reference: np.ndarray, gx: np.ndarray, gy: np.ndarray, rng: np.random.Generator,
          noise: float = 4.0) -> np.ndarray:
    """A simple made-up sensor: each channel brightens toward its light, saturating.

    Not the simulator's light model: the calibration must learn whatever mapping it is given.
    """
    g = np.stack([gx, gy], axis=-1) @ LIGHTS.T  # slope toward each light
    ratio = 1.0 + 0.6 * np.tanh(1.2 * g) + 0.1 * np.hypot(gx, gy)[..., None]
    img = reference.astype(float) * ratio + rng.normal(0.0, noise, reference.shape)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def flat_reference(geometry: SensorGeometry) -> np.ndarray:
    """A no-contact frame with light fall-off across the pad (no markers)."""
    X, Y = pad_grid(geometry)
    half = geometry.size_m[0] / 2
    base = np.stack([140 + 20 * Y / half, 120 - 15 * X / half, 150 + 10 * X / half], axis=-1)
    return np.clip(np.rint(base), 0, 255).astype(np.uint8)


def test_shapes_slopes_are_the_gradient_of_their_depth():
    """The exact slopes agree with finite differences of the depth away from the rim."""
    geom = SensorGeometry()
    X, Y = pad_grid(geom)
    for z, gx, gy, a in (ball(X, Y, 2e-3, 0.5e-3, 0.0, 0.0),
                         cylinder(X, Y, 1.75e-3, 0.4e-3, 1e-3, 0.5)):
        dy, dx = np.gradient(z, geom.m_per_px)
        smooth = (z > 0.2 * z.max())
        assert np.abs(dx - gx)[smooth].max() < 0.05
        assert np.abs(dy - gy)[smooth].max() < 0.05
        assert 0 < a < 2e-3
