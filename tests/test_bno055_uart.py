"""BNO055 over UART: frames, the pty emulator, and the driver through a real pyserial port.

The emulator serves a real pseudo-terminal from a thread. Chip and driver share a VirtualClock: the
driver's post-reset poll is served after the unacknowledged reset write (same byte stream), so the
reset is stamped before the driver's virtual 650 ms wait starts, and begin() costs no real boot time.
"""

from __future__ import annotations

import math
import os
import select
import threading
import time
import tty
from collections.abc import Iterator
from typing import Any

import pytest
import serial

from drivers.bno055 import BNO055
from drivers.bno055_registers import (
    CALIBRATION_ADDRESS,
    RESET_TIME_S,
    OperationMode,
    UartStatus,
    uart_read_frame,
    uart_status_name,
    uart_write_frame,
)
from drivers.bno055_transport import BNO055UART
from drivers.clock import SYSTEM_CLOCK
from drivers.errors import ChipIOError, ChipNotFound
from sim.chips.bno055 import FakeBNO055
from sim.chips.bno055_uart import FakeBNO055UART
from sim.clock import VirtualClock

PROFILE = bytes(range(101, 123))
imu_begin_s: dict[str, float] = {}  # how long the module driver's begin() took, virtual and real


# -- frames ----------------------------------------------------------------------------------------
def test_euler_read_frame() -> None:
    assert uart_read_frame(0x1A, 6) == bytes.fromhex("AA011A06")


def test_write_frame_and_limits() -> None:
    assert uart_write_frame(0x3D, bytes([0x0C])) == bytes.fromhex("AA003D010C")
    with pytest.raises(ValueError, match="1..128"):
        uart_read_frame(0x00, 129)
    with pytest.raises(ValueError, match="1..128"):
        uart_write_frame(0x55, b"")
    with pytest.raises(ValueError, match="register"):
        uart_read_frame(0x80, 1)


def test_status_names_follow_the_datasheet() -> None:
    assert uart_status_name(0x01) == "WRITE_SUCCESS"
    assert uart_status_name(0x07) == "BUS_OVER_RUN_ERROR"
    assert uart_status_name(0x0A) == "RECEIVE_CHARACTER_TIMEOUT"
    assert uart_status_name(0x42) == "unknown status 0x42"


# -- fixtures --------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def vclock() -> VirtualClock:
    return VirtualClock()  # shared by the chip emulator (its serving thread) and the module's driver


@pytest.fixture(scope="module")
def chip(vclock: VirtualClock) -> FakeBNO055:
    chip = FakeBNO055(vclock)
    vclock.advance(1.0)  # powered up a while ago: the power-on boot is over
    return chip


@pytest.fixture(scope="module")
def link(chip: FakeBNO055) -> Iterator[FakeBNO055UART]:
    with FakeBNO055UART(chip, seed=7) as fake:
        yield fake


@pytest.fixture(scope="module")
def imu(link: FakeBNO055UART, vclock: VirtualClock) -> Iterator[BNO055]:
    dev = BNO055(BNO055UART(link.port_name, timeout_s=0.1), clock=vclock)
    t0_s, real0_s = vclock.monotonic(), time.monotonic()
    dev.begin()
    imu_begin_s.update(virtual=vclock.monotonic() - t0_s, real=time.monotonic() - real0_s)
    yield dev
    dev.close()


@pytest.fixture(autouse=True)
def _clean_faults(request: pytest.FixtureRequest) -> Iterator[None]:
    yield
    if "link" in request.fixturenames:
        request.getfixturevalue("link").clear_faults()


def _wait_bytes(port: serial.Serial, n: int, deadline_s: float = 2.0) -> bytes:
    """Read until n bytes arrived or the deadline passed (no fixed sleeps)."""
    got = b""
    end = time.monotonic() + deadline_s
    while len(got) < n and time.monotonic() < end:
        got += port.read(n - len(got))
    return got


