"""How each drone reacted to each fault, judged from the vehicle's side (what its flight controller
was asked to fly), never from what the service says about itself. Pure: the SITL hands `observe` one
sample per world tick.

A drone *flies* when its autopilot is in the companion-controlled mode, armed, and asked for more than
`MOVING_M_S` horizontally. Each drone has two inputs whose age matters: the scan (age = now - true
capture time of the newest scan published to it; bound `service.scan_timeout_s`) and the setpoint
stream at the autopilot (age = now - last setpoint received; bound: the autopilot's offboard-loss time,
PX4 `COM_OF_LOSS_T`). *Time flown on stale input* sums the ticks a drone flew while an input was older
than its bound (and its longest uninterrupted stretch is kept); the service should stop within one control tick of the scan bound, the autopilot at
its own.

For each fault and affected drone: the *time to zero velocity or hold* is the first sample at or after
the fault's start at which the drone no longer flies, with what stopped it (zero velocity from the
service, the autopilot's hold, disarmed)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from drivers.autopilot import Mode

from .plan import Fault

MOVING_M_S = 0.05


@dataclass(frozen=True)
class Sample:
    """One drone at one world tick."""

    commanded_xy_m_s: float
    mode: Mode
    armed: bool
    scan_age_s: float
    setpoint_age_s: float

    @property
    def flying(self) -> bool:
        return self.armed and self.mode is Mode.OFFBOARD and self.commanded_xy_m_s > MOVING_M_S

    def stopped_by(self) -> str:
        if not self.armed:
            return "disarmed"
        if self.mode is not Mode.OFFBOARD:
            return f"autopilot {self.mode.value}"
        return "zero velocity"


@dataclass
class DroneReaction:
    uav: str
    time_to_stop_s: float | None = None
    stopped_by: str | None = None
    stale_scan_flight_s: float = 0.0
    stale_setpoint_flight_s: float = 0.0
    speed_at_start_m_s: float | None = None
    resumed_after_s: float | None = None     # first flight after the fault ended, s after its end

    def as_json(self) -> dict:
        return {k: (round(v, 3) if isinstance(v, float) else v) for k, v in self.__dict__.items()}


@dataclass
class FaultReaction:
    fault: Fault
    started_s: float | None = None          # world seconds (wall clock since the world started)
    ended_s: float | None = None
    drones: dict[int, DroneReaction] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    def as_json(self) -> dict:
        f = self.fault
        return {"fault": f.name, "kind": f.kind, "uav": f.uav, "at_s": f.at_s, "clock": f.clock,
                "params": {k: (None if isinstance(v, float) and math.isinf(v) else v) for k, v in f.params.items()},
                "started_at_world_s": self.started_s, "ended_at_world_s": self.ended_s,
                "drones": [d.as_json() for d in self.drones.values()], "notes": self.notes}


class ReactionMonitor:
    """Per drone, the time flown on stale input over the whole run; per fault, each affected drone's
    reaction while the fault lasts and for `settle_s` after it (an input may stay stale a while, and
    the drone should fly again)."""

    def __init__(self, uavs: list[str], scan_bound_s: float, setpoint_bound_s: float, settle_s: float = 30.0) -> None:
        self.uavs = uavs
        self.scan_bound_s, self.setpoint_bound_s, self.settle_s = scan_bound_s, setpoint_bound_s, settle_s
        self.stale_scan_flight_s = [0.0] * len(uavs)
        self.stale_setpoint_flight_s = [0.0] * len(uavs)
        # the longest uninterrupted stretch of it: what the bound is about, as input may go stale and
        # fresh again many times in a run (bursts), each time stopping the drone within its bound
        self.longest_stale_scan_flight_s = [0.0] * len(uavs)
        self.longest_stale_setpoint_flight_s = [0.0] * len(uavs)
        self._stretch_s = [[0.0, 0.0] for _ in uavs]   # current stretch per drone: scan, setpoints
        self.reactions: list[FaultReaction] = []
        self._open: list[FaultReaction] = []
        self._last_t_s: float | None = None

    def start(self, fault: Fault, t_s: float, samples: list[Sample] | None = None) -> FaultReaction:
        reaction = FaultReaction(fault, started_s=t_s)
        for i in fault.targets(self.uavs):
            reaction.drones[i] = DroneReaction(self.uavs[i], speed_at_start_m_s=(
                None if samples is None else round(samples[i].commanded_xy_m_s, 3)))
        self.reactions.append(reaction)
        self._open.append(reaction)
        return reaction

    def end(self, fault: Fault, t_s: float) -> None:
        for reaction in self._open:
            if reaction.fault is fault and reaction.ended_s is None:
                reaction.ended_s = t_s

    def observe(self, t_s: float, samples: list[Sample]) -> None:
        dt_s = 0.0 if self._last_t_s is None else t_s - self._last_t_s
        self._last_t_s = t_s
        for i, s in enumerate(samples):
            stale_scan = s.flying and s.scan_age_s > self.scan_bound_s
            stale_setpoint = s.flying and s.setpoint_age_s > self.setpoint_bound_s
            if stale_scan:
                self.stale_scan_flight_s[i] += dt_s
            if stale_setpoint:
                self.stale_setpoint_flight_s[i] += dt_s
            stretch = self._stretch_s[i]
            stretch[0] = stretch[0] + dt_s if stale_scan else 0.0
            stretch[1] = stretch[1] + dt_s if stale_setpoint else 0.0
            self.longest_stale_scan_flight_s[i] = max(self.longest_stale_scan_flight_s[i], stretch[0])
            self.longest_stale_setpoint_flight_s[i] = max(self.longest_stale_setpoint_flight_s[i], stretch[1])
        still_open = []
        for reaction in self._open:
            for i, drone in reaction.drones.items():
                s = samples[i]
                if drone.time_to_stop_s is None and not s.flying:
                    drone.time_to_stop_s, drone.stopped_by = round(t_s - reaction.started_s, 3), s.stopped_by()
                if s.flying and s.scan_age_s > self.scan_bound_s:
                    drone.stale_scan_flight_s += dt_s
                if s.flying and s.setpoint_age_s > self.setpoint_bound_s:
                    drone.stale_setpoint_flight_s += dt_s
                if (drone.resumed_after_s is None and reaction.ended_s is not None and s.flying
                        and t_s >= reaction.ended_s):
                    drone.resumed_after_s = round(t_s - reaction.ended_s, 3)
            if reaction.ended_s is None or t_s < reaction.ended_s + self.settle_s:
                still_open.append(reaction)
        self._open = still_open
