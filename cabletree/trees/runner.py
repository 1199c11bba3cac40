"""Ticking a task tree on the robot: at the control rate, on the backend clock, ending safe.

:func:`run_tree` ticks until the root returns SUCCESS or FAILURE, the time limit passes, an
exception is raised or the user presses Ctrl-C. In every case it then interrupts the tree (so
running behaviours stop their skills), stops the skills and brings the backend to its safe
state (arm stopped, grippers holding), and returns a :class:`RunResult` with the summary
fields of ``cabletree run --json``.

The runner reads no ground truth. What only the simulator knows (``followed_fraction``,
``inserted``, where the plug ended) comes from the backend's probes
(:meth:`~cabletree.backends.base.Backend.probes`, :mod:`cabletree.metrics`), which add it to
the run log and the summary; a real robot has none, and then the robot's own judgement stands.
Counts (regrasps, plug detected) come from :class:`~cabletree.skills.context.RunStats`.
"""

from __future__ import annotations

import contextlib
import math
import signal
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import py_trees
from py_trees.common import Status

from cabletree.backends.base import Rate
from cabletree.perception.threads import OPENCV_THREADS, opencv_thread_count
from cabletree.runlog import RunLog
from cabletree.skills.context import RobotContext

__all__ = ["OPENCV_THREADS", "RunResult", "opencv_thread_count", "run_tree"]

@dataclass
class RunResult:
    """The outcome of one run (the ``cabletree run --json`` object).

    Attributes:
        status: ``"success"``, ``"failure"``, ``"timeout"``, ``"interrupted"`` or ``"error"``.
        followed_fraction: cable length that passed through the moving gripper / total length
            (sim ground truth; None without it).
        regrasps: regular regrasps completed.
        emergency_regrasps: emergency regrasps completed.
        distance_per_regrasp_m: length followed per grasp (regrasps + 1 grasps), or None.
        mean_speed_m_s: length followed / time spent following, or None.
        plug_detected: the robot felt the plug.
        inserted: plug seated (sim ground truth when available, else the skill's judgement;
            None when no insertion was attempted or known).
        sim_time_s: backend-clock time the run took.
        wall_time_s: wall-clock time the run took.
        cpu_time_s: the process's CPU time over the run (all its threads); on a shared
            machine, wall time minus this is time spent waiting for a core.
        seed: the run's seed.
        cable: the cable's name, if known.
        controller: the pose controller asked for.
        tree: the tree that ran.
        ticks: how many times the tree was ticked.
        error: what went wrong, for status ``"error"``.
        messages: each skill's last message (``{"align": "aligned: tilt 0.3 deg, ...",
            "insert": "seated: ..."}``), to tell why a run ended as it did.
        plug: where the plug ended, relative to the jack (sim ground truth, None without a
            plug): ``depth_m`` (pin tip below the jack's top face), ``radial_offset_m`` (tip
            from the bore axis), ``tilt_rad`` (pin against the bore axis), ``seated``. It
            tells a miss that went in short or off the axis from one that stayed out.
        force_limited_commands: arm velocity commands sent while the force on the tool
            exceeded the safety limit (``max_tcp_force_n``), their push into the contact
            replaced by a retreat; 0 on an arm that does not measure the force.
        max_tcp_force_n: the largest tool force over the run, N, read from the arm every
            control cycle (a wrist force sensor's view: in the simulator every contact on the
            gripper); None on an arm that does not measure it.
        exit_signal: the signal that interrupted the run (2 Ctrl-C, 15 SIGTERM, 1 SIGHUP),
            for status ``"interrupted"``.
    """

    status: str
    followed_fraction: float | None = None
    regrasps: int = 0
    emergency_regrasps: int = 0
    distance_per_regrasp_m: float | None = None
    mean_speed_m_s: float | None = None
    plug_detected: bool = False
    inserted: bool | None = None
    sim_time_s: float = 0.0
    wall_time_s: float = 0.0
    cpu_time_s: float = 0.0
    seed: int = 0
    cable: str | None = None
    controller: str = ""
    tree: str = ""
    ticks: int = 0
    error: str | None = None
    messages: dict[str, str] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)
    plug: dict[str, Any] | None = None
    force_limited_commands: int = 0
    max_tcp_force_n: float | None = None
    exit_signal: int | None = None
    exception: BaseException | None = field(default=None, repr=False, compare=False)

    def to_json(self) -> dict[str, Any]:
        """The JSON-able summary (without the exception object)."""
        out = asdict(self)
        out.pop("exception")
        for key, value in out.items():
            if isinstance(value, float) and not math.isfinite(value):
                out[key] = None
        return out


