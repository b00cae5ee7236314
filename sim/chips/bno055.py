"""Register-level emulator of the Bosch BNO055 (page 0/1, operation modes, boot, reset, calibration).

Implements the ``sim.fakebus.FakeChip`` protocol for I2C and offers :meth:`FakeBNO055.read_block` /
:meth:`FakeBNO055.write_block` to the UART emulator (``sim.chips.bno055_uart``), so both links see one
register model. Behaviour modelled, and the choices made where the datasheet leaves room:

- Boot: after power-on (construction) and after a SYS_TRIGGER reset the chip is away for
  ``boot_time_s`` (650 ms typ.). While booting it **NACKs every I2C transaction** and ignores UART
  frames (no reply), as a microcontroller that is not running yet would.
- OPR_MODE: the register holds the written value at once, but data take the datasheet switching time
  to appear (CONFIG -> any 7 ms, any -> CONFIG 19 ms, between two non-CONFIG modes 7 ms). Until the
  mode has settled, and in modes that do not run a sensor, its data registers read **zeros**.
  Fusion outputs (Euler, quaternion, linear acceleration, gravity) exist only in fusion modes.
- Writes: PAGE_ID, OPR_MODE and SYS_TRIGGER are writable in any mode; every other writable register
  (calibration profile 0x55..0x6A, PWR_MODE, UNIT_SEL, page 1) only in CONFIG mode. A refused write
  changes nothing (I2C acks and ignores it; UART answers ``EE 05`` REGMAP_WRITE_DISABLED).
- A reset restores the register defaults, including a zero calibration profile.

Physical model [DERIVED, not Bosch's]: the quaternion ``q`` (w, x, y, z) rotates chip-body vectors into
a north-east-down world. Gravity output is the specific force at rest, ``R(q)^T (0, 0, -g)``;
acceleration defaults to it (at rest); linear acceleration = acceleration - gravity; the field
defaults to ``R(q)^T`` of a fixed world field. Euler angles are the Z-Y-X decomposition of ``q``
(heading 0..360, roll, pitch), not the chip's bugged firmware conversion.
"""

from __future__ import annotations

import functools
import math
import struct
import threading
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from drivers.bno055_registers import (
    ACCEL_LSB_PER_M_S2,
    ANY_TO_CONFIG_S,
    CALIBRATION_ADDRESS,
    CALIBRATION_LENGTH,
    CHIP_ID_VALUE,
    CONFIG_TO_ANY_S,
    DEFAULT_I2C_ADDRESS,
    EULER_LSB_PER_DEG,
    FUSION_MODES,
    GYRO_LSB_PER_DPS,
    IDENTITY_BYTES,
    MAG_LSB_PER_UT,
    MODE_SENSORS,
    PAGE0,
    PAGE1,
    QUATERNION_LSB_PER_UNIT,
    REGISTER_SPACE,
    RESET_TIME_S,
    WRITABLE_IN_ANY_MODE,
    OperationMode,
    PowerOnStatus,
    UartStatus,
)
from drivers.clock import Clock
from drivers.regmap import Register
from sim.fakebus import nack

FUSION_OUTPUT_HZ = 100.0  # fusion output data rate of the fusion modes (datasheet §3.3)

GRAVITY_M_S2 = 9.80665
WORLD_FIELD_NED_UT = (20.0, 0.0, 45.0)  # a plausible mid-latitude field, north-east-down [DERIVED]
SOURCE_KEYS = frozenset(
    {"quaternion_wxyz", "gyro_rad_s", "accel_m_s2", "mag_ut", "temperature_c", "calibration", "offsets"}
)

_R0 = {name: reg.address for name, reg in PAGE0.items()}
_SELF_CLEARING_TRIGGER_BITS = 0b01100001  # RST_INT, RST_SYS, SELF_TEST


def _addresses(table: Mapping[str, Register], *, read_only: bool = False) -> frozenset[int]:
    regs = [r for r in table.values() if r.read_only or not read_only]
    return frozenset(a for r in regs for a in range(r.address, r.address + r.width_bytes))


_PAGE_ADDRESSES = (_addresses(PAGE0), _addresses(PAGE1))
_PAGE_READ_ONLY = (_addresses(PAGE0, read_only=True), _addresses(PAGE1, read_only=True))


