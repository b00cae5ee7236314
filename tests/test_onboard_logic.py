"""In-process tests of the onboard logic: config, pilot lock, failsafes, scheduler, vehicle, commands."""

from __future__ import annotations

import json
import math
import random
from typing import Any

import numpy as np
import pytest

from mechanism.geometry import Geometry
from onboard import config as cfgmod
from onboard.commands import Commands, Context
from onboard.failsafes import Failsafes, Inputs
from onboard.pilot import PilotLock
from onboard.scheduler import Scheduler, percentile
from onboard.vehicle import CommandRejected, Vehicle
from protocol.codec import encode, to_data
from protocol.config import Config, ConfigError, FailsafeConfig, Limits
from sim.clock import VirtualClock
from tests import contract_samples as cs

NEUTRAL_M = (0.024354, 0.025230, 0.025230)  # Table 2 literal, 155 mm offsets


# -- config ----------------------------------------------------------------------------------------


def test_default_config_is_the_contract_inventory() -> None:
    c = Config()
    inv = c.inventory
    assert (inv.pca9685_servo_address, inv.pca9685_hbridge_address) == (0x40, 0x41)
    assert (inv.ads1115_1_address, inv.ads1115_2_address, inv.am2320_address) == (0x48, 0x49, 0x5C)
    assert inv.hbridge_channels == ((0, 1), (2, 3), (4, 5)) and inv.bno055_bus == "uart"
    assert inv.bno055_serial_port == "/dev/serial0" and inv.bno055_baud == 115_200
    assert inv.battery_capacity_mah == 5000.0 and c.vehicle_id == "bauv1"
    assert c.zenoh.listen == ["tcp/0.0.0.0:7447"]
    assert (c.failsafe.link_neutral_s, c.failsafe.link_disarm_s) == (1.0, 5.0)


def test_config_file_overrides_and_names_the_bad_key(tmp_path: Any) -> None:
    good = tmp_path / "v.toml"
    good.write_text(
        'vehicle_id = "fish2"\n[inventory]\nbno055_bus = "i2c"\n[failsafe]\nleak_humidity_pct = 65\n'
    )
    c = cfgmod.load(str(good))
    assert (
        c.vehicle_id == "fish2" and c.inventory.bno055_bus == "i2c" and c.failsafe.leak_humidity_pct == 65.0
    )
    cases = {
        "[failsafe]\nleak_humidity_pct = 150\n": "failsafe.leak_humidity_pct = 150 is out of range",
        "[failsafe]\nleak_humidity = 50\n": "unknown key failsafe.leak_humidity",
        "[rates]\nimu_hz = 'fast'\n": "rates.imu_hz must be a number",
        "[inventory]\nwiper_channels = [0, 1]\n": "inventory.wiper_channels must have 3 items",
        "[inventory]\nbno055_bus = 'spi'\n": "inventory.bno055_bus must be one of",
        "[inventory]\nhbridge_channels = [[0, 1], [2, 3], [3, 4]]\n": "H-bridge channels must be distinct",
        "[failsafe]\nlink_neutral_s = 6.0\n": "failsafe.link_neutral_s must be below",
        "[geometry]\np_z_m = -1\n": "p_z_m",
        "[zenoh]\nmulticast = 1\n": "zenoh.multicast must be true or false",
        'vehicle_id = "a/b"\n': "vehicle_id",
    }
    for text, expected in cases.items():
        path = tmp_path / "bad.toml"
        path.write_text(text)
        with pytest.raises(ConfigError, match=None) as err:
            cfgmod.load(str(path))
        assert expected in str(err.value), (text, str(err.value))
    path = tmp_path / "syntax.toml"
    path.write_text("[failsafe]\n\nleak_humidity_pct = = 3\n")
    with pytest.raises(ConfigError) as err:
        cfgmod.load(str(path))
    assert "line 3" in str(err.value)


# -- pilot lock ------------------------------------------------------------------------------------


def test_pilot_lock_first_heartbeat_take_and_release() -> None:
    lock = PilotLock(lost_after_s=1.0)
    assert lock.silence_s(0.0) is None
    assert lock.heartbeat("a", 0.0).pilot is True
    assert lock.heartbeat("b", 0.1).pilot is False
    assert lock.heartbeat("b", 0.5, take=True).pilot is False  # a's heartbeats are live
    assert lock.heartbeat("a", 0.6).pilot is True
    assert lock.silence_s(1.0) == pytest.approx(0.4)
    assert lock.heartbeat("b", 1.7, take=True).pilot is True  # a silent 1.1 s
    assert lock.pilot == "b"
    assert lock.heartbeat("b", 1.8, release=True).pilot is False
    assert lock.pilot is None and lock.silence_s(2.8) == pytest.approx(1.0)  # release counts as contact
    assert lock.heartbeat("a", 1.9).pilot is True


