"""BNO055: pure decoding (datasheet worked values), the register emulator, and the driver over I2C.

Everything time-dependent runs on a VirtualClock, so the 650/850 ms boot waits cost no real time.
"""

from __future__ import annotations

import errno
import math
import struct

import numpy as np
import pytest

from drivers.bno055 import (
    BNO055,
    accel_m_s2_from_raw,
    calibration_from_stat,
    check_quaternion,
    check_temperature,
    euler_deg_from_raw,
    gyro_rad_s_from_raw,
    int16s_from_raw,
    mag_ut_from_raw,
    quaternion_wxyz_from_raw,
    temperature_c_from_raw,
)
from drivers.bno055_registers import (
    ANY_TO_CONFIG_S,
    BURST_LENGTH,
    BURST_START,
    CONFIG_TO_ANY_S,
    RESET_TIME_S,
    OperationMode,
)
from drivers.bno055_transport import BNO055I2C
from drivers.errors import ChipIOError, ChipNotFound, CorruptReading, NotReady
from sim.chips.bno055 import FakeBNO055
from sim.clock import VirtualClock
from sim.fakebus import FakeBus

ADDR = 0x28
PROFILE = bytes(range(1, 23))  # 22 distinct calibration bytes


def i16(*values: int) -> bytes:
    return struct.pack(f"<{len(values)}h", *values)


# -- pure decoding: docs/hardware.md §11 oracles ---------------------------------------------------
def test_euler_raw_2880_is_180_deg() -> None:
    assert euler_deg_from_raw(i16(2880, -1440, 16)) == (180.0, -90.0, 1.0)


def test_quaternion_raw_16384_is_one() -> None:
    assert quaternion_wxyz_from_raw(i16(16384, 0, -8192, 0)) == (1.0, 0.0, -0.5, 0.0)


def test_gyro_raw_16_is_one_dps_in_rad_s() -> None:
    x, y, z = gyro_rad_s_from_raw(i16(16, -32, 0))
    assert x == pytest.approx(0.0174533, abs=1e-7)
    assert y == pytest.approx(-0.0349066, abs=1e-7)
    assert z == 0.0


def test_accel_mag_temperature_scales() -> None:
    assert accel_m_s2_from_raw(i16(981, -100, 1)) == (9.81, -1.0, 0.01)
    assert mag_ut_from_raw(i16(16, -800, 0)) == (1.0, -50.0, 0.0)
    assert temperature_c_from_raw(0x19) == 25.0
    assert temperature_c_from_raw(0xE7) == -25.0  # int8


def test_calib_stat_decoding() -> None:
    assert calibration_from_stat(0xFF) == {"sys": 3, "gyro": 3, "accel": 3, "mag": 3}
    assert calibration_from_stat(0x3C) == {"sys": 0, "gyro": 3, "accel": 3, "mag": 0}
    assert calibration_from_stat(0b01_10_00_11) == {"sys": 1, "gyro": 2, "accel": 0, "mag": 3}


def test_decoders_refuse_bad_input() -> None:
    with pytest.raises(ValueError, match="expected 6 bytes"):
        int16s_from_raw(b"\x00" * 5, 3)
    with pytest.raises(ValueError, match="one byte"):
        calibration_from_stat(256)


def test_validators() -> None:
    check_quaternion((1.0, 0.0, 0.0, 0.0), 0.01)
    with pytest.raises(CorruptReading, match="norm"):
        check_quaternion((1.02, 0.0, 0.0, 0.0), 0.01)
    with pytest.raises(NotReady, match="all zero"):
        check_quaternion((0.0, 0.0, 0.0, 0.0), 0.01)
    check_temperature(25.0, 24.0)
    with pytest.raises(CorruptReading, match="outside"):
        check_temperature(25.0 - 128, None)  # 25 C with bit 7 set
    with pytest.raises(CorruptReading, match="128"):
        check_temperature(-40.0, 88.0)


# -- fixtures --------------------------------------------------------------------------------------
@pytest.fixture
def clock() -> VirtualClock:
    return VirtualClock()


@pytest.fixture
def bus(clock: VirtualClock) -> FakeBus:
    return FakeBus(clock, speed_hz=400_000)


@pytest.fixture
def chip(clock: VirtualClock, bus: FakeBus) -> FakeBNO055:
    return bus.attach(FakeBNO055(clock))


@pytest.fixture
def imu(clock: VirtualClock, bus: FakeBus, chip: FakeBNO055) -> BNO055:
    dev = BNO055(BNO055I2C(bus, ADDR), clock=clock)
    dev.begin()
    return dev


# -- the emulator on its own -----------------------------------------------------------------------
def test_emulator_nacks_while_booting_then_shows_identity(
    clock: VirtualClock, bus: FakeBus, chip: FakeBNO055
) -> None:
    with pytest.raises(OSError) as err:
        bus.read_byte_data(ADDR, 0x00)
    assert err.value.errno == errno.EREMOTEIO
    clock.advance(RESET_TIME_S)
    assert bytes(bus.read_i2c_block_data(ADDR, 0x00, 7)) == bytes.fromhex("A0FB320F110315")


