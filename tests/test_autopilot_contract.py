"""One contract for every `AutopilotLink` backend: the in-memory fake, pymavlink and MAVSDK, the latter
two flying the MAVLink vehicle emulator over loopback UDP.

Each test drives the link the way the service does (a 20 Hz control loop streaming setpoints and the
heartbeat) and asserts what the *vehicle* observed: its mode, position, the setpoints and mode commands
that reached it, and when its failsafes fired."""

from __future__ import annotations

import asyncio
import contextlib
import math
import os
import socket
import threading
import time
import tty
from dataclasses import dataclass
from typing import Callable

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from drivers.autopilot import AutopilotCommandError, Flavour, Mode
from tests.fakes.autopilot import FakeAutopilot
from drivers.pymavlink_link import PymavlinkLink
from pacnav_onboard.service.backends import AUTOPILOT_BACKENDS
from pacnav_onboard.core.messages import VelocityCommand
from pacnav_onboard.config.settings import AutopilotSettings

from sim_bridge.emulator.udp import EndpointConfig
from sim_bridge.emulator.vehicle import VehicleEmulator

from tests.mavlink_support import (
    FAST_INTERVALS_S, FAST_PARAMETERS, EmulatorThread, emulator_thread, free_udp_port, wait_until,
)

pytestmark = pytest.mark.timeout(60)

BACKENDS = ["fake", *AUTOPILOT_BACKENDS]
COM_OF_LOSS_T_S = 1.0          # the emulator's and the fake's default, as PX4's


@dataclass
class Harness:
    """What a test may do to, and see of, the vehicle behind a link."""

    link: object
    now: Callable[[], float]                       # the clock the vehicle's event times are on
    vehicle_mode: Callable[[], Mode]
    vehicle_position_enu_m: Callable[[], np.ndarray]
    setpoints_arrived: Callable[[], int]           # setpoint messages that reached the vehicle's port
    mode_commands: Callable[[], int]
    failsafe_times: Callable[[], list[float]]      # when the vehicle left OFFBOARD for lost setpoints
    external_mode: Callable[[Mode], None]
    drop_link: Callable[[], None]
    restore_link: Callable[[], None]
    inject_garbage: Callable[[], None]
    counts_rejected: bool


def _settings(port: int, flavour: Flavour, backend: str) -> AutopilotSettings:
    return AutopilotSettings(backend="mavsdk" if backend == "mavsdk" else "pymavlink",
                             connection=f"udpin:127.0.0.1:{port}", heartbeat_timeout_s=1.0,
                             reconnect_backoff_max_s=0.5, offboard_prestream_s=1.0)


@contextlib.asynccontextmanager
async def fake_backend(flavour: Flavour, start_cut: bool):
    fake = FakeAutopilot(_settings(1, flavour, "fake"), flavour=flavour)
    if start_cut:
        fake.drop_link()

    def garbage() -> None:
        fake.inject_malformed(3)
        fake.inject_foreign(42)

    async with fake as link:
        yield Harness(
            link, fake.clock.time, lambda: fake.vehicle_mode, lambda: fake.vehicle_position_enu_m,
            lambda: len(fake.setpoints),
            lambda: sum(1 for c in fake.commands if c.name == "DO_SET_MODE"),
            lambda: [t for t, text in fake.events if "offboard setpoints lost" in text],
            fake.set_mode_externally, fake.drop_link, fake.restore_link, garbage, counts_rejected=True)


def _send_garbage(port: int) -> None:
    """Bytes that are not MAVLink, a truncated frame, a frame with a bad CRC, and another vehicle (system
    42) claiming to be an autopilot far from ours."""
    stranger = mavlink.MAVLink(None, 42, 1)
    heartbeat = mavlink.MAVLink_heartbeat_message(2, 12, 129, 6 << 16, 4, 3).pack(stranger)
    position = mavlink.MAVLink_local_position_ned_message(0, 9.0, 9.0, -9.0, 0, 0, 0).pack(stranger)
    bad_crc = bytearray(mavlink.MAVLink_heartbeat_message(2, 12, 129, 0, 4, 3).pack(mavlink.MAVLink(None, 1, 1)))
    bad_crc[-1] ^= 0xFF
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        for datagram in (b"hello, autopilot", heartbeat[:9], bytes(bad_crc), heartbeat, position):
            sock.sendto(datagram, ("127.0.0.1", port))


