"""The learned linear cable-gripper model ``x_dot = A x + B u`` and its LQR gain.

Fitting (:func:`fit_linear_model`): the logged states ``x = [y, theta, alpha]`` and inputs
``u = [phi]`` come in runs of consecutive valid samples at a fixed period ``dt``. Within each
run x_dot is the central difference ``(x[n+1] - x[n-1]) / 2 dt``, aligned with the input
``(phi[n-1] + phi[n]) / 2`` (``phi[n]`` is the input held, or its mean, from sample n to
n + 1). By default (``derivative="savgol"``) the same Savitzky-Golay smoothing filter
(scipy.signal) is then applied to x, u and x_dot alike: a linear time-invariant filter applied
to every signal of a linear ODE keeps the ODE, so ``x_dot_f = A x_f + B u_f`` is still the
model while the noise of perception estimates is damped (raw differences of 30 Hz estimates
are mostly noise). ``derivative="central"`` skips the smoothing. ``[A B]`` is the
least-squares solution over the training samples.

Split: by trajectory (default): whole trajectories, in a seeded random order, go to the
validation set until it holds the share closest to 20 % of the samples, so validation never
sees a neighbour of a training sample. ``split="block"`` instead keeps the last 20 % of every
trajectory for validation (for data with only one or two trajectories). R^2 per state is
``1 - SS_res / SS_tot`` of the predicted against the estimated x_dot on the validation set.

LQR (:func:`design_lqr`): ``control.lqr`` (python-control) on the continuous-time (A, B) with
Q = diag(1, 1, 0.1) and R = 0.1 as in the paper; ``u = -K x``.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cabletree.errors import ConfigError, Location

__all__ = [
    "DEFAULT_Q",
    "DEFAULT_R",
    "STATE_NAMES",
    "CableModel",
    "FitResult",
    "cross_validate",
    "default_model_path",
    "design_lqr",
    "fit_linear_model",
    "load_default_model",
]

STATE_NAMES = ("y", "theta", "alpha")
DEFAULT_Q = (1.0, 1.0, 0.1)
"""Diagonal of the paper's LQR state weight."""
DEFAULT_R = 0.1
"""The paper's LQR input weight."""
FORMAT = "cabletree-cable-model/1"


@dataclass(frozen=True)
class FitResult:
    """A fitted (A, B) and how well it predicts.

    Attributes:
        A: ``(3, 3)`` state matrix, 1/s.
        B: ``(3, 1)`` input matrix.
        r2: validation R^2 of x_dot per state name.
        r2_train: the same on the training samples.
        r2_raw: validation R^2 against unsmoothed central differences (stricter; equal to
            ``r2`` when ``derivative="central"``).
        rmse: validation RMS error of x_dot per state (units of the state per second).
        n_train, n_val: sample counts.
        train_trajectories, val_trajectories: trajectory ids in each set.
        split: ``"trajectory"`` or ``"block"``.
        derivative: how x_dot was estimated.
    """

    A: np.ndarray
    B: np.ndarray
    r2: dict[str, float]
    r2_train: dict[str, float]
    r2_raw: dict[str, float]
    rmse: dict[str, float]
    n_train: int
    n_val: int
    train_trajectories: list[int]
    val_trajectories: list[int]
    split: str
    derivative: str


def _runs(trajectory: np.ndarray, valid: np.ndarray) -> list[np.ndarray]:
    """Index arrays of maximal runs of consecutive valid samples within one trajectory."""
    runs: list[np.ndarray] = []
    start = None
    n = len(trajectory)
    for i in range(n + 1):
        inside = i < n and valid[i] and (start is None or trajectory[i] == trajectory[start])
        if start is not None and not inside:
            runs.append(np.arange(start, i))
            start = None
        if i < n and valid[i] and start is None:
            start = i
    return runs


def _derivatives(x: np.ndarray, u: np.ndarray, idx: np.ndarray, dt_s: float, method: str,
                 window: int) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    from scipy.signal import savgol_filter

    if len(idx) < 3:
        return None
    xs, held = x[idx], u[idx]
    # The central difference at sample n is the mean of x_dot over [t_{n-1}, t_{n+1}], whose
    # input is the mean of phi[n-1] and phi[n] (each held over one period): exact for the
    # linear model up to the curvature of x.
    xd = (xs[2:] - xs[:-2]) / (2.0 * dt_s)
    xc = xs[1:-1]
    uc = 0.5 * (held[1:-1] + held[:-2])
    if method == "central":
        return xc, uc, xd
    if len(xd) < window:
        return None
    # One smoothing filter on every signal keeps the linear relation between them (linear
    # time-invariant filters commute with the difference operator).
    h = window // 2
    smooth = [savgol_filter(v, window, 2, axis=0)[h:-h] for v in (xc, uc, xd)]
    return smooth[0], smooth[1], smooth[2]


