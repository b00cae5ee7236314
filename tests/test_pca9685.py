"""PCA9685: prescale and servo maths from docs/hardware.md §9 and §11, the emulator, and the driver against it."""

from __future__ import annotations

import pytest

from drivers import pca9685_registers as regs
from drivers.errors import ChipIOError, CorruptReading
from drivers.pca9685 import PCA9685, ChipWasReset, duty_to_counts, software_reset_all
from sim.chips.pca9685 import FakeGeneralCall, FakePCA9685
from sim.clock import VirtualClock
from sim.fakebus import FakeBus

ADDR = 0x40


@pytest.fixture
def rig():
    clock = VirtualClock()
    bus = FakeBus(clock)
    chip = bus.attach(FakePCA9685(clock))
    return clock, bus, chip, PCA9685(bus, clock=clock)


def wake(bus: FakeBus, clock: VirtualClock, mode1: int = regs.AI) -> None:
    bus.write_byte_data(ADDR, regs.MODE1.address, mode1)
    clock.advance(regs.OSC_SETTLE_S)


# -- pure functions ---------------------------------------------------------------------------------
@pytest.mark.parametrize("f_hz, prescale", [(50, 121), (60, 101), (200, 30), (1526, 3)])
def test_prescale_oracles(f_hz, prescale):
    assert regs.prescale_for(f_hz) == prescale


def test_prescale_is_clamped_and_checked():
    assert regs.prescale_for(5000) == 3
    assert regs.prescale_for(1) == 255
    with pytest.raises(ValueError, match="positive"):
        regs.prescale_for(0)


def test_actual_frequency_and_tick():
    assert regs.frequency_for(121) == pytest.approx(50.03, abs=0.005)
    assert 1 / (regs.frequency_for(121) * 4096) == pytest.approx(4.88e-6, abs=0.005e-6)
    assert regs.frequency_for(30) == pytest.approx(196.9, abs=0.05)  # power-on default, "about 200 Hz"


def test_duty_to_counts():
    assert duty_to_counts(0) == (0, 0x1000)
    assert duty_to_counts(1) == (0x1000, 0)
    assert duty_to_counts(0.25) == (0, 1024)
    for bad in (-0.1, 1.01, float("nan")):
        with pytest.raises(ValueError, match="0..1"):
            duty_to_counts(bad)


def test_led_register_addresses():
    assert regs.led_base(0) == 0x06 and regs.led_base(15) == 0x42
    assert regs.REGISTERS["LED15_OFF"].address == 0x44
    with pytest.raises(ValueError, match="0..15"):
        regs.led_base(16)


# -- emulator ---------------------------------------------------------------------------------------
def test_power_on_state(rig):
    _, bus, chip, _ = rig
    assert bus.read_byte_data(ADDR, regs.MODE1.address) == 0x11
    assert bus.read_byte_data(ADDR, regs.MODE2.address) == 0x04
    assert bus.read_byte_data(ADDR, regs.PRE_SCALE.address) == 0x1E
    assert bus.read_byte_data(ADDR, regs.ALLCALLADR.address) == 0xE0
    assert bus.read_byte_data(ADDR, 0x09) == 0x10  # LED0_OFF_H: full off
    assert chip.asleep and chip.duty(0) == 0.0


def test_prescale_is_written_only_in_sleep(rig):
    clock, bus, chip, _ = rig
    bus.write_byte_data(ADDR, regs.PRE_SCALE.address, 121)  # asleep at power-on: accepted
    assert chip.prescale == 121
    wake(bus, clock)
    bus.write_byte_data(ADDR, regs.PRE_SCALE.address, 30)
    assert chip.prescale == 121 and chip.ignored_prescale_writes == 1
    bus.write_byte_data(ADDR, regs.MODE1.address, regs.SLEEP)
    bus.write_byte_data(ADDR, regs.PRE_SCALE.address, 1)  # below the hardware minimum
    assert chip.prescale == 3


def test_auto_increment_block_write_and_read(rig):
    clock, bus, chip, _ = rig
    bus.write_i2c_block_data(ADDR, 0x06, [0x11, 0x02, 0x33, 0x04])  # AI off: all four land in 0x06
    assert chip.counts(0) == (0x0004, 0x1000)
    wake(bus, clock)
    bus.write_i2c_block_data(ADDR, 0x06, [0x11, 0x02, 0x33, 0x04])
    assert chip.counts(0) == (0x0211, 0x0433)
    assert bus.read_i2c_block_data(ADDR, 0x06, 4) == [0x11, 0x02, 0x33, 0x04]
    assert bus.read_i2c_block_data(ADDR, 0x44, 4) == [0x00, 0x10, regs.AI, 0x04]  # 0x45 rolls to MODE1