# -- failsafes -------------------------------------------------------------------------------------


class Events(list[tuple[str, str, str]]):
    def __call__(self, level: str, name: str, message: str) -> None:
        self.append((level, name, message))


def monitor() -> tuple[Failsafes, Events]:
    ev = Events()
    return Failsafes(FailsafeConfig(), ev), ev


def test_link_loss_neutral_at_1_s_disarm_at_5_s_only_when_armed_latched() -> None:
    fs, ev = monitor()
    assert not fs.update(Inputs(10.0, armed=False, link_silence_s=30.0)).neutral  # disarmed: nothing
    assert not fs.update(Inputs(10.0, armed=True, link_silence_s=0.99)).neutral
    a = fs.update(Inputs(10.0, armed=True, link_silence_s=1.0))
    assert a.neutral and not a.disarm_now and (a.reason or "").startswith("link_lost")
    assert [e[:2] for e in ev] == [("critical", "link_lost")]
    assert not fs.update(Inputs(14.0, armed=True, link_silence_s=4.99)).disarm_now
    assert fs.update(Inputs(15.0, armed=True, link_silence_s=5.0)).disarm_now
    with pytest.raises(ValueError, match="cause is present"):
        fs.clear("link_lost")
    a = fs.update(Inputs(16.0, armed=False, link_silence_s=0.1))  # heartbeats back: still latched
    assert a.neutral and fs.names() == ["link_lost"]
    fs.clear("link_lost")
    assert not fs.update(Inputs(16.1, armed=False, link_silence_s=0.1)).neutral


def test_leak_by_threshold_and_by_rise_rate_disarms() -> None:
    fs, _ = monitor()
    a = fs.update(Inputs(1.0, armed=True, humidity_pct=70.5, humidity_t_s=1.0))
    assert a.disarm and a.neutral and "70.5" in (a.reason or "")
    fs.update(Inputs(3.0, armed=False, humidity_pct=40.0, humidity_t_s=3.0))
    fs.clear("leak")
    fs2, _ = monitor()
    # 40 % -> 41 % in 4 s is 15 %/min, above the 10 %/min default
    for t, h in ((0.0, 40.0), (2.0, 40.5), (4.0, 41.0)):
        a = fs2.update(Inputs(t, armed=True, humidity_pct=h, humidity_t_s=t))
    assert a.disarm and "rising 15.0 %/min" in (a.reason or "")
    fs3, _ = monitor()
    for t, h in ((0.0, 40.0), (2.0, 40.1), (4.0, 40.2), (6.0, 40.3)):  # 3 %/min: humidity drift, no leak
        a = fs3.update(Inputs(t, armed=True, humidity_pct=h, humidity_t_s=t))
    assert not a.disarm and fs3.names() == []


def test_leak_is_judged_once_per_reading_and_again_when_its_limits_change() -> None:
    """The same AM2320 reading every tick: the alarm stays as it was (latched, cause present, clear
    refused) until a new reading or a new limit; a live change of the limit judges the reading again
    at once."""
    fs, ev = monitor()
    for t in (1.0, 1.02, 1.04):
        a = fs.update(Inputs(t, armed=True, humidity_pct=72.0, humidity_t_s=1.0))
    assert a.disarm and [e[1] for e in ev] == ["leak"]
    with pytest.raises(ValueError, match="cause is present"):
        fs.clear("leak", Inputs(1.06, armed=True, humidity_pct=72.0, humidity_t_s=1.0))
    fs.cfg = FailsafeConfig(leak_humidity_pct=80.0)  # cmd/params: a live change
    fs.update(Inputs(1.08, armed=True, humidity_pct=72.0, humidity_t_s=1.0))
    assert fs.alarms["leak"].active is False  # the same reading, judged against the new limit
    assert fs.clear("leak", Inputs(1.1, armed=True, humidity_pct=72.0, humidity_t_s=1.0)) == "leak"
    fs.cfg = FailsafeConfig()
    a = fs.update(Inputs(1.12, armed=True, humidity_pct=72.0, humidity_t_s=1.0))
    assert a.disarm and fs.alarms["leak"].raised_s == 1.12  # above the old limit again: raised again


def test_battery_warning_then_critical_by_charge_and_by_voltage() -> None:
    fs, _ = monitor()
    a = fs.update(Inputs(0.0, armed=True, battery_pct=24.0))
    assert fs.names() == ["battery_low"] and not a.neutral  # a warning only
    a = fs.update(Inputs(1.0, armed=True, battery_pct=9.0))
    assert "battery_critical" in fs.names() and a.disarm
    fs2, _ = monitor()
    fs2.update(Inputs(0.0, armed=True, battery_v=10.7, battery_cells=3))  # 3.57 V/cell < 3.6
    assert fs2.names() == ["battery_low"]
    fs2.update(Inputs(1.0, armed=True, battery_v=10.45, battery_cells=3))  # 3.48 V/cell < 3.5
    assert fs2.names() == ["battery_critical", "battery_low"]


