"""A Dynamixel protocol 2.0 servo bus emulator on a pseudo-terminal, with XM430 servos.

The real ``dynamixel_sdk`` opens :attr:`DynamixelBus.port` (the pty's slave path) with
pyserial, exactly as it opens ``/dev/ttyUSB0``. A thread answers on the master side:

- packets ``FF FF FD 00 | ID | LEN(2, LE) | INST | params | CRC16`` (poly 0x8005, over the
  packet as sent), with byte stuffing (``FF FF FD`` -> ``FF FF FD FD``) in instruction and
  parameters;
- instructions PING, READ, WRITE, SYNC READ, SYNC WRITE, REBOOT; status packets carry the
  error byte (2 = instruction, 3 = CRC, 4 = data range, 6 = data limit, 7 = access);
- the XM430-W210 control table: EEPROM (< 64) is write-locked while torque is on (access
  error), present values are read-only, goal current is limited by the current limit;
- a servo model: the present position moves toward the goal at the profile velocity; an
  optional obstacle (``block_at_ticks``) stops closing motion, and the present current then
  rises to the goal current, as current-based position mode (operating mode 5) does.

Fault switches: :meth:`DynamixelBus.corrupt_next` (replies with a wrong CRC),
:meth:`DynamixelBus.drop_next` (missing replies), :attr:`Servo.dead` (never answers).
"""

from __future__ import annotations

import contextlib
import os
import select
import struct
import threading
import time
import tty

__all__ = ["DynamixelBus", "Servo", "crc16"]

HEADER = b"\xff\xff\xfd\x00"
PING, READ, WRITE, REBOOT, STATUS, SYNC_READ, SYNC_WRITE = 0x01, 0x02, 0x03, 0x08, 0x55, 0x82, 0x83
BROADCAST = 0xFE
ERR_INSTRUCTION, ERR_CRC, ERR_RANGE, ERR_LIMIT, ERR_ACCESS = 2, 3, 4, 6, 7

XM430_W210_MODEL = 1030
# Control table (address: size, default), XM430-W210, protocol 2.0.
TABLE = {0: (2, XM430_W210_MODEL), 6: (1, 52), 7: (1, 1), 8: (1, 1), 9: (1, 250), 10: (1, 0),
         11: (1, 3), 13: (1, 2), 20: (4, 0), 31: (1, 80), 36: (2, 885), 38: (2, 1193),
         44: (4, 200), 48: (4, 4095), 52: (4, 0), 64: (1, 0), 65: (1, 0), 68: (1, 2),
         102: (2, 0), 104: (4, 0), 108: (4, 0), 112: (4, 0), 116: (4, 2048), 122: (1, 0),
         126: (2, 0), 128: (4, 0), 132: (4, 2048), 144: (2, 120), 146: (1, 30)}
READ_ONLY = (range(0, 7), range(120, 148))
EEPROM_END = 64
TABLE_SIZE = 148


def crc16(data: bytes) -> int:
    """CRC-16 of Dynamixel protocol 2.0 (polynomial 0x8005, initial value 0, not reflected)."""
    crc = 0
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x8005) if crc & 0x8000 else (crc << 1)
            crc &= 0xFFFF
    return crc


def stuff(body: bytes) -> bytes:
    """Insert 0xFD after every FF FF FD in instruction + parameters."""
    return body.replace(b"\xff\xff\xfd", b"\xff\xff\xfd\xfd")


def unstuff(body: bytes) -> bytes:
    """Undo :func:`stuff`."""
    return body.replace(b"\xff\xff\xfd\xfd", b"\xff\xff\xfd")


def make_packet(dxl_id: int, inst: int, body: bytes) -> bytes:
    """A complete packet with length and CRC."""
    payload = stuff(bytes([inst]) + body)
    head = HEADER + bytes([dxl_id]) + struct.pack("<H", len(payload) + 2)
    pkt = head + payload
    return pkt + struct.pack("<H", crc16(pkt))


