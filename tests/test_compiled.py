"""Every compiled kernel gives what its Python original gives (the hardened service runs the originals,
the simulator the compiled code: DESIGN.md §2, pacnav_onboard/compiled.py)."""

import math

import numpy as np
import pytest

from pacnav_onboard import avoidance, command, navigation, path_metrics, scan_obstacles, target_selection
from sim_bridge import sensors, vehicles


def points(rng, n, spread=4.0, nan_share=0.1):
    p = rng.normal(0.0, spread, (n, 2))
    p[rng.random(n) < nan_share] = np.nan
    return p


def avoidance_args(rng):
    u = rng.normal(0, 0.6, 2) if rng.random() < 0.8 else np.zeros(2)
    return (*rng.normal(0, 0.5, 2), points(rng, int(rng.integers(0, 30)), 2.0), *u, 1.0, 1.5, 0.05, 0.05)


def close_neighbour_args(rng):
    return (*rng.normal(0, 1, 2), *rng.normal(0, 0.3, 2), points(rng, int(rng.integers(0, 12))), 1.0, 4.0)


def command_args(rng):
    n = rng.normal(0, 1.5, 2)
    n[rng.random(2) < 0.05] = np.nan
    return (*n, *rng.normal(0, 0.5, 2), *rng.normal(0, 0.8, 2), 1.0, float(rng.choice([0.0, 2.0])),
            float(rng.choice([0.0, 0.05])))


def uninformed_args(rng):
    return (*rng.normal(0, 1, 2), *rng.normal(0, 4, 2), points(rng, int(rng.integers(0, 12))), 1.2,
            float(rng.choice([1.5, 100.0])), 1.0, 4.0)


def dynamics_args(rng):
    n = int(rng.integers(0, 12))
    v_cmd = rng.normal(0, 2, (n, 3))
    v_cmd[rng.random(n) < 0.1, 1] = np.nan
    yaw_cmd = rng.uniform(-4, 4, n)
    yaw_cmd[rng.random(n) < 0.2] = np.nan
    return (rng.normal(0, 20, (n, 3)), rng.normal(0, 1, (n, 3)), rng.uniform(-np.pi, np.pi, n), v_cmd, yaw_cmd, 0.05,
            float(rng.choice([0.0, 0.3])), 3.0, 0.075)


def frame_rows_args(rng):
    n = int(rng.integers(0, 10))
    yaws = rng.uniform(-np.pi, np.pi, n)
    pairs = np.argwhere(rng.random((n, n)) < 0.5)
    owner = np.repeat(np.arange(n), rng.poisson(0.5, n))
    a = len(owner)
    return (rng.normal(0, 10, (n, 3)), np.cos(yaws), np.sin(yaws), pairs, rng.normal(0, 0.1, (len(pairs), 3)),
            owner, *rng.normal(0, 4, (3, a)), rng.integers(0, max(n, 1), a), rng.random(len(pairs) + a))


def bearing_args(rng):
    offsets = points(rng, int(rng.integers(0, 12)), nan_share=0.0)
    offsets[rng.random(len(offsets)) < 0.2] = 0.0          # neighbours on top of the drone
    return (offsets,)


def cluster_args(rng):
    beams = int(rng.choice([2, 7, 180]))
    ranges = rng.choice([1.0, 1.05, 1.1, 3.0, 7.9, np.inf, np.nan, -1.0, 0.0], beams)
    ranges = ranges + rng.normal(0, 0.02, beams)
    angles = (np.arange(beams) * (2 * np.pi / beams) + np.pi) % (2 * np.pi) - np.pi
    return angles, ranges, 8.0, float(rng.uniform(-np.pi, np.pi)), 0.3, bool(rng.random() < 0.8)


def mask_args(rng):
    n = int(rng.integers(0, 10))
    newest, oldest = points(rng, n, nan_share=0.0), points(rng, n, nan_share=0.0)
    return (rng.uniform(0, 10, n), newest, oldest, rng.integers(0, 6, n).astype(np.int64), 4.0, 3,
            bool(rng.random() < 0.7), *rng.normal(0, 3, 2), int(rng.integers(-1, max(n, 1))))


def score_args(rng):
    return score_args_of(rng, int(rng.integers(0, 10)))


def choose_args(rng):
    mask = mask_args(rng)
    n = mask[0].shape[0]
    return (*mask[:4], *score_args_of(rng, n)[:2], *mask[4:], float(rng.choice([0.0, 0.3])))


def score_args_of(rng, n):
    return rng.uniform(-1, 1, n), rng.uniform(-1, 1, (n, n)), rng.random(n) < 0.6


