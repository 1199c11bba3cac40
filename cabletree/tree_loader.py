"""Task trees from YAML (docs/reference/trees.md): parse, validate, then build py_trees trees.

Schema version 1::

    cabletree: 1
    import: [subtrees/regrasp.yaml]      # optional; paths relative to this file
    main: follow                         # optional; default: the first tree in this file
    trees:
      follow:                            # a tree is a node ...
        sequence:
          memory: true
          children:
            - behaviour: GraspCable
              params: {gripper: moving}
            - retry:
                num_failures: 3
                child: {subtree: regrasp, name: regrasp_1, ports: {count: "{regrasps}"}}
      regrasp:                           # ... or a definition with declared ports
        ports: {count: out}
        root: {behaviour: FeedToFixedGripper}

Leaves are ``behaviour: NAME`` with optional ``name``, ``params`` (checked against the
registry) and ``ports`` (``"{key}"`` is a blackboard reference, anything else a constant).
``subtree: NAME`` instantiates a tree in its own blackboard namespace; only its declared ports
cross the boundary. Composites and decorators are single-key mappings: ``sequence`` and
``selector`` (``memory`` required), ``parallel`` (``policy``), ``retry`` (``num_failures``),
``repeat`` (``num_success``, -1 = forever), ``timeout`` (``duration_s``, on the backend clock),
``oneshot``, ``inverter`` and the status converters (``success_is_running``, ...).

Loading is safe (no Python tags, no eval, no imports of dotted paths), bounds nesting, alias
expansion and subtree expansion, rejects duplicate keys, and collects every problem as
``(Location, message)`` before raising one :class:`~cabletree.errors.TreeError`.
"""

from __future__ import annotations

import itertools
import os
import re
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import py_trees
import yaml
from py_trees.ports_utils import is_instance_of_type, sanitize_name_for_blackboard_use

from cabletree.behaviours import registry
from cabletree.behaviours.decorators import BackendTimeout
from cabletree.config import MAX_DEPTH, compose_file, location_of, node_to_data, read_text
from cabletree.errors import CabletreeError, ConfigError, Location, TreeError, did_you_mean
from cabletree.types import Pose

__all__ = [
    "MAX_TREE_DEPTH",
    "MAX_TREE_NODES",
    "MAX_YAML_NODES",
    "SCHEMA_VERSION",
    "TreeSet",
    "build_tree",
    "load_trees",
]

SCHEMA_VERSION = 1
MAX_YAML_NODES = 50_000
"""Most YAML nodes visited in one file, counting every alias expansion (alias bombs)."""
MAX_TREE_NODES = 5_000
"""Most py_trees nodes one tree may expand to, subtrees included (subtree bombs)."""
MAX_TREE_DEPTH = 100
"""Deepest py_trees nesting one tree may expand to, subtrees included (ticking recurses)."""

_NAME_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_\-]*$")
_KEY_RE = re.compile(r"^/?[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*$")
_SCALAR_TAGS = {f"tag:yaml.org,2002:{t}" for t in ("str", "int", "float", "bool", "null")}
_COLLECTION_TAGS = {"tag:yaml.org,2002:map", "tag:yaml.org,2002:seq"}

Problem = tuple[Location, str]

_CONSTANT_KEYS = itertools.count()
"""Numbers the blackboard keys holding port constants, unique across every tree built."""


# ----------------------------------------------------------------------------- schema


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


_NAME_OPT = _Option("name", str, required=False)

COMPOSITES: dict[str, tuple[_Option, ...]] = {
    "sequence": (_Option("memory", bool),),
    "selector": (_Option("memory", bool),),
    "parallel": (_Option("policy", str, choices=("success_on_all", "success_on_one")),
                 _Option("synchronise", bool, required=False, default=True)),
}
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
_STATUS_DECORATORS: dict[str, type] = {
    "inverter": py_trees.decorators.Inverter,
    "success_is_running": py_trees.decorators.SuccessIsRunning,
    "success_is_failure": py_trees.decorators.SuccessIsFailure,
    "failure_is_success": py_trees.decorators.FailureIsSuccess,
    "failure_is_running": py_trees.decorators.FailureIsRunning,
    "running_is_failure": py_trees.decorators.RunningIsFailure,
    "running_is_success": py_trees.decorators.RunningIsSuccess,
}
_KEYWORDS = [*COMPOSITES, *DECORATORS, "behaviour", "subtree"]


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


# ----------------------------------------------------------------------------- YAML checks


