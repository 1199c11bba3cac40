"""The Dynamixel gripper through the real dynamixel-sdk against the protocol-2.0 servo emulator
(tests/peers/dynamixel_emulator.py) on a pseudo-terminal."""

from __future__ import annotations

import importlib.util
import os
import time
import warnings
from pathlib import Path

import pytest

dxl = pytest.importorskip("dynamixel_sdk")

from peers.dynamixel_emulator import (  # noqa: E402
    INPUT_VOLTAGE,
    OVERLOAD,
    REBOOT,
    SYNC_READ,
    SYNC_WRITE,
    DynamixelBus,
    Servo,
    crc16,
    patient_sdk,
    wait_until,
)

from cabletree.backends.base import GripperLimits  # noqa: E402
from cabletree.backends.real.config import load_hardware  # noqa: E402
from cabletree.backends.real.gripper import (  # noqa: E402
    ADDR,
    CURRENT_MA_PER_UNIT,
    STATE_MAX_AGE_S,
    STATE_MAX_REUSES,
    BusTimingWarning,
    DynamixelGripper,
    adapter_latency_timer_ms,
    describe_hardware_error,
    grip_cycle_estimate_s,
    open_bus,
    open_port,
    reboot_servo,
)
from cabletree.errors import CabletreeError, ConfigError, HardwareError  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(autouse=True)
def slow_latency_timer(monkeypatch):
    """Allow the emulator thread ~50 ms to answer (the SDK assumes a 16 ms USB latency timer;
    a Python emulator sharing a busy machine can be descheduled longer than that)."""
    with patient_sdk(monkeypatch):
        yield


@pytest.fixture
def bus():
    b = DynamixelBus([Servo(1, 2048), Servo(2, 1000)])
    yield b
    b.close()


@pytest.fixture
def sdk(bus):
    port = dxl.PortHandler(bus.port)
    assert port.openPort() and port.setBaudRate(57600)
    yield port, dxl.PacketHandler(2.0)
    port.closePort()


def stale() -> None:
    """Let every cached state expire."""
    time.sleep(2 * STATE_MAX_AGE_S)


# ----------------------------------------------------------------------------- the emulator


def test_crc_matches_the_sdk():
    ph = dxl.PacketHandler(2.0)
    for data in (b"\xff\xff\xfd\x00\x01\x03\x00\x01", bytes(range(256)), b"\x00" * 7):
        assert crc16(data) == ph.updateCRC(0, list(data), len(data))


def test_ping_reports_the_xm430_model(sdk):
    port, ph = sdk
    model, result, error = ph.ping(port, 1)
    assert (result, error) == (dxl.COMM_SUCCESS, 0)
    assert model == 1030
    _, result, _ = ph.ping(port, 7)  # nobody there
    assert result == dxl.COMM_RX_TIMEOUT


def test_read_and_write_round_trip(sdk, bus):
    port, ph = sdk
    assert ph.write4ByteTxRx(port, 2, ADDR.profile_velocity, 77) == (dxl.COMM_SUCCESS, 0)
    value, result, error = ph.read4ByteTxRx(port, 2, ADDR.profile_velocity)
    assert (value, result, error) == (77, dxl.COMM_SUCCESS, 0)
    assert bus.servos[1].read_raw(ADDR.profile_velocity, 4) == 0  # the other servo untouched
    # present values and Hardware Error Status are read-only
    _, error = ph.write4ByteTxRx(port, 2, ADDR.present_position, 5)
    assert error & 0x7F == 7
    _, error = ph.write1ByteTxRx(port, 2, ADDR.hardware_error_status, 0)
    assert error & 0x7F == 7


def test_eeprom_is_locked_while_torque_is_on(sdk, bus):
    port, ph = sdk
    assert ph.write1ByteTxRx(port, 1, ADDR.operating_mode, 5) == (dxl.COMM_SUCCESS, 0)
    assert ph.write1ByteTxRx(port, 1, ADDR.torque_enable, 1) == (dxl.COMM_SUCCESS, 0)
    result, error = ph.write1ByteTxRx(port, 1, ADDR.operating_mode, 3)
    assert result == dxl.COMM_SUCCESS and error & 0x7F == 7  # access error
    assert bus.servos[1].mem[ADDR.operating_mode] == 5
    assert ph.write1ByteTxRx(port, 1, ADDR.torque_enable, 0) == (dxl.COMM_SUCCESS, 0)
    assert ph.write1ByteTxRx(port, 1, ADDR.operating_mode, 3) == (dxl.COMM_SUCCESS, 0)


