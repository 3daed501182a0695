"""The emulated vehicles on UDP: one socket per vehicle (PX4 SITL convention: vehicle k binds
14580+k, sends to 127.0.0.1:14540+k and also answers whoever talks to it), ticked in real time by
`EmulatorServer` on the caller's event loop."""

from __future__ import annotations

import asyncio
import collections
import socket
import time
from dataclasses import dataclass
from typing import Callable, Sequence

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from .vehicle import VehicleEmulator

MAX_DATAGRAM = 65535


def bound_udp_socket(host: str, port: int) -> socket.socket:
    """A non-blocking UDP socket bound to (host, port), for a transport whose reader drains it."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.setblocking(False)
        sock.bind((host, port))
    except BaseException:
        sock.close()
        raise
    return sock


def read_waiting(sock: socket.socket, receive: Callable[[bytes, tuple], None],
                 error: Callable[[OSError], None]) -> None:
    """Hand every datagram waiting on `sock` to `receive`. asyncio reads one datagram per wake-up of
    the loop; when a world tick keeps the loop busy longer than its period, the loop wakes once per
    tick, and the rest would queue up into seconds of latency that looks like none."""
    while True:
        try:
            data, addr = sock.recvfrom(MAX_DATAGRAM)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as exc:
            error(exc)
            return
        receive(data, addr)


@dataclass(frozen=True)
class EndpointConfig:
    """Where one emulator listens, and where it sends unasked (None: only to whoever talked to it)."""

    bind_host: str = "127.0.0.1"
    bind_port: int = 0
    target: tuple[str, int] | None = ("127.0.0.1", 14540)


def sitl_endpoint(instance: int, *, bind_host: str = "127.0.0.1", target_host: str = "127.0.0.1",
                  bind_port_base: int = 14580, target_port_base: int = 14540) -> EndpointConfig:
    """PX4 SITL's ports for vehicle `instance` (0-based): binds 14580+k, sends to 14540+k."""
    return EndpointConfig(bind_host, bind_port_base + instance, (target_host, target_port_base + instance))


class VehicleEndpoint(asyncio.DatagramProtocol):
    """One emulator on one UDP socket. Sends to its configured target and to every address that sent
    it something in the last `peer_timeout_s`. `silent` simulates a pulled cable: nothing goes out, and
    what comes in is only counted by message type (`received_while_silent`)."""

    def __init__(self, emulator: VehicleEmulator, target: tuple[str, int] | None, clock: Callable[[], float],
                 peer_timeout_s: float = 10.0, sock: socket.socket | None = None) -> None:
        self.emulator = emulator
        self._sock = sock      # the non-blocking socket under the transport, drained on each wake-up
        self.target = target
        self._clock = clock
        self._peer_timeout_s = peer_timeout_s
        self._peers: dict[tuple[str, int], float] = {}
        self._transport: asyncio.DatagramTransport | None = None
        self._parser = self._new_parser()
        self.silent = False
        self.received_while_silent: collections.Counter[str] = collections.Counter()

    @staticmethod
    def _new_parser():
        parser = mavlink.MAVLink(None)
        parser.robust_parsing = True
        return parser

    @property
    def local_port(self) -> int:
        assert self._transport is not None
        return self._transport.get_extra_info("sockname")[1]

    def connection_made(self, transport) -> None:
        self._transport = transport

    def connection_lost(self, exc) -> None:
        self._transport = None

    def error_received(self, exc) -> None:
        pass   # ICMP port-unreachable while nobody listens on the target yet: normal for UDP

    def datagram_received(self, data: bytes, addr) -> None:
        self._receive(data, addr)
        if self._sock is not None:   # the services' setpoints that queued during a long world tick
            read_waiting(self._sock, self._receive, self.error_received)

    def _receive(self, data: bytes, addr) -> None:
        self.emulator.configure_parser(self._parser)
        try:
            messages = self._parser.parse_buffer(data) or []
        except mavlink.MAVError:
            messages = []
        if self._parser.buf_len():
            self._parser = self._new_parser()   # a MAVLink frame never continues into the next datagram
        if self.silent:
            self.received_while_silent.update(msg.get_type() for msg in messages)
            return
        now_s = self._clock()
        self._peers[addr] = now_s
        for msg in messages:
            if msg.get_type() == "BAD_DATA":
                self.emulator.reject(msg)
            else:
                self.send(self.emulator.handle(msg, now_s))

    def send(self, messages: Sequence) -> None:
        if self.silent or self._transport is None or not messages:
            return
        now_s = self._clock()
        self._peers = {a: t for a, t in self._peers.items() if now_s - t <= self._peer_timeout_s}
        destinations = set(self._peers)
        if self.target is not None:
            destinations.add(self.target)
        for msg in messages:
            frame = self.emulator.encode(msg)
            for destination in destinations:
                self._transport.sendto(frame, destination)


class EmulatorServer:
    """Emulators on UDP sockets, ticked in real time at `rate_hz`. Use as an async context manager,
    then `await run()` until cancelled."""

    def __init__(self, emulators: Sequence[VehicleEmulator], endpoints: Sequence[EndpointConfig], *,
                 rate_hz: float = 50.0, clock: Callable[[], float] = time.monotonic) -> None:
        if len(emulators) != len(endpoints):
            raise ValueError("one endpoint per emulator")
        self.emulators = list(emulators)
        self._configs = list(endpoints)
        self._dt_s = 1.0 / rate_hz
        self._clock = clock
        self.endpoints: list[VehicleEndpoint] = []

    async def __aenter__(self) -> EmulatorServer:
        loop = asyncio.get_running_loop()
        try:
            for emulator, config in zip(self.emulators, self._configs):
                sock = bound_udp_socket(config.bind_host, config.bind_port)
                _, endpoint = await loop.create_datagram_endpoint(
                    lambda e=emulator, c=config, s=sock: VehicleEndpoint(e, c.target, self._clock, sock=s), sock=sock)
                self.endpoints.append(endpoint)
        except BaseException:
            await self.__aexit__(None, None, None)
            raise
        return self

    async def __aexit__(self, *exc) -> None:
        for endpoint in self.endpoints:
            if endpoint._transport is not None:
                endpoint._transport.close()
        self.endpoints.clear()

    async def run(self) -> None:
        last_s = self._clock()
        while True:
            await asyncio.sleep(self._dt_s)
            now_s = self._clock()
            dt_s = min(now_s - last_s, 0.1)   # after a stall, do not integrate one huge step
            last_s = now_s
            for endpoint in self.endpoints:
                endpoint.send(endpoint.emulator.tick(now_s, dt_s))
