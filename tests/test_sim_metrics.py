"""Metrics on hand-made trajectories: collisions (onsets), arrival (of the swarm and per drone),
separation, clearance, the failure classes at their thresholds, who followed whom, and the batch metrics
JSON with every docs/design.md §7 key; Wilson interval numbers; two controllers compared seed by seed."""

import dataclasses
import json

import numpy as np
import pytest

from sim_bridge.metrics import (
    METRICS_KEYS, PER_RUN_KEYS, SCHEMA_VERSION, STUCK_WINDOW_S, RunOutcome, RunSummary, analyse_run, arrival_time,
    classify_failure, compare_paired, describe_runs, followed_drones, group_count, path_speeds_m_s, rising_edges, separation_series,
    summarize, wilson_interval,
)
from sim_bridge.world import Forest

NO_TREES = Forest.from_trees((100, 100), np.zeros((0, 2)), np.zeros(0))
BODY = 0.25


@pytest.mark.parametrize("k, n, lo, hi", [
    (0, 10, 0.0, 0.2775), (5, 10, 0.2366, 0.7634), (10, 10, 0.7225, 1.0), (45, 50, 0.7864, 0.9565),
    (1, 1, 0.2065, 1.0),
])
def test_wilson_interval_numbers(k, n, lo, hi):
    assert wilson_interval(k, n) == pytest.approx((lo, hi), abs=1e-4)


@pytest.mark.parametrize("n", range(1, 201))
def test_wilson_bounds_at_none_or_all_successes_are_exactly_0_and_1(n):
    assert wilson_interval(0, n)[0] == 0.0 and wilson_interval(n, n)[1] == 1.0


def test_wilson_without_trials_is_uninformative():
    assert wilson_interval(0, 0) == (0.0, 1.0)


def runs(successes: dict[int, bool], time_s: float) -> list[dict]:
    return [{"seed": s, "success": ok, "time_to_goal_s": time_s if ok else None} for s, ok in successes.items()]


def test_a_paired_comparison_counts_the_discordant_seeds_and_judges_by_the_intervals():
    a = runs({s: s != 3 for s in range(50)}, 80.0)           # 49 of 50
    b = runs({s: s < 30 for s in range(50)}, 60.0)           # 30 of 50
    p = compare_paired(a, b)
    assert p.seeds == 50 and p.only_a == tuple(range(30, 50)) and p.only_b == (3,)
    assert p.mcnemar_p == pytest.approx(2 * 22 / 2 ** 21)   # two-sided exact: 20 against 1 of 21
    assert p.verdict == "ahead" and compare_paired(b, a).verdict == "behind"
    assert (p.a_sooner, p.b_sooner, p.median_difference_s) == (0, 29, 20.0)


def test_a_difference_inside_the_intervals_is_level_and_only_common_seeds_count():
    a = runs({s: s >= 5 for s in range(50)}, 70.0)           # 45 of 50
    b = runs({s: s >= 8 for s in range(60)}, 75.0)           # 42 of the same 50, and 10 seeds A never flew
    p = compare_paired(a, b)
    assert p.seeds == 50 and p.only_a == (5, 6, 7) and p.only_b == ()
    assert p.verdict == "level" and p.mcnemar_p == pytest.approx(0.25)
    assert (p.a_sooner, p.b_sooner, p.median_difference_s) == (42, 0, -5.0)
    assert compare_paired(a, a).mcnemar_p == 1.0 and compare_paired(a, a).median_difference_s == 0.0


def test_rising_edges_count_onsets_only():
    active = np.array([[1, 0], [1, 0], [0, 1], [1, 1], [0, 0]], dtype=bool)
    ticks, columns = rising_edges(active)
    assert list(zip(ticks, columns)) == [(0, 0), (2, 1), (3, 0)]


def two_drones_passing(gaps_m):
    """Drone 0 fixed at (0, 0); drone 1 at (gap, 0) per tick."""
    gaps = np.asarray(gaps_m, dtype=float)
    positions = np.zeros((len(gaps), 2, 2))
    positions[:, 1, 0] = gaps
    return np.arange(len(gaps)) * 0.1, positions