def test_indirect_data_maps_remote_addresses(sdk, bus):
    port, ph = sdk
    # Indirect Data 1..4 -> Present Position, 5 -> Torque Enable, 6..9 -> Goal Position
    entries = [132, 133, 134, 135, 64, 116, 117, 118, 119]
    data = [b for a in entries for b in a.to_bytes(2, "little")]
    assert ph.writeTxRx(port, 1, ADDR.indirect_address_1, len(data), data) == (0, 0)
    raw, result, error = ph.readTxRx(port, 1, ADDR.indirect_data_1, 5)
    assert (result, error) == (0, 0)
    assert int.from_bytes(bytes(raw[:4]), "little") == 2048 and raw[4] == 0
    # writing through Indirect Data writes the mapped address
    goal = list((2100).to_bytes(4, "little"))
    assert ph.writeTxRx(port, 1, ADDR.indirect_data_1 + 5, 4, goal) == (0, 0)
    assert bus.servos[1].read_raw(ADDR.goal_position, 4) == 2100
    # a read-only target stays read-only through Indirect Data
    _, error = ph.write1ByteTxRx(port, 1, ADDR.indirect_data_1, 0)
    assert error & 0x7F == 7
    # the entries are locked while torque is on; EEPROM addresses cannot be mapped
    assert ph.write1ByteTxRx(port, 1, ADDR.torque_enable, 1) == (0, 0)
    _, error = ph.write2ByteTxRx(port, 1, ADDR.indirect_address_1, 126)
    assert error & 0x7F == 7
    assert bus.servos[1].read_raw(ADDR.indirect_address_1, 2) == 132
    assert ph.write1ByteTxRx(port, 1, ADDR.torque_enable, 0) == (0, 0)
    _, error = ph.write2ByteTxRx(port, 1, ADDR.indirect_address_1, 11)
    assert error & 0x7F == 4


def test_sync_write_then_sync_read(sdk, bus):
    port, ph = sdk
    for i in (1, 2):
        assert ph.write1ByteTxRx(port, i, ADDR.torque_enable, 1) == (dxl.COMM_SUCCESS, 0)
    writer = dxl.GroupSyncWrite(port, ph, ADDR.goal_position, 4)
    goals = {1: 2100, 2: 950}
    for i, g in goals.items():
        assert writer.addParam(i, list(g.to_bytes(4, "little")))
    assert writer.txPacket() == dxl.COMM_SUCCESS
    assert wait_until(lambda: all(bus.read(i, ADDR.present_position, 4) == g
                                  for i, g in goals.items()))
    reader = dxl.GroupSyncRead(port, ph, ADDR.present_position, 4)
    for i in goals:
        reader.addParam(i)
    assert reader.txRxPacket() == dxl.COMM_SUCCESS
    assert {i: reader.getData(i, ADDR.present_position, 4) for i in goals} == goals


def test_bad_crc_and_missing_reply_are_reported_by_the_sdk(sdk, bus):
    port, ph = sdk
    bus.corrupt_next(1)
    _, result, _ = ph.read4ByteTxRx(port, 1, ADDR.present_position)
    assert result == dxl.COMM_RX_CORRUPT
    bus.drop_next(1)
    _, result, _ = ph.read4ByteTxRx(port, 1, ADDR.present_position)
    assert result == dxl.COMM_RX_TIMEOUT
    _, result, _ = ph.read4ByteTxRx(port, 1, ADDR.present_position)
    assert result == dxl.COMM_SUCCESS


