"""The paper's experiments as benchmark suites (She et al. 2020, §V-VI).

=============  ==============================================================================
suite          conditions (each run ``--trials`` times with seeds from its identity)
=============  ==============================================================================
controllers    open-loop, open-loop-regrasp, p, lqr on usb_nylon at 0.025 m/s
velocities     lqr on usb_nylon at 0.025, 0.045, 0.065 and 0.085 m/s
cables         lqr at 0.025 m/s on the five paper cables
insertion      the headphone demo (lqr) with a seeded jack pose error, per jack clearance
               (``--clearances 5e-5,1e-4,3e-4`` sweeps it; default 0.1 mm)
faults         lqr on usb_nylon under tactile drops, latency, noise, gripper lag, arm error
all            controllers, velocities, cables and insertion, one report
=============  ==============================================================================

A condition that several suites share (LQR on usb_nylon at 0.025 m/s is in controllers,
velocities and cables) is seeded by the first of them (:func:`home_suite`): its trials are
the same runs in every table, and ``bench all`` runs them once.

Outputs in ``--out DIR``: ``trials/`` (one JSON per finished trial: reruns skip them),
``results.json``, ``report.md`` (mean ± std per condition, the command line, versions) and
PNG plots (the paper's three normalised metrics as grouped bars; top views of the gripper's
paths). ``--report FILE`` also writes the report there (e.g. ``docs/results.md``).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cabletree.bench.experiments import (
    Trial,
    aggregate,
    finished_trial_keys,
    plot_metrics,
    plot_trajectories,
    run_trials,
    write_report,
    write_results,
)
from cabletree.bench.speed import REFERENCE_S, cpu_model, machine_reference
from cabletree.cables import PAPER_CABLES
from cabletree.errors import ConfigError
from cabletree.faults import load_faults
from cabletree.runlog import atomic_write_text, check_writable

__all__ = ["SUITES", "PaperSuite", "Sweep", "home_suite"]

TRIAL_FN = "cabletree.bench.trials:run_trial"


@dataclass(frozen=True)
class Sweep:
    """A suite option listing values of one condition field: the suite's conditions are then
    repeated once per value (each keeps its seeds: they follow from the condition).

    Args:
        option: the command-line option, e.g. ``--clearances``.
        key: the condition field it sets, e.g. ``jack_clearance_m``.
        help: the option's help text.
    """

    option: str
    key: str
    help: str

    @property
    def dest(self) -> str:
        """The option's attribute on the parsed arguments."""
        return self.option.lstrip("-").replace("-", "_")


def _positive_floats(text: str) -> list[float]:
    """``"5e-5,1e-4"`` -> ``[5e-05, 0.0001]``; every value finite and > 0."""
    values = []
    for part in text.split(","):
        try:
            v = float(part)
        except ValueError:
            raise argparse.ArgumentTypeError(f"'{part}' is not a number") from None
        if not (v > 0 and v < float("inf")):
            raise argparse.ArgumentTypeError(f"{part} must be > 0")
        values.append(v)
    return values


