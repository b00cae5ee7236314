"""ADS1115: config words and conversions from docs/hardware.md §4 and §11, the emulator, and the driver against it."""

from __future__ import annotations

import pytest

from drivers import ads1115_registers as regs
from drivers.ads1115 import ADS1115, config_word, min_single_ended_code, raw_to_volts, worst_case_conversion_s
from drivers.errors import ChipIOError, CorruptReading, DriverError, NotReady
from drivers.retry import with_retries
from sim.chips.ads1115 import FakeADS1115, volts_to_code
from sim.clock import VirtualClock
from sim.fakebus import FakeBus
from tests.compiled_helpers import with_examples

ADDR = 0x48


@pytest.fixture
def rig():
    clock = VirtualClock()
    bus = FakeBus(clock)
    chip = bus.attach(FakeADS1115(clock))
    return clock, bus, chip, ADS1115(bus, clock=clock)


def write_config(bus: FakeBus, word: int) -> None:
    bus.write_i2c_block_data(ADDR, regs.CONFIG.address, [word >> 8, word & 0xFF])


def read_reg(bus: FakeBus, address: int) -> int:
    hi, lo = bus.read_i2c_block_data(ADDR, address, 2)
    return hi << 8 | lo


# -- pure functions (docs/hardware.md §11) ---------------------------------------------------------
@pytest.mark.parametrize("channel, word", [(0, 0xC383), (1, 0xD383), (2, 0xE383), (3, 0xF383)])
def test_config_word_single_shot_4v096_128sps(channel, word):
    assert config_word(channel, 4.096, 128) == word


def test_config_word_other_ranges_and_rates():
    assert config_word(0, 6.144, 8) == 0xC103
    assert config_word(3, 0.256, 860) == 0xFBE3
    assert config_word(0, 4.096, 128, single_shot=False) == 0xC283


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"channel": 4}, "0..3"),
        ({"channel": -1}, "0..3"),
        ({"fsr_v": 5.0}, "fsr_v"),
        ({"data_rate_sps": 100}, "data_rate"),
    ],
)
def test_config_word_rejects_bad_input(kwargs, match):
    args = {"channel": 0, "fsr_v": 4.096, "data_rate_sps": 128} | kwargs
    with pytest.raises(ValueError, match=match):
        config_word(**args)


def test_reset_value_decodes_to_datasheet_defaults():
    fields = regs.CONFIG.decode(0x8583)
    assert fields["mux"] == 0 and fields["fsr_v"] == 2.048 and fields["mode"] == "single"
    assert fields["data_rate_sps"] == 128 and fields["comp_que"] == "disabled"


@pytest.mark.parametrize(
    "fsr_v, lsb_uv",
    [(6.144, 187.5), (4.096, 125), (2.048, 62.5), (1.024, 31.25), (0.512, 15.625), (0.256, 7.8125)],
)
def test_lsb_sizes(fsr_v, lsb_uv):
    assert regs.lsb_v(fsr_v) * 1e6 == pytest.approx(lsb_uv)


def test_raw_to_volts():
    assert raw_to_volts(0x7FFF, 4.096) == pytest.approx(4.095875)
    assert raw_to_volts(-32768, 2.048) == pytest.approx(-2.048)
    assert volts_to_code(4.095875, 4.096) == 0x7FFF
    assert volts_to_code(5.0, 4.096) == 0x7FFF and volts_to_code(-5.0, 4.096) == -32768


def test_conversion_time():
    assert regs.conversion_time_s(128) == pytest.approx(7.8125e-3)
    assert regs.conversion_time_s(860) == pytest.approx(1.163e-3, rel=1e-3)


# -- emulator ---------------------------------------------------------------------------------------
def test_power_on_registers(rig):
    _, bus, _, _ = rig
    assert read_reg(bus, regs.CONFIG.address) == 0x8583
    assert read_reg(bus, regs.LO_THRESH.address) == 0x8000
    assert read_reg(bus, regs.HI_THRESH.address) == 0x7FFF
    assert read_reg(bus, regs.CONVERSION.address) == 0


