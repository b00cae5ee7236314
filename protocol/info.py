"""The ``info`` reply: what the vehicle is (version, geometry, inventory) and every limit it enforces.

Each limit is defined once by the vehicle and published here; the station and ``bauv-sim`` use these
values as they are (docs/protocol.md, ``info``). ``bauv-replay`` answers with the recorded ``info`` and
a ``replay`` section (:class:`ReplayedInfo`).
"""

from __future__ import annotations

from typing import Annotated, Literal

from msgspec import Meta, Struct

from protocol.config import CameraConfig, FailsafeConfig, InventoryConfig

Range = Annotated[list[float], Meta(min_length=2, max_length=2, description="[min, max], both accepted")]
Strokes = Annotated[list[float], Meta(min_length=3, max_length=3)]
StreamRates = Annotated[
    dict[str, Annotated[float, Meta(gt=0.0)] | None],
    Meta(description="key -> Hz really published (null: events, one message per event)"),
]


class Geometry(Struct, frozen=True, kw_only=True):
    """The fin mechanism (``mechanism.geometry.Geometry.to_dict``): explicit joints, metres."""

    sphere_centre_m: Annotated[list[float], Meta(min_length=3, max_length=3)]
    base_joints_m: Annotated[list[list[float]], Meta(min_length=3, max_length=3, description="B_i, m")]
    platform_joints_m: Annotated[list[list[float]], Meta(min_length=3, max_length=3, description="P_i, m")]
    limb_offset_m: Annotated[Strokes, Meta(description="limb length at zero stroke, m")]
    stroke_min_m: float
    stroke_max_m: float


class GaitRanges(Struct, frozen=True, kw_only=True):
    """What ``cmd/gait`` accepts, one parameter at a time from the all-zero gait (docs/protocol.md)."""

    frequency_hz: Range
    amplitude_rad: Range
    bias_rad: Range
    plane_rad: Range
    frequency_reference_amplitude_rad: Annotated[
        float, Meta(ge=0.0, description="the amplitude the frequency range is found at, rad")
    ]


class PoseRanges(Struct, frozen=True, kw_only=True):
    """What ``cmd/pose`` accepts on each axis alone, the other two at 0 (docs/protocol.md)."""

    roll_rad: Range
    pitch_rad: Range
    yaw_rad: Range


class WorkspaceInfo(Struct, frozen=True, kw_only=True):
    """Every limit of ``mechanism.workspace.WorkspaceLimits`` (SI), as the vehicle enforces it."""

    stroke_margin_m: float
    speed_m_s: float
    duty_limit: float
    spherical_tilt_max_rad: float
    universal_base_max_rad: float
    universal_platform_max_rad: float
    limb_radius_m: float
    central_limb_radius_m: float
    hull_radius_m: float
    clearance_m: float


class InfoLimits(Struct, frozen=True, kw_only=True):
    stroke_min_m: Annotated[float, Meta(description="workspace: shortest accepted stroke, m")]
    stroke_max_m: Annotated[float, Meta(description="workspace: longest accepted stroke, m")]
    neutral_strokes_m: Annotated[Strokes, Meta(description="strokes at the neutral pose (R = I), m")]
    speed_m_s: Annotated[float, Meta(gt=0.0, description="set-point slew speed, m/s")]
    pectoral_limit_rad: Annotated[float, Meta(gt=0.0, description="pectoral angles within +/- this, rad")]
    park_timeout_s: Annotated[float, Meta(ge=0.0, description="cmd/stop disarms by then at the latest, s")]
    gait: GaitRanges | None = None  # None: this vehicle cannot flap (no gait module)
    duty_limit: Annotated[float | None, Meta(description="L16 duty cycle allowed (fraction)")] = None
    pose: PoseRanges | None = None  # None: a recording from before these fields
    workspace: WorkspaceInfo | None = None


class ExperimentValues(Struct, frozen=True, kw_only=True):
    """What one experiment runs with on this vehicle (the papers' values, reduced where needed); the
    reasons are in the ``cmd/experiment`` reply and the report."""

    applied: dict[str, float]
    reductions: Annotated[
        list[dict[str, float | str]], Meta(description="parameter, requested, applied, unit")
    ]
    refusal: Annotated[str | None, Meta(description="why it cannot run at all on this vehicle")]


class ReplayInfo(Struct, frozen=True, kw_only=True):
    """Added by ``bauv-replay`` (docs/protocol-replay.md)."""

    file: str
    recorded_vehicle: str | None
    position_s: float
    duration_s: float
    paused: bool
    speed: float
    finished: bool
    loop: bool
    published: int


