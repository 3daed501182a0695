import asyncio
import time

import pytest

from pacnav_onboard.service.clock import SystemClock
from tests.fakes.clock import FakeClock


def test_system_clock_reads_monotonic_and_wall_time():
    clock = SystemClock()
    a, b = clock.now(), clock.now()
    assert b >= a
    assert abs(clock.time() - time.time()) < 0.1


def test_system_clock_sleeps_until_an_absolute_deadline():
    async def main():
        clock = SystemClock()
        start = clock.now()
        await clock.sleep_until(start + 0.05)
        elapsed = clock.now() - start
        await clock.sleep_until(start - 1.0)  # past: returns at once
        return elapsed, clock.now() - start - elapsed

    elapsed, past = asyncio.run(main())
    assert 0.05 <= elapsed < 0.2
    assert past < 0.02


def test_fake_clock_moves_only_when_advanced():
    async def main():
        clock = FakeClock(start_s=10.0, wall_offset_s=1000.0)
        assert (clock.now(), clock.time()) == (10.0, 1010.0)
        await clock.advance(2.5)
        return clock.now(), clock.time()

    assert asyncio.run(main()) == (12.5, 1012.5)


def test_sleepers_wake_in_deadline_order_at_their_own_deadline():
    async def main():
        clock = FakeClock(start_s=0.0)
        woke = []

        async def sleeper(name, t):
            await clock.sleep_until(t)
            woke.append((name, clock.now()))

        async with asyncio.TaskGroup() as group:
            for name, t in (("c", 3.0), ("a", 1.0), ("b", 2.0), ("a2", 1.0)):
                group.create_task(sleeper(name, t))
            await clock.settle()
            await clock.advance(2.5)
            assert woke == [("a", 1.0), ("a2", 1.0), ("b", 2.0)]  # ties in the order the sleeps began
            await clock.advance(1.0)
        return woke

    assert asyncio.run(main())[-1] == ("c", 3.0)


def test_a_loop_on_absolute_deadlines_runs_every_tick_without_drift():
    async def main():
        clock = FakeClock(start_s=100.0)
        ticks = []

        async def loop():
            start, k = clock.now(), 0
            while True:
                ticks.append(clock.now())
                k += 1
                await clock.sleep_until(start + k * 0.05)

        async with asyncio.TaskGroup() as group:
            task = group.create_task(loop())
            await clock.advance(10.0)
            task.cancel()
        return ticks

    ticks = asyncio.run(main())
    assert len(ticks) == 201  # t = 0, 0.05, …, 10.0
    assert ticks[-1] == pytest.approx(110.0, abs=1e-9)


def test_cancelled_sleepers_are_forgotten_and_past_deadlines_yield():
    async def main():
        clock = FakeClock(start_s=0.0)
        task = asyncio.create_task(clock.sleep_until(5.0))
        await clock.settle()
        assert clock.next_deadline() == 5.0
        task.cancel()
        await clock.settle()
        assert clock.next_deadline() is None
        await clock.sleep_until(-1.0)  # already past: returns without advancing
        return clock.now()

    assert asyncio.run(main()) == 0.0
