"""Host stalls are not sensor faults (issue 12, finding 6), and a cleared alarm frees the fin at once.

In-process, on the virtual clock: the watch's arithmetic, a chip's staleness with the stalled time
taken out, a first read that takes long, and the refusal after ``cmd/clear link_lost``. On real
``bauv-onboard --fake`` processes: SIGSTOP for 3 s and SIGCONT while armed with a live pilot, a
start on a busy host, and a motion command right after clearing ``link_lost``.
"""

from __future__ import annotations

import dataclasses
import json
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from typing import Any

import msgspec
import pytest

from onboard.fake_wiring import FakeWiring
from onboard.hardware import DeviceHealth
from onboard.hoststall import HostWatch, Stall
from onboard.pilot import PilotLock
from protocol import payloads
from protocol.codec import to_data
from protocol.config import Config
from sim.clock import VirtualClock
from tests.conftest import (
    ROOT,
    Client,
    Heartbeats,
    VehicleProcess,
    free_port,
    near,
    onboard_command,
    start_vehicle,
    wait_until,
)

STALL_S = 3.0
HOST_STALL_S = 0.25  # failsafe.host_stall_s default
STALE_S = 0.5  # a 100 Hz chip is stale after 5 periods, at least 0.5 s (docs/protocol.md)


# -- in-process, virtual clock ------------------------------------------------------------------------


def test_watch_reports_a_late_wake_up_once_with_its_length_and_excuses_only_that_time() -> None:
    clock = VirtualClock(100.0)
    seen: list[Stall] = []
    w = HostWatch(HOST_STALL_S, clock=clock, period_s=0.05, on_stall=seen.append)
    w.start()
    for _ in range(10):  # a normal second: each sleep ends on time or a little late
        clock.advance(0.06)
        assert w.beat() is None
    last_beat = clock.monotonic()
    clock.advance(0.05 + STALL_S)  # the process paused during a sleep
    # another thread woke first: the pause counts while the watchdog has not run yet
    assert w.stalled_s(last_beat - 1.0, clock.monotonic()) == pytest.approx(STALL_S + 0.05)
    stall = w.beat()
    assert stall is not None and stall.length_s == pytest.approx(STALL_S) and seen == [stall]
    clock.advance(0.05)
    assert w.beat() is None and len(seen) == 1  # reported once
    now = clock.monotonic()
    assert w.stalled_s(last_beat - 1.0, now) == pytest.approx(STALL_S + 0.05)  # the sleep it fell in
    assert w.stalled_s(now - 0.04, now) == 0.0  # after it: nothing excused
    assert w.stalled_s(last_beat + 1.0, last_beat + 2.0) == pytest.approx(1.0)  # a window inside it
    assert w.summary()["count"] == 1 and w.summary()["last_s"] == pytest.approx(STALL_S, abs=1e-3)
    # a wake-up 0.2 s late (a loaded machine) is below the threshold: no stall
    clock.advance(0.05 + 0.2)
    assert w.beat() is None and w.count == 1


def test_a_take_right_after_a_host_stall_is_not_granted_but_a_pilot_silent_while_the_host_runs_loses_it() -> (
    None
):
    """The pilot's heartbeats wait in the queues while the vehicle's process is stopped: that time is not
    the pilot's silence, so another station's take right after the stall is refused (onboard/pilot.py)."""
    clock = VirtualClock(100.0)
    w = HostWatch(HOST_STALL_S, clock=clock, period_s=0.05)
    lock = PilotLock(lost_after_s=1.0)  # failsafe.link_neutral_s's default
    lock.stalled_s = w.stalled_s
    w.start()
    assert lock.heartbeat("alpha", clock.monotonic()).pilot
    clock.advance(0.05 + STALL_S)  # the process paused for STALL_S, right after alpha's heartbeat
    assert w.beat() is not None
    taken = lock.heartbeat("bravo", clock.monotonic(), take=True)
    assert not taken.pilot and lock.pilot == "alpha", taken
    # alpha then stays silent while the host runs: after 1 s of that, the take is granted
    for _ in range(21):
        clock.advance(0.05)
        w.beat()
    taken = lock.heartbeat("bravo", clock.monotonic(), take=True)
    assert taken.pilot and lock.pilot == "bravo" and "taken from alpha" in taken.reason, taken


