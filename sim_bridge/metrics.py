"""What a run and a batch of runs measured (docs/design.md §6; the JSON is §7): collisions, arrival (of the swarm and of
each drone), separation, clearance, why a failed run failed (`FAILURE_CLASSES`), target switches and
losses, time without tracks and speed, computed from recorded trajectories by pure functions, and the
metrics JSON whose keys `METRICS_KEYS` and `PER_RUN_KEYS` fix.

Distances: `min_separation_m` is centre to centre between drones, in 3-D when the trajectory has
heights (bodies are balls: they touch at 2·body radius, so a drone passing over a landed one does not
collide); `min_tree_clearance_m` is horizontal, from a drone's centre to the nearest trunk surface (trunks
are taller than the flight; touch at 1·body radius).

The metrics JSON is versioned (`SCHEMA_VERSION`); the README's "Reading the metrics" lists its keys.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from statistics import NormalDist
from typing import Mapping, Sequence

import numpy as np
from scipy.cluster.hierarchy import fcluster, linkage
from scipy.stats import binomtest

from pacnav_onboard.core.compiled import kernel

from .world import Forest, uav_name

#: 1: the keys of docs/design.md §7 and the failure analysis; 2: adds schema_version, clearer names beside
#: ambiguous ones (per_drone_minute, sim_time_total_s), informed drones and arrival times by drone name,
#: and (`describe_runs`) the inputs and the code revision
SCHEMA_VERSION = 2
METRICS_KEYS = (
    "scenario", "controller", "runs", "seed", "success_rate", "success_ci95", "time_to_goal_s", "collisions",
    "runs_with_collision", "min_separation_m", "min_tree_clearance_m", "target_switches_per_uav_min",
    "sim_time_s", "wall_time_s", "realtime_factor", "per_run", "failures", "arrived_fraction",
    "time_fraction", "target_losses_per_uav_min", "forced_switches_per_uav_min",
    "schema_version", "sim_time_total_s", "target_switches_per_drone_minute", "target_losses_per_drone_minute",
    "forced_switches_per_drone_minute",
)
PER_RUN_KEYS = ("seed", "success", "time_to_goal_s", "collisions", "min_separation_m", "min_tree_clearance_m",
                "failure", "arrived_fraction", "arrival_time_s", "time_s", "target_losses",
                "forced_switches", "drones", "informed_drones", "arrival_time_by_drone_s")

# Why a failed run failed: the first class of `classify_failure`'s rules that applies, in this order.
FAILURE_CLASSES = ("collision", "stragglers", "split", "stuck", "timeout_moving")
STRAGGLERS_MIN_ARRIVED_FRACTION = 0.75   # "most arrived": at least this fraction of the drones
STUCK_WINDOW_S = 10.0                    # motion is judged over the last this many seconds of the run
STUCK_MAX_SPEED_M_S = 0.2                # path length over the window / window below this: not moving
STUCK_MIN_FRACTION = 0.5                 # of the drones that never arrived

_PAIR_CHUNK_ELEMENTS = 2_000_000   # bounds the memory of the vectorised all-pairs distances


@dataclass(frozen=True)
class CollisionEvent:
    """The onset of an overlap: `kind` "uav_uav" (a, b drones) or "uav_tree" (a drone, b = -1: drone a
    touched some trunk; contact with several trunks at once is one event)."""

    t_s: float
    kind: str
    a: int
    b: int
    position_m: tuple[float, float]


@dataclass(frozen=True)
class RunOutcome:
    """The measured result of one run."""

    success: bool
    time_to_goal_s: float | None
    collisions: tuple[CollisionEvent, ...]
    min_separation_m: float
    min_tree_clearance_m: float
    arrival_times_s: tuple[float | None, ...] = ()   # per drone: first entry into the arrival radius
    failure: str | None = None                        # one of FAILURE_CLASSES for a failed run

    @property
    def arrived_fraction(self) -> float:
        """Fraction of the drones that entered the arrival radius by the end of the run."""
        n = len(self.arrival_times_s)
        return sum(t is not None for t in self.arrival_times_s) / n if n else 0.0

    @property
    def uav_uav(self) -> int:
        return sum(e.kind == "uav_uav" for e in self.collisions)

    @property
    def uav_tree(self) -> int:
        return sum(e.kind == "uav_tree" for e in self.collisions)


@dataclass(frozen=True)
class RunSummary:
    """One run as the batch report sees it (no trajectories: cheap to send between processes). `time_s`
    maps a condition of `recorder.conditions` to the seconds each drone spent in it; `target_losses` and
    `forced_switches` are per drone (`recorder.PipelineRecorder`)."""

    seed: int
    outcome: RunOutcome
    drones: int
    target_switches: int
    sim_time_s: float
    wall_time_s: float
    time_s: Mapping[str, tuple[float, ...]] = field(default_factory=dict)
    target_losses: tuple[int, ...] = ()
    forced_switches: tuple[int, ...] = ()
    informed: tuple[int, ...] = ()   # the informed drones' indices

    def as_json(self) -> dict:
        o = self.outcome
        return {"seed": self.seed, "success": o.success, "time_to_goal_s": o.time_to_goal_s,
                "collisions": {"uav_uav": o.uav_uav, "uav_tree": o.uav_tree},
                "min_separation_m": _finite_or_none(o.min_separation_m),
                "min_tree_clearance_m": _finite_or_none(o.min_tree_clearance_m),
                "failure": o.failure, "arrived_fraction": o.arrived_fraction,
                "arrival_time_s": list(o.arrival_times_s),
                "time_s": {k: list(v) for k, v in self.time_s.items()},
                "target_losses": list(self.target_losses), "forced_switches": list(self.forced_switches),
                "target_switches": self.target_switches, "sim_time_s": self.sim_time_s,
                "wall_time_s": self.wall_time_s, "drones": self.drones,
                "informed_drones": [uav_name(i) for i in self.informed],
                "arrival_time_by_drone_s": {uav_name(i): t for i, t in enumerate(o.arrival_times_s)}}


def _finite_or_none(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def wilson_interval(successes: int, trials: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion:
    (p̂ + z²/2n ± z √(p̂(1−p̂)/n + z²/4n²)) / (1 + z²/n); (0, 1) without trials."""
    if trials == 0:
        return (0.0, 1.0)
    z = NormalDist().inv_cdf(0.5 + confidence / 2)
    p = successes / trials
    denominator = 1 + z * z / trials
    centre = (p + z * z / (2 * trials)) / denominator
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / denominator
    # At 0 or all successes the bound is exactly 0 or 1; rounding can leave it a hair inside (2.8e-17 for
    # 0 of 10), and then p̂ − lower is negative, which an error bar refuses.
    return (0.0 if successes == 0 else max(0.0, centre - half), 1.0 if successes == trials else min(1.0, centre + half))