def test_reserved_registers_are_not_acknowledged(rig):
    _, bus, _, _ = rig
    with pytest.raises(OSError) as info:
        bus.write_byte_data(ADDR, 0x46, 0)
    assert info.value.errno == 121


def test_duty_full_bits_and_phase(rig):
    clock, bus, chip, _ = rig
    wake(bus, clock)
    bus.write_i2c_block_data(ADDR, regs.led_base(1), [0, 0x10, 0, 0])
    bus.write_i2c_block_data(ADDR, regs.led_base(2), [0, 0x10, 0, 0x10])  # both: full-off wins
    bus.write_i2c_block_data(ADDR, regs.led_base(3), [0x00, 0x0F, 0x00, 0x01])  # on at 3840, off at 256
    assert chip.duty(1) == 1.0 and chip.duty(2) == 0.0
    assert chip.duty(3) == pytest.approx(512 / 4096)
    assert bus.read_byte_data(ADDR, regs.led_base(1) + 1) == 0x10


def test_outputs_are_off_while_asleep_and_settling(rig):
    clock, bus, chip, _ = rig
    bus.write_byte_data(ADDR, regs.MODE1.address, regs.AI | regs.SLEEP)
    bus.write_i2c_block_data(ADDR, regs.led_base(0), [0, 0, 0, 0x08])
    assert chip.duty(0) == 0.0
    bus.write_byte_data(ADDR, regs.MODE1.address, regs.AI)
    assert chip.duty(0) == 0.0  # oscillator not yet settled
    clock.advance(regs.OSC_SETTLE_S)
    assert chip.duty(0) == 0.5


def test_all_led_registers_load_every_channel_and_read_zero(rig):
    clock, bus, chip, _ = rig
    wake(bus, clock)
    bus.write_i2c_block_data(ADDR, regs.ALL_LED_ON.address, [0, 0, 0x00, 0x04])
    assert [chip.duty(n) for n in range(16)] == [0.25] * 16
    assert bus.read_i2c_block_data(ADDR, regs.ALL_LED_ON.address, 4) == [0, 0, 0, 0]
    bus.write_byte_data(ADDR, regs.ALL_LED_OFF.address + 1, 0x10)
    assert [chip.duty(n) for n in range(16)] == [0.0] * 16


def test_restart_bit(rig):
    clock, bus, chip, _ = rig
    wake(bus, clock)
    bus.write_i2c_block_data(ADDR, regs.led_base(5), [0, 0, 0, 0x08])
    bus.write_byte_data(ADDR, regs.MODE1.address, regs.AI | regs.SLEEP)  # sleep with a channel running
    assert bus.read_byte_data(ADDR, regs.MODE1.address) == regs.RESTART | regs.AI | regs.SLEEP
    bus.write_byte_data(ADDR, regs.MODE1.address, regs.AI)
    bus.write_byte_data(ADDR, regs.MODE1.address, regs.AI | regs.RESTART)  # too soon: ignored
    clock.advance(regs.OSC_SETTLE_S)
    assert chip.duty(5) == 0.0 and chip.mode1 & regs.RESTART
    bus.write_byte_data(ADDR, regs.MODE1.address, regs.AI | regs.RESTART)
    assert chip.duty(5) == 0.5 and chip.mode1 == regs.AI


def test_software_reset_general_call():
    clock = VirtualClock()
    bus = FakeBus(clock)
    a, b = bus.attach(FakePCA9685(clock, 0x40)), bus.attach(FakePCA9685(clock, 0x41))
    bus.attach(FakeGeneralCall(a, b))
    for addr in (0x40, 0x41):
        PCA9685(bus, addr, clock=clock).set_frequency_hz(50)
    software_reset_all(bus)
    assert a.software_resets == b.software_resets == 1
    assert a.mode1 == b.mode1 == 0x11 and a.prescale == b.prescale == 30