def _r2(actual: np.ndarray, predicted: np.ndarray) -> list[float]:
    out = []
    for j in range(actual.shape[1]):
        ss_tot = float(np.sum((actual[:, j] - actual[:, j].mean()) ** 2))
        ss_res = float(np.sum((actual[:, j] - predicted[:, j]) ** 2))
        out.append(1.0 - ss_res / ss_tot if ss_tot > 0 else float("nan"))
    return out


def _usable(x: np.ndarray, u: np.ndarray, valid: np.ndarray | None) -> np.ndarray:
    """Samples that are marked valid and have a finite state and input."""
    ok = np.ones(len(x), bool) if valid is None else np.asarray(valid, bool).reshape(-1)
    return ok & np.all(np.isfinite(x), axis=1) & np.isfinite(u[:, 0])


def _trajectory_counts(traj: np.ndarray, ok: np.ndarray) -> dict[int, int]:
    """Usable samples per trajectory id, for the trajectories that have any."""
    counts = {int(t): int(np.sum(ok & (traj == t))) for t in np.unique(traj)}
    return {t: c for t, c in counts.items() if c > 0}


def _choose_validation(counts: dict[int, int], fraction: float, seed: int) -> list[int]:
    ids = sorted(counts)
    order = [ids[i] for i in np.random.default_rng(seed).permutation(len(ids))]
    total = sum(counts.values())
    best: list[int] = []
    best_gap = math.inf
    taken: list[int] = []
    for tid in order[:-1]:  # keep at least one trajectory for training
        taken.append(tid)
        gap = abs(sum(counts[t] for t in taken) / total - fraction)
        if gap < best_gap:
            best, best_gap = list(taken), gap
    return best


