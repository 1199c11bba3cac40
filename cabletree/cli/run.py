"""``cabletree run | check | show | list``: task trees from the command line."""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable, Sequence
from typing import Any

from cabletree.errors import CabletreeError, Location, TreeError

__all__ = ["add_jack_arguments", "add_parser", "add_run_arguments"]


FAULT_FLAGS = (
    ("--tactile-drop", "tactile_drop", "P", "probability that a tactile frame is lost (default 0)"),
    ("--tactile-latency", "tactile_latency_s", "S", "extra tactile latency, seconds (default 0)"),
    ("--tactile-noise", "tactile_noise_sigma", "SIGMA",
     "extra image noise, grey levels (default 0)"),
    ("--gripper-lag", "gripper_lag_s", "S",
     "delay before a gripper command reaches the servo (default 0)"),
    ("--arm-noise", "arm_noise_m_s", "M_S",
     "std. dev. of a random TCP velocity error, m/s (default 0)"),
    ("--arm-speed-scale", "arm_speed_scale", "X",
     "share of the commanded TCP velocity the arm realises (default 1)"),
)
"""``run``'s single-fault flags: flag, :class:`~cabletree.faults.SimFaults` field, metavar, help."""


def add_run_arguments(p: argparse.ArgumentParser) -> None:
    """The arguments every command that runs a tree takes (``run``, ``hil``)."""
    from cabletree.skills.context import CONTROLLERS

    p.add_argument("tree", help="tree file (YAML or BehaviorTree.CPP XML)")
    p.add_argument("--tree-name", metavar="NAME", help="tree of the file to run (default: main)")
    p.add_argument("--cable", default="headphone", metavar="NAME|FILE",
                   help="cable preset or cable file (default: headphone)")
    p.add_argument("--controller", choices=CONTROLLERS, default="lqr",
                   help="pose controller for following (default: lqr)")
    p.add_argument("--speed", type=float, default=0.025, metavar="M_S",
                   help="following speed, m/s (default: 0.025)")
    p.add_argument("--seed", type=int, default=0, help="seed of the episode (default: 0)")
    p.add_argument("--max-time", type=float, default=600.0, metavar="S",
                   help="stop after this much backend time (default: 600 s)")
    p.add_argument("--log", metavar="DIR", help="write a run log (ticks + summary) to DIR")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--verbose", action="store_true",
                   help="print the tree's status (ascii snapshot) once a second of backend time")
    p.add_argument("--groot", type=int, nargs="?", const=1667, metavar="PORT",
                   help="serve the running tree to Groot2's monitor on PORT (default 1667; "
                        "PORT+1 is taken too)")