@dataclass
class PaperSuite:
    """One experiment: a title, its conditions, and how many trials each gets by default."""

    name: str
    title: str
    conditions: list[dict[str, Any]]
    default_trials: int = 5
    by: tuple[str, ...] = ("controller", "cable", "speed_m_s")
    notes: list[str] = field(default_factory=list)
    sweep: Sweep | None = None
    cost: float = 1.0
    """Relative run time of one trial (:class:`~cabletree.bench.experiments.Trial`'s
    ``cost``: the costliest start first)."""

    @property
    def HELP(self) -> str:  # noqa: N802 - the suite protocol's name
        return f"the paper's experiment: {self.title}"

    def configure(self, parser: argparse.ArgumentParser) -> None:
        """Options of the suite."""
        configure_common(parser, self.default_trials)
        if self.sweep is not None:
            parser.add_argument(self.sweep.option, type=_positive_floats, default=None,
                                metavar="V[,V...]", help=self.sweep.help)

    def conditions_for(self, args: argparse.Namespace | None = None) -> list[dict[str, Any]]:
        """The conditions, repeated per value of the suite's sweep option if it was given."""
        values = getattr(args, self.sweep.dest, None) if self.sweep and args else None
        if not values:
            return [dict(c) for c in self.conditions]
        if self.sweep is None:
            raise ValueError(f"suite {self.name!r} sweeps no variable; it takes no values")
        return [{**c, self.sweep.key: v} for c in self.conditions for v in dict.fromkeys(values)]

    def trials(self, n: int, args: argparse.Namespace | None = None) -> list[Trial]:
        """The trials of this suite (with ``args``: its sweep option applied); a condition
        that an earlier suite of :data:`SUITES` also has keeps that suite's seeds
        (:func:`home_suite`)."""
        return [Trial(self.name, c, i, cost=self.cost, seed_suite=home_suite(c, self.name))
                for c in self.conditions_for(args) for i in range(n)]

    def run(self, args: argparse.Namespace) -> dict[str, Any]:
        """Run (or resume) the suite; write its outputs."""
        return run_suites([self], args)

    def summarise(self, result: dict[str, Any]) -> str:
        """A text table of the aggregates."""
        return summarise(result)


def home_suite(condition: dict[str, Any], suite: str) -> str | None:
    """The suite that seeds a condition shared by several paper suites.

    LQR on usb_nylon at 0.025 m/s is a row of the controllers, velocities and cables
    experiments alike; it is one experiment, so its trials are run once (``bench all``) and
    are the same runs in each table, and ``bench velocities`` alone gives the same numbers
    for it as ``bench all``.

    Args:
        condition: a condition of ``suite``.
        suite: the suite asking.

    Returns:
        The first suite in :data:`SUITES` with an equal condition, if that is not ``suite``
        itself; None otherwise, and for a suite not in :data:`SUITES` (the trial is seeded
        by ``suite``).
    """
    if suite not in SUITES:
        return None
    for name, other in SUITES.items():
        if condition in other.conditions:
            return None if name == suite else name
    return None


def configure_common(parser: argparse.ArgumentParser, default_trials: int) -> None:
    """Options shared by the trial-based suites."""
    parser.add_argument("--trials", type=int, default=default_trials,
                        help=f"trials per condition (default {default_trials})")
    parser.add_argument("--jobs", type=int, default=1, help="parallel workers (default 1)")
    parser.add_argument("--out", default="bench-out", help="results directory "
                        "(default bench-out; rerunning with the same one resumes)")
    parser.add_argument("--executor", choices=("local", "dask"), default="local",
                        help="local processes (default) or a dask.distributed cluster")
    parser.add_argument("--scheduler", default=None,
                        help="dask scheduler address (default: start a local cluster)")
    parser.add_argument("--report", default=None,
                        help="also write the report to this file (e.g. docs/results.md)")
    parser.add_argument("--max-time", type=float, default=150.0,
                        help="sim seconds after which a trial stops (default 150)")
    parser.add_argument("--faults", default=None, metavar="FILE",
                        help="a faults file (cabletree.faults) applied to every trial")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--reference-s", type=float, default=REFERENCE_S, metavar="S",
                        help="sim seconds of the speed suite's physics episode run on this "
                        "machine before and after the trials, to record how fast it ran "
                        f"(default {REFERENCE_S:g}; 0: not measured)")


