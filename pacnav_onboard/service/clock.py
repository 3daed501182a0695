"""Clocks: the service reads time only through one of these, so its tests run on a fake clock
(`tests/fakes/clock.py`).

`now()` is monotonic (deadlines, ages of things the service itself timed); `time()` is UNIX wall time,
the time base of message timestamps (docs/design.md §3: staleness is judged against the consumer's clock).
"""

from __future__ import annotations

import asyncio
import time as _time
from typing import Protocol


class Clock(Protocol):
    def now(self) -> float:
        """Monotonic seconds, for deadlines."""
        ...

    def time(self) -> float:
        """UNIX seconds, the time base of message timestamps."""
        ...

    async def sleep_until(self, t: float) -> None:
        """Return once `now() >= t` (immediately, after one yield to the loop, when already past)."""
        ...


class SystemClock:
    """The real clocks. asyncio's loop time is `time.monotonic`, so deadlines are scheduled absolutely."""

    def now(self) -> float:
        return _time.monotonic()

    def time(self) -> float:
        return _time.time()

    async def sleep_until(self, t: float) -> None:
        await asyncio.sleep(max(0.0, t - _time.monotonic()))
