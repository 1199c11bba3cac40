"""The wire format of Groot2's monitor, protocol 2 of BehaviorTree.CPP's ``Groot2Publisher``.

Every exchange is a multipart ZeroMQ request and reply on the server's REP socket. A request's
first part is a 6-byte header: the protocol (uint8, 2), the request type (one ASCII
character) and a request id (uint32); the reply's first part repeats it and adds the tree's
16-byte id. Integers are little-endian. Requests:

- ``T``: the tree as BehaviorTree.CPP XML, every node carrying ``_uid``;
- ``S``: the status buffer, ``uid`` (uint16) and status (uint8) of every node;
- ``B``: blackboards; the second part names them, ``;``-separated, and the reply's second part
  is a MessagePack map of name -> {key: value}.

Statuses: IDLE 0, RUNNING 1, SUCCESS 2, FAILURE 3, SKIPPED 4; a node that went idle after
finishing is reported as 10 + its last status. A request the server does not answer gets the
two-part reply ``error``, reason.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Any

__all__ = [
    "FAILURE",
    "IDLE",
    "IDLE_AFTER",
    "PROTOCOL",
    "REQUEST_BLACKBOARD",
    "REQUEST_STATUS",
    "REQUEST_TREE",
    "RUNNING",
    "SKIPPED",
    "SUCCESS",
    "Header",
    "msgpack_encode",
    "reply_header",
]

PROTOCOL = 2
"""The protocol id this server speaks."""
REQUEST_TREE, REQUEST_STATUS, REQUEST_BLACKBOARD = "T", "S", "B"
IDLE, RUNNING, SUCCESS, FAILURE, SKIPPED = 0, 1, 2, 3, 4
IDLE_AFTER = 10
"""Added to the last status of a node that went idle after running or finishing."""

_HEADER = struct.Struct("<BcI")


@dataclass(frozen=True)
class Header:
    """A request header."""

    protocol: int
    type: str
    request_id: int

    @classmethod
    def unpack(cls, data: bytes) -> Header | None:
        """A request header from its 6 bytes; None when it is not 6 bytes long."""
        if len(data) != _HEADER.size:
            return None
        protocol, kind, request_id = _HEADER.unpack(data)
        return cls(protocol, kind.decode("latin-1"), request_id)

    def pack(self) -> bytes:
        """The header's 6 bytes."""
        return _HEADER.pack(self.protocol, self.type.encode("latin-1"), self.request_id)


def reply_header(request: Header, tree_id: bytes) -> bytes:
    """The first part of a reply: the request's header (with this protocol) and the tree id."""
    if len(tree_id) != 16:
        raise ValueError("the tree id is 16 bytes")
    return Header(PROTOCOL, request.type, request.request_id).pack() + tree_id


# ----------------------------------------------------------------------------- MessagePack


def msgpack_encode(value: Any) -> bytes:
    """``value`` as MessagePack: None, bools, ints, floats, strings, bytes, lists and maps.

    Raises:
        TypeError: a value of another type (convert it first).
    """
    out = bytearray()
    _pack(value, out)
    return bytes(out)


def _pack(value: Any, out: bytearray) -> None:
    if value is None:
        out.append(0xC0)
    elif value is True:
        out.append(0xC3)
    elif value is False:
        out.append(0xC2)
    elif isinstance(value, int):
        _pack_int(value, out)
    elif isinstance(value, float):
        out += struct.pack(">Bd", 0xCB, value)
    elif isinstance(value, str):
        data = value.encode("utf-8")
        _pack_length(len(data), out, fix=(0xA0, 31), codes=(0xD9, 0xDA, 0xDB))
        out += data
    elif isinstance(value, bytes | bytearray):
        _pack_length(len(value), out, fix=None, codes=(0xC4, 0xC5, 0xC6))
        out += value
    elif isinstance(value, list | tuple):
        _pack_length(len(value), out, fix=(0x90, 15), codes=(None, 0xDC, 0xDD))
        for item in value:
            _pack(item, out)
    elif isinstance(value, dict):
        _pack_length(len(value), out, fix=(0x80, 15), codes=(None, 0xDE, 0xDF))
        for key, item in value.items():
            _pack(key, out)
            _pack(item, out)
    else:
        raise TypeError(f"cannot encode {type(value).__name__} as MessagePack")


def _pack_int(value: int, out: bytearray) -> None:
    if 0 <= value <= 0x7F or -32 <= value < 0:
        out += struct.pack(">b" if value < 0 else ">B", value)
    elif value >= 0:
        for code, fmt in ((0xCC, ">B"), (0xCD, ">H"), (0xCE, ">I"), (0xCF, ">Q")):
            if value < 1 << (8 * struct.calcsize(fmt)):
                out += struct.pack(">B", code) + struct.pack(fmt, value)
                return
        raise OverflowError("integer too large for MessagePack")
    else:
        for code, fmt in ((0xD0, ">b"), (0xD1, ">h"), (0xD2, ">i"), (0xD3, ">q")):
            if value >= -(1 << (8 * struct.calcsize(fmt) - 1)):
                out += struct.pack(">B", code) + struct.pack(fmt, value)
                return
        raise OverflowError("integer too small for MessagePack")


def _pack_length(n: int, out: bytearray, fix: tuple[int, int] | None,
                 codes: tuple[int | None, int, int]) -> None:
    """A length prefix: fixed form up to ``fix[1]``, else 8-, 16- or 32-bit."""
    if fix is not None and n <= fix[1]:
        out.append(fix[0] | n)
    elif codes[0] is not None and n <= 0xFF:
        out += struct.pack(">BB", codes[0], n)
    elif n <= 0xFFFF:
        out += struct.pack(">BH", codes[1], n)
    else:
        out += struct.pack(">BI", codes[2], n)
