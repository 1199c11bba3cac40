"""The dry arm of ``cabletree run --backend real --dry-run``: the real UR's state, no motion.

A first run on a new set-up watches a tree on real tactile data (grippers and cameras live)
while the arm stands still. :class:`DryArm` connects to the controller through ur_rtde's
receive interface only, so nothing it does can move the arm: it uploads no control script and
has no command channel at all. Everything it reports is the robot's own: the TCP pose, twist
and force it streams (the pose is not advanced by the commands), and its safety state (a
protective or emergency stop still ends the run). Every command the tree gives is checked
against the envelope as on the real arm, then recorded (:attr:`DryArm.commands`), written as
one JSON line to ``sink`` when one is given, and logged on the ``cabletree.dry_run`` logger.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import time
from collections.abc import Callable
from typing import IO, Any

import numpy as np

from cabletree.backends.base import Arm, ArmLimits
from cabletree.backends.real.arm import RECEIVE_VARIABLES, SAFETY_MODES, UNLOCK_HINT, probe_ur
from cabletree.errors import HardwareError, SafetyError
from cabletree.types import Pose

__all__ = ["DryArm"]

LOG = logging.getLogger("cabletree.dry_run")


class DryArm(Arm):
    """A UR arm read through ur_rtde's receive interface; commands recorded, never sent.

    Args:
        host: controller address.
        frequency_hz: RTDE rate; None = the controller's own.
        limits: the safety envelope (applied to the commands before they are recorded).
        now: the backend clock's ``now``.
        connect_timeout_s: bound on each connection step.
        stale_data_s: reads fail when the robot's timestamp does not advance this long.
        sink: a text stream that gets one JSON line per withheld command.

    Attributes:
        commands: the withheld commands, in order: ``{"cmd", "t", ...}`` with ``cmd`` one of
            ``speedL``, ``moveL``, ``servoL``, ``stop``.

    Raises:
        HardwareError: the robot cannot be reached (its host named).
    """

    def __init__(self, host: str, frequency_hz: float | None = None, *,
                 limits: ArmLimits | None = None, now: Callable[[], float] = time.monotonic,
                 connect_timeout_s: float = 5.0, stale_data_s: float = 0.1,
                 sink: IO[str] | None = None):
        super().__init__(limits or ArmLimits(), now)
        self.host = host
        self.stale_data_s = float(stale_data_s)
        self.commands: list[dict[str, Any]] = []
        self._sink = sink
        self._receive = None
        self.version = probe_ur(host, min(connect_timeout_s, 2.0))
        import rtde_receive

        rate = -1.0 if frequency_hz is None else float(frequency_hz)
        try:
            self._receive = rtde_receive.RTDEReceiveInterface(host, rate, RECEIVE_VARIABLES)
        except RuntimeError as exc:
            raise HardwareError(f"UR robot at {host}: ur_rtde could not connect: {exc}") from None
        self._last_stamp = -math.inf
        self._last_stamp_wall = time.monotonic()
        deadline = time.monotonic() + connect_timeout_s
        while self._receive.getTimestamp() <= 0.0:
            if time.monotonic() > deadline:
                self._close()
                raise HardwareError(f"UR robot at {host}: no RTDE data within "
                                    f"{connect_timeout_s:g} s")
            time.sleep(0.005)
        self._check()

    def _check(self) -> None:
        r = self._receive
        if r is None:
            raise HardwareError(f"UR robot at {self.host}: the arm connection is closed")
        if not r.isConnected():
            raise HardwareError(f"UR robot at {self.host}: lost the RTDE connection")
        stamp, wall = r.getTimestamp(), time.monotonic()
        if stamp > self._last_stamp:
            self._last_stamp, self._last_stamp_wall = stamp, wall
        elif wall - self._last_stamp_wall > self.stale_data_s:
            raise HardwareError(f"UR robot at {self.host}: no fresh data for "
                                f"{wall - self._last_stamp_wall:.3f} s")
        if r.isEmergencyStopped():
            raise SafetyError(f"UR robot at {self.host} is emergency-stopped")
        if r.isProtectiveStopped():
            raise SafetyError(f"UR robot at {self.host} is protective-stopped: {UNLOCK_HINT}")
        mode = r.getSafetyMode()
        if mode not in (1, 2):
            raise SafetyError(f"UR robot at {self.host}: safety mode "
                              f"{SAFETY_MODES.get(mode, mode)}")

    def _record(self, cmd: str, **fields: Any) -> None:
        entry = {"cmd": cmd, "t": round(self._now(), 6), **fields}
        self.commands.append(entry)
        LOG.debug("withheld %s", entry)
        if self._sink is not None:
            self._sink.write(json.dumps(entry) + "\n")

    # ------------------------------------------------------------------ hooks

    def _read_tcp_pose(self) -> Pose:
        self._check()
        return Pose.from_array(self._receive.getActualTCPPose())

    def _read_tcp_velocity(self) -> np.ndarray:
        self._check()
        return np.asarray(self._receive.getActualTCPSpeed(), dtype=float)

    def _read_tcp_force(self) -> np.ndarray:
        return np.asarray(self._receive.getActualTCPForce()[:3], dtype=float)

    def _send_tcp_velocity(self, twist: np.ndarray, accel_m_s2: float, duration_s: float) -> None:
        self._check()
        self._record("speedL", twist=[float(v) for v in twist], accel_m_s2=float(accel_m_s2),
                     duration_s=float(duration_s))

    def _send_move(self, pose: Pose, speed_m_s: float, accel_m_s2: float) -> None:
        self._check()
        self._record("moveL", pose=[float(v) for v in pose.to_array()],
                     speed_m_s=float(speed_m_s), accel_m_s2=float(accel_m_s2))

    def servo_to(self, pose: Pose, duration_s: float, lookahead_s: float = 0.1,
                 gain: float = 300.0) -> None:
        """Record a pose set-point (``servoL`` on the real arm), inside the workspace box.

        Raises:
            SafetyError: target outside the box or not finite, or the robot safety-stopped.
        """
        target = pose.to_array()
        if not (np.all(np.isfinite(target)) and self.limits.contains(target[:3])):
            raise SafetyError(f"refused a servoL target {np.round(target, 4).tolist()} outside "
                              f"the workspace box")
        self._check()
        self._record("servoL", pose=[float(v) for v in target], duration_s=float(duration_s),
                     lookahead_s=float(lookahead_s), gain=float(gain))

    def _send_stop(self) -> None:
        if self._receive is not None:
            self._record("stop")

    def _close(self) -> None:
        r, self._receive = self._receive, None
        if r is not None:
            with contextlib.suppress(RuntimeError):
                r.disconnect()
