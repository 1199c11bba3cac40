"""The UR arm on ur_rtde, paired with ``backends/pybullet/arm.py``.

Facts this module is built around (ur_rtde 1.6.5; the emulator in ``cabletree/hil/ur.py``
behaves as a UR controller does in each of them):

- The controller samples its input registers once per control cycle (8 ms on a CB3, 2 ms on an
  e-series). Every ur_rtde command, the watchdog kick included (a package that writes 0, "no
  command"), goes to the same register: a package sent within one cycle of another replaces it
  before the controller reads it. So nothing is sent beside a motion command: a motion command
  feeds the watchdog by itself, and a kick goes out only after a quiet spell of at least two
  controller cycles.
- ur_rtde's control script runs a speedL in a thread that repeats it until speedStop, another
  motion or the watchdog: the time argument does not end it. A command's duration is kept here
  instead: a supervisor thread sends speedStop when the last velocity command's duration has
  run out without a new one, whatever the caller does meanwhile (reading, sleeping, hung in a
  behaviour). It wakes at the deadline, so the stop reaches the controller within one cycle of
  it.
- The supervisor thread also sends the watchdog kicks, so the controller's watchdog
  (``watchdog_min_hz``) stops the program only when the whole process stalls (frozen, killed,
  holding the interpreter lock): reads and sleeps of the control loop do not feed it, and a
  control loop that stops commanding has its arm stopped by the deadline.
- ``speedL`` and ``servoL`` return True even while the robot is protective-stopped, and after
  the connection is lost; receive getters then return stale values without raising. So every
  hook first checks, itself: both interfaces connected, the RTDE timestamp advancing, no
  protective or emergency stop, a normal safety mode, and the control script running.
- A protective stop also stops the control script. Universal Robots forbid resetting one
  automatically: the run ends, and the operator unlocks the robot with
  ``cabletree hardware unlock --hardware FILE`` once the cause is removed.
- The bindings hold the interpreter lock while they block: a constructor waiting on a silent
  host freezes every Python thread, so a worker thread with a deadline cannot bound it. Instead
  the three ports are probed first with plain sockets and short timeouts (dashboard 29999 must
  greet, script port 30003 must accept, RTDE 30004 must answer a protocol-version request);
  only then is ur_rtde constructed, without waiting for the script (``FLAG_NO_WAIT``), and we
  wait for it with our own deadline. Every ur_rtde call goes through one lock, as the
  supervisor thread and the control loop share the interfaces.
- After a fault no motion command is sent again: the arm object is spent, reconnecting is a
  new :class:`URArm`.
"""

from __future__ import annotations

import contextlib
import math
import socket
import struct
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from cabletree.backends.base import Arm, ArmLimits
from cabletree.errors import HardwareError, SafetyError
from cabletree.types import Pose

__all__ = ["RECEIVE_VARIABLES", "ControllerVersion", "URArm", "probe_ur", "set_speed_slider"]

RTDE_PORT, DASHBOARD_PORT, SCRIPT_PORT = 30004, 29999, 30003

RECEIVE_VARIABLES = ["timestamp", "actual_TCP_pose", "actual_TCP_speed", "actual_TCP_force",
                     "robot_mode", "safety_mode", "safety_status_bits", "robot_status_bits",
                     "runtime_state"]
"""The RTDE outputs the receive interface subscribes to (all the checks need, nothing more)."""

PAYLOAD_VARIABLES = ["payload", "payload_cog"]
"""RTDE outputs that report the payload in force (not on every controller version)."""

SAFETY_MODES = {1: "NORMAL", 2: "REDUCED", 3: "PROTECTIVE_STOP", 4: "RECOVERY",
                5: "SAFEGUARD_STOP", 6: "SYSTEM_EMERGENCY_STOP", 7: "ROBOT_EMERGENCY_STOP",
                8: "VIOLATION", 9: "FAULT", 10: "VALIDATE_JOINT_ID", 11: "UNDEFINED_SAFETY_MODE",
                12: "AUTOMATIC_MODE_SAFEGUARD_STOP", 13: "SYSTEM_THREE_POSITION_ENABLING_STOP"}
_OK_SAFETY_MODES = (1, 2)
ROBOT_MODES = {-1: "NO_CONTROLLER", 0: "DISCONNECTED", 1: "CONFIRM_SAFETY", 2: "BOOTING",
               3: "POWER_OFF", 4: "POWER_ON", 5: "IDLE", 6: "BACKDRIVE", 7: "RUNNING",
               8: "UPDATING_FIRMWARE"}
"""RTDE ``robot_mode`` values by name; 7 (RUNNING) is powered with the brakes released."""
ROBOT_MODE_RUNNING = 7

