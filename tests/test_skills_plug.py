"""The insertion's search pattern (nearest places first, evenly spaced, covering its disc),
and the plug felt by the fingers' opening on the kinematic robot."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cabletree.backends.base import Rate
from cabletree.cables import load_cable
from cabletree.skills.context import RobotContext, RunConfig
from cabletree.skills.plug import InsertSkill, PlugSkill, search_pattern
from cabletree.testing import KinematicBackend
from cabletree.types import CableEstimate


def test_pattern_rings_hold_six_k_places_at_k_steps():
    places = np.array(search_pattern(4e-4, 3))
    assert len(places) == 6 + 12 + 18
    radii = np.hypot(places[:, 0], places[:, 1])
    np.testing.assert_allclose(radii[:6], 4e-4)
    np.testing.assert_allclose(radii[6:18], 8e-4)
    np.testing.assert_allclose(radii[18:], 12e-4)
    assert np.all(np.diff(radii) >= -1e-12), "nearest places first"


@pytest.mark.parametrize("rings", [1, 3, 5])
def test_every_point_of_the_disc_is_near_a_place(rings):
    # the chamfer catches the pin within ~0.5 mm: no point of the searched disc may lie
    # further than one step from the aligned place or a place of the pattern
    step = InsertSkill.SEARCH_STEP_M
    places = np.vstack([[0.0, 0.0], np.array(search_pattern(step, rings))])
    r = np.sqrt(np.random.default_rng(0).uniform(0, 1, 2000)) * rings * step
    a = np.random.default_rng(1).uniform(0, 2 * math.pi, 2000)
    pts = np.column_stack([r * np.cos(a), r * np.sin(a)])
    nearest = np.min(np.linalg.norm(pts[:, None, :] - places[None, :, :], axis=2), axis=1)
    assert nearest.max() <= step, f"{nearest.max() * 1e3:.2f} mm from every place"


def test_no_rings_means_no_search():
    assert search_pattern(4e-4, 0) == []


# ----------------------------------------------------------------- the plug felt by the opening


class _SteadyReader:
    """The moving reader: a centred imprint at the grip controller's friction target, and a
    plug detector that never fires (a wedged housing's imprint reads unlike a plug's)."""

    def __init__(self):
        self.latest = CableEstimate()
        self.invalid_run = 0
        self.plug = self

    detected = False

    def update(self, estimate: CableEstimate) -> None:
        pass

    def poll(self) -> CableEstimate:
        self.latest = CableEstimate(y=0.0, theta=0.0, quality=1.0, valid=True, width=0.002,
                                    contact_area=4e-5, friction_d=1.2e-4)
        return self.latest

    def reset(self) -> None:
        self.latest = CableEstimate()


def _plug_felt_holding(width_m: float, following: bool = True, seconds: float = 1.0):
    """Hold an object ``width_m`` wide in the moving gripper of the kinematic robot with the
    headphone cable, follow (or not) and ask the plug skill every cycle; return the skill and
    the time it first said felt (None if never)."""
    spec = load_cable("headphone")
    with KinematicBackend(spec) as backend:
        backend.moving_gripper.object_width_m = width_m
        ctx = RobotContext(backend, RunConfig(cable=spec, seed=0))
        ctx._skills["tactile.moving"] = _SteadyReader()
        rate = Rate(backend.clock, ctx.config.control_rate_hz)
        backend.moving_gripper.command_width(0.0, 300.0)
        for _ in range(200):
            rate.sleep()
        plug, follow = ctx.skill("plug"), ctx.skill("follow")
        if following:
            follow.start(max_travel_m=0.45)
        t0 = backend.clock.now()
        for _ in range(round(seconds * ctx.config.control_rate_hz)):
            if following:
                follow.step()
            if plug.plug_felt():
                return plug, backend.clock.now() - t0
            rate.sleep()
        return plug, None


def test_fingers_held_open_by_a_wedged_housing_mean_the_plug():
    plug_spec = load_cable("headphone").plug
    plug, after_s = _plug_felt_holding(plug_spec.housing_diameter_m + 1.5e-3)
    assert after_s is not None, "never felt"
    assert PlugSkill.OPENING_PERSIST_S <= after_s < PlugSkill.OPENING_PERSIST_S + 0.05
    assert plug.felt_by == "opening" and plug.detected
    # felt with its start at the pad centre: the tip lies a housing and a pin ahead
    assert plug.tip_distance_m() == pytest.approx(plug_spec.housing_length_m
                                                  + plug_spec.length_m)


def test_a_housing_squeezed_straight_or_a_gripper_at_rest_is_not_taken_for_the_plug():
    plug_spec = load_cable("headphone").plug
    wide = plug_spec.housing_diameter_m + 1.5e-3
    # just under the housing's diameter: a straight housing, left to the imprint detector
    plug, after_s = _plug_felt_holding(plug_spec.housing_diameter_m - 1e-4)
    assert after_s is None and not plug.detected
    # wide open but not following (a regrasp's release, the start): not the plug
    plug, after_s = _plug_felt_holding(wide, following=False)
    assert after_s is None and not plug.detected
