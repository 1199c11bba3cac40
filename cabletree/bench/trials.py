"""One benchmark trial: a task tree run on the simulator under one condition.

:func:`run_trial` is the trial function of the paper's suites (``"cabletree.bench.trials:
run_trial"``): it builds the tree, opens a seeded :class:`SimBackend`, runs the tree like
``cabletree run`` and returns the ``run --json`` fields plus a decimated top-view trajectory of
the moving gripper. Metrics come from the simulator's ground truth (benchmarks may read it);
the robot's skills never do.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

__all__ = ["FALSE_PLUG_M", "TREES", "PlugWatch", "run_trial"]

TREES = Path(__file__).resolve().parent.parent.parent / "trees"
"""The shipped task trees (next to the package in a source checkout)."""

TRAJECTORY_HZ = 5.0
"""Samples per second of sim time kept for trajectory plots."""


def _tree_path(name: str) -> Path:
    path = Path(name)
    if path.exists():
        return path
    return TREES / name


def run_trial(condition: dict[str, Any], seed: int,
              observers: Sequence[Callable[..., None]] = ()) -> dict[str, Any]:
    """Run one trial.

    Args:
        condition: ``tree`` (file name in ``trees/`` or a path), ``cable``, ``controller``,
            ``speed_m_s``, optional ``max_time_s`` (default 150), ``jack_clearance_m``,
            ``jack_pose_error_m``, ``faults`` (:class:`~cabletree.faults.SimFaults` fields),
            ``tactile`` (SimTactileSensor options, over the faults': ``latency_s``,
            ``drop_probability``, ``extra_noise_sigma``) and ``log_dir`` (keep the run log).
        seed: the trial's seed.
        observers: further run observers (``observer(tree, context, t)`` after each tick,
            as :func:`~cabletree.trees.runner.run_tree` takes them).

    Returns:
        The ``run --json`` fields, ``trajectory`` (``[[t, x, y], ...]``), ``faults`` (the
        injected faults that differ from none) and the plug detector's score against the
        truth (:class:`PlugWatch`): ``plug_detect_error_m`` and ``false_plug_detection``.
    """
    from cabletree.backends.pybullet import SimBackend
    from cabletree.cables import load_cable
    from cabletree.faults import SimFaults
    from cabletree.skills.context import RobotContext, RunConfig
    from cabletree.trees import load_trees
    from cabletree.trees.runner import run_tree

    cable = load_cable(condition.get("cable", "usb_nylon"))
    config = RunConfig(controller=condition.get("controller", "lqr"),
                       speed_m_s=float(condition.get("speed_m_s", 0.025)), cable=cable,
                       seed=seed)
    trees = load_trees(_tree_path(condition.get("tree", "follow_cable.yaml")))
    context = RobotContext(None, config)
    root = trees.build(context, None)
    log = _TrajectoryLog(condition.get("log_dir"), meta={"condition": condition, "seed": seed})
    faults = SimFaults.from_mapping(condition.get("faults") or {})
    backend = SimBackend(cable, seed=seed,
                         jack_clearance_m=float(condition.get("jack_clearance_m", 1e-4)),
                         jack_pose_error_m=float(condition.get("jack_pose_error_m", 0.0)),
                         tactile_options=condition.get("tactile") or None,
                         faults=faults)
    watch = PlugWatch()
    with backend:
        context.backend = backend
        result = run_tree(root, context, max_time_s=float(condition.get("max_time_s", 150.0)),
                          log=log, tree_name=trees.main or "", observers=[watch, *observers])
    out = result.to_json()
    out.update(watch.to_json())
    out["trajectory"] = log.trajectory
    out["speed_m_s"] = config.speed_m_s
    out["faults"] = faults.to_json()
    return out


FALSE_PLUG_M = 0.005
"""A plug detection with the housing's start still further ahead of the pad centre than this
is false."""


class PlugWatch:
    """A run observer scoring the plug detector against the sim's truth (benchmarks only).

    When the plug skill first reports the plug (:attr:`PlugSkill.detected`), it reads how far
    the housing's start lies ahead of the moving pad centre along the plug's axis: the
    detection's error (positive: early, negative: late). A detection on a cable without a
    plug, or with the housing more than :data:`FALSE_PLUG_M` ahead, is false.
    """

    def __init__(self) -> None:
        self.detected = False
        self.error_m: float | None = None
        self.false = False

    def __call__(self, tree: Any, context: Any, t: float) -> None:
        if self.detected:
            return
        plug = context.existing("plug")
        if plug is None or not plug.detected:
            return
        self.detected = True
        truth = getattr(context.backend, "truth", None)
        ahead = truth.housing_ahead_m() if truth is not None else None
        self.error_m = ahead
        self.false = ahead is None or ahead > FALSE_PLUG_M

    def to_json(self) -> dict[str, Any]:
        """``plug_detect_error_m`` (None if never detected) and ``false_plug_detection``."""
        return {"plug_detect_error_m": self.error_m, "false_plug_detection": self.false}


class _TrajectoryLog:
    """A run-log sink that keeps a decimated trajectory, and the full log if asked."""

    def __init__(self, log_dir: str | None, meta: dict[str, Any]):
        from cabletree.runlog import RunLog

        self.full = RunLog(log_dir, meta=meta) if log_dir else None
        self.brief_records = self.full is None  # the trajectory needs the TCP only
        self.trajectory: list[list[float]] = []
        self._next_t = 0.0

    def tick(self, record: dict[str, Any]) -> None:
        if self.full is not None:
            self.full.tick(record)
        t = float(record.get("t", 0.0))
        if t >= self._next_t and "tcp" in record:
            tcp = record["tcp"]
            self.trajectory.append([round(t, 3), round(float(tcp[0]), 5),
                                    round(float(tcp[1]), 6)])
            self._next_t = t + 1.0 / TRAJECTORY_HZ

    def summary(self, summary: dict[str, Any]) -> None:
        if self.full is not None:
            self.full.summary(summary)

    def close(self) -> None:
        if self.full is not None:
            self.full.close()