# -- the emulator through raw pyserial -------------------------------------------------------------
def test_raw_frames_against_the_emulator(imu: BNO055, link: FakeBNO055UART) -> None:
    with serial.Serial(link.port_name, 115200, timeout=0.05) as port:
        port.write(bytes.fromhex("AA010007"))
        assert _wait_bytes(port, 9) == bytes.fromhex("BB07A0FB320F110315")
        port.write(bytes.fromhex("AA017F02"))  # runs past 0x7F
        assert _wait_bytes(port, 2) == bytes([0xEE, UartStatus.REGMAP_INVALID_ADDRESS])
        port.write(bytes.fromhex("AA010000"))
        assert _wait_bytes(port, 2) == bytes([0xEE, UartStatus.MIN_LENGTH_ERROR])
        port.write(uart_write_frame(CALIBRATION_ADDRESS, PROFILE))  # NDOF: calibration is locked
        assert _wait_bytes(port, 2) == bytes([0xEE, UartStatus.REGMAP_WRITE_DISABLED])
        port.write(bytes.fromhex("AA0155"))  # incomplete frame
        assert _wait_bytes(port, 2) == bytes([0xEE, UartStatus.RECEIVE_CHARACTER_TIMEOUT])
        port.write(bytes.fromhex("13"))  # not a start byte
        assert _wait_bytes(port, 2) == bytes([0xEE, UartStatus.WRONG_START_BYTE])


# -- the driver ------------------------------------------------------------------------------------
def test_begin_over_uart(imu: BNO055, chip: FakeBNO055) -> None:
    assert chip.reset_count == 1  # the unacknowledged reset write went through
    assert chip.mode == OperationMode.NDOF and imu.mode == OperationMode.NDOF
    # the 650 ms reset wait passed on the virtual clock, not in real time
    assert imu_begin_s["virtual"] >= RESET_TIME_S
    assert imu_begin_s["real"] < RESET_TIME_S


def test_reads_over_uart(imu: BNO055, chip: FakeBNO055) -> None:
    half = math.sqrt(0.5)
    chip.set_quaternion_wxyz((half, half, 0.0, 0.0))  # 90 deg roll
    chip.set_gyro_rad_s((0.0, 0.5, 0.0))
    chip.set_calibration(3, 3, 3, 3)
    sample = imu.read_all()
    assert sample.quaternion_wxyz == pytest.approx((half, half, 0, 0), abs=1 / 16384)
    assert sample.euler_deg == pytest.approx((0.0, 90.0, 0.0), abs=1 / 16)
    assert sample.gyro_rad_s == pytest.approx((0.0, 0.5, 0.0), abs=math.radians(1 / 16))
    assert sample.calibration == {"sys": 3, "gyro": 3, "accel": 3, "mag": 3}
    assert imu.read_euler_deg() == sample.euler_deg


def test_driver_sends_the_datasheet_read_frame(
    link: FakeBNO055UART, imu: BNO055, vclock: VirtualClock
) -> None:
    class Recording(serial.Serial):
        sent: list[bytes] = []

        def write(self, data: bytes) -> int | None:  # type: ignore[override]  # serial.Serial's write takes any buffer
            self.sent.append(bytes(data))
            return super().write(data)

    port = Recording(link.port_name, 115200, timeout=0.05)
    dev = BNO055(BNO055UART(port), clock=vclock)
    dev.set_mode(OperationMode.NDOF)
    Recording.sent.clear()
    dev.read_euler_deg()
    assert Recording.sent == [bytes.fromhex("AA011A06")]
    port.close()


def test_overrun_is_retried(imu: BNO055, link: FakeBNO055UART, chip: FakeBNO055) -> None:
    chip.set_quaternion_wxyz((1.0, 0.0, 0.0, 0.0))
    truth = imu.read_all()
    transport = imu.transport
    assert isinstance(transport, BNO055UART)
    retries0, overruns0 = transport.retries, link.stats.overruns
    link.inject_overrun(0.2)
    assert all(imu.read_all() == truth for _ in range(30))
    assert link.stats.overruns > overruns0 and transport.retries > retries0


def test_persistent_overrun_gives_up_with_the_status_name(imu: BNO055, link: FakeBNO055UART) -> None:
    link.inject_overrun(1.0)
    with pytest.raises(ChipIOError, match="failed 5 times.*BUS_OVER_RUN_ERROR"):
        imu.read_temperature_c()


