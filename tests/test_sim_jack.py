"""The jack: a 3.5 mm pin seats when aligned or slightly off (the chamfer), not when far off."""

from __future__ import annotations

import numpy as np
import pybullet as p
import pytest

from cabletree.backends.pybullet.jack import Jack, JackOptions
from cabletree.backends.pybullet.world import World
from cabletree.types import Pose

PIN_LENGTH = 0.015


def _push_pin(offset_m: float, clearance_m: float = 1e-4) -> float:
    """Push a compliantly held pin down at 2 cm/s from above the bore; return its tip depth."""
    world = World()
    c = world.client
    jack = Jack(c, Pose(0.0, 0.0, 0.1), JackOptions(clearance_m=clearance_m))
    col = p.createCollisionShape(p.GEOM_CYLINDER, radius=0.00175, height=PIN_LENGTH,
                                 physicsClientId=c)
    start = np.array([offset_m, 0.0, 0.1 + 0.004 + PIN_LENGTH / 2])
    pin = p.createMultiBody(0.002, col, basePosition=start.tolist(), physicsClientId=c)
    hold = p.createConstraint(pin, -1, -1, -1, p.JOINT_FIXED, [0, 0, 0], [0, 0, 0],
                              start.tolist(), physicsClientId=c)
    p.changeConstraint(hold, maxForce=3.0, physicsClientId=c)
    for k in range(1200):  # 1.2 s at 2 cm/s: 24 mm of travel, the bore is 16 mm deep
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


def test_pin_stays_out_when_far_off_the_bore():
    depth = _push_pin(1.5e-3)
    assert depth < 0.001
