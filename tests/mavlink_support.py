"""Helpers shared by the MAVLink tests: free loopback ports, emulators on their own thread, waiting."""

from __future__ import annotations

import asyncio
import collections
import concurrent.futures
import contextlib
import random
import socket
import threading
import time
from typing import Callable, Iterator, Sequence

import numpy as np

from drivers.autopilot import Flavour
from drivers.mavlink_tables import MsgId
from sim_bridge.scenario import DynamicsSpec
from sim_bridge.vehicles import initial_state, step
from sim_bridge.emulator.udp import EmulatorServer, EndpointConfig, VehicleEndpoint
from sim_bridge.emulator.vehicle import EmulatorSnapshot, VehicleEmulator

# Quicker than the real defaults where the tests only wait (climb, landing, disarm); the failsafe
# timings under test (COM_OF_LOSS_T, GUID_TIMEOUT) keep their real values.
FAST_PARAMETERS = {
    Flavour.PX4: {"MPC_TKO_SPEED": 2.0, "MPC_LAND_SPEED": 1.5, "COM_DISARM_LAND": 0.3, "COM_DISARM_PRFLT": -1.0},
    Flavour.ARDUPILOT: {"WPNAV_SPEED_UP": 200.0, "LAND_SPEED": 150, "DISARM_DELAY": 0},
}
FAST_INTERVALS_S = {MsgId.HEARTBEAT: 0.25}


class EmulatorThread:
    """An `EmulatorServer` on its own thread and event loop, so the client under test may block its
    loop (the stalled-loop tests do) while the vehicles keep flying. A context manager; `call` runs a
    function on the emulator thread and returns its result, which is how tests read and script the
    emulators safely."""

    def __init__(self, emulators: Sequence[VehicleEmulator], endpoints: Sequence[EndpointConfig], *,
                 rate_hz: float = 50.0, clock: Callable[[], float] = time.monotonic) -> None:
        self._server = EmulatorServer(emulators, endpoints, rate_hz=rate_hz, clock=clock)
        self.clock = clock
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._main, name="vehicle-emulators", daemon=True)

    @property
    def emulators(self) -> list[VehicleEmulator]:
        return self._server.emulators

    def _main(self) -> None:
        asyncio.run(self._serve())

    async def _serve(self) -> None:
        self._loop, self._stop = asyncio.get_running_loop(), asyncio.Event()
        try:
            async with self._server, asyncio.TaskGroup() as tasks:
                ticker = tasks.create_task(self._server.run(), name="emulator-tick")
                self._ready.set()
                await self._stop.wait()
                ticker.cancel()
        except BaseException as error:   # surfaced to the test thread by __enter__
            self._error = error
            self._ready.set()

    def __enter__(self) -> EmulatorThread:
        # load (or compile) the vehicle model's kernel before serving: a first tick that compiles for
        # seconds would look like a silent autopilot to the client under test
        step(initial_state((0.0, 0.0, 0.0)), np.zeros(3), None, 0.02, DynamicsSpec())
        self._thread.start()
        self._ready.wait(10.0)
        if self._error is not None:
            raise self._error
        return self

    def __exit__(self, *exc) -> None:
        if self._loop is not None and self._stop is not None:
            self._loop.call_soon_threadsafe(self._stop.set)
        self._thread.join(10.0)

    def call(self, fn: Callable, *args):
        """Run `fn(*args)` on the emulator thread; returns its result."""
        assert self._loop is not None
        future: concurrent.futures.Future = concurrent.futures.Future()

        def run() -> None:
            try:
                future.set_result(fn(*args))
            except BaseException as error:
                future.set_exception(error)

        self._loop.call_soon_threadsafe(run)
        return future.result(10.0)

    def snapshot(self, index: int = 0) -> EmulatorSnapshot:
        return self.call(lambda: self.emulators[index].snapshot(self.clock()))

    def local_port(self, index: int = 0) -> int:
        return self.call(lambda: self._server.endpoints[index].local_port)

    def endpoint(self, index: int = 0) -> VehicleEndpoint:
        """The endpoint object; only touch it through `call`."""
        return self._server.endpoints[index]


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


class LossyRelay(asyncio.DatagramProtocol):
    """A UDP relay between one vehicle and one client that drops a share `loss` of the datagrams in
    each direction. Every (direction, heartbeat or not) stream draws from its own generator seeded from
    `seed`, so which heartbeats are lost does not depend on how the other traffic interleaves.
    `forwarded` and `dropped` count per direction ("up": vehicle → client); `heartbeat_times_s`
    are the monotonic arrival times of the vehicle heartbeats it let through."""

    def __init__(self, client: tuple[str, int], loss: float, seed: int) -> None:
        self._client = client
        self._vehicle: tuple[str, int] | None = None
        self._loss = loss
        self._rngs = {key: random.Random(f"{seed}/{key}") for key in
                      (("up", True), ("up", False), ("down", True), ("down", False))}
        self._transport: asyncio.DatagramTransport | None = None
        self.forwarded: collections.Counter[str] = collections.Counter()
        self.dropped: collections.Counter[str] = collections.Counter()
        self.heartbeat_times_s: list[float] = []

    @staticmethod
    def drops(seed: int, loss: float, count: int) -> list[bool]:
        """Whether each of the vehicle's first `count` heartbeats is dropped (the relay's own draws)."""
        rng = random.Random(f"{seed}/{('up', True)}")
        return [rng.random() < loss for _ in range(count)]

    @property
    def port(self) -> int:
        assert self._transport is not None
        return self._transport.get_extra_info("sockname")[1]

    def connection_made(self, transport) -> None:
        self._transport = transport

    def error_received(self, exc) -> None:
        pass   # nobody listening yet on one side: UDP says so, the relay does not care

    def datagram_received(self, data: bytes, addr) -> None:
        up = addr != self._client
        if up:
            self._vehicle = addr
        destination = self._client if up else self._vehicle
        direction = "up" if up else "down"
        # MAVLink 2 frame: magic 0xFD, message id in bytes 7-9 (HEARTBEAT is 0)
        heartbeat = len(data) > 9 and data[0] == 0xFD and data[7:10] == b"\0\0\0"
        if destination is None or self._transport is None:
            return
        if self._rngs[(direction, heartbeat)].random() < self._loss:
            self.dropped[direction] += 1
            return
        self.forwarded[direction] += 1
        if up and heartbeat:
            self.heartbeat_times_s.append(time.monotonic())
        self._transport.sendto(data, destination)


@contextlib.asynccontextmanager
async def lossy_relay(client_port: int, loss: float, seed: int):
    """A `LossyRelay` on a free loopback port in the running loop, towards 127.0.0.1:`client_port`."""
    transport, relay = await asyncio.get_running_loop().create_datagram_endpoint(
        lambda: LossyRelay(("127.0.0.1", client_port), loss, seed), local_addr=("127.0.0.1", 0))
    try:
        yield relay
    finally:
        transport.close()