def test_a_latched_overload_shuts_the_servo_down(sdk, bus):
    port, ph = sdk
    assert ph.write1ByteTxRx(port, 1, ADDR.torque_enable, 1) == (0, 0)
    assert ph.write4ByteTxRx(port, 1, ADDR.goal_position, 2400) == (0, 0)
    bus.latch(1, OVERLOAD)
    value, result, error = ph.read1ByteTxRx(port, 1, ADDR.hardware_error_status)
    assert (value, result) == (OVERLOAD, 0) and error == 0x80  # the Alert bit
    assert bus.servos[1].mem[ADDR.torque_enable] == 0
    stopped = bus.read(1, ADDR.present_position, 4)
    time.sleep(0.1)
    assert bus.read(1, ADDR.present_position, 4) == stopped  # the motor is not driven
    # torque cannot be switched on again until a reboot
    assert ph.write1ByteTxRx(port, 1, ADDR.torque_enable, 1) == (0, 0x80)
    assert bus.servos[1].mem[ADDR.torque_enable] == 0
    # the other servo is fine
    assert ph.read1ByteTxRx(port, 2, ADDR.hardware_error_status) == (0, 0, 0)


def test_reboot_clears_the_error_keeps_the_position_and_restores_ram(sdk, bus):
    port, ph = sdk
    assert ph.write2ByteTxRx(port, 1, ADDR.indirect_address_1, 132) == (0, 0)
    assert ph.write1ByteTxRx(port, 1, ADDR.operating_mode, 5) == (0, 0)
    bus.servos[1].position = 1234.0
    bus.latch(1, OVERLOAD)
    bus.boot_s = 0.2
    assert ph.reboot(port, 1) == (0, 0x80)  # answered before it restarts
    _, result, _ = ph.ping(port, 1)
    assert result == dxl.COMM_RX_TIMEOUT  # booting
    assert wait_until(lambda: ph.ping(port, 1)[1] == dxl.COMM_SUCCESS, 1.0)
    s = bus.servos[1]
    assert s.mem[ADDR.hardware_error_status] == 0 and s.mem[ADDR.torque_enable] == 0
    assert s.read_raw(ADDR.present_position, 4) == 1234
    assert s.read_raw(ADDR.goal_position, 4) == 1234
    assert s.read_raw(ADDR.indirect_address_1, 2) == 224  # RAM back to initial values
    assert s.mem[ADDR.operating_mode] == 5  # EEPROM kept
    assert ph.ping(port, 1)[2] == 0  # no Alert bit any more


def _timed(fn, n: int = 5) -> float:
    best = float("inf")
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def test_the_emulator_models_latency_and_byte_times(sdk, bus):
    port, ph = sdk
    bus.latency_ms = 40.0
    assert _timed(lambda: ph.ping(port, 1)) >= 0.040
    bus.latency_ms = 1.0
    assert _timed(lambda: ph.ping(port, 1)) < 0.030
    # 100 more bytes at 57600 baud: 17.4 ms more on the wire
    short = _timed(lambda: ph.readTxRx(port, 1, 0, 1))
    long = _timed(lambda: ph.readTxRx(port, 1, 0, 101))
    assert long - short >= 0.015
    bus.return_delay_us = 0
    assert bus.servos[1].mem[ADDR.return_delay_time] == 0 and bus.return_delay_us == 0
    bus.return_delay_us = 500
    assert bus.servos[2].mem[ADDR.return_delay_time] == 250


# ----------------------------------------------------------------------------- the gripper


LIMITS = GripperLimits(max_width_m=0.07, max_current_ma=600.0)  # 1000 .. 3800 ticks


def make_gripper(bus, dxl_id: int = 1, name: str = "moving", **kw) -> DynamixelGripper:
    kw.setdefault("zero_offset_ticks", 1000)
    kw.setdefault("m_per_tick", 2.5e-5)
    kw.setdefault("retries", 3)
    kw.setdefault("limits", LIMITS)
    return DynamixelGripper(bus.port, 57600, dxl_id, name=name, **kw)


def test_gripper_configures_current_based_position_mode(bus):
    g = make_gripper(bus)
    try:
        s = bus.servos[1]
        assert s.mem[ADDR.operating_mode] == 5
        assert s.mem[ADDR.torque_enable] == 1
        assert s.read_raw(ADDR.current_limit, 2) == round(600.0 / CURRENT_MA_PER_UNIT)
        assert s.read_raw(ADDR.goal_position, 4) == 2048  # connecting moves nothing
        assert g.model_number == 1030
        # the state block through Indirect Data 1..12, the goal through 13..18
        entries = [s.read_raw(ADDR.indirect_address_1 + 2 * k, 2) for k in range(18)]
        assert entries == [64, 70, 126, 127, 128, 129, 130, 131, 132, 133, 134, 135,
                           102, 103, 116, 117, 118, 119]
    finally:
        g.shutdown()


