"""Safe YAML reading: located errors, UTF-8, duplicates, alias bombs, depth."""

from __future__ import annotations

import pytest

from cabletree.config import compose_file, load_mapping, node_to_data
from cabletree.errors import ConfigError


def test_syntax_errors_are_located(tmp_path):
    f = tmp_path / "a.yaml"
    f.write_text("a: 1\nb: [1, 2\n")
    with pytest.raises(ConfigError, match=rf"{f}:\d+:\d+: YAML syntax error"):
        compose_file(f)


def test_non_utf8_is_located(tmp_path):
    f = tmp_path / "a.yaml"
    f.write_bytes(b"a: 1\nb: caf\xe9\n")
    with pytest.raises(ConfigError, match=rf"{f}:2:7: not valid UTF-8"):
        compose_file(f)


def test_python_tags_are_refused(tmp_path):
    f = tmp_path / "a.yaml"
    f.write_text("a: !!python/object/apply:os.system ['true']\n")
    with pytest.raises(ConfigError, match=rf"{f}:1:4"):
        load_mapping(f)


def test_alias_bomb_is_bounded(tmp_path):
    lines = ["a0: &a0 [x, x, x, x, x, x, x, x, x, x]"]
    for i in range(1, 9):
        prev = f"*a{i - 1}"
        lines.append(f"a{i}: &a{i} [{', '.join([prev] * 10)}]")
    f = tmp_path / "bomb.yaml"
    f.write_text("\n".join(lines) + "\n")
    with pytest.raises(ConfigError, match="alias bomb"):
        load_mapping(f)


def test_deep_nesting_is_bounded(tmp_path):
    f = tmp_path / "deep.yaml"
    f.write_text("a: " + "[" * 100 + "]" * 100 + "\n")
    with pytest.raises(ConfigError, match="nesting deeper"):
        load_mapping(f)


def test_marks_point_at_values(tmp_path):
    f = tmp_path / "m.yaml"
    f.write_text("top:\n  inner: 3\nlist:\n  - 1\n")
    data, marks = load_mapping(f)
    assert data == {"top": {"inner": 3}, "list": [1]}
    assert (marks["top.inner"].line, marks["top.inner"].column) == (2, 10)
    assert marks["list[0]"].line == 4
    assert node_to_data(None, "x") is None
