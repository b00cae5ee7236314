"""The simulated hardware: FakeBuses with every chip of the inventory attached, wired to a World.

``build_fake_hardware(world)`` is what ``bauv-onboard --fake`` and the tests use in place of
/dev/i2c-1, the AM2320's own /dev/i2c-3 and /dev/serial0. The drivers run on ``fake.bus`` (the main
bus), ``fake.aux_bus`` (the AM2320's, when the inventory gives it one; ``fake.bus_of(device)``) and,
with the BNO055 on UART, on the pseudo-terminal ``fake.bno055_uart_port``, exactly as on the real
buses. Each bus charges its clock speed and the Pi's per-transfer driver overhead.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from drivers.ads1115 import SINGLE_SHOT_STARTUP_S
from drivers.devices.inventory import DEFAULT_INVENTORY, Inventory
from sim.chips.ads1115 import FakeADS1115
from sim.chips.am2320 import FakeAM2320
from sim.chips.bno055 import FakeBNO055
from sim.chips.bno055_uart import FakeBNO055UART
from sim.chips.pca9685 import FakeGeneralCall, FakePCA9685
from sim.fakebus import PI_TRANSFER_OVERHEAD_S, FakeBus
from sim.host import FakeHost
from sim.world import World


class WorldSyncedChip:
    """A PWM chip whose writes first bring the world up to date, so each output interval is
    integrated with the output that was really in force during it."""

    def __init__(self, chip: FakePCA9685 | FakeGeneralCall, world: World) -> None:
        self.chip = chip
        self.world = world
        self.address = chip.address

    def i2c_write(self, data: bytes) -> None:
        self.world.advance()
        self.chip.i2c_write(data)

    def i2c_read(self, length: int) -> bytes:
        return self.chip.i2c_read(length)


@dataclass
class FakeHardware:
    world: World
    inventory: Inventory
    bus: FakeBus
    chips: dict[str, Any] = field(default_factory=dict)
    aux_bus: FakeBus | None = None  # the AM2320's own bus, when the inventory gives it one
    bno055_uart: FakeBNO055UART | None = None  # when the inventory puts the BNO055 on UART
    host: FakeHost | None = None  # the simulated Pi itself (status.host)

    @property
    def bno055_uart_port(self) -> str | None:
        """Path of the pty the BNO055 UART emulator serves, or None when the BNO055 is on I2C."""
        return None if self.bno055_uart is None else str(self.bno055_uart.port_name)

    @property
    def buses(self) -> tuple[FakeBus, ...]:
        return (self.bus,) if self.aux_bus is None else (self.bus, self.aux_bus)

    def bus_of(self, device: str) -> FakeBus:
        """The bus a named I2C device is on."""
        return self.aux_bus if device == "am2320" and self.aux_bus is not None else self.bus

    @property
    def clock(self) -> Any:
        return self.world.clock

    def close(self) -> None:
        if self.bno055_uart is not None:
            self.bno055_uart.close()
            self.bno055_uart = None

    def __enter__(self) -> FakeHardware:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def build_fake_hardware(world: World, inventory: Inventory | None = None, *, seed: int = 0) -> FakeHardware:
    inv = (inventory or DEFAULT_INVENTORY).validate()
    clock = world.clock
    # Each transfer also costs the Pi's kernel driver its overhead (docs/performance.md, "The I2C bus
    # plan"): bus time plus that is what the control loop waits for.
    overhead_s = PI_TRANSFER_OVERHEAD_S
    bus = FakeBus(clock, speed_hz=inv.i2c_speed_hz, seed=seed, transfer_overhead_s=overhead_s)
    aux = (
        FakeBus(clock, speed_hz=inv.am2320_i2c_speed_hz, seed=seed + 1, transfer_overhead_s=overhead_s)
        if inv.am2320_on_own_bus
        else None
    )
    world.wire_like(inv)
    fake = FakeHardware(world=world, inventory=inv, bus=bus, host=FakeHost(clock), aux_bus=aux)
    _add_pwm(fake)
    _add_adcs(fake)
    _add_am2320(fake)
    _add_bno055(fake, seed)
    return fake


def _add_pwm(fake: FakeHardware) -> None:
    inv, world, clock = fake.inventory, fake.world, fake.world.clock
    servo = FakePCA9685(clock, inv.pca9685_servo_address)
    hbridge = FakePCA9685(clock, inv.pca9685_hbridge_address)
    for chip in (servo, hbridge):
        fake.bus.attach(WorldSyncedChip(chip, world))
    fake.bus.attach(WorldSyncedChip(FakeGeneralCall(servo, hbridge), world))  # SWRST on address 0x00
    fake.chips["pca9685_servo"] = servo
    fake.chips["pca9685_hbridge"] = hbridge
    in1_in2 = [ch for pair in inv.hbridge_channels for ch in pair]  # IN1, IN2 of limb 0, then limb 1...
    world.connect_hbridge(ChipOutputs(hbridge, in1_in2, _limb_drives))
    world.connect_servos(ChipOutputs(servo, inv.pectoral_channels, _pulse_widths_s))


class ChipOutputs:
    """A world source read from a fake PCA9685's outputs: ``derive(chip, duties)`` of the duties of
    ``channels``, worked out again only when the chip's outputs changed (``FakePCA9685.duties`` keeps
    them, the same tuple, between writes; a write of any register, the prescaler's too, renews them)."""

    def __init__(
        self,
        chip: FakePCA9685,
        channels: Sequence[int],
        derive: Callable[[FakePCA9685, tuple[float, ...]], tuple[float, ...]],
    ) -> None:
        self.chip = chip
        self.channels = tuple(channels)
        self._derive = derive
        self._duties: tuple[float, ...] | None = None
        self._values: tuple[float, ...] = ()

    def __call__(self) -> tuple[float, ...]:
        duties = self.chip.duties(self.channels)
        if duties is not self._duties:
            self._duties = duties
            self._values = self._derive(self.chip, duties)
        return self._values