def test_sensor_fault_is_a_warning_but_a_drive_chip_fault_cuts_every_drive() -> None:
    fs, _ = monitor()
    a = fs.update(Inputs(0.0, armed=True, sensors={"bno055": "fault", "am2320": "stale", "ads1115_2": "ok"}))
    assert fs.names() == ["sensor_am2320", "sensor_bno055"] and not a.neutral and a.reason is None
    a = fs.update(Inputs(1.0, armed=True, sensors={"ads1115_1": "fault"}))
    assert a.cut_drive == frozenset({0, 1, 2}) and a.neutral


def test_stall_cuts_that_limb_and_overrun_warns() -> None:
    fs, _ = monitor()
    a = fs.update(Inputs(0.0, armed=True, stalled=(False, True, False)))
    assert a.cut_drive == frozenset({1}) and "stall_2" in (a.reason or "")
    fs.update(Inputs(0.0, armed=True, stalled=(False, False, False), overrun_fraction=0.5))
    assert "loop_overrun" in fs.names()
    fs.clear("stall_2")
    assert fs.update(Inputs(0.0, armed=True, stalled=(False, False, False))).cut_drive == frozenset()
    a = fs.update(Inputs(0.0, armed=True, duty_limited=(False, False, True)))
    assert "duty_3" in fs.names() and not a.neutral  # the actuator pauses itself; a warning here


def test_clear_judges_the_causes_as_of_now_and_releases_a_stall_latch() -> None:
    fs, _ = monitor()
    fs.update(Inputs(10.0, armed=True, link_silence_s=2.0))
    with pytest.raises(ValueError, match="cause is present"):
        fs.clear("link_lost")  # as of the last tick the pilot is silent
    assert (
        fs.clear("link_lost", Inputs(10.1, armed=True, link_silence_s=0.0)) == "link_lost"
    )  # a heartbeat since
    assert fs.names() == [] and fs.actions().reason is None
    fs.update(Inputs(11.0, armed=True, stalled=(False, True, False)))
    released: list[int] = []
    still_latched = Inputs(11.1, armed=True, stalled=(False, True, False))  # the actuator holds its latch
    assert fs.clear("stall_2", still_latched, release_stall=released.append) == "stall_2"
    assert released == [1] and fs.actions().cut_drive == frozenset()
    with pytest.raises(ValueError, match="no latched alarm"):
        fs.clear("stall_3", still_latched, release_stall=released.append)
    assert released == [1]  # nothing released for an alarm that is not latched


# -- scheduler -------------------------------------------------------------------------------------


def test_scheduler_runs_each_task_at_its_rate_and_measures_it() -> None:
    clock = VirtualClock(100.0)
    sched = Scheduler(clock, window_s=1.0)
    runs: dict[str, int] = {"fast": 0, "slow": 0}
    sched.add("fast", 100.0, lambda now: runs.__setitem__("fast", runs["fast"] + 1))
    sched.add("slow", 2.0, lambda now: runs.__setitem__("slow", runs["slow"] + 1))

    def wait(timeout: float) -> None:
        clock.advance(timeout + 0.0001)  # 0.1 ms late every time
        if clock.monotonic() > 103.0:
            sched.stop()

    sched.run(wait)
    assert runs["fast"] == pytest.approx(300, abs=3) and runs["slow"] == pytest.approx(6, abs=1)
    stats = {s.name: s for s in sched.stats()}
    assert stats["fast"].achieved_hz == pytest.approx(100.0, rel=0.02)
    assert stats["fast"].jitter_p50_ms == pytest.approx(0.1, abs=0.05)
    assert sched.overrun_fraction() == 0.0
    assert percentile([1.0, 2.0, 3.0, 4.0], 50) in (2.0, 3.0)


