"""The Groot2 monitor: its wire format, the tree and statuses it serves, and a client watching
``cabletree run --groot PORT`` (a Groot2 client written here, on pyzmq, speaking protocol 2)."""

from __future__ import annotations

import json
import random
import socket
import struct
import subprocess
import sys
import threading
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import py_trees
import pytest
import zmq
from py_trees.common import Status

from cabletree.errors import ConfigError
from cabletree.trees import groot_wire as wire
from cabletree.trees import load_trees
from cabletree.trees.btcpp_names import BUILTIN_IDS
from cabletree.trees.groot import GrootMonitor, monitor_tree
from cabletree.trees.runner import run_tree

ROOT = Path(__file__).resolve().parents[1]
MODEL_TAGS = ("Action", "Condition", "Control", "Decorator")


def free_port() -> int:
    """A port whose successor is free too (the monitor takes both)."""
    for _ in range(50):
        with socket.socket() as first:
            first.bind(("127.0.0.1", 0))
            port = first.getsockname()[1]
            if port >= 65534:
                continue
            with socket.socket() as second:
                try:
                    second.bind(("127.0.0.1", port + 1))
                except OSError:
                    continue
        return port
    raise RuntimeError("no two free ports in a row")


class GrootClient:
    """What Groot2 does: REQ requests with a 6-byte header, replies checked against it."""

    def __init__(self, port: int, timeout_ms: int = 300) -> None:
        self.address = f"tcp://127.0.0.1:{port}"
        self.timeout_ms = timeout_ms
        self.context = zmq.Context()
        self.socket = self._connect()
        self.tree_ids: set[bytes] = set()

    def _connect(self) -> zmq.Socket:
        sock = self.context.socket(zmq.REQ)
        sock.setsockopt(zmq.LINGER, 0)
        sock.setsockopt(zmq.RCVTIMEO, self.timeout_ms)
        sock.connect(self.address)
        return sock

    def request(self, kind: str, *parts: bytes) -> list[bytes] | None:
        """The reply's parts after the header; None when no reply came (the socket is reset)."""
        request_id = random.getrandbits(32)
        header = struct.pack("<BcI", 2, kind.encode(), request_id)
        self.socket.send_multipart([header, *parts])
        try:
            reply = self.socket.recv_multipart()
        except zmq.Again:
            self.socket.close(0)
            self.socket = self._connect()
            return None
        if reply[0] == b"error":
            return reply
        assert len(reply[0]) == 22 and reply[0][:6] == header, reply[0]
        self.tree_ids.add(reply[0][6:])
        return reply[1:]

    def close(self) -> None:
        self.socket.close(0)
        self.context.term()


def statuses(buffer: bytes) -> dict[int, int]:
    """uid -> status from a status buffer."""
    assert len(buffer) % 3 == 0
    return {struct.unpack_from("<H", buffer, i)[0]: buffer[i + 2]
            for i in range(0, len(buffer), 3)}


def check_tree(xml: str) -> dict[int, ET.Element]:
    """A served tree, checked: BTCPP_format 4, every node numbered 1..N, every non-builtin
    node modelled. Returns uid -> element."""
    doc = ET.fromstring(xml)
    assert doc.tag == "root" and doc.get("BTCPP_format") == "4"
    (tree,) = doc.findall("BehaviorTree")
    nodes = {int(e.get("_uid")): e for e in tree.iter() if e is not tree}
    assert sorted(nodes) == list(range(1, len(nodes) + 1))
    declared = {m.get("ID") for m in doc.find("TreeNodesModel") if m.tag in MODEL_TAGS}
    assert all(e.tag in BUILTIN_IDS or e.tag in declared for e in nodes.values())
    return nodes


# ----------------------------------------------------------------------------- wire format


def test_headers_are_little_endian_and_the_reply_adds_the_tree_id():
    header = wire.Header(2, "S", 0x01020304)
    assert header.pack() == b"\x02S\x04\x03\x02\x01"
    assert wire.Header.unpack(header.pack()) == header
    assert wire.Header.unpack(b"\x02S\x04") is None
    tree_id = bytes(range(16))
    assert wire.reply_header(wire.Header(7, "T", 9), tree_id) == b"\x02T\x09\0\0\0" + tree_id


@pytest.mark.parametrize("value, encoded", [
    (None, b"\xc0"), (True, b"\xc3"), (False, b"\xc2"), (5, b"\x05"), (-3, b"\xfd"),
    (200, b"\xcc\xc8"), (70000, b"\xce\x00\x01\x11\x70"), (-200, b"\xd1\xff\x38"),
    (1.5, b"\xcb\x3f\xf8\0\0\0\0\0\0"), ("ab", b"\xa2ab"), ("x" * 40, b"\xd9\x28" + b"x" * 40),
    ([1, "a"], b"\x92\x01\xa1a"), ({"k": [0.0]}, b"\x81\xa1k\x91\xcb" + b"\0" * 8),
])
def test_msgpack_encodes_as_the_specification_says(value, encoded):
    assert wire.msgpack_encode(value) == encoded


# ----------------------------------------------------------------------------- the server


