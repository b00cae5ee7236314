"""The simulated physical world behind the fake chips.

The world owns the physical state (actuator strokes, pectoral angles, vehicle attitude, water and air
in and around the hull, battery) and integrates it lazily up to ``clock.monotonic()`` whenever a chip
asks for a value, so it runs on the system clock (``--fake``) and on a virtual clock (tests) alike.
The H-bridge and servo PWM chips are connected as *sources* (``connect_hbridge`` / ``connect_servos``,
done by ``sim.hardware``); their outputs are piecewise constant, and ``sim.hardware`` calls
:meth:`World.advance` just before each PWM write so every output interval is integrated with the drive
that was really applied during it.

Model (assumptions marked [ASSUMED], facts from docs/hardware.md):
- Actuators (L16-50-35): stroke speed = drive x 32 mm/s no-load x (1 - load), load being the fraction
  of the stall force on the linear DC-motor torque-speed line [ASSUMED linear]; the stroke stops at
  0 and at the full stroke. A stalled actuator (injected, or pushed into an end) does not move.
- Motor current [ASSUMED]: |drive| x (free current + (0.65 A stall - free) x load); stalled at an end
  or by injection: |drive| x 0.65 A (the datasheet's stall current at 12 V).
- Wipers: ratiometric from the 3.3 V pot supply, retracted/extended volts per limb (direction is
  configuration, as on the real wiring), plus Gaussian noise (``wiper_noise_v``, the inventory's).
- The fin's true pose (with a geometry): rigid rods, quasi-static. Whenever the strokes move, the
  platform takes the pose whose limb lengths fit the strokes best (least squares, the rods' strain
  when they disagree), found by a local solve from the previous true pose, so it moves continuously
  along one branch. Where two branches meet (the singular neutral of Table 2) which one it leaves on is
  not physics here but the solver's choice; docs/mechanism.md section 2.1. Tests read it with
  :meth:`World.fin_pose_true` and :meth:`World.fin_rpy_true_rad` (also at a past time).
- Pectoral servos: the angle follows the pulse (0.114 deg/us around 1500 us [UNVERIFIED]) at the
  HS-5086WP's 0.12 s/60 deg (6 V) slew rate; no pulses: the servo holds where it is.
- IMU: a gentle sea-state motion (roll, pitch and yaw sinusoids); gyro = body rates consistent
  with it; accel = specific force of gravity in the SNAME body frame (z down: (0, 0, -9.81) level).
  The BNO055 is assumed mounted (or axis-remapped) with its axes on the body axes.
- Current sensor: idle draw [ASSUMED 0.35 A] + injected offset + actuator currents through the
  ACS712-05B (185 mV/A around 2.5 V), its 21 mV p-p noise, and the divider.
- pH (SEN0161: V = (pH - offset) / 3.5), turbidity (TSD-10: clear-water volts minus 3.0 V per
  4000 NTU, linear), battery (3S Li-Po, open-circuit volts linear in the charge [ASSUMED] minus the
  current through 50 mOhm [ASSUMED]); each through its divider.
"""

from __future__ import annotations

import bisect
import dataclasses
import math
import random
import threading
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from drivers.clock import Clock
from drivers.devices.inventory import DEFAULT_INVENTORY, Inventory
from mechanism.kinematics import (
    _angle,
    _levenberg_marquardt,
    _model_for,
    _probe_weak_axis,
    _rpy_of,
    strokes_m,
)

GRAVITY_M_S2 = 9.80665
L16_NO_LOAD_SPEED_M_S = 0.032
L16_STALL_CURRENT_A = 0.65
SERVO_RAD_PER_S_OF_PULSE = math.radians(0.114) * 1e6  # 0.114 deg/us [UNVERIFIED]
SERVO_SLEW_RAD_S = math.radians(60.0) / 0.12  # 0.12 s/60 deg at 6 V
SERVO_NEUTRAL_S = 1.5e-3
FIN_SOLVE_MOVE_M = 2e-7  # re-solve the true fin pose once a stroke has moved this much...
FIN_SOLVE_EVERY_S = 0.002  # ...and at most this often while moving (64 um of stroke at full speed)
FIN_HISTORY = 20000  # true poses kept for tests (about 60 s of motion at the loop's rate)


