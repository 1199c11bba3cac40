"""A Dynamixel XM430 parallel gripper on dynamixel-sdk, paired with
``backends/pybullet/gripper.py``.

The servo runs in current-based position mode (operating mode 5): the width target becomes a
goal position, and the goal current caps the motor current, i.e. the squeezing force, which
is how the paper modulates the grip by position control. Width and position are related by
two calibration constants of the finger mechanism (from the hardware file)::

    goal_position_ticks = zero_offset_ticks + width_m / m_per_tick

**One turn.** In this mode the XM430 counts turns only while powered: after power-on its
present position lies within 0..4095 again. The ticks of the smallest and the largest width
must therefore both lie within 0..4095 (checked by the hardware file loader, and by
:class:`DynamixelGripper`), and at connect a present position outside the calibrated range,
widened by :data:`CALIBRATION_MARGIN` of it, is refused.

**One transaction per cycle.** All servos on one serial port share one :class:`ServoBus`
(one ``PortHandler``). Its state read is one SYNC READ instruction for every servo registered
on the port, of :data:`STATE_BYTES` = 12 bytes each through the XM430's Indirect Data 1..12
(address 224): Torque Enable (64, 1 byte), Hardware Error Status (70, 1), Present Current
(126, 2), Present Velocity (128, 4), Present Position (132, 4). The goal write is one SYNC
WRITE (no status packet) of 6 bytes through Indirect Data 13..18 (236): Goal Current (102, 2)
and Goal Position (116, 4). The Indirect Address entries (168..203) are written at connect
with torque off: the XM430 accepts them only then. For two servos the state read is
16 + 2 x 23 = 62 bytes on the wire; reading the contiguous range 64..135 instead would be
72 bytes a servo, 16 + 2 x 83 = 182 bytes (``docs/hardware_bus_timing.md`` has both measured).
A state is reused while younger than :data:`STATE_MAX_AGE_S` (counted from the arrival of its
status packets) and for at most :data:`STATE_MAX_REUSES` later calls of its servo, so
``width()`` and ``current_ma()`` of both grippers within one control tick cost one
transaction, and even a tight loop of calls reads the servo at least every fourth call; a
goal write makes its servo's state stale, so every goal write follows a state read made after
the previous goal write.

**Faults.** Every state read checks Hardware Error Status (bits 0 input voltage, 2
overheating, 3 motor encoder, 4 electrical shock, 5 overload) and Torque Enable (0 while the
gripper expects torque on: the servo rebooted, lost power or was switched off); every status
packet's error byte is checked for the Alert bit (0x80), the sync read's included, as
:class:`ServoBus` reads its status packets itself (``GroupSyncRead`` drops their error
bytes). A fault latches in the gripper: it raises :class:`HardwareError` naming port, ID and
the decoded bits, and refuses every later call; :func:`reboot_servo` clears the servo's
latched error (the gripper then has to be connected anew).

**Communication errors** (no reply, bad CRC, a status error) are retried within a bounded
budget; after that the gripper raises :class:`HardwareError` naming the port and ID. The
servo is a position servo, so the safe state after a communication failure is its last goal:
it keeps holding what it holds.

**Bus timing.** At connect the gripper reads the adapter's latency timer (Linux sysfs, FTDI
adapters) and the servo's Return Delay Time, estimates one grip cycle and warns
(:class:`BusTimingWarning`) when it does not fit a 60 Hz loop; see
``docs/hardware_bus_timing.md``.
"""

from __future__ import annotations

import os
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import NoReturn

from cabletree.backends.base import Gripper, GripperLimits
from cabletree.errors import HardwareError

__all__ = ["ADDR", "CALIBRATION_MARGIN", "CURRENT_MA_PER_UNIT", "STATE_BYTES", "STATE_MAX_AGE_S",
           "STATE_MAX_REUSES", "BusTimingWarning", "DynamixelGripper", "ServoBus", "ServoState",
           "adapter_latency_timer_ms", "describe_hardware_error", "grip_cycle_estimate_s",
           "open_bus", "open_port", "reboot_servo"]