def test_pointer_persists_between_reads(rig):
    from smbus2 import i2c_msg

    _, bus, _, _ = rig
    bus.write_byte(ADDR, regs.HI_THRESH.address)
    msg = i2c_msg.read(ADDR, 2)
    bus.i2c_rdwr(msg)
    assert list(msg) == [0x7F, 0xFF]  # type: ignore[call-overload]  # smbus2 stub: i2c_msg.__iter__ -> int
    bus.i2c_rdwr(msg)
    assert list(msg) == [0x7F, 0xFF]  # type: ignore[call-overload]  # smbus2 stub: i2c_msg.__iter__ -> int


def test_single_shot_os_bit_and_timing(rig):
    clock, bus, chip, _ = rig
    chip.set_input_volts(2, 1.0)
    write_config(bus, 0xE383)  # AIN2, 4.096 V, 128 SPS
    started_s = clock.monotonic()  # the bus accounts a segment's time before the chip sees it
    assert read_reg(bus, regs.CONFIG.address) == 0x6383  # OS = 0: converting
    clock.advance(started_s + 7.8125e-3 - 1e-6 - clock.monotonic())
    assert chip.busy  # 1 us before the end of 1/DR
    clock.advance(2e-6)
    assert not chip.busy
    assert read_reg(bus, regs.CONFIG.address) == 0xE383  # OS = 1: idle
    assert read_reg(bus, regs.CONVERSION.address) == 8000  # 1.0 V / 125 uV


def test_differential_mux_and_pga_clipping(rig):
    clock, bus, chip, _ = rig
    chip.set_input_volts(0, 1.5)
    chip.set_input_volts(1, 2.0)
    chip.set_input_volts(3, 0.25)
    cases = [
        (0b000, 2, -0.5),  # AIN0 - AIN1 at +-2.048 V
        (0b001, 2, 1.25),  # AIN0 - AIN3
        (0b010, 3, 1.024),  # AIN1 - AIN3 = 1.75 V, clipped at +-1.024 V
        (0b011, 1, -0.25),  # AIN2 (0 V) - AIN3
    ]
    for mux, pga, volts in cases:
        write_config(bus, 0x8000 | mux << 12 | pga << 9 | 0x0183)
        clock.advance(8e-3)
        raw = read_reg(bus, regs.CONVERSION.address)
        raw = raw - 0x10000 if raw & 0x8000 else raw
        fsr = regs.FSR_V_BY_CODE[pga]
        assert raw == min(volts_to_code(volts, fsr), 32767)
    assert raw_to_volts(volts_to_code(1.75, 1.024), 1.024) == pytest.approx(1.024, abs=1e-4)


def test_inputs_beyond_the_rails_are_clamped(rig):
    _, _, chip, adc = rig
    chip.set_input_volts(0, 5.0)  # VDD 3.3 V: clamped to 3.6 V
    chip.set_input_volts(1, -1.0)  # clamped to -0.3 V
    assert adc.read_volts(0) == pytest.approx(3.6, abs=1e-4)
    assert adc.read_volts(1) == pytest.approx(-0.3, abs=1e-4)
    assert chip.clamped_inputs == 2
    chip.vdd_v = 5.0
    assert adc.read_volts(0) == pytest.approx(4.096 - 125e-6)  # 5 V is now legal, clipped by the PGA


def test_second_start_while_busy_is_ignored(rig):
    clock, bus, chip, _ = rig
    write_config(bus, 0xC383)
    write_config(bus, 0xC383)
    assert chip.conversions_started == 1
    clock.advance(8e-3)
    write_config(bus, 0xC383)
    assert chip.conversions_started == 2


def test_source_is_sampled_at_conversion_start(rig):
    clock, _, chip, adc = rig
    calls: list[float] = []

    def wiper() -> float:
        calls.append(clock.monotonic())
        return 2.5

    chip.set_input_source(1, wiper)
    t0 = clock.monotonic()
    assert adc.read_volts(1) == pytest.approx(2.5, abs=125e-6)
    assert len(calls) == 1 and calls[0] - t0 < 1e-3  # sampled at the config write, not after the wait


def test_continuous_mode(rig):
    clock, bus, chip, adc = rig
    chip.set_input_volts(3, 0.5)
    adc.start_continuous(3, fsr_v=2.048, data_rate_sps=860)
    assert read_reg(bus, regs.CONFIG.address) & 0x8000 == 0  # always converting
    clock.advance(2 / 860)
    assert adc.read_latest_volts() == pytest.approx(0.5, abs=62.5e-6)
    chip.set_input_volts(3, 1.25)
    clock.advance(1.1 / 860)
    assert adc.read_latest_volts() == pytest.approx(1.25, abs=62.5e-6)
    assert chip.conversions_started >= 2
    adc.stop_continuous()
    assert read_reg(bus, regs.CONFIG.address) == 0x8583