@dataclass(frozen=True)
class WorldConfig:
    """Physical parameters of the simulated vehicle; defaults follow the default inventory."""

    stroke_m: float = 0.050
    no_load_speed_m_s: float = L16_NO_LOAD_SPEED_M_S
    wiper_retracted_v: tuple[float, float, float] = DEFAULT_INVENTORY.wiper_retracted_v
    wiper_extended_v: tuple[float, float, float] = DEFAULT_INVENTORY.wiper_extended_v
    wiper_noise_v: float = DEFAULT_INVENTORY.wiper_noise_v
    free_current_a: float = 0.10  # [ASSUMED] motor current at no load, full drive
    stall_current_a: float = L16_STALL_CURRENT_A
    idle_current_a: float = 0.35  # [ASSUMED] Pi + sensors, seen at the battery
    acs712_sensitivity_v_per_a: float = DEFAULT_INVENTORY.acs712_sensitivity_v_per_a
    acs712_zero_v: float = DEFAULT_INVENTORY.acs712_zero_v
    acs712_noise_v: float = 0.021 / 6  # 21 mV peak-to-peak ~ 6 sigma
    current_divider_ratio: float = DEFAULT_INVENTORY.current_divider_ratio
    ph_slope_ph_per_v: float = 3.5
    ph_offset_ph: float = 0.0
    ph_divider_ratio: float = DEFAULT_INVENTORY.ph_divider_ratio
    turbidity_clear_v: float = 4.2  # [ASSUMED] TSD-10 output in clear water at 5 V
    turbidity_divider_ratio: float = DEFAULT_INVENTORY.turbidity_divider_ratio
    analog_noise_v: float = 0.001
    battery_capacity_mah: float = DEFAULT_INVENTORY.battery_capacity_mah
    battery_cells: int = DEFAULT_INVENTORY.battery_cells
    cell_full_v: float = 4.2
    cell_empty_v: float = 3.5  # [ASSUMED] usable end of charge
    battery_resistance_ohm: float = 0.05
    battery_divider_ratio: float = DEFAULT_INVENTORY.battery_divider_ratio
    imu_roll_amplitude_rad: float = math.radians(3.0)
    imu_pitch_amplitude_rad: float = math.radians(2.0)
    imu_yaw_amplitude_rad: float = math.radians(5.0)
    imu_heading_rad: float = 0.5
    imu_motion_hz: tuple[float, float, float] = (0.25, 0.17, 0.05)  # roll, pitch, yaw
    imu_calibration_s: float = 3.0

    @classmethod
    def from_inventory(cls, inventory: Inventory, **overrides: Any) -> WorldConfig:
        values = dict(
            stroke_m=inventory.stroke_m,
            wiper_retracted_v=inventory.wiper_retracted_v,
            wiper_extended_v=inventory.wiper_extended_v,
            wiper_noise_v=inventory.wiper_noise_v,
            acs712_sensitivity_v_per_a=inventory.acs712_sensitivity_v_per_a,
            acs712_zero_v=inventory.acs712_zero_v,
            current_divider_ratio=inventory.current_divider_ratio,
            ph_divider_ratio=inventory.ph_divider_ratio,
            turbidity_divider_ratio=inventory.turbidity_divider_ratio,
            battery_divider_ratio=inventory.battery_divider_ratio,
            battery_capacity_mah=inventory.battery_capacity_mah,
            battery_cells=inventory.battery_cells,
        )
        values.update(overrides)
        return cls(**values)  # type: ignore[arg-type]  # each value has its field's type (names checked above)