PROTOCOL = 2.0
CURRENT_MA_PER_UNIT = 2.69
"""XM430 current unit."""
OPERATING_MODE_CURRENT_POSITION = 5
TICKS_PER_TURN = 4096
CALIBRATION_MARGIN = 0.05
"""Present positions this fraction of the calibrated range outside it are still accepted."""
STATE_MAX_AGE_S = 0.005
"""How long a state read serves later calls (a 60 Hz control tick is 16.7 ms)."""
STATE_MAX_REUSES = 3
"""How many later calls for its servo one state read serves at most."""
LOOP_PERIOD_S = 1.0 / 60.0
ALERT_BIT = 0x80
HARDWARE_ERROR_BITS = {0: "input voltage", 2: "overheating", 3: "motor encoder",
                       4: "electrical shock", 5: "overload"}
"""Hardware Error Status (70) bits."""
_ACCESS_ERROR = 7
_MODEL_NAMES = {1030: "XM430-W210"}


@dataclass(frozen=True)
class _Addresses:
    return_delay_time: int = 9
    operating_mode: int = 11
    current_limit: int = 38
    torque_enable: int = 64
    hardware_error_status: int = 70
    goal_current: int = 102
    goal_velocity: int = 104
    profile_velocity: int = 112
    goal_position: int = 116
    present_current: int = 126
    present_velocity: int = 128
    present_position: int = 132
    indirect_address_1: int = 168
    indirect_data_1: int = 224


ADDR = _Addresses()
"""XM430 control-table addresses (protocol 2.0)."""

_STATE_FIELDS = ((ADDR.torque_enable, 1), (ADDR.hardware_error_status, 1),
                 (ADDR.present_current, 2), (ADDR.present_velocity, 4),
                 (ADDR.present_position, 4))
_GOAL_FIELDS = ((ADDR.goal_current, 2), (ADDR.goal_position, 4))
STATE_BYTES = sum(n for _, n in _STATE_FIELDS)
"""Bytes of one servo's state block (Indirect Data 1..12)."""
_GOAL_BYTES = sum(n for _, n in _GOAL_FIELDS)
_STATE_DATA = ADDR.indirect_data_1
_GOAL_DATA = ADDR.indirect_data_1 + STATE_BYTES
_INDIRECT_MAP = [a + k for a, n in (*_STATE_FIELDS, *_GOAL_FIELDS) for k in range(n)]
"""Control-table address behind each Indirect Data byte, from Indirect Data 1 on."""


class BusTimingWarning(UserWarning):
    """The serial bus is too slow for a 60 Hz grip loop."""


def describe_hardware_error(status: int) -> str:
    """Hardware Error Status decoded: ``"overload (bit 5)"``, ``"none"``."""
    names = [f"{HARDWARE_ERROR_BITS.get(b, 'unknown')} (bit {b})" for b in range(8)
             if status >> b & 1]
    return ", ".join(names) if names else "none"


def _signed(value: int, bits: int) -> int:
    return value - (1 << bits) if value >= 1 << (bits - 1) else value


@dataclass(frozen=True)
class ServoState:
    """One servo's state block.

    Args:
        torque_enable: Torque Enable (64).
        hardware_error: Hardware Error Status (70).
        current: present current, raw units (signed).
        velocity: present velocity, raw units (signed).
        position: present position, ticks (signed).
    """

    torque_enable: int
    hardware_error: int
    current: int
    velocity: int
    position: int

    @classmethod
    def decode(cls, data: bytes) -> ServoState:
        """From the 12 bytes of Indirect Data 1..12."""
        get = int.from_bytes
        return cls(data[0], data[1], _signed(get(data[2:4], "little"), 16),
                   _signed(get(data[4:8], "little"), 32), _signed(get(data[8:12], "little"), 32))


@dataclass
class _Entry:
    result: int
    error: int
    data: bytes
    stamp: float
    reuses: int = 0


