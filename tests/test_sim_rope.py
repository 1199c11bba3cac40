"""The rope model: stretch, bending against beam theory, determinism."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_bvp

from cabletree.backends.pybullet import SimBackend
from cabletree.backends.pybullet.rope import Rope
from cabletree.backends.pybullet.world import World
from cabletree.cables import PRESETS, CableSpec

G = 9.81


def _elastica_tip_deflection(q: float, ei: float, length: float) -> float:
    """Tip deflection of a clamped Euler-Bernoulli cantilever under its own weight, large
    deflections included: EI theta'' = -q (L - s) cos(theta), theta(0) = 0, theta'(L) = 0."""
    s = np.linspace(0.0, length, 200)

    def rhs(s, y):
        return np.vstack([y[1], -q / ei * (length - s) * np.cos(y[0]), np.sin(y[0])])

    def bc(y0, y1):
        return np.array([y0[0], y1[1], y0[2]])

    sol = solve_bvp(rhs, bc, s, np.zeros((3, s.size)), tol=1e-8)
    assert sol.success
    return float(sol.y[2, -1])


def _sim_tip_deflection(spec: CableSpec) -> tuple[float, float]:
    """Static tip deflection of the rope clamped at its first capsule's middle (where the
    fixed gripper's pad centre holds it), and the free length from that clamp."""
    world = World()
    rope = Rope(world.client, spec, np.array([0.0, 0.0, 0.5]), time_step_s=world.dt)
    world.add_pre_step(rope.apply_springs)
    world.step(round(4.0 / world.dt))  # 4 s: the bending damping settles the oscillation
    nodes, _ = rope.link_frames()
    deflection = float(0.5 - nodes[-1][2])
    world.close()
    return deflection, spec.length_m - rope.segment_m / 2.0


@pytest.mark.parametrize("cable, ei", [("stiff", 5e-3), ("stiffer", 2e-2),
                                       ("hdmi_rubber", None), ("usb_rubber", None)])
def test_cantilever_20cm_tip_deflection_within_20_percent_of_beam_theory(cable, ei):
    base = PRESETS.get(cable, PRESETS["usb_nylon"])
    seg = 0.04
    spec = CableSpec(cable, 0.20 + seg / 2.0, base.diameter_m, base.linear_density_kg_per_m,
                     ei or base.bending_stiffness_nm2, base.friction)
    sim, free = _sim_tip_deflection(spec)
    q = spec.linear_density_kg_per_m * G
    theory = _elastica_tip_deflection(q, spec.bending_stiffness_nm2, free)
    assert abs(free - 0.20) < 0.005
    assert abs(sim - theory) <= 0.2 * theory, \
        f"{cable}: tip {sim * 1e3:.2f} mm vs beam theory {theory * 1e3:.2f} mm"


def test_chain_stretch_below_1_percent_hanging_and_pulled_through_the_grip():
    with SimBackend("hdmi_rubber", seed=3, tactile=False) as sim:
        stretches = [sim.truth.chain_stretch()]
        for tick in range(250):  # 2 s of sliding at 0.045 m/s
            sim.arm.set_tcp_velocity([0.045, 0, 0, 0, 0, 0], 0.016)
            sim.clock.sleep(0.008)
            if tick % 25 == 0:
                stretches.append(sim.truth.chain_stretch())
                stretches.append(abs(sim.rope.total_stretch()))
        assert max(stretches) < 0.01


def _trajectory(seed: int) -> np.ndarray:
    with SimBackend("usb_nylon", seed=seed, tactile=False) as sim:
        out = []
        for tick in range(100):
            sim.arm.set_tcp_velocity([0.025, 0.004, 0, 0, 0, 0], 0.016)
            sim.clock.sleep(0.008)
            if tick % 20 == 0:
                nodes, _ = sim.rope.link_frames()
                st = sim.truth.cable_state()
                out.append(np.concatenate([nodes.ravel(), st.to_array(),
                                           [sim.truth.normal_force_n()]]))
        return np.asarray(out)


def test_same_seed_gives_identical_ground_truth_trajectory():
    a, b = _trajectory(5), _trajectory(5)
    assert np.array_equal(a, b)
    c = _trajectory(6)
    assert not np.allclose(a, c)


def test_reset_reproduces_a_fresh_backend():
    with SimBackend("usb_nylon", seed=1, tactile=False) as sim:
        sim.reset(9)
        sim.clock.sleep(0.3)
        after_reset = sim.rope.link_frames()[0]
    with SimBackend("usb_nylon", seed=9, tactile=False) as fresh:
        fresh.clock.sleep(0.3)
        assert np.array_equal(after_reset, fresh.rope.link_frames()[0])


def _twist_under_torque(spec: CableSpec, torque_nm: float, segment: int) -> float:
    """Static rotation about the cable's axis of ``segment`` (relative to the clamped first
    capsule) under ``torque_nm`` about that axis, in zero gravity."""
    import pybullet as p
    from scipy.spatial.transform import Rotation

    from cabletree.backends.pybullet.world import PhysicsOptions

    world = World(PhysicsOptions(gravity_m_s2=0.0))
    rope = Rope(world.client, spec, np.array([0.0, 0.0, 0.5]))
    link = rope.segment_links[segment]

    def load() -> None:
        quat = p.getLinkState(rope.body, link, physicsClientId=world.client)[5]
        axis = Rotation.from_quat(quat).apply([1.0, 0.0, 0.0])
        p.applyExternalTorque(rope.body, link, (torque_nm * axis).tolist(), p.WORLD_FRAME,
                              physicsClientId=world.client)

    world.add_pre_step(rope.apply_springs)
    world.add_pre_step(load)
    world.step(3000)
    _, quats = rope.link_frames()
    relative = Rotation.from_quat(quats[0]).inv() * Rotation.from_quat(quats[segment])
    world.close()
    return float(relative.as_rotvec()[0])


def test_a_stiff_cable_twists_under_a_torque_as_its_lumped_torsion_springs_say():
    spec = PRESETS["hdmi_rubber"]
    world = World()
    rope = Rope(world.client, spec, np.array([0.0, 0.0, 0.5]))
    world.close()
    every = rope.options.twist_every
    assert len(rope.twist_joints) == (rope.n_segments - 1) // every
    gj = rope.options.torsion_ratio * spec.bending_stiffness_nm2
    segment = every * len(rope.twist_joints)  # just after the last twist joint
    length = len(rope.twist_joints) * every * rope.segment_m  # what those springs stand for
    torque = 0.3 * gj / length  # 0.3 rad by St Venant, phi = T L / GJ
    twist = _twist_under_torque(spec, torque, segment)
    assert twist == pytest.approx(torque * length / gj, rel=0.1)


def test_light_cables_stay_rigid_in_torsion():
    # the light chains went unstable with twist joints (RopeOptions.twist_min_stiffness_nm2)
    spec = PRESETS["usb_nylon"]
    world = World()
    rope = Rope(world.client, spec, np.array([0.0, 0.0, 0.5]))
    world.close()
    assert rope.twist_joints == []
    assert len(rope.pitch_joints) == len(rope.yaw_joints) == rope.n_joints // 2
    assert abs(_twist_under_torque(spec, 1e-4, rope.n_segments - 1)) < 1e-3
