"""The simulated world behind the fake chips, observed through the real drivers."""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np
import pytest

from drivers.ads1115 import ADS1115
from drivers.bno055 import BNO055
from drivers.clock import SYSTEM_CLOCK
from drivers.devices.analog import CurrentSensor, PHSensor, TurbiditySensor
from drivers.devices.inventory import DEFAULT_INVENTORY
from drivers.devices.servo import HS5086WP
from drivers.errors import ChipIOError
from drivers.pca9685 import PCA9685
from mechanism.geometry import Geometry
from mechanism.kinematics import forward_kinematics
from mechanism.rotations import quat_wxyz_to_matrix
from sim.clock import VirtualClock
from sim.hardware import FakeHardware, build_fake_hardware
from sim.inject import apply_injection
from sim.world import GRAVITY_M_S2, World

INV = DEFAULT_INVENTORY.with_bno055_on("i2c")


@pytest.fixture()
def fake() -> Iterator[FakeHardware]:
    hw = build_fake_hardware(World(VirtualClock(), seed=3), INV)
    yield hw
    hw.close()


def hbridge(fake: FakeHardware) -> PCA9685:
    pwm = PCA9685(fake.bus, INV.pca9685_hbridge_address, clock=fake.clock)
    pwm.reset()
    pwm.set_frequency_hz(INV.hbridge_frequency_hz)
    return pwm


def test_the_bus_holds_every_chip_of_the_inventory(fake: FakeHardware) -> None:
    assert sorted(fake.bus.chips) == sorted([0x00, 0x28, 0x40, 0x41, 0x48, 0x49])
    # the AM2320 (100 kHz at most) on its own bus; the main one at 400 kHz (docs/performance.md)
    assert fake.aux_bus is not None and sorted(fake.aux_bus.chips) == [0x5C]
    assert fake.bus.speed_hz == 400_000 and fake.aux_bus.speed_hz == 100_000
    assert fake.bno055_uart_port is None
    names = {"pca9685_servo", "pca9685_hbridge", "ads1115_1", "ads1115_2", "am2320", "bno055"}
    assert set(fake.chips) >= names


def test_default_inventory_puts_the_bno055_on_a_pty() -> None:
    with build_fake_hardware(World(VirtualClock())) as hw:
        assert 0x28 not in hw.bus.chips
        assert hw.bno055_uart_port is not None and hw.bno055_uart_port.startswith("/dev/")


def test_actuators_start_at_the_neutral_pose_of_the_geometry() -> None:
    world = World(VirtualClock(), geometry=Geometry.from_table2())
    strokes = [world.actuator_stroke_m(i) for i in range(3)]
    assert strokes == pytest.approx([0.02435, 0.02523, 0.02523], abs=2e-5)  # mechanism/geometry.py docstring
    assert [World(VirtualClock()).actuator_stroke_m(i) for i in range(3)] == [0.025] * 3


def test_stroke_speed_is_proportional_to_drive_up_to_32_mm_s(fake: FakeHardware) -> None:
    pwm, world, clock = hbridge(fake), fake.world, fake.clock
    in1, in2 = INV.hbridge_channels[0]
    start = world.actuator_stroke_m(0)
    pwm.set_duty(in1, 0.5)
    clock.advance(0.5)
    assert world.actuator_stroke_m(0) - start == pytest.approx(0.5 * 0.032 * 0.5, abs=0.1e-3)  # 8 mm
    pwm.full_off(in1)
    pwm.full_on(in2)  # full reverse
    clock.advance(0.25)
    assert world.actuator_stroke_m(0) - start == pytest.approx(0.008 - 0.032 * 0.25, abs=0.1e-3)
    clock.advance(5.0)  # runs into the retracted end and stays there
    assert world.actuator_stroke_m(0) == 0.0
    assert world.actuator_current_a(0) == pytest.approx(0.65)  # pushing into the end: stall current


def test_both_inputs_high_brakes(fake: FakeHardware) -> None:
    pwm, world = hbridge(fake), fake.world
    in1, in2 = INV.hbridge_channels[1]
    start = world.actuator_stroke_m(1)
    pwm.full_on(in1)
    pwm.full_on(in2)
    fake.clock.advance(1.0)
    assert world.actuator_stroke_m(1) == pytest.approx(start, abs=1e-4)  # only the 2nd write's 0.5 ms
    assert world.actuator_current_a(1) == 0.0


