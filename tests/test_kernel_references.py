"""The planning kernels against independent references: the same equations written as whole-array
NumPy (or, where the order matters, as a product of projections), on seeded random inputs. Comparing a
kernel with its own `.py_func` (tests/test_compiled.py) cannot see a logic error both share."""

import math

import numpy as np
import pytest

from pacnav_onboard.core import scan_obstacles
from pacnav_onboard.core.messages import Scan
from pacnav_onboard.core.planning import avoidance, cohesion, command, navigation, path_metrics, target_selection
from tests.builders import random_histories as histories

CASES = 200


def cases(seed=11):
    rng = np.random.default_rng(seed)
    return (rng for _ in range(CASES))


def points(rng, n, spread=4.0, nan_share=0.1):
    p = rng.normal(0.0, spread, (n, 2))
    p[rng.random(n) < nan_share] = np.nan
    return p


def close(a, b):
    return np.allclose(np.asarray(a, float), np.asarray(b, float), rtol=1e-9, atol=1e-12, equal_nan=True)


# --- path metrics (eq. (2)) ---------------------------------------------------------------------------

def reference_steps(samples, threshold_m):
    d = samples[:, :-1] - samples[:, 1:]
    valid = np.isfinite(d).all(axis=2)
    length = np.where(valid, np.linalg.norm(np.nan_to_num(d), axis=2), 0.0)
    moving = (length > threshold_m)[..., None]
    units = np.where(moving, np.nan_to_num(d) / np.where(moving, length[..., None], 1.0), 0.0)
    present = np.isfinite(samples[..., 0])
    count = present.sum(axis=1)
    rows = np.arange(len(samples))
    newest = np.where((count > 0)[:, None], samples[rows, present.argmax(axis=1)], np.nan)
    oldest = np.where((count > 0)[:, None], samples[rows, samples.shape[1] - 1 - present[:, ::-1].argmax(axis=1)], np.nan)
    return units, valid, length, count, newest, oldest


def test_path_steps_against_array_differences():
    for rng in cases():
        samples, threshold = histories(rng), float(rng.choice([1e-12, 0.02, 0.3]))
        got = path_metrics._path_steps(samples, threshold)
        assert all(close(g, r) for g, r in zip(got, reference_steps(samples, threshold), strict=True))
        assert got[1].dtype == np.bool_ and got[3].dtype == np.int64     # valid, element_count


def test_persistence_straightness_and_similarity_against_their_equations():
    for rng in cases():
        units, valid, length, count, newest, oldest = reference_steps(histories(rng), 0.02)
        pairs = (valid[:, :-1] & valid[:, 1:]).sum(axis=1)
        cosines = np.einsum("jkc,jkc->j", units[:, :-1], units[:, 1:])
        gamma = np.where((count >= 3) & (pairs > 0), cosines / np.maximum(pairs, 1), -1.0)
        assert close(path_metrics._path_persistence(units, valid, count, 3), gamma)

        path_m, net_m = length.sum(axis=1), np.linalg.norm(newest - oldest, axis=1)
        moved = (path_m > 1e-9) & np.isfinite(net_m)
        straightness = np.where(moved, np.minimum(np.nan_to_num(net_m) / np.where(moved, path_m, 1.0), 1.0), 0.0)
        assert close(path_metrics._path_straightness(length, newest, oldest), straightness)

        common = valid.astype(float) @ valid.T.astype(float)
        sigma = np.where(common > 0, np.einsum("jkc,lkc->jl", units, units) / np.maximum(common, 1), 0.0)
        np.fill_diagonal(sigma, 0.0)
        assert close(path_metrics._path_similarity(units, valid), sigma)


def test_path_metrics_by_hand_on_a_square():
    """Newest first: east 1 m, north 1 m, west 1 m (a gap before the oldest sample). γ = (0 + 0)/2,
    straightness = 1/3, and a copy shifted by (5, 5) is perfectly similar."""
    square = np.array([[0.0, 1.0], [1.0, 1.0], [1.0, 0.0], [0.0, 0.0], [np.nan, np.nan]])[::-1]
    units, valid, length, count, newest, oldest = path_metrics._path_steps(np.stack([square, square + 5.0]), 0.02)
    assert count.tolist() == [4, 4] and length[0].tolist() == [0.0, 1.0, 1.0, 1.0]
    assert path_metrics._path_persistence(units, valid, count, 3).tolist() == [0.0, 0.0]
    assert path_metrics._path_straightness(length, newest, oldest) == pytest.approx([1 / 3, 1 / 3])
    assert path_metrics._path_similarity(units, valid).tolist() == [[0.0, 1.0], [1.0, 0.0]]


