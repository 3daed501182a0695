"""Simulated detections (occlusion, field of view, range, body frame, noise, dropouts, false alarms,
identities) and LiDAR ray casting against hand-placed circles."""

import dataclasses

import numpy as np
import pytest

from sim_bridge import sensors
from sim_bridge.scenario import DetectionSpec, LidarSpec
from sim_bridge.world import Forest

NO_TREES = Forest.from_trees((50, 50), np.zeros((0, 2)), np.zeros(0))
IDEAL = DetectionSpec(range_m=15.0, fov_deg=360.0, position_noise_m=0.0, detection_prob=1.0,
                      false_alarms_per_scan=0.0, ids=True, occlusion=True)


def at(*xy) -> np.ndarray:
    """Drones at the given horizontal positions, 2 m up."""
    return np.array([[x, y, 2.0] for x, y in xy])


def seen_by_first(forest, positions, yaw0=0.0, spec=IDEAL, rng=None):
    yaws = np.array([yaw0] + [0.0] * (len(positions) - 1))
    frames = sensors.detect(forest, positions, yaws, spec, 1.5, rng or np.random.default_rng(0))
    return frames[0]


def test_trunk_on_the_line_of_sight_occludes():
    positions = at((0, 0), (10, 0), (0, 10))
    forest = Forest.from_trees((50, 50), [[5.0, 0.2]], [0.3])
    frame = seen_by_first(forest, positions)
    assert sorted(frame.identities) == [2]
    no_occlusion = dataclasses.replace(IDEAL, occlusion=False)
    assert sorted(seen_by_first(forest, positions, spec=no_occlusion).identities) == [1, 2]
    # The same trunk beside the line of sight does not block it.
    beside = Forest.from_trees((50, 50), [[5.0, 0.5]], [0.3])
    assert sorted(seen_by_first(beside, positions).identities) == [1, 2]


def test_occlusion_is_symmetric_and_blocks_only_pairs_across_the_trunk():
    positions = at((0, 0), (10, 0), (5, 5))
    forest = Forest.from_trees((50, 50), [[5.0, 0.0]], [0.4])
    frames = sensors.detect(forest, positions, np.zeros(3), IDEAL, 0.0, np.random.default_rng(0))
    assert [sorted(f.identities) for f in frames] == [[2], [2], [0, 1]]


def test_field_of_view_is_about_the_body_x_axis():
    positions = at((0, 0), (5, 0), (0, 5), (-5, 0), (3.5, -3.4))
    spec = dataclasses.replace(IDEAL, fov_deg=90.0)
    assert sorted(seen_by_first(NO_TREES, positions, 0.0, spec).identities) == [1, 4]
    assert sorted(seen_by_first(NO_TREES, positions, np.pi / 2, spec).identities) == [2]
    assert sorted(seen_by_first(NO_TREES, positions, np.pi, spec).identities) == [3]


def test_range_limit():
    positions = at((0, 0), (14.9, 0), (0, 15.1))
    assert sorted(seen_by_first(NO_TREES, positions).identities) == [1]


def test_positions_are_relative_in_the_body_flu_frame():
    positions = np.array([[1.0, 1.0, 2.0], [1.0, 6.0, 2.5]])
    frame = seen_by_first(NO_TREES, positions, yaw0=np.pi / 2)   # facing north: north is forward
    assert np.allclose(frame.positions_flu_m, [[5.0, 0.0, 0.5]])
    frame = seen_by_first(NO_TREES, positions, yaw0=0.0)         # facing east: north is left
    assert np.allclose(frame.positions_flu_m, [[0.0, 5.0, 0.5]])
    assert frame.t_s == 1.5


def test_anonymous_detections_carry_no_identity():
    frame = seen_by_first(NO_TREES, at((0, 0), (5, 0), (0, 5)), spec=dataclasses.replace(IDEAL, ids=False))
    assert sorted(frame.identities) == [-1, -1]


def test_noise_is_unbiased_with_the_configured_spread_and_covariance():
    spec = dataclasses.replace(IDEAL, position_noise_m=0.1)
    rng = np.random.default_rng(1)
    samples = np.vstack([seen_by_first(NO_TREES, at((0, 0), (5, 0)), spec=spec, rng=rng).positions_flu_m
                         for _ in range(2000)])
    assert np.allclose(samples.mean(axis=0), [5, 0, 0], atol=0.01)
    assert np.allclose(samples.std(axis=0), 0.1, rtol=0.06)
    frame = seen_by_first(NO_TREES, at((0, 0), (5, 0)), spec=spec)
    assert np.allclose(frame.covariances_m2[0], np.eye(3) * 0.01)


def test_detection_probability():
    spec = dataclasses.replace(IDEAL, detection_prob=0.9)
    rng = np.random.default_rng(2)
    hits = sum(len(seen_by_first(NO_TREES, at((0, 0), (5, 0), (0, 5)), spec=spec, rng=rng)) for _ in range(1000))
    assert abs(hits / 2000 - 0.9) < 0.03


