"""The load phase for BehaviorTree.CPP v4 XML: files parsed safely into tree definitions.

The document is read with the standard library's expat, which gives the line and column of
every element. Parsing is safe: a document type declaration (and with it every entity
declaration and external reference) is refused, parameter entities are never parsed, and
nesting and size are bounded. Nodes are checked as in YAML (the registry, the option tables,
:mod:`~cabletree.trees.leaf_checks`), problems collected as ``(Location, message)``.

The format (see :mod:`~cabletree.trees.btcpp_names` for composites and decorators)::

    <root BTCPP_format="4" main_tree_to_execute="follow">
      <include path="subtrees.xml"/>
      <BehaviorTree ID="follow">
        <Sequence name="follow cable">
          <GraspCable gripper="moving"/>
          <SubTree ID="follow_to_end" followed_m="{followed_m}"/>
        </Sequence>
      </BehaviorTree>
      <TreeNodesModel>
        <SubTree ID="follow_to_end"><output_port name="followed_m"/></SubTree>
      </TreeNodesModel>
    </root>

A behaviour's attributes are its parameters (constants) and its ports (``{key}`` or a
constant); a name that is both a parameter and a port is the port when it holds ``{key}``.
Trees' declared ports are read from the ``<SubTree>`` models of ``<TreeNodesModel>``.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass, field
from xml.parsers import expat

from cabletree.behaviours import registry
from cabletree.config import MAX_DEPTH
from cabletree.errors import ConfigError, Location, did_you_mean
from cabletree.trees.btcpp_names import (
    BUILTIN_IDS,
    CUSTOM_MODELS,
    FROM_BTCPP,
    guess_value,
    value_of,
)
from cabletree.trees.leaf_checks import (
    GivenParam,
    check_leaf_params,
    check_leaf_ports,
    port_value,
)
from cabletree.trees.spec import (
    COMPOSITES,
    DECORATORS,
    KEY_RE,
    MAX_YAML_NODES,
    NAME_RE,
    DeclaredPort,
    NodeSpec,
    ParsedTrees,
    PortValue,
    Problem,
    TreeDef,
    read_once,
)

__all__ = ["Element", "is_btcpp_file", "load", "parse_xml"]

_EXPLICIT = ("Action", "Condition", "Control", "Decorator")
"""Elements of BehaviorTree.CPP's explicit form, ``<Action ID="GraspCable"/>``."""
_METADATA = ("_uid", "_fullpath")
"""Attributes a monitored tree carries, ignored on loading."""


@dataclass
class Element:
    """An XML element with where it starts."""

    tag: str
    attrs: dict[str, str]
    loc: Location
    children: list[Element] = field(default_factory=list)
    text: str = ""


class _RefusedError(Exception):
    """Raised from inside the parser to stop at a construct that is not allowed."""

    def __init__(self, loc: Location, message: str) -> None:
        super().__init__(message)
        self.loc = loc
        self.message = message


def parse_xml(path: str, text: str) -> Element:
    """Parse a document into elements, refusing DTDs, entities and oversized documents.

    Args:
        path: the file, as locations name it.
        text: its text.

    Returns:
        The root element.

    Raises:
        ConfigError: a syntax error or a refused construct, located.
    """
    parser = expat.ParserCreate("utf-8")
    parser.SetParamEntityParsing(expat.XML_PARAM_ENTITY_PARSING_NEVER)
    stack: list[Element] = []
    top: list[Element] = []
    count = [0]

    def here() -> Location:
        return Location(path, parser.CurrentLineNumber, parser.CurrentColumnNumber + 1)

    def refuse_doctype(*_: object) -> None:
        raise _RefusedError(here(), "document type declarations (DOCTYPE) are not allowed")

    def refuse_entity(*_: object) -> None:
        raise _RefusedError(here(), "entity declarations are not allowed")

    def refuse_external(*_: object) -> int:
        raise _RefusedError(here(), "external references are not allowed")

    def start(tag: str, attrs: dict[str, str]) -> None:
        count[0] += 1
        if count[0] > MAX_YAML_NODES:
            raise _RefusedError(here(), f"document has more than {MAX_YAML_NODES} elements")
        if len(stack) >= MAX_DEPTH:
            raise _RefusedError(here(), f"nesting deeper than {MAX_DEPTH} levels")
        element = Element(tag, dict(attrs), here())
        (stack[-1].children if stack else top).append(element)
        stack.append(element)

    def end(_: str) -> None:
        stack.pop()

    def chars(data: str) -> None:
        if stack:
            stack[-1].text += data

    parser.StartDoctypeDeclHandler = refuse_doctype
    parser.EntityDeclHandler = refuse_entity
    parser.UnparsedEntityDeclHandler = refuse_entity
    parser.ExternalEntityRefHandler = refuse_external
    parser.StartElementHandler = start
    parser.EndElementHandler = end
    parser.CharacterDataHandler = chars
    try:
        parser.Parse(text, True)
    except _RefusedError as exc:
        raise ConfigError(exc.message, exc.loc) from None
    except expat.ExpatError as exc:
        where = Location(path, exc.lineno, exc.offset + 1)
        raise ConfigError(f"XML syntax error: {expat.ErrorString(exc.code)}", where) from None
    return top[0]


