"""Setting values in a YAML file in place, its comments, order and layout kept.

The calibration commands write their results (a gripper's ``zero_offset_ticks`` and
``m_per_tick``, a sensor's ``calibration``, a landmark's pose) into the operator's hardware
file, which carries the lab's notes in its comments. The file is composed with PyYAML, which
records where every key and value starts and ends; only the text of the values being set is
replaced. A key that is not there yet is added to its mapping: a block mapping gets a line at
its key's indentation after its last entry, a flow mapping (``{a: 1, b: 2}``) one more entry.
A missing mapping is added as a whole. The result is parsed again and each value read back
before the file is replaced (atomically).
"""

from __future__ import annotations

import math
import os
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import yaml

from cabletree.errors import ConfigError

__all__ = ["render", "set_values"]


def render(value: Any) -> str:
    """A number, string or list of numbers as YAML text that PyYAML reads back as given.

    Floats always carry a decimal point (PyYAML reads ``3e-05`` as a string).

    Raises:
        ValueError: a value of another type, or a non-finite number.
    """
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ValueError(f"cannot write the non-finite number {value}")
        text = repr(value)
        mantissa, e, exponent = text.partition("e")
        if "." not in mantissa:
            mantissa += ".0"
        return mantissa + (e + exponent if e else "")
    if isinstance(value, str):
        return value if _plain(value) else yaml.safe_dump(value, default_style='"').strip()
    if isinstance(value, Sequence):
        return "[" + ", ".join(render(v) for v in value) + "]"
    raise ValueError(f"cannot write a {type(value).__name__} value")


def _plain(text: str) -> bool:
    """Whether a string reads back as itself without quotes."""
    try:
        return bool(text) and yaml.safe_load(text) == text and "#" not in text \
            and ": " not in text and "\n" not in text
    except yaml.YAMLError:
        return False


def _end(node: yaml.Node) -> int:
    """Where a node's own text ends (a block collection: its last item's end)."""
    if isinstance(node, yaml.MappingNode | yaml.SequenceNode) and not node.flow_style \
            and node.value:
        last = node.value[-1]
        return _end(last[1] if isinstance(last, tuple) else last)
    return node.end_mark.index


def _entry_text(keys: Sequence[str], value_text: str, indent: int, flow: bool) -> str:
    """``a: {b: v}`` (flow) or ``a:\\n  b: v`` (block) for the keys still missing."""
    if len(keys) == 1:
        return f"{keys[0]}: {value_text}"
    if flow:
        return f"{keys[0]}: {{{_entry_text(keys[1:], value_text, 0, True)}}}"
    inner = _entry_text(keys[1:], value_text, indent + 2, False)
    return f"{keys[0]}:\n{' ' * (indent + 2)}{inner}"


def _set(text: str, keys: Sequence[str], value_text: str, source: str) -> str:
    root = yaml.compose(text)
    if root is None:
        return text + _entry_text(keys, value_text, 0, False) + "\n"
    node = root
    for depth, key in enumerate(keys):
        if not isinstance(node, yaml.MappingNode):
            where = ".".join(keys[:depth])
            raise ConfigError(f"expected a mapping to set '{'.'.join(keys)}' in", source, where)
        pair = next(((k, v) for k, v in node.value if k.value == key), None)
        if pair is None:
            return _insert(text, node, node is root, keys[depth:], value_text)
        k, v = pair
        if depth < len(keys) - 1:
            node = v
            continue
        if isinstance(v, yaml.ScalarNode) and v.tag.endswith(":null") and v.value == "":
            colon = text.index(":", k.end_mark.index)
            return text[:colon + 1] + " " + value_text + text[colon + 1:]
        if isinstance(v, yaml.ScalarNode) or v.flow_style:
            return _replace_keeping_comment(text, v.start_mark.index, v.end_mark.index,
                                            value_text)
        # a block collection becomes a flow one on its key's line
        return text[:k.end_mark.index] + ": " + value_text + text[_end(v):]
    raise AssertionError("unreachable")


def _replace_keeping_comment(text: str, start: int, end: int, value_text: str) -> str:
    """Replace ``text[start:end]``; a comment after it on the same line keeps its column
    where the line leaves room (at least one space before it)."""
    rest = text[end:]
    gap = len(rest) - len(rest.lstrip(" "))
    if rest[gap:gap + 1] == "#" and gap > 0:
        gap = max(1, gap + (end - start) - len(value_text))
        rest = " " * gap + rest.lstrip(" ")
    return text[:start] + value_text + rest


def _insert(text: str, node: yaml.MappingNode, is_root: bool, keys: Sequence[str],
            value_text: str) -> str:
    if node.flow_style:
        close = node.end_mark.index - 1
        while text[close] != "}":
            close -= 1
        sep = ", " if node.value else ""
        return text[:close] + sep + _entry_text(keys, value_text, 0, True) + text[close:]
    if is_root:
        body = text if text.endswith("\n") else text + "\n"
        return body + _entry_text(keys, value_text, 0, False) + "\n"
    indent = node.value[0][0].start_mark.column if node.value else 2
    end = _end(node.value[-1][1]) if node.value else node.start_mark.index
    line_end = text.find("\n", end)
    if line_end < 0:
        text, line_end = text + "\n", len(text)
    entry = "\n" + " " * indent + _entry_text(keys, value_text, indent, False)
    return text[:line_end] + entry + text[line_end:]


def _get(data: Any, keys: Sequence[str]) -> Any:
    for key in keys:
        data = data[key]
    return data


def set_values(path: str | Path, values: Mapping[str, Any]) -> None:
    """Set dotted keys of a YAML file to values, keeping everything else of the file.

    Args:
        path: the file (its mappings are composed and edited in place).
        values: dotted key (``moving_gripper.m_per_tick``, ``landmarks.jack``) -> value
            (a number, string, or list of numbers).

    Raises:
        ConfigError: the file cannot be read, parsed or written, or a key's parent is not a
            mapping (file and key named).
    """
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise ConfigError(f"cannot read: {exc.strerror or exc}", str(p)) from None
    try:
        for dotted, value in values.items():
            text = _set(text, dotted.split("."), render(value), str(p))
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f"not valid YAML: {exc}", str(p)) from None
    for dotted, value in values.items():
        got = _get(data, dotted.split("."))
        want = list(value) if isinstance(value, Sequence) and not isinstance(value, str) \
            else value
        if got != want:
            raise ConfigError(f"wrote {dotted} but it reads back as {got!r}, not {want!r}",
                              str(p), dotted)
    fd, tmp = tempfile.mkstemp(dir=p.parent, prefix=f".{p.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
        if p.exists():
            os.chmod(tmp, p.stat().st_mode & 0o7777)
        os.replace(tmp, p)
    except OSError as exc:
        Path(tmp).unlink(missing_ok=True)
        raise ConfigError(f"cannot write: {exc.strerror or exc}", str(p)) from None