def test_read_latest_needs_continuous_mode(rig):
    *_, adc = rig
    with pytest.raises(NotReady, match="start_continuous"):
        adc.read_latest_volts()


def test_emulator_rejects_bad_test_input(rig):
    *_, chip, _ = rig
    with pytest.raises(ValueError, match="0..3"):
        chip.set_input_volts(4, 1.0)
    with pytest.raises(ValueError, match="finite"):
        chip.set_input_volts(0, float("nan"))


# -- driver against the emulator ----------------------------------------------------------------------
@pytest.mark.parametrize("fsr_v", [6.144, 4.096, 2.048, 1.024])
@pytest.mark.parametrize("data_rate_sps", [8, 128, 860])
def test_read_volts_every_channel(rig, fsr_v, data_rate_sps):
    clock, _, chip, adc = rig
    inputs = [0.1, 0.73, 0.9, 1.0]
    for ch, v in enumerate(inputs):
        chip.set_input_volts(ch, v)
    for ch, v in enumerate(inputs):
        t0 = clock.monotonic()
        got = adc.read_volts(ch, fsr_v=fsr_v, data_rate_sps=data_rate_sps)
        assert got == pytest.approx(v, abs=regs.lsb_v(fsr_v) / 2 + 1e-12)
        elapsed_s = clock.monotonic() - t0
        assert 1 / data_rate_sps <= elapsed_s < 1 / data_rate_sps + 2e-3


def test_one_read_uses_five_transaction_groups(rig):
    _, bus, _, adc = rig
    adc.read_volts(0)
    # config write, echo (pointer + read), idle poll (pointer + read), result (pointer + read)
    assert bus.stats.transactions == 7


class CountingClock(VirtualClock):
    """A virtual clock that counts the sleeps (each one a wake-up of the calling thread)."""

    sleeps = 0

    def sleep(self, seconds: float) -> None:
        self.sleeps += 1
        super().sleep(seconds)


@pytest.mark.parametrize("data_rate_sps", [128, 860])
def test_careful_read_sleeps_once_for_a_chip_at_its_nominal_rate(data_rate_sps):
    """A chip with the 110 us single-shot start-up (TI) and its nominal 1/DR is done when the one sleep
    ends: no second poll, 7 segments; one 10 % slow (the datasheet's end) needs more polls, still right.
    On the 400 kHz bus of docs/performance.md's plan (a slower bus's own time would hide the start-up)."""
    for error, sleeps, segments in ((0.0, 1, 7), (-0.10, None, None)):
        clock = CountingClock()
        bus = FakeBus(clock, speed_hz=400_000.0)
        chip = bus.attach(FakeADS1115(clock, data_rate_error=error, startup_s=110e-6))
        chip.set_input_volts(1, 0.73)
        adc = ADS1115(bus, clock=clock)
        assert adc.read_volts(1, data_rate_sps=data_rate_sps) == pytest.approx(0.73, abs=125e-6)
        if sleeps is not None:
            assert (clock.sleeps, bus.stats.transactions) == (sleeps, segments)
        else:
            assert clock.sleeps > 1


def test_read_channels_without_and_with_a_budget(rig):
    clock, bus, chip, adc = rig
    for ch in range(4):
        chip.set_input_volts(ch, 0.5 * (ch + 1))
    assert adc.read_channels(range(4)) == pytest.approx({0: 0.5, 1: 1.0, 2: 1.5, 3: 2.0}, abs=1e-4)
    one_read_s = 7.8125e-3 + 7 * 0.0003  # order of magnitude of one read at 128 SPS
    t0 = clock.monotonic()
    got = adc.read_channels([3, 1, 0, 2], budget_s=2.5 * one_read_s)
    assert got[3] == pytest.approx(2.0, abs=1e-4) and got[1] == pytest.approx(1.0, abs=1e-4)
    assert got[0] is None and got[2] is None
    assert clock.monotonic() - t0 <= 2.5 * one_read_s
    before = bus.stats.transactions
    assert adc.read_channels([0, 1], budget_s=0.0) == {0: None, 1: None}
    assert bus.stats.transactions == before


