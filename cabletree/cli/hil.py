"""``cabletree hil``: a task tree on the real backend, driving a simulated robot end to end.

The command starts the hardware-in-the-loop world (:mod:`cabletree.hil.world`) in a process
of its own: a UR controller on a loopback address, a Dynamixel bus on a pseudo-terminal and
two MJPEG cameras, all in front of one PyBullet scene running on the wall clock. It then runs
the tree exactly as ``cabletree run --backend real`` does, with the hardware file the world
wrote, through ur_rtde, dynamixel-sdk and OpenCV. The summary is ``run``'s, plus ``backend:
"real"`` and ``hil``: what the devices counted, the real-time factor, the faults injected, and
the simulator's truth (the followed fraction and the plug's state come from it, as in the sim).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import select
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from cabletree.errors import ConfigError, HardwareError

__all__ = ["add_parser"]

WORLD_START_TIMEOUT_S = 120.0
"""Bound on building the scene and recording the tactile calibrations."""
STATUS_PERIOD_S = 0.25
"""How often the run asks the world whether it keeps up with the wall clock."""


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register ``hil``."""
    from cabletree.cli.run import add_jack_arguments, add_run_arguments

    p = subparsers.add_parser(
        "hil", help="run a task tree on the real backend against a simulated robot",
        description="Start emulated devices (a UR controller, a Dynamixel bus, two GelSight "
        "cameras) in front of one simulated world running in real time, and run the tree "
        "through the real backend and its client libraries. Exit as 'run' does; 2 also when "
        "the machine cannot keep the world in real time.")
    add_run_arguments(p)
    bench = p.add_argument_group("the emulated bench")
    bench.add_argument("--cycle-hz", type=float, default=125.0, choices=(125.0, 500.0),
                       help="UR controller cycle: 125 (CB3) or 500 (e-series); default 125")
    bench.add_argument("--servo-baudrate", type=int, default=1_000_000, metavar="BAUD",
                       help="Dynamixel bus rate (default 1000000)")
    bench.add_argument("--servo-latency-ms", type=float, default=1.0, metavar="MS",
                       help="USB serial adapter latency timer (default 1)")
    bench.add_argument("--camera-latency", type=float, default=0.03, metavar="S",
                       help="tactile cameras' capture latency (default 0.03)")
    bench.add_argument("--fault", action="append", default=[], metavar="KIND[:PART]@S",
                       help="inject a fault S seconds after the first arm command: "
                       "link_drop, protective_stop, camera_unplug[:moving|fixed], "
                       "servo_overload[:moving|fixed] (repeatable)")
    bench.add_argument("--max-lag", type=float, default=None, metavar="S",
                       help="fail once the world lags the wall clock by more than this "
                       "(default 0.5)")
    add_jack_arguments(bench)
    p.set_defaults(func=_hil)


class _Control:
    """JSON-lines requests to the world's control port."""

    def __init__(self, host: str, port: int):
        try:
            self._sock = socket.create_connection((host, port), timeout=10.0)
        except OSError as exc:
            raise HardwareError(f"the hardware-in-the-loop world's control port {host}:{port}: "
                                f"{exc.strerror or exc}") from None
        self._file = self._sock.makefile("rwb")

    def request(self, op: str, **kw: Any) -> dict[str, Any]:
        self._file.write((json.dumps({"op": op, **kw}) + "\n").encode())
        self._file.flush()
        line = self._file.readline()
        if not line:
            raise HardwareError("the hardware-in-the-loop world stopped answering")
        return json.loads(line)

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self._sock.close()


def _options(args: argparse.Namespace) -> dict[str, Any]:
    from cabletree.backends.real.config import DXL_BAUDRATES
    from cabletree.hil.world import MAX_LAG_S, parse_fault

    for flag, value in (("--servo-latency-ms", args.servo_latency_ms),
                        ("--camera-latency", args.camera_latency)):
        if not (math.isfinite(value) and 0 <= value <= 1000):
            raise ConfigError(f"{flag} must be a number >= 0, got {value:g}")

    if args.servo_baudrate not in DXL_BAUDRATES:
        raise ConfigError(f"--servo-baudrate: an XM430 supports "
                          f"{', '.join(map(str, DXL_BAUDRATES))}; got {args.servo_baudrate}")
    if not (0.0 <= args.jack_clearance <= 0.01 and 0.0 <= args.jack_error <= 0.05):
        raise ConfigError("--jack-clearance must be in [0, 0.01] and --jack-error in [0, 0.05]")
    max_lag = MAX_LAG_S if args.max_lag is None else args.max_lag
    if not (math.isfinite(max_lag) and max_lag > 0):
        raise ConfigError(f"--max-lag must be a number of seconds > 0, got {max_lag:g}")
    faults = []
    for text in args.fault:
        try:
            faults.append(parse_fault(text))
        except ValueError as exc:
            raise ConfigError(f"--fault: {exc}") from None
    return {"cycle_hz": args.cycle_hz, "servo_baudrate": args.servo_baudrate,
            "servo_latency_ms": args.servo_latency_ms, "camera_latency_s": args.camera_latency,
            "faults": faults, "max_lag_s": max_lag,
            "sim_options": {"jack_clearance_m": args.jack_clearance,
                            "jack_pose_error_m": args.jack_error}}


