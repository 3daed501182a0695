"""Sensor faults on the Zenoh side, as the perception host would cause them: a stall (nothing
published), a delay (each output published `delay_s` after its capture), bursts (outputs held and
published together every `burst_s`), and a clock offset of the sensor host (stamps off by `offset_s`,
the capture itself on time). Pure: the SITL pushes each drone's outputs with the world time and
publishes what `due` releases; `newest_capture_s` is the true capture time of the newest output
released per drone and channel (what the reaction measures staleness by)."""

from __future__ import annotations

import collections
import dataclasses
import heapq
import itertools
import math
from typing import Any, Callable, Iterable

from .plan import Fault

CHANNELS = ("detections", "scan")
KINDS = ("sensor_stall", "sensor_delay", "sensor_burst", "sensor_clock_offset")


def _applies(fault: Fault, channel: str) -> bool:
    return fault.params["channel"] in ("both", channel)


class SensorFaults:
    """Applies the active sensor faults of `faults` to each output. `active(fault, t_s)` says whether a
    fault is in effect at world time `t_s` (the runner knows when the episode clock started)."""

    def __init__(self, faults: Iterable[Fault], uavs: list[str], active: Callable[[Fault, float], bool]) -> None:
        self.faults = [f for f in faults if f.kind in KINDS]
        self.uavs = uavs
        self.active = active
        self._held: list[tuple[float, int, int, str, Any, float]] = []   # (release, order, drone, channel, item, capture)
        self._order = itertools.count()
        self.counts: collections.Counter[str] = collections.Counter()
        self.newest_capture_s = {c: [-math.inf] * len(uavs) for c in CHANNELS}

    def _faults_on(self, i: int, channel: str, t_s: float) -> list[Fault]:
        return [f for f in self.faults if i in f.targets(self.uavs) and _applies(f, channel) and self.active(f, t_s)]

    def push(self, t_s: float, i: int, channel: str, item: Any) -> None:
        """One output of drone `i` captured at world time `t_s` (its stamp is `item.t_s`)."""
        release, capture = t_s, t_s
        for fault in self._faults_on(i, channel, t_s):
            p = fault.params
            if fault.kind == "sensor_stall":
                self.counts[f"{channel}.stalled"] += 1
                return
            if fault.kind == "sensor_delay":
                release = max(release, t_s + p["delay_s"])
            elif fault.kind == "sensor_burst":
                period = p["burst_s"]
                release = max(release, (math.floor(t_s / period) + 1) * period)
            elif fault.kind == "sensor_clock_offset":
                item = dataclasses.replace(item, t_s=item.t_s + p["offset_s"])
                self.counts[f"{channel}.restamped"] += 1
        if release > t_s:
            self.counts[f"{channel}.held"] += 1
        heapq.heappush(self._held, (release, next(self._order), i, channel, item, capture))

    def due(self, t_s: float) -> list[tuple[int, str, Any]]:
        """Everything to publish now, oldest release first: (drone, channel, item)."""
        out = []
        while self._held and self._held[0][0] <= t_s + 1e-9:
            _, _, i, channel, item, capture = heapq.heappop(self._held)
            self.newest_capture_s[channel][i] = max(self.newest_capture_s[channel][i], capture)
            out.append((i, channel, item))
        return out