def test_six_channel_scan_time_matches_the_datasheet_rate(rig):
    """Two ADCs x 3 channels at 128 SPS: about 50 ms plus I2C overhead (docs/hardware.md §4)."""
    clock, _, _, adc = rig
    t0 = clock.monotonic()
    adc.read_channels(range(3))
    adc.read_channels(range(3))
    assert 6 * 7.8125e-3 < clock.monotonic() - t0 < 6 * 7.8125e-3 + 6 * 2e-3


def test_bad_arguments_touch_nothing(rig):
    _, bus, _, adc = rig
    for call in (
        lambda: adc.read_volts(4),
        lambda: adc.read_volts(0, fsr_v=3.0),
        lambda: adc.read_volts(0, data_rate_sps=100),
        lambda: adc.read_channels([0, 0]),
        lambda: adc.read_channels([0, 5]),
        lambda: adc.read_channels([0], budget_s=-1),
    ):
        with pytest.raises(ValueError):
            call()
    assert bus.stats.transactions == 0


# -- faults ---------------------------------------------------------------------------------------
def test_nack_always_is_a_chip_io_error_then_recovers(rig):
    _, bus, chip, adc = rig
    chip.set_input_volts(0, 1.2)
    bus.inject_fault(ADDR, "nack", rate=1.0)
    with pytest.raises(ChipIOError, match=r"0x48.*3 times"):
        adc.read_volts(0)
    bus.clear_faults()
    assert adc.read_volts(0) == pytest.approx(1.2, abs=1e-4)


def test_occasional_nacks_are_retried(rig):
    _, bus, chip, adc = rig
    chip.set_input_volts(0, 1.2)
    bus.inject_fault(ADDR, "nack", rate=0.2)
    ok = 0
    for _ in range(40):
        try:
            assert adc.read_volts(0) == pytest.approx(1.2, abs=1e-4)
            ok += 1
        except ChipIOError:
            pass
    assert bus.stats.errors > 20  # the faults did fire
    # 7 segments per read: ~86 % of reads get through with 3 attempts per call, 0.8**7 = 21 % without
    assert ok >= 28


def test_absent_then_back(rig):
    _, bus, chip, adc = rig
    chip.set_input_volts(2, 0.3)
    bus.inject_fault(ADDR, "absent")
    with pytest.raises(ChipIOError, match="0x48"):
        adc.read_volts(2)
    bus.clear_faults(ADDR)
    assert adc.read_volts(2) == pytest.approx(0.3, abs=1e-4)


def test_stuck_bus_is_a_timeout_then_recovers(rig):
    _, bus, chip, adc = rig
    chip.set_input_volts(0, 0.8)
    bus.inject_fault(ADDR, "stuck")
    with pytest.raises(ChipIOError, match="not finished"):
        adc.read_volts(0)
    bus.clear_faults()
    assert adc.read_volts(0) == pytest.approx(0.8, abs=1e-4)


def test_corrupt_reads_are_caught_by_the_config_echo(rig):
    _, bus, chip, adc = rig
    chip.set_input_volts(0, 0.8)
    bus.inject_fault(ADDR, "corrupt")
    for _ in range(10):
        with pytest.raises(DriverError):
            adc.read_volts(0)
    bus.clear_faults()
    assert adc.read_volts(0) == pytest.approx(0.8, abs=1e-4)


def test_bit7_errors_are_caught_at_rates_whose_config_has_bit7_clear(rig):
    _, bus, chip, adc = rig
    chip.set_input_volts(0, 0.8)
    bus.inject_fault(ADDR, "bit7")
    errors: list[type] = []
    for _ in range(10):
        with pytest.raises((CorruptReading, ChipIOError)) as info:
            adc.read_volts(0, data_rate_sps=64)  # config 0xC363 while idle, 0x4363 while busy
        errors.append(info.type)
    assert CorruptReading in errors and ChipIOError in errors  # both the echo and the OS check fired
    bus.clear_faults()
    assert adc.read_volts(0, data_rate_sps=64) == pytest.approx(0.8, abs=1e-4)


