"""Failsafes: each one a latched alarm with an action, an event when raised, and a documented default.

An alarm is *raised* when its cause appears, published in ``status.alarms`` and as one ``events``
message; it stays *latched* after the cause is gone until ``cmd/clear`` names it, and clearing is
refused while the cause is still present. The actions of all latched alarms combine into one
:class:`Actions` the vehicle applies every tick. Defaults (``protocol.config.FailsafeConfig``) are listed
in docs/protocol.md.
"""

from __future__ import annotations

import functools
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass

from msgspec import Struct

from onboard.host import UNDER_VOLTAGE, HostSample
from protocol.config import FailsafeConfig

EventSink = Callable[[str, str, str], None]  # (level, name, message)
Message = Callable[[], str]  # built only when the cause is present: most ticks nothing is wrong

NONE, NEUTRAL, DISARM, CUT = "none", "neutral", "neutral+disarm", "cut drive"
DRIVE_CHIPS = ("ads1115_1", "pca9685_hbridge")  # the chips the position loop cannot run without


@dataclass
class Alarm:
    name: str
    level: str  # warning / critical
    action: str
    message: str
    raised_s: float
    active: bool = True  # the cause is present now


# Actions and Inputs are built every control tick: frozen msgspec Structs, untracked by the garbage
# collector, cost a twentieth of a frozen dataclass to construct (0.2 against 5 us here).
class Actions(Struct, frozen=True, gc=False):
    neutral: bool = False  # fin and pectorals to neutral, motion commands refused
    disarm: bool = False  # disarm (after parking at neutral)
    disarm_now: bool = False  # disarm at once (link lost beyond the disarm timeout)
    cut_drive: frozenset[int] = frozenset()  # limbs whose drive is cut
    reason: str | None = None  # the leading failsafe, for status.failsafe


NO_ACTIONS = Actions()  # what every tick without a latched alarm returns: built once


class Inputs(Struct, frozen=True, gc=False):
    """What the monitor looks at each tick (None = not known)."""

    now_s: float
    armed: bool
    link_silence_s: float | None = None
    humidity_pct: float | None = None
    humidity_t_s: float | None = None
    battery_pct: float | None = None
    battery_v: float | None = None
    battery_cells: int = 3
    sensors: dict[str, str] = {}  # name -> ok/stale/fault/absent (msgspec copies an empty default)
    stalled: tuple[bool, ...] = ()
    duty_limited: tuple[bool, ...] = ()
    overrun_fraction: float = 0.0
    host: HostSample | None = None  # the Pi itself, sampled at 1 Hz


