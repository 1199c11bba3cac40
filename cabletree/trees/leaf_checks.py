"""Checks of a behaviour leaf against the registry, shared by every tree file format.

A source (YAML, BehaviorTree.CPP XML) reads a leaf's parameters and port values with their
locations; these functions check them against the behaviour's
:class:`~cabletree.behaviours.registry.BehaviourSpec`, so every format reports the same
problems in the same words.
"""

from __future__ import annotations

from typing import Any

from cabletree.behaviours import registry
from cabletree.errors import Location, did_you_mean
from cabletree.trees.spec import KEY_RE, PortValue, Problem, check_constant

__all__ = ["GivenParam", "check_leaf_params", "check_leaf_ports", "port_value"]

GivenParam = tuple[Location, Location, Any]
"""A parameter as written: where its key stood, where its value stood, and the value."""


def check_leaf_params(behaviour: registry.BehaviourSpec, loc: Location,
                      given: dict[str, GivenParam], problems: list[Problem]) -> dict[str, Any]:
    """A leaf's parameters checked and converted, defaults filled in.

    Args:
        behaviour: the registered behaviour.
        loc: where the leaf stands (for missing parameters).
        given: name -> (key location, value location, value) as written.
        problems: where problems are added.

    Returns:
        The checked parameters, with the defaults of those not given.
    """
    out: dict[str, Any] = {}
    for key, (key_loc, value_loc, raw) in given.items():
        param = behaviour.param_index.get(key)
        if param is None:
            names = ", ".join(behaviour.param_index) or "none"
            problems.append((key_loc, f"behaviour '{behaviour.name}' has no "
                             f"parameter '{key}'{did_you_mean(key, behaviour.param_index)} "
                             f"(parameters: {names})"))
            continue
        value, problem = param.check(raw)
        if problem:
            problems.append((value_loc, problem))
        else:
            out[key] = value
    for param in behaviour.params:
        if param.name not in given:
            if param.required:
                problems.append((loc, f"behaviour '{behaviour.name}' needs parameter "
                                 f"'{param.name}' ({param.type_text()})"))
            else:
                out[param.name] = param.default
    return out


def port_value(loc: Location, name: str, value: Any, problems: list[Problem]) -> PortValue | None:
    """A port entry as written: ``"{key}"`` is a blackboard reference, anything else a constant.

    Args:
        loc: where the value stands.
        name: the port's name.
        value: the value as written.
        problems: where problems are added.

    Returns:
        The port value, or None when it is malformed or empty.
    """
    if isinstance(value, str) and ("{" in value or "}" in value):
        key = value.strip()
        if not (key.startswith("{") and key.endswith("}") and KEY_RE.match(key[1:-1].strip())):
            problems.append((loc, f"bad blackboard reference {value!r}: write \"{{key}}\" "
                             "with a name of letters, digits and '_' ('/' separates "
                             "namespaces)"))
            return None
        return PortValue(loc, ref=key[1:-1].strip())
    if value is None:
        problems.append((loc, f"port '{name}' is empty: give \"{{key}}\" or a constant"))
        return None
    return PortValue(loc, const=value)


def check_leaf_ports(behaviour: registry.BehaviourSpec, loc: Location,
                     ports: dict[str, PortValue], problems: list[Problem]) -> None:
    """A leaf's port values checked against the behaviour's ports; constants converted.

    Args:
        behaviour: the registered behaviour.
        loc: where the leaf stands (for unwired required inputs).
        ports: port name -> value; constants are replaced by their converted values.
        problems: where problems are added.
    """
    target = behaviour.name
    declared = {p.name: p for p in behaviour.ports()}
    for port_name, value in ports.items():
        port = declared.get(port_name)
        if port is None:
            choices = ", ".join(declared) or "none"
            problems.append((value.loc, f"behaviour '{target}' has no port '{port_name}'"
                             f"{did_you_mean(port_name, declared)} (ports: {choices})"))
        elif value.ref is None:
            if port.direction == "out":
                problems.append((value.loc, f"output port '{port_name}' of '{target}' must "
                                 "name a blackboard key, as \"{key}\""))
            else:
                converted, problem = check_constant(port.info.data_type, value.const)
                if problem:
                    problems.append((value.loc, f"port '{port_name}' of '{target}': {problem}"))
                value.const = converted
    for port in declared.values():
        if port.must_be_wired and port.name not in ports:
            problems.append((loc, f"behaviour '{target}' needs its input port "
                             f"'{port.name}' ({registry.type_name(port.info.data_type)}) wired "
                             "under 'ports:'"))
