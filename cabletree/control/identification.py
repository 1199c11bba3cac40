"""Identifying the cable model: the data file of ``cabletree collect``, and the fit.

``fit_data_file`` reads a data file, fits ``x_dot = A x + B u`` by least squares (80/20 split
by trajectory; :func:`~cabletree.control.model.fit_linear_model`), designs the LQR gain with
Q = diag(1, 1, 0.1), R = 0.1 (python-control) and returns a model that records A, B, K, Q, R,
dt, the cable, the split, the validation metrics and the command lines that made it.

Data file (``.npz``) arrays: ``state`` (N, 3) estimated ``[y, theta, alpha]``; ``phi`` (N,)
the input held over each sample period; ``trajectory`` (N,) int; ``valid`` (N,) bool;
``dt_s``, ``speed_m_s``, ``seed`` scalars; ``cable`` and ``command`` strings. Fitting reads
only these; a ``truth_state`` array (the simulator's, stored beside the estimates by
``collect``) gives the diagnostic ``r2_truth`` and never enters the model.
"""

from __future__ import annotations

import hashlib
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from cabletree.control.model import (
    DEFAULT_Q,
    DEFAULT_R,
    CableModel,
    cross_validate,
    design_lqr,
    fit_linear_model,
)
from cabletree.errors import ConfigError, Location

__all__ = ["fit_data_file", "mark_gaps", "read_data_file"]


def mark_gaps(valid: np.ndarray, stamps: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """The samples fit to use: valid ones, except those right after a lost frame and those
    without a measured input.

    Args:
        valid: per-frame validity.
        stamps: frame time stamps, seconds.
        phi: the input held over each sample period (NaN: none measured).
    """
    out = valid & np.isfinite(phi)
    if len(stamps) > 2:
        d = np.diff(stamps)
        period = float(np.median(d))
        out[1:] &= d < 1.5 * period
    return out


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
