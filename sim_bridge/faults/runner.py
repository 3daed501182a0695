"""Applies a fault plan to a running full-stack SITL (`pacnav-sim sitl --spawn --faults FILE.toml`).

Times are wall seconds since the world loop started ("world" clock) or since every drone was airborne
("episode" clock, the default). The MAVLink and sensor faults are states the proxies and the sensor
filter ask about (`active`, `impairment`); the process faults are actions `drive` takes on time:

- `service_kill`: SIGKILL the drone's service; after `restart_after_s` (systemd's RestartSec, 1 s in
  deploy/pacnav-onboard@.service), once the killed process has exited, start it again with the same
  config, as `Restart=on-failure` does.
- `autopilot_reboot`: the vehicle's autopilot goes silent for `gap_s` and comes back booted afresh
  (disarmed, its boot mode, its boot clock reset); the airframe keeps its state.
- `zenoh_restart`: the simulator's Zenoh session (every drone's sensor publisher and the rendezvous
  point) closes and reopens after `gap_s`.
- `cpu_starvation`: `processes` busy processes at the services' priority for `duration_s`.
- `junk`, `foreign_commands`: a `junk_sender.JunkSender` sends for `duration_s`.
"""

from __future__ import annotations

import asyncio
import contextlib
import signal
import subprocess
import sys
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field

from .link import CLEAN, Impairment
from .plan import Fault, FaultPlan
from .reactions import ReactionMonitor, Sample

LINK_KINDS = ("mavlink_loss", "mavlink_blackout")
SENDER_KINDS = ("junk", "foreign_commands")
POLL_S = 0.02


@dataclass
class Handles:
    """What the runner acts on, owned by the SITL: the services (replaced in place on a restart), the
    UDP endpoints of the emulators, the simulator's Zenoh session, and how to start a service."""

    services: list
    endpoints: list
    hub: object
    respawn: Callable[[int, int], Awaitable[object]]     # (drone index, restart number) -> ServiceProcess
    samples: Callable[[], list[Sample]]
    flavour: object = None
    sender: Callable[[Fault], object] | None = None    # a fault -> its JunkSender


@dataclass
class FaultRunner:
    plan: FaultPlan
    uavs: list[str]
    monitor: ReactionMonitor
    episode_start_s: float | None = None      # world seconds when the episode clock started
    killed: list = field(default_factory=list)          # ServiceProcess objects the faults killed
    restarts: int = 0
    _started: set = field(default_factory=set)
    _ended: set = field(default_factory=set)
    _busy: list = field(default_factory=list)
    senders: dict = field(default_factory=dict)          # fault index -> (JunkSender, its task)

    def start_s(self, fault: Fault) -> float | None:
        if fault.clock == "world":
            return fault.at_s
        return None if self.episode_start_s is None else self.episode_start_s + fault.at_s

    def active(self, fault: Fault, t_s: float) -> bool:
        start = self.start_s(fault)
        return start is not None and start <= t_s < start + fault.duration_s

    def impairment(self, i: int, direction: str, t_s: float) -> Impairment:
        """The impairment of drone `i`'s MAVLink link in `direction` now (the first active fault's)."""
        for fault in self.plan.of_kind(*LINK_KINDS):
            p = fault.params
            if i in fault.targets(self.uavs) and p["direction"] in ("both", direction) and self.active(fault, t_s):
                if fault.kind == "mavlink_blackout":
                    return Impairment(blackout=True)
                return Impairment(p["loss"], p["delay_s"], p["jitter_s"], p["duplicate"], p["reorder"])
        return CLEAN

    # -- process faults and the fault log ----------------------------------------------------------------

    async def drive(self, clock: Callable[[], float], handles: Handles) -> None:
        """Start and end every fault on time until cancelled; cleans up what it started."""
        try:
            while True:
                t_s = clock()
                for fault in self.plan.faults:
                    start = self.start_s(fault)
                    if start is None:
                        continue
                    if fault.index not in self._started and t_s >= start:
                        self._started.add(fault.index)
                        self.monitor.start(fault, t_s, handles.samples())
                        await self._begin(fault, handles)
                    if fault.index in self._started and fault.index not in self._ended \
                            and t_s >= start + fault.duration_s:
                        self._ended.add(fault.index)
                        await self._finish(fault, handles)
                        self.monitor.end(fault, clock())
                await asyncio.sleep(POLL_S)
        finally:
            self._stop_busy()
            for _, task in self.senders.values():
                task.cancel()

    async def _begin(self, fault: Fault, h: Handles) -> None:
        targets = fault.targets(self.uavs)
        if fault.kind == "service_kill":
            for i in targets:
                service = h.services[i]
                service.killed_by_fault = True
                with contextlib.suppress(ProcessLookupError):
                    service.process.send_signal(signal.SIGKILL)
                self.killed.append(service)
        elif fault.kind == "autopilot_reboot":
            from sim_bridge.emulator import rules

            for i in targets:
                endpoint = h.endpoints[i]
                endpoint.silent = True
                emulator = endpoint.emulator
                emulator.rules = rules.boot(emulator.flavour)
                emulator.boot_s = time.monotonic()   # the emulators' clock (EmulatorServer's)
        elif fault.kind == "zenoh_restart":
            h.hub.pause()
        elif fault.kind in SENDER_KINDS:
            sender = h.sender(fault)
            self.senders[fault.index] = (sender, asyncio.create_task(sender.run(), name=f"faults:{fault.name}"))
        elif fault.kind == "cpu_starvation":
            for _ in range(fault.params["processes"]):
                self._busy.append(subprocess.Popen([sys.executable, "-c", "while True: pass"],
                                                   stdin=subprocess.DEVNULL, start_new_session=True))

    async def _finish(self, fault: Fault, h: Handles) -> None:
        targets = fault.targets(self.uavs)
        if fault.kind == "service_kill":
            for i in targets:
                await h.services[i].process.wait()   # as systemd, restart once the killed process is gone
                self.restarts += 1
                h.services[i] = await h.respawn(i, self.restarts)
        elif fault.kind == "autopilot_reboot":
            for i in targets:
                h.endpoints[i].silent = False
        elif fault.kind == "zenoh_restart":
            h.hub.resume()
        elif fault.kind in SENDER_KINDS:
            self.senders[fault.index][1].cancel()
        elif fault.kind == "cpu_starvation":
            self._stop_busy()

    def _stop_busy(self) -> None:
        for process in self._busy:
            with contextlib.suppress(ProcessLookupError):
                process.kill()
            process.wait()
        self._busy.clear()

    def report(self) -> list[dict]:
        out = []
        for reaction in self.monitor.reactions:
            entry = reaction.as_json()
            if reaction.fault.kind == "service_kill":
                entry["killed"] = [{"uav": s.uav, "pid": s.pid, "exit_code": s.process.returncode}
                                   for s in self.killed if s.uav in {d["uav"] for d in entry["drones"]}]
            if reaction.fault.index in self.senders:
                sender, task = self.senders[reaction.fault.index]
                entry.update(sender.report())
                if task.done() and not task.cancelled() and task.exception() is not None:
                    entry["notes"].append(f"sending failed: {task.exception()!r}")
            out.append(entry)
        for fault in self.plan.faults:
            if fault.index not in self._started:
                out.append({"fault": fault.name, "kind": fault.kind, "uav": fault.uav, "at_s": fault.at_s,
                            "clock": fault.clock, "started_at_world_s": None,
                            "notes": ["never started: the episode ended (or never began) before its time"]})
        return out