class Failsafes:
    def __init__(self, cfg: FailsafeConfig, events: EventSink) -> None:
        self.cfg = cfg
        self._emit = events
        self.alarms: dict[str, Alarm] = {}
        self._humidity: deque[tuple[float, float]] = deque()  # (t_s, pct), last 60 s
        self._link_disarmed = False
        self._host_seen: HostSample | None = None  # the last sample judged
        self._leak_seen: tuple[float, float] | None = None  # the last reading judged, and its limits
        self._leak_cfg: FailsafeConfig | None = None

    # -- raising and clearing ----------------------------------------------------------------
    def _cause(
        self, name: str, present: bool, now_s: float, level: str, action: str, message: Message
    ) -> None:
        alarm = self.alarms.get(name)
        if present and alarm is None:
            text = message()
            self.alarms[name] = Alarm(name, level, action, text, now_s)
            self._emit(level, name, text)
        elif alarm is not None:
            alarm.active = present
            if present:
                alarm.message = message()

    def clear(
        self, name: str, now: Inputs | None = None, *, release_stall: Callable[[int], None] | None = None
    ) -> str:
        """Clear a latched alarm; raises ValueError (the reply's reason) when it cannot be cleared.

        ``now``, when given, is judged first, so a cause that has just gone (a heartbeat that ended
        ``link_lost``) does not block the clear. A stall's cause is the actuator's own latch: clearing
        ``stall_N`` releases it through ``release_stall(N - 1)``."""
        if now is not None:
            self.update(now)
        limb = _stall_limb(name)
        if limb is not None and release_stall is not None and name in self.alarms:
            release_stall(limb)
            self.alarms[name].active = False
        alarm = self.alarms.get(name)
        if alarm is None:
            latched = ", ".join(sorted(self.alarms)) or "none"
            raise ValueError(f"no latched alarm {name!r} (latched: {latched})")
        if alarm.active:
            raise ValueError(f"alarm {name!r} cannot be cleared while its cause is present: {alarm.message}")
        del self.alarms[name]
        if name == "link_lost":
            self._link_disarmed = False
        self._emit("info", f"{name}_cleared", f"alarm {name} cleared")
        return name

    def names(self) -> list[str]:
        return sorted(self.alarms)

    # -- evaluation --------------------------------------------------------------------------
    def update(self, x: Inputs) -> Actions:
        self._link(x)
        self._leak(x)
        self._battery(x)
        self._sensors(x)
        self._stalls(x)
        self._duty(x)
        self._overrun(x)
        self._host(x)
        return self._actions()

    def _link(self, x: Inputs) -> None:
        """Raised only while armed (like ArduSub's GCS failsafe); stays active until heartbeats resume."""
        cfg = self.cfg
        silence = x.link_silence_s if x.link_silence_s is not None else 0.0  # never heard: not silent
        silent = x.link_silence_s is not None and silence >= cfg.link_neutral_s
        if "link_lost" not in self.alarms and not (x.armed and silent):
            return
        self._cause(
            "link_lost",
            silent,
            x.now_s,
            "critical",
            NEUTRAL,
            lambda: f"no pilot heartbeat for {silence:.1f} s",
        )
        if silent and silence >= cfg.link_disarm_s and not self._link_disarmed:
            self._link_disarmed = True
            self._emit("critical", "link_lost_disarm", f"no pilot heartbeat for {silence:.1f} s: disarming")

    def _leak(self, x: Inputs) -> None:
        if x.humidity_pct is None or x.humidity_t_s is None:
            return
        # The cause is a function of the reading (its value, its time) and the limits alone: judged once
        # per reading (every 2 s), not every tick. A latched alarm keeps its state and text meanwhile,
        # and a clear in between is refused while the cause is present, so nothing else can change.
        seen = (x.humidity_t_s, x.humidity_pct)
        if seen == self._leak_seen and self.cfg is self._leak_cfg:
            return
        self._leak_seen, self._leak_cfg = seen, self.cfg
        if not self._humidity or x.humidity_t_s > self._humidity[-1][0]:
            self._humidity.append((x.humidity_t_s, x.humidity_pct))
        while self._humidity and self._humidity[0][0] < x.humidity_t_s - 60.0:
            self._humidity.popleft()
        rate = self.humidity_rise_pct_per_min()
        high = x.humidity_pct > self.cfg.leak_humidity_pct
        rising = rate is not None and rate > self.cfg.leak_rise_pct_per_min

        def msg() -> str:
            if high:
                return f"humidity {x.humidity_pct:.1f} % above {self.cfg.leak_humidity_pct:.1f} %"
            return f"humidity rising {rate or 0.0:.1f} %/min (limit {self.cfg.leak_rise_pct_per_min:.1f})"

        self._cause("leak", high or rising, x.now_s, "critical", DISARM, msg)

    def humidity_rise_pct_per_min(self) -> float | None:
        """Slope between the oldest and newest readings of the last minute (needs >= 4 s apart)."""
        if len(self._humidity) < 2:
            return None
        (t0, h0), (t1, h1) = self._humidity[0], self._humidity[-1]
        if t1 - t0 < 4.0:
            return None
        return (h1 - h0) / (t1 - t0) * 60.0

    def _battery(self, x: Inputs) -> None:
        """Two stages, each on charge (coulomb count) or pack voltage, whichever says so first."""
        if x.battery_pct is None and x.battery_v is None:
            return
        cfg = self.cfg
        self._battery_stage(
            x, "battery_low", "warning", NONE, cfg.battery_warning_pct, cfg.battery_warning_cell_v
        )
        self._battery_stage(
            x, "battery_critical", "critical", DISARM, cfg.battery_critical_pct, cfg.battery_critical_cell_v
        )

    def _battery_stage(
        self, x: Inputs, name: str, level: str, action: str, pct_limit: float, cell_v: float
    ) -> None:
        volts_limit = cell_v * x.battery_cells
        low_pct = x.battery_pct is not None and x.battery_pct < pct_limit
        low_v = x.battery_v is not None and x.battery_v < volts_limit
        if not (low_pct or low_v) and name not in self.alarms:
            return  # the usual tick: nothing to raise or update

        def msg() -> str:
            reasons = []
            if low_pct:
                reasons.append(f"charge {x.battery_pct:.0f} % below {pct_limit:.0f} %")
            if low_v:
                reasons.append(f"pack {x.battery_v:.2f} V below {volts_limit:.2f} V")
            return "battery " + "; ".join(reasons or ["ok"])

        self._cause(name, low_pct or low_v, x.now_s, level, action, msg)

    def _sensors(self, x: Inputs) -> None:
        alarms = self.alarms
        for name, state in x.sensors.items():
            bad = state == "stale" or state == "fault"
            if not bad and not alarms:
                continue  # the usual tick: nothing to raise or update
            alarm = _SENSOR_ALARMS.get(name) or _sensor_alarm(name)
            if not bad and alarm not in alarms:
                continue
            # Without limb positions (ADS1115 #1) or H-bridges the position loop cannot run: drives cut.
            action = CUT if name in DRIVE_CHIPS else NONE
            level = "critical" if name in DRIVE_CHIPS else "warning"

            def message(name: str = name, state: str = state) -> str:
                return f"sensor {name} is {state}"

            self._cause(alarm, bad, x.now_s, level, action, message)

    def _stalls(self, x: Inputs) -> None:
        if not self.alarms and True not in x.stalled:
            return  # the usual tick: nothing to raise or update
        for i, stalled in enumerate(x.stalled):
            name = _STALL[i] if i < len(_STALL) else f"stall_{i + 1}"
            if stalled or name in self.alarms:

                def stall_message(i: int = i) -> str:
                    return f"limb {i + 1} stalled: driven without moving; drive cut"

                self._cause(name, stalled, x.now_s, "critical", CUT, stall_message)

    def _duty(self, x: Inputs) -> None:
        """The L16's own 20 % duty-cycle guard has cut a drive (it resumes by itself at 15 %)."""
        if not self.alarms and True not in x.duty_limited:
            return  # the usual tick: nothing to raise or update
        for i, limited in enumerate(x.duty_limited):
            name = _DUTY[i] if i < len(_DUTY) else f"duty_{i + 1}"
            if limited or name in self.alarms:

                def duty_message(i: int = i) -> str:
                    return f"limb {i + 1} over the L16's duty cycle: drive paused until it has rested"

                self._cause(name, limited, x.now_s, "warning", NONE, duty_message)

    def _overrun(self, x: Inputs) -> None:
        frac = self.cfg.overrun_fraction
        over = x.overrun_fraction > frac
        if not over and "loop_overrun" not in self.alarms:
            return  # the usual tick: nothing to raise or update
        self._cause(
            "loop_overrun",
            over,
            x.now_s,
            "warning",
            NONE,
            lambda: f"{x.overrun_fraction * 100:.0f} % of scheduler ticks late (limit {frac * 100:.0f} %)",
        )

    def _host(self, x: Inputs) -> None:
        """The Pi: SoC temperature (two stages), under-voltage (now, or seen since the last sample by the
        firmware's sticky bit), memory and the recording volume's free space. Judged once per sample."""
        h = x.host
        if h is None or h is self._host_seen:
            return
        last, self._host_seen = self._host_seen, h
        cfg = self.cfg
        temp = h.cpu_temp_c
        for name, level, action, limit in (
            ("host_temp_high", "warning", NONE, cfg.host_temp_warning_c),
            ("host_temp_critical", "critical", DISARM, cfg.host_temp_critical_c),
        ):
            self._cause(
                name,
                temp is not None and temp >= limit,
                x.now_s,
                level,
                action,
                functools.partial(_host_temp_message, temp, limit),
            )
        word = h.throttled_word
        new_brownout = (
            word is not None
            and last is not None
            and last.throttled_word is not None
            and bool(word & UNDER_VOLTAGE << 16)
            and not last.throttled_word & UNDER_VOLTAGE << 16
        )
        now_low = word is not None and bool(word & UNDER_VOLTAGE)
        self._cause(
            "under_voltage",
            now_low or new_brownout,
            x.now_s,
            "warning",
            NONE,
            lambda: "Pi supply under-voltage " + ("now" if now_low else "seen since the last sample"),
        )
        mem = h.mem_used_pct
        self._cause(
            "host_memory",
            mem is not None and mem >= cfg.host_mem_warning_pct,
            x.now_s,
            "warning",
            NONE,
            lambda: f"Pi RAM {mem:.0f} % used (limit {cfg.host_mem_warning_pct:.0f} %)",
        )
        free = h.disk_free_mb
        for name, level, limit in (
            ("disk_low", "warning", cfg.host_disk_warning_mb),
            ("disk_critical", "critical", cfg.host_disk_critical_mb),
        ):
            self._cause(
                name,
                free is not None and free < limit,
                x.now_s,
                level,
                NONE,
                functools.partial(_disk_message, free, limit),
            )

    def actions(self) -> Actions:
        """What the latched alarms enforce (as :meth:`update` returns, without judging causes)."""
        return self._actions()

    def _actions(self) -> Actions:
        if not self.alarms and not self._link_disarmed:
            return NO_ACTIONS
        neutral = disarm = False
        cut: set[int] = set()
        reason: str | None = None
        for alarm in _by_severity(self.alarms.values()):
            if alarm.action == NONE:
                continue
            reason = reason or f"{alarm.name}: {alarm.message}"
            neutral = True
            disarm = disarm or alarm.action == DISARM
            if alarm.action == CUT:
                cut |= _limbs_of(alarm.name)
        return Actions(neutral, disarm, self._link_disarmed, frozenset(cut), reason)


