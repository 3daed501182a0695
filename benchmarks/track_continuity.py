"""Track continuity: how well each drone's tracker keeps the neighbours it could see, per scenario and
tracker settings, over whole simulated episodes (the drones fly PACNav on those tracks).

Per tick and observer, against ground truth:
- coverage: of the neighbours truly visible (in range, in the field of view, no trunk in the way: the
  simulator's own test, `sensors.visible_pairs`), the fraction with a confirmed track within
  `--match-radius-m` of their true position;
- identity swaps: a confirmed track's label is the drone nearest it when that one is within the match
  radius (else none); a swap is a track whose label changes from one drone to another (counted per
  drone-minute of flight);
- fragmentations: the other way round, a neighbour covered (a confirmed track within the match radius)
  by another track id than the last one that covered it, that one being gone or no longer near it: it
  was lost and tracked anew, so a follower's target id died with it (per drone-minute);
- ghosts: the fraction of confirmed track-ticks near no drone (false alarms confirmed, or tracks
  coasting away from the drone they followed).
Track positions are turned into the world frame as the observer's true position plus the offset it
perceives (track minus own local position), so odometry drift does not count against the tracker.
The flight's own outcome is printed too: tracker settings change what the planner is given.

    .venv/bin/python benchmarks/track_continuity.py [--scenarios harsh forest] [--config FILE ...]
        [--runs 20] [--seed 3000] [--workers 2] [--match-radius-m 1.0]

Every --config (an onboard TOML, e.g. with [tracker] keys) is one row per scenario, after the defaults.
"""

from __future__ import annotations

import argparse
import multiprocessing
import sys
import time
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import numpy as np

from pacnav_onboard.config.settings import OnboardConfig, load_config
from pacnav_onboard.core.pipeline import Diagnostics
from sim_bridge import sensors
from sim_bridge.metrics import wilson_interval
from sim_bridge.runner import run_episode
from sim_bridge.scenario import Scenario, load_scenario

ROOT = Path(__file__).resolve().parents[1]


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


def cell(scenario: Scenario, config: OnboardConfig, seeds: range, workers: int,
         match_radius_m: float) -> list[Continuity]:
    work = partial(measure, scenario=scenario, config=config, match_radius_m=match_radius_m)
    if workers <= 1:
        return [work(s) for s in seeds]
    with multiprocessing.get_context("spawn").Pool(min(workers, len(seeds))) as pool:
        return pool.map(work, seeds)


def row(scenario: str, label: str, runs: list[Continuity]) -> str:
    coverage = np.array([r.covered / r.visible for r in runs if r.visible])
    visible, covered = sum(r.visible for r in runs), sum(r.covered for r in runs)
    minutes = sum(r.drone_minutes for r in runs)
    swaps, fragmentations = sum(r.swaps for r in runs) / minutes, sum(r.fragmentations for r in runs) / minutes
    spread = coverage.std(ddof=1) if len(coverage) > 1 else 0.0
    ghosts = sum(r.ghost_ticks for r in runs) / max(sum(r.track_ticks for r in runs), 1)
    successes = sum(r.success for r in runs)
    lo, hi = wilson_interval(successes, len(runs))
    return (f"| {scenario} | {label} | {len(runs)} | {covered / visible:.1%} ± {spread:.1%} | "
            f"{swaps:.2f} | {fragmentations:.2f} | {ghosts:.1%} | {successes / len(runs):.0%} [{lo:.0%}, {hi:.0%}] | "
            f"{np.mean([r.arrived_fraction for r in runs]):.0%} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", nargs="+", default=["harsh", "forest"], help="names in config/scenarios")
    parser.add_argument("--config", nargs="*", type=Path, default=[], help="onboard TOML files, one row each")
    parser.add_argument("--runs", type=int, default=20, help="runs per row (default 20)")
    parser.add_argument("--seed", type=int, default=3000, help="first seed (default 3000: development seeds)")
    parser.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    parser.add_argument("--match-radius-m", type=float, default=1.0,
                        help="a track this close to a drone's true position is on it, m (default 1.0)")
    args = parser.parse_args()

    settings = [("default", OnboardConfig())] + [(path.stem, load_config(path)) for path in args.config]
    seeds = range(args.seed, args.seed + args.runs)
    lines = [f"{args.runs} runs per row, seeds {seeds[0]}–{seeds[-1]}, match radius {args.match_radius_m:g} m",
             "",
             "| scenario | tracker | runs | visible neighbours tracked (± sd over runs) | identity swaps per "
             "drone-minute | fragmentations per drone-minute | ghost tracks | success [95 % CI] | drones arrived |",
             "|---|---|---:|---:|---:|---:|---:|---|---:|"]
    for name in args.scenarios:
        scenario = load_scenario(ROOT / "config" / "scenarios" / f"{name}.toml")
        for label, config in settings:
            started = time.perf_counter()
            runs = cell(scenario, config, seeds, args.workers, args.match_radius_m)
            lines.append(row(name, label, runs))
            print(f"  {lines[-1]} ({time.perf_counter() - started:.0f} s)", file=sys.stderr, flush=True)
    print("\n".join(lines))


if __name__ == "__main__":
    main()