def test_emulator_page_switch(clock: VirtualClock, bus: FakeBus, chip: FakeBNO055) -> None:
    clock.advance(1.0)
    bus.write_byte_data(ADDR, 0x07, 1)  # page 1
    bus.write_byte_data(ADDR, 0x08, 0x0D)  # ACC_CONFIG (CONFIG mode: writable)
    assert bus.read_byte_data(ADDR, 0x07) == 1
    assert bus.read_byte_data(ADDR, 0x08) == 0x0D
    assert chip.register(0x08, page=1) == 0x0D
    bus.write_byte_data(ADDR, 0x07, 0)
    assert bus.read_byte_data(ADDR, 0x00) == 0xA0
    assert bus.read_byte_data(ADDR, 0x08) == 0x00  # ACC_DATA lsb, zero in CONFIG mode


def test_emulator_mode_switch_delays_and_fusion_only_data(
    clock: VirtualClock, bus: FakeBus, chip: FakeBNO055
) -> None:
    clock.advance(1.0)
    chip.set_quaternion_wxyz((0.0, 0.0, 0.0, 1.0))
    chip.set_gyro_rad_s((math.radians(1.0), 0.0, 0.0))
    bus.write_byte_data(ADDR, 0x3D, OperationMode.NDOF)
    assert bus.read_byte_data(ADDR, 0x3D) == 0x0C  # register holds the value at once
    assert bytes(bus.read_i2c_block_data(ADDR, 0x20, 8)) == bytes(8)  # not settled: zeros
    clock.advance(CONFIG_TO_ANY_S)
    assert bytes(bus.read_i2c_block_data(ADDR, 0x20, 8)) == i16(0, 0, 0, 16384)
    assert bus.read_byte_data(ADDR, 0x39) == 5  # SYS_STATUS: fusion running
    bus.write_byte_data(ADDR, 0x3D, OperationMode.CONFIG)
    clock.advance(ANY_TO_CONFIG_S)
    bus.write_byte_data(ADDR, 0x3D, OperationMode.AMG)  # raw sensors, no fusion
    clock.advance(CONFIG_TO_ANY_S)
    assert bytes(bus.read_i2c_block_data(ADDR, 0x14, 6)) == i16(16, 0, 0)  # 1 dps
    assert bytes(bus.read_i2c_block_data(ADDR, 0x20, 8)) == bytes(8)
    assert bus.read_byte_data(ADDR, 0x39) == 6


def test_emulator_calibration_writable_only_in_config(
    clock: VirtualClock, bus: FakeBus, chip: FakeBNO055
) -> None:
    clock.advance(1.0)
    bus.write_byte_data(ADDR, 0x3D, OperationMode.NDOF)
    bus.write_i2c_block_data(ADDR, 0x55, list(PROFILE))  # acked and ignored
    assert chip.calibration_profile == bytes(22)
    bus.write_byte_data(ADDR, 0x3D, OperationMode.CONFIG)
    bus.write_i2c_block_data(ADDR, 0x55, list(PROFILE))
    assert chip.calibration_profile == PROFILE
    assert bus.read_byte_data(ADDR, 0x00) == 0xA0  # still identified, and read-only:
    bus.write_byte_data(ADDR, 0x00, 0x55)
    assert bus.read_byte_data(ADDR, 0x00) == 0xA0


def test_emulator_reset_reboots_into_config(clock: VirtualClock, bus: FakeBus, chip: FakeBNO055) -> None:
    clock.advance(1.0)
    bus.write_byte_data(ADDR, 0x3D, OperationMode.CONFIG)
    bus.write_i2c_block_data(ADDR, 0x55, list(PROFILE))
    bus.write_byte_data(ADDR, 0x3D, OperationMode.NDOF)
    bus.write_byte_data(ADDR, 0x3F, 0x20)
    assert chip.reset_count == 1
    with pytest.raises(OSError):
        bus.read_byte_data(ADDR, 0x00)
    clock.advance(RESET_TIME_S)
    assert chip.mode == OperationMode.CONFIG
    assert chip.calibration_profile == bytes(22)


def test_emulator_calib_stat_and_source(clock: VirtualClock, bus: FakeBus, chip: FakeBNO055) -> None:
    clock.advance(1.0)
    chip.set_calibration(0, 3, 3, 0)
    assert bus.read_byte_data(ADDR, 0x35) == 0x3C
    calls: list[int] = []

    def source() -> dict[str, object]:
        calls.append(1)
        return {"temperature_c": -5, "calibration": {"sys": 3, "gyro": 3, "accel": 3, "mag": 3}}

    chip.set_source(source)
    assert calls == []  # lazy: nothing is computed until a read
    assert bus.read_byte_data(ADDR, 0x35) == 0xFF
    assert bus.read_byte_data(ADDR, 0x34) == 0xFB  # -5 as int8
    assert len(calls) == 1  # both reads fall in one 10 ms fusion update: the world is sampled once
    clock.advance(0.010)
    assert bus.read_byte_data(ADDR, 0x34) == 0xFB
    assert len(calls) == 2  # the next update samples it again