class ServoBus:
    """The servos on one serial port: one ``PortHandler``, one state read for all of them.

    Get one with :func:`open_bus` (shared per port, counted); not thread-safe: use it from the
    control thread only.

    Args:
        port: serial device.
        baudrate: bits per second.

    Attributes:
        port_name, baudrate: as given.
        handler: the SDK's ``PortHandler``.
        ph: the SDK's protocol 2.0 packet handler.
        ids: the registered servo IDs, in sync-read order.
        sync_reads: state reads sent so far.

    Raises:
        HardwareError: the port cannot be opened or the rate set.
    """

    def __init__(self, port: str, baudrate: int):
        from dynamixel_sdk import GroupSyncWrite, PacketHandler, PortHandler

        self.port_name, self.baudrate = port, int(baudrate)
        handler = PortHandler(port)
        try:
            opened = handler.openPort()
        except Exception as exc:  # pyserial raises SerialException (an OSError subclass), others
            raise HardwareError(f"Dynamixel port {port}: cannot open: {exc}") from None
        if not opened or not handler.setBaudRate(self.baudrate):
            if handler.is_open:
                handler.closePort()
            raise HardwareError(f"Dynamixel port {port}: cannot open at {baudrate} baud")
        self.handler = handler
        self.ph = PacketHandler(PROTOCOL)
        self._writer = GroupSyncWrite(handler, self.ph, _GOAL_DATA, _GOAL_BYTES)
        self.ids: list[int] = []
        self.users = 0
        self.sync_reads = 0
        self._entries: dict[int, _Entry] = {}
        self._stale: set[int] = set()

    def register(self, dxl_id: int) -> None:
        """Include a servo in the state read."""
        if dxl_id not in self.ids:
            self.ids.append(dxl_id)

    def unregister(self, dxl_id: int) -> None:
        """Leave a servo out of the state read."""
        if dxl_id in self.ids:
            self.ids.remove(dxl_id)
        self._entries.pop(dxl_id, None)

    def state(self, dxl_id: int, max_age_s: float = STATE_MAX_AGE_S,
              refresh: bool = False) -> tuple[int, int, bytes]:
        """A registered servo's state block, read anew unless a successful one is fresh
        (younger than ``max_age_s``, served fewer than :data:`STATE_MAX_REUSES` times again,
        and no goal written since).

        Args:
            dxl_id: the servo.
            max_age_s: the oldest state (since its status packets arrived) served again.
            refresh: read anew in any case.

        Returns:
            ``(comm_result, status_error, data)`` of its status packet in the latest read.

        Raises:
            ValueError: the servo is not registered.
        """
        if dxl_id not in self.ids:
            raise ValueError(f"Dynamixel id {dxl_id} is not registered on {self.port_name}")
        e = self._entries.get(dxl_id)
        if (refresh or e is None or e.result != 0 or e.error != 0 or dxl_id in self._stale
                or e.reuses >= STATE_MAX_REUSES or time.monotonic() - e.stamp > max_age_s):
            self.sync_read()
            e = self._entries[dxl_id]
        else:
            e.reuses += 1
        return e.result, e.error, e.data

    def sync_read(self) -> None:
        """One SYNC READ of the state block of every registered servo.

        The servos answer in ID-list order. A status packet missing before a later one, or
        one that arrived corrupt, counts against the servo whose turn it was.
        """
        from dynamixel_sdk import COMM_RX_CORRUPT, COMM_RX_TIMEOUT, COMM_SUCCESS

        ids = list(self.ids)
        self.sync_reads += 1
        got: dict[int, tuple[int, int, bytes]] = {}
        result = self.ph.syncReadTx(self.handler, _STATE_DATA, STATE_BYTES, ids, len(ids), False)
        if result != COMM_SUCCESS:
            got = {i: (result, 0, b"") for i in ids}
        pending = [i for i in ids if i not in got]
        while pending:
            pkt, rx = self.ph.rxPacket(self.handler, False)
            if rx != COMM_SUCCESS:
                got[pending.pop(0)] = (rx, 0, b"")
                continue
            i = pkt[4]
            if i not in pending:
                continue  # a stray packet (an earlier transaction's)
            while pending[0] != i:
                got[pending.pop(0)] = (COMM_RX_TIMEOUT, 0, b"")
            pending.pop(0)
            n_params = (pkt[5] | pkt[6] << 8) - 4  # instruction, error, CRC
            data = bytes(pkt[9:9 + n_params])
            error = pkt[8]
            if len(data) != STATE_BYTES and error == 0:
                got[i] = (COMM_RX_CORRUPT, 0, b"")
            else:
                got[i] = (COMM_SUCCESS, error, data)
        stamp = time.monotonic()
        for i, (res, err, data) in got.items():
            self._entries[i] = _Entry(res, err, data, stamp)
            self._stale.discard(i)

    def write_goal(self, dxl_id: int, current_units: int, ticks: int) -> int:
        """One SYNC WRITE (no status packet) of a servo's goal current and goal position.

        Returns:
            The SDK's communication result of sending it.
        """
        data = (int(current_units).to_bytes(2, "little", signed=True)
                + int(ticks).to_bytes(4, "little", signed=True))
        self._writer.clearParam()
        self._writer.addParam(dxl_id, list(data))
        self._stale.add(dxl_id)
        return self._writer.txPacket()

    def release(self) -> None:
        """One user less; the port closes with the last."""
        self.users -= 1
        if self.users <= 0 and _BUSES.get(self.port_name) is self:
            del _BUSES[self.port_name]
            self.handler.closePort()