def run_suites(suites: list[PaperSuite], args: argparse.Namespace) -> dict[str, Any]:
    """Run several suites into one results directory and one report.

    Returns:
        ``{"trials": [...], "aggregates": [...]}`` (the ``--json`` object).
    """
    if args.trials < 1:
        raise ConfigError(f"--trials must be >= 1, got {args.trials}")
    if args.jobs < 1:
        raise ConfigError(f"--jobs must be >= 1, got {args.jobs}")
    out = Path(args.out)
    extra = load_faults(args.faults).to_json() if getattr(args, "faults", None) else {}
    trials: list[Trial] = []
    for suite in suites:
        for t in suite.trials(args.trials, args):
            t.condition.setdefault("max_time_s", args.max_time)
            if extra:  # the file's faults under each condition's own
                t.condition["faults"] = {**extra, **t.condition.get("faults", {})}
            trials.append(t)
    reference_s = float(getattr(args, "reference_s", 0.0))
    if not (math.isfinite(reference_s) and reference_s >= 0):
        raise ConfigError(f"--reference-s must be a number of seconds >= 0, got {reference_s}")
    if args.report:  # found now, not after the trials
        check_writable(Path(args.report), "report")
    keys = {t.key for t in trials}
    reused = len(keys & finished_trial_keys(out))
    earlier = _earlier_runs(out)  # read before run_trials rewrites results.json
    machine: dict[str, Any] = {"cpu": cpu_model(), "cpus": os.cpu_count()}
    if reference_s > 0:
        machine["before"] = machine_reference(reference_s)
    start = time.perf_counter()
    records = run_trials(trials, TRIAL_FN, out, jobs=args.jobs, executor=args.executor,
                         scheduler=args.scheduler, progress=not args.no_progress)
    run = {"wall_time_s": time.perf_counter() - start, "trials_run": len(keys) - reused,
           "trials_reused": reused, "jobs": args.jobs, "executor": args.executor}
    if reference_s > 0:
        machine["after"] = machine_reference(reference_s)
    # every invocation on this directory, oldest first: a resume keeps the earlier runs' times
    runs = [*earlier, {**run, "machine": machine}]
    write_results(out, records, machine=machine, run=run, runs=runs)
    aggregates: list[dict[str, Any]] = []
    images: list[str] = []
    for suite in suites:
        recs = [r for r in records if r["suite"] == suite.name]
        agg = aggregate(recs, by=suite.by)
        for row in agg:
            row["suite"] = suite.name
        aggregates += agg
        images.append(plot_metrics(out, agg, suite.title, f"{suite.name}_metrics.png",
                                   keys=suite.by).name)
        traj = plot_trajectories(out, recs, suite.title, f"{suite.name}_trajectories.png",
                                 keys=suite.by)
        if traj is not None:
            images.append(traj.name)
    title = suites[0].title if len(suites) == 1 else "cabletree: the paper's experiments"
    notes = ([_machine_note(machine, run)] + [n for s in suites for n in s.notes]
             + _shared_notes(trials))
    report = write_report(out, title, aggregates, notes=notes, images=images,
                          trials=[r for r in records if r.get("inserted") is not None])
    if args.report:
        dest = Path(args.report)
        dest.parent.mkdir(parents=True, exist_ok=True)
        img_dir = dest.parent / f"{dest.stem}_images"
        img_dir.mkdir(exist_ok=True)
        text = report.read_text()
        for name in images:
            shutil.copy(out / name, img_dir / name)
            text = text.replace(f"]({name})", f"]({img_dir.name}/{name})")
        atomic_write_text(dest, text)
    return {"trials": records, "aggregates": aggregates, "machine": machine, "run": run}


def _earlier_runs(out: Path) -> list[dict[str, Any]]:
    """The ``runs`` list of the results directory's previous ``results.json`` (none if it is
    missing, unreadable or older than the field)."""
    try:
        runs = json.loads((out / "results.json").read_text(encoding="utf-8")).get("runs", [])
    except (OSError, ValueError, AttributeError):
        return []
    return [r for r in runs if isinstance(r, dict)] if isinstance(runs, list) else []