def test_false_alarms_are_poisson_and_inside_the_observed_sector():
    spec = dataclasses.replace(IDEAL, false_alarms_per_scan=0.5, fov_deg=120.0, ids=False)
    rng = np.random.default_rng(3)
    frames = [seen_by_first(NO_TREES, at((0, 0), (40, 40)), yaw0=1.0, spec=spec, rng=rng) for _ in range(2000)]
    counts = np.array([len(f) for f in frames])
    assert abs(counts.mean() - 0.5) < 0.05
    points = np.vstack([f.positions_flu_m for f in frames])
    assert np.all(np.hypot(points[:, 0], points[:, 1]) <= 15.0)
    assert np.all(np.abs(np.arctan2(points[:, 1], points[:, 0])) <= np.radians(60) + 1e-9)


def test_false_alarms_with_identities_carry_someone_elses_identity():
    spec = dataclasses.replace(IDEAL, false_alarms_per_scan=3.0)
    frames = sensors.detect(NO_TREES, at((0, 0), (40, 40), (45, 45)), np.zeros(3), spec, 0.0,
                            np.random.default_rng(4))
    assert len(frames[0]) > 0 and np.all(np.isin(frames[0].identities, [1, 2]))


def test_same_generator_state_same_frames():
    spec = DetectionSpec()
    positions = at((0, 0), (5, 1), (3, 7), (9, 2))
    a = sensors.detect(NO_TREES, positions, np.zeros(4), spec, 0.0, np.random.default_rng(9))
    b = sensors.detect(NO_TREES, positions, np.zeros(4), spec, 0.0, np.random.default_rng(9))
    assert all(np.array_equal(x.positions_flu_m, y.positions_flu_m) for x, y in zip(a, b))


LIDAR = LidarSpec(range_m=8.0, beams=360, noise_m=0.0)


def test_lidar_ranges_to_a_hand_placed_trunk():
    forest = Forest.from_trees((50, 50), [[5.0, 0.0]], [0.5])
    scan = sensors.scan(forest, at((0, 0)), np.zeros(1), 0.25, LIDAR, 2.0, np.random.default_rng(0))[0]
    assert scan.t_s == 2.0 and scan.range_max_m == 8.0
    assert scan.ranges_m[0] == pytest.approx(4.5)            # beam 0 points forward, at the centre
    for k in (1, 3, 5):                                       # off-centre beams: t = d cosθ − √(r² − d² sin²θ)
        theta = np.radians(k)
        assert scan.ranges_m[k] == pytest.approx(5 * np.cos(theta) - np.sqrt(0.25 - 25 * np.sin(theta) ** 2))
    hit = np.flatnonzero(np.isfinite(scan.ranges_m))
    half_width = np.degrees(np.arcsin(0.5 / 5))
    assert set(hit) == {k % 360 for k in range(-int(half_width), int(half_width) + 1)}


def test_lidar_beams_are_in_the_body_frame():
    forest = Forest.from_trees((50, 50), [[0.0, 5.0]], [0.5])   # due north
    east = sensors.scan(forest, at((0, 0)), np.zeros(1), 0.25, LIDAR, 0.0, np.random.default_rng(0))[0]
    north = sensors.scan(forest, at((0, 0)), np.array([np.pi / 2]), 0.25, LIDAR, 0.0, np.random.default_rng(0))[0]
    assert east.ranges_m[90] == pytest.approx(4.5)            # facing east, the trunk is 90° to the left
    assert north.ranges_m[0] == pytest.approx(4.5)            # facing north, straight ahead
    assert np.isclose(north.angles_rad[90], np.pi / 2)


def test_lidar_sees_other_drones_and_respects_range():
    positions = at((0, 0), (0, -3), (9, 0))
    scans = sensors.scan(NO_TREES, positions, np.zeros(3), 0.25, LIDAR, 0.0, np.random.default_rng(0))
    assert scans[0].ranges_m[270] == pytest.approx(2.75)      # the drone 3 m to the right
    assert np.isinf(scans[0].ranges_m[0])                     # the one 9 m ahead is out of range
    assert scans[1].ranges_m[90] == pytest.approx(2.75)