_STALL = tuple(f"stall_{i + 1}" for i in range(3))
_DUTY = tuple(f"duty_{i + 1}" for i in range(3))
_SENSOR_ALARMS: dict[str, str] = {}


def _host_temp_message(temp_c: float | None, limit_c: float) -> str:
    return f"Pi SoC at {temp_c or 0.0:.1f} C (limit {limit_c:.0f} C)"


def _disk_message(free_mb: float | None, limit_mb: float) -> str:
    return f"recording volume {free_mb or 0.0:.0f} MB free (limit {limit_mb:.0f} MB)"


def _sensor_alarm(name: str) -> str:
    alarm = _SENSOR_ALARMS[name] = f"sensor_{name}"
    return alarm


def _by_severity(alarms: Iterable[Alarm]) -> list[Alarm]:
    rank = {DISARM: 0, CUT: 1, NEUTRAL: 2, NONE: 3}
    return sorted(alarms, key=lambda a: (rank[a.action], a.raised_s))


def _limbs_of(name: str) -> set[int]:
    if name.startswith("stall_"):
        return {int(name.removeprefix("stall_")) - 1}
    return {0, 1, 2}  # a drive chip: every limb


def _stall_limb(name: str) -> int | None:
    """0-based limb of a ``stall_N`` alarm, else None."""
    if name.startswith("stall_") and name[6:].isdigit():
        return int(name[6:]) - 1
    return None