def test_uav_collisions_are_counted_at_each_onset_of_overlap():
    times, positions = two_drones_passing([3, 2, 1, 0.45, 0.3, 0.45, 0.6, 0.4, 1, 2])
    out = analyse_run(times, positions, NO_TREES, (50, 50), 1.0, BODY, 10.0)
    events = [(e.kind, e.t_s, e.a, e.b) for e in out.collisions]
    assert events == [("uav_uav", pytest.approx(0.3), 0, 1), ("uav_uav", pytest.approx(0.7), 0, 1)]
    assert out.uav_uav == 2 and out.uav_tree == 0
    assert out.min_separation_m == pytest.approx(0.3)
    assert out.collisions[0].position_m == pytest.approx((0.225, 0.0))


def test_touching_bodies_without_overlap_is_no_collision():
    times, positions = two_drones_passing([1.0, 0.5, 0.51, 1.0])
    assert analyse_run(times, positions, NO_TREES, (0, 0), 100.0, BODY, 10.0).collisions == ()


def test_tree_collisions_and_clearance():
    forest = Forest.from_trees((20, 20), [[5.0, 0.0]], [0.5])
    x = np.array([3.0, 4.0, 4.3, 4.5, 4.3, 3.0, 4.4, 3.0])   # clearance = 4.5 − x
    positions = np.stack([np.column_stack([x, np.zeros_like(x)]), np.full((len(x), 2), -50.0)], axis=1)
    times = np.arange(len(x)) * 0.5
    out = analyse_run(times, positions, forest, (0, 0), 1000.0, BODY, 60.0)
    assert [(e.kind, e.t_s, e.a) for e in out.collisions] == [("uav_tree", 1.0, 0), ("uav_tree", 3.0, 0)]
    assert out.min_tree_clearance_m == pytest.approx(0.0)
    assert not out.success and out.time_to_goal_s == 0.0   # everyone inside a huge radius, but collided


def test_arrival_needs_every_drone_inside_at_the_same_time():
    goal = np.array([10.0, 0.0])
    positions = np.array([
        [[0, 0], [0, 1]],
        [[9, 0], [0, 1]],      # drone 0 inside, drone 1 not
        [[9, 0], [8.5, 1]],    # both inside radius 2
        [[12, 0], [9, 1]],
    ], dtype=float)
    times = np.array([0.0, 1.0, 2.0, 3.0])
    assert arrival_time(times, positions, goal, 2.0) == 2.0
    assert arrival_time(times, positions, goal, 0.5) is None
    out = analyse_run(times, positions, NO_TREES, goal, 2.0, BODY, 10.0)
    assert out.success and out.time_to_goal_s == 2.0
    late = analyse_run(times, positions, NO_TREES, goal, 2.0, BODY, 1.5)
    assert not late.success and late.time_to_goal_s is None


def test_separation_series_is_the_closest_pair_at_each_tick():
    positions = np.array([[[0, 0], [3, 0], [0, 4]], [[0, 0], [1, 0], [5, 5]]], dtype=float)
    assert np.allclose(separation_series(positions), [3.0, 1.0])
    assert np.all(np.isinf(separation_series(np.zeros((3, 1, 2)))))


def test_separation_series_in_chunks_equals_direct(monkeypatch):
    import sim_bridge.metrics as m
    positions = np.random.default_rng(0).uniform(0, 30, (50, 12, 2))
    direct = separation_series(positions)
    monkeypatch.setattr(m, "_PAIR_CHUNK_ELEMENTS", 100)
    assert np.array_equal(m.separation_series(positions), direct)


def summary(seed, success, ttg=None, uav=0, tree=0, sep=2.0, clear=1.0, switches=0, sim=60.0, wall=1.0):
    from sim_bridge.metrics import CollisionEvent
    events = tuple([CollisionEvent(1.0, "uav_uav", 0, 1, (0.0, 0.0))] * uav
                   + [CollisionEvent(2.0, "uav_tree", 0, -1, (0.0, 0.0))] * tree)
    return RunSummary(seed, RunOutcome(success, ttg, events, sep, clear), 10, switches, sim, wall)


