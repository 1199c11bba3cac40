"""``cabletree fit`` and ``cabletree collect``: learning the cable model.

``collect`` runs :func:`cabletree.skills.collect.collect` in the simulator and writes its data
file; ``fit`` runs :func:`cabletree.control.identification.fit_data_file` on one and writes the
model file.
"""

from __future__ import annotations

import argparse
import io
import json
import math
import shlex
import sys
from pathlib import Path
from typing import Any

import numpy as np

from cabletree.control.identification import fit_data_file
from cabletree.control.model import STATE_NAMES
from cabletree.errors import ConfigError, Location
from cabletree.runlog import atomic_write_bytes, check_writable
from cabletree.skills.collect import CollectSettings, collect

__all__ = ["add_parser"]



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


def _sim_backend(spec: Any, seed: int) -> Any:
    from cabletree.backends.pybullet.backend import SimBackend

    return SimBackend(spec, seed=seed)


def _run_collect(args: argparse.Namespace) -> int:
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
    data = collect(args.cable, settings, command, progress, backend_factory=_sim_backend)
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **data)
    try:
        atomic_write_bytes(out, buffer.getvalue())
    except OSError as exc:
        raise ConfigError(f"cannot write the data: {exc.strerror}", Location(str(out))) from None
    v = data["valid"]
    truth = data.get("truth_state")
    err = data["state"][v] - truth[v] if truth is not None else np.zeros((0, 3))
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