def _probe_fields(probes: Sequence[Any], cable_length_m: float | None) -> dict[str, Any]:
    """The backend's probes' summary fields (:meth:`~cabletree.metrics.TruthProbe.
    result_fields`): followed fraction and length, plug seated, each None when no probe
    knows it.

    Args:
        probes: the backend's probes (a real robot has none: all values None).
        cable_length_m: the cable's length, to turn an arc length into a fraction.
    """
    out: dict[str, Any] = {"followed_fraction": None, "followed_m": None, "inserted": None,
                           "plug": None}
    for probe in probes:
        for key, value in probe.result_fields(cable_length_m).items():
            if value is not None:
                out[key] = value
    return out


def _probes(backend: Any) -> Sequence[Any]:
    probes = getattr(backend, "probes", None)
    return tuple(probes()) if callable(probes) else ()


def _estimate_record(est: Any) -> dict[str, Any]:
    return {"y": est.y, "theta": est.theta, "area": est.contact_area, "quality": est.quality,
            "width": est.width, "d": est.friction_d, "valid": est.valid, "stamp": est.stamp_s}


def _tick_record(tree: py_trees.trees.BehaviourTree, context: RobotContext,
                 t: float, brief: bool = False, probes: Sequence[Any] = ()) -> dict[str, Any]:
    """One run-log record: what the robot sensed and commanded this tick, the tree's state,
    and what the backend's probes add (the simulator's ground truth, for replay and metrics);
    ``brief``: the time, the tree's state and the TCP pose only."""
    backend = context.backend
    tip = tree.tip()
    record: dict[str, Any] = {"t": t, "status": tree.root.status.value,
                              "tip": tip.name if tip is not None else ""}
    if backend is None:
        return record
    record["tcp"] = backend.arm.tcp_pose().to_array()
    if brief:
        return record
    record["cmd"] = backend.arm.tcp_velocity()
    record["moving_width_m"] = backend.moving_gripper.width()
    record["moving_target_m"] = backend.moving_gripper.last_target_m
    record["fixed_width_m"] = backend.fixed_gripper.width()
    for name in ("moving", "fixed"):
        reader = context.existing(f"tactile.{name}")
        if reader is not None and reader.latest_seq is not None:
            record[f"est_{name}"] = _estimate_record(reader.latest)
            record[f"seq_{name}"] = reader.latest_seq
    follow = context.existing("follow")
    if follow is not None:
        record["state"] = follow.state
        record["d_target"] = follow.grip.target_m
        record["about_to_fall"] = follow.about_to_fall()
    stats = context.stats
    record["regrasps"] = stats.regrasps
    record["emergency_regrasps"] = stats.emergency_regrasps
    for probe in probes:
        record.update(probe.tick_record())
    return record


FRAME_EVERY = 15
"""Keep every 15th tactile frame (2 Hz at 30 Hz) in a run log, for replay."""


def _keep_frames(context: RobotContext, log: Any, kept: dict[str, int]) -> None:
    """Keep decimated tactile frames and, once, each sensor's calibration in the log."""
    directory = getattr(log, "directory", None)
    if directory is None:
        return
    for name in ("moving", "fixed"):
        reader = context.existing(f"tactile.{name}")
        if reader is None or reader.latest_frame is None:
            continue
        calib = directory / f"calibration_{name}.npz"
        if not calib.exists():
            reader.pipeline.calibration.save(calib)
        frame = reader.latest_frame
        if frame.seq % FRAME_EVERY == 0 and kept.get(name) != frame.seq:
            log.frame(name, frame.seq, frame.image)
            kept[name] = frame.seq