# --- target choice (criteria (i)–(iii), eq. (2)) ----------------------------------------------------------

def choice_inputs(rng):
    n = int(rng.integers(0, 10))
    newest, oldest = points(rng, n, nan_share=0.0), points(rng, n, nan_share=0.0)
    return (rng.uniform(0, 10, n), newest, oldest, rng.integers(0, 6, n).astype(np.int64),
            np.round(rng.uniform(-1, 1, n), 1), np.round(rng.uniform(-1, 1, (n, n)), 1) * (1 - np.eye(n)),
            4.0, 3, bool(rng.random() < 0.7), *rng.normal(0, 3, 2), int(rng.integers(-1, max(n, 1))),
            float(rng.choice([0.0, 0.3])))


def test_target_choice_against_set_operations():
    for rng in cases():
        distance, newest, oldest, count, gamma, sigma, radius, min_count, has_previous, d_x, d_y, followed, margin = \
            choice_inputs(rng)
        n, target = len(distance), np.array([d_x, d_y])
        converging = (np.linalg.norm(newest - target, axis=1) < np.linalg.norm(oldest - target, axis=1)) \
            & (np.arange(n) != followed) & has_previous
        candidates = (distance > radius) & (count >= min_count) & ~converging
        scores = gamma + sigma[:, candidates].sum(axis=1)
        rows = np.flatnonzero(candidates)
        best = int(rows[np.argmax(scores[rows])]) if rows.size else -1
        if best >= 0 and followed >= 0 and candidates[followed] and scores[best] < scores[followed] + margin:
            best = followed

        mask = target_selection._candidate_mask(distance, newest, oldest, count, radius, min_count, has_previous,
                                                d_x, d_y, followed)
        assert mask.dtype == np.bool_ and mask.tolist() == candidates.tolist()
        assert close(target_selection._candidate_scores(gamma, sigma, candidates), scores)
        assert target_selection._first_best(scores, candidates) == (int(rows[np.argmax(scores[rows])]) if rows.size else -1)
        got_mask, got_scores, got_best = target_selection._choose(distance, newest, oldest, count, gamma, sigma, radius,
                                                                  min_count, has_previous, d_x, d_y, followed, margin)
        assert got_mask.tolist() == candidates.tolist() and close(got_scores, scores) and got_best == best


# --- navigation (eq. (4)–(5)), avoidance (eq. (6)–(8)), command (eq. (3)) -----------------------------------

def rotated(v, angle):
    c, s = np.cos(angle), np.sin(angle)
    return np.stack([c * v[:, 0] - s * v[:, 1], s * v[:, 0] + c * v[:, 1]], axis=1)