@dataclass(frozen=True)
class PairedComparison:
    """Two controllers' runs on the same seeds (`compare_paired`): A against B."""

    seeds: int                    # seeds both flew
    only_a: tuple[int, ...]       # seeds whose whole swarm arrived with A only
    only_b: tuple[int, ...]
    mcnemar_p: float              # exact McNemar: two-sided binomial test on the discordant seeds
    verdict: str                  # "ahead", "behind" or "level": A's Wilson interval against B's
    a_sooner: int                 # seeds where both arrived, A sooner
    b_sooner: int
    median_difference_s: float | None   # median over those seeds of A's time to goal minus B's


def compare_paired(a_runs: Sequence[Mapping], b_runs: Sequence[Mapping]) -> PairedComparison:
    """Compare two lists of per-run metrics (`per_run` of the metrics JSON) seed by seed. The verdict
    follows this project's rule: a success rate is ahead or behind only when the two Wilson 95 %
    intervals do not overlap; McNemar's p is given beside it (the paired test, more sensitive)."""
    a = {r["seed"]: r for r in a_runs}
    b = {r["seed"]: r for r in b_runs}
    seeds = sorted(a.keys() & b.keys())
    only_a = tuple(s for s in seeds if a[s]["success"] and not b[s]["success"])
    only_b = tuple(s for s in seeds if b[s]["success"] and not a[s]["success"])
    discordant = len(only_a) + len(only_b)
    p = binomtest(len(only_a), discordant).pvalue if discordant else 1.0
    (a_lo, a_hi), (b_lo, b_hi) = (wilson_interval(sum(runs[s]["success"] for s in seeds), len(seeds))
                                  for runs in (a, b))
    verdict = "ahead" if a_lo > b_hi else "behind" if a_hi < b_lo else "level"
    both = [a[s]["time_to_goal_s"] - b[s]["time_to_goal_s"] for s in seeds if a[s]["success"] and b[s]["success"]]
    return PairedComparison(len(seeds), only_a, only_b, float(p), verdict, sum(d < 0 for d in both),
                            sum(d > 0 for d in both), float(np.median(both)) if both else None)


