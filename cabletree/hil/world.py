"""The hardware-in-the-loop world: one PyBullet scene behind emulated devices, in real time.

:class:`HilWorld` builds the simulated set-up (:class:`~cabletree.backends.pybullet.SimBackend`)
and puts the devices of a real bench in front of it, each speaking its real protocol:

- a UR controller (:mod:`cabletree.hil.ur`) on a loopback address, whose TCP is the simulated
  arm's: it samples its registers once per control cycle, executes speedL / servoL / moveL by
  commanding the simulated arm, and reports the simulated pose, velocity and tool force;
- a Dynamixel bus (:mod:`cabletree.hil.dynamixel`) on a pseudo-terminal with the two XM430s
  (ids 1 and 2), whose goal position and goal current drive the simulated grippers and whose
  present position and current are theirs; it answers from a process of its own
  (:mod:`cabletree.hil.servo_process`), so that a reply never waits for a physics step;
- the two GelSight cameras (:mod:`cabletree.hil.camera`), MJPEG streams on loopback serving
  the simulated sensors' images at 30 Hz with a capture latency.

The loop runs on the wall clock: each controller cycle it lets the controller sample its
inputs, steps the physics by one cycle, and publishes the new state. If the machine cannot
keep up, the lag grows; :meth:`HilWorld.status` reports it and the real-time factor (simulated
over wall time), and ``cabletree hil`` fails the run rather than let it slow down silently.

It writes the hardware file for this bench (``hardware.yaml`` in its directory, with the
tactile calibrations it records from the simulated sensors), so the real backend opens it as
it opens a real robot. Faults are injected at given times: a link drop, a protective stop, an
unplugged camera, a servo overload.

Run as ``python -m cabletree.hil.world --dir DIR --host 127.0.0.X [--cable NAME] [--seed N]``;
it prints one ``READY {json}`` line (control port, hardware file) and serves until its parent
process ends or it is told to stop.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml

from cabletree.backends.real.gripper import CURRENT_MA_PER_UNIT
from cabletree.hil.camera import CameraStream
from cabletree.hil.dynamixel import OVERLOAD
from cabletree.hil.servo_process import ServoBusProcess
from cabletree.hil.ur import Emulator, Robot, ports_free

__all__ = ["FAULTS", "GRIPPER_IDS", "HilOptions", "HilWorld", "find_free_host"]

GRIPPER_IDS = {"moving": 1, "fixed": 2}
"""The servo ID of each gripper on the emulated bus."""
ZERO_OFFSET_TICKS = 100.0
"""The emulated grippers' width calibration: fingers touching at this tick ..."""
M_PER_TICK = 3.0e-5
"""... and this much opening per tick (0-100 mm within ticks 100-3433: one turn)."""

FAULTS = ("link_drop", "protective_stop", "camera_unplug", "servo_overload")
"""Faults :class:`HilWorld` can inject (``KIND[:PART]@SECONDS``)."""
JPEG_QUALITY = 90
"""The tactile cameras' JPEG quality."""
MAX_LAG_S = 0.5
"""By default the world counts as fallen behind real time once the simulation lags the wall
clock by more than this (on a 2-core machine the follow's world lagged by up to 0.3 s now and
then, and caught up; the insertion's push, whose physics runs slower than real time there,
passes it within a second)."""


def find_free_host(first: int = 100, last: int = 199) -> str:
    """A loopback address ``127.0.0.N`` whose UR ports are free.

    Raises:
        RuntimeError: none in the range is free.
    """
    for n in range(first, last + 1):
        host = f"127.0.0.{n}"
        if ports_free(host):
            return host
    raise RuntimeError(f"no loopback address 127.0.0.{first}-{last} has the UR ports free")


@dataclass(frozen=True)
class HilOptions:
    """How the emulated bench behaves.

    Args:
        cycle_hz: the UR controller's cycle (125 a CB3, 500 an e-series).
        servo_baudrate: the Dynamixel bus rate.
        servo_latency_ms: the USB serial adapter's latency timer.
        camera_fps: the tactile cameras' frame rate.
        camera_latency_s: their capture latency.
        faults: ``(kind, part, seconds)``: inject ``kind`` that many seconds after the first
            arm command.
        max_lag_s: the lag behind the wall clock at which the world has fallen behind.
        sim_options: keyword options of the simulated backend (jack clearance, ...).
    """

    cycle_hz: float = 125.0
    servo_baudrate: int = 1_000_000
    servo_latency_ms: float = 1.0
    camera_fps: float = 30.0
    camera_latency_s: float = 0.03
    faults: tuple[tuple[str, str, float], ...] = ()
    max_lag_s: float = MAX_LAG_S
    sim_options: dict[str, Any] = field(default_factory=dict)


