"""NXP PCA9685 16-channel PWM driver: frequency, duty, pulse width, full on/off.

All 16 channels share one frequency. The driver keeps MODE1.AI (auto-increment) set so a channel's four
count registers go in one block write, and :meth:`PCA9685.set_duties` writes up to 8 adjacent channels
(32 bytes, the SMBus block limit) in one. With MODE2.OCH = 0 (what ``reset()`` writes) the outputs change
at the STOP condition, so the channels of one block write switch together.

With ``verify_writes`` (the default) every register write is read back and compared; a mismatch after one
retry raises ``CorruptReading``, so a stuck bus or bit errors cannot leave an output silently different from
what was commanded. For a hot path, ``verify_outputs=False`` (or ``verify=False`` per call) skips the
read-back of output writes while configuration writes stay verified; then every ``readback_period_s``
(1 s by default) the next unverified write is followed by :meth:`PCA9685.check_outputs`: MODE1 (a chip
that reset itself is asleep with AI clear: :class:`ChipWasReset`) and the channels written unverified since
the last check are read back. Between checks a corrupted or lost output write goes unnoticed (for at most
one period, or until the output is written again).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import TypeVar

from drivers import pca9685_registers as regs
from drivers.bus import I2CBus
from drivers.clock import SYSTEM_CLOCK, Clock
from drivers.errors import CorruptReading, DriverError
from drivers.retry import with_retries

T = TypeVar("T")


MAX_BLOCK_CHANNELS = 8  # 8 channels x 4 count registers = 32 bytes, the SMBus block limit


class ChipWasReset(CorruptReading):
    """MODE1 reads the power-on state (SLEEP set): outputs are off; call reset() and set_frequency_hz()."""


def software_reset_all(bus: I2CBus) -> None:
    """SWRST general call (address 0x00, byte 0x06): power-on state for *every* PCA9685 on the bus."""
    bus.write_byte(regs.SWRST_ADDRESS, regs.SWRST_BYTE)


def duty_to_counts(duty: float) -> tuple[int, int]:
    """(ON, OFF) register pair for a duty cycle 0..1; 0 and 1 use the full-off / full-on bits."""
    if not (isinstance(duty, (int, float)) and 0.0 <= duty <= 1.0):
        raise ValueError(f"duty must be within 0..1, got {duty!r}")
    counts = round(duty * regs.COUNTS_PER_PERIOD)
    if counts <= 0:
        return 0, regs.FULL_BIT
    if counts >= regs.COUNTS_PER_PERIOD:
        return regs.FULL_BIT, 0
    return 0, counts


class PCA9685:
    """One PCA9685. Call ``reset()`` or ``set_frequency_hz()`` once before driving outputs."""

    def __init__(
        self,
        bus: I2CBus,
        address: int = regs.ADDRESS_DEFAULT,
        *,
        clock: Clock = SYSTEM_CLOCK,
        reference_clock_hz: float = regs.INTERNAL_OSC_HZ,
        verify_writes: bool = True,
        attempts: int = 3,
        verify_outputs: bool | None = None,
        readback_period_s: float | None = 1.0,
    ) -> None:
        if not reference_clock_hz > 0:
            raise ValueError(f"reference_clock_hz must be positive, got {reference_clock_hz}")
        if readback_period_s is not None and not (
            isinstance(readback_period_s, (int, float)) and 0 < readback_period_s < math.inf
        ):
            raise ValueError(
                f"readback_period_s must be a positive number of seconds or None, got {readback_period_s!r}"
            )
        self.bus = bus
        self.address = address
        self.clock = clock
        self.reference_clock_hz = float(reference_clock_hz)
        self.verify_writes = verify_writes  # every write, unless verify_outputs says otherwise for outputs
        self.verify_outputs = verify_writes if verify_outputs is None else verify_outputs
        self.readback_period_s = readback_period_s  # None: no periodic check of unverified writes
        self.attempts = attempts
        self.checks = 0  # check_outputs() runs
        self._prescale: int | None = None  # cached once written or read
        self._auto_increment_on = False
        self._mode1: int | None = None  # last MODE1 written (RESTART excluded)
        self._shadow: dict[int, tuple[int, int]] = {}  # channel -> (ON, OFF) as last written
        self._unverified: set[int] = set()  # channels written without read-back since the last check
        self._last_check_s = clock.monotonic()

    def __enter__(self) -> PCA9685:
        return self

    def __exit__(self, *exc: object) -> None:
        self.all_off()  # leave every output (servo, H-bridge) off

    # -- configuration ---------------------------------------------------------------------------
    def reset(self) -> None:
        """Known state: all outputs full-off, totem-pole outputs, awake, auto-increment on, ALLCALL off.

        Per chip (not the SWRST general call, which would reset every PCA9685 on the bus). The
        prescale is left as it is.
        """
        self._write_mode1(regs.SLEEP | regs.AI)
        self._auto_increment_on = True
        self.all_off(verify=self.verify_writes)
        self._write(regs.MODE2.address, [regs.MODE2.reset])
        self._write_mode1(regs.AI)
        self.clock.sleep(regs.OSC_SETTLE_S)

    def set_frequency_hz(self, f_hz: float) -> float:
        """Set the shared PWM frequency; returns the actual frequency (e.g. 50 Hz -> 50.03 Hz).

        PRE_SCALE is written in SLEEP (the chip ignores it otherwise), then the oscillator is woken, given
        its 500 us to settle, and channels that were running are restarted. A frequency outside what
        the chip can make with this reference clock (prescale 3..255) raises ValueError.
        """
        if not (isinstance(f_hz, (int, float)) and math.isfinite(f_hz) and f_hz > 0):
            raise ValueError(f"frequency must be a positive number of Hz, got {f_hz!r}")
        wanted = regs.unclamped_prescale(f_hz, self.reference_clock_hz)
        if not regs.PRESCALE_MIN <= wanted <= regs.PRESCALE_MAX:
            lo = regs.frequency_for(regs.PRESCALE_MAX, self.reference_clock_hz)
            hi = regs.frequency_for(regs.PRESCALE_MIN, self.reference_clock_hz)
            raise ValueError(f"PCA9685 frequency must be within {lo:.2f}..{hi:.1f} Hz, got {f_hz} Hz")
        old = self._read_byte(regs.MODE1.address)
        awake = (old & ~(regs.RESTART | regs.SLEEP)) | regs.AI
        self._write_mode1((old & ~regs.RESTART) | regs.SLEEP)
        self._write(regs.PRE_SCALE.address, [wanted])
        self._prescale = wanted
        self._write_mode1(awake)
        self._auto_increment_on = True
        self.clock.sleep(regs.OSC_SETTLE_S)
        if self._read_byte(regs.MODE1.address) & regs.RESTART:
            self._write_byte(regs.MODE1.address, awake | regs.RESTART)  # restart the held channels
        return self.frequency_hz()

    def frequency_hz(self) -> float:
        """Actual output frequency from PRE_SCALE (read from the chip once, then cached)."""
        if self._prescale is None:
            self._prescale = self._read_byte(regs.PRE_SCALE.address)
        return regs.frequency_for(self._prescale, self.reference_clock_hz)

    # -- outputs ---------------------------------------------------------------------------------
    def set_duty(self, channel: int, duty: float, *, verify: bool | None = None) -> None:
        """Fraction of the period the output is on, 0..1 (0 and 1 use full-off / full-on).

        ``verify`` overrides ``verify_outputs`` for this write (False: no read-back).
        """
        on, off = duty_to_counts(duty)
        self._set_counts(channel, on, off, verify)

    def set_duties(self, first_channel: int, duties: Sequence[float], *, verify: bool | None = None) -> None:
        """Duties of adjacent channels ``first_channel``, ``first_channel + 1``, ... in ONE block write.

        Up to 8 channels (32 bytes); with OCH = 0 they all change at the STOP. An H-bridge's two inputs on
        adjacent channels therefore switch together. Every value is checked before the bus is touched.
        """
        counts = [duty_to_counts(d) for d in duties]
        if not 1 <= len(counts) <= MAX_BLOCK_CHANNELS:
            raise ValueError(f"set_duties takes 1..{MAX_BLOCK_CHANNELS} duties (32 bytes), got {len(counts)}")
        regs.led_base(first_channel)
        regs.led_base(first_channel + len(counts) - 1)  # the last channel must exist too
        self._write_channels(first_channel, counts, verify)

    def set_pulse_s(self, channel: int, seconds: float) -> None:
        """High time per period in seconds (servos: 1.5e-3 at 50 Hz is 307 counts)."""
        period_s = 1.0 / self.frequency_hz()
        if not (isinstance(seconds, (int, float)) and 0.0 <= seconds <= period_s):
            raise ValueError(f"pulse must be within 0..{period_s:.6f} s (one period), got {seconds!r}")
        counts = round(seconds / period_s * regs.COUNTS_PER_PERIOD)
        self.set_duty(channel, counts / regs.COUNTS_PER_PERIOD)

    def full_on(self, channel: int, *, verify: bool | None = None) -> None:
        self._set_counts(channel, regs.FULL_BIT, 0, verify)

    def full_off(self, channel: int, *, verify: bool | None = None) -> None:
        self._set_counts(channel, 0, regs.FULL_BIT, verify)

    def all_off(self, *, verify: bool | None = None) -> None:
        """Full-off on every channel through ALL_LED_OFF_H (one transaction)."""
        self._ensure_auto_increment()
        data = list(regs.ALL_LED_ON.to_bytes(0) + regs.ALL_LED_OFF.to_bytes(regs.FULL_BIT))
        check = self._verifying(verify)
        self._forget(range(regs.CHANNELS))
        self._write_block(regs.ALL_LED_ON.address, data)
        if check:  # ALL_LED reads as zero: check that channel 0 took it (same bytes)
            self._expect(regs.led_base(0), data)
        self._remember(0, [(0, regs.FULL_BIT)] * regs.CHANNELS, verified=check)
        if not check:
            self._maybe_check()

    def check_outputs(self) -> None:
        """Read back MODE1 and the channels written without read-back since the last check.

        Raises :class:`ChipWasReset` when MODE1 has SLEEP set although the driver woke the chip (power-on
        or SWRST state: every output off, PRE_SCALE back at 30), :class:`CorruptReading` when MODE1 or a
        channel differs from what was written. Costs a MODE1 read plus one block read per 8 channels.
        """
        self._last_check_s = self.clock.monotonic()
        self.checks += 1
        mode1 = self._read_byte(regs.MODE1.address)
        expected = self._mode1
        if expected is not None and mode1 & regs.SLEEP and not expected & regs.SLEEP:
            self._auto_increment_on = bool(mode1 & regs.AI)
            self._unverified.clear()
            raise ChipWasReset(
                f"PCA9685 at 0x{self.address:02X} has reset: MODE1 reads 0x{mode1:02X} (SLEEP set), the "
                f"driver left it at 0x{expected:02X}; every output is off until reset() and "
                "set_frequency_hz()"
            )
        if expected is not None and (mode1 ^ expected) & ~regs.RESTART & 0xFF:
            raise CorruptReading(
                f"PCA9685 at 0x{self.address:02X}: MODE1 reads 0x{mode1:02X}, expected 0x{expected:02X}"
            )
        pending = sorted(self._unverified)
        for first, count in _runs(pending, MAX_BLOCK_CHANNELS):
            self._expect_channels(first, count)
        self._unverified.difference_update(pending)

    def counts(self, channel: int) -> tuple[int, int]:
        """(ON, OFF) register pair of a channel as read from the chip."""
        data = self._read_block(regs.led_base(channel), 4)
        return data[0] | data[1] << 8, data[2] | data[3] << 8

    def _set_counts(self, channel: int, on: int, off: int, verify: bool | None = None) -> None:
        regs.led_base(channel)
        self._write_channels(channel, [(on, off)], verify)

    def _write_channels(self, first: int, counts: list[tuple[int, int]], verify: bool | None) -> None:
        data = [b for pair in counts for b in _count_bytes(pair)]
        check = self._verifying(verify)
        self._ensure_auto_increment()
        channels = range(first, first + len(counts))
        self._forget(channels)  # unknown until the write succeeds
        self._write(regs.led_base(first), data, verify=check)
        self._remember(first, counts, verified=check)
        if not check:
            self._maybe_check()

    # -- the shadow of written outputs -------------------------------------------------------------
    def _verifying(self, verify: bool | None) -> bool:
        return self.verify_outputs if verify is None else bool(verify)

    def _forget(self, channels: range) -> None:
        for ch in channels:
            self._shadow.pop(ch, None)
            self._unverified.discard(ch)

    def _remember(self, first: int, counts: list[tuple[int, int]], *, verified: bool) -> None:
        for i, pair in enumerate(counts):
            self._shadow[first + i] = pair
            if not verified:
                self._unverified.add(first + i)

    def _maybe_check(self) -> None:
        period = self.readback_period_s
        if period is not None and self.clock.monotonic() - self._last_check_s >= period:
            self.check_outputs()

    def _expect_channels(self, first: int, count: int) -> None:
        want = [b for ch in range(first, first + count) for b in _count_bytes(self._shadow[ch])]
        got = self._read_block(regs.led_base(first), len(want))
        if got != want:
            raise CorruptReading(
                f"PCA9685 at 0x{self.address:02X}: channels {first}..{first + count - 1} read back "
                f"{_hex(got)}, {_hex(want)} was written"
            )

    # -- register access -------------------------------------------------------------------------
    def _ensure_auto_increment(self) -> None:
        if self._auto_increment_on:
            return
        mode1 = self._read_byte(regs.MODE1.address)
        if not mode1 & regs.AI:
            # not through _write_mode1: the expected MODE1 stays what reset()/set_frequency_hz() left,
            # so a chip found asleep here (it reset itself) is still reported by check_outputs()
            self._write(regs.MODE1.address, [(mode1 & ~regs.RESTART) | regs.AI], ignore_mask=regs.RESTART)
            if self._mode1 is not None:
                self._mode1 |= regs.AI
        self._auto_increment_on = True

    def _write_mode1(self, value: int) -> None:
        self._write(regs.MODE1.address, [value], ignore_mask=regs.RESTART)
        self._mode1 = value & ~regs.RESTART & 0xFF

    def _write(
        self, address: int, data: list[int], *, ignore_mask: int = 0, verify: bool | None = None
    ) -> None:
        """Write (block if several bytes) and, if verifying, read back; one retry before giving up."""
        check = self.verify_writes if verify is None else verify
        got: list[int] = []
        for _ in range(2):
            if len(data) == 1:
                self._write_byte(address, data[0])
            else:
                self._write_block(address, data)
            if not check:
                return
            got = self._read_block(address, len(data))
            if got == data or all((g ^ d) & ~ignore_mask & 0xFF == 0 for g, d in zip(got, data)):
                return
        raise CorruptReading(
            f"PCA9685 at 0x{self.address:02X}: register 0x{address:02X} reads back {_hex(got)} "
            f"after writing {_hex(data)}"
        )

    def _expect(self, address: int, data: list[int]) -> None:
        got = self._read_block(address, len(data))
        if got != data:
            raise CorruptReading(
                f"PCA9685 at 0x{self.address:02X}: register 0x{address:02X} reads {_hex(got)}, "
                f"expected {_hex(data)}"
            )

    def _write_byte(self, address: int, value: int) -> None:
        self._transfer(lambda: self.bus.write_byte_data(self.address, address, value), address)

    def _read_byte(self, address: int) -> int:
        return int(self._transfer(lambda: self.bus.read_byte_data(self.address, address), address))

    def _read_block(self, address: int, length: int) -> list[int]:
        if length == 1:
            return [self._read_byte(address)]
        return list(
            self._transfer(lambda: self.bus.read_i2c_block_data(self.address, address, length), address)
        )

    def _write_block(self, address: int, data: list[int]) -> None:
        self._transfer(lambda: self.bus.write_i2c_block_data(self.address, address, data), address)

    def _transfer(self, action: Callable[[], T], register: int) -> T:
        """``with_retries``, its first attempt made here: on the hot path, the retry machinery and its
        message are built only when a transfer fails."""
        if self.attempts >= 1:  # (fewer: with_retries refuses the count, before any transfer)
            try:
                return action()
            except DriverError:
                raise
            except OSError as exc:
                failed: OSError | None = exc
        else:
            failed = None
        what = f"PCA9685 at 0x{self.address:02X}: register 0x{register:02X}"
        return with_retries(action, what=what, clock=self.clock, attempts=self.attempts, failed=failed)


def _count_bytes(pair: tuple[int, int]) -> tuple[int, int, int, int]:
    on, off = pair
    return on & 0xFF, on >> 8, off & 0xFF, off >> 8


def _runs(channels: list[int], max_len: int) -> list[tuple[int, int]]:
    """Sorted channels -> (first, count) runs of adjacent channels, each at most ``max_len`` long.

    >>> _runs([0, 1, 2, 5, 6, 9], 2)
    [(0, 2), (2, 1), (5, 2), (9, 1)]
    """
    runs: list[tuple[int, int]] = []
    for ch in channels:
        if runs and runs[-1][0] + runs[-1][1] == ch and runs[-1][1] < max_len:
            runs[-1] = (runs[-1][0], runs[-1][1] + 1)
        else:
            runs.append((ch, 1))
    return runs


def _hex(data: list[int]) -> str:
    return " ".join(f"{b:02X}" for b in data)
