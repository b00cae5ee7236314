"""TI ADS1115 16-bit ADC driver: single-shot reads of the single-ended inputs, channel scans, continuous mode.

Careful read (the default, for slow sensors): write the config word (OS=1 starts the conversion), read it
straight back to check that the chip took the word and is converting, wait the start-up and one nominal
conversion time (1/DR) from the write on the injected clock (one sleep: a chip at its nominal rate is then
done), poll the OS bit until it reads 1 (idle), then read the conversion register. Every read
of the config register is compared with the word written (all bits but OS read back as written), which
catches a stuck bus or bit errors on those reads. 7 bus segments per channel (1.85 ms at 100 kHz).

Lean scan (``read_channels(..., verify="lean")``, for the 100 Hz actuator loop): per channel, write the
config word, wait the worst-case single-shot time (see :func:`worst_case_conversion_s`), then read the
conversion register in one repeated-start transfer: 3 segments (0.87 ms). Every ``lean_check_every``-th
lean scan one channel (rotating) is checked: its config register is read right after the write (must echo
the word with OS=0: converting) and again after the wait (OS=1: done). Those two reads need no pointer
write, the pointer still addresses CONFIG after the config write. See :meth:`ADS1115.read_channels` for
what the lean scan still detects and what it does not.

Both paths reject a single-ended result below GND - 0.3 V (the absolute-maximum input), which is what a
set bit 7 in the result's high byte (the sign bit) looks like. Any other bit error inside the conversion
result cannot be detected: the chip sends no checksum.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from functools import lru_cache
from typing import NamedTuple, TypeVar

from smbus2 import i2c_msg  # the message type of i2c_rdwr (smbus2 and sim.fakebus.FakeBus)

from drivers import ads1115_registers as regs
from drivers.bus import I2CBus
from drivers.clock import SYSTEM_CLOCK, Clock
from drivers.errors import ChipIOError, CorruptReading, DriverError, NotReady
from drivers.regmap import Register, to_signed
from drivers.retry import with_retries

IO_OVERHEAD_S = 0.002  # bus time of one read (write, echo, poll, result ~1.6 ms at 100 kHz) plus slack
LEAN_IO_OVERHEAD_S = 0.001  # bus time of one lean read (write, result: 0.87 ms at 100 kHz) plus slack
POLL_SLACK_S = 0.005  # extra wait past 1.1/DR (oscillator tolerance) before a conversion counts as lost
# Datasheet SBAS444 section 7.5 (Electrical Characteristics): "data rate variation, all data rates: -10 %
# to +10 %", so a conversion may take 1/(0.9 DR).
DATA_RATE_TOLERANCE = 0.10
# TI E2E thread 477911 (ADS1115-Q1 conversion time, TI's answer): in single-shot mode the oscillator and
# internal circuitry need about 110 us after the config write's last ACK before converting; the
# datasheet's single-shot section says the device "powers up in approximately 25 us". The larger is used.
SINGLE_SHOT_STARTUP_S = 110e-6
VERIFY_MODES = ("careful", "lean")
MAX_SCAN_PLANS = 16  # distinct (channels, range, rate) scans kept prepared per chip; the service uses 2
_CONFIG_ADDRESS = regs.CONFIG.address
_CONVERSION_ADDRESS = regs.CONVERSION.address
T = TypeVar("T")


class _ScanPlan(NamedTuple):
    """One scan's arguments, validated, with what each of its reads needs."""

    reads: tuple[tuple[int, int, tuple[int, ...]], ...]  # (channel, config word, its bytes) in scan order
    lean_wait_s: float  # worst_case_conversion_s at the scan's rate
    low_code: int  # min_single_ended_code at the scan's range


