"""How bytes reach a BNO055: I2C (through :class:`drivers.bus.I2CBus`) or UART (through pyserial).

A transport moves raw register bytes and retries its own link-level failures (I2C NACKs; UART
``EE 07`` BUS_OVER_RUN_ERROR, timeouts, garbage on the line) a bounded number of times, then raises
:class:`drivers.errors.ChipIOError`. Validating the *content* is :class:`drivers.bno055.BNO055`'s job.
"""

from __future__ import annotations

import functools
import os
import select
import time
from collections.abc import Callable
from typing import Protocol, TypeVar

import serial
from smbus2 import i2c_msg

from drivers.bno055_registers import (
    DEFAULT_I2C_ADDRESS,
    REGISTER_SPACE,
    UART_BAUDRATE,
    UART_MAX_LENGTH,
    UART_READ_OK,
    UART_STATUS,
    UartStatus,
    uart_read_frame,
    uart_status_name,
    uart_write_frame,
)
from drivers.bus import I2C_SMBUS_BLOCK_MAX, I2CBus
from drivers.errors import ChipIOError

T = TypeVar("T")


class BNO055Transport(Protocol):
    """Raw register access. ``ack=False`` is for the reset write, which the UART does not acknowledge."""

    def read(self, register: int, length: int, *, attempts: int | None = None) -> bytes: ...

    def write(self, register: int, data: bytes, *, ack: bool = True) -> None: ...

    def close(self) -> None: ...


def _check_span(register: int, length: int, max_length: int) -> None:
    if not 0 <= register < REGISTER_SPACE:
        raise ValueError(f"register 0x{register:X} outside 0x00..0x{REGISTER_SPACE - 1:02X}")
    if not 1 <= length <= max_length:
        raise ValueError(f"transfer length {length} outside 1..{max_length} bytes")
    if register + length > REGISTER_SPACE:
        raise ValueError(f"0x{register:02X} + {length} bytes runs past the page end 0x{REGISTER_SPACE:02X}")


def _check_attempts(attempts: int) -> int:
    if attempts < 1:
        raise ValueError(f"attempts must be >= 1, got {attempts}")
    return attempts


class BNO055I2C:
    """I2C transport: block reads up to 32 bytes, longer reads as one combined ``i2c_rdwr`` transfer."""

    def __init__(self, bus: I2CBus, address: int = DEFAULT_I2C_ADDRESS, *, attempts: int = 3) -> None:
        if not 0x03 <= address <= 0x77:
            raise ValueError(f"I2C address 0x{address:02X} outside 0x03..0x77")
        self.bus = bus
        self.address = address
        self.attempts = _check_attempts(attempts)

    def read(self, register: int, length: int, *, attempts: int | None = None) -> bytes:
        _check_span(register, length, REGISTER_SPACE)
        what = f"read {length} B at 0x{register:02X}"
        return self._retry(lambda: self._read_once(register, length), what, attempts)

    def write(self, register: int, data: bytes, *, ack: bool = True) -> None:
        _check_span(register, len(data), I2C_SMBUS_BLOCK_MAX)
        payload = [b & 0xFF for b in data]
        self._retry(
            lambda: self.bus.write_i2c_block_data(self.address, register, payload),
            f"write {len(data)} B at 0x{register:02X}",
            None,
        )

    def close(self) -> None:
        """The bus is shared with other drivers, so closing it is the owner's job."""

    def _read_once(self, register: int, length: int) -> bytes:
        if length <= I2C_SMBUS_BLOCK_MAX:
            return bytes(self.bus.read_i2c_block_data(self.address, register, length))
        # one repeated-start transfer (write pointer, read): bypasses SMBus' 32-byte block limit
        wr = i2c_msg.write(self.address, [register])
        rd = i2c_msg.read(self.address, length)
        self.bus.i2c_rdwr(wr, rd)
        return bytes(rd)

    def _retry(self, op: Callable[[], T], what: str, attempts: int | None) -> T:
        n = self.attempts if attempts is None else _check_attempts(attempts)
        last: OSError | None = None
        for _ in range(n):
            try:
                return op()
            except OSError as exc:  # NACK (EREMOTEIO) or EIO from the adapter
                last = exc
        raise ChipIOError(f"BNO055 at 0x{self.address:02X}: {what} failed {n} times: {last}") from last


class _Retry(Exception):
    """A UART exchange went wrong in a way worth trying again (overrun, timeout, garbage)."""


# Status replies that describe a transient line/bus condition; the rest are deterministic refusals.
RETRYABLE_STATUS = frozenset(
    {
        UartStatus.BUS_OVER_RUN_ERROR,  # "must be retried" (Bosch AN012, flynneva/bno055)
        UartStatus.RECEIVE_CHARACTER_TIMEOUT,
        UartStatus.WRONG_START_BYTE,
        UartStatus.READ_FAIL,
        UartStatus.WRITE_FAIL,
    }
)
MAX_GARBAGE_BYTES = 2 * UART_MAX_LENGTH  # bytes skipped while looking for a reply header
WIRE_WAIT_MIN_BYTES = 8  # a reply's rest worth sleeping through (0.7 ms at 115200) rather than selecting