def _limb_drives(chip: FakePCA9685, duties: tuple[float, ...]) -> tuple[float, ...]:
    """Each limb's drive from its (IN1, IN2) duties: IN1's minus IN2's."""
    return tuple([duties[k] - duties[k + 1] for k in range(0, len(duties), 2)])


def _pulse_widths_s(chip: FakePCA9685, duties: tuple[float, ...]) -> tuple[float, ...]:
    """Each servo's pulse width in seconds: its duty over the PWM frequency."""
    hz = chip.frequency_hz()
    return tuple([d / hz for d in duties])


def _add_adcs(fake: FakeHardware) -> None:
    inv, world, clock = fake.inventory, fake.world, fake.world.clock
    # with the single-shot start-up the driver waits for (TI's ~110 us, drivers/ads1115.py)
    startup_s = SINGLE_SHOT_STARTUP_S
    ads1 = FakeADS1115(clock, inv.ads1115_1_address, vdd_v=inv.pot_supply_v, startup_s=startup_s)
    ads2 = FakeADS1115(clock, inv.ads1115_2_address, vdd_v=inv.pot_supply_v, startup_s=startup_s)
    for i, ch in enumerate(inv.wiper_channels):
        ads1.set_input_source(ch, functools.partial(world.wiper_volts, i))
    ads1.set_input_source(inv.current_channel, world.current_sense_volts)
    ads2.set_input_source(inv.ph_channel, world.ph_volts)
    ads2.set_input_source(inv.turbidity_channel, world.turbidity_volts)
    ads2.set_input_source(inv.battery_channel, world.battery_sense_volts)
    for chip in (ads1, ads2):
        fake.bus.attach(chip)
    fake.chips["ads1115_1"] = ads1
    fake.chips["ads1115_2"] = ads2


def _add_am2320(fake: FakeHardware) -> None:
    world = fake.world
    chip = FakeAM2320(
        world.clock,
        fake.inventory.am2320_address,
        humidity_pct=world.humidity_pct,
        temperature_c=world.temperature_c,
    )  # its power-on measurement
    chip.set_source(lambda: (world.humidity_pct, world.temperature_c))
    fake.bus_of("am2320").attach(chip)
    fake.chips["am2320"] = chip


def _add_bno055(fake: FakeHardware, seed: int) -> None:
    inv, world = fake.inventory, fake.world
    chip = FakeBNO055(world.clock, address=inv.bno055_address)
    chip.set_source(world.imu_sample)
    fake.chips["bno055"] = chip
    if inv.bno055_bus == "i2c":
        fake.bus.attach(chip)
    else:
        fake.bno055_uart = FakeBNO055UART(chip, seed=seed)
        fake.chips["bno055_uart"] = fake.bno055_uart