class _YamlGuard:
    """Pre-checks of one file's YAML: depth (before composing, which recurses), then on the
    composed nodes duplicate keys, tags, recursive aliases and alias expansion."""

    def __init__(self, source: str, problems: list[Problem]):
        self.source = source
        self.problems = problems

    def depth_ok(self, text: str) -> bool:
        depth = 0
        try:
            for event in yaml.parse(text, Loader=yaml.SafeLoader):
                if isinstance(event, yaml.MappingStartEvent | yaml.SequenceStartEvent):
                    depth += 1
                    if depth > MAX_DEPTH:
                        mark = event.start_mark
                        self.problems.append((Location(self.source, mark.line + 1,
                                                       mark.column + 1),
                                              f"nesting deeper than {MAX_DEPTH} levels"))
                        return False
                elif isinstance(event, yaml.MappingEndEvent | yaml.SequenceEndEvent):
                    depth -= 1
        except yaml.YAMLError:
            return True  # compose_file reports syntax errors with their marks
        return True

    def nodes_ok(self, root: yaml.Node) -> bool:
        visited = 0
        ok = True
        # Iterative walk: (node, ids of the collections above it) so a recursive alias is seen.
        stack: list[tuple[yaml.Node, frozenset[int]]] = [(root, frozenset())]
        while stack:
            node, above = stack.pop()
            visited += 1
            if visited > MAX_YAML_NODES:
                self.problems.append((self._loc(node), f"document expands to more than "
                                      f"{MAX_YAML_NODES} nodes (alias bomb?)"))
                return False
            if isinstance(node, yaml.ScalarNode):
                if node.tag not in _SCALAR_TAGS:
                    self.problems.append((self._loc(node), f"unsupported YAML tag '{node.tag}'"))
                    ok = False
                continue
            if node.tag not in _COLLECTION_TAGS:
                self.problems.append((self._loc(node), f"unsupported YAML tag '{node.tag}'"))
                ok = False
                continue
            if id(node) in above:
                self.problems.append((self._loc(node), "recursive alias"))
                return False
            inner = above | {id(node)}
            if isinstance(node, yaml.MappingNode):
                seen: dict[tuple[str, str], yaml.Node] = {}
                for key_node, value_node in node.value:
                    if key_node.tag == "tag:yaml.org,2002:merge":
                        self.problems.append((self._loc(key_node),
                                              "merge keys ('<<') are not supported"))
                        ok = False
                        continue
                    if not isinstance(key_node, yaml.ScalarNode):
                        self.problems.append((self._loc(key_node),
                                              "mapping keys must be plain scalars"))
                        ok = False
                        continue
                    ident = (key_node.tag, key_node.value)
                    if ident in seen:
                        first = self._loc(seen[ident])
                        self.problems.append((self._loc(key_node),
                                              f"duplicate key '{key_node.value}' (first at "
                                              f"line {first.line})"))
                        ok = False
                    else:
                        seen[ident] = key_node
                    stack.append((key_node, inner))
                    stack.append((value_node, inner))
            else:
                stack.extend((item, inner) for item in node.value)
        return ok

    def _loc(self, node: yaml.Node) -> Location:
        return location_of(node, self.source)


# ----------------------------------------------------------------------------- the loader


