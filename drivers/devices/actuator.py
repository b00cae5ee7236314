"""Actuonix L16-50-35-12-P linear actuator: H-bridge on two PCA9685 channels, pot wiper on an ADS1115.

The -P model has no controller (docs/hardware.md §1): the motor extends on + and retracts on
reversed polarity, and the wiper is a 6 kOhm pot fed from 3.3 V. This class closes the position loop:

- drive in -1..1: positive extends. IN1 carries the PWM to extend, IN2 to retract (the other input
  low); at the set point both inputs go high (brake) or low (coast).
- soft limits a few mm inside the ends (no limit switches on the -P);
- stall detection: driven at ``stall_min_drive`` or more without ``stall_min_motion_m`` of wiper
  motion for ``stall_timeout_s`` cuts the drive and latches until :meth:`L16Actuator.clear_stall`;
- the 20 % duty-cycle guard: the motor's on-time (|drive| integrated over time, i.e. the PWM's
  powered fraction) over a rolling ``duty_window_s`` may not exceed ``duty_limit``; above it the
  drive is cut until the fraction falls back to ``duty_resume``.

The onboard reads the wipers itself (one ADS1115 scan for all limbs) and passes the positions in.

Outputs are written only when they change (and all again every ``refresh_s``). When both inputs change and
sit on adjacent PCA9685 channels, they go in one ``set_duties`` block write (8 bytes), so the bridge sees
both switch at the same STOP; otherwise the input going low is written first.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Literal, NamedTuple, Protocol

from drivers.clock import SYSTEM_CLOCK, Clock
from drivers.errors import DriverError

NO_LOAD_SPEED_M_S = 0.032  # L16-50-35 max speed, no load
STALL_CURRENT_A = 0.65  # at 12 V
MIN_WIPER_SPAN_V = 0.1  # end readings closer than this: the pot is not connected


class HBridgeOutput(Protocol):
    """What the actuator needs from ``drivers.pca9685.PCA9685``; ``set_duties(first, duties)`` (one block
    write of adjacent channels) is used too when the object has it."""

    def set_duty(self, channel: int, duty: float) -> None: ...

    def full_on(self, channel: int) -> None: ...

    def full_off(self, channel: int) -> None: ...


def _check(name: str, value: float, low: float, high: float) -> float:
    v = float(value)
    if not (math.isfinite(v) and low <= v <= high):
        raise ValueError(f"{name} must be within {low}..{high}, got {value!r}")
    return v


@dataclass(frozen=True)
class ActuatorCalibration:
    """Wiper volts read at the two ends. Which end reads higher is calibrated, not assumed: the L16
    and LAC datasheets disagree on which pot rail is positive."""

    wiper_retracted_v: float
    wiper_extended_v: float
    stroke_m: float = 0.050

    def __post_init__(self) -> None:
        _check("wiper_retracted_v", self.wiper_retracted_v, -0.3, 5.5)
        _check("wiper_extended_v", self.wiper_extended_v, -0.3, 5.5)
        _check("stroke_m", self.stroke_m, 1e-3, 1.0)
        if abs(self.wiper_extended_v - self.wiper_retracted_v) < MIN_WIPER_SPAN_V:
            raise ValueError(
                f"wiper reads {self.wiper_retracted_v} V retracted and {self.wiper_extended_v} V extended: "
                f"the ends must differ by at least {MIN_WIPER_SPAN_V} V"
            )

    @property
    def reversed(self) -> bool:
        """True when the wiper voltage falls as the actuator extends."""
        return self.wiper_extended_v < self.wiper_retracted_v

    def position_from_volts(self, wiper_v: float) -> float:
        """Pure: stroke (m, 0 = retracted) from wiper volts; not clamped (a reading past an end shows)."""
        span_v = self.wiper_extended_v - self.wiper_retracted_v
        return (float(wiper_v) - self.wiper_retracted_v) / span_v * self.stroke_m

    def volts_from_position(self, position_m: float) -> float:
        span_v = self.wiper_extended_v - self.wiper_retracted_v
        return self.wiper_retracted_v + float(position_m) / self.stroke_m * span_v


@dataclass(frozen=True)
class ActuatorLimits:
    soft_margin_m: float = 0.002
    max_speed_m_s: float = NO_LOAD_SPEED_M_S  # below 32 mm/s caps |drive| proportionally
    stall_timeout_s: float = 1.0  # "cut power within < 1-2 s" (docs/hardware.md §1)
    stall_min_motion_m: float = 0.0005  # twice the 0.25 mm backlash
    stall_min_drive: float = 0.3
    duty_limit: float = 0.20  # datasheet max duty cycle
    duty_window_s: float = 60.0
    duty_resume: float = 0.15

    def __post_init__(self) -> None:
        _check("soft_margin_m", self.soft_margin_m, 0.0, 0.02)
        _check("max_speed_m_s", self.max_speed_m_s, 1e-4, NO_LOAD_SPEED_M_S)
        _check("stall_timeout_s", self.stall_timeout_s, 0.05, 10.0)
        _check("stall_min_motion_m", self.stall_min_motion_m, 0.0, 0.01)
        _check("stall_min_drive", self.stall_min_drive, 0.0, 1.0)
        _check("duty_limit", self.duty_limit, 0.01, 1.0)
        _check("duty_window_s", self.duty_window_s, 0.1, 3600.0)
        _check("duty_resume", self.duty_resume, 0.0, self.duty_limit)

    @property
    def drive_limit(self) -> float:
        return self.max_speed_m_s / NO_LOAD_SPEED_M_S


@dataclass(frozen=True)
class ActuatorGains:
    """PID on the stroke error. kp 250/m is full drive 4 mm from the set point: with the 32 mm/s
    actuator that is a closed-loop time constant of 1/(250 * 0.032) = 0.125 s."""

    kp_per_m: float = 250.0
    ki_per_m_s: float = 0.0
    kd_s_per_m: float = 0.0  # on the measured velocity, so set-point steps do not kick
    dead_band_m: float = 0.00025  # the mechanical backlash
    hold: Literal["brake", "coast"] = "brake"

    def __post_init__(self) -> None:
        _check("kp_per_m", self.kp_per_m, 0.0, 1e5)
        _check("ki_per_m_s", self.ki_per_m_s, 0.0, 1e6)
        _check("kd_s_per_m", self.kd_s_per_m, 0.0, 1e4)
        _check("dead_band_m", self.dead_band_m, 0.0, 0.01)
        if self.hold not in ("brake", "coast"):
            raise ValueError(f"hold must be 'brake' or 'coast', got {self.hold!r}")


class ActuatorState(NamedTuple):
    """One loop step's outcome; a NamedTuple because three are built every control tick and a frozen
    dataclass costs several times more to construct."""

    position_m: float | None
    setpoint_m: float | None
    drive: float  # -1..1 as applied, positive extends
    stalled: bool
    duty_limited: bool
    duty_fraction: float  # motor on-time over the rolling window, 0..1


class DutyWindow:
    """Rolling integral of |drive| over time; fraction = integral / window."""

    def __init__(self, window_s: float) -> None:
        self.window_s = window_s
        self._parts: deque[tuple[float, float]] = deque()  # (end time, |drive| * dt)
        self._sum = 0.0

    def add(self, now_s: float, on_s: float) -> None:
        if on_s > 0:
            self._parts.append((now_s, on_s))
            self._sum += on_s
        while self._parts and self._parts[0][0] < now_s - self.window_s:
            self._sum -= self._parts.popleft()[1]
        if not self._parts:
            self._sum = 0.0  # no float drift once empty

    @property
    def fraction(self) -> float:
        return max(self._sum, 0.0) / self.window_s

    def clear(self) -> None:
        self._parts.clear()
        self._sum = 0.0


Output = tuple[str, float]  # ("duty", d) / ("on", 1) / ("off", 0)


class L16Actuator:
    # the loop's memory, set by _reset_loop
    _integral: float
    _prev_pos: float | None
    _last_s: float | None
    _applied: float
    _stall_ref: tuple[float, float] | None  # (time, position) of the last motion seen
    _holding: bool

    def __init__(
        self,
        pwm: HBridgeOutput,
        in1_channel: int,
        in2_channel: int,
        *,
        calibration: ActuatorCalibration,
        limits: ActuatorLimits | None = None,
        gains: ActuatorGains | None = None,
        clock: Clock = SYSTEM_CLOCK,
        refresh_s: float = 1.0,
    ) -> None:
        if in1_channel == in2_channel:
            raise ValueError(f"IN1 and IN2 must be different channels, got {in1_channel} twice")
        self.pwm = pwm
        self.in1_channel, self.in2_channel = int(in1_channel), int(in2_channel)
        self.calibration = calibration
        self.limits = limits or ActuatorLimits()
        self.gains = gains or ActuatorGains()
        self.clock = clock
        self.refresh_s = refresh_s  # rewrite unchanged outputs this often (a chip may have reset)
        self._duty = DutyWindow(self.limits.duty_window_s)
        self._written: dict[int, Output] = {}
        self._last_refresh_s = -math.inf
        self._setpoint_m: float | None = None
        self._stalled = False
        self._duty_limited = False
        self._reset_loop()
        self.state = ActuatorState(None, None, 0.0, False, False, 0.0)

    # -- configuration -------------------------------------------------------------------------
    @property
    def soft_min_m(self) -> float:
        return self.limits.soft_margin_m

    @property
    def soft_max_m(self) -> float:
        return self.calibration.stroke_m - self.limits.soft_margin_m

    def position_from_volts(self, wiper_v: float) -> float:
        return self.calibration.position_from_volts(wiper_v)

    def set_setpoint_m(self, setpoint_m: float) -> float:
        """Set the target stroke, clamped to the soft limits; returns the value applied."""
        x = float(setpoint_m)
        if not math.isfinite(x):
            raise ValueError(f"setpoint_m must be a finite number, got {setpoint_m!r}")
        self._setpoint_m = min(max(x, self.soft_min_m), self.soft_max_m)
        return self._setpoint_m

    @property
    def setpoint_m(self) -> float | None:
        return self._setpoint_m

    @property
    def stalled(self) -> bool:
        return self._stalled

    def clear_stall(self) -> None:
        self._stalled = False
        self._stall_ref = None

    # -- the loop ------------------------------------------------------------------------------
    def update(self, position_m: float | None, now_s: float | None = None) -> ActuatorState:
        """One step of the position loop with a fresh wiper reading (None = the read failed)."""
        now = self.clock.monotonic() if now_s is None else float(now_s)
        dt = 0.0 if self._last_s is None else max(now - self._last_s, 0.0)
        self._duty.add(now, abs(self._applied) * dt)
        fraction = self._duty.fraction
        if fraction >= self.limits.duty_limit:
            self._duty_limited = True
        elif self._duty_limited and fraction <= self.limits.duty_resume:
            self._duty_limited = False

        pos = None if position_m is None or not math.isfinite(position_m) else float(position_m)
        if pos is not None:
            self._watch_stall(pos, now)
        else:
            self._stall_ref = None  # no information while the wiper cannot be read
        drive = 0.0
        if pos is not None and not self._stalled and not self._duty_limited:
            drive = self._control(pos, dt)
        else:
            self._integral = 0.0
        self._prev_pos, self._last_s = pos, now
        self._apply(drive, now)
        self.state = ActuatorState(pos, self._setpoint_m, drive, self._stalled, self._duty_limited, fraction)
        return self.state

    def drive_open(self, drive: float, position_m: float | None, now_s: float | None = None) -> ActuatorState:
        """Apply ``drive`` (-1..1) without the position loop or the soft limits: the limb-end calibration
        drives each limb into its mechanical ends, slowly, and cuts the drive itself when the wiper stops
        (onboard/calibration.py). The duty-cycle guard still applies; the loop's memory is cleared, so
        :meth:`update` resumes from a clean state, and no stall is latched (reaching an end is the point)."""
        now = self.clock.monotonic() if now_s is None else float(now_s)
        d = float(drive)
        if not (math.isfinite(d) and -1.0 <= d <= 1.0):
            raise ValueError(f"drive must be within -1..1, got {drive!r}")
        dt = 0.0 if self._last_s is None else max(now - self._last_s, 0.0)
        self._duty.add(now, abs(self._applied) * dt)
        fraction = self._duty.fraction
        if fraction >= self.limits.duty_limit:
            self._duty_limited = True
        elif self._duty_limited and fraction <= self.limits.duty_resume:
            self._duty_limited = False
        if self._duty_limited:
            d = 0.0
        self._integral, self._prev_pos, self._stall_ref = 0.0, None, None
        self._last_s = now
        self._apply(d, now)
        pos = None if position_m is None or not math.isfinite(position_m) else float(position_m)
        self.state = ActuatorState(pos, self._setpoint_m, d, self._stalled, self._duty_limited, fraction)
        return self.state

    def stop(self) -> None:
        """Both inputs off (coast) and the loop's memory cleared; the set point is dropped, so later
        updates keep the inputs off until a new set point arrives."""
        self._setpoint_m = None
        self._reset_loop()
        self._written.clear()
        if not self._write_both(("off", 0.0), ("off", 0.0)):
            self._write(self.in1_channel, ("off", 0.0))
            self._write(self.in2_channel, ("off", 0.0))
        self.state = ActuatorState(
            self.state.position_m, None, 0.0, self._stalled, self._duty_limited, self._duty.fraction
        )

    def _reset_loop(self) -> None:
        self._integral = 0.0
        self._prev_pos = None
        self._last_s = None
        self._applied = 0.0
        self._stall_ref = None
        self._holding = True

    def _watch_stall(self, pos: float, now: float) -> None:
        """Latch a stall when the drive applied since the last motion did not move the wiper."""
        lim = self.limits
        if abs(self._applied) < lim.stall_min_drive:
            self._stall_ref = None
            return
        if self._stall_ref is None or abs(pos - self._stall_ref[1]) >= lim.stall_min_motion_m:
            self._stall_ref = (now, pos)
        elif now - self._stall_ref[0] >= lim.stall_timeout_s:
            self._stalled = True

    def _control(self, pos: float, dt: float) -> float:
        g, limit = self.gains, self.limits.drive_limit
        if self._setpoint_m is None:
            return 0.0
        error = self._setpoint_m - pos
        # dead band with hysteresis (enter at dead_band, leave at twice it) so the hold does not chatter
        if abs(error) <= g.dead_band_m or (self._holding and abs(error) <= 2 * g.dead_band_m):
            self._holding = True
            return 0.0
        self._holding = False
        velocity = 0.0 if self._prev_pos is None or dt <= 0 else (pos - self._prev_pos) / dt
        raw = g.kp_per_m * error + g.ki_per_m_s * self._integral - g.kd_s_per_m * velocity
        if abs(raw) < limit and g.ki_per_m_s > 0:  # integrate only when not saturated (anti-windup)
            self._integral += error * dt
        drive = min(max(raw, -limit), limit)
        if (pos >= self.soft_max_m and drive > 0) or (pos <= self.soft_min_m and drive < 0):
            return 0.0  # never push further past a soft limit
        return drive

    # -- outputs -------------------------------------------------------------------------------
    def _apply(self, drive: float, now: float) -> None:
        if drive > 0:
            out1, out2 = self._pwm_output(drive), ("off", 0.0)
        elif drive < 0:
            out1, out2 = ("off", 0.0), self._pwm_output(-drive)
        elif self.gains.hold == "brake" and self._setpoint_m is not None:
            out1 = out2 = ("on", 1.0)  # both high: motor terminals shorted, holds against back-drive
        else:
            out1 = out2 = ("off", 0.0)
        if now - self._last_refresh_s >= self.refresh_s:
            self._written.clear()
            self._last_refresh_s = now
        if not self._write_both(out1, out2):
            # the input going low first, so the bridge never sees PWM on one side while the other is high
            if out1[0] == "off":
                self._write(self.in1_channel, out1)
                self._write(self.in2_channel, out2)
            else:
                self._write(self.in2_channel, out2)
                self._write(self.in1_channel, out1)
        self._applied = drive

    def _write_both(self, out1: Output, out2: Output) -> bool:
        """Both inputs in one block write when both changed and are adjacent; False if not applicable."""
        if abs(self.in1_channel - self.in2_channel) != 1:
            return False
        written = self._written
        if written.get(self.in1_channel) == out1 or written.get(self.in2_channel) == out2:
            return False  # one input at most changes: it alone is written
        set_duties = getattr(self.pwm, "set_duties", None)
        if set_duties is None:
            return False
        first = min(self.in1_channel, self.in2_channel)
        by_channel = {self.in1_channel: out1, self.in2_channel: out2}
        self._written.pop(self.in1_channel, None)
        self._written.pop(self.in2_channel, None)
        try:
            set_duties(first, [_duty_of(by_channel[first]), _duty_of(by_channel[first + 1])])
        except (OSError, DriverError):
            self._written.clear()  # unknown output state: rewrite everything next time
            raise
        self._written.update(by_channel)
        return True

    @staticmethod
    def _pwm_output(duty: float) -> Output:
        return ("on", 1.0) if duty >= 0.9995 else ("duty", duty)

    def _write(self, channel: int, out: Output) -> None:
        if self._written.get(channel) == out:
            return
        self._written.pop(channel, None)
        kind, duty = out
        try:
            if kind == "on":
                self.pwm.full_on(channel)
            elif kind == "off":
                self.pwm.full_off(channel)
            else:
                self.pwm.set_duty(channel, duty)
        except (OSError, DriverError):
            self._written.clear()  # unknown output state: rewrite everything next time
            raise
        self._written[channel] = out


def _duty_of(out: Output) -> float:
    """The PCA9685 duty of an output: 1.0 and 0.0 are its full-on and full-off."""
    kind, duty = out
    return 1.0 if kind == "on" else 0.0 if kind == "off" else duty