def test_wipers_follow_the_strokes_through_the_adc(fake: FakeHardware) -> None:
    adc, world = ADS1115(fake.bus, INV.ads1115_1_address, clock=fake.clock), fake.world
    for (stroke_m,) in ((0.0,), (0.0125,), (0.050,)):
        world.set_actuator_stroke_m(2, stroke_m)
        volts = adc.read_volts(INV.wiper_channels[2])
        assert volts == pytest.approx(0.15 + 3.0 * stroke_m / 0.050, abs=3e-3)


def test_current_rises_with_actuator_drive_and_load(fake: FakeHardware) -> None:
    pwm, world = hbridge(fake), fake.world
    adc = ADS1115(fake.bus, INV.ads1115_1_address, clock=fake.clock)
    sensor = CurrentSensor(divider_ratio=INV.current_divider_ratio)
    idle = world.config.idle_current_a
    assert sensor.current_from_volts(adc.read_volts(INV.current_channel)) == pytest.approx(idle, abs=0.03)
    world.set_actuator_load(0, 0.5)
    world.set_actuator_load(1, 0.5)
    pwm.full_on(INV.hbridge_channels[0][0])
    pwm.full_on(INV.hbridge_channels[1][1])
    per_motor = 0.10 + (0.65 - 0.10) * 0.5  # free + (stall - free) x load, at full drive
    assert world.total_current_a() == pytest.approx(idle + 2 * per_motor)
    measured = sensor.current_from_volts(adc.read_volts(INV.current_channel))
    assert measured == pytest.approx(idle + 2 * per_motor, abs=0.03)
    world.stall_actuator(0, True)
    assert world.actuator_current_a(0) == pytest.approx(0.65)


def test_environment_reaches_the_adc_in_physical_units(fake: FakeHardware) -> None:
    adc = ADS1115(fake.bus, INV.ads1115_2_address, clock=fake.clock)
    ph = PHSensor(divider_ratio=INV.ph_divider_ratio)
    turbidity = TurbiditySensor(clear_water_v=4.2, divider_ratio=INV.turbidity_divider_ratio)
    fake.world.set_ph(4.0)
    fake.world.set_turbidity_ntu(1000.0)
    assert ph.ph_from_volts(adc.read_volts(INV.ph_channel)) == pytest.approx(4.0, abs=0.02)
    assert turbidity.ntu_from_volts(adc.read_volts(INV.turbidity_channel)) == pytest.approx(1000.0, abs=5.0)


def test_battery_drains_at_the_drawn_current_and_its_voltage_falls(fake: FakeHardware) -> None:
    world = fake.world
    adc = ADS1115(fake.bus, INV.ads1115_2_address, clock=fake.clock)
    full_v = adc.read_volts(INV.battery_channel) / INV.battery_divider_ratio
    assert full_v == pytest.approx(12.6 - 0.35 * 0.05, abs=0.02)
    used_before = world.battery_mah_used
    fake.clock.advance(3600.0)  # an hour at the 0.35 A idle draw
    assert world.battery_mah_used - used_before == pytest.approx(350.0, rel=1e-6)
    world.set_battery_mah_used(2500.0)  # half the pack: open-circuit 3 x 3.85 V
    half_v = adc.read_volts(INV.battery_channel) / INV.battery_divider_ratio
    assert half_v == pytest.approx(11.55 - 0.35 * 0.05, abs=0.02)


def test_pectoral_angles_follow_the_servo_pulses_at_the_servo_speed(fake: FakeHardware) -> None:
    pwm = PCA9685(fake.bus, INV.pca9685_servo_address, clock=fake.clock)
    pwm.reset()
    pwm.set_frequency_hz(INV.servo_frequency_hz)
    left = HS5086WP(pwm, INV.pectoral_channels[0])
    right = HS5086WP(pwm, INV.pectoral_channels[1])
    left.set_angle_rad(math.radians(30.0))
    t_left = fake.clock.monotonic()  # the write is done (read-back verified: about 1 ms of bus time)
    right.set_angle_rad(math.radians(-20.0))
    fake.clock.advance(t_left + 0.03 - fake.clock.monotonic())  # 0.12 s per 60 deg: 15 deg in 30 ms
    assert fake.world.pectoral_angle_rad(0) == pytest.approx(math.radians(15.0), abs=math.radians(0.5))
    fake.clock.advance(0.5)
    # 12-bit counts at 50 Hz are 4.9 us = 0.56 deg apart
    assert fake.world.pectoral_angle_rad(0) == pytest.approx(math.radians(30.0), abs=math.radians(0.6))
    assert fake.world.pectoral_angle_rad(1) == pytest.approx(math.radians(-20.0), abs=math.radians(0.6))