def test_schedulers_started_from_one_epoch_keep_their_phases_against_each_other() -> None:
    """The service's two threads start their loops at different moments; from one epoch their tasks
    keep the phases set (the IMU half a control period after the control tick, docs/performance.md).
    A loop that starts after its first due time joins the grid at its next slot: no burst, no overrun."""
    clock = VirtualClock(100.0)
    epoch = clock.monotonic() + 0.02
    control, sensors = Scheduler(clock), Scheduler(clock)
    starts: dict[str, list[float]] = {"control": [], "imu": []}
    control.add("control", 60.0, starts["control"].append)
    sensors.add("imu", 60.0, starts["imu"].append, phase_s=0.5 / 60.0)
    control.restart(epoch)
    clock.advance(0.035)  # the sensor thread came up late: 15 ms after the epoch, past the IMU's first slot
    sensors.restart(epoch)
    assert sensors.tasks[0].next_due_s == pytest.approx(epoch + 1.5 / 60.0)
    while clock.monotonic() < 101.0:
        control.run_due()
        sensors.run_due()
        due = min(t.next_due_s for t in control.tasks + sensors.tasks)
        clock.advance(max(due - clock.monotonic(), 0.0) + 0.0001)
    assert len(starts["control"]) >= 57 and len(starts["imu"]) >= 56
    for t in starts["imu"]:
        gap = (t - epoch) % (1.0 / 60.0)  # from the last control tick's slot
        assert gap == pytest.approx(0.5 / 60.0 + 0.0001, abs=1e-6)
    assert sensors.tasks[0].overruns == 0 and control.tasks[0].overruns == 0
    control.restart()  # no epoch: from now, as before
    assert control.tasks[0].next_due_s == clock.monotonic()


# -- vehicle ---------------------------------------------------------------------------------------


def make_vehicle() -> Vehicle:
    return Vehicle(Geometry.from_table2(), Limits())


def test_vehicle_slews_within_speed_and_keeps_the_workspace() -> None:
    v = make_vehicle()
    assert v.neutral_m == pytest.approx(NEUTRAL_M, abs=1e-5)
    v.set_mode("manual", True, 0.0, list(NEUTRAL_M), None)
    v.set_actuators([0.040, 0.010, 0.025])
    t, prev = 0.0, list(v.setpoint_m or [])
    for _ in range(200):
        t += 0.01
        sp = v.tick(t, list(NEUTRAL_M)).setpoint_m
        assert sp is not None
        assert max(abs(a - b) for a, b in zip(sp, prev)) <= 0.024 * 0.01 + 1e-12
        prev = sp
    assert prev == pytest.approx([0.040, 0.010, 0.025])
    with pytest.raises(CommandRejected, match="outside the workspace"):
        v.set_actuators([0.049, 0.02, 0.02])  # soft limit 48 mm
    v.set_mode("pose", True, t, prev, None)
    with pytest.raises(
        CommandRejected, match=r"limb 1 stroke 50.00 mm > 48.00 mm max \(margin 2.0 mm\) by 2.00 mm"
    ):
        v.set_pose([0.0, -0.6, 0.0])
    reply = v.set_pose([0.0, math.radians(-30), 0.0])  # Table 2 -30 deg about y: 202.11 / 168.23 / 168.23 mm
    assert np.add(reply["strokes_m"], 0.155) == pytest.approx([0.20211, 0.16823, 0.16823], abs=2e-5)
    reply = v.set_pose([math.radians(30), 0.0, 0.0])  # Table 2 +30 deg flap: 179.35 / 200.00 / 159.72 mm
    assert np.add(reply["strokes_m"], 0.155) == pytest.approx([0.17935, 0.20000, 0.15972], abs=2e-5)


def test_entering_a_mode_starts_from_a_defined_target() -> None:
    v = make_vehicle()
    v.set_mode("pose", True, 0.0, list(NEUTRAL_M), None)
    v.set_pose([0.3, 0.0, 0.0])
    v.set_mode("manual", True, 0.1, list(NEUTRAL_M), None)
    assert v.manual_m == v.setpoint_m  # manual holds the current set point
    v.set_mode("pose", True, 0.2, list(NEUTRAL_M), None)
    assert v.pose_rpy == [0.0, 0.0, 0.0]  # not the old 0.3 rad
    with pytest.raises(CommandRejected, match="cannot arm: failsafe leak"):
        make_vehicle().set_mode("pose", True, 0.0, list(NEUTRAL_M), "leak: humidity 90 %")
    with pytest.raises(CommandRejected, match="limb positions cannot be read"):
        make_vehicle().set_mode("pose", True, 0.0, [0.02, None, 0.02], None)


def test_stop_parks_at_neutral_then_disarms() -> None:
    v = make_vehicle()
    v.set_mode("pose", True, 0.0, list(NEUTRAL_M), None)
    v.set_pose([0.3, 0.0, 0.0])
    for i in range(100):
        v.tick(i * 0.01, list(NEUTRAL_M))
    reply = v.stop(1.0)
    assert reply["parking"] is True and v.armed
    target = v.tick(1.01, [0.03, 0.03, 0.03])
    assert target.target_m == pytest.approx(NEUTRAL_M, abs=1e-6)
    assert v.tick(1.02, list(NEUTRAL_M)).setpoint_m is None and not v.armed and v.mode == "idle"


# -- commands and the fuzz test ---------------------------------------------------------------------


