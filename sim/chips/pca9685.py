"""Register-level emulator of the NXP PCA9685 PWM controller, observed through duty cycles and periods.

Modelled (datasheet sections 7.2-7.6): power-on registers (MODE1 0x11 = SLEEP | ALLCALL, MODE2 0x04,
every LEDn full-off, PRE_SCALE 30); the control register with auto-increment (AI) for block writes and
reads, rolling over from LED15_OFF_H (0x45) and from PRE_SCALE (0xFE) to MODE1; a NACK for a pointer at a
reserved address (0x46..0xF9); PRE_SCALE writes ignored unless SLEEP = 1, and values below 3 forced to 3;
outputs off while asleep and for the 500 us the oscillator needs after waking; the RESTART bit (set when
the chip is put to sleep with channels running; they stay off after waking until RESTART is written 1 at
least 500 us after waking, or a PWM register is written); EXTCLK sticky until reset; ALL_LED registers
that load every channel and read as zero; the SWRST general call through :class:`FakeGeneralCall`.

Not modelled: the ALLCALL / SUBADR addresses (the bus routes one address per chip), the external clock
input, OCH (outputs change at once), INVRT/OUTNE (``duty`` is the fraction of the period the LED output
is logically on), ON/OFF phase and the per-cycle update timing.
"""

from __future__ import annotations

from drivers import pca9685_registers as regs
from drivers.clock import Clock
from sim.fakebus import nack

_ALL_LED_FIRST = regs.ALL_LED_ON.address  # 0xFA
_ALL_LED_LAST = regs.ALL_LED_OFF.address + 1  # 0xFD
_FREQUENCY_HZ: dict[int, float] = {}  # PRE_SCALE value -> PWM frequency at the internal oscillator


