"""A clock for the service's tests: time moves only when the test advances it."""

from __future__ import annotations

import asyncio
import heapq
import itertools


class FakeClock:
    """A clock that moves only when a test advances it.

    `advance` walks through the pending deadlines in order (ties in the order the sleeps began), sets the
    time to each, wakes its sleepers and lets the loop settle before the next one, so a loop that sleeps to
    absolute deadlines runs every tick it would have run in real time, deterministically.
    """

    #: loop iterations granted after each wake-up; enough for a woken task to reach its next await
    SETTLE_ITERATIONS = 20

    def __init__(self, start_s: float = 1000.0, wall_offset_s: float = 1.7e9) -> None:
        self._now = float(start_s)
        self._wall_offset_s = float(wall_offset_s)
        self._sleepers: list[tuple[float, int, asyncio.Future]] = []
        self._order = itertools.count()

    def now(self) -> float:
        return self._now

    def time(self) -> float:
        return self._now + self._wall_offset_s

    async def sleep_until(self, t: float) -> None:
        if t <= self._now:
            await asyncio.sleep(0)
            return
        future = asyncio.get_running_loop().create_future()
        heapq.heappush(self._sleepers, (t, next(self._order), future))
        await future

    def next_deadline(self) -> float | None:
        """The earliest deadline someone is still sleeping towards, or None."""
        self._drop_cancelled()
        return self._sleepers[0][0] if self._sleepers else None

    async def settle(self) -> None:
        """Let every runnable task run until it awaits again (bounded number of loop iterations)."""
        for _ in range(self.SETTLE_ITERATIONS):
            await asyncio.sleep(0)

    async def advance(self, dt_s: float) -> None:
        """Move time forward by `dt_s`, waking each sleeper at its own deadline."""
        await self.advance_to(self._now + dt_s)

    async def advance_to(self, t_s: float) -> None:
        await self.settle()
        while (deadline := self.next_deadline()) is not None and deadline <= t_s:
            self._now = max(self._now, deadline)
            while self._sleepers and self._sleepers[0][0] <= self._now:
                _, _, future = heapq.heappop(self._sleepers)
                if not future.done():
                    future.set_result(None)
            await self.settle()
        self._now = max(self._now, t_s)
        await self.settle()

    def _drop_cancelled(self) -> None:
        while self._sleepers and self._sleepers[0][2].done():
            heapq.heappop(self._sleepers)
