"""The vehicle service: hardware, vehicle, failsafes, pilot lock and Zenoh, on three threads.

- control thread (the caller of :meth:`Service.run`): limb position loop, current sensor, pectorals,
  failsafes, and the actuators / fin / power / status / events streams. Between tasks it sleeps to
  the next due time.
- sensor thread: IMU, pH / turbidity / battery voltage, AM2320, and the imu / environment streams.
- command thread: answers the queries the Zenoh callbacks admitted, the pilot's and ``cmd/stop`` first
  (``onboard/admission.py``).
- host-watch thread: sleeps and notes late wake-ups, so a pause of the whole process (a host stall) is
  told from a chip that went quiet (onboard/hoststall.py).

Each chip is owned by one thread (an ADS1115 conversion is a write, a wait and a read; two threads
on one chip would mix their channels); the bus itself is shared through ``drivers.bus.LockedBus``.
"""

from __future__ import annotations

import ctypes
import gc
import logging
import math
import queue
import sys
import threading
import time
from typing import Any, cast

import msgspec
from msgspec import Struct

from drivers.clock import SYSTEM_CLOCK, Clock
from mechanism.estimator import PoseEstimate, PoseEstimator, length_sigma_m
from mechanism.geometry import Geometry
from onboard import experiment as ex
from onboard import reports
from onboard import telemetry as tm
from onboard.calibration import SENSOR_HZ as CALIBRATION_HZ
from onboard.calibration import Calibrations, Hooks, options_of
from onboard.checklist import Checklist, Snapshot, Step
from onboard.commands import Commands, Context, Deferred
from onboard.compiled import compiled_modules
from onboard.failsafes import Actions, Failsafes, Inputs
from onboard.hardware import Hardware
from onboard.host import HostSample, HostSource, decode_throttled
from onboard.hoststall import HostWatch, Stall, start_watchdog
from onboard.params import Params, ParamsError, json_value
from onboard.params import rows as param_rows
from onboard.pilot import PilotLock
from onboard.recordings import RecordingsServer
from onboard.scheduler import Scheduler
from onboard.vehicle import CommandRejected, Target, Vehicle
from onboard.zenoh_io import Inbound, ZenohIO
from protocol import keys
from protocol.codec import convert, encode
from protocol.commands import ClearReply, GaitReply, PoseReply
from protocol.config import Config
from protocol.info import Info, RecordingLimits, RequestLimits
from protocol.payloads import ChecklistReport, ExperimentReport, HostStatus, Level, Status

log = logging.getLogger("bauv.onboard")
AM2320_MARGIN_S = reports.AM2320_MARGIN_S
# Fin pose (docs/mechanism.md 2.1). Lengths that moved less than this fraction of their sigma since the
# last estimate reuse it: its error grows by at most that fraction, in quadrature a few per cent.
FK_REUSE_SIGMA = 0.25
# Least squares: lengths held inside the position loop's dead band near a fold need not have an exact
# solution (the rods take the strain); a misfit beyond this is a fault (calibration, a slipped limb).
FK_ACCEPT_M = 1e-3
TIMER_SLACK_NS = 1000  # Linux's default 50 us slack delays every timed wait; 1 us keeps the loop on time
PR_SET_TIMERSLACK = 29  # linux/prctl.h
HOST_HZ = 1.0  # the Pi's health: temperature and load change over seconds
MAX_EVENT_MESSAGE_CHARS = 400
MAX_EVENT_NAME_CHARS = 64
MAX_PAUSE_S = 0.05  # bounds how long stop() can take to be noticed by a scheduler with only slow tasks
START_LEAD_S = 0.02  # the loops' common start, this long after run() is called: both threads are up by then