def is_btcpp_file(path: str) -> bool:
    """Whether a tree file is XML: by its extension, else by its first characters."""
    lower = path.lower()
    if lower.endswith(".xml"):
        return True
    if lower.endswith((".yaml", ".yml")):
        return False
    try:
        with open(path, "rb") as handle:
            head = handle.read(512).lstrip(b"\xef\xbb\xbf \t\r\n")
    except OSError:
        return False
    return head.startswith((b"<?xml", b"<root"))


class _Source:
    """The state of one load: the trees parsed so far, the files read, the subtree models."""

    def __init__(self, path: str, problems: list[Problem]) -> None:
        self.parsed = ParsedTrees(path, Location(path))
        self.problems = problems
        self._loaded: set[str] = set()
        self.models: dict[str, Element] = {}

    def _problem(self, loc: Location, message: str) -> None:
        self.problems.append((loc, message))

    def load_file(self, path: str, included_at: Location | None) -> None:
        """Read and parse one file (once), following its includes first."""
        text = read_once(path, self._loaded, self.problems, included_at, "include")
        if text is None:
            return
        self.parsed.files.append(path)
        try:
            root = parse_xml(path, text)
        except ConfigError as exc:
            self._problem(exc.where or Location(path), exc.message)
            return
        self._parse_root(path, root, included_at is None)

    def _parse_root(self, path: str, root: Element, is_main: bool) -> None:
        if root.tag != "root":
            self._problem(root.loc, f"the document element must be <root BTCPP_format=\"4\">, "
                          f"got <{root.tag}>")
            return
        version = root.attrs.get("BTCPP_format")
        if version is None:
            self._problem(root.loc, "missing BTCPP_format=\"4\" on <root>")
        elif version.strip() != "4":
            self._problem(root.loc, f"unsupported BTCPP_format {version!r} (this cabletree "
                          "reads version 4)")
        for name in root.attrs:
            if name not in ("BTCPP_format", "main_tree_to_execute"):
                self._problem(root.loc, f"unknown attribute '{name}' on <root>")
        first: str | None = None
        parser = _NodeParser(path, self.problems)
        for child in root.children:
            if child.tag == "include":
                self._include(path, child)
            elif child.tag == "BehaviorTree":
                name = self._parse_tree(parser, child)
                first = first or name
            elif child.tag == "TreeNodesModel":
                self._read_models(child)
            else:
                self._problem(child.loc, f"unexpected <{child.tag}> in <root> (expected "
                              "<BehaviorTree>, <TreeNodesModel> or <include>)")
        if is_main:
            main = root.attrs.get("main_tree_to_execute")
            self.parsed.main = main if main is not None else first
            self.parsed.main_loc = root.loc

    def _include(self, path: str, element: Element) -> None:
        rel = element.attrs.get("path", "").strip()
        if not rel:
            self._problem(element.loc, "<include> needs path=\"FILE\"")
            return
        extra = set(element.attrs) - {"path"}
        if extra:
            self._problem(element.loc, f"unsupported attributes on <include>: {sorted(extra)}")
        target = os.path.normpath(os.path.join(os.path.dirname(path), rel))
        if not os.path.isfile(target):
            self._problem(element.loc, f"cannot include '{rel}': file not found (looked for "
                          f"{target})")
            return
        if not is_btcpp_file(target):
            self._problem(element.loc, f"cannot include '{rel}': not an XML tree file")
            return
        self.load_file(target, element.loc)

    def _parse_tree(self, parser: _NodeParser, element: Element) -> str | None:
        name = element.attrs.get("ID")
        if name is None:
            self._problem(element.loc, "<BehaviorTree> needs ID=\"NAME\"")
            return None
        if not NAME_RE.match(name):
            self._problem(element.loc, f"bad tree name '{name}' (letters, digits, '_' and '-')")
            return None
        trees = self.parsed.trees
        if name in trees:
            self._problem(element.loc, f"tree '{name}' is already defined at {trees[name].loc}")
            return None
        for attr in element.attrs:
            if attr not in ("ID", *_METADATA):
                self._problem(element.loc, f"unknown attribute '{attr}' on <BehaviorTree>")
        tree = TreeDef(name, element.loc, parser.path, None)
        trees[name] = tree
        if len(element.children) != 1:
            self._problem(element.loc, f"<BehaviorTree ID=\"{name}\"> holds exactly one root "
                          f"node, found {len(element.children)}")
        if element.children:
            tree.root = parser.node(element.children[0])
        return name

    def _read_models(self, element: Element) -> None:
        for model in element.children:
            if model.tag == "SubTree" and "ID" in model.attrs:
                self.models.setdefault(model.attrs["ID"], model)

    def apply_models(self) -> None:
        """Declare every tree's ports and documentation from its ``<SubTree>`` model."""
        for name, model in self.models.items():
            tree = self.parsed.trees.get(name)
            if tree is None:
                continue
            for child in model.children:
                if child.tag == "description":
                    tree.doc = " ".join(child.text.split())
                    continue
                direction = {"input_port": "in", "output_port": "out"}.get(child.tag)
                port = child.attrs.get("name", "")
                if direction is None:
                    self._problem(child.loc, f"subtree port <{child.tag}> of '{name}': cabletree"
                                  " subtree ports are input_port or output_port")
                    continue
                if not KEY_RE.match(port) or "/" in port:
                    self._problem(child.loc, f"bad port name '{port}'")
                    continue
                default = child.attrs.get("default")
                tree.ports[port] = DeclaredPort(
                    port, direction, child.loc,
                    None if default is None else guess_value(default),
                    " ".join(child.text.split()))


