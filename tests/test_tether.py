"""Serial tether: frames, rate allocation, and both bridge ends over real pseudo-terminals."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from typing import Any

import pytest
import serial
import zenoh

from protocol import keys
from protocol.codec import encode
from protocol.tether_frame import (
    ACK,
    HELLO,
    MAX_BODY_BYTES,
    PUBLISH,
    QUERY,
    RELIABLE,
    REPLY,
    Frame,
    FrameDecoder,
    FrameError,
    cobs_decode,
    cobs_encode,
    crc32,
    decode_frame,
    encode_frame,
)
from tests import contract_samples as cs
from tests.tether_line import FakeVehicle, PtyLine
from tests.zenoh_helpers import (
    Collector,
    connecting_peer,
    free_port,
    listening_peer,
    loopback_endpoint,
    loopback_pair,
    query_one,
    reply_json,
    wait_for,
)
from tether.main import QUERY_TIMEOUT_S, StationEnd, VehicleEnd
from tether.scheduler import StatusGate, TxScheduler, allocate_rates

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
VEHICLE = "teth1"
LINE_BYTES_S = 11520.0  # 115200 baud, 8N1: 10 bits per byte


# --- frames ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "raw, stuffed",
    [  # the worked examples of COBS (Cheshire & Baker; Wikipedia)
        (b"\x00", b"\x01\x01"),
        (b"\x00\x00", b"\x01\x01\x01"),
        (b"\x00\x11\x00", b"\x01\x02\x11\x01"),
        (b"\x11\x22\x00\x33", b"\x03\x11\x22\x02\x33"),
        (b"\x11\x22\x33\x44", b"\x05\x11\x22\x33\x44"),
        (b"\x11\x00\x00\x00", b"\x02\x11\x01\x01\x01"),
        (bytes(range(1, 255)), b"\xff" + bytes(range(1, 255))),
        (bytes(range(0, 255)), b"\x01\xff" + bytes(range(1, 255))),
        (bytes(range(1, 256)), b"\xff" + bytes(range(1, 255)) + b"\x02\xff"),
        (bytes(range(2, 256)) + b"\x00", b"\xff" + bytes(range(2, 256)) + b"\x01\x01"),
        (bytes(range(3, 256)) + b"\x00\x01", b"\xfe" + bytes(range(3, 256)) + b"\x02\x01"),
    ],
)
def test_cobs_matches_the_reference_examples(raw, stuffed):
    assert cobs_encode(raw) == stuffed
    assert cobs_decode(stuffed) == raw


def test_crc_is_crc32_iso_hdlc():
    assert crc32(b"123456789") == 0xCBF43926  # the CRC catalogue's check value


def test_frames_round_trip_and_damage_is_rejected():
    frames = [
        Frame(HELLO, payload=b'{"vehicle":"x"}'),
        Frame(PUBLISH, key="telemetry/imu", payload=b"\x00{}"),
        Frame(QUERY, key="cmd/mode", qid=0xDEADBEEF, payload=b'{"mode":"idle"}'),
        Frame(REPLY, qid=7),
        Frame(RELIABLE, key="events", qid=1, payload=b'{"name":"leak"}'),
        Frame(ACK, qid=2**32 - 1),
    ]
    for f in frames:
        wire = encode_frame(f)
        assert wire.endswith(b"\x00") and b"\x00" not in wire[:-1]
        assert decode_frame(wire[:-1]) == f
    damaged = bytearray(encode_frame(frames[2]))
    damaged[5] ^= 0x04
    with pytest.raises(FrameError, match="CRC|COBS"):
        decode_frame(bytes(damaged[:-1]))
    with pytest.raises(FrameError, match="key"):
        encode_frame(Frame(PUBLISH, key="", payload=b""))
    with pytest.raises(FrameError, match="exceeds"):
        encode_frame(Frame(PUBLISH, key="k", payload=b"x" * (MAX_BODY_BYTES + 1)))


def test_decoder_resynchronises_after_garbage_and_split_reads():
    good = [Frame(PUBLISH, key="status", payload=json.dumps({"seq": i}).encode()) for i in range(3)]
    wire = encode_frame(good[0]) + b"\x13\x37garbage\xff\xfe" + b"\x00" + encode_frame(good[1])
    wire += os.urandom(10_000).replace(b"\x00", b"\x01") + b"\x00" + encode_frame(good[2])
    dec = FrameDecoder()
    out: list[Frame] = []
    for i in range(0, len(wire), 7):  # arbitrary read boundaries
        out += dec.feed(wire[i : i + 7])
    assert out == good
    assert dec.frames_bad == 2 and dec.bytes_discarded >= 10_000


# --- rate allocation and priorities ----------------------------------------------------------------------


def test_max_min_fair_share_of_the_line():
    # bytes per frame as measured for the contract's streams; budget 90 % of 11520 B/s minus 600 B/s urgent
    demand = {
        "imu": (50.0, 330.0),
        "actuators": (50.0, 320.0),
        "fin": (25.0, 190.0),
        "power": (5.0, 150.0),
        "environment": (0.5, 150.0),
    }
    rates = allocate_rates(demand, 0.9 * LINE_BYTES_S - 600.0)
    assert rates["environment"] == pytest.approx(0.5) and rates["power"] == pytest.approx(5.0)
    # 9768 - 75 - 750 = 8943 B/s left; fin wants 4750 > 8943/3 = 2981, so all three get 2981 B/s
    assert rates["fin"] * 190 == pytest.approx(2981.0, rel=1e-3)
    assert rates["imu"] == pytest.approx(2981.0 / 330, rel=1e-3)
    assert rates["actuators"] == pytest.approx(2981.0 / 320, rel=1e-3)
    assert sum(rates[n] * demand[n][1] for n in demand) == pytest.approx(9768.0, rel=1e-6)  # all of it
    assert allocate_rates({"a": (10.0, 100.0)}, 1e6) == {"a": 10.0}  # room to spare: full rate


def test_scheduler_sends_urgent_first_and_only_the_newest_sample():
    s = TxScheduler(LINE_BYTES_S)
    for i in range(3):
        s.offer("telemetry/imu", b"imu%d" % i)
    s.push_urgent(b"status")
    assert s.next_frame(0.0) == b"status"
    assert s.next_frame(0.0) == b"imu2"  # latest wins; older samples are superseded, not queued
    assert s.next_frame(0.0) is None


def test_status_gate_passes_two_hertz_and_every_change_at_once():
    gate = StatusGate(0.4)

    def status(i: int, **fields: Any) -> bytes:
        calm = {"mode": "gait", "armed": True, "failsafe": None, "alarms": [], "pilot": "s1"}
        return encode(cs.status(0.25 * i, i, **{**calm, "cpu_pct": 20.0 + i, **fields}))

    # bauv-onboard's 4 Hz: every other one crosses, whatever else (loops, cpu_pct) changed
    passed = [gate.admit(0.25 * i, status(i)) for i in range(8)]
    assert passed == [True, False, True, False, True, False, True, False]
    leak = {"alarms": ["leak"], "failsafe": "leak: humidity 90 %"}
    assert gate.admit(1.80, status(8, **leak))  # 0.3 s after the last one, but the alarms changed
    assert not gate.admit(1.85, status(9, **leak))
    assert gate.admit(1.90, b"not json")  # unreadable: not ours to judge, it crosses
    assert gate.admit(1.95, b'{"mode": "gait"}')  # not a status either: it crosses, the station says why
    assert (gate.passed, gate.held) == (7, 5)


# --- end to end over pseudo-terminals --------------------------------------------------------------------


class Rig:
    """vehicle Zenoh <-> VehicleEnd <-> pty line <-> StationEnd <-> station Zenoh, all on loopback."""

    def __init__(self, drop_rate: float = 0.0, corrupt_rate: float = 0.0) -> None:
        self.line = PtyLine(115200, drop_rate=drop_rate, corrupt_rate=corrupt_rate)
        self.vehicle_net, self.vehicle_side = loopback_pair()
        self.station_side, self.station = loopback_pair()
        self.got = Collector()
        self.sub = self.station.declare_subscriber(f"bauv/{VEHICLE}/**", self.got)
        self.port_a = serial.Serial(self.line.a, 115200, timeout=0.05)
        self.port_b = serial.Serial(self.line.b, 115200, timeout=0.05)
        self.logs: list[str] = []
        self.fake = FakeVehicle(self.vehicle_net, VEHICLE)
        self.v_end = VehicleEnd(self.vehicle_side, self.port_a, VEHICLE)
        self.s_end = StationEnd(self.station_side, self.port_b, VEHICLE, log=self.logs.append)
        self.v_end.start()
        self.s_end.start()

    def command(self, tag: str, timeout_s: float = 5.0) -> tuple[dict, float]:
        start = time.monotonic()
        payload = json.dumps({"station": "s1", "mode": "idle", "armed": False, "tag": tag}).encode()
        replies = list(self.station.get(f"bauv/{VEHICLE}/cmd/mode", payload=payload, timeout=timeout_s))
        latency = time.monotonic() - start
        assert len(replies) == 1 and (ok := replies[0].ok) is not None, replies
        return json.loads(ok.payload.to_bytes()), latency

    def close(self) -> None:
        self.fake.close()
        self.v_end.close()
        self.s_end.close()
        self.sub.undeclare()
        for s in (self.station, self.station_side, self.vehicle_side, self.vehicle_net):
            s.close()
        self.port_a.close()
        self.port_b.close()
        self.line.close()


def rate_hz(samples: list[tuple[float, bytes]], since_s: float) -> float:
    times = [t for t, _ in samples if t >= since_s]
    return (len(times) - 1) / (times[-1] - times[0]) if len(times) > 2 else 0.0


def test_clean_line_downsamples_to_fit_and_keeps_commands_fast():
    rig = Rig()
    try:
        wait_for(lambda: rig.s_end.link_up, 10.0, "HELLO over the line")
        alive = lambda: [  # noqa: E731
            str(r.ok.key_expr)
            for r in rig.station.liveliness().get(f"bauv/{VEHICLE}/alive", timeout=1.0)
            if r.ok is not None
        ]
        wait_for(lambda: alive() == [f"bauv/{VEHICLE}/alive"], 5.0, "the alive token at the station")
        wait_for(lambda: len(rig.got.get(f"bauv/{VEHICLE}/tether/status")) >= 3, 10.0, "rates settled")
        settled_s = time.monotonic()
        sent_before = rig.line.stats[0].bytes_out
        latencies = []
        for i in range(8):
            reply, latency = rig.command(f"c{i}")
            assert reply == {"ok": True, "tag": f"c{i}", "vehicle": VEHICLE}
            latencies.append(latency)
        wait_for(lambda: time.monotonic() - settled_s > 2.0, 5.0, "2 s of traffic")
        elapsed_s = time.monotonic() - settled_s
        line_use = (rig.line.stats[0].bytes_out - sent_before) / elapsed_s
        assert (
            line_use <= LINE_BYTES_S * 1.02
        )  # it fits the line (the pump enforces it; this checks we fill it)
        assert line_use > 0.6 * LINE_BYTES_S  # ... and uses most of it
        assert max(latencies) < 0.5, latencies  # ~40 ms typical (bench/tether.py); slack for a loaded CI box
        assert rig.fake.executed == {f"c{i}": 1 for i in range(8)}
        status = json.loads(rig.got.get(f"bauv/{VEHICLE}/tether/status")[-1][1])
        streams = status["vehicle_side"]["streams"]
        assert streams["telemetry/imu"]["allowed_hz"] < 20 and streams["telemetry/power"]["allowed_hz"] > 4.5
        # status is urgent: every one gets through, in order, at its 2 Hz
        seqs = [json.loads(p)["seq"] for _, p in rig.got.get(f"bauv/{VEHICLE}/status")]
        assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
        assert 1.7 < rate_hz(rig.got.get(f"bauv/{VEHICLE}/status"), settled_s - 2) < 2.3
        assert 4.0 < rate_hz(rig.got.get(f"bauv/{VEHICLE}/telemetry/power"), settled_s) < 5.5
        imu_hz = rate_hz(rig.got.get(f"bauv/{VEHICLE}/telemetry/imu"), settled_s)
        assert 4.0 < imu_hz < 20.0
        assert imu_hz == pytest.approx(streams["telemetry/imu"]["allowed_hz"], rel=0.35)
        info = reply_json(list(rig.station.get(f"bauv/{VEHICLE}/info", timeout=5.0))[0])
        assert info["vehicle"] == VEHICLE
    finally:
        rig.close()


def test_camera_frames_never_cross_the_line_and_commands_keep_their_share():
    """The vehicle publishes 640x480-sized JPEG frames (30 kB, 10 Hz: 26 times the line) on camera/jpeg:
    none reaches the station and a command still answers within the clean line's bound."""
    rig = Rig()
    pub = rig.vehicle_net.declare_publisher(f"bauv/{VEHICLE}/camera/jpeg")
    try:
        wait_for(lambda: rig.s_end.link_up, 10.0, "HELLO over the line")
        frame = b"\xff\xd8" + os.urandom(30_000)
        latencies = []
        for i in range(10):
            pub.put(frame, attachment=json.dumps({"t": i * 0.1, "seq": i, "width": 640, "height": 480}))
            reply, latency = rig.command(f"k{i}")
            assert reply["ok"] is True
            latencies.append(latency)
        wait_for(lambda: rig.v_end.camera_frames_dropped == 10, 5.0, "every frame seen and dropped")
        assert rig.got.get(f"bauv/{VEHICLE}/camera/jpeg") == []
        assert max(latencies) < 0.5, latencies
        assert rig.fake.executed == {f"k{i}": 1 for i in range(10)}
    finally:
        pub.undeclare()
        rig.close()


