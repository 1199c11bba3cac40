"""Loading a tree file as a :class:`TreeSet`: load, verify, then instantiate on demand."""

from __future__ import annotations

import os
from typing import Any

import py_trees

from cabletree.errors import Location, TreeError, did_you_mean
from cabletree.trees import btcpp_source, yaml_source
from cabletree.trees.build import instantiate
from cabletree.trees.checks import verify
from cabletree.trees.spec import Problem, TreeDef

__all__ = ["TreeSet", "build_tree", "load_trees"]


class TreeSet:
    """Every tree of a file and of the files it imports, validated.

    Build instances with :func:`load_trees`.

    Attributes:
        path: the main file as given.
        trees: tree name -> definition, over all loaded files.
        main: the name of the tree :meth:`build` builds by default.
        files: the files loaded, in load order.
    """

    def __init__(self, path: str, trees: dict[str, TreeDef], main: str | None,
                 files: list[str]) -> None:
        self.path = path
        self.trees = trees
        self.main = main
        self.files = files

    def build(self, context: Any = None, name: str | None = None) -> py_trees.behaviour.Behaviour:
        """Build a tree as py_trees behaviours, ports wired.

        Args:
            context: the :class:`~cabletree.skills.context.RobotContext` behaviours act through
                (its backend may be attached later, before ticking); None builds a tree for
                showing only (it cannot be ticked). With a context, every behaviour's skills
                must be available.
            name: the tree to build (default: :attr:`main`).

        Returns:
            The root behaviour.

        Raises:
            TreeError: unknown tree name, a constant of the wrong type passed through a subtree
                port, or (with a robot) a behaviour whose skill is not available yet.
        """
        name = name or self.main
        if name is None or name not in self.trees:
            known = ", ".join(self.trees) or "none"
            raise TreeError([(Location(self.path), f"no tree named '{name}' (trees: {known})"
                              f"{did_you_mean(str(name), self.trees)}")])
        return instantiate(self.trees, name, context)


def _raise_if_problems(problems: list[Problem], files: list[str]) -> None:
    """Raise one :class:`TreeError` with the distinct problems, in file and then text order."""
    if problems:
        order = {f: i for i, f in enumerate(files)}
        ordered = sorted(set(problems), key=lambda p: (
            order.get(p[0].file, len(order)), p[0].file, p[0].line, p[0].column, p[1]))
        raise TreeError(ordered)


def load_trees(path: str | os.PathLike[str]) -> TreeSet:
    """Load and validate a tree file and everything it imports.

    YAML, or BehaviorTree.CPP v4 XML (by the extension ``.xml``, or a file starting with
    ``<?xml`` or ``<root``); both are validated alike.

    Args:
        path: the tree file.

    Returns:
        The validated trees (build one with :meth:`TreeSet.build`).

    Raises:
        TreeError: every problem found, each located ``file:line:col``.
    """
    src = str(path)
    problems: list[Problem] = []
    source = btcpp_source if btcpp_source.is_btcpp_file(src) else yaml_source
    parsed = source.load(src, problems)
    verify(parsed, problems)
    _raise_if_problems(problems, parsed.files)
    return TreeSet(src, parsed.trees, parsed.main, parsed.files)


def build_tree(path: str | os.PathLike[str], context: Any = None,
               name: str | None = None) -> py_trees.behaviour.Behaviour:
    """Load, validate and build a tree in one call (see :func:`load_trees`)."""
    return load_trees(path).build(context, name)
