"""``cabletree hardware check | unlock | reboot``: the operator's commands for the real robot.

``check`` reaches every part of a hardware file, moves nothing, and reports one line (or one
JSON entry) per part (:mod:`cabletree.backends.real.health`): run it before the arm moves.

Nothing in a run resets a fault by itself: Universal Robots forbid resetting a protective stop
automatically, and a servo that latched a hardware error has dropped its torque for a reason.
Once the cause is found and removed, the operator runs one of these, then the task again.
"""

from __future__ import annotations

import argparse
import json
import time

from cabletree.errors import ConfigError, HardwareError

__all__ = ["add_parser", "unlock_protective_stop"]

CHECK_FAILED = 2
"""``hardware check``'s exit status when a check fails (as for any user-level error)."""

UNLOCK_ANSWER = "protective stop releasing"
"""The dashboard server's answer (lower case) when it accepts the unlock."""


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register ``hardware`` and its subcommands."""
    p = subparsers.add_parser(
        "hardware", help="check the set-up; the operator's recovery commands for the robot",
        description="A check of the whole set-up before the arm moves, and the recovery after "
        "a fault, run by the operator once its cause is removed. Exit 0 when done, 2 when a "
        "check fails or the robot refuses or cannot be reached.")
    sub = p.add_subparsers(title="hardware commands", metavar="COMMAND")
    c = sub.add_parser(
        "check", help="check every part of the set-up without moving anything",
        description="Connect to the arm, both grippers' servos and both tactile cameras, read "
        "their state and compare it with the hardware file; check the files it names. Nothing "
        "moves: the servos' torque and goals are left alone, no motion is sent to the arm. One "
        "line per check (PASS/FAIL name: detail). Exit 0 when every check passes, 2 otherwise.")
    c.add_argument("--hardware", metavar="FILE", required=True, help="hardware file")
    c.add_argument("--json", action="store_true",
                   help='print one JSON object: {"ok": bool, "checks": [{"name", "ok", '
                        '"detail"}, ...]}')
    c.set_defaults(func=_check)
    u = sub.add_parser(
        "unlock", help="unlock a protective stop and upload the control script again",
        description="Unlock the arm's protective stop through the dashboard server, close the "
        "safety pop-up, then upload ur_rtde's control script again and check that it runs. "
        "The controller accepts the unlock only 5 s after the stop.")
    u.add_argument("--hardware", metavar="FILE", required=True, help="hardware file")
    u.set_defaults(func=_unlock)
    r = sub.add_parser(
        "reboot", help="reboot a gripper's servo (clears a latched hardware error)",
        description="Send the Dynamixel REBOOT instruction to one gripper's servo and wait "
        "for it to answer again; its torque stays off until a run connects.")
    r.add_argument("--hardware", metavar="FILE", required=True, help="hardware file")
    r.add_argument("--gripper", choices=("moving", "fixed"), required=True,
                   help="which gripper's servo")
    r.set_defaults(func=_reboot)
    p.set_defaults(func=lambda args: (p.print_help(), 0)[1])


def unlock_protective_stop(host: str, timeout_s: float = 5.0) -> str:
    """Unlock a UR's protective stop and close its safety pop-up.

    Args:
        host: controller address.
        timeout_s: bound on reaching the dashboard server.

    Returns:
        What was done, in one line.

    Raises:
        HardwareError: unreachable, or the controller refused (its answer quoted).
    """
    from dashboard_client import DashboardClient

    from cabletree.backends.real.arm import probe_ur

    probe_ur(host, timeout_s)
    dash = DashboardClient(host)
    try:
        dash.connect()
        status = dash.safetystatus()
        if "PROTECTIVE_STOP" not in status.upper():
            dash.closeSafetyPopup()
            return f"UR robot at {host}: not protective-stopped ({status.strip()})"
        dash.send("unlock protective stop\n")
        answer = dash.receive().strip()
        if UNLOCK_ANSWER not in answer.lower():
            raise HardwareError(f"UR robot at {host}: the controller refused to unlock the "
                                f"protective stop: {answer!r}")
        dash.closeSafetyPopup()
        return f"UR robot at {host}: protective stop unlocked"
    except RuntimeError as exc:
        raise HardwareError(f"UR robot at {host}: dashboard server: {exc}") from None
    finally:
        dash.disconnect()


def _check(args: argparse.Namespace) -> int:
    from cabletree.backends.real.health import check_hardware

    checks = check_hardware(args.hardware)
    ok = all(c.ok for c in checks)
    if args.json:
        print(json.dumps({"ok": ok, "checks": [c.to_json() for c in checks]}))
    else:
        for c in checks:
            print(c.line())
    return 0 if ok else CHECK_FAILED


def _unlock(args: argparse.Namespace) -> int:
    from cabletree.backends.real.arm import URArm
    from cabletree.backends.real.config import PluginDevice, load_hardware

    config = load_hardware(args.hardware)
    a = config.arm
    if isinstance(a, PluginDevice):
        raise ConfigError(f"{args.hardware}: 'hardware unlock' drives a UR's dashboard; the "
                          f"arm here is the {a.label}")
    print(unlock_protective_stop(a.host, a.connect_timeout_s))
    # the protective stop also stopped the control script: upload it again and see it run
    deadline = time.monotonic() + a.connect_timeout_s
    while True:
        try:
            arm = URArm(a.host, a.frequency_hz, limits=config.limits.arm,
                        connect_timeout_s=a.connect_timeout_s, watchdog_min_hz=a.watchdog_min_hz,
                        stale_data_s=a.stale_data_s, unsafe_no_watchdog=a.unsafe_no_watchdog)
            break
        except HardwareError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)  # the safety system takes a moment to release the brakes
    arm.close()
    print(f"UR robot at {a.host}: control script uploaded and running; ready for "
          f"'cabletree run ... --backend real --hardware {args.hardware}'")
    return 0


def _reboot(args: argparse.Namespace) -> int:
    from cabletree.backends.real.config import PluginDevice, load_hardware
    from cabletree.backends.real.gripper import reboot_servo

    config = load_hardware(args.hardware)
    g = config.moving_gripper if args.gripper == "moving" else config.fixed_gripper
    if isinstance(g, PluginDevice):
        raise ConfigError(f"{args.hardware}: 'hardware reboot' reboots a Dynamixel servo; the "
                          f"{args.gripper} gripper here is the {g.label}")
    print(f"{args.gripper} gripper: {reboot_servo(g.port, g.baudrate, g.id)}")
    return 0