def newest_full_report(rig: Rig) -> dict:
    """The newest tether/status with its counters: a lossy line that loses a few HELLOs in a row also
    publishes {"link_up": false} in between."""
    reports = [json.loads(p) for _, p in rig.got.get(f"bauv/{VEHICLE}/tether/status")]
    return [r for r in reports if "station_side" in r][-1]


def test_lossy_line_still_delivers_each_command_once_and_never_a_corrupt_message():
    rig = Rig(drop_rate=0.0007, corrupt_rate=0.0007)
    try:
        wait_for(lambda: rig.s_end.link_up, 15.0, "HELLO over a lossy line")
        for i in range(12):
            reply, _ = rig.command(f"L{i}")
            assert reply["ok"] is True and reply["tag"] == f"L{i}"
        assert rig.fake.executed == {f"L{i}": 1 for i in range(12)}  # retried frames are not re-executed
        for i in range(15):
            rig.fake.publish_event(i)
        events = lambda: [json.loads(p)["seq"] for _, p in rig.got.get(f"bauv/{VEHICLE}/events")]  # noqa: E731
        wait_for(lambda: len(set(events())) == 15, 15.0, "every event despite the losses")
        assert sorted(events()) == list(range(15))  # each exactly once (acknowledged, resent, deduplicated)
        rig.line.inject_garbage(True, os.urandom(3000))
        count = len(rig.got.get(f"bauv/{VEHICLE}/status"))
        wait_for(
            lambda: len(rig.got.get(f"bauv/{VEHICLE}/status")) >= count + 2, 10.0, "status after garbage"
        )
        for key in (
            f"bauv/{VEHICLE}/status",
            f"bauv/{VEHICLE}/telemetry/imu",
            f"bauv/{VEHICLE}/telemetry/power",
        ):
            for _, payload in rig.got.get(key):
                json.loads(payload)  # every frame that got through is intact: the CRC caught the damage
        assert rig.line.stats[0].dropped > 0 and rig.line.stats[0].corrupted > 0
        last = newest_full_report(rig)
        assert last["station_side"]["rx_frames_bad"] > 0
        # garbage toward the vehicle end too: the next command still arrives, and is applied once
        bad_before = last["uplink_frames_bad"]
        rig.line.inject_garbage(False, os.urandom(3000))
        reply, _ = rig.command("after-garbage")
        assert reply["ok"] is True and rig.fake.executed["after-garbage"] == 1

        def uplink_bad() -> int:
            return newest_full_report(rig)["uplink_frames_bad"]

        wait_for(lambda: uplink_bad() > bad_before, 5.0, "the vehicle end counting the garbage it dropped")
    finally:
        rig.close()