def test_width_maps_through_the_calibration_constants(bus):
    g = make_gripper(bus)
    try:
        sent = g.command_width(0.02, current_ma=300.0)
        assert sent == 0.02
        # sync write has no reply: wait for the bus thread to apply it
        assert wait_until(lambda: bus.read(1, ADDR.goal_position, 4) == 1000 + round(0.02 / 2.5e-5))
        assert bus.read(1, ADDR.goal_current, 2) == round(300.0 / CURRENT_MA_PER_UNIT)
        assert wait_until(lambda: abs(g.width() - 0.02) < 2.5e-5, timeout_s=3.0)
        # the shared limits clamp: beyond max width -> max width ticks
        g.command_width(0.5)
        assert wait_until(lambda: bus.read(1, ADDR.goal_position, 4) == 1000 + round(0.07 / 2.5e-5))
    finally:
        g.shutdown()


def test_negative_m_per_tick_for_mirrored_mechanisms(bus):
    g = make_gripper(bus, zero_offset_ticks=3000, m_per_tick=-2.5e-5)
    try:
        g.command_width(0.01)
        assert wait_until(lambda: bus.read(1, ADDR.goal_position, 4) == 3000 - 400)
        assert g.ticks_to_width(g.width_to_ticks(0.033)) == pytest.approx(0.033, abs=2.5e-5)
    finally:
        g.shutdown()


def test_current_limit_is_the_squeeze_force(bus):
    g = make_gripper(bus)
    try:
        g.command_width(0.03, current_ma=400.0)
        assert wait_until(lambda: abs(g.width() - 0.03) < 5e-5, timeout_s=3.0)
        bus.servos[1].block_at_ticks = 1000 + 0.01 / 2.5e-5  # an object 10 mm wide
        g.close(current_ma=250.0)
        assert wait_until(lambda: abs(g.width() - 0.01) < 5e-5, timeout_s=3.0)
        expected = round(250 / CURRENT_MA_PER_UNIT) * CURRENT_MA_PER_UNIT
        # the servo reports the limit once it pushes on the object (a poll, not a fixed wait)
        wait_until(lambda: abs(abs(g.current_ma()) - expected) <= 3.0, timeout_s=2.0)
        assert abs(g.current_ma()) == pytest.approx(expected, abs=3.0)
    finally:
        g.shutdown()


def test_communication_errors_within_the_budget_are_survived(bus):
    g = make_gripper(bus, retries=3)
    try:
        g.command_width(0.02)
        assert wait_until(lambda: abs(g.width() - 0.02) < 5e-5, timeout_s=3.0)
        stale()
        bus.corrupt_next(2)
        assert g.width() == pytest.approx(0.02, abs=5e-5)
        stale()
        bus.drop_next(3)
        assert g.width() == pytest.approx(0.02, abs=5e-5)
        assert g.comm_errors == 5
        assert g.failed is None and g.fault is None
    finally:
        g.shutdown()


def test_exhausted_budget_is_a_clear_error_and_the_gripper_holds(bus):
    g = make_gripper(bus, retries=2)
    try:
        g.command_width(0.015)
        assert wait_until(lambda: abs(g.width() - 0.015) < 5e-5, timeout_s=3.0)
        goal_before = bus.read(1, ADDR.goal_position, 4)
        stale()
        bus.drop_next(3)
        t0 = time.monotonic()
        with pytest.raises(HardwareError, match=r"moving gripper \(Dynamixel id 1 on .*no status "
                                                r"packet.* after 3 attempts"):
            g.width()
        assert time.monotonic() - t0 < 1.0  # bounded: 3 packet timeouts
        assert g.failed is not None
        # safe state: the servo keeps its last goal and keeps holding; hold() (what a
        # backend's safe stop calls) does not raise a second error for the dead bus
        bus.drop_next(100)
        g.hold()
        assert bus.read(1, ADDR.goal_position, 4) == goal_before
        assert bus.servos[1].mem[ADDR.torque_enable] == 1
        with pytest.raises(HardwareError):  # a new target is still an error
            g.command_width(0.03, 100.0)
        assert bus.read(1, ADDR.goal_position, 4) == goal_before
    finally:
        g.shutdown()