def test_garbage_and_dropped_bytes_are_resynchronised(
    imu: BNO055, link: FakeBNO055UART, chip: FakeBNO055
) -> None:
    chip.set_quaternion_wxyz((0.5, 0.5, 0.5, 0.5))
    truth = imu.read_all()
    link.inject_garbage(1.0, max_bytes=6)
    assert all(imu.read_all() == truth for _ in range(20))
    link.inject_garbage(0.3)
    link.inject_drop(0.2)
    assert all(imu.read_all() == truth for _ in range(20))
    assert link.stats.garbage_bursts >= 20 and link.stats.dropped_bytes > 0
    assert imu.save_calibration() == chip.calibration_profile  # writes are acked through it too


def test_calibration_round_trip_over_uart(imu: BNO055, chip: FakeBNO055) -> None:
    imu.load_calibration(PROFILE)
    assert chip.calibration_profile == PROFILE and chip.mode == OperationMode.NDOF
    assert imu.save_calibration() == PROFILE


def test_refused_write_names_the_status(imu: BNO055) -> None:
    with pytest.raises(ChipIOError, match="REGMAP_WRITE_DISABLED"):
        imu.transport.write(CALIBRATION_ADDRESS, PROFILE)  # NDOF: locked


def test_begin_over_uart_on_a_virtual_clock_is_fast() -> None:
    """The poll after the unacknowledged reset is served after it, so virtual waits cannot run early."""
    clock = VirtualClock()
    chip = FakeBNO055(clock)
    clock.advance(1.0)  # powered up a while ago
    with FakeBNO055UART(chip) as fake:
        dev = BNO055(BNO055UART(fake.port_name, timeout_s=0.1), clock=clock)
        t0 = time.monotonic()
        dev.begin(calibration=PROFILE)
        elapsed_s = time.monotonic() - t0
        dev.close()
    assert chip.reset_count == 1 and chip.mode == OperationMode.NDOF and chip.calibration_profile == PROFILE
    assert clock.monotonic() - 1.0 >= RESET_TIME_S
    assert elapsed_s < 0.6  # one 0.1 s timeout (the silence poll) plus frames; no real 650 ms sleep


def test_silent_port_is_chip_not_found() -> None:
    chip = FakeBNO055(SYSTEM_CLOCK, boot_time_s=60.0)  # never finishes booting within the test
    with FakeBNO055UART(chip) as fake:
        clock = VirtualClock()  # the boot allowance passes virtually; each poll still times out
        dev = BNO055(BNO055UART(fake.port_name, timeout_s=0.005), clock=clock)
        with pytest.raises(ChipNotFound, match="did not answer"):
            dev.wait_for_boot()
        dev.close()


class _ScriptedSerial:
    """A serial port whose every write is answered by the next scripted reply (deterministic parser tests)."""

    def __init__(self, replies: list[bytes]) -> None:
        self.replies = replies
        self.sent: list[bytes] = []
        self.pending = b""
        self.timeout: float | None = None

    def reset_input_buffer(self) -> None:
        self.pending = b""

    def write(self, data: bytes) -> int:
        self.sent.append(bytes(data))
        if self.replies:
            self.pending += self.replies.pop(0)
        return len(data)

    def read(self, n: int) -> bytes:
        out, self.pending = self.pending[:n], self.pending[n:]
        return out

    def flush(self) -> None:
        pass

    def close(self) -> None:
        pass


@pytest.mark.parametrize(
    ("replies", "frames"),
    [
        ([b"\xbb\x01\xa0"], 1),
        ([b"\x13\x37\x00\xbb\x01\xa0"], 1),  # garbage before the header is skipped
        ([b"\xee\x07", b"\xee\x07", b"\xbb\x01\xa0"], 3),  # BUS_OVER_RUN_ERROR retried
        ([b"\xee\x01", b"\xbb\x01\xa0"], 2),  # a stale write ack is not a read reply
        ([b"\xbb\x02\xa0\x00", b"\xbb\x01\xa0"], 2),  # wrong length: resend
        ([b"", b"\xbb\x01", b"\xbb\x01\xa0"], 3),  # silence, then a truncated reply: timeouts
    ],
)
def test_read_reply_parsing(replies: list[bytes], frames: int) -> None:
    port = _ScriptedSerial(replies)
    transport = BNO055UART(port, timeout_s=0.01)  # type: ignore[arg-type]  # a scripted stand-in for serial.Serial
    assert transport.read(0x00, 1) == b"\xa0"
    assert port.sent == [bytes.fromhex("AA010001")] * frames
    assert transport.retries == frames - 1


