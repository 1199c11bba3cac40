"""``cabletree fit`` (and ``cabletree collect``): learning the cable model (DESIGN §8, §10).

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
import shlex
from pathlib import Path
from typing import Any

import numpy as np

from cabletree.control.model import (
    DEFAULT_Q,
    DEFAULT_R,
    STATE_NAMES,
    CableModel,
    design_lqr,
    fit_linear_model,
)
from cabletree.errors import ConfigError, Location

__all__ = ["add_parser", "fit_data_file", "read_data_file"]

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
