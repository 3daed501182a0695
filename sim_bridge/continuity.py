"""Track continuity against ground truth (docs/design.md §5, §6): how well each drone's tracker keeps the
neighbours it could see, measured during a simulated episode by a runner probe (`runner.Probe`).

Per tick and observer:
- coverage: of the neighbours truly visible (in range, in the field of view, no trunk in the way: the
  simulator's own test, `sensors.visible_pairs`), the fraction with a confirmed track within the match
  radius of their true position;
- identity swaps: a confirmed track's label is the drone nearest it when that one is within the match
  radius (else none); a swap is a track whose label changes from one drone to another;
- fragmentations: the other way round, a neighbour covered (a confirmed track within the match radius)
  by another track id than the last one that covered it, that one being gone or no longer near it: it
  was lost and tracked anew, so a follower's target id died with it;
- ghosts: confirmed track-ticks near no drone (false alarms confirmed, or tracks coasting away from the
  drone they followed).
Track positions are turned into the world frame as the observer's true position plus the offset it
perceives (track minus own local position), so odometry drift does not count against the tracker.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pacnav_onboard.config.settings import OnboardConfig
from pacnav_onboard.core.pipeline import Diagnostics

from . import sensors
from .runner import run_episode
from .scenario import Scenario


@dataclass(frozen=True)
class Continuity:
    """One run's counts (small: it crosses processes)."""

    visible: int          # observer-neighbour-ticks truly visible
    covered: int          # ... of which with a confirmed track near the neighbour
    track_ticks: int      # confirmed track-ticks
    ghost_ticks: int      # ... near no drone
    swaps: int
    fragmentations: int
    drone_minutes: float
    success: bool
    arrived_fraction: float


class ContinuityProbe:
    """The runner's probe (`runner.Probe`) accumulating `Continuity`'s counts tick by tick."""

    def __init__(self, scenario: Scenario, match_radius_m: float) -> None:
        self.spec, self.match_radius_m = scenario.sensors.detections, match_radius_m
        self.labels: list[dict[int, int]] = [{} for _ in range(scenario.swarm.count)]      # track → drone
        self.covering: list[dict[int, int]] = [{} for _ in range(scenario.swarm.count)]    # drone → track
        self.visible = self.covered = self.track_ticks = self.ghost_ticks = self.swaps = self.fragmentations = 0

    def __call__(self, world, t_s: float, positions_world_m: np.ndarray, yaws_rad: np.ndarray,
                 local_enu_m: np.ndarray, diagnostics: list[Diagnostics]) -> None:
        pairs = sensors.visible_pairs(world.forest, positions_world_m, yaws_rad, self.spec)
        truth = positions_world_m[:, :2]
        for i, d in enumerate(diagnostics):
            seen = pairs[pairs[:, 0] == i, 1]
            self.visible += len(seen)
            tracks = d.tracks
            if not len(tracks):
                continue
            world_xy = truth[i] + tracks.position_enu_m[:, :2] - local_enu_m[i, :2]
            distance = np.linalg.norm(world_xy[:, None, :] - truth[None, :, :], axis=2)   # (tracks, drones)
            distance[:, i] = np.inf
            near = distance <= self.match_radius_m
            self.covered += int(near[:, seen].any(axis=0).sum())
            nearest = distance.argmin(axis=1)
            matched = near[np.arange(len(tracks)), nearest]
            self.track_ticks += len(tracks)
            self.ghost_ticks += int((~matched).sum())
            ids = np.asarray(tracks.track_ids)
            labels = self.labels[i]
            for track_id, drone in zip(ids[matched].tolist(), nearest[matched].tolist()):
                if labels.get(track_id, drone) != drone:
                    self.swaps += 1
                labels[track_id] = drone
            covering, rows = self.covering[i], {track_id: row for row, track_id in enumerate(ids.tolist())}
            on = np.flatnonzero(near.any(axis=0))
            for drone, track_id in zip(on.tolist(), ids[distance[:, on].argmin(axis=0)].tolist()):
                previous = covering.get(drone, track_id)
                if previous != track_id:
                    if previous in rows and near[rows[previous], drone]:
                        continue           # the old track still covers it too: a duplicate, no break
                    self.fragmentations += 1
                covering[drone] = track_id


def measure(seed: int, scenario: Scenario, config: OnboardConfig, match_radius_m: float) -> Continuity:
    """One episode flown with `config`, measured by a `ContinuityProbe`."""
    probe = ContinuityProbe(scenario, match_radius_m)
    result = run_episode(scenario, seed, config=config, probe=probe)
    return Continuity(probe.visible, probe.covered, probe.track_ticks, probe.ghost_ticks, probe.swaps,
                      probe.fragmentations,
                      scenario.swarm.count * result.sim_time_s / 60.0, result.outcome.success,
                      result.outcome.arrived_fraction)
