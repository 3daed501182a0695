"""The `junk` and `foreign_commands` faults on the wire: while active, `rate_hz` times a second per port,

- `junk` sends each targeted drone's service (its MAVLink UDP port) and autopilot (the emulator's UDP
  port) one datagram of `junk.mavlink_datagram` from foreign systems, publishes a mutated detection
  frame and scan that the decoders reject on the drone's Zenoh keys, and writes random bytes into a
  fresh TCP connection to the simulator's Zenoh listener (the one port every session meets at);
- `foreign_commands` sends each targeted autopilot one well-formed unsigned command from a foreign
  system (`junk.foreign_command`: a mode change, a force disarm or a velocity setpoint).

What was sent is counted per drone and port (`counts`); what the receivers made of it is theirs to
count (the service's `rejected.*` and `autopilot.packets_rejected`, the emulator's `frames_rejected`)."""

from __future__ import annotations

import asyncio
import collections
import contextlib
import random
import time
from dataclasses import dataclass

from drivers import payloads
from drivers.sensor_source import Channel
from drivers.zenoh_io import key_expr

from . import junk
from .plan import Fault

TCP_TIMEOUT_S = 0.5


@dataclass(frozen=True)
class Ports:
    """Where drone k's inputs arrive: its service's and its autopilot's UDP (host, port), and the
    Zenoh listener's TCP (host, port)."""

    service_udp: list[tuple[str, int]]
    autopilot_udp: list[tuple[str, int]]
    zenoh_tcp: tuple[str, int]


def zenoh_tcp_address(endpoint: str) -> tuple[str, int]:
    """"tcp/127.0.0.1:7447" → ("127.0.0.1", 7447)."""
    host, _, port = endpoint.split("/", 1)[1].rpartition(":")
    return host, int(port)


class _Udp(asyncio.DatagramProtocol):
    def error_received(self, exc) -> None:
        pass   # nobody listening on that port (a service restarting): normal for UDP


class JunkSender:
    """One `junk` or `foreign_commands` fault's sending; `run` until cancelled."""

    def __init__(self, fault: Fault, uavs: list[str], ports: Ports, hub, flavour, seed: int) -> None:
        self.fault, self.uavs, self.ports, self.hub, self.flavour = fault, uavs, ports, hub, flavour
        self.targets = fault.targets(uavs)
        self.rng = random.Random(f"{seed}/{fault.index}")
        own = range(1, len(uavs) + 1)    # the swarm's system ids: vehicle k and its service are k + 1
        self.sources = junk.foreign_systems(self.rng, own)
        self.encoders = junk.Encoders()
        self.counts: dict[str, collections.Counter[str]] = {uavs[i]: collections.Counter() for i in self.targets}
        self.zenoh_tcp: collections.Counter[str] = collections.Counter()

    async def run(self) -> None:
        loop = asyncio.get_running_loop()
        transport, _ = await loop.create_datagram_endpoint(_Udp, local_addr=(self.ports.zenoh_tcp[0], 0))
        period_s = 1.0 / self.fault.params["rate_hz"]
        deadline_s = time.monotonic()
        try:
            while True:
                if self.fault.kind == "junk":
                    self._junk_once(transport)
                    await self._tcp_junk()
                else:
                    self._commands_once(transport)
                deadline_s = max(deadline_s + period_s, time.monotonic())
                await asyncio.sleep(deadline_s - time.monotonic())
        finally:
            transport.close()

    def _junk_once(self, transport) -> None:
        rng, now_s = self.rng, time.time()
        for i in self.targets:
            counts = self.counts[self.uavs[i]]
            for port, address in (("service_udp", self.ports.service_udp[i]),
                                  ("autopilot_udp", self.ports.autopilot_udp[i])):
                transport.sendto(junk.mavlink_datagram(rng, self.sources, self.encoders), address)
                counts[port] += 1
            if self.hub.is_open:
                for channel, valid, decoder in ((Channel.DETECTIONS, junk.valid_detections, payloads.decode_detections),
                                                (Channel.SCAN, junk.valid_scan, payloads.decode_scan)):
                    self.hub.put(key_expr(self.hub.settings, self.uavs[i], channel),
                                 junk.rejected_payload(rng, valid, decoder, now_s))
                    counts[f"zenoh_{channel.value}"] += 1

    async def _tcp_junk(self) -> None:
        """Random bytes on a fresh connection to the Zenoh listener, closed at once."""
        try:
            async with asyncio.timeout(TCP_TIMEOUT_S):
                _, writer = await asyncio.open_connection(*self.ports.zenoh_tcp)
                data = self.rng.randbytes(self.rng.randint(1, 512))
                writer.write(data)
                await writer.drain()
                writer.close()
                with contextlib.suppress(OSError):
                    await writer.wait_closed()
            self.zenoh_tcp["connections"] += 1
            self.zenoh_tcp["bytes"] += len(data)
        except (OSError, TimeoutError):
            self.zenoh_tcp["refused"] += 1   # the listener is down (a Zenoh restart) or not accepting

    def _commands_once(self, transport) -> None:
        for i in self.targets:
            source = self.sources[i % len(self.sources)]
            kind, frame = junk.foreign_command(self.rng, self.encoders[source], i + 1, self.flavour)
            transport.sendto(frame, self.ports.autopilot_udp[i])
            self.counts[self.uavs[i]][kind] += 1

    def report(self) -> dict:
        out: dict = {"from": [list(s) for s in self.sources], "sent": {u: dict(c) for u, c in self.counts.items()}}
        if self.fault.kind == "junk":
            out["zenoh_tcp"] = dict(self.zenoh_tcp)
        return out