def test_dead_servo_is_reported_at_connect_naming_port_and_id(bus):
    bus.servos[1].dead = True
    with pytest.raises(HardwareError, match=f"id 1 on {bus.port}.*ping"):
        make_gripper(bus, retries=1)


def test_missing_port_is_a_clear_error():
    with pytest.raises(HardwareError, match="/dev/does-not-exist"):
        DynamixelGripper("/dev/does-not-exist", 57600, 1)


def test_default_calibration_fits_one_turn(bus):
    g = DynamixelGripper(bus.port, 57600, 1)  # Servo 1 at 2048
    try:
        assert g.calibrated_ticks == (50.0, 4050.0)
        g.command_width(g.limits.max_width_m)
        assert wait_until(lambda: bus.read(1, ADDR.goal_position, 4) == 4050)
    finally:
        g.shutdown()


# ----------------------------------------------------------------------------- one bus


def test_two_grippers_share_one_bus(bus):
    a = make_gripper(bus)
    b = make_gripper(bus, 2, "fixed")
    try:
        assert a._bus is b._bus and open_port(bus.port, 57600) is a._bus.handler
        a._bus.release()  # the extra user open_port added
        a.command_width(0.01)
        b.command_width(0.03)
        assert wait_until(lambda: bus.read(1, ADDR.goal_position, 4) == 1400)
        assert wait_until(lambda: bus.read(2, ADDR.goal_position, 4) == 2200)
        a.shutdown()
        b.width()  # the port stays open for the other gripper
    finally:
        a.shutdown()
        b.shutdown()


def test_one_sync_read_serves_both_grippers_within_the_max_age(bus):
    a = make_gripper(bus)
    b = make_gripper(bus, 2, "fixed")
    try:
        stale()
        reads = bus.count(SYNC_READ)
        wa, wb, ca = a.width(), b.width(), a.current_ma()
        wb2 = b.width()
        assert bus.count(SYNC_READ) == reads + 1  # one transaction for four calls
        assert wa == pytest.approx(a.ticks_to_width(2048)) and wb == wb2 == pytest.approx(0.0)
        assert ca == 0.0
        # the instruction names both servos: one SYNC READ packet, not one per gripper
        assert bus.received[-1] == (0xFE, SYNC_READ)
        stale()
        a.width()
        assert bus.count(SYNC_READ) == reads + 2  # older than the max age: read again
        # a goal write makes its servo's state stale: the next goal follows a new read
        writes = bus.count(SYNC_WRITE)
        a.command_width(0.02)
        b.width()  # still fresh for the other servo
        assert bus.count(SYNC_READ) == reads + 2
        a.command_width(0.021)
        assert bus.count(SYNC_READ) == reads + 3
        assert wait_until(lambda: bus.count(SYNC_WRITE) == writes + 2)
        # one read serves at most STATE_MAX_REUSES later calls, however fast they come
        stale()
        for _ in range(2 * (STATE_MAX_REUSES + 1)):
            b.width()
        assert bus.count(SYNC_READ) == reads + 5
    finally:
        a.shutdown()
        b.shutdown()


def test_one_silent_servo_does_not_blind_the_other(bus):
    a = make_gripper(bus, retries=1)
    b = make_gripper(bus, 2, "fixed", retries=1)
    try:
        bus.servos[1].dead = True
        stale()
        with pytest.raises(HardwareError, match=r"id 1 .*no status packet"):
            a.width()
        assert b.width() == pytest.approx(0.0)  # its status packet came after the silent one
        assert b.comm_errors == 0
    finally:
        a.shutdown()
        b.shutdown()


def test_a_port_is_open_at_one_rate(bus):
    a = make_gripper(bus)
    try:
        with pytest.raises(HardwareError, match=f"{bus.port}: open at 57600 baud, asked for "
                                                "1000000"):
            DynamixelGripper(bus.port, 1000000, 2, LIMITS, "fixed", zero_offset_ticks=1000)
        shared = open_bus(bus.port, 57600)
        assert shared.users == 2
        shared.release()
    finally:
        a.shutdown()


# ----------------------------------------------------------------------------- faults