# -- driver against the emulator --------------------------------------------------------------------
def test_reset_puts_the_chip_in_a_known_state(rig):
    clock, bus, chip, pwm = rig
    wake(bus, clock, regs.AI | regs.ALLCALL)
    bus.write_i2c_block_data(ADDR, regs.led_base(7), [0, 0x10, 0, 0])
    pwm.reset()
    assert chip.mode1 == regs.AI  # awake, auto-increment, ALLCALL off, no RESTART pending
    assert chip.oscillator_running
    assert [chip.duty(n) for n in range(16)] == [0.0] * 16
    assert bus.read_byte_data(ADDR, regs.MODE2.address) == 0x04


@pytest.mark.parametrize("f_hz", [50, 60, 200, 1526])
def test_set_frequency(rig, f_hz):
    clock, _, chip, pwm = rig
    t0 = clock.monotonic()
    actual = pwm.set_frequency_hz(f_hz)
    assert chip.prescale == regs.prescale_for(f_hz)
    assert actual == pytest.approx(chip.frequency_hz()) == pytest.approx(pwm.frequency_hz())
    assert actual == pytest.approx(f_hz, rel=0.02)
    assert clock.monotonic() - t0 >= regs.OSC_SETTLE_S
    assert chip.oscillator_running and chip.ignored_prescale_writes == 0


def test_frequency_change_keeps_running_channels(rig):
    _, _, chip, pwm = rig
    pwm.set_frequency_hz(1526)
    pwm.set_duty(4, 0.25)
    pwm.set_frequency_hz(1000)  # passes through SLEEP: RESTART must bring channel 4 back
    assert chip.duty(4) == 0.25 and chip.frequency_hz() == pytest.approx(1000, rel=0.05)


def test_frequency_out_of_range_is_refused_untouched(rig):
    _, bus, _, pwm = rig
    for bad in (2000, 10, 0, -50, float("inf")):
        with pytest.raises(ValueError, match="frequency"):
            pwm.set_frequency_hz(bad)
    assert bus.stats.transactions == 0


@pytest.mark.parametrize("pulse_us, counts", [(750, 154), (1000, 205), (1500, 307), (2000, 410), (2250, 461)])
def test_servo_pulses_at_50_hz(rig, pulse_us, counts):
    _, _, chip, pwm = rig
    pwm.set_frequency_hz(50)
    pwm.set_pulse_s(0, pulse_us * 1e-6)
    assert chip.counts(0) == (0, counts)
    assert chip.pulse_s(0) == pytest.approx(pulse_us * 1e-6, abs=2.5e-6)  # half a 4.88 us tick


def test_duty_full_on_full_off_all_off(rig):
    _, _, chip, pwm = rig
    pwm.reset()
    pwm.set_duty(2, 0.3)
    assert chip.duty(2) == pytest.approx(0.3, abs=1 / 8192)
    pwm.set_duty(3, 1.0)
    pwm.full_on(4)
    assert chip.duty(3) == chip.duty(4) == 1.0
    pwm.full_off(4)
    pwm.set_duty(3, 0.0)
    assert chip.duty(3) == chip.duty(4) == 0.0
    assert pwm.counts(4) == (0, 0x1000)
    pwm.set_duty(15, 0.5)
    pwm.all_off()
    assert [chip.duty(n) for n in range(16)] == [0.0] * 16


def test_driver_sets_auto_increment_on_a_fresh_chip(rig):
    _, _, chip, pwm = rig
    pwm.set_duty(6, 0.5)  # no reset(): AI is off at power-on
    assert chip.counts(6) == (0, 2048) and chip.mode1 & regs.AI


def test_frequency_is_read_from_a_configured_chip(rig):
    clock, bus, chip, pwm = rig
    pwm.set_frequency_hz(60)
    assert PCA9685(bus, clock=clock).frequency_hz() == pytest.approx(regs.frequency_for(101))
    assert PCA9685(bus, clock=clock, reference_clock_hz=26e6).frequency_hz() == pytest.approx(
        regs.frequency_for(101, 26e6)
    )


def test_bad_output_arguments_touch_nothing(rig):
    _, bus, _, pwm = rig
    pwm.set_frequency_hz(50)
    before = bus.stats.transactions
    for call in (
        lambda: pwm.set_duty(16, 0.5),
        lambda: pwm.set_duty(0, 1.5),
        lambda: pwm.set_pulse_s(0, 0.03),  # longer than the 20 ms period
        lambda: pwm.set_pulse_s(0, -1e-3),
        lambda: pwm.full_on(-1),
    ):
        with pytest.raises(ValueError):
            call()
    assert bus.stats.transactions == before
    with pytest.raises(ValueError, match="reference_clock_hz"):
        PCA9685(bus, reference_clock_hz=0)