class NeverBusy(FakeADS1115):
    """A chip that ignores the start bit: OS always reads 1."""

    @property
    def busy(self) -> bool:
        return False


def test_a_conversion_that_never_starts_is_reported():
    clock = VirtualClock()
    bus = FakeBus(clock)
    bus.attach(NeverBusy(clock))
    with pytest.raises(ChipIOError, match="did not start"):
        ADS1115(bus, clock=clock).read_volts(0)


def test_docstring_examples_run(monkeypatch: pytest.MonkeyPatch):
    import doctest

    import drivers.ads1115

    # from the source when the module runs compiled (tests/compiled_helpers.py)
    failed, tried = doctest.testmod(with_examples(drivers.ads1115, monkeypatch))
    assert tried > 0 and failed == 0


# -- lean scan (verify="lean") -----------------------------------------------------------------------
INPUTS_V = {0: 0.15, 1: 1.65, 2: 3.15}  # wiper-like values on AIN0..2


def lean_rig(check_every: int = 10, **chip_kwargs):
    clock = VirtualClock()
    bus = FakeBus(clock)
    chip = bus.attach(FakeADS1115(clock, **chip_kwargs))
    for ch, v in INPUTS_V.items():
        chip.set_input_volts(ch, v)
    return clock, bus, chip, ADS1115(bus, clock=clock, lean_check_every=check_every)


def lean_scan(adc: ADS1115, data_rate_sps: int = 860) -> dict:
    return adc.read_channels(INPUTS_V, data_rate_sps=data_rate_sps, verify="lean")


def test_worst_case_conversion_and_lowest_code():
    # 110 us start-up + 1/(0.9 DR): the datasheet's -10 % data rate
    assert worst_case_conversion_s(860) == pytest.approx(110e-6 + 1 / (0.9 * 860))
    assert worst_case_conversion_s(860) == pytest.approx(1.402e-3, abs=1e-6)
    assert worst_case_conversion_s(128) == pytest.approx(8.791e-3, abs=1e-6)
    assert min_single_ended_code(4.096) == -2400  # -0.3 V / 125 uV
    assert min_single_ended_code(6.144) == -1600  # -0.3 V / 187.5 uV
    assert min_single_ended_code(0.256) == -32768  # -0.3 V is beyond the range: no check possible


@pytest.mark.parametrize("data_rate_error", [-0.10, 0.0, 0.10])
@pytest.mark.parametrize("data_rate_sps", [128, 860])
def test_lean_scan_is_right_across_the_oscillator_tolerance(data_rate_error, data_rate_sps):
    """A chip at the datasheet's slow end (-10 %) with 110 us start-up still gives every channel its value."""
    _, _, _, adc = lean_rig(check_every=1, data_rate_error=data_rate_error, startup_s=110e-6)
    for _ in range(6):  # every scan checked: echo and OS bit confirm each conversion
        got = lean_scan(adc, data_rate_sps)
        assert got == pytest.approx(INPUTS_V, abs=125e-6 / 2 + 1e-12)
    assert adc.lean_checks == 6


def test_lean_scan_bus_cost_and_timing():
    clock, bus, _, adc = lean_rig(check_every=10)
    lean_scan(adc)  # scan 0 is checked: two extra config reads (no pointer write)
    assert bus.stats.transactions == 3 * 3 + 2
    n0, b0, t0 = bus.stats.transactions, bus.stats.busy_s, clock.monotonic()
    assert lean_scan(adc) == pytest.approx(INPUTS_V, abs=1e-4)
    # per channel: config write (4 bytes) + pointer write (2) + result read (3) = 0.38 + 0.20 + 0.29 ms
    assert bus.stats.transactions - n0 == 9
    assert bus.stats.busy_s - b0 == pytest.approx(3 * (38 + 20 + 29) / 100_000.0)
    elapsed_s = clock.monotonic() - t0
    assert 3 * worst_case_conversion_s(860) < elapsed_s < 3 * (worst_case_conversion_s(860) + 1e-3)
    careful_n0 = bus.stats.transactions
    adc.read_channels(INPUTS_V, data_rate_sps=860)  # careful: 7 segments per channel
    assert bus.stats.transactions - careful_n0 == 21


