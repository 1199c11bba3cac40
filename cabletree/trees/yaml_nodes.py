"""Parsing one file's tree definitions from composed YAML nodes into :class:`TreeDef` specs.

Behaviour leaves are checked against the registry here (names, parameters, ports and the
constants given to them); composites and decorators against their option tables.
"""

from __future__ import annotations

from typing import Any

import yaml

from cabletree.behaviours import registry
from cabletree.config import location_of, node_to_data
from cabletree.errors import Location, did_you_mean
from cabletree.trees.leaf_checks import (
    GivenParam,
    check_leaf_params,
    check_leaf_ports,
    port_value,
)
from cabletree.trees.spec import (
    COMPOSITES,
    DECORATORS,
    KEY_RE,
    KEYWORDS,
    DeclaredPort,
    NodeSpec,
    PortValue,
    Problem,
    TreeDef,
)

__all__ = ["NodeParser"]

_Entries = dict[str, tuple[yaml.Node, yaml.Node]]
"""A mapping's entries by key: key -> (key node, value node)."""


class NodeParser:
    """Parses the YAML nodes of one tree file, adding every problem found to a list.

    Args:
        path: the file, as locations name it.
        problems: where problems are added, as ``(Location, message)``.
    """

    def __init__(self, path: str, problems: list[Problem]) -> None:
        self.path = path
        self.problems = problems
        self._scalar = yaml.SafeLoader("")

    def _problem(self, loc: Location, message: str) -> None:
        self.problems.append((loc, message))

    def _loc(self, node: yaml.Node) -> Location:
        return location_of(node, self.path)

    def scalar(self, node: yaml.Node) -> Any:
        """The value of a node: a scalar as YAML types it, a collection as plain data."""
        if isinstance(node, yaml.ScalarNode):
            return self._scalar.construct_object(node)
        return node_to_data(node, self.path)

    # ---------------------------------------------------------------- definitions

    def tree_def(self, name: str, loc: Location, node: yaml.Node) -> TreeDef:
        """A tree definition: a node, or a mapping with ``root`` and optional ``ports``, ``doc``."""
        tree = TreeDef(name, loc, self.path, None)
        if isinstance(node, yaml.MappingNode) and any(k.value == "root" for k, _ in node.value):
            for key_node, value_node in node.value:
                key = key_node.value
                if key == "root":
                    tree.root = self.node(value_node)
                elif key == "ports":
                    tree.ports = self._declared_ports(value_node)
                elif key == "doc":
                    tree.doc = str(self.scalar(value_node))
                else:
                    self._problem(self._loc(key_node), f"unknown key '{key}' in tree "
                                  f"definition{did_you_mean(key, ['root', 'ports', 'doc'])}")
        else:
            tree.root = self.node(node)
        return tree

    def _declared_ports(self, node: yaml.Node) -> dict[str, DeclaredPort]:
        out: dict[str, DeclaredPort] = {}
        if not isinstance(node, yaml.MappingNode):
            self._problem(self._loc(node), "'ports' must map port names to 'in' or "
                          "'out' (or to {direction, default, doc})")
            return out
        for key_node, value_node in node.value:
            name, loc = key_node.value, self._loc(key_node)
            if not KEY_RE.match(name) or "/" in name:
                self._problem(loc, f"bad port name '{name}'")
                continue
            value = node_to_data(value_node, self.path)
            spec = value if isinstance(value, dict) else {"direction": value}
            direction = spec.get("direction")
            if direction not in ("in", "out"):
                self._problem(self._loc(value_node),
                              f"port '{name}': direction must be 'in' or 'out', got "
                              f"{direction!r}")
                continue
            extra = set(spec) - {"direction", "default", "doc"}
            if extra:
                self._problem(self._loc(value_node),
                              f"port '{name}': unknown keys {sorted(extra)}")
            out[name] = DeclaredPort(name, direction, loc, spec.get("default"),
                                     str(spec.get("doc", "")))
        return out

    # ---------------------------------------------------------------- nodes

    def node(self, node: yaml.Node) -> NodeSpec | None:
        """A tree node, or None when it is too broken to keep (its problems are recorded)."""
        loc = self._loc(node)
        if not isinstance(node, yaml.MappingNode) or not node.value:
            self._problem(loc, "a tree node must be a mapping: 'behaviour: NAME', 'subtree: "
                          "NAME' or one of " + ", ".join(f"'{k}'" for k in
                                                         [*COMPOSITES, *DECORATORS]))
            return None
        keys = {k.value: (k, v) for k, v in node.value}
        if "behaviour" in keys:
            return self._leaf(loc, keys)
        if "subtree" in keys:
            return self._subtree_ref(loc, keys)
        if len(keys) != 1:
            self._problem(loc, "a composite or decorator is a single-key mapping (found "
                          f"{', '.join(repr(k) for k in keys)}); a leaf needs 'behaviour:'")
            return None
        (kind, (key_node, body)), = keys.items()
        kloc = self._loc(key_node)
        if kind not in COMPOSITES and kind not in DECORATORS:
            self._problem(kloc, f"unknown node type '{kind}'{did_you_mean(kind, KEYWORDS)}")
            return None
        if not isinstance(body, yaml.MappingNode):
            what = "children" if kind in COMPOSITES else "child"
            self._problem(self._loc(body), f"'{kind}' holds a mapping with '{what}:'")
            return None
        return self._inner(kind, kloc, body)

    def _inner(self, kind: str, loc: Location, body: yaml.MappingNode) -> NodeSpec:
        spec = NodeSpec(kind, loc)
        is_composite = kind in COMPOSITES
        options = {o.name: o for o in (COMPOSITES if is_composite else DECORATORS)[kind]}
        allowed = {"name", "children" if is_composite else "child", *options}
        body_keys = {k.value: (k, v) for k, v in body.value}
        for key, (key_node, value_node) in body_keys.items():
            kl = self._loc(key_node)
            if key not in allowed:
                hint = did_you_mean(key, allowed)
                if not hint and key in ("child", "children"):
                    hint = f" ('{kind}' takes '{'children' if is_composite else 'child'}')"
                self._problem(kl, f"unknown key '{key}' in '{kind}'{hint}")
            elif key == "name":
                spec.name = self._name(value_node)
            elif key == "children":
                if not isinstance(value_node, yaml.SequenceNode) or not value_node.value:
                    self._problem(self._loc(value_node),
                                  f"'{kind}' needs a non-empty list of children")
                    continue
                for item in value_node.value:
                    child = self.node(item)
                    if child is not None:
                        spec.children.append(child)
            elif key == "child":
                if isinstance(value_node, yaml.SequenceNode):
                    self._problem(self._loc(value_node),
                                  f"'{kind}' decorates one child (a mapping, not a list)")
                    continue
                child = self.node(value_node)
                if child is not None:
                    spec.children.append(child)
            else:
                value = self.scalar(value_node)
                problem = options[key].check(value)
                if problem:
                    self._problem(self._loc(value_node), f"'{kind}': {problem}")
                else:
                    spec.options[key] = float(value) if options[key].type is float else value
        for option in options.values():
            if option.name not in body_keys:
                if option.required:
                    self._problem(loc, f"'{kind}' needs '{option.name}:' ({option.hint()})")
                else:
                    spec.options[option.name] = option.default
        needed = "children" if is_composite else "child"
        if needed not in body_keys:
            self._problem(loc, f"'{kind}' needs '{needed}:'")
        if kind == "parallel" and spec.options.get("policy") == "success_on_one" \
                and "synchronise" in body_keys:
            self._problem(loc, "'parallel': 'synchronise' only applies to policy success_on_all")
        return spec

    def _name(self, node: yaml.Node) -> str | None:
        value = self.scalar(node)
        if not isinstance(value, str) or not value.strip():
            self._problem(self._loc(node), f"'name' must be a non-empty string, got {value!r}")
            return None
        return value

    # ---------------------------------------------------------------- leaves

    def _leaf(self, loc: Location, keys: _Entries) -> NodeSpec | None:
        spec = NodeSpec("behaviour", loc)
        allowed = ("behaviour", "name", "params", "ports")
        for key, (key_node, _) in keys.items():
            if key not in allowed:
                self._problem(self._loc(key_node), f"unknown key '{key}' in a "
                              f"behaviour leaf{did_you_mean(key, allowed)}")
        name_node = keys["behaviour"][1]
        target = self.scalar(name_node)
        if not isinstance(target, str):
            self._problem(self._loc(name_node), f"'behaviour' must name a registered "
                          f"behaviour, got {target!r}")
            return None
        spec.target = target
        known = registry.load_all()
        if target not in known:
            self._problem(self._loc(name_node), f"unknown behaviour '{target}'"
                          f"{did_you_mean(target, known)}")
            return None
        behaviour = known[target]
        if "name" in keys:
            spec.name = self._name(keys["name"][1])
        spec.params = self._params(behaviour, loc, keys.get("params"))
        if "ports" in keys:
            spec.ports = self._port_values(keys["ports"][1])
        check_leaf_ports(behaviour, loc, spec.ports, self.problems)
        return spec

    def _params(self, behaviour: registry.BehaviourSpec, loc: Location,
                entry: tuple[yaml.Node, yaml.Node] | None) -> dict[str, Any]:
        given: dict[str, GivenParam] = {}
        if entry is not None:
            node = entry[1]
            if isinstance(node, yaml.MappingNode):
                given = {k.value: (self._loc(k), self._loc(v), node_to_data(v, self.path))
                         for k, v in node.value}
            elif not (isinstance(node, yaml.ScalarNode) and node.tag.endswith(":null")):
                self._problem(self._loc(node), "'params' must be a mapping")
        return check_leaf_params(behaviour, loc, given, self.problems)

    def _port_values(self, node: yaml.Node) -> dict[str, PortValue]:
        out: dict[str, PortValue] = {}
        if not isinstance(node, yaml.MappingNode):
            self._problem(self._loc(node), "'ports' must map port names to "
                          "\"{blackboard_key}\" or constants")
            return out
        for key_node, value_node in node.value:
            value = port_value(self._loc(value_node), key_node.value,
                               node_to_data(value_node, self.path), self.problems)
            if value is not None:
                out[key_node.value] = value
        return out

    def _subtree_ref(self, loc: Location, keys: _Entries) -> NodeSpec | None:
        spec = NodeSpec("subtree", loc)
        allowed = ("subtree", "name", "ports")
        for key, (key_node, _) in keys.items():
            if key not in allowed:
                self._problem(self._loc(key_node), f"unknown key '{key}' in a subtree "
                              f"reference{did_you_mean(key, allowed)}")
        target = self.scalar(keys["subtree"][1])
        if not isinstance(target, str):
            self._problem(self._loc(keys["subtree"][1]),
                          f"'subtree' must name a tree, got {target!r}")
            return None
        spec.target = target
        spec.options["target_loc"] = self._loc(keys["subtree"][1])
        if "name" in keys:
            spec.name = self._name(keys["name"][1])
        if "ports" in keys:
            spec.ports = self._port_values(keys["ports"][1])
        return spec
