"""Task trees from YAML or BehaviorTree.CPP XML: load, verify, then instantiate py_trees trees.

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

The phases, one module each:

- load (:mod:`~cabletree.trees.yaml_source`, with :mod:`~cabletree.trees.yaml_nodes`; for
  BehaviorTree.CPP v4 XML :mod:`~cabletree.trees.btcpp_source`; both check leaves with
  :mod:`~cabletree.trees.leaf_checks`): files read and parsed into the specs of
  :mod:`~cabletree.trees.spec`;
- verify (:mod:`~cabletree.trees.checks`): subtree references, cycles, sizes and ``main``;
- instantiate (:mod:`~cabletree.trees.build`): py_trees behaviours, ports wired;

and the runner (:mod:`~cabletree.trees.runner`), which ticks a built tree on the robot.
Trees are written as BehaviorTree.CPP XML by :mod:`~cabletree.trees.btcpp_export`, and a
running tree is served to Groot2's monitor by :mod:`~cabletree.trees.groot`
(``docs/groot.md``).

:func:`load_trees` runs the first two and returns a :class:`TreeSet`, whose
:meth:`~TreeSet.build` runs the third; :func:`build_tree` runs all three.
"""

from cabletree.trees.spec import (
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
)
from cabletree.trees.treeset import TreeSet, build_tree, load_trees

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
