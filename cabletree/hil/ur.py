"""A Universal Robots controller emulator: the real ur_rtde client drives it on loopback.

It is the arm of ``cabletree hil`` (there its TCP is the simulator's) and the controller the
real backend's tests run against.

It speaks the three protocols ``ur_rtde`` uses when it connects:

- **Dashboard server** (port 29999): line based; a welcome line, then one answer per request
  (``PolyscopeVersion``, ``is in remote control``, ``running``, ``stop``, ``robotmode``, ...).
- **Secondary/script port** (port 30003): receives the URScript control program the client
  uploads; once it has arrived the "program" runs.
- **RTDE** (port 30004): big-endian packets ``uint16 size | uint8 type | payload``; protocol
  version, controller version, output/input recipe setup, start/pause and data packages.

The running "program" behaves like ur_rtde's control script on a real controller. Once per
control cycle (125 Hz on a CB3, 500 Hz on an e-series; ``--cycle-hz``) it samples the input
registers, whatever arrived since: a package overwritten by a later one before that cycle is
never seen (``packages_received`` against ``packages_sampled``). It reads the command from
``input_int_register_0`` (arguments in ``input_double_register_*``), answers through
``output_int_register_0`` (1 = ready for a command, 2 = done with it) and moves a simulated TCP:
speedL ramps the TCP twist toward the target at the given acceleration and keeps that speed
until speedStop, another motion or the watchdog (the script's speed thread repeats it: its time
argument does not end it), servoL tracks a target pose, moveL moves in a straight line at the
given speed and reports "done" when there. ur_rtde's watchdog kick is a package that writes 0
(no command) to the same register as the motion commands. ``rtde_set_watchdog`` is honoured:
without a fresh package within the period the program is stopped and the arm halts. A tool
force above the protective-stop limit (150 N) protective-stops the arm; a protective stop also
stops the program, and the dashboard unlocks it only 5 s after it occurred.

Fault switches come over a small JSON-lines control socket (its port is printed on stdout as
``READY <port>``): ``protective_stop``, ``emergency_stop``, ``safety_mode`` (report
another safety mode, e.g. 5 = safeguard stop), ``clear``, ``freeze`` (the controller
hangs: data keeps streaming but its timestamp and state stop, commands are ignored), ``drop``
(a pulled cable: every connection closed, new ones refused for ``hold_s``), ``obstruct``
(an obstacle: every moveL ends ``short_m`` before its target, as reported done; ``clear``
removes it), ``die`` (exit at once), ``state`` (JSON snapshot incl. a log of motion commands).
Set-up switches on the same socket: ``robot_mode`` (e.g. 3 = powered off, 5 = idle with the
brakes on: an uploaded script does not start), ``remote_control`` (an e-series in local
control: the dashboard says so and uploaded scripts are ignored), ``set_tool`` (a TCP offset
or payload set on the pendant), ``hand_guide`` (the operator pushes the TCP to a pose; the arm
gives way only in freedrive, ``teachMode``).

The speed slider (RTDE inputs ``speed_slider_mask`` and ``speed_slider_fraction``, what
ur_rtde's ``RTDEIOInterface.setSpeedSlider`` writes) scales the time of every motion and is
reported as ``target_speed_fraction`` and ``speed_scaling``. In freedrive the program does not
move the arm.

Run as ``python -m cabletree.hil.ur --host 127.0.0.X``. It listens on loopback only, and exits by
itself after ``--lifetime-s`` seconds or when its parent process disappears.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import socket
import struct
import sys
import threading
import time
from collections.abc import Callable

RTDE_PORT, DASHBOARD_PORT, SCRIPT_PORT = 30004, 29999, 30003

# RTDE packet types (ASCII letters).
REQUEST_PROTOCOL_VERSION = ord("V")
GET_URCONTROL_VERSION = ord("v")
TEXT_MESSAGE = ord("M")
DATA_PACKAGE = ord("U")
SETUP_OUTPUTS = ord("O")
SETUP_INPUTS = ord("I")
START = ord("S")
PAUSE = ord("P")

# ur_rtde control-script command ids and answers.
CMD_NONE, CMD_MOVEL, CMD_SPEEDL, CMD_SPEED_STOP, CMD_SERVO_STOP = 0, 3, 10, 15, 16
CMD_SERVOL, CMD_PROTECTIVE_STOP, CMD_STOPL, CMD_SET_WATCHDOG = 24, 31, 33, 35
CMD_WATCHDOG, CMD_STOP_SCRIPT = 99, 255
CMD_ZERO_FT, CMD_SET_PAYLOAD, CMD_SET_TCP, CMD_GET_TCP_OFFSET = 8, 17, 29, 40
CMD_TEACH_MODE, CMD_END_TEACH_MODE = 18, 19
REALTIME_CMDS = {6, 9, 10, 11, 24, 25, 26, 27, 38, 58, 66, 67, 68, 69, 70, 71, 99}
READY, DONE = 1, 2
WATCHDOG_SLACK_S = 0.15
"""Extra time the emulated watchdog allows: this Python process may be descheduled on a busy
machine, which a real controller is not."""

# Safety status bits and modes as the UR controller reports them.
BIT_NORMAL, BIT_PROTECTIVE, BIT_EMERGENCY = 0, 2, 7
SAFETY_NORMAL, SAFETY_PROTECTIVE, SAFETY_ROBOT_EMERGENCY = 1, 3, 7
ROBOT_MODE_RUNNING = 7
ROBOT_MODES = {-1: "NO_CONTROLLER", 0: "DISCONNECTED", 1: "CONFIRM_SAFETY", 2: "BOOTING",
               3: "POWER_OFF", 4: "POWER_ON", 5: "IDLE", 6: "BACKDRIVE", 7: "RUNNING",
               8: "UPDATING_FIRMWARE"}
"""Robot modes as RTDE reports them (``robot_mode``) and the dashboard names them."""

_FMT = {"DOUBLE": "d", "UINT64": "Q", "UINT32": "I", "INT32": "i", "UINT8": "B", "BOOL": "?",
        "VECTOR3D": "3d", "VECTOR6D": "6d", "VECTOR6INT32": "6i", "VECTOR6UINT32": "6I"}


def _output_type(name: str) -> str:
    """The RTDE type of an output variable, or NOT_FOUND."""
    vec6 = {"target_q", "target_qd", "target_qdd", "target_current", "target_moment", "actual_q",
            "actual_qd", "actual_current", "joint_control_output", "actual_TCP_pose",
            "actual_TCP_speed", "actual_TCP_force", "target_TCP_pose", "target_TCP_speed",
            "joint_temperatures", "actual_joint_voltage", "payload_inertia", "ft_raw_wrench",
            "actual_current_window", "actual_current_as_torque", "target_current_window",
            "joint_position_deviation_ratio_vec"}
    vec3 = {"actual_tool_accelerometer", "elbow_position", "elbow_velocity", "payload_cog"}
    doubles = {"timestamp", "actual_execution_time", "speed_scaling", "target_speed_fraction",
               "actual_momentum", "actual_main_voltage", "actual_robot_voltage",
               "actual_robot_current", "standard_analog_input0", "standard_analog_input1",
               "standard_analog_output0", "standard_analog_output1", "io_current",
               "tool_analog_input0", "tool_analog_input1", "tool_output_current",
               "tool_temperature", "tcp_force_scalar", "payload", "speed_scaling_combined",
               "joint_position_deviation_ratio", "collision_detection_ratio"}
    uint32 = {"robot_status_bits", "safety_status_bits", "runtime_state", "analog_io_types",
              "tool_mode", "tool_analog_input_types", "output_bit_registers0_to_31",
              "output_bit_registers32_to_63", "input_bit_registers0_to_31",
              "input_bit_registers32_to_63", "euromap67_input_bits",
              "euromap67_output_bits", "script_control_line"}
    int32 = {"robot_mode", "safety_mode", "safety_status", "tool_output_voltage"}
    if name in vec6:
        return "VECTOR6D"
    if name in vec3:
        return "VECTOR3D"
    if name in doubles or name.startswith(("output_double_register_", "input_double_register_")):
        return "DOUBLE"
    if name in uint32:
        return "UINT32"
    if name in int32 or name.startswith(("output_int_register_", "input_int_register_")):
        return "INT32"
    if name in {"actual_digital_input_bits", "actual_digital_output_bits"}:
        return "UINT64"
    if name == "joint_mode":
        return "VECTOR6INT32"
    if name.startswith(("output_bit_register_", "input_bit_register_")):
        return "BOOL"
    return "NOT_FOUND"


def _input_type(name: str) -> str:
    """The RTDE type of an input variable, or NOT_FOUND."""
    if name.startswith("input_int_register_"):
        return "INT32"
    if name.startswith("input_double_register_"):
        return "DOUBLE"
    if name.startswith("input_bit_register_"):
        return "BOOL"
    if name in {"speed_slider_mask", "input_bit_registers0_to_31", "input_bit_registers32_to_63"}:
        return "UINT32"
    if name in {"speed_slider_fraction", "standard_analog_output_0", "standard_analog_output_1"}:
        return "DOUBLE"
    if name in {"standard_digital_output_mask", "standard_digital_output",
                "configurable_digital_output_mask", "configurable_digital_output",
                "tool_digital_output_mask", "tool_digital_output", "standard_analog_output_mask",
                "standard_analog_output_type"}:
        return "UINT8"
    if name == "external_force_torque":
        return "VECTOR6D"
    return "NOT_FOUND"


class Robot:
    """The emulated controller's state and the control script's behaviour (one lock)."""

    def __init__(self, pose: list[float], major: int, minor: int,
                 cycle_hz: float | None = None):
        self.lock = threading.RLock()
        self.cycle_hz = float(cycle_hz or (500.0 if major >= 5 else 125.0))
        """Control cycles per second: 125 on a CB3, 500 on an e-series."""
        self.packages_received = 0  # input packages from clients
        self.packages_sampled = 0  # of those, the ones a control cycle read
        self._sampled_package = 0
        self.force_limit_n = 150.0  # a UR's default protective-stop force
        self.unlock_delay_s = 5.0  # the dashboard refuses to unlock earlier after a stop
        self.protective_since = 0.0
        self.tcp_offset = [0.0] * 6
        self.payload: tuple[float, list[float]] = (0.0, [0.0, 0.0, 0.0])
        self.force_zero = [0.0] * 6  # the force reading zeroFtSensor subtracts
        self.t0 = time.monotonic()
        self.sim_time = 0.0
        self.major, self.minor = major, minor
        self.pose = list(pose)
        self.twist = [0.0] * 6
        self.force = [0.0] * 6  # what a test says the environment pushes on the tool with
        self.mode = "idle"  # idle | speed | servo | move | brake
        self.speed_target = [0.0] * 6
        self.accel = 0.5
        self.servo_target = list(pose)
        self.move_target = list(pose)
        self.move_speed = 0.1
        self.move_async = False
        self.obstruct_m = 0.0  # moveL ends this far before its target (an obstacle)
        self.async_op_id = self.async_count = 0
        self.program_running = False
        self.executing = False
        self.inputs: dict[str, float | int] = {}
        self.outputs: dict[str, float | int] = {"output_int_register_0": 0}
        self.protective = False
        self.emergency = False
        self.frozen = False
        self.safety_mode_override: int | None = None
        self.robot_mode = ROBOT_MODE_RUNNING  # powered, brakes released
        self.remote_control = True  # e-series: the pendant's remote/local switch
        self.teach = False  # freedrive: the operator moves the arm by hand
        self._slider = 1.0  # the speed slider's last value set over RTDE
        self.watchdog_period_s = 0.0
        self.last_input_time = time.monotonic()
        self.log: list[dict] = []  # motion commands received, in order
        self.events: list[str] = []

    # -------------------------------------------------------------- reported state

    def safety_bits(self) -> int:
        if self.emergency:
            return (1 << BIT_EMERGENCY) | (1 << 6)
        if self.protective:
            return 1 << BIT_PROTECTIVE
        return 1 << BIT_NORMAL

    def value(self, name: str):
        if name == "timestamp":
            return self.sim_time
        if name in ("actual_TCP_pose", "target_TCP_pose"):
            return tuple(self.pose)
        if name in ("actual_TCP_speed", "target_TCP_speed"):
            return tuple(self.twist)
        if name == "actual_TCP_force":
            return tuple(f - z for f, z in zip(self.force, self.force_zero, strict=True))
        if name == "payload":
            return self.payload[0]
        if name == "payload_cog":
            return tuple(self.payload[1])
        if name == "robot_mode":
            return self.robot_mode
        if name == "safety_mode":
            if self.safety_mode_override is not None:
                return self.safety_mode_override
            if self.emergency:
                return SAFETY_ROBOT_EMERGENCY
            return SAFETY_PROTECTIVE if self.protective else SAFETY_NORMAL
        if name == "safety_status_bits":
            return self.safety_bits()
        if name == "robot_status_bits":
            # bit 0 power on, bit 1 program running
            return 1 | (2 if self.program_running and not self.protective else 0)
        if name == "runtime_state":
            return 2 if self.program_running else 1  # 2 = PLAYING, 1 = STOPPED
        if name == "speed_scaling" or name == "target_speed_fraction":
            return self.speed_fraction()
        if name in self.outputs:
            return self.outputs[name]
        if name in self.inputs:
            return self.inputs[name]
        kind = _output_type(name)
        return {"VECTOR6D": (0.0,) * 6, "VECTOR3D": (0.0,) * 3, "VECTOR6INT32": (0,) * 6,
                "DOUBLE": 0.0, "BOOL": False}.get(kind, 0)

    # -------------------------------------------------------------- program

    def speed_fraction(self) -> float:
        """The speed slider (RTDE ``speed_slider_fraction``, applied while
        ``speed_slider_mask`` is 1), clipped to 0..1 as the controller clips it."""
        if int(self.inputs.get("speed_slider_mask", 0)) != 1:
            return self._slider
        self._slider = min(1.0, max(0.0, float(self.inputs.get("speed_slider_fraction", 1.0))))
        return self._slider

    def accepts_program(self) -> bool:
        """Whether an uploaded script starts: the arm powered with its brakes released, and
        on an e-series in remote control (in local control it ignores external scripts)."""
        return self.robot_mode == ROBOT_MODE_RUNNING and (self.major < 5 or self.remote_control)

    def start_program(self) -> None:
        with self.lock:
            self.program_running = True
            self.executing = False
            self.mode = "idle"
            self.outputs["output_int_register_0"] = READY
            self.watchdog_period_s = 0.0
            self.events.append("program started")

    def stop_program(self, why: str) -> None:
        with self.lock:
            if self.program_running:
                self.events.append(f"program stopped: {why}")
            self.program_running = False
            if self.mode == "move" and self.move_async:
                self._async_progress(running=False)
            self.mode = "brake"
            self.accel = max(self.accel, 2.0)
            self.outputs["output_int_register_0"] = 0

    def d(self, i: int) -> float:
        return float(self.inputs.get(f"input_double_register_{i}", 0.0))

    def on_inputs(self, values: dict[str, float | int]) -> None:
        """A data package from a client: the registers take its values. The "script" reads
        them only at its next control cycle (:meth:`control_cycle`), as a UR controller does:
        a package overwritten by a later one before that cycle is never seen."""
        with self.lock:
            self.inputs.update(values)
            self.packages_received += 1
            if "input_int_register_0" in values:
                self.last_input_time = time.monotonic()

    def control_cycle(self) -> None:
        """One cycle of the control script: sample the input registers once and react."""
        with self.lock:
            fresh = self.packages_received != self._sampled_package
            if fresh:
                self.packages_sampled += 1
                self._sampled_package = self.packages_received
            if not self.program_running or self.frozen:
                return
            cmd = int(self.inputs.get("input_int_register_0", 0))
            if cmd == CMD_NONE:
                if fresh:
                    self.log.append({"cmd": "none", "time": self.sim_time})
                self.executing = False
                self.outputs["output_int_register_0"] = READY
                return
            if cmd in REALTIME_CMDS:
                self._process(cmd, log=fresh)
                self.outputs["output_int_register_0"] = READY
                return
            if not self.executing:
                self.executing = True
                self._process(cmd, log=True)

    def _process(self, cmd: int, log: bool) -> None:
        """Execute ``cmd`` from the registers; ``log`` records it (a realtime command is
        executed every cycle but logged once per package that carried it)."""
        safe = not (self.protective or self.emergency)
        if cmd == CMD_SPEEDL:
            xd = [self.d(i) for i in range(6)]
            if log:
                self.log.append({"cmd": "speedL", "xd": xd, "a": self.d(6), "t": self.d(7),
                                 "protective": self.protective, "time": self.sim_time})
            if safe:
                self.mode, self.speed_target, self.accel = "speed", xd, max(self.d(6), 1e-3)
        elif cmd == CMD_SERVOL:
            target = [self.d(i) for i in range(6)]
            if log:
                self.log.append({"cmd": "servoL", "pose": target, "protective": self.protective})
            if safe:
                self.mode, self.servo_target = "servo", target
        elif cmd == CMD_MOVEL:
            target = [self.d(i) for i in range(6)]
            self.log.append({"cmd": "moveL", "pose": target, "v": self.d(6), "a": self.d(7),
                             "async": int(self.inputs.get("input_int_register_1", 0)),
                             "protective": self.protective})
            if safe:
                self.mode, self.move_target = "move", target
                self.move_speed = max(self.d(6), 1e-4)
                self.move_async = bool(self.inputs.get("input_int_register_1", 0))
                if self.move_async:
                    self._async_progress(running=True)
                    self.outputs["output_int_register_0"] = DONE
        elif cmd in (CMD_SPEED_STOP, CMD_SERVO_STOP, CMD_STOPL):
            self.log.append({"cmd": {15: "speedStop", 16: "servoStop", 33: "stopL"}[cmd],
                             "time": self.sim_time})
            self.mode, self.accel = "brake", max(self.d(0), 0.5)
            self.outputs["output_int_register_0"] = DONE
        elif cmd == CMD_SET_TCP:
            self.tcp_offset = [self.d(i) for i in range(6)]
            self.log.append({"cmd": "setTcp", "offset": self.tcp_offset})
            self.outputs["output_int_register_0"] = DONE
        elif cmd == CMD_SET_PAYLOAD:
            self.payload = (self.d(0), [self.d(1), self.d(2), self.d(3)])
            self.log.append({"cmd": "setPayload", "mass": self.d(0), "cog": self.payload[1]})
            self.outputs["output_int_register_0"] = DONE
        elif cmd == CMD_GET_TCP_OFFSET:
            for i, v in enumerate(self.tcp_offset):
                self.outputs[f"output_double_register_{i}"] = v
            self.outputs["output_int_register_0"] = DONE
        elif cmd == CMD_ZERO_FT:
            self.force_zero = list(self.force)
            self.log.append({"cmd": "zeroFtSensor"})
            self.outputs["output_int_register_0"] = DONE
        elif cmd == CMD_SET_WATCHDOG:
            freq = self.d(0)
            self.watchdog_period_s = 1.0 / freq if freq > 0 else 0.0
            self.log.append({"cmd": "setWatchdog", "min_frequency": freq})
            self.outputs["output_int_register_0"] = DONE
        elif cmd == CMD_WATCHDOG:
            if log:  # the register write itself kicks the watchdog
                self.log.append({"cmd": "kickWatchdog", "time": self.sim_time})
        elif cmd == CMD_PROTECTIVE_STOP:
            self.trigger_protective_stop()
            self.outputs["output_int_register_0"] = DONE
        elif cmd in (CMD_TEACH_MODE, CMD_END_TEACH_MODE):
            self.teach = cmd == CMD_TEACH_MODE
            self.log.append({"cmd": "teachMode" if self.teach else "endTeachMode"})
            if self.teach:
                self.mode, self.twist = "idle", [0.0] * 6
            self.outputs["output_int_register_0"] = DONE
        elif cmd == CMD_STOP_SCRIPT:
            self.log.append({"cmd": "stopScript"})
            self.stop_program("stopScript")
        else:
            self.log.append({"cmd": f"other:{cmd}"})
            self.outputs["output_int_register_0"] = DONE

    def _async_progress(self, running: bool) -> None:
        # ur_rtde's progress register: op id in bits 24-30, write count in 16-23, bit 15 =
        # an async operation is running, bits 0-14 = its progress.
        if running:
            self.async_op_id = (self.async_op_id + 1) % 128
        self.async_count = (self.async_count + 1) % 128
        value = (self.async_op_id << 24) | (self.async_count << 16) | (0x8000 if running else 0)
        self.outputs["output_int_register_2"] = value

    def trigger_protective_stop(self, why: str = "protective stop") -> None:
        with self.lock:
            if not self.protective:
                self.protective_since = time.monotonic()
            self.protective = True
            self.stop_program(why)
            self.twist = [0.0] * 6
            if self.mode == "move" and self.move_async:
                self._async_progress(running=False)
            self.mode = "idle"
            self.events.append(why)

    # -------------------------------------------------------------- physics

    def step(self, dt: float) -> None:
        with self.lock:
            if self.frozen:
                return
            self.sim_time += dt
            if (self.program_running and self.watchdog_period_s > 0
                    and time.monotonic() - self.last_input_time
                    > self.watchdog_period_s + WATCHDOG_SLACK_S):
                self.stop_program("watchdog")
            if (not self.protective and self.force_limit_n > 0
                    and math.sqrt(sum(f * f for f in self.force[:3])) > self.force_limit_n):
                self.trigger_protective_stop("protective stop: tool force over the limit")
            # the speed slider scales the time of every motion, as the controller's does
            dt = dt * self.speed_fraction()
            if self.protective or self.emergency or self.teach:
                self.twist = [0.0] * 6
            elif self.mode == "speed":
                self._ramp(self.speed_target, self.accel, dt)
            elif self.mode == "brake":
                self._ramp([0.0] * 6, self.accel, dt)
                if not any(self.twist):
                    self.mode = "idle"
            elif self.mode == "servo":
                self.twist = [(g - p) / max(dt, 1e-6) * 0.2 for g, p in
                              zip(self.servo_target, self.pose, strict=True)]
            elif self.mode == "move" and dt > 0:
                self._move_step(dt)
            elif self.mode == "idle":
                self.twist = [0.0] * 6
            self.advance(dt)

    def _move_step(self, dt: float) -> None:
        err = [g - p for g, p in zip(self.move_target, self.pose, strict=True)]
        dist = math.sqrt(sum(e * e for e in err[:3]) + sum(e * e for e in err[3:]) * 0.01)
        blocked = (self.obstruct_m > 0
                   and math.sqrt(sum(e * e for e in err[:3])) <= self.obstruct_m)
        if dist <= self.move_speed * dt or blocked:
            # the last step lands on the target (an obstacle: stays where it is)
            self.twist = [0.0] * 6 if blocked else [e / dt for e in err]
            self.mode = "idle"
            if self.move_async:
                self._async_progress(running=False)
            elif self.executing:
                self.outputs["output_int_register_0"] = DONE
            return
        self.twist = [e / dist * self.move_speed for e in err]

    def advance(self, dt: float) -> None:
        """Move the TCP by the present twist for ``dt`` (a kinematic arm; the hardware-in-the-
        loop world drives its simulated arm here instead)."""
        self.pose = [p + v * dt for p, v in zip(self.pose, self.twist, strict=True)]

    def _ramp(self, target: list[float], accel: float, dt: float) -> None:
        dv = [t - v for t, v in zip(target, self.twist, strict=True)]
        n = math.sqrt(sum(x * x for x in dv[:3]))
        lim = accel * dt
        scale = 1.0 if n <= lim else lim / n
        self.twist = [v + x * scale for v, x in zip(self.twist, dv, strict=True)]

    def snapshot(self) -> dict:
        with self.lock:
            return {"pose": self.pose, "twist": self.twist, "mode": self.mode,
                    "program_running": self.program_running, "protective": self.protective,
                    "emergency": self.emergency, "time": self.sim_time, "log": list(self.log),
                    "events": list(self.events), "watchdog_period_s": self.watchdog_period_s,
                    "cycle_hz": self.cycle_hz, "packages_received": self.packages_received,
                    "packages_sampled": self.packages_sampled,
                    "speed_slider": self.speed_fraction(), "teach": self.teach,
                    "robot_mode": self.robot_mode, "remote_control": self.remote_control,
                    "tcp_offset": list(self.tcp_offset), "payload": self.payload[0]}


# ---------------------------------------------------------------------------- servers


def _recv_exact(conn: socket.socket, n: int) -> bytes:
    buf = b""
    while len(buf) < n:
        chunk = conn.recv(n - len(buf))
        if not chunk:
            raise ConnectionError("peer closed")
        buf += chunk
    return buf


class Emulator:
    """The listeners, one thread per client connection, the physics loop and the control port."""

    def __init__(self, host: str, robot: Robot, lifetime_s: float, verbose: bool):
        self.host, self.robot, self.verbose = host, robot, verbose
        self.deadline = time.monotonic() + lifetime_s
        self.stop = threading.Event()
        self.clients: list[socket.socket] = []
        self.clients_lock = threading.Lock()
        self.parent = os.getppid()
        self.extra_ops: dict[str, Callable[[dict], dict]] = {}
        """Further control-port requests, by op name (the hardware-in-the-loop world's)."""

    def say(self, msg: str) -> None:
        if self.verbose:
            print(f"[rtde-emu] {msg}", file=sys.stderr, flush=True)

    def listen(self, port: int) -> socket.socket:
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind((self.host, port))
        s.listen(8)
        s.settimeout(0.2)
        return s

    def serve(self, listener: socket.socket, handler, track: bool = True) -> None:
        while not self.stop.is_set():
            try:
                conn, _ = listener.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            if track:  # UR-port clients are dropped by a pulled cable; the control port is not
                with self.clients_lock:
                    self.clients.append(conn)
            threading.Thread(target=self._guard, args=(handler, conn), daemon=True).start()

    def _guard(self, handler, conn: socket.socket) -> None:
        try:
            handler(conn)
        except (OSError, ConnectionError, struct.error) as exc:
            self.say(f"{handler.__name__}: {exc}")
        finally:
            with self.clients_lock:
                if conn in self.clients:
                    self.clients.remove(conn)
            with contextlib.suppress(OSError):
                conn.close()

    def drop_clients(self) -> None:
        with self.clients_lock:
            for c in self.clients:
                with contextlib.suppress(OSError):
                    c.shutdown(socket.SHUT_RDWR)
                c.close()
            self.clients.clear()

    # -------------------------------------------------------------- dashboard

    def dashboard(self, conn: socket.socket) -> None:
        conn.sendall(b"Connected: Universal Robots Dashboard Server\n")
        buf = b""
        while not self.stop.is_set():
            chunk = conn.recv(1024)
            if not chunk:
                return
            buf += chunk
            while b"\n" in buf:
                line, buf = buf.split(b"\n", 1)
                req = line.decode(errors="replace").strip()
                conn.sendall((self.dashboard_answer(req) + "\n").encode())

    def dashboard_answer(self, req: str) -> str:
        r = self.robot
        self.say(f"dashboard: {req!r}")
        low = req.lower()
        if low == "polyscopeversion":
            return f"URSoftware {r.major}.{r.minor}.0.10000 (Jan 01 2024)"
        if low == "is in remote control":
            return "true" if r.remote_control else "false"
        if low == "running":
            return f"Program running: {'true' if r.program_running else 'false'}"
        if low == "stop":
            r.stop_program("dashboard stop")
            return "Stopped"
        if low == "robotmode":
            return "Robotmode: " + ROBOT_MODES.get(r.robot_mode, str(r.robot_mode))
        if low == "safetystatus":
            return "Safetystatus: " + ("PROTECTIVE_STOP" if r.protective else "NORMAL")
        if low == "safetymode":
            return "Safetymode: " + ("PROTECTIVE_STOP" if r.protective else "NORMAL")
        if low == "programstate":
            return ("PLAYING" if r.program_running else "STOPPED") + " rtde_control"
        if low == "unlock protective stop":
            with r.lock:
                if not r.protective:
                    return "Cannot unlock protective stop, robot is not protective stopped"
                if time.monotonic() - r.protective_since < r.unlock_delay_s:
                    return ("Cannot unlock protective stop until 5s after occurrence. Always "
                            "inspect cause of protective stop before unlocking")
                r.protective = False
                r.events.append("protective stop unlocked")
            return "Protective stop releasing"
        if low == "close safety popup":
            return "closing safety popup"
        if low == "get serial number":
            return "20185500001"
        if low == "get robot model":
            return "UR5"
        if low == "quit":
            return "Disconnected"
        return f"could not understand: '{req}'"

    # -------------------------------------------------------------- script upload

    def script(self, conn: socket.socket) -> None:
        conn.settimeout(0.05)
        buf = b""
        while not self.stop.is_set():
            try:
                chunk = conn.recv(65536)
            except TimeoutError:
                # A pause after data: the upload is complete, run it.
                if buf:
                    text = buf.decode(errors="replace")
                    self.say(f"script received: {len(text)} chars")
                    if "def " in text and self.robot.accepts_program():
                        self.robot.start_program()
                    buf = b""
                continue
            if not chunk:
                return
            buf += chunk

    # -------------------------------------------------------------- RTDE

    def rtde(self, conn: socket.socket) -> None:
        outputs: list[tuple[str, str]] = []
        out_freq = 125.0
        inputs: dict[int, list[tuple[str, str]]] = {}
        streamer: threading.Thread | None = None
        streaming = threading.Event()
        send_lock = threading.Lock()

        def send(kind: int, payload: bytes) -> None:
            with send_lock:
                conn.sendall(struct.pack(">HB", 3 + len(payload), kind) + payload)

        def stream() -> None:
            period = 1.0 / out_freq
            fmt = ">B" + "".join(_FMT[t] for _, t in outputs)
            nxt = time.monotonic()
            while streaming.is_set() and not self.stop.is_set():
                nxt += period
                with self.robot.lock:
                    vals: list = []
                    for name, _ in outputs:
                        v = self.robot.value(name)
                        vals.extend(v if isinstance(v, tuple) else (v,))
                try:
                    send(DATA_PACKAGE, struct.pack(fmt, 1, *vals))
                except OSError:
                    return
                time.sleep(max(0.0, nxt - time.monotonic()))

        while not self.stop.is_set():
            size, kind = struct.unpack(">HB", _recv_exact(conn, 3))
            payload = _recv_exact(conn, size - 3)
            if kind == REQUEST_PROTOCOL_VERSION:
                (version,) = struct.unpack(">H", payload[:2])
                self.say(f"rtde: protocol version {version}")
                send(REQUEST_PROTOCOL_VERSION, struct.pack(">B", 1 if version in (1, 2) else 0))
            elif kind == GET_URCONTROL_VERSION:
                send(GET_URCONTROL_VERSION,
                     struct.pack(">IIII", self.robot.major, self.robot.minor, 0, 10000))
            elif kind == SETUP_OUTPUTS:
                (out_freq,) = struct.unpack(">d", payload[:8])
                names = [n for n in payload[8:].decode().split(",") if n]
                outputs = [(n, _output_type(n)) for n in names]
                self.say(f"rtde: outputs @ {out_freq} Hz: {names}")
                types = ",".join(t for _, t in outputs)
                ok = all(t != "NOT_FOUND" for _, t in outputs)
                send(SETUP_OUTPUTS, struct.pack(">B", 1 if ok else 0) + types.encode())
            elif kind == SETUP_INPUTS:
                names = [n for n in payload.decode().split(",") if n]
                rid = len(inputs) + 1
                recipe = [(n, _input_type(n)) for n in names]
                inputs[rid] = recipe
                self.say(f"rtde: input recipe {rid}: {names}")
                types = ",".join(t for _, t in recipe)
                ok = all(t != "NOT_FOUND" for _, t in recipe)
                send(SETUP_INPUTS, struct.pack(">B", rid if ok else 0) + types.encode())
            elif kind == START:
                send(START, b"\x01")
                if outputs and streamer is None:
                    streaming.set()
                    streamer = threading.Thread(target=stream, daemon=True)
                    streamer.start()
            elif kind == PAUSE:
                streaming.clear()
                streamer = None
                send(PAUSE, b"\x01")
            elif kind == DATA_PACKAGE:
                rid = payload[0]
                recipe = inputs.get(rid)
                if recipe is None:
                    self.say(f"rtde: data for unknown recipe {rid}")
                    continue
                fmt = ">" + "".join(_FMT[t] for _, t in recipe)
                vals = struct.unpack(fmt, payload[1:1 + struct.calcsize(fmt)])
                self.robot.on_inputs({n: v for (n, _), v in zip(recipe, vals, strict=True)})
            elif kind == TEXT_MESSAGE:
                pass
            else:
                self.say(f"rtde: unknown packet type {kind}")
        streaming.clear()

    # -------------------------------------------------------------- control port

    def control(self, conn: socket.socket) -> None:
        f = conn.makefile("rwb")
        for raw in f:
            req = json.loads(raw)
            op = req.get("op")
            r = self.robot
            answer: dict = {"ok": True}
            if op == "state":
                answer = r.snapshot()
            elif op == "protective_stop":
                r.trigger_protective_stop()
            elif op == "emergency_stop":
                with r.lock:
                    r.emergency, r.twist, r.mode = True, [0.0] * 6, "idle"
            elif op == "clear":
                with r.lock:
                    r.protective = r.emergency = r.frozen = False
                    r.obstruct_m = 0.0
                    r.safety_mode_override = None
            elif op == "safety_mode":
                with r.lock:
                    r.safety_mode_override = int(req["mode"])
            elif op == "set_unlock_delay":
                with r.lock:
                    r.unlock_delay_s = float(req["seconds"])
            elif op == "set_force_limit":
                with r.lock:
                    r.force_limit_n = float(req["newtons"])
            elif op == "freeze":
                with r.lock:
                    r.frozen = True
            elif op == "obstruct":
                with r.lock:
                    r.obstruct_m = float(req["short_m"])
            elif op == "drop":
                self.pull_cable(float(req.get("hold_s", 2.0)))
            elif op == "set_pose":
                with r.lock:
                    r.pose = list(req["pose"])
            elif op == "hand_guide":
                with r.lock:  # the operator pushes the arm: only in freedrive does it give way
                    answer = {"ok": r.teach}
                    if r.teach:
                        r.pose = [float(v) for v in req["pose"]]
            elif op == "robot_mode":
                with r.lock:
                    r.robot_mode = int(req["mode"])
            elif op == "remote_control":
                with r.lock:
                    r.remote_control = bool(req["on"])
            elif op == "set_tool":
                with r.lock:  # as if set on the pendant
                    if "tcp_offset" in req:
                        r.tcp_offset = [float(v) for v in req["tcp_offset"]]
                    if "payload_kg" in req:
                        r.payload = (float(req["payload_kg"]), list(r.payload[1]))
            elif op == "set_force":
                with r.lock:
                    r.force = [float(v) for v in req["force"]]
            elif op == "die":
                f.write(b'{"ok": true}\n')
                f.flush()
                os._exit(0)
            elif op in self.extra_ops:
                answer = self.extra_ops[op](req)
            else:
                answer = {"ok": False, "error": f"unknown op {op!r}"}
            f.write((json.dumps(answer) + "\n").encode())
            f.flush()

    def open_ur_ports(self) -> None:
        """Listen on the three UR ports."""
        self.ur_listeners = [self.listen(DASHBOARD_PORT), self.listen(SCRIPT_PORT),
                             self.listen(RTDE_PORT)]
        for s, h in zip(self.ur_listeners, (self.dashboard, self.script, self.rtde),
                        strict=True):
            threading.Thread(target=self.serve, args=(s, h), daemon=True).start()

    def pull_cable(self, hold_s: float) -> None:
        """Like a network cable pulled for ``hold_s``: connections die, new ones are refused."""
        for s in self.ur_listeners:
            s.close()
        self.drop_clients()
        self.robot.events.append(f"cable pulled for {hold_s:g} s")
        timer = threading.Timer(hold_s, self.open_ur_ports)
        timer.daemon = True
        timer.start()

    def start(self) -> int:
        """Listen on the UR ports and on a control port; returns the control port."""
        self.open_ur_ports()
        ctl = self.listen(0)
        threading.Thread(target=self.serve, args=(ctl, self.control, False), daemon=True).start()
        return int(ctl.getsockname()[1])

    def run(self) -> None:
        """Serve until the lifetime ends or the parent process is gone, then exit."""
        print(f"READY {self.start()}", flush=True)
        dt = 1.0 / self.robot.cycle_hz
        nxt = time.monotonic()
        while time.monotonic() < self.deadline:
            if os.getppid() != self.parent:
                break  # orphaned: the test process is gone
            nxt += dt
            self.robot.control_cycle()
            self.robot.step(dt)
            time.sleep(max(0.0, nxt - time.monotonic()))
            if nxt < time.monotonic() - 0.1:
                nxt = time.monotonic()
        self.stop.set()
        os._exit(0)


def ports_free(host: str) -> bool:
    """Whether the three UR ports can be bound on ``host`` (tests skip when not)."""
    socks = []
    try:
        for port in (DASHBOARD_PORT, SCRIPT_PORT, RTDE_PORT):
            s = socket.socket()
            socks.append(s)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind((host, port))
        return True
    except OSError:
        return False
    finally:
        for s in socks:
            s.close()


class EmulatorProcess:
    """Start the emulator in a child process and talk to its control port (for tests).

    Args:
        host: loopback address to listen on (127.0.0.0/8).
        lifetime_s: the child exits by itself after this long.
        verbose: log protocol traffic to the child's stderr.
    """

    def __init__(self, host: str = "127.0.0.1", lifetime_s: float = 120.0, verbose: bool = False,
                 major: int = 3, cycle_hz: float | None = None):
        import subprocess

        self.host = host
        cmd = [sys.executable, "-m", "cabletree.hil.ur", "--host", host,
               "--lifetime-s", str(lifetime_s), "--major", str(major)]
        cmd += (["--cycle-hz", str(cycle_hz)] if cycle_hz else []) + (["-v"] if verbose else [])
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=None if verbose
                                     else subprocess.DEVNULL, text=True)
        line = self.proc.stdout.readline() if self.proc.stdout else ""
        if not line.startswith("READY"):
            self.proc.kill()
            raise RuntimeError(f"RTDE emulator on {host} did not start: {line!r}")
        self.control_port = int(line.split()[1])
        self._sock = socket.create_connection((host, self.control_port), timeout=5.0)
        self._file = self._sock.makefile("rwb")

    def request(self, op: str, **kw) -> dict:
        """Send one control request (``state``, ``protective_stop``, ``drop``, ...)."""
        self._file.write((json.dumps({"op": op, **kw}) + "\n").encode())
        self._file.flush()
        line = self._file.readline()
        return json.loads(line) if line else {}

    def state(self) -> dict:
        """The emulated robot's state snapshot."""
        return self.request("state")

    def kill(self) -> None:
        """End the child process (idempotent)."""
        with contextlib.suppress(OSError):
            self._sock.close()
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(timeout=5.0)


def main(argv: list[str] | None = None) -> None:
    """Command line: ``--host 127.0.0.X [--lifetime-s S] [--pose x y z rx ry rz] [-v]``."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--lifetime-s", type=float, default=120.0)
    p.add_argument("--pose", type=float, nargs=6, default=[0.3, 0.0, 0.4, 0.0, math.pi, 0.0])
    p.add_argument("--major", type=int, default=3, help="controller major version (3 = CB3)")
    p.add_argument("--minor", type=int, default=15)
    p.add_argument("--cycle-hz", type=float, default=None,
                   help="control cycles per second (default: 125 for a CB3, 500 for major >= 5)")
    p.add_argument("-v", "--verbose", action="store_true")
    args = p.parse_args(argv)
    if not args.host.startswith("127."):
        p.error("the emulator listens on loopback (127.0.0.0/8) only")
    robot = Robot(args.pose, args.major, args.minor, args.cycle_hz)
    Emulator(args.host, robot, args.lifetime_s, args.verbose).run()


if __name__ == "__main__":
    main()