def make_commands() -> tuple[Commands, Vehicle, PilotLock, Failsafes]:
    v = make_vehicle()
    lock = PilotLock(1.0)
    fs, _ = monitor()
    return Commands(v, lock, fs), v, lock, fs


def handled(cmds: Commands, name: str, raw: bytes | None, context: Context) -> dict[str, Any]:
    """The reply as the querier reads it (JSON data)."""
    reply: dict[str, Any] = to_data(cmds.handle(name, raw, context))
    return reply


def state_of(v: Vehicle) -> str:
    keys = (
        "mode",
        "armed",
        "manual_m",
        "pose_rpy",
        "gait_params",
        "pectoral_rad",
        "setpoint_m",
        "parking_until_s",
    )
    return json.dumps({k: getattr(v, k) for k in keys}, sort_keys=True)


def ctx(t: float) -> Context:
    return Context(t, list(NEUTRAL_M), None)


def test_commands_reply_with_what_was_applied() -> None:
    cmds, v, lock, _ = make_commands()
    raw = lambda **kw: json.dumps({"station": "st", **kw}).encode()  # noqa: E731
    assert handled(cmds, "heartbeat", raw(), ctx(0.0)) == {
        "ok": True,
        "pilot": True,
        "pilot_id": "st",
        "message": "no pilot: you are the pilot",
    }
    assert handled(cmds, "mode", raw(mode="manual", armed=True), ctx(0.0)) == {
        "ok": True,
        "mode": "manual",
        "armed": True,
    }
    r = handled(cmds, "actuators", raw(setpoint_m=[0.03, 0.02, 0.025]), ctx(0.0))
    assert r["ok"] and r["setpoint_m"] == [0.03, 0.02, 0.025] and r["eta_s"] > 0
    r = handled(cmds, "mode", raw(mode="manual", armed=True), Context(0.0, [None] * 3, None))
    assert r["ok"]  # already armed: no need to read positions again
    r = handled(cmds, "pose", raw(roll_rad=0.1, pitch_rad=0, yaw_rad=0), ctx(0.0))
    assert r == {"ok": False, "error": "cmd/pose needs mode pose (the vehicle is in manual)"}
    r = handled(
        cmds, "actuators", json.dumps({"station": "other", "setpoint_m": [0.02] * 3}).encode(), ctx(1.0)
    )
    assert not r["ok"] and "not the pilot" in r["error"]
    assert handled(cmds, "stop", json.dumps({"station": "other"}).encode(), ctx(1.0))["ok"]  # from anyone


def random_value(rng: random.Random, depth: int = 0) -> Any:
    kind = rng.randrange(12 if depth < 2 else 8)
    if kind == 0:
        return None
    if kind == 1:
        return rng.choice([True, False])
    if kind == 2:
        return rng.randint(-(10**6), 10**6)
    if kind == 3:
        return rng.uniform(-5, 5)
    if kind == 4:
        return rng.choice([0.0, -0.0, 1e308, -1e308, 5e-324, 0.049, 0.002, 3.15, math.pi])
    if kind == 5:
        return rng.choice(["", "idle", "manual", "pose", "gait", "st", "x" * 300, "NaN", "\u00e9\u0000"])
    if kind == 6:
        return rng.uniform(0.0, 0.05)
    if kind == 7:
        return rng.choice(["NaN", "Infinity"])
    if kind in (8, 9):
        return [random_value(rng, depth + 1) for _ in range(rng.choice([0, 1, 2, 3, 3, 3, 4]))]
    return {
        rng.choice(["a", "station", "mode", "x"]): random_value(rng, depth + 1)
        for _ in range(rng.randrange(3))
    }


FIELD_POOL = [
    "station",
    "mode",
    "armed",
    "setpoint_m",
    "roll_rad",
    "pitch_rad",
    "yaw_rad",
    "frequency_hz",
    "amplitude_rad",
    "bias_rad",
    "plane_rad",
    "angle_rad",
    "alarm",
    "take",
    "release",
    "extra",
]


def random_payload(rng: random.Random) -> bytes:
    r = rng.random()
    if r < 0.05:
        return bytes(rng.randrange(256) for _ in range(rng.randrange(40)))
    if r < 0.10:
        return json.dumps(random_value(rng)).encode()
    req = {f: random_value(rng) for f in rng.sample(FIELD_POOL, rng.randrange(1, 6))}
    if rng.random() < 0.7:
        req["station"] = rng.choice(["st", "st", "intruder", "a b"])
    text = json.dumps(req, allow_nan=True)
    if rng.random() < 0.1:
        text = text.replace("0.0", "NaN", 1)
    return text.encode()


