"""Bosch BNO055 absolute-orientation IMU: init sequence, decoding and validation over any transport.

``BNO055(transport)`` works the same over :class:`~drivers.bno055_transport.BNO055I2C` and
:class:`~drivers.bno055_transport.BNO055UART`; every wait goes through the injected clock.

On a Raspberry Pi the hardware I2C controller mishandles the BNO055's clock stretching and returns
bytes with bit 7 wrongly set (temperature jumps by 128, MSB flips). The driver therefore validates what
it reads and re-reads a bounded number of times; what still fails raises
:class:`~drivers.errors.CorruptReading`, never a bad value. What is checked:

- slowly changing single bytes (CALIB_STAT, TEMP) must read the same 3 times in a row, the
  calibration profile twice;
- OPR_MODE is read back after every mode change (bit 7 is reserved and reads 0);
- the hot-path burst starts at PAGE_ID, which must read 0, so a corrupted first byte (the documented
  single-byte symptom) is caught before it can land on a data byte;
- every vector is range-checked against the widest full scale (a set bit 7 in the high byte of a
  positive value lands far outside it), the quaternion's norm must be 1 within ``quat_norm_tol``;
- temperature must lie in the rated -40..85 C and must not differ from the last good value by 128;
- optionally (``confirm_burst``), the burst is read twice and both must agree, which catches what the
  range checks cannot (a random bit error in any data byte) at twice the bus time; the same error
  twice in a row still passes (about 1 in 376 pairs for one random flipped bit per read);
- optionally (``frozen_after_s``), a burst that comes back bit-identical for that long raises
  ``ChipIOError``: a live part's LSBs always carry noise, so that is a stuck bus or a hung sensor
  (off by default because a noiseless emulator in a still world repeats itself legitimately).

Not detectable from one read: bit 7 set in the *low* byte of a 16-bit value (a 128-LSB step, e.g.
1.28 m/s^2 or 8 dps) unless it breaks the quaternion norm; bit 7 set in the high byte of a gyro value
above 48 dps (it stays inside +-2000 dps); the same corruption repeated on every read of a byte whose
every value is legal (CALIB_STAT). Where that matters, use the UART (the project default) or slow the
bus; see docs/hardware.md §3.
"""

from __future__ import annotations

import functools
import math
import struct
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, NamedTuple, TypeVar

from drivers.bno055_registers import (
    ACCEL_LSB_PER_M_S2,
    ACCEL_MAX_LSB,
    ANY_TO_CONFIG_S,
    BOOT_TIMEOUT_S,
    BURST_LENGTH,
    BURST_START,
    CALIBRATION_ADDRESS,
    CALIBRATION_LENGTH,
    CHIP_ID_VALUE,
    CONFIG_TO_ANY_S,
    DEFAULT_I2C_ADDRESS,
    EULER_LSB_PER_DEG,
    FUSION_MODES,
    GYRO_LSB_PER_DPS,
    GYRO_MAX_LSB,
    MAG_LSB_PER_UT,
    MAG_XY_MAX_LSB,
    PAGE0,
    QUATERNION_LSB_PER_UNIT,
    RESET_TIME_S,
    SYS_TRIGGER_CLK_SEL,
    SYS_TRIGGER_RST_SYS,
    TEMP_RANGE_C,
    OperationMode,
    PowerMode,
)
from drivers.bno055_transport import BNO055I2C, BNO055UART, BNO055Transport
from drivers.bus import I2CBus
from drivers.clock import SYSTEM_CLOCK, Clock
from drivers.errors import ChipIOError, ChipNotFound, CorruptReading, NotReady

if TYPE_CHECKING:
    import serial

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]
T = TypeVar("T")

_REG = {name: reg.address for name, reg in PAGE0.items()}
BOOT_POLL_S = 0.01
RESET_SILENCE_S = 0.02  # how long to look for the chip going quiet after the reset write
STABLE_READS = 3  # equal consecutive reads that make a single byte trustworthy
QUAT_MARGIN_LSB = 64  # components of a unit quaternion stay within +-2^14 (+ rounding)
POWER_MODE_SETTLE_S = 0.01  # Adafruit waits 10 ms after PWR_MODE; not a datasheet figure


