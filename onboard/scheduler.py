"""A single-thread rate scheduler: each task at its own period, measured.

Every task has a period and a next due time. The loop runs whatever is due, then waits until the next
due time through a ``wait(timeout_s)`` hook (the service sleeps there; commands have their own
thread, so nothing needs to cut the wait short but a stop). For each task it measures the
achieved rate, the start lateness (jitter) and overruns (a task that fell a whole period behind);
for the process it measures CPU time per second of wall time. Figures cover the last ``window_s``.

The loop runs on one thread, but :meth:`stats` and :meth:`overrun_fraction` are read from another
(the control thread reports the sensor thread's scheduler in ``status``): the measurement deques are
touched only under ``_lock``, or iterating one while the loop appends raises "deque mutated during
iteration".
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from itertools import islice
from operator import attrgetter

from drivers.clock import SYSTEM_CLOCK, Clock

MIN_TICKS_FOR_OVERRUN = 50
_DUE = attrgetter("next_due_s")


@dataclass
class Task:
    name: str
    period_s: float
    run: Callable[[float], None]  # called with the scheduled time's "now" (clock seconds)
    next_due_s: float = 0.0
    starts: deque[float] = field(default_factory=deque)  # start times in the window
    late_s: deque[float] = field(default_factory=lambda: deque(maxlen=2000))
    duration_s: deque[float] = field(default_factory=lambda: deque(maxlen=2000))
    overruns: int = 0
    runs: int = 0
    errors: int = 0
    last_error: str = ""


@dataclass(frozen=True)
class TaskStats:
    name: str
    target_hz: float
    achieved_hz: float
    jitter_p50_ms: float
    jitter_p99_ms: float
    duration_p99_ms: float
    overruns: int
    errors: int = 0


def percentile(values: list[float], q: float) -> float:
    """Nearest-rank percentile of a non-empty list, q in 0..100."""
    if not values:
        return 0.0
    ordered = sorted(values)
    k = min(len(ordered) - 1, max(0, int(round(q / 100.0 * (len(ordered) - 1)))))
    return ordered[k]


class Scheduler:
    def __init__(self, clock: Clock = SYSTEM_CLOCK, *, window_s: float = 1.0) -> None:
        self.clock = clock
        self.window_s = window_s
        self.tasks: list[Task] = []
        self._cpu0 = time.process_time()
        self._wall0 = clock.monotonic()
        self._cpu_samples: deque[tuple[float, float]] = deque()  # (wall, cpu)
        self._late_ticks: deque[tuple[float, bool]] = deque()
        self._late_count = 0  # late starts in _late_ticks, kept as a running count (read every tick)
        self.stopped = False
        self.on_error: Callable[[Task, BaseException], None] | None = None  # None: exceptions propagate
        self._phase: dict[str, float] = {}
        self._lock = threading.Lock()  # the measurement deques: the loop's thread vs stats() readers
        # (since_s, now_s) -> seconds the whole process was paused (onboard/hoststall.py): a start made
        # late by a host stall is an overrun in the counts, but not in overrun_fraction's alarm share
        self.stalled_s: Callable[[float, float], float] | None = None

    def add(self, name: str, rate_hz: float, run: Callable[[float], None], *, phase_s: float = 0.0) -> Task:
        if rate_hz <= 0:
            raise ValueError(f"task {name}: rate must be positive, got {rate_hz} Hz")
        task = Task(name, 1.0 / rate_hz, run, next_due_s=self.clock.monotonic() + phase_s)
        self._phase[name] = phase_s
        self.tasks.append(task)
        return task

    def restart(self, epoch_s: float | None = None) -> None:
        """Every task due again at ``epoch_s`` (default: now) plus its phase, or at the first of its
        periods after that which is not in the past: the time spent starting up is not an overrun.

        Two schedulers given the same epoch keep their tasks' phases against each other: the service's
        control and sensor threads wake at different moments of the period, so that neither wakes
        while the other holds the interpreter lock (docs/performance.md, "Session 5 changes")."""
        now = self.clock.monotonic()
        base = now if epoch_s is None else epoch_s
        for t in self.tasks:
            due = base + self._phase.get(t.name, 0.0)
            if due < now:
                due += t.period_s * math.ceil((now - due) / t.period_s)
            t.next_due_s = due

    def run(self, wait: Callable[[float], None], *, epoch_s: float | None = None) -> None:
        """Run until :meth:`stop`, from :meth:`restart` (``epoch_s``); ``wait(timeout_s)`` sleeps until the
        next due time."""
        self.restart(epoch_s)
        while not self.stopped:
            self.run_due()
            if self.stopped:
                break
            timeout = min(t.next_due_s for t in self.tasks) - self.clock.monotonic()
            wait(max(0.0, timeout))

    def stop(self) -> None:
        self.stopped = True

    def run_due(self) -> None:
        monotonic = self.clock.monotonic
        for task in sorted(self.tasks, key=_DUE):
            now = monotonic()
            if now < task.next_due_s:
                continue
            self._run_one(task, now)

    def _run_one(self, task: Task, now: float) -> None:
        late = now - task.next_due_s
        behind = late >= task.period_s
        alarming = behind and not (self.stalled_s is not None and self.stalled_s(task.next_due_s, now) > 0.0)
        with self._lock:
            task.late_s.append(late)
            task.starts.append(now)
            task.runs += 1
            self._late_ticks.append((now, alarming))
            self._late_count += alarming
        if behind:
            task.overruns += 1
            # Skip the missed slots instead of bursting, and stay on the task's own grid: restarting
            # from "now" would lose its phase against the other tasks of the thread for good (a 10 Hz
            # task would then keep landing inside the 100 Hz tick and wait for it, every time).
            task.next_due_s += task.period_s * (int(late // task.period_s) + 1)
        else:
            task.next_due_s += task.period_s
        try:
            task.run(now)
        except Exception as exc:  # noqa: BLE001 - one failing run must not stop every other task
            task.errors += 1
            task.last_error = f"{type(exc).__name__}: {exc}"
            if self.on_error is None:
                raise
            self.on_error(task, exc)
        with self._lock:
            task.duration_s.append(self.clock.monotonic() - now)
            self._trim(task, now)

    def _span_s(self, task: Task) -> float:
        """The rate window: at least ``window_s`` and three periods (a 0.5 Hz task needs 6 s)."""
        return max(self.window_s, 3.0 * task.period_s)

    def _trim(self, task: Task, now: float) -> None:
        """Drop samples older than the window (caller holds ``_lock``)."""
        starts, oldest_s = task.starts, now - self._span_s(task)
        while starts and starts[0] < oldest_s:
            starts.popleft()
        ticks, oldest_s = self._late_ticks, now - self.window_s
        while ticks and ticks[0][0] < oldest_s:
            self._late_count -= ticks.popleft()[1]

    # -- measurements ------------------------------------------------------------------------
    def stats(self) -> list[TaskStats]:
        """Safe from any thread: copies each task's samples under the lock, computes outside it."""
        now = self.clock.monotonic()
        out = []
        for t in self.tasks:
            oldest_s = now - self._span_s(t)
            with self._lock:
                recent = [s for s in t.starts if s >= oldest_s]
                n = max(1, len(recent))  # the newest n samples, without copying the whole history
                late = list(islice(reversed(t.late_s), n))
                dur = list(islice(reversed(t.duration_s), n))
            late_ms = [x * 1e3 for x in late]
            dur_ms = [x * 1e3 for x in dur]
            achieved = (len(recent) - 1) / (recent[-1] - recent[0]) if len(recent) >= 2 else 0.0
            out.append(
                TaskStats(
                    t.name,
                    1.0 / t.period_s,
                    achieved,
                    percentile(late_ms, 50),
                    percentile(late_ms, 99),
                    percentile(dur_ms, 99),
                    t.overruns,
                    t.errors,
                )
            )
        return out

    def overrun_fraction(self) -> float:
        """Share of task starts in the window that were a whole period late (0 below 50 starts: the
        first moments after start-up say nothing about the loop)."""
        with self._lock:
            n, late = len(self._late_ticks), self._late_count
        if n < MIN_TICKS_FOR_OVERRUN:
            return 0.0
        return late / n

    def cpu_fraction(self) -> float:
        """CPU seconds of this process per wall second over the window (1.0 = one core)."""
        wall, cpu = self.clock.monotonic(), time.process_time()
        self._cpu_samples.append((wall, cpu))
        while len(self._cpu_samples) > 2 and self._cpu_samples[1][0] < wall - self.window_s:
            self._cpu_samples.popleft()
        w0, c0 = self._cpu_samples[0]
        if wall - w0 <= 0:
            return 0.0
        return (cpu - c0) / (wall - w0)
