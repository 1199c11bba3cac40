"""Task trees from YAML, under their older import path.

The tree layer lives in :mod:`cabletree.trees`; this module keeps the old import path.
"""

from cabletree.trees import (
    COMPOSITES,
    DECORATORS,
    MAX_TREE_DEPTH,
    MAX_TREE_NODES,
    MAX_YAML_NODES,
    SCHEMA_VERSION,
    DeclaredPort,
    NodeSpec,
    PortValue,
    Problem,
    TreeDef,
    TreeSet,
    build_tree,
    load_trees,
)

__all__ = [
    "COMPOSITES",
    "DECORATORS",
    "MAX_TREE_DEPTH",
    "MAX_TREE_NODES",
    "MAX_YAML_NODES",
    "SCHEMA_VERSION",
    "DeclaredPort",
    "NodeSpec",
    "PortValue",
    "Problem",
    "TreeDef",
    "TreeSet",
    "build_tree",
    "load_trees",
]