_BUSES: dict[str, ServoBus] = {}


def open_bus(port: str, baudrate: int) -> ServoBus:
    """Open (or share) the Dynamixel bus on a serial port; release it with ``release()``.

    Args:
        port: device path.
        baudrate: bits per second.

    Returns:
        The port's :class:`ServoBus`, with one user more.

    Raises:
        HardwareError: the port cannot be opened or the rate set, or it is open at another
            rate.
    """
    bus = _BUSES.get(port)
    if bus is None:
        bus = _BUSES[port] = ServoBus(port, baudrate)
    elif bus.baudrate != int(baudrate):
        raise HardwareError(f"Dynamixel port {port}: open at {bus.baudrate} baud, asked for "
                            f"{baudrate}: every servo on one port needs the same rate")
    bus.users += 1
    return bus


def open_port(port: str, baudrate: int):
    """Open (or share) a serial port for the Dynamixel bus.

    Args:
        port: device path.
        baudrate: bits per second.

    Returns:
        The SDK's ``PortHandler`` of the port's shared :class:`ServoBus` (one user more).

    Raises:
        HardwareError: the port cannot be opened or the rate set.
    """
    return open_bus(port, baudrate).handler


def adapter_latency_timer_ms(port: str, sysfs_root: str | Path = "/sys") -> int | None:
    """The USB serial adapter's latency timer, where Linux exposes it (FTDI adapters).

    Args:
        port: the serial device; symlinks (``/dev/serial/by-id/...``) are resolved.
        sysfs_root: where sysfs is mounted.

    Returns:
        Milliseconds, or None when there is no such file.
    """
    name = os.path.basename(os.path.realpath(port))
    path = Path(sysfs_root) / "bus" / "usb-serial" / "devices" / name / "latency_timer"
    try:
        return int(path.read_text().strip())
    except (OSError, ValueError):
        return None


def grip_cycle_estimate_s(baudrate: int, latency_timer_ms: float | None,
                          return_delay_us: float, servos: int = 2) -> float:
    """The time of one grip cycle on one port: a state read of ``servos`` servos and one goal
    write, as ``bytes * 10 / baudrate + latency timer + servos * return delay``.

    Args:
        baudrate: bits per second.
        latency_timer_ms: the adapter's latency timer (None counts as 0).
        return_delay_us: each servo's Return Delay Time.
        servos: servos in the state read.
    """
    read = 14 + servos + servos * (11 + STATE_BYTES)
    write = 14 + 1 + _GOAL_BYTES
    return ((read + write) * 10.0 / baudrate + (latency_timer_ms or 0.0) / 1000.0
            + servos * return_delay_us * 1e-6)