def test_lean_checks_rotate_over_the_channels():
    class Recorder(FakeADS1115):
        checked_muxes: list[int] = []

        def i2c_read(self, length: int) -> bytes:
            if self._pointer == regs.CONFIG.address:
                self.checked_muxes.append(regs.CONFIG.field("mux").get(self.config) - 4)
            return super().i2c_read(length)

    clock = VirtualClock()
    bus = FakeBus(clock)
    bus.attach(Recorder(clock))
    adc = ADS1115(bus, clock=clock, lean_check_every=2)
    for _ in range(8):
        adc.read_channels([2, 0, 1], data_rate_sps=860, verify="lean")
    # scans 0, 2, 4, 6 are checked, on channels 2, 0, 1, 2; two config reads each
    assert Recorder.checked_muxes == [2, 2, 0, 0, 1, 1, 2, 2]
    assert adc.lean_scans == 8 and adc.lean_checks == 4


def test_lean_scan_with_a_budget():
    clock, _, _, adc = lean_rig()
    lean_scan(adc)  # the checked scan 0; scan 1 is unchecked: 2.27 ms per read
    t0 = clock.monotonic()
    got = adc.read_channels([0, 1, 2], data_rate_sps=860, verify="lean", budget_s=2 * 2.5e-3)
    assert got[0] == pytest.approx(0.15, abs=1e-4) and got[1] == pytest.approx(1.65, abs=1e-4)
    assert got[2] is None
    assert clock.monotonic() - t0 <= 2 * 2.5e-3


def test_lean_bad_arguments_touch_nothing():
    clock, bus, _, adc = lean_rig()
    for call in (
        lambda: adc.read_channels([0], verify="fast"),
        lambda: adc.read_channels([0, 4], verify="lean"),
        lambda: adc.read_channels([0], verify="lean", data_rate_sps=100),
    ):
        with pytest.raises(ValueError):
            call()
    assert bus.stats.transactions == 0 and adc.lean_scans == 0
    for bad in (0, -1, 1.5):
        with pytest.raises(ValueError, match="lean_check_every"):
            ADS1115(bus, clock=clock, lean_check_every=bad)  # type: ignore[arg-type]  # 1.5: a caller's mistake, refused


# -- lean scan: faults still detected ------------------------------------------------------------
@pytest.mark.parametrize("kind", ["nack", "absent"])
def test_lean_no_answer_is_a_chip_io_error_on_any_scan(kind):
    _, bus, _, adc = lean_rig(check_every=1000)
    lean_scan(adc)  # the checked scan
    bus.inject_fault(ADDR, kind)
    with pytest.raises(ChipIOError, match="0x48"):
        lean_scan(adc)  # an unchecked scan
    bus.clear_faults()
    assert lean_scan(adc) == pytest.approx(INPUTS_V, abs=1e-4)


def test_lean_scan_retries_each_bus_call_as_often_as_the_careful_path():
    """The lean path tries each bus call once inline and hands a failure to with_retries: still
    ``attempts`` tries in all (3 by default), the last error named; occasional NACKs are ridden out."""
    _, bus, _, adc = lean_rig(check_every=1000)
    lean_scan(adc)  # the checked scan
    bus.inject_fault(ADDR, "nack", rate=1.0)
    errors0 = bus.stats.errors
    with pytest.raises(ChipIOError, match=r"0x48: write CONFIG: failed 3 times"):
        lean_scan(adc)
    assert bus.stats.errors - errors0 == 3
    bus.clear_faults()
    bus.inject_fault(ADDR, "nack", rate=0.2)
    ok = 0
    for _ in range(40):
        try:
            assert lean_scan(adc) == pytest.approx(INPUTS_V, abs=1e-4)
            ok += 1
        except ChipIOError:
            pass
    assert bus.stats.errors - errors0 > 3 + 20 and ok >= 30  # faults fired, nearly every scan survived


def test_with_retries_after_a_failed_inline_attempt():
    clock = CountingClock()
    calls: list[int] = []

    def nack() -> int:
        calls.append(1)
        raise OSError(121, "Remote I/O error")

    with pytest.raises(ChipIOError, match=r"x: failed 3 times, last error: \[Errno 121\]"):
        with_retries(nack, what="x", clock=clock, attempts=3, failed=OSError(5, "first"))
    assert len(calls) == 2 and clock.sleeps == 2  # the inline attempt was the first of three
    with pytest.raises(ChipIOError, match=r"failed 1 times, last error: \[Errno 5\] first"):
        with_retries(nack, what="x", clock=clock, attempts=1, failed=OSError(5, "first"))
    assert len(calls) == 2
    assert with_retries(lambda: 7, what="x", clock=clock, failed=OSError(5, "first")) == 7


