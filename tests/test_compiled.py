"""Every compiled kernel gives what its Python original gives (the hardened service runs the originals,
the simulator the compiled code: docs/design.md §2, pacnav_onboard/core/compiled.py)."""

import math

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

from pacnav_onboard.core import scan_obstacles
from pacnav_onboard.core.planning import avoidance, command, navigation, path_metrics, target_selection
from pacnav_onboard.core.tracking import tracker
from pacnav_onboard.core.messages import DetectionFrame
from pacnav_onboard.config.settings import TrackerSettings
from sim_bridge import metrics, sensors, vehicles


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


def arrival_args(rng):
    t, n = int(rng.integers(0, 6)), int(rng.integers(0, 5))
    return rng.normal(0, 2, (t, n, 2)), *rng.normal(0, 1, 2), 2.0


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


def random_spd(rng, n, dim, scale):
    a = rng.normal(0.0, 1.0, (n, dim, dim))
    return scale * (a @ np.swapaxes(a, 1, 2) / dim + 0.1 * np.eye(dim))


class TrackerScene:
    """A tracker's tracks and one frame of detections of them, in the forms its kernels take: tracks close
    together (so gates overlap and the pairs are often ambiguous), some labelled, now and then one that
    is not finite; detections of some of the tracks, one of them twice, clutter, and broken ones (NaN,
    an unusable or over-confident covariance, beyond the range); no track or no detection now and then.
    Seen from an observer that is moved and turned, so that the frame transform is exercised too."""

    SETTINGS = TrackerSettings(confirm_window=3)
    GATE_D2 = tracker.Tracker(SETTINGS)._gate_d2

    def __init__(self, rng):
        s, n_t = self.SETTINGS, int(rng.choice([0, 1, 3, 6]))
        self.x = np.column_stack([rng.normal(0.0, 1.5, (n_t, 3)), rng.normal(0.0, 1.0, (n_t, 3))])
        self.P = random_spd(rng, n_t, 6, 0.05)
        if n_t and rng.random() < 0.1:
            (self.x if rng.random() < 0.5 else self.P)[rng.integers(n_t)] = np.nan
        self.track_id = np.arange(1, n_t + 1, dtype=np.int64)
        self.last_update_s = rng.uniform(9.0, 10.0, n_t)
        self.identity = rng.choice([-1, -1, 1, 2], n_t)
        self.hits = rng.random((n_t, s.confirm_window)) < 0.6
        self.frames_seen = rng.integers(1, 5, n_t)
        self.is_confirmed = rng.random(n_t) < 0.5

        seen = np.flatnonzero(rng.random(n_t) < 0.7)
        clutter = int(rng.integers(0, 3)) if n_t else int(rng.integers(0, 4))
        z_enu = np.vstack([self.x[seen, :3] + rng.normal(0.0, 0.1, (len(seen), 3)), rng.normal(0.0, 4.0, (clutter, 3))])
        ids = np.concatenate([np.where(rng.random(len(seen)) < 0.8, self.identity[seen], -1), np.full(clutter, -1)])
        if len(z_enu) and rng.random() < 0.5:   # one drone reported twice
            twice = rng.integers(len(z_enu))
            z_enu, ids = np.vstack([z_enu, z_enu[twice] + rng.normal(0.0, 0.05, 3)]), np.append(ids, ids[twice])
        cov = random_spd(rng, len(z_enu), 3, 0.01)
        for k in np.flatnonzero(rng.random(len(z_enu)) < 0.3):
            z_enu[k], cov[k] = [(z_enu[k], np.zeros((3, 3))), (z_enu[k], np.full((3, 3), np.nan)),
                                (z_enu[k], cov[k] + [[0, 1, 0], [0, 0, 0], [0, 0, 0]]), (z_enu[k], np.eye(3) * 1e4),
                                (np.full(3, np.nan), cov[k]), (z_enu[k] + 100.0, cov[k])][rng.integers(6)]
        position, yaw = rng.normal(0.0, 3.0, 3), float(rng.uniform(-np.pi, np.pi))
        c, s_ = np.cos(yaw), np.sin(yaw)
        rotation = np.array([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]])
        frame = DetectionFrame(10.0, (z_enu - position) @ rotation, rotation.T @ cov @ rotation, ids)
        self.frame = (frame.positions_flu_m, frame.covariances_m2, frame.identities, *position.tolist(), yaw,
                      s.max_range_m, s.max_range_m**2, s.min_position_std_m**2)

        dt = float(rng.choice([0.0, 0.05, -0.1]))
        self.model = (dt != 0.0, *tracker.Tracker(s)._model(dt))
        self.prior = tracker._kf_predict(self.x, self.P, *self.model[1:]) if dt else (self.x, self.P)
        self.z, self.R, self.ids, _ = tracker._accept_and_rotate(*self.frame)
        self.allowed, self.cost = tracker._gate(*self.prior, self.z, self.R, self.identity, self.ids, self.GATE_D2)
        self.answer = linear_sum_assignment(tracker._allowed_block(self.allowed, self.cost)[2])
        self.assignment, ambiguous = tracker._sole_pairs(self.allowed)
        if ambiguous:
            self.assignment = tracker._solved_assignment(self.allowed, self.answer)
        # what `Tracker.process` passes `_process_frame`, first or (for ambiguous pairs) second
        self.solved = self.answer if ambiguous and rng.random() < 0.5 else tracker._UNSOLVED
        self.updated = self.assignment >= 0
        self.management = (10.0, 7, int(rng.integers(1, 4)), self.GATE_D2, s.initial_speed_std_m_s**2)

    @property
    def columns(self):
        return (self.track_id, self.x, self.P, self.last_update_s, self.identity, self.hits, self.frames_seen,
                self.is_confirmed)

    @property
    def predicted_columns(self):
        return (self.track_id, *self.prior, *self.columns[3:])

    def pair(self, rng):
        """A track and a detection of this scene, when it has both; else a detection and itself."""
        d = int(rng.integers(len(self.z)))
        if not len(self.x):
            return self.z[d], self.R[d], self.z[d], self.R[d]
        t = int(rng.integers(len(self.x)))
        return self.x[t], self.P[t], self.z[d], self.R[d]