def test_deterministic_refusals_are_not_retried() -> None:
    port = _ScriptedSerial([b"\xee\x04"])
    with pytest.raises(ChipIOError, match="REGMAP_INVALID_ADDRESS"):
        BNO055UART(port).read(0x00, 1)  # type: ignore[arg-type]  # a scripted stand-in for serial.Serial
    assert len(port.sent) == 1
    port = _ScriptedSerial([b"\xee\x07", b"\xee\x01"])
    BNO055UART(port).write(0x3D, b"\x0c")  # type: ignore[arg-type]  # a scripted stand-in for serial.Serial
    assert port.sent == [bytes.fromhex("AA003D010C")] * 2


class _ScriptedPty:
    """A real pseudo-terminal whose far end answers each 4-byte read frame with the next scripted reply,
    written ``piece`` bytes at a time, each after the wire time of the bytes before it at 115200 bit/s
    (10 bits a byte): how a real UART's reply reaches the host, over milliseconds and in pieces."""

    BYTE_S = 10 / 115200

    def __init__(
        self,
        replies: list[bytes],
        piece: int,
        *,
        handover_at: int | None = None,
        resume: threading.Event | None = None,
    ) -> None:
        self.replies = list(replies)
        self.piece = piece
        # write this many bytes, wait until the reader has them (``resume`` set), then the rest
        self.handover_at = handover_at
        self.resume = resume
        self.frames: list[bytes] = []
        self._master, self._slave = os.openpty()
        tty.setraw(self._master)
        tty.setraw(self._slave)
        self.port_name = os.ttyname(self._slave)
        self._stop_r, self._stop_w = os.pipe()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        rx = b""
        while True:
            ready, _, _ = select.select([self._master, self._stop_r], [], [])
            if self._stop_r in ready:
                return
            rx += os.read(self._master, 64)
            while len(rx) >= 4:
                self.frames.append(rx[:4])
                rx = rx[4:]
                reply = self.replies.pop(0) if self.replies else b""
                if self.handover_at is not None:
                    self._hand_over(reply)
                    continue
                for i in range(0, len(reply), self.piece):
                    time.sleep(self.piece * self.BYTE_S)  # the piece's wire time, not a synchronisation
                    os.write(self._master, reply[i : i + self.piece])

    def _hand_over(self, reply: bytes) -> None:
        """The first ``handover_at`` bytes, then, once the reader has taken them (the test sets ``resume``),
        the rest in one write: the reader's first read gets exactly the first part. (The slave's input
        queue cannot tell: a pty hands the master's writes to it asynchronously, so it can read empty
        before the first part has even arrived.)"""
        assert self.handover_at is not None and self.resume is not None
        os.write(self._master, reply[: self.handover_at])
        self.resume.wait(2.0)  # a reader that never signals gets the rest late, and times out: the test fails
        os.write(self._master, reply[self.handover_at :])

    def __enter__(self) -> _ScriptedPty:
        return self

    def __exit__(self, *exc: object) -> None:
        os.write(self._stop_w, b"x")
        self._thread.join(timeout=2.0)
        for fd in (self._master, self._slave, self._stop_r, self._stop_w):
            os.close(fd)


BURST_REPLY = bytes([0xBB, 47]) + bytes(range(47))


@pytest.mark.parametrize("piece", [1, 5, 64])
@pytest.mark.parametrize(
    ("replies", "frames"),
    [
        ([b"\xbb\x01\xa0"], 1),
        ([b"\x13\x37\x00\xbb\x01\xa0"], 1),  # garbage before the header is skipped
        ([bytes(range(0x10, 0x40)) + b"\xbb\x01\xa0"], 1),  # more garbage than the reply is long
        ([b"\xee\x07", b"\xee\x07", b"\xbb\x01\xa0"], 3),  # BUS_OVER_RUN_ERROR retried
        ([b"\xee\x01", b"\xbb\x01\xa0"], 2),  # a stale write ack is not a read reply
        ([b"\x42\xee\x0a", b"\xbb\x01\xa0"], 2),  # garbage, then RECEIVE_CHARACTER_TIMEOUT: retried
        ([b"\xbb\x02\xa0\x00", b"\xbb\x01\xa0"], 2),  # wrong length: resend
        ([b"", b"\xbb\x01", b"\xbb\x01\xa0"], 3),  # silence, then a truncated reply: timeouts
    ],
)
def test_read_reply_parsing_on_a_real_port(replies: list[bytes], frames: int, piece: int) -> None:
    """The same replies as above through a real pty and pyserial port (the transport's direct reads of
    the port's descriptor), whole or arriving in pieces."""
    with _ScriptedPty(replies, piece) as pty:
        transport = BNO055UART(pty.port_name, timeout_s=0.05)
        try:
            assert transport.read(0x00, 1) == b"\xa0"
        finally:
            transport.close()
    assert pty.frames == [bytes.fromhex("AA010001")] * frames
    assert transport.retries == frames - 1


