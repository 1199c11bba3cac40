"""``cabletree bench perception``: tactile perception against the renderer's ground truth.

The suite calibrates a :class:`~cabletree.perception.pipeline.TactilePipeline` from the
simulated sensor's ball presses, exactly as a user calibrates a real sensor, then renders
contacts it builds itself (benchmarks may use the truth):

- accuracy: for every cable preset, straight and gently curved cables at random offsets
  ``|y|`` up to the pad edge (the imprint's rim reaching the edge at x = 0) and angles up to
  45 degrees, normal loads over the grip range and friction forces over the sliding range
  (up to mu * N). Each condition is a short stream in which the friction builds up from zero
  (as when the gripper starts to pull), so the marker tracker follows the motion; its last frame
  is scored. y and theta are the truth at the pad centre (x = 0), the contact region is where
  the exact cylinder profile indents the gel;
- plug: seeded synthetic sweeps along a headphone cable whose radius steps up to the plug
  housing at a known arc length, with the pose and the load wandering, fed to the plug
  detector; a detection while the housing is not yet on the pad is a false detection;
- speed: the full pipeline (``estimate``) on 240 x 320 frames, one thread, median of many
  frames; wall-clock (``frames_per_s``) and the thread's CPU time (``frames_per_s_cpu``,
  what a core of its own would give when the machine is shared).
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import dataclass

import cv2
import numpy as np

from cabletree.cables import PRESETS
from cabletree.errors import ConfigError
from cabletree.perception.calibration import calibrate
from cabletree.perception.pipeline import TactilePipeline
from cabletree.perception.plug import PlugDetector
from cabletree.types import PadContact, SensorGeometry, TactileFrame

HELP = "tactile perception: pose, contact, friction and plug accuracy vs ground truth, and speed"

GRIP_RANGE_N = (0.5, 3.0)
"""Normal loads the bench covers (the grip controller's working range)."""
MAX_THETA_RAD = math.radians(45.0)
MAX_CURVATURE_PER_M = 3.0
"""Gently curved: bend radius >= 0.33 m, 0.15 mm sagitta over the pad."""


def configure(parser: argparse.ArgumentParser) -> None:
    """Options of the perception suite."""
    parser.add_argument("--conditions", type=int, default=40,
                        help="contact conditions per cable preset (default 40)")
    parser.add_argument("--ramp-frames", type=int, default=6,
                        help="frames over which the friction builds up per condition (default 6)")
    parser.add_argument("--markers", default="7x9", choices=["7x9", "10x14"],
                        help="marker grid rows x columns (default 7x9, GelSight Mini)")
    parser.add_argument("--presses", type=int, default=40,
                        help="ball presses in the calibration (default 40)")
    parser.add_argument("--plug-sweeps", type=int, default=20,
                        help="seeded plug sweeps (default 20)")
    parser.add_argument("--follow-length-m", type=float, default=1.0,
                        help="cable length each plug sweep slides along before the housing "
                             "(default 1.0, a full follow of the headphone cable)")
    parser.add_argument("--sweep-step-mm", type=float, default=1.5,
                        help="arc length per frame in the sweeps (default 1.5: 0.045 m/s at 30 Hz)")
    parser.add_argument("--timing-frames", type=int, default=400,
                        help="frames timed for frames_per_s (default 400)")
    parser.add_argument("--marker-scale", type=int, default=2, choices=[1, 2],
                        help="find markers at full resolution (1) or half (2) (default 2)")
    parser.add_argument("--save-calibration", metavar="FILE",
                        help="also write the calibration to FILE (.npz)")
    parser.add_argument("--sim-follows", type=int, default=0,
                        help="also follow a headphone cable to its plug N times in the "
                             "simulator (LQR, tactile only) and score the plug detector there "
                             "(default 0)")
    parser.add_argument("--sim-follow-length-m", type=float, default=0.35,
                        help="length of that headphone cable (default 0.35: one stroke)")


# ----------------------------------------------------------------------------- geometry


def _arc(y0: float, theta: float, kappa: float, s: np.ndarray) -> np.ndarray:
    """Points of a circular arc through (0, y0) with tangent angle theta there, at arc s."""
    if abs(kappa) < 1e-9:
        return np.stack([s * math.cos(theta), y0 + s * math.sin(theta)], axis=1)
    ang = theta + kappa * s
    x = (np.sin(ang) - math.sin(theta)) / kappa
    y = y0 - (np.cos(ang) - math.cos(theta)) / kappa
    return np.stack([x, y], axis=1)


def _truth_mask(points: np.ndarray, half_width_m: np.ndarray, shape: tuple[int, int],
                step_m: float) -> np.ndarray:
    """Pixels (of an ``h x w`` grid of pitch step_m centred on the pad) within the imprint."""
    h, w = shape
    xs = (np.arange(w) - (w - 1) / 2.0) * step_m
    ys = (np.arange(h) - (h - 1) / 2.0) * step_m
    X, Y = np.meshgrid(xs, ys)
    inside = np.zeros(shape, dtype=bool)
    for i in range(len(points) - 1):
        a = 0.5 * (half_width_m[i] + half_width_m[i + 1])
        if a <= 0:
            continue
        p, q = points[i], points[i + 1]
        e = q - p
        l2 = float(e @ e)
        t = np.clip(((X - p[0]) * e[0] + (Y - p[1]) * e[1]) / max(l2, 1e-18), 0.0, 1.0)
        d2 = (X - p[0] - t * e[0]) ** 2 + (Y - p[1] - t * e[1]) ** 2
        inside |= d2 < a * a
    return inside


def _wrap_half_turn(a: float) -> float:
    return (a + math.pi / 2) % math.pi - math.pi / 2


# ----------------------------------------------------------------------------- suite


@dataclass
class _Scored:
    preset: str
    y_err_m: float
    theta_err_rad: float
    iou: float
    d_m: float
    friction_n: float
    valid: bool


def _parse_grid(text: str) -> tuple[int, int]:
    rows, cols = text.lower().split("x")
    return int(rows), int(cols)


def _accuracy(renderer, pipeline: TactilePipeline, args: argparse.Namespace,
              keep: list[np.ndarray]) -> list[_Scored]:
    g = renderer.geometry
    half_y = g.size_m[1] / 2.0
    s = np.arange(-0.026, 0.02601, 0.5e-3)
    frame_no = 0
    out: list[_Scored] = []
    for p_i, (name, cable) in enumerate(PRESETS.items()):
        r = cable.radius_m
        for k in range(args.conditions):
            rng = np.random.default_rng([args.seed, 0xBE, p_i, k])
            theta = float(rng.uniform(-MAX_THETA_RAD, MAX_THETA_RAD))
            edge = float(rng.uniform(-1.0, 1.0))
            kappa = float(rng.uniform(-MAX_CURVATURE_PER_M, MAX_CURVATURE_PER_M)) \
                if k % 2 else 0.0
            normal = float(rng.uniform(*GRIP_RANGE_N))
            # up to the pad edge: the imprint's rim (at this load) touches the edge at x = 0
            d = renderer.contact_depth_m(PadContact(s[:, None] * [1.0, 0.0], np.full(len(s), r),
                                                    normal, (0.0, 0.0), True))[0]
            y0 = edge * (half_y - math.sqrt(max(2 * r * d - d * d, 0.0)))
            f_mag = float(rng.uniform(0.0, cable.friction * normal))
            f_dir = float(rng.uniform(-math.pi / 6, math.pi / 6)) + (math.pi if k % 4 >= 2
                                                                    else 0.0)
            pts = _arc(y0, theta, kappa, s)
            radius = np.full(len(s), r)
            pipeline.reset()
            est = None
            obs = None
            for j in range(1, args.ramp_frames + 1):
                f = f_mag * j / args.ramp_frames
                contact = PadContact(pts, radius, normal, (f * math.cos(f_dir),
                                                           f * math.sin(f_dir)), True)
                image = renderer.render(contact, frame_index=frame_no)
                frame_no += 1
                obs = pipeline.observe(TactileFrame(image, frame_no / 30.0, frame_no, "moving"))
                est = obs.estimate
            if k < 12:  # frames of every preset for the speed measurement
                keep.append(image)
            depth = renderer.contact_depth_m(contact)
            half_w = np.sqrt(np.maximum(2.0 * radius * depth - depth * depth, 0.0))
            truth = _truth_mask(pts, half_w, obs.mask.shape, pipeline.calibration.step_m)
            union = np.count_nonzero(truth | obs.mask)
            iou = np.count_nonzero(truth & obs.mask) / union if union else 0.0
            out.append(_Scored(name, est.y - y0, _wrap_half_turn(est.theta - theta), iou,
                               est.friction_d, f_mag, est.valid))
    return out


def _radius_profile(s: np.ndarray, s_housing: float, r_cable: float, plug) -> np.ndarray:
    r = np.full(s.shape, r_cable)
    r[s >= s_housing] = plug.housing_diameter_m / 2.0
    r[s >= s_housing + plug.housing_length_m] = plug.diameter_m / 2.0
    return r


def _plug_sweep(renderer, pipeline: TactilePipeline, args: argparse.Namespace, i: int,
                trace: list | None = None) -> float | None:
    """One seeded sweep toward the housing; the arc length (pad centre) where the plug was
    felt, or None. ``trace`` collects ``(arc, estimate, detector baseline)`` per frame."""
    cable = PRESETS["headphone"]
    plug = cable.plug
    s_h = cable.length_m  # the housing starts where the cable ends
    s_end = s_h + plug.housing_length_m + plug.length_m
    step = args.sweep_step_mm * 1e-3
    rng = np.random.default_rng([args.seed, 0x91, i])
    ph = rng.uniform(0, 2 * math.pi, 3)
    lam = rng.uniform(0.08, 0.3, 3)
    y_amp = rng.uniform(0.5e-3, 3e-3)
    th_amp = math.radians(rng.uniform(3.0, 20.0))
    detector = PlugDetector()
    pipeline.reset()
    s_c = max(s_h - args.follow_length_m, 0.0)
    frame_no = (1 << 24) + (i << 16)
    breaks = np.array([s_h, s_h + plug.housing_length_m])
    while s_c <= s_h + 15e-3:
        y = y_amp * math.sin(2 * math.pi * s_c / lam[0] + ph[0])
        th = th_amp * math.sin(2 * math.pi * s_c / lam[1] + ph[1])
        lo, hi = GRIP_RANGE_N
        normal = lo + (hi - lo) * 0.5 * (1 + math.sin(2 * math.pi * s_c / lam[2] + ph[2]))
        top = min(s_c + 0.026, s_end)
        grid = np.arange(s_c - 0.026, top, 0.5e-3)
        arc = np.union1d(grid, np.concatenate([breaks - 1e-6, breaks]))
        arc = arc[(arc >= grid[0]) & (arc <= top)]
        pts = _arc(y, th, 0.0, arc - s_c)
        radius = _radius_profile(arc, s_h, cable.radius_m, plug)
        f = 0.8 * cable.friction * normal
        contact = PadContact(pts, radius, normal, (-f, 0.0), True)
        image = renderer.render(contact, frame_index=frame_no)
        frame_no += 1
        est = pipeline.estimate(TactileFrame(image, frame_no / 30.0, frame_no, "moving"))
        felt = detector.update(est)
        if trace is not None:
            trace.append((s_c, est, detector.baseline_m))
        if felt:
            return s_c
        s_c += step
    return None


def _plug_sweeps(renderer, pipeline: TactilePipeline, args: argparse.Namespace) -> dict:
    cable = PRESETS["headphone"]
    half_x = renderer.geometry.size_m[0] / 2.0
    s_h = cable.length_m
    errors, false_hits, missed, felt = [], 0, 0, []
    for i in range(args.plug_sweeps):
        fired_at = _plug_sweep(renderer, pipeline, args, i)
        felt.append(None if fired_at is None else (fired_at - s_h) * 1e3)
        if fired_at is None:
            missed += 1
        elif fired_at < s_h - half_x:
            false_hits += 1  # the housing was not on the pad yet
        else:
            errors.append(fired_at - s_h)
    err = np.abs(np.asarray(errors)) * 1e3
    return {
        "plug_detect_error_mm": float(err.max()) if err.size else float("nan"),
        "plug_detect_error_mean_mm": float(np.mean(np.asarray(errors) * 1e3))
        if errors else float("nan"),
        "false_plug_detections": int(false_hits),
        "plug_missed": int(missed),
        "plug_sweeps": int(args.plug_sweeps),
        "plug_felt_at_mm": felt,
        "plug_sweeps_synthetic": True,
    }


def _timing(pipeline: TactilePipeline, frames: list[np.ndarray], n: int
            ) -> tuple[list[float], list[float]]:
    """Wall-clock and thread CPU time of ``estimate`` per frame (CPU time is what one core
    dedicated to perception would need; wall time also counts waiting on a shared machine)."""
    pipeline.reset()
    wall, cpu = [], []
    for i in range(n):
        frame = TactileFrame(frames[i % len(frames)], i / 30.0, i, "moving")
        c0 = time.thread_time()
        t0 = time.perf_counter()
        pipeline.estimate(frame)
        wall.append(time.perf_counter() - t0)
        cpu.append(time.thread_time() - c0)
    return wall, cpu


def _r2(x: np.ndarray, y: np.ndarray) -> float:
    if x.size < 3 or np.ptp(x) == 0:
        return float("nan")
    slope, icpt = np.polyfit(x, y, 1)
    res = y - (slope * x + icpt)
    tot = y - y.mean()
    return float(1.0 - (res @ res) / (tot @ tot)) if tot @ tot > 0 else float("nan")


def run(args: argparse.Namespace) -> dict:
    """Run the suite; returns the JSON-able result."""
    from cabletree.backends.pybullet.tactile import GelSightRenderer

    for name in ("conditions", "ramp_frames", "presses", "timing_frames"):
        if getattr(args, name) < 1:
            raise ConfigError(f"--{name.replace('_', '-')} must be >= 1")
    if args.plug_sweeps < 0 or args.follow_length_m < 0 or args.sweep_step_mm <= 0:
        raise ConfigError("--plug-sweeps and --follow-length-m must be >= 0, "
                          "--sweep-step-mm > 0")
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)  # one core, as the control loop would leave it
    try:
        geometry = SensorGeometry()
        renderer = GelSightRenderer(geometry, markers=_parse_grid(args.markers), seed=args.seed)
        presses = renderer.calibration_set(args.presses, radius_m=0.002, seed=args.seed)
        calibration = calibrate(presses, renderer.reference(), geometry)
        if args.save_calibration:
            calibration.save(args.save_calibration)
        pipeline = TactilePipeline(calibration, marker_scale=args.marker_scale)
        keep: list[np.ndarray] = []
        scored = _accuracy(renderer, pipeline, args, keep)
        plug = _plug_sweeps(renderer, pipeline, args) if args.plug_sweeps else {}
        if args.sim_follows:
            plug.update(_sim_follows(args))
        times, cpu_times = _timing(pipeline, keep, args.timing_frames)
    finally:
        cv2.setNumThreads(threads)

    ok = [c for c in scored if c.valid]
    per_preset = {}
    for name in PRESETS:
        cs = [c for c in ok if c.preset == name]
        if cs:
            per_preset[name] = {
                "y_rms_mm": float(np.sqrt(np.mean([c.y_err_m ** 2 for c in cs])) * 1e3),
                "theta_rms_deg": float(np.degrees(np.sqrt(np.mean([c.theta_err_rad ** 2
                                                                   for c in cs])))),
                "contact_iou": float(np.mean([c.iou for c in cs])),
                "friction_r2": _r2(np.array([c.friction_n for c in cs]),
                                   np.array([c.d_m for c in cs])),
            }
    med = float(np.median(times))
    cpu_med = float(np.median(cpu_times))
    return {
        "frames_per_s": 1.0 / med,
        "pipeline_ms_median": med * 1e3,
        "pipeline_ms_p90": float(np.percentile(times, 90)) * 1e3,
        "frames_per_s_cpu": 1.0 / cpu_med if cpu_med > 0 else float("nan"),
        "pipeline_cpu_ms_median": cpu_med * 1e3,
        "y_rms_mm": float(np.sqrt(np.mean([c.y_err_m ** 2 for c in ok])) * 1e3),
        "theta_rms_deg": float(np.degrees(np.sqrt(np.mean([c.theta_err_rad ** 2 for c in ok])))),
        "y_max_abs_mm": float(max(abs(c.y_err_m) for c in ok) * 1e3),
        "theta_max_abs_deg": float(np.degrees(max(abs(c.theta_err_rad) for c in ok))),
        "contact_iou": float(np.mean([c.iou for c in ok])),
        "friction_r2": _r2(np.array([c.friction_n for c in ok]), np.array([c.d_m for c in ok])),
        "invalid_estimates": len(scored) - len(ok),
        "conditions": len(scored),
        **plug,
        "per_preset": per_preset,
        "image_size": [geometry.height_px, geometry.width_px],
        "markers": args.markers,
        "grip_range_n": list(GRIP_RANGE_N),
        "seed": args.seed,
    }