class TreeSet:
    """Every tree of a file and of the files it imports, validated.

    Build instances with :func:`load_trees`.

    Attributes:
        path: the main file as given.
        trees: tree name -> definition, over all loaded files.
        main: the name of the tree :meth:`build` builds by default.
        files: the files loaded, in load order.
    """

    def __init__(self, path: str):
        self.path = path
        self.trees: dict[str, TreeDef] = {}
        self.main: str | None = None
        self.files: list[str] = []
        self._problems: list[Problem] = []
        self._loaded: set[str] = set()
        self._first_tree: dict[str, str] = {}
        self._main_loc = Location(path)
        self._scalar = yaml.SafeLoader("")

    # ---------------------------------------------------------------- problems

    def _problem(self, loc: Location, message: str) -> None:
        self._problems.append((loc, message))

    def _raise_if_problems(self) -> None:
        if self._problems:
            order = {f: i for i, f in enumerate(self.files)}
            problems = sorted(set(self._problems), key=lambda p: (
                order.get(p[0].file, len(order)), p[0].file, p[0].line, p[0].column, p[1]))
            raise TreeError(problems)

    # ---------------------------------------------------------------- files

    def _load_file(self, path: str, imported_at: Location | None) -> None:
        key = os.path.realpath(path)
        if key in self._loaded:
            return
        self._loaded.add(key)
        try:
            text = read_text(path)
        except ConfigError as exc:
            if exc.where is not None and exc.where.line:
                self._problem(exc.where, exc.message)
            elif imported_at is not None:
                self._problem(imported_at, f"cannot import '{path}': {exc.message}")
            else:
                self._problem(Location(path), exc.message)
            return
        self.files.append(path)
        guard = _YamlGuard(path, self._problems)
        if not guard.depth_ok(text):
            return
        try:
            root = compose_file(path, text)
        except ConfigError as exc:
            self._problem(exc.where or Location(path), exc.message)
            return
        if root is None:
            self._problem(Location(path, 1, 1), "empty file: expected 'cabletree: 1' and 'trees:'")
            return
        if not guard.nodes_ok(root):
            return
        self._parse_file(path, root, imported_at is None)

    def _scalar_value(self, node: yaml.Node, source: str) -> Any:
        if isinstance(node, yaml.ScalarNode):
            return self._scalar.construct_object(node)
        return node_to_data(node, source)

    def _parse_file(self, path: str, root: yaml.Node, is_main: bool) -> None:
        loc = location_of(root, path)
        if not isinstance(root, yaml.MappingNode):
            self._problem(loc, "a tree file must be a mapping with 'cabletree: 1' and 'trees:'")
            return
        top = {k.value: (k, v) for k, v in root.value}
        for name, (k, _) in top.items():
            if name not in ("cabletree", "trees", "main", "import", "doc"):
                self._problem(location_of(k, path), f"unknown top-level key '{name}'"
                              f"{did_you_mean(name, ['cabletree', 'trees', 'main', 'import'])}")
        if "cabletree" not in top:
            self._problem(loc, f"missing 'cabletree: {SCHEMA_VERSION}' (the schema version)")
        else:
            version = self._scalar_value(top["cabletree"][1], path)
            if version != SCHEMA_VERSION or isinstance(version, bool):
                self._problem(location_of(top["cabletree"][1], path),
                              f"unsupported schema version {version!r} (this cabletree reads "
                              f"version {SCHEMA_VERSION})")
        if "import" in top:
            for rel, at in self._imports(path, top["import"][1]):
                target = os.path.normpath(os.path.join(os.path.dirname(path), rel))
                if not os.path.isfile(target):
                    self._problem(at, f"cannot import '{rel}': file not found (looked for "
                                      f"{target})")
                    continue
                self._load_file(target, at)
        if "trees" not in top:
            self._problem(loc, "missing 'trees:' (name -> tree)")
        else:
            self._parse_trees(path, top["trees"][1])
        if is_main:
            if "main" in top:
                value_node = top["main"][1]
                main = self._scalar_value(value_node, path)
                if not isinstance(main, str):
                    self._problem(location_of(value_node, path),
                                  f"'main' must name a tree, got {main!r}")
                else:
                    self.main = main
                    self._main_loc = location_of(value_node, path)
            else:
                self.main = self._first_tree.get(path)
                self._main_loc = loc

    def _imports(self, path: str, node: yaml.Node) -> list[tuple[str, Location]]:
        items = node.value if isinstance(node, yaml.SequenceNode) else [node]
        out = []
        for item in items:
            value = self._scalar_value(item, path) if isinstance(item, yaml.ScalarNode) else None
            if not isinstance(value, str) or not value.strip():
                self._problem(location_of(item, path), "'import' entries must be file paths")
                continue
            out.append((value, location_of(item, path)))
        return out

    def _parse_trees(self, path: str, node: yaml.Node) -> None:
        if not isinstance(node, yaml.MappingNode) or not node.value:
            self._problem(location_of(node, path), "'trees' must map tree names to trees")
            return
        for key_node, value_node in node.value:
            name = key_node.value
            loc = location_of(key_node, path)
            if not _NAME_RE.match(name):
                self._problem(loc, f"bad tree name '{name}' (letters, digits, '_' and '-')")
                continue
            if name in self.trees:
                first = self.trees[name].loc
                self._problem(loc, f"tree '{name}' is already defined at {first}")
                continue
            self._first_tree.setdefault(path, name)
            self.trees[name] = self._parse_tree_def(path, name, loc, value_node)

    def _parse_tree_def(self, path: str, name: str, loc: Location, node: yaml.Node) -> TreeDef:
        tree = TreeDef(name, loc, path, None)
        if isinstance(node, yaml.MappingNode) and any(k.value == "root" for k, _ in node.value):
            for key_node, value_node in node.value:
                key = key_node.value
                if key == "root":
                    tree.root = self._parse_node(path, value_node)
                elif key == "ports":
                    tree.ports = self._parse_declared_ports(path, value_node)
                elif key == "doc":
                    tree.doc = str(self._scalar_value(value_node, path))
                else:
                    self._problem(location_of(key_node, path), f"unknown key '{key}' in tree "
                                  f"definition{did_you_mean(key, ['root', 'ports', 'doc'])}")
        else:
            tree.root = self._parse_node(path, node)
        return tree

    def _parse_declared_ports(self, path: str, node: yaml.Node) -> dict[str, DeclaredPort]:
        out: dict[str, DeclaredPort] = {}
        if not isinstance(node, yaml.MappingNode):
            self._problem(location_of(node, path), "'ports' must map port names to 'in' or "
                          "'out' (or to {direction, default, doc})")
            return out
        for key_node, value_node in node.value:
            name, loc = key_node.value, location_of(key_node, path)
            if not _KEY_RE.match(name) or "/" in name:
                self._problem(loc, f"bad port name '{name}'")
                continue
            value = node_to_data(value_node, path)
            spec = value if isinstance(value, dict) else {"direction": value}
            direction = spec.get("direction")
            if direction not in ("in", "out"):
                self._problem(location_of(value_node, path),
                              f"port '{name}': direction must be 'in' or 'out', got "
                              f"{direction!r}")
                continue
            extra = set(spec) - {"direction", "default", "doc"}
            if extra:
                self._problem(location_of(value_node, path),
                              f"port '{name}': unknown keys {sorted(extra)}")
            out[name] = DeclaredPort(name, direction, loc, spec.get("default"),
                                     str(spec.get("doc", "")))
        return out

    # ---------------------------------------------------------------- nodes

    def _parse_node(self, path: str, node: yaml.Node) -> NodeSpec | None:
        loc = location_of(node, path)
        if not isinstance(node, yaml.MappingNode) or not node.value:
            self._problem(loc, "a tree node must be a mapping: 'behaviour: NAME', 'subtree: "
                          "NAME' or one of " + ", ".join(f"'{k}'" for k in
                                                         [*COMPOSITES, *DECORATORS]))
            return None
        keys = {k.value: (k, v) for k, v in node.value}
        if "behaviour" in keys:
            return self._parse_leaf(path, loc, keys)
        if "subtree" in keys:
            return self._parse_subtree_ref(path, loc, keys)
        if len(keys) != 1:
            self._problem(loc, "a composite or decorator is a single-key mapping (found "
                          f"{', '.join(repr(k) for k in keys)}); a leaf needs 'behaviour:'")
            return None
        (kind, (key_node, body)), = keys.items()
        kloc = location_of(key_node, path)
        if kind not in COMPOSITES and kind not in DECORATORS:
            self._problem(kloc, f"unknown node type '{kind}'{did_you_mean(kind, _KEYWORDS)}")
            return None
        if not isinstance(body, yaml.MappingNode):
            what = "children" if kind in COMPOSITES else "child"
            self._problem(location_of(body, path), f"'{kind}' holds a mapping with '{what}:'")
            return None
        return self._parse_inner(path, kind, kloc, body)

    def _parse_inner(self, path: str, kind: str, loc: Location,
                     body: yaml.MappingNode) -> NodeSpec:
        spec = NodeSpec(kind, loc)
        is_composite = kind in COMPOSITES
        options = {o.name: o for o in (COMPOSITES if is_composite else DECORATORS)[kind]}
        allowed = {"name", "children" if is_composite else "child", *options}
        body_keys = {k.value: (k, v) for k, v in body.value}
        for key, (key_node, value_node) in body_keys.items():
            kl = location_of(key_node, path)
            if key not in allowed:
                hint = did_you_mean(key, allowed)
                if not hint and key in ("child", "children"):
                    hint = f" ('{kind}' takes '{'children' if is_composite else 'child'}')"
                self._problem(kl, f"unknown key '{key}' in '{kind}'{hint}")
            elif key == "name":
                spec.name = self._parse_name(path, value_node)
            elif key == "children":
                if not isinstance(value_node, yaml.SequenceNode) or not value_node.value:
                    self._problem(location_of(value_node, path),
                                  f"'{kind}' needs a non-empty list of children")
                    continue
                for item in value_node.value:
                    child = self._parse_node(path, item)
                    if child is not None:
                        spec.children.append(child)
            elif key == "child":
                if isinstance(value_node, yaml.SequenceNode):
                    self._problem(location_of(value_node, path),
                                  f"'{kind}' decorates one child (a mapping, not a list)")
                    continue
                child = self._parse_node(path, value_node)
                if child is not None:
                    spec.children.append(child)
            else:
                value = self._scalar_value(value_node, path)
                problem = _check_option(options[key], value)
                if problem:
                    self._problem(location_of(value_node, path), f"'{kind}': {problem}")
                else:
                    spec.options[key] = float(value) if options[key].type is float else value
        for option in options.values():
            if option.name not in body_keys:
                if option.required:
                    self._problem(loc, f"'{kind}' needs '{option.name}:' "
                                  f"({_option_hint(option)})")
                else:
                    spec.options[option.name] = option.default
        needed = "children" if is_composite else "child"
        if needed not in body_keys:
            self._problem(loc, f"'{kind}' needs '{needed}:'")
        if kind == "parallel" and spec.options.get("policy") == "success_on_one" \
                and "synchronise" in body_keys:
            self._problem(loc, "'parallel': 'synchronise' only applies to policy success_on_all")
        return spec

    def _parse_name(self, path: str, node: yaml.Node) -> str | None:
        value = self._scalar_value(node, path)
        if not isinstance(value, str) or not value.strip():
            self._problem(location_of(node, path), f"'name' must be a non-empty string, got "
                          f"{value!r}")
            return None
        return value

    def _parse_leaf(self, path: str, loc: Location,
                    keys: dict[str, tuple[yaml.Node, yaml.Node]]) -> NodeSpec | None:
        spec = NodeSpec("behaviour", loc)
        allowed = ("behaviour", "name", "params", "ports")
        for key, (key_node, _) in keys.items():
            if key not in allowed:
                self._problem(location_of(key_node, path), f"unknown key '{key}' in a "
                              f"behaviour leaf{did_you_mean(key, allowed)}")
        name_node = keys["behaviour"][1]
        target = self._scalar_value(name_node, path)
        if not isinstance(target, str):
            self._problem(location_of(name_node, path), f"'behaviour' must name a registered "
                          f"behaviour, got {target!r}")
            return None
        spec.target = target
        known = registry.load_all()
        if target not in known:
            self._problem(location_of(name_node, path), f"unknown behaviour '{target}'"
                          f"{did_you_mean(target, known)}")
            return None
        behaviour = known[target]
        if "name" in keys:
            spec.name = self._parse_name(path, keys["name"][1])
        spec.params = self._parse_params(path, behaviour, loc, keys.get("params"))
        if "ports" in keys:
            spec.ports = self._parse_port_values(path, keys["ports"][1])
        ports = {p.name: p for p in behaviour.ports()}
        for port_name, value in spec.ports.items():
            port = ports.get(port_name)
            if port is None:
                choices = ", ".join(ports) or "none"
                self._problem(value.loc, f"behaviour '{target}' has no port '{port_name}'"
                              f"{did_you_mean(port_name, ports)} (ports: {choices})")
            elif value.ref is None:
                if port.direction == "out":
                    self._problem(value.loc, f"output port '{port_name}' of '{target}' must "
                                  "name a blackboard key, as \"{key}\"")
                else:
                    converted, problem = _check_constant(port.info.data_type, value.const)
                    if problem:
                        self._problem(value.loc, f"port '{port_name}' of '{target}': {problem}")
                    value.const = converted
        for port in ports.values():
            if port.must_be_wired and port.name not in spec.ports:
                self._problem(loc, f"behaviour '{target}' needs its input port "
                              f"'{port.name}' ({registry.type_name(port.info.data_type)}) wired "
                              "under 'ports:'")
        return spec

    def _parse_params(self, path: str, behaviour: registry.BehaviourSpec, loc: Location,
                      entry: tuple[yaml.Node, yaml.Node] | None) -> dict[str, Any]:
        given: dict[str, tuple[yaml.Node, yaml.Node]] = {}
        if entry is not None:
            node = entry[1]
            if isinstance(node, yaml.MappingNode):
                given = {k.value: (k, v) for k, v in node.value}
            elif not (isinstance(node, yaml.ScalarNode) and node.tag.endswith(":null")):
                self._problem(location_of(node, path), "'params' must be a mapping")
        out: dict[str, Any] = {}
        for key, (key_node, value_node) in given.items():
            param = behaviour.param_index.get(key)
            if param is None:
                names = ", ".join(behaviour.param_index) or "none"
                self._problem(location_of(key_node, path), f"behaviour '{behaviour.name}' has no "
                              f"parameter '{key}'{did_you_mean(key, behaviour.param_index)} "
                              f"(parameters: {names})")
                continue
            value, problem = param.check(node_to_data(value_node, path))
            if problem:
                self._problem(location_of(value_node, path), problem)
            else:
                out[key] = value
        for param in behaviour.params:
            if param.name not in given:
                if param.required:
                    self._problem(loc, f"behaviour '{behaviour.name}' needs parameter "
                                  f"'{param.name}' ({param.type_text()})")
                else:
                    out[param.name] = param.default
        return out

    def _parse_port_values(self, path: str, node: yaml.Node) -> dict[str, PortValue]:
        out: dict[str, PortValue] = {}
        if not isinstance(node, yaml.MappingNode):
            self._problem(location_of(node, path), "'ports' must map port names to "
                          "\"{blackboard_key}\" or constants")
            return out
        for key_node, value_node in node.value:
            loc = location_of(value_node, path)
            value = node_to_data(value_node, path)
            if isinstance(value, str) and ("{" in value or "}" in value):
                key = value.strip()
                if not (key.startswith("{") and key.endswith("}")
                        and _KEY_RE.match(key[1:-1].strip())):
                    self._problem(loc, f"bad blackboard reference {value!r}: write \"{{key}}\" "
                                  "with a name of letters, digits and '_' ('/' separates "
                                  "namespaces)")
                    continue
                out[key_node.value] = PortValue(loc, ref=key[1:-1].strip())
            elif value is None:
                self._problem(loc, f"port '{key_node.value}' is empty: give \"{{key}}\" or a "
                              "constant")
            else:
                out[key_node.value] = PortValue(loc, const=value)
        return out

    def _parse_subtree_ref(self, path: str, loc: Location,
                           keys: dict[str, tuple[yaml.Node, yaml.Node]]) -> NodeSpec | None:
        spec = NodeSpec("subtree", loc)
        allowed = ("subtree", "name", "ports")
        for key, (key_node, _) in keys.items():
            if key not in allowed:
                self._problem(location_of(key_node, path), f"unknown key '{key}' in a subtree "
                              f"reference{did_you_mean(key, allowed)}")
        target = self._scalar_value(keys["subtree"][1], path)
        if not isinstance(target, str):
            self._problem(location_of(keys["subtree"][1], path),
                          f"'subtree' must name a tree, got {target!r}")
            return None
        spec.target = target
        spec.options["target_loc"] = location_of(keys["subtree"][1], path)
        if "name" in keys:
            spec.name = self._parse_name(path, keys["name"][1])
        if "ports" in keys:
            spec.ports = self._parse_port_values(path, keys["ports"][1])
        return spec

    # ---------------------------------------------------------------- cross-checks

    def _check_references(self) -> None:
        for tree in self.trees.values():
            if tree.root is None:
                continue
            for node in tree.root.walk():
                if node.kind != "subtree":
                    continue
                target = self.trees.get(node.target)
                where = node.options["target_loc"]
                if target is None:
                    self._problem(where, f"unknown subtree '{node.target}'"
                                  f"{did_you_mean(node.target, self.trees)}")
                    continue
                for port_name, value in node.ports.items():
                    declared = target.ports.get(port_name)
                    if declared is None:
                        names = ", ".join(target.ports) or "none"
                        self._problem(value.loc, f"subtree '{target.name}' declares no port "
                                      f"'{port_name}'{did_you_mean(port_name, target.ports)} "
                                      f"(declared: {names})")
                    elif declared.direction == "out" and value.ref is None:
                        self._problem(value.loc, f"output port '{port_name}' of subtree "
                                      f"'{target.name}' must name a blackboard key")
                for declared in target.ports.values():
                    if (declared.direction == "in" and declared.default is None
                            and declared.name not in node.ports):
                        self._problem(node.loc, f"subtree '{target.name}' needs its input port "
                                      f"'{declared.name}' wired under 'ports:'")

    def _check_cycles(self) -> None:
        state: dict[str, int] = {}  # 1 = on the path, 2 = done
        reported: set[tuple[str, ...]] = set()

        def visit(name: str, path: list[str]) -> None:
            state[name] = 1
            root = self.trees[name].root
            for node in root.walk() if root is not None else ():
                if node.kind != "subtree" or node.target not in self.trees:
                    continue
                if state.get(node.target) == 1:
                    cycle = [*path[path.index(node.target):], node.target]
                    key = tuple(sorted(cycle[:-1]))
                    if key not in reported:
                        reported.add(key)
                        self._problem(node.options["target_loc"],
                                      "subtree cycle: " + " -> ".join(cycle))
                elif state.get(node.target) is None:
                    visit(node.target, [*path, node.target])
            state[name] = 2

        for name in self.trees:
            if state.get(name) is None:
                visit(name, [name])

    def _check_sizes(self) -> None:
        sizes: dict[str, int] = {}

        def size(name: str) -> int:
            if name not in sizes:
                sizes[name] = 1  # guards against cycles (already reported)
                root = self.trees[name].root
                total = 0
                for node in root.walk() if root is not None else ():
                    total += size(node.target) if node.kind == "subtree" and \
                        node.target in self.trees else 1
                    if total > MAX_TREE_NODES:
                        break
                sizes[name] = total
            return sizes[name]

        depths: dict[str, int] = {}

        def depth_of(node: NodeSpec) -> int:
            if node.kind == "subtree":
                return tree_depth(node.target) if node.target in self.trees else 1
            return 1 + max((depth_of(c) for c in node.children), default=0)

        def tree_depth(name: str) -> int:
            if name not in depths:
                depths[name] = 1  # guards against cycles (already reported)
                root = self.trees[name].root
                depths[name] = depth_of(root) if root is not None else 1
            return depths[name]

        for name, tree in self.trees.items():
            if size(name) > MAX_TREE_NODES:
                self._problem(tree.loc, f"tree '{name}' expands to more than {MAX_TREE_NODES} "
                              "nodes with its subtrees")
            elif tree_depth(name) > MAX_TREE_DEPTH:
                self._problem(tree.loc, f"tree '{name}' nests deeper than {MAX_TREE_DEPTH} "
                              "levels with its subtrees")

    def _check_main(self) -> None:
        if self.main is not None and self.main not in self.trees:
            self._problem(self._main_loc, f"'main' names unknown tree '{self.main}'"
                          f"{did_you_mean(self.main, self.trees)}")

    # ---------------------------------------------------------------- building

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
        builder = _Builder(self, context)
        root = builder.instance(self.trees[name], "/", {}, name)
        builder.check_wiring()
        if builder.problems:
            raise TreeError(builder.problems)
        assert root is not None
        return root