def scene_with_detections(rng):
    while True:
        scene = TrackerScene(rng)
        if len(scene.z):
            return scene


def lower_triangle(rng):
    a = random_spd(rng, 1, 3, 1.0)[0] - rng.choice([0.0, 0.0, 0.5, 5.0]) * np.eye(3)  # not always definite
    if rng.random() < 0.1:
        a[2, 1] = np.nan
    return a[0, 0], a[1, 0], a[1, 1], a[2, 0], a[2, 1], a[2, 2]


def sandwich_args(rng):
    rows, inner = [(6, 6), (6, 3), (3, 3)][rng.integers(3)]
    return (rng.normal(0.0, 1.0, (rows, inner)), random_spd(rng, 1, inner, 1.0)[0], rng.normal(0.0, 1.0, (rows, rows)),
            np.empty((6, 6)), bool(rng.random() < 0.5))


def innovation_args(rng):
    return scene_with_detections(rng).pair(rng)


def mahalanobis_args(rng):
    return (*tracker._innovation(*innovation_args(rng)), TrackerScene.GATE_D2)


def tracker_kernel_args(make):
    return lambda rng: make(TrackerScene(rng))


KERNELS = [
    (avoidance._avoidance_sum, avoidance_args),
    (navigation._scale_towards_close, close_neighbour_args),
    (navigation._uninformed_navigation, uninformed_args),
    (navigation._horizontal_distances, lambda rng: (rng.normal(0, 5, (int(rng.integers(0, 12)), 3)), *rng.normal(0, 1, 2))),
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
    (metrics._first_arrival, arrival_args),
    (tracker._process_frame, tracker_kernel_args(
        lambda s: (*s.frame, *s.columns, *s.model, *s.management, s.solved))),
    (tracker._accept_and_rotate, tracker_kernel_args(lambda s: s.frame)),
    (tracker._kf_predict, tracker_kernel_args(lambda s: (s.x, s.P, *s.model[1:]))),
    (tracker._gate, tracker_kernel_args(lambda s: (*s.prior, s.z, s.R, s.identity, s.ids, s.GATE_D2))),
    (tracker._sole_pairs, tracker_kernel_args(lambda s: (s.allowed,))),
    (tracker._allowed_block, tracker_kernel_args(lambda s: (s.allowed, s.cost))),
    (tracker._solved_assignment, tracker_kernel_args(lambda s: (s.allowed, s.answer))),
    (tracker._allowed_rows_columns, tracker_kernel_args(lambda s: (s.allowed,))),
    (tracker._update_and_manage, tracker_kernel_args(
        lambda s: (*s.predicted_columns, s.z, s.R, s.ids, s.assignment, s.allowed, *s.management))),
    (tracker._kf_update, tracker_kernel_args(lambda s: (s.prior[0][s.updated], s.prior[1][s.updated],
                                                        s.z[s.assignment[s.updated]], s.R[s.assignment[s.updated]]))),
    (tracker._record_hits, tracker_kernel_args(lambda s: (s.hits, s.frames_seen, s.is_confirmed, s.updated, 2))),
    (tracker._births, tracker_kernel_args(lambda s: (s.z, s.R, s.ids, s.assignment, s.allowed, s.GATE_D2))),
    (tracker._with_new_tracks, tracker_kernel_args(lambda s: (*s.columns, s.z, s.R, s.ids, *s.management[:3],
                                                              s.management[4]))),
    (tracker._stale_duplicates, tracker_kernel_args(lambda s: (s.identity, s.is_confirmed, s.updated))),
    (tracker._select, tracker_kernel_args(lambda s: (s.updated, *s.columns))),
    (tracker._without_timed_out, tracker_kernel_args(lambda s: (10.6, 1.0, *s.columns))),
    (tracker._extrapolate, tracker_kernel_args(lambda s: (s.track_id, s.x, s.P, s.is_confirmed, s.identity, s.last_update_s,
                                                            0.3, 10.0, 1.0))),
    (tracker._sandwich, sandwich_args),
    (tracker._innovation, innovation_args),
    (tracker._mahalanobis, mahalanobis_args),
    (tracker._cholesky, lower_triangle),
    (tracker._whiten, lambda rng: (tracker._cholesky(*lower_triangle(rng)), *rng.normal(0.0, 1.0, 3))),
    (tracker._positive_definite, lower_triangle),
    (tracker._compatible, lambda rng: tuple(rng.integers(-1, 3, 2).tolist())),
]