def run_tree(root: py_trees.behaviour.Behaviour, context: RobotContext, *,
             max_time_s: float | None = None, log: RunLog | None = None,
             tree_name: str = "",
             observers: Sequence[Callable[[Any, RobotContext, float], None]] = (),
             opencv_threads: int | None = OPENCV_THREADS,
             ) -> RunResult:
    """Tick a tree at ``context.config.control_rate_hz`` on the backend clock until it ends.

    Args:
        root: the tree, built with ``context`` (see :mod:`cabletree.trees`).
        context: the robot context (with a backend).
        max_time_s: stop with status ``"timeout"`` after this much backend time (None: never).
        log: a run log receiving one record per tick and the summary. A log whose
            ``brief_records`` attribute is true gets brief records (time, tree state, TCP).
        tree_name: the tree's name for the summary.
        observers: called after every tick as ``observer(tree, context, t)`` (status
            printing, video recording); they only look.
        opencv_threads: OpenCV's thread count during the run (``cv2.setNumThreads``; the
            previous count is restored afterwards); None leaves it alone.

    Returns:
        The run's result. The backend is in its safe state (arm stopped, grippers holding).
    """
    backend = context.backend
    if backend is None:
        raise ValueError("run_tree needs a context with a backend")
    if opencv_threads is not None and opencv_threads < 1:
        raise ValueError(f"run_tree: opencv_threads must be >= 1 or None, got {opencv_threads}")
    config = context.config
    clock = backend.clock
    tree = py_trees.trees.BehaviourTree(root)
    wall_start, cpu_start = time.perf_counter(), time.process_time()
    t0 = clock.now()
    status = "error"
    error: str | None = None
    exception: BaseException | None = None
    ticks = 0
    exit_signal: int | None = None
    kept: dict[str, int] = {}
    probes = _probes(backend)  # the backend's own measurements of this episode (sim: truth)
    # a sink that keeps only the TCP path (a benchmark's) is spared the full record, whose
    # ground truth (the smooth cable axis at the pad, each tick) was a sixth of a trial
    brief = bool(getattr(log, "brief_records", False))
    threads = contextlib.ExitStack()
    threads.enter_context(opencv_thread_count(opencv_threads))
    try:
        tree.setup()
        rate = Rate(clock, config.control_rate_hz)
        while True:
            tree.tick()
            ticks += 1
            if log is not None:
                log.tick(_tick_record(tree, context, clock.now() - t0, brief, probes))
                _keep_frames(context, log, kept)
            _sample_force(backend)
            for observer in observers:
                observer(tree, context, clock.now() - t0)
            if root.status == Status.SUCCESS:
                status = "success"
                break
            if root.status == Status.FAILURE:
                status = "failure"
                break
            if max_time_s is not None and clock.now() - t0 >= max_time_s:
                status = "timeout"
                break
            rate.sleep()
    except KeyboardInterrupt as exc:
        status = "interrupted"
        exit_signal = int(getattr(exc, "signum", signal.SIGINT))
    except Exception as exc:  # any fault: make the robot safe first, then report
        status, exception = "error", exc
        error = f"{type(exc).__name__}: {exc}"
    finally:
        problems = _make_safe(tree, context)
        if problems and error is None and status != "interrupted":
            error = "; ".join(problems)
        threads.close()
    result = _summary(context, status, ticks, clock.now() - t0,
                      time.perf_counter() - wall_start, tree_name, probes)
    result.cpu_time_s = time.process_time() - cpu_start
    result.error, result.exception = error, exception
    result.exit_signal = exit_signal
    if log is not None:
        log.summary(result.to_json())
    return result


def _make_safe(tree: py_trees.trees.BehaviourTree, context: RobotContext) -> list[str]:
    """Interrupt the tree, stop the skills, stop the robot; every step tried, faults listed."""
    problems: list[str] = []
    backend = context.require_backend()

    def interrupt() -> None:
        if tree.root.status == Status.RUNNING:
            tree.root.stop(Status.INVALID)  # running behaviours terminate: skills stop

    for what, action in (("interrupting the tree", interrupt),
                         ("stopping the skills", context.stop_all),
                         ("shutting the tree down", tree.shutdown),
                         ("bringing the robot to a safe stop", backend.safe_stop)):
        try:
            action()
        except Exception as exc:  # the robot must still be made safe
            problems.append(f"{what} failed: {type(exc).__name__}: {exc}")
    return problems


def _summary(context: RobotContext, status: str, ticks: int, sim_time_s: float,
             wall_time_s: float, tree_name: str, probes: Sequence[Any] = ()) -> RunResult:
    config, stats = context.config, context.stats
    cable = config.cable
    truth = _probe_fields(probes, cable.length_m if cable is not None else None)
    distance = truth["followed_m"]
    if distance is None and stats.follow_distance_m > 0:
        distance = stats.follow_distance_m
    grasps = 1 + stats.regrasps + stats.emergency_regrasps
    inserted = truth["inserted"] if truth["inserted"] is not None else stats.inserted
    return RunResult(
        status=status,
        followed_fraction=truth["followed_fraction"],
        regrasps=stats.regrasps,
        emergency_regrasps=stats.emergency_regrasps,
        distance_per_regrasp_m=None if distance is None else distance / grasps,
        mean_speed_m_s=(distance / stats.follow_time_s
                        if distance is not None and stats.follow_time_s > 0 else None),
        plug_detected=stats.plug_detected,
        inserted=inserted,
        sim_time_s=sim_time_s,
        wall_time_s=wall_time_s,
        seed=config.seed,
        cable=cable.name if cable is not None else None,
        controller=config.controller,
        tree=tree_name,
        ticks=ticks,
        messages=context.messages(),
        extra=dict(stats.extra),
        plug=truth["plug"],
        force_limited_commands=_force_limited(context.backend),
        max_tcp_force_n=_max_force(context.backend),
    )


def _sample_force(backend: Any) -> None:
    """Read the tool force once (the arm keeps the largest it has read)."""
    # a faulted hardware arm raises: the tree's own checks report the fault
    with contextlib.suppress(Exception):
        backend.arm.tcp_force()


def _max_force(backend: Any) -> float | None:
    """The largest tool force the arm has read, N (None: not measured, or unreachable)."""
    value = getattr(getattr(backend, "arm", None), "max_force_n", None)
    return float(value) if isinstance(value, int | float) else None


def _force_limited(backend: Any) -> int:
    """The arm's count of force-limited commands (0 when the arm cannot be reached)."""
    try:
        return int(getattr(backend.arm, "force_limited", 0))
    except Exception:  # a faulted or closed hardware arm: the summary must still be made
        return 0