def test_station_side_times_out_cleanly_when_the_vehicle_is_silent():
    line = PtyLine(115200)
    station_side, station = loopback_pair()
    ser = serial.Serial(line.b, 115200, timeout=0.05)
    end = StationEnd(station_side, ser, VEHICLE)
    end.start()
    try:
        # the peer is listed as soon as the transport opens, its queryable a little later: a query sent in
        # between gets no reply at all, so ask again until the station end answers
        replies: list[zenoh.Reply] = []

        def answered() -> bool:
            replies[:] = station.get(f"bauv/{VEHICLE}/cmd/stop", payload=b'{"station":"s1"}', timeout=6.0)
            return bool(replies)

        wait_for(answered, 20.0, "the station end's answer")
        reply = reply_json(replies[0])
        assert reply["ok"] is False and "no reply from the vehicle" in reply["error"]
        assert not end.link_up
    finally:
        end.close()


def test_the_station_waits_for_the_tethers_own_no_reply_answer():
    """The station's command timeout outlasts the tether's 2.5 s of resends, so the operator reads the
    tether's answer (the line is silent) rather than a bare timeout while the command may still land."""
    from station.link import COMMAND_TIMEOUT_S, VehicleLink

    assert COMMAND_TIMEOUT_S > QUERY_TIMEOUT_S
    line = PtyLine(115200)
    station_side, station = loopback_pair()
    ser = serial.Serial(line.b, 115200, timeout=0.05)
    end = StationEnd(station_side, ser, VEHICLE)
    end.start()
    link = VehicleLink(station, VEHICLE, "s1")
    try:
        wait_for(lambda: list(station.info.peers_zid()), 10.0, "station end reachable")
        reply = link.command("mode", {"station": "s1", "mode": "pose"})
        assert reply == {
            "ok": False,
            "error": f"tether: no reply from the vehicle within {QUERY_TIMEOUT_S} s",
        }
    finally:
        end.close()
        station.close()
        station_side.close()
        ser.close()
        line.close()