@contextlib.asynccontextmanager
async def emulated_backend(backend: str, flavour: Flavour, start_cut: bool):
    port = free_udp_port()
    with emulator_thread(flavour, port) as thread:
        emulator = thread.emulators[0]
        endpoint = thread.endpoint()

        def set_silent(silent: bool) -> None:
            thread.call(lambda: setattr(endpoint, "silent", silent))

        def setpoints_arrived() -> int:
            return thread.call(lambda: emulator.setpoints_received
                               + endpoint.received_while_silent["SET_POSITION_TARGET_LOCAL_NED"])

        if start_cut:
            set_silent(True)
        settings = _settings(port, flavour, backend)
        async with AUTOPILOT_BACKENDS[backend](settings) as link:
            yield Harness(
                link, thread.clock, lambda: thread.snapshot().mode, lambda: thread.snapshot().position_enu_m,
                setpoints_arrived, lambda: thread.snapshot().mode_commands_received,
                lambda: [t for t, text in thread.snapshot().events if "offboard setpoints lost" in text],
                lambda mode: thread.call(emulator.set_mode, mode, thread.clock(), "pilot"),
                lambda: set_silent(True), lambda: set_silent(False), lambda: _send_garbage(port),
                counts_rejected=backend == "pymavlink")


def backend(name: str, flavour: Flavour = Flavour.PX4, *, start_cut: bool = False):
    """The link `name` to a vehicle of `flavour`; `start_cut`: the cable is cut before it connects."""
    return fake_backend(flavour, start_cut) if name == "fake" else emulated_backend(name, flavour, start_cut)


class ControlLoop:
    """The service's loop in miniature: heartbeat and one setpoint per tick at 20 Hz."""

    def __init__(self, link, velocity_enu_m_s=(0.0, 0.0, 0.0), yaw_rad: float = 0.0) -> None:
        self.link = link
        self.command = VelocityCommand(velocity_enu_m_s, yaw_rad)
        self._tasks = asyncio.TaskGroup()

    async def _run(self) -> None:
        while True:
            self.link.send_heartbeat()
            self.link.send_velocity(self.command)
            await asyncio.sleep(0.05)

    async def __aenter__(self) -> ControlLoop:
        await self._tasks.__aenter__()
        self._task = self._tasks.create_task(self._run(), name="test-control-loop")
        return self

    async def __aexit__(self, *exc) -> None:
        self._task.cancel()
        await self._tasks.__aexit__(None, None, None)


async def connected(h: Harness, timeout_s: float = 8.0) -> None:
    await wait_until(lambda: h.link.status().link_up and h.link.status().state is not None, timeout_s,
                     "link up with a local position")


async def in_offboard_on_the_ground(h: Harness, loop: ControlLoop) -> None:
    """PX4: armed on the ground, streaming, in OFFBOARD (its offboard-loss rules apply on the ground too)."""
    await connected(h)
    await h.link.arm()
    await h.link.start_offboard()
    assert h.vehicle_mode() is Mode.OFFBOARD


def run(coroutine) -> None:
    asyncio.run(coroutine)


# ---------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", BACKENDS)
def test_connects_and_reports_state(name):
    async def scenario():
        async with backend(name) as h:
            await connected(h)
            status = h.link.status()
            assert (status.flavour, status.system_id, status.mode) == (Flavour.PX4, 1, Mode.HOLD)
            assert not status.armed and not status.in_air and not status.mode_changed_externally
            assert status.packets_rejected == 0
            np.testing.assert_allclose(status.state.position_enu_m, 0.0, atol=1e-6)
            assert abs(status.state.t_s - time.time()) < 1.0       # UNIX seconds, fresh
    run(scenario())


