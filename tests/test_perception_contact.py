"""Contact region, PCA pose, area and width, on analytic depth maps (no renderer)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from cabletree.perception.contact import (
    ContactParams,
    contact_mask,
    measure_contact,
    wrap_half_turn,
)
from cabletree.perception.depth import PoissonSolver
from cabletree.types import SensorGeometry
from tests.test_perception_shapes import ball, cylinder, pad_grid

GEOM = SensorGeometry()
STEP = GEOM.m_per_px
# a low threshold so the region is (nearly) the true contact; the rim shrinks by t / depth
LOW = ContactParams(min_depth_m=0.01e-3, depth_fraction=0.0)


def _solved(gx, gy, z):
    d = PoissonSolver(*gx.shape).solve(gx, gy, STEP).astype(float)
    return d - np.median((d - z)[z == 0])


@given(st.floats(-20.0, 20.0))
def test_wrap_half_turn_is_an_axis_angle(a):
    w = wrap_half_turn(a)
    assert -math.pi / 2 < w <= math.pi / 2
    assert abs(math.sin(w - a)) < 1e-9  # same axis, sign of direction dropped


def test_no_contact_is_invalid():
    assert not measure_contact(np.zeros((120, 160)), 2 * STEP).valid


def test_ball_area_and_centre():
    """Ball R = 2 mm pressed 0.5 mm at (1.0, -0.8) mm, depth from the Poisson solve.

    Area bound 4 %: the 0.01 mm threshold shrinks the contact circle's area by t / depth = 2 %,
    and the one-pixel boundary quantisation adds up to ~2 % (perimeter x half a pixel / area).
    Centre bound half a pixel.
    """
    X, Y = pad_grid(GEOM)
    z, gx, gy, a = ball(X, Y, 2e-3, 0.5e-3, 1.0e-3, -0.8e-3)
    shape = measure_contact(_solved(gx, gy, z), STEP, LOW)
    assert shape.valid
    assert shape.area_m2 == pytest.approx(math.pi * a * a, rel=0.04)
    assert shape.centroid_m[0] == pytest.approx(1.0e-3, abs=STEP / 2)
    assert shape.centroid_m[1] == pytest.approx(-0.8e-3, abs=STEP / 2)


@pytest.mark.parametrize("theta_deg, y0_mm", [(30.0, 2.5), (-45.0, -3.0), (10.0, -4.5), (0.0, 0.0)])
def test_cylinder_pose_and_width(theta_deg, y0_mm):
    """A 3.5 mm cable at an angle and off centre, crossing the frame; depth from the solve.

    Bounds: y within half a pixel (0.032 mm): the axis is fitted to hundreds of boundary
    pixels; theta within 0.25 deg: one pixel of end-to-end error over the ~15-20 mm visible
    length is atan(0.0634 / 15) = 0.24 deg; width within 2 pixels (slices and threshold);
    peak depth within 0.03 mm (the rim error of the solve, see test_perception_depth). The
    frame clips the imprint obliquely, which the plain PCA axis would feel; the imprint stays
    on the pad across (a cable half off the pad's side is clipped lengthwise and its centroid
    moves inward, which no analysis of the visible part can undo).
    """
    X, Y = pad_grid(GEOM)
    theta = math.radians(theta_deg)
    z, gx, gy, a = cylinder(X, Y, 1.75e-3, 0.4e-3, y0_mm * 1e-3, theta)
    shape = measure_contact(_solved(gx, gy, z), STEP, LOW)
    assert shape.valid
    assert shape.y == pytest.approx(y0_mm * 1e-3, abs=STEP / 2)
    assert math.degrees(wrap_half_turn(shape.theta - theta)) == pytest.approx(0.0, abs=0.25)
    assert shape.width_m == pytest.approx(2 * a, abs=2 * STEP)
    assert shape.max_depth_m == pytest.approx(0.4e-3, abs=0.03e-3)


def test_theta_sign_follows_the_sensor_axes():
    """+theta turns from +X toward +Y (image rows): the same axis at +-theta differs in sign."""
    X, Y = pad_grid(GEOM)
    for sign in (1.0, -1.0):
        z, *_ = cylinder(X, Y, 1.5e-3, 0.3e-3, 0.0, sign * 0.6)
        assert math.copysign(1.0, measure_contact(z, STEP, LOW).theta) == sign


def test_theta_near_vertical_stays_in_range():
    X, Y = pad_grid(GEOM)
    z, *_ = cylinder(X, Y, 1.5e-3, 0.3e-3, 0.0, math.radians(89.0))
    theta = measure_contact(z, STEP, LOW).theta
    assert -math.pi / 2 < theta <= math.pi / 2
    assert abs(abs(theta) - math.radians(89.0)) < math.radians(0.5)


def test_specks_are_dropped_from_the_region():
    """Small noise blobs far from the imprint must not pull the PCA."""
    X, Y = pad_grid(GEOM, scale=2)
    z, *_ = cylinder(X, Y, 1.5e-3, 0.3e-3, 1e-3, 0.2)
    noisy = z.copy()
    noisy[5:8, 5:8] = 0.3e-3
    noisy[110:113, 150:153] = 0.3e-3
    mask = contact_mask(noisy)
    assert not mask[6, 6] and not mask[111, 151]
    clean = measure_contact(z, 2 * STEP)
    dirty = measure_contact(noisy, 2 * STEP)
    assert dirty.y == pytest.approx(clean.y, abs=1e-9)
    assert dirty.area_m2 == pytest.approx(clean.area_m2)


def test_width_is_read_at_the_pad_centre():
    """A body twice as wide on the +x half only shows its width once it covers the centre."""
    X, Y = pad_grid(GEOM, scale=2)
    thin, *_ = cylinder(X, Y, 1.1e-3, 0.3e-3, 0.0, 0.0)
    thick, *_ = cylinder(X, Y, 3.0e-3, 0.3e-3, 0.0, 0.0)
    for start_mm, wide in ((4.0, False), (-4.0, True)):
        z = np.where(start_mm * 1e-3 < X, thick, thin)
        shape = measure_contact(z, 2 * STEP)
        w_thin = measure_contact(thin, 2 * STEP).width_m
        assert (shape.width_m > 1.4 * w_thin) == wide


@pytest.mark.parametrize("radius_mm, depth_mm", [(1.75, 0.4), (1.1, 0.15), (3.0, 0.2)])
def test_profile_radius_is_the_bodys_radius(radius_mm, depth_mm):
    """The curvature fitted to the top of the profile gives the cylinder's radius.

    Bound 8 %: the fit uses the part deeper than 40 % of the peak, |t| < sqrt(1.2 r d); a
    circle curves more than its osculating parabola there (by ~t^4 / 8 r^3), which lowers the
    fitted radius by up to ~(t / r)^2 / 5 = 5.5 % for the deepest case.
    """
    X, Y = pad_grid(GEOM, scale=2)
    z, *_ = cylinder(X, Y, radius_mm * 1e-3, depth_mm * 1e-3, 1e-3, 0.3)
    shape = measure_contact(z, 2 * STEP)
    assert shape.radius_m == pytest.approx(radius_mm * 1e-3, rel=0.08)