class Servo:
    """One XM430 servo: its control table and a first-order motion model.

    Args:
        dxl_id: its ID.
        position_ticks: initial present (and goal) position.
    """

    def __init__(self, dxl_id: int, position_ticks: int = 2048):
        self.mem = bytearray(TABLE_SIZE)
        for addr, (size, value) in TABLE.items():
            self.write_raw(addr, size, value)
        self.write_raw(7, 1, dxl_id)
        self.write_raw(116, 4, position_ticks)
        self.position = float(position_ticks)
        self.block_at_ticks: float | None = None
        self.dead = False
        self.writes: list[tuple[int, bytes]] = []

    @property
    def id(self) -> int:
        return self.mem[7]

    def read_raw(self, addr: int, size: int, signed: bool = False) -> int:
        return int.from_bytes(self.mem[addr:addr + size], "little", signed=signed)

    def write_raw(self, addr: int, size: int, value: int) -> None:
        self.mem[addr:addr + size] = (int(value) & ((1 << (8 * size)) - 1)).to_bytes(size,
                                                                                      "little")

    def write(self, addr: int, data: bytes) -> int:
        """A WRITE from the bus; returns the status error (0 = accepted)."""
        end = addr + len(data)
        if addr < 0 or end > TABLE_SIZE or not data:
            return ERR_RANGE
        if any(a in r for r in READ_ONLY for a in range(addr, end)):
            return ERR_ACCESS
        if addr < EEPROM_END and self.mem[64]:
            return ERR_ACCESS  # EEPROM is locked while torque is enabled
        if addr <= 102 < end and end >= 104:
            goal = int.from_bytes(data[102 - addr:104 - addr], "little", signed=True)
            if abs(goal) > self.read_raw(38, 2):
                return ERR_LIMIT
        self.mem[addr:end] = data
        self.writes.append((addr, bytes(data)))
        return 0

    def step(self, dt: float) -> None:
        """Advance the motion model by ``dt`` seconds."""
        torque = self.mem[64] == 1
        goal = float(self.read_raw(116, 4, signed=True))
        profile = self.read_raw(112, 4) or 100  # 0.229 rpm per unit; 0 = as fast as it can
        speed_ticks_s = profile * 0.229 / 60.0 * 4096.0
        goal_current = self.read_raw(102, 2, signed=True) if self.mem[11] == 5 else 1193
        current = 0.0
        if torque:
            err = goal - self.position
            step = max(-speed_ticks_s * dt, min(speed_ticks_s * dt, err))
            new = self.position + step
            if (self.block_at_ticks is not None and step < 0 and new < self.block_at_ticks):
                new = min(self.position, max(new, self.block_at_ticks))
                current = -abs(goal_current)  # pressing on the obstacle: current saturates
            elif abs(err) > 0.5:
                current = 0.2 * abs(goal_current) * (1 if err > 0 else -1)
            velocity = (new - self.position) / dt
            self.position = new
        else:
            velocity = 0.0
        self.write_raw(126, 2, round(current))
        self.write_raw(128, 4, round(velocity / (0.229 / 60.0 * 4096.0)))
        self.write_raw(132, 4, round(self.position))
        self.mem[122] = 1 if abs(velocity) > 1.0 else 0