def test_fuzz_thousands_of_random_requests_never_crash_and_rejections_change_nothing() -> None:
    rng = random.Random(20261213)
    cmds, v, lock, fs = make_commands()
    names = ["heartbeat", "mode", "actuators", "pose", "gait", "pectoral", "clear", "stop", "bogus"]
    accepted = 0
    t = 0.0
    for i in range(4000):
        if i % 50 == 0:  # keep a pilot and an armed vehicle in play so commands reach the vehicle
            lock.heartbeat("st", t)
            if not v.armed:
                v.parking_until_s = None
                v.set_mode(rng.choice(["manual", "pose", "gait"]), True, t, list(NEUTRAL_M), None)
        name = rng.choice(names)
        before = state_of(v)
        reply = handled(cmds, name, random_payload(rng), ctx(t))
        assert isinstance(reply["ok"], bool)
        if reply["ok"]:
            accepted += 1
        else:
            assert isinstance(reply["error"], str) and reply["error"]
            assert state_of(v) == before, (name, reply)
        target = v.tick(t, list(NEUTRAL_M))
        if target.setpoint_m is not None:
            assert all(v.lo_m - 1e-12 <= s <= v.hi_m + 1e-12 for s in target.setpoint_m)
        assert all(abs(a) <= Limits().pectoral_limit_rad for a in v.pectoral_rad)
        t += 0.01
    assert accepted > 0  # some random requests were valid and applied


# -- sensor health and null values -------------------------------------------------------------------


def test_device_health_states() -> None:
    from onboard.hardware import DeviceHealth

    h = DeviceHealth("am2320", period_s=2.0, stale_periods=5.0, fault_errors=3)
    assert h.state(0.0) == "absent"
    h.present = True
    h.ok(0.0)
    assert h.state(9.9) == "ok" and h.state(10.1) == "stale"  # 5 periods of 2 s
    for _ in range(2):
        h.failed(OSError(121, "Remote I/O error"))
    assert h.state(1.0) == "ok"  # two misses are not a fault yet
    h.failed(OSError(121, "Remote I/O error"))
    assert h.state(1.0) == "fault" and "Remote I/O" in h.last_error
    h.ok(11.0)
    assert h.state(11.0) == "ok"
    out = DeviceHealth("pca9685_servo", 0.25, 5.0, 3, present=True, output=True)
    assert out.state(1e6) == "ok"  # written on change only: never stale
    fast = DeviceHealth("bno055", 0.01, 5.0, 3, present=True, last_ok_s=0.0)
    assert fast.state(0.45) == "ok" and fast.state(0.55) == "stale"  # at least 0.5 s


def test_values_not_read_are_null_never_stale_numbers() -> None:
    from onboard import telemetry as tm

    body = tm.imu(1.0, 0, None)
    assert body.quaternion_wxyz == [None] * 4 and body.calibration.mag is None
    assert tm.vec([1.0, float("nan"), float("inf")], 3) == [1.0, None, None]
    assert tm.vec([1.0, 2.0], 3) == [None] * 3  # a wrong shape is not presented as data
    env = json.loads(encode(tm.environment(2.0, 5, None, 21.5, float("nan"), 12.0)))
    assert env == {
        "t": 2.0,
        "seq": 5,
        "humidity_pct": None,
        "temperature_c": 21.5,
        "ph": None,
        "turbidity_ntu": 12.0,
    }
    seq = tm.Sequencer()
    assert [seq.next("imu") for _ in range(3)] == [0, 1, 2]
    assert seq.next("fin") == 0
    power = tm.power(3.0, 0, float("inf"), None, None, None, float("nan"))
    assert json.loads(encode(power), parse_constant=None) == {  # strict JSON: no NaN, no Infinity
        "t": 3.0,
        "seq": 0,
        "current_a": None,
        "consumed_mah": None,
        "remaining_pct": None,
        "remaining_s": None,
        "battery_v": None,
    }


def test_telemetry_rounding_is_pythons_round_to_the_bit() -> None:
    """The wire form of every number is ``round(x, n)``'s: the faster rounding gives the same double,
    sign of zero included, on exact decimal ties and their neighbours, random values of every scale
    (the vehicle clock's stamps among them), the extremes and non-floats."""
    import struct

    from onboard import telemetry as tm

    def bits(x: Any) -> tuple[type, bytes]:
        return type(x), struct.pack("<d", x)

    rng = random.Random(13)
    values: list[float] = [0.0, -0.0, 5e-7, -5e-7, 4.9e-7, 0.5, 1.5, 2.5, -2.5, 5e-324, -1e-300, 1e9, 1e13]
    values += [1e15, 2.0**53, 1e308, -1e308, 0.012345649999999999, 123456.7890125, 2.675]
    for nd in (2, 3, 4, 6, 7):
        for _ in range(3000):
            k = rng.randint(-(10**9), 10**9)
            tie = float(f"{k}.5e-{nd}")  # exactly halfway in decimal, the nearest double either side
            values += [tie, math.nextafter(tie, 0.0), math.nextafter(tie, math.inf)]
            values.append(rng.uniform(-1.0, 1.0) * 10 ** rng.uniform(-9.0, 7.0))
    for nd in (2, 3, 4, 6, 7):
        for x in values:
            assert bits(tm.rounded(x, nd)) == bits(round(x, nd)), (x, nd)
            assert bits(tm.num(x, nd)) == bits(round(x, nd)), (x, nd)
    assert tm.rounded(3, 6) == 3 and type(tm.rounded(3, 6)) is int  # an int stays an int, as round's
    assert tm.stamp(2) == 2 and type(tm.stamp(2)) is int
    assert tm.num(None) is None and tm.num(float("nan")) is None and tm.num(-math.inf) is None
    assert tm.num(3) == 3.0 and type(tm.num(3)) is float


