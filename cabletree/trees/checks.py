"""The verify phase: checks across the parsed trees of a file and its imports.

Subtree references must name known trees and match their declared ports, references must not
form cycles, every tree must stay within the size and depth limits once its subtrees are
expanded, and ``main`` must name a tree. Each check adds its problems to a list.
"""

from __future__ import annotations

from cabletree.errors import Location, did_you_mean
from cabletree.trees.spec import (
    MAX_TREE_DEPTH,
    MAX_TREE_NODES,
    NodeSpec,
    ParsedTrees,
    Problem,
    TreeDef,
)

__all__ = ["check_cycles", "check_main", "check_references", "check_sizes", "verify"]


def check_references(trees: dict[str, TreeDef], problems: list[Problem]) -> None:
    """Every subtree reference names a tree and wires its declared ports correctly."""
    for tree in trees.values():
        if tree.root is None:
            continue
        for node in tree.root.walk():
            if node.kind != "subtree":
                continue
            target = trees.get(node.target)
            where = node.options["target_loc"]
            if target is None:
                problems.append((where, f"unknown subtree '{node.target}'"
                                 f"{did_you_mean(node.target, trees)}"))
                continue
            for port_name, value in node.ports.items():
                declared = target.ports.get(port_name)
                if declared is None:
                    names = ", ".join(target.ports) or "none"
                    problems.append((value.loc, f"subtree '{target.name}' declares no port "
                                     f"'{port_name}'{did_you_mean(port_name, target.ports)} "
                                     f"(declared: {names})"))
                elif declared.direction == "out" and value.ref is None:
                    problems.append((value.loc, f"output port '{port_name}' of subtree "
                                     f"'{target.name}' must name a blackboard key"))
            for declared in target.ports.values():
                if (declared.direction == "in" and declared.default is None
                        and declared.name not in node.ports):
                    problems.append((node.loc, f"subtree '{target.name}' needs its input port "
                                     f"'{declared.name}' wired under 'ports:'"))


def check_cycles(trees: dict[str, TreeDef], problems: list[Problem]) -> None:
    """No tree reaches itself through subtree references (each cycle reported once)."""
    state: dict[str, int] = {}  # 1 = on the path, 2 = done
    reported: set[tuple[str, ...]] = set()

    def visit(name: str, path: list[str]) -> None:
        state[name] = 1
        root = trees[name].root
        for node in root.walk() if root is not None else ():
            if node.kind != "subtree" or node.target not in trees:
                continue
            if state.get(node.target) == 1:
                cycle = [*path[path.index(node.target):], node.target]
                key = tuple(sorted(cycle[:-1]))
                if key not in reported:
                    reported.add(key)
                    problems.append((node.options["target_loc"],
                                     "subtree cycle: " + " -> ".join(cycle)))
            elif state.get(node.target) is None:
                visit(node.target, [*path, node.target])
        state[name] = 2

    for name in trees:
        if state.get(name) is None:
            visit(name, [name])


def check_sizes(trees: dict[str, TreeDef], problems: list[Problem]) -> None:
    """Every tree, subtrees expanded, within :data:`MAX_TREE_NODES` and :data:`MAX_TREE_DEPTH`."""
    sizes: dict[str, int] = {}

    def size(name: str) -> int:
        if name not in sizes:
            sizes[name] = 1  # guards against cycles (already reported)
            root = trees[name].root
            total = 0
            for node in root.walk() if root is not None else ():
                total += size(node.target) if node.kind == "subtree" and \
                    node.target in trees else 1
                if total > MAX_TREE_NODES:
                    break
            sizes[name] = total
        return sizes[name]

    depths: dict[str, int] = {}

    def depth_of(node: NodeSpec) -> int:
        if node.kind == "subtree":
            return tree_depth(node.target) if node.target in trees else 1
        return 1 + max((depth_of(c) for c in node.children), default=0)

    def tree_depth(name: str) -> int:
        if name not in depths:
            depths[name] = 1  # guards against cycles (already reported)
            root = trees[name].root
            depths[name] = depth_of(root) if root is not None else 1
        return depths[name]

    for name, tree in trees.items():
        if size(name) > MAX_TREE_NODES:
            problems.append((tree.loc, f"tree '{name}' expands to more than {MAX_TREE_NODES} "
                             "nodes with its subtrees"))
        elif tree_depth(name) > MAX_TREE_DEPTH:
            problems.append((tree.loc, f"tree '{name}' nests deeper than {MAX_TREE_DEPTH} "
                             "levels with its subtrees"))


def check_main(parsed: ParsedTrees, problems: list[Problem]) -> None:
    """``main``, when set, names a loaded tree."""
    if parsed.main is not None and parsed.main not in parsed.trees:
        problems.append((parsed.main_loc, f"'main' names unknown tree '{parsed.main}'"
                         f"{did_you_mean(parsed.main, parsed.trees)}"))


def verify(parsed: ParsedTrees, problems: list[Problem]) -> None:
    """Run every check on the parsed trees.

    Args:
        parsed: the result of the load phase.
        problems: where problems are added, as ``(Location, message)``.
    """
    check_references(parsed.trees, problems)
    try:
        check_cycles(parsed.trees, problems)
        check_sizes(parsed.trees, problems)
    except RecursionError:  # thousands of chained subtrees: far beyond MAX_TREE_DEPTH anyway
        problems.append((Location(parsed.path, 1, 1), "subtree references nest too deeply "
                         f"(the limit is {MAX_TREE_DEPTH} levels)"))
    check_main(parsed, problems)
