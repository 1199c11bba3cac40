"""``cabletree bench speed``: how fast the simulator runs (physics only by default).

A 40 s following episode on the nominal (non-random) cable configuration: both grippers
closed, the moving gripper sliding +x at 0.025 m/s for 0.45 m, then holding still, commanded
at 125 Hz like a controller would. Reported: the real-time factor (sim time / wall time) and
physics steps per second, plus the model soundness figures (largest chain stretch, grip normal
force). Each measurement is one function in :data:`MEASUREMENTS`; add another (e.g. tactile
rendering time) by appending a function returning a dict of its figures.
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from cabletree.backends.pybullet.world import PhysicsOptions

__all__ = ["HELP", "MEASUREMENTS", "REFERENCE_S", "configure", "cpu_model",
           "machine_reference", "run", "summarise"]

HELP = ("simulator speed: real-time factor of a 40 s following episode (physics only, and "
        "with both tactile sensors), tactile render time")


def configure(parser: argparse.ArgumentParser) -> None:
    """Options of the speed suite."""
    parser.add_argument("--cable", default="usb_nylon", help="preset name or cable file")
    parser.add_argument("--duration", type=float, default=40.0,
                        help="episode length in sim seconds (default 40)")
    parser.add_argument("--speed", type=float, default=0.025,
                        help="following speed, m/s (default 0.025)")
    parser.add_argument("--time-step", type=float, default=None,
                        help="physics step, s (default: the simulator's, "
                             "PhysicsOptions.time_step_s = 0.001)")
    parser.add_argument("--solver-iterations", type=int, default=None,
                        help="constraint solver iterations per step (default: the "
                             "simulator's, PhysicsOptions.solver_iterations)")
    parser.add_argument("--repeats", type=int, default=1,
                        help="run the physics episode N times, report the median (default 1)")
    parser.add_argument("--no-tactile", action="store_true",
                        help="skip the tactile rendering time and the episode with sensors")


def check_options(args: argparse.Namespace) -> None:
    """Refuse nonsensical options before any episode runs.

    Raises:
        ConfigError: naming the option (a step <= 0 would never advance the clock).
    """
    from cabletree.errors import ConfigError

    for name in ("duration", "speed"):
        value = getattr(args, name)
        if not (value > 0):
            raise ConfigError(f"--{name} must be > 0, got {value}")
    if args.repeats < 1:
        raise ConfigError(f"--repeats must be >= 1, got {args.repeats}")
    try:
        _physics_options(args)
    except ConfigError as exc:
        option = {"time_step_s": "--time-step", "solver_iterations": "--solver-iterations"}
        raise ConfigError(f"{option.get(exc.field or '', 'physics')}: {exc.message}") from None


def _physics_options(args: argparse.Namespace) -> PhysicsOptions:
    """The solver settings the options ask for (the simulator's defaults otherwise)."""
    from cabletree.backends.pybullet.world import PhysicsOptions

    given = {"time_step_s": args.time_step, "solver_iterations": args.solver_iterations}
    return PhysicsOptions(**{k: v for k, v in given.items() if v is not None})


def _physics_episode(args: argparse.Namespace) -> dict:
    from cabletree.backends.base import Rate
    from cabletree.backends.pybullet import SimBackend

    physics = _physics_options(args)
    with SimBackend(args.cable, seed=args.seed, tactile=False, randomise=False,
                    physics=physics) as sim:
        arm, clock, truth = sim.arm, sim.clock, sim.truth
        rate = Rate(clock, 125.0)
        x0 = arm.tcp_pose().x
        steps0 = sim.world.steps
        max_stretch = 0.0
        normal = []
        mu_samples = []
        wall0, cpu0 = time.perf_counter(), time.process_time()
        sampling = 0.0
        tick = 0
        while clock.now() < args.duration:
            moving = arm.tcp_pose().x - x0 < 0.45
            arm.set_tcp_velocity([args.speed if moving else 0.0, 0, 0, 0, 0, 0], 0.016)
            rate.sleep()
            tick += 1
            if tick % 25 == 0:  # 5 Hz; the cost of these checks is excluded from the RTF
                t = time.perf_counter()
                max_stretch = max(max_stretch, truth.chain_stretch())
                pc = truth.pad_contact("moving")
                normal.append(pc.normal_force_n)
                if moving and pc.normal_force_n > 0:
                    mu_samples.append(-pc.friction_force_n[0] / pc.normal_force_n)
                sampling += time.perf_counter() - t
        wall = time.perf_counter() - wall0 - sampling
        cpu = time.process_time() - cpu0 - sampling
        steps = sim.world.steps - steps0
        return {
            "cable": sim.cable.name,
            "sim_time_s": clock.now(),
            "wall_time_s": wall,
            "cpu_time_s": cpu,
            "real_time_factor": clock.now() / wall,
            "real_time_factor_cpu": clock.now() / cpu,
            "steps_per_s": steps / wall,
            "time_step_s": sim.world.dt,
            "solver_iterations": sim.world.options.solver_iterations,
            "segments": sim.rope.n_segments,
            "max_chain_stretch": max_stretch,
            "mean_normal_force_n": sum(normal) / max(len(normal), 1),
            "friction_mu": sim.cable.friction,
            "friction_measured": statistics.median(mu_samples) if mu_samples else float("nan"),
            "followed_fraction": truth.followed_fraction(),
        }


def measure_physics(args: argparse.Namespace) -> dict:
    """The following episode without tactile sensors: RTF and steps/s (median of repeats).

    ``real_time_factor`` is sim time over wall time; ``real_time_factor_cpu`` over the
    process's CPU time, which a shared machine disturbs less.
    """
    runs = [_physics_episode(args) for _ in range(max(1, args.repeats))]
    runs.sort(key=lambda r: r["real_time_factor"])
    result = dict(runs[len(runs) // 2])
    result["real_time_factor_runs"] = [r["real_time_factor"] for r in runs]
    result["real_time_factor_cpu"] = statistics.median(r["real_time_factor_cpu"] for r in runs)
    return result


def measure_tactile(args: argparse.Namespace) -> dict:
    """Tactile rendering time per frame, and the following episode with both sensors at 30 Hz.

    The render time is the median over a seeded mix of following contacts at 240 x 320 with
    OpenCV on one thread (``render_time_ms``). The episode is the one of
    :func:`measure_physics` with both sensors read every control tick (so each renders at its
    30 Hz capture rate), OpenCV on one thread; its RTF includes the simulator's contact query.
    """
    if args.no_tactile:
        return {}
    import cv2

    from cabletree.backends.base import Rate
    from cabletree.backends.pybullet import SimBackend
    from cabletree.backends.pybullet.tactile import render_time_ms

    render = render_time_ms(frames=300, seed=args.seed, threads=1)
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        with SimBackend(args.cable, seed=args.seed, randomise=False,
                        physics=_physics_options(args)) as sim:
            arm, clock, sensors = sim.arm, sim.clock, list(sim.sensors.values())
            rate = Rate(clock, 125.0)
            x0 = arm.tcp_pose().x
            reading = 0.0
            wall0 = time.perf_counter()
            while clock.now() < args.duration:
                moving = arm.tcp_pose().x - x0 < 0.45
                arm.set_tcp_velocity([args.speed if moving else 0.0, 0, 0, 0, 0, 0], 0.016)
                t = time.perf_counter()
                for sensor in sensors:
                    sensor.read()
                reading += time.perf_counter() - t
                rate.sleep()
            wall = time.perf_counter() - wall0
            frames = sum(s.frames_rendered for s in sensors)
            sim_time = clock.now()
    finally:
        cv2.setNumThreads(threads)
    return {
        "tactile_ms_per_frame": render["median_ms"],
        "tactile_ms_per_frame_p90": render["p90_ms"],
        "tactile_cpu_ms_per_frame": render["cpu_median_ms"],
        "real_time_factor_with_tactile": sim_time / wall,
        "tactile_frames_rendered": frames,
        "tactile_ms_per_read_frame": reading / max(frames, 1) * 1e3,
    }


CONTINUITY_SLIDE_S = 1.0
"""Sim seconds of sliding over which :func:`measure_grip_continuity` checks every step."""


def measure_grip_continuity(args: argparse.Namespace) -> dict:
    """Whether the closed grip keeps its contact with the cable at every physics step.

    The nominal cable, both grippers closed, the moving gripper sliding +x at ``--speed`` for
    :data:`CONTINUITY_SLIDE_S` after a 0.2 s settle; before every step, each moving pad is
    checked for a contact point with the cable. A pad without one for a step lets its finger
    close unopposed for that step (measured at 2 ms steps: 0.3 mm, then pushed back over the
    next steps: the grip chatters). Not timed: these checks are outside the RTF.

    Returns:
        ``grip_contact_lost_steps`` (pad-steps without a contact point) and
        ``grip_contact_checked_steps`` (pad-steps checked: two per step).
    """
    from cabletree.backends.base import Rate
    from cabletree.backends.pybullet import SimBackend

    with SimBackend(args.cable, seed=args.seed, tactile=False, randomise=False,
                    physics=_physics_options(args)) as sim:
        arm, clock, truth = sim.arm, sim.clock, sim.truth
        rate = Rate(clock, 125.0)
        counts = {"lost": 0, "checked": 0}

        def check() -> None:
            touching = truth.pads_touching()
            counts["checked"] += len(touching)
            counts["lost"] += sum(not t for t in touching)

        def slide(until_s: float) -> None:
            while clock.now() < until_s:
                arm.set_tcp_velocity([args.speed, 0, 0, 0, 0, 0], 0.016)
                rate.sleep()

        t_start = clock.now()
        slide(t_start + 0.2)  # the settle, not checked
        sim.world.add_pre_step(check)
        slide(t_start + 0.2 + CONTINUITY_SLIDE_S)
    return {"grip_contact_lost_steps": counts["lost"],
            "grip_contact_checked_steps": counts["checked"]}


def cpu_model() -> str:
    """The processor's model name (Linux's ``/proc/cpuinfo``; else what :mod:`platform`
    says, else the architecture)."""
    import platform

    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.lower().startswith("model name") and ":" in line:
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


REFERENCE_S = 5.0
"""Default sim seconds of the machine-speed reference episode (under 2 s of wall time on a
2-core VM at ~3x real time), which the paper suites run before and after their trials
(``bench --reference-s``)."""


def machine_reference(duration_s: float = REFERENCE_S) -> dict[str, Any]:
    """How fast this machine runs the simulator's physics now.

    The speed suite's following episode (usb_nylon, physics only, nominal configuration,
    seed 0) for ``duration_s`` of sim time. Benchmark wall times scale inversely with it: the
    trials are the same on every machine, and most of their time is physics. A shared machine
    also changes speed from one hour to the next (measured on one 2-core VM: 2.17x, then
    2.83-2.91x, a few minutes apart), so the paper suites measure it before and after their
    trials.

    Args:
        duration_s: sim seconds of the episode (> 0).

    Returns:
        ``physics_real_time_factor`` (sim time over wall time), ``physics_real_time_factor_cpu``
        (over CPU time) and ``reference_s`` (the episode's sim time).

    Raises:
        ValueError: ``duration_s`` not > 0.
    """
    if not (duration_s > 0 and math.isfinite(duration_s)):
        raise ValueError(f"machine_reference needs a duration > 0, got {duration_s}")
    args = argparse.Namespace(cable="usb_nylon", duration=float(duration_s), speed=0.025,
                              seed=0, time_step=None, solver_iterations=None)
    run_ = _physics_episode(args)
    return {"physics_real_time_factor": run_["real_time_factor"],
            "physics_real_time_factor_cpu": run_["real_time_factor_cpu"],
            "reference_s": run_["sim_time_s"]}


MEASUREMENTS: list[Callable[[argparse.Namespace], dict]] = [measure_physics,
                                                           measure_grip_continuity,
                                                           measure_tactile]
"""Each returns a dict merged into the suite's result."""


def run(args: argparse.Namespace) -> dict:
    """Run every measurement and merge their figures."""
    check_options(args)
    result: dict = {"suite": "speed", "seed": args.seed}
    for measure in MEASUREMENTS:
        result.update(measure(args))
    return result


def summarise(result: dict) -> str:
    """Human-readable report."""
    lines = [
        f"cable {result['cable']}: {result['sim_time_s']:.1f} s simulated in "
        f"{result['wall_time_s']:.1f} s wall",
        f"real-time factor {result['real_time_factor']:.2f} (wall), "
        f"{result['real_time_factor_cpu']:.2f} (CPU time), "
        f"{result['steps_per_s']:.0f} physics steps/s ({result['time_step_s'] * 1e3:.1f} ms "
        f"steps, {result['segments']} capsules)",
        f"largest chain stretch {result['max_chain_stretch'] * 100:.2e} %, mean grip normal "
        f"force {result['mean_normal_force_n']:.2f} N, sliding friction "
        f"{result['friction_measured']:.3f} (mu {result['friction_mu']}), followed "
        f"{result['followed_fraction']:.2f}",
        f"grip contact lost on {result['grip_contact_lost_steps']} of "
        f"{result['grip_contact_checked_steps']} pad-steps while sliding",
    ]
    for key, value in result.items():
        if key.startswith("tactile_") or key.endswith("_with_tactile"):
            lines.append(f"{key}: {value}")
    return "\n".join(lines)