class FakePCA9685:
    """Implements ``sim.fakebus.FakeChip``."""

    def __init__(self, clock: Clock, address: int = regs.ADDRESS_DEFAULT) -> None:
        self.clock = clock
        self.address = address
        self.ignored_prescale_writes = 0
        self.software_resets = 0
        self._generation = 0  # counts the writes and resets: what ``duties`` keeps is valid within one
        self._kept: dict[tuple[int, ...], tuple[int, tuple[float, ...]]] = {}
        self._power_on()

    def _power_on(self) -> None:
        self._generation += 1
        self._regs = bytearray(256)
        for r in regs.REGISTERS.values():
            self._regs[r.address : r.address + r.width_bytes] = r.to_bytes(r.reset)
        self._pointer = 0
        self._awake_since_s: float | None = None  # None while SLEEP = 1
        self._restart_pending = False

    # -- test-side API ---------------------------------------------------------------------------
    def software_reset(self) -> None:
        """What the SWRST general call does: every register back to its power-on value."""
        self.software_resets += 1
        self._power_on()

    @property
    def mode1(self) -> int:
        return self._read_reg(regs.MODE1.address)

    @property
    def prescale(self) -> int:
        return self._regs[regs.PRE_SCALE.address]

    @property
    def asleep(self) -> bool:
        return self._awake_since_s is None

    @property
    def oscillator_running(self) -> bool:
        since = self._awake_since_s
        return since is not None and self.clock.monotonic() - since >= regs.OSC_SETTLE_S

    def counts(self, channel: int) -> tuple[int, int]:
        """Raw (ON, OFF) register pairs, full bits included."""
        base = regs.led_base(channel)
        on = self._regs[base] | self._regs[base + 1] << 8
        off = self._regs[base + 2] | self._regs[base + 3] << 8
        return on, off

    def duty(self, channel: int) -> float:
        """Fraction of the period the output is on: 0 while asleep, settling or waiting for RESTART."""
        # The world asks for every drive on every integration step: the checks are inlined, cheapest first.
        r, base = self._regs, regs.led_base(channel)
        off = r[base + 2] | r[base + 3] << 8
        if off & regs.FULL_BIT or self._restart_pending:
            return 0.0
        since = self._awake_since_s
        if since is None or self.clock.monotonic() - since < regs.OSC_SETTLE_S:
            return 0.0
        on = r[base] | r[base + 1] << 8
        if on & regs.FULL_BIT:
            return 1.0
        high = ((off & regs.COUNT_MASK) - (on & regs.COUNT_MASK)) % regs.COUNTS_PER_PERIOD
        return high / regs.COUNTS_PER_PERIOD

    def duties(self, channels: tuple[int, ...]) -> tuple[float, ...]:
        """:meth:`duty` of each of ``channels``. The outputs change only at a write or a reset, and with
        time only while the oscillator settles: outside those 500 us the answer is kept (the same tuple)
        until the next write or reset, since the world asks on every integration step."""
        kept = self._kept.get(channels)
        if kept is not None and kept[0] == self._generation:
            return kept[1]
        since = self._awake_since_s  # settled (or asleep) before the duties are read: they hold until a write
        steady = since is None or self.clock.monotonic() - since >= regs.OSC_SETTLE_S
        values = tuple([self.duty(ch) for ch in channels])
        if steady:
            self._kept[channels] = (self._generation, values)
        return values

    def frequency_hz(self) -> float:
        prescale = self._regs[regs.PRE_SCALE.address]
        hz = _FREQUENCY_HZ.get(prescale)
        if hz is None:  # the world asks on every integration step; the prescaler seldom changes
            hz = _FREQUENCY_HZ[prescale] = regs.frequency_for(prescale)
        return hz

    def pulse_s(self, channel: int) -> float:
        """High time per period in seconds."""
        return self.duty(channel) / self.frequency_hz()

    # -- FakeChip --------------------------------------------------------------------------------
    def i2c_write(self, data: bytes) -> None:
        if not data:
            return
        self._generation += 1
        pointer = data[0]
        if regs.LED15_OFF_H < pointer < _ALL_LED_FIRST:
            raise nack(f"PCA9685 0x{self.address:02X}: reserved register 0x{pointer:02X}")
        n = len(data) - 1
        if n and self._in_led_block(pointer, n):  # the drivers' hot path: the byte loop below, at once
            r = self._regs
            for address in range(pointer, pointer + n):
                value = data[address - pointer + 1]
                r[address] = value & 0x1F if (address - regs.LED0_ON_L) % 2 else value  # _H bits 7:5
            self._pointer = 0 if pointer + n - 1 == regs.LED15_OFF_H else pointer + n
            self._restart_pending = False  # as below: a PWM write then STOP clears RESTART
            return
        self._pointer = pointer
        wrote_pwm = False
        for value in data[1:]:
            wrote_pwm |= self._is_pwm(self._pointer)
            self._write_reg(self._pointer, value)
            self._advance()
        if wrote_pwm:
            self._restart_pending = False  # datasheet 7.3.1.1: a PWM write then STOP clears RESTART

    def i2c_read(self, length: int) -> bytes:
        p = self._pointer
        if length and self._in_led_block(p, length):  # LED registers read as stored: the loop at once
            self._pointer = 0 if p + length - 1 == regs.LED15_OFF_H else p + length
            return bytes(self._regs[p : p + length])
        out = bytearray()
        for _ in range(length):
            out.append(self._read_reg(self._pointer))
            self._advance()
        return bytes(out)

    # -- behaviour -------------------------------------------------------------------------------
    def _in_led_block(self, pointer: int, n: int) -> bool:
        """n bytes from ``pointer`` stay within LED0_ON_L..LED15_OFF_H with auto-increment on: each goes
        to the next LED register, and the pointer rolls over only after LED15_OFF_H."""
        return (
            bool(self._regs[regs.MODE1.address] & regs.AI)
            and regs.LED0_ON_L <= pointer
            and pointer + n - 1 <= regs.LED15_OFF_H
        )

    def _advance(self) -> None:
        if not self._regs[regs.MODE1.address] & regs.AI:
            return
        p = self._pointer
        self._pointer = 0 if p in (regs.LED15_OFF_H, regs.PRE_SCALE.address) else (p + 1) & 0xFF

    @staticmethod
    def _is_pwm(address: int) -> bool:
        return regs.LED0_ON_L <= address <= regs.LED15_OFF_H or _ALL_LED_FIRST <= address <= _ALL_LED_LAST

    def _read_reg(self, address: int) -> int:
        if address == regs.MODE1.address:
            return self._regs[address] | (regs.RESTART if self._restart_pending else 0)
        if _ALL_LED_FIRST <= address <= _ALL_LED_LAST:
            return 0
        return self._regs[address]

    def _write_reg(self, address: int, value: int) -> None:
        if address == regs.MODE1.address:
            self._write_mode1(value)
        elif address == regs.PRE_SCALE.address:
            if self.asleep:
                self._regs[address] = max(regs.PRESCALE_MIN, value)
            else:
                self.ignored_prescale_writes += 1
        elif _ALL_LED_FIRST <= address <= _ALL_LED_LAST:
            k = address - _ALL_LED_FIRST
            for n in range(regs.CHANNELS):
                self._store_led(regs.led_base(n) + k, value)
        elif regs.LED0_ON_L <= address <= regs.LED15_OFF_H:
            self._store_led(address, value)
        elif address == regs.MODE2.address:
            self._regs[address] = value & 0x1F
        elif address < regs.LED0_ON_L:
            self._regs[address] = value  # SUBADRx, ALLCALLADR
        # 0xFF TestMode: ignored

    def _store_led(self, address: int, value: int) -> None:
        high_byte = (address - regs.LED0_ON_L) % 2 == 1
        self._regs[address] = value & 0x1F if high_byte else value  # _H bits 7:5 are reserved

    def _write_mode1(self, value: int) -> None:
        old = self._regs[regs.MODE1.address]
        new = (value & ~regs.RESTART) | (old & regs.EXTCLK)
        going_to_sleep = not old & regs.SLEEP and new & regs.SLEEP
        waking = old & regs.SLEEP and not new & regs.SLEEP
        restart_allowed = self.oscillator_running and not new & regs.SLEEP  # >= 500 us awake
        if value & regs.RESTART and self._restart_pending and restart_allowed:
            self._restart_pending = False
        self._regs[regs.MODE1.address] = new
        if going_to_sleep:
            if self.oscillator_running and any(not self.counts(n)[1] & regs.FULL_BIT for n in range(16)):
                self._restart_pending = True
            self._awake_since_s = None
        elif waking:
            self._awake_since_s = self.clock.monotonic()


class FakeGeneralCall:
    """The general-call address 0x00: the SWRST byte 0x06 resets every PCA9685 registered here."""

    address = regs.SWRST_ADDRESS

    def __init__(self, *chips: FakePCA9685) -> None:
        self.chips = list(chips)

    def add(self, chip: FakePCA9685) -> None:
        self.chips.append(chip)

    def i2c_write(self, data: bytes) -> None:
        if data == bytes([regs.SWRST_BYTE]):
            for chip in self.chips:
                chip.software_reset()

    def i2c_read(self, length: int) -> bytes:
        raise nack("general call: reads are not acknowledged")