def _start_world(directory: str, host: str, args: argparse.Namespace,
                 options: dict[str, Any]) -> tuple[subprocess.Popen, dict[str, Any]]:
    log = open(Path(directory) / "world.log", "w")  # noqa: SIM115 (the process keeps it)
    proc = subprocess.Popen(
        [sys.executable, "-m", "cabletree.hil.world", "--dir", directory, "--host", host,
         "--cable", args.cable, "--seed", str(args.seed), "--options", json.dumps(options),
         "--lifetime-s", str(args.max_time + WORLD_START_TIMEOUT_S + 60.0)],
        stdout=subprocess.PIPE, stderr=log, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    log.close()
    deadline = time.monotonic() + WORLD_START_TIMEOUT_S
    while time.monotonic() < deadline:
        ready, _, _ = select.select([proc.stdout], [], [], 0.5)
        if ready:
            line = proc.stdout.readline()
            if line.startswith("READY "):
                return proc, json.loads(line[6:])
            if not line:
                break
        elif proc.poll() is not None:
            break
    proc.kill()
    proc.wait()
    tail = (Path(directory) / "world.log").read_text()[-2000:]
    raise HardwareError(f"the hardware-in-the-loop world did not start:\n{tail}")


def _hil(args: argparse.Namespace) -> int:
    from cabletree.cables import load_cable
    from cabletree.cli.run import _run
    from cabletree.hil.world import find_free_host

    load_cable(args.cable)  # a bad cable is a user error before anything starts
    options = _options(args)
    host = find_free_host()
    with tempfile.TemporaryDirectory(prefix="cabletree-hil-") as directory:
        proc, info = _start_world(directory, host, args, options)
        control = _Control(host, info["control_port"])
        last = [0.0]

        def keeps_up(tree: Any, context: Any, t: float) -> None:
            del tree, context
            if t - last[0] < STATUS_PERIOD_S:
                return
            last[0] = t
            status = control.request("hil_status")
            if status.get("behind"):
                raise HardwareError(
                    f"the simulated world fell behind real time (lag "
                    f"{status['max_lag_s']:.2f} s, real-time factor "
                    f"{status['realtime_factor']:.2f}): this machine cannot run the bench in "
                    f"real time")

        def finish(result: Any) -> dict[str, Any]:
            # the arm brakes at its deceleration once stopped: report it at rest (or as it
            # is a second later)
            deadline = time.monotonic() + 1.0
            while (control.request("hil_status")["arm_speed_m_s"] >= 1e-3
                   and time.monotonic() < deadline):
                time.sleep(0.02)
            report = control.request("hil_report")
            truth = report.pop("truth", {})
            if truth.get("followed_fraction") is not None:
                result.followed_fraction = truth["followed_fraction"]
            if truth.get("inserted") is not None:
                result.inserted = truth["inserted"]
            if truth.get("plug") is not None:
                result.plug = truth["plug"]
            if report.get("behind") and result.exception is None:
                result.status, result.error = "error", "the simulated world fell behind"
            return {"hil": report}

        run_args = argparse.Namespace(
            tree=args.tree, tree_name=args.tree_name, backend="real", cable=args.cable,
            controller=args.controller, speed=args.speed, seed=args.seed, gui=False,
            hardware=info["hardware"], max_time=args.max_time, log=args.log, json=args.json,
            verbose=args.verbose, groot=args.groot, record=None, faults=None,
            jack_clearance=args.jack_clearance, jack_error=args.jack_error,
            **{field: None for field in _fault_fields()})
        try:
            return _run(run_args, observers=[keeps_up], finish=finish)
        finally:
            with contextlib.suppress(Exception):
                control.request("hil_stop")
            control.close()
            try:
                proc.wait(timeout=10.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def _fault_fields() -> list[str]:
    from cabletree.cli.run import FAULT_FLAGS

    return [field for _, field, _, _ in FAULT_FLAGS]