def test_summarize_has_every_key_and_the_right_numbers():
    runs = [summary(0, True, 40.0, switches=10, sim=40.0, wall=0.5), summary(1, True, 50.0, sim=50.0, wall=0.5),
            summary(2, False, None, uav=1, tree=2, sep=0.3, clear=0.1, switches=20, sim=90.0, wall=1.0),
            summary(3, True, 60.0, sim=60.0, wall=1.0), summary(4, False, sim=180.0, wall=2.0)]
    m = summarize(runs, "forest", "pacnav", 0, wall_time_s=2.5)
    assert set(METRICS_KEYS) <= set(m)
    assert m["runs"] == 5 and m["success_rate"] == 0.6
    assert m["success_ci95"] == pytest.approx(list(wilson_interval(3, 5)))
    assert m["time_to_goal_s"]["median"] == 50.0
    assert m["time_to_goal_s"]["p90"] == pytest.approx(58.0)   # linear interpolation of 40, 50, 60
    assert m["collisions"] == {"uav_uav": 1, "uav_tree": 2} and m["runs_with_collision"] == 1
    assert m["min_separation_m"] == 0.3 and m["min_tree_clearance_m"] == 0.1
    assert m["target_switches_per_uav_min"] == pytest.approx(30 / (10 * 420 / 60))
    assert m["sim_time_s"] == 420.0 and m["wall_time_s"] == 2.5
    assert m["realtime_factor"] == pytest.approx(420 / 2.5)
    assert m["realtime_factor_per_core"] == pytest.approx(420 / 5.0)
    assert [r["seed"] for r in m["per_run"]] == [0, 1, 2, 3, 4]
    for run in m["per_run"]:
        assert set(PER_RUN_KEYS) <= set(run)
    assert m["per_run"][2]["collisions"] == {"uav_uav": 1, "uav_tree": 2}
    json.dumps(m, allow_nan=False)


def test_time_to_goal_is_null_without_successes_and_json_stays_strict():
    m = summarize([summary(0, False, clear=float("inf"))], "open", "boids", 7, wall_time_s=1.0)
    assert m["time_to_goal_s"] is None and m["success_rate"] == 0.0
    assert m["min_tree_clearance_m"] is None            # no trees: no clearance
    json.dumps(m, allow_nan=False)


# --- failure analysis: arrival per drone, groups, motion, the failure class -----------------------------

def test_each_drone_arrives_at_its_first_entry_and_only_before_the_timeout():
    goal = np.array([10.0, 0.0])
    positions = np.array([[[0, 0], [0, 1], [0, 5]],
                          [[9, 0], [0, 1], [0, 5]],      # drone 0 enters at t = 1
                          [[5, 0], [9, 1], [0, 5]],      # 0 leaves again, 1 enters at t = 2
                          [[9, 0], [9, 0], [0, 5]]], dtype=float)
    times = np.arange(4.0)
    out = analyse_run(times, positions, NO_TREES, goal, 2.0, BODY, 10.0)
    assert out.arrival_times_s == (1.0, 2.0, None)
    assert out.arrived_fraction == pytest.approx(2 / 3)
    assert out.failure is not None and not out.success
    cut = analyse_run(times, positions, NO_TREES, goal, 2.0, BODY, 1.5)
    assert cut.arrival_times_s == (1.0, None, None)


def test_group_count_links_chains_within_the_distance():
    line = np.array([[0, 0], [10, 0], [20, 0], [45, 0]], dtype=float)   # a chain of 10 m links, then 25 m
    assert group_count(line, 10.0) == 2
    assert group_count(line, 9.9) == 4
    assert group_count(line, 25.0) == 1
    assert group_count(line[:1], 1.0) == 1


def test_path_speed_is_the_path_length_over_the_last_window():
    times = np.arange(0, 30.05, 0.05)
    x = np.where(times < 20.0, times, 20.0 + 0.5 * (times - 20.0))   # 1 m/s, then 0.5 m/s for the last 10 s
    circling = np.column_stack([np.cos(times), np.sin(times)])        # radius 1 m at 1 rad/s
    positions = np.stack([np.column_stack([x, 0 * x]), circling], axis=1)
    assert path_speeds_m_s(times, positions, 10.0) == pytest.approx([0.5, 1.0], rel=1e-3)
    assert path_speeds_m_s(times[:41], positions[:41], 10.0) == pytest.approx([1.0, 1.0], rel=1e-3)  # shorter run


def swarm(last_window_speeds, offsets_m=None, before_speed=1.0, duration_s=40.0, dt=0.05):
    """Drones 1 m apart along x flying +y at `before_speed`, then each at its own speed over the last
    STUCK_WINDOW_S; `offsets_m` (N, 2) shifts drones (to split the swarm)."""
    speeds = np.asarray(last_window_speeds, dtype=float)
    times = np.arange(0, duration_s + dt / 2, dt)
    window_start = duration_s - STUCK_WINDOW_S
    y = np.where(times[:, None] < window_start, before_speed * times[:, None],
                 before_speed * window_start + speeds * (times[:, None] - window_start))
    positions = np.stack([np.broadcast_to(np.arange(len(speeds), dtype=float), y.shape), y], axis=2)
    if offsets_m is not None:
        positions = positions + np.asarray(offsets_m, dtype=float)
    return times, positions