def test_actuators_from_the_loop_states_is_the_same_record() -> None:
    """The control loop's one-pass builder gives what :func:`telemetry.actuators` gives for the same
    values (a limb never driven: no drive, no duty, not stalled; a non-finite value is null)."""
    from types import SimpleNamespace

    from onboard import telemetry as tm

    three = [0.0123456789, 0.02, 0.03]
    states = [
        SimpleNamespace(drive=0.123456, stalled=True, duty_fraction=0.012345),
        None,
        SimpleNamespace(drive=float("nan"), stalled=False, duty_fraction=0.2),
    ]
    got = tm.actuators_of_states(1.0000004, 7, three, tm.NO_VECTOR, states, [0.1, -0.1], three)
    want = tm.actuators(
        1.0000004,
        7,
        three,
        [None, None, None],
        [0.123456, None, float("nan")],
        [0.1, -0.1],
        target_m=three,
        stalled=[True, False, False],
        duty_fraction=[0.012345, None, 0.2],
    )
    assert encode(got) == encode(want)
    assert got.drive == [0.1235, None, None] and got.stalled == [True, False, False]
    short = tm.actuators_of_states(1.0, 0, three, three, states[:2], [0.0, 0.0], three)
    assert short.drive == [None] * 3 and short.duty_fraction == [None] * 3  # never a wrong shape


def test_scheduler_stats_may_be_read_from_another_thread_while_it_runs() -> None:
    """The control thread reports the sensor thread's scheduler in status: reading its measurement
    deques while the loop appends once raised "deque mutated during iteration". A tiny switch interval
    makes the threads interleave inside the copy (this failed within a few thousand reads before the lock)."""
    import sys
    import threading

    clock = VirtualClock(0.0)
    sched = Scheduler(clock, window_s=1.0)
    sched.add("fast", 1000.0, lambda now: None)
    done = threading.Event()
    errors: list[BaseException] = []

    def loop() -> None:
        try:
            for _ in range(20000):
                clock.advance(0.001)
                sched.run_due()
        finally:
            done.set()

    old = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)
    worker = threading.Thread(target=loop)
    try:
        worker.start()
        reads = 0
        while not done.is_set():
            try:
                sched.stats()
                sched.overrun_fraction()
            except RuntimeError as exc:
                errors.append(exc)
            reads += 1
    finally:
        sys.setswitchinterval(old)
        worker.join(30.0)
    assert not errors, f"{len(errors)} of {reads} reads failed: {errors[0]}"
    assert {s.name: s for s in sched.stats()}["fast"].achieved_hz == pytest.approx(1000.0, rel=0.01)


def test_gait_ranges_for_info_are_accepted_at_their_ends_and_refused_beyond() -> None:
    """info.limits.gait (what the station's sliders use): each end is accepted by cmd/gait's own
    checks, and 1 % beyond it is refused (plane: pi/2, the dolphin plane, is the end by convention)."""
    v = make_vehicle()
    r = v.gait_ranges()
    base = {"frequency_hz": 0.0, "amplitude_rad": 0.0, "bias_rad": 0.0, "plane_rad": 0.0}
    a_ref = r["frequency_reference_amplitude_rad"]
    assert a_ref == pytest.approx(math.radians(5.0))
    cases = {
        "amplitude_rad": ({}, r["amplitude_rad"][1]),
        "bias_rad": ({}, r["bias_rad"][1]),
        "frequency_hz": ({"amplitude_rad": a_ref}, r["frequency_hz"][1]),
    }
    for key, (others, end) in cases.items():
        assert v.gait_accepted({**base, **others, key: end}), key
        assert not v.gait_accepted({**base, **others, key: end * 1.01}), key
    assert v.gait_accepted({**base, "bias_rad": r["bias_rad"][0]})
    assert r["plane_rad"] == [-1.5707, 1.5707]  # zero flap is reachable in every plane (rounded inward)
    # 0.25 rad at 0.2 Hz is accepted (test_onboard_zenoh); at 24 mm/s the 5 deg flap tops out near 1.09 Hz
    assert 0.25 < r["amplitude_rad"][1] < 0.7 and 0.8 < r["frequency_hz"][1] < 1.5
    assert r["amplitude_rad"][1] == pytest.approx(-r["bias_rad"][0]) == pytest.approx(r["bias_rad"][1])
    from station.model import limits_from_info

    limits = {
        "stroke_min_m": v.lo_m,
        "stroke_max_m": v.hi_m,
        "neutral_strokes_m": v.neutral_m,
        "speed_m_s": 0.024,
        "pectoral_limit_rad": 0.785,
        "park_timeout_s": 3.0,
        "gait": r,
    }
    lim = limits_from_info(cs.info(limits=limits))
    assert lim.amplitude_rad == tuple(r["amplitude_rad"]) and lim.frequency_hz == tuple(r["frequency_hz"])
    assert lim.bias_rad == tuple(r["bias_rad"]) and lim.plane_rad == tuple(r["plane_rad"])