# -- pure decoding -----------------------------------------------------------------------------------
def int16s_from_raw(raw: bytes, count: int) -> tuple[int, ...]:
    """``count`` little-endian int16 from ``raw`` (the BNO055 data format)."""
    if len(raw) != 2 * count:
        raise ValueError(f"expected {2 * count} bytes for {count} int16 values, got {len(raw)}")
    return struct.unpack(f"<{count}h", bytes(raw))


def _scaled(raw: bytes, count: int, lsb_per_unit: float) -> tuple[float, ...]:
    return tuple(v / lsb_per_unit for v in int16s_from_raw(raw, count))


def _vec3(values: Sequence[float]) -> Vec3:
    x, y, z = values
    return x, y, z


def quaternion_wxyz_from_raw(raw: bytes) -> Quat:
    """QUA_DATA (8 bytes, w x y z) -> unit quaternion; 1 = 2^14 LSB."""
    w, x, y, z = _scaled(raw, 4, QUATERNION_LSB_PER_UNIT)
    return w, x, y, z


def euler_deg_from_raw(raw: bytes) -> Vec3:
    """EUL_DATA (6 bytes) -> (heading, roll, pitch) in degrees; 1 deg = 16 LSB."""
    return _vec3(_scaled(raw, 3, EULER_LSB_PER_DEG))


def gyro_rad_s_from_raw(raw: bytes) -> Vec3:
    """GYR_DATA (6 bytes) -> rad/s; 1 dps = 16 LSB."""
    return _vec3([math.radians(v) for v in _scaled(raw, 3, GYRO_LSB_PER_DPS)])


def accel_m_s2_from_raw(raw: bytes) -> Vec3:
    """ACC/LIA/GRV_DATA (6 bytes) -> m/s^2; 1 m/s^2 = 100 LSB."""
    return _vec3(_scaled(raw, 3, ACCEL_LSB_PER_M_S2))


def mag_ut_from_raw(raw: bytes) -> Vec3:
    """MAG_DATA (6 bytes) -> microtesla; 1 uT = 16 LSB."""
    return _vec3(_scaled(raw, 3, MAG_LSB_PER_UT))


def temperature_c_from_raw(byte: int) -> float:
    """TEMP (int8) -> Celsius; 1 C = 1 LSB."""
    if not 0 <= byte <= 0xFF:
        raise ValueError(f"TEMP is one byte, got {byte}")
    return float(byte - 256 if byte & 0x80 else byte)


def calibration_from_stat(byte: int) -> dict[str, int]:
    """CALIB_STAT -> {sys, gyro, accel, mag}, each 0..3 (3 = fully calibrated). 0x3C -> 0, 3, 3, 0."""
    if not 0 <= byte <= 0xFF:
        raise ValueError(f"CALIB_STAT is one byte, got {byte}")
    return dict(_calibration_fields(byte))  # a fresh dict: the caller may keep or change it


@functools.lru_cache(maxsize=256)
def _calibration_fields(byte: int) -> tuple[tuple[str, int], ...]:
    """The register map's decoding of one CALIB_STAT value, done once per value (it changes rarely)."""
    return tuple((k, int(v)) for k, v in PAGE0["CALIB_STAT"].decode(byte).items())  # type: ignore[call-overload]  # fields without a value table decode to int codes


# -- pure validation ---------------------------------------------------------------------------------
def check_range_lsb(what: str, raw: bytes, lo: int, hi: int, count: int = 3) -> None:
    for axis, v in enumerate(int16s_from_raw(raw, count)):
        if not lo <= v <= hi:
            raise CorruptReading(f"{what}[{axis}] = {v} LSB outside {lo}..{hi} LSB")


def check_quaternion(q: Sequence[float], tol: float) -> None:
    norm = math.sqrt(sum(c * c for c in q))
    if norm == 0.0:
        raise NotReady("quaternion is all zero: fusion output not available yet")
    if abs(norm - 1.0) > tol:
        raise CorruptReading(f"quaternion norm {norm:.5f} outside 1 +- {tol}")