def test_lidar_nearest_circle_wins_and_matches_brute_force():
    rng = np.random.default_rng(5)
    centers, radii = rng.uniform(0, 20, (60, 2)), rng.uniform(0.1, 0.6, 60)
    forest = Forest.from_trees((20, 20), centers, radii)
    origins = np.array([[10.0, 10.0, 2.0], [4.0, 15.0, 2.0]])
    origins = origins[forest.clearance_m(origins[:, :2]) > 0.3]
    yaws = rng.uniform(-np.pi, np.pi, len(origins))
    scans = sensors.scan(forest, origins, yaws, 0.25, LIDAR, 0.0, rng)
    for origin, yaw, scan in zip(origins, yaws, scans):
        for angle, measured in zip(scan.angles_rad[::7], scan.ranges_m[::7]):
            d = np.array([np.cos(yaw + angle), np.sin(yaw + angle)])
            f = centers - origin[:2]
            along = f @ d
            chord2 = radii**2 - (np.sum(f * f, axis=1) - along**2)
            t = np.where((chord2 >= 0) & (along > 0), along - np.sqrt(np.abs(chord2)), np.inf)
            others = np.array([o[:2] for o in origins if not np.array_equal(o, origin)]).reshape(-1, 2)
            expected = t.min()
            for other in others:
                g = other - origin[:2]
                a = g @ d
                c2 = 0.25**2 - (g @ g - a * a)
                if c2 >= 0 and a > 0:
                    expected = min(expected, a - np.sqrt(c2))
            expected = expected if expected <= 8.0 else np.inf
            assert measured == pytest.approx(expected)


def test_lidar_noise_statistics():
    forest = Forest.from_trees((50, 50), [[5.0, 0.0]], [0.5])
    rng = np.random.default_rng(6)
    spec = dataclasses.replace(LIDAR, noise_m=0.03)
    ranges = np.array([sensors.scan(forest, at((0, 0)), np.zeros(1), 0.25, spec, 0.0, rng)[0].ranges_m[0]
                       for _ in range(2000)])
    assert abs(ranges.mean() - 4.5) < 0.003 and abs(ranges.std() - 0.03) < 0.003


def test_detection_order_within_a_frame_gives_no_identity_away():
    rng = np.random.default_rng(7)
    positions = at((0, 0), (5, 0), (0, 5), (-5, 0))
    firsts = {int(seen_by_first(NO_TREES, positions, rng=rng).identities[0]) for _ in range(50)}
    assert firsts == {1, 2, 3}


def every_trunk_visibility(positions, centers, radii, range_m):
    """The line-of-sight mask by testing every pair against every trunk (what the sensor computed before
    it kept only the trunks within a sight line's reach of the observer)."""
    n = len(positions)
    visible = np.zeros((n, n), dtype=bool)
    for i in range(n):
        for j in range(i + 1, n):
            ab = positions[j, :2] - positions[i, :2]
            if np.sum((positions[j] - positions[i]) ** 2) > range_m**2:
                continue
            ac = centers - positions[i, :2]
            u = np.clip(ac @ ab / max(ab @ ab, 1e-12), 0.0, 1.0)
            gap = ac - u[:, None] * ab
            visible[i, j] = visible[j, i] = not np.any(np.sum(gap * gap, axis=1) < radii**2)
    return visible


def test_line_of_sight_tests_only_trunks_within_reach_and_matches_every_trunk():
    rng = np.random.default_rng(12)
    blocked = 0
    for _ in range(20):
        centers, radii = rng.uniform(0, 60, (300, 2)), rng.uniform(0.15, 0.6, 300)
        positions = np.column_stack([rng.uniform(0, 60, (25, 2)), rng.uniform(1.5, 2.5, 25)])
        for range_m in (8.0, 15.0):
            expected = every_trunk_visibility(positions, centers, radii, range_m)
            in_range = every_trunk_visibility(positions, centers[:0], radii[:0], range_m)
            blocked += int(np.sum(in_range & ~expected))
            assert np.array_equal(sensors._mutual_visibility(positions, centers, radii, range_m, True), expected)
            assert np.array_equal(sensors._mutual_visibility.py_func(positions, centers, radii, range_m, True),
                                  expected)
    assert blocked > 100   # the forests do block many sight lines


def test_sensor_values_are_handed_over_read_only_and_as_checked_values_hold_them():
    forest = Forest.from_trees((50, 50), [[5.0, 0.0]], [0.5])
    positions = at((0, 0), (3, 3), (-4, 1))
    frames = sensors.detect(forest, positions, np.zeros(3), DetectionSpec(), 0.0, np.random.default_rng(3))
    scans = sensors.scan(forest, positions, np.zeros(3), 0.25, LIDAR, 0.0, np.random.default_rng(3))
    for frame in frames:
        checked = type(frame)(frame.t_s, frame.positions_flu_m, frame.covariances_m2, frame.identities)
        for name in ("positions_flu_m", "covariances_m2", "identities"):
            array, reference = getattr(frame, name), getattr(checked, name)
            assert not array.flags.writeable and array.flags.c_contiguous and array.dtype == reference.dtype
            assert array.shape == reference.shape and np.array_equal(array, reference)
    for scan in scans:
        assert not scan.angles_rad.flags.writeable and not scan.ranges_m.flags.writeable
        assert scan.ranges_m.shape == scan.angles_rad.shape == (360,) and scan.ranges_m.flags.c_contiguous
