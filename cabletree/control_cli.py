"""``cabletree fit`` and ``cabletree collect``: learning the cable model (DESIGN §8, §10).

This module also holds :func:`follow_stroke`, the plain-Python following loop (grip and pose
control on perception estimates, one workspace stroke) that ``collect`` runs: the pure
controllers in :mod:`cabletree.control` must not import a backend, so the loop lives here.

``fit DATA.npz --out MODEL.json`` reads a data file written by ``collect``, fits
``x_dot = A x + B u`` by least squares (80/20 split by trajectory), designs the LQR gain with
Q = diag(1, 1, 0.1), R = 0.1 (python-control) and writes a model file that records A, B, K,
Q, R, dt, the cable, the split, the validation metrics and the command lines that made it.

Data file (``.npz``) arrays: ``state`` (N, 3) estimated ``[y, theta, alpha]``; ``phi`` (N,)
the input held over each sample period; ``trajectory`` (N,) int; ``valid`` (N,) bool;
``dt_s``, ``speed_m_s``, ``seed`` scalars; ``cable`` and ``command`` strings. Fitting reads
only these (never a ground-truth array a data file may carry for diagnostics).
"""

from __future__ import annotations

import argparse
import hashlib
import io
import json
import math
import shlex
import zipfile
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from cabletree.backends.base import Backend, Rate
from cabletree.control.conditions import FallCheck
from cabletree.control.grip import GripController
from cabletree.control.model import (
    DEFAULT_Q,
    DEFAULT_R,
    STATE_NAMES,
    CableModel,
    cross_validate,
    design_lqr,
    fit_linear_model,
)
from cabletree.control.pose import (
    PoseController,
    alpha_from_measurements,
    cable_theta,
    phi_from_velocity,
)
from cabletree.errors import ConfigError, Location
from cabletree.runlog import atomic_write_bytes, check_writable
from cabletree.skills.follow import DEFAULT_FIXED_GRIPPER
from cabletree.types import CableEstimate, Pose, TactileFrame

__all__ = ["CollectSettings", "StrokeResult", "StrokeSettings", "add_parser",
           "collect", "fit_data_file", "follow_stroke",
           "read_data_file"]



# ----------------------------------------------------------------------------- following


@dataclass(frozen=True)
class StrokeSettings:
    """How one following stroke runs.

    Args:
        speed_m_s: following speed.
        arm_rate_hz: pose control (TCP velocity command) rate; the paper: 125 Hz.
        grip_rate_hz: grip control rate; the paper: 60 Hz.
        max_travel_m: the stroke ends when the TCP has moved this far along +x.
        timeout_s: the stroke ends after this much backend-clock time.
        command_hold_s: duration of each TCP velocity command (like ``speedL``'s time).
        stop_on_fall: end the stroke when the about-to-fall check fires.
    """

    speed_m_s: float = 0.025
    arm_rate_hz: float = 125.0
    grip_rate_hz: float = 60.0
    max_travel_m: float = 0.45
    timeout_s: float = 40.0
    command_hold_s: float = 0.05
    stop_on_fall: bool = True


