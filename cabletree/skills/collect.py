"""Collecting the cable model's data: the following skill driven by the P + noise controller.

The paper identified its linear cable model from following runs under a P controller on y
with uniform noise on the sideways velocity (v_y = Kp_v y + N, constant v_x). Here those runs
are :class:`~cabletree.skills.follow.FollowSkill`'s own following (its grip cycle, its checks),
with the P + noise controller in place of the run's pose controller, one stroke per seeded
initial configuration; each new tactile frame of the moving sensor becomes one sample of the
data file (:mod:`cabletree.control.identification`).

The data are what the robot sensed: perception's estimates and the inputs sent. What the
backend itself measures (the simulator's ground truth, through its
:meth:`~cabletree.backends.base.Backend.probes`) is stored beside them for judging perception
and for ``fit``'s diagnostic ``r2_truth``; the model never reads it.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cabletree.backends.base import Rate
from cabletree.control.identification import mark_gaps
from cabletree.control.pose import PController, phi_from_velocity
from cabletree.perception.threads import OPENCV_THREADS, opencv_thread_count
from cabletree.skills.context import RobotContext, RunConfig, SkillStatus
from cabletree.skills.follow import MAX_PLAUSIBLE_Y_M, FollowSkill
from cabletree.skills.tactile import TactileReader

__all__ = ["CollectSettings", "StrokeResult", "collect", "follow_stroke"]

GOOD_QUALITY = 0.5
"""A frame is a sample for the fit when its estimate is valid with at least this quality."""


@dataclass(frozen=True)
class CollectSettings:
    """Data collection with the P + noise controller.

    Args:
        samples: valid samples to collect (the paper: about 2000).
        seed: base seed; trajectory i starts from the sim configuration ``seed * 1000 + i``
            and draws its controller noise from the same seed.
        speed_m_s: constant x speed (the paper fitted at 0.025 m/s).
        kp_v_per_s: the P controller's gain on y.
        noise_m_s: half-width of its uniform noise (the paper: 0.01 m/s).
        noise_hold_calls: arm cycles each noise value is held (1: a new value every cycle).
        max_trajectories: give up after this many trajectories.
        min_frames: trajectories with fewer frames are dropped (too short to differentiate).
        calibration_presses: ball presses recorded to calibrate the simulated sensor.
        max_travel_m: a stroke ends when the TCP is this far along +x from the fixed gripper.
        timeout_s: a stroke ends after this much backend-clock time.
    """

    samples: int = 2000
    seed: int = 0
    speed_m_s: float = 0.025
    kp_v_per_s: float = 2.0
    noise_m_s: float = 0.01
    noise_hold_calls: int = 1
    max_trajectories: int = 40
    min_frames: int = 15
    calibration_presses: int = 30
    max_travel_m: float = 0.45
    timeout_s: float = 40.0


@dataclass
class StrokeResult:
    """What one stroke did, one row per new tactile frame of the moving sensor.

    Attributes:
        reason: why it ended: ``"travel"``, ``"about to fall: ..."``, ``"lost: ..."`` or
            ``"timeout"``.
        travel_m: TCP travel along +x.
        duration_s: backend-clock time.
        stamp_s: frame time stamps.
        state: the following skill's pose state ``[y, theta, alpha]`` at each frame (the last
            valid one is held across invalid frames).
        valid: whether the frame gave a valid estimate with a good imprint.
        phi: mean pulling direction (relative to alpha) sent from this frame to the next,
            radians (NaN: the arm stood still).
        friction_d: D at each frame, metres.
        quality: S at each frame.
        width_m: the moving gripper's opening at each frame.
        probes: what the backend's probes recorded at each frame (the simulator's truth).
    """

    reason: str = ""
    travel_m: float = 0.0
    duration_s: float = 0.0
    stamp_s: list[float] = field(default_factory=list)
    state: list[list[float]] = field(default_factory=list)
    valid: list[bool] = field(default_factory=list)
    phi: list[float] = field(default_factory=list)
    friction_d: list[float] = field(default_factory=list)
    quality: list[float] = field(default_factory=list)
    width_m: list[float] = field(default_factory=list)
    probes: list[dict[str, Any]] = field(default_factory=list)


def follow_stroke(context: RobotContext, max_travel_m: float = 0.45,
                  timeout_s: float = 40.0, stop_on_fall: bool = True) -> StrokeResult:
    """Follow for one stroke with the context's ``follow`` skill, logging every new frame.

    The moving gripper must already hold the cable. The skill steps at the run's control rate
    on the backend clock until the workspace bound, the about-to-fall check (when
    ``stop_on_fall``), the cable lost, or ``timeout_s``; the arm is stopped at the end.

    Args:
        context: the robot, with its ``follow`` skill set up (e.g. its pose controller,
            :meth:`~cabletree.skills.follow.FollowSkill.use_controller`).
        max_travel_m: the workspace bound, along +x from the fixed gripper.
        timeout_s: bound on the stroke's backend-clock time.
        stop_on_fall: end the stroke when the cable is about to fall.

    Returns:
        The stroke's log.
    """
    backend = context.backend
    if backend is None:
        raise ValueError("follow_stroke needs a context with a backend")
    follow: FollowSkill = context.skill("follow")
    reader: TactileReader = context.skill("tactile.moving")
    clock, arm, gripper = backend.clock, backend.arm, backend.moving_gripper
    probes = tuple(backend.probes())
    out = StrokeResult()
    follow.start(max_travel_m=max_travel_m)
    follow.fall.reset()
    t0, x0 = clock.now(), arm.tcp_pose().x
    last_seq = reader.latest_seq
    phi_sum, phi_n = 0.0, 0
    rate = Rate(clock, context.config.control_rate_hz)
    try:
        while True:
            status = follow.step()
            if reader.latest_seq is not None and reader.latest_seq != last_seq:
                last_seq = reader.latest_seq
                if out.stamp_s:
                    out.phi.append(phi_sum / phi_n if phi_n else math.nan)
                phi_sum, phi_n = 0.0, 0
                est = follow.estimate if follow.estimate is not None else reader.latest
                frame = reader.latest_frame
                out.stamp_s.append(frame.stamp_s if frame is not None else clock.now())
                out.state.append([float(v) for v in follow.state])
                out.valid.append(bool(est.valid and abs(est.y) <= MAX_PLAUSIBLE_Y_M
                                      and est.quality >= GOOD_QUALITY))
                out.friction_d.append(est.friction_d)
                out.quality.append(est.quality if est.valid else 0.0)
                out.width_m.append(gripper.width())
                record: dict[str, Any] = {}
                for probe in probes:
                    record.update(probe.tick_record())
                out.probes.append(record)
                if stop_on_fall and follow.about_to_fall():
                    out.reason = f"about to fall: {follow.fall.reason}"
                    break
            sent = arm.commanded_twist
            if out.stamp_s and math.hypot(sent[0], sent[1]) > 1e-9:
                phi_sum += phi_from_velocity(sent[0], sent[1], follow.state[2])
                phi_n += 1
            out.travel_m = arm.tcp_pose().x - x0
            if status != SkillStatus.RUNNING:
                out.reason = f"lost: {follow.message}"
                break
            if follow.at_bound:
                out.reason = "travel"
                break
            if clock.now() - t0 >= timeout_s:
                out.reason = "timeout"
                break
            rate.sleep()
    finally:
        follow.stop()
        arm.stop()
    if len(out.phi) < len(out.stamp_s):
        out.phi.append(phi_sum / phi_n if phi_n else math.nan)
    out.duration_s = clock.now() - t0
    return out


def collect(cable: str, settings: CollectSettings, command: str = "",
            progress: Callable[[str], None] | None = None,
            backend_factory: Callable[[Any, int], Any] | None = None,
            perception_factory: Callable[[Any], Any] | None = None) -> dict[str, Any]:
    """Run the P + noise controller over seeded initial configurations.

    Per trajectory: reset the backend, reset perception and the grip controller, follow one
    stroke (:func:`follow_stroke`) and log the perception estimates and the inputs sent as the
    model's data; the backend's probes (the simulator's truth) are logged beside them.
    OpenCV runs with :data:`~cabletree.perception.threads.OPENCV_THREADS` threads meanwhile,
    as a tree run does.

    Args:
        cable: preset name or cable file.
        settings: what to collect.
        command: the command line to record.
        progress: called with one line per trajectory.
        backend_factory: ``(cable spec, seed) -> backend`` (``cabletree collect`` gives the
            simulator's ``SimBackend``); required.
        perception_factory: ``backend -> object with estimate(frame) and reset()`` (default:
            the moving sensor's :class:`~cabletree.perception.pipeline.TactilePipeline`,
            calibrated by :func:`cabletree.skills.tactile.calibration_for`).

    Returns:
        The arrays and scalars of the data file (:mod:`cabletree.control.identification`).

    Raises:
        ValueError: no ``backend_factory``.
    """
    from cabletree.cables import load_cable

    if backend_factory is None:
        raise ValueError("collect needs a backend_factory, (cable spec, seed) -> backend")

    spec = load_cable(cable)
    rows: dict[str, list] = {k: [] for k in ("state", "phi", "valid", "trajectory", "stamp_s",
                                             "friction_d", "quality", "width_m", "truth")}
    seeds: list[int] = []
    reasons: list[str] = []
    travels: list[float] = []
    n_valid = 0
    with (opencv_thread_count(OPENCV_THREADS),
          backend_factory(spec, settings.seed * 1000) as backend):
        sensor = backend.sensors["moving"]
        if perception_factory is None:
            from cabletree.perception.pipeline import TactilePipeline
            from cabletree.skills.tactile import calibration_for

            pipeline = TactilePipeline(calibration_for(
                sensor, settings.calibration_presses, settings.seed))
        else:
            pipeline = perception_factory(backend)
        for i in range(settings.max_trajectories):
            if n_valid >= settings.samples:
                break
            traj_seed = settings.seed * 1000 + i
            backend.reset(traj_seed)
            pipeline.reset()
            context = RobotContext(backend, RunConfig(
                cable=spec, controller="p", speed_m_s=settings.speed_m_s, seed=traj_seed))
            context.add_skill("tactile.moving", TactileReader(sensor, pipeline=pipeline))
            follow: FollowSkill = context.skill("follow")
            follow.use_controller(PController(
                settings.kp_v_per_s, settings.noise_m_s, seed=traj_seed,
                noise_hold_calls=settings.noise_hold_calls), "p")
            res = follow_stroke(context, settings.max_travel_m, settings.timeout_s)
            line = (f"trajectory {i} (seed {traj_seed}): {len(res.state)} frames, "
                    f"travel {res.travel_m:.3f} m, ended by {res.reason}")
            if len(res.state) < settings.min_frames:
                if progress:
                    progress(line + " (too short, dropped)")
                continue
            valid = mark_gaps(np.array(res.valid, bool), np.array(res.stamp_s),
                              np.array(res.phi))
            keep = len(valid)
            remaining = settings.samples - n_valid
            if int(valid.sum()) > remaining:  # stop exactly at the requested count
                keep = int(np.searchsorted(np.cumsum(valid), remaining)) + 1
            n_valid += int(valid[:keep].sum())
            truth = [[r["truth"]["y"], r["truth"]["theta"], r["truth"]["alpha"]]
                     for r in res.probes if "truth" in r]
            for key, values in (("state", res.state), ("phi", res.phi), ("valid", valid),
                                ("stamp_s", res.stamp_s), ("friction_d", res.friction_d),
                                ("quality", res.quality), ("width_m", res.width_m),
                                ("truth", truth if len(truth) == len(res.state) else [])):
                rows[key].extend(list(values)[:keep])
            rows["trajectory"].extend([len(seeds)] * keep)
            seeds.append(traj_seed)
            reasons.append(res.reason)
            travels.append(res.travel_m)
            if progress:
                progress(line)
    stamps = np.array(rows["stamp_s"])
    traj = np.array(rows["trajectory"], dtype=np.int64)
    same = np.diff(traj) == 0
    dt = float(np.median(np.diff(stamps)[same])) if np.any(same) else 1.0 / 30.0
    data: dict[str, Any] = {
        "state": np.array(rows["state"], float).reshape(-1, 3),
        "phi": np.array(rows["phi"], float),
        "valid": np.array(rows["valid"], bool),
        "trajectory": traj,
        "stamp_s": stamps,
        "friction_d": np.array(rows["friction_d"], float),
        "quality": np.array(rows["quality"], float),
        "width_m": np.array(rows["width_m"], float),
        "trajectory_seeds": np.array(seeds, dtype=np.int64),
        "end_reasons": np.array(reasons, dtype=str),
        "travel_m": np.array(travels, float),
        "dt_s": dt,
        "speed_m_s": settings.speed_m_s,
        "kp_v_per_s": settings.kp_v_per_s,
        "noise_m_s": settings.noise_m_s,
        "seed": settings.seed,
        "cable": spec.name,
        "command": command,
        "n_valid": n_valid,
    }
    if len(rows["truth"]) == len(rows["state"]):
        data["truth_state"] = np.array(rows["truth"], float).reshape(-1, 3)
    return data