@lru_cache(maxsize=256)  # pure; the limb loop asks for the same three words 100 times a second
def config_word(
    channel: int, fsr_v: float = 4.096, data_rate_sps: int = 128, *, single_shot: bool = True
) -> int:
    """Config word starting a conversion of AIN<channel> against GND, comparator disabled.

    >>> hex(config_word(0, 4.096, 128))
    '0xc383'
    """
    if not 0 <= channel < regs.CHANNELS:
        raise ValueError(f"ADS1115 channel must be 0..{regs.CHANNELS - 1}, got {channel!r}")
    return regs.CONFIG.encode(
        os=1,
        mux=regs.SINGLE_ENDED_MUX_BASE + channel,
        fsr_v=fsr_v,
        mode="single" if single_shot else "continuous",
        data_rate_sps=data_rate_sps,
        comp_mode="traditional",
        comp_pol="active_low",
        comp_lat="off",
        comp_que="disabled",
    )


def worst_case_conversion_s(data_rate_sps: int) -> float:
    """Longest single-shot conversion the datasheet allows: start-up + 1/(0.9 DR) (1.40 ms at 860 SPS).

    >>> round(worst_case_conversion_s(860) * 1e6)
    1402
    """
    return SINGLE_SHOT_STARTUP_S + regs.conversion_time_s(data_rate_sps) / (1.0 - DATA_RATE_TOLERANCE)


def min_single_ended_code(fsr_v: float) -> int:
    """Lowest code a single-ended input can produce: GND - 0.3 V (absolute maximum), or -FSR if lower.

    >>> min_single_ended_code(4.096)
    -2400
    """
    return max(-regs.FULL_SCALE_CODE, -round(regs.INPUT_MARGIN_V / regs.lsb_v(fsr_v)))


def _first_read_guess_s(data_rate_sps: int, lean: bool) -> float:
    """Time one read may take before any was measured (for read_channels' budget)."""
    if lean:
        return worst_case_conversion_s(data_rate_sps) + LEAN_IO_OVERHEAD_S
    return 1.1 * regs.conversion_time_s(data_rate_sps) + IO_OVERHEAD_S


def raw_to_volts(raw: int, fsr_v: float) -> float:
    """Signed conversion code to volts: raw * FSR / 32768 (0x7FFF at +-4.096 V is 4.095875 V)."""
    return raw * fsr_v / regs.FULL_SCALE_CODE


