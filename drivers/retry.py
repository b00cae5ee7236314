"""Bounded retries of I2C transactions: a NACK or bus error is retried a few times, then reported."""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar

from drivers.clock import Clock
from drivers.errors import ChipIOError, DriverError

T = TypeVar("T")


def with_retries(
    action: Callable[[], T],
    *,
    what: str,
    clock: Clock,
    attempts: int = 3,
    pause_s: float = 0.001,
    failed: OSError | None = None,
) -> T:
    """Run ``action``; on ``OSError`` (NACK = errno 121, EIO, ...) wait ``pause_s`` and try again.

    After ``attempts`` failures raise :class:`ChipIOError` naming ``what`` and the last error. Errors the
    drivers raise on purpose (``DriverError``) are not retried. ``failed``: the caller already made the
    first attempt (inline, on a hot path) and it failed with this error; the rest follow as usual.
    """
    if attempts < 1:
        raise ValueError(f"attempts must be at least 1, got {attempts}")
    last = failed
    for attempt in range(0 if failed is None else 1, attempts):
        if attempt:
            clock.sleep(pause_s)
        try:
            return action()
        except DriverError:
            raise
        except OSError as exc:
            last = exc
    raise ChipIOError(f"{what}: failed {attempts} times, last error: {last}") from last
