"""Tail-beat gaits: R(t) = Rz(plane) Rx(bias + amplitude sin(phase)), phase = 2 pi integral of f dt.

Amplitude is the peak (+-) angle; plane 0 flaps the vertical fin side to side (tuna), pi/2 turns it
horizontal first and flaps it up and down (dolphin); docs/conventions.md.

Smooth transitions: when a parameter changes, each of frequency, amplitude, bias and plane moves from
its current value *and rate* to the new value along a cubic Hermite segment that ends at rest, long
enough to respect a rate limit (from rest) and short enough never to overshoot: a parameter stays within
the span of the values it was asked to take, so a transition between checked requests stays checked.
A repeated request leaves a running transition alone. The phase integrates the frequency exactly, so
the flap angle, the plane and their rates are continuous across any change, even one mid-transition.

Singularity (:func:`clear_of_singularity`): a flap whose cycle passes where the smallest singular value
of J falls below ``SINGULAR_SIGMA_M_RAD`` (the tuna flap crosses the singular neutral twice a cycle) is
run in the nearest stroke plane whose cycle stays clear (-18 deg for the +-30 deg Table 2 tuna flap);
the vehicle's gait mode uses it and the reply says so (docs/mechanism.md section 5.1).

Limits come from the workspace (:mod:`mechanism.workspace`, :func:`gait_limits`): every pose of the
cycle must pass the workspace check (strokes with margins, joints, clearances), which bounds the
amplitude at a given plane and bias, and the limb speed limit bounds the frequency at an amplitude.
The L16's 20 % duty cycle cannot be met by continuous flapping and is reported, not enforced here.
:func:`judge_gait` is the decision ``cmd/gait`` and ``bauv-sim gait`` both answer with.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mechanism.geometry import Geometry
from mechanism.kinematics import _ik_constants, _rpy_of, jacobian, singular_values_m_rad
from mechanism.rotations import matrix_to_rpy, rot_x, rot_z
from mechanism.workspace import WorkspaceCheck, WorkspaceLimits, check_poses

FloatArray = NDArray[np.float64]

_PHASES = np.linspace(0.0, 2 * math.pi, 181)
_SWEEP = np.linspace(-1.0, 1.0, 81)  # sin(phase) over a cycle: the flap angles are bias + amplitude * this
# "Near a singularity": sigma_min of J below 2.5 mm/rad. There 0.1 mm of length (wiper noise, the
# L16's 0.25 mm backlash) is more than 2.3 deg about the weak axis, and the held-force preload of a
# roll in air needs rods stiffer than ~6e4 N/m to hold the twist (docs/mechanism.md 4.4, 5.1).
SINGULAR_SIGMA_M_RAD = 2.5e-3
PLANE_SHIFT_STEP_RAD = math.radians(1.0)
PLANE_SHIFT_MAX_RAD = math.radians(45.0)
_CYCLE = np.linspace(0.0, 2 * math.pi, 72, endpoint=False)


class GaitLimitError(ValueError):
    """A gait request beyond the actuators' limits (refused, nothing changed)."""


@dataclass(frozen=True)
class GaitParams:
    """frequency_hz >= 0, amplitude_rad >= 0 (peak), bias_rad (steering), plane_rad (0 tuna, pi/2 dolphin)."""

    frequency_hz: float
    amplitude_rad: float
    bias_rad: float = 0.0
    plane_rad: float = 0.0

    def __post_init__(self) -> None:
        for name in ("frequency_hz", "amplitude_rad", "bias_rad", "plane_rad"):
            val = getattr(self, name)
            if isinstance(val, bool) or not isinstance(val, (int, float)) or not math.isfinite(val):
                raise ValueError(f"gait '{name}': expected a finite number, got {val!r}")
        if self.frequency_hz < 0:
            raise ValueError(f"gait 'frequency_hz': must be >= 0, got {self.frequency_hz}")
        if not 0 <= self.amplitude_rad <= math.pi / 2:
            raise ValueError(f"gait 'amplitude_rad': must be in 0..pi/2, got {self.amplitude_rad}")

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> GaitParams:
        """From a cmd/gait payload; missing bias/plane default to 0, unknown keys are an error."""
        allowed = {"frequency_hz", "amplitude_rad", "bias_rad", "plane_rad"}
        extra = set(d) - allowed - {"station"}
        if extra:
            raise ValueError(f"gait: unknown key(s) {sorted(extra)} (expected {sorted(allowed)})")
        for key in ("frequency_hz", "amplitude_rad"):
            if key not in d:
                raise ValueError(f"gait '{key}': missing")
        return cls(d["frequency_hz"], d["amplitude_rad"], d.get("bias_rad", 0.0), d.get("plane_rad", 0.0))

    def to_dict(self) -> dict[str, float]:
        return {
            "frequency_hz": self.frequency_hz,
            "amplitude_rad": self.amplitude_rad,
            "bias_rad": self.bias_rad,
            "plane_rad": self.plane_rad,
        }