def test_imu_reports_the_world_attitude_with_gyro_and_gravity(fake: FakeHardware) -> None:
    clock, world = fake.clock, fake.world
    imu = BNO055.i2c(fake.bus, INV.bno055_address, clock=clock)
    imu.begin()
    clock.advance(3.0)  # the world's fusion calibration settles
    for _ in range(3):
        expected = world.imu_sample()
        got = imu.read_all()  # a few ms of bus time later: the attitude moves ~1e-4 rad meanwhile
        assert got.quaternion_wxyz == pytest.approx(expected["quaternion_wxyz"], abs=3e-4)
        assert got.gyro_rad_s == pytest.approx(expected["gyro_rad_s"], abs=3e-3)  # LSB 1/900 rad/s
        assert got.accel_m_s2 == pytest.approx(expected["accel_m_s2"], abs=0.02)
        assert np.linalg.norm(got.accel_m_s2) == pytest.approx(GRAVITY_M_S2, abs=0.02)
        assert got.calibration == {"sys": 3, "gyro": 3, "accel": 3, "mag": 3}
        clock.advance(0.7)


def test_world_gyro_is_the_body_rate_of_its_quaternion_and_accel_is_gravity() -> None:
    clock = VirtualClock(12.3)
    world = World(clock)
    dt = 1e-4
    a = world.imu_sample()
    clock.advance(dt)
    b = world.imu_sample()
    r_rel = quat_wxyz_to_matrix(a["quaternion_wxyz"]).T @ quat_wxyz_to_matrix(b["quaternion_wxyz"])
    omega = np.array([r_rel[2, 1] - r_rel[1, 2], r_rel[0, 2] - r_rel[2, 0], r_rel[1, 0] - r_rel[0, 1]])
    omega /= 2 * dt
    assert np.linalg.norm(omega) > 0.01  # it does move
    assert omega == pytest.approx(np.array(a["gyro_rad_s"]), abs=1e-4)  # R(t+dt) = R(t) (I + [w]x dt)
    r = quat_wxyz_to_matrix(a["quaternion_wxyz"])
    assert np.array(a["accel_m_s2"]) == pytest.approx(r.T @ [0.0, 0.0, -GRAVITY_M_S2], abs=1e-9)
    still = World(VirtualClock())
    still.imu_motion = False
    assert still.imu_sample()["accel_m_s2"] == pytest.approx((0.0, 0.0, -GRAVITY_M_S2))


def test_imu_over_the_uart_pty_and_a_uart_fault() -> None:
    # real time: the emulator's serving thread stamps a UART reset when it receives it, which a
    # virtual clock advanced by the driver's sleeps would already have passed (boot ~1.3 s here)
    clock = SYSTEM_CLOCK
    with build_fake_hardware(World(clock)) as hw:
        assert hw.bno055_uart_port is not None
        imu = BNO055.uart(hw.bno055_uart_port, clock=clock)
        try:
            imu.begin()
            assert imu.read_all().quaternion_wxyz == pytest.approx(
                hw.world.imu_sample()["quaternion_wxyz"], abs=2e-4
            )
            apply_injection(hw, {"fault": {"device": "bno055", "kind": "nack", "rate": 1.0}})
            with pytest.raises(ChipIOError):
                imu.read_all()
            apply_injection(hw, {"clear_faults": True})
            assert len(imu.read_all().quaternion_wxyz) == 4
        finally:
            imu.close()


def test_world_setters_refuse_bad_values_and_keep_the_old_ones() -> None:
    world = World(VirtualClock())
    for setter, bad in (
        (world.set_humidity_pct, 101.0),
        (world.set_ph, math.nan),
        (world.set_ph, "7"),
        (world.set_turbidity_ntu, -1.0),
        (world.set_current_offset_a, 6.0),
    ):
        with pytest.raises(ValueError):
            setter(bad)  # type: ignore[arg-type]  # a wrong type on purpose: refused at run time
    unchanged = (world.humidity_pct, world.ph, world.turbidity_ntu, world.current_offset_a)
    assert unchanged == (40.0, 7.0, 5.0, 0.0)
    with pytest.raises(ValueError, match="0, 1 or 2"):
        world.stall_actuator(3, True)