def test_lean_stuck_bus_is_caught_by_the_next_checked_scan():
    _, bus, _, adc = lean_rig(check_every=4)
    lean_scan(adc)  # scan 0 checked
    bus.inject_fault(ADDR, "stuck")
    for _ in range(3):  # scans 1..3: unchecked, the stuck bus is not noticed ...
        got = lean_scan(adc)
    assert len(set(got.values())) == 1  # ... every channel reads the same repeated result
    with pytest.raises(ChipIOError, match="not finished"):
        lean_scan(adc)  # scan 4 is checked: OS never reads 1
    bus.clear_faults()
    for _ in range(4):
        assert lean_scan(adc) == pytest.approx(INPUTS_V, abs=1e-4)


def test_lean_corrupt_config_reads_are_caught_on_checked_scans():
    _, bus, _, adc = lean_rig(check_every=1)
    bus.inject_fault(ADDR, "corrupt")
    for _ in range(10):  # one flipped bit in every read: the two config reads always see one
        with pytest.raises(DriverError):
            lean_scan(adc)
    bus.clear_faults()
    assert lean_scan(adc) == pytest.approx(INPUTS_V, abs=1e-4)


def test_lean_bit7_on_the_result_high_byte_is_caught_by_the_range_check():
    _, bus, _, adc = lean_rig(check_every=1000)
    lean_scan(adc)
    bus.inject_fault(ADDR, "bit7")  # every read: bit 7 of one random byte
    caught = passed = 0
    for _ in range(30):
        try:
            got = lean_scan(adc)
        except CorruptReading as exc:
            assert "below the -0.3 V" in str(exc)
            caught += 1
            continue
        passed += 1
        # what passes had bit 7 set in a low byte: off by at most 128 LSB (16 mV), not detectable
        assert got == pytest.approx(INPUTS_V, abs=128 * 125e-6 + 1e-9)
    assert caught >= 15 and passed >= 1  # P(a scan's 3 results all hit in the low byte) = 1/8


def test_lean_conversion_that_never_starts_is_caught_on_checked_scans():
    clock = VirtualClock()
    bus = FakeBus(clock)
    bus.attach(NeverBusy(clock))
    adc = ADS1115(bus, clock=clock, lean_check_every=3)
    with pytest.raises(ChipIOError, match="did not start"):
        adc.read_channels([0, 1], data_rate_sps=860, verify="lean")


def test_lean_chip_slower_than_the_datasheet_is_caught_and_what_slips_through():
    """-45 % data rate: unchecked reads return the previous conversion; the next checked read raises.

    (At 860 SPS the result is read about 0.5 ms after the worst-case wait, so the lean scan still
    returns right values down to about -35 %; the checked OS read comes before that point.)
    """
    _, _, _, adc = lean_rig(check_every=3, data_rate_error=-0.45)
    with pytest.raises(ChipIOError, match="not finished.*worst case"):
        lean_scan(adc)  # scan 0 is checked
    got = lean_scan(adc)  # unchecked: results lag behind (not detected, see the docstring)
    assert got != pytest.approx(INPUTS_V, abs=1e-3)
    lean_scan(adc)
    with pytest.raises(ChipIOError, match="not finished"):
        lean_scan(adc)  # scan 3 is checked again


def test_careful_reads_reject_a_result_below_the_input_range(rig):
    clock, bus, _, adc = rig

    class SignFlip(FakeADS1115):
        def i2c_read(self, length: int) -> bytes:
            data = bytearray(super().i2c_read(length))
            if self._pointer == regs.CONVERSION.address:
                data[0] |= 0x80  # bit 7 of the high byte: 1.0 V (0x1F40) reads as 0x9F40
            return bytes(data)

    bus.detach(ADDR)
    bus.attach(SignFlip(clock)).set_input_volts(0, 1.0)
    with pytest.raises(CorruptReading, match=r"AIN0 reads -3\.0\d+ V.*below the -0.3 V"):
        adc.read_volts(0)
