"""The onboard service at its default rates in fake mode: CPU, loop jitter and achieved rates.

Runs the real service (simulated bus and world, Zenoh on a loopback port, nobody subscribed) for
``--seconds`` and prints:

- CPU seconds per second of service time, as % of one core:
  * whole process (service threads, Zenoh's threads and the simulated chips);
  * the simulated hardware (time inside the fake bus calls, by thread CPU time, plus the BNO055 UART
    emulator thread), which on the vehicle is silicon;
  * the service itself = whole process - simulated hardware - the cost of measuring the bus calls
    (calibrated in the same process);
  * per thread (scheduler run time from /proc/self/task/*/schedstat), so Zenoh's own threads show;
  * the Pi 3B+ estimate: a fixed pure-Python workload (bench/pi.py, n-body) is timed first in this
    process, and the service's figure is scaled by its ratio to the published Pi time (range and
    source in docs/performance.md);
  * baselines from a second Python process holding a Zenoh session configured the same way: idle over
    the same window (Zenoh's own idle cost), then running a bare 100 Hz sleep loop for 2 s (what
    merely waking up on time costs on this machine now; on a VM it is not small).
- per task: target and achieved rate, start lateness (jitter) p50/p99/max and run time p50/p99;
  the service's own CPU per task (thread CPU around each run, less the simulated bus inside it) and
  outside the tasks; with ``--breakdown``, the parts of the ticks (wiper scan, FK, each message...).
- garbage collections during the run, and the load average (other work on the machine);
- which of the project's modules run compiled (the optional mypyc build, docs/performance.md), if any.

``--load N`` runs N busy processes beside the service (a loaded machine); ``--nice`` / ``--fifo`` run
the loop threads at a higher priority, as a systemd unit's ``Nice=`` / ``CPUSchedulingPolicy=fifo``
would (needs CAP_SYS_NICE). CPU figures vary by +-15 % between runs on a shared VM: compare runs
made one after the other, and several of them.

Aim (issue 13): the service itself at most 3 % of one core here (about 25 % of a Pi 3B+ core), p99
jitter under 1 ms on a quiet machine; the whole process, simulated chips included, under 8 %.

``--gait HZ`` arms the vehicle and flaps the tuna gait instead (the fin moving, the loops driving).

    python bench/loop.py --seconds 10 [--breakdown] [--load 2] [--fifo 10] [--gait 0.2] [--profile]
"""

from __future__ import annotations

import argparse
import cProfile
import gc
import json
import math
import os
import pstats
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, cast

import msgspec

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench._util import free_port  # noqa: E402
from bench.pi import Calibration, calibrate, describe  # noqa: E402
from onboard.compiled import compiled_modules  # noqa: E402
from onboard.compiled import describe as describe_compiled  # noqa: E402
from onboard.fake_wiring import FakeWiring  # noqa: E402
from onboard.scheduler import percentile  # noqa: E402
from onboard.service import Service  # noqa: E402
from onboard.zenoh_io import ZenohIO  # noqa: E402
from protocol.config import Config  # noqa: E402
from protocol.zconfig import build_config  # noqa: E402

BUS_CALLS = (
    "read_byte",
    "write_byte",
    "read_byte_data",
    "write_byte_data",
    "read_word_data",
    "write_word_data",
    "read_i2c_block_data",
    "write_i2c_block_data",
    "i2c_rdwr",
)
CLK_TCK = os.sysconf("SC_CLK_TCK")


