"""The pymavlink link through a lossy radio: a relay drops 30 % of the datagrams each way (seeded),
between the vehicle emulator and the link, over loopback UDP. Liveness judged from every frame of the
autopilot keeps the link up where the heartbeat alone would have lost it, and the retried, idempotent
commands still arm, take off and enter offboard."""

from __future__ import annotations

import asyncio
import random
import time

import numpy as np
import pytest

from drivers.autopilot import Flavour, Mode
from drivers.mavlink_tables import MsgId
from drivers.pymavlink_link import PymavlinkLink
from pacnav_onboard.config.settings import AutopilotSettings
from pacnav_onboard.core.messages import VelocityCommand

from tests.mavlink_support import LossyRelay, emulator_thread, free_udp_port, lossy_relay, wait_until

pytestmark = pytest.mark.timeout(90)

LOSS = 0.3
SEED = 3
HEARTBEAT_S = 0.5
TIMEOUT_S = 0.9                 # shorter than the default, so that one lost heartbeat would already count
RETRIES = 12                    # through 30 % loss each way a command and its answer pass together half the time


def test_30_percent_loss_each_way_neither_flaps_the_link_nor_defeats_the_commands():
    # the relay's draws for the vehicle's heartbeats: some are lost early, so heartbeat-only liveness
    # (2 Hz, 0.9 s timeout) would have dropped the link within the first seconds
    assert any(LossyRelay.drops(SEED, LOSS, 6))

    async def main():
        link_port = free_udp_port()
        async with lossy_relay(link_port, LOSS, SEED) as relay:
            with emulator_thread(Flavour.PX4, relay.port, intervals_s={MsgId.HEARTBEAT: HEARTBEAT_S}) as thread:
                settings = AutopilotSettings(connection=f"udpin:127.0.0.1:{link_port}", heartbeat_timeout_s=TIMEOUT_S)
                async with PymavlinkLink(settings, rng=random.Random(1), command_retries=RETRIES) as link:
                    await wait_until(lambda: link.status().link_up and link.status().state is not None, 10.0,
                                     "the link")
                    downs: list[float] = []

                    async def control_loop():
                        while True:             # the service's 20 Hz loop: heartbeat once a second, setpoints
                            if not link.status().link_up:
                                downs.append(time.monotonic())
                            link.send_velocity(VelocityCommand(np.array([0.5, 0.0, 0.0]), 0.0))
                            await asyncio.sleep(0.05)

                    async def heartbeats():
                        while True:
                            link.send_heartbeat()
                            await asyncio.sleep(1.0)

                    tasks = [asyncio.create_task(control_loop()), asyncio.create_task(heartbeats())]
                    try:
                        await link.arm()
                        await link.takeoff(2.0)
                        await wait_until(lambda: link.status().in_air and link.status().state.position_enu_m[2] > 1.8,
                                         15.0, "take-off height")
                        await link.start_offboard()
                        await asyncio.sleep(3.0)
                    finally:
                        for task in tasks:
                            task.cancel()
                        await asyncio.gather(*tasks, return_exceptions=True)
                    snapshot = thread.snapshot()
                    assert downs == [] and link.reconnects == 0
                    assert snapshot.mode is Mode.OFFBOARD and snapshot.armed
                    assert snapshot.velocity_enu_m_s[0] == pytest.approx(0.5, abs=0.15)   # flying our setpoints
        gaps_s = np.diff(relay.heartbeat_times_s)
        assert gaps_s.max() > TIMEOUT_S                        # judged by heartbeats alone, it had been lost
        for direction in ("up", "down"):
            share = relay.dropped[direction] / (relay.dropped[direction] + relay.forwarded[direction])
            assert share == pytest.approx(LOSS, abs=0.05), direction

    asyncio.run(main())