def _finite_in(name: str, value: float, low: float, high: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{name} must be a number within {low}..{high}, got {value!r}")
    v = float(value)
    if not (math.isfinite(v) and low <= v <= high):
        raise ValueError(f"{name} must be within {low}..{high}, got {value!r}")
    return v


def _limb(i: int) -> int:
    if isinstance(i, bool) or not isinstance(i, int) or not 0 <= i < 3:
        raise ValueError(f"actuator index must be 0, 1 or 2, got {i!r}")
    return i


class World:
    """Physical state of the simulated vehicle; every getter first integrates up to the clock."""

    def __init__(
        self, clock: Clock, *, geometry: Any | None = None, seed: int = 0, config: WorldConfig | None = None
    ) -> None:
        self.clock = clock
        self.config = cfg = config or WorldConfig()
        self._config_given = config is not None
        self.geometry = geometry
        self._rng = random.Random(seed)
        self._lock = threading.RLock()
        self._t_s = self._t0_s = clock.monotonic()
        self._stroke_m = list(self._initial_strokes_m(geometry, cfg.stroke_m))
        self._injected_stall = [False, False, False]
        self._load = [0.0, 0.0, 0.0]
        self._pectoral_rad = [0.0, 0.0]
        self._drive_source: Callable[[], Sequence[float]] | None = None
        self._pulse_source: Callable[[], Sequence[float | None]] | None = None
        self._raw_drives: Sequence[float] | None = None  # the source's last answer, and it clamped:
        self._clamped_drives: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self.humidity_pct = 40.0
        self.temperature_c = 22.0
        self.ph = 7.0
        self.turbidity_ntu = 5.0
        self.current_offset_a = 0.0
        self._battery_mah_used = 0.0
        self.imu_motion = True
        self._fin_R = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]  # row-major: the initial strokes' pose
        self._fin_strokes = list(self._stroke_m)
        self._fin_history: deque[tuple[float, tuple[float, float, float]]] = deque(maxlen=FIN_HISTORY)
        self._fin_history.append((self._t_s, (0.0, 0.0, 0.0)))
        self.camera_unplugged = False  # sim/camera.py: the synthetic camera fails while true (sim/inject)
        self.ph_electrode = (100.0, 0.0)  # slope (% of Nernst) and offset in pH 7 (mV): a new electrode
        self.imu_levels_held: tuple[int, int, int, int] | None = None  # sim/inject imu_calibration
        self.imu_profile = _imu_profile(self._rng)  # the chip's own offsets once calibrated

    @staticmethod
    def _initial_strokes_m(geometry: Any | None, stroke_m: float) -> Sequence[float]:
        """Neutral-pose strokes from the mechanism geometry (mechanism.geometry), else mid-stroke."""
        if geometry is None:
            return (stroke_m / 2,) * 3
        s = np.clip(strokes_m(geometry, np.eye(3)), 0.0, stroke_m)
        return tuple(float(x) for x in s)

    # -- wiring (sim.hardware) ---------------------------------------------------------------------
    def wire_like(self, inventory: Inventory) -> None:
        """Take the wiring (wiper ends, dividers, ACS712, battery) from the inventory the onboard
        uses, unless this world was built with an explicit config (a test of mis-calibration)."""
        if not self._config_given:
            with self._lock:
                self.config = WorldConfig.from_inventory(inventory)

    def connect_hbridge(self, drives: Callable[[], Sequence[float]]) -> None:
        """``drives()`` -> the H-bridge drives -1..1 of limbs 0, 1, 2 (IN1 duty - IN2 duty). It is asked
        on every integration step: the same object back means the same drives."""
        with self._lock:
            self.advance()
            self._drive_source = drives
            self._raw_drives = None

    def connect_servos(self, pulses: Callable[[], Sequence[float | None]]) -> None:
        """``pulses()`` -> pulse widths in seconds of pectorals 0 (left) and 1 (right), None = off."""
        with self._lock:
            self.advance()
            self._pulse_source = pulses

    # -- integration -----------------------------------------------------------------------------
    def advance(self) -> None:
        """Integrate from the last update to now with the outputs in force during that interval."""
        with self._lock:
            now = self.clock.monotonic()
            dt = now - self._t_s
            if dt <= 0:
                return
            drives = self._drives()
            move = self._move_actuator
            move(0, drives[0], dt)
            move(1, drives[1], dt)
            move(2, drives[2], dt)
            self._move_servos(dt)
            self._battery_mah_used += self._total_current_a(drives) * dt / 3.6
            self._t_s = now
            self._follow_fin()

    def _follow_fin(self, force: bool = False) -> None:
        """The true fin pose after the strokes moved (see module doc): a warm least-squares solve, at
        most every FIN_SOLVE_EVERY_S of world time unless asked (``force``, a reader wants it now)."""
        g = self.geometry
        if g is None or (not force and self._t_s - self._fin_history[-1][0] < FIN_SOLVE_EVERY_S):
            return
        s, last = self._stroke_m, self._fin_strokes
        if max(abs(s[0] - last[0]), abs(s[1] - last[1]), abs(s[2] - last[2])) < FIN_SOLVE_MOVE_M:
            return
        offset = g.limb_offset_m
        lengths = [s[0] + float(offset[0]), s[1] + float(offset[1]), s[2] + float(offset[2])]
        self._fin_R = R = _warm_fk(g, lengths, self._fin_R)
        self._fin_strokes = list(s)
        roll, pitch, yaw = _rpy_of(R)  # the solver's own scalar matrix_to_rpy
        self._fin_history.append((self._t_s, (roll, pitch, yaw)))

    def _drives(self) -> tuple[float, float, float]:
        if self._drive_source is None:
            return (0.0, 0.0, 0.0)
        raw = self._drive_source()
        if raw is not self._raw_drives:  # clamped again only when the outputs changed
            d0, d1, d2 = (max(-1.0, min(1.0, float(d))) for d in raw)
            self._raw_drives, self._clamped_drives = raw, (d0, d1, d2)
        return self._clamped_drives

    def _move_actuator(self, i: int, drive: float, dt: float) -> None:
        if self._injected_stall[i]:
            return
        speed = drive * self.config.no_load_speed_m_s * (1.0 - self._load[i])
        self._stroke_m[i] = min(max(self._stroke_m[i] + speed * dt, 0.0), self.config.stroke_m)

    def _at_end_pushing(self, i: int, drive: float) -> bool:
        s = self._stroke_m[i]
        return (s <= 0.0 and drive < 0) or (s >= self.config.stroke_m and drive > 0)

    def _actuator_current_a(self, i: int, drive: float) -> float:
        cfg = self.config
        if self._injected_stall[i] or self._at_end_pushing(i, drive):
            return abs(drive) * cfg.stall_current_a
        load = self._load[i]
        return abs(drive) * (cfg.free_current_a + (cfg.stall_current_a - cfg.free_current_a) * load)

    def _total_current_a(self, drives: Sequence[float]) -> float:
        current = self._actuator_current_a  # summed left to right as before: the same float result
        motors = current(0, drives[0]) + current(1, drives[1]) + current(2, drives[2])
        return self.config.idle_current_a + self.current_offset_a + motors

    def _move_servos(self, dt: float) -> None:
        if self._pulse_source is None:
            return
        step = SERVO_SLEW_RAD_S * dt
        pulses = self._pulse_source()
        for i in range(2):
            pulse = pulses[i]
            if pulse is None or pulse <= 0:
                continue  # no pulses: the servo does not drive
            target = (pulse - SERVO_NEUTRAL_S) * SERVO_RAD_PER_S_OF_PULSE
            a = self._pectoral_rad[i]
            self._pectoral_rad[i] = a + max(-step, min(step, target - a))

    # -- test-side API: actuators -------------------------------------------------------------------
    def actuator_stroke_m(self, i: int) -> float:
        with self._lock:
            self.advance()
            return self._stroke_m[_limb(i)]

    actuator_position_m = actuator_stroke_m

    def set_actuator_stroke_m(self, i: int, stroke_m: float) -> None:
        with self._lock:
            self.advance()
            self._stroke_m[_limb(i)] = _finite_in("stroke_m", stroke_m, 0.0, self.config.stroke_m)
            self._follow_fin(force=True)

    def actuator_drive(self, i: int) -> float:
        with self._lock:
            return self._drives()[_limb(i)]

    def stall_actuator(self, i: int, on: bool = True) -> None:
        with self._lock:
            self.advance()
            self._injected_stall[_limb(i)] = bool(on)

    def actuator_stalled(self, i: int) -> bool:
        with self._lock:
            return self._injected_stall[_limb(i)]

    def set_actuator_load(self, i: int, load_fraction: float) -> None:
        """External load as a fraction of the stall force (0 = no load, 1 = stalled)."""
        with self._lock:
            self.advance()
            self._load[_limb(i)] = _finite_in("load_fraction", load_fraction, 0.0, 1.0)

    def actuator_current_a(self, i: int) -> float:
        with self._lock:
            self.advance()
            return self._actuator_current_a(_limb(i), self._drives()[i])

    def wiper_volts(self, i: int) -> float:
        """Wiper voltage of limb i at the ADS1115 input (ratiometric to the 3.3 V pot supply)."""
        with self._lock:
            self.advance()
            cfg = self.config
            lo, hi = cfg.wiper_retracted_v[_limb(i)], cfg.wiper_extended_v[i]
            v = lo + (hi - lo) * self._stroke_m[i] / cfg.stroke_m
            return v + self._rng.gauss(0.0, cfg.wiper_noise_v)

    # -- test-side API: the fin's true pose --------------------------------------------------------
    def fin_pose_true(self) -> np.ndarray:
        """The platform's true orientation R (3, 3) now (identity without a geometry)."""
        with self._lock:
            self.advance()
            self._follow_fin(force=True)
            return np.array(self._fin_R, dtype=np.float64).reshape(3, 3)

    def fin_rpy_true_rad(self, t_s: float | None = None) -> tuple[float, float, float]:
        """True roll, pitch, yaw of the fin now, or at a past time ``t_s`` (interpolated between the
        poses kept; the oldest kept before that)."""
        with self._lock:
            self.advance()
            self._follow_fin(force=True)
            hist = self._fin_history
            if t_s is None or t_s >= hist[-1][0]:
                return hist[-1][1]
            times = [h[0] for h in hist]
            k = bisect.bisect_right(times, t_s)
            if k == 0:
                return hist[0][1]
            (t0, a), (t1, b) = hist[k - 1], hist[k]
            x = (t_s - t0) / (t1 - t0) if t1 > t0 else 1.0
            return (a[0] + x * (b[0] - a[0]), a[1] + x * (b[1] - a[1]), a[2] + x * (b[2] - a[2]))

    # -- test-side API: pectorals, IMU ------------------------------------------------------------
    def pectoral_angle_rad(self, i: int) -> float:
        if i not in (0, 1):
            raise ValueError(f"pectoral index must be 0 (left) or 1 (right), got {i!r}")
        with self._lock:
            self.advance()
            return self._pectoral_rad[i]

    def vehicle_rpy_rad(self, t_s: float | None = None) -> tuple[float, float, float]:
        """Roll, pitch, yaw of the vehicle (SNAME, R = Rz(yaw) Ry(pitch) Rx(roll)) at time t."""
        return self._rpy_and_rates(self.clock.monotonic() if t_s is None else t_s)[0]

    def _rpy_and_rates(self, t: float) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        cfg = self.config
        amps = (cfg.imu_roll_amplitude_rad, cfg.imu_pitch_amplitude_rad, cfg.imu_yaw_amplitude_rad)
        if not self.imu_motion:
            amps = (0.0, 0.0, 0.0)
        phases = (0.0, 1.0, 2.0)
        angles, rates = [], []
        for a, f, ph in zip(amps, cfg.imu_motion_hz, phases):
            w = 2 * math.pi * f
            angles.append(a * math.sin(w * t + ph))
            rates.append(a * w * math.cos(w * t + ph))
        angles[2] += cfg.imu_heading_rad
        return (angles[0], angles[1], angles[2]), (rates[0], rates[1], rates[2])

    def imu_sample(self) -> dict[str, tuple[float, ...]]:
        """Quaternion (body to NED, w first), body rates (rad/s) and specific force (m/s^2)."""
        (phi, theta, psi), (dphi, dtheta, dpsi) = self._rpy_and_rates(self.clock.monotonic())
        q = _quat_zyx(phi, theta, psi)
        sphi, cphi = math.sin(phi), math.cos(phi)
        sth, cth = math.sin(theta), math.cos(theta)
        gyro = (
            dphi - dpsi * sth,
            dtheta * cphi + dpsi * cth * sphi,
            -dtheta * sphi + dpsi * cth * cphi,
        )
        g = GRAVITY_M_S2  # f_b = R^T (0, 0, -g): the third column of R^T times -g
        accel = (g * sth, -g * cth * sphi, -g * cth * cphi)
        # the chip's own temperature is left to the emulator: it is the die's, not the dry bay's
        levels = self.imu_calibration()
        sample: dict[str, Any] = {
            "quaternion_wxyz": q,
            "gyro_rad_s": gyro,
            "accel_m_s2": accel,
            "calibration": levels,
        }
        if min(levels[1:]) == 3:  # gyro, accel and mag calibrated: the fusion has found its offsets
            sample["offsets"] = self.imu_profile
        return sample

    def imu_calibration(self) -> tuple[int, int, int, int]:
        """CALIB_STAT levels (sys, gyro, accel, mag): rising from 0 to 3 over ``imu_calibration_s``
        after the world starts, as the fusion calibrates itself while the vehicle moves [ASSUMED]; or
        the levels a test holds (``imu_levels_held``)."""
        if self.imu_levels_held is not None:
            return self.imu_levels_held
        span = self.config.imu_calibration_s
        elapsed = self.clock.monotonic() - self._t0_s
        level = 3 if span <= 0 else max(0, min(3, int(3 * elapsed / span)))
        return (level, level, level, level)

    # -- test-side API: environment, power ---------------------------------------------------------
    def set_humidity_pct(self, value: float) -> None:
        self.humidity_pct = _finite_in("humidity_pct", value, 0.0, 100.0)

    def set_temperature_c(self, value: float) -> None:
        self.temperature_c = _finite_in("temperature_c", value, -40.0, 80.0)  # AM2320 range

    def set_ph(self, value: float) -> None:
        self.ph = _finite_in("ph", value, 0.0, 14.0)

    def set_wiper_ends(self, i: int, retracted_v: float, extended_v: float) -> None:
        """Limb i's true pot ends (a replaced or re-seated pot): what a limb-end calibration finds."""
        lo = _finite_in("retracted_v", retracted_v, 0.0, 5.5)
        hi = _finite_in("extended_v", extended_v, 0.0, 5.5)
        with self._lock:
            self.advance()
            cfg = self.config
            ret, ext = list(cfg.wiper_retracted_v), list(cfg.wiper_extended_v)
            ret[_limb(i)], ext[i] = lo, hi
            self.config = dataclasses.replace(
                cfg, wiper_retracted_v=(ret[0], ret[1], ret[2]), wiper_extended_v=(ext[0], ext[1], ext[2])
            )
            self._config_given = True  # a later wire_like keeps this truth

    def set_ph_electrode(self, slope_pct: float, offset_mv: float) -> None:
        """The electrode's condition: slope as % of Nernst and its potential in pH 7 (docs/calibration.md)."""
        self.ph_electrode = (
            _finite_in("slope_pct", slope_pct, 10.0, 150.0),
            _finite_in("offset_mv", offset_mv, -200.0, 200.0),
        )

    def set_turbidity_clear_v(self, volts: float) -> None:
        """The TSD-10's own output in clear water (it varies from sensor to sensor and as the LED ages)."""
        with self._lock:
            self.config = dataclasses.replace(
                self.config, turbidity_clear_v=_finite_in("turbidity_clear_v", volts, 0.5, 5.5)
            )
            self._config_given = True

    def hold_imu_calibration(self, levels: Sequence[int] | None) -> None:
        """Hold the BNO055's levels (sys, gyro, accel, mag), or None: back to calibrating itself."""
        if levels is not None:
            if len(levels) != 4 or not all(isinstance(v, int) and 0 <= v <= 3 for v in levels):
                raise ValueError(f"imu_calibration must be 4 levels 0..3, got {levels!r}")
            self.imu_levels_held = (levels[0], levels[1], levels[2], levels[3])
        else:
            self.imu_levels_held = None

    def set_turbidity_ntu(self, value: float) -> None:
        self.turbidity_ntu = _finite_in("turbidity_ntu", value, 0.0, 4000.0)

    def set_current_offset_a(self, value: float) -> None:
        """Extra draw on top of the modelled loads (the ACS712-05B measures +-5 A)."""
        with self._lock:
            self.advance()
            self.current_offset_a = _finite_in("current_a", value, -5.0, 5.0)

    def total_current_a(self) -> float:
        with self._lock:
            self.advance()
            return self._total_current_a(self._drives())

    @property
    def battery_mah_used(self) -> float:
        with self._lock:
            self.advance()
            return self._battery_mah_used

    def set_battery_mah_used(self, value: float) -> None:
        with self._lock:
            self.advance()
            capacity = self.config.battery_capacity_mah
            self._battery_mah_used = _finite_in("battery_mah_used", value, 0.0, capacity)

    def battery_volts(self) -> float:
        with self._lock:
            self.advance()
            cfg = self.config
            charge = max(1.0 - self._battery_mah_used / cfg.battery_capacity_mah, 0.0)
            ocv = cfg.battery_cells * (cfg.cell_empty_v + (cfg.cell_full_v - cfg.cell_empty_v) * charge)
            return ocv - self._total_current_a(self._drives()) * cfg.battery_resistance_ohm

    # -- volts at the ADS1115 inputs -------------------------------------------------------------
    def current_sense_volts(self) -> float:
        cfg = self.config
        v = cfg.acs712_zero_v + cfg.acs712_sensitivity_v_per_a * self.total_current_a()
        v = min(max(v + self._rng.gauss(0.0, cfg.acs712_noise_v), 0.0), 5.0)  # output swings 0..VCC
        return v * cfg.current_divider_ratio

    def ph_volts(self) -> float:
        """The SEN0161 module's output: the maker's V = (pH - offset) / 3.5 for a new electrode, i.e. its
        gain of 4.83 on the electrode's 59.16 mV/pH; an aged one has less slope and an offset at pH 7."""
        cfg = self.config
        slope_pct, offset_mv = self.ph_electrode
        v7 = (7.0 - cfg.ph_offset_ph) / cfg.ph_slope_ph_per_v
        gain = (1.0 / cfg.ph_slope_ph_per_v) / 0.05916
        v = v7 + gain * offset_mv / 1000.0 + slope_pct / 100.0 * (self.ph - 7.0) / cfg.ph_slope_ph_per_v
        return (v + self._rng.gauss(0.0, cfg.analog_noise_v)) * cfg.ph_divider_ratio

    def turbidity_volts(self) -> float:
        cfg = self.config
        v = cfg.turbidity_clear_v - 3.0 * self.turbidity_ntu / 4000.0
        return (v + self._rng.gauss(0.0, cfg.analog_noise_v)) * cfg.turbidity_divider_ratio

    def battery_sense_volts(self) -> float:
        return self.battery_volts() * self.config.battery_divider_ratio


