"""Safe reading of the YAML files users write (cables, hardware, trees, calibrations).

Every loader goes through :func:`compose_file` and :func:`node_to_data`: safe YAML only (no
Python tags), UTF-8 only, duplicate keys rejected, bounded depth and alias expansion, and every
problem reported as a :class:`~cabletree.errors.ConfigError` that names the file, line and
column. :func:`load_mapping` also returns where each value stood, so a validator can point at
the offending field.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml

from cabletree.errors import ConfigError, Location

__all__ = [
    "MAX_DEPTH",
    "MAX_NODES",
    "Marks",
    "compose_file",
    "get_number",
    "get_string",
    "load_mapping",
    "location_of",
    "node_to_data",
    "read_text",
]

MAX_DEPTH = 64
"""Deepest nesting of YAML collections accepted."""
MAX_NODES = 200_000
"""Most YAML nodes visited while converting one file (bounds alias expansion)."""
MAX_BYTES = 4 * 1024 * 1024
"""Largest file accepted."""

Marks = dict[str, Location]
"""Where each dotted key path of a loaded mapping stood in its file."""


def location_of(node: yaml.Node | None, source: str) -> Location:
    """The 1-based location of a YAML node's start.

    Args:
        node: a composed node (or None).
        source: the file name to report.

    Returns:
        The location; line 0 when the node carries no mark.
    """
    if node is None or node.start_mark is None:
        return Location(source)
    return Location(source, node.start_mark.line + 1, node.start_mark.column + 1)


def read_text(path: str | Path) -> str:
    """Read a user file as UTF-8 text.

    Args:
        path: the file.

    Returns:
        Its text.

    Raises:
        ConfigError: missing, unreadable, too large, or not UTF-8 (with the line and column of
            the first bad byte).
    """
    src = str(path)
    p = Path(path)
    try:
        raw = p.read_bytes()
    except FileNotFoundError:
        raise ConfigError("file not found", Location(src)) from None
    except IsADirectoryError:
        raise ConfigError("is a directory, expected a file", Location(src)) from None
    except OSError as exc:
        raise ConfigError(f"cannot read: {exc.strerror}", Location(src)) from None
    if len(raw) > MAX_BYTES:
        raise ConfigError(f"file is larger than {MAX_BYTES} bytes", Location(src))
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        before = raw[: exc.start]
        line = before.count(b"\n") + 1
        column = exc.start - (before.rfind(b"\n") + 1) + 1
        raise ConfigError(
            f"not valid UTF-8 (byte 0x{raw[exc.start]:02x})", Location(src, line, column)
        ) from None


def compose_file(path: str | Path, text: str | None = None) -> yaml.Node | None:
    """Parse a YAML file into a node tree with line/column marks, safely.

    Args:
        path: the file (used for messages, and read unless ``text`` is given).
        text: the file's text, if already read.

    Returns:
        The root node, or None for an empty document.

    Raises:
        ConfigError: unreadable file or YAML syntax error, located.
    """
    src = str(path)
    if text is None:
        text = read_text(path)
    try:
        return yaml.compose(text, Loader=yaml.SafeLoader)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        where = Location(src, mark.line + 1, mark.column + 1) if mark else Location(src)
        problem = exc.problem or exc.context or "invalid YAML"
        raise ConfigError(f"YAML syntax error: {problem}", where) from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"YAML error: {exc}", Location(src)) from None


_PLAIN_TAGS = {"tag:yaml.org,2002:map", "tag:yaml.org,2002:seq"}


class _Converter:
    """Node tree -> plain data, with duplicate-key, depth and size checks."""

    def __init__(self, source: str, marks: Marks | None):
        self.source = source
        self.marks = marks
        self.visited = 0
        self.constructor = yaml.SafeLoader("")

    def convert(self, node: yaml.Node, path: str, depth: int) -> Any:
        self.visited += 1
        if self.visited > MAX_NODES:
            raise ConfigError(
                f"document expands to more than {MAX_NODES} nodes (alias bomb?)",
                location_of(node, self.source),
            )
        if depth > MAX_DEPTH:
            raise ConfigError(
                f"nesting deeper than {MAX_DEPTH} levels", location_of(node, self.source)
            )
        if self.marks is not None and path:
            self.marks.setdefault(path, location_of(node, self.source))
        if isinstance(node, yaml.MappingNode | yaml.SequenceNode) and node.tag not in _PLAIN_TAGS:
            raise ConfigError(f"unsupported YAML tag '{node.tag}'", location_of(node, self.source))
        if isinstance(node, yaml.MappingNode):
            out: dict[Any, Any] = {}
            for key_node, value_node in node.value:
                if key_node.tag == "tag:yaml.org,2002:merge":
                    raise ConfigError("merge keys ('<<') are not supported",
                                      location_of(key_node, self.source))
                key = self.convert(key_node, "", depth + 1)
                if not isinstance(key, str | int | float | bool) or key is None:
                    raise ConfigError("mapping keys must be plain scalars",
                                      location_of(key_node, self.source))
                if key in out:
                    raise ConfigError(f"duplicate key '{key}'", location_of(key_node, self.source))
                child = f"{path}.{key}" if path else str(key)
                out[key] = self.convert(value_node, child, depth + 1)
            return out
        if isinstance(node, yaml.SequenceNode):
            return [
                self.convert(item, f"{path}[{i}]", depth + 1) for i, item in enumerate(node.value)
            ]
        try:
            return self.constructor.construct_object(node, deep=True)
        except yaml.constructor.ConstructorError as exc:
            raise ConfigError(
                f"unsupported YAML value: {exc.problem}", location_of(node, self.source)
            ) from None


def node_to_data(node: yaml.Node | None, source: str, marks: Marks | None = None) -> Any:
    """Convert a composed node tree to plain Python data.

    Args:
        node: the root node (None gives None).
        source: file name for messages.
        marks: if given, filled with the location of every dotted key path.

    Returns:
        dicts, lists and scalars.

    Raises:
        ConfigError: duplicate keys, too deep, too many nodes, or an unsupported tag.
    """
    if node is None:
        return None
    return _Converter(source, marks).convert(node, "", 0)


def load_mapping(path: str | Path, what: str = "file") -> tuple[dict[str, Any], Marks]:
    """Load a YAML file whose top level must be a mapping.

    Args:
        path: the file.
        what: what the file is, for messages ("cable file", "hardware file", ...).

    Returns:
        ``(data, marks)``: the mapping and the location of each dotted key path.

    Raises:
        ConfigError: unreadable, invalid YAML, or not a mapping at the top.
    """
    src = str(path)
    root = compose_file(path)
    marks: Marks = {}
    data = node_to_data(root, src, marks)
    if not isinstance(data, dict):
        raise ConfigError(f"a {what} must be a YAML mapping at the top level",
                          location_of(root, src))
    return data, marks


def _where(marks: Marks | None, key: str, source: str) -> Location:
    if marks and key in marks:
        return marks[key]
    if marks and "." in key:
        parent = key.rsplit(".", 1)[0]
        if parent in marks:
            return marks[parent]
    return Location(source)


def get_number(
    data: Mapping[str, Any],
    key: str,
    *,
    source: str,
    marks: Marks | None = None,
    prefix: str = "",
    default: float | None = None,
    positive: bool = False,
    minimum: float | None = None,
    maximum: float | None = None,
) -> float:
    """Read a finite number from a loaded mapping, with a located error if it is bad.

    Args:
        data: the mapping.
        key: the key in it.
        source: file name for messages.
        marks: locations from :func:`load_mapping`.
        prefix: dotted path of ``data`` inside the file ("" at top level).
        default: value when the key is absent; None makes the key required.
        positive: require > 0.
        minimum: require >= minimum.
        maximum: require <= maximum.

    Returns:
        The value as float.

    Raises:
        ConfigError: missing, not a number, not finite, or out of range; names the field.
    """
    field = f"{prefix}.{key}" if prefix else key
    if key not in data or data[key] is None:
        if default is not None:
            return float(default)
        raise ConfigError("missing (required number)", _where(marks, prefix, source)
                          if prefix else Location(source), field)
    value = data[key]
    where = _where(marks, field, source)
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f"expected a number, got {type(value).__name__} {value!r}", where, field)
    value = float(value)
    if not math.isfinite(value):
        raise ConfigError(f"must be finite, got {value}", where, field)
    if positive and value <= 0:
        raise ConfigError(f"must be > 0, got {value:g}", where, field)
    if minimum is not None and value < minimum:
        raise ConfigError(f"must be >= {minimum:g}, got {value:g}", where, field)
    if maximum is not None and value > maximum:
        raise ConfigError(f"must be <= {maximum:g}, got {value:g}", where, field)
    return value


def get_string(
    data: Mapping[str, Any],
    key: str,
    *,
    source: str,
    marks: Marks | None = None,
    prefix: str = "",
    default: str | None = None,
) -> str:
    """Read a non-empty string from a loaded mapping (see :func:`get_number`)."""
    field = f"{prefix}.{key}" if prefix else key
    if key not in data or data[key] is None:
        if default is not None:
            return default
        raise ConfigError("missing (required string)", Location(source), field)
    value = data[key]
    if not isinstance(value, str) or not value.strip():
        raise ConfigError(f"expected a non-empty string, got {value!r}",
                          _where(marks, field, source), field)
    return value