def gait_matrix(flap_rad: FloatArray | float, plane_rad: FloatArray | float) -> FloatArray:
    """Rz(plane) Rx(flap), broadcasting."""
    return rot_z(plane_rad) @ rot_x(flap_rad)


class FlapPose:
    """The strokes and the roll, pitch, yaw of the gait pose Rz(plane) Rx(flap), in plain floats, for the
    vehicle's control tick: ``kinematics.strokes_m(geometry, gait_matrix(flap, plane))`` and
    ``matrix_to_rpy`` of it without numpy's per-call overhead on a single 3x3 pose. R's entries are
    written out (each is the one product the matrix product leaves, the other terms being exact zeros)
    and l_i^2 = C_i + sum_k R_k M[k, i] is summed left to right, as numpy does here: the same floats
    (tests/test_gaits.py; docs/performance.md, "The flapping path")."""

    def __init__(self, geometry: Geometry) -> None:
        M, C = _ik_constants(geometry)
        self.geometry = geometry
        self._limbs = tuple(
            (tuple(float(M[k, i]) for k in range(9)), float(C[i]), float(geometry.limb_offset_m[i]))
            for i in range(3)
        )

    def strokes_and_rpy(self, flap_rad: float, plane_rad: float) -> tuple[list[float], list[float]]:
        """(strokes s_i in m, [roll, pitch, yaw] in rad) of Rz(plane_rad) Rx(flap_rad)."""
        cf, sf = math.cos(flap_rad), math.sin(flap_rad)
        cp, sp = math.cos(plane_rad), math.sin(plane_rad)
        r = [cp, -sp * cf, sp * sf, sp, cp * cf, -(cp * sf), 0.0, sf, cf]
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = r
        strokes = []
        for (m0, m1, m2, m3, m4, m5, m6, m7, m8), c, offset in self._limbs:
            sq = (
                r00 * m0
                + r01 * m1
                + r02 * m2
                + r10 * m3
                + r11 * m4
                + r12 * m5
                + r20 * m6
                + r21 * m7
                + r22 * m8
            )
            strokes.append(math.sqrt(sq + c) - offset)
        return strokes, _rpy_of(r)


# --------------------------------------------------------------------------------------- limits