ARRIVAL_TOLERANCE_M = 1e-3
"""A finished ``move_to`` farther than this from its target raises (it was stopped short)."""

ARRIVAL_WAIT_S = 0.2
"""How long after the controller reports a ``move_to`` done its streamed pose may take to
show the arrival (the pose and the move's progress come in separate packets; a loaded
machine once read a pose 1.2 mm before the target)."""

KICK_AFTER_CYCLES = 2
"""A watchdog kick goes out only after this many controller cycles without a realtime
command (one cycle is the least that cannot overwrite a motion command unread)."""

STOP_DECEL_M_S2 = 10.0
"""Deceleration of every stop (speedStop, servoStop, stopL): the controller's own default."""

STOP_WAIT_S = 1.0
"""Bound on ur_rtde's stop commands. A link that drops as a stop goes out can leave ur_rtde
polling for the controller's acknowledgement for ever (measured against the emulated link
drop: 1 run in 7 hung in ``speedStop``); after this long the link counts as lost, the call is
abandoned to its thread, and the controller's watchdog stops the arm."""

TOOL_TOLERANCE = 1e-6
"""Read-back TCP offset and payload must match the hardware file to this (m, rad, kg)."""

UNLOCK_HINT = ("remove the cause, then unlock it with 'cabletree hardware unlock --hardware "
               "FILE' (a protective stop is never reset automatically)")


@dataclass(frozen=True)
class ControllerVersion:
    """The controller software version the RTDE interface reports.

    Args:
        major: 3 on a CB3, 5 on an e-series.
        minor: minor version.
        bugfix: bug-fix version.
        build: build number.
    """

    major: int
    minor: int
    bugfix: int = 0
    build: int = 0

    @property
    def e_series(self) -> bool:
        """Whether this is an e-series controller (500 Hz, a wrist force/torque sensor)."""
        return self.major >= 5

    @property
    def cycle_hz(self) -> float:
        """The controller's control cycle rate."""
        return 500.0 if self.e_series else 125.0

    def __str__(self) -> str:
        return f"{self.major}.{self.minor}.{self.bugfix}.{self.build}"


def _probe_port(host: str, port: int, what: str, timeout_s: float) -> socket.socket:
    try:
        return socket.create_connection((host, port), timeout=timeout_s)
    except TimeoutError:
        raise HardwareError(f"UR robot at {host}: no answer from the {what} (port {port}) "
                            f"within {timeout_s:g} s; check the address and the network") from None
    except OSError as exc:
        raise HardwareError(f"UR robot at {host}: cannot connect to the {what} (port {port}): "
                            f"{exc.strerror or exc}") from None


def _recv_packet(s: socket.socket) -> tuple[int, bytes]:
    head = b""
    while len(head) < 3:
        chunk = s.recv(3 - len(head))
        if not chunk:
            raise OSError("closed")
        head += chunk
    size, kind = struct.unpack(">HB", head)
    body = b""
    while len(body) < size - 3:
        chunk = s.recv(size - 3 - len(body))
        if not chunk:
            raise OSError("closed")
        body += chunk
    return kind, body


def probe_ur(host: str, timeout_s: float = 2.0) -> ControllerVersion:
    """Check that a UR controller answers on its three ports, each within ``timeout_s``.

    Args:
        host: controller address.
        timeout_s: bound per step.

    Returns:
        The controller's software version.

    Raises:
        HardwareError: naming the host and the port that failed.
    """
    with _probe_port(host, DASHBOARD_PORT, "dashboard server", timeout_s) as s:
        try:
            greeting = s.recv(256)
        except OSError:
            greeting = b""
        if not greeting:
            raise HardwareError(f"UR robot at {host}: the dashboard server (port "
                                f"{DASHBOARD_PORT}) accepted but sent no greeting within "
                                f"{timeout_s:g} s")
    _probe_port(host, SCRIPT_PORT, "script interface", timeout_s).close()
    with _probe_port(host, RTDE_PORT, "RTDE interface", timeout_s) as s:
        try:
            s.sendall(struct.pack(">HBH", 5, ord("V"), 2))
            kind, _ = _recv_packet(s)
            if kind != ord("V"):
                raise OSError("unexpected answer")
            s.sendall(struct.pack(">HB", 3, ord("v")))
            kind, body = _recv_packet(s)
            if kind != ord("v") or len(body) < 16:
                raise OSError("unexpected answer")
        except OSError:
            raise HardwareError(f"UR robot at {host}: the RTDE interface (port {RTDE_PORT}) did "
                                f"not answer a version request within {timeout_s:g} s") from None
    return ControllerVersion(*struct.unpack(">IIII", body[:16]))