# -- faults ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("kind", ["stuck", "corrupt", "bit7"])
def test_read_back_catches_bad_reads_then_recovers(rig, kind):
    _, bus, chip, pwm = rig
    pwm.reset()
    pwm.set_duty(1, 0.5)  # first answer for the stuck fault to repeat
    bus.inject_fault(ADDR, kind)
    if kind == "stuck":
        pwm.set_duty(1, 0.5)
    with pytest.raises(CorruptReading, match=r"0x40.*register 0x0A reads back"):
        pwm.set_duty(1, 0.25)  # bytes 00 00 00 04: every bit7 hit changes one
    bus.clear_faults()
    pwm.set_duty(1, 0.25)
    assert chip.duty(1) == 0.25


@pytest.mark.parametrize("kind", ["nack", "absent"])
def test_no_answer_is_a_chip_io_error_then_recovers(rig, kind):
    _, bus, chip, pwm = rig
    bus.inject_fault(ADDR, kind)
    with pytest.raises(ChipIOError, match="PCA9685 at 0x40"):
        pwm.set_frequency_hz(50)
    bus.clear_faults()
    pwm.set_frequency_hz(50)
    pwm.set_duty(0, 0.5)
    assert chip.duty(0) == 0.5


def test_occasional_nacks_are_retried(rig):
    _, bus, chip, pwm = rig
    pwm.set_frequency_hz(200)
    bus.inject_fault(ADDR, "nack", rate=0.2)
    ok = 0
    for i in range(40):
        try:
            pwm.set_duty(i % 16, 0.5)
            ok += 1
        except ChipIOError:
            pass
    assert bus.stats.errors > 10 and ok >= 30
    bus.clear_faults()
    assert all(chip.duty(n) in (0.0, 0.5) for n in range(16)) and chip.duty(0) == 0.5


def test_without_verification_no_reads_are_made(rig):
    clock, bus, chip, _ = rig
    pwm = PCA9685(bus, clock=clock, verify_writes=False)
    pwm.set_frequency_hz(50)
    before = bus.stats.transactions
    pwm.set_duty(0, 0.5)
    assert bus.stats.transactions == before + 1 and chip.duty(0) == 0.5


def test_context_exit_turns_every_output_off(rig):
    _, _, chip, pwm = rig
    with pwm:
        pwm.set_frequency_hz(1526)
        pwm.set_duty(0, 0.2)
        pwm.full_on(9)
        assert chip.duty(9) == 1.0
    assert [chip.duty(n) for n in range(16)] == [0.0] * 16


# -- block writes, unverified outputs and the periodic read-back -----------------------------------


def lean_pwm(bus: FakeBus, clock: VirtualClock, **kwargs) -> PCA9685:
    pwm = PCA9685(bus, clock=clock, verify_outputs=False, **kwargs)
    pwm.reset()
    pwm.set_frequency_hz(1526)
    return pwm


def test_set_duties_is_one_auto_increment_block_write(rig):
    clock, bus, chip, _ = rig
    pwm = lean_pwm(bus, clock)
    n0, b0 = bus.stats.transactions, bus.stats.busy_s
    pwm.set_duties(2, [0.25, 1.0])  # one limb: IN1 at 25 %, IN2 full on
    assert bus.stats.transactions - n0 == 1
    assert bus.stats.busy_s - b0 == pytest.approx((2 + 9 * (1 + 1 + 8)) / 100_000.0)  # 0.92 ms
    assert chip.counts(2) == (0, 1024) and chip.counts(3) == (0x1000, 0)
    assert chip.duty(2) == 0.25 and chip.duty(3) == 1.0


def test_set_duties_six_channels_of_three_limbs_in_24_bytes(rig):
    clock, bus, chip, _ = rig
    pwm = lean_pwm(bus, clock)
    n0 = bus.stats.transactions
    pwm.set_duties(0, [0.5, 0.0, 0.0, 0.75, 1.0, 1.0])
    assert bus.stats.transactions - n0 == 1
    assert [chip.duty(n) for n in range(6)] == [0.5, 0.0, 0.0, 0.75, 1.0, 1.0]
    assert bus.read_i2c_block_data(ADDR, regs.led_base(0), 24) == [
        0,
        0,
        0x00,
        0x08,
        0,
        0,
        0,
        0x10,
        0,
        0,
        0,
        0x10,
        0,
        0,
        0x00,
        0x0C,
        0,
        0x10,
        0,
        0,
        0,
        0x10,
        0,
        0,
    ]