class SimArmRobot(Robot):
    """The controller emulator with the simulated arm as its TCP."""

    def __init__(self, sim: Any, major: int, cycle_hz: float):
        super().__init__(list(sim.arm.tcp_pose().to_array()), major, 15, cycle_hz)
        self.sim = sim

    def advance(self, dt: float) -> None:
        # the arm executes the twist until the next cycle (and brakes if no cycle comes)
        self.sim.arm.set_tcp_velocity(self.twist, 2.0 * dt)

    def sync(self) -> None:
        """Take the simulated arm's state after the physics stepped."""
        arm = self.sim.arm
        pose = arm.tcp_pose().to_array()
        velocity = arm.tcp_velocity()
        force = arm.tcp_force()
        with self.lock:
            self.pose = [float(v) for v in pose]
            if self.mode != "brake" or any(self.twist):
                self.twist = [float(v) for v in velocity]
            self.force = [*(float(v) for v in force), 0.0, 0.0, 0.0]


class HilWorld:
    """The simulated bench behind its emulated devices (module notes).

    Args:
        directory: where the hardware file and the calibrations are written.
        host: loopback address of the UR controller.
        cable: the cable preset or file.
        seed: the episode's seed.
        options: the devices' behaviour and the faults.
        lifetime_s: the world stops by itself after this long.
    """

    def __init__(self, directory: str | Path, host: str, cable: str = "headphone",
                 seed: int = 0, options: HilOptions | None = None, lifetime_s: float = 3600.0):
        from cabletree.backends.pybullet import SimBackend

        self.options = options or HilOptions()
        self.dir = Path(directory)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.host = host
        self.sim = SimBackend(cable=cable, seed=seed, **self.options.sim_options)
        major = 5 if self.options.cycle_hz >= 500 else 3
        self.robot = SimArmRobot(self.sim, major, self.options.cycle_hz)
        self.emulator = Emulator(host, self.robot, lifetime_s, verbose=False)
        self.emulator.extra_ops.update({"hil_status": lambda req: self.status(),
                                        "hil_report": lambda req: self.report(),
                                        "hil_fault": self._fault_request,
                                        "hil_stop": self._stop_request})
        self.bus = ServoBusProcess({GRIPPER_IDS[name]: self._powered_servo(name)
                                    for name in GRIPPER_IDS},
                                   self.options.servo_baudrate, self.options.servo_latency_ms)
        self._last_ticks = {name: int(self.bus.goal(i)[0]) for name, i in GRIPPER_IDS.items()}
        self._goals: dict[str, tuple[int, int, int]] = {}
        self._images: dict[str, np.ndarray] = {}
        self._seqs: dict[str, int] = {}  # the frame each camera serves
        for name, sensor in self.sim.sensors.items():
            self._images[name] = cv2.cvtColor(sensor.reference().image, cv2.COLOR_RGB2BGR)
        self.cameras = {
            name: CameraStream(self.options.camera_fps, self.options.camera_latency_s,
                               (320, 240), source=self._source(name), stamp=False,
                               quality=JPEG_QUALITY, lifetime_s=lifetime_s)
            for name in self.sim.sensors}
        self._pending_faults = sorted(self.options.faults, key=lambda f: f[2])
        self.injected: list[str] = []
        self._first_command_wall: float | None = None
        self._start_wall = 0.0
        self._start_sim = 0.0
        self.lag_s = 0.0
        self.max_lag_s = 0.0
        self.arm_speed_m_s = 0.0
        """The simulated TCP's linear speed after the last cycle."""
        self.behind = False
        self._stop = threading.Event()
        self.hardware_file = self._write_hardware()

    # ------------------------------------------------------------------ set-up

    def sim_gripper(self, name: str) -> Any:
        """The simulated gripper behind servo ``name``."""
        return self.sim.moving_gripper if name == "moving" else self.sim.fixed_gripper

    def _powered_servo(self, name: str) -> tuple[int, int]:
        """A servo as the set-up leaves it, ``(ticks, goal current units)``: powered, holding
        the cable the scene starts with at the gripper's full current (a goal current of a
        few milliamperes would let the fixed gripper's cable go)."""
        gripper = self.sim_gripper(name)
        return (round(self._ticks(gripper.width())),
                round(gripper.limits.max_current_ma / CURRENT_MA_PER_UNIT))

    @staticmethod
    def _ticks(width_m: float) -> float:
        return ZERO_OFFSET_TICKS + width_m / M_PER_TICK

    def _source(self, name: str):
        def image(number: int, t_s: float) -> np.ndarray:
            del number, t_s
            return self._images[name]
        return image

    def _calibrate(self, sensor: Any) -> Any:
        """The sensor's calibration recorded through its camera, as a lab records one: the
        reference and the ball presses are the JPEG frames the stream delivers (a calibration
        from the uncompressed renders would read the compression's noise as contact)."""
        from cabletree.perception.calibration import calibrate
        from cabletree.skills.tactile import CALIBRATION_PRESSES

        def through_camera(rgb: np.ndarray) -> np.ndarray:
            ok, jpeg = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR),
                                    [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
            if not ok:
                raise RuntimeError("OpenCV could not encode a JPEG frame")
            return cv2.cvtColor(cv2.imdecode(jpeg, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)

        presses = [(through_camera(image), press)
                   for image, press in sensor.renderer.calibration_set(CALIBRATION_PRESSES)]
        return calibrate(presses, through_camera(sensor.reference().image),
                         geometry=sensor.geometry)

    def _write_hardware(self) -> Path:
        cal_dir = self.dir / "calibration"
        cal_dir.mkdir(exist_ok=True)
        sensors = {}
        for name, sensor in self.sim.sensors.items():
            path = cal_dir / f"{name}.npz"
            self._calibrate(sensor).save(path)
            sensors[name] = {"source": self.cameras[name].url,
                             "calibration": str(path.relative_to(self.dir)),
                             "reference_frames": 1, "fps": self.options.camera_fps,
                             "open_timeout_s": 5.0, "read_timeout_s": 1.0}
        limits = self.sim.limits
        a = limits.arm

        def gripper(name: str) -> dict[str, Any]:
            g = getattr(limits, f"{name}_gripper")
            return {"port": self.bus.port, "baudrate": self.options.servo_baudrate,
                    "id": GRIPPER_IDS[name], "zero_offset_ticks": ZERO_OFFSET_TICKS,
                    "m_per_tick": M_PER_TICK, "max_current_ma": g.max_current_ma,
                    "min_width_m": g.min_width_m, "max_width_m": g.max_width_m}

        doc = {
            "arm": {"host": self.host, "connect_timeout_s": 5.0, "watchdog_min_hz": 10.0},
            "moving_gripper": gripper("moving"),
            "fixed_gripper": gripper("fixed"),
            "sensors": sensors,
            "limits": {"workspace_min": list(a.workspace_min),
                       "workspace_max": list(a.workspace_max),
                       "max_linear_speed_m_s": a.max_linear_speed_m_s,
                       "max_angular_speed_rad_s": a.max_angular_speed_rad_s,
                       "max_linear_accel_m_s2": a.max_linear_accel_m_s2,
                       "max_angular_accel_rad_s2": a.max_angular_accel_rad_s2,
                       "max_tcp_force_n": a.max_tcp_force_n},
            "landmarks": {k: [float(v) for v in pose.to_array()]
                          for k, pose in self.sim.landmarks().items()},
        }
        path = self.dir / "hardware.yaml"
        text = ("# The emulated bench of 'cabletree hil' (written by cabletree.hil.world).\n"
                + yaml.safe_dump(doc, sort_keys=False))
        path.write_text(text)
        return path

    # ------------------------------------------------------------------ loop

    def start(self) -> int:
        """Open the controller's ports; returns the control port."""
        return self.emulator.start()

    def run(self) -> None:
        """Step the world in real time until told to stop or the lifetime ends."""
        dt = 1.0 / self.options.cycle_hz
        clock = self.sim.clock
        self._start_wall = time.monotonic()
        self._start_sim = clock.now()
        parent = os.getppid()
        k = 0
        while not self._stop.is_set() and time.monotonic() < self.emulator.deadline:
            if k % 64 == 0 and os.getppid() != parent:
                break  # orphaned: the command that started it is gone
            k += 1
            self.robot.control_cycle()
            self.robot.step(dt)
            self._drive_grippers()
            clock.sleep_until(clock.now() + dt)
            self.robot.sync()
            with self.robot.lock:
                self.arm_speed_m_s = math.sqrt(sum(v * v for v in self.robot.twist[:3]))
            self._report_grippers()
            self._render()
            self._inject_due()
            sim_elapsed = clock.now() - self._start_sim
            ahead = self._start_wall + sim_elapsed - time.monotonic()
            self.lag_s = max(0.0, -ahead)
            self.max_lag_s = max(self.max_lag_s, self.lag_s)
            if self.lag_s > self.options.max_lag_s:
                self.behind = True
            if ahead > 0:
                time.sleep(ahead)
        self.close()

    def _drive_grippers(self) -> None:
        for name, dxl_id in GRIPPER_IDS.items():
            goal = self.bus.goal(dxl_id)
            if self._goals.get(name) == goal:
                continue
            self._goals[name] = goal
            ticks, current_units, torque = goal
            gripper = self.sim_gripper(name)
            if torque:
                width = (ticks - ZERO_OFFSET_TICKS) * M_PER_TICK
                gripper.command_width(width, max(abs(current_units), 1) * CURRENT_MA_PER_UNIT)
            else:
                # torque off: the motor lets go, and the gearbox (212.6:1 on an XM430-W210)
                # keeps the fingers where they are against a cable's small forces
                gripper.command_width(gripper.width(), gripper.last_current_ma or 100.0)

    def _report_grippers(self) -> None:
        for name, dxl_id in GRIPPER_IDS.items():
            gripper = self.sim_gripper(name)
            ticks = round(self._ticks(gripper.width()))
            current = max(-32768, min(32767, round(gripper.current_ma() / CURRENT_MA_PER_UNIT)))
            velocity = round((ticks - self._last_ticks[name]) * self.options.cycle_hz
                             / (0.229 / 60.0 * 4096.0))
            self._last_ticks[name] = ticks
            self.bus.report(dxl_id, ticks, current, velocity)

    def _render(self) -> None:
        for name, sensor in self.sim.sensors.items():
            frame = sensor.read()  # renders only when a new capture is due
            if frame.seq != self._seqs.get(name):
                self._seqs[name] = frame.seq
                self._images[name] = cv2.cvtColor(frame.image, cv2.COLOR_RGB2BGR)

    # ------------------------------------------------------------------ faults

    def _inject_due(self) -> None:
        if not self._pending_faults:
            return
        if self._first_command_wall is None:
            with self.robot.lock:
                moved = any(e["cmd"] in ("speedL", "moveL", "servoL") for e in self.robot.log)
            if not moved:
                return
            self._first_command_wall = time.monotonic()
        elapsed = time.monotonic() - self._first_command_wall
        while self._pending_faults and self._pending_faults[0][2] <= elapsed:
            kind, part, _ = self._pending_faults.pop(0)
            self.inject(kind, part)

    def inject(self, kind: str, part: str = "") -> None:
        """Inject a fault now.

        Args:
            kind: one of :data:`FAULTS`.
            part: ``moving`` or ``fixed`` for a camera or a servo (default ``moving``).

        Raises:
            ValueError: an unknown fault or part.
        """
        part = part or "moving"
        if kind not in FAULTS:
            raise ValueError(f"unknown fault {kind!r} (known: {', '.join(FAULTS)})")
        if kind in ("camera_unplug", "servo_overload") and part not in GRIPPER_IDS:
            raise ValueError(f"unknown part {part!r} for {kind} (moving or fixed)")
        if kind == "link_drop":
            self.emulator.pull_cable(3600.0)
        elif kind == "protective_stop":
            self.robot.trigger_protective_stop()
        elif kind == "camera_unplug":
            self.cameras[part].unplug()
        elif kind == "servo_overload":
            self.bus.latch(GRIPPER_IDS[part], OVERLOAD)
        self.injected.append(f"{kind}:{part}" if kind in ("camera_unplug", "servo_overload")
                             else kind)

    def _fault_request(self, req: dict) -> dict:
        try:
            self.inject(str(req.get("kind", "")), str(req.get("part", "")))
        except ValueError as exc:
            return {"ok": False, "error": str(exc)}
        return {"ok": True}

    def _stop_request(self, req: dict) -> dict:
        del req
        self._stop.set()
        return {"ok": True}

    # ------------------------------------------------------------------ reports

    def realtime_factor(self) -> float:
        """Simulated time over wall time since the loop started."""
        wall = time.monotonic() - self._start_wall
        return (self.sim.clock.now() - self._start_sim) / wall if wall > 0 else 1.0

    def status(self) -> dict[str, Any]:
        """Lag behind the wall clock, its maximum, and whether the world fell behind."""
        return {"lag_s": self.lag_s, "max_lag_s": self.max_lag_s, "behind": self.behind,
                "realtime_factor": self.realtime_factor(), "injected": list(self.injected),
                "arm_speed_m_s": self.arm_speed_m_s}

    def report(self) -> dict[str, Any]:
        """Counters at the devices, the real-time figures and the simulator's truth."""
        from cabletree.metrics import truth_metrics

        cable = self.sim.cable
        truth = truth_metrics(self.sim, cable.length_m)
        truth.pop("followed_m", None)
        with self.robot.lock:
            rtde = self.robot.packages_received
        return {"rtde_commands": rtde, "servo_packets": self.bus.packets(),
                "camera_frames": sum(c.frames_sent for c in self.cameras.values()),
                "realtime_factor": self.realtime_factor(), "max_lag_s": self.max_lag_s,
                "behind": self.behind, "max_lag_allowed_s": self.options.max_lag_s,
                "cycle_hz": self.options.cycle_hz,
                "faults": list(self.injected), "arm_speed_m_s": self.arm_speed_m_s,
                "truth": truth}

    def close(self) -> None:
        """Stop the devices and the simulator (idempotent)."""
        self._stop.set()
        for camera in self.cameras.values():
            camera.close()
        self.bus.close()
        self.emulator.stop.set()
        self.sim.close()


def parse_fault(text: str) -> tuple[str, str, float]:
    """``KIND[:PART]@SECONDS`` -> ``(kind, part, seconds)``.

    Raises:
        ValueError: naming what is wrong.
    """
    spec, at, seconds = text.partition("@")
    kind, _, part = spec.partition(":")
    if not at:
        raise ValueError(f"fault {text!r}: expected KIND[:PART]@SECONDS")
    if kind not in FAULTS:
        raise ValueError(f"fault {text!r}: unknown kind {kind!r} (known: {', '.join(FAULTS)})")
    if part and (kind not in ("camera_unplug", "servo_overload") or part not in GRIPPER_IDS):
        raise ValueError(f"fault {text!r}: {kind} takes no part {part!r}"
                         if kind not in ("camera_unplug", "servo_overload")
                         else f"fault {text!r}: the part is moving or fixed, not {part!r}")
    try:
        t = float(seconds)
    except ValueError:
        raise ValueError(f"fault {text!r}: {seconds!r} is not a number of seconds") from None
    if not (math.isfinite(t) and t >= 0):
        raise ValueError(f"fault {text!r}: the time must be >= 0 s")
    return kind, part, t


def main(argv: list[str] | None = None) -> None:
    """Command line of the world process (started by ``cabletree hil``)."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--dir", required=True)
    p.add_argument("--host", required=True)
    p.add_argument("--cable", default="headphone")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--options", default="{}", help="HilOptions fields as JSON")
    p.add_argument("--lifetime-s", type=float, default=3600.0)
    args = p.parse_args(argv)
    if not args.host.startswith("127."):
        p.error("the world listens on loopback (127.0.0.0/8) only")
    # The world stands for hardware that keeps its own time: where the system allows it, it
    # gets the scheduler's preference over the tree's process on a shared machine.
    with contextlib.suppress(OSError):
        os.nice(-10)
    raw = json.loads(args.options)
    raw["faults"] = tuple(tuple(f) for f in raw.get("faults", ()))
    world = HilWorld(args.dir, args.host, args.cable, args.seed, HilOptions(**raw),
                     args.lifetime_s)
    port = world.start()
    print("READY " + json.dumps({"control_port": port, "hardware": str(world.hardware_file),
                                 "servo_port": world.bus.port,
                                 "cameras": {k: c.url for k, c in world.cameras.items()}}),
          flush=True)
    try:
        world.run()
    finally:
        sys.stdout.flush()
        os._exit(0)


if __name__ == "__main__":
    main()
