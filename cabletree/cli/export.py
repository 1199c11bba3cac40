"""``cabletree export``: trees as BehaviorTree.CPP v4 XML, or the node palette, for Groot2."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from cabletree.errors import ConfigError

__all__ = ["add_parser"]

FORMATS = ("btcpp", "palette")


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register ``export``."""
    p = subparsers.add_parser(
        "export", help="write trees as BehaviorTree.CPP XML (Groot2), or the node palette",
        description="Write a validated tree file and everything it imports as one "
        "BehaviorTree.CPP v4 XML document (--format btcpp), with a <TreeNodesModel> declaring "
        "every cabletree node it uses, so Groot2 opens it with its palette; or write the "
        "<TreeNodesModel> of every registered behaviour alone (--format palette). The XML "
        "loads back wherever a tree file goes (run, check, show, hil).")
    p.add_argument("tree", nargs="?", help="tree file (YAML or XML); not for --format palette")
    p.add_argument("--format", choices=FORMATS, default="btcpp",
                   help="btcpp: the trees; palette: the node models alone (default: btcpp)")
    p.add_argument("--out", metavar="FILE", help="write to FILE (default: standard output)")
    p.set_defaults(func=_export)


def _export(args: argparse.Namespace) -> int:
    from cabletree.trees import load_trees
    from cabletree.trees.btcpp_export import export_btcpp, export_palette

    if args.format == "palette":
        if args.tree is not None:
            raise ConfigError("--format palette takes no tree file")
        text = export_palette()
    else:
        if args.tree is None:
            raise ConfigError("export needs a tree file (or --format palette)")
        trees = load_trees(args.tree)
        for name in trees.trees:  # a dry build catches constants passed through subtrees
            trees.build(None, name)
        text = export_btcpp(trees.trees, trees.main)
    if args.out:
        try:
            Path(args.out).write_text(text, encoding="utf-8")
        except OSError as exc:
            raise ConfigError(f"cannot write: {exc.strerror}", args.out) from None
    else:
        sys.stdout.write(text)
    return 0