@pytest.mark.parametrize("flavour", [Flavour.PX4, Flavour.ARDUPILOT])
@pytest.mark.parametrize("name", BACKENDS)
def test_flies_east_in_offboard_and_lands(name, flavour):
    """arm → take off → offboard velocity east 1 m/s for 3 s → about 3 m east → land and disarm."""
    async def scenario():
        async with backend(name, flavour) as h:
            await connected(h)
            await h.link.arm()
            assert h.link.status().armed
            await h.link.takeoff(1.0)
            await wait_until(lambda: h.link.status().state.position_enu_m[2] > 0.9, 6.0, "take-off height")
            assert h.link.status().in_air
            async with ControlLoop(h.link) as loop:
                await h.link.start_offboard()
                assert h.link.status().mode is Mode.OFFBOARD and h.vehicle_mode() is Mode.OFFBOARD
                start = h.link.status().state.position_enu_m.copy()
                loop.command = VelocityCommand([1.0, 0.0, 0.0], 0.0)
                await asyncio.sleep(3.0)
                moved = h.link.status().state.position_enu_m - start
                assert moved[0] == pytest.approx(3.0, abs=0.45)              # east, in the link's ENU telemetry
                assert abs(moved[1]) < 0.1 and abs(moved[2]) < 0.15
                assert h.vehicle_position_enu_m()[0] == pytest.approx(start[0] + moved[0], abs=0.2)
                assert abs(math.remainder(h.link.status().state.yaw_rad, 2 * math.pi)) < 0.1   # facing east
                loop.command = VelocityCommand.stop(0.0)
                await h.link.land()
            await wait_until(lambda: not h.link.status().armed and not h.link.status().in_air, 8.0,
                             "disarmed on the ground")
            status = h.link.status()
            assert status.state.position_enu_m[2] < 0.05
            assert not status.mode_changed_externally
    run(scenario())


@pytest.mark.parametrize("name", BACKENDS)
def test_stalled_loop_falls_back_to_hold(name):
    """The event loop blocks (time.sleep): no setpoint may leave, so the vehicle's own failsafe puts it in
    Hold within COM_OF_LOSS_T + 0.5 s — also with MAVSDK, whose offboard plugin would keep re-sending."""
    async def scenario():
        async with backend(name) as h, ControlLoop(h.link) as loop:
            await in_offboard_on_the_ground(h, loop)
            await asyncio.sleep(0.3)
            stall_start_s = h.now()
            time.sleep(2.5)                                                  # the whole loop is stuck
            stall_end_s = h.now()
            failsafes = h.failsafe_times()
            assert len(failsafes) == 1
            assert stall_start_s < failsafes[0] <= stall_start_s + COM_OF_LOSS_T_S + 0.5
            assert failsafes[0] < stall_end_s
            assert h.vehicle_mode() is Mode.HOLD
            await wait_until(lambda: h.link.status().mode is Mode.HOLD, 2.0, "the link to see Hold")
            status = h.link.status()                                        # our own gap: reported, not
            assert not status.mode_changed_externally                      # taken for a pilot's change
            assert status.offboard_left_after_gap_s >= COM_OF_LOSS_T_S
    run(scenario())


@pytest.mark.parametrize("name", BACKENDS)
def test_foreign_mode_change_stops_commanding(name):
    async def scenario():
        async with backend(name) as h, ControlLoop(h.link) as loop:
            await in_offboard_on_the_ground(h, loop)
            commands_before = h.mode_commands()
            h.external_mode(Mode.MANUAL)                                     # the pilot flips the switch
            await wait_until(lambda: h.link.status().mode_changed_externally, 3.0, "foreign mode change")
            assert h.link.status().mode is Mode.MANUAL
            await asyncio.sleep(0.2)
            arrived = h.setpoints_arrived()
            await asyncio.sleep(1.0)                                         # the loop keeps calling send_velocity
            assert h.setpoints_arrived() == arrived                          # ... but nothing leaves
            assert h.mode_commands() == commands_before                      # and nobody fights the pilot
            assert h.vehicle_mode() is Mode.MANUAL
            await h.link.start_offboard()                                    # the service decides to take over
            assert h.vehicle_mode() is Mode.OFFBOARD and not h.link.status().mode_changed_externally
            assert h.setpoints_arrived() > arrived
    run(scenario())