@pytest.mark.parametrize(
    "args, reason",
    [
        (["--side", "vehicle", "--port", "/dev/nonexistent-tty"], "cannot open /dev/nonexistent-tty"),
        (["--side", "station", "--port", "/dev/null", "--baud", "10"], "--baud"),
        (["--side", "station", "--port", "/dev/null", "--vehicle", "a b"], "vehicle id"),
        (["--port", "/dev/null"], "--side"),
    ],
)
def test_cli_mistakes_exit_2_with_one_line(args, reason):
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "tether.main",
            *args,
            "--no-multicast",
            "--listen",
            f"tcp/127.0.0.1:{free_port()}",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert res.returncode == 2
    assert reason in res.stderr and len(res.stderr.strip().splitlines()) == 1


def test_both_ends_as_processes_carry_telemetry_and_commands():
    line = PtyLine(115200)
    p_vehicle, p_station = free_port(), free_port()
    vehicle_net = listening_peer(loopback_endpoint(p_vehicle))
    fake = FakeVehicle(vehicle_net, VEHICLE)
    common = ["--vehicle", VEHICLE, "--no-multicast"]
    procs = [
        subprocess.Popen(
            [
                sys.executable,
                "-m",
                "tether.main",
                "--side",
                "vehicle",
                "--port",
                line.a,
                "--connect",
                f"tcp/127.0.0.1:{p_vehicle}",
                *common,
            ],
            cwd=ROOT,
            stderr=subprocess.PIPE,
            text=True,
        ),
        subprocess.Popen(
            [
                sys.executable,
                "-m",
                "tether.main",
                "--side",
                "station",
                "--port",
                line.b,
                "--listen",
                f"tcp/127.0.0.1:{p_station}",
                *common,
            ],
            cwd=ROOT,
            stderr=subprocess.PIPE,
            text=True,
        ),
    ]
    station = None
    try:

        def connect():
            nonlocal station
            try:
                station = connecting_peer(loopback_endpoint(p_station), mode="client")
            except zenoh.ZError:
                return False
            return True

        wait_for(connect, 20.0, "the station end listening")
        assert station is not None
        got = Collector()
        sub = station.declare_subscriber(f"bauv/{VEHICLE}/**", got)
        wait_for(lambda: got.get(f"bauv/{VEHICLE}/telemetry/imu"), 20.0, "telemetry through both processes")
        wait_for(
            lambda: list(station.liveliness().get(f"bauv/{VEHICLE}/alive", timeout=1.0)),
            10.0,
            "the alive token once a HELLO has crossed",
        )
        payload = json.dumps({"station": "s1", "tag": "proc"}).encode()
        [reply] = list(station.get(f"bauv/{VEHICLE}/cmd/stop", payload=payload, timeout=5.0))
        assert reply_json(reply)["tag"] == "proc"
        assert fake.executed == {"proc": 1}
        sub.undeclare()
    finally:
        if station is not None:
            station.close()
        for p in procs:
            p.terminate()
        codes = [p.wait(10) for p in procs]
        fake.close()
        vehicle_net.close()
        line.close()
    assert codes == [0, 0]
    assert procs[1].stderr is not None and "link up: vehicle teth1" in procs[1].stderr.read()


