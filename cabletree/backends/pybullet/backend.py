"""The PyBullet backend: the paper's set-up in simulation (docs/frames.md).

Scene: the fixed gripper's pad centre at :data:`FIXED_GRIPPER_POSE` holds the cable's
beginning; the cable leaves it along +x through the moving gripper (TCP at
:data:`MOVING_TCP_START`) and dangles beyond it; the jack stands at :data:`JACK_POSE`
(calibrated; the true pose may carry a seeded error). Every :meth:`SimBackend.reset` rebuilds
the scene from scratch, so the same seed gives a bit-identical run.

The fixed gripper grips by a weld (``gripper.py``): opening it releases the cable, closing it
takes whatever cable lies between its fingers within 6 mm beyond its pad along x. To feed the
cable to it for a regrasp, bring the moving TCP to x <= 0.025 m (pads edge to edge): the cable
leaving the moving pads then lies in the fixed jaws.

Random initial configuration (seeded): the cable's natural shape (rest curvature of random
magnitude, direction and twist rate along the cable, plus per-node noise), the cable's offset
and angle in the moving gripper, and a swing of the dangling part. Curvature is what makes a
straight open-loop slide drift the cable across the pad until it falls out.

Sim defaults (:data:`SIM_LIMITS`): TCP workspace x in [-0.05, 0.55] m (the fixed gripper's
neighbourhood and the 0.45 m travel from x = 0.04), y in [-0.25, 0.25] m, z in [0.05, 0.60] m;
UR5-like 0.25 m/s and 1 m/s^2 TCP limits; both grippers 0-100 mm, 1000 mA (= 8 N per finger).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import pybullet as p

from cabletree.backends.base import (
    ArmLimits,
    Backend,
    Clock,
    Gripper,
    GripperLimits,
    SafetyLimits,
    TactileSensor,
)
from cabletree.backends.pybullet.arm import SimArm
from cabletree.backends.pybullet.clock import SimClock
from cabletree.backends.pybullet.gripper import (
    FixedGripperBody,
    MovingGripperBody,
    ServoOptions,
    SimGripper,
)
from cabletree.backends.pybullet.jack import Jack, JackOptions
from cabletree.backends.pybullet.rope import Rope, RopeOptions
from cabletree.backends.pybullet.truth import SAMPLE_RATE_HZ, GroundTruth
from cabletree.backends.pybullet.world import PhysicsOptions, World
from cabletree.cables import CableSpec, load_cable
from cabletree.errors import BackendError
from cabletree.faults import SimFaults
from cabletree.metrics import TruthProbe
from cabletree.types import PadContact, Pose, SensorGeometry

__all__ = [
    "FIXED_GRIPPER_POSE",
    "JACK_POSE",
    "MOVING_TCP_START",
    "SIM_LIMITS",
    "InitialSpread",
    "SimBackend",
]

FIXED_GRIPPER_POSE = Pose(0.0, 0.0, 0.30)
"""Calibrated (and true) pad centre of the fixed gripper."""
MOVING_TCP_START = (0.04, 0.0, 0.30)
"""Where the moving gripper's TCP starts, just beside the fixed gripper."""
JACK_POSE = Pose(0.30, -0.15, 0.15)
"""Calibrated pose of the jack's bore top centre (bore axis = +z)."""
CABLE_TAIL_BEHIND_M = 0.02
"""How far the cable's beginning sticks out behind the fixed pad centre (-x)."""
_log = logging.getLogger("cabletree.sim")

SETTLE_S = 0.4
"""Sim time the scene settles after placing the cable, before the clock starts at 0."""

@dataclass(frozen=True)
class InitialSpread:
    """How widely the seeded initial configuration varies (uniform ranges, +-).

    The curvature range is what makes the open-loop slide fail: a cable leaving the spool
    curls with radii of a few centimetres to a third of a metre. Measured on usb_nylon
    (scripted open loop with regular regrasps, seeds 0-15): (0.5, 3) /m let it finish every
    time (median followed 0.96), (3, 12) /m gives a median of 0.25 (the paper: 0.36), (8, 25)
    /m 0.07.

    Args:
        curvature_per_m: ``(min, max)`` magnitude of the rest curvature (sign random).
        curvature_noise_per_m: std. dev. of the per-node curvature noise.
        twist_rad_per_m: rate at which the curvature's plane turns along the cable, +-.
        grip_angle_rad: cable angle in the moving gripper at the start, +-.
        grip_offset_m: cable offset across the moving pad at the start, +-.
        swing_rad_s: std. dev. of the dangling part's initial joint rates.
    """

    curvature_per_m: tuple[float, float] = (3.0, 12.0)
    curvature_noise_per_m: float = 0.5
    twist_rad_per_m: float = 6.0
    grip_angle_rad: float = 0.06
    grip_offset_m: float = 0.002
    swing_rad_s: float = 0.3