@dataclass(frozen=True)
class GaitLimits:
    """What the workspace allows a gait (docs/mechanism.md section 5). Frequencies in Hz, angles in rad."""

    geometry: Geometry
    workspace: WorkspaceLimits

    @property
    def speed_m_s(self) -> float:
        return self.workspace.speed_m_s

    @property
    def duty_limit(self) -> float:
        return self.workspace.duty_limit

    def peak_limb_speeds_per_hz(
        self, amplitude_rad: float, plane_rad: float = 0.0, bias_rad: float = 0.0
    ) -> FloatArray:
        """Per limb, max over a cycle of |l_dot| / f (m), for a sinusoidal flap (exact: l_dot = J omega)."""
        if amplitude_rad == 0:
            return np.zeros(3)
        flap = bias_rad + amplitude_rad * np.sin(_PHASES)
        J = jacobian(self.geometry, gait_matrix(flap, plane_rad))
        axis = rot_z(plane_rad)[:, 0]  # the flap turns about Rz(plane) e_x
        rate = np.abs(J @ axis) * (amplitude_rad * 2 * math.pi * np.abs(np.cos(_PHASES)))[:, None]
        peak: FloatArray = rate.max(axis=0)
        return peak

    def peak_limb_speed_per_hz(
        self, amplitude_rad: float, plane_rad: float = 0.0, bias_rad: float = 0.0
    ) -> float:
        """max over a cycle and the limbs of |l_dot| / f (m)."""
        return float(self.peak_limb_speeds_per_hz(amplitude_rad, plane_rad, bias_rad).max())

    def max_frequency_hz(self, amplitude_rad: float, plane_rad: float = 0.0, bias_rad: float = 0.0) -> float:
        """Highest tail-beat frequency at which no limb needs more than ``speed_m_s``."""
        k = self.peak_limb_speed_per_hz(amplitude_rad, plane_rad, bias_rad)
        return math.inf if k == 0 else self.speed_m_s / k

    def cycle_check(self, flap_rad: FloatArray | float, plane_rad: float) -> WorkspaceCheck:
        """The workspace check of the flap angles at a plane."""
        return check_poses(self.geometry, self.workspace, gait_matrix(np.asarray(flap_rad), plane_rad))

    def pose_reachable(self, flap_rad: FloatArray | float, plane_rad: float) -> bool:
        """Every flap angle inside the workspace (strokes with margins, joints, clearances)."""
        return bool(np.all(self.cycle_check(flap_rad, plane_rad).ok))

    def _largest(self, inside: Any, hi: float) -> float:
        """The largest x in [0, hi] with inside(x) for all of [0, x], for ``inside`` taking a batch of
        candidates (n,) and returning (n,) bools: a grid of 21, then four rounds of 16 inside the
        bracket (to hi / 20 / 17**4, below 1e-6 rad for angles); -1 if not even 0 is inside."""
        xs = np.linspace(0.0, hi, 21)
        ok = inside(xs)
        if not ok[0]:
            return -1.0
        if ok.all():
            return hi
        k = int(np.argmin(ok))
        lo, up = float(xs[k - 1]), float(xs[k])
        for _ in range(4):
            xs = np.linspace(lo, up, 18)[1:-1]
            ok = inside(xs)
            k = int(np.argmin(ok)) if not ok.all() else xs.size
            lo, up = (float(xs[k - 1]) if k > 0 else lo), (float(xs[k]) if k < xs.size else up)
        return lo

    def max_amplitude_rad(self, plane_rad: float = 0.0, bias_rad: float = 0.0) -> float:
        """Largest amplitude whose whole stroke stays inside the workspace (-1 if the bias pose is not);
        cached per (limits, plane, bias)."""
        return _max_amplitude_rad(self, float(plane_rad), float(bias_rad))

    def max_bias_rad(self, plane_rad: float = 0.0, sign: float = 1.0) -> float:
        """Largest |bias| (on the side of ``sign``) inside the workspace at zero amplitude."""
        return self._largest(lambda b: self.cycle_check(sign * b, plane_rad).ok, math.pi / 2)

    def ranges(self, reference_amplitude_rad: float) -> dict[str, Any]:
        """For ``info.limits.gait``, each parameter alone from the all-zero gait (the decision
        :func:`judge_gait` makes, ends rounded inward so that each is accepted): amplitude and bias at
        plane 0 (tuna), plane at zero flap (within +-90 deg), frequency at ``reference_amplitude_rad``
        (or the largest amplitude, if smaller). A combination of extremes can still be refused."""
        amplitude = max(self.max_amplitude_rad(), 0.0)
        ref = min(reference_amplitude_rad, amplitude)
        planes = [
            max(self._largest(lambda p, sign=sign: _planes_ok(self, sign * p), math.pi / 2), 0.0)
            for sign in (-1.0, 1.0)
        ]
        return {
            "frequency_hz": _inward(0.0, self.max_frequency_hz(ref) if ref > 0 else 0.0),
            "amplitude_rad": _inward(0.0, amplitude),
            "bias_rad": _inward(-max(self.max_bias_rad(sign=-1.0), 0.0), max(self.max_bias_rad(), 0.0)),
            "plane_rad": _inward(-planes[0], planes[1]),
            "frequency_reference_amplitude_rad": ref,
        }

    def worst_pose_reason(self, amplitude_rad: float, plane_rad: float, bias_rad: float) -> str:
        """The failing check with the largest excess over one cycle, '' if the whole cycle is inside."""
        check = self.cycle_check(bias_rad + amplitude_rad * _SWEEP, plane_rad)
        if bool(np.all(check.ok)):
            return ""
        k = int(np.argmax(check.excess))
        flap = math.degrees(bias_rad + amplitude_rad * float(_SWEEP[k]))
        return f"at flap {flap:.1f} deg: {check.failures((k,))[0]}"

    def max_burst_s(self, window_s: float) -> float:
        """Longest motion allowed in a window by the duty-cycle limit (continuous flapping is 100 %)."""
        return self.duty_limit * window_s


