"""``status`` and ``info`` as pure functions of the service's state, returning the protocol's records.

Nothing here reads a clock, a chip or a lock: the service gathers the state (under its lock) and these
functions shape it, so a test can build any status or info from plain values.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from importlib import metadata
from typing import Any, Literal, Protocol, cast

import msgspec

from mechanism.geometry import Geometry
from onboard.failsafes import Alarm
from onboard.scheduler import TaskStats
from onboard.telemetry import rounded
from protocol import keys
from protocol.config import CameraConfig, Config, Rates
from protocol.info import (
    ExperimentValues,
    GaitRanges,
    Info,
    InfoLimits,
    PoseRanges,
    RecordingLimits,
    RequestLimits,
    Security,
    WorkspaceInfo,
)
from protocol.info import Geometry as GeometryRecord
from protocol.payloads import (
    AlarmDetail,
    CalibrationStatus,
    ChecklistStatus,
    ExperimentStatus,
    HostStalls,
    HostStatus,
    Level,
    LoopStats,
    RecordingCommands,
    RequestCounts,
    SensorState,
    Status,
    StatusMode,
)

MODES: list[str] = ["idle", "manual", "pose", "gait"]
Recording = Literal["on", "paused", "off"]
AM2320_MARGIN_S = 0.05  # the service reads the AM2320 this long after its 2 s minimum period


class Health(Protocol):
    """What status needs of a chip's bookkeeping (``onboard.hardware.DeviceHealth``)."""

    present: bool
    last_error: str
    absent_reason: str


def version() -> str:
    try:
        return metadata.version("bauv")
    except metadata.PackageNotFoundError:
        return "0+unknown"


def loop_stats(stats: Iterable[TaskStats]) -> dict[str, LoopStats]:
    """Per scheduled task, the re-probes left out (they run once a second and say nothing of the loop)."""
    return {
        st.name: LoopStats(
            rounded(st.target_hz, 3),
            rounded(st.achieved_hz, 2),
            rounded(st.jitter_p50_ms, 3),
            rounded(st.jitter_p99_ms, 3),
            rounded(st.duration_p99_ms, 3),
            st.overruns,
            st.errors,
        )
        for st in stats
        if not st.name.startswith("reprobe")
    }


def alarm_details(alarms: Iterable[Alarm]) -> list[AlarmDetail]:
    return [
        AlarmDetail(
            name=a.name, level=cast(Level, a.level), action=a.action, message=a.message, active=a.active
        )
        for a in alarms
    ]


def sensor_errors(health: Mapping[str, Health]) -> dict[str, str]:
    """Chip -> its last error, or why it is absent; chips without either are left out."""
    return {n: h.last_error or h.absent_reason for n, h in health.items() if h.last_error or not h.present}


def status(
    t_s: float,
    seq: int,
    *,
    mode: str,
    armed: bool,
    parking: bool,
    failsafe: str | None,
    alarms: Mapping[str, Alarm],
    sensors: Mapping[str, str],
    health: Mapping[str, Health],
    pilot: str | None,
    stations: list[str],
    loops: Iterable[TaskStats],
    cpu_fraction: float,
    fake: bool,
    uptime_s: float,
    experiment: Mapping[str, Any] | None = None,
    recording: str = "off",
    host: HostStatus | None = None,
    host_stalls: Mapping[str, Any] | None = None,
    recording_commands: Mapping[str, Any] | None = None,
    checklist: Mapping[str, Any] | None = None,
    stations_total: int | None = None,
    requests: Mapping[str, Any] | None = None,
    camera: str = "off",
    calibration: Mapping[str, Any] | None = None,
) -> Status:
    return Status(
        t=round(t_s, 6),
        seq=seq,
        mode=cast(StatusMode, mode),
        armed=armed,
        failsafe=failsafe,
        alarms=sorted(alarms),
        sensors=cast(dict[str, SensorState], dict(sensors)),
        pilot=pilot,
        stations=stations,
        parking=parking,
        alarm_details=alarm_details(alarms.values()),
        sensor_errors=sensor_errors(health),
        loops=loop_stats(loops),
        cpu_pct=round(100.0 * cpu_fraction, 2),
        fake=fake,
        uptime_s=round(uptime_s, 3),
        experiment=None if experiment is None else msgspec.convert(experiment, ExperimentStatus),
        recording=cast(Recording, recording),  # recording.recorder.Recorder.state
        host=host,
        host_stalls=None if host_stalls is None else msgspec.convert(host_stalls, HostStalls),
        recording_commands=None
        if recording_commands is None
        else msgspec.convert(recording_commands, RecordingCommands),
        checklist=None if checklist is None else msgspec.convert(checklist, ChecklistStatus),
        stations_total=stations_total,
        requests=None if requests is None else msgspec.convert(requests, RequestCounts),
        camera=camera,
        calibration=None if calibration is None else msgspec.convert(calibration, CalibrationStatus),
    )