def thread_cpu_s(tid: int | str) -> float:
    """CPU time of one thread of this process (0 if it has gone): the scheduler's own run time in ns
    (/proc/<tid>/schedstat), else utime + stime in clock ticks (10 ms: a thread that wakes for a few
    microseconds now and then gets whole ticks charged, or none)."""
    try:
        return int(Path(f"/proc/self/task/{tid}/schedstat").read_text().split()[0]) / 1e9
    except (OSError, ValueError, IndexError):
        pass
    try:
        fields = Path(f"/proc/self/task/{tid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def threads_cpu_s() -> dict[int, float]:
    return {int(tid): thread_cpu_s(tid) for tid in os.listdir("/proc/self/task")}


def thread_wakes(tid: int | str) -> int:
    """Voluntary context switches of one thread: each sleep, wait or blocking read it made (0 if gone)."""
    try:
        for line in Path(f"/proc/self/task/{tid}/status").read_text().splitlines():
            if line.startswith("voluntary_ctxt_switches:"):
                return int(line.split()[1])
    except (OSError, ValueError):
        pass
    return 0


def threads_wakes() -> dict[int, int]:
    return {int(tid): thread_wakes(tid) for tid in os.listdir("/proc/self/task")}


class SimCpu:
    """CPU spent by the simulation, which the vehicle does not run: time inside the fake bus's calls
    (thread CPU time, so waits do not count) plus the UART emulator thread's CPU (from /proc).
    Timing a call costs two thread-CPU clock reads; ``overhead_s`` is that cost, calibrated here."""

    def __init__(self, wiring: FakeWiring) -> None:
        self.bus_s = 0.0
        self.calls = 0
        self.bus_by_thread: dict[int, float] = {}  # thread ident -> bus CPU s (per-task figures)
        for inner in wiring.fake.buses:  # the main bus and the AM2320's own
            for name in BUS_CALLS:
                setattr(inner, name, self._timed(getattr(inner, name)))
        uart = wiring.fake.bno055_uart
        thread = getattr(uart, "_thread", None)
        self.uart_tid: int | None = getattr(thread, "native_id", None)
        self.per_call_outside_s = self._calibrate()
        self.calls = 0
        self.bus_s = 0.0
        self.uart0_s = self.uart_s()

    def _timed(self, fn: Callable[..., Any]) -> Callable[..., Any]:
        clock = time.thread_time

        by_thread, ident = self.bus_by_thread, threading.get_ident

        def call(*a: Any, **kw: Any) -> Any:
            t0 = clock()
            try:
                return fn(*a, **kw)
            finally:
                dt = clock() - t0
                self.bus_s += dt  # += on a float under the GIL: close enough for a bench
                self.calls += 1
                me = ident()
                by_thread[me] = by_thread.get(me, 0.0) + dt

        return call

    def _calibrate(self, n: int = 20000) -> float:
        """Thread CPU per timed call of a no-op that the bus time does not already include."""
        noop = self._timed(lambda: None)
        for _ in range(1000):
            noop()
        self.bus_s, t0 = 0.0, time.thread_time()
        for _ in range(n):
            noop()
        total = time.thread_time() - t0
        plain0 = time.thread_time()
        f = lambda: None  # noqa: E731
        for _ in range(n):
            f()
        plain = time.thread_time() - plain0
        return max(0.0, (total - plain - self.bus_s) / n)

    def thread_bus_s(self) -> float:
        return self.bus_by_thread.get(threading.get_ident(), 0.0)

    def uart_s(self) -> float:
        return 0.0 if self.uart_tid is None else thread_cpu_s(self.uart_tid)

    def sim_s(self) -> float:
        return self.bus_s + self.uart_s() - self.uart0_s

    def overhead_s(self) -> float:
        return self.calls * self.per_call_outside_s


class TaskCpu:
    """The service's own CPU per task: thread CPU time around each run, less the simulated bus's time
    inside it (the vehicle has silicon there)."""

    def __init__(self, sim: SimCpu, tasks: list[Any]) -> None:
        self.sim = sim
        self.cpu_s: dict[str, float] = {}
        self.part_s: dict[str, tuple[int, float]] = {}  # label -> (calls, CPU s)
        self.untimed: list[str] = []  # parts that could not be wrapped: methods of compiled classes
        for task in tasks:
            task.run = self._timed(task.name, task.run)

    def reset(self) -> None:
        self.cpu_s = {}
        self.part_s = {}

    def wrap_part(self, owner: Any, attr: str, label: str) -> None:
        """Time one method inside the tasks the same way (inclusive of what it calls)."""
        fn = getattr(owner, attr)
        clock, bus = time.thread_time, self.sim.thread_bus_s

        def part(*a: Any, **kw: Any) -> Any:
            t0, b0 = clock(), bus()
            try:
                return fn(*a, **kw)
            finally:
                n, cpu = self.part_s.get(label, (0, 0.0))
                self.part_s[label] = (n + 1, cpu + (clock() - t0) - (bus() - b0))

        try:
            setattr(owner, attr, part)
        except AttributeError:  # a compiled class's methods are read-only (the optional build): not timed
            self.untimed.append(label)

    def _timed(self, name: str, fn: Callable[[float], None]) -> Callable[[float], None]:
        clock, bus = time.thread_time, self.sim.thread_bus_s

        def run(now: float) -> None:
            t0, b0 = clock(), bus()
            try:
                fn(now)
            finally:
                cpu = self.cpu_s
                cpu[name] = cpu.get(name, 0.0) + (clock() - t0) - (bus() - b0)

        return run


BASELINE_CHILD = """
import sys, time, json, zenoh
sys.path.insert(0, {root!r})
from protocol.zconfig import build_config
s = zenoh.open(build_config([{endpoint!r}], multicast=False))
print("ready", flush=True)
sys.stdin.readline()
c0, w0 = time.process_time(), time.monotonic()
sys.stdin.readline()
idle = {{"cpu_s": time.process_time() - c0, "wall_s": time.monotonic() - w0}}
c0, w0 = time.process_time(), time.monotonic()
due = w0
while due < w0 + 2.0:  # a bare 100 Hz loop: the cost of waking up on time, on this machine now
    due += 0.01
    time.sleep(max(0.0, due - time.monotonic()))
loop = {{"cpu_s": time.process_time() - c0, "wall_s": time.monotonic() - w0}}
print(json.dumps({{"idle": idle, "loop": loop}}), flush=True)
s.close()
"""


class Baseline:
    """An idle Python process with a Zenoh session (same config), measured over the same window."""

    def __init__(self) -> None:
        code = BASELINE_CHILD.format(
            root=str(Path(__file__).resolve().parent.parent), endpoint=f"tcp/127.0.0.1:{free_port()}"
        )
        self.proc = subprocess.Popen(
            [sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
        )
        assert self.proc.stdout is not None and self.proc.stdin is not None
        self.stdin, self.stdout = self.proc.stdin, self.proc.stdout
        self.stdout.readline()  # "ready"

    def start(self) -> None:
        self.stdin.write("start\n")
        self.stdin.flush()

    def stop(self) -> None:
        self.stdin.write("stop\n")
        self.stdin.flush()

    def result(self) -> tuple[float, float] | None:
        """(% of one core idle over the window, % of one core of a bare 100 Hz sleep loop for 2 s
        after it), or None if the child failed."""
        try:
            out = json.loads(self.stdout.readline())
            self.proc.wait(timeout=10)
        except (OSError, ValueError, subprocess.TimeoutExpired):
            self.proc.kill()
            return None
        idle, loop = (100.0 * out[k]["cpu_s"] / out[k]["wall_s"] for k in ("idle", "loop"))
        return idle, loop


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument(
        "--warmup",
        type=float,
        default=1.0,
        help="seconds run before the measured window (start-up is not the loop's cost)",
    )
    ap.add_argument(
        "--nice",
        type=int,
        default=None,
        help="run the loop threads at this nice value (e.g. -10; needs CAP_SYS_NICE), as a "
        "systemd unit's Nice= would",
    )
    ap.add_argument(
        "--fifo",
        type=int,
        default=None,
        metavar="PRIORITY",
        help="run the loop threads SCHED_FIFO at this priority (1..99; needs CAP_SYS_NICE), as a "
        "systemd unit's CPUSchedulingPolicy=fifo would",
    )
    ap.add_argument(
        "--load",
        type=int,
        default=0,
        help="busy processes run beside the service (other work on the machine)",
    )
    ap.add_argument(
        "--record",
        metavar="DIR",
        default=None,
        help="record everything published to MCAP files in DIR, as bauv-onboard --record does",
    )
    ap.add_argument(
        "--pin",
        metavar="CPUS",
        default=None,
        help="run the whole process on these CPUs (e.g. 1 or 0,1), as a systemd CPUAffinity= would",
    )
    ap.add_argument(
        "--pin-control",
        type=int,
        metavar="CPU",
        default=None,
        help="run the control thread alone on CPU and every other thread on the other CPUs",
    )
    ap.add_argument(
        "--stub-fk",
        action="store_true",
        help="replace the fin's forward kinematics by a free stand-in (its answer computed once): what "
        "a compiled FK could save at most (docs/performance.md)",
    )
    ap.add_argument(
        "--breakdown",
        action="store_true",
        help="also time the parts of the control and sensor ticks (each call timed: a little slower)",
    )
    ap.add_argument(
        "--gait",
        metavar="HZ",
        type=float,
        help="arm the vehicle (a pilot's heartbeat every 0.2 s) and flap the tuna gait at this "
        "frequency, 25 deg amplitude, from the start of the warm-up: the fin moves, the position "
        "loops drive, the estimator tracks a moving pose (default: disarmed at the neutral pose). "
        "The L16's 24 mm/s allows at most about 0.21 Hz at 25 deg: e.g. --gait 0.2",
    )
    ap.add_argument(
        "--profile",
        action="store_true",
        help="print the control thread's top functions by thread CPU time (slows everything)",
    )
    args = ap.parse_args()

    cal = calibrate()  # before anything else runs in this process: the same interpreter, this machine now
    cfg = Config()
    if args.pin is not None:  # before any thread starts: every thread inherits it
        os.sched_setaffinity(0, {int(c) for c in args.pin.split(",")})
    others = None
    if args.pin_control is not None:
        others = set(os.sched_getaffinity(0)) - {args.pin_control}
        if not others:
            ap.error("--pin-control needs a second CPU for the other threads")
        os.sched_setaffinity(0, others)  # the threads started from here on inherit the others' CPUs
    wiring = FakeWiring(cfg)
    recorder = None
    if args.record is not None:
        from recording.recorder import Recorder

        recorder = Recorder(args.record, "bench")
    io = ZenohIO(
        build_config([f"tcp/127.0.0.1:{free_port()}"], multicast=False),
        "bench",
        on_publish=None if recorder is None else _recording_hook(recorder),
    )
    service = Service(cfg, wiring.hardware, io, recorder=recorder)
    if recorder is not None:
        recorder.set_info(service.info())
        recorder.set_event_sink(service.event)
    wiring.serve_inject(io, service.event)
    for sched in (service.control, service.sensors):
        for task in sched.tasks:  # keep the whole run, not the last second
            task.late_s = type(task.late_s)(maxlen=1_000_000)
            task.duration_s = type(task.duration_s)(maxlen=1_000_000)
    sim = SimCpu(wiring)
    task_cpu = TaskCpu(sim, [t for sched in (service.control, service.sensors) for t in sched.tasks])
    if args.stub_fk:
        _stub_fk(service)
    if args.breakdown:
        wrap_parts(task_cpu, service)
    baseline = Baseline()
    prof = cProfile.Profile(time.thread_time) if args.profile else None
    w0: dict[str, Any] = {}
    w1: dict[str, Any] = {}
    tasks = [t for sched in (service.control, service.sensors) for t in sched.tasks]

    def snapshot(into: dict[str, Any]) -> None:
        into.update(
            cpu=time.process_time(),
            wall=time.monotonic(),
            threads=threads_cpu_s(),
            wakes=threads_wakes(),
            sim=sim.sim_s(),
            overhead=sim.overhead_s(),
            gc=[s["collections"] for s in gc.get_stats()],
            runs=[t.runs for t in tasks],
            load=os.getloadavg()[0],
        )

    def start_window() -> None:
        task_cpu.reset()
        for t in tasks:  # jitter and run times over the window only
            t.late_s.clear()
            t.duration_s.clear()
        snapshot(w0)
        baseline.start()

    def end_window() -> None:  # sampled just before the stop, while every thread still exists
        snapshot(w1)
        w1.update(names={t.native_id: t.name for t in threading.enumerate()})
        baseline.stop()
        service.stop()

    if args.nice is not None:  # this thread runs the control loop; the sensor thread inherits it
        os.setpriority(os.PRIO_PROCESS, 0, args.nice)
    if args.fifo is not None:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(args.fifo))
    hog = f"import time\nend = time.time() + {args.warmup + args.seconds}\nwhile time.time() < end: pass"
    hogs = [subprocess.Popen([sys.executable, "-c", hog]) for _ in range(args.load)]
    if others is not None:  # the control loop runs on this thread: pinned to its CPU once the rest started
        _pin_when_started(service, args.pin_control)
    if args.gait is not None:
        _flap_when_started(service, args.gait)
    threading.Timer(args.warmup, start_window).start()
    threading.Timer(args.warmup + args.seconds, end_window).start()
    if prof:
        prof.enable()  # the control thread is this one (warm-up included)
    try:
        service.run()
    finally:
        if prof:
            prof.disable()
        wiring.close()
        io.close()
        if recorder is not None:
            recorder.close()
        for h in hogs:
            h.kill()
            h.wait()
    wall = w1["wall"] - w0["wall"]
    print(
        f"load average at start {w0['load']:.2f}, at end {w1['load']:.2f} ({os.cpu_count()} cores); "
        f"{args.load} busy processes beside; loop threads at nice {os.getpriority(os.PRIO_PROCESS, 0)}"
        + (f", SCHED_FIFO {args.fifo}" if args.fifo is not None else "")
        + (f"; process on CPUs {args.pin}" if args.pin is not None else "")
        + (f"; control thread alone on CPU {args.pin_control}" if args.pin_control is not None else "")
        + (f"; recording to {args.record}" if args.record is not None else "")
    )
    print(f"modules: {describe_compiled(compiled_modules())}")  # the optional compiled build, or not
    service_s = w1["cpu"] - w0["cpu"] - (w1["sim"] - w0["sim"]) - (w1["overhead"] - w0["overhead"])
    base = baseline.result()
    report_cpu(w1["cpu"] - w0["cpu"], wall, w1["sim"] - w0["sim"], w1["overhead"] - w0["overhead"], base)
    report_pi(cal, 100.0 * service_s / wall)
    report_wakes(w0["wakes"], w1["wakes"], w1["names"], wall, base)
    report_threads(w0["threads"], w1["threads"], w1["names"], wall)
    collections = [b - a for a, b in zip(w0["gc"], w1["gc"], strict=True)]
    print(f"garbage collections (gen0, gen1, gen2): {collections}; thresholds {gc.get_threshold()}")
    runs = {t.name: b - a for t, a, b in zip(tasks, w0["runs"], w1["runs"], strict=True)}
    report_tasks(service, wall, runs)
    report_task_cpu(task_cpu, wall, runs, w1["cpu"] - w0["cpu"] - (w1["sim"] - w0["sim"]))
    if prof:
        pstats.Stats(prof).sort_stats("tottime").print_stats(30)


def report_cpu(
    cpu_s: float, wall_s: float, sim_s: float, overhead_s: float, base: tuple[float, float] | None
) -> None:
    pct = lambda s: 100.0 * s / wall_s  # noqa: E731
    print(f"service time {wall_s:.2f} s, CPU {cpu_s:.2f} s")
    print(f"  whole process          {pct(cpu_s):6.2f} % of one core")
    print(f"  simulated hardware     {pct(sim_s):6.2f} %  (fake I2C chips + BNO055 UART emulator thread)")
    print(f"  measuring the bus      {pct(overhead_s):6.2f} %  (this bench's timing of each bus call)")
    print(f"  the service itself     {pct(cpu_s - sim_s - overhead_s):6.2f} %")
    if base is not None:
        print(
            f"  baseline: idle Python + Zenoh session over the same window {base[0]:6.2f} %; "
            f"the same with a bare 100 Hz sleep loop (2 s after) {base[1]:.2f} %"
        )


def report_pi(cal: Calibration, service_pct: float) -> None:
    """The service's CPU as a Pi 3B+ would see it: this machine's figure times the calibration's ratio."""
    lo, nominal, hi = cal.pi3_ratios()
    print(f"  {describe(cal)}")
    print(
        f"  Pi 3B+ estimate: the service itself {service_pct * nominal:5.1f} % of one Pi 3B+ core "
        f"({service_pct * lo:.1f}..{service_pct * hi:.1f} %; docs/performance.md)"
    )


def report_wakes(
    before: dict[int, int], after: dict[int, int], names: dict[int, str], wall_s: float, base: Any
) -> None:
    """How often the service's threads block and wake (sleeps, waits, blocking reads), and what that
    costs at this machine's price of one wake-up (the baseline's bare 100 Hz loop: 200 wakes)."""
    per_s: dict[str, float] = {}
    for tid, n in after.items():
        name = names.get(tid, "native (Zenoh runtime)")
        if name.startswith("FakeBNO055"):
            continue  # the simulated chip's thread
        per_s[name] = per_s.get(name, 0.0) + (n - before.get(tid, 0)) / wall_s
    total = sum(per_s.values())
    line = ", ".join(f"{k} {v:.0f}" for k, v in sorted(per_s.items(), key=lambda kv: -kv[1]) if v >= 1)
    print(f"  wake-ups per second (voluntary context switches): {total:.0f} ({line})")
    if base is not None:
        wake_us = base[1] / 100.0 * 2.0 / 200 * 1e6  # % of a core over 2 s, 200 wakes
        print(
            f"  one wake-up costs about {wake_us:.0f} us of CPU here (bare sleep loop): "
            f"{total * wake_us / 1e4:.2f} % of a core of the service's figure is waking up"
        )


def report_threads(
    before: dict[int, float], after: dict[int, float], names: dict[int, str], wall_s: float
) -> None:
    rows = sorted(
        ((after[t] - before.get(t, 0.0), names.get(t, "native (Zenoh runtime)")) for t in after), reverse=True
    )
    merged: dict[str, float] = {}
    for cpu, name in rows:
        merged[name] = merged.get(name, 0.0) + cpu
    print(
        "  per thread: "
        + ", ".join(f"{n} {100 * c / wall_s:.2f} %" for n, c in merged.items() if c > 0)
        + " (/proc schedstat)"
    )


def report_tasks(service: Service, wall_s: float, runs: dict[str, int]) -> None:
    print(
        f"{'task':<10}{'target Hz':>10}{'achieved':>10}{'jitter p50':>12}{'p99':>8}{'max':>8}"
        f"{'run p50':>9}{'p99':>8}{'overruns':>10}   (ms)"
    )
    worst = 0.0
    for sched in (service.control, service.sensors):
        for t in sched.tasks:
            if t.name.startswith("reprobe"):
                continue
            late = [x * 1e3 for x in t.late_s]
            dur = [x * 1e3 for x in t.duration_s]
            p99 = percentile(late, 99)
            if 1.0 / t.period_s >= 10:
                worst = max(worst, p99)
            print(
                f"{t.name:<10}{1 / t.period_s:>10.2f}{runs[t.name] / wall_s:>10.2f}"
                f"{percentile(late, 50):>12.3f}{p99:>8.3f}{max(late, default=0.0):>8.2f}"
                f"{percentile(dur, 50):>9.3f}{percentile(dur, 99):>8.3f}"
                f"{t.overruns:>10d}"
            )
    print(f"worst p99 jitter of the >= 10 Hz tasks: {worst:.3f} ms (aim < 1 ms on a quiet machine)")


def _recording_hook(recorder: Any) -> Callable[[str, bytes, float], None]:
    from protocol import keys

    def record(stream: str, payload: bytes, t_s: float) -> None:
        recorder.record(keys.under("bench", stream), payload, t_s)

    return record


def _stub_fk(service: Service) -> None:
    """The estimator answers with its first estimate, at no cost: the rest of the fin message (the
    lengths' extrapolation, the record, the encoding) still runs."""
    update = service.estimator.update
    first: list[Any] = []

    def stub(lengths_m: Any, sigma_m: Any) -> Any:
        if not first:
            first.append(update(lengths_m, sigma_m))
        return first[0]

    service.estimator.update = stub  # type: ignore[method-assign]  # a bench stand-in


BENCH_STATION = "bench-pilot"


def _command(service: Service, name: str, **fields: Any) -> dict[str, Any]:
    raw = json.dumps({"station": BENCH_STATION, **fields}).encode()
    with service._lock:
        reply = service.handle_command(name, raw, service.clock.monotonic())
    return cast(dict[str, Any], msgspec.to_builtins(reply))


def _flap_when_started(service: Service, frequency_hz: float) -> None:
    """A pilot's thread: heartbeats every 0.2 s (as a station sends them) and, once the chips have
    booted, gait mode armed and the tuna gait at ``frequency_hz``. Stops with the service."""

    def pilot() -> None:
        flapping = False
        while not service._stop.wait(0.2):
            _command(service, "heartbeat", take=True)
            if flapping or not all(p is not None for p in service.positions_m):
                continue
            reply = _command(service, "mode", mode="gait", armed=True, override_checklist=True)
            gait = _command(
                service,
                "gait",
                frequency_hz=frequency_hz,
                amplitude_rad=math.radians(25.0),
                bias_rad=0.0,
                plane_rad=0.0,
            )
            if "error" in reply or "error" in gait:
                print(f"bench: could not start the gait: {reply} {gait}", flush=True)
                os._exit(2)
            flapping = True
            print(f"flapping: {gait.get('message', gait)}", flush=True)

    threading.Thread(target=pilot, name="bench-pilot", daemon=True).start()


def _pin_when_started(service: Service, cpu: int) -> None:
    """Pin the calling thread (the control loop's) to ``cpu`` as the service starts its loop: the
    service's own threads have started by then and keep the other CPUs."""
    run = service.control.run

    def pinned(wait: Callable[[float], None], *, epoch_s: float | None = None) -> None:
        os.sched_setaffinity(0, {cpu})  # pid 0 = the calling thread on Linux
        run(wait, epoch_s=epoch_s)

    service.control.run = pinned  # type: ignore[method-assign]  # a bench hook around the loop


def wrap_parts(task_cpu: TaskCpu, service: Service) -> None:
    """The parts of the ticks worth knowing (docs/performance.md), timed inclusive of their callees."""
    hw, io = service.hw, service.io
    for owner, attr, label in (
        (hw, "read_limb_positions_m", "control: wiper scan (driver side)"),
        (service, "_failsafe_inputs", "control: failsafe inputs"),
        (service.failsafes, "update", "control: failsafes"),
        (service.vehicle, "tick", "control: vehicle tick"),
        (service.experiments, "tick", "control: experiments tick"),
        (hw, "drive", "control: position loops + H-bridge"),
        (hw, "set_pectorals", "control: pectorals"),
        (service, "_publish_actuators", "control: actuators message"),
        (service, "_publish_fin", "control: fin message (incl. FK)"),
        (service, "_estimate", "control: fin FK"),
        (service, "_flush_events", "events flush"),
        (hw, "read_imu", "imu: BNO055 read"),
        (io, "publish", "any: encode + put (per message)"),
    ):
        task_cpu.wrap_part(owner, attr, label)


def report_task_cpu(task_cpu: TaskCpu, wall_s: float, runs: dict[str, int], service_s: float) -> None:
    """Where the service's own CPU goes: each task's runs (bus time taken out), and the rest (the
    schedulers' loops and waits, Zenoh's threads, the command and watchdog threads)."""
    print(f"{'service CPU by task':<22}{'% core':>8}{'us/run':>9}{'share':>8}")
    total = 0.0
    for name, cpu in sorted(task_cpu.cpu_s.items(), key=lambda kv: -kv[1]):
        total += cpu
        n = max(1, runs.get(name, 0))
        print(
            f"  {name:<20}{100 * cpu / wall_s:>8.2f}{1e6 * cpu / n:>9.0f}{100 * cpu / max(service_s, 1e-9):>7.0f}%"
        )
    rest = service_s - total
    print(
        f"  {'outside the tasks':<20}{100 * rest / wall_s:>8.2f}{'':>9}{100 * rest / max(service_s, 1e-9):>7.0f}%"
    )
    if task_cpu.part_s:
        print(f"{'parts (inclusive)':<40}{'% core':>8}{'us/call':>9}{'calls/s':>9}")
        for label, (n, cpu) in sorted(task_cpu.part_s.items(), key=lambda kv: -kv[1][1]):
            print(f"  {label:<38}{100 * cpu / wall_s:>8.2f}{1e6 * cpu / max(n, 1):>9.0f}{n / wall_s:>9.1f}")
    for label in task_cpu.untimed:
        print(f"  {label:<38}  not timed: a method of a compiled class cannot be wrapped")


if __name__ == "__main__":
    main()
