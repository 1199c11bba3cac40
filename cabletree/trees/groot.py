"""A Groot2 monitor of a running tree: Groot2 connects and watches the nodes' statuses live.

:class:`GrootMonitor` is a runner observer (``observer(tree, context, t)``). Once a tick it
copies the nodes' statuses into a status buffer and swaps it in; that is all the control loop
pays. A background thread answers Groot2's requests (:mod:`~cabletree.trees.groot_wire`) on
a ZeroMQ REP socket from the latest buffer, and binds the PUB socket of the next port, which
Groot2 subscribes to (this server publishes nothing on it). Blackboard values are read by that
thread when Groot2 asks for them.

The tree Groot2 receives is the built tree: subtree instances appear inlined, each under its
root named after the instance.
"""

from __future__ import annotations

import threading
import time
import uuid
import xml.etree.ElementTree as ET
from typing import Any

import py_trees
import zmq
from py_trees.common import Status

from cabletree.behaviours import registry
from cabletree.behaviours.decorators import BackendTimeout
from cabletree.errors import ConfigError
from cabletree.trees import groot_wire as wire
from cabletree.trees.btcpp_export import models_element, to_text
from cabletree.trees.btcpp_names import spec_to_btcpp, text_of

__all__ = ["DEFAULT_PORT", "GrootMonitor", "monitor_tree"]

DEFAULT_PORT = 1667
"""Groot2's default server port (BehaviorTree.CPP's ``Groot2Publisher``)."""
FINAL_ANSWER_S = 1.0
"""After the run, how long the server waits to hand the final statuses to a client."""

_CONVERTERS: dict[type, str] = {
    py_trees.decorators.Inverter: "inverter",
    py_trees.decorators.SuccessIsRunning: "success_is_running",
    py_trees.decorators.SuccessIsFailure: "success_is_failure",
    py_trees.decorators.FailureIsSuccess: "failure_is_success",
    py_trees.decorators.FailureIsRunning: "failure_is_running",
    py_trees.decorators.RunningIsFailure: "running_is_failure",
    py_trees.decorators.RunningIsSuccess: "running_is_success",
}
_CODES = {Status.RUNNING: wire.RUNNING, Status.SUCCESS: wire.SUCCESS,
          Status.FAILURE: wire.FAILURE, Status.INVALID: wire.IDLE}


def _kind_of(node: py_trees.behaviour.Behaviour) -> tuple[str, dict[str, Any]] | None:
    """A built composite or decorator as its tree-file keyword and options, or None."""
    if isinstance(node, py_trees.composites.Sequence):
        return "sequence", {"memory": node.memory}
    if isinstance(node, py_trees.composites.Selector):
        return "selector", {"memory": node.memory}
    if isinstance(node, py_trees.composites.Parallel):
        one = isinstance(node.policy, py_trees.common.ParallelPolicy.SuccessOnOne)
        return "parallel", {"policy": "success_on_one" if one else "success_on_all",
                            "synchronise": getattr(node.policy, "synchronise", True)}
    if isinstance(node, py_trees.decorators.Retry):
        return "retry", {"num_failures": node.num_failures}
    if isinstance(node, py_trees.decorators.Repeat):
        return "repeat", {"num_success": node.num_success}
    if isinstance(node, BackendTimeout):
        return "timeout", {"duration_s": node.duration}
    if isinstance(node, py_trees.decorators.OneShot):
        on_completion = node.policy == py_trees.common.OneShotPolicy.ON_COMPLETION
        return "oneshot", {"policy": "on_completion" if on_completion
                           else "on_successful_completion"}
    kind = _CONVERTERS.get(type(node))
    return (kind, {}) if kind is not None else None


def monitor_tree(root: py_trees.behaviour.Behaviour,
                 tree_name: str) -> tuple[str, list[py_trees.behaviour.Behaviour]]:
    """A built tree as the XML Groot2 monitors, every node numbered by ``_uid``.

    Args:
        root: the built tree.
        tree_name: its name (the ``<BehaviorTree ID>``).

    Returns:
        The XML, and the nodes in uid order (uid 1 first).
    """
    names = {spec.cls: spec.name for spec in registry.load_all().values()}
    nodes: list[py_trees.behaviour.Behaviour] = []
    ids: set[str] = set()
    custom: dict[str, str] = {}

    def element(node: py_trees.behaviour.Behaviour) -> ET.Element:
        nodes.append(node)
        attrs: dict[str, str] = {"name": node.name}
        kind = _kind_of(node)
        if kind is not None:
            ident, extra = spec_to_btcpp(*kind)
            attrs.update(extra)
        elif type(node) in names:
            ident = names[type(node)]
            params = registry.get(ident).param_index
            for key, value in getattr(node, "params", {}).items():
                if key in params and value is not None and value != params[key].default:
                    attrs[key] = text_of(value)
            for port in (*node.input_ports(), *node.output_ports()):
                attrs[port] = f"{{{node._get_blackboard_key(port)}}}"
        else:
            ident = type(node).__name__
            custom[ident] = ("Control" if len(node.children) > 1 else
                             "Decorator" if node.children else "Action")
        ids.add(ident)
        attrs["_uid"] = str(len(nodes))
        out = ET.Element(ident, attrs)
        for child in node.children:
            out.append(element(child))
        return out

    doc = ET.Element("root", BTCPP_format="4", main_tree_to_execute=tree_name)
    tree = ET.SubElement(doc, "BehaviorTree", ID=tree_name, _fullpath="")
    tree.append(element(root))
    models = models_element(ids)
    for ident, category in sorted(custom.items()):
        models.append(ET.Element(category, ID=ident))
    doc.append(models)
    return to_text(doc), nodes


