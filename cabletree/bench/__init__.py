"""``cabletree bench SUITE``: experiments and measurements.

A suite is a module (or a ``module:object``) listed in :data:`SUITES` that provides:

- ``HELP``: one line for ``--help``;
- ``configure(parser)``: adds the suite's own options (the common ones are already there);
- ``run(args) -> dict``: runs the suite and returns its JSON-able result;
- ``summarise(result) -> str``: the human-readable report printed without ``--json``.

The ``bench`` command parses the options, runs the suite and prints either the summary or one
JSON object (``--json``).
"""

from __future__ import annotations

import argparse
import importlib
import json
from types import ModuleType

__all__ = ["SUITES", "add_common_options", "add_parser", "load_suite"]

SUITES: dict[str, str] = {"perception": "cabletree.bench.perception",
                          "speed": "cabletree.bench.speed",
                          "controllers": "cabletree.bench.paper:CONTROLLERS",
                          "velocities": "cabletree.bench.paper:VELOCITIES",
                          "cables": "cabletree.bench.paper:CABLES",
                          "insertion": "cabletree.bench.paper:INSERTION",
                          "faults": "cabletree.bench.paper:FAULTS",
                          "all": "cabletree.bench.paper:ALL"}
"""Suite name -> module implementing it."""


def load_suite(name: str) -> ModuleType:
    """The module (or ``module:object``) implementing a registered suite."""
    module, _, attr = SUITES[name].partition(":")
    loaded = importlib.import_module(module)
    return getattr(loaded, attr) if attr else loaded


def add_common_options(parser: argparse.ArgumentParser) -> None:
    """The options every suite takes."""
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--seed", type=int, default=0, help="base seed (default 0)")


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register ``bench`` and one sub-parser per suite."""
    bench = subparsers.add_parser("bench", help="run experiments and measurements",
                                  description=__doc__.split("\n\n")[0])
    suites = bench.add_subparsers(title="suites", metavar="SUITE", required=True)
    for name in SUITES:
        module = load_suite(name)
        p = suites.add_parser(name, help=module.HELP, description=module.HELP)
        add_common_options(p)
        module.configure(p)
        p.set_defaults(func=_run, suite_module=module)


def _run(args: argparse.Namespace) -> int:
    module = args.suite_module
    result = module.run(args)
    if args.json:
        print(json.dumps(result, default=float))
    else:
        print(module.summarise(result))
    return 0