# -- pure helpers -------------------------------------------------------------------------------------
def _vector(name: str, values: Sequence[float], n: int) -> tuple[float, ...]:
    try:
        out = tuple(map(float, values))
    except TypeError:
        raise ValueError(f"{name} must be a sequence of {n} numbers, got {values!r}") from None
    if len(out) != n or not all(map(math.isfinite, out)):
        raise ValueError(f"{name} must be {n} finite numbers, got {values!r}")
    return out


def _int16(name: str, value: float, lsb_per_unit: float) -> int:
    raw = round(value * lsb_per_unit)
    if not -32768 <= raw <= 32767:
        limit = 32767 / lsb_per_unit
        raise ValueError(f"{name} {value} does not fit the register (+-{limit:.4g})")
    return raw


def _pack(name: str, values: Sequence[float], lsb_per_unit: float) -> bytes:
    return struct.pack(f"<{len(values)}h", *(_int16(name, v, lsb_per_unit) for v in values))


def rotation_matrix_wxyz(q: Sequence[float]) -> tuple[tuple[float, ...], ...]:
    """Active rotation matrix of a unit quaternion (Hamilton, w first)."""
    w, x, y, z = q
    # fmt: off
    return (
        (1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
        (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
        (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)),
    )
    # fmt: on


def body_from_world(q: Sequence[float], v_world: Sequence[float]) -> tuple[float, float, float]:
    """R(q)^T v: a world vector expressed in the chip's body frame."""
    r = rotation_matrix_wxyz(q)
    x, y, z = (sum(r[i][j] * v_world[i] for i in range(3)) for j in range(3))
    return x, y, z


def euler_deg_from_quaternion(q: Sequence[float]) -> tuple[float, float, float]:
    """(heading 0..360, roll, pitch) in degrees, Z-Y-X decomposition."""
    w, x, y, z = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return math.degrees(yaw) % 360.0, math.degrees(roll), math.degrees(pitch)


def _body_from_world_r(r: tuple[tuple[float, ...], ...], v: Sequence[float]) -> tuple[float, float, float]:
    """:func:`body_from_world` with the rotation matrix already computed (R^T v, the same sums)."""
    v0, v1, v2 = v
    return (
        r[0][0] * v0 + r[1][0] * v1 + r[2][0] * v2,
        r[0][1] * v0 + r[1][1] * v1 + r[2][1] * v2,
        r[0][2] * v0 + r[1][2] * v1 + r[2][2] * v2,
    )


def _rounded(values: Sequence[float], lsb_per_unit: float) -> tuple[int, ...]:
    """Register LSBs of physical values, as :func:`_int16` rounds them (its range check is the pack's)."""
    return tuple([round(v * lsb_per_unit) for v in values])


@functools.lru_cache(maxsize=256)
def _calib_stat(levels: tuple[int, int, int, int]) -> int:
    """CALIB_STAT for (sys, gyro, accel, mag) levels, encoded by the register map once per value."""
    s, g, a, m = levels
    return PAGE0["CALIB_STAT"].encode(sys=s, gyro=g, accel=a, mag=m)


def _name_the_overflow(
    sensors: frozenset[str],
    mode: OperationMode,
    q: Sequence[float],
    gyro_rad_s: Sequence[float],
    accel: Sequence[float],
    mag: Sequence[float],
    gravity: Sequence[float],
) -> None:
    """Pack the data vectors one register at a time, in address order, so that the first one that does
    not fit its int16 register raises the ValueError that names it."""
    if "acc" in sensors:
        _pack("accel", accel, ACCEL_LSB_PER_M_S2)
    if "mag" in sensors:
        _pack("mag", mag, MAG_LSB_PER_UT)
    if "gyr" in sensors:
        _pack("gyro", [math.degrees(c) for c in gyro_rad_s], GYRO_LSB_PER_DPS)
    if mode in FUSION_MODES:
        _pack("euler", euler_deg_from_quaternion(q), EULER_LSB_PER_DEG)
        _pack("quaternion", q, QUATERNION_LSB_PER_UNIT)
        _pack("lia", [a - g for a, g in zip(accel, gravity)], ACCEL_LSB_PER_M_S2)
        _pack("gravity", gravity, ACCEL_LSB_PER_M_S2)


# The data vectors 0x08..0x33 (ACC, MAG, GYR, EUL, QUA, LIA, GRV) are contiguous int16s: one pack.
_DATA_NAMES = ("ACC_DATA", "MAG_DATA", "GYR_DATA", "EUL_DATA", "QUA_DATA", "LIA_DATA", "GRV_DATA")
_DATA_START = PAGE0["ACC_DATA"].address
_DATA_BLOCK = struct.Struct("<" + "".join(f"{PAGE0[n].width_bytes // 2}h" for n in _DATA_NAMES))
assert _DATA_START + _DATA_BLOCK.size == PAGE0["TEMP"].address, "data vectors must be contiguous"
_ZERO3, _ZERO4 = (0, 0, 0), (0, 0, 0, 0)
_GRAVITY_NED = (0.0, 0.0, -GRAVITY_M_S2)
_TEMP, _CALIB_STAT, _ST_RESULT, _SYS_STATUS = (
    PAGE0[n].address for n in ("TEMP", "CALIB_STAT", "ST_RESULT", "SYS_STATUS")
)
_ST_RESULT_RESET = PAGE0["ST_RESULT"].reset


class FakeBNO055:
    """Emulated BNO055: ``i2c_write``/``i2c_read`` (FakeChip) and ``read_block``/``write_block`` (UART)."""

    def __init__(
        self,
        clock: Clock,
        address: int = DEFAULT_I2C_ADDRESS,
        *,
        boot_time_s: float = RESET_TIME_S,
        chip_id: int = CHIP_ID_VALUE,
    ) -> None:
        if boot_time_s < 0:
            raise ValueError(f"boot_time_s must be >= 0, got {boot_time_s}")
        if not 0 <= chip_id <= 0xFF:
            raise ValueError(f"chip_id must be one byte, got {chip_id}")
        self.clock = clock
        self.address = address
        self.boot_time_s = float(boot_time_s)
        self.chip_id = chip_id
        self.reset_count = 0
        self._lock = threading.RLock()
        self._source: Callable[[], Mapping[str, Any]] | None = None
        self._source_cache: dict[str, Any] = {}
        self._source_tick: int | None = None
        self._source_checked: dict[str, Any] | None = None  # _source_cache's values, checked
        self._quat: tuple[float, ...] = (1.0, 0.0, 0.0, 0.0)
        self._gyro_rad_s: tuple[float, ...] = (0.0, 0.0, 0.0)
        self._accel_m_s2: tuple[float, ...] | None = None  # None: at rest, equals gravity
        self._mag_ut: tuple[float, ...] | None = None  # None: the world field rotated into the body
        self._temp_c = 25
        self._calib = (0, 0, 0, 0)
        self.power_on()

    # -- power and reset ------------------------------------------------------------------------------
    def power_on(self) -> None:
        """Cold start: register defaults, then ``boot_time_s`` of silence."""
        with self._lock:
            self._pages = [bytearray(REGISTER_SPACE), bytearray(REGISTER_SPACE)]
            self._pages[0][0 : len(IDENTITY_BYTES)] = IDENTITY_BYTES
            self._pages[0][_R0["CHIP_ID"]] = self.chip_id
            for table, page in ((PAGE0, self._pages[0]), (PAGE1, self._pages[1])):
                for reg in table.values():
                    if reg.reset and not reg.read_only:
                        page[reg.address : reg.address + reg.width_bytes] = reg.to_bytes(reg.reset)
            self._page = 0
            self._pointer = 0
            self._mode = OperationMode.CONFIG
            self._mode_ready_s = self.clock.monotonic()
            self._boot_done_s = self.clock.monotonic() + self.boot_time_s

    def _reset(self) -> None:
        self.reset_count += 1
        self.power_on()

    def is_booting(self) -> bool:
        return self.clock.monotonic() < self._boot_done_s

    # -- test-side API, physical units -----------------------------------------------------------------
    def set_quaternion_wxyz(self, q: Sequence[float]) -> None:
        """Attitude, body -> NED world; normalised here (the chip outputs unit quaternions)."""
        with self._lock:
            self._quat = self._unit_quaternion(q)

    def set_gyro_rad_s(self, v: Sequence[float]) -> None:
        vec = _vector("gyro_rad_s", v, 3)
        _pack("gyro", [math.degrees(c) for c in vec], GYRO_LSB_PER_DPS)
        with self._lock:
            self._gyro_rad_s = vec

    def set_accel_m_s2(self, v: Sequence[float] | None) -> None:
        """Measured specific force; ``None`` returns to 'at rest' (equal to the gravity output)."""
        vec = None if v is None else _vector("accel_m_s2", v, 3)
        if vec is not None:
            _pack("accel", vec, ACCEL_LSB_PER_M_S2)
        with self._lock:
            self._accel_m_s2 = vec

    def set_mag_ut(self, v: Sequence[float] | None) -> None:
        """Measured field; ``None`` returns to the fixed world field rotated by the attitude."""
        vec = None if v is None else _vector("mag_ut", v, 3)
        if vec is not None:
            _pack("mag", vec, MAG_LSB_PER_UT)
        with self._lock:
            self._mag_ut = vec

    def set_temperature_c(self, t_c: float) -> None:
        if not (math.isfinite(t_c) and -128 <= round(t_c) <= 127):
            raise ValueError(f"temperature {t_c} C does not fit TEMP (int8, -128..127)")
        with self._lock:
            self._temp_c = round(t_c)

    def set_calibration(self, sys: int, gyro: int, accel: int, mag: int) -> None:
        """CALIB_STAT levels, each 0..3 (3 = fully calibrated)."""
        levels = (sys, gyro, accel, mag)
        if not all(isinstance(v, int) and 0 <= v <= 3 for v in levels):
            raise ValueError(f"calibration levels must be integers 0..3, got {levels}")
        with self._lock:
            self._calib = levels

    def set_source(self, fn: Callable[[], Mapping[str, Any]] | None) -> None:
        """Install a lazy supplier (e.g. the simulated world), sampled once per 10 ms fusion update.

        ``fn()`` returns a dict with any of :data:`SOURCE_KEYS`; missing keys keep the set values.
        """
        with self._lock:
            self._source, self._source_tick = fn, None

    # -- inspection (tests) ----------------------------------------------------------------------------
    @property
    def mode(self) -> OperationMode:
        return self._mode

    @property
    def page(self) -> int:
        return self._page

    @property
    def calibration_profile(self) -> bytes:
        with self._lock:
            return bytes(self._pages[0][CALIBRATION_ADDRESS : CALIBRATION_ADDRESS + CALIBRATION_LENGTH])

    def register(self, address: int, page: int = 0) -> int:
        """The stored byte (data registers are computed on read: use read_block for them)."""
        return self._pages[page][address]

    # -- FakeChip (I2C) --------------------------------------------------------------------------------
    def i2c_write(self, data: bytes) -> None:
        if self.is_booting():
            raise nack("BNO055 booting")
        if not data:
            return
        with self._lock:
            self._pointer = data[0]
            if len(data) > 1:
                self.write_block(data[0], bytes(data[1:]))  # I2C acks a refused write and ignores it

    def i2c_read(self, length: int) -> bytes:
        if self.is_booting():
            raise nack("BNO055 booting")
        with self._lock:
            data = self.read_block(self._pointer, length)
            self._pointer = min(self._pointer + length, REGISTER_SPACE)
            return data

    # -- register model (I2C and UART) -----------------------------------------------------------------
    def read_block(self, register: int, length: int) -> bytes:
        """``length`` bytes from the selected page; past 0x7F reads zeros."""
        with self._lock:
            image = self._page_image()
            end = min(register + length, REGISTER_SPACE)
            data = bytes(image[register:end]) if register < REGISTER_SPACE else b""
            return data + bytes(length - len(data))

    def write_block(self, register: int, data: bytes) -> UartStatus:
        """Apply a write atomically, or refuse it whole and change nothing."""
        with self._lock:
            span = range(register, register + len(data))
            for address in span:
                status = self._write_status(address)
                if status != UartStatus.WRITE_SUCCESS:
                    return status
            for address, value in zip(span, data):
                if self._apply(address, value):
                    break  # a reset: the rest of the frame is lost
            return UartStatus.WRITE_SUCCESS

    def _write_status(self, address: int) -> UartStatus:
        page = self._page
        if address >= REGISTER_SPACE or address not in _PAGE_ADDRESSES[page]:
            return UartStatus.REGMAP_INVALID_ADDRESS
        if address in _PAGE_READ_ONLY[page]:
            return UartStatus.REGMAP_WRITE_DISABLED
        if address == _R0["PAGE_ID"] or (page == 0 and address in WRITABLE_IN_ANY_MODE):
            return UartStatus.WRITE_SUCCESS
        if self._mode != OperationMode.CONFIG:
            return UartStatus.REGMAP_WRITE_DISABLED
        return UartStatus.WRITE_SUCCESS

    def _apply(self, address: int, value: int) -> bool:
        """Store one byte with its side effects; True when it reset the chip."""
        if address == _R0["PAGE_ID"]:
            self._page = value & 0x01
            self._pages[0][address] = self._pages[1][address] = self._page
            return False
        if self._page == 0 and address == _R0["SYS_TRIGGER"]:
            if value & PAGE0["SYS_TRIGGER"].field("rst_sys").mask:
                self._reset()
                return True
            self._pages[0][address] = value & ~_SELF_CLEARING_TRIGGER_BITS & 0xFF
            return False
        if self._page == 0 and address == _R0["OPR_MODE"]:
            self._switch_mode(value)
        self._pages[self._page][address] = value
        return False

    def _switch_mode(self, value: int) -> None:
        code = value & 0x0F
        if code not in OperationMode._value2member_map_:
            return  # 0x0D..0x0F are not modes: the chip keeps running as before (our choice)
        new = OperationMode(code)
        delay_s = ANY_TO_CONFIG_S if new == OperationMode.CONFIG else CONFIG_TO_ANY_S
        self._mode = new
        self._mode_ready_s = self.clock.monotonic() + delay_s

    # -- computed registers ----------------------------------------------------------------------------
    def _page_image(self) -> bytearray:
        image = bytearray(self._pages[self._page])
        image[_R0["PAGE_ID"]] = self._page
        if self._page == 0:
            self._fill_data(image)
        return image

    def _fill_data(self, image: bytearray) -> None:
        """The computed registers: the seven data vectors (one pack over 0x08..0x33; zeros for a sensor
        the mode does not run and for fusion outputs outside the fusion modes), TEMP, CALIB_STAT,
        ST_RESULT, SYS_STATUS. The emulator's thread does this for every burst the driver reads, so it
        is written out (one rotation matrix, one pack) rather than built from per-register helpers."""
        values = self._current()
        settled = self.clock.monotonic() >= self._mode_ready_s
        mode = self._mode if settled else OperationMode.CONFIG
        sensors = MODE_SENSORS[mode]
        q = values["quaternion_wxyz"]
        r = rotation_matrix_wxyz(q)
        gravity = _body_from_world_r(r, _GRAVITY_NED)
        accel = values["accel_m_s2"] if values["accel_m_s2"] is not None else gravity
        mag = values["mag_ut"] if values["mag_ut"] is not None else _body_from_world_r(r, WORLD_FIELD_NED_UT)
        acc_lsb = _rounded(accel, ACCEL_LSB_PER_M_S2) if "acc" in sensors else _ZERO3
        mag_lsb = _rounded(mag, MAG_LSB_PER_UT) if "mag" in sensors else _ZERO3
        gyr = values["gyro_rad_s"]
        gyr_lsb = (
            _rounded((math.degrees(gyr[0]), math.degrees(gyr[1]), math.degrees(gyr[2])), GYRO_LSB_PER_DPS)
            if "gyr" in sensors
            else _ZERO3
        )
        if mode in FUSION_MODES:
            eul_lsb = _rounded(euler_deg_from_quaternion(q), EULER_LSB_PER_DEG)
            qua_lsb = _rounded(q, QUATERNION_LSB_PER_UNIT)
            lia = (accel[0] - gravity[0], accel[1] - gravity[1], accel[2] - gravity[2])
            lia_lsb = _rounded(lia, ACCEL_LSB_PER_M_S2)
            grv_lsb = _rounded(gravity, ACCEL_LSB_PER_M_S2)
        else:
            eul_lsb, qua_lsb, lia_lsb, grv_lsb = _ZERO3, _ZERO4, _ZERO3, _ZERO3
        try:
            _DATA_BLOCK.pack_into(
                image, _DATA_START, *acc_lsb, *mag_lsb, *gyr_lsb, *eul_lsb, *qua_lsb, *lia_lsb, *grv_lsb
            )
        except struct.error:  # a value beyond int16: the per-register packs name it (ValueError)
            _name_the_overflow(sensors, mode, q, gyr, accel, mag, gravity)
            raise
        image[_TEMP] = values["temperature_c"] & 0xFF
        image[_CALIB_STAT] = _calib_stat(values["calibration"])
        image[_ST_RESULT] = _ST_RESULT_RESET
        image[_SYS_STATUS] = self._sys_status(mode)

    @staticmethod
    def _sys_status(mode: OperationMode) -> int:
        if mode == OperationMode.CONFIG:
            return PowerOnStatus.IDLE
        return PowerOnStatus.FUSION_RUNNING if mode in FUSION_MODES else PowerOnStatus.RUNNING_NO_FUSION

    def _current(self) -> dict[str, Any]:
        values: dict[str, Any] = {
            "quaternion_wxyz": self._quat,
            "gyro_rad_s": self._gyro_rad_s,
            "accel_m_s2": self._accel_m_s2,
            "mag_ut": self._mag_ut,
            "temperature_c": self._temp_c,
            "calibration": self._calib,
        }
        if self._source is None:
            return values
        # The fusion output updates at 100 Hz in NDOF: two reads within one update see the same data.
        tick = math.floor(self.clock.monotonic() * FUSION_OUTPUT_HZ)
        if tick != self._source_tick:
            self._source_cache, self._source_tick = dict(self._source()), tick
            self._source_checked = None
        supplied = self._source_cache
        checked = self._source_checked
        if checked is None:  # the update's values, checked once (the checks are pure; a failure repeats)
            unknown = set(supplied) - SOURCE_KEYS
            if unknown:
                raise ValueError(
                    f"BNO055 source keys {sorted(unknown)} unknown; expected {sorted(SOURCE_KEYS)}"
                )
            checked = {key: self._checked(key, value) for key, value in supplied.items() if key != "offsets"}
            self._source_checked = checked
        if "offsets" in supplied:  # applied at every read: whether they land depends on the mode now
            self._fusion_offsets(supplied["offsets"])
        values.update(checked)
        return values

    def _fusion_offsets(self, profile: bytes) -> None:
        """The fusion keeps its offsets in 0x55..0x6A while it runs: a source's ``offsets`` (22 bytes, the
        calibrated sensors' own) land there in a fusion mode; CONFIG mode leaves the registers alone."""
        if len(profile) != CALIBRATION_LENGTH:
            raise ValueError(f"source offsets must be {CALIBRATION_LENGTH} bytes, got {len(profile)}")
        settled = self.clock.monotonic() >= self._mode_ready_s
        if settled and self._mode in FUSION_MODES:
            self._pages[0][CALIBRATION_ADDRESS : CALIBRATION_ADDRESS + CALIBRATION_LENGTH] = profile

    def _checked(self, key: str, value: Any) -> Any:
        if key == "quaternion_wxyz":
            return self._unit_quaternion(value)
        if key == "temperature_c":
            return round(float(value))
        if key == "calibration":
            if isinstance(value, Mapping):
                value = tuple(value[k] for k in ("sys", "gyro", "accel", "mag"))
            levels = tuple(int(v) for v in value)
            if len(levels) != 4 or not all(0 <= v <= 3 for v in levels):
                raise ValueError(f"source calibration must be 4 levels 0..3, got {value!r}")
            return levels
        return None if value is None else _vector(key, value, 3)

    @staticmethod
    def _unit_quaternion(q: Sequence[float]) -> tuple[float, ...]:
        vec = _vector("quaternion_wxyz", q, 4)
        w, x, y, z = vec
        norm = math.sqrt(w * w + x * x + y * y + z * z)
        if norm < 1e-9:
            raise ValueError(f"quaternion {q!r} has zero norm")
        return tuple(c / norm for c in vec)
