"""A Dynamixel XM430 parallel gripper on dynamixel-sdk (DESIGN §12), paired with
``backends/pybullet/gripper.py``.

The servo runs in current-based position mode (operating mode 5): the width target becomes a
goal position, and the goal current caps the motor current, i.e. the squeezing force, which
is how the paper modulates the grip by position control. Width and position are related by
two calibration constants of the finger mechanism (from the hardware file)::

    goal_position_ticks = zero_offset_ticks + width_m / m_per_tick

Every transaction is retried on a communication error (no reply, bad CRC, a status error)
within a bounded budget; after that the gripper raises :class:`HardwareError` naming the
port and ID. The servo is a position servo, so the safe state after a failure is simply its
last goal: it keeps holding what it holds.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from cabletree.backends.base import Gripper, GripperLimits
from cabletree.errors import HardwareError

__all__ = ["ADDR", "CURRENT_MA_PER_UNIT", "DynamixelGripper", "open_port"]

PROTOCOL = 2.0
CURRENT_MA_PER_UNIT = 2.69
"""XM430 current unit."""
OPERATING_MODE_CURRENT_POSITION = 5


@dataclass(frozen=True)
class _Addresses:
    operating_mode: int = 11
    current_limit: int = 38
    torque_enable: int = 64
    goal_current: int = 102
    goal_velocity: int = 104
    profile_velocity: int = 112
    goal_position: int = 116
    present_current: int = 126
    present_velocity: int = 128
    present_position: int = 132


ADDR = _Addresses()
"""XM430 control-table addresses (protocol 2.0)."""
_STATE_START, _STATE_LEN = ADDR.present_current, 10  # current(2) velocity(4) position(4)

_PORTS: dict[str, object] = {}
_PORT_USERS: dict[str, int] = {}


def open_port(port: str, baudrate: int):
    """Open (or share) a serial port for the Dynamixel bus.

    Args:
        port: device path.
        baudrate: bits per second.

    Returns:
        The SDK's ``PortHandler``.

    Raises:
        HardwareError: the port cannot be opened or the rate set.
    """
    from dynamixel_sdk import PortHandler

    if port in _PORTS:
        _PORT_USERS[port] += 1
        return _PORTS[port]
    handler = PortHandler(port)
    try:
        opened = handler.openPort()
    except Exception as exc:  # pyserial raises SerialException (an OSError subclass) and others
        raise HardwareError(f"Dynamixel port {port}: cannot open: {exc}") from None
    if not opened or not handler.setBaudRate(baudrate):
        handler.closePort()
        raise HardwareError(f"Dynamixel port {port}: cannot open at {baudrate} baud")
    _PORTS[port], _PORT_USERS[port] = handler, 1
    return handler


def _release_port(port: str) -> None:
    if port not in _PORTS:
        return
    _PORT_USERS[port] -= 1
    if _PORT_USERS[port] <= 0:
        _PORTS.pop(port).closePort()
        _PORT_USERS.pop(port)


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

    Raises:
        HardwareError: the port cannot be opened or the servo does not answer / accept its
            configuration.
    """

    def __init__(self, port: str, baudrate: int, dxl_id: int, limits: GripperLimits | None = None,
                 name: str = "moving", *, zero_offset_ticks: float = 2048.0,
                 m_per_tick: float = 2.5e-5, retries: int = 3, profile_velocity: int = 100):
        from dynamixel_sdk import GroupSyncRead, GroupSyncWrite, PacketHandler

        super().__init__(limits or GripperLimits(), name)
        if m_per_tick == 0:
            raise ValueError("m_per_tick must not be 0")
        self.port_name, self.dxl_id, self.baudrate = port, dxl_id, baudrate
        self.zero_offset_ticks, self.m_per_tick = float(zero_offset_ticks), float(m_per_tick)
        self.retries = int(retries)
        self.failed: str | None = None
        self.comm_errors = 0
        self._closed = False
        self._port = open_port(port, baudrate)
        self._ph = PacketHandler(PROTOCOL)
        self._reader = GroupSyncRead(self._port, self._ph, _STATE_START, _STATE_LEN)
        self._reader.addParam(dxl_id)
        self._pos_writer = GroupSyncWrite(self._port, self._ph, ADDR.goal_position, 4)
        self._goal_current_units: int | None = None
        try:
            self._configure(profile_velocity)
        except HardwareError:
            self.failed = None
            _release_port(port)
            self._closed = True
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

    # ------------------------------------------------------------------ transactions

    def _transact(self, what: str, call: Callable[[], tuple]) -> tuple:
        """Run one SDK call with retries; returns its result tuple without (result, error)."""
        from dynamixel_sdk import COMM_SUCCESS

        if self._closed:
            raise HardwareError(f"{self.where}: the connection is closed")
        last = ""
        for _ in range(self.retries + 1):
            out = call()
            result, error = out[-2], out[-1]
            if result == COMM_SUCCESS and error == 0:
                return out[:-2]
            self.comm_errors += 1
            if result != COMM_SUCCESS:
                last = self._ph.getTxRxResult(result)
            else:
                last = self._ph.getRxPacketError(error)
                if error & 0x7F == 7:
                    break  # an access error will not go away by retrying
        self.failed = f"{what}: {last.strip()} after {self.retries + 1} attempts"
        raise HardwareError(f"{self.where}: {self.failed}; holding the last target")

    def _write(self, what: str, size: int, addr: int, value: int) -> None:
        fn = {1: self._ph.write1ByteTxRx, 2: self._ph.write2ByteTxRx, 4: self._ph.write4ByteTxRx}
        self._transact(what, lambda: fn[size](self._port, self.dxl_id, addr, value))

    def _configure(self, profile_velocity: int) -> None:
        model, = self._transact("ping", lambda: self._ph.ping(self._port, self.dxl_id))
        self._write("torque off", 1, ADDR.torque_enable, 0)
        self._write("operating mode", 1, ADDR.operating_mode, OPERATING_MODE_CURRENT_POSITION)
        limit_units = max(1, round(self.limits.max_current_ma / CURRENT_MA_PER_UNIT))
        self._write("current limit", 2, ADDR.current_limit, limit_units)
        self._write("profile velocity", 4, ADDR.profile_velocity, int(profile_velocity))
        self._write("torque on", 1, ADDR.torque_enable, 1)
        self.model_number = int(model)

    # ------------------------------------------------------------------ hooks

    def _read_state(self) -> tuple[int, int, int]:
        """Sync-read present current, velocity and position (raw, signed)."""
        def call() -> tuple:
            result = self._reader.txRxPacket()
            # GroupSyncRead reports communication results only; a status error shows as
            # missing data, which isAvailable() tells.
            ok = self._reader.isAvailable(self.dxl_id, _STATE_START, _STATE_LEN)
            return (result, 0 if ok or result != 0 else 1)

        self._transact("sync read of present current/position", call)
        get = self._reader.getData

        def signed(v: int, bits: int) -> int:
            return v - (1 << bits) if v >= 1 << (bits - 1) else v

        cur = signed(get(self.dxl_id, ADDR.present_current, 2), 16)
        vel = signed(get(self.dxl_id, ADDR.present_velocity, 4), 32)
        pos = signed(get(self.dxl_id, ADDR.present_position, 4), 32)
        return cur, vel, pos

    def _send_width(self, width_m: float, current_ma: float) -> None:
        if self.failed is not None and (width_m, current_ma) == (self.last_target_m,
                                                                 self.last_current_ma):
            return  # hold() after a bus failure: the servo already keeps this goal by itself
        units = max(1, round(current_ma / CURRENT_MA_PER_UNIT))
        if units != self._goal_current_units:
            self._write("goal current", 2, ADDR.goal_current, units)
            self._goal_current_units = units
        ticks = self.width_to_ticks(width_m)
        self._pos_writer.clearParam()
        self._pos_writer.addParam(self.dxl_id, list(int(ticks).to_bytes(4, "little", signed=True)))
        from dynamixel_sdk import COMM_SUCCESS

        # Sync write has no status reply; failures show on the next read.
        if self._pos_writer.txPacket() != COMM_SUCCESS:
            self.comm_errors += 1
            raise HardwareError(f"{self.where}: could not send the goal position")

    def _read_width(self) -> float:
        return self.ticks_to_width(self._read_state()[2])

    def _read_current_ma(self) -> float:
        return self._read_state()[0] * CURRENT_MA_PER_UNIT

    def _shutdown(self) -> None:
        if self._closed:
            return
        self._closed = True
        _release_port(self.port_name)