@dataclass(frozen=True)
class _Binding:
    """What a name in a subtree's scope stands for: a blackboard key or a constant."""

    key: str | None = None
    const: Any = None
    loc: Location | None = None  # where a constant was written


class _Builder:
    """Turns validated specs into py_trees nodes."""

    def __init__(self, trees: TreeSet, context: Any):
        self.trees = trees
        self.context = context
        self.problems: list[Problem] = []
        # The backend may be attached to the context after building (so a run can refuse a
        # tree before opening the robot): read the clock through the context, lazily.
        self.now: Callable[[], float] | None = (
            (lambda: context.backend.clock.now()) if context is not None else None)
        self.check_skills = context is not None
        self._namespaces: set[str] = set()
        # blackboard key -> (direction, type, where, behaviour, port) of every port on it
        self.wiring: dict[str, list[tuple[str, Any, Location, str, str]]] = {}

    def check_wiring(self) -> None:
        """Every port reading a key must accept what the ports writing it produce."""
        for key, ends in self.wiring.items():
            writers = [e for e in ends if e[0] == "out"]
            for _, tp, loc, target, port in (e for e in ends if e[0] == "in"):
                for _, wtp, wloc, wtarget, wport in writers:
                    if (isinstance(tp, type) and isinstance(wtp, type)
                            and not issubclass(wtp, tp)):
                        self.problems.append((loc, (
                            f"port '{port}' of '{target}' reads '{key}' as "
                            f"{registry.type_name(tp)}, but port '{wport}' of '{wtarget}' "
                            f"({wloc}) writes {registry.type_name(wtp)} there")))

    def instance(self, tree: TreeDef, namespace: str, scope: dict[str, _Binding],
                 instance_name: str) -> py_trees.behaviour.Behaviour | None:
        assert tree.root is not None
        root = self.node(tree.root, namespace, scope)
        if root is not None and tree.root.kind not in ("behaviour", "subtree") \
                and tree.root.name is None:
            root.name = instance_name
        return root

    def resolve(self, ref: str, namespace: str, scope: dict[str, _Binding]) -> _Binding:
        if ref.startswith("/"):
            return _Binding(key=ref)
        head = ref.split("/", 1)[0]
        if head in scope and "/" not in ref:
            return scope[head]
        return _Binding(key=f"{namespace.rstrip('/')}/{ref}")

    def node(self, spec: NodeSpec, namespace: str,
             scope: dict[str, _Binding]) -> py_trees.behaviour.Behaviour | None:
        if spec.kind == "behaviour":
            return self.leaf(spec, namespace, scope)
        if spec.kind == "subtree":
            return self.subtree(spec, namespace, scope)
        children = [c for c in (self.node(child, namespace, scope) for child in spec.children)
                    if c is not None]
        if len(children) != len(spec.children):
            return None
        name = spec.name or spec.kind.replace("_", " ").title().replace(" ", "")
        o = spec.options
        if spec.kind == "sequence":
            return py_trees.composites.Sequence(name, memory=o["memory"], children=children)
        if spec.kind == "selector":
            return py_trees.composites.Selector(name, memory=o["memory"], children=children)
        if spec.kind == "parallel":
            policy = (py_trees.common.ParallelPolicy.SuccessOnAll(synchronise=o["synchronise"])
                      if o["policy"] == "success_on_all"
                      else py_trees.common.ParallelPolicy.SuccessOnOne())
            return py_trees.composites.Parallel(name, policy=policy, children=children)
        child = children[0]
        if spec.kind == "retry":
            return py_trees.decorators.Retry(name, child, num_failures=o["num_failures"])
        if spec.kind == "repeat":
            return py_trees.decorators.Repeat(name, child, num_success=o["num_success"])
        if spec.kind == "timeout":
            return BackendTimeout(name, child, duration=o["duration_s"], now=self.now)
        if spec.kind == "oneshot":
            policy = (py_trees.common.OneShotPolicy.ON_COMPLETION
                      if o["policy"] == "on_completion"
                      else py_trees.common.OneShotPolicy.ON_SUCCESSFUL_COMPLETION)
            return py_trees.decorators.OneShot(name, child, policy=policy)
        return _STATUS_DECORATORS[spec.kind](name=name, child=child)

    def leaf(self, spec: NodeSpec, namespace: str,
             scope: dict[str, _Binding]) -> py_trees.behaviour.Behaviour | None:
        behaviour = registry.get(spec.target)
        if self.check_skills:
            missing = [s for s in behaviour.skills if not self.context.has_skill(s)]
            if missing:
                self.problems.append((spec.loc, f"behaviour '{spec.target}' needs skill "
                                      f"'{missing[0]}', which is not available yet"))
                return None
        try:
            node = behaviour.cls(name=spec.name or spec.target, context=self.context,
                                 **spec.params)
        except CabletreeError as exc:
            self.problems.append((spec.loc, str(exc)))
            return None
        remappings: dict[str, str] = {}
        for port_name, value in spec.ports.items():
            binding = (self.resolve(value.ref, namespace, scope) if value.ref is not None
                       else _Binding(const=value.const, loc=value.loc))
            port = behaviour.port(port_name)
            assert port is not None
            if binding.key is not None:
                remappings[port_name] = binding.key
                self.wiring.setdefault(binding.key, []).append(
                    (port.direction, port.info.data_type, value.loc, spec.target, port_name))
                continue
            if port.direction == "out":
                self.problems.append((value.loc, f"output port '{port_name}' of "
                                      f"'{spec.target}' is wired to a constant through a "
                                      "subtree port"))
                continue
            converted, problem = _check_constant(port.info.data_type, binding.const)
            if problem:
                # Point at the constant as written, which may be a subtree instance's port.
                via = f" (wired at {value.loc})" if binding.loc not in (None, value.loc) else ""
                self.problems.append((binding.loc or value.loc, f"port '{port_name}' of "
                                      f"'{spec.target}'{via}: {problem}"))
                continue
            key = f"/_constants/c{next(_CONSTANT_KEYS)}"
            py_trees.blackboard.Blackboard.set(key, converted)
            remappings[port_name] = key
        node.setup_ports(port_remappings=remappings, subtree_namespace=namespace)
        return node

    def subtree(self, spec: NodeSpec, namespace: str,
                scope: dict[str, _Binding]) -> py_trees.behaviour.Behaviour | None:
        tree = self.trees.trees[spec.target]
        instance_name = spec.name or spec.target
        base = f"{namespace.rstrip('/')}/{sanitize_name_for_blackboard_use(instance_name)}"
        inner_ns, n = base, 1
        while inner_ns in self._namespaces:
            n += 1
            inner_ns = f"{base}_{n}"
        self._namespaces.add(inner_ns)
        inner: dict[str, _Binding] = {}
        for declared in tree.ports.values():
            value = spec.ports.get(declared.name)
            if value is None:
                if declared.default is not None:
                    inner[declared.name] = _Binding(const=declared.default, loc=declared.loc)
                continue  # an unwired output stays local to the instance
            inner[declared.name] = (self.resolve(value.ref, namespace, scope)
                                    if value.ref is not None
                                    else _Binding(const=value.const, loc=value.loc))
        return self.instance(tree, inner_ns, inner, instance_name)


