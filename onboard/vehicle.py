"""Modes, arming and set points: what the fin and the pectorals are asked to do.

Modes: ``idle`` (disarmed, drives off), ``manual`` (limb strokes), ``pose`` (a fin orientation through
inverse kinematics), ``gait`` (the gait generator through inverse kinematics), ``experiment`` (one of the
papers' experiments, onboard/experiment.py; it ends in ``pose`` at neutral, or at a stop, a failsafe, a
disarm or a ``cmd/mode``). Every target is checked against the workspace (mechanism.workspace: strokes
minus the soft margins, joint ranges, clearances; the same check ``bauv-sim`` runs) before it is
accepted, and the set
point handed to the actuators is slewed toward the target at ``limits.speed_m_s``, so the position
loop never sees a step larger than the actuators can follow. Failsafes override the mode with the
neutral pose; stopping drives to neutral and disarms once there (or after ``park_timeout_s``).

Methods that apply a command return a dict saying what was applied (the reply body); they raise
:class:`CommandRejected` with the reason and change nothing when the command cannot be applied.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from mechanism import kinematics
from mechanism.gaits import (
    SINGULAR_SIGMA_M_RAD,
    FlapPose,
    GaitGenerator,
    GaitLimits,
    GaitParams,
    clear_of_singularity,
    judge_gait,
)
from mechanism.geometry import Geometry
from mechanism.rotations import matrix_to_rpy, rpy_to_matrix
from mechanism.workspace import axis_ranges_rad, check_poses, check_strokes, pose_verdict
from onboard.config import workspace_limits
from protocol.config import Limits

MODES = ("idle", "manual", "pose", "gait")  # what cmd/mode accepts
EXPERIMENT_MODE = "experiment"  # entered by cmd/experiment only (onboard/experiment.py)
GAIT_REFERENCE_AMPLITUDE_RAD = math.radians(5.0)  # info's frequency range is the limit at this amplitude


def _singularity_body(sigma_min_m_rad: float, message: str, shifted: bool) -> dict[str, Any]:
    """The ``singularity`` part of a cmd/pose or cmd/gait reply (docs/protocol.md)."""
    return {
        "near": sigma_min_m_rad < SINGULAR_SIGMA_M_RAD,
        "sigma_min_m_rad": round(sigma_min_m_rad, 7),
        "threshold_m_rad": SINGULAR_SIGMA_M_RAD,
        "shifted": shifted,
        "message": message,
    }


class CommandRejected(ValueError):
    """The reason goes back as the reply's ``error``; nothing was changed."""


@dataclass(frozen=True)
class Target:
    """What one tick asks of the limbs."""

    setpoint_m: list[float] | None  # slewed; None = drives off
    target_m: list[float] | None  # where the slew is heading
    commanded_rpy_rad: list[float] | None


IDLE_TARGET = Target(None, None, None)  # drives off: the answer of every disarmed tick, built once