def best_args(rng):
    n = int(rng.integers(0, 10))
    return np.round(rng.uniform(-1, 1, n), 1), rng.random(n) < 0.6   # rounding makes ties likely


def history_samples(rng):
    """(n, 9, 2) histories, newest slot first: random walks, some hovering, with gaps and empty rows."""
    n = int(rng.integers(0, 8))
    steps = rng.normal(0, 0.4, (n, 9, 2)) * (rng.random((n, 1, 1)) < 0.8)
    samples = np.cumsum(steps, axis=1)
    samples[rng.random((n, 9)) < 0.2] = np.nan
    samples[rng.random(n) < 0.1] = np.nan
    return samples


def steps_of(rng):
    return path_metrics._path_steps.py_func(history_samples(rng), 0.02)


def path_steps_args(rng):
    return history_samples(rng), float(rng.choice([1e-12, 0.02, 0.3]))


def persistence_args(rng):
    units, valid, _, count, _, _ = steps_of(rng)
    return units, valid, count, 3


def straightness_args(rng):
    _, _, length, _, newest, oldest = steps_of(rng)
    return length, newest, oldest


def similarity_args(rng):
    units, valid, *_ = steps_of(rng)
    return units, valid


KERNELS = [
    (avoidance._avoidance_sum, avoidance_args),
    (navigation._scale_towards_close, close_neighbour_args),
    (navigation._uninformed_navigation, uninformed_args),
    (command._mean_bearing, bearing_args),
    (command._horizontal_command, command_args),
    (scan_obstacles._cluster_nearest, cluster_args),
    (target_selection._candidate_mask, mask_args),
    (target_selection._candidate_scores, score_args),
    (target_selection._first_best, best_args),
    (target_selection._choose, choose_args),
    (path_metrics._path_steps, path_steps_args),
    (path_metrics._path_persistence, persistence_args),
    (path_metrics._path_straightness, straightness_args),
    (path_metrics._path_similarity, similarity_args),
    (vehicles._step_dynamics, dynamics_args),
    (sensors._frame_rows, frame_rows_args),
]


def same(a, b) -> bool:
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return a.shape == b.shape and np.allclose(a, b, rtol=1e-12, atol=1e-12, equal_nan=True)


@pytest.mark.parametrize("kernel, make_args", KERNELS, ids=[k.py_func.__name__ for k, _ in KERNELS])
def test_compiled_kernel_matches_its_python_original(kernel, make_args):
    rng = np.random.default_rng(7)
    for case in range(300):
        args = make_args(rng)
        compiled, interpreted = kernel(*args), kernel.py_func(*args)
        if isinstance(compiled, tuple):
            assert all(same(c, i) for c, i in zip(compiled, interpreted)), (case, args)
        else:
            assert same(compiled, interpreted), (case, args)


def test_scan_seam_merges_the_obstacle_split_by_the_first_beam():
    beams = 8
    angles = np.arange(beams) * (2 * math.pi / beams)
    ranges = np.full(beams, np.inf)
    ranges[[0, 7]] = [1.0, 0.9]   # one trunk straddles the seam between the last and the first beam
    points = scan_obstacles._cluster_nearest(angles, ranges, 8.0, 0.0, 1.0, True)
    assert points.shape == (1, 2) and np.allclose(points[0], [0.9 * math.cos(angles[7]), 0.9 * math.sin(angles[7])])
    assert scan_obstacles._cluster_nearest(angles, ranges, 8.0, 0.0, 1.0, False).shape == (2, 2)


def test_warm_up_leaves_nothing_to_compile_in_flight():
    """The service warms the pipeline up before its control loop: afterwards a simulated flight (every
    code path of a real one: frames, scans, confirmation, target choice, avoidance) must not compile
    any kernel of the pipeline for a new argument type, which would stall a tick for seconds."""
    from pathlib import Path

    from pacnav_onboard.compiled import KERNELS
    from pacnav_onboard.pipeline import warm_up
    from pacnav_onboard.settings import OnboardConfig
    from sim_bridge.runner import run_episode
    from sim_bridge.scenario import load_scenario

    warm_up(OnboardConfig())
    pipeline_kernels = [k for k in KERNELS if k.py_func.__module__.startswith("pacnav_onboard")]
    before = {k: set(k.signatures) for k in pipeline_kernels}
    scenario = load_scenario(Path(__file__).resolve().parents[1] / "config" / "scenarios" / "small.toml")
    result = run_episode(scenario, 3)
    assert result.sim_time_s > 10.0
    new = {k.py_func.__name__: set(k.signatures) - before[k] for k in pipeline_kernels if set(k.signatures) - before[k]}
    assert not new, f"compiled in flight: {new}"
