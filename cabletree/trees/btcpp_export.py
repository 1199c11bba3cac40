"""Writing trees as BehaviorTree.CPP v4 XML, with the ``<TreeNodesModel>`` Groot2 reads.

A document holds one ``<BehaviorTree ID=...>`` per tree, subtree instances as
``<SubTree ID=...>`` with their port remapping, and a model of every node that is not
BehaviorTree.CPP's own: the registered behaviours (their parameters as input ports with
defaults, then their data ports), the custom composites and decorators
(:mod:`~cabletree.trees.btcpp_names`), and every tree's declared ports as a ``<SubTree>``
model. Parameters are node attributes; only those differing from the default are written.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Iterable
from typing import Any

from cabletree.behaviours import registry
from cabletree.errors import TreeError
from cabletree.trees.btcpp_names import (
    BUILTIN_IDS,
    CUSTOM_MODELS,
    ModelPort,
    node_id,
    spec_to_btcpp,
    text_of,
    type_text,
)
from cabletree.trees.spec import NodeSpec, TreeDef

__all__ = ["behaviour_model", "export_btcpp", "export_palette", "models_element", "to_text"]


def _param_doc(param: registry.Param) -> str:
    extra = f" (one of {', '.join(map(str, param.choices))})" if param.choices else ""
    return f"{param.doc}{extra}".strip()


def behaviour_model(spec: registry.BehaviourSpec) -> ET.Element:
    """A behaviour's model: ``<Action>`` or ``<Condition>`` with its parameters and ports."""
    element = ET.Element("Condition" if spec.kind == "condition" else "Action", ID=spec.name)
    ports: dict[str, ModelPort] = {}
    for param in spec.params:
        default = None if param.required or param.default is None else text_of(param.default)
        tp = str if param.choices else param.type
        ports[param.name] = ModelPort(param.name, "input_port", type_text(tp, param.length),
                                      default, _param_doc(param))
    for port in spec.ports():
        default = text_of(port.info.default_value) if port.info.has_default else None
        direction = "input_port" if port.direction == "in" else "output_port"
        same = ports.get(port.name)
        if same is not None:  # a parameter and a port of one name: a constant or a {key}
            direction = "inout_port"
            doc = f"{same.doc}; as {{key}}: {port.info.description}"
            port_model = ModelPort(port.name, direction, same.type, same.default, doc)
        else:
            port_model = ModelPort(port.name, direction, type_text(port.info.data_type),
                                   default, port.info.description)
        ports[port.name] = port_model
    _add_ports(element, ports.values())
    if spec.doc:
        ET.SubElement(element, "description").text = spec.doc
    return element


def _add_ports(element: ET.Element, ports: Iterable[ModelPort]) -> None:
    for port in ports:
        attrs = {"name": port.name}
        if port.type:
            attrs["type"] = port.type
        if port.default is not None:
            attrs["default"] = port.default
        child = ET.SubElement(element, port.direction, attrs)
        if port.doc:
            child.text = port.doc


def _tree_model(tree: TreeDef) -> ET.Element:
    element = ET.Element("SubTree", ID=tree.name)
    _add_ports(element, (ModelPort(p.name, "input_port" if p.direction == "in"
                                   else "output_port", "",
                                   None if p.default is None else text_of(p.default), p.doc)
                         for p in tree.ports.values()))
    if tree.doc:
        ET.SubElement(element, "description").text = tree.doc
    return element


def models_element(ids: Iterable[str], trees: Iterable[TreeDef] = ()) -> ET.Element:
    """``<TreeNodesModel>`` declaring the given node IDs that are not BehaviorTree.CPP's own,
    and the given trees as ``<SubTree>`` models.

    Args:
        ids: node IDs: registered behaviours and custom composites or decorators (others,
            BehaviorTree.CPP's own, are left out).
        trees: the trees whose declared ports and documentation to model.
    """
    element = ET.Element("TreeNodesModel")
    known = registry.load_all()
    for name in sorted(set(ids) - BUILTIN_IDS):
        if name in known:
            element.append(behaviour_model(known[name]))
        elif name in CUSTOM_MODELS:
            category, ports = CUSTOM_MODELS[name]
            model = ET.SubElement(element, category, ID=name)
            _add_ports(model, ports)
    for tree in trees:
        if tree.ports or tree.doc:
            element.append(_tree_model(tree))
    return element


def _node(spec: NodeSpec, ids: set[str]) -> ET.Element:
    """A node spec and its children as XML elements; the IDs used are added to ``ids``."""
    ident = node_id(spec)
    ids.add(ident)
    attrs: dict[str, str] = {}
    if spec.kind == "subtree":
        attrs["ID"] = spec.target
    if spec.name is not None:
        attrs["name"] = spec.name
    if spec.kind == "behaviour":
        params = registry.get(spec.target).param_index
        for key, value in spec.params.items():
            if value is not None and value != params[key].default:
                attrs[key] = text_of(value)
    elif spec.kind != "subtree":
        attrs.update(spec_to_btcpp(spec.kind, spec.options)[1])
    for port_name, value in spec.ports.items():
        if port_name in attrs:
            raise TreeError([(value.loc, f"'{spec.target}' sets both its parameter and its "
                              f"port '{port_name}': BehaviorTree.CPP XML holds one attribute "
                              "a name (leave the parameter at its default to export)")])
        attrs[port_name] = f"{{{value.ref}}}" if value.ref is not None else text_of(value.const)
    element = ET.Element(ident, attrs)
    for child in spec.children:
        element.append(_node(child, ids))
    return element


def to_text(root: ET.Element) -> str:
    """An element as an indented XML document."""
    ET.indent(root, space="  ")
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="unicode") \
        + "\n"


def export_btcpp(trees: dict[str, TreeDef], main: str | None) -> str:
    """Trees as one BehaviorTree.CPP v4 document.

    Args:
        trees: the trees, by name (a :class:`~cabletree.trees.TreeSet`'s ``trees``), in the
            order to write them.
        main: the tree named by ``main_tree_to_execute``.

    Returns:
        The document's text.

    Raises:
        TreeError: a behaviour sets a parameter and a port of the same name, which one XML
            attribute cannot hold.
    """
    attrs: dict[str, Any] = {"BTCPP_format": "4"}
    if main is not None:
        attrs["main_tree_to_execute"] = main
    root = ET.Element("root", attrs)
    ids: set[str] = set()
    for tree in trees.values():
        element = ET.SubElement(root, "BehaviorTree", ID=tree.name)
        if tree.root is not None:
            element.append(_node(tree.root, ids))
    root.append(models_element(ids, trees.values()))
    return to_text(root)


def export_palette() -> str:
    """The ``<TreeNodesModel>`` of every registered behaviour and custom node, alone."""
    root = ET.Element("root", BTCPP_format="4")
    root.append(models_element([*registry.names(), *CUSTOM_MODELS]))
    return to_text(root)