class RequestLimits(Struct, frozen=True, kw_only=True):
    """How much the vehicle takes from the network (docs/links.md, "A flood cannot starve the pilot").

    Each source has a token bucket (``rate_hz`` sustained, ``burst`` at once) and a queue of its own; what
    is over either is refused at once with one short reply and counted in ``status.requests``. A source is
    the station named by a ``cmd/<station>/<name>`` key; everything else (``info``, the old ``cmd/<name>``
    keys, ``sim/**``) is one source, ``anonymous``. The pilot's requests and every ``cmd/stop`` are served
    before anything else."""

    max_request_bytes: Annotated[int, Meta(ge=1, description="a bigger request is refused unread")] = 4096
    max_reply_bytes: Annotated[
        int, Meta(ge=1, description="a reply (but info and the experiment report) is never bigger")
    ] = 8192
    max_report_bytes: Annotated[
        int,
        Meta(
            ge=1, description="the experiment report's reply (at most 600 rows, about 70 kB) is never bigger"
        ),
    ] = 262144
    max_error_chars: Annotated[int, Meta(ge=1, description="a refusal's reason is cut to this")] = 300
    pilot_rate_hz: Annotated[float, Meta(gt=0.0, description="the pilot's requests, sustained")] = 200.0
    pilot_burst: Annotated[int, Meta(ge=1)] = 100
    station_rate_hz: Annotated[float, Meta(gt=0.0, description="each other station, sustained")] = 30.0
    station_burst: Annotated[int, Meta(ge=1)] = 30
    anonymous_rate_hz: Annotated[
        float, Meta(gt=0.0, description="all requests without a station key together, sustained")
    ] = 300.0
    anonymous_burst: Annotated[int, Meta(ge=1)] = 300
    queue_per_source: Annotated[int, Meta(ge=1, description="requests waiting per source")] = 16
    max_sources: Annotated[
        int, Meta(ge=1, description="stations tracked one by one; the rest share one 'others' source")
    ] = 32
    max_listed_stations: Annotated[int, Meta(ge=1, description="status.stations holds at most this")] = 16


class RecordingLimits(Struct, frozen=True, kw_only=True):
    """What ``cmd/recordings`` and ``cmd/recording_chunk`` allow (docs/protocol.md, "Recordings"). A
    download is paced by the vehicle: every read waits its turn on one worker thread that serves at most
    ``download_bytes_per_s`` for all stations together, so telemetry and the control loop keep their share."""

    chunk_max_bytes: Annotated[int, Meta(ge=1024, le=65536, description="one read at most, bytes")] = 32768
    download_bytes_per_s: Annotated[
        int, Meta(ge=1024, description="all downloads together, bytes/s (the vehicle paces its reads)")
    ] = 262144
    max_listed: Annotated[
        int, Meta(ge=1, description="a cmd/recordings reply lists at most this many (skip pages on)")
    ] = 20
    queue: Annotated[int, Meta(ge=1, description="recording requests waiting; more are refused (busy)")] = 4


Identity = Literal["login", "payload"]


class Security(Struct, frozen=True, kw_only=True):
    """Who the vehicle believes sent a command (docs/links.md, "Who sends a command")."""

    identity: Annotated[
        Identity,
        Meta(
            description="login: only cmd/<station>/<name> keys, which the access control binds to a "
            "login, say who sent a command (the old cmd/<name> keys take cmd/stop only); payload: no "
            "log-in, so the request's station field is taken as it is and anyone on the network can "
            "command and spoof"
        ),
    ]
    session: Annotated[str, Meta(description="the vehicle's Zenoh session id (also token session/<id>)")]


class Info(Struct, frozen=True, kw_only=True):
    ok: Literal[True] = True
    version: str
    vehicle: str
    fake: Annotated[bool, Meta(description="simulated hardware")]
    geometry: Geometry
    limits: InfoLimits
    streams: StreamRates
    commands: list[str]
    modes: list[str]
    experiments: dict[str, ExperimentValues] | None = None
    failsafe: FailsafeConfig
    inventory: InventoryConfig
    requests: RequestLimits | None = None  # None: an older vehicle, or a replay
    security: Security | None = None
    camera: CameraConfig | None = None  # the nose camera's source, size and rates (docs/camera.md)
    recordings: RecordingLimits | None = None  # None: not recording (no --record), or an older vehicle
    compiled: (
        Annotated[
            list[str],
            Meta(
                description="the vehicle's modules running as C extensions (the optional compiled build, "
                "docs/architecture.md); empty: all run as Python"
            ),
        ]
        | None
    ) = None  # None: an older vehicle, or a replay of one


class ReplayedInfo(Info, frozen=True, kw_only=True):
    """``info`` as a station reads it: bauv-replay adds ``replay``; a live vehicle has none."""

    replay: ReplayInfo | None = None


class ReplaySection(Struct, frozen=True, kw_only=True):
    """What a station reads of a replay's ``info`` when the recorded ``info`` is from an older vehicle
    (not an :class:`Info`): bauv-replay answers it as recorded, with its own ``replay`` section."""

    replay: ReplayInfo