def test_injected_battery_charge_reaches_the_battery_monitor() -> None:
    """sim/inject battery_mah_used changes the simulated pack; the onboard's coulomb count must follow
    (applied by the control thread on its next current reading), or remaining_pct lies."""
    from drivers.devices.battery import BatteryMonitor
    from onboard.hardware import Hardware
    from protocol.config import Config
    from sim.fakebus import FakeBus

    clock = VirtualClock(0.0)
    hw = Hardware(
        Config(), FakeBus(clock), uart_port=None, clock=clock
    )  # not opened: no chips, current unknown
    hw.battery = BatteryMonitor(5000.0)
    hw.set_consumed_mah(4000.0)
    assert hw.battery.consumed_mah == 0.0  # not yet: the monitor belongs to the control thread
    assert hw.read_current_a(0.1) is None  # no limb ADC: no current, but the charge is handed over
    assert hw.battery.consumed_mah == pytest.approx(4000.0)
    assert hw.battery.remaining_pct == pytest.approx(20.0)
    with pytest.raises(ValueError, match="within 0..5000"):
        hw.set_consumed_mah(6000.0)
    with pytest.raises(ValueError, match="within 0..5000"):
        hw.set_consumed_mah(float("nan"))
    assert hw.battery.consumed_mah == pytest.approx(4000.0)  # a refused value changes nothing


def test_an_am2320_bus_that_cannot_be_opened_leaves_the_am2320_absent_not_the_vehicle() -> None:
    """inventory.am2320_i2c_device missing on the Pi (deploy/ not applied): the AM2320 probes absent with
    the reason, and every other chip on the main bus opens as usual."""
    from onboard.hardware import Hardware, MissingBus
    from protocol.config import Config
    from sim.hardware import build_fake_hardware
    from sim.world import World

    clock = VirtualClock(0.0)
    fake = build_fake_hardware(World(clock))
    missing = MissingBus("/dev/i2c-3", FileNotFoundError(2, "No such file or directory"))
    hw = Hardware(Config(), fake.bus, fake.bno055_uart_port, clock=clock, am2320_bus=missing)
    try:
        hw.open()
        assert hw.health["am2320"].present is False and "/dev/i2c-3" in hw.health["am2320"].absent_reason
        assert hw.health["ads1115_1"].present and hw.health["pca9685_hbridge"].present
    finally:
        hw.close()
        fake.close()


def test_mark_is_an_event_from_the_pilot_only() -> None:
    v = make_vehicle()
    lock = PilotLock(1.0)
    fs, _ = monitor()
    events: list[tuple[str, str, str]] = []
    cmds = Commands(v, lock, fs, events=lambda level, name, message: events.append((level, name, message)))
    raw = lambda station, **kw: json.dumps({"station": station, **kw}).encode()  # noqa: E731
    assert handled(cmds, "heartbeat", raw("st"), ctx(0.0))["pilot"] is True
    before = state_of(v)
    r = handled(cmds, "mark", raw("other", label="x"), ctx(0.1))
    assert r["ok"] is False and "not the pilot" in r["error"] and events == []
    assert handled(cmds, "mark", raw("st", label="fin\nflutter"), ctx(0.2)) == {
        "ok": True,
        "mark": 1,
        "t": 0.2,
    }
    assert handled(cmds, "mark", raw("st"), ctx(0.3))["mark"] == 2
    assert events == [("info", "mark", "mark 1 by st: fin flutter"), ("info", "mark", "mark 2 by st")]
    r = handled(cmds, "mark", raw("st", label="x" * 81), ctx(0.4))
    assert r["ok"] is False and "label" in r["error"] and len(events) == 2
    assert state_of(v) == before, "a mark moves nothing"
