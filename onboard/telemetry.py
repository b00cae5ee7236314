"""The vehicle's telemetry records (``protocol.payloads``), from what the service has read.

A value that could not be read is ``None`` (JSON null), never a stale number presented as fresh:
callers pass ``None`` for anything not freshly read, and NaN/inf become ``None`` here too. Values are
rounded to what the sensors resolve (fewer bytes on the wire). Every record carries ``t`` (vehicle
monotonic s) and ``seq`` from :class:`Sequencer`.
"""

from __future__ import annotations

import threading
from collections.abc import Sequence
from typing import Any

from protocol.payloads import Actuators, Environment, Event, Fin, Imu, ImuCalibration, Level, Power

NO_CALIBRATION = ImuCalibration(sys=None, gyro=None, accel=None, mag=None)
NO_VECTOR: tuple[None, None, None] = (None, None, None)  # a vector not known (disarmed: no set points)


class Sequencer:
    """Per-stream counters: start at 0, +1 per message (thread-safe)."""

    def __init__(self) -> None:
        self._next: dict[str, int] = {}
        self._lock = threading.Lock()

    def next(self, stream: str) -> int:
        with self._lock:
            seq = self._next.get(stream, 0)
            self._next[stream] = seq + 1
        return seq


_SCALE = tuple(10.0**n for n in range(10))  # exact in binary (10**n < 2**53)


def rounded(x: float, ndigits: int) -> float:
    """``round(x, ndigits)`` exactly (the same double, the sign of a zero included; an int stays an
    int) at a third of its cost: ``round`` with digits converts to a decimal string and back (about
    0.5 us here), and about 2500 values a second go through it. With ``y = x * 10**n`` below 1e13 its
    rounding error is below 0.002, so when ``y`` is more than 0.01 from a tie the nearest integer ``r``
    of ``y`` is that of the exact ``x * 10**n``; ``r / 10**n`` (both exact doubles) is then the double
    nearest the decimal ``round`` would produce, which is what ``round`` returns. Other values (2 %,
    the large ones, infinities and NaN) take ``round`` itself."""
    if type(x) is not float:
        return round(x, ndigits)
    scale = _SCALE[ndigits]
    y = x * scale
    if -1e13 < y < 1e13:
        r = round(y)  # an int, ties to even
        d = y - r
        if -0.49 < d < 0.49:
            return r / scale if r else x * 0.0  # x * 0.0: round's zero keeps x's sign
    return round(x, ndigits)


def stamp(t_s: float) -> float:
    return rounded(t_s, 6)


def num(x: float | None, ndigits: int = 6) -> float | None:
    """``x`` rounded, or None if it is None or not finite (x - x is 0.0 only when x is finite). Hot path
    (about 2500 calls/s): the rounding of :func:`rounded` written out, no helper calls."""
    if x is None:
        return None
    x = float(x)
    if x - x != 0.0:
        return None
    scale = _SCALE[ndigits]
    y = x * scale
    if -1e13 < y < 1e13:
        r = round(y)
        d = y - r
        if -0.49 < d < 0.49:
            return r / scale if r else x * 0.0
    return round(x, ndigits)


def vec(values: Sequence[float | None] | None, n: int, ndigits: int = 6) -> list[float | None]:
    """A fixed-length list; a missing vector is n nulls so the shape never changes."""
    if values is None or len(values) != n:
        return [None] * n
    if n == 3:  # most vectors: no list comprehension to set up
        a, b, c = values
        return [num(a, ndigits), num(b, ndigits), num(c, ndigits)]
    return [num(v, ndigits) for v in values]


def imu(t_s: float, seq: int, sample: Any | None) -> Imu:
    """``sample`` has quaternion_wxyz, gyro_rad_s, accel_m_s2 and calibration (sys, gyro, accel, mag)."""
    if sample is None:
        return Imu(stamp(t_s), seq, vec(None, 4), vec(None, 3), vec(None, 3), NO_CALIBRATION)
    cal = sample.calibration
    calibration = (
        NO_CALIBRATION
        if cal is None
        else ImuCalibration(int(cal["sys"]), int(cal["gyro"]), int(cal["accel"]), int(cal["mag"]))
    )
    return Imu(
        stamp(t_s),
        seq,
        vec(sample.quaternion_wxyz, 4),
        vec(sample.gyro_rad_s, 3),
        vec(sample.accel_m_s2, 3),
        calibration,
    )