class DynamixelBus:
    """Servos on one pseudo-terminal, answered by a background thread.

    Args:
        servos: the servos on the bus.

    Attributes:
        port: the path to give ``PortHandler``.
    """

    def __init__(self, servos: list[Servo]):
        self.servos = {s.id: s for s in servos}
        self.master, self._slave = os.openpty()
        tty.setraw(self._slave)  # no echo or line editing before pyserial configures it
        self.port = os.ttyname(self._slave)
        self.lock = threading.Lock()
        self._corrupt = 0
        self._drop = 0
        self.received: list[tuple[int, int]] = []  # (id, instruction) of each valid packet
        self._stop = threading.Event()
        self._last_step = time.monotonic()
        # One thread only: the servo model advances lazily whenever the bus or a test looks
        # at it, so no second thread competes for the GIL with the SDK's polling loop.
        self._thread = threading.Thread(target=self._run, daemon=True, name="dxl-bus")
        self._thread.start()

    def read(self, dxl_id: int, addr: int, size: int, signed: bool = False) -> int:
        """A control-table value as the servo holds it now (for test assertions)."""
        self.advance()
        with self.lock:
            return self.servos[dxl_id].read_raw(addr, size, signed)

    def corrupt_next(self, n: int) -> None:
        """Send the next ``n`` status packets with a wrong CRC."""
        with self.lock:
            self._corrupt = n

    def drop_next(self, n: int) -> None:
        """Do not send the next ``n`` status packets."""
        with self.lock:
            self._drop = n

    def close(self) -> None:
        """Stop the threads and close the pty (idempotent)."""
        if self._stop.is_set():
            return
        self._stop.set()
        self._thread.join(timeout=2.0)
        for fd in (self.master, self._slave):
            with contextlib.suppress(OSError):
                os.close(fd)

    # ------------------------------------------------------------------ threads

    def advance(self) -> None:
        """Bring the servo models up to the present time (called before every access)."""
        with self.lock:
            now = time.monotonic()
            elapsed, self._last_step = now - self._last_step, now
            while elapsed > 1e-9:
                dt = min(elapsed, 0.002)
                for s in self.servos.values():
                    s.step(dt)
                elapsed -= dt

    def _run(self) -> None:
        buf = b""
        while not self._stop.is_set():
            ready, _, _ = select.select([self.master], [], [], 0.05)
            if not ready:
                self.advance()
                continue
            try:
                buf += os.read(self.master, 4096)
            except OSError:
                return
            while True:
                start = buf.find(HEADER)
                if start < 0:
                    buf = buf[-3:]
                    break
                buf = buf[start:]
                if len(buf) < 7:
                    break
                length = struct.unpack_from("<H", buf, 5)[0]
                total = 7 + length
                if len(buf) < total:
                    break
                pkt, buf = buf[:total], buf[total:]
                self._handle(pkt)

    def _reply(self, dxl_id: int, error: int, params: bytes = b"") -> None:
        pkt = bytearray(make_packet(dxl_id, STATUS, bytes([error]) + params))
        with self.lock:
            if self._drop > 0:
                self._drop -= 1
                return
            if self._corrupt > 0:
                self._corrupt -= 1
                pkt[-1] ^= 0x5A
        os.write(self.master, bytes(pkt))

    def _handle(self, pkt: bytes) -> None:
        self.advance()
        dxl_id, inst = pkt[4], pkt[7]
        (crc,) = struct.unpack_from("<H", pkt, len(pkt) - 2)
        body = unstuff(pkt[8:-2])
        target = self.servos.get(dxl_id)
        if crc != crc16(pkt[:-2]):
            if target is not None and not target.dead:
                self._reply(dxl_id, ERR_CRC)
            return
        with self.lock:
            self.received.append((dxl_id, inst))
        if inst == SYNC_READ:
            addr, size = struct.unpack_from("<HH", body, 0)
            for i in body[4:]:
                s = self.servos.get(i)
                if s is not None and not s.dead:
                    with self.lock:
                        data = bytes(s.mem[addr:addr + size])
                    self._reply(i, 0, data)
            return
        if inst == SYNC_WRITE:
            addr, size = struct.unpack_from("<HH", body, 0)
            rest = body[4:]
            for k in range(0, len(rest) - size, size + 1):
                s = self.servos.get(rest[k])
                if s is not None and not s.dead:
                    with self.lock:
                        s.write(addr, rest[k + 1:k + 1 + size])
            return  # sync write has no status packets
        if target is None or target.dead:
            return
        if inst == PING:
            self._reply(dxl_id, 0, struct.pack("<HB", target.read_raw(0, 2), target.mem[6]))
        elif inst == READ:
            addr, size = struct.unpack_from("<HH", body, 0)
            if addr + size > TABLE_SIZE:
                self._reply(dxl_id, ERR_RANGE)
            else:
                with self.lock:
                    data = bytes(target.mem[addr:addr + size])
                self._reply(dxl_id, 0, data)
        elif inst == WRITE:
            (addr,) = struct.unpack_from("<H", body, 0)
            with self.lock:
                err = target.write(addr, body[2:])
            self._reply(dxl_id, err)
        elif inst == REBOOT:
            with self.lock:
                target.mem[64] = 0
            self._reply(dxl_id, 0)
        else:
            self._reply(dxl_id, ERR_INSTRUCTION)


def wait_until(predicate, timeout_s: float = 2.0) -> bool:
    """Poll ``predicate`` until true or ``timeout_s`` passed (for tests)."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.01)
    return bool(predicate())