def same(a, b) -> bool:
    if isinstance(a, tuple) or a is None:
        return type(a) is type(b) and (a is None or len(a) == len(b) and all(map(same, a, b)))
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return a.shape == b.shape and np.allclose(a, b, rtol=1e-12, atol=1e-12, equal_nan=True)


def own_copies(args):
    """The arguments with a copy of every writable array, for a kernel that may update them in place."""
    return tuple(a.copy() if isinstance(a, np.ndarray) and a.flags.writeable else a for a in args)


@pytest.mark.parametrize("kernel, make_args", KERNELS, ids=[k.py_func.__name__ for k, _ in KERNELS])
def test_compiled_kernel_matches_its_python_original(kernel, make_args):
    rng = np.random.default_rng(7)
    for case in range(300):
        args = make_args(rng)
        compiled_args, interpreted_args = own_copies(args), own_copies(args)
        compiled, interpreted = kernel(*compiled_args), kernel.py_func(*interpreted_args)
        # what the kernel returns and what it leaves in its arguments
        assert same((compiled, compiled_args), (interpreted, interpreted_args)), (case, args)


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
    any kernel of the pipeline for a new argument type, which would stall a tick for seconds. In a fresh
    interpreter, as the service starts: here the tests above have already compiled many signatures."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    script = f"""
import json
from pacnav_onboard.core.compiled import KERNELS
from pacnav_onboard.core.pipeline import warm_up
from pacnav_onboard.config.settings import OnboardConfig
from sim_bridge.runner import run_episode
from sim_bridge.scenario import load_scenario

warm_up(OnboardConfig())
kernels = [k for k in KERNELS if k.py_func.__module__.startswith("pacnav_onboard")]
before = {{k: set(k.signatures) for k in kernels}}
result = run_episode(load_scenario({str(root / "config" / "scenarios" / "small.toml")!r}), 3)
new = {{k.py_func.__name__: [str(s) for s in set(k.signatures) - before[k]] for k in kernels
        if set(k.signatures) - before[k]}}
print(json.dumps({{"sim_time_s": result.sim_time_s, "kernels": len(kernels), "new": new}}))
"""
    done = subprocess.run([sys.executable, "-c", script], cwd=root, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout.strip().splitlines()[-1])
    assert report["sim_time_s"] > 10.0 and report["kernels"] > 20
    assert not report["new"], f"compiled in flight: {report['new']}"
