"""Branch a simulated run where a behaviour starts, and finish it once per variant.

A tracing tool for developers (Linux: it forks). The run goes as ``cabletree run`` would, up
to the first tick on which the behaviour named ``--at`` is the tree's tip; there the process
forks once per variant, each child changes what its variant says and runs on to the end, and
each writes one JSON line: the variant and the fields of a benchmark trial
(:func:`cabletree.bench.trials.run_trial`: ``run --json``'s and the trajectory). Everything
before the branch is simulated once, and every child starts from the very same state, so two
variants differ only by what they change (two empty variants give the same line but for the
wall time).

A variant is a JSON object with any of:

- ``"params": {NODE: {...}}``: update the named behaviours' parameters (for behaviours that
  have not started yet, or with ``"restart"``);
- ``"skill": {NODE: {ATTR: VALUE}}``: set attributes on the running behaviour's skill (class
  constants such as ``InsertSkill.RESEAT_LIFT_M``; the behaviour must have started: give the
  ``--at`` behaviour);
- ``"restart": true``: begin the ``--at`` behaviour again with its (updated) parameters.

Example (the plug's reseat lift, on one insertion trial)::

    python tools/branch_trial.py trees/headphone_insertion.yaml --seed 2105928161 \\
        --jack-clearance 1e-4 --jack-error 5e-4 --at InsertPlug \\
        --variants '[{}, {"skill": {"InsertPlug": {"RESEAT_LIFT_M": 0.0005}}}]' --out v.jsonl
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Any


def _find(node: Any, name: str) -> Any:
    if node.name == name:
        return node
    for child in getattr(node, "children", None) or []:
        found = _find(child, name)
        if found is not None:
            return found
    return None


def _apply(root: Any, at: str, variant: dict[str, Any]) -> None:
    for name, params in (variant.get("params") or {}).items():
        node = _find(root, name)
        if node is None:
            raise SystemExit(f"branch_trial: no behaviour named '{name}' in the tree")
        node.params.update(params)
    for name, attrs in (variant.get("skill") or {}).items():
        node = _find(root, name)
        skill = getattr(node, "skill", None)
        if skill is None:
            raise SystemExit(f"branch_trial: behaviour '{name}' has no running skill")
        for key, value in attrs.items():
            setattr(skill, key, value)
    if variant.get("restart"):
        node = _find(root, at)
        node.begin(node.skill)


def main(argv: list[str] | None = None) -> int:
    """Run the branched trial (see the module docstring); returns the exit code."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("tree", type=Path)
    ap.add_argument("--at", required=True, help="behaviour name to branch at")
    ap.add_argument("--variants", required=True, help="JSON list of variants")
    ap.add_argument("--out", required=True, type=Path, help="JSON lines, one per variant")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cable", default=None,
                    help="cable preset or file (default: headphone for a headphone tree, "
                         "else usb_nylon)")
    ap.add_argument("--controller", default="lqr")
    ap.add_argument("--speed", type=float, default=0.025)
    ap.add_argument("--jack-clearance", type=float, default=1e-4)
    ap.add_argument("--jack-error", type=float, default=0.0)
    ap.add_argument("--max-time", type=float, default=150.0)
    ap.add_argument("--jobs", type=int, default=2, help="children at once")
    args = ap.parse_args(argv)
    try:
        variants = json.loads(args.variants)
    except json.JSONDecodeError as exc:
        ap.error(f"--variants is not JSON: {exc}")
    if not isinstance(variants, list) or not all(isinstance(v, dict) for v in variants):
        ap.error("--variants must be a JSON list of objects")

    from cabletree.bench.trials import run_trial
    from cabletree.errors import CabletreeError

    condition = {"tree": str(args.tree), "controller": args.controller,
                 "cable": args.cable or ("headphone" if "headphone" in args.tree.name
                                         else "usb_nylon"),
                 "speed_m_s": args.speed, "max_time_s": args.max_time,
                 "jack_clearance_m": args.jack_clearance, "jack_pose_error_m": args.jack_error}
    state: dict[str, Any] = {"branched": False, "variant": None}

    def observer(tree: Any, ctx: Any, t: float) -> None:
        if state["branched"]:
            return
        tip = tree.tip()
        if tip is None or tip.name != args.at:
            return
        state["branched"] = True
        children: list[int] = []
        for variant in variants:
            if len(children) >= max(1, args.jobs):
                os.waitpid(children.pop(0), 0)
            pid = os.fork()
            if pid == 0:
                state["variant"] = variant
                _apply(tree.root, args.at, variant)
                return
            children.append(pid)
        for pid in children:
            os.waitpid(pid, 0)
        os._exit(0)

    try:
        out = run_trial(condition, args.seed, observers=[observer])
    except (CabletreeError, OSError) as exc:
        print(f"branch_trial: {exc}", file=sys.stderr)
        return 2
    if state["variant"] is None:
        print(f"branch_trial: '{args.at}' never ran", file=sys.stderr)
        return 2
    out["variant"] = state["variant"]
    with args.out.open("a") as f:
        f.write(json.dumps(out) + "\n")
    sys.stdout.flush()
    os._exit(0)


if __name__ == "__main__":
    sys.exit(main())
