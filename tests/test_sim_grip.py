"""Friction grip of the simulated gripper: sliding friction and hold/fall against mu * N."""

from __future__ import annotations

import argparse
import math

import numpy as np
import pybullet as p
import pytest

from cabletree.backends.base import Rate
from cabletree.backends.pybullet import SimBackend
from cabletree.backends.pybullet.gripper import MovingGripperBody, ServoOptions
from cabletree.backends.pybullet.rope import Rope
from cabletree.backends.pybullet.world import PhysicsOptions, World
from cabletree.bench.speed import CONTINUITY_SLIDE_S, measure_grip_continuity
from cabletree.cables import PRESETS
from cabletree.types import SensorGeometry

G = 9.81


def _hanging_scene(cable: str, squeeze_n: float):
    """A free cable hanging vertically through the moving gripper only (pads vertical).

    The finger force saturates at ``squeeze_n`` (target width 0, current limit = squeeze).
    """
    spec = PRESETS[cable]
    world = World()
    servo = ServoOptions()
    tcp = np.array([0.0, 0.0, 0.6])
    above = 0.06
    rope = Rope(world.client, spec, tcp + np.array([0.0, 0.0, above]), fixed_base=False)
    world.add_pre_step(rope.apply_springs)
    # cable straight down: rotate the chain's x axis onto -z
    quat = np.array([0.0, math.sin(math.pi / 4), 0.0, math.cos(math.pi / 4)])
    rope.set_configuration(tcp + np.array([0.0, 0.0, above]), quat, np.zeros(rope.n_joints))
    body = MovingGripperBody(world.client, tcp, SensorGeometry(), servo, world.dt, G)
    body.place(tcp, np.array([0.0, 0.0, math.pi / 2]), spec.diameter_m)  # ZXY: Ry(90 deg)
    body.servo.set_target(0.0, squeeze_n / servo.newton_per_ma)
    world.add_pre_step(body.servo.step)
    weight_below = spec.linear_density_kg_per_m * (spec.length_m - above) * G
    return world, rope, body, weight_below


def _drop_in(world: World, rope: Rope, seconds: float) -> float:
    """How far the cable's beginning moved down in ``seconds`` of sim time."""
    world.step(50)  # let the squeeze build up
    z0 = rope.link_frames()[0][0][2]
    world.step(int(seconds / world.dt))
    return float(z0 - rope.link_frames()[0][0][2])


@pytest.mark.parametrize("cable", ["usb_nylon", "nylon_rope_thin"])
def test_cable_held_by_friction_falls_below_and_holds_above_its_weight(cable):
    spec = PRESETS[cable]
    mu = spec.friction
    world, rope, _, weight = _hanging_scene(cable, 1.0)
    world.close()
    # friction capacity of two pads: 2 * mu * N
    for factor, falls in ((0.6, True), (1.5, False)):
        squeeze = factor * weight / (2.0 * mu)
        world, rope, _, _ = _hanging_scene(cable, squeeze)
        drop = _drop_in(world, rope, 0.5)
        world.close()
        if falls:
            assert drop > 0.02, f"{cable}: should slide at {factor} x weight, moved {drop:.4f} m"
        else:
            assert drop < 0.003, f"{cable}: should hold at {factor} x weight, slid {drop:.4f} m"


@pytest.mark.parametrize("cable", sorted(PRESETS))
def test_sliding_friction_matches_mu_times_normal_force(cable):
    spec = PRESETS[cable]
    with SimBackend(cable, seed=0, tactile=False, randomise=False) as sim:
        truth = sim.truth
        fx, normal = [], []
        for tick in range(125):  # 1 s at 125 Hz, sliding at 0.025 m/s
            sim.arm.set_tcp_velocity([0.025, 0, 0, 0, 0, 0], 0.016)
            sim.clock.sleep(0.008)
            if tick >= 25:  # after the arm's ramp and the contact settle
                pc = truth.pad_contact("moving")
                assert pc.in_contact, f"{cable}: lost the cable while sliding"
                fx.append(pc.friction_force_n[0])
                normal.append(pc.normal_force_n)
        # the cable drags the pad back (-x). The median over the samples: while a capsule
        # joint passes under the pad the contact sticks for ~0.1 s (not sliding)
        mu_eff = float(np.median(-np.asarray(fx) / np.asarray(normal)))
        assert abs(mu_eff - spec.friction) <= 0.1 * spec.friction, \
            f"{cable}: sliding friction {mu_eff:.3f} vs mu {spec.friction}"