def gait_limits(
    geometry: Geometry,
    speed_m_s: float | None = None,
    duty_limit: float | None = None,
    *,
    workspace: WorkspaceLimits | None = None,
) -> GaitLimits:
    """The gait limits of ``workspace`` (default: the vehicle's defaults), with speed or duty replaced."""
    ws = workspace or WorkspaceLimits()
    changes = {k: v for k, v in (("speed_m_s", speed_m_s), ("duty_limit", duty_limit)) if v is not None}
    return GaitLimits(geometry, replace(ws, **changes) if changes else ws)


@functools.lru_cache(maxsize=512)
def _max_amplitude_rad(limits: GaitLimits, plane_rad: float, bias_rad: float) -> float:
    def inside(amplitudes: FloatArray) -> NDArray[np.bool_]:
        flaps = bias_rad + amplitudes[:, None] * _SWEEP
        return np.asarray(np.all(limits.cycle_check(flaps, plane_rad).ok, axis=-1), dtype=np.bool_)

    return limits._largest(inside, math.pi / 2)


def _planes_ok(limits: GaitLimits, planes: FloatArray) -> NDArray[np.bool_]:
    return np.asarray(check_poses(limits.geometry, limits.workspace, rot_z(planes)).ok)


def _inward(lo: float, hi: float, digits: int = 4) -> list[float]:
    """[lo, hi] rounded toward the inside, so a control's end is itself accepted."""
    k = 10.0**digits
    return [math.ceil(lo * k) / k, math.floor(hi * k) / k]


def _largest_reachable_bias(limits: GaitLimits, bias_rad: float, plane_rad: float) -> float:
    lo, hi = 0.0, 1.0  # fraction of the requested bias
    if not limits.pose_reachable(0.0, plane_rad):
        return math.nan
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if limits.pose_reachable(bias_rad * mid, plane_rad) else (lo, mid)
    return bias_rad * lo