def test_set_duties_verified_reads_the_block_back(rig):
    _, bus, chip, pwm = rig
    pwm.reset()
    n0 = bus.stats.transactions
    pwm.set_duties(4, [0.5, 0.25])
    assert bus.stats.transactions - n0 == 3  # block write, pointer write + 8-byte read
    assert (chip.duty(4), chip.duty(5)) == (0.5, 0.25)


def test_set_duties_bad_arguments_touch_nothing(rig):
    clock, bus, _, _ = rig
    pwm = lean_pwm(bus, clock)
    n0 = bus.stats.transactions
    for call, match in (
        (lambda: pwm.set_duties(0, [0.1] * 9), "1..8"),
        (lambda: pwm.set_duties(0, []), "1..8"),
        (lambda: pwm.set_duties(14, [0.1, 0.2, 0.3]), "0..15"),  # channel 16 does not exist
        (lambda: pwm.set_duties(-1, [0.1]), "0..15"),
        (lambda: pwm.set_duties(0, [0.1, 1.5]), "0..1"),
    ):
        with pytest.raises(ValueError, match=match):
            call()
    assert bus.stats.transactions == n0
    for bad in (0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="readback_period_s"):
            PCA9685(bus, clock=clock, readback_period_s=bad)


def test_unverified_outputs_keep_configuration_verified(rig):
    clock, bus, chip, _ = rig
    pwm = PCA9685(bus, clock=clock, verify_outputs=False)
    n0 = bus.stats.transactions
    pwm.set_frequency_hz(50)
    assert bus.stats.transactions - n0 > 5  # MODE1 / PRE_SCALE writes were read back
    n1 = bus.stats.transactions
    pwm.set_duty(0, 0.5)
    pwm.full_on(1)
    pwm.full_off(1)
    assert bus.stats.transactions - n1 == 3 and chip.duty(0) == 0.5
    pwm.set_duty(2, 0.5, verify=True)  # per call: read back
    assert bus.stats.transactions - n1 == 3 + 3


def test_periodic_readback_once_per_period(rig):
    clock, bus, _, _ = rig
    pwm = lean_pwm(bus, clock, readback_period_s=1.0)
    checks0 = pwm.checks
    n0 = bus.stats.transactions
    for i in range(50):  # 0.5 s of a 100 Hz loop: no reads
        pwm.set_duties(0, [0.3 + 0.001 * i, 0.0])
        clock.advance(0.01)
    assert bus.stats.transactions - n0 == 50 and pwm.checks == checks0
    clock.advance(0.5)
    n1 = bus.stats.transactions
    pwm.set_duty(4, 0.5)
    # write, then MODE1 (pointer + byte) and channels 0, 1 (one block) and 4 (one block)
    assert bus.stats.transactions - n1 == 1 + 2 + 2 + 2
    assert pwm.checks == checks0 + 1
    n2 = bus.stats.transactions
    pwm.set_duty(4, 0.25)  # the period starts again at the check
    assert bus.stats.transactions - n2 == 1


def test_a_chip_that_reset_itself_is_detected_within_one_period(rig):
    clock, bus, chip, _ = rig
    pwm = lean_pwm(bus, clock, readback_period_s=1.0)
    pwm.set_duties(0, [0.5, 0.0])
    chip.software_reset()  # a brown-out or a SWRST: MODE1 0x11, outputs off
    assert chip.duty(0) == 0.0
    pwm.set_duties(0, [0.6, 0.0])  # unnoticed inside the period (the chip stores it, but sleeps)
    clock.advance(1.0)
    with pytest.raises(ChipWasReset, match=r"0x40 has reset: MODE1 reads 0x11 \(SLEEP set\)"):
        pwm.set_duties(0, [0.7, 0.0])
    clock.advance(1.0)
    with pytest.raises(ChipWasReset):  # keeps saying so until the chip is set up again
        pwm.set_duties(0, [0.7, 0.0])
    pwm.reset()
    pwm.set_frequency_hz(1526)
    clock.advance(1.0)
    pwm.set_duties(0, [0.7, 0.0])
    assert chip.duty(0) == pytest.approx(0.7, abs=1 / 8192)
    pwm.check_outputs()  # passes