def test_staleness_does_not_count_a_host_stall_but_a_chip_quiet_while_the_host_runs_is_stale() -> None:
    clock = VirtualClock(0.0)
    w = HostWatch(HOST_STALL_S, clock=clock)
    w.start()
    h = DeviceHealth("ads1115_1", period_s=0.01, stale_periods=5.0, fault_errors=3, present=True)
    h.ok(0.0)
    clock.advance(0.05 + STALL_S)
    w.beat()
    now = clock.monotonic()
    assert h.state(now) == "stale"  # without the watch: what latched the critical alarm
    assert h.state(now, w.stalled_s) == "ok"

    def run_for(seconds: float) -> None:  # the host runs: the watchdog wakes on time
        for _ in range(round(seconds / 0.05)):
            clock.advance(0.05)
            assert w.beat() is None

    run_for(0.4)  # the host runs again; the chip still answers nothing
    assert h.state(clock.monotonic(), w.stalled_s) == "ok"
    run_for(0.2)  # now 0.6 s of running time without a good read: a real fault
    assert h.state(clock.monotonic(), w.stalled_s) == "stale"


class _LateScans:
    """An ADS1115 driver whose scans start ``late_s`` of the virtual clock after they are asked for."""

    def __init__(self, adc: Any, clock: VirtualClock, late_s: float) -> None:
        self.adc, self.clock, self.late_s = adc, clock, late_s

    def read_channels(self, *args: Any, **kw: Any) -> Any:
        self.clock.advance(self.late_s)
        return self.adc.read_channels(*args, **kw)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.adc, name)


def test_a_first_read_that_takes_long_is_fresh_when_it_ends() -> None:
    """On a busy host the first limb scan may take most of a second: its result is as fresh as its
    end, so the failsafe check right after it must not find the chip stale."""
    clock = VirtualClock(10.0)
    wiring = FakeWiring(Config(), clock=clock)
    hw = wiring.hardware
    try:
        hw.start_reading("control", clock.monotonic())
        limb = hw.limb_adc.driver
        assert limb is not None
        # the thread was hardly scheduled: each scan starts 0.7 s late (the driver wrapped, not patched:
        # a compiled driver's methods cannot be replaced, docs/architecture.md)
        hw.limb_adc.driver = dataclasses.replace(limb, adc=_LateScans(limb.adc, clock, 0.7))  # type: ignore[arg-type]
        started = clock.monotonic()
        positions = hw.read_limb_positions_m(started)
        assert all(p is not None for p in positions)
        assert clock.monotonic() - started > STALE_S
        assert hw.sensor_states(clock.monotonic())["ads1115_1"] == "ok"
    finally:
        wiring.close()


class _QuietIO:
    """The service's Zenoh side, reduced to what a command needs."""

    vehicle = "inproc"
    logins: dict[str, str] | None = None  # no authentication: identity from the payload
    inbox: queue.Queue[Any] = queue.Queue()

    def publish(self, stream: str, payload: dict[str, Any]) -> None:
        pass

    def stations(self) -> tuple[list[str], int]:  # as ZenohIO: (the ids listed, how many in all)
        return [], 0

    def add_queryable(self, key: str, handler: Any, max_reply_bytes: int | None = None) -> None:
        pass


