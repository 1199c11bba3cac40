"""The UR arm on ur_rtde (DESIGN §12), paired with ``backends/pybullet/arm.py``.

Facts this module is built around (measured with ur_rtde 1.6.5 against the emulator in
``tests/peers/rtde_emulator.py``):

- ``speedL`` and ``servoL`` return True even while the robot is protective-stopped, and after
  the connection is lost; receive getters then return stale values without raising. So every
  hook first checks, itself: both interfaces connected, the RTDE timestamp advancing, no
  protective or emergency stop, a normal safety mode, and the control script running.
- The bindings hold the GIL while they block: a constructor waiting on a silent host freezes
  every Python thread, so a worker thread with a deadline cannot bound it. Instead the three
  ports are probed first with plain sockets and short timeouts (dashboard 29999 must greet,
  script port 30003 must accept, RTDE 30004 must answer a protocol-version request); only
  then is ur_rtde constructed, without waiting for the script (``FLAG_NO_WAIT``), and we
  wait for it with our own deadline.
- After a fault no motion command is sent again: the arm object is spent, reconnecting is a
  new :class:`URArm`.
"""

from __future__ import annotations

import contextlib
import math
import socket
import struct
import time
from collections.abc import Callable

import numpy as np

from cabletree.backends.base import Arm, ArmLimits
from cabletree.errors import HardwareError, SafetyError
from cabletree.types import Pose

__all__ = ["RECEIVE_VARIABLES", "URArm", "probe_ur"]

RTDE_PORT, DASHBOARD_PORT, SCRIPT_PORT = 30004, 29999, 30003

RECEIVE_VARIABLES = ["timestamp", "actual_TCP_pose", "actual_TCP_speed", "actual_TCP_force",
                     "robot_mode", "safety_mode", "safety_status_bits", "robot_status_bits",
                     "runtime_state"]
"""The RTDE outputs the receive interface subscribes to (all the checks need, nothing more)."""

SAFETY_MODES = {1: "NORMAL", 2: "REDUCED", 3: "PROTECTIVE_STOP", 4: "RECOVERY",
                5: "SAFEGUARD_STOP", 6: "SYSTEM_EMERGENCY_STOP", 7: "ROBOT_EMERGENCY_STOP",
                8: "VIOLATION", 9: "FAULT", 10: "VALIDATE_JOINT_ID", 11: "UNDEFINED_SAFETY_MODE",
                12: "AUTOMATIC_MODE_SAFEGUARD_STOP", 13: "SYSTEM_THREE_POSITION_ENABLING_STOP"}
_OK_SAFETY_MODES = (1, 2)

ARRIVAL_TOLERANCE_M = 1e-3
"""A finished ``move_to`` farther than this from its target raises (it was stopped short)."""

ARRIVAL_WAIT_S = 0.2
"""How long after the controller reports a ``move_to`` done its streamed pose may take to
show the arrival (the pose and the move's progress come in separate packets; a loaded
machine once read a pose 1.2 mm before the target)."""


def _probe_port(host: str, port: int, what: str, timeout_s: float) -> socket.socket:
    try:
        return socket.create_connection((host, port), timeout=timeout_s)
    except TimeoutError:
        raise HardwareError(f"UR robot at {host}: no answer from the {what} (port {port}) "
                            f"within {timeout_s:g} s; check the address and the network") from None
    except OSError as exc:
        raise HardwareError(f"UR robot at {host}: cannot connect to the {what} (port {port}): "
                            f"{exc.strerror or exc}") from None


def probe_ur(host: str, timeout_s: float = 2.0) -> None:
    """Check that a UR controller answers on its three ports, each within ``timeout_s``.

    Args:
        host: controller address.
        timeout_s: bound per step.

    Raises:
        HardwareError: naming the host and the port that failed.
    """
    with _probe_port(host, DASHBOARD_PORT, "dashboard server", timeout_s) as s:
        try:
            greeting = s.recv(256)
        except TimeoutError:
            greeting = b""
        except OSError:
            greeting = b""
        if not greeting:
            raise HardwareError(f"UR robot at {host}: the dashboard server (port "
                                f"{DASHBOARD_PORT}) accepted but sent no greeting within "
                                f"{timeout_s:g} s")
    _probe_port(host, SCRIPT_PORT, "script interface", timeout_s).close()
    with _probe_port(host, RTDE_PORT, "RTDE interface", timeout_s) as s:
        s.sendall(struct.pack(">HBH", 5, ord("V"), 2))
        try:
            head = s.recv(4)
        except OSError:
            head = b""
        if len(head) < 3 or head[2] != ord("V"):
            raise HardwareError(f"UR robot at {host}: the RTDE interface (port {RTDE_PORT}) did "
                                f"not answer a protocol-version request within {timeout_s:g} s")