def test_a_lost_unverified_write_is_caught_by_the_readback(rig):
    clock, bus, _, _ = rig

    class LosesOneWrite(FakePCA9685):
        lose_next = False

        def i2c_write(self, data: bytes) -> None:
            if self.lose_next and data[0] == regs.led_base(3):
                self.lose_next = False
                return  # acknowledged, but never stored (e.g. a glitch on SDA)
            super().i2c_write(data)

    bus.detach(ADDR)
    lossy = bus.attach(LosesOneWrite(clock))
    pwm = lean_pwm(bus, clock)
    pwm.set_duty(3, 0.5)
    lossy.lose_next = True
    pwm.set_duty(3, 0.25)
    assert lossy.duty(3) == 0.5  # the output is not what was commanded ...
    lost = r"channels 3\.\.3 read back 00 00 00 08, 00 00 00 04 was written"
    with pytest.raises(CorruptReading, match=lost):
        pwm.check_outputs()  # ... and the read-back says so
    pwm.set_duty(3, 0.25)
    pwm.check_outputs()


def test_readback_none_never_reads(rig):
    clock, bus, _, _ = rig
    pwm = lean_pwm(bus, clock, readback_period_s=None)
    n0 = bus.stats.transactions
    for _ in range(5):
        clock.advance(2.0)
        pwm.set_duty(0, 0.5)
    assert bus.stats.transactions - n0 == 5


def test_docstring_examples_run():
    import doctest

    import drivers.pca9685

    failed, tried = doctest.testmod(drivers.pca9685)
    assert tried > 0 and failed == 0


def test_duties_are_the_duty_of_each_channel_kept_only_until_a_write_or_reset(rig):
    """What the world reads on every integration step: the same answers as duty(), the same tuple back
    while nothing changed, a new one after any write or reset, and never kept while settling."""
    clock, bus, chip, _ = rig
    channels = (0, 1, 3)
    bus.write_byte_data(ADDR, regs.MODE1.address, regs.AI | regs.SLEEP)
    bus.write_i2c_block_data(ADDR, regs.led_base(0), [0, 0, 0, 0x08])  # 0.5, but asleep
    asleep = chip.duties(channels)
    assert asleep == (0.0, 0.0, 0.0) and chip.duties(channels) is asleep
    bus.write_byte_data(ADDR, regs.MODE1.address, regs.AI)  # awake: settling for 500 us
    settling = chip.duties(channels)
    assert settling == (0.0, 0.0, 0.0) and chip.duties(channels) is not settling
    clock.advance(regs.OSC_SETTLE_S)
    running = chip.duties(channels)
    assert running == tuple(chip.duty(ch) for ch in channels) == (0.5, 0.0, 0.0)
    assert chip.duties(channels) is running
    bus.write_i2c_block_data(ADDR, regs.led_base(3), [0, 0, 0, 0x04])
    assert chip.duties(channels) == (0.5, 0.0, 0.25)
    chip.software_reset()
    assert chip.duties(channels) == (0.0, 0.0, 0.0)


def test_led_block_writes_mask_the_reserved_bits_and_roll_over_after_led15(rig):
    """A block within the LED registers (the drivers' every output write) lands byte by byte as the
    datasheet says: _H bits 7:5 reserved (read 0), the pointer past LED15_OFF_H back at MODE1."""
    clock, bus, chip, _ = rig
    wake(bus, clock)
    bus.write_i2c_block_data(ADDR, regs.led_base(14), [0xFF] * 8)  # LED14_ON_L .. LED15_OFF_H
    assert chip.counts(14) == chip.counts(15) == (0x1FFF, 0x1FFF)
    assert bus.read_i2c_block_data(ADDR, regs.led_base(15), 4) == [0xFF, 0x1F, 0xFF, 0x1F]
    assert list(chip.i2c_read(1)) == [regs.AI]  # the read ended at 0x45: the pointer rolled to MODE1
    chip.i2c_write(bytes([regs.led_base(15), 1, 2, 3, 4]))
    assert list(chip.i2c_read(1)) == [regs.AI]  # so did the write
    assert chip.counts(15) == (0x0201, 0x0403)
