"""I2C bus budget of the control loop and the default schedule, running the real drivers on the FakeBus.

    .venv/bin/python bench/bus.py [--calls 200]

Prints (1) the cost of one simulated transaction at the chosen bus speed, real microseconds per call
and simulated time (bus + the Pi's per-transfer driver overhead); (2) each task of the default
schedule at the chosen plan: rate, segments, bus time per run and the bus utilisation it causes, for
the careful drivers and for the lean hot path (ADS1115 lean scan, PCA9685 outputs without read-back
but with a 1 s periodic check) side by side, with the BNO055 on the UART (default) and the
alternative with it on I2C; (3) the control loop's I/O (wiper scan + H-bridge writes, conversions
and driver overhead included) as a share of its period under each bus plan, all measured in the same
run: the old one (100 kHz, 100 Hz loop, as this bench modelled it before, without the overhead; then
with it), 400 kHz alone, and the chosen one (docs/performance.md, "The I2C bus plan"): 400 kHz main
bus, the AM2320 on its own 100 kHz i2c-gpio bus, the loop at 60 Hz. Aim: at most 50 % of the period.

Everything runs on a VirtualClock; the FakeBus charges start + 9 clocks per byte (8 bits + ACK) +
stop per segment, and ``sim.fakebus.PI_TRANSFER_OVERHEAD_S`` per smbus2 call (one ioctl).
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

from drivers.ads1115 import ADS1115
from drivers.am2320 import AM2320
from drivers.bno055 import BNO055
from drivers.devices.actuator import ActuatorCalibration, ActuatorLimits, L16Actuator
from drivers.devices.inventory import DEFAULT_INVENTORY, Inventory
from drivers.pca9685 import PCA9685
from protocol.config import Rates
from sim.clock import VirtualClock
from sim.fakebus import PI_TRANSFER_OVERHEAD_S, FakeBus
from sim.hardware import FakeHardware, build_fake_hardware
from sim.world import World

WIPER_SPS = 860  # 3 conversions must fit the loop: 3 x 1.40 ms worst case (128 SPS would need 29 ms)
SLOW_SPS = 128
LEAN_CHECK_EVERY = 10  # lean ADS1115 scans per checked channel (the driver's default)
READBACK_PERIOD_S = 1.0  # PCA9685 read-back of unverified outputs (the driver's default)


@dataclass
class Cost:
    name: str
    rate_hz: float
    transactions: float  # per run
    bus_s: float  # per run
    elapsed_s: float  # simulated time per run (bus + conversion waits)
    real_us: float  # real time per run on this machine
    main_bus: bool = True  # False: on the AM2320's own bus (not in the main bus's utilisation)

    @property
    def utilisation(self) -> float:
        return self.rate_hz * self.bus_s


def measure(
    name: str,
    rate_hz: float,
    fake: FakeHardware,
    clock: VirtualClock,
    run: Callable[[], object],
    calls: int,
    bus: FakeBus | None = None,
) -> Cost:
    stats = (bus or fake.bus).stats
    pause_s = 1.0 / rate_hz  # the task's period passes between runs (AM2320: 2 s; periodic read-backs)
    clock.advance(pause_s)
    run()  # warm-up (first reads, caches)
    n0, b0 = stats.transactions, stats.busy_s
    elapsed_s = real_s = 0.0
    for _ in range(calls):
        clock.advance(pause_s)
        t0, r0 = clock.monotonic(), time.perf_counter()
        run()
        real_s += time.perf_counter() - r0
        elapsed_s += clock.monotonic() - t0
    return Cost(
        name,
        rate_hz,
        (stats.transactions - n0) / calls,
        (stats.busy_s - b0) / calls,
        elapsed_s / calls,
        real_s / calls * 1e6,
        bus is None or bus is fake.bus,
    )


def transaction_costs(speed_hz: float, calls: int) -> list[tuple[str, float, float]]:
    """(what, real us per call, simulated us per call: bus + driver overhead) of single smbus2 calls."""
    clock = VirtualClock()
    inv = replace(DEFAULT_INVENTORY, i2c_speed_hz=speed_hz, bno055_bus="i2c")
    fake = build_fake_hardware(World(clock), inv)
    bus: FakeBus = fake.bus
    clock.advance(1.0)  # past the BNO055's boot
    ops: list[tuple[str, Callable[[], object]]] = [
        ("read_byte_data (PCA9685 MODE1)", lambda: bus.read_byte_data(0x40, 0x00)),
        (
            "write_i2c_block_data, 4 B (one PCA9685 channel)",
            lambda: bus.write_i2c_block_data(0x41, 0x06, [0, 0, 0, 8]),
        ),
        ("read_i2c_block_data, 2 B (ADS1115 conversion)", lambda: bus.read_i2c_block_data(0x48, 0x00, 2)),
        ("read_i2c_block_data, 32 B (BNO055 block)", lambda: bus.read_i2c_block_data(0x28, 0x08, 32)),
    ]
    out = []
    for what, op in ops:
        t0, r0 = clock.monotonic(), time.perf_counter()
        for _ in range(calls):
            op()
        out.append((what, (time.perf_counter() - r0) / calls * 1e6, (clock.monotonic() - t0) / calls * 1e6))
    return out


@dataclass
class Schedule:
    """The tasks of the default schedule measured one way (careful or lean), on their own fake hardware."""

    name: str
    tasks: list[Cost]
    bno_i2c: Cost

    @property
    def utilisation(self) -> float:
        return sum(c.utilisation for c in self.tasks if c.main_bus)


def _hbridge_actuators(pwm: PCA9685, inv: Inventory, clock: VirtualClock) -> list[L16Actuator]:
    # duty guard off (limit 1.0): the bench drives the limbs far longer than the 20 % rule allows
    limits = ActuatorLimits(duty_limit=1.0, duty_resume=0.5)
    return [
        L16Actuator(pwm, in1, in2, calibration=ActuatorCalibration(lo, hi), limits=limits, clock=clock)
        for (in1, in2), lo, hi in zip(inv.hbridge_channels, inv.wiper_retracted_v, inv.wiper_extended_v)
    ]


def schedule_costs(
    inv: Inventory,
    calls: int,
    *,
    lean: bool,
    control_hz: float = Rates().actuator_hz,
    overhead_s: float = PI_TRANSFER_OVERHEAD_S,
) -> Schedule:
    """Run every task of the schedule through the real drivers; ``lean`` = the hot path's lean calls."""
    clock = VirtualClock()
    fake = build_fake_hardware(World(clock), inv.with_bno055_on("i2c"))
    for b in fake.buses:
        b.transfer_overhead_s = overhead_s
    bus = fake.bus
    hb = PCA9685(
        bus,
        inv.pca9685_hbridge_address,
        clock=clock,
        verify_outputs=not lean,
        readback_period_s=READBACK_PERIOD_S,
    )
    hb.reset()
    hb.set_frequency_hz(inv.hbridge_frequency_hz)
    limbs = _hbridge_actuators(hb, inv, clock)
    ads1 = ADS1115(bus, inv.ads1115_1_address, clock=clock, lean_check_every=LEAN_CHECK_EVERY)
    ads2 = ADS1115(bus, inv.ads1115_2_address, clock=clock)
    am2320 = AM2320(fake.bus_of("am2320"), inv.am2320_address, clock=clock)
    imu = BNO055.i2c(bus, inv.bno055_address, clock=clock)
    imu.begin()
    verify = "lean" if lean else "careful"
    positions_m = [0.027]
    for act in limbs:
        act.set_setpoint_m(0.030)

    def wipers() -> object:
        return ads1.read_channels(inv.wiper_channels, data_rate_sps=WIPER_SPS, verify=verify)

    def hbridge_writes() -> None:  # moving limbs: each loop changes every limb's IN1 duty (0.75 / 0.5)
        positions_m[0] = 0.028 if positions_m[0] == 0.027 else 0.027
        for act in limbs:
            act.update(positions_m[0])

    def power() -> None:
        ads1.read_volts(inv.current_channel, data_rate_sps=SLOW_SPS)
        ads2.read_volts(inv.battery_channel, data_rate_sps=SLOW_SPS)

    def water() -> None:
        ads2.read_channels([inv.ph_channel, inv.turbidity_channel], data_rate_sps=SLOW_SPS)

    label = "lean" if lean else "careful"
    hz = control_hz
    am2320_bus = fake.bus_of("am2320")
    tasks = [
        measure(f"control loop: 3 wiper reads (860 SPS), {hz:g} Hz", hz, fake, clock, wipers, calls),
        measure("control loop: 3 moving limbs' H-bridge writes", hz, fake, clock, hbridge_writes, calls),
        measure("power: ACS712 + battery (128 SPS)", 10.0, fake, clock, power, calls),
        measure("water: pH + turbidity (128 SPS)", 1.0, fake, clock, water, calls),
        measure(
            "AM2320 humidity/temperature" + (" (own bus)" if am2320_bus is not bus else ""),
            0.5,
            fake,
            clock,
            am2320.read,
            max(calls // 20, 5),
            am2320_bus,
        ),
    ]
    bno = measure(
        f"BNO055 on I2C: read_all burst, {Rates().imu_hz:g} Hz",
        Rates().imu_hz,
        fake,
        clock,
        imu.read_all,
        calls,
    )
    return Schedule(label, tasks, bno)


def print_report(speed_hz: float, calls: int) -> None:
    print(
        f"Main I2C bus at {speed_hz / 1e3:.0f} kHz: capacity {speed_hz / 9:.0f} bytes/s "
        f"(9 clocks per byte); the Pi's driver adds {PI_TRANSFER_OVERHEAD_S * 1e6:.0f} us per transfer\n"
    )
    print("One simulated transaction (FakeBus, drivers' smbus2 calls):")
    print(f"  {'call':52s} {'real us':>9s} {'sim us':>9s}")
    for what, real_us, sim_us in transaction_costs(speed_hz, calls):
        print(f"  {what:52s} {real_us:9.1f} {sim_us:9.1f}")
    inv = replace(DEFAULT_INVENTORY, i2c_speed_hz=speed_hz)
    careful = schedule_costs(inv, calls, lean=False)
    lean = schedule_costs(inv, calls, lean=True)
    print("\nDefault schedule, careful vs lean hot path, measured in this run:")
    print("  careful: ADS1115 read_channels(verify='careful'), PCA9685 outputs read back on every write")
    print(
        f"  lean:    ADS1115 read_channels(verify='lean'), lean_check_every={LEAN_CHECK_EVERY}; "
        f"PCA9685(verify_outputs=False,\n           readback_period_s={READBACK_PERIOD_S}); "
        "the slow sensors stay careful in both"
    )
    head = f"{'segs':>6s} {'bus ms':>7s} {'util %':>7s}"
    print(f"\n  {'task':46s} {'rate Hz':>7s} | {'careful':^22s} | {'lean':^22s} | {'lean/':>6s}")
    print(f"  {'':46s} {'':7s} | {head} | {head} | {'careful':>6s}")
    for c, ln in zip([*careful.tasks, careful.bno_i2c], [*lean.tasks, lean.bno_i2c], strict=True):
        print(f"  {c.name:46s} {c.rate_hz:7.1f} | {_cols(c)} | {_cols(ln)} | {ln.bus_s / c.bus_s:6.2f}")
    rows = [
        ("main bus utilisation, BNO055 on UART (default)", careful.utilisation, lean.utilisation),
        (
            "main bus utilisation, BNO055 on I2C",
            careful.utilisation + careful.bno_i2c.utilisation,
            lean.utilisation + lean.bno_i2c.utilisation,
        ),
    ]
    print()
    for what, u_careful, u_lean in rows:
        print(
            f"  {what:54s} | {'':14s}{u_careful * 100:6.2f} % | {'':14s}{u_lean * 100:6.2f} % | "
            f"{u_lean / u_careful:6.2f}"
        )
    print("  (bus time only; the driver's overhead and the conversions leave the bus idle)")
    print_plans(calls)


def print_plans(calls: int) -> None:
    """The control loop's I/O per period under each bus plan: lean scan + H-bridge writes, with the
    conversions and (but for the first row) the Pi driver's per-transfer overhead."""
    print("\nThe control loop's I/O per period, lean hot path (aim: at most 50 % of the period):")
    print(
        f"  {'plan':58s} {'loop Hz':>7s} {'scan ms':>8s} {'H-br ms':>8s} {'I/O ms':>7s} {'period':>7s}"
        f" {'ADS #1 busy':>11s}"
    )
    old = replace(DEFAULT_INVENTORY, i2c_speed_hz=100_000.0, am2320_i2c_device=DEFAULT_INVENTORY.i2c_device)
    plans = [
        ("before: 100 kHz, one bus, no driver overhead (as modelled)", old, 100.0, 0.0),
        ("before, with the Pi driver's overhead", old, 100.0, PI_TRANSFER_OVERHEAD_S),
        (
            "400 kHz main bus, AM2320 on its own 100 kHz bus, 100 Hz",
            DEFAULT_INVENTORY,
            100.0,
            PI_TRANSFER_OVERHEAD_S,
        ),
        (
            "chosen: 400 kHz main bus, AM2320 on its own bus, 60 Hz",
            DEFAULT_INVENTORY,
            Rates().actuator_hz,
            PI_TRANSFER_OVERHEAD_S,
        ),
    ]
    for what, inv, hz, overhead_s in plans:
        sched = schedule_costs(inv, calls, lean=True, control_hz=hz, overhead_s=overhead_s)
        print_plan(what, hz, sched.tasks[0], sched.tasks[1], sched.tasks[2])
    # what bauv-onboard runs (onboard/hardware.py): the lean wiper scan, but the H-bridge board with the
    # driver's default, every output write read back (a corrupted write seen at once, not within 1 s)
    hz = Rates().actuator_hz
    lean = schedule_costs(DEFAULT_INVENTORY, calls, lean=True, control_hz=hz)
    careful = schedule_costs(DEFAULT_INVENTORY, calls, lean=False, control_hz=hz)
    what = "as bauv-onboard runs it: chosen, H-bridge writes read back"
    print_plan(what, hz, lean.tasks[0], careful.tasks[1], lean.tasks[2])


def print_plan(what: str, hz: float, wiper: Cost, hb: Cost, power: Cost) -> None:
    io_s = wiper.elapsed_s + hb.elapsed_s
    ads1_busy = wiper.rate_hz * wiper.elapsed_s + power.rate_hz * power.elapsed_s / 2
    print(
        f"  {what:58s} {hz:7.0f} {wiper.elapsed_s * 1e3:8.2f} {hb.elapsed_s * 1e3:8.2f} "
        f"{io_s * 1e3:7.2f} {io_s * hz * 100:6.1f}% {ads1_busy * 100:10.1f}%"
    )


def _cols(c: Cost) -> str:
    return f"{c.transactions:6.1f} {c.bus_s * 1e3:7.3f} {c.utilisation * 100:7.2f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--speed-hz", type=float, default=DEFAULT_INVENTORY.i2c_speed_hz)
    parser.add_argument("--calls", type=int, default=200, help="runs per measurement")
    args = parser.parse_args()
    if args.speed_hz <= 0 or args.calls < 1:
        parser.error("--speed-hz must be positive and --calls at least 1")
    print_report(args.speed_hz, args.calls)


if __name__ == "__main__":
    main()
