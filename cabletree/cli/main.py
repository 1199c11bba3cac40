"""The ``cabletree`` program: its parser and its exit statuses.

Each command group is a module of :mod:`cabletree.cli` (the benchmarks' and the viewer's live
with their code, :mod:`cabletree.bench` and :mod:`cabletree.viz`) exposing
``add_parser(subparsers)``, which registers its parsers and sets ``func``
(``args -> exit code``). This module lists them, parses the arguments and turns user errors
into one clear message and exit status 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from cabletree import __version__
from cabletree.errors import CabletreeError, TreeError

__all__ = ["build_parser", "main"]

COMMAND_MODULES: tuple[str, ...] = ("cabletree.cli.run", "cabletree.cli.export",
                                     "cabletree.cli.model", "cabletree.bench",
                                     "cabletree.viz", "cabletree.cli.hardware",
                                     "cabletree.cli.calibrate", "cabletree.cli.hil",
                                     "cabletree.cli.cables")
"""Modules that add subcommands, in the order ``--help`` lists them."""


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

