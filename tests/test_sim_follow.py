"""The open-loop follower on random initial configurations, and the followed fraction."""

from __future__ import annotations

import numpy as np
import pytest
from sim_scripted import open_loop_follow, regrasp

from cabletree.backends.pybullet import SimBackend


def test_followed_fraction_is_the_arc_length_that_passed_the_grip():
    with SimBackend("usb_nylon", seed=0, tactile=False, randomise=False) as sim:
        s0, held = sim.truth.arc_at_moving_gripper()
        assert held
        res = open_loop_follow(sim, travel_m=0.1)
        assert not res.lost
        # the straight cable slides through the pads: followed arc = TCP travel
        assert res.followed_m == pytest.approx(res.travel_m, abs=0.005)
        assert res.followed_fraction == pytest.approx(
            res.followed_m / (sim.cable.length_m - s0), rel=1e-9)


@pytest.mark.parametrize("seed", [0, 3])
def test_open_loop_run_reports_consistently(seed):
    with SimBackend("usb_nylon", seed=seed, tactile=False) as sim:
        res = open_loop_follow(sim, travel_m=0.15)
        assert 0.0 <= res.followed_fraction <= 1.0
        if res.lost:
            assert res.travel_m < 0.15 - 1e-3
            assert not sim.truth.held()
        assert res.followed_m <= res.travel_m + 0.005


def test_fixed_gripper_releases_and_takes_the_cable_back_in_a_regrasp():
    with SimBackend("usb_nylon", seed=0, tactile=False, randomise=False) as sim:
        res = open_loop_follow(sim, travel_m=0.12)
        assert not res.lost
        s_before, _ = sim.truth.arc_at_moving_gripper()
        start_before = sim.rope.link_frames()[0][0].copy()
        assert regrasp(sim)
        # the beginning was released and hangs; the fixed gripper now holds further along
        assert sim.rope.link_frames()[0][0][2] < start_before[2] - 0.02
        assert sim.fixed_body.held_segment * sim.rope.segment_m > 0.08
        s_after, held = sim.truth.arc_at_moving_gripper()
        assert held and s_after == pytest.approx(s_before, abs=0.01)
        more = open_loop_follow(sim, travel_m=0.08)
        assert not more.lost
        assert sim.truth.followed_length_m() == pytest.approx(0.20, abs=0.015)


@pytest.mark.slow
def test_open_loop_loses_the_cable_in_most_of_20_random_configurations():
    fractions, lost = [], []
    with SimBackend("usb_nylon", seed=0, tactile=False) as sim:
        for seed in range(20):
            sim.reset(seed)
            res = open_loop_follow(sim, speed_m_s=0.025, regrasps=True)
            fractions.append(res.followed_fraction)
            lost.append(res.lost)
    print(f"open loop, 20 seeds: median followed fraction {np.median(fractions):.3f}, "
          f"mean {np.mean(fractions):.3f}, lost in {sum(lost)} runs; "
          f"{[round(f, 3) for f in fractions]}")
    assert sum(lost) > 10, f"lost in only {sum(lost)} of 20 runs"
    assert float(np.median(fractions)) <= 0.6
