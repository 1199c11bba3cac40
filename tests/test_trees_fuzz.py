"""Mutated tree files: the loader answers with located problems or a tree, never a crash."""

from __future__ import annotations

from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cabletree.errors import TreeError
from cabletree.tree_loader import load_trees

ROOT = Path(__file__).resolve().parents[1]
SOURCE = (ROOT / "trees" / "headphone_insertion.yaml").read_bytes().replace(
    b"import: [subtrees/follow.yaml, subtrees/insert.yaml]", b"import: []").replace(
    b"subtree: follow_to_end", b"behaviour: FollowCable").replace(
    b"subtree: align_and_insert", b"behaviour: InsertPlug")
LINES = SOURCE.split(b"\n")
SNIPPETS = [b"{", b"}", b"[", b"- ", b": ", b"&a ", b"*a", b"!!python/name:os.system", b"\xff",
            b"\t", b"memory: maybe", b"behaviour: Nope", b"<<: *a", b"\"{bad key}\"", b"'",
            b"params: {current_ma: -1}", b"cabletree: 3", b"subtree: headphone_insertion"]


@st.composite
def mutated(draw) -> bytes:
    lines = list(LINES)
    for _ in range(draw(st.integers(1, 4))):
        i = draw(st.integers(0, len(lines) - 1))
        op = draw(st.sampled_from(["delete", "duplicate", "insert", "truncate", "indent"]))
        if op == "delete":
            del lines[i]
        elif op == "duplicate":
            lines.insert(i, lines[i])
        elif op == "insert":
            j = draw(st.integers(0, len(lines[i])))
            lines[i] = lines[i][:j] + draw(st.sampled_from(SNIPPETS)) + lines[i][j:]
        elif op == "truncate":
            lines[i] = lines[i][: draw(st.integers(0, len(lines[i])))]
        else:
            lines[i] = b"  " + lines[i]
        if not lines:
            lines = [b""]
    return b"\n".join(lines)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                   HealthCheck.function_scoped_fixture])
@given(mutated())
def test_mutated_trees_give_located_problems_or_a_tree(tmp_path, data):
    path = tmp_path / "t.yaml"
    path.write_bytes(data)
    try:
        trees = load_trees(path)
        for name in trees.trees:
            trees.build(None, name)
    except TreeError as exc:
        assert exc.problems
        for loc, message in exc.problems:
            assert loc.file == str(path) and loc.line >= 1 and loc.column >= 1, (loc, message)
            assert message and "\n" not in message


@pytest.mark.slow
@settings(max_examples=2000, deadline=None, suppress_health_check=[
    HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(mutated())
def test_two_thousand_mutated_trees(tmp_path, data):
    """The [safety] issue's bar: >= 2000 fuzzed tree files, no exception but the library's."""
    test_mutated_trees_give_located_problems_or_a_tree.hypothesis.inner_test(tmp_path, data)