def _header_at(buf: bytes | bytearray) -> int:
    """Index of the first reply header byte (BB or EE) in ``buf``, -1 if there is none."""
    ok, status = buf.find(UART_READ_OK), buf.find(UART_STATUS)
    if ok < 0 or 0 <= status < ok:
        return status
    return ok


@functools.lru_cache(maxsize=64)
def _read_frame(register: int, length: int) -> bytes:
    """The read request for a span, checked and built once (the hot path sends the same one 60 times a
    second); a bad span raises, and errors are not cached."""
    _check_span(register, length, UART_MAX_LENGTH)
    return uart_read_frame(register, length)


class BNO055UART:
    """UART transport (115200 8N1). ``port`` is a device path or an open ``serial.Serial``.

    One exchange is: drop whatever is waiting (stale replies, garbage), send the frame, receive one
    reply. On a plain pyserial POSIX port the reply is received from the port's descriptor directly:
    wait until it is readable, then read as much of the reply as has arrived, up to the longest reply
    this request can get (``BB len data``: a status reply ``EE s`` is shorter and arrives whole, and
    nothing else comes before the next request). A reply that is there in full costs one ``select``
    and one ``read``; pyserial's ``read(n)`` loops both in Python and is called twice per reply. The
    request goes out with one ``write`` (pyserial's adds a ``select`` for writability). When the
    header has come and a good part of the data has not, the transport sleeps through the rest's wire
    time instead of waking for each piece the UART delivers (:meth:`_await_wire`). A port of another
    kind, or a subclass that replaces ``read`` or ``write``, is used through those methods.
    ``timeout_s`` bounds each wait for more bytes of a reply.
    """

    def __init__(
        self,
        port: str | serial.Serial,
        *,
        baudrate: int = UART_BAUDRATE,
        timeout_s: float = 0.1,
        attempts: int = 5,
    ) -> None:
        if timeout_s <= 0:
            raise ValueError(f"timeout_s must be positive, got {timeout_s}")
        self.attempts = _check_attempts(attempts)
        self.timeout_s = timeout_s
        if isinstance(port, str):
            self.serial: serial.Serial = serial.Serial(port, baudrate=baudrate, timeout=timeout_s)
            self._owns_port = True
        else:
            self.serial = port
            self.serial.timeout = timeout_s
            self._owns_port = False
        # pyserial's own POSIX read/write, which the transport may replace by system calls on its fd
        kind = type(self.serial)
        posix = serial.Serial.__module__ == "serial.serialposix"
        self._direct_read = posix and getattr(kind, "read", None) is serial.Serial.read
        self._direct_write = posix and getattr(kind, "write", None) is serial.Serial.write
        self._baudrate = float(getattr(self.serial, "baudrate", None) or baudrate)
        self.retries = 0  # exchanges repeated because of overruns, timeouts or garbage

    def read(self, register: int, length: int, *, attempts: int | None = None) -> bytes:
        n = self.attempts if attempts is None else _check_attempts(attempts)
        frame = _read_frame(register, length)
        return self._exchange(frame, lambda: self._read_reply(length), length, n, "read", register)

    def write(self, register: int, data: bytes, *, ack: bool = True) -> None:
        _check_span(register, len(data), UART_MAX_LENGTH)
        frame = uart_write_frame(register, bytes(data))
        if not ack:  # e.g. the reset: the chip reboots instead of answering
            self.serial.reset_input_buffer()
            self.serial.write(frame)
            self.serial.flush()
            return
        self._exchange(frame, self._read_ack, len(data), self.attempts, "write", register)

    def close(self) -> None:
        if self._owns_port:
            self.serial.close()

    # -- one exchange: send a frame, receive its reply --------------------------------------------------
    def _exchange(
        self, frame: bytes, parse: Callable[[], T], length: int, attempts: int, verb: str, register: int
    ) -> T:
        """Send ``frame`` and ``parse()`` its reply, up to ``attempts`` times while the reply calls for a
        retry; the error (built only then) names the request (``verb`` ``length`` B at ``register``) and
        the last reason."""
        last = ""
        for i in range(attempts):
            if i:
                self.retries += 1
            self._send(frame)
            try:
                return parse()
            except _Retry as exc:
                last = str(exc)
        raise ChipIOError(
            f"BNO055 UART: {verb} {length} B at 0x{register:02X} failed {attempts} times, last: {last}"
        )

    def _send(self, frame: bytes) -> None:
        port = self.serial
        port.reset_input_buffer()  # drop stale replies and garbage
        fd = port.fd if self._direct_write else None
        if fd is None:
            port.write(frame)
            return
        try:
            sent = os.write(fd, frame)
        except BlockingIOError:  # the output queue is full: let pyserial wait for room
            sent = 0
        if sent < len(frame):
            port.write(frame[sent:])

    def _chunk(self, fd: int, most: int) -> bytes:
        """What has arrived on ``fd``, at most ``most`` bytes, after waiting up to ``timeout_s`` for
        anything (b"" when nothing came). pyserial opens the port non-blocking with VMIN = VTIME = 0."""
        while True:
            if not select.select((fd,), (), (), self.timeout_s)[0]:
                return b""
            try:
                data = os.read(fd, most)
            except (BlockingIOError, InterruptedError):
                continue  # readable a moment ago, empty now: wait again
            except OSError as exc:
                raise serial.SerialException(f"read failed: {exc}") from exc
            if not data:  # as pyserial: a vanished device reads as ready and empty
                raise serial.SerialException("device reports readiness to read but returned no data")
            return data

    def _take(self, least: int, most: int, what: str) -> bytes:
        """At least ``least`` (at most ``most``) further bytes of the reply, or ``_Retry`` on a timeout."""
        fd = self.serial.fd if self._direct_read else None
        if fd is None:
            data = bytes(self.serial.read(least))
        else:
            data = self._chunk(fd, most)
            while data and len(data) < least:
                more = self._chunk(fd, most - len(data))
                if not more:
                    break
                data += more
        if len(data) < least:
            raise _Retry(
                f"timeout after {self.timeout_s} s waiting for {what} ({len(data)} of {least} bytes)"
            )
        return data

    def _next_reply(self, length: int) -> tuple[int, int, bytes]:
        """The next reply as (header, the byte after it, data). ``length`` is the data a read expects (0 for
        a write's acknowledgement); data are read only for a ``BB`` reply of that length. Line garbage
        before the header is skipped, at most MAX_GARBAGE_BYTES of it; nothing past the longest reply
        the request can get (``2 + length`` bytes) is read."""
        size = 2 + length
        first = self._take(2, size, "a reply header")
        if len(first) == size and first[0] == UART_READ_OK and first[1] == length:
            return UART_READ_OK, length, first[2:]  # the whole reply in one read: the usual case
        buf = bytearray(first)
        skipped = 0
        while True:
            at = 0 if buf[0] in (UART_READ_OK, UART_STATUS) else _header_at(buf)
            if at:  # garbage in front (all of it when at is -1)
                drop = len(buf) if at < 0 else at
                skipped += drop
                if skipped >= MAX_GARBAGE_BYTES:
                    raise _Retry(f"no reply header in {MAX_GARBAGE_BYTES} bytes of garbage")
                del buf[:drop]
            if len(buf) >= 2:
                break
            buf += self._take(2 - len(buf), size - len(buf), "a reply header")
        header, second = buf[0], buf[1]
        if header != UART_READ_OK or second != length or not length:
            return header, second, b""
        while len(buf) < size:
            missing = size - len(buf)
            self._await_wire(missing)
            buf += self._take(missing, missing, "the data")
        return header, second, bytes(buf[2:size])

    def _await_wire(self, missing: int) -> None:
        """Sleep through the wire time of the reply's ``missing`` bytes (10 bit periods each, 8N1) and
        the receiver's idle timeout after them (32 bit periods on the Pi's PL011; docs/hardware.md §3):
        they cannot arrive sooner, and a UART hands them over a FIFO's worth at a time, so waiting on
        the descriptor instead wakes the thread once per piece. Only for direct reads of at least
        ``WIRE_WAIT_MIN_BYTES`` (a reply that arrives whole, as from the emulator's pty, never waits)."""
        if self._direct_read and missing >= WIRE_WAIT_MIN_BYTES:
            time.sleep((10 * missing + 32) / self._baudrate)

    @staticmethod
    def _check_status(code: int) -> int:
        if code in RETRYABLE_STATUS:
            raise _Retry(f"status 0x{code:02X} {uart_status_name(code)}")
        return code

    def _read_reply(self, length: int) -> bytes:
        header, second, data = self._next_reply(length)
        if header == UART_STATUS:
            code = self._check_status(second)
            if code == UartStatus.WRITE_SUCCESS:  # a late ack of an earlier, retried write
                raise _Retry("a stale write acknowledgement where a read reply was expected")
            raise ChipIOError(f"BNO055 UART read refused: status 0x{code:02X} {uart_status_name(code)}")
        if second != length:  # garbage or a lost byte: the frame boundary is unknown, start over
            raise _Retry(f"reply length {second}, expected {length}")
        return data

    def _read_ack(self) -> None:
        header, second, _ = self._next_reply(0)
        if header != UART_STATUS:
            raise _Retry("a read reply (BB) where a write acknowledgement (EE) was expected")
        code = self._check_status(second)
        if code != UartStatus.WRITE_SUCCESS:
            raise ChipIOError(f"BNO055 UART write refused: status 0x{code:02X} {uart_status_name(code)}")