def test_hardware_error_bits_are_decoded():
    assert describe_hardware_error(0) == "none"
    assert describe_hardware_error(0x20) == "overload (bit 5)"
    assert describe_hardware_error(0x3D) == ("input voltage (bit 0), overheating (bit 2), "
                                             "motor encoder (bit 3), electrical shock (bit 4), "
                                             "overload (bit 5)")


@pytest.mark.parametrize("loop", ["command_width", "width"])
def test_a_latched_overload_is_raised_within_5_calls(bus, loop):
    g = make_gripper(bus)
    try:
        g.command_width(0.03, 300.0)
        for _ in range(3):
            g.command_width(0.03) if loop == "command_width" else g.width()
        bus.latch(1, OVERLOAD)
        position = bus.read(1, ADDR.present_position, 4)
        writes = bus.count(SYNC_WRITE)
        raised = None
        for i in range(5):
            try:
                g.command_width(0.03 + 0.001 * i) if loop == "command_width" else g.width()
            except CabletreeError as exc:
                raised = (i, exc)
                break
        assert raised is not None, "no error within 5 calls"
        _, exc = raised
        assert isinstance(exc, HardwareError)
        msg = str(exc)
        assert f"Dynamixel id 1 on {bus.port}" in msg and "overload (bit 5)" in msg
        assert "reboot" in msg.lower()
        # the gripper refuses everything from now on, sending nothing
        n = bus.count(SYNC_WRITE)
        for call in (lambda: g.command_width(0.01), g.width, g.current_ma, g.hold, g.open):
            with pytest.raises(HardwareError, match="refuses further commands"):
                call()
        time.sleep(0.05)
        assert bus.count(SYNC_WRITE) == n <= writes + 1
        assert g.fault is not None and "overload" in g.fault
        # and the servo does not move: it switched its torque off
        assert bus.servos[1].mem[ADDR.torque_enable] == 0
        assert bus.read(1, ADDR.present_position, 4) == position
    finally:
        g.shutdown()


def test_a_non_shutdown_error_is_raised_too(bus):
    g = make_gripper(bus)
    try:
        bus.latch(1, INPUT_VOLTAGE)  # not a Shutdown bit: the servo keeps its torque
        assert bus.servos[1].mem[ADDR.torque_enable] == 1
        stale()
        with pytest.raises(HardwareError, match=r"id 1 .*input voltage \(bit 0\)"):
            g.width()
    finally:
        g.shutdown()


def test_torque_off_while_expected_on_is_raised(bus):
    g = make_gripper(bus)
    try:
        g.command_width(0.02)
        bus.servos[1].mem[ADDR.torque_enable] = 0  # switched off by something else
        with pytest.raises(HardwareError, match=r"id 1 on .*Torque Enable reads 0"):
            g.command_width(0.025)
        with pytest.raises(HardwareError, match="refuses further commands"):
            g.width()
    finally:
        g.shutdown()


def test_a_servo_rebooted_under_a_connected_gripper_is_raised(bus):
    g = make_gripper(bus)
    try:
        g.command_width(0.02)
        reboot_servo(bus.port, 57600, 1)
        with pytest.raises(HardwareError, match="Torque Enable reads 0"):
            g.width()
    finally:
        g.shutdown()


def test_a_latched_error_at_connect_is_raised_with_its_bits(bus):
    bus.latch(2, OVERLOAD)
    with pytest.raises(HardwareError, match=r"fixed gripper \(Dynamixel id 2 on .*Alert bit.*"
                                            r"overload \(bit 5\)"):
        make_gripper(bus, 2, "fixed")
    assert bus.servos[2].writes == []  # nothing was configured


# ----------------------------------------------------------------------------- reboot


def test_reboot_servo_clears_a_latched_overload(bus):
    bus.servos[1].position = 1500.0
    bus.latch(1, OVERLOAD)
    line = reboot_servo(bus.port, 57600, 1)
    assert "\n" not in line
    assert line.startswith(f"Dynamixel id 1 on {bus.port}: XM430-W210 1030 answered")
    assert "overload (bit 5) before, none after; torque off" in line
    assert bus.count(REBOOT) == 1
    s = bus.servos[1]
    assert s.mem[ADDR.hardware_error_status] == 0 and s.mem[ADDR.torque_enable] == 0
    assert s.read_raw(ADDR.present_position, 4) == 1500
    g = make_gripper(bus)  # and the gripper connects again
    try:
        assert g.width() == pytest.approx(g.ticks_to_width(1500))
    finally:
        g.shutdown()