def test_a_motion_command_right_after_clearing_link_lost_is_accepted() -> None:
    """The clear used to leave the neutral hold in place until the next control tick (10 ms), so the
    pilot's next command, sent as soon as the clear was answered, was refused."""
    from onboard.service import Service

    clock = VirtualClock(50.0)
    cfg = Config()
    wiring = FakeWiring(cfg, clock=clock)
    svc = Service(cfg, wiring.hardware, _QuietIO(), clock=clock, checklist_required=False)  # type: ignore[arg-type]  # what a command needs of ZenohIO

    def cmd(name: str, **body: Any) -> dict[str, Any]:
        reply: dict[str, Any] = to_data(
            svc.handle_command(name, json.dumps({"station": "p", **body}).encode(), clock.monotonic())
        )
        return reply

    def tick(seconds: float) -> None:
        end = clock.monotonic() + seconds
        while clock.monotonic() < end:
            svc._control_tick(clock.monotonic())
            clock.advance(0.01)

    try:
        assert cmd("heartbeat")["pilot"] is True
        tick(0.05)
        armed = cmd("mode", mode="pose", armed=True)
        assert armed["ok"], armed
        tick(1.5)  # no heartbeat for 1.5 s: link_lost holds the fin at neutral
        assert "link_lost" in svc.failsafes.alarms and svc.vehicle.neutral_override
        assert not cmd("pose", roll_rad=0.1, pitch_rad=0.0, yaw_rad=0.0)["ok"]
        assert cmd("heartbeat")["ok"]
        tick(0.02)
        assert cmd("clear", alarm="link_lost")["ok"]
        reply = cmd("pose", roll_rad=0.1, pitch_rad=0.0, yaw_rad=0.0)  # no control tick in between
        assert reply["ok"], reply
    finally:
        wiring.close()


# -- real processes --------------------------------------------------------------------------------


def _hogs(n: int) -> list[subprocess.Popen[bytes]]:
    return [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]


def _stop_all(procs: list[subprocess.Popen[bytes]]) -> None:
    for p in procs:
        p.kill()
        p.wait()


@pytest.fixture
def stalled_vehicle() -> Iterator[VehicleProcess]:
    vp = start_vehicle(vehicle="stall1")
    yield vp
    if vp.alive():
        os.kill(vp.proc.pid, signal.SIGCONT)  # never leave it stopped
    vp.stop()


def _pause(vp: VehicleProcess, seconds: float) -> float:
    """SIGSTOP, wait, SIGCONT; returns how long it was stopped."""
    t0 = time.monotonic()
    os.kill(vp.proc.pid, signal.SIGSTOP)
    try:
        time.sleep(seconds)  # the stall itself, not a synchronisation
    finally:
        os.kill(vp.proc.pid, signal.SIGCONT)
    return time.monotonic() - t0


@pytest.mark.integration
def test_sigstop_for_3_s_is_one_host_stall_warning_and_nothing_latches(
    stalled_vehicle: VehicleProcess,
) -> None:
    c = Client(stalled_vehicle.endpoint, stalled_vehicle.vehicle, station="stall-pilot")
    try:
        status, events, act = c.subscribe("status"), c.subscribe("events"), c.subscribe("telemetry/actuators")
        with Heartbeats(c):
            assert c.command("heartbeat")["pilot"] is True
            assert c.command("mode", {"mode": "pose", "armed": True})["ok"]
            paused_s = _pause(stalled_vehicle, STALL_S)
            ev = events.wait_for(lambda e: e["name"] == "host_stall", 5.0, "the host_stall event")
            assert ev["level"] == "warning"
            length_s = float(ev["message"].split("did not run for ")[1].split(" s")[0])
            assert paused_s - 0.35 <= length_s <= paused_s + 0.3, (length_s, paused_s)
            # the vehicle goes on by itself: a pose is accepted and the fin gets there
            pose = c.command("pose", {"roll_rad": 0.3, "pitch_rad": 0.0, "yaw_rad": 0.0})
            assert pose["ok"], pose
            act.clear()
            act.wait_for(
                lambda b: near(b["position_m"], pose["strokes_m"], 0.001), pose["eta_s"] + 3.0, "the pose"
            )
            status.clear()
            s = status.wait_for(lambda s: True, 2.0, "a status after the stall")
        critical = [e for e in events.bodies() if e["level"] == "critical"]
        assert critical == [], critical
        assert s["armed"] and s["failsafe"] is None, s
        latched = [a for a in s["alarms"] if a != "loop_overrun"]  # a loaded CI host may warn of overruns
        assert latched == [], s["alarm_details"]
        assert [e["name"] for e in events.bodies()].count("host_stall") == 1
        hs = msgspec.convert(s, payloads.Status).host_stalls  # the status as protocol/ types it
        assert hs is not None and hs.count == 1 and hs.last_s == pytest.approx(length_s, abs=0.01)
    finally:
        c.close()


