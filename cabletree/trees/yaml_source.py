"""The load phase: tree files read safely, their imports followed, parsed into tree definitions.

Reading is safe (no Python tags, no eval, no imports of dotted paths) and bounded (nesting and
alias expansion); duplicate keys are refused. Problems are collected as ``(Location, message)``
rather than raised, so one pass reports them all.
"""

from __future__ import annotations

import os

import yaml

from cabletree.config import MAX_DEPTH, compose_file, location_of
from cabletree.errors import ConfigError, Location, did_you_mean
from cabletree.trees.spec import (
    MAX_YAML_NODES,
    NAME_RE,
    SCHEMA_VERSION,
    ParsedTrees,
    Problem,
    read_once,
)
from cabletree.trees.yaml_nodes import NodeParser

__all__ = ["load"]

_SCALAR_TAGS = {f"tag:yaml.org,2002:{t}" for t in ("str", "int", "float", "bool", "null")}
_COLLECTION_TAGS = {"tag:yaml.org,2002:map", "tag:yaml.org,2002:seq"}
_TOP_KEYS = ("cabletree", "trees", "main", "import", "doc")


class _YamlGuard:
    """Pre-checks of one file's YAML: depth (before composing, which recurses), then on the
    composed nodes duplicate keys, tags, recursive aliases and alias expansion."""

    def __init__(self, source: str, problems: list[Problem]) -> None:
        self.source = source
        self.problems = problems

    def depth_ok(self, text: str) -> bool:
        """Whether no collection nests deeper than :data:`~cabletree.config.MAX_DEPTH`."""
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
        """Whether the composed document is plain, finite and free of duplicate keys."""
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


class _Source:
    """The state of one load: the trees parsed so far and the files already read."""

    def __init__(self, path: str, problems: list[Problem]) -> None:
        self.parsed = ParsedTrees(path, Location(path))
        self.problems = problems
        self._loaded: set[str] = set()
        self._first_tree: dict[str, str] = {}

    def _problem(self, loc: Location, message: str) -> None:
        self.problems.append((loc, message))

    def load_file(self, path: str, imported_at: Location | None) -> None:
        """Read and parse one file (once), following its imports first.

        Args:
            path: the file.
            imported_at: the ``import`` entry naming it; None for the main file.
        """
        text = read_once(path, self._loaded, self.problems, imported_at, "import")
        if text is None:
            return
        self.parsed.files.append(path)
        guard = _YamlGuard(path, self.problems)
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

    def _parse_file(self, path: str, root: yaml.Node, is_main: bool) -> None:
        parser = NodeParser(path, self.problems)
        loc = location_of(root, path)
        if not isinstance(root, yaml.MappingNode):
            self._problem(loc, "a tree file must be a mapping with 'cabletree: 1' and 'trees:'")
            return
        top = {k.value: (k, v) for k, v in root.value}
        for name, (k, _) in top.items():
            if name not in _TOP_KEYS:
                self._problem(location_of(k, path), f"unknown top-level key '{name}'"
                              f"{did_you_mean(name, ['cabletree', 'trees', 'main', 'import'])}")
        if "cabletree" not in top:
            self._problem(loc, f"missing 'cabletree: {SCHEMA_VERSION}' (the schema version)")
        else:
            version = parser.scalar(top["cabletree"][1])
            if version != SCHEMA_VERSION or isinstance(version, bool):
                self._problem(location_of(top["cabletree"][1], path),
                              f"unsupported schema version {version!r} (this cabletree reads "
                              f"version {SCHEMA_VERSION})")
        if "import" in top:
            for rel, at in self._imports(parser, top["import"][1]):
                target = os.path.normpath(os.path.join(os.path.dirname(path), rel))
                if not os.path.isfile(target):
                    self._problem(at, f"cannot import '{rel}': file not found (looked for "
                                      f"{target})")
                    continue
                self.load_file(target, at)
        if "trees" not in top:
            self._problem(loc, "missing 'trees:' (name -> tree)")
        else:
            self._parse_trees(parser, top["trees"][1])
        if is_main:
            if "main" in top:
                value_node = top["main"][1]
                main = parser.scalar(value_node)
                if not isinstance(main, str):
                    self._problem(location_of(value_node, path),
                                  f"'main' must name a tree, got {main!r}")
                else:
                    self.parsed.main = main
                    self.parsed.main_loc = location_of(value_node, path)
            else:
                self.parsed.main = self._first_tree.get(path)
                self.parsed.main_loc = loc

    def _imports(self, parser: NodeParser, node: yaml.Node) -> list[tuple[str, Location]]:
        items = node.value if isinstance(node, yaml.SequenceNode) else [node]
        out = []
        for item in items:
            value = parser.scalar(item) if isinstance(item, yaml.ScalarNode) else None
            if not isinstance(value, str) or not value.strip():
                self._problem(location_of(item, parser.path), "'import' entries must be file "
                              "paths")
                continue
            out.append((value, location_of(item, parser.path)))
        return out

    def _parse_trees(self, parser: NodeParser, node: yaml.Node) -> None:
        path = parser.path
        if not isinstance(node, yaml.MappingNode) or not node.value:
            self._problem(location_of(node, path), "'trees' must map tree names to trees")
            return
        trees = self.parsed.trees
        for key_node, value_node in node.value:
            name = key_node.value
            loc = location_of(key_node, path)
            if not NAME_RE.match(name):
                self._problem(loc, f"bad tree name '{name}' (letters, digits, '_' and '-')")
                continue
            if name in trees:
                first = trees[name].loc
                self._problem(loc, f"tree '{name}' is already defined at {first}")
                continue
            self._first_tree.setdefault(path, name)
            trees[name] = parser.tree_def(name, loc, value_node)


def load(path: str, problems: list[Problem]) -> ParsedTrees:
    """Read a tree file and the files it imports, parsing every tree.

    Args:
        path: the main file.
        problems: where problems are added, as ``(Location, message)``; the trees that parsed
            are returned even when there are some.

    Returns:
        The parsed trees, ``main`` and the files read.
    """
    source = _Source(path, problems)
    source.load_file(path, None)
    return source.parsed