def _sim_follows(args: argparse.Namespace) -> dict:
    """Follow a headphone cable to its plug in the sim; where did the detector fire?

    The robot side is the real one (skills: grasp, then the LQR follower on tactile estimates
    feeding the plug detector); only the scoring reads the simulator's truth: the arc distance
    from the moving pad's centre to the housing's start when the detector fired (error), a
    detection with the housing still more than 5 mm ahead (false), the housing passing 5 mm
    beyond the pad centre unfelt (missed), or the cable lost before the plug (not reached).
    """
    from dataclasses import replace

    from cabletree.backends.base import Rate
    from cabletree.backends.pybullet import SimBackend
    from cabletree.cables import PRESETS
    from cabletree.skills.context import RobotContext, RunConfig, SkillStatus

    base = PRESETS["headphone"]
    if base.plug is None:
        raise RuntimeError("the headphone preset has no plug")
    spec = replace(base, name="headphone_short", length_m=args.sim_follow_length_m)
    errors: list[float] = []
    false = missed = not_reached = 0
    for i in range(args.sim_follows):
        seed = args.seed * 1000 + i
        with SimBackend(spec, seed=seed) as sim:
            ctx = RobotContext(sim, RunConfig(controller="lqr", cable=spec, seed=seed))
            rate = Rate(sim.clock, ctx.config.control_rate_hz)
            grasp = ctx.skill("gripper.moving")
            grasp.start_grasp(300.0)
            while grasp.step() == SkillStatus.RUNNING:
                rate.sleep()
            follow = ctx.skill("follow")
            follow.start(max_travel_m=0.5)
            outcome = "not reached"
            t0 = sim.clock.now()
            while sim.clock.now() - t0 < 2.0 * spec.length_m / ctx.config.speed_m_s:
                status = follow.step()
                ahead = sim.truth.housing_ahead_m()
                if follow.reader.plug.detected:
                    errors.append(ahead)
                    outcome = "false" if ahead > 5e-3 else "felt"
                    break
                if ahead < -5e-3 and sim.truth.held():
                    outcome = "missed"
                    break
                if status != SkillStatus.RUNNING or not sim.truth.held():
                    break
                rate.sleep()
        false += outcome == "false"
        missed += outcome == "missed"
        not_reached += outcome == "not reached"
    felt = [e for e in errors if e <= 5e-3]
    return {
        "sim_follows": args.sim_follows,
        "sim_follow_length_m": args.sim_follow_length_m,
        "sim_plug_felt": len(felt),
        "sim_plug_detect_error_mm": float(max(abs(e) for e in felt) * 1e3) if felt else None,
        "sim_plug_detect_error_mean_mm": float(np.mean(felt) * 1e3) if felt else None,
        "sim_false_plug_detections": false,
        "sim_plug_missed": missed,
        "sim_plug_not_reached": not_reached,
    }


