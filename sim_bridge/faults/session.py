"""One SITL run's fault machinery, in the order the SITL uses it: the vehicles' MAVLink goes through
one `LossyProxy` each (when the plan has MAVLink faults), every sensor output through `SensorFaults`,
every world tick feeds the `ReactionMonitor`, and `FaultRunner.drive` starts and ends the faults; at
the end `report` is what metrics.json gets under "faults"."""

from __future__ import annotations

import asyncio
import contextlib
import random
import time

import numpy as np

from drivers.sensor_source import Channel
from sim_bridge.emulator import rules
from sim_bridge.emulator.udp import EndpointConfig

from .junk_sender import JunkSender, Ports, zenoh_tcp_address
from .link import LossyProxy
from .plan import FaultPlan
from .reactions import ReactionMonitor, Sample
from .runner import LINK_KINDS, FaultRunner, Handles
from .sensors import SensorFaults


def _free_udp_block(count: int, host: str, rng: random.Random) -> int:
    from sim_bridge.sitl_config import _udp_block_free

    for _ in range(200):
        base = rng.randrange(32000, 40000 - count)
        if _udp_block_free(base, count, host):
            return base
    raise OSError("no free block of UDP ports for the MAVLink proxies")


class FaultSession:
    def __init__(self, plan: FaultPlan, uavs: list[str], scan_bound_s: float, setpoint_bound_s: float,
                 zenoh_endpoint: str = "tcp/127.0.0.1:7447") -> None:
        self.plan, self.uavs, self.zenoh_endpoint = plan, uavs, zenoh_endpoint
        self.monitor = ReactionMonitor(uavs, scan_bound_s, setpoint_bound_s)
        self.runner = FaultRunner(plan, uavs, self.monitor)
        self.sensors = SensorFaults(plan.faults, uavs, self.runner.active)
        self.proxies: list[LossyProxy] = []
        self._proxy_base: int | None = None
        self._service_ports: list[int] = []
        self._host = "127.0.0.1"
        self._emulators: list = []
        self._t_s = 0.0
        self._stack = contextlib.AsyncExitStack()

    @property
    def proxied(self) -> bool:
        return bool(self.plan.of_kind(*LINK_KINDS))

    def route(self, endpoints: list[EndpointConfig]) -> list[EndpointConfig]:
        """The emulators' endpoints, sending to a proxy each instead of to their service."""
        self._service_ports = [e.target[1] for e in endpoints]
        self._host = endpoints[0].target[0]
        if not self.proxied:
            return endpoints
        host = self._host
        self._proxy_base = _free_udp_block(len(endpoints), host, random.Random())
        return [EndpointConfig(e.bind_host, e.bind_port, (host, self._proxy_base + k)) for k, e in enumerate(endpoints)]

    async def __aenter__(self) -> FaultSession:
        if self._proxy_base is not None:
            seeds = np.random.SeedSequence(self.plan.seed).spawn(len(self._service_ports))
            for k, port in enumerate(self._service_ports):
                proxy = LossyProxy(self._proxy_base + k, port,
                                   lambda direction, k=k: self.runner.impairment(k, direction, self._t_s),
                                   np.random.default_rng(seeds[k]))
                self.proxies.append(await self._stack.enter_async_context(proxy))
        return self

    async def __aexit__(self, *exc) -> None:
        await self._stack.aclose()

    def publish(self, hub, output, t_s: float) -> tuple[int, int]:
        """Push one tick's sensor outputs through the sensor faults, publish what is due."""
        self._t_s = t_s
        for i in range(len(self.uavs)):
            if output.frames is not None:
                self.sensors.push(t_s, i, "detections", output.frames[i])
            if output.scans is not None:
                self.sensors.push(t_s, i, "scan", output.scans[i])
        frames = scans = 0
        for i, channel, item in self.sensors.due(t_s):
            sent = hub.publish_one(i, Channel(channel), item)
            frames += sent and channel == "detections"
            scans += sent and channel == "scan"
        return frames, scans

    def samples(self, sim, now_s: float) -> list[Sample]:
        t_s = now_s - sim.start_s
        out = []
        for i, emulator in enumerate(sim.emulators):
            out.append(Sample(float(np.hypot(*sim.commands_enu_m_s[i][:2])), emulator.mode, emulator.armed,
                              t_s - self.sensors.newest_capture_s["scan"][i],
                              now_s - emulator.rules.last_setpoint_s))
        return out

    def observe(self, sim, now_s: float) -> None:
        t_s = self._t_s = now_s - sim.start_s
        if self.runner.episode_start_s is None and sim.episode.start_s is not None:
            self.runner.episode_start_s = t_s
        self.monitor.observe(t_s, self.samples(sim, now_s))

    def drive(self, sim, services: list, endpoints: list, hub, respawn) -> asyncio.Task:
        def clock() -> float:
            return time.monotonic() - sim.start_s

        self._emulators = sim.emulators
        ports = Ports([(self._host, p) for p in self._service_ports],
                      [(self._host, e.local_port) for e in endpoints], zenoh_tcp_address(self.zenoh_endpoint))

        def sender(fault) -> JunkSender:
            return JunkSender(fault, self.uavs, ports, hub, sim.emulators[0].flavour, self.plan.seed)

        handles = Handles(services, endpoints, hub, respawn, lambda: self.samples(sim, sim.start_s + clock()),
                          sender=sender)
        return asyncio.create_task(self.runner.drive(clock, handles), name="faults")

    def report(self) -> dict:
        return {"seed": self.plan.seed, "scan_bound_s": self.monitor.scan_bound_s,
                "setpoint_bound_s": self.monitor.setpoint_bound_s,
                "stale_scan_flight_s": {u: round(v, 3) for u, v in zip(self.uavs, self.monitor.stale_scan_flight_s)},
                "stale_setpoint_flight_s": {u: round(v, 3) for u, v in
                                            zip(self.uavs, self.monitor.stale_setpoint_flight_s)},
                "longest_stale_scan_flight_s": {u: round(v, 3) for u, v in
                                                zip(self.uavs, self.monitor.longest_stale_scan_flight_s)},
                "longest_stale_setpoint_flight_s": {u: round(v, 3) for u, v in
                                                    zip(self.uavs, self.monitor.longest_stale_setpoint_flight_s)},
                "sensor_filter": dict(self.sensors.counts),
                "mavlink_proxy": {u: p.counts() for u, p in zip(self.uavs, self.proxies)},
                "autopilot_rejected": {u: dict(e.frames_rejected) for u, e in zip(self.uavs, self._emulators)},
                "service_restarts": self.runner.restarts,
                "events": self.runner.report()}


def setpoint_bound_s(emulator) -> float:
    """The autopilot's offboard-loss time (PX4 COM_OF_LOSS_T, ArduPilot GUID_TIMEOUT)."""
    return rules.offboard_loss_s(emulator.rules, emulator.parameters)