def _warm_fk(geometry: Any, lengths_m: list[float], seed: list[float]) -> list[float]:
    """``forward_kinematics(geometry, lengths_m, seed, tol_m=1e-10, max_iter=30).R`` (its warm start: a
    local solve from ``seed``, and where that stalls on a singular saddle, the probes on both sides of
    the weak axis, the one nearest the seed kept), row-major, without the numpy wrapper around the
    scalar solver that costs about as much as the solve here; tests/test_world.py checks it against
    forward_kinematics."""
    model, tol_m, max_iter = _model_for(geometry), 1e-10, 30
    sol = _levenberg_marquardt(model, lengths_m, seed, tol_m, max_iter)
    if not sol.converged:
        probes = _probe_weak_axis(model, lengths_m, sol.R, tol_m, max_iter)
        if probes:
            sol = min(probes, key=lambda p: _angle(p.R, seed))
    return sol.R


def _imu_profile(rng: random.Random) -> bytes:
    """A plausible calibrated BNO055 profile: small offsets, accelerometer radius 1000, magnetometer about
    500 (int16 little-endian: acc mg, mag 1/16 uT, gyro 1/16 dps, then the two radii) [ASSUMED]."""
    words = [rng.randint(-40, 40) for _ in range(3)]  # accelerometer, mg
    words += [rng.randint(-400, 400) for _ in range(3)]  # magnetometer (hard iron), 1/16 uT
    words += [rng.randint(-8, 8) for _ in range(3)]  # gyroscope, 1/16 dps
    words += [1000, rng.randint(400, 700)]
    return b"".join(w.to_bytes(2, "little", signed=True) for w in words)


def _quat_zyx(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """q = qz(yaw) qy(pitch) qx(roll), w first, w >= 0 (same as mechanism.rotations.rpy_to_quat_wxyz)."""
    cr, cp, cy = math.cos(roll / 2), math.cos(pitch / 2), math.cos(yaw / 2)
    sr, sp, sy = math.sin(roll / 2), math.sin(pitch / 2), math.sin(yaw / 2)
    q = (
        cy * cp * cr + sy * sp * sr,
        cy * cp * sr - sy * sp * cr,
        cy * sp * cr + sy * cp * sr,
        sy * cp * cr - cy * sp * sr,
    )
    return q if q[0] >= 0 else (-q[0], -q[1], -q[2], -q[3])