def summarise(result: dict) -> str:
    """Human-readable report."""
    lines = [
        f"perception bench, {result['conditions']} conditions "
        f"({result['invalid_estimates']} without a contact estimate), markers {result['markers']}",
        f"  speed          {result['frames_per_s']:8.0f} frames/s  "
        f"(median {result['pipeline_ms_median']:.2f} ms, p90 {result['pipeline_ms_p90']:.2f} ms, "
        f"one thread; CPU time {result['pipeline_cpu_ms_median']:.2f} ms = "
        f"{result['frames_per_s_cpu']:.0f} frames/s)",
        f"  y              {result['y_rms_mm']:8.3f} mm rms   (max {result['y_max_abs_mm']:.3f})",
        f"  theta          {result['theta_rms_deg']:8.3f} deg rms  "
        f"(max {result['theta_max_abs_deg']:.3f})",
        f"  contact IoU    {result['contact_iou']:8.3f}",
        f"  friction R^2   {result['friction_r2']:8.3f}   (D against the true friction force)",
    ]
    if "plug_sweeps" in result:
        lines.append(
            f"  plug           max error {result['plug_detect_error_mm']:.1f} mm "
            f"(mean {result['plug_detect_error_mean_mm']:+.1f}), false detections "
            f"{result['false_plug_detections']}, missed {result['plug_missed']} over "
            f"{result['plug_sweeps']} synthetic sweeps")
    if result.get("sim_follows"):
        err = result["sim_plug_detect_error_mm"]
        lines.append(
            f"  plug (sim)     felt {result['sim_plug_felt']} of {result['sim_follows']} "
            f"follows of a {result['sim_follow_length_m']:.2f} m headphone cable, max error "
            f"{'-' if err is None else f'{err:.1f}'} mm, false detections "
            f"{result['sim_false_plug_detections']}, missed {result['sim_plug_missed']}, "
            f"cable lost before the plug {result['sim_plug_not_reached']}")
    lines.append("  per preset: y rms mm / theta rms deg / IoU / friction R^2")
    for name, p in result["per_preset"].items():
        lines.append(f"    {name:<18} {p['y_rms_mm']:.3f} / {p['theta_rms_deg']:.2f} / "
                     f"{p['contact_iou']:.3f} / {p['friction_r2']:.3f}")
    return "\n".join(lines)
