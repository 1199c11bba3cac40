"""``cabletree hardware check`` against independent emulators: a UR controller on its own
loopback address, servos 1 and 2 on one pseudo-terminal, two cameras as video files. The
command runs in a child process, through the real ur_rtde, dynamixel-sdk and OpenCV."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("rtde_control")
pytest.importorskip("dynamixel_sdk")

from peers.camera_emulator import write_calibration, write_videos
from peers.dynamixel_emulator import OVERLOAD, DynamixelBus, Servo

from cabletree.backends.real.gripper import ADDR
from cabletree.hil.ur import EmulatorProcess, ports_free

HOST = "127.0.0.61"
E_SERIES_HOST = "127.0.0.62"
ROOT = Path(__file__).resolve().parents[1]
NAMES = ["arm", "moving_gripper", "fixed_gripper", "sensor.moving", "sensor.fixed", "files"]
MOTION = {"speedL", "moveL", "servoL", "speedStop", "stopL", "servoStop", "teachMode"}

HARDWARE = """\
# the lab's set-up
arm: {{host: {host}, connect_timeout_s: 3{arm_extra}}}
moving_gripper: {{port: {port}, id: 1, zero_offset_ticks: 500, m_per_tick: 3.0e-5}}
fixed_gripper: {{port: {port}, id: 2, zero_offset_ticks: 500, m_per_tick: 3.0e-5}}
sensors:
  moving: {{source: moving.avi{moving_extra}}}
  fixed: {{source: fixed.avi{fixed_extra}}}
{landmarks}"""
LANDMARKS = """\
landmarks:
  jack: [0.32, 0.02, 0.40, 0.0, 3.141592653589793, 0.0]
  fixed_gripper: [0.0, 0.0, 0.30, 0.0, 0.0, 0.0]