def test_reboot_servo_failures_name_port_and_id(bus):
    bus.servos[2].dead = True
    with pytest.raises(HardwareError, match=f"Dynamixel id 2 on {bus.port}: no answer"):
        reboot_servo(bus.port, 57600, 2)
    bus.boot_s = 5.0  # never back within the wait
    t0 = time.monotonic()
    with pytest.raises(HardwareError, match=f"id 1 on {bus.port}: no answer to a ping within "
                                            "0.3 s after REBOOT"):
        reboot_servo(bus.port, 57600, 1, timeout_s=0.3)
    assert time.monotonic() - t0 < 1.5
    with pytest.raises(HardwareError, match="/dev/does-not-exist"):
        reboot_servo("/dev/does-not-exist", 57600, 1)


# ----------------------------------------------------------------------------- one turn


def test_a_calibration_beyond_one_turn_is_refused():
    with pytest.raises(ValueError, match=r"ticks 2048\.\.6048 .*outside one turn 0\.\.4095"):
        DynamixelGripper("/dev/does-not-exist", 57600, 1, zero_offset_ticks=2048,
                         m_per_tick=2.5e-5)


@pytest.mark.parametrize(("position", "ok"), [(3800, True), (3930, True), (3950, False),
                                              (900, True), (850, False), (5000, False)])
def test_connect_refuses_a_position_outside_the_calibrated_range(position, ok):
    b = DynamixelBus([Servo(1, position)])
    try:
        if ok:
            make_gripper(b).shutdown()
            return
        with pytest.raises(HardwareError) as info:
            make_gripper(b)
        msg = str(info.value)
        assert f"Dynamixel id 1 on {b.port}" in msg
        assert f"present position {position} ticks" in msg
        assert "calibrated range 1000..3800 ticks" in msg and "accepted 860..3940" in msg
        assert b.servos[1].writes == []  # left untouched
    finally:
        b.close()


GRIPPERS = """\
arm: {{host: 127.0.0.2}}
moving_gripper: {{port: /dev/ttyUSB0, id: 1, {moving}}}
fixed_gripper: {{port: /dev/ttyUSB0, id: 2}}
sensors: {{moving: {{source: 0}}}}
"""


@pytest.mark.parametrize(("moving", "field", "words"), [
    ("zero_offset_ticks: 1850, m_per_tick: 2.4e-5", "moving_gripper.m_per_tick",
     ["max_width_m 0.1 m maps to tick 6017", "min_width_m 0 m maps to tick 1850",
      "spans 4167 ticks, more than one turn"]),
    ("zero_offset_ticks: 3000, max_width_m: 0.05", "moving_gripper.zero_offset_ticks",
     ["max_width_m 0.05 m maps to tick 5000", "spans 2000 ticks, within one turn"]),
    ("zero_offset_ticks: 100, m_per_tick: -2.5e-5, max_width_m: 0.01",
     "moving_gripper.zero_offset_ticks", ["max_width_m 0.01 m maps to tick -300"]),
])
def test_the_hardware_file_keeps_the_calibration_within_one_turn(tmp_path, moving, field,
                                                                  words):
    p = tmp_path / "hw.yaml"
    p.write_text(GRIPPERS.format(moving=moving))
    with pytest.raises(ConfigError) as info:
        load_hardware(p)
    msg = str(info.value)
    assert f"'{field}'" in msg and msg.startswith(f"{p}:2:")
    for w in words:
        assert w in msg


def test_hardware_file_calibrations_that_fit(tmp_path):
    p = tmp_path / "hw.yaml"
    mirrored = "zero_offset_ticks: 4000, m_per_tick: -2.5e-5, max_width_m: 0.1"
    for moving, zero in (("max_width_m: 0.1", 50.0), (mirrored, 4000.0)):
        p.write_text(GRIPPERS.format(moving=moving))
        cfg = load_hardware(p)
        assert cfg.moving_gripper.zero_offset_ticks == zero
        assert cfg.fixed_gripper.zero_offset_ticks == 50.0