def _machine_note(machine: dict[str, Any], run: dict[str, Any]) -> str:
    """The report's line on the machine's speed and this run's wall time."""
    where = " (on this machine, the dask client)" if run["executor"] == "dask" else ""
    if "before" in machine:
        before, after = machine["before"], machine["after"]
        speed = (f"the simulator's physics ran {before['physics_real_time_factor']:.2f}x real "
                 f"time before the trials and {after['physics_real_time_factor']:.2f}x after"
                 f"{where} (`cabletree bench speed`'s episode, {before['reference_s']:g} s)")
    else:
        speed = "speed not measured (--reference-s 0)"
    return (f"Machine: {machine['cpu']}, {machine['cpus']} CPUs; {speed}. This run: "
            f"{_count(run['trials_run'], 'trial')} in {run['wall_time_s']:.0f} s of wall time "
            f"with {_count(run['jobs'], run['executor'] + ' job')} ({run['trials_reused']} "
            f"taken from an earlier run).")


def _count(n: int, noun: str) -> str:
    """``n`` and the noun, plural unless ``n`` is 1."""
    return f"{n} {noun}" + ("" if n == 1 else "s")


def _shared_notes(trials: list[Trial]) -> list[str]:
    """One report note per condition shown by a suite other than the one that seeds it."""
    shown: dict[tuple[str, str], list[str]] = {}
    for t in trials:
        if t.seed_suite is not None:
            names = shown.setdefault((_label(t.condition), t.home), [])
            if t.suite not in names:
                names.append(t.suite)
    return [f"Shared trials: {label} is run once, with the {home} suite's seeds, and shown "
            f"in the {' and '.join(names)} rows too." for (label, home), names in shown.items()]


def _label(condition: dict[str, Any]) -> str:
    return (f"{condition.get('controller')} on {condition.get('cable')} at "
            f"{condition.get('speed_m_s')} m/s")


def summarise(result: dict[str, Any]) -> str:
    """Aggregates as a text table."""
    lines = [f"{'suite':<12} {'controller':<18} {'cable':<17} {'speed':>6} {'n':>3} "
             f"{'followed':>9} {'dist/rg':>8} {'vel':>6} {'rg':>5} {'erg':>5} {'ins':>5} "
             f"{'fplug':>5} {'plug_err_mm':>11} {'maxF_N':>7}"]

    def f(row: dict[str, Any], key: str) -> str:
        v = row.get(key)
        return "-" if v is None else f"{v:.2f}"

    for r in result["aggregates"]:
        lines.append(f"{r.get('suite', ''):<12} {r.get('controller', '')!s:<18} "
                     f"{r.get('cable', '')!s:<17} {r.get('speed_m_s', 0) or 0:>6.3f} "
                     f"{r['trials']:>3} {f(r, 'followed_fraction'):>9} "
                     f"{f(r, 'distance_per_regrasp_norm'):>8} {f(r, 'velocity_norm'):>6} "
                     f"{f(r, 'regrasps'):>5} {f(r, 'emergency_regrasps'):>5} "
                     f"{f(r, 'inserted'):>5} {f(r, 'false_plug_detection'):>5} "
                     f"{_mm(r):>11} {_max_force(r):>7}")
    if "run" in result and "machine" in result:
        lines.append(_machine_note(result["machine"], result["run"]))
    return "\n".join(lines)


def _max_force(row: dict[str, Any]) -> str:
    """The largest tool force of any trial in the row, N, or '-'."""
    v = row.get("max_tcp_force_n_max")
    return "-" if v is None else f"{v:.1f}"


def _mm(row: dict[str, Any]) -> str:
    """The plug detector's mean error and largest |error| in mm, or '-'."""
    if row.get("plug_detect_error_m") is None:
        return "-"
    return (f"{row['plug_detect_error_m'] * 1e3:+.1f}/"
            f"{row.get('plug_detect_error_max_abs_m', float('nan')) * 1e3:.1f}")


