"""The vehicle's Zenoh side: publishers, queryables, the liveliness tokens.

Every queryable's handler is a callback that does only cheap, non-blocking work (zenoh-python docs,
"Channels and callbacks"): it refuses at once a request over ``max_request_bytes`` or over its source's
rate or queue (one short reply, sent with congestion control DROP so a slow querier cannot block a Zenoh
thread), and otherwise hands an :class:`Inbound` to :class:`onboard.admission.Admission`, whose priority
lanes (the pilot, then ``cmd/stop``, then each other source in turn) feed the service's command thread.
The source is the station a ``cmd/<station>/<name>`` key names; every other key is anonymous.
:meth:`ZenohIO.reply` replies exactly once on the request's key inside ``with query:``, which finalises
the query so the querier is not left waiting; a reply over ``max_reply_bytes`` is replaced by a refusal.
The session and every declaration live on one ``ExitStack``: :meth:`ZenohIO.close` undeclares them in
reverse order and closes the session.
"""

from __future__ import annotations

import contextlib
import queue
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import msgspec
import zenoh

from onboard.admission import QUEUE_FULL, Admission
from protocol import keys, zconfig
from protocol.codec import encode
from protocol.info import RequestLimits

JSON = zenoh.Encoding.APPLICATION_JSON


MAX_TRACKED_STATIONS = 256  # station ids kept one by one; more tokens are only counted
TX_QUEUE_BATCHES = 16  # per priority; Zenoh's default 2 drops telemetry when a subscriber lags briefly


def tune(conf: zenoh.Config) -> None:
    """Deeper transmit queues for the telemetry priorities: telemetry uses congestion control DROP
    (the vehicle never blocks on the network), so a short stall of a slow subscriber should be
    absorbed by the queue rather than lose messages."""
    for prio in ("data", "data_high"):
        conf.insert_json5(f"transport/link/tx/queue/size/{prio}", str(TX_QUEUE_BATCHES))


Handler = Callable[[bytes | None], Any]  # request payload -> reply (a protocol record, or plain data)


class Stamped(Protocol):
    """A published record: every one carries the vehicle time it describes (``protocol.payloads``)."""

    @property
    def t(self) -> float | None: ...


@dataclass
class Inbound:
    kind: str  # "cmd", "info", or "extra" (a queryable added with add_queryable)
    name: str  # command name for "cmd"
    query: zenoh.Query
    key: str  # the key the reply goes on (the queryable's, or the station command's own)
    handler: Handler | None = None  # for "extra": works out the reply body
    station: str | None = None  # the station a cmd/<station>/<name> key names; None: the old keys
    payload: bytes | None = None  # read once, in the callback (its size was checked there)
    max_reply_bytes: int | None = None  # None: limits.max_reply_bytes


class _Claim(msgspec.Struct):
    station: str | None = None


_CLAIM = msgspec.json.Decoder(_Claim)


def claimed_station(payload: bytes | None) -> str | None:
    """The ``station`` an old-key request names (a microsecond: msgspec skips every other field), or
    None if it names none that could be an id. Only without log-ins, where it is the vehicle's belief."""
    if not payload:
        return None
    try:
        station = _CLAIM.decode(payload).station
    except (msgspec.DecodeError, RecursionError):
        return None
    return station if station is not None and keys.VEHICLE_ID_RE.match(station) else None


def refusal(error: str) -> bytes:
    return encode({"ok": False, "error": error})


def capped(data: bytes, limit: int) -> bytes:
    """``data``, or a short refusal if it is over ``limit`` bytes (a reply never grows without bound)."""
    if len(data) <= limit:
        return data
    return refusal(f"the reply ({len(data)} bytes) is over the vehicle's {limit}-byte limit")