SIM_LIMITS = SafetyLimits(
    arm=ArmLimits(workspace_min=(-0.05, -0.25, 0.05), workspace_max=(0.55, 0.25, 0.60),
                  max_linear_speed_m_s=0.25, max_angular_speed_rad_s=1.0,
                  max_linear_accel_m_s2=1.0, max_angular_accel_rad_s2=4.0),
    moving_gripper=GripperLimits(0.0, 0.100, 1000.0),
    fixed_gripper=GripperLimits(0.0, 0.100, 1000.0),
)
"""Safety limits of the simulated set-up (module notes)."""


class SimBackend(Backend):
    """The simulated robot: arm TCP, two grippers, tactile sensors, clock, ground truth.

    Args:
        cable: a preset name, a cable file path, or a :class:`CableSpec`.
        seed: seed of the first episode (see :meth:`reset`).
        gui: open the PyBullet GUI when a display exists.
        limits: safety limits (default :data:`SIM_LIMITS`).
        jack_clearance_m: radial clearance of the jack's bore.
        jack_pose_error_m: std. dev. of the seeded x/y error of the true jack pose against the
            calibrated one.
        tactile: create tactile sensors (``False`` for physics-only runs and benchmarks).
        tactile_options: keyword options for ``SimTactileSensor`` (over those of ``faults``).
        faults: injected faults (:class:`~cabletree.faults.SimFaults`: tactile drops, latency
            and noise, gripper command lag, arm tracking error).
        physics: solver settings.
        rope_options: rope discretisation.
        servo_options: gripper drive model.
        randomise: draw a random initial configuration (``False``: the straight nominal one).
        spread: ranges of the random initial configuration.
    """

    name = "sim"

    def __init__(self, cable: CableSpec | str = "usb_nylon", seed: int = 0, gui: bool = False,
                 limits: SafetyLimits | None = None, jack_clearance_m: float = 1e-4,
                 jack_pose_error_m: float = 0.0, tactile: bool = True,
                 tactile_options: Mapping | None = None, faults: SimFaults | None = None,
                 physics: PhysicsOptions | None = None,
                 rope_options: RopeOptions | None = None,
                 servo_options: ServoOptions | None = None, randomise: bool = True,
                 spread: InitialSpread | None = None):
        super().__init__(limits or SIM_LIMITS)
        self.cable = load_cable(cable) if isinstance(cable, str) else cable
        if not (math.isfinite(jack_clearance_m) and jack_clearance_m >= 0):
            raise BackendError(f"jack_clearance_m must be >= 0, got {jack_clearance_m}")
        if not (math.isfinite(jack_pose_error_m) and jack_pose_error_m >= 0):
            raise BackendError(f"jack_pose_error_m must be >= 0, got {jack_pose_error_m}")
        self.jack_options = JackOptions(
            pin_diameter_m=self.cable.plug.diameter_m if self.cable.plug else 0.0035,
            clearance_m=jack_clearance_m)
        self.jack_pose_error_m = jack_pose_error_m
        self.rope_options = rope_options or RopeOptions()
        self.servo_options = servo_options or ServoOptions()
        self.randomise = randomise
        self.spread = spread or InitialSpread()
        self.tactile_enabled = tactile
        self.faults = faults or SimFaults()
        self.tactile_options = {**self.faults.tactile_options(), **dict(tactile_options or {})}
        self.world = World(physics or PhysicsOptions(), gui=gui)
        self._clock = SimClock(self.world)
        self._sensors: dict[str, TactileSensor] | None = None
        self.seed = seed
        self._closed = False
        self.reset(seed)

    # ------------------------------------------------------------------ contract

    @property
    def arm(self) -> SimArm:
        return self._arm

    @property
    def moving_gripper(self) -> Gripper:
        return self._moving

    @property
    def fixed_gripper(self) -> Gripper:
        return self._fixed

    @property
    def clock(self) -> Clock:
        return self._clock

    @property
    def truth(self) -> GroundTruth:
        """Ground truth — for tests, metrics and benchmarks only, never for skills."""
        return self._truth

    @property
    def sensors(self) -> Mapping[str, TactileSensor]:
        """The ``"moving"`` and ``"fixed"`` GelSight fingertips (created on first use)."""
        if not self.tactile_enabled:
            raise BackendError("this SimBackend was created with tactile=False: no sensors")
        if self._sensors is None:
            try:
                from cabletree.backends.pybullet.tactile import SimTactileSensor
            except ImportError as exc:
                raise BackendError(f"simulated tactile sensors unavailable ({exc})") from None
            self._sensors = {
                name: SimTactileSensor(name, self._contact_fn(name), self._clock,
                                       SensorGeometry(), seed=self.seed * 2 + i,
                                       **self.tactile_options)
                for i, name in enumerate(("moving", "fixed"))}
        return self._sensors

    def _contact_fn(self, name: str):
        def contact() -> PadContact:
            return self._truth.pad_contact(name)
        return contact

    def probes(self) -> tuple[TruthProbe, ...]:
        """The ground truth, offered to a run's log and summary (:mod:`cabletree.metrics`)."""
        return (TruthProbe(self._truth),)

    def landmarks(self) -> Mapping[str, Pose]:
        """Calibrated poses: ``"fixed_gripper"`` (pad centre) and ``"jack"`` (bore top)."""
        return {"fixed_gripper": FIXED_GRIPPER_POSE, "jack": JACK_POSE}

    # ------------------------------------------------------------------ episodes

    def reset(self, seed: int) -> None:
        """Rebuild the scene and draw the initial configuration from ``seed``."""
        self.seed = int(seed)
        rng = np.random.default_rng([self.seed, 0x5EED])
        c = self.world.client
        p.resetSimulation(physicsClientId=c)
        self.world.configure()
        self.world._pre_step.clear()
        geometry = SensorGeometry()
        start = FIXED_GRIPPER_POSE.position - [CABLE_TAIL_BEHIND_M, 0, 0]
        self.rope = Rope(c, self.cable, start, self.rope_options, fixed_base=False,
                         time_step_s=self.world.dt)
        world = self.world
        self.rope.stamp = lambda: world.steps  # cache the chain's geometry per physics step
        world.add_pre_step(self.rope.apply_springs)
        self.moving_body = MovingGripperBody(c, np.array(MOVING_TCP_START), geometry,
                                             self.servo_options, self.world.dt,
                                             self.world.options.gravity_m_s2)
        self.fixed_body = FixedGripperBody(c, FIXED_GRIPPER_POSE, geometry,
                                           self.servo_options, self.rope)
        err = rng.normal(0.0, self.jack_pose_error_m, 2) if self.jack_pose_error_m > 0 \
            else np.zeros(2)
        jp = JACK_POSE
        self.jack_true_pose = Pose(jp.x + err[0], jp.y + err[1], jp.z, jp.rx, jp.ry, jp.rz)
        self.jack = Jack(c, self.jack_true_pose, self.jack_options)
        faults = self.faults
        self._arm = SimArm(self.moving_body, self._clock, self.limits.arm,
                           speed_scale=faults.arm_speed_scale, noise_m_s=faults.arm_noise_m_s,
                           seed=self.seed)
        self._moving = SimGripper(self.moving_body, self.limits.moving_gripper, "moving",
                                  now=self._clock.now)
        self._fixed = SimGripper(self.fixed_body, self.limits.fixed_gripper, "fixed",
                                 now=self._clock.now)
        self._truth = GroundTruth(self)
        self._place_cable(rng)
        self._install_step_hook()
        self.world.step(round(SETTLE_S / self.world.dt))
        self._swing(rng)
        self._clock.reset()
        self._arm.reset()
        for gripper in (self._moving, self._fixed):  # the set-up's grasps are not lagged
            gripper.lag_s = faults.gripper_lag_s
        self._truth.reset_tracking()
        self._truth.sample()
        _log.info("sim reset (seed %d): %s", self.seed, self.model_summary())
        if self._sensors is not None:
            for s in self._sensors.values():
                s.reset()

    @property
    def scene(self) -> SimBackend:
        return self

    def model_summary(self) -> dict:
        """The numerical model in force (logged at every reset on ``cabletree.sim``)."""
        rope = self.rope
        return {"cable": self.cable.name, "segments": rope.n_segments,
                "segment_m": rope.segment_m, "time_step_s": self.world.dt,
                "solver_iterations": self.world.options.solver_iterations,
                "bending_stiffness_nm_per_rad": rope.stiffness,
                "twist_joints": len(rope.twist_joints),
                "torsion_stiffness_nm_per_rad": rope.twist_stiffness if rope.twist_joints
                else None,
                "inertia_scale": rope.inertia_scale,
                "chain_stretch": self._truth.chain_stretch(),
                "faults": self.faults.to_json()}

    def _place_cable(self, rng: np.random.Generator) -> None:
        rope = self.rope
        n = rope.n_joints
        seg = rope.segment_m
        pitch, yaw = np.array(rope.pitch_joints), np.array(rope.yaw_joints)
        n_nodes = len(pitch)
        s_nodes = (np.arange(n_nodes) + 1) * seg  # arc length of node k
        angles = np.zeros(n)
        tcp = np.array(MOVING_TCP_START)
        theta0 = y0 = 0.0
        if self.randomise:
            sp = self.spread
            kappa = rng.uniform(*sp.curvature_per_m) * rng.choice([-1.0, 1.0])
            psi0 = rng.uniform(0.0, 2.0 * math.pi)
            twist = rng.uniform(-sp.twist_rad_per_m, sp.twist_rad_per_m)
            psi = psi0 + twist * s_nodes
            k_node = kappa + rng.normal(0.0, sp.curvature_noise_per_m, n_nodes)
            rest = np.zeros(n)
            rest[pitch] = k_node * seg * np.cos(psi)
            rest[yaw] = k_node * seg * np.sin(psi)
            rope.set_rest_angles(rest)
            angles = rest.copy()
            theta0 = rng.uniform(-sp.grip_angle_rad, sp.grip_angle_rad)
            y0 = rng.uniform(-sp.grip_offset_m, sp.grip_offset_m)
        # straight from the fixed gripper through the moving pads, then hanging down
        pad_end = tcp[0] + SensorGeometry().size_m[0] / 2.0
        start_x = FIXED_GRIPPER_POSE.x - CABLE_TAIL_BEHIND_M
        bend = int(np.searchsorted(start_x + s_nodes, pad_end + 1e-3))
        angles[: pitch[bend]] = 0.0
        angles[yaw[0]] = theta0
        angles[pitch[bend]] = math.pi / 2.0 - 0.05
        rope.set_configuration(FIXED_GRIPPER_POSE.position - [CABLE_TAIL_BEHIND_M, 0, 0],
                               np.array([0, 0, 0, 1.0]), angles)
        # TCP over the cable, offset so the cable lies at y0 across the pad
        s_tcp = tcp[0] - start_x
        x_node0 = start_x + seg
        cable_y = math.tan(theta0) * max(tcp[0] - x_node0, 0.0) if s_tcp > seg else 0.0
        tcp_y = cable_y - y0
        d = self.cable.diameter_m
        self.moving_body.place(np.array([tcp[0], tcp_y, tcp[2]]), np.zeros(3), d)
        hold = max(1.0, 3.0 * self.cable.linear_density_kg_per_m * 9.81 * self.cable.length_m
                   / (2.0 * self.cable.friction))
        width = d - 2.0 * hold / self.servo_options.stiffness_n_per_m
        self._moving.command_width(width, self.limits.moving_gripper.max_current_ma)
        self.fixed_body.width_now_m = d + 1e-3  # open just around the cable
        self._fixed.command_width(0.0, self.limits.fixed_gripper.max_current_ma)
        self.fixed_body.update(1.0)
        if not self.fixed_body.holding():
            raise BackendError("sim reset: the fixed gripper did not grip the cable's beginning")

    def _swing(self, rng: np.random.Generator) -> None:
        if not self.randomise:
            return
        rope = self.rope
        c = self.world.client
        states = p.getJointStates(rope.body, rope.joints, physicsClientId=c)
        tcp_x = self.moving_body.tcp_state()[0][0]
        nodes, _ = rope.link_frames()
        first = int(np.argmax(nodes[1:, 0] > tcp_x + 0.015))
        if first >= len(rope.pitch_joints):
            return
        for j in (rope.pitch_joints[first], rope.yaw_joints[first]):
            if j < rope.n_joints:
                v = rng.normal(0.0, self.spread.swing_rad_s)
                p.resetJointState(rope.body, j, states[j][0], states[j][1] + v,
                                  physicsClientId=c)

    def _install_step_hook(self) -> None:
        servo, arm = self.moving_body.servo, self._arm
        lagged = (self._moving, self._fixed) if self.faults.gripper_lag_s > 0 else ()
        fixed, truth = self.fixed_body, self._truth
        world = self.world
        fixed_every = max(1, round(1.0 / (60.0 * world.dt)))
        sample_every = max(1, round(1.0 / (SAMPLE_RATE_HZ * world.dt)))
        state = {"k": 0}

        def pre_step() -> None:
            # the bending springs run inside PyBullet; the finger force law, the arm's ramp
            # and low-rate bookkeeping run here
            for gripper in lagged:
                gripper.pre_step()
            servo.step()
            arm.pre_step()
            k = state["k"] = state["k"] + 1
            if k % fixed_every == 0:
                fixed.update(fixed_every * world.dt)
            if k % sample_every == 0 and self._clock.now() > 0.0:
                truth.sample()

        world.add_pre_step(pre_step)

    def close(self) -> None:
        """Disconnect PyBullet; safe to call twice."""
        if self._closed:
            return
        self._closed = True
        if self._sensors is not None:
            for s in self._sensors.values():
                s.close()
        self.world.close()

    def safe_stop(self) -> None:
        if self._closed:
            return
        super().safe_stop()