def check_gait(
    params: GaitParams, geometry: Geometry, limits: GaitLimits | None = None
) -> tuple[bool, str, GaitParams]:
    """(ok, reason, clamped): ok is False when the request is beyond the limits, and the reason names
    each limit with its excess; ``clamped`` is the nearest request within them (bias, then amplitude,
    then frequency reduced)."""
    limits = limits or gait_limits(geometry)
    problems: list[str] = []
    p = params
    deg = math.degrees
    if not limits.pose_reachable(p.bias_rad, p.plane_rad):
        where = limits.worst_pose_reason(0.0, p.plane_rad, p.bias_rad)
        bias = _largest_reachable_bias(limits, p.bias_rad, p.plane_rad)
        if math.isnan(bias):
            return (
                False,
                f"plane {deg(p.plane_rad):.1f} deg is outside the workspace even without flapping ({where})",
                replace(p, frequency_hz=0.0, amplitude_rad=0.0, bias_rad=0.0, plane_rad=0.0),
            )
        problems.append(
            f"bias {deg(p.bias_rad):.1f} deg is outside the workspace (max {deg(bias):.1f} deg "
            f"at plane {deg(p.plane_rad):.1f} deg; {where})"
        )
        p = replace(p, bias_rad=bias)
    if not limits.pose_reachable(p.bias_rad + p.amplitude_rad * _SWEEP, p.plane_rad):
        a_max = limits.max_amplitude_rad(p.plane_rad, p.bias_rad)
        where = limits.worst_pose_reason(p.amplitude_rad, p.plane_rad, p.bias_rad)
        problems.append(
            f"amplitude {deg(p.amplitude_rad):.1f} deg exceeds the {deg(a_max):.1f} deg the workspace "
            f"allows at plane {deg(p.plane_rad):.1f} deg, bias {deg(p.bias_rad):.1f} deg ({where})"
        )
        p = replace(p, amplitude_rad=a_max)
    f_max = limits.max_frequency_hz(p.amplitude_rad, p.plane_rad, p.bias_rad)
    if p.frequency_hz > f_max:
        need = p.frequency_hz * limits.peak_limb_speeds_per_hz(p.amplitude_rad, p.plane_rad, p.bias_rad)
        i = int(np.argmax(need))
        cap = limits.speed_m_s
        problems.append(
            f"frequency {p.frequency_hz:.3f} Hz exceeds {f_max:.3f} Hz at amplitude "
            f"{deg(p.amplitude_rad):.1f} deg (limb {i + 1} speed {need[i] * 1e3:.2f} mm/s > "
            f"{cap * 1e3:.2f} mm/s max by {(need[i] - cap) * 1e3:.2f} mm/s)"
        )
        p = replace(p, frequency_hz=f_max)
    if problems:
        return False, "; ".join(problems), p
    note = ""
    if p.frequency_hz > 0 and p.amplitude_rad > 0:
        note = (
            f" (continuous flapping exceeds the L16's {limits.duty_limit:.0%} duty cycle: "
            f"limit bursts to {limits.duty_limit:.0%} of the time)"
        )
    return True, "within limits" + note, p


@dataclass(frozen=True)
class GaitVerdict:
    """What ``cmd/gait`` answers for a request: ``reason`` is the reply's ``error`` when refused and
    its ``message`` when accepted; ``params`` is None when the request itself is malformed."""

    accepted: bool
    reason: str
    params: GaitParams | None
    clamped: GaitParams | None


def judge_gait(request: Mapping[str, Any], limits: GaitLimits) -> GaitVerdict:
    """The one gait decision of the vehicle and ``bauv-sim gait`` (docs/mechanism.md section 5)."""
    try:
        params = GaitParams.from_dict(request)
    except ValueError as exc:
        return GaitVerdict(False, str(exc), None, None)
    ok, reason, clamped = check_gait(params, limits.geometry, limits)
    return GaitVerdict(ok, reason if ok else f"gait refused: {reason}", params, clamped)


# -------------------------------------------------------------------------------- singularity


def cycle_sigma_min_m_rad(geometry: Geometry, params: GaitParams) -> float:
    """Smallest singular value of J over one cycle of the flap (at the bias pose if it does not flap)."""
    flap = params.bias_rad + params.amplitude_rad * np.sin(_CYCLE)
    return float(singular_values_m_rad(geometry, gait_matrix(flap, params.plane_rad))[..., -1].min())


@dataclass(frozen=True)
class SingularityCheck:
    """What :func:`clear_of_singularity` did: ``params`` is the gait to run."""

    params: GaitParams
    shifted: bool  # the stroke plane was moved
    sigma_min_m_rad: float  # over the cycle of ``params``
    requested_sigma_min_m_rad: float  # over the cycle of the request
    message: str

    @property
    def near(self) -> bool:
        """The gait that runs still passes near a singularity."""
        return self.sigma_min_m_rad < SINGULAR_SIGMA_M_RAD


