"""The instantiate phase: parsed, verified trees turned into py_trees behaviours, ports wired.

Each subtree instance gets its own blackboard namespace; only its declared ports cross the
boundary. Problems only visible once subtrees are expanded (a constant of the wrong type passed
through a subtree port, a key read as one type and written as another, a missing skill) are
reported here.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import py_trees
from py_trees.ports_utils import sanitize_name_for_blackboard_use

from cabletree.behaviours import registry
from cabletree.behaviours.decorators import BackendTimeout
from cabletree.errors import CabletreeError, Location, TreeError
from cabletree.trees.spec import NodeSpec, Problem, TreeDef, check_constant

__all__ = ["instantiate"]

_CONSTANT_KEYS = itertools.count()
"""Numbers the blackboard keys holding port constants, unique across every tree built."""

_STATUS_DECORATORS: dict[str, type] = {
    "inverter": py_trees.decorators.Inverter,
    "success_is_running": py_trees.decorators.SuccessIsRunning,
    "success_is_failure": py_trees.decorators.SuccessIsFailure,
    "failure_is_success": py_trees.decorators.FailureIsSuccess,
    "failure_is_running": py_trees.decorators.FailureIsRunning,
    "running_is_failure": py_trees.decorators.RunningIsFailure,
    "running_is_success": py_trees.decorators.RunningIsSuccess,
}


@dataclass(frozen=True)
class _Binding:
    """What a name in a subtree's scope stands for: a blackboard key or a constant."""

    key: str | None = None
    const: Any = None
    loc: Location | None = None  # where a constant was written


class _Builder:
    """Turns validated specs into py_trees nodes, collecting the problems found on the way."""

    def __init__(self, trees: dict[str, TreeDef], context: Any) -> None:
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
        """One instance of a tree in ``namespace``, its root named after the instance."""
        if tree.root is None:
            raise TreeError([(tree.loc, f"tree '{tree.name}' has no root")])
        root = self.node(tree.root, namespace, scope)
        if root is not None and tree.root.kind not in ("behaviour", "subtree") \
                and tree.root.name is None:
            root.name = instance_name
        return root

    def resolve(self, ref: str, namespace: str, scope: dict[str, _Binding]) -> _Binding:
        """What a ``{ref}`` stands for inside ``namespace``."""
        if ref.startswith("/"):
            return _Binding(key=ref)
        head = ref.split("/", 1)[0]
        if head in scope and "/" not in ref:
            return scope[head]
        return _Binding(key=f"{namespace.rstrip('/')}/{ref}")

    def node(self, spec: NodeSpec, namespace: str,
             scope: dict[str, _Binding]) -> py_trees.behaviour.Behaviour | None:
        """A node and its children; None when a problem stopped it."""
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
        """A behaviour, its ports remapped to blackboard keys (constants get keys of their own)."""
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
            if port is None:  # the load phase checked every port name against the registry
                raise RuntimeError(f"behaviour {behaviour.name} has no port '{port_name}'")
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
            converted, problem = check_constant(port.info.data_type, binding.const)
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
        """An instance of another tree in a namespace of its own, its declared ports bound."""
        tree = self.trees[spec.target]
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


def instantiate(trees: dict[str, TreeDef], name: str,
                context: Any = None) -> py_trees.behaviour.Behaviour:
    """Build one verified tree as py_trees behaviours.

    Args:
        trees: every verified tree, by name (subtrees are looked up here).
        name: the tree to build; must be in ``trees``.
        context: the robot context behaviours act through, or None for a tree that is only
            shown; with a context, every behaviour's skills must be available.

    Returns:
        The root behaviour.

    Raises:
        TreeError: the problems found while building, in the order found.
    """
    builder = _Builder(trees, context)
    root = builder.instance(trees[name], "/", {}, name)
    builder.check_wiring()
    if builder.problems:
        raise TreeError(builder.problems)
    if root is None:
        raise TreeError([(trees[name].loc, f"tree '{name}' builds to nothing")])
    return root