def stream_rates_hz(rates: Rates, every_actuators: int, every_fin: int) -> dict[str, float | None]:
    """What is really published: actuators and fin go out every k-th control tick, the environment at
    the water rate plus once after each AM2320 read; events have no rate (null)."""
    am2320_hz = 1.0 / (rates.am2320_period_s + AM2320_MARGIN_S)
    return {
        keys.IMU_KEY: rates.imu_hz,
        keys.ACTUATORS_KEY: round(rates.actuator_hz / every_actuators, 3),
        keys.FIN_KEY: round(rates.actuator_hz / every_fin, 3),
        keys.ENVIRONMENT_KEY: round(rates.water_hz + am2320_hz, 3),
        keys.POWER_KEY: rates.power_hz,
        keys.STATUS_KEY: rates.status_hz,
        keys.EVENTS_KEY: None,
    }


def info(
    *,
    vehicle_id: str,
    fake: bool,
    cfg: Config,
    geometry: Geometry,
    workspace_m: tuple[float, float],
    neutral_strokes_m: list[float],
    gait_ranges: Mapping[str, Any] | None,
    streams: dict[str, float | None],
    pose_ranges: Mapping[str, Any] | None = None,
    workspace: Mapping[str, Any] | None = None,
    experiments: Mapping[str, Any] | None = None,
    requests: RequestLimits | None = None,
    security: Mapping[str, Any] | None = None,
    camera: CameraConfig | None = None,
    recordings: RecordingLimits | None = None,
    compiled: list[str] | None = None,
) -> Info:
    lim = cfg.limits
    return Info(
        version=version(),
        vehicle=vehicle_id,
        fake=fake,
        geometry=msgspec.convert(geometry.to_dict(), GeometryRecord),
        limits=InfoLimits(
            stroke_min_m=workspace_m[0],
            stroke_max_m=workspace_m[1],
            neutral_strokes_m=list(neutral_strokes_m),
            speed_m_s=lim.speed_m_s,
            pectoral_limit_rad=lim.pectoral_limit_rad,
            park_timeout_s=lim.park_timeout_s,
            gait=None if gait_ranges is None else msgspec.convert(gait_ranges, GaitRanges),
            duty_limit=lim.duty_limit,
            pose=None if pose_ranges is None else msgspec.convert(pose_ranges, PoseRanges),
            workspace=None if workspace is None else msgspec.convert(workspace, WorkspaceInfo),
        ),
        streams=streams,
        commands=[keys.command_key(c) for c in keys.COMMANDS],
        modes=list(MODES),
        experiments=None
        if experiments is None
        else msgspec.convert(experiments, dict[str, ExperimentValues]),
        failsafe=cfg.failsafe,
        inventory=cfg.inventory,
        requests=requests,
        security=None if security is None else msgspec.convert(security, Security),
        camera=camera,
        recordings=recordings,
        compiled=compiled,
    )