class ADS1115:
    """One ADS1115 on an I2C bus. Not thread-safe by itself; share the bus through ``LockedBus``."""

    def __init__(
        self,
        bus: I2CBus,
        address: int = regs.ADDRESS_GND,
        *,
        clock: Clock = SYSTEM_CLOCK,
        attempts: int = 3,
        lean_check_every: int = 10,
    ) -> None:
        if not (isinstance(lean_check_every, int) and lean_check_every >= 1):
            raise ValueError(f"lean_check_every must be an integer >= 1 (scans), got {lean_check_every!r}")
        self.bus = bus
        self.address = address
        self.clock = clock
        self.attempts = attempts
        self.lean_check_every = lean_check_every  # one checked channel every this many lean scans
        self.lean_scans = 0  # lean scans started
        self.lean_checks = 0  # lean reads that were checked (echo + OS)
        self._continuous_fsr_v: float | None = None
        self._plans: dict[tuple[tuple[int, ...], float, int], _ScanPlan] = {}

    # -- public API ------------------------------------------------------------------------------
    def read_volts(self, channel: int, *, fsr_v: float = 4.096, data_rate_sps: int = 128) -> float:
        """Single-shot, single-ended reading of AIN<channel> in volts (takes about 1/DR + 2 ms)."""
        return raw_to_volts(self.read_raw(channel, fsr_v=fsr_v, data_rate_sps=data_rate_sps), fsr_v)

    def read_raw(self, channel: int, *, fsr_v: float = 4.096, data_rate_sps: int = 128) -> int:
        """Single-shot, single-ended signed conversion code of AIN<channel>."""
        word = config_word(channel, fsr_v, data_rate_sps)
        return self._check_range(self._convert(word, data_rate_sps), fsr_v, channel)

    def read_channels(
        self,
        channels: Iterable[int],
        *,
        fsr_v: float = 4.096,
        data_rate_sps: int = 128,
        budget_s: float | None = None,
        verify: str = "careful",
    ) -> dict[int, float | None]:
        """Read several channels in order; once the next read would overrun ``budget_s`` the rest are None.

        The cost of the next read is estimated from the slowest read so far in this scan (before the
        first: 1.1/DR + 2 ms careful, the worst-case conversion + 1 ms lean). A transaction failure on
        any channel raises, as ``read_volts`` does.

        ``verify="careful"`` (default) reads each channel as :meth:`read_volts` does. ``verify="lean"``
        writes the config word, waits :func:`worst_case_conversion_s` and reads the result (3 bus
        segments instead of 7), and checks one channel (rotating) every ``lean_check_every`` scans.

        Still detected by the lean scan: a NACK or an absent chip (on every transaction, after the
        retries: ChipIOError); a result below GND - 0.3 V, e.g. a set bit 7 in its high byte
        (CorruptReading, every read); and, on checked reads, i.e. within ``lean_check_every`` scans:
        a config word the chip did not take or a bit error on a config read (CorruptReading), a
        conversion that did not start (OS already 1: ChipIOError), one still running after the
        worst-case time, i.e. a chip slower than the datasheet allows, and a stuck bus that repeats
        its answers (OS never goes to 1: ChipIOError).

        No longer detected: on unchecked reads, a conversion that did not start or was still running
        (the result would be the previous conversion's, possibly another channel's), and a stuck bus
        until the next checked read (meanwhile every channel may read the same repeated value); a
        bit error on an unchecked config write (the chip converts with the wrong word: wrong channel,
        range or rate) until the next checked read of that channel; bit errors in the result other
        than the sign bit (undetectable on both paths).
        """
        if verify not in VERIFY_MODES:
            raise ValueError(f"verify must be one of {', '.join(VERIFY_MODES)}, got {verify!r}")
        chans = tuple(channels)
        plan = self._plans.get((chans, fsr_v, data_rate_sps)) or self._plan(chans, fsr_v, data_rate_sps)
        if budget_s is not None and not (budget_s >= 0 and math.isfinite(budget_s)):
            raise ValueError(f"budget_s must be a finite number >= 0, got {budget_s}")
        lean = verify == "lean"
        checked = self._lean_checked_channel(chans) if lean else None
        result: dict[int, float | None] = dict.fromkeys(chans)
        clock = self.clock
        start_s = clock.monotonic() if budget_s is not None else 0.0
        guess_s = _first_read_guess_s(data_rate_sps, lean)
        slowest_s = 0.0
        for ch, word, data in plan.reads:
            if budget_s is not None:
                t0 = clock.monotonic()
                if (t0 - start_s) + (slowest_s or guess_s) > budget_s:
                    break
            if lean:
                raw = self._convert_lean(word, data, plan.lean_wait_s, data_rate_sps, check=ch == checked)
            else:
                raw = self._convert(word, data_rate_sps)
            if raw < plan.low_code:
                self._check_range(raw, fsr_v, ch)  # raises
            result[ch] = raw * fsr_v / regs.FULL_SCALE_CODE  # raw_to_volts, inline
            if budget_s is not None:
                slowest_s = max(slowest_s, clock.monotonic() - t0)
        return result

    def _plan(self, chans: tuple[int, ...], fsr_v: float, data_rate_sps: int) -> _ScanPlan:
        """Validate a scan's arguments once (before the bus) and keep what every scan of them needs."""
        if len(set(chans)) != len(chans):
            raise ValueError(f"channels must not repeat, got {list(chans)}")
        words = [config_word(ch, fsr_v, data_rate_sps) for ch in chans]  # validates ch, fsr_v, rate
        plan = _ScanPlan(
            tuple((ch, w, tuple(regs.CONFIG.to_bytes(w))) for ch, w in zip(chans, words, strict=True)),
            worst_case_conversion_s(data_rate_sps),
            min_single_ended_code(fsr_v),
        )
        if len(self._plans) >= MAX_SCAN_PLANS:
            self._plans.clear()
        self._plans[(chans, fsr_v, data_rate_sps)] = plan
        return plan

    def _lean_checked_channel(self, chans: tuple[int, ...]) -> int | None:
        """The channel this lean scan checks (None: no check this scan); counts the scan."""
        scan = self.lean_scans
        self.lean_scans += 1
        if not chans or scan % self.lean_check_every:
            return None
        return chans[(scan // self.lean_check_every) % len(chans)]

    def start_continuous(self, channel: int, *, fsr_v: float = 4.096, data_rate_sps: int = 128) -> None:
        """Convert AIN<channel> continuously; wait 2/DR (first result after a change) before reading."""
        word = config_word(channel, fsr_v, data_rate_sps, single_shot=False)
        self._write(regs.CONFIG, word)
        self._check_echo(self._read(regs.CONFIG), word)
        self._continuous_fsr_v = fsr_v

    def read_latest_volts(self) -> float:
        """The latest continuous-mode result, in volts (call ``start_continuous`` first)."""
        fsr_v = self._continuous_fsr_v
        if fsr_v is None:
            raise NotReady("ADS1115.read_latest_volts needs start_continuous() first")
        return raw_to_volts(to_signed(self._read(regs.CONVERSION), 16), fsr_v)

    def stop_continuous(self) -> None:
        """Back to single-shot / power-down (the config reset value)."""
        self._write(regs.CONFIG, regs.CONFIG.reset & ~regs.OS_MASK)
        self._continuous_fsr_v = None

    # -- the conversion --------------------------------------------------------------------------
    def _convert(self, word: int, data_rate_sps: int) -> int:
        t_conv_s = regs.conversion_time_s(data_rate_sps)
        t0 = self.clock.monotonic()
        self._write(regs.CONFIG, word)
        written_s = self.clock.monotonic()  # the conversion starts after the write's last ACK
        self._check_started(self._read(regs.CONFIG), word, t0, data_rate_sps)
        # One sleep to the nominal end (start-up + 1/DR after the write) finds a chip at its nominal
        # rate done; counting from before the write, the first poll always found it busy and slept again.
        self.clock.sleep(written_s + SINGLE_SHOT_STARTUP_S + t_conv_s - self.clock.monotonic())
        self._wait_idle(word, t0, deadline_s=t0 + 1.1 * t_conv_s + POLL_SLACK_S)
        return to_signed(self._read(regs.CONVERSION), 16)

    def _convert_lean(
        self, word: int, data: tuple[int, ...], wait_s: float, data_rate_sps: int, *, check: bool
    ) -> int:
        """Write, wait the worst case, read the result; with ``check`` also the echo and the OS bit.

        The hot path (60 scans a second): each bus call is tried once inline and handed to the retries
        only when it failed, the same attempts and errors as ``_write`` / ``_read``."""
        bus, address, clock = self.bus, self.address, self.clock
        try:
            bus.write_i2c_block_data(address, _CONFIG_ADDRESS, data)
        except DriverError:
            raise
        except OSError as exc:
            self._retry(lambda: bus.write_i2c_block_data(address, _CONFIG_ADDRESS, data), "write CONFIG", exc)
        t0 = clock.monotonic()  # the write has ended (the start-up counts from its last ACK)
        if check:
            self.lean_checks += 1
            self._check_started(self._read_pointed(regs.CONFIG), word, t0, data_rate_sps)
        clock.sleep(t0 + wait_s - clock.monotonic())
        if check:
            status = self._read_pointed(regs.CONFIG)
            self._check_echo(status, word)
            if not status & regs.OS_MASK:
                raise ChipIOError(
                    f"ADS1115 at 0x{address:02X}: conversion not finished after "
                    f"{(clock.monotonic() - t0) * 1e3:.2f} ms (OS bit still 0); the datasheet's "
                    f"worst case at {data_rate_sps} SPS is {wait_s * 1e3:.2f} ms"
                )
        try:
            got = bus.read_i2c_block_data(address, _CONVERSION_ADDRESS, 2)
        except DriverError:
            raise
        except OSError as exc:
            got = self._retry(
                lambda: bus.read_i2c_block_data(address, _CONVERSION_ADDRESS, 2), "read CONVERSION", exc
            )
        code = (got[0] << 8) | got[1]
        return code - 0x10000 if code & 0x8000 else code  # to_signed(code, 16)

    def _retry(self, action: Callable[[], T], what: str, failed: OSError) -> T:
        """The rest of ``with_retries``'s attempts after a first one made inline failed with ``failed``."""
        return with_retries(
            action,
            what=f"ADS1115 at 0x{self.address:02X}: {what}",
            clock=self.clock,
            attempts=self.attempts,
            failed=failed,
        )

    def _check_started(self, echo: int, word: int, t0: float, data_rate_sps: int) -> None:
        self._check_echo(echo, word)
        t_conv_s = regs.conversion_time_s(data_rate_sps)
        if echo & regs.OS_MASK and self.clock.monotonic() - t0 < 0.5 * t_conv_s:
            raise ChipIOError(
                f"ADS1115 at 0x{self.address:02X} did not start a conversion: OS reads 1 "
                f"{(self.clock.monotonic() - t0) * 1e3:.2f} ms after the start, a conversion takes "
                f"{t_conv_s * 1e3:.2f} ms"
            )

    def _check_range(self, raw: int, fsr_v: float, channel: int) -> int:
        low = min_single_ended_code(fsr_v)
        if raw < low:
            raise CorruptReading(
                f"ADS1115 at 0x{self.address:02X}: AIN{channel} reads {raw_to_volts(raw, fsr_v):.4f} V "
                f"(code {raw}), below the {-regs.INPUT_MARGIN_V} V a single-ended input can reach "
                f"(code {low}); a set sign bit on the bus?"
            )
        return raw

    def _wait_idle(self, word: int, t0: float, deadline_s: float) -> None:
        poll_s = 0.0002
        while True:
            status = self._read(regs.CONFIG)
            self._check_echo(status, word)
            if status & regs.OS_MASK:
                return
            if self.clock.monotonic() >= deadline_s:
                raise ChipIOError(
                    f"ADS1115 at 0x{self.address:02X}: conversion not finished after "
                    f"{(self.clock.monotonic() - t0) * 1e3:.2f} ms (OS bit still 0, expected 1 by "
                    f"{(deadline_s - t0) * 1e3:.2f} ms)"
                )
            self.clock.sleep(poll_s)

    def _check_echo(self, read_word: int, written: int) -> None:
        if (read_word ^ written) & ~regs.OS_MASK & 0xFFFF:
            raise CorruptReading(
                f"ADS1115 at 0x{self.address:02X}: config reads back 0x{read_word:04X}, expected "
                f"0x{written | regs.OS_MASK:04X} or 0x{written & ~regs.OS_MASK:04X} (OS may differ)"
            )

    # -- register access -------------------------------------------------------------------------
    def _write(self, reg: Register, word: int) -> None:
        data = list(reg.to_bytes(word))
        with_retries(
            lambda: self.bus.write_i2c_block_data(self.address, reg.address, data),
            what=f"ADS1115 at 0x{self.address:02X}: write {reg.name}",
            clock=self.clock,
            attempts=self.attempts,
        )

    def _read_pointed(self, reg: Register) -> int:
        """Read ``reg`` without a pointer write: only right after a write to ``reg`` set the pointer."""

        def once() -> bytes:
            msg = i2c_msg.read(self.address, reg.width_bytes)
            self.bus.i2c_rdwr(msg)
            return bytes(msg)

        data = with_retries(
            once,
            what=f"ADS1115 at 0x{self.address:02X}: read {reg.name} (pointer set)",
            clock=self.clock,
            attempts=self.attempts,
        )
        return reg.from_bytes(data)

    def _read(self, reg: Register) -> int:
        data = with_retries(
            lambda: self.bus.read_i2c_block_data(self.address, reg.address, reg.width_bytes),
            what=f"ADS1115 at 0x{self.address:02X}: read {reg.name}",
            clock=self.clock,
            attempts=self.attempts,
        )
        return reg.from_bytes(bytes(data))
