"""MAVSDK conformance of the vehicle emulator, both flavours: MAVSDK 4 (the native library, used the
usual way, Offboard plugin included) runs its standard flows against it as an independent client
would against PX4 or ArduPilot: take-off and land, offboard velocity in NED and in the body frame
(one setpoint, then `offboard.start()`, as MAVSDK's own examples do), telemetry, an empty mission
(MAVSDK clears it: it refuses to upload zero items), parameter read and write. The same flows of
pymavlink's own upload with zero items (MISSION_COUNT 0) are in tests/test_vehicle_emulator.py."""

from __future__ import annotations

import asyncio
import contextlib
import math
import time

import pytest
from mavsdk.asyncio import Autopilot, ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.mission import MissionAsync, MissionError, MissionPlan
from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityBodyYawspeed, VelocityNedYaw
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

from drivers.autopilot import Flavour, Mode
from sim_bridge.emulator.rules import TAKEOFF_COMPLETE

from tests.mavlink_support import emulator_thread, free_udp_port, wait_until

pytestmark = pytest.mark.timeout(60)

FLAVOURS = [(Flavour.PX4, Autopilot.PX4), (Flavour.ARDUPILOT, Autopilot.ARDUPILOT)]


async def poll(getter, predicate, timeout_s: float, what: str):
    deadline_s = time.monotonic() + timeout_s
    while True:
        value = await getter()
        if predicate(value):
            return value
        if time.monotonic() > deadline_s:
            raise AssertionError(f"timed out waiting for {what}; last {value}")
        await asyncio.sleep(0.05)


@contextlib.asynccontextmanager
async def ground_station(port: int, autopilot: Autopilot):
    configuration = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(configuration) as mavsdk:
        await mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await mavsdk.first_autopilot(timeout_s=10.0)
        assert system is not None and await system.get_system_id() == 1
        assert await system.autopilot_type() == autopilot
        yield system


async def moved_by(telemetry, seconds: float) -> tuple[float, float]:
    """(north, east) flown in `seconds`."""
    start = (await telemetry.position_velocity_ned()).position
    await asyncio.sleep(seconds)
    end = (await telemetry.position_velocity_ned()).position
    return end.north_m - start.north_m, end.east_m - start.east_m


@pytest.mark.parametrize("flavour, autopilot", FLAVOURS)
def test_takeoff_offboard_velocity_ned_and_body_then_land(flavour, autopilot):
    port = free_udp_port()

    async def scenario(thread):
        async with ground_station(port, autopilot) as system:
            telemetry, action, offboard = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
            await poll(telemetry.position_velocity_ned, lambda v: math.isfinite(v.position.north_m), 5.0,
                       "a local position")
            await action.set_takeoff_altitude(1.5)
            await action.arm()
            await poll(telemetry.armed, bool, 3.0, "armed")
            await action.takeoff()
            await poll(telemetry.position_velocity_ned, lambda v: v.position.down_m < -1.4, 8.0, "take-off height")
            assert await telemetry.in_air()
            # The telemetry can show the height a tick before the take-off rule sees it, and an offboard
            # start in that tick ends the take-off unfinished (as on PX4): wait for it to be done.
            await wait_until(lambda: TAKEOFF_COMPLETE in [text for _, text in thread.snapshot().events], 3.0,
                             "the take-off to complete")

            # MAVSDK's offboard examples: one setpoint, then start (no pre-stream of our own)
            await offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 90.0))
            await offboard.start()
            await poll(telemetry.flight_mode, lambda m: m.name == "OFFBOARD", 3.0, "offboard mode")
            await offboard.set_velocity_ned(VelocityNedYaw(0.0, 1.0, 0.0, 90.0))   # east at 1 m/s, facing east
            await asyncio.sleep(0.5)                                               # settle on the new speed
            north_m, east_m = await moved_by(telemetry, 2.0)
            assert east_m == pytest.approx(2.0, abs=0.3) and abs(north_m) < 0.1
            assert (await telemetry.attitude_euler()).yaw_deg == pytest.approx(90.0, abs=3.0)

            await offboard.set_velocity_body(VelocityBodyYawspeed(1.0, 0.0, 0.0, 0.0))   # forward = east now
            await asyncio.sleep(0.5)
            north_m, east_m = await moved_by(telemetry, 2.0)
            assert east_m == pytest.approx(2.0, abs=0.3) and abs(north_m) < 0.15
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
            assert texts[-len(landed):] == landed

    with emulator_thread(flavour, port) as thread:
        asyncio.run(scenario(thread))


@pytest.mark.parametrize("flavour, autopilot", FLAVOURS)
def test_telemetry_empty_mission_and_parameters(flavour, autopilot):
    port = free_udp_port()
    float_name, float_default = ("COM_OF_LOSS_T", 1.0) if flavour is Flavour.PX4 else ("GUID_TIMEOUT", 3.0)
    int_name, int_default = ("COM_OBL_RC_ACT", 0) if flavour is Flavour.PX4 else ("DISARM_DELAY", 0)

    async def scenario(thread):
        async with ground_station(port, autopilot) as system:
            telemetry, mission, param = TelemetryAsync(system), MissionAsync(system), ParamAsync(system)
            pv = await poll(telemetry.position_velocity_ned, lambda v: math.isfinite(v.position.north_m), 5.0,
                            "a local position")
            assert abs(pv.position.down_m) < 0.01 and abs(pv.velocity.north_m_s) < 0.01
            assert math.isfinite((await telemetry.attitude_euler()).yaw_deg)
            assert not await telemetry.armed() and not await telemetry.in_air()
            home = await poll(telemetry.home, lambda h: math.isfinite(h.latitude_deg) and h.latitude_deg != 0, 5.0,
                              "the home position")
            assert home.latitude_deg == pytest.approx(47.397742, abs=1e-5)
            assert home.absolute_altitude_m == pytest.approx(488.0, abs=0.1)
            position = await poll(telemetry.position, lambda p: math.isfinite(p.relative_altitude_m), 5.0,
                                  "a global position")
            assert position.relative_altitude_m == pytest.approx(0.0, abs=0.05)
            assert position.latitude_deg == pytest.approx(47.397742, abs=1e-5)
            expected_mode = "HOLD" if flavour is Flavour.PX4 else "STABILIZED"     # ArduCopter boots in stabilize
            assert (await poll(telemetry.flight_mode, lambda m: m.name != "UNKNOWN", 3.0, "a mode")).name == expected_mode

            # MAVSDK 4 refuses an empty upload before sending anything (NO_MISSION_AVAILABLE); its way to
            # leave the vehicle with no mission is MISSION_CLEAR_ALL
            with pytest.raises(MissionError, match="NO_MISSION_AVAILABLE"):
                await mission.upload_mission(MissionPlan([]))
            await mission.clear_mission()
            assert (await mission.download_mission()).mission_items == []

            assert await param.get_param_float(float_name) == pytest.approx(float_default)
            await param.set_param_float(float_name, 0.8)
            assert await param.get_param_float(float_name) == pytest.approx(0.8)
            assert await param.get_param_int(int_name) == int_default
            await param.set_param_int(int_name, 5)
            assert await param.get_param_int(int_name) == 5
            assert thread.call(lambda: (thread.emulators[0].param(float_name), thread.emulators[0].param(int_name))) \
                == (pytest.approx(0.8), 5.0)

    with emulator_thread(flavour, port, parameters={"DISARM_DELAY": 0} if flavour is Flavour.ARDUPILOT else None) \
            as thread:
        asyncio.run(scenario(thread))