def test_general_call_reset_stops_the_actuators(fake: FakeHardware) -> None:
    pwm, world = hbridge(fake), fake.world
    pwm.full_on(INV.hbridge_channels[0][0])
    assert world.actuator_drive(0) == 1.0
    fake.bus.write_byte(0x00, 0x06)  # SWRST: every PCA9685 back to power-on (asleep, outputs off)
    assert world.actuator_drive(0) == 0.0


def test_inventory_validation_names_the_problem() -> None:
    from dataclasses import replace

    with pytest.raises(ValueError, match="share an I2C address"):
        replace(INV, ads1115_2_address=0x48).validate()
    with pytest.raises(ValueError, match="battery_divider_ratio"):
        replace(INV, battery_divider_ratio=2.0).validate()
    with pytest.raises(ValueError, match="distinct"):
        replace(INV, hbridge_channels=((0, 1), (1, 2), (4, 5))).validate()
    with pytest.raises(ValueError, match="unknown device"):
        INV.address_of("gps")
    with pytest.raises(ValueError, match="UART"):
        DEFAULT_INVENTORY.address_of("bno055")
    with pytest.raises(ValueError, match="100 kHz at most"):  # the AM2320 back on a 400 kHz main bus
        replace(INV, am2320_i2c_device=INV.i2c_device).validate()
    shared = replace(INV, am2320_i2c_device=INV.i2c_device, i2c_speed_hz=100_000.0).validate()
    with build_fake_hardware(World(VirtualClock()), shared) as hw:  # the old wiring: one 100 kHz bus
        assert hw.aux_bus is None and hw.bus_of("am2320") is hw.bus and 0x5C in hw.bus.chips
    assert DEFAULT_INVENTORY.i2c_addresses() == {
        "pca9685_servo": 0x40,
        "pca9685_hbridge": 0x41,
        "ads1115_1": 0x48,
        "ads1115_2": 0x49,
        "am2320": 0x5C,
    }


def test_world_is_wired_like_the_inventory_unless_configured_explicitly() -> None:
    from dataclasses import replace

    from sim.world import WorldConfig

    inv = replace(
        INV, wiper_retracted_v=(3.0, 0.15, 0.15), wiper_extended_v=(0.3, 3.15, 3.15), ph_divider_ratio=0.5
    )
    with build_fake_hardware(World(VirtualClock()), inv) as hw:
        assert hw.world.config.wiper_retracted_v[0] == 3.0
        adc = ADS1115(hw.bus, inv.ads1115_2_address, clock=hw.clock)
        assert adc.read_volts(inv.ph_channel) == pytest.approx(2.0 * 0.5, abs=0.005)  # pH 7
    explicit = WorldConfig(ph_divider_ratio=0.6)
    with build_fake_hardware(World(VirtualClock(), config=explicit), inv) as hw:
        assert hw.world.config is explicit


def test_the_true_fin_pose_is_the_warm_forward_kinematics_chain_of_the_strokes() -> None:
    """Every re-solve of the true pose is forward_kinematics's warm start from the previous true pose
    (the world calls its scalar solver directly): replayed through forward_kinematics, the same floats,
    through the singular neutral pose and back."""
    clock, g = VirtualClock(), Geometry.from_table2()
    world = World(clock, geometry=g)
    neutral = [world.actuator_stroke_m(i) for i in range(3)]
    now, R = list(neutral), np.eye(3)
    for k in range(60):
        goal = [s + 0.012 * math.sin(0.2 * k + i) for i, s in enumerate(neutral)]
        if k % 20 == 19:
            goal = neutral  # the singular neutral: the solver's weak-axis probes
        clock.advance(0.01)
        for i, s in enumerate(goal):  # each stroke set is one re-solve
            world.set_actuator_stroke_m(i, s)
            now[i] = s
            fk = forward_kinematics(g, np.add(now, g.limb_offset_m), R, tol_m=1e-10, max_iter=30)
            R = fk.R
            assert np.array_equal(world.fin_pose_true(), fk.R)
            assert world.fin_rpy_true_rad() == tuple(fk.rpy_rad.tolist())