def _calibrated_ticks(zero_offset_ticks: float, m_per_tick: float,
                      limits: GripperLimits) -> tuple[float, float]:
    a = zero_offset_ticks + limits.min_width_m / m_per_tick
    b = zero_offset_ticks + limits.max_width_m / m_per_tick
    return min(a, b), max(a, b)


class DynamixelGripper(Gripper):
    """A gripper driven by one XM430 servo.

    Args:
        port: serial device (or a pty in tests).
        baudrate: bits per second.
        dxl_id: the servo's ID.
        limits: width and current limits.
        name: ``"moving"`` or ``"fixed"``.
        zero_offset_ticks: servo position with the fingers touching.
        m_per_tick: finger opening per tick (negative if opening lowers the position).
        retries: extra attempts per transaction after a communication error.
        profile_velocity: XM430 profile velocity (0.229 rpm units; 0 = unlimited).
        sysfs_root: where to look for the adapter's latency timer.

    Attributes:
        calibrated_ticks: the positions of the width limits, ticks (low, high).
        model_number: the servo's model number.
        latency_timer_ms: the adapter's latency timer (None where Linux does not expose it).
        return_delay_us: the servo's Return Delay Time.
        cycle_estimate_s: one grip cycle of two servos at these settings
            (:func:`grip_cycle_estimate_s`).
        fault: the latched fault, or None.
        failed: the last exhausted communication budget, or None.
        comm_errors: failed attempts so far.

    Raises:
        ValueError: the calibration maps the width limits outside one turn (0..4095).
        HardwareError: the port cannot be opened, the servo does not answer or accept its
            configuration, has a latched hardware error, or stands outside the calibrated
            range.
    """

    def __init__(self, port: str, baudrate: int, dxl_id: int, limits: GripperLimits | None = None,
                 name: str = "moving", *, zero_offset_ticks: float = 50.0,
                 m_per_tick: float = 2.5e-5, retries: int = 3, profile_velocity: int = 100,
                 sysfs_root: str | Path = "/sys"):
        super().__init__(limits or GripperLimits(), name)
        if m_per_tick == 0:
            raise ValueError("m_per_tick must not be 0")
        self.port_name, self.dxl_id, self.baudrate = port, dxl_id, baudrate
        self.zero_offset_ticks, self.m_per_tick = float(zero_offset_ticks), float(m_per_tick)
        lo, hi = _calibrated_ticks(self.zero_offset_ticks, self.m_per_tick, self.limits)
        if lo < 0.0 or hi > TICKS_PER_TURN - 1:
            raise ValueError(
                f"{name} gripper: widths {self.limits.min_width_m:g}..{self.limits.max_width_m:g}"
                f" m map to ticks {lo:.0f}..{hi:.0f} (zero_offset_ticks {zero_offset_ticks:g}, "
                f"m_per_tick {m_per_tick:g}), outside one turn 0..{TICKS_PER_TURN - 1}")
        self.calibrated_ticks = (lo, hi)
        self.retries = int(retries)
        self.fault: str | None = None
        self.failed: str | None = None
        self.comm_errors = 0
        self.model_number = 0
        self.latency_timer_ms: int | None = None
        self.return_delay_us: int | None = None
        self.cycle_estimate_s: float | None = None
        self._closed = True
        self._bus = open_bus(port, baudrate)
        self._ph, self._port = self._bus.ph, self._bus.handler
        self._closed = False
        try:
            self._connect(int(profile_velocity), sysfs_root)
        except BaseException:
            self._bus.unregister(dxl_id)
            self._closed = True
            self._bus.release()
            raise

    @property
    def where(self) -> str:
        """``"moving gripper (Dynamixel id 1 on /dev/ttyUSB0)"``, for messages."""
        return f"{self.name} gripper (Dynamixel id {self.dxl_id} on {self.port_name})"

    # ------------------------------------------------------------------ conversions

    def width_to_ticks(self, width_m: float) -> int:
        """Goal position for a finger opening."""
        return round(self.zero_offset_ticks + width_m / self.m_per_tick)

    def ticks_to_width(self, ticks: float) -> float:
        """Finger opening for a servo position."""
        return (ticks - self.zero_offset_ticks) * self.m_per_tick

    # ------------------------------------------------------------------ faults

    def _latch(self, what: str) -> NoReturn:
        self.fault = what
        self._bus.unregister(self.dxl_id)
        raise HardwareError(f"{self.where}: {what}; the gripper refuses further commands")

    def _latch_hardware_error(self, context: str) -> NoReturn:
        """The servo reported its Alert bit: read Hardware Error Status and latch."""
        from dynamixel_sdk import COMM_SUCCESS

        value, result, _ = self._ph.read1ByteTxRx(self._port, self.dxl_id,
                                                  ADDR.hardware_error_status)
        if result == COMM_SUCCESS:
            bits = f"{describe_hardware_error(value)} (Hardware Error Status 0x{value:02x})"
        else:
            bits = f"Hardware Error Status unreadable: {self._ph.getTxRxResult(result).strip()}"
        self._latch(f"hardware error reported (Alert bit) during {context}: {bits}; "
                    f"{self._fault_advice()}")

    def _fault_advice(self) -> str:
        return ("remove the cause, then clear it with a REBOOT (reboot_servo, "
                f"'cabletree hardware reboot --hardware FILE --gripper {self.name}') and connect "
                "again")

    def _check_usable(self) -> None:
        if self._closed:
            raise HardwareError(f"{self.where}: the connection is closed")
        if self.fault is not None:
            raise HardwareError(f"{self.where}: {self.fault}; the gripper refuses further "
                                "commands")

    # ------------------------------------------------------------------ transactions

    def _failure(self, result: int, error: int) -> tuple[str, bool]:
        """Count a failed transaction; its description, and whether retrying is useless (an
        access error does not go away)."""
        from dynamixel_sdk import COMM_SUCCESS

        self.comm_errors += 1
        if result != COMM_SUCCESS:
            return self._ph.getTxRxResult(result), False
        return self._ph.getRxPacketError(error), error & 0x7F == _ACCESS_ERROR

    def _transact(self, what: str, call: Callable[[], tuple]) -> tuple:
        """Run one SDK call with retries; returns its result tuple without (result, error)."""
        from dynamixel_sdk import COMM_SUCCESS

        self._check_usable()
        last = ""
        for _ in range(self.retries + 1):
            out = call()
            result, error = out[-2], out[-1]
            if result == COMM_SUCCESS and error & ALERT_BIT:
                self._latch_hardware_error(what)
            if result == COMM_SUCCESS and error == 0:
                return out[:-2]
            last, final = self._failure(result, error)
            if final:
                break
        self.failed = f"{what}: {last.strip()} after {self.retries + 1} attempts"
        raise HardwareError(f"{self.where}: {self.failed}; holding the last target")

    def _write(self, what: str, size: int, addr: int, value: int) -> None:
        fn = {1: self._ph.write1ByteTxRx, 2: self._ph.write2ByteTxRx, 4: self._ph.write4ByteTxRx}
        self._transact(what, lambda: fn[size](self._port, self.dxl_id, addr, value))

    def _read(self, what: str, size: int, addr: int) -> int:
        fn = {1: self._ph.read1ByteTxRx, 2: self._ph.read2ByteTxRx, 4: self._ph.read4ByteTxRx}
        (value,) = self._transact(what, lambda: fn[size](self._port, self.dxl_id, addr))
        return int(value)

    def _write_block(self, what: str, addr: int, data: bytes) -> None:
        self._transact(what, lambda: self._ph.writeTxRx(self._port, self.dxl_id, addr,
                                                        len(data), list(data)))

    def _connect(self, profile_velocity: int, sysfs_root: str | Path) -> None:
        model, = self._transact("ping", lambda: self._ph.ping(self._port, self.dxl_id))
        self.model_number = int(model)
        status = self._read("hardware error status", 1, ADDR.hardware_error_status)
        if status:
            self._latch(f"latched hardware error {describe_hardware_error(status)} (Hardware "
                        f"Error Status 0x{status:02x}) at connect; {self._fault_advice()}")
        present = _signed(self._read("present position", 4, ADDR.present_position), 32)
        lo, hi = self.calibrated_ticks
        margin = CALIBRATION_MARGIN * (hi - lo)
        if not lo - margin <= present <= hi + margin:
            raise HardwareError(
                f"{self.where}: present position {present} ticks is outside the calibrated "
                f"range {lo:.0f}..{hi:.0f} ticks (widths {self.limits.min_width_m:g}.."
                f"{self.limits.max_width_m:g} m, accepted {lo - margin:.0f}..{hi + margin:.0f}):"
                " check zero_offset_ticks and m_per_tick, and that the servo horn has not "
                "slipped; the servo was left untouched")
        self.return_delay_us = 2 * self._read("return delay time", 1, ADDR.return_delay_time)
        limit_units = max(1, round(self.limits.max_current_ma / CURRENT_MA_PER_UNIT))
        self._write("torque off", 1, ADDR.torque_enable, 0)
        self._write("operating mode", 1, ADDR.operating_mode, OPERATING_MODE_CURRENT_POSITION)
        self._write("current limit", 2, ADDR.current_limit, limit_units)
        self._write("profile velocity", 4, ADDR.profile_velocity, profile_velocity)
        entries = b"".join(a.to_bytes(2, "little") for a in _INDIRECT_MAP)
        self._write_block("indirect address entries", ADDR.indirect_address_1, entries)
        goal = (limit_units.to_bytes(2, "little", signed=True)
                + present.to_bytes(4, "little", signed=True))
        self._write_block("goal at the present position", _GOAL_DATA, goal)
        self._write("torque on", 1, ADDR.torque_enable, 1)
        self._bus.register(self.dxl_id)
        self._state()  # the state block reads back through the new entries
        self._check_timing(sysfs_root)

    def _check_timing(self, sysfs_root: str | Path) -> None:
        self.latency_timer_ms = adapter_latency_timer_ms(self.port_name, sysfs_root)
        rd = self.return_delay_us or 0
        self.cycle_estimate_s = grip_cycle_estimate_s(self.baudrate, self.latency_timer_ms, rd)
        if self.cycle_estimate_s <= LOOP_PERIOD_S:
            return
        latency = ("unknown" if self.latency_timer_ms is None
                   else f"{self.latency_timer_ms} ms")
        warnings.warn(
            f"Dynamixel port {self.port_name}: one grip cycle of two servos takes about "
            f"{self.cycle_estimate_s * 1e3:.1f} ms ({self.baudrate} baud, adapter latency timer "
            f"{latency}, Return Delay Time {rd} us), more than a 60 Hz loop's "
            f"{LOOP_PERIOD_S * 1e3:.1f} ms: use 1000000 baud or more, Return Delay Time 0 "
            "(address 9) and the adapter's latency_timer at 1 ms (a udev rule: "
            "docs/hardware_bus_timing.md)", BusTimingWarning, stacklevel=4)

    def _state(self) -> ServoState:
        """The servo's state block (a recent one, see :meth:`ServoBus.state`), checked for
        faults; retried within the budget on communication errors."""
        from dynamixel_sdk import COMM_SUCCESS

        self._check_usable()
        last = ""
        for attempt in range(self.retries + 1):
            result, error, data = self._bus.state(self.dxl_id, STATE_MAX_AGE_S,
                                                  refresh=attempt > 0)
            if result == COMM_SUCCESS and error & ALERT_BIT:
                self._latch_hardware_error("the state read")
            if result == COMM_SUCCESS and error == 0:
                s = ServoState.decode(data)
                if s.hardware_error:
                    bits = describe_hardware_error(s.hardware_error)
                    self._latch(f"latched hardware error {bits} (Hardware Error Status "
                                f"0x{s.hardware_error:02x}); {self._fault_advice()}")
                if s.torque_enable != 1:
                    self._latch("Torque Enable reads 0 while the gripper expects torque on (the "
                                "servo rebooted, lost power or was switched off); connect again")
                return s
            last, final = self._failure(result, error)
            if final:
                break
        self.failed = f"sync read of the state: {last.strip()} after {self.retries + 1} attempts"
        raise HardwareError(f"{self.where}: {self.failed}; holding the last target")

    # ------------------------------------------------------------------ hooks

    def _send_width(self, width_m: float, current_ma: float) -> None:
        self._check_usable()
        if self.failed is not None and (width_m, current_ma) == (self.last_target_m,
                                                                 self.last_current_ma):
            return  # hold() after a bus failure: the servo already keeps this goal by itself
        self._state()  # no goal goes out on a state older than the previous goal
        units = max(1, round(current_ma / CURRENT_MA_PER_UNIT))
        ticks = self.width_to_ticks(width_m)
        from dynamixel_sdk import COMM_SUCCESS

        # Sync write has no reply: a fault shows on the state read before the next goal.
        if self._bus.write_goal(self.dxl_id, units, ticks) != COMM_SUCCESS:
            self.comm_errors += 1
            raise HardwareError(f"{self.where}: could not send the goal position")

    def _read_width(self) -> float:
        return self.ticks_to_width(self._state().position)

    def _read_current_ma(self) -> float:
        return self._state().current * CURRENT_MA_PER_UNIT

    def _shutdown(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._bus.unregister(self.dxl_id)
        self._bus.release()


def reboot_servo(port: str, baudrate: int, dxl_id: int, timeout_s: float = 2.0) -> str:
    """Reboot a servo (protocol 2.0 REBOOT), which clears a latched hardware error.

    The servo comes back with torque off and its RAM (goals, Indirect Address entries) at
    initial values: a :class:`DynamixelGripper` has to connect anew.

    Args:
        port: serial device.
        baudrate: bits per second.
        dxl_id: the servo's ID.
        timeout_s: how long to wait for the servo to answer a ping again.

    Returns:
        One line: the servo, its model, the error status before and after.

    Raises:
        HardwareError: the port cannot be opened, or the servo does not answer (naming port
            and ID).
    """
    from dynamixel_sdk import COMM_SUCCESS

    where = f"Dynamixel id {dxl_id} on {port}"
    bus = open_bus(port, baudrate)
    ph, handler = bus.ph, bus.handler
    try:
        before, result, _ = ph.read1ByteTxRx(handler, dxl_id, ADDR.hardware_error_status)
        if result != COMM_SUCCESS:
            raise HardwareError(f"{where}: no answer before the reboot: "
                                f"{ph.getTxRxResult(result).strip()}")
        result, _ = ph.reboot(handler, dxl_id)
        if result != COMM_SUCCESS:
            raise HardwareError(f"{where}: REBOOT not acknowledged: "
                                f"{ph.getTxRxResult(result).strip()}")
        t0 = time.monotonic()
        while True:
            model, result, _ = ph.ping(handler, dxl_id)
            if result == COMM_SUCCESS:
                break
            if time.monotonic() - t0 > timeout_s:
                raise HardwareError(f"{where}: no answer to a ping within {timeout_s:g} s "
                                    "after REBOOT")
            time.sleep(0.02)
        back_s = time.monotonic() - t0
        after, result, _ = ph.read1ByteTxRx(handler, dxl_id, ADDR.hardware_error_status)
        if result == COMM_SUCCESS:
            torque, result, _ = ph.read1ByteTxRx(handler, dxl_id, ADDR.torque_enable)
        if result != COMM_SUCCESS:
            raise HardwareError(f"{where}: no answer after the reboot: "
                                f"{ph.getTxRxResult(result).strip()}")
    finally:
        bus.release()
    model_name = _MODEL_NAMES.get(int(model), "model")
    return (f"{where}: {model_name} {model} answered {back_s:.2f} s after REBOOT; hardware "
            f"error status {describe_hardware_error(before)} before, "
            f"{describe_hardware_error(after)} after; torque {'on' if torque else 'off'}")