def rising_edges(active: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(tick, column) of every False→True transition of a (T, K) boolean array; active at tick 0 counts."""
    previous = np.vstack([np.zeros((1, active.shape[1]), dtype=bool), active[:-1]])
    return np.nonzero(active & ~previous)


def pair_distances(positions_m: np.ndarray, start: int = 0, stop: int | None = None) -> np.ndarray:
    """Centre distances (T', N(N−1)/2) between all drone pairs (i < j, row-major) for ticks start:stop."""
    n = positions_m.shape[1]
    i, j = np.triu_indices(n, k=1)
    chunk = positions_m[start:stop]
    return np.linalg.norm(chunk[:, i] - chunk[:, j], axis=2)


def separation_series(positions_m: np.ndarray) -> np.ndarray:
    """Minimum centre distance between any two drones at each tick (inf for one drone)."""
    t, n = positions_m.shape[:2]
    if n < 2:
        return np.full(t, np.inf)
    step = max(1, _PAIR_CHUNK_ELEMENTS // (n * (n - 1) // 2))
    return np.concatenate([pair_distances(positions_m, k, k + step).min(axis=1) for k in range(0, t, step)])


def uav_collisions(times_s: np.ndarray, positions_m: np.ndarray, body_radius_m: float) -> list[CollisionEvent]:
    """Onsets of body overlap (centre distance < 2·body radius, in as many dimensions as `positions_m`
    (T, N, 2 or 3) has) for every drone pair; each event is placed at the pair's horizontal midpoint."""
    t, n = positions_m.shape[:2]
    if n < 2:
        return []
    i, j = np.triu_indices(n, k=1)
    step = max(1, _PAIR_CHUNK_ELEMENTS // len(i))
    overlap = np.vstack([pair_distances(positions_m, k, k + step) < 2 * body_radius_m for k in range(0, t, step)])
    ticks, pairs = rising_edges(overlap)
    return [CollisionEvent(float(times_s[k]), "uav_uav", int(i[p]), int(j[p]),
                           tuple(map(float, 0.5 * (positions_m[k, i[p], :2] + positions_m[k, j[p], :2]))))
            for k, p in zip(ticks, pairs)]


def tree_clearance_series(forest: Forest, positions_m: np.ndarray) -> np.ndarray:
    """(T, N) distance from each drone's centre to the nearest trunk surface."""
    t, n = positions_m.shape[:2]
    return forest.clearance_m(positions_m.reshape(-1, 2)).reshape(t, n)


def tree_collisions(times_s: np.ndarray, positions_m: np.ndarray, clearance_m: np.ndarray,
                    body_radius_m: float) -> list[CollisionEvent]:
    """Onsets of a drone's body overlapping a trunk (clearance < body radius)."""
    ticks, drones = rising_edges(clearance_m < body_radius_m)
    return [CollisionEvent(float(times_s[k]), "uav_tree", int(d), -1, tuple(map(float, positions_m[k, d])))
            for k, d in zip(ticks, drones)]


def drone_arrival_ticks(positions_m: np.ndarray, goal_m, radius_m: float) -> np.ndarray:
    """(N,) index of each drone's first instant within `radius_m` of the goal, −1 if it never was."""
    inside = np.linalg.norm(positions_m[..., :2] - np.asarray(goal_m, dtype=float), axis=2) <= radius_m
    return np.where(inside.any(axis=0), inside.argmax(axis=0), -1)


def group_count(positions_m: np.ndarray, link_distance_m: float) -> int:
    """Number of groups of the drones at `positions_m` (N, 2): single linkage, two drones are in one group
    when a chain of drones no more than `link_distance_m` apart joins them."""
    if len(positions_m) < 2:
        return len(positions_m)
    return int(fcluster(linkage(positions_m, "single"), link_distance_m, criterion="distance").max())


def path_speeds_m_s(times_s: np.ndarray, positions_m: np.ndarray, window_s: float) -> np.ndarray:
    """(N,) each drone's path length over the last `window_s` of the trajectory divided by the time it
    covers (the whole run if shorter): a drone circling a trunk moves, one pinned against it does not."""
    first = int(np.searchsorted(times_s, times_s[-1] - window_s - 1e-9))
    span = times_s[-1] - times_s[first]
    if span <= 0:
        return np.zeros(positions_m.shape[1])
    steps = np.linalg.norm(np.diff(positions_m[first:], axis=0), axis=2)
    return steps.sum(axis=0) / span


def classify_failure(times_s: np.ndarray, positions_m: np.ndarray, arrived: np.ndarray, collided: bool,
                     split_distance_m: float) -> str:
    """Why a failed run failed, from its trajectory (T, N, 2) and which drones ever arrived (N,) bool;
    the first rule that applies:

    - `collision`: some collision happened (whether or not the swarm arrived);
    - `stragglers`: at least `STRAGGLERS_MIN_ARRIVED_FRACTION` of the drones entered the arrival radius;
    - `split`: at the end the drones form ≥ 2 groups (`group_count`) linked at `split_distance_m` (the
      detection range: no drone of one group can see any of another);
    - `stuck`: at least `STUCK_MIN_FRACTION` of the drones that never arrived moved slower than
      `STUCK_MAX_SPEED_M_S` over the last `STUCK_WINDOW_S` (`path_speeds_m_s`): pinned at trunks, or
      holding position with nobody to follow;
    - `timeout_moving`: the rest (one group, mostly still moving, out of time)."""
    if collided:
        return "collision"
    if arrived.mean() >= STRAGGLERS_MIN_ARRIVED_FRACTION:
        return "stragglers"
    if group_count(positions_m[-1], split_distance_m) >= 2:
        return "split"
    slow = path_speeds_m_s(times_s, positions_m, STUCK_WINDOW_S)[~arrived] < STUCK_MAX_SPEED_M_S
    return "stuck" if slow.mean() >= STUCK_MIN_FRACTION else "timeout_moving"


def arrival_time(times_s: np.ndarray, positions_m: np.ndarray, goal_m, radius_m: float) -> float | None:
    """First time at which every drone is within `radius_m` of the goal, or None."""
    first = first_arrival(positions_m, goal_m, radius_m)
    return float(times_s[first]) if first >= 0 else None


def first_arrival(positions_m: np.ndarray, goal_m, radius_m: float) -> int:
    """Index of the first instant of `positions_m` (T, N, 2) at which every drone is within `radius_m` of
    the goal, −1 if none. The runner asks it after every tick, so it is one compiled pass."""
    goal = np.asarray(goal_m, dtype=float)
    return _first_arrival(np.ascontiguousarray(positions_m, dtype=float), float(goal[0]), float(goal[1]),
                          float(radius_m))


@kernel
def _first_arrival(positions_m, goal_x, goal_y, radius_m):
    for t in range(positions_m.shape[0]):
        arrived = True
        for i in range(positions_m.shape[1]):
            d_x, d_y = positions_m[t, i, 0] - goal_x, positions_m[t, i, 1] - goal_y
            if not d_x * d_x + d_y * d_y <= radius_m * radius_m:
                arrived = False
                break
        if arrived:
            return t
    return -1


def followed_drones(positions_m: np.ndarray, target_offsets_m: np.ndarray) -> np.ndarray:
    """(T, N) index of the drone each drone followed, −1 for none: the other drone whose true position
    (T, N, 2) is nearest the target's, which is the follower's true position plus the offset it
    perceived (T, N, 2; NaN without a target). Track ids are the follower's own numbering, so this
    nearest-drone mapping is the only way back to who was followed."""
    targets = positions_m + target_offsets_m
    distance = np.linalg.norm(targets[:, :, None, :] - positions_m[:, None, :, :], axis=3)
    n = positions_m.shape[1]
    distance[:, np.arange(n), np.arange(n)] = np.inf
    return np.where(np.isnan(target_offsets_m[..., 0]), -1, distance.argmin(axis=2))


def analyse_run(times_s: np.ndarray, positions_m: np.ndarray, forest: Forest, goal_m, arrival_radius_m: float,
                body_radius_m: float, timeout_s: float, split_distance_m: float = 15.0) -> RunOutcome:
    """Everything a run measured, from its trajectory: positions (T, N, 3), or (T, N, 2) without heights,
    in the world frame at `times_s` (T,). Drone-to-drone distances are 3-D when heights are given; trunks,
    arrival and the failure classes are judged horizontally. Success: all drones within the arrival radius no later than the timeout, and no
    collision of any kind during the run. A drone arrived when it first entered the radius, at or before
    the timeout; a failed run gets its class (`classify_failure`, groups linked at `split_distance_m`,
    the scenario's detection range: its default 15 m here)."""
    times_s = np.asarray(times_s, dtype=float)
    bodies_m = np.asarray(positions_m, dtype=float)
    positions_m = bodies_m[..., :2]
    clearance = tree_clearance_series(forest, positions_m)
    events = sorted(uav_collisions(times_s, bodies_m, body_radius_m)
                    + tree_collisions(times_s, positions_m, clearance, body_radius_m), key=lambda e: e.t_s)
    arrived = arrival_time(times_s, positions_m, goal_m, arrival_radius_m)
    if arrived is not None and arrived > timeout_s + 1e-9:
        arrived = None
    ticks = drone_arrival_ticks(positions_m, goal_m, arrival_radius_m)
    drone_times = [float(times_s[k]) if k >= 0 and times_s[k] <= timeout_s + 1e-9 else None for k in ticks.tolist()]
    success = arrived is not None and not events
    failure = None if success else classify_failure(
        times_s, positions_m, np.array([t is not None for t in drone_times]), bool(events), split_distance_m)
    return RunOutcome(success=success, time_to_goal_s=arrived,
                      collisions=tuple(events), min_separation_m=float(separation_series(bodies_m).min()),
                      min_tree_clearance_m=float(clearance.min()) if clearance.size else math.inf,
                      arrival_times_s=tuple(drone_times), failure=failure)


def summarize(runs: Sequence[RunSummary], scenario: str, controller: str, seed: int, wall_time_s: float) -> dict:
    """The metrics JSON of a batch (docs/design.md §7).

    Times to goal are over successful runs only (null when none succeeded). Target switches, losses
    and forced switches are per drone per minute of flight. `failures` counts the failed runs per
    class, `arrived_fraction` is the mean over runs of the fraction of drones that arrived,
    `time_fraction` the share of all drone time spent in each recorded condition (e.g. `no_track`). `wall_time_s` is the elapsed time of the
    whole batch, so with several workers `realtime_factor` (= sim_time_s / wall_time_s) is the batch's
    throughput; `realtime_factor_per_core` divides by the summed per-run wall times instead.
    `sim_time_s` (a §7 key) is the sum over runs, as `sim_time_total_s` says; the `_per_uav_min` keys
    have `_per_drone_minute` twins with the same values."""
    successes = [r for r in runs if r.outcome.success]
    times = np.array([r.outcome.time_to_goal_s for r in successes], dtype=float)
    sim_time = float(sum(r.sim_time_s for r in runs))
    uav_minutes = sum(r.drones * r.sim_time_s for r in runs) / 60.0
    core_time = sum(r.wall_time_s for r in runs)
    separations = [r.outcome.min_separation_m for r in runs]
    clearances = [r.outcome.min_tree_clearance_m for r in runs]
    switches = sum(r.target_switches for r in runs) / uav_minutes if uav_minutes else 0.0
    losses = sum(sum(r.target_losses) for r in runs) / uav_minutes if uav_minutes else 0.0
    forced = sum(sum(r.forced_switches) for r in runs) / uav_minutes if uav_minutes else 0.0
    metrics = {
        "schema_version": SCHEMA_VERSION,
        "scenario": scenario,
        "controller": controller,
        "runs": len(runs),
        "seed": seed,
        "success_rate": len(successes) / len(runs) if runs else 0.0,
        "success_ci95": list(wilson_interval(len(successes), len(runs))),
        "time_to_goal_s": ({"median": float(np.median(times)), "p90": float(np.percentile(times, 90))}
                           if len(times) else None),
        "collisions": {"uav_uav": sum(r.outcome.uav_uav for r in runs),
                       "uav_tree": sum(r.outcome.uav_tree for r in runs)},
        "runs_with_collision": sum(bool(r.outcome.collisions) for r in runs),
        "min_separation_m": _finite_or_none(min(separations, default=math.inf)),
        "min_tree_clearance_m": _finite_or_none(min(clearances, default=math.inf)),
        "target_switches_per_uav_min": switches,
        "target_switches_per_drone_minute": switches,
        "sim_time_s": sim_time,
        "sim_time_total_s": sim_time,
        "wall_time_s": float(wall_time_s),
        "realtime_factor": sim_time / wall_time_s if wall_time_s > 0 else None,
        "realtime_factor_per_core": sim_time / core_time if core_time > 0 else None,
        "failures": {c: sum(r.outcome.failure == c for r in runs) for c in FAILURE_CLASSES},
        "arrived_fraction": float(np.mean([r.outcome.arrived_fraction for r in runs])) if runs else 0.0,
        "time_fraction": {c: sum(sum(r.time_s.get(c, ())) for r in runs) / (60.0 * uav_minutes) if uav_minutes else 0.0
                          for c in sorted({c for r in runs for c in r.time_s})},
        "target_losses_per_uav_min": losses,
        "target_losses_per_drone_minute": losses,
        "forced_switches_per_uav_min": forced,
        "forced_switches_per_drone_minute": forced,
        "per_run": [r.as_json() for r in runs],
    }
    return metrics


def describe_runs(metrics: dict, *, scenario_file: str, scenario: dict, config: dict, code: dict) -> dict:
    """`metrics` with what produced them: the scenario file and its every setting, the onboard config the
    drones started from (before the scenario's [planner] overrides and each informed drone's goal), and
    the code revision (`pacnav_onboard.code_revision`)."""
    return {**metrics, "inputs": {"scenario_file": scenario_file, "scenario": scenario, "onboard_config": config},
            "code": code}