def reference_avoidance(p, obstacles, u, safety_m, influence_m, clamp_m, repulsion_below):
    offsets = p - obstacles
    distance = np.linalg.norm(offsets, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        clearance = np.maximum(distance - safety_m, clamp_m)
        near = (distance > 1e-9) & (clearance < influence_m)          # NaN obstacles fail both
        away = offsets[near] / distance[near, None]
    clearance = clearance[near]
    magnitude = 1.0 / clearance - 1.0 / influence_m
    if np.linalg.norm(u) < repulsion_below:
        return (magnitude[:, None] * away).sum(axis=0)
    alpha = 0.5 * np.pi * clearance / influence_m
    plus, minus = rotated(away, alpha), rotated(away, -alpha)
    # eq. (7): of the two rotations, the one closer in angle to the previous command
    chosen = np.where((plus @ u >= minus @ u)[:, None], plus, minus)
    return (magnitude[:, None] * chosen).sum(axis=0)


def test_avoidance_sum_against_choosing_the_closer_rotation():
    for rng in cases():
        p, u = rng.normal(0, 0.5, 2), (rng.normal(0, 0.6, 2) if rng.random() < 0.8 else np.zeros(2))
        obstacles = points(rng, int(rng.integers(0, 30)), 2.0)
        got = avoidance._avoidance_sum(*p, obstacles, *u, 1.0, 1.5, 0.05, 0.05)
        assert close(got, reference_avoidance(p, obstacles, u, 1.0, 1.5, 0.05, 0.05)), (p, u, obstacles)


def test_avoidance_rotation_by_hand():
    """One trunk 1.75 m east (clearance 0.75 = R^o/2: α = π/4), flying north-east: ĉ = (−1, 1)/√2."""
    x, y = avoidance._avoidance_sum(0.0, 0.0, np.array([[1.75, 0.0]]), 0.5, 0.5, 1.0, 1.5, 0.05, 0.05)
    magnitude = 1 / 0.75 - 1 / 1.5
    assert (x, y) == pytest.approx((-magnitude / math.sqrt(2), magnitude / math.sqrt(2)))


def reference_uninformed(p, target, neighbours, gain, lookahead_m, safety_m, proximity_m):
    offset = target - p
    distance = np.linalg.norm(offset)
    a = p + offset * min(1.0, lookahead_m / distance) if distance > 0 else target
    n = gain * (a - p)
    for q in neighbours:   # each close neighbour in turn: n ← (I − (1 − s) t tᵀ) n when n points at it
        towards = q - p
        d = np.linalg.norm(towards)
        if not (d > 1e-9 and d - safety_m < proximity_m):
            continue
        t = towards / d
        if n @ t > 0:
            s = (max(d - safety_m, 0.0) / proximity_m) ** 8
            n = (np.eye(2) - (1 - s) * np.outer(t, t)) @ n
    return n


def test_uninformed_navigation_against_projections():
    for rng in cases():
        p, target = rng.normal(0, 1, 2), rng.normal(0, 4, 2)
        neighbours, lookahead = points(rng, int(rng.integers(0, 12))), float(rng.choice([1.5, 100.0]))
        got = navigation._uninformed_navigation(*p, *target, neighbours, 1.2, lookahead, 1.0, 4.0)
        assert close(got, reference_uninformed(p, target, neighbours, 1.2, lookahead, 1.0, 4.0))


def test_distances_and_mean_bearing_against_norms():
    for rng in cases():
        positions, p = rng.normal(0, 5, (int(rng.integers(0, 12)), 3)), rng.normal(0, 1, 2)
        assert close(navigation._horizontal_distances(positions, *p), np.linalg.norm(positions[:, :2] - p, axis=1))
        offsets = points(rng, int(rng.integers(0, 12)), nan_share=0.0)
        offsets[rng.random(len(offsets)) < 0.2] = 0.0
        norms = np.linalg.norm(offsets, axis=1)
        seen = norms > 1e-6
        mean = (offsets[seen] / norms[seen, None]).mean(axis=0) if seen.any() else np.zeros(2)
        assert close(command._mean_bearing(offsets), mean)


def reference_saturated(v, limit):
    norm = np.linalg.norm(v)
    return np.zeros(2) if not np.isfinite(norm) else v * min(1.0, limit / norm) if norm > 0 else v


def test_horizontal_command_against_clipped_norms():
    for rng in cases():
        n, c, previous = rng.normal(0, 1.5, 2), rng.normal(0, 0.5, 2), rng.normal(0, 0.8, 2)
        n[rng.random(2) < 0.05] = np.nan
        accel, dt = float(rng.choice([0.0, 2.0])), float(rng.choice([0.0, 0.05]))
        u = reference_saturated(n + c, 1.0)
        if accel > 0 and dt > 0:
            u = previous + reference_saturated(u - previous, accel * dt)
        got = command._horizontal_command(*n, *c, *previous, 1.0, accel, dt)
        assert close(got, reference_saturated(u, 1.0))
        assert np.linalg.norm(got) <= 1.0 + 1e-12


def test_setpoint_is_the_command_chain_called_step_by_step():
    """The pipeline's one call gives bit for bit what the public functions give one after the other."""
    for rng in cases():
        p, previous, n = rng.normal(0, 1, 2), rng.normal(0, 0.8, 2), rng.normal(0, 1.5, 2)
        z, yaw = float(rng.normal(2, 0.5)), float(rng.uniform(-3, 3))
        scan = points(rng, int(rng.integers(0, 12)), 2.0)
        neighbours = rng.normal(0, 3, (int(rng.integers(0, 8)), 3))[:, :2]   # a view, as the tracks give it
        accel, dt = float(rng.choice([0.0, 2.0])), float(rng.choice([0.0, 0.05]))
        mode = str(rng.choice(["neighbours", "motion"]))
        constants = (1.0, 1.5, 0.7, 0.05, 0.05, 1.0, accel, 2.0, 1.0, 0.5, float(mode == "neighbours"))
        got = command.setpoint(*p, z, yaw, *n, scan, neighbours, *previous, dt, constants)
        c = avoidance.avoidance_vector(p, np.concatenate([scan, neighbours]), previous, 1.0, 1.5, 0.7, 0.05, 0.05)
        u = command.horizontal_command(n, c, previous, 1.0, accel, dt)
        expected = (*u, *c, command.vertical_speed(z, 2.0, 1.0, 0.5),
                    command.heading(mode, yaw, np.array(u), neighbours - p))
        assert got == expected


def reference_pull(p, neighbours, weight, gain, proximity_m, ramp_m, lookahead_m, along):
    if len(neighbours) == 0:
        return np.zeros(2)
    offset = neighbours.mean(axis=0) - p
    distance = np.linalg.norm(offset)
    pull = weight * gain * np.clip((distance - proximity_m) / ramp_m, 0, 1) * offset * min(1.0, lookahead_m / distance)
    if along is not None and np.linalg.norm(along) > 1e-9:
        unit = along / np.linalg.norm(along)
        pull = pull - min(pull @ unit, 0.0) * unit     # the part against n removed, the rest kept
    return pull


def test_cohesion_pull_against_the_centroid_offset():
    for rng in cases():
        p, neighbours = rng.normal(0, 3, 2), rng.normal(0, 6, (int(rng.integers(0, 12)), 2))
        along = rng.normal(0, 1, 2) if rng.random() < 0.6 else None
        got = cohesion._pull(*p, neighbours, 0.5, 1.2, 4.0, 2.0, 1.5, along is not None,
                             *(along if along is not None else (0.0, 0.0)))
        assert close(got, reference_pull(p, neighbours, 0.5, 1.2, 4.0, 2.0, 1.5, along))


# --- scan obstacles ----------------------------------------------------------------------------------------

def reference_clusters(angles, ranges, range_max, yaw, gap_m, full_circle):
    """Label runs of consecutive returns with cumsum over the breaks, nearest return of each run (first on
    a tie), and merge the last run into the first across the seam of a full circle."""
    with np.errstate(invalid="ignore"):
        hit = (ranges > 0) & (ranges < range_max)
    beams = np.flatnonzero(hit)
    if beams.size == 0:
        return np.zeros((0, 2))
    xy = ranges[beams, None] * np.stack([np.cos(angles[beams] + yaw), np.sin(angles[beams] + yaw)], axis=1)
    jump = np.linalg.norm(np.diff(xy, axis=0), axis=1) > gap_m
    label = np.concatenate([[0], np.cumsum((np.diff(beams) != 1) | jump)])
    if (full_circle and label[-1] > 0 and beams[-1] == len(ranges) - 1 and beams[0] == 0
            and np.linalg.norm(xy[0] - xy[-1]) <= gap_m):
        # the last run is the first one's other end: it joins the first run, after it (ties go to the first)
        order = np.argsort(np.where(label == label[-1], 0.5, label), kind="stable")
        label, beams, xy = np.where(label == label[-1], 0, label)[order], beams[order], xy[order]
    nearest = []
    for run in np.unique(label):
        members = np.flatnonzero(label == run)
        nearest.append(xy[members[np.argmin(ranges[beams[members]])]])
    return np.array(nearest)


def test_scan_clusters_against_run_labelling():
    for rng in cases():
        beams = int(rng.choice([2, 7, 180]))
        ranges = rng.choice([1.0, 1.05, 1.1, 3.0, 7.9, np.inf, np.nan, -1.0, 0.0], beams) + rng.normal(0, 0.02, beams)
        angles = (np.arange(beams) * (2 * np.pi / beams) + np.pi) % (2 * np.pi) - np.pi
        yaw, full = float(rng.uniform(-np.pi, np.pi)), bool(rng.random() < 0.8)
        got = scan_obstacles._cluster_nearest(angles, ranges, 8.0, yaw, 0.3, full)
        expected = reference_clusters(angles, ranges, 8.0, yaw, 0.3, full)
        assert got.shape == expected.shape and close(got, expected)   # in the order of their first beams


def test_scan_obstacles_are_the_clusters_of_a_full_circle_moved_to_the_position():
    for rng in cases():
        beams = int(rng.choice([1, 2, 7, 180]))
        ranges = rng.choice([1.0, 1.05, 3.0, np.inf], beams) + rng.normal(0, 0.02, beams)
        span = float(rng.choice([2 * np.pi, np.pi]))     # a 360° LiDAR, or one that sees half round
        angles = np.arange(beams) * (span / beams) - span / 2
        p, yaw = rng.normal(0, 5, 2), float(rng.uniform(-np.pi, np.pi))
        got = scan_obstacles._obstacles_enu(angles, ranges, 8.0, *p, yaw, 0.3)
        expected = reference_clusters(angles, ranges, 8.0, yaw, 0.3, beams > 1 and span == 2 * np.pi)
        assert got.shape == expected.shape and close(got, expected + p)


def test_scan_clusters_by_hand_at_their_edges():
    def clusters(angles, ranges, full_circle=False, gap_m=0.25):
        return scan_obstacles._cluster_nearest(np.array(angles, float), np.array(ranges, float), 8.0, 0.0, gap_m,
                                               full_circle)

    assert clusters([0.0, 1.0], [0.0, 8.0]).shape == (0, 2)             # zero and maximum range: no return
    assert clusters([0.0, 0.0], [1.0, 1.25]).shape == (1, 2)            # exactly the gap apart: one obstacle
    assert clusters([0.0, 0.0], [1.0, 1.25 + 1e-9]).shape == (2, 2)
    assert clusters([0.0, 0.01], [2.0, 2.0]).tolist() == [[2.0, 0.0]]   # a tie keeps the first return
    # across the seam: one beam each side (two clusters only), exactly the gap apart, the first kept on a tie
    assert clusters([0.0, 1.0, 0.0], [1.0, np.inf, 1.25], full_circle=True).tolist() == [[1.0, 0.0]]
    tie = clusters([0.0, 1.0, -0.1], [1.0, np.inf, 1.0], full_circle=True, gap_m=0.3)
    assert tie.tolist() == [[1.0, 0.0]]
    # the seam needs a return in the first beam: a miss there (zero or maximum range) splits the obstacle
    for missed in (0.0, 8.0):
        assert clusters([0.0, 0.1, 1.0, -0.1], [missed, 0.1, np.inf, 0.1], full_circle=True, gap_m=0.3).shape == (2, 2)


def test_only_a_full_circle_of_beams_joins_the_last_return_to_the_first():
    def ends_merged(angles):
        ranges = np.full(len(angles), np.inf)
        ranges[[0, -1]] = 0.1                              # close to the drone: the two ends are 0.2 m apart at most
        points = scan_obstacles.scan_obstacles_enu(Scan(0.0, angles, ranges, 8.0), np.zeros(3), 0.0, 0.3)
        return len(points) == 1

    degrees = np.deg2rad
    assert ends_merged(degrees(np.arange(0.0, 360.0, 1.0)))
    assert ends_merged(degrees(np.arange(-180.0, 180.0, 1.0)))
    assert not ends_merged(degrees(np.arange(0.0, 359.0, 1.0)))        # one beam short of the circle
    assert not ends_merged(degrees(np.arange(0.0, 311.0, 1.0)))
    assert not ends_merged(3.0 + np.linspace(0.0, np.pi, 10))          # a half circle that does not start at 0