def _check_option(option: _Option, value: Any) -> str | None:
    if option.type is bool:
        ok = isinstance(value, bool)
    elif option.type is int:
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif option.type is float:
        ok = isinstance(value, int | float) and not isinstance(value, bool)
    else:
        ok = isinstance(value, option.type)
    if not ok:
        return f"'{option.name}' must be {_option_hint(option)}, got {value!r}"
    if option.choices is not None and value not in option.choices:
        return (f"'{option.name}' must be one of {', '.join(option.choices)}, got {value!r}"
                f"{did_you_mean(str(value), option.choices)}")
    if option.minimum is not None and value < option.minimum and value not in option.special:
        extra = f" or {', '.join(map(str, option.special))}" if option.special else ""
        return f"'{option.name}' must be >= {option.minimum:g}{extra}, got {value!r}"
    return None


def _option_hint(option: _Option) -> str:
    if option.choices:
        return "one of " + ", ".join(option.choices)
    return {bool: "true or false", int: "an integer", float: "a number"}.get(
        option.type, option.type.__name__)


def _check_constant(data_type: Any, value: Any) -> tuple[Any, str | None]:
    """A YAML constant as a port value of ``data_type`` (ints pass as floats; a list of six
    numbers as a :class:`Pose`)."""
    if data_type is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if data_type is Pose and isinstance(value, list) and len(value) == 6 and all(
            isinstance(v, int | float) and not isinstance(v, bool) for v in value):
        value = Pose.from_array(value)
    if not is_instance_of_type(value, data_type):
        return None, (f"expects {registry.type_name(data_type)}, got {type(value).__name__} "
                      f"{value!r}")
    return value, None


def load_trees(path: str | os.PathLike[str]) -> TreeSet:
    """Load and validate a tree file and everything it imports.

    Args:
        path: the tree file.

    Returns:
        The validated trees (build one with :meth:`TreeSet.build`).

    Raises:
        TreeError: every problem found, each located ``file:line:col``.
    """
    src = str(path)
    trees = TreeSet(src)
    trees._load_file(src, None)
    trees._check_references()
    try:
        trees._check_cycles()
        trees._check_sizes()
    except RecursionError:  # thousands of chained subtrees: far beyond MAX_TREE_DEPTH anyway
        trees._problem(Location(src, 1, 1), "subtree references nest too deeply "
                       f"(the limit is {MAX_TREE_DEPTH} levels)")
    trees._check_main()
    trees._raise_if_problems()
    return trees


def build_tree(path: str | os.PathLike[str], context: Any = None,
               name: str | None = None) -> py_trees.behaviour.Behaviour:
    """Load, validate and build a tree in one call (see :func:`load_trees`)."""
    return load_trees(path).build(context, name)