NONE_ARRIVED = np.zeros(8, dtype=bool)


def test_a_collision_is_the_class_whatever_else_happened():
    times, positions = swarm([0.0] * 8)
    assert classify_failure(times, positions, np.ones(8, dtype=bool), True, 15.0) == "collision"
    assert classify_failure(times, positions, np.ones(8, dtype=bool), False, 15.0) == "stragglers"


def test_stragglers_need_three_quarters_arrived():
    far = np.zeros((8, 2))
    far[6:, 0] = 100.0                          # the two (or three) left behind are far from the rest
    times, positions = swarm([1.0] * 8, far)
    six = np.array([True] * 6 + [False] * 2)
    assert classify_failure(times, positions, six, False, 15.0) == "stragglers"          # 6/8 = 0.75
    five = np.array([True] * 5 + [False] * 3)
    assert classify_failure(times, positions, five, False, 15.0) == "split"              # 5/8: groups apart


def test_split_needs_groups_farther_apart_than_the_link_distance():
    # drones 0..3 and 4..7 are 1 m apart within each half; the halves' nearest members 1 m + shift apart
    for shift, expected in ((14.1, "split"), (13.9, "timeout_moving")):
        offsets = np.zeros((8, 2))
        offsets[4:, 0] = shift
        times, positions = swarm([1.0] * 8, offsets)
        assert classify_failure(times, positions, NONE_ARRIVED, False, 15.0) == expected


@pytest.mark.parametrize("speed, expected", [(0.19, "stuck"), (0.21, "timeout_moving")])
def test_stuck_is_slower_than_the_threshold_over_the_last_window(speed, expected):
    times, positions = swarm([speed] * 8)            # 1 m/s before the window: only the window counts
    assert classify_failure(times, positions, NONE_ARRIVED, False, 15.0) == expected


def test_stuck_needs_half_of_the_drones_that_never_arrived():
    times, positions = swarm([0.0] * 4 + [1.0] * 4)
    assert classify_failure(times, positions, NONE_ARRIVED, False, 15.0) == "stuck"             # 4 of 8
    times, positions = swarm([0.0] * 3 + [1.0] * 5)
    assert classify_failure(times, positions, NONE_ARRIVED, False, 15.0) == "timeout_moving"    # 3 of 8
    # two arrived drones hovering do not count: 2 of the 6 left behind are slow
    times, positions = swarm([0.0] * 4 + [1.0] * 4)
    arrived = np.array([True] * 2 + [False] * 6)
    assert classify_failure(times, positions, arrived, False, 15.0) == "timeout_moving"


def test_analyse_run_links_groups_at_the_given_distance():
    offsets = np.zeros((8, 2))
    offsets[4:, 0] = 10.0
    times, positions = swarm([1.0] * 8, offsets)
    far_goal = (500.0, 500.0)
    assert analyse_run(times, positions, NO_TREES, far_goal, 1.0, BODY, 60.0, split_distance_m=8.0).failure == "split"
    assert analyse_run(times, positions, NO_TREES, far_goal, 1.0, BODY, 60.0,
                       split_distance_m=12.0).failure == "timeout_moving"
    assert analyse_run(times, positions, NO_TREES, positions[-1].mean(axis=0), 100.0, BODY, 60.0).failure is None


def test_followed_drone_is_the_other_drone_nearest_the_perceived_target():
    positions = np.array([[[0, 0], [3, 0], [0, 4]]], dtype=float)
    offsets = np.array([[[2.6, 0.3], [np.nan, np.nan], [0.2, -3.5]]])   # 0 → near 1, 2 → near 0, 1 none
    assert followed_drones(positions, offsets).tolist() == [[1, -1, 0]]
    at_self = np.array([[[0.0, 0.0], [np.nan, np.nan], [np.nan, np.nan]]])
    assert followed_drones(positions, at_self).tolist() == [[1, -1, -1]]   # never itself: the nearest other