def add_jack_arguments(group: argparse._ArgumentGroup) -> None:
    """The simulated jack's set-up (``run``, ``hil``)."""
    group.add_argument("--jack-clearance", type=float, default=1e-4, metavar="M",
                       help="radial clearance of the jack's bore (default 0.0001)")
    group.add_argument("--jack-error", type=float, default=0.0, metavar="M",
                       help="std. dev. of the seeded jack pose error (default 0)")


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register ``run``, ``check``, ``show`` and ``list``."""
    from cabletree.backends.factory import BACKENDS

    p = subparsers.add_parser(
        "run", help="run a task tree on the simulator or the robot",
        description="Load and validate a task tree, open the backend, tick the tree at the "
        "control rate until it ends, bring the robot to a safe stop and print a summary. "
        "Exit 0 on success, 1 when the task failed or timed out, 2 on a user error, "
        "130 on Ctrl-C, 143 on SIGTERM, 129 on SIGHUP (each stops the robot first).")
    add_run_arguments(p)
    p.add_argument("--backend", default="sim", metavar="NAME",
                   help=f"{', '.join(BACKENDS)} or a plugin's backend (cabletree list); "
                        f"default: sim")
    p.add_argument("--gui", action="store_true", help="show the PyBullet GUI (sim)")
    p.add_argument("--hardware", metavar="FILE", help="hardware configuration (real backend)")
    p.add_argument("--dry-run", action="store_true",
                   help="real backend: grippers and sensors live, the arm read but sent no "
                        "motion (each withheld command counted in the summary, and written to "
                        "DIR/arm_commands.jsonl with --log DIR)")
    p.add_argument("--speed-fraction", type=float, metavar="F",
                   help="real backend: set the robot's speed slider to F (0 < F <= 1) for a "
                        "first run")
    p.add_argument("--record", metavar="FILE.mp4",
                   help="record a video of the scene beside both tactile images (sim)")
    faults = p.add_argument_group("sim faults and set-up")
    faults.add_argument("--faults", metavar="FILE",
                        help="a faults file (YAML; see cabletree.faults): the flags below "
                             "override its fields")
    for flag, field, metavar, text in FAULT_FLAGS:
        faults.add_argument(flag, dest=field, type=float, metavar=metavar, help=text)
    add_jack_arguments(faults)
    p.set_defaults(func=_run)

    p = subparsers.add_parser(
        "check", help="validate tree files",
        description="Validate tree files and everything they import. Exit 0, or 2 with one "
        "'file:line:col: message' line per problem.")
    p.add_argument("trees", nargs="+", metavar="TREE", help="tree files")
    p.set_defaults(func=_check)

    p = subparsers.add_parser("show", help="print a tree (ascii, or Graphviz dot)",
                              description="Print a validated tree as ascii art or as dot.")
    p.add_argument("tree", help="tree file")
    p.add_argument("--tree-name", metavar="NAME", help="tree of the file (default: main)")
    p.add_argument("--dot", action="store_true", help="print Graphviz dot instead")
    p.add_argument("--ports", action="store_true",
                   help="also list each behaviour's parameters and its ports' blackboard keys")
    p.set_defaults(func=_show)

    p = subparsers.add_parser(
        "list", help="the registered behaviours, backends and device kinds, and their origins",
        description="The behaviours tree files can name (params, ports, skills), the backends "
        "and device kinds, and where each comes from: cabletree, an installed plugin's entry "
        "point, or a --plugin module.")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_list)


# ----------------------------------------------------------------------------- check / show


def _check(args: argparse.Namespace) -> int:
    from cabletree.trees import load_trees

    problems: list[tuple[Location, str]] = []
    for path in args.trees:
        try:
            trees = load_trees(path)
            for name in trees.trees:  # a dry build catches constants passed through subtrees
                trees.build(None, name)
        except TreeError as exc:
            problems.extend(exc.problems)
            continue
        main = f", main '{trees.main}'" if trees.main else ""
        print(f"{path}: ok ({len(trees.trees)} trees{main})")
    if problems:
        raise TreeError(problems)
    return 0


def _show(args: argparse.Namespace) -> int:
    import py_trees

    from cabletree.behaviours.registry import RobotBehaviour
    from cabletree.trees import load_trees

    root = load_trees(args.tree).build(None, args.tree_name)
    if args.dot:
        print(py_trees.display.dot_tree(root).to_string())
    else:
        print(py_trees.display.ascii_tree(root), end="")
    if args.ports:
        print("\nbehaviours:")
        for node in root.iterate():
            if not isinstance(node, RobotBehaviour):
                continue
            params = ", ".join(f"{k}={v!r}" for k, v in node.params.items())
            print(f"  {node.name} [{type(node).__name__}] {params}")
            for port in (*node.input_ports(), *node.output_ports()):
                arrow = "<-" if port in node.input_ports() else "->"
                print(f"      {port} {arrow} {node._get_blackboard_key(port)}")
    return 0


# ----------------------------------------------------------------------------- list


def _list(args: argparse.Namespace) -> int:
    from cabletree.behaviours import registry
    from cabletree.plugins import GROUPS, kinds, loaded_plugins
    from cabletree.trees import COMPOSITES, DECORATORS

    specs = [registry.get(n) for n in registry.names()]
    groups = {g: kinds(g) for g in GROUPS if g != "behaviours"}
    if args.json:
        print(json.dumps({
            "behaviours": [s.to_json() for s in specs],
            "composites": {k: [o.name for o in v] for k, v in COMPOSITES.items()},
            "decorators": {k: [o.name for o in v] for k, v in DECORATORS.items()},
            **{g: [{"name": k.name, "origin": k.origin,
                    "target": k.target if isinstance(k.target, str)
                    else f"{k.target.__module__}.{k.target.__qualname__}"}
                   for k in sorted(found.values(), key=lambda k: k.name)]
               for g, found in groups.items()},
            "plugins": loaded_plugins(),
        }, default=_jsonable))
        return 0
    for s in specs:
        origin = "" if s.origin == "cabletree" else f" [from {s.origin}]"
        print(f"{s.name} ({s.kind}): {s.doc}{origin}")
        for p in s.params:
            default = "required" if p.required else f"= {p.default!r}"
            print(f"    param {p.name}: {p.type_text()} {default}  {p.doc}")
        for port in s.ports():
            req = " (required)" if port.must_be_wired else ""
            print(f"    port  {port.direction:<3} {port.name}: "
                  f"{registry.type_name(port.info.data_type)}{req}  {port.info.description}")
        if s.skills:
            print(f"    skills: {', '.join(s.skills)}")
    print("composites: " + ", ".join(COMPOSITES) + "; decorators: " + ", ".join(DECORATORS))
    for group, found in groups.items():
        print(f"{group.replace('_', ' ')}: " + ", ".join(
            k.name + ("" if k.origin == "cabletree" else f" [from {k.origin}]")
            for k in sorted(found.values(), key=lambda k: k.name)))
    return 0


def _jsonable(value: Any) -> Any:
    if isinstance(value, tuple):
        return list(value)
    return str(value)


# ----------------------------------------------------------------------------- run


def _run(args: argparse.Namespace, observers: Sequence[Callable[..., None]] = (),
         finish: Callable[[Any], dict[str, Any]] | None = None) -> int:
    """Run a tree (``cabletree run``).

    Args:
        args: the parsed command line.
        observers: called after every tick as ``observer(tree, context, t)``, before the
            command's own (``hil`` watches its world's real-time lag here).
        finish: called with the result before it is printed; may amend it, and returns
            fields to add to its JSON object (``hil``: its counters, the simulator's truth).

    Returns:
        The exit status.
    """
    from cabletree.backends.factory import open_backend
    from cabletree.cables import load_cable
    from cabletree.errors import ConfigError
    from cabletree.runlog import RunLog
    from cabletree.skills.context import RobotContext, RunConfig
    from cabletree.trees import load_trees
    from cabletree.trees.runner import run_tree

    if not (args.speed > 0):
        raise ConfigError(f"--speed must be > 0, got {args.speed}")
    speed_fraction = getattr(args, "speed_fraction", None)
    dry_run = bool(getattr(args, "dry_run", False))
    if speed_fraction is not None and not (math.isfinite(speed_fraction)
                                           and 0.0 < speed_fraction <= 1.0):
        raise ConfigError(f"--speed-fraction must be in (0, 1], got {speed_fraction:g}")
    if not (args.max_time > 0 and math.isfinite(args.max_time)):
        raise ConfigError(f"--max-time must be a finite number of seconds > 0, got "
                          f"{args.max_time}")
    trees = load_trees(args.tree)
    cable = load_cable(args.cable)
    config = RunConfig(controller=args.controller, speed_m_s=args.speed, cable=cable,
                       seed=args.seed)
    context = RobotContext(None, config)
    # Build before opening the robot: a tree whose skills are missing is refused up front.
    root = trees.build(context, args.tree_name)
    name = args.tree_name or trees.main or ""
    log = None
    if args.log:
        log = RunLog(args.log, meta={"tree": args.tree, "tree_name": name, "cable": cable.name,
                                     "seed": args.seed, "controller": args.controller,
                                     "speed_m_s": args.speed, "backend": args.backend,
                                     "argv": sys.argv[1:]})
    sim_options = _sim_options(args)
    observers = list(observers)
    if args.verbose:
        from cabletree.viz import StatusPrinter

        observers.append(StatusPrinter())
    result = None
    withheld: list[dict[str, Any]] | None = None
    real_options: dict[str, Any] = {}
    if dry_run or speed_fraction is not None:
        real_options = {"dry_run": dry_run, "speed_fraction": speed_fraction}
    try:
        with open_backend(args.backend, cable=cable, seed=args.seed, gui=args.gui,
                          hardware=args.hardware, sim_options=sim_options,
                          **real_options) as backend:
            context.backend = backend
            faults = getattr(backend, "faults", None)
            if dry_run:
                withheld = backend.arm.commands  # the dry arm's record, read after the run
            if args.record:
                from cabletree.viz import VideoRecorder

                observers.append(VideoRecorder(args.record, context))
            groot_port = getattr(args, "groot", None)
            if groot_port is not None:
                from cabletree.trees.groot import GrootMonitor

                observers.append(GrootMonitor(root, name, groot_port))
                print(f"cabletree: Groot2 monitor on port {groot_port} (connect Groot2's "
                      f"monitor to this host, port {groot_port})", file=sys.stderr)
            try:
                result = run_tree(root, context, max_time_s=args.max_time, log=log,
                                  tree_name=name, observers=observers)
            finally:
                for observer in observers:
                    close = getattr(observer, "close", None)
                    if close is not None:
                        close()
    except CabletreeError as exc:
        if result is None:
            raise
        # closing the robot after the run failed as well (a faulted part refuses its safe
        # state): the run's own fault comes first, the summary is still printed
        if result.exception is None:
            result.status, result.exception = "error", exc
            result.error = f"{type(exc).__name__}: {exc}"
    if log is not None:
        log.close()
    if result.exception is not None and not isinstance(result.exception, CabletreeError):
        raise result.exception  # a bug, not a user error: keep its traceback
    extra = finish(result) if finish is not None else {}
    out = result.to_json()
    out["backend"] = args.backend
    if speed_fraction is not None:
        out["speed_fraction"] = speed_fraction
    if withheld is not None:
        out["dry_run"] = _dry_run_summary(withheld, args.log)
    if faults is not None:
        out["faults"] = faults.to_json()  # the injected faults (sim), beyond none
    out.update(extra)
    if args.json:
        print(json.dumps(out))
    else:
        _print_summary(result)
        if "hil" in out:
            _print_hil(out["hil"])
        if "dry_run" in out:
            counts = ", ".join(f"{n} {c}" for c, n in out["dry_run"]["by_command"].items())
            print(f"  dry run: the arm was sent no motion; withheld {counts or 'nothing'}")
    if result.exception is not None:
        raise result.exception  # a user-level error (safety stop, hardware): exit 2
    if result.status == "interrupted":
        return 128 + (result.exit_signal or 2)
    return {"success": 0}.get(result.status, 1)


def _dry_run_summary(withheld: list[dict[str, Any]], log_dir: str | None) -> dict[str, Any]:
    """The withheld arm commands counted by kind; written out one JSON line each with --log."""
    from collections import Counter
    from pathlib import Path

    summary: dict[str, Any] = {"withheld_commands": len(withheld),
                               "by_command": dict(Counter(c["cmd"] for c in withheld))}
    if log_dir:
        path = Path(log_dir) / "arm_commands.jsonl"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text("".join(json.dumps(c) + "\n" for c in withheld))
        summary["file"] = str(path)
    return summary


def _sim_options(args: argparse.Namespace) -> dict[str, Any]:
    """The sim's fault and set-up options from the command line (validated)."""
    from cabletree.errors import ConfigError
    from cabletree.faults import FAULT_BOUNDS, SimFaults, load_faults

    given = {field: (flag, getattr(args, field)) for flag, field, _, _ in FAULT_FLAGS}
    checks = [("--jack-clearance", args.jack_clearance, 0.0, 0.01),
              ("--jack-error", args.jack_error, 0.0, 0.05)]
    checks += [(flag, value, *FAULT_BOUNDS[field]) for field, (flag, value) in given.items()
               if value is not None]
    for flag, value, lo, hi in checks:
        if not (lo <= value <= hi):
            raise ConfigError(f"{flag} must be in [{lo:g}, {hi:g}], got {value:g}")
    faults = load_faults(args.faults) if args.faults else SimFaults()
    faults = faults.merged(**{field: value for field, (_, value) in given.items()})
    return {"faults": faults, "jack_clearance_m": args.jack_clearance,
            "jack_pose_error_m": args.jack_error}


def _print_hil(hil: dict[str, Any]) -> None:
    print(f"  hil: {hil['rtde_commands']} RTDE packages, {hil['servo_packets']} servo packets, "
          f"{hil['camera_frames']} camera frames, real-time factor "
          f"{hil['realtime_factor']:.2f} (largest lag {hil['max_lag_s'] * 1e3:.0f} ms)")


def _print_summary(result: Any) -> None:
    def fmt(value: Any, unit: str = "", digits: int = 3) -> str:
        if value is None:
            return "-"
        if isinstance(value, float):
            return f"{value:.{digits}f}{unit}"
        return f"{value}{unit}"

    print(f"{result.tree or 'tree'}: {result.status.upper()} after {result.sim_time_s:.2f} s "
          f"(backend clock), {result.wall_time_s:.2f} s wall, {result.ticks} ticks")
    print(f"  cable {result.cable}, controller {result.controller}, seed {result.seed}")
    print(f"  followed fraction {fmt(result.followed_fraction)}, regrasps {result.regrasps}, "
          f"emergency regrasps {result.emergency_regrasps}")
    print(f"  distance per regrasp {fmt(result.distance_per_regrasp_m, ' m')}, mean speed "
          f"{fmt(result.mean_speed_m_s, ' m/s', 4)}")
    print(f"  plug detected {result.plug_detected}, inserted {fmt(result.inserted)}")
    for name in ("follow", "regrasp", "align", "insert"):
        if name in result.messages:
            print(f"  {name}: {result.messages[name]}")
    if result.error:
        print(f"  error: {result.error}")