@pytest.mark.parametrize("name", BACKENDS)
def test_link_loss_stops_streaming_and_reconnects(name):
    async def scenario():
        async with backend(name) as h, ControlLoop(h.link) as loop:
            await in_offboard_on_the_ground(h, loop)
            commands_before = h.mode_commands()
            h.drop_link()
            lost_s = await wait_until(lambda: not h.link.status().link_up, 2.5, "link down")
            await asyncio.sleep(0.1)
            arrived = h.setpoints_arrived()
            await asyncio.sleep(1.0)
            assert h.setpoints_arrived() == arrived                          # streaming stopped
            assert h.vehicle_mode() is Mode.HOLD                            # the vehicle's failsafe did its job
            h.restore_link()
            await wait_until(lambda: h.link.status().link_up, 5.0, "link back")
            await wait_until(lambda: time.time() - h.link.status().state.t_s < 0.5, 2.0, "fresh state")
            await asyncio.sleep(0.5)
            assert h.vehicle_mode() is Mode.HOLD                            # never re-entered offboard by itself
            assert h.mode_commands() == commands_before
            assert h.setpoints_arrived() > arrived                           # fresh state: the stream resumes
            if name == "pymavlink":
                assert h.link.reconnects >= 1
            assert time.monotonic() - lost_s < 10
    run(scenario())


@pytest.mark.parametrize("name", BACKENDS)
def test_malformed_and_foreign_packets_are_ignored(name):
    async def scenario():
        async with backend(name) as h:
            await connected(h)
            h.inject_garbage()
            async with ControlLoop(h.link):
                await asyncio.sleep(0.5)
                arrived = h.setpoints_arrived()
                await asyncio.sleep(0.5)
                assert h.setpoints_arrived() > arrived                       # still streaming to our vehicle
            status = h.link.status()
            assert status.link_up and status.system_id == 1 and status.flavour is Flavour.PX4
            assert status.mode is Mode.HOLD                                  # not system 42's OFFBOARD
            np.testing.assert_allclose(status.state.position_enu_m, 0.0, atol=1e-6)   # not its (9, 9, 9)
            if h.counts_rejected:
                assert status.packets_rejected >= 4
            else:
                assert status.packets_rejected == 0                          # MAVSDK drops them before us
    run(scenario())


@pytest.mark.parametrize("name", BACKENDS)
def test_offboard_refused_without_setpoint_stream(name):
    async def scenario():
        async with backend(name) as h:
            await connected(h)
            await h.link.arm()
            t0 = time.monotonic()
            with pytest.raises(AutopilotCommandError, match="streamed"):
                await h.link.start_offboard()
            assert time.monotonic() - t0 < 3.0
            assert h.vehicle_mode() is Mode.HOLD and h.mode_commands() == 0   # refused before asking
    run(scenario())


@pytest.mark.parametrize("name", BACKENDS)
def test_a_temporarily_rejected_arm_is_a_command_error_and_the_retry_arms(name):
    """PX4 answers arming in Land with TEMPORARILY_REJECTED ("try later"): the link raises, which the
    supervisor takes as a failed ARM to retry after its delay, and the retry goes through the same link."""
    async def scenario():
        async with backend(name) as h:
            await connected(h)
            h.external_mode(Mode.LAND)
            await wait_until(lambda: h.link.status().mode is Mode.LAND, 3.0, "land")
            with pytest.raises(AutopilotCommandError, match="refused"):
                await h.link.arm()
            assert not h.link.status().armed
            h.external_mode(Mode.HOLD)
            await wait_until(lambda: h.link.status().mode is Mode.HOLD, 3.0, "hold")
            await h.link.arm()
            assert h.link.status().armed
    run(scenario())