@pytest.mark.parametrize("piece", [1, 16, 64])
def test_a_burst_reply_arriving_in_pieces_is_assembled(piece: int) -> None:
    with _ScriptedPty([BURST_REPLY], piece) as pty:
        transport = BNO055UART(pty.port_name, timeout_s=0.05)
        try:
            assert transport.read(0x07, 47) == BURST_REPLY[2:]
        finally:
            transport.close()
    assert transport.retries == 0


def test_a_refusal_on_a_real_port_is_not_retried() -> None:
    with _ScriptedPty([b"\xee\x04"], 1) as pty:
        transport = BNO055UART(pty.port_name, timeout_s=0.05)
        try:
            with pytest.raises(ChipIOError, match="REGMAP_INVALID_ADDRESS"):
                transport.read(0x00, 1)
        finally:
            transport.close()
    assert len(pty.frames) == 1


def test_a_whole_reply_costs_one_wait_and_one_read(
    link: FakeBNO055UART, imu: BNO055, monkeypatch: pytest.MonkeyPatch
) -> None:
    """On a plain pyserial port a reply that has arrived whole is taken with one select and one read of
    the descriptor (pyserial's read(n) is a loop of both, called once for the header, once for the data),
    and never more than the reply: the read asks for at most 2 + 47 bytes."""
    transport = imu.transport
    assert isinstance(transport, BNO055UART)
    transport.read(0x07, 47)  # warm: the emulator has answered at least once
    fd = transport.serial.fd
    calls: list[tuple[str, int]] = []
    real_select, real_read = select.select, os.read

    def counted_select(rlist: Any, *rest: Any) -> Any:
        if fd in rlist:  # the emulator's thread selects and reads too: count only the port's side
            calls.append(("select", 0))
        return real_select(rlist, *rest)

    def counted_read(at: int, n: int) -> bytes:
        if at == fd:
            calls.append(("read", n))
        return real_read(at, n)

    monkeypatch.setattr(select, "select", counted_select)
    monkeypatch.setattr(os, "read", counted_read)
    data = transport.read(0x07, 47)
    monkeypatch.undo()
    assert len(data) == 47 and data[0] == 0  # PAGE_ID 0 first
    assert calls == [("select", 0), ("read", 49)]


def test_the_rest_of_a_reply_in_pieces_is_slept_through_not_polled(monkeypatch: pytest.MonkeyPatch) -> None:
    """When the header has come and 8 or more data bytes have not, the reader sleeps their wire time at
    115200 8N1 plus the UART's 32-bit idle timeout (once), instead of waking for each piece; a reply that
    arrives whole (the emulator's pty) is never slept on."""
    reader = threading.get_ident()
    slept: list[float] = []
    real_sleep = time.sleep
    has_head = threading.Event()  # the reader sleeps only once it has the header: then the rest may come

    def recorded(s: float) -> None:
        if threading.get_ident() == reader:  # the pty's pacing thread sleeps too
            slept.append(s)
            has_head.set()
        real_sleep(s)

    monkeypatch.setattr(time, "sleep", recorded)
    with _ScriptedPty([BURST_REPLY], 0, handover_at=4, resume=has_head) as pty:  # header + 2 bytes, then 45
        transport = BNO055UART(pty.port_name, timeout_s=0.05)
        try:
            assert transport.read(0x07, 47) == BURST_REPLY[2:]
        finally:
            transport.close()
    assert slept == [pytest.approx((10 * 45 + 32) / 115200)]  # 4.18 ms, once
    slept.clear()
    with _ScriptedPty([BURST_REPLY], 64) as pty:  # whole
        transport = BNO055UART(pty.port_name, timeout_s=0.05)
        try:
            assert transport.read(0x07, 47) == BURST_REPLY[2:]
        finally:
            transport.close()
    assert slept == []
