"""The parsed form of tree files: node specs, declared ports, tree definitions and the limits.

The load phase (:mod:`cabletree.trees.yaml_source`) produces these, the verify phase
(:mod:`cabletree.trees.checks`) reads them, and the instantiate phase
(:mod:`cabletree.trees.build`) turns them into py_trees nodes.
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

from py_trees.ports_utils import is_instance_of_type

from cabletree.behaviours import registry
from cabletree.config import read_text
from cabletree.errors import ConfigError, Location, did_you_mean
from cabletree.types import Pose

__all__ = [
    "COMPOSITES",
    "DECORATORS",
    "KEYWORDS",
    "KEY_RE",
    "MAX_TREE_DEPTH",
    "MAX_TREE_NODES",
    "MAX_YAML_NODES",
    "NAME_RE",
    "SCHEMA_VERSION",
    "DeclaredPort",
    "NodeSpec",
    "ParsedTrees",
    "PortValue",
    "Problem",
    "TreeDef",
    "check_constant",
    "read_once",
]

SCHEMA_VERSION = 1
MAX_YAML_NODES = 50_000
"""Most YAML nodes visited in one file, counting every alias expansion (alias bombs)."""
MAX_TREE_NODES = 5_000
"""Most py_trees nodes one tree may expand to, subtrees included (subtree bombs)."""
MAX_TREE_DEPTH = 100
"""Deepest py_trees nesting one tree may expand to, subtrees included (ticking recurses)."""

NAME_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_\-]*$")
"""A tree name."""
KEY_RE = re.compile(r"^/?[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*$")
"""A blackboard key, optionally absolute, '/' separating namespaces."""

Problem = tuple[Location, str]
"""One problem found in a tree file: where, and what."""


# ----------------------------------------------------------------------------- options


@dataclass(frozen=True)
class _Option:
    """A setting of a composite or decorator (``memory``, ``num_failures``, ...)."""

    name: str
    type: type
    required: bool = True
    default: Any = None
    choices: tuple[Any, ...] | None = None
    minimum: float | None = None
    special: tuple[Any, ...] = ()  # values allowed outside the range (repeat: -1)

    def check(self, value: Any) -> str | None:
        """What is wrong with ``value`` for this option, or None if it is acceptable."""
        if self.type is bool:
            ok = isinstance(value, bool)
        elif self.type is int:
            ok = isinstance(value, int) and not isinstance(value, bool)
        elif self.type is float:
            ok = isinstance(value, int | float) and not isinstance(value, bool)
        else:
            ok = isinstance(value, self.type)
        if not ok:
            return f"'{self.name}' must be {self.hint()}, got {value!r}"
        if self.choices is not None and value not in self.choices:
            return (f"'{self.name}' must be one of {', '.join(self.choices)}, got {value!r}"
                    f"{did_you_mean(str(value), self.choices)}")
        if self.minimum is not None and value < self.minimum and value not in self.special:
            extra = f" or {', '.join(map(str, self.special))}" if self.special else ""
            return f"'{self.name}' must be >= {self.minimum:g}{extra}, got {value!r}"
        return None

    def hint(self) -> str:
        """The values this option takes, in words."""
        if self.choices:
            return "one of " + ", ".join(self.choices)
        return {bool: "true or false", int: "an integer", float: "a number"}.get(
            self.type, self.type.__name__)


COMPOSITES: dict[str, tuple[_Option, ...]] = {
    "sequence": (_Option("memory", bool),),
    "selector": (_Option("memory", bool),),
    "parallel": (_Option("policy", str, choices=("success_on_all", "success_on_one")),
                 _Option("synchronise", bool, required=False, default=True)),
}
"""Composite keywords and their options."""
DECORATORS: dict[str, tuple[_Option, ...]] = {
    "retry": (_Option("num_failures", int, minimum=1),),
    "repeat": (_Option("num_success", int, minimum=1, special=(-1,)),),
    "timeout": (_Option("duration_s", float, minimum=1e-9),),
    "oneshot": (_Option("policy", str, required=False, default="on_completion",
                        choices=("on_completion", "on_successful_completion")),),
    "inverter": (),
    "success_is_running": (),
    "success_is_failure": (),
    "failure_is_success": (),
    "failure_is_running": (),
    "running_is_failure": (),
    "running_is_success": (),
}
"""Decorator keywords and their options."""
KEYWORDS = [*COMPOSITES, *DECORATORS, "behaviour", "subtree"]
"""Every key that makes a mapping a tree node."""


# ----------------------------------------------------------------------------- parsed form


@dataclass
class PortValue:
    """What a ``ports:`` entry wires: a blackboard reference or a constant."""

    loc: Location
    ref: str | None = None
    const: Any = None


@dataclass
class NodeSpec:
    """One node of a tree file, validated, with where it stood."""

    kind: str  # "behaviour", "subtree", or a composite / decorator keyword
    loc: Location
    name: str | None = None
    target: str = ""  # behaviour or subtree name
    params: dict[str, Any] = field(default_factory=dict)
    ports: dict[str, PortValue] = field(default_factory=dict)
    options: dict[str, Any] = field(default_factory=dict)
    children: list[NodeSpec] = field(default_factory=list)

    def walk(self) -> Iterator[NodeSpec]:
        """This node and every node below it (not through subtree references)."""
        yield self
        for child in self.children:
            yield from child.walk()


@dataclass
class DeclaredPort:
    """A port a tree declares for its instances."""

    name: str
    direction: str
    loc: Location
    default: Any = None
    doc: str = ""


@dataclass
class TreeDef:
    """A named tree of a file."""

    name: str
    loc: Location
    file: str
    root: NodeSpec | None
    ports: dict[str, DeclaredPort] = field(default_factory=dict)
    doc: str = ""


@dataclass
class ParsedTrees:
    """Every tree of a file and of the files it imports, as parsed.

    Attributes:
        path: the main file as given.
        main_loc: where ``main`` was named (the main file when it was not).
        trees: tree name -> definition, over all loaded files, in load order.
        main: the tree named by the main file's ``main:`` (default: its first tree).
        files: the files read, in load order.
    """

    path: str
    main_loc: Location
    trees: dict[str, TreeDef] = field(default_factory=dict)
    main: str | None = None
    files: list[str] = field(default_factory=list)


def check_constant(data_type: Any, value: Any) -> tuple[Any, str | None]:
    """A YAML constant as a port value of ``data_type``.

    Ints pass as floats; a list of six numbers passes as a :class:`~cabletree.types.Pose`.

    Args:
        data_type: the type the port holds.
        value: the constant as written.

    Returns:
        ``(converted value, None)``, or ``(None, problem)`` when it does not fit.
    """
    if data_type is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if data_type is Pose and isinstance(value, list) and len(value) == 6 and all(
            isinstance(v, int | float) and not isinstance(v, bool) for v in value):
        value = Pose.from_array(value)
    if not is_instance_of_type(value, data_type):
        return None, (f"expects {registry.type_name(data_type)}, got {type(value).__name__} "
                      f"{value!r}")
    return value, None


def read_once(path: str, loaded: set[str], problems: list[Problem],
              referred_at: Location | None, verb: str) -> str | None:
    """The text of a tree file not read before (by its real path), or None: already read, or
    unreadable (the problem recorded).

    Args:
        path: the file.
        loaded: the real paths read so far; ``path``'s is added.
        problems: where an unreadable file is recorded.
        referred_at: the entry naming the file (an import or include); None for the main file.
        verb: how that entry names it, for the message (``"import"``, ``"include"``).
    """
    key = os.path.realpath(path)
    if key in loaded:
        return None
    loaded.add(key)
    try:
        return read_text(path)
    except ConfigError as exc:
        if exc.where is not None and exc.where.line:
            problems.append((exc.where, exc.message))
        elif referred_at is not None:
            problems.append((referred_at, f"cannot {verb} '{path}': {exc.message}"))
        else:
            problems.append((Location(path), exc.message))
        return None
