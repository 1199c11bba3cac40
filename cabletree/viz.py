"""Seeing what the robot felt: figures from a run log (``cabletree replay LOGDIR --out DIR``).

Figures, as in the paper:

1. ``tactile.png``: tactile frames kept in the log, each with the estimated contact region's
   ellipse, its principal axes (scaled by their spread) and the marker displacement arrows,
   and, for simulator logs, the true cable axis dashed beside the estimate;
2. ``top_view.png``: the moving gripper's path seen from above, with the commanded direction
   and the line from the fixed gripper that defines alpha;
3. ``time_series.png``: y, theta, alpha, D and D_t, the grip width and its target, with the
   regrasp events marked.

Works on a log cut short (SIGKILL): whatever was flushed is drawn. Perception is re-run on the
kept frames with the calibration saved in the log.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

import numpy as np

from cabletree.errors import ConfigError
from cabletree.runlog import LogContents, read_log

__all__ = ["add_parser", "plot_tactile", "plot_time_series", "plot_top_view", "replay"]


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _nearest_tick(log: LogContents, t: float) -> dict[str, Any] | None:
    if not log.ticks:
        return None
    times = log.column("t")
    return log.ticks[int(np.nanargmin(np.abs(times - t)))]


def plot_tactile(log: LogContents, out: Path, max_frames: int = 6) -> Path | None:
    """Figure 1 (module docstring); None when the log kept no frames or no calibration."""
    import cv2

    from cabletree.perception.calibration import Calibration
    from cabletree.perception.pipeline import TactilePipeline
    from cabletree.types import TactileFrame

    frames = [f for f in log.frames if f[0] == "moving"]
    calib_path = log.directory / "calibration_moving.npz" if log.directory else None
    if not frames or calib_path is None or not calib_path.is_file():
        return None
    pipeline = TactilePipeline(Calibration.load(calib_path))
    geometry = pipeline.calibration.geometry
    pick = np.unique(np.linspace(0, len(frames) - 1, min(max_frames, len(frames))).astype(int))
    plt = _plt()
    cols = min(3, len(pick))
    rows = math.ceil(len(pick) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.4 * rows), dpi=100,
                             squeeze=False)
    for ax in axes.ravel():
        ax.axis("off")
    for ax, i in zip(axes.ravel(), pick, strict=False):
        sensor, seq, path = frames[i]
        bgr = cv2.imread(str(path))
        if bgr is None:
            continue
        image = np.ascontiguousarray(bgr[:, :, ::-1])
        obs = pipeline.observe(TactileFrame(image, 0.0, seq, sensor))
        ax.imshow(image)
        est = obs.estimate
        title = f"frame {seq}"
        if est.valid:
            ys, xs = np.nonzero(obs.mask)
            scale = image.shape[1] / obs.mask.shape[1]
            pts = np.stack([xs, ys], axis=1).astype(float) * scale
            centre = pts.mean(axis=0)
            cov = np.cov(pts.T)
            evals, evecs = np.linalg.eigh(cov)
            from matplotlib.patches import Ellipse

            angle = math.degrees(math.atan2(evecs[1, 1], evecs[0, 1]))
            ax.add_patch(Ellipse(centre, 4 * math.sqrt(evals[1]), 4 * math.sqrt(evals[0]),
                                 angle=angle, fill=False, color="white", lw=1.5))
            for k, colour in ((1, "red"), (0, "lime")):
                d = evecs[:, k] * 2 * math.sqrt(evals[k])
                ax.plot([centre[0] - d[0], centre[0] + d[0]], [centre[1] - d[1], centre[1] + d[1]],
                        color=colour, lw=1.5)
            title += f": y {est.y * 1e3:.2f} mm, theta {math.degrees(est.theta):.1f} deg"
        tracker = pipeline.tracker
        if tracker is not None:
            ref, disp = tracker.reference_px, obs.marker_displacement_px
            found = obs.markers_found
            ax.quiver(ref[found, 0], ref[found, 1], disp[found, 0] * 5, disp[found, 1] * 5,
                      color="yellow", angles="xy", scale_units="xy", scale=1, width=0.004)
        tick = _nearest_tick(log, float(seq) / 30.0)
        truth = (tick or {}).get("truth")
        if truth:
            u0, v0 = geometry.to_pixels(0.0, truth["y"])
            du = 120 * math.cos(truth["theta"])
            dv = 120 * math.sin(truth["theta"])
            ax.plot([u0 - du, u0 + du], [v0 - dv, v0 + dv], "--", color="cyan", lw=1)
        ax.set_title(title, fontsize=8)
    fig.suptitle("moving sensor: contact ellipse, principal axes (red, green), markers x5 "
                 "(yellow), true axis (cyan, sim)", fontsize=8)
    fig.tight_layout()
    path = out / "tactile.png"
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_top_view(log: LogContents, out: Path) -> Path | None:
    """Figure 2 (module docstring); None for a log without TCP records."""
    tcp = [t["tcp"] for t in log.ticks if "tcp" in t]
    if not tcp:
        return None
    xy = np.asarray(tcp, float)[:, :2]
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 3.2), dpi=110)
    ax.plot(xy[:, 0], xy[:, 1] * 1e3, color="0.2", lw=1, label="TCP path")
    step = max(1, len(log.ticks) // 40)
    arrows = [t for t in log.ticks[::step] if "cmd" in t and "tcp" in t]
    if arrows:
        p = np.array([a["tcp"][:2] for a in arrows], float)
        v = np.array([a["cmd"][:2] for a in arrows], float)
        n = np.linalg.norm(v, axis=1, keepdims=True)
        v = np.where(n > 1e-9, v / np.maximum(n, 1e-9), 0.0)
        ax.quiver(p[:, 0], p[:, 1] * 1e3, v[:, 0], v[:, 1], color="tab:red", width=0.003,
                  angles="uv", scale=40, label="commanded direction")
    alphas = [t for t in log.ticks[::step * 4] if "state" in t and "tcp" in t]
    for i, t in enumerate(alphas):
        alpha = float(t["state"][2])
        x = float(t["tcp"][0])
        ax.plot([0.0, x], [0.0, math.tan(alpha) * x * 1e3], color="tab:blue", lw=0.6,
                alpha=0.5, label="alpha (from the fixed gripper)" if i == 0 else None)
    ax.plot([0.0], [0.0], "s", color="k", label="fixed gripper")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (mm)")
    ax.legend(fontsize=7, loc="best")
    ax.set_title("top view of the moving gripper")
    fig.tight_layout()
    path = out / "top_view.png"
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_time_series(log: LogContents, out: Path) -> Path | None:
    """Figure 3 (module docstring); None for an empty log."""
    if not log.ticks:
        return None
    t = log.column("t")
    plt = _plt()
    fig, axes = plt.subplots(5, 1, figsize=(8, 9), dpi=100, sharex=True)
    est_y, true_y = log.column("est_moving.y") * 1e3, log.column("truth.y") * 1e3
    axes[0].plot(t, est_y, label="estimate")
    axes[0].plot(t, true_y, "--", label="truth (sim)")
    axes[0].set_ylabel("y (mm)")
    axes[1].plot(t, np.degrees(log.column("est_moving.theta")), label="estimate")
    axes[1].plot(t, np.degrees(log.column("truth.theta")), "--", label="truth (sim)")
    axes[1].set_ylabel("theta (deg)")
    state_alpha = np.array([tk["state"][2] if "state" in tk else np.nan for tk in log.ticks])
    axes[2].plot(t, np.degrees(state_alpha), label="measured")
    axes[2].plot(t, np.degrees(log.column("truth.alpha")), "--", label="truth (sim)")
    axes[2].set_ylabel("alpha (deg)")
    axes[3].plot(t, log.column("est_moving.d") * 1e3, label="D")
    axes[3].plot(t, log.column("d_target") * 1e3, label="D_t")
    axes[3].set_ylabel("marker disp. (mm)")
    axes[4].plot(t, log.column("moving_width_m") * 1e3, label="width")
    axes[4].plot(t, log.column("moving_target_m") * 1e3, label="target")
    axes[4].set_ylabel("grip (mm)")
    axes[4].set_xlabel("t (s)")
    for key, colour in (("regrasps", "tab:green"), ("emergency_regrasps", "tab:red")):
        counts = log.column(key)
        events = t[1:][np.diff(np.nan_to_num(counts)) > 0]
        for ax in axes:
            for e in events:
                ax.axvline(e, color=colour, lw=0.8, alpha=0.6)
    for ax in axes:
        ax.legend(fontsize=7, loc="upper right")
    fig.suptitle("regular (green) and emergency (red) regrasps as vertical lines", fontsize=8)
    fig.tight_layout()
    path = out / "time_series.png"
    fig.savefig(path)
    plt.close(fig)
    return path


def replay(logdir: str | Path, out: str | Path) -> list[Path]:
    """Draw every figure a log allows.

    Args:
        logdir: a run log directory (complete or cut short).
        out: where to write the PNGs.

    Returns:
        The figures written.

    Raises:
        ConfigError: not a run log, or the output directory cannot be created.
    """
    log = read_log(logdir)
    dest = Path(out)
    try:
        dest.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"cannot create the output directory: {exc.strerror}", str(out)) \
            from None
    figures = [plot_tactile(log, dest), plot_top_view(log, dest), plot_time_series(log, dest)]
    return [f for f in figures if f is not None]


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register ``replay``."""
    p = subparsers.add_parser("replay", help="figures from a run log (tactile overlays, "
                              "top view, time series)", description=__doc__.split("\n\n")[0])
    p.add_argument("logdir", help="a run log directory (cabletree run --log DIR)")
    p.add_argument("--out", required=True, help="directory for the PNG figures")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    figures = replay(args.logdir, args.out)
    for f in figures:
        print(f)
    if not figures:
        print("the log holds nothing to draw yet")
    return 0