def test_the_example_grippers_fit_one_turn():
    import yaml

    doc = yaml.safe_load((ROOT / "examples" / "hardware.yaml").read_text())
    for key in ("moving_gripper", "fixed_gripper"):
        g = doc[key]
        for w in (g.get("min_width_m", 0.0), g.get("max_width_m", 0.1)):
            assert 0 <= g["zero_offset_ticks"] + w / g["m_per_tick"] <= 4095


# ----------------------------------------------------------------------------- bus timing


def _fake_sysfs(root: Path, device: str, latency_ms: int) -> None:
    d = root / "bus" / "usb-serial" / "devices" / os.path.basename(os.path.realpath(device))
    d.mkdir(parents=True)
    (d / "latency_timer").write_text(f"{latency_ms}\n")


def test_the_latency_timer_is_read_through_symlinks(tmp_path, bus):
    link = tmp_path / "dev" / "serial" / "by-id" / "usb-FTDI_FT232R_USB_UART-if00-port0"
    link.parent.mkdir(parents=True)
    link.symlink_to(bus.port)
    root = tmp_path / "sys"
    assert adapter_latency_timer_ms(str(link), root) is None
    _fake_sysfs(root, bus.port, 16)
    assert adapter_latency_timer_ms(str(link), root) == 16
    assert adapter_latency_timer_ms(bus.port, root) == 16


def test_a_slow_bus_is_warned_about_at_connect(tmp_path, bus):
    _fake_sysfs(tmp_path, bus.port, 16)
    with pytest.warns(BusTimingWarning) as record:
        g = make_gripper(bus, sysfs_root=tmp_path)
    try:
        msg = str(record[0].message)
        assert bus.port in msg and "16 ms" in msg and "500 us" in msg
        assert f"{g.cycle_estimate_s * 1e3:.1f} ms" in msg
        assert "1000000 baud" in msg and "Return Delay Time 0" in msg and "latency_timer" in msg
        assert (g.latency_timer_ms, g.return_delay_us) == (16, 500)
        assert g.cycle_estimate_s == pytest.approx(grip_cycle_estimate_s(57600, 16, 500))
        assert g.cycle_estimate_s > 1 / 60
    finally:
        g.shutdown()


def test_a_fast_bus_connects_without_a_warning(tmp_path):
    b = DynamixelBus([Servo(1, 2048)], baudrate=1000000, latency_ms=1.0)
    b.return_delay_us = 0
    _fake_sysfs(tmp_path, b.port, 1)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            g = DynamixelGripper(b.port, 1000000, 1, LIMITS, zero_offset_ticks=1000,
                                 sysfs_root=tmp_path)
        assert (g.latency_timer_ms, g.return_delay_us) == (1, 0)
        assert g.cycle_estimate_s == pytest.approx((62 + 21) * 10 / 1e6 + 1e-3)
        g.shutdown()
    finally:
        b.close()


def test_the_estimate_counts_bytes_latency_and_return_delays():
    # 2 servos: SYNC READ 16 + 2 x 23 bytes, SYNC WRITE 21 bytes
    assert grip_cycle_estimate_s(57600, None, 0) == pytest.approx(83 * 10 / 57600)
    assert grip_cycle_estimate_s(1000000, 16, 500) == pytest.approx(83e-5 + 0.016 + 0.001)


def test_the_bus_timing_tool_measures_one_read_and_one_write_a_cycle():
    spec = importlib.util.spec_from_file_location("bus_timing", ROOT / "tools" / "bus_timing.py")
    tool = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tool)
    r = tool.measure_grip_cycle(1000000, 1.0, 0.0, repeats=8)
    assert (r["reads"], r["writes"], r["errors"]) == (1.0, 1.0, 0)
    assert r["computed_ms"] == pytest.approx(1.83)
    assert r["median_ms"] >= 0.9 * r["computed_ms"]
    text = tool.report("python tools/bus_timing.py --repeats 8", [r], [r], [], 8, 1.0)
    assert text.splitlines()[0] == "Command: `python tools/bus_timing.py --repeats 8`"
    assert "| 1000000 | 1 ms |" in text
    assert 'ATTR{latency_timer}="1"' in text