def clear_of_singularity(
    params: GaitParams,
    geometry: Geometry,
    *,
    sigma_m_rad: float = SINGULAR_SIGMA_M_RAD,
    adjust: Callable[[GaitParams], GaitParams | None] | None = None,
) -> SingularityCheck:
    """The request, or the same flap in the nearest stroke plane whose whole cycle keeps sigma_min of J
    at or above ``sigma_m_rad`` (planes tried 1 deg apart out to 45 deg on each side; the nearer side
    first, the negative one on a tie). ``adjust(candidate)`` (e.g. the vehicle's own decision) returns
    the candidate as it may run (the same, or with the frequency lowered to the limb speed that plane
    needs) or None when it may not; then the other side's plane is tried. Only a moving flap is
    shifted: a still pose (no amplitude or no frequency) stays where it was asked to be."""
    asked = cycle_sigma_min_m_rad(geometry, params)
    deg = math.degrees
    if asked >= sigma_m_rad:
        return SingularityCheck(params, False, asked, asked, "clear of singularities")
    note = (
        f"the requested cycle passes near a singularity: sigma_min of J {asked * 1e3:.2f} mm/rad "
        f"< {sigma_m_rad * 1e3:.1f} mm/rad"
    )
    if params.amplitude_rad == 0 or params.frequency_hz == 0:
        return SingularityCheck(params, False, asked, asked, note + " (a still pose: not shifted)")
    steps = round(PLANE_SHIFT_MAX_RAD / PLANE_SHIFT_STEP_RAD)
    nearest: list[tuple[int, float, GaitParams]] = []  # (steps away, side, candidate): one per side
    for sign in (-1.0, 1.0):
        for k in range(1, steps + 1):
            cand = replace(params, plane_rad=params.plane_rad + sign * k * PLANE_SHIFT_STEP_RAD)
            if cycle_sigma_min_m_rad(geometry, cand) >= sigma_m_rad:
                nearest.append((k, sign, cand))
                break
    for _, _, cand in sorted(nearest, key=lambda c: (c[0], c[1])):
        run = cand if adjust is None else adjust(cand)
        if run is None:
            continue
        sigma = cycle_sigma_min_m_rad(geometry, run)
        if sigma < sigma_m_rad:
            continue
        slower = (
            f", at {run.frequency_hz:.3f} Hz instead of {params.frequency_hz:.3f} Hz (the limb speed "
            "that plane needs)"
            if run.frequency_hz < params.frequency_hz - 1e-12
            else ""
        )
        return SingularityCheck(
            run,
            True,
            sigma,
            asked,
            f"{note}; the flap runs in the plane {deg(run.plane_rad):.1f} deg instead of "
            f"{deg(params.plane_rad):.1f} deg{slower} (sigma_min {sigma * 1e3:.2f} mm/rad)",
        )
    return SingularityCheck(params, False, asked, asked, note + " (no clear plane the limits allow)")


# ------------------------------------------------------------------------------------ generator


@dataclass(frozen=True)
class GaitRates:
    """Rate limits of the transitions (peak rate of a transition from rest)."""

    frequency_hz_s: float = 0.5
    amplitude_rad_s: float = math.radians(30.0)
    bias_rad_s: float = math.radians(30.0)
    plane_rad_s: float = math.radians(45.0)
    min_transition_s: float = 0.5