@pytest.mark.integration
def test_a_start_on_a_busy_host_opens_without_a_stale_sensor() -> None:
    """A CPU hog per core beside the vehicle, and the vehicle itself starved as it says it is up (the
    moment its loops begin: stopped 0.7 s, run 50 ms, eight times): it must not open with a stale chip."""
    port = free_port()
    hogs = _hogs(2)
    proc = subprocess.Popen(
        onboard_command(port, "busy1"), cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
    )
    log: list[bytes] = []
    try:
        assert proc.stderr is not None
        for line in proc.stderr:  # a chip probe may time out on a host this busy: absent, re-probed in 5 s
            log.append(line)
            if b"up (fake)" in line:
                break
        assert log and b"up (fake)" in log[-1], log
        for _ in range(8):  # a starved start: the process runs 50 ms in every 750
            os.kill(proc.pid, signal.SIGSTOP)
            time.sleep(0.7)  # the stall itself
            os.kill(proc.pid, signal.SIGCONT)
            time.sleep(0.05)
        stderr = proc.stderr
        threading.Thread(target=lambda: log.extend(stderr), daemon=True).start()  # keep the pipe drained
        c = Client(f"tcp/127.0.0.1:{port}", "busy1", station="busy-obs")
        try:
            status = c.subscribe("status")
            first = wait_until(status.latest, 20.0, "a first status")
            wait_until(lambda: status.bodies()[-1]["uptime_s"] >= first["uptime_s"] + 2.0, 20.0, "2 s more")
            seen = status.bodies()
        finally:
            c.close()
        bad = [(b["uptime_s"], b["sensors"]) for b in seen if {"stale", "fault"} & set(b["sensors"].values())]
        assert bad == []
        sensor_alarms = {a for b in seen for a in b["alarms"] if a.startswith("sensor_")}
        assert not sensor_alarms, sensor_alarms
        assert b"stale" not in b"".join(log)
    finally:
        _stop_all(hogs)
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            proc.wait(10)


@pytest.mark.integration
def test_a_pose_right_after_clearing_link_lost_is_accepted_on_a_real_vehicle() -> None:
    vp = start_vehicle(vehicle="clr1")
    c = Client(vp.endpoint, vp.vehicle, station="clr-pilot")
    try:
        status = c.subscribe("status")
        assert c.command("heartbeat")["pilot"] is True
        assert c.command("mode", {"mode": "pose", "armed": True})["ok"]
        for roll in (0.2, -0.2, 0.25):
            status.clear()
            status.wait_for(lambda s: "link_lost" in s["alarms"], 3.0, "link_lost (no heartbeats)")
            with Heartbeats(c):
                status.clear()
                status.wait_for(
                    lambda s: any(a["name"] == "link_lost" and not a["active"] for a in s["alarm_details"]),
                    2.0,
                    "heartbeats back",
                )
                assert c.command("clear", {"alarm": "link_lost"})["ok"]
                reply = c.command("pose", {"roll_rad": roll, "pitch_rad": 0.0, "yaw_rad": 0.0})
                assert reply["ok"], reply
    finally:
        c.close()
        vp.stop()
