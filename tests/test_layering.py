"""The package's layering, as docs/architecture.md states it, checked on every module's imports.

Every ``import`` in ``cabletree/`` (at the top of a module or inside a function) is read with
``ast``; each module belongs to one layer, and a layer may import only the layers below it.
The simulator's ground truth (an attribute named ``truth``) is read only where the page says.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "cabletree"

FOUNDATION = ("cabletree", "cabletree.types", "cabletree.errors", "cabletree.config",
              "cabletree.cables", "cabletree.faults", "cabletree.signals", "cabletree.runlog",
              "cabletree.plugins", "cabletree.metrics", "cabletree.config_edit")
"""Shared by every layer; imports nothing above it."""

LAYERS: dict[str, tuple[str, ...]] = {
    # layer: the module prefixes that belong to it
    "foundation": FOUNDATION,
    "perception": ("cabletree.perception",),
    "control": ("cabletree.control",),
    "contract": ("cabletree.backends", "cabletree.backends.base", "cabletree.backends.envelope"),
    "backends": ("cabletree.backends.pybullet", "cabletree.backends.real",
                 "cabletree.backends.factory"),
    "skills": ("cabletree.skills",),
    "behaviours": ("cabletree.behaviours",),
    "trees": ("cabletree.trees", "cabletree.tree_loader", "cabletree.runner"),
    "programs": ("cabletree.cli", "cabletree.bench", "cabletree.hil", "cabletree.viz",
                 "cabletree.testing", "cabletree.conformance"),
}

ALLOWED: dict[str, set[str]] = {
    "foundation": {"foundation"},
    "perception": {"foundation", "perception"},
    "control": {"foundation", "control"},
    "contract": {"foundation", "contract"},
    "backends": {"foundation", "perception", "contract", "backends"},
    "skills": {"foundation", "perception", "control", "contract", "skills"},
    "behaviours": {"foundation", "skills", "behaviours"},
    "trees": {"foundation", "perception", "contract", "skills", "behaviours", "trees"},
    "programs": set(LAYERS),
}
"""Which layers each layer may import (a layer may always import itself)."""

NO_PY_TREES = ("foundation", "perception", "control", "contract", "backends", "skills")
"""Layers that must work without a tree: they never import py_trees."""

TRUTH_READERS = ("cabletree/backends/pybullet/", "cabletree/bench/", "cabletree/metrics.py",
                 "cabletree/testing.py")
"""The only files that read the simulator's ground truth (an attribute named ``truth``)."""


def _module(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def layer_of(module: str) -> str:
    """The layer of a cabletree module: the one with the longest matching prefix."""
    best, length = "", -1
    for layer, prefixes in LAYERS.items():
        for prefix in prefixes:
            # the package root is a layer's member by itself, not the prefix of every module
            below = prefix != "cabletree" and module.startswith(prefix + ".")
            if (module == prefix or below) and len(prefix) > length:
                best, length = layer, len(prefix)
    if not best:
        raise AssertionError(f"{module} belongs to no layer: add it to docs/architecture.md "
                             f"and to LAYERS")
    return best


def _imports(path: Path) -> list[tuple[int, str]]:
    module = _module(path)
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module or ""
            out.append((node.lineno, name))
            # "from cabletree import metrics" imports a module, not a name of the package
            out += [(node.lineno, f"{name}.{a.name}") for a in node.names
                    if name == "cabletree" and (PACKAGE / f"{a.name}.py").exists()]
    return out


MODULES = sorted(PACKAGE.rglob("*.py"))


def test_every_module_has_a_layer():
    for path in MODULES:
        layer_of(_module(path))


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(PACKAGE.parent)))
def test_a_module_imports_only_the_layers_below_it(path):
    module = _module(path)
    layer = layer_of(module)
    wrong = []
    for line, name in _imports(path):
        if name == "py_trees" or name.startswith("py_trees."):
            if layer in NO_PY_TREES:
                wrong.append(f"line {line}: {name} (the {layer} layer works without a tree)")
            continue
        if not (name == "cabletree" or name.startswith("cabletree.")):
            continue
        if name == "cabletree" and layer != "foundation":
            continue  # the package root: its version
        target = layer_of(name)
        if target not in ALLOWED[layer]:
            wrong.append(f"line {line}: {name} (layer {target})")
    assert not wrong, f"{module} (layer {layer}) imports above itself: " + "; ".join(wrong)


def test_only_the_simulator_the_benchmarks_the_metrics_and_the_test_kit_read_the_truth():
    readers = []
    for path in MODULES:
        rel = path.relative_to(PACKAGE.parent).as_posix()
        if rel.startswith(TRUTH_READERS):
            continue
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Attribute) and node.attr == "truth":
                readers.append(f"{rel}:{node.lineno}")
            if (isinstance(node, ast.Call) and isinstance(node.func, ast.Name)
                    and node.func.id == "getattr" and len(node.args) >= 2
                    and isinstance(node.args[1], ast.Constant) and node.args[1].value == "truth"):
                readers.append(f"{rel}:{node.lineno}")
    assert not readers, "ground truth read outside the simulator, bench, metrics and testing: " \
        + ", ".join(readers)


def test_the_checker_sees_a_violation():
    # the rules themselves must be able to fail: a skill importing py_trees, a behaviour
    # importing the simulator
    assert layer_of("cabletree.skills.follow") == "skills"
    assert "backends" not in ALLOWED["behaviours"] and "contract" not in ALLOWED["behaviours"]
    assert "skills" in NO_PY_TREES
    assert layer_of("cabletree.backends.pybullet.backend") == "backends"
    assert layer_of("cabletree.backends.base") == "contract"


def test_behaviours_reach_no_backend():
    # behaviours talk to skills; even the context's backend attribute is out of their reach
    reached = []
    for path in sorted((PACKAGE / "behaviours").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Attribute) and node.attr in ("backend", "require_backend"):
                reached.append(f"{path.relative_to(PACKAGE.parent)}:{node.lineno}")
    assert not reached, "behaviours reaching the backend: " + ", ".join(reached)
