"""The ``cabletree`` command line (docs/reference/cli.md).

Each subcommand lives with the code it drives and exposes ``add_parser(subparsers)``, which
registers its parser and sets ``func`` (``args -> exit code``). This module lists them, parses
the arguments and turns user errors into one clear message and exit status 2.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
from collections.abc import Sequence
from dataclasses import asdict

from cabletree import __version__
from cabletree.errors import CabletreeError, TreeError

__all__ = ["build_parser", "main"]

COMMAND_MODULES: tuple[str, ...] = ("cabletree.run_cli", "cabletree.control_cli", "cabletree.bench",
                                     "cabletree.viz", "cabletree.hardware_cli",
                                     "cabletree.hil_cli")
"""Modules that add subcommands, in the order ``--help`` lists them."""


def _add_cables(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "cables", help="list the cable presets, or validate and show cable files",
        description="Without arguments: the presets. With files or names: each one, validated.")
    p.add_argument("cable", nargs="*", help="preset names or cable YAML files")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_run_cables)


def _run_cables(args: argparse.Namespace) -> int:
    from cabletree.cables import PRESETS, load_cable

    cables = [load_cable(c) for c in args.cable] if args.cable else list(PRESETS.values())
    if args.json:
        print(json.dumps({"cables": [asdict(c) for c in cables]}))
        return 0
    print(f"{'name':<18} {'length':>7} {'diam.':>7} {'density':>9} {'EI':>9} {'mu':>5}  plug")
    for c in cables:
        plug = f"{c.plug.diameter_m * 1e3:.1f} mm pin" if c.plug else "-"
        print(f"{c.name:<18} {c.length_m:>5.2f} m {c.diameter_m * 1e3:>4.1f} mm "
              f"{c.linear_density_kg_per_m * 1e3:>5.1f} g/m {c.bending_stiffness_nm2:>9.1e} "
              f"{c.friction:>5.2f}  {plug}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every registered subcommand."""
    parser = argparse.ArgumentParser(
        prog="cabletree",
        description="Tactile cable following and plug insertion with a tactile-reactive "
        "gripper: task trees on a PyBullet simulator or real hardware.",
    )
    parser.add_argument("--version", action="version", version=f"cabletree {__version__}")
    subparsers = parser.add_subparsers(title="commands", metavar="COMMAND")
    for module_name in COMMAND_MODULES:
        importlib.import_module(module_name).add_parser(subparsers)
    _add_cables(subparsers)
    for sub in subparsers.choices.values():
        sub.add_argument("--plugin", action="append", default=[], metavar="MODULE_OR_FILE",
                         help="load a plugin that is not installed (a module name or a .py "
                              "file; repeatable): its behaviours, backends and device kinds")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line.

    Args:
        argv: arguments without the program name (default: ``sys.argv[1:]``).

    Returns:
        The exit status: 0 success, 1 task failed, 2 user error, 130 interrupted (Ctrl-C),
        143 on SIGTERM, 129 on SIGHUP.
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    func = getattr(args, "func", None)
    if func is None:
        parser.print_help()
        return 0
    from cabletree.signals import exit_status, terminate_as_interrupt

    try:
        with terminate_as_interrupt():
            _load_plugins(getattr(args, "plugin", []))
            return int(func(args) or 0)
    except TreeError as exc:
        print(str(exc), file=sys.stderr)
        return 2
    except CabletreeError as exc:
        print(f"cabletree: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:
        print(f"cabletree: interrupted ({exc or 'SIGINT'})", file=sys.stderr)
        return exit_status(exc)
    except BrokenPipeError:
        return 0


def _load_plugins(specs: Sequence[str]) -> None:
    """Load the installed plugins, then each ``--plugin``."""
    from cabletree.plugins import load_entry_points, load_plugin

    load_entry_points()
    for spec in specs:
        load_plugin(spec)


if __name__ == "__main__":
    sys.exit(main())