def fit_linear_model(
    state: np.ndarray,
    phi: np.ndarray,
    trajectory: np.ndarray,
    dt_s: float,
    *,
    valid: np.ndarray | None = None,
    split: str = "trajectory",
    val_fraction: float = 0.2,
    seed: int = 0,
    derivative: str = "savgol",
    window: int = 9,
    val_trajectories: list[int] | None = None,
) -> FitResult:
    """Fit ``x_dot = A x + B u`` by least squares (module docstring for the method).

    Args:
        state: ``(N, 3)`` estimated ``[y, theta, alpha]``, sampled every ``dt_s``.
        phi: ``(N,)`` input phi at each sample, radians.
        trajectory: ``(N,)`` integer trajectory id of each sample (samples of one trajectory
            consecutive and in time order).
        dt_s: sample period, seconds.
        valid: ``(N,)`` bool, False for samples without a usable estimate (they split runs).
        split: ``"trajectory"`` or ``"block"``.
        val_fraction: share of samples held out for validation.
        seed: seed of the trajectory shuffle.
        derivative: ``"savgol"`` (central differences, then smoothing) or ``"central"``.
        window: Savitzky-Golay window length, samples (odd).
        val_trajectories: with ``split="trajectory"``, hold out exactly these trajectory ids
            instead of drawing them (used by :func:`cross_validate`).

    Returns:
        The fit and its metrics.

    Raises:
        ConfigError: too little data, or an unknown split/derivative.
    """
    x = np.asarray(state, dtype=float)
    u = np.asarray(phi, dtype=float).reshape(-1, 1)
    traj = np.asarray(trajectory).astype(int).reshape(-1)
    n = len(x)
    if x.shape != (n, 3) or u.shape[0] != n or traj.shape[0] != n:
        raise ConfigError(f"state must be (N, 3) with N phi and trajectory values; got "
                          f"{x.shape}, {u.shape[0]}, {traj.shape[0]}")
    ok = _usable(x, u, valid)
    if split not in ("trajectory", "block"):
        raise ConfigError(f"unknown split '{split}' (trajectory or block)")
    if derivative not in ("savgol", "central"):
        raise ConfigError(f"unknown derivative '{derivative}' (savgol or central)")
    if derivative == "savgol" and (window < 5 or window % 2 == 0):
        raise ConfigError(f"the Savitzky-Golay window must be odd and >= 5, got {window}")
    if not (math.isfinite(dt_s) and dt_s > 0):
        raise ConfigError(f"dt_s must be > 0, got {dt_s}")

    # Assign samples to train / validation before differentiating, so no filter window
    # straddles the two sets.
    is_val = np.zeros(n, bool)
    if split == "trajectory":
        counts = _trajectory_counts(traj, ok)
        if len(counts) < 2:
            raise ConfigError("split by trajectory needs at least 2 trajectories with valid "
                              "samples; use split 'block'")
        if val_trajectories is None:
            val_ids = _choose_validation(counts, val_fraction, seed)
        else:
            val_ids = [int(t) for t in val_trajectories]
            if not set(val_ids) & set(counts) or not set(counts) - set(val_ids):
                raise ConfigError(f"validation trajectories {val_ids} must leave both sets "
                                  f"with valid samples (trajectories {sorted(counts)})")
        is_val = np.isin(traj, val_ids)
    else:
        for t in np.unique(traj):
            members = np.flatnonzero(traj == t)
            cut = round(len(members) * (1.0 - val_fraction))
            is_val[members[cut:]] = True

    sets: dict[bool, list[tuple[np.ndarray, np.ndarray, np.ndarray]]] = {False: [], True: []}
    raw_val: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    for part in (False, True):
        for idx in _runs(traj, ok & (is_val == part)):
            d = _derivatives(x, u, idx, dt_s, derivative, window)
            if d is not None and len(d[0]) > 0:
                sets[part].append(d)
                if part:
                    raw = _derivatives(x, u, idx, dt_s, "central", window)
                    if raw is None:
                        raise RuntimeError("central differences failed where the smoothed "
                                           "derivative did not")
                    raw_val.append(raw)
    if not sets[False] or not sets[True]:
        raise ConfigError("not enough consecutive valid samples to fit and validate a model")
    stack = {part: tuple(np.concatenate([d[k] for d in sets[part]]) for k in range(3))
             for part in (False, True)}
    xf, uf, xd = stack[False]
    if len(xf) < 20:
        raise ConfigError(f"only {len(xf)} usable training samples; collect more")
    regressors = np.hstack([xf, uf])
    theta, *_ = np.linalg.lstsq(regressors, xd, rcond=None)
    A, B = theta[:3].T.copy(), theta[3:].T.copy()

    def predict(xs: np.ndarray, us: np.ndarray) -> np.ndarray:
        return xs @ A.T + us @ B.T

    xv, uv, xdv = stack[True]
    pred_v = predict(xv, uv)
    r2 = dict(zip(STATE_NAMES, _r2(xdv, pred_v), strict=True))
    xr, ur, xdr = (np.concatenate([d[k] for d in raw_val]) for k in range(3))
    r2_raw = dict(zip(STATE_NAMES, _r2(xdr, predict(xr, ur)), strict=True))
    r2_train = dict(zip(STATE_NAMES, _r2(xd, predict(xf, uf)), strict=True))
    rmse = dict(zip(STATE_NAMES, np.sqrt(np.mean((xdv - pred_v) ** 2, axis=0)).tolist(),
                    strict=True))
    return FitResult(
        A=A, B=B, r2=r2, r2_train=r2_train, r2_raw=r2_raw, rmse=rmse, n_train=len(xf),
        n_val=len(xv),
        train_trajectories=sorted({int(t) for t in np.unique(traj[ok & ~is_val])}),
        val_trajectories=sorted({int(t) for t in np.unique(traj[ok & is_val])}),
        split=split, derivative=derivative if derivative == "central" else
        f"central+savgol(window={window}, order=2)")