def test_the_station_drives_a_real_vehicle_over_the_tether_unchanged():
    """bauv-onboard --fake <-> vehicle end <-> 115200-baud pty line <-> station end <-> the station's own
    Dashboard: it becomes pilot, shows fresh (downsampled) numbers, and gets replies and reasons."""
    import viser

    from station import model
    from station.dashboard import Dashboard
    from tests.conftest import start_vehicle

    vp = start_vehicle(vehicle=VEHICLE)
    line = PtyLine(115200)
    vehicle_side = connecting_peer(vp.endpoint)
    station_side, station = loopback_pair()
    ports = [serial.Serial(p, 115200, timeout=0.05) for p in (line.a, line.b)]
    v_end, s_end = VehicleEnd(vehicle_side, ports[0], VEHICLE), StationEnd(station_side, ports[1], VEHICLE)
    v_end.start()
    s_end.start()
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    dash = None
    try:
        dash = Dashboard(server, station, VEHICLE, "st-tether")
        wait_for(lambda: dash.link.view().pilot and dash.link.info is not None, 20.0, "pilot over the tether")
        info = dash.link.info
        assert info is not None and info.vehicle == VEHICLE and info.fake is True
        wait_for(
            lambda: (
                "| Limb strokes | stale" not in dash.numbers_md.content and " mm |" in dash.numbers_md.content
            ),
            10.0,
            "fresh limb strokes",
        )
        dash._send_now(model.mode_request("st-tether", "manual", True))
        assert dash.last_md.content == "Last command: **mode: accepted**", dash.last_md.content
        dash._send_gait()  # manual mode: the vehicle says why not
        assert dash.last_md.content.startswith("Last command: **gait rejected: "), dash.last_md.content
        dash._send_now(model.stop_request("st-tether"))
        assert dash.last_md.content == "Last command: **stop: accepted**"
        # downsampled to fit the line: the status held to 2 Hz (StatusGate), the five telemetry streams share
        # what it leaves of the 11.5 kB/s line, max-min fair in bytes (about 1.1 kB/s each since status and
        # the fin's record grew): the vehicle's 60 Hz IMU (229 B) is allowed ~4.8 Hz
        # (the shares settle over the first seconds; a loaded machine slows that: a generous deadline)
        wait_for(lambda: dash.link.store.rate_hz("imu") > 3.0, 20.0, "the IMU at more than 3 Hz")
        assert v_end.status_gate.held > 0 and dash.link.store.count("status") > 0
        # the checklist's results and the experiment report are queries the station makes: they cross too
        checklist = query_one(station, keys.checklist(VEHICLE), timeout_s=QUERY_TIMEOUT_S + 2.0)
        assert checklist["ok"] is True and "items" in checklist, checklist
        report = query_one(station, keys.experiment_report(VEHICLE), timeout_s=QUERY_TIMEOUT_S + 2.0)
        assert report == {"ok": False, "error": "no experiment has run since the vehicle started"}
    finally:
        if dash is not None:
            dash.close()
        server.stop()
        v_end.close()
        s_end.close()
        for p in ports:
            p.close()
        station.close()
        station_side.close()
        vehicle_side.close()
        line.close()
        vp.stop()