@dataclass
class StrokeResult:
    """What one stroke did, one row per new tactile frame of the moving sensor.

    Attributes:
        reason: why it ended: ``"travel"``, ``"about to fall: ..."`` or ``"timeout"``.
        travel_m: TCP travel along +x.
        duration_s: backend-clock time.
        stamp_s: frame time stamps.
        state: estimated ``[y, theta, alpha]`` at each frame (the last valid one is held
            across invalid frames).
        valid: whether the frame gave a valid estimate with a good imprint.
        phi: mean pulling direction (relative to alpha) actually sent from this frame to the
            next, radians.
        friction_d: D at each frame, metres.
        quality: S at each frame.
        width_m: the moving gripper's opening at each frame.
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


def follow_stroke(
    backend: Backend,
    estimate: Callable[[TactileFrame], CableEstimate],
    pose: PoseController,
    grip: GripController,
    settings: StrokeSettings | None = None,
    fall: FallCheck | None = None,
    fixed_gripper: Pose | None = None,
) -> StrokeResult:
    """Slide along the cable for one stroke: grip and pose control on perception only.

    Per arm cycle: a new moving-sensor frame is turned into an estimate; alpha comes from the
    TCP pose, the measured y and the fixed gripper's calibrated pose; the pose controller's
    twist is sent; every grip period the grip controller's opening velocity is integrated
    into the finger width target. The moving gripper must already hold the cable. An
    estimate whose y lies off the pad is treated as invalid; while estimates are invalid the
    last valid state is held and the grip controller sees quality 0.

    Args:
        backend: the robot.
        estimate: the moving sensor's perception (e.g. ``TactilePipeline.estimate``).
        pose: the pose controller.
        grip: the grip controller (reset by the caller at each new grasp).
        settings: rates, speed and limits.
        fall: the about-to-fall check (reset here); None never stops early.
        fixed_gripper: calibrated fixed-gripper pose (default: the backend's
            ``"fixed_gripper"`` landmark, else docs/frames.md's).

    Returns:
        The stroke's log.
    """
    cfg = settings or StrokeSettings()
    fixed = fixed_gripper or backend.landmarks().get("fixed_gripper", DEFAULT_FIXED_GRIPPER)
    clock, arm, gripper = backend.clock, backend.arm, backend.moving_gripper
    sensor = backend.sensors["moving"]
    half_pad_m = sensor.geometry.size_m[1] / 2.0
    out = StrokeResult()
    if fall is not None:
        fall.reset()
    t0 = clock.now()
    x0 = arm.tcp_pose().x
    limits = gripper.limits
    width_target = gripper.last_target_m if gripper.last_target_m is not None \
        else gripper.width()
    grip_period = 1.0 / cfg.grip_rate_hz
    next_grip = t0
    state = np.zeros(3)
    last = CableEstimate()
    last_seq: int | None = None
    phi_sum, phi_n = 0.0, 0
    rate = Rate(clock, cfg.arm_rate_hz)
    while True:
        now = clock.now()
        frame = sensor.read()
        tcp = arm.tcp_pose()
        if frame.seq >= 0 and frame.seq != last_seq:
            if out.stamp_s:
                out.phi.append(phi_sum / phi_n if phi_n else math.nan)
            phi_sum, phi_n = 0.0, 0
            last_seq = frame.seq
            last = estimate(frame)
            if last.valid and not abs(last.y) <= half_pad_m:
                # A cable centre off the pad is a perception failure, not a measurement.
                last = replace(last, valid=False)
            good = bool(last.valid and last.quality >= 0.5)
            if last.valid:
                state = np.array([last.y, cable_theta(tcp, last.theta, fixed),
                                  alpha_from_measurements(tcp, last.y, fixed)])
            out.stamp_s.append(frame.stamp_s)
            out.state.append(state.tolist())
            out.valid.append(good)
            out.friction_d.append(last.friction_d)
            out.quality.append(last.quality if last.valid else 0.0)
            out.width_m.append(gripper.width())
            if fall is not None and fall.update(last) and cfg.stop_on_fall:
                out.reason = f"about to fall: {fall.reason}"
                break
        if now >= next_grip:
            d, s = (last.friction_d, last.quality) if last.valid else (0.0, 0.0)
            width_target += grip.update(d, s) * grip_period
            width_target = min(max(width_target, limits.min_width_m), limits.max_width_m)
            gripper.command_width(width_target)
            next_grip += grip_period * max(1, math.ceil((now - next_grip) / grip_period + 1e-9))
        sent = arm.set_tcp_velocity(pose.command(state, cfg.speed_m_s), cfg.command_hold_s)
        if out.stamp_s and math.hypot(sent[0], sent[1]) > 1e-9:
            phi_sum += phi_from_velocity(sent[0], sent[1], state[2])
            phi_n += 1
        out.travel_m = tcp.x - x0
        if out.travel_m >= cfg.max_travel_m:
            out.reason = "travel"
            break
        if now - t0 >= cfg.timeout_s:
            out.reason = "timeout"
            break
        rate.sleep()
    if len(out.phi) < len(out.stamp_s):
        out.phi.append(phi_sum / phi_n if phi_n else math.nan)
    arm.stop()
    out.duration_s = clock.now() - t0
    return out


# ----------------------------------------------------------------------------- collect


@dataclass(frozen=True)
class CollectSettings:
    """Data collection with the P + noise controller (DESIGN §8).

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


def collect(cable: str, settings: CollectSettings, command: str = "",
            progress: Callable[[str], None] | None = None,
            backend_factory: Callable[[Any, int], Any] | None = None,
            perception_factory: Callable[[Any], Any] | None = None) -> dict[str, Any]:
    """Run the P + noise controller in the sim over seeded initial configurations.

    Per trajectory: reset the sim, reset perception and the controllers, run one following
    stroke (:func:`follow_stroke`) until the workspace bound, the about-to-fall check or the
    time limit, and log the perception estimates, never the truth, as the model's data. The
    simulator's true state at each frame is stored beside them (``truth_state``) for judging
    perception, and for ``fit``'s diagnostic ``r2_truth`` (the same fit on the truth); the
    fitted model never reads it. OpenCV runs with :data:`cabletree.runner.OPENCV_THREADS`
    threads meanwhile, as a tree run does (its count is restored afterwards).

    Args:
        cable: preset name or cable file.
        settings: what to collect.
        command: the command line to record.
        progress: called with one line per trajectory.
        backend_factory: ``(cable spec, seed) -> backend`` with ground truth (default: the
            PyBullet ``SimBackend``); for tests.
        perception_factory: ``backend -> object with estimate(frame) and reset()`` (default:
            a :class:`TactilePipeline` calibrated by
            :func:`cabletree.skills.tactile.calibration_for`).

    Returns:
        The arrays and scalars of the data file (see the module docstring).
    """
    from cabletree.cables import load_cable
    from cabletree.control.grip import GripConfig
    from cabletree.control.pose import PController
    from cabletree.runner import OPENCV_THREADS, opencv_thread_count

    if backend_factory is None:
        from cabletree.backends.pybullet.backend import SimBackend

        def backend_factory(spec: Any, seed: int) -> Any:
            return SimBackend(spec, seed=seed)

    if perception_factory is None:
        from cabletree.perception.pipeline import TactilePipeline

        def perception_factory(backend: Any) -> Any:
            from cabletree.skills.tactile import calibration_for

            return TactilePipeline(calibration_for(
                backend.sensors["moving"], settings.calibration_presses, settings.seed))

    spec = load_cable(cable)
    rows: dict[str, list] = {k: [] for k in ("state", "phi", "valid", "trajectory", "stamp_s",
                                             "friction_d", "quality", "width_m", "truth")}
    seeds: list[int] = []
    reasons: list[str] = []
    travels: list[float] = []
    n_valid = 0
    stroke = StrokeSettings(speed_m_s=settings.speed_m_s)
    with (opencv_thread_count(OPENCV_THREADS),
          backend_factory(spec, settings.seed * 1000) as backend):
        pipeline = perception_factory(backend)
        grip = GripController(GripConfig())
        fall = FallCheck()
        for i in range(settings.max_trajectories):
            if n_valid >= settings.samples:
                break
            traj_seed = settings.seed * 1000 + i
            backend.reset(traj_seed)
            pipeline.reset()
            grip.reset()
            truth: list[list[float]] = []

            def estimate(frame: TactileFrame, _truth: list = truth) -> CableEstimate:
                st = backend.truth.cable_state()
                _truth.append([st.y, st.theta, st.alpha])
                return pipeline.estimate(frame)

            res = follow_stroke(backend, estimate, PController(
                settings.kp_v_per_s, settings.noise_m_s, seed=traj_seed,
                noise_hold_calls=settings.noise_hold_calls), grip, stroke, fall)
            line = (f"trajectory {i} (seed {traj_seed}): {len(res.state)} frames, "
                    f"travel {res.travel_m:.3f} m, ended by {res.reason}")
            if len(res.state) < settings.min_frames:
                if progress:
                    progress(line + " (too short, dropped)")
                continue
            valid = _mark_gaps(np.array(res.valid, bool), np.array(res.stamp_s),
                               np.array(res.phi))
            keep = len(valid)
            remaining = settings.samples - n_valid
            if int(valid.sum()) > remaining:  # stop exactly at the requested count
                keep = int(np.searchsorted(np.cumsum(valid), remaining)) + 1
            n_valid += int(valid[:keep].sum())
            for key, values in (("state", res.state), ("phi", res.phi), ("valid", valid),
                                ("stamp_s", res.stamp_s), ("friction_d", res.friction_d),
                                ("quality", res.quality), ("width_m", res.width_m),
                                ("truth", truth)):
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
    return {
        "state": np.array(rows["state"], float).reshape(-1, 3),
        "phi": np.array(rows["phi"], float),
        "valid": np.array(rows["valid"], bool),
        "trajectory": traj,
        "stamp_s": stamps,
        "friction_d": np.array(rows["friction_d"], float),
        "quality": np.array(rows["quality"], float),
        "width_m": np.array(rows["width_m"], float),
        "truth_state": np.array(rows["truth"], float).reshape(-1, 3),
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


def _mark_gaps(valid: np.ndarray, stamps: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """Invalidate samples after a lost frame and samples without a measured input."""
    out = valid & np.isfinite(phi)
    if len(stamps) > 2:
        d = np.diff(stamps)
        period = float(np.median(d))
        out[1:] &= d < 1.5 * period
    return out


# ----------------------------------------------------------------------------- fit

_REQUIRED = ("state", "phi", "trajectory", "dt_s")


def read_data_file(path: str | Path) -> dict[str, Any]:
    """Load a collect data file and check its arrays.

    Args:
        path: the ``.npz`` file.

    Returns:
        The arrays and scalars by name (strings decoded).

    Raises:
        ConfigError: missing, unreadable, or missing/misshapen arrays (named).
    """
    src = str(path)
    if not Path(path).exists():
        raise ConfigError("data file not found", Location(src))
    if Path(path).is_dir():
        raise ConfigError("is a directory, expected a .npz data file", Location(src))
    try:
        if not zipfile.is_zipfile(path):
            # np.load would read a .npy array, or take any other file for a pickle
            raise ConfigError("not an .npz archive (write one with 'cabletree collect')",
                              Location(src))
        with np.load(path, allow_pickle=False) as npz:
            data = {k: npz[k] for k in npz.files}
    except FileNotFoundError:
        raise ConfigError("data file not found", Location(src)) from None
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise ConfigError(f"not a readable .npz data file: {exc}", Location(src)) from None
    for key in _REQUIRED:
        if key not in data:
            raise ConfigError("missing array", Location(src), key)
    n = len(data["state"])
    if data["state"].shape != (n, 3):
        raise ConfigError(f"expected shape (N, 3), got {data['state'].shape}", Location(src),
                          "state")
    for key in ("phi", "trajectory", "valid"):
        if key in data and data[key].shape != (n,):
            raise ConfigError(f"expected shape ({n},), got {data[key].shape}", Location(src),
                              key)
    out: dict[str, Any] = dict(data)
    for key in ("cable", "command"):
        out[key] = str(data[key]) if key in data else ""
    out["dt_s"] = float(data["dt_s"])
    return out


def fit_data_file(data_path: str | Path, *, split: str = "trajectory", seed: int = 0,
                  window: int = 9, command: str = "",
                  theta_lowpass_s: float = 0.0) -> tuple[CableModel, dict[str, Any]]:
    """Fit a model to a data file and design its LQR gain.

    Args:
        data_path: the ``.npz`` file from ``collect``.
        split: ``"trajectory"`` or ``"block"`` (see :func:`fit_linear_model`).
        seed: seed of the trajectory split.
        window: Savitzky-Golay window, samples.
        command: the command line to record in the model.
        theta_lowpass_s: the low-pass time constant the LQR follower is to put on theta's
            estimate (:attr:`CableModel.theta_lowpass_s`; recorded, not used by the fit).

    Returns:
        ``(model, report)``: the model and the JSON-able metrics. With a ``truth_state``
        array in the file (sim data), ``report["r2_truth"]`` is the validation R^2 of the
        same fit on the true state: a diagnostic of the linear model's own limit; the model
        is always fitted on the estimates.
    """
    data = read_data_file(data_path)
    valid = data.get("valid")
    fit = fit_linear_model(data["state"], data["phi"], data["trajectory"], data["dt_s"],
                           valid=valid, split=split, seed=seed, window=window)
    Q, R = np.diag(DEFAULT_Q), np.array([[DEFAULT_R]])
    K, eig = design_lqr(fit.A, fit.B, Q, R)
    digest = hashlib.sha256(Path(data_path).read_bytes()).hexdigest()
    commands = [c for c in (data["command"], command) if c]
    report: dict[str, Any] = {
        "r2": fit.r2,
        "r2_raw_difference": fit.r2_raw,
        "r2_train": fit.r2_train,
        "rmse_per_s": fit.rmse,
        "closed_loop_eigenvalues_real_max": float(np.max(eig.real)),
        "closed_loop_eigenvalues": [[float(e.real), float(e.imag)] for e in eig],
        "open_loop_eigenvalues_real_max": float(np.max(np.linalg.eigvals(fit.A).real)),
        "K": K.tolist(),
        "n_train": fit.n_train,
        "n_val": fit.n_val,
        "train_trajectories": fit.train_trajectories,
        "val_trajectories": fit.val_trajectories,
        "split": fit.split,
        "derivative": fit.derivative,
    }
    if "truth_state" in data and data["truth_state"].shape == data["state"].shape:
        # A diagnostic, never the model: the same fit on the simulator's true state tells a
        # perception limit (R^2 higher on the truth) from one of the linear model itself.
        truth = fit_linear_model(data["truth_state"], data["phi"], data["trajectory"],
                                 data["dt_s"], valid=valid, split=split, seed=seed,
                                 window=window)
        report["r2_truth"] = truth.r2
    if split == "trajectory" and len(np.unique(data["trajectory"])) >= 3:
        # A check on the one 80/20 split above: every trajectory validated once.
        cv = cross_validate(data["state"], data["phi"], data["trajectory"], data["dt_s"],
                            valid=valid, folds=5, seed=seed, window=window)
        report["r2_cv_mean"] = cv["r2_mean"]
        report["r2_cv_min"] = cv["r2_min"]
        report["cv_folds"] = cv["folds"]
    from cabletree import __version__

    metadata = {
        "cabletree_version": __version__,
        "commands": commands,
        "data_file": Path(data_path).name,
        "data_sha256": digest,
        "speed_m_s": float(data["speed_m_s"]) if "speed_m_s" in data else None,
        "collect_seed": int(data["seed"]) if "seed" in data else None,
        "validation_fraction": 0.2,
        "r2_what": "validation R^2 of the predicted vs the estimated x_dot per state",
        **{k: v for k, v in report.items() if k != "K"},
    }
    model = CableModel(A=fit.A, B=fit.B, K=K, Q=Q, R=R, dt_s=data["dt_s"],
                       cable=data["cable"] or "unknown", metadata=metadata,
                       theta_lowpass_s=theta_lowpass_s)
    report["theta_lowpass_s"] = theta_lowpass_s
    return model, report


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register ``fit`` and ``collect``."""
    p = subparsers.add_parser(
        "fit", help="fit the linear cable model and its LQR gain to collected data",
        description="Fit x_dot = A x + B u (least squares, 80/20 split by trajectory) to a "
        "data file from 'cabletree collect', design the LQR gain (Q = diag(1, 1, 0.1), "
        "R = 0.1) and write a model file.")
    p.add_argument("data", help="the .npz data file written by 'cabletree collect'")
    p.add_argument("--out", required=True, help="model file to write (.json)")
    p.add_argument("--split", choices=("trajectory", "block"), default="trajectory",
                   help="hold out whole trajectories (default) or the last 20%% of each")
    p.add_argument("--seed", type=int, default=0, help="seed of the trajectory split")
    p.add_argument("--window", type=int, default=9,
                   help="Savitzky-Golay smoothing window, samples (odd, default 9)")
    p.add_argument("--theta-lowpass", type=float, default=0.0, metavar="SECONDS",
                   help="time constant of the low-pass the LQR follower puts on theta's "
                   "estimate, recorded in the model (default 0: none)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_run_fit)

    c = subparsers.add_parser(
        "collect", help="collect model data in the sim with the P + noise controller",
        description="Run the paper's data-collection controller (v_y = Kp_v y + N, N uniform "
        "in [-noise, noise], constant v_x) with the grip controller in the simulator, over "
        "seeded initial cable configurations, logging perception estimates and inputs.")
    c.add_argument("--cable", default="usb_nylon", help="preset name or cable file")
    c.add_argument("--samples", type=int, default=2000, help="valid samples (default 2000)")
    c.add_argument("--seed", type=int, default=0, help="base seed (default 0)")
    c.add_argument("--out", required=True, help="data file to write (.npz)")
    c.add_argument("--speed", type=float, default=0.025, help="x speed, m/s (default 0.025)")
    c.add_argument("--kp-v", type=float, default=2.0, help="P gain on y, 1/s (default 2)")
    c.add_argument("--noise", type=float, default=0.01,
                   help="uniform noise half-width, m/s (default 0.01)")
    c.add_argument("--noise-hold", type=int, default=1, metavar="CYCLES",
                   help="arm cycles (125 Hz) each noise value is held (default 1: a new value "
                   "every cycle; longer holds put the excitation below the 30 Hz tactile rate)")
    c.add_argument("--max-trajectories", type=int, default=40,
                   help="give up after this many trajectories (default 40)")
    c.add_argument("--json", action="store_true", help="print one JSON object")
    c.set_defaults(func=_run_collect)


def _run_collect(args: argparse.Namespace) -> int:
    import sys

    if args.samples < 50:
        raise ConfigError(f"--samples must be >= 50, got {args.samples}")
    if not (math.isfinite(args.speed) and 0 < args.speed <= 0.2):
        raise ConfigError(f"--speed must be in (0, 0.2] m/s, got {args.speed}")
    if not (math.isfinite(args.noise) and args.noise >= 0) or not math.isfinite(args.kp_v):
        raise ConfigError(f"--kp-v must be finite and --noise >= 0, got {args.kp_v}, "
                          f"{args.noise}")
    if args.noise_hold < 1:
        raise ConfigError(f"--noise-hold must be >= 1 cycle, got {args.noise_hold}")
    out = _collect_out_path(args.out)  # checked before the (long) collection, not after
    command = shlex.join(["cabletree", "collect", "--cable", args.cable, "--samples",
                          str(args.samples), "--seed", str(args.seed), "--out", args.out,
                          "--speed", f"{args.speed:g}", "--kp-v", f"{args.kp_v:g}",
                          "--noise", f"{args.noise:g}"]
                         + (["--noise-hold", str(args.noise_hold)] if args.noise_hold != 1
                            else []))
    settings = CollectSettings(samples=args.samples, seed=args.seed, speed_m_s=args.speed,
                               kp_v_per_s=args.kp_v, noise_m_s=args.noise,
                               noise_hold_calls=args.noise_hold,
                               max_trajectories=args.max_trajectories)
    progress = None if args.json else (lambda line: print(line, file=sys.stderr))
    data = collect(args.cable, settings, command, progress)
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **data)
    try:
        atomic_write_bytes(out, buffer.getvalue())
    except OSError as exc:
        raise ConfigError(f"cannot write the data: {exc.strerror}", Location(str(out))) from None
    v = data["valid"]
    err = data["state"][v] - data["truth_state"][v]
    rms = np.sqrt(np.mean(err ** 2, axis=0)) if len(err) else np.full(3, np.nan)
    report = {
        "out": str(out), "cable": str(data["cable"]), "samples": int(v.sum()),
        "rows": len(v), "trajectories": len(data["trajectory_seeds"]),
        "end_reasons": [str(r) for r in data["end_reasons"]], "dt_s": data["dt_s"],
        "estimate_rms_error": dict(zip(STATE_NAMES, rms.tolist(), strict=True)),
        "complete": bool(v.sum() >= args.samples),
    }
    if args.json:
        print(json.dumps(report))
    else:
        print(f"{report['samples']} valid samples in {report['trajectories']} trajectories "
              f"(dt {data['dt_s'] * 1e3:.1f} ms); perception RMS error vs sim truth: y "
              f"{rms[0] * 1e3:.2f} mm, theta {math.degrees(rms[1]):.1f} deg, alpha "
              f"{math.degrees(rms[2]):.2f} deg")
        print(f"wrote {out}")
    return 0 if report["complete"] else 1


def _collect_out_path(out: str) -> Path:
    """Where ``collect --out`` writes: the name given, with ``.npz`` added when it lacks one
    (as NumPy names it), checked writable (:func:`cabletree.runlog.check_writable`)."""
    return check_writable(Path(out if out.endswith(".npz") else out + ".npz"), "data file")


def _run_fit(args: argparse.Namespace) -> int:
    if not (math.isfinite(args.theta_lowpass) and args.theta_lowpass >= 0):
        raise ConfigError(f"--theta-lowpass must be a number of seconds >= 0, got "
                          f"{args.theta_lowpass}")
    command = shlex.join(["cabletree", "fit", args.data, "--out", args.out, "--split",
                          args.split, "--seed", str(args.seed), "--window", str(args.window)]
                         + (["--theta-lowpass", f"{args.theta_lowpass:g}"]
                            if args.theta_lowpass else []))
    model, report = fit_data_file(args.data, split=args.split, seed=args.seed,
                                  window=args.window, command=command,
                                  theta_lowpass_s=args.theta_lowpass)
    try:
        model.save(args.out)
    except OSError as exc:
        raise ConfigError(f"cannot write the model: {exc.strerror}", Location(args.out)) from None
    report = {"out": args.out, "cable": model.cable, "stable": model.is_stable(), **report}
    if args.json:
        print(json.dumps(report))
        return 0
    print(f"model of '{model.cable}' from {args.data}: {report['n_train']} training / "
          f"{report['n_val']} validation samples (split by {report['split']})")
    print("validation R^2: " + ", ".join(f"{s} {report['r2'][s]:.3f}" for s in STATE_NAMES))
    if "r2_truth" in report:
        print("the same fit on the sim's true state (diagnostic): "
              + ", ".join(f"{s} {report['r2_truth'][s]:.3f}" for s in STATE_NAMES))
    if "r2_cv_mean" in report:
        print(f"{report['cv_folds']}-fold cross-validation by trajectory, mean (min): "
              + ", ".join(f"{s} {report['r2_cv_mean'][s]:.3f} ({report['r2_cv_min'][s]:.3f})"
                          for s in STATE_NAMES))
    print("K = " + np.array2string(model.K[0], precision=4) +
          f"; closed-loop max Re(eig) = {report['closed_loop_eigenvalues_real_max']:.3f} 1/s"
          + (" (stable)" if model.is_stable() else " (NOT stable)"))
    print(f"wrote {args.out}")
    return 0
