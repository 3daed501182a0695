"""Metrics on hand-made trajectories: collisions (onsets), arrival, separation, clearance, and the batch
metrics JSON with every docs/design.md §7 key; Wilson interval numbers."""

import json

import numpy as np
import pytest

from sim_bridge.metrics import (
    METRICS_KEYS, PER_RUN_KEYS, RunOutcome, RunSummary, analyse_run, arrival_time, rising_edges,
    separation_series, summarize, wilson_interval,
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


def test_wilson_without_trials_is_uninformative():
    assert wilson_interval(0, 0) == (0.0, 1.0)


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
