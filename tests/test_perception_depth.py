"""Slopes -> depth by the free-boundary (DCT) Poisson solve, on analytic shapes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cabletree.perception.depth import PoissonSolver, divergence
from cabletree.types import SensorGeometry
from tests.test_perception_shapes import ball, cylinder, pad_grid

GEOM = SensorGeometry()
STEP = GEOM.m_per_px


def _solve(gx: np.ndarray, gy: np.ndarray, z: np.ndarray) -> np.ndarray:
    depth = PoissonSolver(*gx.shape).solve(gx, gy, STEP).astype(float)
    # the solve fixes depth up to a constant: take the untouched gel as zero
    return depth - np.median((depth - z)[z == 0])


def test_zero_slopes_give_flat_gel():
    z = PoissonSolver(24, 32).solve(np.zeros((24, 32)), np.zeros((24, 32)))
    assert np.abs(z).max() == 0.0


def test_divergence_of_a_constant_field_lives_on_the_border():
    """A uniform slope has no divergence inside; the free border absorbs it."""
    div = divergence(np.ones((6, 8), np.float32), np.zeros((6, 8), np.float32))
    assert np.abs(div[:, 1:-1]).max() == 0.0
    assert div[:, 0].min() > 0 and div[:, -1].max() < 0


def test_ball_inside_the_frame():
    """A 2 mm ball pressed 0.5 mm, off centre, full resolution.

    Bounds: the slope jumps from a / sqrt(R^2 - a^2) = 0.75 to 0 across the rim, inside one
    pixel; the least-squares face slope there is off by up to half the jump, ~0.024 mm of
    depth per rim crossing (0.75 x 0.0634 mm / 2). So the worst pixel may be off by about
    that (bound 0.03 mm); the peak, far from the rim, only sees the spread-out rim error
    (bound 2 % of the depth, 0.01 mm).
    """
    X, Y = pad_grid(GEOM)
    z, gx, gy, _ = ball(X, Y, 2e-3, 0.5e-3, 1.0e-3, -0.8e-3)
    depth = _solve(gx, gy, z)
    assert np.abs(depth - z).max() < 0.03e-3
    assert abs(depth.max() - z.max()) < 0.01e-3
    peak = np.unravel_index(np.argmax(depth), depth.shape)
    assert abs(X[peak] - 1.0e-3) <= STEP and abs(Y[peak] + 0.8e-3) <= STEP


@pytest.mark.parametrize("theta_deg, y0_mm", [(30.0, 2.5), (-40.0, -4.0), (0.0, 6.0), (0.0, 0.0)])
def test_cylinder_crossing_the_frame(theta_deg, y0_mm):
    """A 3.5 mm cable pressed 0.4 mm that leaves the frame on both sides.

    The free-boundary solve must keep the imprint where it is at the border (the zero-border
    form pins the border to zero and misplaces it). Same rim argument as the ball (rim slope
    0.85 -> ~0.027 mm): bound 0.03 mm everywhere, including the border rows and columns.
    Unlike the ball's, a straight rim error does not spread out in 2-D: the two rims of a
    cable aligned with the pixel grid add their errors to the peak, hence 0.03 mm there too.
    """
    X, Y = pad_grid(GEOM)
    z, gx, gy, _ = cylinder(X, Y, 1.75e-3, 0.4e-3, y0_mm * 1e-3, math.radians(theta_deg))
    depth = _solve(gx, gy, z)
    err = np.abs(depth - z)
    assert err.max() < 0.03e-3
    border = np.concatenate([err[0], err[-1], err[:, 0], err[:, -1]])
    assert border.max() < 0.03e-3
    assert abs(depth.max() - 0.4e-3) < 0.03e-3


def test_wrong_shape_is_refused():
    with pytest.raises(ValueError, match="slope fields"):
        PoissonSolver(10, 12).solve(np.zeros((12, 10)), np.zeros((12, 10)))