FAULT_GRID: tuple[tuple[str, dict[str, float]], ...] = (
    ("none", {}),
    ("10% drops", {"tactile_drop": 0.1}),
    ("50 ms latency", {"tactile_latency_s": 0.05}),
    ("drops + latency", {"tactile_drop": 0.1, "tactile_latency_s": 0.05}),
    ("noise sigma 10", {"tactile_noise_sigma": 10.0}),
    ("gripper lag 30 ms", {"gripper_lag_s": 0.03}),
    ("arm tracking", {"arm_noise_m_s": 0.001, "arm_speed_scale": 0.95}),
)
"""``bench faults``: each case's name and :class:`~cabletree.faults.SimFaults` fields. The arm
case is a UR-class arm's speedL tracking (a few % slow, ~1 mm/s jitter); a harsher one (3 mm/s,
0.9 of the command) is a ``--faults`` file away and loses the cable more often."""


def _follow(controller: str, cable: str = "usb_nylon", speed: float = 0.025) -> dict[str, Any]:
    return {"tree": "follow_cable.yaml", "controller": controller, "cable": cable,
            "speed_m_s": speed}


SUITES: dict[str, PaperSuite] = {
    "controllers": PaperSuite(
        "controllers", "controllers on usb_nylon at 0.025 m/s",
        [_follow(c) for c in ("open-loop", "open-loop-regrasp", "p", "lqr")]),
    "velocities": PaperSuite(
        "velocities", "LQR on usb_nylon at several speeds",
        [_follow("lqr", speed=v) for v in (0.025, 0.045, 0.065, 0.085)]),
    "cables": PaperSuite(
        "cables", "LQR at 0.025 m/s on the paper's cables",
        [_follow("lqr", cable=c) for c in PAPER_CABLES]),
    "insertion": PaperSuite(
        "insertion", "headphone cable: follow, feel the plug, insert",
        [{"tree": "headphone_insertion.yaml", "controller": "lqr", "cable": "headphone",
          "speed_m_s": 0.025, "jack_clearance_m": c, "jack_pose_error_m": 5e-4}
         for c in (1e-4,)],
        default_trials=20, by=("controller", "cable", "speed_m_s", "jack_clearance_m"),
        notes=["Insertion: jack calibrated with a seeded 0.5 mm (std) pose error; success is "
               "the simulator's judgement that the pin is seated."],
        sweep=Sweep("--clearances", "jack_clearance_m",
                    "radial jack clearances to sweep, metres, comma-separated (default "
                    "0.0001; e.g. 5e-5,1e-4,3e-4: --trials trials at each)"),
        cost=1.5),  # ~75 s simulated against ~50 s for a follow; bench all runs them first
    "faults": PaperSuite(
        "faults", "LQR on usb_nylon under injected faults",
        [{**_follow("lqr"), "fault": name, "faults": opts} for name, opts in FAULT_GRID],
        by=("controller", "cable", "speed_m_s", "fault"),
        notes=["Faults (cabletree.faults.SimFaults): tactile frame drops, tactile latency and "
               "image noise on both sensors; gripper commands delayed on their way to the "
               "servo; arm tracking: the realised TCP velocity is a share of the command plus "
               "a random error (0.1 s correlation)."]),
}
"""The paper's suites (and the faults suite) by name."""


class _AllSuite:
    """``bench all``: the four experiments of the paper into one results directory."""

    HELP = "the paper's experiments: controllers, velocities, cables and insertion"
    parts = ("controllers", "velocities", "cables", "insertion")

    def configure(self, parser: argparse.ArgumentParser) -> None:
        configure_common(parser, 5)

    def run(self, args: argparse.Namespace) -> dict[str, Any]:
        return run_suites([SUITES[p] for p in self.parts], args)

    def summarise(self, result: dict[str, Any]) -> str:
        return summarise(result)


ALL = _AllSuite()

CONTROLLERS = SUITES["controllers"]
VELOCITIES = SUITES["velocities"]
CABLES = SUITES["cables"]
INSERTION = SUITES["insertion"]
FAULTS = SUITES["faults"]