def cross_validate(
    state: np.ndarray,
    phi: np.ndarray,
    trajectory: np.ndarray,
    dt_s: float,
    *,
    valid: np.ndarray | None = None,
    folds: int = 5,
    seed: int = 0,
    derivative: str = "savgol",
    window: int = 9,
) -> dict[str, Any]:
    """K-fold cross-validation by trajectory: a check that the 80/20 split was not lucky.

    Trajectories, in a seeded random order, are dealt into ``folds`` groups of about equal
    sample counts (largest first, each to the group with the fewest samples); each group is
    held out once while the model is fitted on the rest, exactly as
    :func:`fit_linear_model` fits.

    Args:
        state, phi, trajectory, dt_s, valid, derivative, window: as :func:`fit_linear_model`.
        folds: number of groups (at most the number of trajectories with valid samples).
        seed: seed of the trajectory order.

    Returns:
        ``{"folds": k, "r2_mean": {state: ...}, "r2_min": {...}, "r2_per_fold": [{...}]}``.

    Raises:
        ConfigError: fewer than 2 trajectories, or ``folds < 2``.
    """
    traj = np.asarray(trajectory).astype(int).reshape(-1)
    x = np.asarray(state, dtype=float)
    ok = _usable(x, np.asarray(phi, dtype=float).reshape(-1, 1), valid)
    counts = _trajectory_counts(traj, ok)
    ids = list(counts)
    if folds < 2:
        raise ConfigError(f"cross-validation needs folds >= 2, got {folds}")
    if len(ids) < 2:
        raise ConfigError("cross-validation needs at least 2 trajectories with valid samples")
    k = min(folds, len(ids))
    order = [ids[i] for i in np.random.default_rng(seed).permutation(len(ids))]
    order.sort(key=lambda t: -counts[t])  # stable: ties keep the seeded order
    groups: list[list[int]] = [[] for _ in range(k)]
    loads = [0] * k
    for t in order:
        g = int(np.argmin(loads))
        groups[g].append(t)
        loads[g] += counts[t]
    per_fold = []
    for g in groups:
        fit = fit_linear_model(state, phi, trajectory, dt_s, valid=valid,
                               derivative=derivative, window=window, val_trajectories=g)
        per_fold.append(fit.r2)
    return {"folds": k,
            "r2_mean": {s: float(np.mean([f[s] for f in per_fold])) for s in STATE_NAMES},
            "r2_min": {s: float(np.min([f[s] for f in per_fold])) for s in STATE_NAMES},
            "r2_per_fold": per_fold}