def test_the_served_tree_numbers_every_built_node_and_models_them():
    root = load_trees(ROOT / "trees" / "headphone_insertion.yaml").build(None)
    xml, nodes = monitor_tree(root, "headphone_insertion")
    elements = check_tree(xml)
    assert sorted(map(id, nodes)) == sorted(map(id, root.iterate()))
    assert len(elements) == len(nodes)
    for uid, node in enumerate(nodes, start=1):
        assert elements[uid].get("name") == node.name
    assert elements[1].tag == "Sequence" and elements[1].get("name") == "headphone insertion"
    move = next(e for e in elements.values() if e.tag == "MoveToJack")
    assert move.get("offset_m") == "0.0;0.0;0.06" and move.get("jack_pose") == "{/jack_pose}"
    assert {e.tag for e in elements.values()} >= {"Timeout", "ReactiveFallback",
                                                  "KeepRunningUntilFailure", "InsertPlug"}


def test_a_monitor_answers_tree_status_and_blackboard_requests():
    root = load_trees(ROOT / "trees" / "follow_cable.yaml").build(None)
    port = free_port()
    monitor = GrootMonitor(root, "follow_cable", port, host="127.0.0.1")
    client = GrootClient(port)
    try:
        (xml,) = client.request("T")
        elements = check_tree(xml.decode())
        (idle,) = client.request("S")
        assert statuses(idle) == dict.fromkeys(elements, wire.IDLE)
        grasp = root.children[0]  # uid 2, after the root
        root.status, grasp.status = Status.RUNNING, Status.SUCCESS
        monitor(None, None, 0.0)
        (first,) = client.request("S")
        assert statuses(first)[1] == wire.RUNNING and statuses(first)[2] == wire.SUCCESS
        assert elements[2].get("name") == grasp.name
        grasp.status = Status.INVALID  # finished, then reset
        monitor(None, None, 0.1)
        (second,) = client.request("S")
        assert statuses(second)[2] == wire.IDLE_AFTER + wire.SUCCESS
        py_trees.blackboard.Blackboard.set("/followed_m", 0.25)
        (board,) = client.request("B", b"follow_cable")
        assert board[:1] == b"\x81"  # a map of one blackboard
        assert wire.msgpack_encode("followed_m") + wire.msgpack_encode(0.25) in board
        assert client.request("X") == [b"error", b"request not supported"]
        assert len(client.tree_ids) == 1
        with pytest.raises(ConfigError, match=f"cannot serve on ports {port} and {port + 1}"):
            GrootMonitor(root, "follow_cable", port, host="127.0.0.1")
    finally:
        client.close()
        monitor.close()
        py_trees.blackboard.Blackboard.unset("/followed_m")


def test_a_monitor_hands_the_final_statuses_to_a_client_after_the_run(kinematic_context,
                                                                      load_tree):
    root = load_tree("""
        cabletree: 1
        trees:
          t:
            sequence:
              memory: true
              children:
                - {behaviour: Wait, params: {duration_s: 0.2}}
                - {behaviour: Wait, name: second, params: {duration_s: 0.2}}
    """, context=kinematic_context)
    port = free_port()
    monitor = GrootMonitor(root, "t", port, host="127.0.0.1")
    seen: list[dict[int, int]] = []
    stop = threading.Event()

    def poll() -> None:
        client = GrootClient(port, timeout_ms=200)
        try:
            while not stop.is_set():
                reply = client.request("S")
                if reply is not None:
                    seen.append(statuses(reply[0]))
        finally:
            client.close()

    watcher = threading.Thread(target=poll)
    watcher.start()
    try:
        result = run_tree(root, kinematic_context, max_time_s=5.0, observers=[monitor])
    finally:
        monitor.close()
        stop.set()
        watcher.join(5.0)
    assert result.status == "success"
    assert seen and seen[-1] == {1: wire.SUCCESS, 2: wire.SUCCESS, 3: wire.SUCCESS}


# ----------------------------------------------------------------------------- cabletree run


@pytest.mark.parametrize("argv, port", [
    (["run", "t.yaml"], None), (["run", "t.xml", "--groot"], 1667),
    (["run", "t.yaml", "--groot", "1700"], 1700), (["hil", "t.yaml", "--groot"], 1667),
])
def test_run_and_hil_take_groot_with_its_default_port(argv, port):
    from cabletree.cli.main import build_parser

    assert build_parser().parse_args(argv).groot == port


def test_a_groot2_client_watches_cabletree_run():
    port = free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "cabletree.cli", "run", "trees/follow_cable.yaml", "--groot",
         str(port), "--max-time", "3", "--json"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    client = GrootClient(port)
    try:
        deadline = time.monotonic() + 60.0
        xml = None
        while xml is None and time.monotonic() < deadline and proc.poll() is None:
            reply = client.request("T")
            xml = reply[0].decode() if reply is not None else None
        assert xml is not None, proc.stderr.read() if proc.poll() is not None else "no tree"
        elements = check_tree(xml)
        grasp = next(uid for uid, e in elements.items() if e.tag == "GraspCable")
        follow = next(uid for uid, e in elements.items() if e.tag == "FollowCable")
        seen: list[dict[int, int]] = []
        while time.monotonic() < deadline:
            reply = client.request("S")
            if reply is None:
                if proc.poll() is not None:
                    break
                continue
            seen.append(statuses(reply[0]))
            assert set(seen[-1]) == set(elements)
        out, err = proc.communicate(timeout=30)
    finally:
        client.close()
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 1, err  # the run stopped at --max-time
    assert json.loads(out)["status"] == "timeout"
    assert f"Groot2 monitor on port {port}" in err
    running = [i for i, s in enumerate(seen) if s[1] == wire.RUNNING]
    assert running, "the root was never seen RUNNING"
    assert any(s[grasp] == wire.SUCCESS for s in seen[running[0]:])  # the grasp finished
    assert seen[-1][follow] == wire.RUNNING  # following when the time ran out