def test_emulator_refuses_bad_physical_values(clock: VirtualClock) -> None:
    chip = FakeBNO055(clock)
    with pytest.raises(ValueError, match="0..3"):
        chip.set_calibration(4, 0, 0, 0)
    with pytest.raises(ValueError, match="zero norm"):
        chip.set_quaternion_wxyz((0, 0, 0, 0))
    with pytest.raises(ValueError, match="3 finite"):
        chip.set_gyro_rad_s((1.0, 2.0))
    with pytest.raises(ValueError, match="does not fit"):
        chip.set_accel_m_s2((400.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="int8"):
        chip.set_temperature_c(200)


# -- the driver over I2C ---------------------------------------------------------------------------
def test_begin_runs_the_init_sequence(clock: VirtualClock, imu: BNO055, chip: FakeBNO055) -> None:
    assert chip.reset_count == 1
    assert chip.mode == OperationMode.NDOF and imu.mode == OperationMode.NDOF
    assert chip.page == 0
    assert chip.register(0x3E) == 0x00  # PWR_MODE normal
    assert chip.register(0x3F) == 0x00  # SYS_TRIGGER: internal oscillator
    # power-on boot (650 ms, polled) + reset wait (650 ms) + mode switches, all virtual
    assert 2 * RESET_TIME_S <= clock.monotonic() < 2 * RESET_TIME_S + 0.2


def test_begin_on_a_booted_chip_waits_only_for_the_reset(
    clock: VirtualClock, bus: FakeBus, chip: FakeBNO055
) -> None:
    clock.advance(5.0)
    dev = BNO055(BNO055I2C(bus), clock=clock)
    t0 = clock.monotonic()
    dev.begin(external_crystal=True)
    assert RESET_TIME_S <= clock.monotonic() - t0 < RESET_TIME_S + 0.1
    assert chip.register(0x3F) == 0x80


def test_wrong_chip_id_refused(clock: VirtualClock, bus: FakeBus) -> None:
    bus.attach(FakeBNO055(clock, chip_id=0x55))
    dev = BNO055(BNO055I2C(bus), clock=clock)
    with pytest.raises(ChipNotFound, match=r"0x55 != 0xA0"):
        dev.begin()


def test_missing_chip_refused(clock: VirtualClock, bus: FakeBus) -> None:
    dev = BNO055(BNO055I2C(bus), clock=clock)
    with pytest.raises(ChipNotFound, match="did not answer"):
        dev.begin()
    assert clock.monotonic() >= 0.85  # it waited the full boot allowance on the clock


def test_reads_in_physical_units(imu: BNO055, chip: FakeBNO055) -> None:
    half = math.sqrt(0.5)
    chip.set_quaternion_wxyz((half, 0.0, 0.0, half))  # 90 deg about z (down): heading 90
    chip.set_gyro_rad_s((0.1, -0.2, 0.3))
    chip.set_accel_m_s2((0.5, -0.25, -9.81))
    chip.set_mag_ut((22.0, -3.0, 40.0))
    chip.set_temperature_c(31)
    chip.set_calibration(3, 3, 2, 1)
    assert imu.read_quaternion_wxyz() == pytest.approx((half, 0, 0, half), abs=1 / 16384)
    assert imu.read_euler_deg() == pytest.approx((90.0, 0.0, 0.0), abs=1 / 16)
    assert imu.read_gyro_rad_s() == pytest.approx((0.1, -0.2, 0.3), abs=math.radians(1 / 16))
    assert imu.read_accel_m_s2() == pytest.approx((0.5, -0.25, -9.81), abs=0.01)
    assert imu.read_mag_ut() == pytest.approx((22.0, -3.0, 40.0), abs=1 / 16)
    assert imu.read_temperature_c() == 31.0
    assert imu.read_calibration() == {"sys": 3, "gyro": 3, "accel": 2, "mag": 1}
    assert imu.read_gravity_m_s2() == pytest.approx((0.0, 0.0, -9.81), abs=0.01)
    assert imu.read_linear_accel_m_s2() == pytest.approx((0.5, -0.25, 0.0), abs=0.011)


def test_read_all_is_one_transfer_and_matches_single_reads(
    imu: BNO055, chip: FakeBNO055, bus: FakeBus
) -> None:
    chip.set_quaternion_wxyz((0.9, 0.1, -0.3, 0.2))
    chip.set_gyro_rad_s((0.01, 0.02, -0.03))
    chip.set_calibration(3, 3, 3, 3)
    imu.read_all()  # first burst confirms the changed CALIB_STAT with one extra read
    before = bus.stats.transactions
    sample = imu.read_all()
    assert bus.stats.transactions - before == 2  # register-pointer write + one 47-byte read
    assert sample.quaternion_wxyz == imu.read_quaternion_wxyz()
    assert sample.gyro_rad_s == imu.read_gyro_rad_s()
    assert sample.euler_deg == imu.read_euler_deg()
    assert sample.calibration == {"sys": 3, "gyro": 3, "accel": 3, "mag": 3}
    assert sample.temperature_c == 25.0
    assert BURST_START == 0x07 and BURST_LENGTH == 0x35 - 0x07 + 1


def test_fusion_quantities_need_a_fusion_mode(bus: FakeBus, clock: VirtualClock, chip: FakeBNO055) -> None:
    dev = BNO055(BNO055I2C(bus), clock=clock)
    with pytest.raises(NotReady, match="begin"):
        dev.read_quaternion_wxyz()
    dev.begin(mode=OperationMode.AMG)
    with pytest.raises(NotReady, match="AMG"):
        dev.read_all()
    assert dev.read_accel_m_s2() == pytest.approx((0.0, 0.0, -9.81), abs=0.01)


def test_mode_switch_waits_on_the_clock(imu: BNO055, clock: VirtualClock) -> None:
    t0 = clock.monotonic()
    imu.set_mode(OperationMode.CONFIG)
    t1 = clock.monotonic()
    imu.set_mode(OperationMode.NDOF)
    t2 = clock.monotonic()
    assert ANY_TO_CONFIG_S <= t1 - t0 < ANY_TO_CONFIG_S + 0.002
    assert CONFIG_TO_ANY_S <= t2 - t1 < CONFIG_TO_ANY_S + 0.002
    with pytest.raises(ValueError, match="not one of"):
        imu.set_mode(0x0E)


def test_calibration_save_restore_round_trip(
    clock: VirtualClock, bus: FakeBus, imu: BNO055, chip: FakeBNO055
) -> None:
    imu.load_calibration(PROFILE)
    assert chip.calibration_profile == PROFILE
    assert chip.mode == OperationMode.NDOF  # previous mode restored
    saved = imu.save_calibration()
    assert saved == PROFILE and chip.mode == OperationMode.NDOF
    chip.power_on()  # power cycle: profile lost
    assert chip.calibration_profile == bytes(22)
    again = BNO055(BNO055I2C(bus), clock=clock)
    again.begin(calibration=saved)  # written after the reset, in CONFIG mode
    assert chip.calibration_profile == PROFILE and chip.mode == OperationMode.NDOF


def test_load_calibration_validates_before_touching_the_bus(imu: BNO055, bus: FakeBus) -> None:
    before = bus.stats.transactions
    with pytest.raises(ValueError, match="22 bytes, got 21"):
        imu.load_calibration(PROFILE[:21])
    with pytest.raises(TypeError, match="bytes"):
        imu.load_calibration(list(PROFILE))  # type: ignore[arg-type]  # a list, not bytes, on purpose
    assert bus.stats.transactions == before


# -- Raspberry Pi clock-stretching corruption and bus faults ---------------------------------------
def test_bit7_on_temperature_is_detected_and_retried(imu: BNO055, bus: FakeBus) -> None:
    bus.inject_fault(ADDR, "bit7", rate=0.15)
    readings = [imu.read_temperature_c() for _ in range(40)]
    assert readings == [25.0] * 40
    assert imu.stats.corrupt_reads > 0


def test_bit7_on_every_read_raises_instead_of_returning_it(imu: BNO055, bus: FakeBus) -> None:
    bus.inject_fault(ADDR, "bit7", rate=1.0)
    with pytest.raises(CorruptReading, match="temperature.*after 3 reads"):
        imu.read_temperature_c()
    with pytest.raises(CorruptReading, match="mode switch to CONFIG not confirmed.*bit 7"):
        imu.set_mode(OperationMode.CONFIG)  # OPR_MODE read-back always shows the reserved bit 7


def _burst_int16s(chip: FakeBNO055) -> tuple[int, ...]:
    return struct.unpack("<22h", chip.read_block(0x08, 44))


def _bit7_detectable(values: tuple[int, ...]) -> bool:
    """Every possible bit-7 flip in the burst is a no-op or lands outside a checked range.

    Low bytes must already have bit 7 set (a flip there cannot be detected from one read); high
    bytes of positive gyro values must stay below 768 LSB and the quaternion below 16000 LSB so a
    flip leaves the range; the mag z axis has no range check, so it must be negative.
    """
    acc, mag, gyr, eul, qua, lia, grv = (values[0:3], values[3:6], values[6:9], values[9:12], values[12:16],
                                         values[16:19], values[19:22])  # fmt: skip
    return (
        all(v & 0x80 for v in values)
        and all(abs(v) < 768 for v in gyr)
        and all(abs(v) < 16000 for v in qua)
        and mag[2] < 0
        and all(v != 0 for v in acc + lia + grv + eul)
    )


def _lsb7(values: tuple[int, ...]) -> bool:
    return all(v & 0x80 and v != 0 for v in values)


def _detectable_state(chip: FakeBNO055) -> None:
    """Build a state satisfying :func:`_bit7_detectable`: attitude first, then each accel axis."""
    chip.set_gyro_rad_s([math.radians(v / 16) for v in (0x1A5, -0x123, 0xC8)])  # A5, DD, C8 low bytes
    chip.set_mag_ut([v / 16 for v in (0x190, -0x150, -0x210)])  # 90, B0, F0 low bytes
    rng = np.random.default_rng(2235)
    for _ in range(50000):
        q = rng.normal(size=4)
        chip.set_quaternion_wxyz((q / np.linalg.norm(q)).tolist())
        v = _burst_int16s(chip)
        if _lsb7(v[9:16] + v[19:22]) and all(abs(c) < 16000 for c in v[12:16]):
            break
    accel = [0.0, 0.0, 0.0]
    for axis in range(3):
        for raw in range(-1200, 1200):
            accel[axis] = raw / 100
            chip.set_accel_m_s2(accel)
            v = _burst_int16s(chip)
            if _lsb7((v[axis], v[16 + axis])):
                break
    assert _bit7_detectable(_burst_int16s(chip)), "test premise: every bit-7 flip must be detectable"


def test_bit7_in_the_burst_never_yields_a_bad_sample(imu: BNO055, chip: FakeBNO055, bus: FakeBus) -> None:
    _detectable_state(chip)
    chip.set_calibration(3, 1, 0, 0)  # CALIB_STAT 0xD0: bit 7 set, a flip is a no-op (see below)
    truth = imu.read_all()
    assert truth.temperature_c == 25.0  # 0x19: with bit 7 set it reads -103 C, outside the range
    bus.inject_fault(ADDR, "bit7", rate=0.5)
    samples = []
    for _ in range(60):
        try:
            samples.append(imu.read_all())
        except CorruptReading:
            pass  # allowed: refusing is fine, returning a bad value is not
    assert len(samples) > 30
    assert all(s == truth for s in samples)
    assert imu.stats.corrupt_reads > 0


def test_changed_calib_stat_in_the_burst_is_confirmed(imu: BNO055, chip: FakeBNO055, bus: FakeBus) -> None:
    chip.set_calibration(1, 1, 0, 0)  # 0x50: a bit-7 flip reads as sys 3
    assert imu.read_all().calibration["sys"] == 1
    bus.inject_fault(ADDR, "bit7", rate=0.1)
    sys_levels = []
    for _ in range(100):
        try:
            sys_levels.append(imu.read_all().calibration["sys"])
        except CorruptReading:
            pass
    assert len(sys_levels) > 80 and set(sys_levels) == {1}
    bus.clear_faults()
    chip.set_calibration(3, 1, 0, 0)  # a real change is accepted
    assert imu.read_all().calibration == {"sys": 3, "gyro": 1, "accel": 0, "mag": 0}


def test_corrupt_bits_in_static_data_are_caught_by_double_reads(
    imu: BNO055, bus: FakeBus, chip: FakeBNO055
) -> None:
    chip.set_calibration(0, 3, 3, 0)
    imu.load_calibration(PROFILE)
    bus.inject_fault(ADDR, "corrupt", rate=0.2)
    for _ in range(20):
        assert imu.read_calibration() == {"sys": 0, "gyro": 3, "accel": 3, "mag": 0}
    assert imu.save_calibration() == PROFILE
    assert imu.stats.corrupt_reads > 0


def test_begin_survives_nacks_and_bit7(clock: VirtualClock, bus: FakeBus, chip: FakeBNO055) -> None:
    bus.inject_fault(ADDR, "nack", rate=0.2)
    bus.inject_fault(ADDR, "bit7", rate=0.3)
    dev = BNO055(BNO055I2C(bus, attempts=5), clock=clock)
    dev.begin(calibration=PROFILE)
    assert chip.mode == OperationMode.NDOF and chip.calibration_profile == PROFILE
    assert dev.read_calibration() == {"sys": 0, "gyro": 0, "accel": 0, "mag": 0}


def test_persistent_nack_raises_chip_io_error(imu: BNO055, bus: FakeBus) -> None:
    bus.inject_fault(ADDR, "nack", rate=1.0)
    with pytest.raises(ChipIOError, match="0x28.*failed 3 times"):
        imu.read_gyro_rad_s()
    bus.clear_faults()
    assert imu.read_gyro_rad_s() == (0.0, 0.0, 0.0)


def test_chip_gone_at_begin_is_chip_not_found(clock: VirtualClock, bus: FakeBus, chip: FakeBNO055) -> None:
    bus.inject_fault(ADDR, "absent")
    with pytest.raises(ChipNotFound):
        BNO055(BNO055I2C(bus), clock=clock).begin()


class _FirstByteBit7Bus:
    """Wraps a FakeBus; sets bit 7 of the first byte of every combined read, as the Pi's bug does."""

    def __init__(self, bus: FakeBus) -> None:
        self.bus = bus

    def __getattr__(self, name: str) -> object:
        return getattr(self.bus, name)

    def i2c_rdwr(self, *msgs: object) -> None:
        self.bus.i2c_rdwr(*msgs)
        for msg in msgs:
            if msg.flags & 0x0001:  # type: ignore[attr-defined]  # an smbus2 i2c_msg (ctypes fields)
                msg.buf[0] = bytes([msg.buf[0][0] | 0x80])  # type: ignore[attr-defined]  # its read buffer


def test_burst_sentinel_catches_a_corrupted_first_byte(
    imu: BNO055, bus: FakeBus, clock: VirtualClock
) -> None:
    dev = BNO055(BNO055I2C(_FirstByteBit7Bus(bus)), clock=clock)  # type: ignore[arg-type]  # a bus by delegation
    dev.set_mode(OperationMode.NDOF)
    with pytest.raises(CorruptReading, match="PAGE_ID sentinel read 0x80"):
        dev.read_all()
    assert imu.read_all().quaternion_wxyz == (1.0, 0.0, 0.0, 0.0)  # the plain bus is fine


class _ScriptedTransport:
    """Answers reads from per-register scripts (the last answer repeats); records writes."""

    def __init__(self, script: dict[int, list[bytes]]) -> None:
        self.script = script
        self.writes: list[tuple[int, bytes]] = []

    def read(self, register: int, length: int, *, attempts: int | None = None) -> bytes:
        answers = self.script[register]
        data = answers.pop(0) if len(answers) > 1 else answers[0]
        assert len(data) == length
        return data

    def write(self, register: int, data: bytes, *, ack: bool = True) -> None:
        self.writes.append((register, bytes(data)))

    def close(self) -> None:
        pass


def _scripted(script: dict[int, list[bytes]]) -> BNO055:
    dev = BNO055(_ScriptedTransport({0x3D: [b"\x0c"], **script}), clock=VirtualClock())
    dev.set_mode(OperationMode.NDOF)
    return dev


@pytest.mark.parametrize(
    ("register", "bad", "good", "read", "message"),
    [
        (0x1A, i16(1440 - 32768, 0, 0), i16(1440, 0, 0), "read_euler_deg", "heading"),  # MSB bit 7
        (0x1A, i16(0, 2880 + 17, 0), i16(0, 2880, 0), "read_euler_deg", "roll"),
        (0x08, i16(0, 981 - 32768, 0), i16(0, 981, 0), "read_accel_m_s2", "ACC_DATA"),
        (0x14, i16(0, 0, 16 - 32768), i16(0, 0, 16), "read_gyro_rad_s", "GYR_DATA"),
        (0x0E, i16(320 - 32768, 0, 0), i16(320, 0, 0), "read_mag_ut", "mag"),
        (0x20, i16(16384, 0, 0, 4000), i16(16384, 0, 0, 0), "read_quaternion_wxyz", "norm"),
        (0x20, i16(12000 - 32768, 11141, 0, 0), i16(12000, 11141, 0, 0), "read_quaternion_wxyz", "QUA_DATA"),
    ],
)
def test_each_validator_rejects_then_retries(
    register: int, bad: bytes, good: bytes, read: str, message: str
) -> None:
    dev = _scripted({register: [bad, good]})
    value = getattr(dev, read)()
    assert dev.stats.corrupt_reads == 1 and message in dev.stats.last_error
    decode = {
        "read_euler_deg": euler_deg_from_raw,
        "read_accel_m_s2": accel_m_s2_from_raw,
        "read_gyro_rad_s": gyro_rad_s_from_raw,
        "read_mag_ut": mag_ut_from_raw,
        "read_quaternion_wxyz": quaternion_wxyz_from_raw,
    }[read]
    assert value == decode(good)
    dev = _scripted({register: [bad]})  # corrupted every time: refused, never returned
    with pytest.raises(CorruptReading, match=message):
        getattr(dev, read)()


def test_temperature_with_bit7_set_is_refused() -> None:
    dev = _scripted({0x34: [b"\x19"] * 3 + [b"\x99"] * 20})  # 25 C, then 25 C with bit 7 (-103 C)
    assert dev.read_temperature_c() == 25.0
    with pytest.raises(CorruptReading, match="temperature -103 C"):
        dev.read_temperature_c()


def test_stuck_bus_is_reported_as_frozen_data_then_recovers(
    clock: VirtualClock, bus: FakeBus, chip: FakeBNO055
) -> None:
    imu = BNO055(BNO055I2C(bus, ADDR), clock=clock, frozen_after_s=0.5)
    imu.begin()
    chip.set_quaternion_wxyz([1.0, 0.0, 0.0, 0.0])
    bus.inject_fault(ADDR, "stuck")
    first = imu.read_all()  # the stuck bus repeats this first answer after injection
    t0 = clock.monotonic()
    turned = [math.cos(0.25), math.sin(0.25), 0.0, 0.0]
    chip.set_quaternion_wxyz(turned)
    with pytest.raises(ChipIOError, match="frozen"):
        for _ in range(100):  # 10 ms apart
            clock.advance(0.01)
            assert imu.read_all().quaternion_wxyz == first.quaternion_wxyz  # stale until caught
    assert 0.5 <= clock.monotonic() - t0 < 0.52
    bus.clear_faults()
    sample = imu.read_all()
    np.testing.assert_allclose(sample.quaternion_wxyz, turned, atol=1e-4)


def test_frozen_check_is_off_by_default_and_checked() -> None:
    with pytest.raises(ValueError, match="frozen_after_s"):
        BNO055(BNO055I2C(FakeBus(VirtualClock()), ADDR), frozen_after_s=0.0)


def test_changing_data_is_never_frozen(clock: VirtualClock, bus: FakeBus, chip: FakeBNO055) -> None:
    imu = BNO055(BNO055I2C(bus, ADDR), clock=clock, frozen_after_s=0.05)
    imu.begin()
    for k in range(50):
        chip.set_quaternion_wxyz([math.cos(k * 0.01), math.sin(k * 0.01), 0.0, 0.0])
        imu.read_all()
        clock.advance(0.01)


def test_chip_that_disappears_while_running_is_an_io_error_then_comes_back(
    imu: BNO055, bus: FakeBus, chip: FakeBNO055
) -> None:
    turned = [math.cos(0.3), 0.0, math.sin(0.3), 0.0]
    chip.set_quaternion_wxyz(turned)
    bus.inject_fault(ADDR, "absent")
    with pytest.raises(ChipIOError, match="0x28"):
        imu.read_all()
    bus.clear_faults()
    np.testing.assert_allclose(imu.read_all().quaternion_wxyz, turned, atol=1e-4)


def test_range_checks_alone_miss_most_random_bit_errors(imu: BNO055, bus: FakeBus, chip: FakeBNO055) -> None:
    """Why confirm_burst exists: one flipped bit per read mostly lands where every value is legal."""
    chip.set_quaternion_wxyz([math.cos(0.3), 0.0, math.sin(0.3), 0.0])
    good = imu.read_all()
    bus.inject_fault(ADDR, "corrupt", rate=1.0)
    wrong = 0
    for _ in range(50):
        try:
            wrong += imu.read_all() != good
        except CorruptReading:
            pass
    assert wrong > 25


@pytest.mark.parametrize("kind, rate", [("corrupt", 1.0), ("corrupt", 0.3), ("bit7", 0.5)])
def test_confirmed_burst_never_returns_a_corrupted_sample_then_recovers(
    clock: VirtualClock, bus: FakeBus, chip: FakeBNO055, kind: str, rate: float
) -> None:
    imu = BNO055(BNO055I2C(bus, ADDR), clock=clock, confirm_burst=True)
    imu.begin()
    chip.set_quaternion_wxyz([math.cos(0.3), 0.0, math.sin(0.3), 0.0])
    good = imu.read_all()
    bus.inject_fault(ADDR, kind, rate=rate)
    refused = accepted = 0
    for _ in range(40):
        try:
            sample = imu.read_all()
        except CorruptReading as exc:
            assert "BNO055 burst" in str(exc)
            refused += 1
            continue
        assert sample == good  # no corrupted value passed as good (FakeBus's seeded faults: repeatable)
        accepted += 1
    assert refused >= 1 and (accepted >= 1 or rate == 1.0)
    bus.clear_faults()
    assert imu.read_all() == good


def _burst(
    *,
    acc: tuple[int, int, int] = (0, 0, -981),
    mag: tuple[int, int, int] = (352, -48, 640),
    gyr: tuple[int, int, int] = (16, -32, 0),
    eul: tuple[int, int, int] = (1440, 2880, -720),
    qua: tuple[int, int, int, int] = (16384, 0, 0, 0),
    lia: tuple[int, int, int] = (50, -25, 0),
    grv: tuple[int, int, int] = (0, 0, -981),
    temp: int = 0xE7,
    calib: int = 0x3C,
    page: int = 0,
) -> bytes:
    """A burst (PAGE_ID, 0x08..0x35) from raw register values, packed register by register."""
    raw = bytes([page]) + i16(*acc, *mag, *gyr, *eul, *qua, *lia, *grv) + bytes([temp, calib])
    assert len(raw) == BURST_LENGTH
    return raw


def test_burst_decodes_to_datasheet_units() -> None:
    """One 47-byte burst in the datasheet's units: accel/gravity 1 m/s^2 = 100 LSB, mag 1 uT = 16 LSB,
    gyro 1 dps = 16 LSB, Euler 1 deg = 16 LSB, quaternion 1 = 2^14 LSB, TEMP int8 C, CALIB_STAT 0x3C."""
    dev = _scripted({BURST_START: [_burst()], 0x35: [b"\x3c"]})
    s = dev.read_all()
    assert s.accel_m_s2 == (0.0, 0.0, -9.81)
    assert s.mag_ut == (22.0, -3.0, 40.0)
    assert s.gyro_rad_s == (math.radians(1.0), math.radians(-2.0), 0.0)
    assert s.euler_deg == (90.0, 180.0, -45.0)
    assert s.quaternion_wxyz == (1.0, 0.0, 0.0, 0.0)
    assert s.linear_accel_m_s2 == (0.5, -0.25, 0.0)
    assert s.gravity_m_s2 == (0.0, 0.0, -9.81)
    assert s.temperature_c == -25.0  # 0xE7
    assert s.calibration == {"sys": 0, "gyro": 3, "accel": 3, "mag": 0}
    # the same doubles as the single-register decoders (one unpack of the burst, not a second formula)
    raw = _burst()
    assert s.gyro_rad_s == gyro_rad_s_from_raw(raw[13:19])
    assert s.accel_m_s2 == accel_m_s2_from_raw(raw[1:7]) and s.euler_deg == euler_deg_from_raw(raw[19:25])
    assert s.quaternion_wxyz == quaternion_wxyz_from_raw(raw[25:33]) and s.mag_ut == mag_ut_from_raw(
        raw[7:13]
    )


def test_burst_at_the_full_scales_is_accepted() -> None:
    edge = round(16 * 9.80665 * 100)  # +-16 g = 15691 LSB
    half = round(16384 * math.sqrt(0.5))
    raw = _burst(
        acc=(edge, -edge, 0),
        lia=(-edge, 0, edge),
        grv=(0, edge, -edge),
        gyr=(32000, -32000, 0),  # +-2000 dps
        mag=(20800, -20800, 32767),  # +-1300 uT on x/y; z is not limited
        eul=(5760 + 16, 2880 + 16, -2880 - 16),  # 360 and +-180 deg, one degree of margin
        qua=(half, 0, -half, 0),
        temp=85,
    )
    s = _scripted({BURST_START: [raw], 0x35: [b"\x3c"]}).read_all()
    assert s.accel_m_s2 == (156.91, -156.91, 0.0) and s.gyro_rad_s[0] == pytest.approx(math.radians(2000))
    assert (
        s.mag_ut[:2] == (1300.0, -1300.0)
        and s.euler_deg == (361.0, 181.0, -181.0)
        and s.temperature_c == 85.0
    )


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        ({"acc": (0, 981 - 32768, 0)}, "ACC_DATA[1] = -31787 LSB"),  # bit 7 set in a high byte
        ({"lia": (0, 0, 15692)}, "LIA_DATA[2] = 15692 LSB"),
        ({"grv": (-15692, 0, 0)}, "GRV_DATA[0] = -15692 LSB"),
        ({"gyr": (0, 0, 32001)}, "GYR_DATA[2] = 32001 LSB"),
        ({"mag": (0, 20801, 0)}, "mag[1] = 20801 LSB"),
        ({"eul": (-17, 0, 0)}, "Euler heading -17 LSB"),
        ({"eul": (0, 0, 2897)}, "Euler pitch 2897 LSB"),
        ({"temp": 0x99}, "temperature -103 C"),  # 25 C with bit 7 set
        ({"qua": (16384 + 65, 0, 0, 0)}, "QUA_DATA[0] = 16449 LSB"),
        ({"qua": (16384, 0, 0, 4000)}, "quaternion norm"),
        ({"page": 0x80}, "PAGE_ID sentinel read 0x80"),
        # two at once: named in the order the single reads check them (accelerations first)
        ({"gyr": (0, 0, 32001), "grv": (0, -15692, 0)}, "GRV_DATA[1]"),
    ],
)
def test_each_burst_check_refuses_and_names_the_register(fields: dict[str, object], message: str) -> None:
    bad, good = _burst(**fields), _burst()  # type: ignore[arg-type]  # the parametrised fields
    dev = _scripted({BURST_START: [bad, good], 0x35: [b"\x3c"]})
    assert dev.read_all().quaternion_wxyz == (1.0, 0.0, 0.0, 0.0)  # refused once, then read again
    assert dev.stats.corrupt_reads == 1 and message in dev.stats.last_error
    dev = _scripted({BURST_START: [bad], 0x35: [b"\x3c"]})  # corrupted every time: never returned
    with pytest.raises(CorruptReading, match="burst"):
        dev.read_all()


def test_burst_of_an_unfused_quaternion_is_not_ready() -> None:
    dev = _scripted({BURST_START: [_burst(qua=(0, 0, 0, 0))], 0x35: [b"\x3c"]})
    with pytest.raises(NotReady, match="all zero"):
        dev.read_all()