def check_temperature(t_c: float, last_c: float | None) -> None:
    lo, hi = TEMP_RANGE_C
    if not lo <= t_c <= hi:
        raise CorruptReading(f"temperature {t_c:.0f} C outside the rated {lo}..{hi} C")
    if last_c is not None and abs(t_c - last_c) == 128:
        raise CorruptReading(f"temperature {t_c:.0f} C jumped by 128 from {last_c:.0f} C (bit 7 flip)")


def _check_euler(raw: bytes) -> None:
    heading, roll, pitch = int16s_from_raw(raw, 3)
    margin = round(EULER_LSB_PER_DEG)  # 1 degree
    tilt = round(180 * EULER_LSB_PER_DEG) + margin
    if not -margin <= heading <= round(360 * EULER_LSB_PER_DEG) + margin:
        raise CorruptReading(f"Euler heading {heading} LSB outside 0..360 deg")
    for name, v in (("roll", roll), ("pitch", pitch)):
        if not -tilt <= v <= tilt:
            raise CorruptReading(f"Euler {name} {v} LSB outside +-180 deg")


def _check_mag(raw: bytes) -> None:
    x, y, _ = int16s_from_raw(raw, 3)
    for axis, v in enumerate((x, y)):
        if abs(v) > MAG_XY_MAX_LSB:
            raise CorruptReading(f"mag[{axis}] = {v} LSB beyond +-{MAG_XY_MAX_LSB} LSB (1300 uT)")


class ImuSample(NamedTuple):
    """One burst read of the data block, in SI units (body frame of the chip). Immutable; a NamedTuple
    rather than a frozen dataclass because one is built per read (60 a second) and costs a quarter."""

    quaternion_wxyz: Quat
    gyro_rad_s: Vec3
    accel_m_s2: Vec3
    mag_ut: Vec3
    euler_deg: Vec3  # heading, roll, pitch
    linear_accel_m_s2: Vec3
    gravity_m_s2: Vec3
    temperature_c: float
    calibration: dict[str, int]


@dataclass
class BNO055Stats:
    corrupt_reads: int = 0  # readings rejected by validation (then retried)
    last_error: str = ""


def _burst_span(name: str) -> tuple[int, int]:
    reg = PAGE0[name]
    start = reg.address - BURST_START
    return start, start + reg.width_bytes


# each data register's place in the burst, computed once (the hot path slices 60 bursts a second); as
# (start, stop) integers, not slice objects: the optional compiled build (docs/architecture.md) indexes
# bytes by integers only
_BURST_SPANS = {
    name: _burst_span(name)
    for name in (
        "ACC_DATA",
        "MAG_DATA",
        "GYR_DATA",
        "EUL_DATA",
        "QUA_DATA",
        "LIA_DATA",
        "GRV_DATA",
        "TEMP",
        "CALIB_STAT",
    )
}


def _burst_slice(raw: bytes, name: str) -> bytes:
    start, stop = _BURST_SPANS[name]
    return raw[start:stop]


def _burst_struct() -> struct.Struct:
    """The whole burst as one little-endian struct, from the register map: the PAGE_ID sentinel (u8),
    the seven data vectors (int16 each), TEMP (int8), CALIB_STAT (u8); checked to tile the burst."""
    regs = sorted(
        (r for r in PAGE0.values() if BURST_START <= r.address < BURST_START + BURST_LENGTH),
        key=lambda r: r.address,
    )
    fmt, at = "<", BURST_START
    for reg in regs:
        if reg.address != at:
            raise AssertionError(f"burst register map has a gap at 0x{at:02X}")
        fmt += "b" if reg.name == "TEMP" else "B" if reg.width_bytes == 1 else f"{reg.width_bytes // 2}h"
        at += reg.width_bytes
    burst = struct.Struct(fmt)
    if burst.size != BURST_LENGTH:
        raise AssertionError(f"burst struct {fmt} is {burst.size} bytes, not {BURST_LENGTH}")
    return burst


_BURST = _burst_struct()  # "<B3h3h3h3h4h3h3hbB"
_RAD_PER_DEG = math.pi / 180.0  # math.radians' own factor: the same doubles as gyro_rad_s_from_raw
_EULER_MARGIN_LSB = round(EULER_LSB_PER_DEG)  # 1 degree, as _check_euler
_HEADING_MAX_LSB = round(360 * EULER_LSB_PER_DEG) + _EULER_MARGIN_LSB
_TILT_MAX_LSB = round(180 * EULER_LSB_PER_DEG) + _EULER_MARGIN_LSB
_QUAT_MAX_LSB = round(QUATERNION_LSB_PER_UNIT) + QUAT_MARGIN_LSB


