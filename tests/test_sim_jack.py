"""The jack: a 3.5 mm pin seats when aligned or slightly off (the chamfer), not when far off."""

from __future__ import annotations

import numpy as np
import pybullet as p
import pytest

from cabletree.backends.pybullet.jack import Jack, JackOptions
from cabletree.backends.pybullet.world import World
from cabletree.types import Pose

PIN_LENGTH = 0.015


def _push_pin(offset_m: float, clearance_m: float = 1e-4, radius_m: float = 0.00175,
              angle_deg: float = 0.0) -> float:
    """Push a compliantly held pin down at 2 cm/s from above the bore; return its tip depth."""
    world = World()
    c = world.client
    jack = Jack(c, Pose(0.0, 0.0, 0.1), JackOptions(clearance_m=clearance_m))
    col = p.createCollisionShape(p.GEOM_CYLINDER, radius=radius_m, height=PIN_LENGTH,
                                 physicsClientId=c)
    a = np.radians(angle_deg)
    start = np.array([offset_m * np.cos(a), offset_m * np.sin(a), 0.1 + 0.004 + PIN_LENGTH / 2])
    pin = p.createMultiBody(0.002, col, basePosition=start.tolist(), physicsClientId=c)
    hold = p.createConstraint(pin, -1, -1, -1, p.JOINT_FIXED, [0, 0, 0], [0, 0, 0],
                              start.tolist(), physicsClientId=c)
    p.changeConstraint(hold, maxForce=3.0, physicsClientId=c)
    # 1.2 s at 2 cm/s: 24 mm of travel, the bore is 16 mm deep
    for k in range(round(1.2 / world.dt)):
        goal = start - [0.0, 0.0, min(0.02 * k * world.dt, 0.022)]
        p.changeConstraint(hold, goal.tolist(), maxForce=3.0, physicsClientId=c)
        world.step()
    pos, _ = p.getBasePositionAndOrientation(pin, physicsClientId=c)
    tip = np.asarray(pos) - [0.0, 0.0, PIN_LENGTH / 2]
    depth = float(-jack.to_local(tip)[2])
    world.close()
    return depth


@pytest.mark.parametrize("offset_mm", [0.0, 0.4])
def test_pin_seats_when_aligned_or_within_the_chamfer(offset_mm):
    depth = _push_pin(offset_mm * 1e-3)
    assert depth > PIN_LENGTH - 0.001, f"offset {offset_mm} mm: tip only {depth * 1e3:.2f} mm in"


@pytest.mark.parametrize("angle_deg", [0.0, 100.0, 190.0, 280.0])
def test_pin_stays_out_when_far_off_the_bore(angle_deg):
    # all round: a single compound shape keeps only 16 boxes, which left three quarters of
    # the ring open
    depth = _push_pin(1.5e-3, angle_deg=angle_deg)
    assert depth < 0.001, f"{angle_deg} deg: the pin went {depth * 1e3:.2f} mm in"


@pytest.mark.parametrize("angle_deg", [45.0, 225.0])
def test_pin_seats_off_axis_in_every_direction(angle_deg):
    depth = _push_pin(0.4e-3, angle_deg=angle_deg)
    assert depth > PIN_LENGTH - 0.001, f"{angle_deg} deg: tip only {depth * 1e3:.2f} mm in"


def test_housing_rests_on_the_top_face():
    # a 6 mm housing pushed with 3 N stops on the top (it slid down the chamfer's outside
    # and let the pin reach the bottom before the jack had a top ring)
    depth = _push_pin(0.0, radius_m=0.003)
    assert -0.001 < depth < 3e-4, f"housing bottom {depth * 1e3:.2f} mm below the top"
