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
import json
import math
import shlex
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
    design_lqr,
    fit_linear_model,
)
from cabletree.control.pose import PoseController, alpha_from_measurements, phi_from_velocity
from cabletree.errors import ConfigError, Location
from cabletree.types import CableEstimate, Pose, TactileFrame

__all__ = ["StrokeResult", "StrokeSettings", "add_parser", "fit_data_file", "follow_stroke",
           "read_data_file"]

DEFAULT_FIXED_GRIPPER = Pose(0.0, 0.0, 0.30)
"""docs/frames.md's fixed-gripper pose, used when a backend has no calibrated landmark."""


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
                state = np.array([last.y, last.theta,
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
    try:
        with np.load(path, allow_pickle=False) as npz:
            data = {k: npz[k] for k in npz.files}
    except FileNotFoundError:
        raise ConfigError("data file not found", Location(src)) from None
    except (OSError, ValueError) as exc:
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
                  window: int = 9, command: str = "") -> tuple[CableModel, dict[str, Any]]:
    """Fit a model to a data file and design its LQR gain.

    Args:
        data_path: the ``.npz`` file from ``collect``.
        split: ``"trajectory"`` or ``"block"`` (see :func:`fit_linear_model`).
        seed: seed of the trajectory split.
        window: Savitzky-Golay window, samples.
        command: the command line to record in the model.

    Returns:
        ``(model, report)``: the model and the JSON-able metrics.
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
    metadata = {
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
                       cable=data["cable"] or "unknown", metadata=metadata)
    return model, report


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register ``fit`` (and ``collect`` once the simulator side is in place)."""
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
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_run_fit)


def _run_fit(args: argparse.Namespace) -> int:
    command = shlex.join(["cabletree", "fit", args.data, "--out", args.out, "--split",
                          args.split, "--seed", str(args.seed), "--window", str(args.window)])
    model, report = fit_data_file(args.data, split=args.split, seed=args.seed,
                                  window=args.window, command=command)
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
    print("K = " + np.array2string(model.K[0], precision=4) +
          f"; closed-loop max Re(eig) = {report['closed_loop_eigenvalues_real_max']:.3f} 1/s"
          + (" (stable)" if model.is_stable() else " (NOT stable)"))
    print(f"wrote {args.out}")
    return 0
