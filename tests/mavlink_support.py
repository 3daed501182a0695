"""Helpers shared by the MAVLink tests: free loopback ports, an emulator on its own thread, waiting."""

from __future__ import annotations

import asyncio
import contextlib
import socket
import time
from typing import Callable, Iterator

from drivers.autopilot import Flavour
from drivers.mavlink_tables import MsgId
from sim_bridge.vehicle_emulator import EmulatorThread, EndpointConfig, VehicleEmulator

# Quicker than the real defaults where the tests only wait (climb, landing, disarm); the failsafe
# timings under test (COM_OF_LOSS_T, GUID_TIMEOUT) keep their real values.
FAST_PARAMETERS = {
    Flavour.PX4: {"MPC_TKO_SPEED": 2.0, "MPC_LAND_SPEED": 1.5, "COM_DISARM_LAND": 0.3, "COM_DISARM_PRFLT": -1.0},
    Flavour.ARDUPILOT: {"WPNAV_SPEED_UP": 200.0, "LAND_SPEED": 150, "DISARM_DELAY": 0},
}
FAST_INTERVALS_S = {MsgId.HEARTBEAT: 0.25}


def free_udp_port() -> int:
    """A loopback UDP port nobody holds right now (others run tests on this machine concurrently)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


@contextlib.contextmanager
def emulator_thread(flavour: Flavour, client_port: int, *, system_id: int = 1, parameters=None,
                    intervals_s=None) -> Iterator[EmulatorThread]:
    """One emulated vehicle on a free port, sending to 127.0.0.1:`client_port`, ticked on its own thread."""
    emulator = VehicleEmulator(system_id, flavour, now_s=time.monotonic(),
                               parameters={**FAST_PARAMETERS[flavour], **(parameters or {})},
                               message_intervals_s={**FAST_INTERVALS_S, **(intervals_s or {})})
    with EmulatorThread([emulator], [EndpointConfig("127.0.0.1", 0, ("127.0.0.1", client_port))]) as thread:
        yield thread


async def wait_until(predicate: Callable[[], bool], timeout_s: float, what: str, poll_s: float = 0.02) -> float:
    """Poll until `predicate()` holds; returns the monotonic time it did, fails the test after the timeout."""
    deadline_s = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline_s:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        await asyncio.sleep(poll_s)
    return time.monotonic()