class ZenohIO:
    def __init__(
        self,
        conf: zenoh.Config,
        vehicle: str,
        *,
        on_publish: Callable[[str, bytes, float], None] | None = None,
        limits: RequestLimits | None = None,
    ) -> None:
        self.vehicle = vehicle
        self.limits = limits or RequestLimits()
        self.admission: Admission[Inbound] = Admission(self.limits)
        self._refusals = {  # built once: a flood is answered without building a message per query
            "rate_limited": refusal(
                "rate limited: this source is over its share of requests (info.requests, status.requests)"
            ),
            QUEUE_FULL: refusal("busy: this source's queue is full (info.requests, status.requests)"),
        }
        self._station_events: queue.SimpleQueue[tuple[str, bool]] = queue.SimpleQueue()
        self._stations: set[str] = set()
        self._untracked_stations = 0
        self._on_publish = on_publish
        self._camera_lock = threading.Lock()  # the camera publisher is declared on first use
        self.logins = zconfig.logins_required(conf)  # identity from the key's login, not the payload
        tune(conf)
        self._stack = contextlib.ExitStack()
        self.session = self._stack.enter_context(zenoh.open(conf))
        try:
            self._declare()
        except BaseException:
            self._stack.close()
            raise

    def _declare(self) -> None:
        v, s, enter = self.vehicle, self.session, self._stack.enter_context
        self.publishers: dict[str, zenoh.Publisher] = {}
        for stream in keys.TELEMETRY_STREAMS:
            self.publishers[f"telemetry/{stream}"] = enter(
                s.declare_publisher(
                    keys.telemetry(v, stream),
                    encoding=JSON,
                    congestion_control=zenoh.CongestionControl.DROP,
                    priority=zenoh.Priority.DATA,
                )
            )
        self.publishers["status"] = enter(s.declare_publisher(keys.status(v), encoding=JSON, express=True))
        self.publishers["events"] = enter(
            s.declare_publisher(
                keys.events(v),
                encoding=JSON,
                congestion_control=zenoh.CongestionControl.BLOCK,
                priority=zenoh.Priority.DATA_HIGH,
            )
        )
        # the pre-dive checklist, on each of its changes (a few per run)
        self.publishers[keys.CHECKLIST] = enter(
            s.declare_publisher(
                keys.checklist(v), encoding=JSON, congestion_control=zenoh.CongestionControl.BLOCK
            )
        )
        # once per cmd/experiment run, large (up to ~60 kB): reliable, below telemetry's priority
        self.publishers[keys.EXPERIMENT_REPORT] = enter(
            s.declare_publisher(
                keys.experiment_report(v),
                encoding=JSON,
                congestion_control=zenoh.CongestionControl.BLOCK,
                priority=zenoh.Priority.DATA_LOW,
            )
        )
        for name in keys.COMMANDS:
            self._queryable(keys.command(v, name), "cmd", name)
        self._queryable(keys.info(v), "info", "info")
        enter(s.declare_queryable(keys.station_commands(v), self._on_station_command))
        # Per stream, built once: the publisher's bound put and its SourceInfo (publish looks up one entry)
        self._puts = {k: (p.put, zenoh.SourceInfo(p.id, 0)) for k, p in self.publishers.items()}
        enter(s.liveliness().declare_token(keys.alive(v)))
        self.zid = str(s.zid())
        enter(s.liveliness().declare_token(keys.session_token(v, self.zid)))
        enter(
            s.liveliness().declare_subscriber(
                keys.station_token(v, "*"), self._on_station_token, history=True
            )
        )

    def _queryable(
        self,
        key: str,
        kind: str,
        name: str,
        handler: Handler | None = None,
        max_reply_bytes: int | None = None,
    ) -> None:
        def on_query(query: zenoh.Query) -> None:
            self._admit(query, Inbound(kind, name, query, key, handler, max_reply_bytes=max_reply_bytes))

        self._stack.enter_context(self.session.declare_queryable(key, on_query))

    def _on_station_command(self, query: zenoh.Query) -> None:
        key = str(query.key_expr)
        parsed = keys.parse_station_command(key)
        if parsed is None:  # a wildcard (e.g. cmd/**): the old queryables answer it, one reply each
            self.admission.note_unanswered()
            query.drop()
            return
        station, name = parsed
        self._admit(query, Inbound("cmd", name, query, key, station=station))

    def _admit(self, query: zenoh.Query, item: Inbound) -> None:
        """Runs on a Zenoh thread: size check, then queue or refuse at once (one reply either way)."""
        p = query.payload
        size = 0 if p is None else len(p)
        if size > self.limits.max_request_bytes:
            self.admission.refused_too_big()
            self._refuse(
                query,
                item.key,
                refusal(
                    f"request of {size} bytes is over the vehicle's {self.limits.max_request_bytes}-byte "
                    "limit (info.requests.max_request_bytes); refused unread"
                ),
            )
            return
        item.payload = None if p is None else p.to_bytes()
        source = item.station
        if source is None and item.kind == "cmd" and not self.logins:
            source = claimed_station(item.payload)  # no log-ins: the payload's word is all there is
        refused = self.admission.admit(item, source, item.name if item.kind == "cmd" else "")
        if refused is not None:
            self._refuse(query, item.key, self._refusals[refused])

    def _refuse(self, query: zenoh.Query, key: str, data: bytes) -> None:
        try:
            with query:
                query.reply(key, data, encoding=JSON, congestion_control=zenoh.CongestionControl.DROP)
        except zenoh.ZError:
            self.admission.note_unanswered()

    def add_queryable(self, key: str, handler: Handler, max_reply_bytes: int | None = None) -> None:
        """One more queryable (the ``--fake`` wiring's ``sim/inject``, ``experiment/report``): its queries
        wait in the admission queues like the others, and the service's command thread answers each with
        ``handler``. Its replies are capped at ``max_reply_bytes`` (default ``limits.max_reply_bytes``): a
        record the vehicle bounds by construction, such as the experiment report, may be given more."""
        self._queryable(key, "extra", key, handler, max_reply_bytes)

    def _on_station_token(self, sample: zenoh.Sample) -> None:
        # Zenoh thread: enqueue only.
        self._station_events.put(
            (str(sample.key_expr).rsplit("/", 1)[-1][:64], sample.kind == zenoh.SampleKind.PUT)
        )

    def stations(self) -> tuple[list[str], int]:
        """(the first ``max_listed_stations`` ids, sorted, of the stations whose liveliness token
        bauv/<vehicle>/stations/<id> is present; how many there are). Memory is bounded too: past
        ``MAX_TRACKED_STATIONS`` ids, tokens are only counted."""
        while True:
            try:
                station, present = self._station_events.get_nowait()
            except queue.Empty:
                break
            if present:
                if station in self._stations:
                    continue
                if len(self._stations) < MAX_TRACKED_STATIONS:
                    self._stations.add(station)
                else:
                    self._untracked_stations += 1
            elif station in self._stations:
                self._stations.discard(station)
            else:
                self._untracked_stations = max(0, self._untracked_stations - 1)
        listed = sorted(self._stations)[: self.limits.max_listed_stations]
        return listed, len(self._stations) + self._untracked_stations

    # -- service-thread side ---------------------------------------------------------------------
    def reply(self, item: Inbound, body: Any, *, limit: int | None = None) -> None:
        """Exactly one reply (capped at the item's ``max_reply_bytes`` or ``limits.max_reply_bytes``, but
        ``info``, which the vehicle builds once); leaving ``with query`` finalises the query for the
        querier. A reply with its own ``limit`` (a recording's chunk) is capped at that and goes at the
        lowest data priority, after telemetry and every other reply."""
        data = body if isinstance(body, bytes) else encode(body)
        if item.kind != "info":
            data = capped(data, limit or item.max_reply_bytes or self.limits.max_reply_bytes)
        priority = zenoh.Priority.DATA_LOW if limit is not None else None
        with item.query as query:
            query.reply(item.key, data, encoding=JSON, priority=priority)

    def publish(self, stream: str, record: Stamped) -> None:
        """Publish one telemetry, status, event or report record (encoded once; the recorder, if any,
        gets the same bytes with the record's ``t``). Each sample carries the publisher's id (its
        session's zid) as its source: a station takes samples from the vehicle's session only
        (keys.session_token). One SourceInfo per publisher, built once; the put costs the same with it
        (bench figures in docs/links.md). No lock: a Zenoh publisher is safe to use from several threads
        at once (zenoh-python's put borrows it shared and releases the interpreter lock; the Rust
        publisher is Sync)."""
        data = encode(record)
        put, source_info = self._puts[stream]
        put(data, source_info=source_info)
        on_publish = self._on_publish
        if on_publish is not None:
            on_publish(stream, data, record.t or 0.0)

    def publish_camera(self, jpeg: bytes, header: dict[str, Any]) -> None:
        """One nose-camera frame on ``camera/jpeg``: the JPEG as the payload, ``header``
        (protocol.payloads.CameraFrameHeader) as JSON in the attachment. Lowest data priority and
        congestion control DROP: a slow link loses frames, never telemetry or replies."""
        with self._camera_lock:
            pub = self.publishers.get(keys.CAMERA_JPEG_KEY)
            if pub is None:
                pub = self.publishers[keys.CAMERA_JPEG_KEY] = self._stack.enter_context(
                    self.session.declare_publisher(
                        keys.camera_jpeg(self.vehicle),
                        encoding=zenoh.Encoding.IMAGE_JPEG,
                        congestion_control=zenoh.CongestionControl.DROP,
                        priority=zenoh.Priority.DATA_LOW,
                    )
                )
            pub.put(jpeg, attachment=encode(header))

    def close(self) -> None:
        """Undeclare everything and close the session (before interpreter exit: avoids exit hangs)."""
        for item in self.admission.drain():  # one refusal each, so nobody waits for a timeout
            try:
                self.reply(item, {"ok": False, "error": "the vehicle service is shutting down"})
            except Exception:  # noqa: BLE001 - a query the session already finalised
                pass
        self._stack.close()