# -- the driver --------------------------------------------------------------------------------------
class BNO055:
    """The chip model over a transport. Call :meth:`begin` before reading."""

    def __init__(
        self,
        transport: BNO055Transport,
        *,
        clock: Clock = SYSTEM_CLOCK,
        attempts: int = 3,
        quat_norm_tol: float = 0.01,
        frozen_after_s: float | None = None,
        confirm_burst: bool = False,
    ) -> None:
        if attempts < 1:
            raise ValueError(f"attempts must be >= 1, got {attempts}")
        if frozen_after_s is not None and not (math.isfinite(frozen_after_s) and frozen_after_s > 0):
            raise ValueError(f"frozen_after_s must be > 0 s or None, got {frozen_after_s}")
        if not 0 < quat_norm_tol < 1:
            raise ValueError(f"quat_norm_tol must be within (0, 1), got {quat_norm_tol}")
        self.transport = transport
        self.clock = clock
        self.attempts = attempts
        self.quat_norm_tol = quat_norm_tol
        # A live part's accel/mag LSBs always carry noise, so a bit-identical burst for this long
        # means a stuck bus or a hung sensor. Off by default: an emulator without noise repeats itself.
        self.frozen_after_s = frozen_after_s
        # Range checks cannot see most single-bit errors in a data byte; reading the burst twice and
        # requiring both to agree can (twice the bus time; a fusion update between the two is a retry).
        self.confirm_burst = bool(confirm_burst)
        self._last_burst: bytes | None = None
        self._burst_since_s = 0.0
        self.stats = BNO055Stats()
        self._mode: OperationMode | None = None  # unknown until begin()
        self._last_temp_c: float | None = None
        self._last_calib: int | None = None

    @classmethod
    def i2c(cls, bus: I2CBus, address: int = DEFAULT_I2C_ADDRESS, *, clock: Clock = SYSTEM_CLOCK) -> BNO055:
        return cls(BNO055I2C(bus, address), clock=clock)

    @classmethod
    def uart(
        cls, port: str | serial.Serial, *, timeout_s: float = 0.1, clock: Clock = SYSTEM_CLOCK
    ) -> BNO055:
        return cls(BNO055UART(port, timeout_s=timeout_s), clock=clock)

    def close(self) -> None:
        self.transport.close()

    @property
    def mode(self) -> OperationMode | None:
        return self._mode

    # -- start-up ------------------------------------------------------------------------------------
    def begin(
        self,
        calibration: bytes | None = None,
        *,
        mode: OperationMode = OperationMode.NDOF,
        external_crystal: bool = False,
    ) -> None:
        """Boot wait, identity check, reset, normal power, page 0, optional calibration, then ``mode``."""
        if calibration is not None:
            _check_calibration_bytes(calibration)
        self.wait_for_boot()
        self.set_mode(OperationMode.CONFIG)
        self.transport.write(_REG["SYS_TRIGGER"], bytes([SYS_TRIGGER_RST_SYS]), ack=False)
        self._await_reset_silence()
        self.clock.sleep(RESET_TIME_S)  # 650 ms typical (datasheet); then poll until it answers
        self._mode = OperationMode.CONFIG  # a reset always lands in CONFIG
        self.wait_for_boot(BOOT_TIMEOUT_S - RESET_TIME_S)
        self._write_u8("PWR_MODE", PowerMode.NORMAL)
        self.clock.sleep(POWER_MODE_SETTLE_S)
        self._write_u8("PAGE_ID", 0)
        if calibration is not None:
            self._write_calibration(calibration)
        self._write_u8("SYS_TRIGGER", SYS_TRIGGER_CLK_SEL if external_crystal else 0x00)
        self._last_temp_c = None
        self._last_calib = None
        self.set_mode(mode)

    def _await_reset_silence(self) -> None:
        """Poll until the chip stops answering (it is rebooting), for at most RESET_SILENCE_S.

        The reset write is not acknowledged on the UART, so this poll is the only sign it arrived; being
        sent after it, the poll is also handled after it, which keeps the reset wait from starting early
        (matters for emulators on a virtual clock). A chip that keeps answering is not an error here:
        the wait and the boot poll that follow decide.
        """
        deadline = self.clock.monotonic() + RESET_SILENCE_S
        while self.clock.monotonic() < deadline:
            try:
                self.transport.read(_REG["CHIP_ID"], 1, attempts=1)
            except ChipIOError:
                return
            self.clock.sleep(BOOT_POLL_S / 2)

    def wait_for_boot(self, timeout_s: float = BOOT_TIMEOUT_S) -> None:
        """Poll CHIP_ID on the clock until it reads 0xA0; ChipNotFound (expected vs actual) otherwise."""
        deadline = self.clock.monotonic() + timeout_s
        seen: int | None = None
        error = ""
        while True:
            try:
                seen = self.transport.read(_REG["CHIP_ID"], 1, attempts=1)[0]
                if seen == CHIP_ID_VALUE:
                    return
            except ChipIOError as exc:  # NACKs or silence while the chip boots
                error = str(exc)
            if self.clock.monotonic() >= deadline:
                break
            self.clock.sleep(BOOT_POLL_S)
        if seen is None:
            raise ChipNotFound(f"BNO055 did not answer within {timeout_s:.3f} s: {error}")
        raise ChipNotFound(f"BNO055 bad chip id (0x{seen:02X} != 0x{CHIP_ID_VALUE:02X})")

    # -- modes ---------------------------------------------------------------------------------------
    def set_mode(self, mode: OperationMode | int) -> None:
        """Write OPR_MODE, wait the datasheet switching time, verify the read-back (rewrite if needed)."""
        try:
            target = OperationMode(mode)
        except ValueError:
            names = ", ".join(m.name for m in OperationMode)
            raise ValueError(f"OPR_MODE 0x{int(mode):02X} is not one of {names}") from None
        wait_s = ANY_TO_CONFIG_S if target == OperationMode.CONFIG or self._mode is None else CONFIG_TO_ANY_S
        for _ in range(self.attempts):
            self._write_u8("OPR_MODE", target)
            self.clock.sleep(wait_s)
            try:
                got = self._read_opr_mode()
            except CorruptReading as exc:
                self._note(exc)
                continue
            if got == target:
                self._mode = target
                return
            self._note(CorruptReading(f"OPR_MODE read back 0x{got:02X}, wrote 0x{target:02X}"))
        raise CorruptReading(f"BNO055 mode switch to {target.name} not confirmed: {self.stats.last_error}")

    def _read_opr_mode(self) -> int:
        byte = self.transport.read(_REG["OPR_MODE"], 1)[0]
        if byte & 0x80:  # reserved, reads 0: set means the Pi's clock-stretching bug
            raise CorruptReading(f"OPR_MODE read 0x{byte:02X} with reserved bit 7 set")
        return int(PAGE0["OPR_MODE"].field("mode").get(byte))

    # -- single quantities ---------------------------------------------------------------------------
    def read_quaternion_wxyz(self) -> Quat:
        """Orientation as a unit quaternion (w, x, y, z); fusion modes only."""
        self._require_fusion("quaternion")
        return self._validated("quaternion", lambda: self._quat(self._read("QUA_DATA")))

    def read_euler_deg(self) -> Vec3:
        """(heading, roll, pitch) in degrees; fusion modes only. Prefer the quaternion (fw 0x0311 bug)."""
        self._require_fusion("Euler angles")

        def once() -> Vec3:
            raw = self._read("EUL_DATA")
            _check_euler(raw)
            return euler_deg_from_raw(raw)

        return self._validated("Euler angles", once)

    def read_gyro_rad_s(self) -> Vec3:
        """Angular rate in rad/s."""
        return self._validated("gyro", lambda: self._vector("GYR_DATA", GYRO_MAX_LSB, gyro_rad_s_from_raw))

    def read_accel_m_s2(self) -> Vec3:
        """Acceleration (specific force) in m/s^2."""
        return self._validated("accel", lambda: self._vector("ACC_DATA", ACCEL_MAX_LSB, accel_m_s2_from_raw))

    def read_linear_accel_m_s2(self) -> Vec3:
        """Acceleration without gravity, m/s^2; fusion modes only."""
        self._require_fusion("linear acceleration")
        return self._validated(
            "linear accel", lambda: self._vector("LIA_DATA", ACCEL_MAX_LSB, accel_m_s2_from_raw)
        )

    def read_gravity_m_s2(self) -> Vec3:
        """Gravity vector in the chip frame, m/s^2; fusion modes only."""
        self._require_fusion("gravity")
        return self._validated(
            "gravity", lambda: self._vector("GRV_DATA", ACCEL_MAX_LSB, accel_m_s2_from_raw)
        )

    def read_mag_ut(self) -> Vec3:
        """Magnetic field in microtesla."""

        def once() -> Vec3:
            raw = self._read("MAG_DATA")
            _check_mag(raw)
            return mag_ut_from_raw(raw)

        return self._validated("mag", once)

    def read_temperature_c(self) -> float:
        """Chip temperature in Celsius (three equal reads in a row, range and 128-jump checks)."""

        def once() -> float:
            t = temperature_c_from_raw(self._read_stable("TEMP"))
            check_temperature(t, self._last_temp_c)
            return t

        t = self._validated("temperature", once)
        self._last_temp_c = t
        return t

    def read_calibration(self) -> dict[str, int]:
        """CALIB_STAT as {sys, gyro, accel, mag}, each 0..3; three reads in a row must agree."""
        byte = self._validated("CALIB_STAT", lambda: self._read_stable("CALIB_STAT"))
        self._last_calib = byte
        return calibration_from_stat(byte)

    # -- the hot path --------------------------------------------------------------------------------
    def read_all(self) -> ImuSample:
        """Every data register in one transfer (PAGE_ID sentinel + 0x08..0x35), validated."""
        self._require_fusion("read_all")
        sample = self._validated("burst", self._burst_once)
        self._last_temp_c = sample.temperature_c
        return sample

    def _check_not_frozen(self, raw: bytes) -> None:
        """Raise if the same burst has come back for ``frozen_after_s`` (not retried: it would repeat)."""
        if self.frozen_after_s is None:
            return
        now = self.clock.monotonic()
        if raw != self._last_burst:
            self._last_burst, self._burst_since_s = raw, now
            return
        if now - self._burst_since_s >= self.frozen_after_s:
            raise ChipIOError(
                f"BNO055 data frozen: the same {len(raw)}-byte burst for {now - self._burst_since_s:.2f} s "
                f"(limit {self.frozen_after_s} s): a stuck bus or a hung sensor"
            )

    def _burst_once(self) -> ImuSample:
        raw = self.transport.read(BURST_START, BURST_LENGTH)
        if len(raw) != BURST_LENGTH:
            raise CorruptReading(f"burst returned {len(raw)} bytes, expected {BURST_LENGTH}")
        if raw[0] != 0:
            raise CorruptReading(f"PAGE_ID sentinel read 0x{raw[0]:02X}, expected 0x00")
        if self.confirm_burst:
            again = self.transport.read(BURST_START, BURST_LENGTH)
            if bytes(again) != bytes(raw):
                raise CorruptReading("burst differs between two back-to-back reads")
        self._check_not_frozen(raw)
        # One unpack, then the checks and scales of the single-register reads written out on the ints
        # (the same doubles: test_bno055 compares them); any failed check is named by _burst_refusal.
        (_, ax, ay, az, mx, my, mz, gx, gy, gz, eh, er, ep, qw, qx, qy, qz,
         lx, ly, lz, rx, ry, rz, temp, calib) = _BURST.unpack(raw)  # fmt: skip
        a, g, m, t, q = ACCEL_MAX_LSB, GYRO_MAX_LSB, MAG_XY_MAX_LSB, _TILT_MAX_LSB, _QUAT_MAX_LSB
        temp_c = float(temp)
        lo_c, hi_c = TEMP_RANGE_C
        last_c = self._last_temp_c
        if not (
            -a <= ax <= a and -a <= ay <= a and -a <= az <= a
            and -a <= lx <= a and -a <= ly <= a and -a <= lz <= a
            and -a <= rx <= a and -a <= ry <= a and -a <= rz <= a
            and -g <= gx <= g and -g <= gy <= g and -g <= gz <= g
            and -m <= mx <= m and -m <= my <= m
            and -_EULER_MARGIN_LSB <= eh <= _HEADING_MAX_LSB and -t <= er <= t and -t <= ep <= t
            and lo_c <= temp_c <= hi_c and (last_c is None or abs(temp_c - last_c) != 128)
            and -q <= qw <= q and -q <= qx <= q and -q <= qy <= q and -q <= qz <= q
        ):  # fmt: skip
            self._burst_refusal(raw)
        w, x, y, z = (
            qw / QUATERNION_LSB_PER_UNIT,
            qx / QUATERNION_LSB_PER_UNIT,
            qy / QUATERNION_LSB_PER_UNIT,
            qz / QUATERNION_LSB_PER_UNIT,
        )
        norm = math.sqrt(w * w + x * x + y * y + z * z)
        if norm == 0.0 or abs(norm - 1.0) > self.quat_norm_tol:
            check_quaternion((w, x, y, z), self.quat_norm_tol)  # raises, naming what is wrong
        return ImuSample(
            (w, x, y, z),
            ((gx / GYRO_LSB_PER_DPS) * _RAD_PER_DEG, (gy / GYRO_LSB_PER_DPS) * _RAD_PER_DEG,
             (gz / GYRO_LSB_PER_DPS) * _RAD_PER_DEG),
            (ax / ACCEL_LSB_PER_M_S2, ay / ACCEL_LSB_PER_M_S2, az / ACCEL_LSB_PER_M_S2),
            (mx / MAG_LSB_PER_UT, my / MAG_LSB_PER_UT, mz / MAG_LSB_PER_UT),
            (eh / EULER_LSB_PER_DEG, er / EULER_LSB_PER_DEG, ep / EULER_LSB_PER_DEG),
            (lx / ACCEL_LSB_PER_M_S2, ly / ACCEL_LSB_PER_M_S2, lz / ACCEL_LSB_PER_M_S2),
            (rx / ACCEL_LSB_PER_M_S2, ry / ACCEL_LSB_PER_M_S2, rz / ACCEL_LSB_PER_M_S2),
            temp_c,
            calibration_from_stat(self._confirm_calib(calib)),
        )  # fmt: skip

    def _burst_refusal(self, raw: bytes) -> None:
        """Raise the refusal of a burst that failed a range check: the single-register checks, in the
        order the burst applies them, so its message names the register and the value."""
        for name in ("ACC_DATA", "LIA_DATA", "GRV_DATA"):
            check_range_lsb(name, _burst_slice(raw, name), -ACCEL_MAX_LSB, ACCEL_MAX_LSB)
        check_range_lsb("GYR_DATA", _burst_slice(raw, "GYR_DATA"), -GYRO_MAX_LSB, GYRO_MAX_LSB)
        _check_mag(_burst_slice(raw, "MAG_DATA"))
        _check_euler(_burst_slice(raw, "EUL_DATA"))
        check_temperature(temperature_c_from_raw(_burst_slice(raw, "TEMP")[0]), self._last_temp_c)
        self._quat(_burst_slice(raw, "QUA_DATA"))
        raise AssertionError("a burst failed a range check that no single-register check refuses")

    def _confirm_calib(self, byte: int) -> int:
        """CALIB_STAT changes rarely: a changed value must match a stable single-byte re-read.

        A bit-7 corruption repeats identically, so this is probabilistic: a wrong value passes only if
        the burst and all re-reads are hit (rate^4).
        """
        if byte != self._last_calib:
            again = self._read_stable("CALIB_STAT")
            if again != byte:
                raise CorruptReading(f"CALIB_STAT 0x{byte:02X} in the burst, 0x{again:02X} on re-read")
            self._last_calib = byte
        return byte

    # -- calibration profile -------------------------------------------------------------------------
    def save_calibration(self) -> bytes:
        """The 22 offset/radius bytes at 0x55, read in CONFIG mode (two reads must agree)."""
        previous = self._mode_or_config()
        self.set_mode(OperationMode.CONFIG)
        try:
            return self._validated("calibration profile", self._read_profile_stable)
        finally:
            self.set_mode(previous)

    def load_calibration(self, data: bytes) -> None:
        """Write a profile from :meth:`save_calibration` (22 bytes) in CONFIG mode, then restore the mode."""
        _check_calibration_bytes(data)
        previous = self._mode_or_config()
        self.set_mode(OperationMode.CONFIG)
        try:
            self._write_calibration(bytes(data))
        finally:
            self.set_mode(previous)

    def _write_calibration(self, data: bytes) -> None:
        self.transport.write(CALIBRATION_ADDRESS, data)
        got = self._validated("calibration profile", self._read_profile_stable)
        if got != data:
            raise ChipIOError(f"calibration write not applied: read back {got.hex()} for {data.hex()}")

    def _read_profile_stable(self) -> bytes:
        first = self.transport.read(CALIBRATION_ADDRESS, CALIBRATION_LENGTH)
        second = self.transport.read(CALIBRATION_ADDRESS, CALIBRATION_LENGTH)
        if first != second:
            raise CorruptReading(f"calibration profile differs between reads: {first.hex()} / {second.hex()}")
        return first

    # -- helpers -------------------------------------------------------------------------------------
    def _mode_or_config(self) -> OperationMode:
        return OperationMode.CONFIG if self._mode is None else self._mode

    def _require_fusion(self, what: str) -> None:
        if self._mode not in FUSION_MODES:
            name = "unknown (begin() not called)" if self._mode is None else self._mode.name
            raise NotReady(f"{what} needs a fusion mode (e.g. NDOF); the mode is {name}")

    def _read(self, name: str) -> bytes:
        reg = PAGE0[name]
        return self.transport.read(reg.address, reg.width_bytes)

    def _read_stable(self, name: str) -> int:
        """A single byte read until ``STABLE_READS`` consecutive reads agree (bounded)."""
        seen = [self._read(name)[0]]
        run = 1
        for _ in range(STABLE_READS - 1 + self.attempts):
            current = self._read(name)[0]
            run = run + 1 if current == seen[-1] else 1
            if current != seen[-1]:
                self.stats.corrupt_reads += 1
            seen.append(current)
            if run == STABLE_READS:
                return current
        reads = " ".join(f"0x{b:02X}" for b in seen)
        raise CorruptReading(f"{name} never read the same {STABLE_READS} times in a row: {reads}")

    def _write_u8(self, name: str, value: int) -> None:
        self.transport.write(_REG[name], bytes([int(value) & 0xFF]))

    def _quat(self, raw: bytes) -> Quat:
        limit = round(QUATERNION_LSB_PER_UNIT) + QUAT_MARGIN_LSB
        check_range_lsb("QUA_DATA", raw, -limit, limit, 4)
        q = quaternion_wxyz_from_raw(raw)
        check_quaternion(q, self.quat_norm_tol)
        return q

    def _vector(self, name: str, max_lsb: int, decode: Callable[[bytes], Vec3]) -> Vec3:
        raw = self._read(name)
        check_range_lsb(name, raw, -max_lsb, max_lsb)
        return decode(raw)

    def _note(self, exc: CorruptReading) -> None:
        self.stats.corrupt_reads += 1
        self.stats.last_error = str(exc)

    def _validated(self, what: str, once: Callable[[], T]) -> T:
        for _ in range(self.attempts):
            try:
                return once()
            except CorruptReading as exc:
                self._note(exc)
        raise CorruptReading(f"BNO055 {what}: {self.stats.last_error} (after {self.attempts} reads)")


def _check_calibration_bytes(data: bytes) -> None:
    if not isinstance(data, (bytes, bytearray)):
        raise TypeError(f"calibration profile must be bytes, got {type(data).__name__}")
    if len(data) != CALIBRATION_LENGTH:
        raise ValueError(f"calibration profile must be {CALIBRATION_LENGTH} bytes, got {len(data)}")


__all__ = [
    "BNO055",
    "BNO055I2C",
    "BNO055UART",
    "BNO055Stats",
    "ImuSample",
    "OperationMode",
    "accel_m_s2_from_raw",
    "calibration_from_stat",
    "euler_deg_from_raw",
    "gyro_rad_s_from_raw",
    "mag_ut_from_raw",
    "quaternion_wxyz_from_raw",
    "temperature_c_from_raw",
]