class _NodeParser:
    """Parses the node elements of one file into specs, adding every problem to a list."""

    def __init__(self, path: str, problems: list[Problem]) -> None:
        self.path = path
        self.problems = problems

    def _problem(self, loc: Location, message: str) -> None:
        self.problems.append((loc, message))

    def node(self, element: Element) -> NodeSpec | None:
        """A node element as a spec, or None when it is too broken to keep."""
        attrs = {k: v for k, v in element.attrs.items() if k not in _METADATA}
        ident = element.tag
        if ident in _EXPLICIT:
            ident = attrs.pop("ID", "")
            if not ident:
                self._problem(element.loc, f"<{element.tag}> needs ID=\"NAME\"")
                return None
        if element.text.strip():
            self._problem(element.loc, f"unexpected text in <{element.tag}>")
        for attr in attrs:
            if attr.startswith("_") and attr != "_autoremap":
                self._problem(element.loc, f"attribute '{attr}': scripted pre- and "
                              "post-conditions are not supported")
        attrs = {k: v for k, v in attrs.items() if not k.startswith("_") or k == "_autoremap"}
        if ident == "SubTree":
            return self._subtree(element, attrs)
        if ident in FROM_BTCPP:
            return self._inner(element, ident, attrs)
        known = registry.load_all()
        if ident in known:
            return self._leaf(element, known[ident], attrs)
        choices = [*known, *BUILTIN_IDS, *CUSTOM_MODELS]
        self._problem(element.loc, f"unknown node '{ident}'{did_you_mean(ident, choices)}")
        return None

    def _name(self, element: Element, attrs: dict[str, str]) -> str | None:
        name = attrs.pop("name", None)
        if name is not None and not name.strip():
            self._problem(element.loc, "'name' must be a non-empty string, got ''")
            return None
        return name

    def _inner(self, element: Element, ident: str, attrs: dict[str, str]) -> NodeSpec | None:
        kind, implied, renamed = FROM_BTCPP[ident]
        spec = NodeSpec(kind, element.loc, name=self._name(element, attrs))
        is_composite = kind in COMPOSITES
        options = {o.name: o for o in (COMPOSITES if is_composite else DECORATORS)[kind]}
        spec.options.update(implied)
        if ident == "Parallel":
            self._parallel(element, attrs, spec)
        elif ident == "RunOnce":
            skip = attrs.pop("then_skip", "true").strip().lower()
            if skip != "false":
                self._problem(element.loc, "'RunOnce': then_skip must be false (cabletree's "
                              "oneshot returns the child's first result from then on)")
        for attr, text in attrs.items():
            option_name = renamed.get(attr)
            if option_name is None:
                allowed = ["name", *renamed]
                self._problem(element.loc, f"unknown attribute '{attr}' in '{ident}'"
                              f"{did_you_mean(attr, allowed)}")
                continue
            option = options[option_name]
            if ident == "Timeout":
                msec = dataclasses.replace(option, name=attr, type=int, minimum=1)
                value = value_of(text, int)
                problem = msec.check(value)
                if problem is None:
                    spec.options[option_name] = value / 1000.0
            else:
                checked = dataclasses.replace(option, name=attr)
                value = value_of(text, option.type)
                problem = checked.check(value)
                if problem is None:
                    spec.options[option_name] = float(value) if option.type is float else value
            if problem:
                self._problem(element.loc, f"'{ident}': {problem}")
        for attr, option_name in renamed.items():
            if option_name not in spec.options and attr not in attrs:
                option = options[option_name]
                if option.required:
                    self._problem(element.loc, f"'{ident}' needs {attr}=\"...\"")
                else:
                    spec.options[option_name] = option.default
        for option in options.values():
            spec.options.setdefault(option.name, option.default)
        children = element.children
        if is_composite and not children:
            self._problem(element.loc, f"'{ident}' needs at least one child")
        if not is_composite and len(children) != 1:
            self._problem(element.loc, f"'{ident}' decorates exactly one child, found "
                          f"{len(children)}")
        for child in children:
            parsed = self.node(child)
            if parsed is not None:
                spec.children.append(parsed)
        return spec

    def _parallel(self, element: Element, attrs: dict[str, str], spec: NodeSpec) -> None:
        success = attrs.pop("success_count", "-1").strip()
        failure = attrs.pop("failure_count", "1").strip()
        if failure != "1" or success not in ("-1", "1"):
            self._problem(element.loc, "'Parallel': cabletree runs success_count=\"-1\" (all) "
                          "or \"1\" (one) with failure_count=\"1\", got success_count="
                          f"{success!r} failure_count={failure!r}")
        spec.options["policy"] = "success_on_one" if success == "1" else "success_on_all"
        spec.options["synchronise"] = True

    def _leaf(self, element: Element, behaviour: registry.BehaviourSpec,
              attrs: dict[str, str]) -> NodeSpec:
        loc = element.loc
        spec = NodeSpec("behaviour", loc, name=self._name(element, attrs),
                        target=behaviour.name)
        if element.children:
            self._problem(loc, f"behaviour '{behaviour.name}' is a leaf: it holds no nodes")
        ports = {p.name: p for p in behaviour.ports()}
        given: dict[str, GivenParam] = {}
        for attr, text in attrs.items():
            is_ref = text.strip().startswith("{")
            param = behaviour.param_index.get(attr)
            port = ports.get(attr)
            if port is not None and (is_ref or param is None):
                data_type = port.info.data_type
                raw = text if is_ref or port.direction == "out" else value_of(text, data_type)
                value = port_value(loc, attr, raw, self.problems)
                if value is not None:
                    spec.ports[attr] = value
            elif param is not None:
                if is_ref:
                    self._problem(loc, f"parameter '{attr}' of '{behaviour.name}' is a constant"
                                  ": blackboard references ({key}) go to ports")
                    continue
                given[attr] = (loc, loc, value_of(text, param.type, param.length))
            else:
                names = ", ".join([*behaviour.param_index, *ports]) or "none"
                self._problem(loc, f"behaviour '{behaviour.name}' has no parameter or port "
                              f"'{attr}'{did_you_mean(attr, [*behaviour.param_index, *ports])}"
                              f" (parameters and ports: {names})")
        spec.params = check_leaf_params(behaviour, loc, given, self.problems)
        check_leaf_ports(behaviour, loc, spec.ports, self.problems)
        return spec

    def _subtree(self, element: Element, attrs: dict[str, str]) -> NodeSpec | None:
        target = attrs.pop("ID", "")
        if not target:
            self._problem(element.loc, "<SubTree> needs ID=\"TREE\"")
            return None
        spec = NodeSpec("subtree", element.loc, name=self._name(element, attrs), target=target)
        spec.options["target_loc"] = element.loc
        autoremap = attrs.pop("_autoremap", "false").strip().lower()
        if autoremap != "false":
            self._problem(element.loc, "'_autoremap' must be false: only a subtree's declared "
                          "ports cross its boundary")
        if element.children:
            self._problem(element.loc, "<SubTree> holds no nodes (its tree is its own "
                          "<BehaviorTree>)")
        for attr, text in attrs.items():
            raw = text if text.strip().startswith("{") else guess_value(text)
            value: PortValue | None = port_value(element.loc, attr, raw, self.problems)
            if value is not None:
                spec.ports[attr] = value
        return spec


def load(path: str, problems: list[Problem]) -> ParsedTrees:
    """Read a BehaviorTree.CPP XML file and the files it includes, parsing every tree.

    Args:
        path: the main file.
        problems: where problems are added, as ``(Location, message)``.

    Returns:
        The parsed trees, ``main`` and the files read.
    """
    source = _Source(path, problems)
    source.load_file(path, None)
    source.apply_models()
    return source.parsed