def actuators(
    t_s: float,
    seq: int,
    position_m: Sequence[float | None],
    setpoint_m: Sequence[float | None],
    drive: Sequence[float | None],
    pectoral_rad: Sequence[float | None],
    *,
    target_m: Sequence[float | None],
    stalled: Sequence[bool],
    duty_fraction: Sequence[float | None],
) -> Actuators:
    return Actuators(
        stamp(t_s),
        seq,
        vec(position_m, 3),
        vec(setpoint_m, 3),
        vec(drive, 3, 4),
        vec(pectoral_rad, 2),
        vec(target_m, 3),
        [bool(s) for s in stalled],
        vec(duty_fraction, 3, 4),
    )


def actuators_of_states(
    t_s: float,
    seq: int,
    position_m: Sequence[float | None],
    setpoint_m: Sequence[float | None],
    states: Sequence[Any | None],
    pectoral_rad: Sequence[float | None],
    target_m: Sequence[float | None],
) -> Actuators:
    """:func:`actuators` from each limb's last loop state (``drive``, ``stalled``, ``duty_fraction``;
    None: never driven), read in one pass: the control loop's every tick."""
    drive: list[float | None] = []
    stalled: list[bool] = []
    duty: list[float | None] = []
    for s in states:
        if s is None:
            drive.append(None)
            stalled.append(False)
            duty.append(None)
        else:
            drive.append(num(s.drive, 4))
            stalled.append(bool(s.stalled))
            duty.append(num(s.duty_fraction, 4))
    if len(states) != 3:  # not a vector of three: nulls, so the shape never changes
        drive = [None, None, None]
        duty = [None, None, None]
    return Actuators(
        stamp(t_s),
        seq,
        vec(position_m, 3),
        vec(setpoint_m, 3),
        drive,
        vec(pectoral_rad, 2),
        vec(target_m, 3),
        stalled,
        duty,
    )


def fin(
    t_s: float,
    seq: int,
    measured: Any | None,
    commanded_rpy_rad: Sequence[float] | None,
    limb_lengths_m: Sequence[float | None] | None,
) -> Fin:
    """``measured`` is a :class:`mechanism.estimator.PoseEstimate` (None: not measured)."""
    if measured is None:
        return Fin(
            stamp(t_s),
            seq,
            vec(None, 3),
            vec(commanded_rpy_rad, 3),
            vec(limb_lengths_m, 3),
            vec(None, 3),
            [True, True, True],
            [],
            None,
        )
    return Fin(
        stamp(t_s),
        seq,
        vec(measured.rpy_rad, 3),
        vec(commanded_rpy_rad, 3),
        vec(limb_lengths_m, 3),
        vec(measured.sigma_rad, 3, 7),
        [bool(u) for u in measured.unobservable],
        [vec(b, 3) for b in measured.branches_rpy_rad],
        num(measured.sigma_min_m_rad, 7),
    )


def environment(
    t_s: float,
    seq: int,
    humidity_pct: float | None,
    temperature_c: float | None,
    ph: float | None,
    turbidity_ntu: float | None,
) -> Environment:
    return Environment(
        stamp(t_s), seq, num(humidity_pct, 2), num(temperature_c, 2), num(ph, 3), num(turbidity_ntu, 1)
    )


def power(
    t_s: float,
    seq: int,
    current_a: float | None,
    consumed_mah: float | None,
    remaining_pct: float | None,
    remaining_s: float | None,
    battery_v: float | None,
) -> Power:
    return Power(
        stamp(t_s),
        seq,
        num(current_a, 4),
        num(consumed_mah, 3),
        num(remaining_pct, 3),
        num(remaining_s, 1),
        num(battery_v, 3),
    )


def event(t_s: float, seq: int, level: Level, name: str, message: str) -> Event:
    return Event(stamp(t_s), seq, level, name, message)