def test_summarize_counts_failures_arrivals_and_per_drone_tallies():
    def run(seed, failure, arrived, no_track, losses):
        outcome = RunOutcome(failure is None, 7.0 if failure is None else None, (), 2.0, 1.0, arrived, failure)
        return RunSummary(seed, outcome, 2, 3, 60.0, 1.0, {"no_track": no_track}, losses, (1, 1))
    runs = [run(0, "split", (10.0, None), (6.0, 0.0), (1, 0)), run(1, "split", (None, None), (0.0, 12.0), (0, 2)),
            run(2, "stuck", (5.0, 7.0), (0.0, 0.0), (0, 0)), run(3, None, (5.0, 7.0), (3.0, 3.0), (1, 0))]
    m = summarize(runs, "harsh", "pacnav", 3000, wall_time_s=1.0)
    assert m["failures"] == {"collision": 0, "stragglers": 0, "split": 2, "stuck": 1, "timeout_moving": 0}
    assert m["arrived_fraction"] == pytest.approx((0.5 + 0 + 1 + 1) / 4)
    assert m["time_fraction"] == {"no_track": pytest.approx(24.0 / (4 * 2 * 60.0))}
    assert m["target_losses_per_uav_min"] == pytest.approx(4 / (4 * 2))
    assert m["forced_switches_per_uav_min"] == pytest.approx(8 / (4 * 2))
    assert m["target_switches_per_uav_min"] == pytest.approx(12 / (4 * 2))
    assert m["per_run"][0]["failure"] == "split" and m["per_run"][0]["arrival_time_s"] == [10.0, None]
    assert m["per_run"][1]["time_s"] == {"no_track": [0.0, 12.0]} and m["per_run"][1]["target_losses"] == [0, 2]
    assert m["per_run"][1]["forced_switches"] == [1, 1]
    json.dumps(m, allow_nan=False)


def test_a_drone_above_a_landed_one_is_no_collision_in_3d():
    times = np.arange(4) * 0.1
    landed = np.zeros((4, 2, 3))
    landed[:, 1, 0] = 0.1
    landed[:, 1, 2] = [2.0, 1.0, 0.4, 2.0]         # drone 1 descends over drone 0 (on the ground) and climbs away
    out = analyse_run(times, landed, NO_TREES, (50, 50), 1.0, BODY, 10.0)
    assert [(e.t_s, e.position_m) for e in out.collisions] == [(pytest.approx(0.2), (0.05, 0.0))]   # only at 0.4 m
    assert out.min_separation_m == pytest.approx(np.hypot(0.1, 0.4))
    landed[2, 1, 2] = 0.6
    assert analyse_run(times, landed, NO_TREES, (50, 50), 1.0, BODY, 10.0).collisions == ()
    assert len(analyse_run(times, landed[..., :2], NO_TREES, (50, 50), 1.0, BODY, 10.0).collisions) == 1   # 2-D: all touch


def test_summarize_gives_clear_names_beside_the_contract_keys_and_names_each_drone():
    runs = [summary(0, True, 40.0, switches=12, sim=60.0), summary(1, False, sim=30.0)]
    runs[1] = dataclasses.replace(runs[1], informed=(0, 3), outcome=dataclasses.replace(
        runs[1].outcome, arrival_times_s=(12.5, None, None, 20.0)))
    m = summarize(runs, "forest", "pacnav", 0, wall_time_s=1.0)
    assert m["schema_version"] == SCHEMA_VERSION == 2
    assert m["sim_time_total_s"] == m["sim_time_s"] == 90.0
    for old in ("target_switches", "target_losses", "forced_switches"):
        assert m[f"{old}_per_drone_minute"] == m[f"{old}_per_uav_min"]
    assert m["target_switches_per_drone_minute"] == pytest.approx(12 / (10 * 90 / 60))
    assert m["per_run"][1]["informed_drones"] == ["uav1", "uav4"]
    assert m["per_run"][1]["arrival_time_by_drone_s"] == {"uav1": 12.5, "uav2": None, "uav3": None, "uav4": 20.0}
    described = describe_runs(m, scenario_file="f.toml", scenario={"name": "forest"}, config={"planner": {}},
                              code={"sources_digest": "x"})
    assert described["inputs"] == {"scenario_file": "f.toml", "scenario": {"name": "forest"},
                                   "onboard_config": {"planner": {}}}
    assert described["code"] == {"sources_digest": "x"} and described["per_run"] == m["per_run"]
