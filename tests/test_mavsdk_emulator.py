"""MAVSDK 4 (the native library, used directly and the usual way, Offboard plugin included) flies the
vehicle emulator in both flavours: an independent client accepting the emulator as an autopilot."""

from __future__ import annotations

import asyncio
import math
import time

import pytest
from mavsdk.asyncio import Autopilot, ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityNedYaw
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

from drivers.autopilot import Flavour, Mode

from tests.mavlink_support import emulator_thread, free_udp_port

pytestmark = pytest.mark.timeout(60)


async def poll(getter, predicate, timeout_s: float, what: str):
    deadline_s = time.monotonic() + timeout_s
    while True:
        value = await getter()
        if predicate(value):
            return value
        if time.monotonic() > deadline_s:
            raise AssertionError(f"timed out waiting for {what}; last {value}")
        await asyncio.sleep(0.05)


@pytest.mark.parametrize("flavour, autopilot", [(Flavour.PX4, Autopilot.PX4), (Flavour.ARDUPILOT, Autopilot.ARDUPILOT)])
def test_mavsdk_connects_arms_takes_off_flies_offboard_and_lands(flavour, autopilot):
    port = free_udp_port()

    async def scenario(thread):
        configuration = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(configuration) as mavsdk:
            await mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}")
            system = await mavsdk.first_autopilot(timeout_s=10.0)
            assert system is not None and await system.get_system_id() == 1
            assert await system.autopilot_type() == autopilot
            telemetry, action, offboard = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)

            pv = await poll(telemetry.position_velocity_ned, lambda v: math.isfinite(v.position.north_m), 5.0,
                            "a local position")
            assert abs(pv.position.down_m) < 0.01 and not await telemetry.armed()

            await action.set_takeoff_altitude(1.5)
            await action.arm()
            await poll(telemetry.armed, bool, 3.0, "armed")
            await action.takeoff()
            await poll(telemetry.position_velocity_ned, lambda v: v.position.down_m < -1.4, 8.0, "take-off height")
            assert await telemetry.in_air()

            await offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 90.0))
            await asyncio.sleep(1.2)                      # the pre-stream the PX4 guide advises (one setpoint would do)
            await offboard.start()
            await poll(telemetry.flight_mode, lambda m: m.name == "OFFBOARD", 3.0, "offboard mode")
            start = await telemetry.position_velocity_ned()
            await offboard.set_velocity_ned(VelocityNedYaw(0.0, 1.0, 0.0, 90.0))   # east at 1 m/s, facing east
            await asyncio.sleep(3.0)
            end = await telemetry.position_velocity_ned()
            assert end.position.east_m - start.position.east_m == pytest.approx(3.0, abs=0.45)
            assert abs(end.position.north_m - start.position.north_m) < 0.1
            assert (await telemetry.attitude_euler()).yaw_deg == pytest.approx(90.0, abs=3.0)
            assert thread.snapshot().mode is Mode.OFFBOARD

            await offboard.stop()
            await action.land()
            await poll(telemetry.armed, lambda armed: not armed, 10.0, "disarmed after landing")
            await poll(telemetry.in_air, lambda in_air: not in_air, 2.0, "on the ground")
            snapshot = thread.snapshot()
            assert not snapshot.armed and snapshot.position_enu_m[2] < 0.05
            texts = [text for _, text in snapshot.events]
            landed = ["touchdown", "disarmed (landed)"]
            if flavour is Flavour.PX4:                   # back to the Hold that offboard.stop() asked for
                landed.append("mode land -> hold (after disarming)")
            assert "take-off complete" in texts and texts[-len(landed):] == landed

    with emulator_thread(flavour, port) as thread:
        asyncio.run(scenario(thread))