class Vehicle:
    def __init__(self, geometry: Geometry, limits: Limits) -> None:
        self.geometry = geometry
        self.limits = limits
        self.workspace = workspace_limits(limits)
        self.gait_limits = GaitLimits(geometry, self.workspace)
        self._flap_pose = FlapPose(geometry)  # the gait's strokes and angles on each tick, in floats
        self.lo_m, self.hi_m = self.workspace.stroke_range_m(geometry)
        self.neutral_m = [float(x) for x in kinematics.strokes_m(geometry, np.eye(3))]
        neutral = check_poses(geometry, self.workspace, np.eye(3))
        if not neutral.ok:
            raise ValueError(f"the neutral pose is outside the workspace: {neutral.reason}")
        self.mode = "idle"
        self.armed = False
        self.manual_m = list(self.neutral_m)
        self.pose_rpy = [0.0, 0.0, 0.0]
        self.gait: Any = None  # mechanism.gaits.GaitGenerator while in gait mode
        self.gait_params: dict[str, float] | None = None
        self.gait_singularity: Any = None  # mechanism.gaits.SingularityCheck of the running gait
        self.pectoral_rad = [0.0, 0.0]
        self.setpoint_m: list[float] | None = None
        self.parking_until_s: float | None = None  # stopping: drive to neutral, then disarm
        self.neutral_override = False
        self.experiment: Any = None  # onboard.experiment.Run while in experiment mode
        self.last_experiment: Any = None  # the latest run, running or ended (status, report)
        self._last_tick_s: float | None = None

    # -- commands ---------------------------------------------------------------------------------
    def set_mode(
        self, mode: str, armed: bool, now_s: float, positions_m: Sequence[float | None], blocked: str | None
    ) -> dict[str, Any]:
        if mode not in MODES:
            raise CommandRejected(f"unknown mode {mode!r}; expected one of {', '.join(MODES)}")
        if mode == "idle" and armed:
            raise CommandRejected("idle is the disarmed mode: send armed false, or choose manual/pose/gait")
        if self.parking_until_s is not None:
            raise CommandRejected("stopping: the fin is parking at neutral; wait for the disarm")
        if armed and not self.armed:
            if blocked:
                raise CommandRejected(f"cannot arm: failsafe {blocked}")
            if any(p is None for p in positions_m):
                raise CommandRejected("cannot arm: the limb positions cannot be read")
        if armed and mode == "gait" and self.gait is None:
            self._start_gait(self._default_gait(), now_s)
        self.end_experiment("aborted", f"cmd/mode {mode} (armed {str(bool(armed)).lower()})", now_s)
        if not armed:
            self.setpoint_m = None
        elif not self.armed:  # arming: start the slew where the limbs are
            self.setpoint_m = [min(max(float(p), self.lo_m), self.hi_m) for p in positions_m]  # type: ignore[arg-type]  # arming needs every position (checked above)
        if mode == "manual" and self.mode != "manual":
            self.manual_m = list(self.setpoint_m or self.neutral_m)  # hold where the limbs are
        if mode == "pose" and self.mode != "pose":
            self.pose_rpy = [0.0, 0.0, 0.0]  # a new pose session starts at neutral, not at an old pose
        if mode != "gait":
            self.gait = None
            self.gait_params = None
        if mode == "idle":
            self.pectoral_rad = [0.0, 0.0]
        self.mode, self.armed = mode, bool(armed)
        return {"mode": self.mode, "armed": self.armed}

    def set_actuators(self, setpoint_m: Sequence[float]) -> dict[str, Any]:
        self._require_mode("manual", "cmd/actuators")
        problem = check_strokes(self.geometry, self.workspace, setpoint_m)
        if problem:
            raise CommandRejected(f"setpoint_m outside the workspace: {problem}")
        self.manual_m = [float(s) for s in setpoint_m]
        return {"setpoint_m": list(self.manual_m), "eta_s": self._eta_s(self.manual_m)}

    def set_pose(self, rpy_rad: Sequence[float]) -> dict[str, Any]:
        self._require_mode("pose", "cmd/pose")
        ok, reason = self.pose_verdict(rpy_rad)
        if not ok:
            raise CommandRejected(reason)
        strokes = [float(x) for x in kinematics.strokes_m(self.geometry, rpy_to_matrix(np.asarray(rpy_rad)))]
        singular = self._pose_path_singularity(self.pose_rpy, rpy_rad)
        self.pose_rpy = [float(a) for a in rpy_rad]
        return {
            "rpy_rad": list(self.pose_rpy),
            "strokes_m": strokes,
            "eta_s": self._eta_s(strokes),
            "singularity": singular,
        }

    def set_gait(self, params: dict[str, float], now_s: float) -> dict[str, Any]:
        self._require_mode("gait", "cmd/gait")
        applied, message = self._start_gait(params, now_s)
        sing = self.gait_singularity
        return {
            "gait": applied,
            "message": message,
            "requested": dict(params),
            "singularity": None
            if sing is None
            else _singularity_body(sing.sigma_min_m_rad, sing.message, sing.shifted),
        }

    def _pose_path_singularity(self, start_rpy: Sequence[float], goal_rpy: Sequence[float]) -> dict[str, Any]:
        """How close the motion from the last pose to the new one comes to a singularity: sigma_min of J
        along the straight roll/pitch/yaw path (17 samples; the slew is straight in strokes, close to it)."""
        x = np.linspace(0.0, 1.0, 17)[:, None]
        path = np.asarray(start_rpy, dtype=float) * (1.0 - x) + np.asarray(goal_rpy, dtype=float) * x
        sv = kinematics.singular_values_m_rad(self.geometry, rpy_to_matrix(path))[:, -1]
        k = int(np.argmin(sv))
        sigma = float(sv[k])
        if sigma >= SINGULAR_SIGMA_M_RAD:
            return _singularity_body(sigma, "clear of singularities", False)
        where = "at the target" if k == len(sv) - 1 else f"{100 * k // (len(sv) - 1)} % of the way"
        return _singularity_body(
            sigma,
            f"the motion passes near a singularity ({where}): sigma_min of J {sigma * 1e3:.2f} mm/rad "
            f"< {SINGULAR_SIGMA_M_RAD * 1e3:.1f} mm/rad; the twist about the body axis is poorly "
            "held and poorly measured there",
            False,
        )

    def set_pectoral(self, angles_rad: Sequence[float]) -> dict[str, Any]:
        if self.mode == "idle" or not self.armed:
            raise CommandRejected("cmd/pectoral needs an armed mode (manual, pose or gait)")
        if self.neutral_override:
            raise CommandRejected("a failsafe holds the fins at neutral; clear it first")
        lim = self.limits.pectoral_limit_rad
        for i, a in enumerate(angles_rad):
            if abs(a) > lim:
                raise CommandRejected(f"angle_rad[{i}] = {a:.3f} rad outside +-{lim:.3f} rad")
        self.pectoral_rad = [float(a) for a in angles_rad]
        return {"angle_rad": list(self.pectoral_rad)}

    def start_experiment(self, run: Any) -> None:
        """Enter experiment mode with ``run`` (onboard/experiment.py); same rules as other motion."""
        if not self.armed or self.mode == "idle":
            raise CommandRejected(
                "cmd/experiment needs an armed vehicle: send cmd/mode with armed true first"
            )
        if self.parking_until_s is not None:
            raise CommandRejected("stopping: the fin is parking at neutral")
        if self.neutral_override:
            raise CommandRejected("a failsafe holds the fin at neutral; clear it first")
        if self.experiment is not None:
            raise CommandRejected(f"experiment {self.experiment.prepared.name} is running; cmd/stop ends it")
        self.gait, self.gait_params = None, None
        self.experiment = self.last_experiment = run
        self.mode = EXPERIMENT_MODE

    def end_experiment(self, state: str, reason: str, now_s: float) -> None:
        """End the running experiment (if any) with ``state`` (done/stopped/aborted) and why."""
        if self.experiment is None:
            return
        self.experiment.end(state, reason, now_s)
        self.experiment = None
        if self.mode == EXPERIMENT_MODE:  # hold the neutral pose
            self.mode, self.pose_rpy = "pose", [0.0, 0.0, 0.0]

    def stop(self, now_s: float) -> dict[str, Any]:
        """Always accepted: fin and pectorals to neutral, then disarm."""
        self.end_experiment("stopped", "cmd/stop", now_s)
        self.pectoral_rad = [0.0, 0.0]
        self.gait = None
        self.gait_params = None
        if self.armed and self.setpoint_m is not None:
            if self.parking_until_s is None:
                self.parking_until_s = now_s + self.limits.park_timeout_s
            return {
                "mode": "idle",
                "armed": True,
                "parking": True,
                "disarm_within_s": self.limits.park_timeout_s,
            }
        self.mode, self.armed, self.setpoint_m = "idle", False, None
        return {"mode": "idle", "armed": False, "parking": False}

    def disarm_now(self) -> None:
        self.end_experiment("aborted", "disarmed", self._last_tick_s or 0.0)
        self.mode, self.armed, self.setpoint_m, self.parking_until_s = "idle", False, None, None
        self.gait, self.gait_params = None, None
        self.pectoral_rad = [0.0, 0.0]

    # -- each control tick ------------------------------------------------------------------------
    def tick(self, now_s: float, positions_m: Sequence[float | None]) -> Target:
        dt = 0.0 if self._last_tick_s is None else min(max(now_s - self._last_tick_s, 0.0), 0.1)
        self._last_tick_s = now_s
        if not self.armed or self.setpoint_m is None:
            return IDLE_TARGET
        parking = self.parking_until_s is not None
        rpy: list[float] | None
        if parking or self.neutral_override:
            target, rpy = list(self.neutral_m), [0.0, 0.0, 0.0]
        else:
            target, rpy = self._mode_target(now_s)
        step = self.limits.speed_m_s * dt
        self.setpoint_m = [s + min(max(t - s, -step), step) for s, t in zip(self.setpoint_m, target)]
        if parking and self._parked(now_s, positions_m):
            self.disarm_now()
            return IDLE_TARGET
        return Target(list(self.setpoint_m), target, rpy)

    def _parked(self, now_s: float, positions_m: Sequence[float | None]) -> bool:
        assert self.parking_until_s is not None
        if now_s >= self.parking_until_s:
            return True
        tol = self.limits.park_tolerance_m
        return all(p is not None and abs(p - n) <= tol for p, n in zip(positions_m, self.neutral_m))

    def _mode_target(self, now_s: float) -> tuple[list[float], list[float] | None]:
        if self.mode == "manual":
            return list(self.manual_m), None
        if self.mode == "pose":
            R = rpy_to_matrix(np.asarray(self.pose_rpy))
            return self._clipped(kinematics.strokes_m(self.geometry, R)), list(self.pose_rpy)
        if self.mode == EXPERIMENT_MODE and self.experiment is not None:
            if self.experiment.finished(now_s):
                self.end_experiment("done", "completed", now_s)
                return list(self.neutral_m), [0.0, 0.0, 0.0]
            R = self.experiment.pose(now_s)
            return self._clipped(kinematics.strokes_m(self.geometry, R)), [float(a) for a in matrix_to_rpy(R)]
        if self.mode == "gait" and self.gait is not None:
            # R(t) = Rz(plane) Rx(bias + amplitude sin(phase)), smoothed; its strokes and angles in floats
            strokes, rpy = self._flap_pose.strokes_and_rpy(*self.gait.angles(now_s))
            return self._clipped(strokes), rpy
        return list(self.neutral_m), [0.0, 0.0, 0.0]

    # -- helpers ---------------------------------------------------------------------------------
    def _require_mode(self, mode: str, what: str) -> None:
        if self.mode != mode:
            raise CommandRejected(f"{what} needs mode {mode} (the vehicle is in {self.mode})")
        if self.parking_until_s is not None:
            raise CommandRejected("stopping: the fin is parking at neutral")
        if self.neutral_override:
            raise CommandRejected("a failsafe holds the fin at neutral; clear it first")

    def _clipped(self, strokes: Any) -> list[float]:
        return [min(max(float(s), self.lo_m), self.hi_m) for s in strokes]

    def pose_refusal(self, R: Any) -> str | None:
        """Why ``cmd/pose`` would refuse the orientation R (the same check), or None."""
        check = check_poses(self.geometry, self.workspace, R)
        return None if check.ok else f"pose outside the workspace: {check.reason}"

    def pose_verdict(self, rpy_rad: Sequence[float]) -> tuple[bool, str]:
        """(accepted, reason) of ``cmd/pose`` for these angles: the workspace check, nothing changes."""
        return pose_verdict(self.geometry, self.workspace, rpy_rad)

    def pose_ranges(self) -> dict[str, list[float]]:
        """For ``info.limits.pose``: each axis alone (the others at 0), ends accepted by ``cmd/pose``."""
        return axis_ranges_rad(self.geometry, self.workspace)

    def _eta_s(self, target_m: Sequence[float]) -> float:
        start = self.setpoint_m or self.neutral_m
        return round(max(abs(t - s) for t, s in zip(target_m, start)) / self.limits.speed_m_s, 3)

    def _default_gait(self) -> dict[str, float]:
        return {"frequency_hz": 0.0, "amplitude_rad": 0.0, "bias_rad": 0.0, "plane_rad": 0.0}

    def _start_gait(self, params: dict[str, float], now_s: float) -> tuple[dict[str, float], str]:
        """The workspace decides (mechanism.gaits.judge_gait); a flap across the singular neutral then
        runs in the nearest clear stroke plane that the same decision accepts (clear_of_singularity);
        the generator gets what runs."""
        verdict = judge_gait(params, self.gait_limits)
        if not verdict.accepted or verdict.params is None:
            raise CommandRejected(verdict.reason)
        sing = clear_of_singularity(verdict.params, self.geometry, adjust=self._as_it_may_run)
        if self.gait is None:
            self.gait = GaitGenerator()
        self.gait.set_params(sing.params, now_s)
        self.gait_singularity = sing
        return sing.params.to_dict(), verdict.reason

    def _as_it_may_run(self, params: GaitParams) -> GaitParams | None:
        """The gait as cmd/gait's own decision lets it run: itself, or with only its frequency lowered
        (judge_gait's clamped request), or None."""
        verdict = judge_gait(params.to_dict(), self.gait_limits)
        if verdict.accepted:
            return params
        clamped = verdict.clamped
        if clamped is None or (clamped.amplitude_rad, clamped.bias_rad, clamped.plane_rad) != (
            params.amplitude_rad,
            params.bias_rad,
            params.plane_rad,
        ):
            return None
        return clamped if judge_gait(clamped.to_dict(), self.gait_limits).accepted else None

    def gait_accepted(self, params: dict[str, float]) -> bool:
        """Would ``cmd/gait`` accept these parameters? (The same decision; nothing changes.)"""
        return judge_gait(params, self.gait_limits).accepted

    def gait_refusal(self, params: dict[str, float]) -> str | None:
        """Why ``cmd/gait`` would refuse these parameters (the same decision), or None."""
        verdict = judge_gait(params, self.gait_limits)
        return None if verdict.accepted else verdict.reason

    def gait_ranges(self) -> dict[str, Any]:
        """The ranges ``cmd/gait`` accepts, for ``info.limits.gait`` (mechanism.gaits.GaitLimits.ranges)."""
        return self.gait_limits.ranges(GAIT_REFERENCE_AMPLITUDE_RAD)
