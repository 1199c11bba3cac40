"""The Dynamixel gripper through the real dynamixel-sdk against the protocol-2.0 servo emulator
(tests/peers/dynamixel_emulator.py) on a pseudo-terminal."""

from __future__ import annotations

import sys
import time

import pytest

dxl = pytest.importorskip("dynamixel_sdk")

from peers.dynamixel_emulator import DynamixelBus, Servo, crc16, wait_until  # noqa: E402

from cabletree.backends.base import GripperLimits  # noqa: E402
from cabletree.backends.real.gripper import (  # noqa: E402
    ADDR,
    CURRENT_MA_PER_UNIT,
    DynamixelGripper,
)
from cabletree.errors import HardwareError  # noqa: E402


@pytest.fixture(autouse=True)
def slow_latency_timer(monkeypatch):
    """Allow the emulator thread ~50 ms to answer (the SDK assumes a 16 ms USB latency timer;
    a Python emulator sharing a busy machine can be descheduled longer than that)."""
    import dynamixel_sdk.port_handler as ph

    monkeypatch.setattr(ph, "LATENCY_TIMER", 25)
    # and hand the GIL over quickly between the SDK's polling loop and the emulator thread
    old = sys.getswitchinterval()
    sys.setswitchinterval(0.0005)
    yield
    sys.setswitchinterval(old)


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
    # present values are read-only
    _, error = ph.write4ByteTxRx(port, 2, ADDR.present_position, 5)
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


def make_gripper(bus, **kw) -> DynamixelGripper:
    kw.setdefault("zero_offset_ticks", 1000)
    kw.setdefault("m_per_tick", 2.5e-5)
    kw.setdefault("retries", 3)
    kw.setdefault("limits", GripperLimits(max_width_m=0.08, max_current_ma=600.0))
    return DynamixelGripper(bus.port, 57600, 1, name="moving", **kw)


def test_gripper_configures_current_based_position_mode(bus):
    g = make_gripper(bus)
    try:
        s = bus.servos[1]
        assert s.mem[ADDR.operating_mode] == 5
        assert s.mem[ADDR.torque_enable] == 1
        assert s.read_raw(ADDR.current_limit, 2) == round(600.0 / CURRENT_MA_PER_UNIT)
        assert g.model_number == 1030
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
        assert wait_until(lambda: bus.read(1, ADDR.goal_position, 4) == 1000 + round(0.08 / 2.5e-5))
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
        bus.corrupt_next(2)
        assert g.width() == pytest.approx(0.02, abs=5e-5)
        bus.drop_next(3)
        assert g.width() == pytest.approx(0.02, abs=5e-5)
        assert g.comm_errors == 5
        assert g.failed is None
    finally:
        g.shutdown()


def test_exhausted_budget_is_a_clear_error_and_the_gripper_holds(bus):
    g = make_gripper(bus, retries=2)
    try:
        g.command_width(0.015)
        assert wait_until(lambda: abs(g.width() - 0.015) < 5e-5, timeout_s=3.0)
        goal_before = bus.read(1, ADDR.goal_position, 4)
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
    finally:
        g.shutdown()


def test_dead_servo_is_reported_at_connect_naming_port_and_id(bus):
    bus.servos[1].dead = True
    with pytest.raises(HardwareError, match=f"id 1 on {bus.port}.*ping"):
        make_gripper(bus, retries=1)


def test_missing_port_is_a_clear_error():
    with pytest.raises(HardwareError, match="/dev/does-not-exist"):
        DynamixelGripper("/dev/does-not-exist", 57600, 1)


def test_two_grippers_share_one_bus(bus):
    a = make_gripper(bus)
    b = DynamixelGripper(bus.port, 57600, 2, name="fixed", zero_offset_ticks=1000,
                         m_per_tick=2.5e-5)
    try:
        a.command_width(0.01)
        b.command_width(0.03)
        assert wait_until(lambda: bus.read(1, ADDR.goal_position, 4) == 1400)
        assert wait_until(lambda: bus.read(2, ADDR.goal_position, 4) == 2200)
        a.shutdown()
        b.width()  # the port stays open for the other gripper
    finally:
        a.shutdown()
        b.shutdown()