def set_speed_slider(host: str, fraction: float, timeout_s: float = 2.0) -> float:
    """Set the robot's speed slider (ur_rtde's ``RTDEIOInterface.setSpeedSlider``) and read
    it back from the controller's ``target_speed_fraction``.

    The slider scales every motion the controller executes, whoever commands it: a first run
    on a new set-up goes at a fraction of the speeds the tree asks for.

    Args:
        host: controller address.
        fraction: 0 < fraction <= 1.
        timeout_s: bound on the controller showing the new value.

    Returns:
        The fraction the controller reports.

    Raises:
        ValueError: ``fraction`` outside (0, 1].
        HardwareError: unreachable, or the controller does not take the value.
    """
    if not (math.isfinite(fraction) and 0.0 < fraction <= 1.0):
        raise ValueError(f"the speed slider takes a fraction in (0, 1], got {fraction}")
    import rtde_io
    import rtde_receive

    probe_ur(host, min(timeout_s, 2.0))
    try:
        io = rtde_io.RTDEIOInterface(host)
    except RuntimeError as exc:
        raise HardwareError(f"UR robot at {host}: RTDE IO interface: {exc}") from None
    try:
        if not io.setSpeedSlider(float(fraction)):
            raise HardwareError(f"UR robot at {host}: the controller refused the speed slider "
                                f"{fraction:g}")
    finally:
        with contextlib.suppress(RuntimeError):
            io.disconnect()
    try:
        r = rtde_receive.RTDEReceiveInterface(host, -1.0, ["timestamp", "target_speed_fraction"])
    except RuntimeError as exc:
        raise HardwareError(f"UR robot at {host}: RTDE receive interface: {exc}") from None
    try:
        deadline = time.monotonic() + timeout_s
        while True:
            got = float(r.getTargetSpeedFraction())
            if abs(got - fraction) < 1e-3:
                return got
            if time.monotonic() > deadline:
                raise HardwareError(f"UR robot at {host}: the speed slider reads {got:g}, not "
                                    f"the {fraction:g} it was set to")
            time.sleep(0.01)
    finally:
        with contextlib.suppress(RuntimeError):
            r.disconnect()


