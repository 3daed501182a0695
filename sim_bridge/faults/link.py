"""A lossy MAVLink link: a UDP proxy between each emulated autopilot and its service that drops,
delays, jitters, duplicates and reorders datagrams, or cuts them all (a blackout), by a seeded model.

    emulator (binds B, sends to P) ──▶ proxy P ──(impaired)──▶ service (udpin S)
    emulator B ◀──(impaired)── proxy socket U ◀── service (answers whoever sent, U)

`Impairment` and `ImpairedChannel` are pure (the generator is passed in); `LossyProxy` puts one channel
per direction on the caller's event loop. A datagram is the unit: a MAVLink frame never spans two.
"""

from __future__ import annotations

import asyncio
import collections
import socket
from dataclasses import dataclass
from typing import Callable

import numpy as np

from sim_bridge.emulator.udp import bound_udp_socket, read_waiting

#: extra delay of a reordered datagram beyond its own delay, so the ones after it overtake it, s
REORDER_EXTRA_S = 0.03


@dataclass(frozen=True)
class Impairment:
    """Per-datagram probabilities and delays of one direction; `blackout` drops everything."""

    loss: float = 0.0
    delay_s: float = 0.0
    jitter_s: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    blackout: bool = False

    @property
    def clean(self) -> bool:
        return self == CLEAN


CLEAN = Impairment()


class ImpairedChannel:
    """One direction's fate of each datagram: the delays (from now) at which copies of it arrive, none
    when it is lost; counts what it did."""

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng
        self.counts: collections.Counter[str] = collections.Counter()

    def fate(self, impairment: Impairment) -> list[float]:
        self.counts["datagrams"] += 1
        if impairment.blackout:
            self.counts["dropped_blackout"] += 1
            return []
        if impairment.clean:
            return [0.0]
        if self.rng.random() < impairment.loss:
            self.counts["dropped_loss"] += 1
            return []
        copies = 2 if self.rng.random() < impairment.duplicate else 1
        if copies == 2:
            self.counts["duplicated"] += 1
        delays = []
        for _ in range(copies):
            delay = impairment.delay_s + impairment.jitter_s * float(self.rng.uniform(-1.0, 1.0))
            if self.rng.random() < impairment.reorder:
                self.counts["reordered"] += 1
                delay += REORDER_EXTRA_S
            delays.append(max(delay, 0.0))
        return delays


class _Socket(asyncio.DatagramProtocol):
    def __init__(self, on_datagram: Callable[[bytes, tuple], None], sock: socket.socket) -> None:
        self.on_datagram = on_datagram
        self.sock = sock
        self.transport: asyncio.DatagramTransport | None = None

    def connection_made(self, transport) -> None:
        self.transport = transport

    def datagram_received(self, data: bytes, addr) -> None:
        self.on_datagram(data, addr)
        read_waiting(self.sock, self.on_datagram, self.error_received)   # the rest, as the emulators do

    def error_received(self, exc) -> None:
        pass   # the other side is not listening yet: normal for UDP

    def send(self, data: bytes, addr) -> None:
        if self.transport is not None and not self.transport.is_closing():
            self.transport.sendto(data, addr)


class LossyProxy:
    """The proxy of one vehicle: listens on `listen_port` for the emulator, forwards to the service on
    `service_port`; `impairment(direction)` gives the current impairment of "to_service" or
    "to_vehicle" at each datagram. An async context manager."""

    def __init__(self, listen_port: int, service_port: int, impairment: Callable[[str], Impairment],
                 rng: np.random.Generator, host: str = "127.0.0.1") -> None:
        self.host, self.listen_port, self.service_port = host, listen_port, service_port
        self.impairment = impairment
        self.channels = {"to_service": ImpairedChannel(rng), "to_vehicle": ImpairedChannel(rng)}
        self._vehicle_addr: tuple | None = None
        self._vehicle_side: _Socket | None = None
        self._service_side: _Socket | None = None
        self._loop: asyncio.AbstractEventLoop | None = None

    async def __aenter__(self) -> LossyProxy:
        self._loop = loop = asyncio.get_running_loop()
        vehicle, service = bound_udp_socket(self.host, self.listen_port), bound_udp_socket(self.host, 0)
        _, self._vehicle_side = await loop.create_datagram_endpoint(lambda: _Socket(self._from_vehicle, vehicle),
                                                                    sock=vehicle)
        _, self._service_side = await loop.create_datagram_endpoint(lambda: _Socket(self._from_service, service),
                                                                    sock=service)
        return self

    async def __aexit__(self, *exc) -> None:
        for side in (self._vehicle_side, self._service_side):
            if side is not None and side.transport is not None:
                side.transport.close()

    def counts(self) -> dict[str, dict[str, int]]:
        return {direction: dict(channel.counts) for direction, channel in self.channels.items()}

    def _forward(self, direction: str, data: bytes, side: _Socket | None, addr) -> None:
        if side is None or addr is None:
            return
        for delay in self.channels[direction].fate(self.impairment(direction)):
            if delay <= 0.0:
                side.send(data, addr)
            else:
                self._loop.call_later(delay, side.send, data, addr)

    def _from_vehicle(self, data: bytes, addr) -> None:
        self._vehicle_addr = addr
        self._forward("to_service", data, self._service_side, (self.host, self.service_port))

    def _from_service(self, data: bytes, addr) -> None:
        self._forward("to_vehicle", data, self._vehicle_side, self._vehicle_addr)
