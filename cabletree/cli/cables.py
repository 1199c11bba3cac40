"""``cabletree cables``: the cable presets, and cable files validated."""

from __future__ import annotations

import argparse
import json
from dataclasses import asdict

__all__ = ["add_parser"]


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register ``cables``."""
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
