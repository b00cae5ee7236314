"""``bauv-onboard --fake`` as a real process, driven by a plain Zenoh client on loopback.

One vehicle is shared by these tests (session fixture ``onboard``); every test leaves it idle,
disarmed and without latched alarms. Rates and required fields are docs/protocol.md.
"""

from __future__ import annotations

import json
import math
import time
from importlib.machinery import EXTENSION_SUFFIXES
from typing import Any

import pytest

from protocol.codec import convert, to_data
from protocol.info import Info
from tests.conftest import Client, Heartbeats, near, wait_until

pytestmark = pytest.mark.integration

CONTRACT_MIN_HZ = {
    "telemetry/imu": 50.0,
    "telemetry/actuators": 50.0,
    "telemetry/fin": 25.0,
    "telemetry/power": 5.0,
    "status": 2.0,
}
NEUTRAL_M = (0.024354, 0.025230, 0.025230)  # Table 2 literal, 155 mm offsets (mechanism.geometry docstring)


def is_num(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def vec_of(x: Any, n: int) -> bool:
    return isinstance(x, list) and len(x) == n and all(is_num(v) for v in x)


def settle_idle(client: Client) -> None:
    """Leave the shared vehicle as found: stopped, disarmed, no latched alarms, no pilot."""
    client.command("stop")
    status = client.subscribe("status")
    wait_until(lambda: (s := status.latest()) is not None and not s["armed"], 6.0, "disarmed")
    client.command("heartbeat")  # still the pilot (tests that hand control over give it back)
    for name in status.current()["alarms"]:
        client.command("clear", {"alarm": name})
    assert client.command("heartbeat", {"release": True})["pilot"] is False


@pytest.fixture
def pilot(client: Client) -> Any:
    with Heartbeats(client) as hb:
        assert hb.replies[0]["ok"] and hb.replies[0]["pilot"], hb.replies[0]
        yield hb
    settle_idle(client)


def test_every_stream_arrives_at_its_rate_with_the_required_fields(client: Client) -> None:
    streams = {k: client.subscribe(k) for k in [*CONTRACT_MIN_HZ, "telemetry/environment"]}
    env = streams["telemetry/environment"]
    env.wait_for(lambda b: is_num(b["humidity_pct"]) and is_num(b["ph"]), 5.0, "humidity and pH read")
    for s in streams.values():
        s.clear()
    t0 = time.monotonic()
    wait_until(
        lambda: time.monotonic() - t0 >= 2.0 and len(streams["status"].bodies()) >= 5, 4.0, "status x5"
    )
    advertised = client.query(client.key("info"))["streams"]
    for key, min_hz in CONTRACT_MIN_HZ.items():
        samples = streams[key].bodies()
        span = samples[-1]["t"] - samples[0]["t"]
        rate = (len(samples) - 1) / span  # as received
        sent = (samples[-1]["seq"] - samples[0]["seq"]) / span
        assert rate >= min_hz, f"{key}: {rate:.1f} Hz received ({sent:.1f} Hz sent) < {min_hz} Hz"
        # info says what is really published (fin: every 2nd 60 Hz tick = 30 Hz, not a nominal figure)
        assert sent == pytest.approx(advertised[key], rel=0.2), (
            f"{key}: {sent:.1f} Hz sent, info says {advertised[key]}"
        )
        seqs = [b["seq"] for b in samples]
        # +1 per message at the vehicle; telemetry is sent with congestion control DROP (the vehicle
        # never blocks on the network), so the receiver may see a rare gap, never a repeat or reorder.
        assert all(b > a for a, b in zip(seqs, seqs[1:])), f"{key}: seq not increasing"
        delivered = len(seqs) / (seqs[-1] - seqs[0] + 1)
        assert delivered >= 0.95, f"{key}: {delivered:.1%} of messages delivered"
        assert all(b2["t"] >= b1["t"] for b1, b2 in zip(samples, samples[1:])), f"{key}: t went back"
    # a sample with every value read (under heavy load a single read may fail and be null, by design)
    imu = streams["telemetry/imu"].wait_for(lambda b: vec_of(b["quaternion_wxyz"], 4), 1.0)
    assert vec_of(imu["quaternion_wxyz"], 4) and vec_of(imu["gyro_rad_s"], 3) and vec_of(imu["accel_m_s2"], 3)
    assert abs(math.hypot(*imu["quaternion_wxyz"]) - 1.0) < 0.01
    assert 9.0 < math.hypot(*imu["accel_m_s2"]) < 10.6  # gravity, the vehicle barely moving
    assert set(imu["calibration"]) == {"sys", "gyro", "accel", "mag"}
    assert all(v in (0, 1, 2, 3) for v in imu["calibration"].values())
    act = streams["telemetry/actuators"].wait_for(lambda b: vec_of(b["position_m"], 3), 1.0)
    assert vec_of(act["position_m"], 3) and len(act["setpoint_m"]) == 3 and vec_of(act["drive"], 3)
    assert vec_of(act["pectoral_rad"], 2)
    assert all(abs(p - n) < 0.002 for p, n in zip(act["position_m"], NEUTRAL_M)), act["position_m"]
    fin = streams["telemetry/fin"].wait_for(lambda b: vec_of(b["measured_rpy_rad"], 3), 1.0)
    assert vec_of(fin["measured_rpy_rad"], 3) and len(fin["commanded_rpy_rad"]) == 3
    assert all(abs(a) < 0.2 for a in fin["measured_rpy_rad"][:2])
    power = streams["telemetry/power"].wait_for(lambda b: is_num(b["current_a"]), 1.0)
    assert is_num(power["current_a"]) and is_num(power["consumed_mah"]) and is_num(power["remaining_pct"])
    assert 0.25 < power["current_a"] < 0.45  # idle draw, drives off (the simulated Pi + sensors: 0.35 A)
    assert "remaining_s" in power
    e = env.wait_for(lambda b: is_num(b["humidity_pct"]) and is_num(b["ph"]), 1.0)
    assert 0 <= e["humidity_pct"] <= 100 and is_num(e["temperature_c"])
    assert 6.5 < e["ph"] < 7.5 and is_num(e["turbidity_ntu"])  # the simulated water: pH 7
    st = streams["status"].current()
    assert st["mode"] == "idle" and st["armed"] is False and st["failsafe"] is None
    assert isinstance(st["alarms"], list) and "pilot" in st
    assert st["sensors"] and all(v in ("ok", "stale", "fault", "absent") for v in st["sensors"].values())
    assert st["sensors"]["bno055"] == "ok" and st["sensors"]["ads1115_1"] == "ok"
    assert st["loops"]["control"]["achieved_hz"] > 48  # 60 Hz (docs/performance.md, Default rates)
    # the scheduler's own measurements, per task, at the rates of docs/protocol.md
    targets = {"control": 60.0, "imu": 60.0, "power": 10.0, "status": 4.0, "water": 1.0, "am2320": 1 / 2.05}
    for name, hz in targets.items():
        loop = st["loops"][name]
        assert loop["target_hz"] == pytest.approx(hz, rel=1e-3), (name, loop)
        assert set(loop) >= {
            "achieved_hz",
            "jitter_p50_ms",
            "jitter_p99_ms",
            "duration_p99_ms",
            "overruns",
            "errors",
        }
        assert loop["errors"] == 0 and 0 <= loop["jitter_p50_ms"] <= loop["jitter_p99_ms"], (name, loop)
    assert st["loops"]["imu"]["achieved_hz"] > 48 and st["loops"]["power"]["achieved_hz"] > 8
    assert is_num(st["cpu_pct"]) and 0 < st["cpu_pct"] < 200
    env_seen = [b for b in env.bodies()]
    assert len(env_seen) >= 2, env_seen  # 1 Hz plus once per AM2320 read (every 2.05 s)


def test_info_describes_the_vehicle(client: Client) -> None:
    info = client.query(client.key("info"))
    assert info["vehicle"] == "bauv1" and info["fake"] is True and info["version"]
    assert info["geometry"]["sphere_centre_m"] == pytest.approx([0, 0, 0.178])
    assert info["streams"]["telemetry/imu"] >= 50 and "cmd/stop" in info["commands"]
    assert info["limits"]["neutral_strokes_m"] == pytest.approx(NEUTRAL_M, abs=1e-5)
    assert info["limits"]["stroke_min_m"] == pytest.approx(0.002) and info["limits"][
        "stroke_max_m"
    ] == pytest.approx(0.048)
    assert info["streams"]["telemetry/fin"] == pytest.approx(60 / 2, abs=0.01)  # every 2nd control tick
    assert info["streams"]["telemetry/actuators"] == 60.0 and info["streams"]["status"] == 4.0
    gait = info["limits"]["gait"]
    assert set(gait) >= {"frequency_hz", "amplitude_rad", "bias_rad", "plane_rad"}
    # the station's sliders take these (station.model.limits_from_info), not its built-in defaults
    from station.model import limits_from_info

    lim = limits_from_info(convert(info, Info))  # the station reads it as the contract's Info
    assert lim.from_vehicle and lim.stroke_m == pytest.approx((0.002, 0.048))
    assert lim.amplitude_rad == tuple(gait["amplitude_rad"]) and lim.frequency_hz == tuple(
        gait["frequency_hz"]
    )
    assert lim.bias_rad == tuple(gait["bias_rad"]) and lim.plane_rad == tuple(gait["plane_rad"])
    # the modules it runs compiled, as loaded (the same install as this process's: CI's is pure Python)
    import mechanism.estimator

    compiled = str(mechanism.estimator.__file__).endswith(tuple(EXTENSION_SUFFIXES))
    assert isinstance(info["compiled"], list) and ("mechanism.estimator" in info["compiled"]) == compiled


def test_the_gait_limits_in_info_are_the_ones_cmd_gait_applies(client: Client, pilot: Heartbeats) -> None:
    gait = client.query(client.key("info"))["limits"]["gait"]
    a_max = gait["amplitude_rad"][1]
    assert client.command("mode", {"mode": "gait", "armed": True})["ok"]
    at_end = {"frequency_hz": 0.0, "amplitude_rad": a_max, "bias_rad": 0.0, "plane_rad": 0.0}
    assert client.command("gait", at_end)["ok"]
    beyond = client.command("gait", {**at_end, "amplitude_rad": a_max * 1.02})
    assert not beyond["ok"] and "workspace" in beyond["error"], beyond
    f_end = {
        "frequency_hz": gait["frequency_hz"][1],
        "amplitude_rad": gait["frequency_reference_amplitude_rad"],
        "bias_rad": 0.0,
        "plane_rad": 0.0,
    }
    assert client.command("gait", f_end)["ok"]
    too_fast = client.command("gait", {**f_end, "frequency_hz": f_end["frequency_hz"] * 1.05})
    assert not too_fast["ok"] and "mm/s" in too_fast["error"], too_fast


def test_pose_command_moves_the_fin_and_stop_returns_it_to_neutral(client: Client, pilot: Heartbeats) -> None:
    act, fin = client.subscribe("telemetry/actuators"), client.subscribe("telemetry/fin")
    reply = client.command("mode", {"mode": "pose", "armed": True})
    assert reply == {"ok": True, "mode": "pose", "armed": True}
    reply = client.command("pose", {"roll_rad": 0.4, "pitch_rad": 0.0, "yaw_rad": 0.0})
    assert reply["ok"] and reply["rpy_rad"] == [0.4, 0.0, 0.0]
    strokes = reply["strokes_m"]
    assert strokes[0] == pytest.approx(NEUTRAL_M[0], abs=1e-4)  # limb 1 lies in the flap plane
    assert strokes[1] > NEUTRAL_M[1] + 0.01 and strokes[2] < NEUTRAL_M[2] - 0.01
    fin.wait_for(
        lambda b: b["measured_rpy_rad"][0] is not None and abs(b["measured_rpy_rad"][0] - 0.4) < 0.03,
        reply["eta_s"] + 3.0,
        "the fin at roll 0.4 rad",
    )
    assert fin.current()["commanded_rpy_rad"] == pytest.approx([0.4, 0.0, 0.0])
    stop = client.command("stop")
    assert stop["ok"] and stop["mode"] == "idle"
    act.clear()
    body = act.wait_for(
        lambda b: near(b["position_m"], NEUTRAL_M, 0.0015), client_park_s(), "the limbs at neutral"
    )
    assert body["position_m"]
    client.subscribe("status").wait_for(lambda s: not s["armed"] and s["mode"] == "idle", 4.0, "disarmed")


def client_park_s() -> float:
    return 3.0 + 1.0  # park_timeout_s (docs/protocol.md) + delivery


def test_manual_setpoints_are_slewed_and_reported(client: Client, pilot: Heartbeats) -> None:
    act, fin = client.subscribe("telemetry/actuators"), client.subscribe("telemetry/fin")
    assert client.command("mode", {"mode": "manual", "armed": True})["ok"]
    target = [0.030, 0.020, 0.028]
    reply = client.command("actuators", {"setpoint_m": target})
    assert reply["ok"] and reply["setpoint_m"] == target
    assert reply["eta_s"] == pytest.approx(
        max(abs(t - n) for t, n in zip(target, NEUTRAL_M)) / 0.024, abs=0.05
    )
    act.wait_for(lambda b: near(b["position_m"], target, 0.001), 4.0, "limbs at target")
    # manual mode commands strokes, not an orientation: commanded_rpy_rad is nulls (docs/protocol.md)
    fin.clear()
    assert fin.wait_for(lambda b: True, 1.0)["commanded_rpy_rad"] == [None, None, None]
    # The set point moved no faster than the slew limit (24 mm/s), judged on the vehicle's own stamps so
    # a sample lost or late on a loaded host (twice the gap, twice the step) is no false alarm
    sps = [(b["t"], b["setpoint_m"]) for b in act.bodies() if b["setpoint_m"][0] is not None]
    over = [
        (max(abs(a - b) for a, b in zip(s1, s2)), t2 - t1)
        for (t1, s1), (t2, s2) in zip(sps, sps[1:])
        if max(abs(a - b) for a, b in zip(s1, s2)) > 0.024 * (t2 - t1) + 1e-5
    ]
    assert len(sps) > 10 and not over, over[:3]


def test_pectoral_command_sets_the_servos(client: Client, pilot: Heartbeats) -> None:
    act = client.subscribe("telemetry/actuators")
    assert client.command("mode", {"mode": "manual", "armed": True})["ok"]
    reply = client.command("pectoral", {"angle_rad": [0.3, -0.2]})
    assert reply == {"ok": True, "angle_rad": [0.3, -0.2]}
    act.wait_for(lambda b: b["pectoral_rad"] == pytest.approx([0.3, -0.2], abs=0.01), 2.0, "pectorals set")
    client.command("stop")
    act.wait_for(lambda b: b["pectoral_rad"] == pytest.approx([0.0, 0.0], abs=0.01), 2.0, "pectorals neutral")


def test_gait_command_flaps_the_fin(client: Client, pilot: Heartbeats) -> None:
    pytest.importorskip("mechanism.gaits")
    fin = client.subscribe("telemetry/fin")
    assert client.command("mode", {"mode": "gait", "armed": True})["ok"]
    reply = client.command(
        "gait", {"frequency_hz": 0.2, "amplitude_rad": 0.25, "bias_rad": 0.0, "plane_rad": 0.0}
    )
    assert reply["ok"], reply
    fin.wait_for(
        lambda b: b["commanded_rpy_rad"][0] is not None and b["commanded_rpy_rad"][0] > 0.15,
        6.0,
        "the commanded flap past 0.15 rad",
    )
    too_fast = client.command(
        "gait", {"frequency_hz": 2.0, "amplitude_rad": 0.5, "bias_rad": 0.0, "plane_rad": 0.0}
    )
    assert not too_fast["ok"] and "mm/s" in too_fast["error"]


BAD_REQUESTS: list[tuple[str, bytes | dict[str, Any], str]] = [
    ("mode", b"not json", "not JSON"),
    ("mode", b"[1, 2]", "JSON object"),
    ("mode", b"", "empty"),
    ("mode", {"station": "test-station", "mode": "pose"}, "missing field 'armed'"),
    ("mode", {"station": "test-station", "mode": 3, "armed": True}, "mode must be a string"),
    ("mode", {"station": "test-station", "mode": "swim", "armed": True}, "unknown mode"),
    ("mode", {"station": "test-station", "mode": "pose", "armed": "yes"}, "armed must be"),
    ("mode", {"station": "test-station", "mode": "idle", "armed": True}, "disarmed mode"),
    ("mode", {"mode": "pose", "armed": True}, "missing field 'station'"),
    ("mode", {"station": "test-station", "mode": "pose", "armed": True, "speed": 1}, "unknown field 'speed'"),
    ("actuators", {"station": "test-station", "setpoint_m": [0.02, 0.02]}, "list of 3"),
    ("actuators", {"station": "test-station", "setpoint_m": [0.02, "a", 0.02]}, "must be a number"),
    ("actuators", {"station": "test-station", "setpoint_m": [0.02, 0.02, 0.06]}, "outside the workspace"),
    ("pose", {"station": "test-station", "roll_rad": 0.1, "pitch_rad": 0.0}, "missing field 'yaw_rad'"),
    ("pose", {"station": "test-station", "roll_rad": 9.0, "pitch_rad": 0.0, "yaw_rad": 0.0}, "outside"),
    ("pectoral", {"station": "test-station", "angle_rad": [2.0, 0.0]}, "outside"),
    (
        "gait",
        {"station": "test-station", "frequency_hz": -1, "amplitude_rad": 0.1, "bias_rad": 0, "plane_rad": 0},
        ">= 0",
    ),
    ("clear", {"station": "test-station", "alarm": "no_such_alarm"}, "no latched alarm"),
    ("heartbeat", {"station": "a/b"}, "bad station id"),
    ("heartbeat", {"station": "test-station", "take": "yes"}, "take must be"),
]
HUGE = b"9" * 400  # a JSON integer that no 64-bit float holds: refused, never an exception
RAW_NAN = [
    ("actuators", b'{"station": "test-station", "setpoint_m": [NaN, 0.02, 0.02]}', "finite"),
    ("pose", b'{"station": "test-station", "roll_rad": Infinity, "pitch_rad": 0, "yaw_rad": 0}', "finite"),
    ("pose", b'{"station": "test-station", "roll_rad": 1e999, "pitch_rad": 0, "yaw_rad": 0}', "finite"),
    (
        "pose",
        b'{"station": "test-station", "roll_rad": %s, "pitch_rad": 0, "yaw_rad": 0}' % HUGE,
        "400 digits",
    ),
    (
        "gait",
        b'{"station": "test-station", "frequency_hz": %s, "amplitude_rad": 0, "bias_rad": 0, "plane_rad": 0}'
        % HUGE,
        "frequency_hz must be a finite number",
    ),
    ("actuators", b'{"station": "test-station", "setpoint_m": [0.02, %s, 0.02]}' % HUGE, "setpoint_m[1]"),
    ("pectoral", b'{"station": "test-station", "angle_rad": [%s, 0]}' % HUGE, "angle_rad[0]"),
    ("clear", b'{"station": "test-station", "alarm": %s}' % HUGE, "alarm must be a string"),
]


def snapshot(client: Client) -> tuple[Any, ...]:
    st = client.subscribe("status")
    act = client.subscribe("telemetry/actuators")
    s = st.wait_for(lambda b: True, 2.0)
    a = act.wait_for(lambda b: True, 2.0)
    # loop_overrun measures this (shared, 2-core) host's scheduling, which no command can change
    alarms = tuple(x for x in s["alarms"] if x != "loop_overrun")
    return s["mode"], s["armed"], alarms, s["pilot"], tuple(a["setpoint_m"]), tuple(a["pectoral_rad"])


def test_every_kind_of_bad_request_is_refused_and_changes_nothing(client: Client, pilot: Heartbeats) -> None:
    assert client.command("mode", {"mode": "manual", "armed": True})["ok"]
    act = client.subscribe("telemetry/actuators")
    act.wait_for(lambda b: b["setpoint_m"][0] is not None, 2.0, "armed set points")
    before = snapshot(client)
    for name, payload, reason in BAD_REQUESTS + RAW_NAN:
        raw = payload if isinstance(payload, bytes) else json.dumps(payload).encode()
        reply = client.command(name, raw=raw)
        assert reply["ok"] is False, (name, payload, reply)
        assert reason in reply["error"], (name, payload, reply["error"])
    assert snapshot(client) == before


def test_a_non_pilot_is_refused_and_may_only_take_control_once_the_pilot_is_gone(
    client: Client, pilot: Heartbeats
) -> None:
    before = snapshot(client)
    for name, body in (
        ("mode", {"mode": "manual", "armed": True}),
        ("pectoral", {"angle_rad": [0.1, 0.1]}),
        ("clear", {"alarm": "leak"}),
    ):
        reply = client.command(name, body, station="intruder")
        assert not reply["ok"] and "not the pilot" in reply["error"], reply
    hb = client.command("heartbeat", station="intruder")
    assert hb["ok"] and hb["pilot"] is False and hb["pilot_id"] == "test-station"
    take = client.command("heartbeat", {"take": True}, station="intruder")
    assert take["ok"] and take["pilot"] is False  # the pilot's heartbeats are live
    assert snapshot(client) == before
    # cmd/stop is accepted from anyone
    assert client.command("stop", station="intruder")["ok"]
    # the pilot releases: now the other station may take control, and give it back
    pilot.stop()
    rel = client.command("heartbeat", {"release": True})
    assert rel["ok"] and rel["pilot"] is False
    take = client.command("heartbeat", {"take": True}, station="intruder")
    assert take["ok"] and take["pilot"] is True
    assert client.command("heartbeat", {"release": True}, station="intruder")["pilot"] is False
    assert client.command("heartbeat")["pilot"] is True


def test_status_lists_the_stations_present_by_their_liveliness_tokens(client: Client) -> None:
    status = client.subscribe("status")
    token = client.session.liveliness().declare_token(client.key("stations/watcher-7"))
    try:
        status.wait_for(lambda s: "watcher-7" in s["stations"], 3.0, "the station listed")
    finally:
        token.undeclare()
    status.clear()
    status.wait_for(lambda s: "watcher-7" not in s["stations"], 3.0, "the station gone")


def test_fuzz_on_the_running_service_no_crash_one_reply_each_actuators_unchanged(
    client: Client, pilot: Heartbeats
) -> None:
    """Random requests (tests.test_onboard_logic's generator) to the real process, armed in manual.
    Each is first tried on an in-process mirror in the same state; only those the mirror refuses are
    sent, so every one must be refused, with one reply and a reason, and change nothing at all. The
    in-process fuzz (4000 requests, accepted ones included) checks the state after every request."""
    import random

    from mechanism.geometry import Geometry
    from onboard.commands import Commands, Context
    from onboard.failsafes import Failsafes
    from onboard.pilot import PilotLock
    from onboard.vehicle import Vehicle
    from protocol.commands import Refused
    from protocol.config import FailsafeConfig, Limits
    from tests.test_onboard_logic import random_payload

    assert client.command("mode", {"mode": "manual", "armed": True})["ok"]
    act = client.subscribe("telemetry/actuators")
    act.wait_for(lambda b: b["setpoint_m"][0] is not None, 2.0, "armed set points")
    before = snapshot(client)
    mirror_vehicle = Vehicle(Geometry.from_table2(), Limits())
    mirror_lock = PilotLock(1.0)
    mirror = Commands(mirror_vehicle, mirror_lock, Failsafes(FailsafeConfig(), lambda *event: None))
    mirror_lock.heartbeat(client.station, 0.0)
    mirror_vehicle.set_mode("manual", True, 0.0, list(before[4]), None)
    rng = random.Random(4)
    names = ["mode", "actuators", "pose", "gait", "pectoral", "clear"]  # not heartbeat/stop: they act
    sent = 0
    for _ in range(3000):
        name = rng.choice(names)
        raw = random_payload(rng).replace(b'"st"', json.dumps(client.station).encode())
        if not isinstance(mirror.handle(name, raw, Context(0.0, list(before[4]), None)), Refused):
            continue  # valid by chance: would legitimately change the state
        reply = client.command(name, raw=raw)
        assert reply["ok"] is False and isinstance(reply["error"], str) and reply["error"], (name, raw, reply)
        sent += 1
    assert sent > 2000
    assert snapshot(client) == before  # mode, armed, alarms, pilot, set points, pectorals
    act.clear()
    body = act.wait_for(lambda b: vec_of(b["position_m"], 3), 2.0, "the actuators still under control")
    assert near(body["position_m"], body["setpoint_m"], 0.0015)  # still holding the same set points


def test_sim_inject_is_declared_only_by_the_fake_wiring() -> None:
    """Contract: sim/inject is answered only by a vehicle started with --fake. ZenohIO alone declares no
    such key (a real vehicle cannot be started here without /dev/i2c-1, so this checks the Zenoh layer
    the service uses); the fake wiring adds it, and its handler changes the simulated world."""

    import zenoh

    from onboard.fake_wiring import FakeWiring
    from onboard.zenoh_io import ZenohIO
    from protocol.config import Config
    from tests.conftest import free_port

    for wired in (False, True):
        port = free_port()
        conf = zenoh.Config()
        conf.insert_json5("mode", json.dumps("peer"))
        conf.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
        conf.insert_json5("scouting/multicast/enabled", "false")
        io = ZenohIO(conf, "inj1")
        wiring = FakeWiring(Config()) if wired else None
        events: list[str] = []

        def on_event(level: str, name: str, message: str, events: list[str] = events) -> None:
            events.append(name)

        if wiring is not None:
            wiring.serve_inject(io, on_event)
        c = Client(f"tcp/127.0.0.1:{port}", "inj1")
        try:
            # routes are up once a query to a declared key (info) reaches the service's queue
            def info_arrives(c: Client = c, io: ZenohIO = io) -> bool:
                list(c.session.get(c.key("info"), timeout=0.2))
                item = io.admission.next(0.0)
                return item is not None and item.kind == "info"

            wait_until(info_arrives, 5.0, "the info query routed to the vehicle")
            list(c.session.get(c.key("sim/inject"), payload=b'{"humidity_pct": 50}', timeout=0.3))
            item = io.admission.next(0.5)
            if wiring is None:
                assert item is None, item
                continue
            assert item is not None and item.kind == "extra" and item.handler is not None
            assert to_data(item.handler(item.payload)) == {"ok": True, "applied": {"humidity_pct": 50.0}}
            assert wiring.fake.world.humidity_pct == 50.0 and events == ["sim_inject"]
        finally:
            c.close()
            io.close()
            if wiring is not None:
                wiring.close()


def _judged_against_the_world(client: Client, fins: list[dict[str, Any]]) -> tuple[int, int, list[bool]]:
    """(samples within 3 sigma on every axis, samples judged, yaw flags) against the simulated world's
    true pose at each sample's time (sim/inject fin_pose_true, which changes nothing)."""
    inside, flags = 0, []
    for f in fins:
        truth = client.query(client.key("sim/inject"), {"fin_pose_true": {"t_s": f["t"]}})
        assert truth["ok"], truth
        true_rpy = truth["applied"]["fin_pose_true"]["rpy_rad"]
        err = [(m - t + math.pi) % (2 * math.pi) - math.pi for m, t in zip(f["measured_rpy_rad"], true_rpy)]
        inside += all(abs(e) <= 3 * s for e, s in zip(err, f["measured_sigma_rad"]))
        flags.append(f["unobservable_axes"][2])
    return inside, len(fins), flags


def test_the_fin_pose_comes_with_its_sigma_and_covers_the_true_pose(
    client: Client, pilot: Heartbeats
) -> None:
    """The real process over Zenoh (the long virtual-clock check is tests/test_fin_estimate.py): at the
    singular neutral the twist is flagged and pitch is known to ~0.01 deg (8 um of wiper noise over
    57 mm/rad); in a dolphin flap the lengths allow two mirror poses, both published. Every sample's
    pose is within 3 sigma of the world's true pose (a few misses allowed in 30: 3 sigma is 99.7 %)."""
    fin = client.subscribe("telemetry/fin")
    fin.wait_for(lambda b: len(b.get("branches_rpy_rad", [])) >= 1, 3.0, "a measured fin pose")
    fin.clear()
    wait_until(lambda: len(fin.bodies()) >= 30, 5.0, "30 fin samples")
    neutral = fin.bodies()[:30]
    assert all(vec_of(b["measured_sigma_rad"], 3) and len(b["unobservable_axes"]) == 3 for b in neutral)
    assert all(b["measured_sigma_rad"][1] < math.radians(0.05) for b in neutral)
    inside, n, yaw_flags = _judged_against_the_world(client, neutral)
    assert inside >= n - 2 and sum(yaw_flags) >= n - 3, (inside, n, yaw_flags)

    assert client.command("mode", {"mode": "gait", "armed": True})["ok"]
    reply = client.command(
        "gait", {"frequency_hz": 0.2, "amplitude_rad": 0.3, "bias_rad": 0.0, "plane_rad": 1.5708}
    )
    assert reply["ok"] and reply["singularity"]["near"] is False, reply
    fin.wait_for(
        lambda b: b["commanded_rpy_rad"][2] is not None and b["commanded_rpy_rad"][2] > 1.5, 8.0, "turned"
    )
    fin.clear()
    wait_until(lambda: len(fin.bodies()) >= 30, 5.0, "30 fin samples while flapping")
    flapping = fin.bodies()[:30]
    inside, n, yaw_flags = _judged_against_the_world(client, flapping)
    assert inside >= n - 2, (inside, n)
    assert all(len(b["branches_rpy_rad"]) == 2 for b in flapping)  # the mirror of the turn out of neutral


def test_a_tuna_flap_runs_clear_of_the_singular_neutral_and_says_so(
    client: Client, pilot: Heartbeats
) -> None:
    events = client.subscribe("events")
    assert client.command("mode", {"mode": "gait", "armed": True})["ok"]
    reply = client.command(
        "gait", {"frequency_hz": 0.15, "amplitude_rad": 0.4, "bias_rad": 0.0, "plane_rad": 0.0}
    )
    assert reply["ok"], reply
    assert reply["requested"]["plane_rad"] == 0.0 and reply["gait"]["plane_rad"] < -0.2
    sing = reply["singularity"]
    assert sing["shifted"] and not sing["near"] and sing["sigma_min_m_rad"] >= sing["threshold_m_rad"]
    events.wait_for(lambda b: b["name"] == "singularity" and "plane" in b["message"], 3.0, "the event")
    assert client.command("mode", {"mode": "pose", "armed": True})["ok"]
    pose = client.command("pose", {"roll_rad": 0.3, "pitch_rad": 0.0, "yaw_rad": 0.0})
    assert pose["ok"] and pose["singularity"]["near"] is True, pose  # Rx(17 deg): sigma_min ~0.15 mm/rad
    clear = client.command("pose", {"roll_rad": 0.3, "pitch_rad": 0.0, "yaw_rad": 0.6})
    assert clear["ok"] and clear["singularity"]["near"] is True  # the way there still passes near it