class StatusPrinter:
    """A run observer printing the tree's ascii snapshot once per second of backend time.

    Args:
        period_s: backend time between snapshots.
        stream: where to print (default: standard error, so ``--json`` output stays clean).
    """

    def __init__(self, period_s: float = 1.0, stream: Any = None):
        import sys

        self.period_s = period_s
        self.stream = stream if stream is not None else sys.stderr
        self._next = 0.0

    def __call__(self, tree: Any, context: Any, t: float) -> None:
        if t + 1e-9 < self._next:
            return
        import py_trees

        self._next = t + self.period_s
        text = py_trees.display.ascii_tree(tree.root, show_status=True)
        print(f"--- t = {t:6.2f} s ---\n{text}", file=self.stream, flush=True)


class VideoRecorder:
    """A run observer writing a video: the sim scene beside both tactile images.

    Args:
        path: the ``.mp4`` file.
        context: the run's robot context.
        fps: frames per second of backend time.
    """

    def __init__(self, path: str | Path, context: Any, fps: float = 10.0):
        import cv2

        self.path = Path(path)
        self.context = context
        self.period_s = 1.0 / fps
        self._next = 0.0
        self.frames = 0
        self.size = (480 + 320, 480)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ConfigError(f"cannot create the video's directory: {exc.strerror}",
                              str(path)) from None
        self.writer = cv2.VideoWriter(str(self.path), cv2.VideoWriter_fourcc(*"mp4v"), fps,
                                      self.size)
        if not self.writer.isOpened():
            raise ConfigError("cannot open the video file for writing", str(path))

    def _scene(self) -> np.ndarray:
        backend = self.context.backend
        world = getattr(backend, "world", None)
        if world is None:  # real hardware: no scene camera
            return np.full((480, 480, 3), 40, np.uint8)
        from cabletree.backends.pybullet.camera import scene_image

        return scene_image(world.client, 480, 480)

    def _tactile(self, name: str) -> np.ndarray:
        import cv2

        reader = self.context.existing(f"tactile.{name}")
        frame = getattr(reader, "latest_frame", None) if reader is not None else None
        if frame is None:
            frame = self.context.backend.sensors[name].read() \
                if name in self.context.backend.sensors else None
        img = frame.image if frame is not None else np.zeros((240, 320, 3), np.uint8)
        img = cv2.resize(img, (320, 240))
        cv2.putText(img, name, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1,
                    cv2.LINE_AA)
        return img

    def __call__(self, tree: Any, context: Any, t: float) -> None:
        if t + 1e-9 < self._next:
            return
        import cv2

        self._next = t + self.period_s
        right = np.vstack([self._tactile("moving"), self._tactile("fixed")])
        frame = np.hstack([self._scene(), right])
        cv2.putText(frame, f"t = {t:5.1f} s", (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.6,
                    (0, 0, 0), 1, cv2.LINE_AA)
        self.writer.write(np.ascontiguousarray(frame[:, :, ::-1]))
        self.frames += 1

    def close(self) -> None:
        """Finish the file."""
        self.writer.release()