@dataclass(frozen=True)
class _Segment:
    """Cubic Hermite from (p0, v0) at t0 to (p1, 0) at t0 + T, constant afterwards."""

    t0: float
    duration: float
    p0: float
    v0: float
    p1: float

    def _s(self, t: float) -> float:
        return min(max((t - self.t0) / self.duration, 0.0), 1.0)

    def value(self, t: float) -> float:
        s = self._s(t)
        return (
            (2 * s**3 - 3 * s**2 + 1) * self.p0
            + (s**3 - 2 * s**2 + s) * self.duration * self.v0
            + (-2 * s**3 + 3 * s**2) * self.p1
        )

    def rate(self, t: float) -> float:
        s = self._s(t)
        if s >= 1.0:
            return 0.0
        return (
            (6 * s**2 - 6 * s) * self.p0 / self.duration
            + (3 * s**2 - 4 * s + 1) * self.v0
            + (-6 * s**2 + 6 * s) * self.p1 / self.duration
        )

    def extremes(self) -> tuple[float, float]:
        """Smallest and largest value over the segment (ends and interior stationary points)."""
        T, p0, v0, p1 = self.duration, self.p0, self.v0, self.p1
        # d/ds of the Hermite: a s^2 + b s + c
        a = 6 * p0 + 3 * T * v0 - 6 * p1
        b = -6 * p0 - 4 * T * v0 + 6 * p1
        c = T * v0
        roots: list[float] = []
        if abs(a) > 1e-15:
            disc = b * b - 4 * a * c
            if disc >= 0:
                roots = [(-b + sgn * math.sqrt(disc)) / (2 * a) for sgn in (1.0, -1.0)]
        elif abs(b) > 1e-15:
            roots = [-c / b]
        values = [p0, p1] + [self.value(self.t0 + r * T) for r in roots if 0.0 < r < 1.0]
        return min(values), max(values)

    def integral(self, t: float) -> float:
        """Integral of the value from t0 to t (t >= t0)."""
        s = self._s(t)
        T = self.duration
        inside = T * (
            (s**4 / 2 - s**3 + s) * self.p0
            + (s**4 / 4 - 2 * s**3 / 3 + s**2 / 2) * T * self.v0
            + (-(s**4) / 2 + s**3) * self.p1
        )
        return inside + max(t - self.t0 - T, 0.0) * self.p1


@dataclass(frozen=True)
class GaitState:
    flap_rad: float
    flap_rate_rad_s: float
    plane_rad: float
    plane_rate_rad_s: float
    phase_rad: float
    params: GaitParams  # the (filtered) parameters in force at this instant


_FIELDS = ("frequency_hz", "amplitude_rad", "bias_rad", "plane_rad")