def _plain(value: Any) -> Any:
    """A blackboard value as plain data for MessagePack."""
    if value is None or isinstance(value, bool | int | float | str):
        return value
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    to_array = getattr(value, "to_array", None)
    if callable(to_array):
        return [float(v) for v in to_array()]
    tolist = getattr(value, "tolist", None)
    if callable(tolist):
        return _plain(tolist())
    return str(value)


class GrootMonitor:
    """Serves a running tree to Groot2: a runner observer with a server thread.

    Args:
        root: the built tree (its nodes are numbered once, here).
        tree_name: the tree's name.
        port: the REP port; the PUB socket takes ``port + 1``.
        host: the interface to bind (default: all).

    Raises:
        ConfigError: a port is taken or invalid.
    """

    def __init__(self, root: py_trees.behaviour.Behaviour, tree_name: str,
                 port: int = DEFAULT_PORT, host: str = "*") -> None:
        if not 1 <= port <= 65534:
            raise ConfigError(f"--groot: port must be in [1, 65534], got {port}")
        self.port = port
        self.tree_name = tree_name or root.name
        self.tree_xml, self._nodes = monitor_tree(root, self.tree_name)
        self._tree_id = uuid.uuid4().bytes
        self._template = bytearray()
        for uid in range(1, len(self._nodes) + 1):
            self._template += uid.to_bytes(2, "little") + bytes([wire.IDLE])
        self._last = [wire.IDLE] * len(self._nodes)
        self.status: bytes = bytes(self._template)
        self._zmq = zmq.Context()
        self._server = self._zmq.socket(zmq.REP)
        self._publisher = self._zmq.socket(zmq.PUB)
        for sock in (self._server, self._publisher):
            sock.setsockopt(zmq.LINGER, 0)
        try:
            self._server.bind(f"tcp://{host}:{port}")
            self._publisher.bind(f"tcp://{host}:{port + 1}")
        except zmq.ZMQError as exc:
            self._close_sockets()
            raise ConfigError(f"--groot: cannot serve on ports {port} and {port + 1}: "
                              f"{exc.strerror}") from None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name="groot2-monitor", daemon=True)
        self._thread.start()

    def __call__(self, tree: Any, context: Any, t: float) -> None:
        """Copy the nodes' statuses into a new status buffer (after a tick)."""
        del tree, context, t
        buffer = bytearray(self._template)
        for i, node in enumerate(self._nodes):
            code = _CODES[node.status]
            if code == wire.IDLE and self._last[i] != wire.IDLE:
                code = wire.IDLE_AFTER + self._last[i]
            else:
                self._last[i] = code
            buffer[3 * i + 2] = code
        self.status = bytes(buffer)

    def close(self) -> None:
        """Stop serving, once a client has had the final statuses (or after a second)."""
        if self._stop.is_set():
            return
        self._stop.set()
        self._thread.join(FINAL_ANSWER_S + 1.0)
        self._close_sockets()

    def _close_sockets(self) -> None:
        self._server.close(0)
        self._publisher.close(0)
        self._zmq.term()

    def _serve(self) -> None:
        poller = zmq.Poller()
        poller.register(self._server, zmq.POLLIN)
        deadline: float | None = None
        while True:
            if self._stop.is_set() and deadline is None:
                deadline = time.monotonic() + FINAL_ANSWER_S
            if deadline is not None and time.monotonic() >= deadline:
                return
            if not poller.poll(50):
                continue
            kind = self._answer(self._server.recv_multipart())
            if deadline is not None and kind == wire.REQUEST_STATUS:
                return  # the final statuses have been handed over

    def _answer(self, request: list[bytes]) -> str | None:
        """Reply to one request; its type, or None for a malformed one."""
        header = wire.Header.unpack(request[0]) if request else None
        if header is None:
            self._server.send_multipart([b"error", b"wrong request header"])
            return None
        head = wire.reply_header(header, self._tree_id)
        if header.type == wire.REQUEST_TREE:
            self._server.send_multipart([head, self.tree_xml.encode("utf-8")])
        elif header.type == wire.REQUEST_STATUS:
            self._server.send_multipart([head, self.status])
        elif header.type == wire.REQUEST_BLACKBOARD:
            names = request[1].decode("utf-8", "replace") if len(request) > 1 else ""
            self._server.send_multipart([head, wire.msgpack_encode(self._blackboards(names))])
        else:
            self._server.send_multipart([b"error", b"request not supported"])
        return header.type

    def _blackboards(self, names: str) -> dict[str, Any]:
        """The requested blackboards, keys relative to them: the tree's (its name, or empty)
        holds every key; another name, the keys of that subtree instance's namespace."""
        storage = dict(py_trees.blackboard.Blackboard.storage)
        out: dict[str, Any] = {}
        for name in filter(None, (n.strip() for n in names.split(";"))) if names else [""]:
            prefix = "/" if name in ("", self.tree_name) else f"/{name.strip('/')}/"
            out[name] = {key[len(prefix):]: _plain(value) for key, value in storage.items()
                         if key.startswith(prefix)}
        return out