@pytest.mark.parametrize("cable", ["usb_rubber", "headphone", "usb_nylon"])
def test_closed_grip_touches_the_cable_at_every_physics_step_while_sliding(cable):
    # measured at 2 ms steps: usb_rubber's lower pad lost its contact on 8 of 1000 pad-steps
    # (the finger then closed 0.3 mm unopposed in one step); at the default 1 ms, none
    dt = PhysicsOptions().time_step_s
    args = argparse.Namespace(cable=cable, seed=0, speed=0.025, time_step=None,
                              solver_iterations=None)
    out = measure_grip_continuity(args)
    assert out["grip_contact_checked_steps"] == 2 * round(CONTINUITY_SLIDE_S / dt)
    assert out["grip_contact_lost_steps"] == 0, f"{cable}: {out}"


def _sideways_drift_m(slide_m_s: float, push_n: float = 0.1) -> tuple[float, float]:
    """Sideways (pad y) drift of usb_nylon's cable in 2.8 s under ``push_n`` along world y
    on the capsule in the grip, with the moving gripper sliding +x at ``slide_m_s``; and the
    median normal force of both pads."""
    with SimBackend("usb_nylon", seed=0, tactile=False, randomise=False) as sim:
        truth, rope, c = sim.truth, sim.rope, sim.world.client
        rate = Rate(sim.clock, 125.0)
        for _ in range(50):  # the arm's ramp, the cable sliding
            sim.arm.set_tcp_velocity([0.025, 0, 0, 0, 0, 0], 0.016)
            rate.sleep()

        def push() -> None:
            arc, _ = truth.arc_at_moving_gripper()
            link = rope.segment_links[min(int(arc / rope.segment_m), rope.n_segments - 1)]
            pos = (p.getLinkState(rope.body, link, physicsClientId=c)[0] if link >= 0 else
                   p.getBasePositionAndOrientation(rope.body, physicsClientId=c)[0])
            p.applyExternalForce(rope.body, link, [0, push_n, 0], pos, p.WORLD_FRAME,
                                 physicsClientId=c)

        sim.world.add_pre_step(push)
        y0 = truth.cable_state().y
        normal = []
        for _ in range(350):
            sim.arm.set_tcp_velocity([slide_m_s, 0, 0, 0, 0, 0], 0.016)
            rate.sleep()
            normal.append(sum(truth.grip_normal_forces_n()))
        return truth.cable_state().y - y0, float(np.median(normal))


def test_sliding_cable_slips_sideways_as_coulombs_cone_says_and_holds_at_rest():
    # the cone couples the directions: sliding at v along the pad, a sideways force F
    # makes it slip across at v F / (mu N). A box (pyramid) friction keeps a full mu N
    # sideways while sliding: measured with PyBullet's MLCP Gauss-Seidel, 0.47 mm here
    mu = PRESETS["usb_nylon"].friction
    drift, normal = _sideways_drift_m(0.025)
    coulomb = 0.025 * 0.1 / (mu * normal) * 2.8
    assert abs(drift - coulomb) <= 0.35 * coulomb, \
        f"drift {drift * 1e3:.2f} mm vs Coulomb {coulomb * 1e3:.2f} mm"
    still, _ = _sideways_drift_m(0.0)
    assert abs(still) < 1e-4, f"at rest the cable crept {still * 1e3:.3f} mm"