class GaitGenerator:
    """Phase-continuous gait with smooth parameter transitions (see module doc).

    With a ``geometry`` every request is checked against :func:`gait_limits`: one beyond them raises
    :class:`GaitLimitError` (nothing changes) unless ``clamp=True``, which applies the clamped request.
    """

    def __init__(
        self,
        params: GaitParams | None = None,
        t_s: float = 0.0,
        *,
        rates: GaitRates | None = None,
        geometry: Geometry | None = None,
        limits: GaitLimits | None = None,
    ) -> None:
        self.rates = rates or GaitRates()
        self.geometry = geometry
        self.limits = limits or (gait_limits(geometry) if geometry is not None else None)
        start = params or GaitParams(0.0, 0.0)
        self._segments = {f: _Segment(t_s, 1.0, getattr(start, f), 0.0, getattr(start, f)) for f in _FIELDS}
        self._t0 = float(t_s)
        self._phase0 = 0.0
        self._phase_integral0 = 0.0
        self._target = start

    @property
    def target(self) -> GaitParams:
        return self._target

    def set_params(
        self, params: GaitParams, t_s: float, *, clamp: bool = False
    ) -> tuple[bool, str, GaitParams]:
        """Start a transition to ``params`` at ``t_s``; returns check_gait's (ok, reason, applied)."""
        if t_s < self._t0:
            raise ValueError(f"set_params at t={t_s} s is before the last change at t={self._t0} s")
        ok, reason, applied = True, "within limits", params
        if self.geometry is not None:
            ok, reason, applied = check_gait(params, self.geometry, self.limits)
            if not ok and not clamp:
                raise GaitLimitError(reason)
        phase = self._phase(t_s)
        rate_limits = {
            "frequency_hz": self.rates.frequency_hz_s,
            "amplitude_rad": self.rates.amplitude_rad_s,
            "bias_rad": self.rates.bias_rad_s,
            "plane_rad": self.rates.plane_rad_s,
        }
        targets = {f: float(getattr(applied, f)) for f in _FIELDS}
        moving = [
            f for f in _FIELDS if targets[f] != self._segments[f].p1
        ]  # a repeated value keeps its transition
        # One duration for every parameter that changes, so they move together (a combination that is
        # reachable at both ends is then not left far behind by one fast parameter).
        duration = self.rates.min_transition_s
        for f in moving:
            seg = self._segments[f]
            p0, v0 = seg.value(t_s), seg.rate(t_s)
            duration = max(
                duration, 1.5 * abs(targets[f] - p0) / rate_limits[f], 2.0 * abs(v0) / rate_limits[f]
            )
        new = dict(self._segments)
        for f in moving:
            new[f] = self._transition(self._segments[f], float(t_s), targets[f], duration)
        self._segments, self._t0, self._phase0, self._target = new, float(t_s), phase, applied
        self._phase_integral0 = new["frequency_hz"].integral(float(t_s))
        return ok, reason, applied

    def _transition(self, seg: _Segment, t_s: float, target: float, duration: float) -> _Segment:
        """From the current value and rate to ``target`` at rest in ``duration``, shortened (down to
        half the minimum transition time) if that keeps the value within the span of where the previous
        transition started and ended, where it is now, and the new target: no overshoot past checked
        values. Below that floor a small overshoot (of order rate x 0.04 s) is accepted instead of a
        violent reversal."""
        p0, v0 = seg.value(t_s), seg.rate(t_s)
        lo, hi = min(seg.p0, seg.p1, p0, target), max(seg.p0, seg.p1, p0, target)
        floor = 0.5 * self.rates.min_transition_s
        new = _Segment(t_s, duration, p0, v0, target)
        while new.duration > floor:
            low, high = new.extremes()
            if low >= lo - 1e-12 and high <= hi + 1e-12:
                break
            new = _Segment(t_s, max(new.duration * 0.8, floor), p0, v0, target)
        return new

    def _phase(self, t_s: float) -> float:
        if t_s < self._t0:
            raise ValueError(f"t={t_s} s is before the last parameter change at t={self._t0} s")
        return self._phase0 + 2 * math.pi * (
            self._segments["frequency_hz"].integral(t_s) - self._phase_integral0
        )

    def state(self, t_s: float) -> GaitState:
        phase = self._phase(t_s)
        seg = self._segments
        f, a, b = seg["frequency_hz"].value(t_s), seg["amplitude_rad"].value(t_s), seg["bias_rad"].value(t_s)
        flap = b + a * math.sin(phase)
        flap_rate = (
            seg["bias_rad"].rate(t_s)
            + seg["amplitude_rad"].rate(t_s) * math.sin(phase)
            + a * math.cos(phase) * 2 * math.pi * f
        )
        plane = seg["plane_rad"].value(t_s)
        current = GaitParams(max(f, 0.0), min(max(a, 0.0), math.pi / 2), b, plane)
        return GaitState(flap, flap_rate, plane, seg["plane_rad"].rate(t_s), phase, current)

    def angles(self, t_s: float) -> tuple[float, float]:
        """(flap_rad, plane_rad) at ``t_s``: the same floats as :meth:`state`'s, without building the
        state and its parameters (the vehicle asks for them on every control tick)."""
        phase = self._phase(t_s)
        seg = self._segments
        flap = seg["bias_rad"].value(t_s) + seg["amplitude_rad"].value(t_s) * math.sin(phase)
        return flap, seg["plane_rad"].value(t_s)

    def sample(self, t_s: float) -> FloatArray:
        """Platform orientation R (3, 3) at ``t_s``."""
        st = self.state(t_s)
        return gait_matrix(st.flap_rad, st.plane_rad)

    def sample_rpy(self, t_s: float) -> FloatArray:
        return matrix_to_rpy(self.sample(t_s))

    def omega_rad_s(self, t_s: float) -> FloatArray:
        """Angular velocity in {A}: plane_rate e_z + flap_rate Rz(plane) e_x."""
        st = self.state(t_s)
        return np.array([0.0, 0.0, st.plane_rate_rad_s]) + st.flap_rate_rad_s * rot_z(st.plane_rad)[:, 0]