"""


def start_emulator(host: str, major: int = 3) -> EmulatorProcess:
    if not ports_free(host):
        pytest.skip(f"UR ports on {host} are in use")
    return EmulatorProcess(host, lifetime_s=120.0, major=major)


@pytest.fixture(scope="module")
def emulator():
    emu = start_emulator(HOST)
    yield emu
    emu.kill()


@pytest.fixture
def bus():
    b = DynamixelBus([Servo(1, 1000), Servo(2, 1000)])
    yield b
    b.close()


@pytest.fixture
def lab(tmp_path, emulator, bus):
    """A hardware file writer for the emulated lab (no calibration files by default)."""
    emulator.request("clear")
    emulator.request("robot_mode", mode=7)
    emulator.request("set_tool", tcp_offset=[0.0] * 6, payload_kg=0.0)
    write_videos(tmp_path, 340, 260)

    def write(host: str = HOST, arm_extra: str = "", calibrated: bool = False,
              landmarks: bool = False) -> Path:
        extra = {}
        for name in ("moving", "fixed"):
            extra[f"{name}_extra"] = ""
            if calibrated:
                write_calibration(tmp_path / "calibration" / f"{name}.npz")
                extra[f"{name}_extra"] = f", calibration: calibration/{name}.npz"
        p = tmp_path / "hardware.yaml"
        p.write_text(HARDWARE.format(host=host, port=bus.port, arm_extra=arm_extra,
                                     landmarks=LANDMARKS if landmarks else "", **extra))
        return p

    return write


def check(path: Path, *extra: str) -> tuple[subprocess.CompletedProcess, dict | None]:
    proc = subprocess.run([sys.executable, "-m", "cabletree.cli", "hardware", "check",
                           "--hardware", str(path), *extra], capture_output=True, text=True,
                          timeout=60, cwd=ROOT)
    assert "Traceback" not in proc.stderr, proc.stderr
    out = json.loads(proc.stdout) if "--json" in extra else None
    return proc, out


def by_name(out: dict) -> dict[str, dict]:
    return {c["name"]: c for c in out["checks"]}


def test_the_emulated_lab_passes_arm_and_grippers_and_nothing_moves(lab, emulator, bus):
    before = emulator.state()["pose"]
    proc, out = check(lab(), "--json")
    assert [c["name"] for c in out["checks"]] == NAMES
    checks = by_name(out)
    for name in ("arm", "moving_gripper", "fixed_gripper"):
        assert checks[name]["ok"], checks[name]
    assert HOST in checks["arm"]["detail"] and "RUNNING" in checks["arm"]["detail"]
    assert "XM430" in checks["fixed_gripper"]["detail"]
    assert "latency timer: not applicable" in checks["moving_gripper"]["detail"]
    # no calibration files yet: the sensors open and deliver, and say what is missing
    for name in ("moving", "fixed"):
        detail = checks[f"sensor.{name}"]["detail"]
        assert not checks[f"sensor.{name}"]["ok"]
        assert "no calibration" in detail and "340x260" in detail and "fps" in detail
    assert not out["ok"] and proc.returncode == 2
    # nothing moved: no motion command, the pose unchanged, the servos' torque and goals untouched
    state = emulator.state()
    assert not MOTION & {e["cmd"] for e in state["log"]}
    assert state["pose"] == before and not state["program_running"]
    for dxl_id in (1, 2):
        assert bus.read(dxl_id, ADDR.torque_enable, 1) == 0
        assert bus.read(dxl_id, ADDR.goal_position, 4) == 1000


def test_a_latched_overload_fails_the_fixed_gripper_only(lab, bus):
    bus.latch(2, OVERLOAD)
    proc, out = check(lab(calibrated=True, landmarks=True), "--json")
    checks = by_name(out)
    assert not checks["fixed_gripper"]["ok"]
    assert "overload" in checks["fixed_gripper"]["detail"]
    assert "hardware reboot" in checks["fixed_gripper"]["detail"]
    assert checks["moving_gripper"]["ok"] and checks["arm"]["ok"]  # the others still ran
    assert checks["sensor.fixed"]["ok"]
    assert proc.returncode != 0 and not out["ok"]


def test_an_unreachable_robot_exits_2_naming_its_host(lab):
    proc, out = check(lab(host="127.0.0.5"), "--json")  # nothing listens there
    checks = by_name(out)
    assert proc.returncode == 2
    assert not checks["arm"]["ok"] and "127.0.0.5" in checks["arm"]["detail"]
    assert checks["moving_gripper"]["ok"]  # the grippers were still checked


def test_a_calibrated_lab_passes_everything_in_plain_text(lab):
    proc, _ = check(lab(calibrated=True, landmarks=True))
    lines = proc.stdout.splitlines()
    assert proc.returncode == 0, proc.stdout
    assert [line.split(":")[0] for line in lines] == [f"PASS {n}" for n in NAMES]
    assert "calibration" in lines[3] and "landmarks.jack given" in lines[5]


def test_tool_settings_are_compared_with_the_file(lab, emulator):
    emulator.request("set_tool", tcp_offset=[0.0, 0.0, 0.15, 0.0, 0.0, 0.0], payload_kg=1.0)
    extra = ", tcp_offset: [0.0, 0.0, 0.17, 0.0, 0.0, 0.0], payload: {mass_kg: 1.0}"
    _, out = check(lab(arm_extra=extra), "--json")
    arm = by_name(out)["arm"]
    assert not arm["ok"]
    assert "TCP offset is [0.0, 0.0, 0.15" in arm["detail"]
    assert "payload 1 kg as in the file" in arm["detail"]
    emulator.request("set_tool", tcp_offset=[0.0, 0.0, 0.17, 0.0, 0.0, 0.0])
    _, out = check(lab(arm_extra=extra), "--json")
    assert by_name(out)["arm"]["ok"], by_name(out)["arm"]
    assert emulator.state()["tcp_offset"][2] == pytest.approx(0.17)  # read, not set


def test_a_powered_off_arm_fails_without_uploading_a_script(lab, emulator):
    emulator.request("robot_mode", mode=3)
    started = sum("program started" in e for e in emulator.state()["events"])
    _, out = check(lab(arm_extra=", tcp_offset: [0, 0, 0, 0, 0, 0]"), "--json")
    arm = by_name(out)["arm"]
    assert not arm["ok"] and "POWER_OFF" in arm["detail"]
    assert sum("program started" in e for e in emulator.state()["events"]) == started


def test_an_e_series_in_local_control_fails(lab, bus):
    emu = start_emulator(E_SERIES_HOST, major=5)
    try:
        emu.request("remote_control", on=False)
        _, out = check(lab(host=E_SERIES_HOST), "--json")
        arm = by_name(out)["arm"]
        assert not arm["ok"] and "local control" in arm["detail"]
        emu.request("remote_control", on=True)
        _, out = check(lab(host=E_SERIES_HOST), "--json")
        assert by_name(out)["arm"]["ok"] and "remote control on" in by_name(out)["arm"]["detail"]
    finally:
        emu.kill()


def test_a_broken_section_fails_files_and_the_rest_is_still_checked(lab, tmp_path):
    p = lab()
    p.write_text(p.read_text().replace("id: 2,", "id: 2, baudrate: 1234,"))
    proc, out = check(p, "--json")
    checks = by_name(out)
    assert proc.returncode == 2
    assert not checks["files"]["ok"] and "baudrate" in checks["files"]["detail"]
    assert not checks["fixed_gripper"]["ok"] and "baudrate" in checks["fixed_gripper"]["detail"]
    assert checks["arm"]["ok"] and checks["moving_gripper"]["ok"]