class Service:
    def __init__(
        self,
        cfg: Config,
        hw: Hardware,
        io: ZenohIO,
        *,
        recorder: Any = None,
        clock: Clock = SYSTEM_CLOCK,
        host: HostSource | None = None,
        checklist_required: bool = True,
        config_path: str | None = None,
    ) -> None:
        self.cfg, self.hw, self.io, self.recorder, self.clock = cfg, hw, io, recorder, clock
        self.host, self.host_disk_path = host, "/" if host is None else host.disk_path
        self._host_sample: HostSample | None = None
        self._host_t_s = 0.0
        self.vehicle_id = io.vehicle
        self.geometry = Geometry.from_dict(cfg.geometry)
        self.vehicle = Vehicle(self.geometry, cfg.limits)
        self.gait_ranges = self.vehicle.gait_ranges()  # for info.limits.gait: computed once (~0.1 s)
        self.pose_ranges = self.vehicle.pose_ranges()  # for info.limits.pose: computed once (~0.2 s)
        self.pilot = PilotLock(cfg.failsafe.link_neutral_s)
        self.seq = tm.Sequencer()
        self._events: queue.SimpleQueue[tuple[str, str, str]] = queue.SimpleQueue()
        self._events_lock = threading.Lock()  # events are published from the control and command threads
        self.failsafes = Failsafes(cfg.failsafe, self.event)
        self.stall_watch = HostWatch(cfg.failsafe.host_stall_s, clock=clock, on_stall=self._on_host_stall)
        self.experiments = _experiments(self.vehicle)  # the papers' runs on this vehicle: once (~0.3 s)
        self.checklist = Checklist(cfg.checklist, checklist_required)
        self._checklist_step: Step | None = None
        self.commands = Commands(
            self.vehicle,
            self.pilot,
            self.failsafes,
            release_stall=hw.clear_stall,
            start_experiment=self._start_experiment,
            checklist=self.checklist,
            start_checklist=self._start_checklist,
            events=self.event,
            params=self._params_command,
            calibrate=self._calibrate_command,
            calibration_moving=lambda: self.calibration.moving(),
            logins=io.logins,
            recording=recorder is not None,
        )
        self.recordings = None if recorder is None else self._recordings_server(recorder)
        self.params = Params(cfg, config_path)
        self.calibration = Calibrations(cfg, config_path, self.event)
        self._calibration_next_s = 0.0  # the sensor thread's next calibration step (pH, turbidity, BNO055)
        self._calibration_hooks = Hooks(
            arm_for_limbs=self._arm_for_limbs, park=self.vehicle.stop, motion_ok=self._limb_motion_ok
        )
        io.add_queryable(keys.checklist(io.vehicle), lambda raw: self.checklist_report())
        io.add_queryable(
            keys.experiment_report(io.vehicle),
            lambda raw: self.experiments.report_reply(self.vehicle),
            RequestLimits().max_report_bytes,  # a report is bounded by its rows (onboard/experiment.py)
        )
        self.control = Scheduler(clock)
        self.sensors = Scheduler(clock)
        self.actions = Actions()
        self.positions_m: list[float | None] = [None, None, None]
        self.target = Target(None, None, None)
        self._length_sigma_m = _length_sigmas_m(cfg)
        self.estimator = PoseEstimator(self.geometry, max_residual_m=FK_ACCEPT_M)
        self._scan_s = (0.0, 0.0)  # start and end of the last wiper scan
        self._fin_prev: tuple[list[float], list[float]] | None = None  # lengths and sample times
        self._fin_last: tuple[list[float], PoseEstimate] | None = None  # extrapolated lengths, answer
        self.camera: Any = None  # onboard.camera.CameraStreamer, set by main when a camera is configured
        self._was_armed = False
        self._pilot_seen: str | None = None
        self._stop = threading.Event()
        self._sensor_thread = threading.Thread(target=self._run_sensors, name="sensors", daemon=True)
        self._command_thread = threading.Thread(target=self._run_commands, name="commands", daemon=True)
        self._lock = threading.RLock()  # vehicle, pilot, failsafes: control tick vs commands
        self._info_bytes: bytes | None = None
        self.started_s = clock.monotonic()
        self._epoch_s: float | None = None  # set by run(): the schedulers' common start
        self._add_tasks()
        self.control.on_error = self._task_failed
        self.sensors.on_error = self._task_failed
        self.control.stalled_s = self.sensors.stalled_s = self.stall_watch.stalled_s
        self.pilot.stalled_s = self.stall_watch.stalled_s  # a host stall is not the pilot's silence

    def _recordings_server(self, recorder: Any) -> RecordingsServer:
        """cmd/recordings and cmd/recording_chunk on their own worker (onboard/recordings.py)."""
        from recording.catalog import Catalog

        def record(item: Inbound, body: Struct, t_s: float) -> None:
            recorder.record_command(item.key, item.payload, body, t_s, source=item.station)

        return RecordingsServer(
            Catalog(recorder.directory, lambda: recorder.current_path),
            RecordingLimits(),
            reply=lambda item, body, limit: self.io.reply(item, body, limit=limit),
            record=record,
            event=self.event,
            clock=self.clock.monotonic,
        )

    # -- tasks -----------------------------------------------------------------------------------
    def _add_tasks(self) -> None:
        r = self.cfg.rates
        self._tick_count = 0
        # publish every k-th control tick; at least the configured rate
        self._every_actuators = max(1, int(r.actuator_hz // r.actuators_pub_hz))
        self._every_fin = max(1, int(r.actuator_hz // r.fin_pub_hz))
        c, s = self.control, self.sensors
        # Both schedulers start from one epoch (run), so these phases hold between the two threads: the
        # IMU read half a control period after the control tick, power and status between the two, so
        # that a thread seldom wakes while the other holds the interpreter lock (a GIL wait is one more
        # wake-up; docs/performance.md, "Session 5 changes").
        half_s = 0.5 / r.actuator_hz
        c.add("control", r.actuator_hz, self._control_tick)
        c.add("power", r.power_hz, self._power_tick, phase_s=0.006)
        c.add("status", r.status_hz, self._publish_status, phase_s=half_s + 0.004)
        c.add("reprobe_control", 1.0, lambda now: self.hw.reprobe_absent("control"), phase_s=0.5)
        s.add("imu", r.imu_hz, self._imu_tick, phase_s=half_s)
        # the slow reads (~4 ms each, mostly waits) right after an IMU read, not across the next one, nor
        # (ADS1115 #2 shares the main bus) across the control tick's wiper scan
        slow_s = half_s + 0.001
        s.add("water", r.water_hz, self._water_tick, phase_s=slow_s)
        s.add("am2320", 1.0 / (r.am2320_period_s + AM2320_MARGIN_S), self._humidity_tick, phase_s=slow_s)
        s.add("reprobe_sensors", 1.0, lambda now: self.hw.reprobe_absent("sensors"), phase_s=0.25)
        if self.host is not None:
            s.add("host", HOST_HZ, self._host_tick, phase_s=0.4)

    def _control_tick(self, now: float) -> None:
        hw, veh = self.hw, self.vehicle
        scan_start = self.clock.monotonic()
        positions = hw.read_limb_positions_m(now)  # bus time, outside the state lock
        measured = self.clock.monotonic()  # the wipers were sampled up to here: the telemetry's t
        self._scan_s = (scan_start, measured)
        with self._lock:
            self.positions_m = positions
            self.actions = self.failsafes.update(self._failsafe_inputs(measured))
            self._apply_actions(measured)
            self.target = veh.tick(measured, positions)
            self.experiments.tick(veh, measured, self._publish_report, self.event)
            if self.checklist.sweeping():
                self._sweep_tick(measured, positions)
            open_loop = (
                self._limb_calibration_tick(measured, positions) if self.calibration.moving() else None
            )
            pectorals = veh.pectoral_rad if not self.actions.neutral else [0.0, 0.0]
            cut = self.actions.cut_drive
            self._note_changes(measured)
        hw.drive(self.target.setpoint_m, positions, measured, cut, open_loop)
        hw.set_pectorals(pectorals, measured)
        self._publish_from_tick(measured)
        self._flush_events(measured)

    def _start_checklist(self, rtt_ms: float | None, ctx: Context) -> dict[str, Any]:
        """cmd/checklist run: judge the automatic items now, then sweep the limbs (armed in manual mode
        for the sweep only; the gate does not apply to it: this is what passes the gate)."""
        veh, hw = self.vehicle, self.hw
        imu = hw.readings.imu
        cal = (
            None
            if imu is None or imu.calibration is None
            else {k: imu.calibration[k] for k in ("sys", "gyro", "accel", "mag")}
        )
        snap = Snapshot(
            now_s=ctx.now_s,
            humidity_pct=hw.readings.humidity_pct,
            humidity_rise_pct_per_min=self.failsafes.humidity_rise_pct_per_min(),
            imu_calibration=cal,
            battery_pct=self._battery_pct(),
            pilot_silence_s=self.pilot.silence_s(ctx.now_s),
            station_rtt_ms=rtt_ms,
            recording="off" if self.recorder is None else self.recorder.state,
            host_seen=self._host_sample is not None,
            alarms=self.failsafes.names(),
            blocked=ctx.blocked,
        )
        run = self.checklist.start(snap, veh.neutral_m, self.cfg.limits.speed_m_s)
        if run.state == "running":
            veh.set_mode("manual", True, ctx.now_s, ctx.positions_m, None)
            self._checklist_step = None
        self.event("info", "checklist", f"pre-dive checklist run {run.run_id} started")
        self._publish_checklist(ctx.now_s)
        return self.checklist.report(ctx.now_s)

    def _sweep_tick(self, now: float, positions: list[float | None]) -> None:
        """One control tick of the checklist's sweep (state lock held)."""
        veh, a = self.vehicle, self.actions
        if not veh.armed or veh.mode != "manual" or veh.parking_until_s is not None or a.neutral:
            why = a.reason if a.neutral and a.reason else "cmd/stop or a disarm"
            self.checklist.abort(now, why)
            self._end_sweep(now)
            return
        step = self.checklist.tick(now, positions)
        if step is None:  # the sweep ended this tick: park at neutral and disarm
            veh.stop(now)
            self._end_sweep(now)
            return
        if step is not self._checklist_step:
            self._checklist_step = step
            veh.set_actuators(step.strokes_m)
            veh.set_pectoral(step.pectoral_rad)
            self._publish_checklist(now)

    def _end_sweep(self, now: float) -> None:
        self._checklist_step = None
        run = self.checklist.run
        passed = run is not None and all(i.state == "pass" for i in run.items)
        level = "info" if passed else "warning"
        failed = [] if run is None else [i.name for i in run.items if i.state != "pass"]
        self.event(
            level,
            "checklist",
            "checklist: automatic items " + ("passed" if passed else "failed: " + ", ".join(failed)),
        )
        self._publish_checklist(now)

    def _params_command(self, action: str, values: dict[str, Any] | None, ctx: Context) -> dict[str, Any]:
        """cmd/params (state lock held): get, or check, save and apply a change (all or nothing)."""
        if action == "get":
            return self._params_body()
        assert values is not None
        try:
            new, data, diffs = self.params.plan(values)
            if diffs:
                self.params.save(data)
        except (ParamsError, OSError) as exc:
            raise CommandRejected(f"parameters not changed: {exc}") from None
        self.params.cfg = new
        live = {k for k, _old, _new, is_live in diffs if is_live}
        if any(k.startswith("failsafe.") for k in live):
            self.failsafes.cfg = new.failsafe
        if any(k.startswith("checklist.") for k in live):
            self.checklist.cfg = new.checklist
        self.cfg = msgspec.structs.replace(
            self.cfg, failsafe=self.failsafes.cfg, checklist=self.checklist.cfg
        )
        for key, old, value, is_live in diffs:
            when = "applied now" if is_live else "from the next start"
            self.event("info", "param", f"{key}: {json_value(old)} -> {json_value(value)} ({when})")
        body = self._params_body()
        body["changed"] = [
            {"key": k, "old": json_value(o), "new": json_value(v), "live": is_live}
            for k, o, v, is_live in diffs
        ]
        return body

    # -- guided calibration (onboard/calibration.py) --------------------------------------------------
    def _calibrate_command(self, req: Any, ctx: Context) -> dict[str, Any]:
        """cmd/calibrate (state lock held)."""
        cal, veh = self.calibration, self.vehicle
        if req.action == "start":
            try:
                options = options_of(req.name, req.limbs, req.known_current_a, req.buffer_temp_c)
            except ValueError as exc:
                raise CommandRejected(f"cmd/calibrate: {exc}") from None
            other = "the pre-dive checklist's sweep is running" if self.checklist.sweeping() else None
            cal.start(req.name, options, ctx.now_s, armed=veh.armed, other=other)
            self.event("info", "calibration", f"calibration {req.name} started by {req.station}")
        elif req.action == "measure":
            cal.measure(ctx.now_s, armed=veh.armed, blocked=ctx.blocked, hooks=self._calibration_hooks)
        elif req.action == "cancel":
            cal.cancel(ctx.now_s, req.station, self._calibration_hooks)
            self.event("info", "calibration", f"calibration cancelled by {req.station}: nothing changed")
        elif req.action == "restore":
            cal.restore()
        elif req.action == "save":
            self._save_calibration()
        return cal.report()

    def _save_calibration(self) -> None:
        """The reviewed result: saved atomically with a backup (onboard/params.py), then applied at once."""
        session, values = self.calibration.result_to_save()
        if session.name == "limb_ends" and self.vehicle.armed:
            raise CommandRejected(
                "the limbs are parking after the calibration: save once disarmed (within seconds)"
            )
        try:
            new, data, diffs = self.params.plan_keys(values)
            self.params.save(data)
        except (ParamsError, OSError) as exc:
            raise CommandRejected(f"calibration not saved, nothing changed: {exc}") from None
        self.params.cfg = new
        self.cfg = msgspec.structs.replace(self.cfg, inventory=new.inventory, calibration=new.calibration)
        self.hw.apply_calibration(self.cfg)
        self._length_sigma_m = _length_sigmas_m(self.cfg)
        self._fin_last = self._fin_prev = None
        self._info_bytes = None  # info carries the inventory
        self.calibration.saved(session, self.cfg)
        for key, old, value in diffs:
            self.event(
                "info", "calibration", f"{key}: {json_value(old)} -> {json_value(value)} (applied now)"
            )
        if not diffs:
            self.event("info", "calibration", f"calibration {session.name} saved: the values were unchanged")

    def _arm_for_limbs(self, now: float) -> None:
        self.vehicle.set_mode("manual", True, now, self.positions_m, None)

    def _limb_motion_ok(self) -> str | None:
        veh, a = self.vehicle, self.actions
        if a.neutral or a.disarm or a.disarm_now:
            return f"failsafe {a.reason}"
        if not veh.armed or veh.mode != "manual" or veh.parking_until_s is not None:
            return "cmd/stop or a disarm"
        return None

    def _limb_calibration_tick(self, now: float, positions: list[float | None]) -> dict[int, float]:
        """The limb-end calibration's drive this tick (state lock held); wiper volts from the positions
        through each limb's own calibration (exactly invertible: linear)."""
        volts: list[float | None] = [
            None if p is None else act.calibration.volts_from_position(p)
            for act, p in zip(self.hw.actuators, positions, strict=False)
        ]
        volts += [None] * (3 - len(volts))
        return self.calibration.limb_tick(now, volts, self._calibration_hooks, self.cfg.inventory.stroke_m)

    def _calibration_tick(self, now: float) -> None:
        """Sensor thread, 10 Hz after an IMU read: pH and turbidity samples, the BNO055's status and profile."""
        cal, hw = self.calibration, self.hw
        imu = hw.readings.imu
        cal.note_imu(None if imu is None else imu.calibration)
        what = cal.water_channel()
        if what is not None:
            cal.water_sample(hw.read_water_volts(what, now), now)
        action = cal.imu_io()
        if action is not None:
            saved = self.cfg.calibration.bno055_profile
            profile, error = hw.imu_profile(action, bytes.fromhex(saved) if saved else None, now)
            cal.imu_done(action, profile, error)

    def _params_body(self) -> dict[str, Any]:
        return {
            "file": None if self.params.path is None else str(self.params.path),
            "params": param_rows(self.params.cfg, self.cfg),
        }

    def checklist_report(self) -> ChecklistReport:
        with self._lock:
            return convert({"ok": True, **self.checklist.report(self.clock.monotonic())}, ChecklistReport)

    def _publish_checklist(self, now: float) -> None:
        body = {
            "ok": True,
            **self.checklist.report(now),
            "t": round(now, 6),
            "seq": self.seq.next("checklist"),
        }
        self.io.publish(keys.CHECKLIST, convert(body, ChecklistReport))

    def _publish_from_tick(self, now: float) -> None:
        """Actuators and fin go out right after the measurement that fills them, every k-th tick."""
        self._tick_count += 1
        if self._tick_count % self._every_actuators == 0:
            self._publish_actuators(now)
        if self._tick_count % self._every_fin == 0:
            self._publish_fin(now)

    def _battery_pct(self) -> float | None:
        """The coulomb count's charge, known only while the current sensor reads."""
        battery = self.hw.battery
        return battery.remaining_pct if battery is not None and self.hw.current_a is not None else None

    def _failsafe_inputs(self, now: float) -> Inputs:
        hw = self.hw
        r = hw.readings
        stalled: list[bool] = []
        duty: list[bool] = []
        for s in hw.last_states:  # one pass (IdleState or ActuatorState; None: never driven)
            if s is not None:
                stalled.append(bool(s.stalled))
                duty.append(bool(s.duty_limited))
        overrun = max(self.control.overrun_fraction(), self.sensors.overrun_fraction())
        silence = self.pilot.silence_s(now)
        stalled_s = self.stall_watch.stalled_s
        if silence is not None and silence >= self.cfg.failsafe.link_neutral_s:
            # heartbeats sent during a host stall wait in Zenoh: that time is not the pilot's silence
            silence -= stalled_s(now - silence, now)
        return Inputs(
            now_s=now,
            armed=self.vehicle.armed,
            link_silence_s=silence,
            humidity_pct=r.humidity_pct,
            humidity_t_s=r.humidity_t_s,
            battery_pct=self._battery_pct(),
            battery_v=r.battery_v,
            battery_cells=self.cfg.inventory.battery_cells,
            sensors=hw.sensor_states(now, stalled_s),
            stalled=tuple(stalled),
            duty_limited=tuple(duty),
            overrun_fraction=overrun,
            host=self._host_sample,
        )

    def _apply_actions(self, now: float) -> None:
        a, veh = self.actions, self.vehicle
        if a.neutral or a.disarm or a.disarm_now or a.cut_drive:
            veh.end_experiment("aborted", f"failsafe {a.reason}", now)
        veh.neutral_override = a.neutral
        if a.neutral:
            veh.pectoral_rad = [0.0, 0.0]
        if veh.armed and a.disarm_now:
            veh.disarm_now()
        elif veh.armed and a.disarm and veh.parking_until_s is None:
            veh.stop(now)

    def _note_changes(self, now: float) -> None:
        armed = self.vehicle.armed
        if armed != self._was_armed:
            self._was_armed = armed
            self.event(
                "info", "armed" if armed else "disarmed", f"vehicle {'armed' if armed else 'disarmed'}"
            )
            if self.recorder is not None:
                self.recorder.on_arm_change(armed)
        if self.pilot.pilot != self._pilot_seen:
            self._pilot_seen = self.pilot.pilot
            self.event("info", "pilot", f"pilot is now {self.pilot.pilot or 'nobody'}")

    def _power_tick(self, now: float) -> None:
        current = self.hw.read_current_a(now)
        self.calibration.current_sample(self.hw.current_adc_v, self.vehicle.armed, now)
        b = self.hw.battery
        known = current is not None and b is not None
        body = tm.power(
            now,
            self.seq.next("power"),
            current,
            b.consumed_mah if known else None,
            b.remaining_pct if known else None,
            b.remaining_s if known else None,
            self.hw.readings.battery_v,
        )
        self.io.publish(keys.POWER_KEY, body)

    def _publish_actuators(self, now: float) -> None:
        target, hw = self.target, self.hw
        body = tm.actuators_of_states(
            now,
            self.seq.next("actuators"),
            self.positions_m,
            target.setpoint_m or tm.NO_VECTOR,
            hw.last_states,
            hw.pectoral_angles(),
            target.target_m or tm.NO_VECTOR,
        )
        self.io.publish(keys.ACTUATORS_KEY, body)

    def _publish_fin(self, now: float) -> None:
        measured, lengths = None, None
        known = [p for p in self.positions_m if p is not None]
        if len(known) == len(self.positions_m):
            lengths = [p + float(o) for p, o in zip(known, self.geometry.limb_offset_m)]
            measured = self._estimate(lengths, now)
        else:
            self._fin_prev = None
        commanded = self.target.commanded_rpy_rad
        run = self.vehicle.experiment
        if run is not None:  # an angle the lengths do not fix goes into the report as null
            rpy = (
                None
                if measured is None
                else [None if hidden else a for a, hidden in zip(measured.rpy_rad, measured.unobservable)]
            )
            run.record(now, self.target.target_m, self.positions_m, commanded, rpy)
        self.io.publish(keys.FIN_KEY, tm.fin(now, self.seq.next("fin"), measured, commanded, lengths))

    def _estimate(self, lengths: list[float], now: float) -> PoseEstimate | None:
        """The fin pose at ``now`` (docs/mechanism.md 2.1). The three wipers were converted one after
        the other during the scan: each length is carried to ``now`` with its rate since the previous
        estimate, and its sigma gains that extrapolation's noise and the unknown instant within its
        conversion slot. Lengths that have not moved (well within their noise) reuse the last answer."""
        start, end = self._scan_s
        slot = max(end - start, 0.0) / 3.0
        times = [start + (i + 0.5) * slot for i in range(3)]
        prev, self._fin_prev = self._fin_prev, (lengths, times)
        carried, sigma = [], []
        for i in range(3):
            s0, lag = self._length_sigma_m[i], max(now - times[i], 0.0)
            if prev is not None and times[i] > prev[1][i]:
                dt = times[i] - prev[1][i]
                rate = (lengths[i] - prev[0][i]) / dt
                r = lag / dt
                var = s0 * s0 * ((1.0 + r) ** 2 + r * r) + (rate * slot) ** 2 / 12.0
            else:  # no rate yet: anything up to the actuator's speed
                rate, var = 0.0, s0 * s0 + (self.cfg.limits.speed_m_s * (lag + slot)) ** 2 / 3.0
            carried.append(lengths[i] + rate * lag)
            sigma.append(math.sqrt(var))
        last = self._fin_last
        if last is not None and all(
            abs(a - b) < FK_REUSE_SIGMA * s for a, b, s in zip(carried, last[0], sigma, strict=True)
        ):
            return last[1]
        try:
            est = self.estimator.update(carried, sigma)
        except ValueError:
            self._fin_last = None
            return None
        if not est.residual_m <= FK_ACCEPT_M:
            self._fin_last = None
            return None
        self._fin_last = (carried, est)
        return est

    def _task_failed(self, task: Any, exc: BaseException) -> None:
        """A bug, not a chip error (those are caught per read): log it, and after a failed control
        tick leave the drives off until a tick succeeds again."""
        log.error("task %s failed: %s", task.name, exc, exc_info=exc)
        if task.name == "control":
            self.hw.stop_drives()
        if task.errors in (1, 10, 100, 1000):
            self.event("critical", "task_error", f"task {task.name} failed ({task.errors}x): {exc}")

    def _on_host_stall(self, stall: Stall) -> None:
        """On the watchdog thread, once per stall."""
        self.event(
            "warning",
            "host_stall",
            f"the onboard process did not run for {stall.length_s:.2f} s (a host stall: GC, swap, SIGSTOP "
            "or a storage stall); sensor and link timeouts do not count it",
        )

    def _pause(self, timeout_s: float) -> None:
        """The schedulers' wait until their next due task (at most one period, 10 ms at the default
        rates): a plain sleep costs about half the CPU of an Event wait, and nothing but stop() needs
        to cut it short (commands have their own thread), which the loop notices after the sleep."""
        if timeout_s > 0.0 and not self._stop.is_set():
            time.sleep(min(timeout_s, MAX_PAUSE_S))

    # -- sensor thread ---------------------------------------------------------------------------
    def _run_sensors(self) -> None:
        self.hw.start_reading("sensors", self.clock.monotonic())
        try:
            self.sensors.run(self._pause, epoch_s=self._epoch_s)
        except Exception:  # noqa: BLE001 - keep the vehicle up; the control thread reports the chips stale
            log.exception("sensor thread failed")

    def _imu_tick(self, now: float) -> None:
        sample = self.hw.read_imu(now)
        measured = self.clock.monotonic()
        self.io.publish(keys.IMU_KEY, tm.imu(measured, self.seq.next("imu"), sample))
        # a calibration's sensor-thread work rides on the IMU's ticks: no wake-ups of its own when idle
        if self.calibration.session is not None and measured >= self._calibration_next_s:
            self._calibration_next_s = measured + 1.0 / CALIBRATION_HZ
            self._calibration_tick(measured)

    def _water_tick(self, now: float) -> None:
        self.hw.read_water(now)
        self._publish_environment(now)

    def _humidity_tick(self, now: float) -> None:
        self.hw.read_humidity(now)
        self._publish_environment(now)

    def _host_tick(self, now: float) -> None:
        assert self.host is not None
        sample = self.host.sample()
        self._host_sample, self._host_t_s = sample, now  # one reference swap: the control thread reads it

    def host_status(self) -> HostStatus | None:
        h = self._host_sample
        if h is None:
            return None
        flags = None if h.throttled_word is None else decode_throttled(h.throttled_word)
        return convert(
            {
                "t": round(self._host_t_s, 6),
                "cpu_temp_c": h.cpu_temp_c,
                "throttled_now": None if flags is None else _flags(flags[0]),
                "throttled_since_boot": None if flags is None else _flags(flags[1]),
                "throttled_word": h.throttled_word,
                "cpu_load_pct": h.cpu_load_pct,
                "mem_used_pct": h.mem_used_pct,
                "mem_available_mb": h.mem_available_mb,
                "disk_free_mb": None if h.disk_free_mb is None else round(h.disk_free_mb, 1),
                "disk_path": self.host_disk_path,
                "uptime_s": None if h.uptime_s is None else round(h.uptime_s, 1),
                "unavailable": h.unavailable,
            },
            HostStatus,
        )

    def _publish_environment(self, now: float) -> None:
        r = self.hw.readings
        with r.lock:
            values = (r.humidity_pct, r.temperature_c, r.ph, r.turbidity_ntu)
        self.io.publish(keys.ENVIRONMENT_KEY, tm.environment(now, self.seq.next("environment"), *values))

    # -- status, events ----------------------------------------------------------------------------
    def event(self, level: str, name: str, message: str) -> None:
        """Queue an event (any thread); the control thread publishes it. Name and message are cut to
        bounded lengths: an event never carries a hostile request's value in full."""
        if len(message) > MAX_EVENT_MESSAGE_CHARS:
            message = message[: MAX_EVENT_MESSAGE_CHARS - 1] + "…"
        self._events.put((level, name[:MAX_EVENT_NAME_CHARS], message))

    def _flush_events(self, now: float) -> None:
        with self._events_lock:
            self._flush_events_locked(now)

    def _flush_events_locked(self, now: float) -> None:
        if self._events.empty():  # the usual tick: no exception raised and caught
            return
        while True:
            try:
                level, name, message = self._events.get_nowait()
            except queue.Empty:
                return
            log.log(logging.WARNING if level != "info" else logging.INFO, "%s: %s", name, message)
            body = tm.event(now, self.seq.next("events"), cast(Level, level), name, message)
            self.io.publish(keys.EVENTS_KEY, body)

    def status_body(self, now: float) -> Status:
        """The status record as of ``now`` (call under the state lock)."""
        veh, hw = self.vehicle, self.hw
        stations, stations_total = self.io.stations()
        return reports.status(
            now,
            self.seq.next("status"),
            mode=veh.mode,
            armed=veh.armed,
            parking=veh.parking_until_s is not None,
            failsafe=self.actions.reason,
            alarms=self.failsafes.alarms,
            sensors=hw.sensor_states(now),
            health=hw.health,
            pilot=self.pilot.pilot,
            stations=stations,
            loops=[*self.control.stats(), *self.sensors.stats()],
            cpu_fraction=self.control.cpu_fraction(),
            fake=self.hw.simulated,
            uptime_s=now - self.started_s,
            experiment=self.experiments.status(veh, now),
            recording="off" if self.recorder is None else self.recorder.state,
            host=self.host_status(),
            host_stalls=self.stall_watch.summary(),
            recording_commands=None if self.recorder is None else self.recorder.command_counts(),
            checklist=self.checklist.status(now),
            stations_total=stations_total,
            requests=self.io.admission.counts(),
            camera="off" if self.camera is None else self.camera.state,
            calibration=self.calibration.status(),
        )

    def _publish_status(self, now: float) -> None:
        with self._lock:
            body = self.status_body(now)
        self.io.publish(keys.STATUS_KEY, body)

    # -- queries ---------------------------------------------------------------------------------
    def _run_commands(self) -> None:
        """The command thread: the admitted queries, by priority (onboard/admission.py)."""
        admission = self.io.admission
        while not self._stop.is_set():
            item = admission.next(0.2)
            if item is not None:
                self._serve(item)

    def _serve(self, item: Inbound) -> None:
        """Exactly one reply, whatever happens: a request that breaks the code gets a refusal too."""
        now = self.clock.monotonic()
        raw = item.payload
        try:
            body = self._answer(item, raw, now)
        except Exception as exc:  # noqa: BLE001 - a bug must not leave the querier without a reply
            log.exception("serving %s failed", item.key)
            body = {"ok": False, "error": f"internal error serving {item.key}: {type(exc).__name__}"}
        if isinstance(body, Deferred):  # the recordings worker replies, and records the command
            assert self.recordings is not None  # Commands defers only when the vehicle records
            refused = self.recordings.submit(item, body.request)
            if refused is None:
                self.io.admission.pilot = self.pilot.pilot
                return
            body = refused
        try:
            self.io.reply(item, body)
        except Exception as exc:  # noqa: BLE001 - the querier went away; nothing else to do
            self.io.admission.note_unanswered()
            log.warning("reply on %s failed: %s", item.key, exc)
        self.io.admission.pilot = self.pilot.pilot  # the pilot's next requests take the first lane
        if self.recorder is not None and item.kind == "cmd":
            # bounded there, per source: the station the login decided, else the payload's (docs/links.md)
            self.recorder.record_command(item.key, raw, body, now, source=item.station)
        self._flush_events(now)

    def _answer(self, item: Inbound, raw: bytes | None, now: float) -> Any:
        if item.kind == "info":  # the same every time: built and encoded once
            if self._info_bytes is None:
                self._info_bytes = encode(self.info())
            return self._info_bytes
        with self._lock:
            if item.kind == "cmd":
                return self.handle_command(item.name, raw, now, item.station)
            assert item.handler is not None  # ZenohIO.add_queryable always gives one
            return item.handler(raw)

    def handle_command(
        self, name: str, raw: bytes | None, now: float, key_station: str | None = None
    ) -> Struct:
        # cmd/clear judges each alarm's cause as of now (a heartbeat just sent ends link_lost's)
        inputs = self._failsafe_inputs(now) if name == "clear" else None
        ctx = Context(now, list(self.positions_m), self.actions.reason, inputs)
        reply = self.commands.handle(name, raw, ctx, key_station)
        if isinstance(reply, ClearReply):
            self.actions = self.failsafes.actions()  # what the cleared alarm enforced stops now
            # on the vehicle too, not at the next control tick: its neutral hold is what refuses motion
            # commands, and the pilot's next one may come within the same 10 ms
            self._apply_actions(now)
        if isinstance(reply, ChecklistReport) and reply.state != "running":
            self._publish_checklist(now)  # a run publishes from _start_checklist
        singular = reply.singularity if isinstance(reply, (PoseReply, GaitReply)) else None
        if singular is not None and (singular.near or singular.shifted):
            self.event("warning", "singularity", f"cmd/{name}: {singular.message}")
        return reply

    def _start_experiment(self, name: str, options: dict[str, Any], ctx: Context) -> dict[str, Any]:
        return self.experiments.start(self.vehicle, name, options, ctx.now_s, self.event)

    def _publish_report(self, body: dict[str, Any]) -> dict[str, Any]:
        t_s, seq = round(self.clock.monotonic(), 6), self.seq.next("experiment_report")
        stamped = {"t": t_s, "seq": seq, **body}
        self.io.publish(keys.EXPERIMENT_REPORT, convert(stamped, ExperimentReport))
        return stamped

    def info(self) -> Info:
        veh = self.vehicle
        return reports.info(
            vehicle_id=self.vehicle_id,
            fake=self.hw.simulated,
            cfg=self.cfg,
            geometry=self.geometry,
            workspace_m=(veh.lo_m, veh.hi_m),
            neutral_strokes_m=veh.neutral_m,
            gait_ranges=self.gait_ranges,
            pose_ranges=self.pose_ranges,
            workspace=veh.workspace.to_dict(),
            experiments=self.experiments.info(),
            streams=self.stream_rates_hz(),
            requests=self.io.limits,
            security={"identity": "login" if self.io.logins else "payload", "session": self.io.zid},
            camera=self.cfg.camera,
            recordings=None if self.recordings is None else self.recordings.limits,
            compiled=compiled_modules(),
        )

    def stream_rates_hz(self) -> dict[str, float | None]:
        return reports.stream_rates_hz(self.cfg.rates, self._every_actuators, self._every_fin)

    # -- lifetime --------------------------------------------------------------------------------
    def run(self) -> None:
        """Until :meth:`stop`; then drives off, pectorals neutral."""
        tune_runtime()
        now = self.clock.monotonic()
        for h in self.hw.health.values():  # start-up grace: stale counts from now, not from the probe
            if h.present:
                h.last_ok_s = now
        if self.clock is SYSTEM_CLOCK:  # a virtual clock's test beats the watch itself
            start_watchdog(self.stall_watch, self._stop)
        # both loops' phases count from here (_add_tasks), a little ahead so that both threads are
        # running by then and each loop starts with its first task (the first status after a tick)
        self._epoch_s = self.clock.monotonic() + START_LEAD_S
        self._sensor_thread.start()
        self._command_thread.start()
        self.hw.start_reading("control", self.clock.monotonic())
        try:
            self.control.run(self._pause, epoch_s=self._epoch_s)
        finally:
            self._stop.set()
            self.sensors.stop()
            self._sensor_thread.join(timeout=2.0)
            self._command_thread.join(timeout=2.0)
            if self.recordings is not None:
                self.recordings.close()
            self.hw.stop_drives()

    def stop(self) -> None:
        """Thread-safe (signal handlers)."""
        self.control.stop()
        self._stop.set()
        self.sensors.stop()


def tune_runtime() -> None:
    """Before the loop threads start (they inherit the timer slack):

    - timer slack 1 us on Linux (prctl; the default 50 us lands every wait up to 50 us late);
    - everything allocated at start-up (modules, config, drivers) moved out of the collector's
      generations (``gc.freeze``), so a full collection in flight scans only what the loop made and
      stays short instead of pausing the loop for milliseconds.
    """
    if sys.platform.startswith("linux"):
        try:
            ctypes.CDLL(None, use_errno=True).prctl(PR_SET_TIMERSLACK, TIMER_SLACK_NS, 0, 0, 0)
        except (OSError, AttributeError):  # no libc symbol: keep the default slack
            pass
    gc.collect()
    gc.freeze()


def _flags(t: Any) -> dict[str, bool]:
    return {
        "under_voltage": t.under_voltage,
        "freq_capped": t.freq_capped,
        "throttled": t.throttled,
        "soft_temp_limit": t.soft_temp_limit,
    }


def _length_sigmas_m(cfg: Config) -> list[float]:
    """Each limb length's sigma from its wiper calibration (docs/mechanism.md 2.1)."""
    inv = cfg.inventory
    lsb_v = inv.adc_fsr_v / 32768.0
    return [
        length_sigma_m(inv.wiper_noise_v, lsb_v, hi - lo, inv.stroke_m)
        for lo, hi in zip(inv.wiper_retracted_v, inv.wiper_extended_v, strict=True)
    ]


def _experiments(vehicle: Vehicle) -> ex.Experiments:
    checks = ex.Checks(
        vehicle.geometry,
        vehicle.lo_m,
        vehicle.hi_m,
        vehicle.limits.speed_m_s,
        vehicle.gait_refusal,
        vehicle.pose_refusal,
        vehicle.workspace,
    )
    return ex.Experiments(checks, vehicle.neutral_m)