@pytest.mark.parametrize("name", BACKENDS)
def test_commands_refused_while_link_down(name):
    async def scenario():
        async with backend(name, start_cut=True) as h:
            await asyncio.sleep(0.3)
            assert not h.link.status().link_up and h.link.status().state is None
            for call in (h.link.arm(), h.link.takeoff(2.0), h.link.hold(), h.link.land()):
                with pytest.raises(AutopilotCommandError, match="down"):
                    await call
            h.link.send_velocity(VelocityCommand.stop(0.0))
            assert h.setpoints_arrived() == 0
    run(scenario())


def test_pymavlink_over_a_serial_line():
    """`serial:DEVICE:BAUD`, through a pseudo-terminal with the vehicle emulator on the other end."""
    master, slave = os.openpty()
    tty.setraw(slave)                                  # no echo or line editing before the link opens it
    os.set_blocking(master, False)
    emulator = VehicleEmulator(1, Flavour.PX4, now_s=time.monotonic(), parameters=FAST_PARAMETERS[Flavour.PX4],
                               message_intervals_s=FAST_INTERVALS_S)
    stop = threading.Event()

    frame_markers: set[int] = set()

    def autopilot() -> None:
        parser = mavlink.MAVLink(None)
        parser.robust_parsing = True
        last_s = time.monotonic()
        while not stop.is_set():
            now_s = time.monotonic()
            with contextlib.suppress(BlockingIOError):
                for msg in parser.parse_buffer(os.read(master, 4096)) or []:
                    frame_markers.add(msg.get_msgbuf()[0])
                    for reply in emulator.handle(msg, now_s) if msg.get_type() != "BAD_DATA" else []:
                        os.write(master, emulator.encode(reply))
            for msg in emulator.tick(now_s, now_s - last_s):
                os.write(master, emulator.encode(msg))
            last_s = now_s
            time.sleep(0.02)

    async def scenario():
        settings = AutopilotSettings(connection=f"serial:{os.ttyname(slave)}:921600", heartbeat_timeout_s=1.0)
        async with PymavlinkLink(settings) as link:
            await wait_until(lambda: link.status().link_up and link.status().state is not None, 5.0, "link up")
            await link.arm()
            assert emulator.armed and link.status().armed
            await link.hold()
            assert link.status().mode is Mode.HOLD
            assert frame_markers == {0xFD}             # MAVLink 2 frames only

    thread = threading.Thread(target=autopilot, name="serial-autopilot", daemon=True)
    thread.start()
    try:
        run(scenario())
    finally:
        stop.set()
        thread.join(5.0)
        os.close(master)
        os.close(slave)


def test_pymavlink_udpout_to_an_autopilot_that_answers_whoever_talks():
    """`udpout:HOST:PORT`: the vehicle sends nothing unasked; it learns our address from our heartbeat."""
    emulator = VehicleEmulator(1, Flavour.ARDUPILOT, now_s=time.monotonic(), message_intervals_s=FAST_INTERVALS_S)
    with EmulatorThread([emulator], [EndpointConfig("127.0.0.1", 0, None)]) as thread:
        settings = AutopilotSettings(connection=f"udpout:127.0.0.1:{thread.local_port()}", heartbeat_timeout_s=1.0)

        async def scenario():
            async with PymavlinkLink(settings) as link, ControlLoop(link):
                await wait_until(lambda: link.status().link_up and link.status().state is not None, 5.0, "link up")
                assert link.status().flavour is Flavour.ARDUPILOT and link.status().mode is Mode.MANUAL
                await link.hold()
                assert thread.snapshot().mode is Mode.HOLD

        run(scenario())