class URArm(Arm):
    """A UR arm commanded at its TCP through ur_rtde.

    Args:
        host: controller address.
        frequency_hz: RTDE rate; None = the controller's own (125 Hz CB3, 500 Hz e-series).
        limits: the safety envelope (enforced by :class:`~cabletree.backends.base.Arm`).
        now: the backend clock's ``now``.
        connect_timeout_s: bound on each connection step.
        watchdog_min_hz: below this command rate the control script stops the arm; 0 = off.
            Armed by the first motion command; kept alive by commands, reads and
            :meth:`keepalive`.
        stale_data_s: raise if the robot's timestamp does not advance for this long.

    Raises:
        HardwareError: the robot cannot be reached or its control script does not start.
    """

    def __init__(self, host: str, frequency_hz: float | None = None, *,
                 limits: ArmLimits | None = None, now: Callable[[], float] = time.monotonic,
                 connect_timeout_s: float = 5.0, watchdog_min_hz: float = 10.0,
                 stale_data_s: float = 0.1):
        super().__init__(limits or ArmLimits(), now)
        self.host = host
        self.stale_data_s = stale_data_s
        self.fault: str | None = None
        self._link_ok = True  # False once the link is lost or stale: then send nothing more
        self._closed = False
        self._servoing = False
        self._moving = False
        self._last_stamp = -math.inf
        self._last_stamp_wall = time.monotonic()
        self._control = self._receive = None
        probe_ur(host, min(connect_timeout_s, 2.0))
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
        self.period_s = 1.0 / (frequency_hz or 125.0)
        self.watchdog_min_hz = watchdog_min_hz
        self._watchdog_armed = False
        try:
            self.check()  # e.g. a robot that is protective-stopped already
        except (HardwareError, SafetyError):
            self._disconnect()
            self._control = self._receive = None
            self._closed = True
            raise

    def _arm_watchdog(self) -> None:
        # Armed with the first motion command, not at connect: opening the rest of the robot
        # (grippers, cameras) may take longer than one watchdog period.
        if self._watchdog_armed or self.watchdog_min_hz <= 0:
            return
        # setWatchdog waits for the controller's answer; if the link died a moment ago ur_rtde
        # would wait (holding the GIL) in its reconnect loop, so confirm fresh data first.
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

    def keepalive(self) -> None:
        """Check the robot and kick the watchdog between commands (the backend clock calls
        this while the control loop waits for its next cycle).

        Raises:
            HardwareError, SafetyError: as :meth:`check`, once, when a fault appears.
        """
        if self._watchdog_armed and self.fault is None and not self._closed:
            self.check()

    # ------------------------------------------------------------------ safety checks

    def _raise_fault(self, error: Exception) -> None:
        self.fault = str(error)
        raise error

    def _guard(self, what: str, call: Callable[[], object]) -> object:
        """Run a ur_rtde call; its RuntimeError (a lost link it failed to re-establish) becomes
        a HardwareError naming the host, and the link is not used again."""
        try:
            return call()
        except RuntimeError as exc:
            self._link_ok = False
            self._raise_fault(HardwareError(f"UR robot at {self.host}: {what} failed: {exc}"))
        return None

    def check(self) -> None:
        """The per-cycle checks; kicks the watchdog when all pass.

        Raises:
            HardwareError: connection lost, stale data, or control script not running.
            SafetyError: protective or emergency stop, or a safety mode other than normal.
        """
        if self._closed:
            raise HardwareError(f"UR robot at {self.host}: the arm connection is closed")
        if self.fault is not None:
            raise SafetyError(f"UR robot at {self.host}: refusing to move after a fault: "
                              f"{self.fault}")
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
        if self._receive.isEmergencyStopped():
            self._raise_fault(SafetyError(f"UR robot at {self.host} is emergency-stopped"))
        if self._receive.isProtectiveStopped():
            self._raise_fault(SafetyError(
                f"UR robot at {self.host} is protective-stopped (collision or limit); clear it on "
                f"the pendant and restart"))
        mode = self._receive.getSafetyMode()
        if mode not in _OK_SAFETY_MODES:
            self._raise_fault(SafetyError(f"UR robot at {self.host}: safety mode "
                                          f"{SAFETY_MODES.get(mode, mode)}"))
        if not self._control.isProgramRunning():
            self._raise_fault(HardwareError(
                f"UR robot at {self.host}: the control script stopped (watchdog expired, or "
                f"stopped from the pendant)"))
        if self._watchdog_armed:
            self._guard("kicking the watchdog", lambda: self._control.kickWatchdog())

    # ------------------------------------------------------------------ hooks

    def _read_tcp_pose(self) -> Pose:
        self.check()
        return Pose.from_array(self._receive.getActualTCPPose())

    def _read_tcp_velocity(self) -> np.ndarray:
        self.check()
        return np.asarray(self._receive.getActualTCPSpeed(), dtype=float)

    def _read_tcp_force(self) -> np.ndarray:
        # The controller's estimate of the force at the tool (CB3: from the joint currents,
        # e-series: the wrist sensor). No check() of its own: set_tcp_velocity reads the pose
        # (which checks the robot) in the same cycle.
        return np.asarray(self._receive.getActualTCPForce()[:3], dtype=float)

    def _send_tcp_velocity(self, twist: np.ndarray, accel_m_s2: float, duration_s: float) -> None:
        self.check()
        self._arm_watchdog()
        # The UR keeps a speedL going until the next command; the time argument bounds how long
        # the controller's speedl call lasts, and the watchdog is the backstop if we stall.
        self._guard("speedL", lambda: self._control.speedL(
            [float(v) for v in twist], float(accel_m_s2), float(duration_s)))
        self._servoing = False

    def servo_to(self, pose: Pose, duration_s: float, lookahead_s: float = 0.1,
                 gain: float = 300.0) -> None:
        """Stream a pose set-point (``servoL``), inside the workspace box.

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
        self.check()
        self._arm_watchdog()
        self._guard("servoL", lambda: self._control.servoL(
            [float(v) for v in target], 0.0, 0.0, float(duration_s), float(lookahead_s),
            float(gain)))
        self._servoing = True

    def _send_move(self, pose: Pose, speed_m_s: float, accel_m_s2: float) -> None:
        # moveL runs asynchronously while this loop keeps checking the robot every cycle and
        # kicking the watchdog: a blocking moveL would starve the watchdog (the controller
        # stops the program) and would notice a protective stop only at the end.
        self.check()
        self._arm_watchdog()
        target = pose.to_array()
        self._moving = True
        if not self._guard("moveL", lambda: self._control.moveL([float(v) for v in target],
                                                    float(speed_m_s), float(accel_m_s2), True)):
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
                    self._control.stopL(self.limits.max_linear_accel_m_s2 * 4)
                    raise HardwareError(f"UR robot at {self.host}: moveL did not finish within "
                                        f"{budget:.1f} s")
        finally:
            self._moving = False
        # the pose streams apart from the move's progress: the packet last read may predate
        # the arrival, so the pose gets ARRIVAL_WAIT_S to show it before the move counts short
        deadline = time.monotonic() + ARRIVAL_WAIT_S

        def short() -> bool:
            return float(np.linalg.norm(reached[:3] - target[:3])) > ARRIVAL_TOLERANCE_M

        reached = np.asarray(self._receive.getActualTCPPose())
        while short() and time.monotonic() < deadline:
            time.sleep(self.period_s)
            self.check()
            reached = np.asarray(self._receive.getActualTCPPose())
        if short():
            raise HardwareError(f"UR robot at {self.host}: moveL stopped at "
                                f"{np.round(reached[:3], 4).tolist()}, short of "
                                f"{np.round(target[:3], 4).tolist()}")

    def _send_stop(self) -> None:
        # Stopping is always allowed, also after a safety stop; on a dead or hung link nothing
        # is sent (ur_rtde would wait for an answer that cannot come, holding the GIL).
        if (self._closed or self._control is None or not self._link_ok
                or not self._control.isConnected() or not self._data_fresh()):
            return
        decel = self.limits.max_linear_accel_m_s2 * 4
        try:
            if self._moving:
                self._control.stopL(decel)
            if self._servoing:
                self._control.servoStop(decel)
            self._control.speedStop(decel)
        except RuntimeError:
            self._link_ok = False  # the link died meanwhile: the controller stops by itself
        self._servoing = False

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
        for iface in (self._control, self._receive):
            if iface is not None:
                with contextlib.suppress(RuntimeError):
                    iface.disconnect()

    def _close(self) -> None:
        if self._closed:
            return
        try:
            if self._control is not None and self._link_ok and self._control.isConnected():
                self._send_stop()
                if self._link_ok:
                    with contextlib.suppress(RuntimeError):
                        self._control.stopScript()
        finally:
            self._closed = True
            self._disconnect()
            # Destroy the bindings now, not at interpreter exit (their destructors disconnect
            # again and must not run while the runtime is being torn down).
            self._control = self._receive = None