class URArm(Arm):
    """A UR arm commanded at its TCP through ur_rtde.

    Args:
        host: controller address.
        frequency_hz: RTDE rate; None = the controller's own (125 Hz CB3, 500 Hz e-series).
        limits: the safety envelope (enforced by :class:`~cabletree.backends.base.Arm`).
        now: the backend clock's ``now``.
        connect_timeout_s: bound on each connection step.
        watchdog_min_hz: the controller stops the control script when no package arrives for
            ``1 / watchdog_min_hz`` seconds. Armed at connect.
        stale_data_s: raise if the robot's timestamp does not advance for this long.
        unsafe_no_watchdog: allow ``watchdog_min_hz`` 0 (no watchdog at all).
        tcp_offset: the tool centre point in the flange frame ``[x, y, z, rx, ry, rz]``, set at
            connect and read back; None leaves the controller's.
        payload_kg: the tool's mass, set at connect (with ``payload_cog_m``) and read back
            where the controller reports it; None leaves the controller's.
        payload_cog_m: the tool's centre of gravity in the flange frame.

    Raises:
        SafetyError: ``watchdog_min_hz`` is 0 without ``unsafe_no_watchdog``, or negative.
        HardwareError: the robot cannot be reached, its control script does not start, or it
            does not take the tool settings.
    """

    def __init__(self, host: str, frequency_hz: float | None = None, *,
                 limits: ArmLimits | None = None, now: Callable[[], float] = time.monotonic,
                 connect_timeout_s: float = 5.0, watchdog_min_hz: float = 10.0,
                 stale_data_s: float = 0.1, unsafe_no_watchdog: bool = False,
                 tcp_offset: Sequence[float] | None = None, payload_kg: float | None = None,
                 payload_cog_m: Sequence[float] | None = None):
        super().__init__(limits or ArmLimits(), now)
        if not (math.isfinite(watchdog_min_hz) and watchdog_min_hz >= 0):
            raise SafetyError(f"UR robot at {host}: watchdog_min_hz must be a number >= 0, got "
                              f"{watchdog_min_hz}")
        if watchdog_min_hz == 0 and not unsafe_no_watchdog:
            raise SafetyError(f"UR robot at {host}: refusing to run without the controller's "
                              f"watchdog (watchdog_min_hz 0); a stalled program would leave the "
                              f"arm moving. Set unsafe_no_watchdog: true to accept that")
        self.host = host
        self.stale_data_s = stale_data_s
        self.watchdog_min_hz = float(watchdog_min_hz)
        self.fault: str | None = None
        self._pending: Exception | None = None  # a fault the supervisor found, raised next
        self.expired_commands = 0
        """Velocity commands whose duration ran out without a successor (each ended by a
        speedStop from the supervisor thread)."""
        self.watchdog_kicks = 0
        self.tcp_offset_readback: tuple[float, ...] | None = None
        self.payload_readback: tuple[float, tuple[float, ...]] | None = None
        self._link_ok = True  # False once the link is lost or stale: then send nothing more
        self._wedged = False  # a stop never returned: its thread keeps the control interface
        self._closed = False
        self._servoing = False
        self._moving = False
        self._speed_until: float | None = None  # monotonic end of the running velocity command
        self._last_realtime = -math.inf  # monotonic time of the last realtime package
        self._watchdog_armed = False
        self._last_stamp = -math.inf
        self._last_stamp_wall = time.monotonic()
        self._control = self._receive = None
        self._io = threading.RLock()
        self._wake = threading.Event()
        self._halt = threading.Event()
        self._supervisor: threading.Thread | None = None
        self.version = probe_ur(host, min(connect_timeout_s, 2.0))
        import rtde_control
        import rtde_receive

        rate = -1.0 if frequency_hz is None else float(frequency_hz)
        flags = (rtde_control.RTDEControlInterface.FLAG_UPLOAD_SCRIPT
                 | rtde_control.RTDEControlInterface.FLAG_NO_WAIT)
        try:
            self._control = rtde_control.RTDEControlInterface(host, rate, flags)
            self._receive = rtde_receive.RTDEReceiveInterface(host, rate, RECEIVE_VARIABLES)
        except RuntimeError as exc:
            self._disconnect()
            raise HardwareError(f"UR robot at {host}: ur_rtde could not connect: {exc}") from None
        deadline = time.monotonic() + connect_timeout_s
        while not self._control.isProgramRunning():
            if time.monotonic() > deadline:
                self._disconnect()
                raise HardwareError(f"UR robot at {host}: the uploaded control script did not "
                                    f"start within {connect_timeout_s:g} s (robot in local "
                                    f"mode, stopped, or not powered?)")
            time.sleep(0.01)
        self._last_stamp_wall = time.monotonic()
        self.cycle_s = 1.0 / self.version.cycle_hz
        """The controller's control cycle."""
        self.period_s = 1.0 / (frequency_hz or self.version.cycle_hz)
        self._kick_after_s = KICK_AFTER_CYCLES * self.cycle_s
        if self.watchdog_min_hz > 0:
            self._kick_after_s = max(self._kick_after_s, 0.25 / self.watchdog_min_hz)
        try:
            self.check()  # e.g. a robot that is protective-stopped already
            self._set_tool(tcp_offset, payload_kg, payload_cog_m)
        except (HardwareError, SafetyError):
            self._disconnect()
            self._control = self._receive = None
            self._closed = True
            raise
        self._supervisor = threading.Thread(target=self._supervise, daemon=True,
                                            name=f"URArm supervisor ({host})")
        self._supervisor.start()
        try:
            self._arm_watchdog()
        except (HardwareError, SafetyError):
            self._close()
            raise

    # ------------------------------------------------------------------ set-up

    def _set_tool(self, tcp_offset: Sequence[float] | None, payload_kg: float | None,
                  payload_cog_m: Sequence[float] | None) -> None:
        """Set the TCP offset and the payload, and read them back."""
        if tcp_offset is not None:
            offset = [float(v) for v in tcp_offset]
            if not self._guard("setTcp", lambda: self._control.setTcp(offset)):
                raise HardwareError(f"UR robot at {self.host}: the controller refused the TCP "
                                    f"offset {offset}")
            back = tuple(float(v) for v in self._guard(
                "reading the TCP offset", lambda: self._control.getTCPOffset()))
            self.tcp_offset_readback = back
            if not np.allclose(back, offset, atol=TOOL_TOLERANCE, rtol=0.0):
                raise HardwareError(f"UR robot at {self.host}: the controller reports the TCP "
                                    f"offset {list(back)}, not the {offset} it was given")
        if payload_kg is not None:
            cog = [float(v) for v in (payload_cog_m or (0.0, 0.0, 0.0))]
            if not self._guard("setPayload",
                               lambda: self._control.setPayload(float(payload_kg), cog)):
                raise HardwareError(f"UR robot at {self.host}: the controller refused the "
                                    f"payload {payload_kg} kg at {cog}")
            self.payload_readback = self._read_payload()
            if self.payload_readback is not None:
                mass, back_cog = self.payload_readback
                if (abs(mass - payload_kg) > TOOL_TOLERANCE
                        or not np.allclose(back_cog, cog, atol=TOOL_TOLERANCE, rtol=0.0)):
                    raise HardwareError(f"UR robot at {self.host}: the controller reports a "
                                        f"payload of {mass} kg at {list(back_cog)}, not the "
                                        f"{payload_kg} kg at {cog} it was given")

    def teach_mode(self) -> None:
        """Freedrive (ur_rtde ``teachMode``): the operator moves the arm by hand; nothing is
        commanded until :meth:`end_teach_mode`.

        Raises:
            HardwareError, SafetyError: as :meth:`check`, or the controller refused.
        """
        with self._io:
            self.check()
            if self._speed_until is not None:
                self._stop_speed()
            if not self._guard("teachMode", lambda: self._control.teachMode()):
                raise HardwareError(f"UR robot at {self.host}: the controller refused freedrive")

    def end_teach_mode(self) -> None:
        """Leave freedrive (ur_rtde ``endTeachMode``); the arm holds where it was left."""
        with self._io:
            if self._closed or self._control is None or not self._link_ok:
                return
            self._guard("endTeachMode", lambda: self._control.endTeachMode())

    def read_tool(self) -> tuple[tuple[float, ...], tuple[float, tuple[float, ...]] | None]:
        """The TCP offset and the payload the controller has in force, read without setting
        them (``cabletree hardware check`` compares them with the hardware file).

        Returns:
            ``(tcp_offset, payload)``: the offset ``[x, y, z, rx, ry, rz]`` in the flange
            frame, and ``(mass_kg, cog_m)`` or None where the controller does not report it.

        Raises:
            HardwareError: the controller does not answer.
        """
        with self._io:
            self.check()
            offset = tuple(float(v) for v in self._guard(
                "reading the TCP offset", lambda: self._control.getTCPOffset()))
        return offset, self._read_payload()

    def _read_payload(self) -> tuple[float, tuple[float, ...]] | None:
        """The payload in force, from a short-lived receive interface; None where the
        controller has no payload outputs."""
        import rtde_receive

        deadline = time.monotonic() + 1.0
        try:
            r = rtde_receive.RTDEReceiveInterface(self.host, -1.0,
                                                  ["timestamp", *PAYLOAD_VARIABLES])
        except RuntimeError:
            return None
        try:
            # the outputs arrive with the first data package after the set-up
            while r.getTimestamp() <= 0.0 and time.monotonic() < deadline:
                time.sleep(0.005)
            time.sleep(2 * self.cycle_s)
            return float(r.getPayload()), tuple(float(v) for v in r.getPayloadCog())
        finally:
            with contextlib.suppress(RuntimeError):
                r.disconnect()

    def _zero_force_sensor(self) -> None:
        # A CB3 estimates the tool force from the joint currents and has no sensor to zero.
        with self._io:
            self.check()
            if self.version.e_series:
                self._guard("zeroing the force sensor", lambda: self._control.zeroFtSensor())

    def _arm_watchdog(self) -> None:
        # Armed at connect: the supervisor thread keeps it fed from then on.
        if self._watchdog_armed or self.watchdog_min_hz <= 0:
            return
        # setWatchdog waits for the controller's answer; if the link died a moment ago ur_rtde
        # would wait (holding the interpreter lock) in its reconnect loop, so confirm fresh
        # data first.
        if not self._data_fresh():
            self._raise_fault(HardwareError(f"UR robot at {self.host}: no fresh data before "
                                            f"arming the watchdog (link lost or controller "
                                            f"hung)"))
        ok = self._guard("setting the watchdog",
                         lambda: self._control.setWatchdog(float(self.watchdog_min_hz)))
        if not ok:
            self.check()
            self._raise_fault(HardwareError(f"UR robot at {self.host}: setting the watchdog "
                                            f"failed"))
        self._watchdog_armed = True
        self._last_realtime = time.monotonic()
        self._wake.set()

    def keepalive(self) -> None:
        """Check the robot between commands (the backend clock calls this while the control
        loop waits for its next cycle), so a fault shows while the loop sleeps.

        Raises:
            HardwareError, SafetyError: as :meth:`check`, once, when a fault appears.
        """
        if self.fault is None and not self._closed:
            self.check()

    # ------------------------------------------------------------------ supervisor

    def _supervise(self) -> None:
        """End expired velocity commands and kick the watchdog when the link is quiet."""
        while not self._halt.is_set():
            with self._io:
                if self._closed or self.fault is not None:
                    return
                now = time.monotonic()
                due = now + 0.05
                if self._speed_until is not None:
                    if now >= self._speed_until:
                        self._expire()
                    else:
                        due = min(due, self._speed_until)
                if self._watchdog_armed and self.fault is None:
                    kick_at = self._last_realtime + self._kick_after_s
                    if now >= kick_at:
                        self._kick()
                        kick_at = time.monotonic() + self._kick_after_s
                    due = min(due, kick_at)
            self._wake.wait(max(0.0, due - time.monotonic()))
            self._wake.clear()

    def _expire(self) -> None:
        self._speed_until = None
        self.expired_commands += 1
        try:
            self._send_stop()
        except Exception as exc:  # the thread must not die silently: the next call raises
            self._supervisor_fault(f"stopping an expired velocity command failed: {exc}")

    def _kick(self) -> None:
        try:
            if not self._receive.isConnected():
                self._link_ok = False
                self._supervisor_fault("lost the RTDE connection")
                return
            self._control.kickWatchdog()
            self.watchdog_kicks += 1
            self._last_realtime = time.monotonic()
        except RuntimeError as exc:
            self._link_ok = False
            self._supervisor_fault(f"kicking the watchdog failed: {exc}")

    def _supervisor_fault(self, what: str) -> None:
        error = HardwareError(f"UR robot at {self.host}: {what}")
        self.fault, self._pending = str(error), error

    # ------------------------------------------------------------------ safety checks

    def _raise_fault(self, error: Exception) -> None:
        self.fault = str(error)
        raise error

    def _guard(self, what: str, call: Callable[[], object]) -> object:
        """Run a ur_rtde call; its RuntimeError (a lost link it failed to re-establish) becomes
        a HardwareError naming the host, and the link is not used again."""
        try:
            with self._io:
                return call()
        except RuntimeError as exc:
            self._link_ok = False
            self._raise_fault(HardwareError(f"UR robot at {self.host}: {what} failed: {exc}"))
        return None

    def check(self) -> None:
        """The per-cycle checks.

        Raises:
            HardwareError: connection lost, stale data, or control script not running.
            SafetyError: protective or emergency stop, or a safety mode other than normal.
        """
        if self._closed:
            raise HardwareError(f"UR robot at {self.host}: the arm connection is closed")
        if self._pending is not None:
            error, self._pending = self._pending, None
            raise error
        if self.fault is not None:
            raise SafetyError(f"UR robot at {self.host}: refusing to move after a fault: "
                              f"{self.fault}")
        with self._io:
            self._check()

    def _check(self) -> None:
        # No locals bound to the ur_rtde objects here: a raised fault's traceback would keep
        # them alive past close(), and their destructor (which disconnects again, and can
        # block for seconds on a dead link) would then run at some random garbage collection.
        # The receive interface first: it does not reconnect by itself, so it reports a lost
        # link reliably, while the control interface may be reconnecting in its own thread.
        if not (self._receive.isConnected() and self._control.isConnected()):
            self._link_ok = False
            self._raise_fault(HardwareError(f"UR robot at {self.host}: lost the RTDE "
                                            f"connection"))
        stamp = self._receive.getTimestamp()
        wall = time.monotonic()
        if stamp > self._last_stamp:
            self._last_stamp, self._last_stamp_wall = stamp, wall
        elif wall - self._last_stamp_wall > self.stale_data_s:
            self._link_ok = False
            self._raise_fault(HardwareError(
                f"UR robot at {self.host}: no fresh data for {wall - self._last_stamp_wall:.3f} "
                f"s (controller timestamp stuck at {stamp:.3f} s)"))
        self._check_safety()
        if not self._control.isProgramRunning():
            # A safety stop also stops the script, and the two interfaces receive their data
            # apart: give the safety data a few cycles to tell the cause.
            deadline = time.monotonic() + 4 * self.cycle_s
            while time.monotonic() < deadline:
                self._check_safety()
                time.sleep(self.cycle_s / 4)
            self._raise_fault(HardwareError(
                f"UR robot at {self.host}: the control script stopped (watchdog expired, or "
                f"stopped from the pendant)"))

    def _check_safety(self) -> None:
        if self._receive.isEmergencyStopped():
            self._raise_fault(SafetyError(f"UR robot at {self.host} is emergency-stopped"))
        if self._receive.isProtectiveStopped():
            self._raise_fault(SafetyError(
                f"UR robot at {self.host} is protective-stopped (collision or limit): "
                f"{UNLOCK_HINT}"))
        mode = self._receive.getSafetyMode()
        if mode not in _OK_SAFETY_MODES:
            self._raise_fault(SafetyError(f"UR robot at {self.host}: safety mode "
                                          f"{SAFETY_MODES.get(mode, mode)}"))

    # ------------------------------------------------------------------ hooks

    def _read_tcp_pose(self) -> Pose:
        with self._io:
            self.check()
            return Pose.from_array(self._receive.getActualTCPPose())

    def _read_tcp_velocity(self) -> np.ndarray:
        with self._io:
            self.check()
            return np.asarray(self._receive.getActualTCPSpeed(), dtype=float)

    def _read_tcp_force(self) -> np.ndarray:
        # The controller's estimate of the force at the tool (CB3: from the joint currents,
        # e-series: the wrist sensor). No check() of its own: set_tcp_velocity reads the pose
        # (which checks the robot) in the same cycle.
        with self._io:
            return np.asarray(self._receive.getActualTCPForce()[:3], dtype=float)

    def _send_tcp_velocity(self, twist: np.ndarray, accel_m_s2: float, duration_s: float) -> None:
        with self._io:
            self.check()
            if self._servoing:
                self._guard("servoStop", lambda: self._control.servoStop(
                    STOP_DECEL_M_S2))
                self._servoing = False
            # The script repeats the speedL until told otherwise; the supervisor thread ends it
            # when duration_s runs out without a new command.
            self._guard("speedL", lambda: self._control.speedL(
                [float(v) for v in twist], float(accel_m_s2), float(duration_s)))
            sent = time.monotonic()
            self._last_realtime = sent
            self._speed_until = sent + float(duration_s)
        self._wake.set()

    def servo_to(self, pose: Pose, duration_s: float, lookahead_s: float = 0.1,
                 gain: float = 300.0) -> None:
        """Stream a pose set-point (``servoL``), inside the workspace box.

        The controller holds the last set-point when no new one comes: the arm comes to rest
        there.

        Args:
            pose: target pose; must lie in the workspace box.
            duration_s: time the controller takes to reach it (one control period).
            lookahead_s: servoL look-ahead time, 0.03-0.2 s.
            gain: servoL proportional gain, 100-2000.

        Raises:
            SafetyError: target outside the box or not finite, or a fault.
        """
        target = pose.to_array()
        if not (np.all(np.isfinite(target)) and self.limits.contains(target[:3])):
            raise SafetyError(f"refused a servoL target {np.round(target, 4).tolist()} outside "
                              f"the workspace box")
        with self._io:
            self.check()
            if self._speed_until is not None:
                self._stop_speed()
            self._guard("servoL", lambda: self._control.servoL(
                [float(v) for v in target], 0.0, 0.0, float(duration_s), float(lookahead_s),
                float(gain)))
            self._last_realtime = time.monotonic()
            self._servoing = True
        self._wake.set()

    def _stop_speed(self) -> None:
        self._speed_until = None
        self._guard("speedStop", lambda: self._control.speedStop(
            STOP_DECEL_M_S2))

    def _send_move(self, pose: Pose, speed_m_s: float, accel_m_s2: float) -> None:
        # moveL runs asynchronously while this loop keeps checking the robot every cycle (the
        # supervisor thread feeds the watchdog meanwhile): a blocking moveL would hold the
        # interpreter lock and notice a protective stop only at the end.
        target = pose.to_array()
        with self._io:
            self.check()
            # a running speedL or servoL would go on beside the move: end it first
            if self._speed_until is not None:
                self._stop_speed()
            if self._servoing:
                self._guard("servoStop", lambda: self._control.servoStop(
                    STOP_DECEL_M_S2))
                self._servoing = False
            self._moving = True
            ok = self._guard("moveL", lambda: self._control.moveL(
                [float(v) for v in target], float(speed_m_s), float(accel_m_s2), True))
            if not ok:
                self._moving = False
                self.check()
                raise HardwareError(f"UR robot at {self.host}: moveL to "
                                    f"{np.round(target[:3], 4).tolist()} was refused")
            start = self._receive.getActualTCPPose()
        dist = float(np.linalg.norm(target[:3] - np.asarray(start[:3])))
        budget = 2.0 * (dist / speed_m_s + speed_m_s / accel_m_s2) + 5.0
        t0 = time.monotonic()
        try:
            while True:
                time.sleep(self.period_s)
                self.check()
                running = self._guard("reading the moveL progress", lambda: self.
                                      _control.getAsyncOperationProgressEx()
                                      .isAsyncOperationRunning())
                elapsed = time.monotonic() - t0
                if not running and elapsed > 2 * self.period_s:
                    break
                if elapsed > budget:
                    self._guard("stopL", lambda: self._control.stopL(
                        STOP_DECEL_M_S2))
                    raise HardwareError(f"UR robot at {self.host}: moveL did not finish within "
                                        f"{budget:.1f} s")
        finally:
            self._moving = False
        # the pose streams apart from the move's progress: the packet last read may predate
        # the arrival, so the pose gets ARRIVAL_WAIT_S to show it before the move counts short
        deadline = time.monotonic() + ARRIVAL_WAIT_S

        def short() -> bool:
            return float(np.linalg.norm(reached[:3] - target[:3])) > ARRIVAL_TOLERANCE_M

        reached = np.asarray(self._read_tcp_pose().to_array())
        while short() and time.monotonic() < deadline:
            time.sleep(self.period_s)
            reached = np.asarray(self._read_tcp_pose().to_array())
        if short():
            raise HardwareError(f"UR robot at {self.host}: moveL stopped at "
                                f"{np.round(reached[:3], 4).tolist()}, short of "
                                f"{np.round(target[:3], 4).tolist()}")

    def _send_stop(self) -> None:
        # Stopping is always allowed, also after a safety stop; on a dead or hung link, or with
        # the control script stopped (a protective stop, the watchdog), nothing is sent: ur_rtde
        # would wait for an answer that cannot come, holding the interpreter lock, and the
        # controller has stopped the arm itself.
        with self._io:
            self._speed_until = None
            if (self._closed or self._control is None or not self._link_ok
                    or not self._control.isConnected() or not self._alive()
                    or not self._control.isProgramRunning()):
                self._servoing = False
                return
            control, moving, servoing = self._control, self._moving, self._servoing
            self._servoing = False

            def stop() -> None:
                if moving:
                    control.stopL(STOP_DECEL_M_S2)
                if servoing:
                    control.servoStop(STOP_DECEL_M_S2)
                control.speedStop(STOP_DECEL_M_S2)

            try:
                if not _returns_within(stop, STOP_WAIT_S, f"URArm stop ({self.host})"):
                    self._link_ok = False
                    self._wedged = True
                    self._supervisor_fault(f"the controller did not acknowledge a stop within "
                                           f"{STOP_WAIT_S:g} s (lost link); its watchdog stops "
                                           f"the arm")
            except RuntimeError:
                self._link_ok = False  # the link died meanwhile: the controller stops by itself

    def _alive(self) -> bool:
        """Whether the controller's timestamp advanced within the last three cycles (no
        wait then), or does within ``stale_data_s``."""
        r = self._receive
        if r is None or not r.isConnected():
            return False
        stamp, now = r.getTimestamp(), time.monotonic()
        if stamp > self._last_stamp:
            self._last_stamp, self._last_stamp_wall = stamp, now
        if now - self._last_stamp_wall <= 3 * self.cycle_s:
            return True
        return self._data_fresh()

    def _data_fresh(self) -> bool:
        """Wait (at most ``stale_data_s``) for a new controller timestamp: a hung controller
        would never answer the stop commands ur_rtde waits on."""
        r = self._receive
        if r is None or not r.isConnected():
            return False
        first = r.getTimestamp()
        deadline = time.monotonic() + self.stale_data_s
        while time.monotonic() < deadline:
            if r.getTimestamp() != first:
                return True
            time.sleep(0.001)
        self._link_ok = False
        return False

    def _disconnect(self) -> None:
        # a wedged control interface is left to the thread stuck in it (disconnecting it, or
        # its destructor, would wait on that call)
        for iface in (None if self._wedged else self._control, self._receive):
            if iface is not None:
                with contextlib.suppress(RuntimeError):
                    iface.disconnect()

    def _close(self) -> None:
        if self._closed:
            return
        self._halt.set()
        self._wake.set()
        if (self._supervisor is not None and self._supervisor is not threading.current_thread()):
            self._supervisor.join(timeout=2.0)
        with self._io:
            try:
                if self._control is not None and self._link_ok and self._control.isConnected():
                    self._send_stop()
                    if self._link_ok:
                        with contextlib.suppress(RuntimeError):
                            self._control.stopScript()
            finally:
                self._closed = True
                self._disconnect()
                # Destroy the bindings now, not at interpreter exit (their destructors
                # disconnect again and must not run while the runtime is being torn down).
                self._control = self._receive = None


def _returns_within(call: Callable[[], object], timeout_s: float, name: str) -> bool:
    """Run ``call`` in a daemon thread; whether it returned within ``timeout_s``. Its exception
    is raised here; a call that has not returned is left running (it holds what it uses)."""
    done = threading.Event()
    errors: list[BaseException] = []

    def run() -> None:
        try:
            call()
        except BaseException as exc:  # handed to the caller
            errors.append(exc)
        finally:
            done.set()

    threading.Thread(target=run, name=name, daemon=True).start()
    if not done.wait(timeout_s):
        return False
    if errors:
        raise errors[0]
    return True
