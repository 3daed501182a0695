"""Forest generation, start lattice, informed draw and trunk-clearance queries."""

import numpy as np
import pytest

from sim_bridge.scenario import Scenario, SwarmSpec, WorldSpec, scenario_from_mapping
from sim_bridge.world import START_POINT_CLEARANCE_M, Forest, make_world, poisson_forest, start_lattice


def test_same_seed_same_world_other_seed_other_world():
    s = Scenario()
    a, b, c = (make_world(s, np.random.default_rng(seed)) for seed in (4, 4, 5))
    assert np.array_equal(a.forest.centers_m, b.forest.centers_m)
    assert np.array_equal(a.start_positions_m, b.start_positions_m)
    assert np.array_equal(a.informed, b.informed)
    assert not np.array_equal(a.forest.centers_m, c.forest.centers_m)


@pytest.mark.parametrize("seed", range(5))
def test_trees_inside_arena_with_radii_in_range_and_clearings_free(seed):
    s = scenario_from_mapping({"world": {"tree_density_per_100m2": 6.0}})
    w = make_world(s, np.random.default_rng(seed))
    f = w.forest
    assert len(f) > 50
    assert np.all((f.centers_m >= 0) & (f.centers_m <= s.world.size_m))
    assert np.all((f.radii_m >= 0.15) & (f.radii_m <= 0.35))
    assert np.all(f.clearance_m([s.world.start_center_m, s.world.goal_m]) >= s.world.clearing_radius_m)
    assert np.all(f.clearance_m(w.start_positions_m) >= START_POINT_CLEARANCE_M)


def test_tree_count_is_poisson_with_the_density():
    spec = WorldSpec(size_m=(50.0, 20.0), tree_density_per_100m2=3.0, start_center_m=(5, 10), goal_m=(45, 10))
    rng = np.random.default_rng(0)
    counts = [len(poisson_forest(spec, np.zeros((0, 2)), np.zeros(0), rng)) for _ in range(400)]
    expected = 3.0 * 50 * 20 / 100
    assert abs(np.mean(counts) - expected) < 4 * np.sqrt(expected / 400)
    assert abs(np.var(counts) / expected - 1) < 0.25   # Poisson: variance = mean


def test_start_lattice_is_centred_jittered_and_never_overlapping():
    spec = SwarmSpec(count=10, informed=3, spacing_m=2.0)
    points = start_lattice(spec, (7.0, 15.0), np.random.default_rng(1))
    assert points.shape == (10, 2)
    assert np.linalg.norm(points.mean(axis=0) - (7.0, 15.0)) < 2.0
    gaps = np.linalg.norm(points[:, None] - points[None], axis=2)[np.triu_indices(10, 1)]
    assert gaps.min() >= 0.7 * 2.0
    moved = start_lattice(spec, (0.0, 0.0), np.random.default_rng(1))
    assert np.allclose(moved + (7.0, 15.0), points)   # same draws, centred on the given point


def test_informed_drones_drawn_at_random_with_the_right_count():
    s = Scenario()
    draws = [make_world(s, np.random.default_rng(seed)).informed for seed in range(20)]
    assert all(d.sum() == 3 for d in draws)
    assert len({tuple(np.flatnonzero(d)) for d in draws}) > 10


def test_start_yaw_faces_the_goal():
    s = scenario_from_mapping({"world": {"start_center_m": [10, 10], "goal_m": [10, 25]}})
    assert make_world(s, np.random.default_rng(0)).start_yaw_rad == pytest.approx(np.pi / 2)


def test_clearance_is_to_the_nearest_surface_even_when_a_thicker_trunk_is_farther():
    # Nine thin trunks 3 m away (centres nearer) and one thick trunk whose surface is nearest.
    angles = np.linspace(0.5, 2.5, 9)
    centers = np.vstack([3.0 * np.column_stack([np.cos(angles), np.sin(angles)]), [[0.0, -4.0]]])
    radii = np.concatenate([np.full(9, 0.05), [2.5]])
    forest = Forest.from_trees((10, 10), centers + 5, radii)
    assert forest.clearance_m([[5.0, 5.0]])[0] == pytest.approx(1.5)
    points = np.random.default_rng(0).uniform(0, 10, (500, 2))
    brute = (np.linalg.norm(points[:, None] - forest.centers_m[None], axis=2) - forest.radii_m).min(axis=1)
    assert np.allclose(forest.clearance_m(points), brute)


def test_empty_forest_has_infinite_clearance():
    forest = Forest.from_trees((10, 10), np.zeros((0, 2)), np.zeros(0))
    assert np.all(np.isinf(forest.clearance_m([[1, 1], [2, 2]])))