def design_lqr(A: np.ndarray, B: np.ndarray, Q: np.ndarray | None = None,
               R: np.ndarray | float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The continuous-time LQR gain for ``x_dot = A x + B u`` (python-control ``lqr``).

    Args:
        A: ``(3, 3)``.
        B: ``(3, 1)``.
        Q: state weight (default ``diag(1, 1, 0.1)``).
        R: input weight (default 0.1).

    Returns:
        ``(K, eigenvalues)``: K ``(1, 3)`` for ``u = -K x`` and the closed-loop eigenvalues
        of ``A - B K``.

    Raises:
        ConfigError: the model cannot be stabilised (no finite Riccati solution).
    """
    import control

    Q = np.diag(DEFAULT_Q) if Q is None else np.atleast_2d(np.asarray(Q, float))
    R = np.array([[DEFAULT_R]]) if R is None else np.atleast_2d(np.asarray(R, float))
    try:
        K, _S, eig = control.lqr(np.asarray(A, float), np.asarray(B, float), Q, R)
    except (ValueError, np.linalg.LinAlgError) as exc:
        raise ConfigError(f"no LQR gain for this model (not stabilisable?): {exc}") from None
    return np.asarray(K, float).reshape(1, -1), np.asarray(eig)


@dataclass
class CableModel:
    """A learned cable model with its LQR design, as stored in a model JSON file.

    Attributes:
        A: ``(3, 3)`` state matrix, 1/s.
        B: ``(3, 1)`` input matrix, 1/s per radian of phi (row 1: m/s per rad).
        K: ``(1, 3)`` LQR gain, ``phi = -K x``.
        Q: ``(3, 3)`` LQR state weight.
        R: ``(1, 1)`` LQR input weight.
        dt_s: sample period of the data the model was fitted on.
        cable: name of the cable it was trained on.
        metadata: provenance and metrics (command lines, split, R^2, speed, ...).
        theta_lowpass_s: time constant of the low-pass the LQR follower puts on theta's
            estimate before ``phi = -K x`` (:class:`cabletree.control.pose.LowPass`); 0, the
            default and what files without the field get, feeds the estimate as it is.
    """

    A: np.ndarray
    B: np.ndarray
    K: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    dt_s: float
    cable: str
    metadata: dict[str, Any] = field(default_factory=dict)
    theta_lowpass_s: float = 0.0

    def closed_loop_eigenvalues(self) -> np.ndarray:
        """Eigenvalues of ``A - B K`` (continuous time: stable when all real parts < 0)."""
        return np.linalg.eigvals(self.A - self.B @ self.K)

    def is_stable(self) -> bool:
        """Whether the closed loop on the model is asymptotically stable."""
        return bool(np.all(self.closed_loop_eigenvalues().real < 0))

    def to_dict(self) -> dict[str, Any]:
        """The JSON-able form written by :meth:`save`."""
        eig = self.closed_loop_eigenvalues()
        return {
            "format": FORMAT,
            "cable": self.cable,
            "dt_s": self.dt_s,
            "state": list(STATE_NAMES),
            "input": ["phi"],
            "A": self.A.tolist(),
            "B": self.B.tolist(),
            "K": self.K.tolist(),
            "Q": self.Q.tolist(),
            "R": self.R.tolist(),
            "closed_loop_eigenvalues": [[float(e.real), float(e.imag)] for e in eig],
            "theta_lowpass_s": self.theta_lowpass_s,
            "metadata": self.metadata,
        }

    def save(self, path: str | Path) -> None:
        """Write the model as JSON, atomically (a reader sees the old file or the whole new
        one), creating the parent directory if needed."""
        from cabletree.runlog import atomic_write_text

        atomic_write_text(Path(path), json.dumps(self.to_dict(), indent=2) + "\n")

    @classmethod
    def load(cls, path: str | Path) -> CableModel:
        """Read a model file written by :meth:`save`.

        Raises:
            ConfigError: missing file, bad JSON, or a field with the wrong shape (named).
        """
        src = str(path)
        try:
            text = Path(path).read_text(encoding="utf-8")
        except FileNotFoundError:
            raise ConfigError("model file not found", Location(src)) from None
        except (OSError, UnicodeDecodeError) as exc:
            raise ConfigError(f"cannot read model file: {exc}", Location(src)) from None
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ConfigError(f"not valid JSON: {exc.msg}",
                              Location(src, exc.lineno, exc.colno)) from None
        if not isinstance(data, dict) or data.get("format") != FORMAT:
            raise ConfigError(f"not a cabletree model file (expected format '{FORMAT}')",
                              Location(src), "format")

        def matrix(name: str, shape: tuple[int, int]) -> np.ndarray:
            try:
                m = np.array(data[name], dtype=float)
            except KeyError:
                raise ConfigError("missing", Location(src), name) from None
            except (TypeError, ValueError):
                raise ConfigError("expected a matrix of numbers", Location(src), name) from None
            if m.shape != shape or not np.all(np.isfinite(m)):
                raise ConfigError(f"expected a finite {shape[0]}x{shape[1]} matrix, got shape "
                                  f"{m.shape}", Location(src), name)
            return m

        dt = data.get("dt_s")
        if isinstance(dt, bool) or not isinstance(dt, int | float) or not dt > 0:
            raise ConfigError(f"expected a number > 0, got {dt!r}", Location(src), "dt_s")
        cable = data.get("cable")
        if not isinstance(cable, str) or not cable:
            raise ConfigError("expected the cable's name", Location(src), "cable")
        lowpass = data.get("theta_lowpass_s", 0.0)
        if (isinstance(lowpass, bool) or not isinstance(lowpass, int | float)
                or not (math.isfinite(lowpass) and lowpass >= 0)):
            raise ConfigError(f"expected a number >= 0 (seconds), got {lowpass!r}",
                              Location(src), "theta_lowpass_s")
        metadata = data.get("metadata", {})
        if not isinstance(metadata, dict):
            raise ConfigError("expected a mapping", Location(src), "metadata")
        return cls(A=matrix("A", (3, 3)), B=matrix("B", (3, 1)), K=matrix("K", (1, 3)),
                   Q=matrix("Q", (3, 3)), R=matrix("R", (1, 1)), dt_s=float(dt), cable=cable,
                   metadata=metadata, theta_lowpass_s=float(lowpass))


def default_model_path() -> Path:
    """The model shipped with the package (trained on usb_nylon)."""
    return Path(__file__).resolve().parent.parent / "data" / "model_usb_nylon.json"


def load_default_model() -> CableModel:
    """The model the LQR follower uses: ``$CABLETREE_MODEL`` when set (a model file written by
    ``cabletree fit``), else the shipped default.

    Raises:
        ConfigError: the file is missing or is not a model file.
    """
    override = os.environ.get("CABLETREE_MODEL")
    return CableModel.load(Path(override) if override else default_model_path())
