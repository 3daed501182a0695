"""Every compiled kernel gives what its Python original gives (the service and the simulator both run
the compiled code; the originals are what the tests and mutation testing read: docs/design.md §2,
pacnav_onboard/core/compiled.py)."""

import math

import numpy as np
import pytest

from pacnav_onboard.core import scan_obstacles
from pacnav_onboard.core.planning import (avoidance, cohesion, command, navigation, pacnav, path_metrics,
                                         target_selection)
from pacnav_onboard.core.tracking import (association, columns, gating, initiation, kalman, linalg, maintenance,
                                          measurement, tracker)
from pacnav_onboard.core.tracking.columns import TrackColumns
from pacnav_onboard.core.messages import DetectionFrame
from pacnav_onboard.config.settings import TrackerSettings
from sim_bridge import metrics, sensors, vehicles
from tests.test_tracking_association import reference_assignment, tracker_assignment
from tests.test_tracking_gating import chi2_quantile_3, reference_d2_logdet, reference_gate
from tests.test_tracking_initiation import reference_births, reference_new_tracks
from tests.test_tracking_kalman import random_spd, reference_predict, reference_predict_positions, reference_update
from tests.test_tracking_linalg import reference_cholesky, reference_sandwich
from tests.test_tracking_maintenance import reference_record_hits, reference_stale_duplicates, reference_survivors
from tests.test_tracking_measurement import reference_to_local_enu
from tests.builders import random_histories as history_samples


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


def setpoint_args(rng):
    n = rng.normal(0, 1.5, 2)
    n[rng.random(2) < 0.05] = np.nan
    neighbours = rng.normal(0, 3, (int(rng.integers(0, 8)), 3))[:, :2]   # a view, as the tracks give it
    constants = (1.0, 1.5, 1.0, 0.05, 0.05, 1.0, float(rng.choice([0.0, 2.0])), 2.0, 1.0, 0.5,
                 float(rng.random() < 0.7))
    return (*rng.normal(0, 1, 2), float(rng.normal(2.0, 0.5)), float(rng.uniform(-3, 3)), *n,
            points(rng, int(rng.integers(0, 12)), 2.0), neighbours, *rng.normal(0, 0.8, 2),
            float(rng.choice([0.0, 0.05])), constants)


def pull_args(rng):
    return (*rng.normal(0, 3, 2), rng.normal(0, 6, (int(rng.integers(0, 12)), 2)), float(rng.choice([0.0, 0.5])),
            1.2, 4.0, 2.0, 1.5, bool(rng.random() < 0.6), *rng.normal(0, 1, 2))


def uninformed_args(rng):
    return (*rng.normal(0, 1, 2), *rng.normal(0, 4, 2), points(rng, int(rng.integers(0, 12))), 1.2,
            float(rng.choice([1.5, 100.0])), 1.0, 4.0)


def follower_navigation_args(rng):
    p_x, p_y, t_x, t_y, neighbours, gain, lookahead, safety, proximity = uninformed_args(rng)
    tracks = np.column_stack([neighbours, rng.normal(0, 1, len(neighbours))])   # (n, 3), as the tracks have them
    return p_x, p_y, t_x, t_y, tracks, gain, lookahead, safety, proximity, float(rng.choice([0.0, 0.5])), 2.0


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


def carried_args(rng):
    steps = steps_of(rng)
    n = steps[0].shape[0]
    rows = rng.permutation(n)[:int(rng.integers(0, n + 1))]                      # the tracks that stayed
    rows = rng.permutation(np.concatenate([rows, np.full(int(rng.integers(0, 3)), -1)]))   # and new ones
    return (*steps, rng.uniform(-1, 1, n), rng.uniform(-1, 1, (n, n)), rows.astype(np.int64))


# ---------------------------------------------------------------------- the tracker's kernels


class TrackerScene:
    """A tracker's tracks and one frame of detections of them, in the forms its kernels take: tracks close
    together (so gates overlap and the pairs are often ambiguous), some labelled, now and then one that
    is not finite; detections of some of the tracks, one of them twice, clutter, and broken ones (NaN,
    an unusable or over-confident covariance, beyond the range); no track or no detection now and then.
    Seen from an observer that is moved and turned, so that the frame transform is exercised too."""

    SETTINGS = TrackerSettings(confirm_window=3)
    GATE_D2 = gating.gate_threshold(SETTINGS.gate_probability)
    T_S, NEXT_ID, DELETE_AFTER_S, ACCEL_VAR = 10.0, 7, 1.0, 1.0

    def __init__(self, rng):
        s, n_t = self.SETTINGS, int(rng.choice([0, 1, 3, 6]))
        x = np.column_stack([rng.normal(0.0, 1.5, (n_t, 3)), rng.normal(0.0, 1.0, (n_t, 3))])
        P = random_spd(rng, n_t, 6, 0.05)
        if n_t and rng.random() < 0.1:
            (x if rng.random() < 0.5 else P)[rng.integers(n_t)] = np.nan
        self.tracks = TrackColumns(np.arange(1, n_t + 1, dtype=np.int64), x, P, rng.uniform(9.0, 10.0, n_t),
                                   rng.choice([-1, -1, 1, 2], n_t), rng.random((n_t, s.confirm_window)) < 0.6,
                                   rng.integers(1, 5, n_t), rng.random(n_t) < 0.5)
        self.x, self.P, self.identity = x, P, self.tracks.identity

        seen = np.flatnonzero(rng.random(n_t) < 0.7)
        clutter = int(rng.integers(0, 3)) if n_t else int(rng.integers(0, 4))
        z_enu = np.vstack([x[seen, :3] + rng.normal(0.0, 0.1, (len(seen), 3)), rng.normal(0.0, 4.0, (clutter, 3))])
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
        frame = DetectionFrame(self.T_S, (z_enu - position) @ rotation, rotation.T @ cov @ rotation, ids)
        self.detections = (frame.positions_flu_m, frame.covariances_m2, frame.identities)
        self.pose = (*position.tolist(), yaw)
        self.limits = (s.max_range_m, s.max_range_m**2, s.min_position_std_m**2)
        self.frame = (*self.detections, *self.pose, *self.limits)
        self.confirm_hits = int(rng.integers(1, 4))
        self.speed_var = s.initial_speed_std_m_s**2
        self.constants = (*self.limits, self.GATE_D2, self.confirm_hits, self.speed_var)

        self.dt = float(rng.choice([0.0, 0.05, -0.1]))
        self.F, self.Q = kalman.constant_velocity_model(self.dt, self.ACCEL_VAR)
        self.model = (self.dt, self.Q)    # what `_process_frame` takes of the step
        self.prior = kalman.predict(x, P, self.dt, self.Q) if self.dt else (x, P)
        self.z, self.R, self.ids, _ = measurement.to_local_enu(*self.frame)
        self.allowed, self.cost = gating.gate(*self.prior, self.z, self.R, self.identity, self.ids, self.GATE_D2)
        self.answer = association.solve(association.allowed_block(self.allowed, self.cost)[2])
        self.assignment, self.problem = association.assign(self.allowed, self.cost)
        if self.problem is not None:
            self.assignment = association.solved_assignment(self.allowed, self.answer)
        self.updated = self.assignment >= 0
        self.now_s = float(rng.choice([10.6, 11.2, np.nan, np.inf]))

    @property
    def predicted_tracks(self):
        return self.tracks._replace(x=self.prior[0], P=self.prior[1])

    def management(self):
        return self.T_S, self.NEXT_ID, self.confirm_hits, self.GATE_D2, self.speed_var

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
    return (*kalman.innovation(*innovation_args(rng)), TrackerScene.GATE_D2)


def scene_args(make):
    return lambda rng: make(TrackerScene(rng))


def update_args(s):
    return (s.prior[0][s.updated], s.prior[1][s.updated], s.z[s.assignment[s.updated]], s.R[s.assignment[s.updated]])


def births_args(s):
    return s.z, s.R, s.ids, s.assignment, s.allowed, s.GATE_D2


def new_tracks_args(s):
    return s.z, s.R, s.ids, s.T_S, s.NEXT_ID, s.SETTINGS.confirm_window, s.confirm_hits, s.speed_var


def confirmed_args(s):
    return tuple(s.tracks), s.now_s, s.DELETE_AFTER_S, 0.3, s.T_S, s.ACCEL_VAR


def update_and_maintain_args(s):
    return (s.predicted_tracks, s.z, s.R, s.ids, s.assignment, s.allowed, *s.management())


TRACKER_KERNELS = [
    (tracker._process_frame, scene_args(lambda s: (s.detections, s.pose, tuple(s.tracks), *s.model, s.T_S, s.NEXT_ID,
                                                   s.constants))),
    (tracker._finish_frame, scene_args(lambda s: (tuple(s.tracks), s.z, s.R, s.ids, *s.prior, s.allowed, s.answer,
                                                  s.T_S, s.NEXT_ID, s.constants))),
    (tracker._update_and_maintain, scene_args(update_and_maintain_args)),
    (tracker._confirmed, scene_args(confirmed_args)),
    (tracker._without_timed_out, scene_args(lambda s: (tuple(s.tracks), s.now_s, s.DELETE_AFTER_S))),
    (measurement.to_local_enu, scene_args(lambda s: s.frame)),
    (kalman.predict, scene_args(lambda s: (s.x, s.P, s.dt, s.Q))),
    (kalman.update, scene_args(update_args)),
    (kalman.innovation, innovation_args),
    (kalman.predict_positions, scene_args(lambda s: (s.x, s.P, np.flatnonzero(s.tracks.is_confirmed), 0.3, 1.0))),
    (gating.gate, scene_args(lambda s: (*s.prior, s.z, s.R, s.identity, s.ids, s.GATE_D2))),
    (gating.mahalanobis, mahalanobis_args),
    (gating.compatible, lambda rng: tuple(rng.integers(-1, 3, 2).tolist())),
    (association.assign, scene_args(lambda s: (s.allowed, s.cost))),
    (association.sole_pairs, scene_args(lambda s: (s.allowed,))),
    (association.adjacency, scene_args(lambda s: (s.allowed,))),
    (association.groups, scene_args(lambda s: (*association.adjacency(s.allowed), s.allowed.shape[1]))),
    (association.enumerated_assignment, scene_args(lambda s: (s.allowed, s.cost))),
    (association.allowed_block, scene_args(lambda s: (s.allowed, s.cost))),
    (association.solved_assignment, scene_args(lambda s: (s.allowed, s.answer))),
    (association.allowed_rows_columns, scene_args(lambda s: (s.allowed,))),
    (initiation.births, scene_args(births_args)),
    (initiation.new_tracks, scene_args(new_tracks_args)),
    (maintenance.record_hits, scene_args(lambda s: (s.tracks.hits, s.tracks.frames_seen, s.tracks.is_confirmed,
                                                    s.updated, s.confirm_hits))),
    (maintenance.stale_duplicates, scene_args(lambda s: (s.identity, s.tracks.is_confirmed, s.updated))),
    (maintenance.survivors, scene_args(lambda s: (s.x, s.P, ~s.updated, s.tracks.is_confirmed))),
    (maintenance.timed_out, scene_args(lambda s: (s.tracks.last_update_s, s.now_s, s.DELETE_AFTER_S))),
    (maintenance.without_timed_out, scene_args(lambda s: (s.tracks, s.now_s, s.DELETE_AFTER_S))),
    (columns.select, scene_args(lambda s: (s.tracks, s.updated))),
    (columns.concatenate, scene_args(lambda s: (s.tracks, s.tracks))),
    (linalg.sandwich, sandwich_args),
    (linalg.cholesky, lower_triangle),
    (linalg.whiten, lambda rng: (linalg.cholesky(*lower_triangle(rng)), *rng.normal(0.0, 1.0, 3))),
    (linalg.positive_definite, lower_triangle),
]


# Independent references for the tracker's kernels: `.py_func` shares every logic error of its kernel,
# so each kernel is also compared, on the same scenes, with what the references in the component tests
# (filterpy, NumPy, the closed-form chi-square, exhaustive assignment, direct statements of the rules)
# give; the composed kernels with those references composed.


def close(a, b) -> bool:
    """Equal structure, and numbers equal to 1e-9 (NaN where NaN)."""
    if isinstance(a, tuple) or a is None:
        return (b is None) if a is None else isinstance(b, tuple) and len(a) == len(b) and all(map(close, a, b))
    a, b = np.asarray(a), np.asarray(b)
    if a.dtype == bool or b.dtype == bool:
        return a.shape == b.shape and np.array_equal(a, b)
    return a.shape == b.shape and np.allclose(a.astype(float), b.astype(float), rtol=1e-9, atol=1e-9, equal_nan=True)


def reference_tracks_after(tracks, z, R, ids, assignment, allowed, t_s, next_id, confirm_hits, gate_d2, speed_var):
    """Step 6 of the tracker from the references: the tracks (x, P predicted) after the frame, and the
    counts (assigned, started, deleted, newly confirmed, births suppressed)."""
    rows = np.flatnonzero(assignment >= 0)
    x, P, last, identity = tracks.x.copy(), tracks.P.copy(), tracks.last_update_s.copy(), tracks.identity.copy()
    x[rows], P[rows] = reference_update(x[rows], P[rows], z[assignment[rows]], R[assignment[rows]])
    last[rows] = np.maximum(last[rows], t_s)
    adopt = rows[(identity[rows] < 0) & (ids[assignment[rows]] >= 0)]
    identity[adopt] = ids[assignment[adopt]]
    updated = assignment >= 0
    hits, seen, confirmed, newly, hopeless = reference_record_hits(tracks.hits, tracks.frames_seen, tracks.is_confirmed,
                                                                   updated, confirm_hits)
    born, suppressed = reference_births(z, R, ids, assignment, allowed, gate_d2)
    new = reference_new_tracks(z[born], R[born], ids[born], t_s, next_id, tracks.hits.shape[1], confirm_hits, speed_var)
    every = [np.concatenate(pair) for pair in zip((tracks.track_id, x, P, last, identity, hits, seen, confirmed), new)]
    updated = np.concatenate([updated, np.ones(len(born), dtype=bool)])
    hopeless = np.concatenate([hopeless, np.zeros(len(born), dtype=bool)])
    newly += len(born) if confirm_hits <= 1 else 0
    keep = reference_survivors(every[1], every[2], hopeless, reference_stale_duplicates(every[4], every[7], updated))
    counts = (len(rows), len(born), int((~keep).sum()), newly, suppressed)
    return tuple(column[keep] for column in every), counts


def reference_frame(s):
    """What a frame does to the scene's tracks, from the references: accepted detections and rejection
    counts, the tracks after the frame and the counts."""
    z, R, ids, rejected = reference_to_local_enu(*s.frame)
    x, P = reference_predict(s.x, s.P, s.F, s.Q) if s.dt else (s.x, s.P)
    allowed, cost = reference_gate(x, P, z, R, s.identity, ids, s.GATE_D2)
    after = reference_tracks_after(s.tracks._replace(x=x, P=P), z, R, ids, reference_assignment(allowed, cost), allowed,
                                   *s.management())
    return (len(z), rejected), after


def compiled_frame(s):
    """The same from `_process_frame`, then `_finish_frame` when it asks for the solver, as `Tracker.process`
    calls them."""
    tracks = own_copies(s.tracks)
    accepted, pending, (after, counts) = tracker._process_frame(s.detections, s.pose, tuple(tracks), *s.model, s.T_S,
                                                                s.NEXT_ID, s.constants)
    if pending is not None:
        problem, *predicted = pending
        after, counts = tracker._finish_frame(tuple(tracks), *predicted, association.solve(problem), s.T_S,
                                              s.NEXT_ID, s.constants)
    return accepted, (tuple(tracks if after is None else after), counts)


def reference_confirmed(s):
    tracks, now = s.tracks, s.now_s
    gone = (now - tracks.last_update_s > s.DELETE_AFTER_S) & np.isfinite(now)
    rows = np.flatnonzero(tracks.is_confirmed & ~gone)
    position, velocity, covariance, finite = reference_predict_positions(tracks.x, tracks.P, rows, 0.3, s.ACCEL_VAR)
    position[~finite], covariance[~finite] = tracks.x[rows[~finite], :3], tracks.P[rows[~finite], :3, :3]
    t = np.where(finite, s.T_S + 0.3, s.T_S)
    remaining = tuple(column[~gone] for column in tracks) if gone.any() else None
    return remaining, int(gone.sum()), (tracks.track_id[rows], t, position, velocity, covariance, tracks.identity[rows],
                                        tracks.last_update_s[rows])


def check_frame(rng):
    s = TrackerScene(rng)
    assert close(compiled_frame(s), reference_frame(s))


def check_confirmed(rng):
    s = TrackerScene(rng)
    remaining, deleted, out = tracker._confirmed(*confirmed_args(s))
    assert close((None if remaining is None else tuple(remaining), deleted, out), reference_confirmed(s))


def check_update_and_maintain(rng):
    s = TrackerScene(rng)
    args = own_copies(update_and_maintain_args(s))
    after, counts = tracker._update_and_maintain(*args)
    expected = reference_tracks_after(*update_and_maintain_args(s))
    assert close((tuple(args[0] if after is None else after), counts), expected)


def check_to_local_enu(rng):
    s = TrackerScene(rng)
    assert close(measurement.to_local_enu(*s.frame), reference_to_local_enu(*s.frame))


def check_predict(rng):
    s = TrackerScene(rng)
    assert close(kalman.predict(s.x, s.P, s.dt, s.Q), reference_predict(s.x, s.P, s.F, s.Q))


def check_update(rng):
    s = TrackerScene(rng)
    assert close(kalman.update(*update_args(s)), reference_update(*update_args(s)))


def check_predict_positions(rng):
    s = TrackerScene(rng)
    rows = np.flatnonzero(s.tracks.is_confirmed)
    got, ref = kalman.predict_positions(s.x, s.P, rows, 0.3, 1.0), reference_predict_positions(s.x, s.P, rows, 0.3, 1.0)
    assert close(got[3], ref[3]) and all(close(a[ref[3]], b[ref[3]]) for a, b in zip(got[:3], ref[:3]))


def check_gate(rng):
    s = TrackerScene(rng)
    args = (*s.prior, s.z, s.R, s.identity, s.ids, s.GATE_D2)
    assert close(gating.gate(*args), reference_gate(*args))


def check_mahalanobis(rng):
    s = scene_with_detections(rng)
    x, P, z, R = s.pair(rng)
    d2, logdet = gating.mahalanobis(*kalman.innovation(x, P, z, R), s.GATE_D2)
    ref = reference_d2_logdet(x, P, z, R)
    if ref is not None and ref[0] <= s.GATE_D2:
        assert close((d2, logdet), ref)
    else:
        assert not d2 <= s.GATE_D2   # beyond the gate, or NaN
    assert gating.gate_threshold(s.SETTINGS.gate_probability) == pytest.approx(
        chi2_quantile_3(s.SETTINGS.gate_probability), rel=1e-9)


def check_assign(rng):
    s = TrackerScene(rng)
    assert close(tracker_assignment(s.allowed, s.cost)[0], reference_assignment(s.allowed, s.cost))


def check_births(rng):
    s = TrackerScene(rng)
    assert close(initiation.births(*births_args(s)), reference_births(*births_args(s)))
    assert close(initiation.new_tracks(*new_tracks_args(s)), reference_new_tracks(*new_tracks_args(s)))


def check_maintenance(rng):
    s = TrackerScene(rng)
    t = own_copies(s.tracks)
    expected = reference_record_hits(t.hits, t.frames_seen, t.is_confirmed, s.updated, s.confirm_hits)
    newly, hopeless = maintenance.record_hits(t.hits, t.frames_seen, t.is_confirmed, s.updated, s.confirm_hits)
    assert close((t.hits, t.frames_seen, t.is_confirmed, newly, hopeless), expected)
    stale = maintenance.stale_duplicates(s.identity, s.tracks.is_confirmed, s.updated)
    assert close(stale, reference_stale_duplicates(s.identity, s.tracks.is_confirmed, s.updated))
    assert close(maintenance.survivors(s.x, s.P, hopeless, stale), reference_survivors(s.x, s.P, hopeless, stale))
    gone = s.now_s - s.tracks.last_update_s > s.DELETE_AFTER_S
    assert close(maintenance.timed_out(s.tracks.last_update_s, s.now_s, s.DELETE_AFTER_S), gone)
    remaining, count = maintenance.without_timed_out(s.tracks, s.now_s, s.DELETE_AFTER_S)
    assert count == gone.sum() and close(None if remaining is None else tuple(remaining),
                                         tuple(c[~gone] for c in s.tracks) if gone.any() else None)
    assert close(tuple(columns.select(s.tracks, s.updated)), tuple(c[s.updated] for c in s.tracks))
    assert close(tuple(columns.concatenate(s.tracks, t)), tuple(np.concatenate(p) for p in zip(s.tracks, t)))


def check_linalg(rng):
    a = lower_triangle(rng)
    factor = reference_cholesky(a)
    assert linalg.positive_definite(*a) == (factor is not None)
    if factor is not None:
        assert close(linalg.cholesky(*a), factor)
        v = rng.normal(0.0, 1.0, 3)
        L = np.zeros((3, 3))
        L[np.tril_indices(3)] = factor
        assert close(np.array(linalg.whiten(linalg.cholesky(*a), *v)), np.linalg.solve(L, v))
    M, C, out, scratch, accumulate = sandwich_args(rng)
    expected = reference_sandwich(M, C, out, accumulate)
    linalg.sandwich(M, C, out, scratch, accumulate)
    assert close(out, expected)


TRACKER_REFERENCE_CHECKS = [check_frame, check_update_and_maintain, check_confirmed, check_to_local_enu, check_predict,
                            check_update, check_predict_positions, check_gate, check_mahalanobis, check_assign,
                            check_births, check_maintenance, check_linalg]


@pytest.mark.parametrize("check", TRACKER_REFERENCE_CHECKS, ids=[c.__name__ for c in TRACKER_REFERENCE_CHECKS])
def test_tracker_kernel_matches_an_independent_reference(check):
    rng = np.random.default_rng(11)
    for _ in range(300):
        check(rng)


KERNELS = [
    (avoidance._avoidance_sum, avoidance_args),
    (navigation._scale_towards_close, close_neighbour_args),
    (navigation._uninformed_navigation, uninformed_args),
    (pacnav._follower_navigation, follower_navigation_args),
    (navigation._horizontal_distances, lambda rng: (rng.normal(0, 5, (int(rng.integers(0, 12)), 3)), *rng.normal(0, 1, 2))),
    (command._mean_bearing, bearing_args),
    (command._horizontal_command, command_args),
    (command._heading, lambda rng: (bool(rng.random() < 0.7), float(rng.uniform(-3, 3)), *rng.normal(0, 0.3, 2),
                                    *bearing_args(rng))),
    (command._vertical_speed, lambda rng: (float(rng.choice([np.nan, 1.0, 2.5])), 2.0, 1.0, 0.5)),
    (command.setpoint, setpoint_args),
    (cohesion._pull, pull_args),
    (scan_obstacles._obstacles_enu, lambda rng: (*cluster_args(rng)[:3], *rng.normal(0, 5, 2),
                                                  *cluster_args(rng)[3:5])),
    (scan_obstacles._cluster_nearest, cluster_args),
    (target_selection._candidate_mask, mask_args),
    (target_selection._candidate_scores, score_args),
    (target_selection._first_best, best_args),
    (target_selection._choose, choose_args),
    (path_metrics._path_steps, path_steps_args),
    (path_metrics._path_persistence, persistence_args),
    (path_metrics._path_straightness, straightness_args),
    (path_metrics._path_similarity, similarity_args),
    (path_metrics._carried, carried_args),
    (vehicles._step_dynamics, dynamics_args),
    (sensors._frame_rows, frame_rows_args),
    (metrics._first_arrival, arrival_args),
    *TRACKER_KERNELS,
]


def same(a, b) -> bool:
    if isinstance(a, tuple) or a is None:
        return type(a) is type(b) and (a is None or len(a) == len(b) and all(map(same, a, b)))
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return a.shape == b.shape and np.allclose(a, b, rtol=1e-12, atol=1e-12, equal_nan=True)


def own_copies(args):
    """The arguments with a copy of every writable array, in tuples too (the track columns), for a kernel
    that may update them in place."""
    if isinstance(args, tuple):
        copies = [own_copies(a) for a in args]
        return type(args)(*copies) if hasattr(args, "_fields") else tuple(copies)
    return args.copy() if isinstance(args, np.ndarray) and args.flags.writeable else args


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
import dataclasses
import json
from pacnav_onboard.core.compiled import KERNELS
from pacnav_onboard.core.pipeline import warm_up
from pacnav_onboard.core.tracking import tracker
from pacnav_onboard.config.settings import OnboardConfig
from sim_bridge.runner import run_episode
from sim_bridge.scenario import load_scenario

solved = []
solve = tracker.solve
tracker.solve = lambda problem: solved.append(1) or solve(problem)
warm_up(OnboardConfig())
kernels = [k for k in KERNELS if k.py_func.__module__.startswith("pacnav_onboard")]
before = {{k: set(k.signatures) for k in kernels}}
result = run_episode(load_scenario({str(root / "config" / "scenarios" / "small.toml")!r}), 3)
forest = load_scenario({str(root / "config" / "scenarios" / "forest.toml")!r})
crowd = dataclasses.replace(forest, swarm=dataclasses.replace(forest.swarm, count=30),
                            run=dataclasses.replace(forest.run, timeout_s=4.0))
run_episode(crowd, 0)   # a crowd: frames whose gated pairs are not one-to-one
new = {{k.py_func.__name__: [str(s) for s in set(k.signatures) - before[k]] for k in kernels
        if set(k.signatures) - before[k]}}
print(json.dumps({{"sim_time_s": result.sim_time_s, "kernels": len(kernels), "new": new, "solved": len(solved)}}))
"""
    done = subprocess.run([sys.executable, "-c", script], cwd=root, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout.strip().splitlines()[-1])
    # the warm-up reached the frames the solver finishes (a cluster too large for `association` to try)
    assert report["sim_time_s"] > 10.0 and report["kernels"] > 20 and report["solved"] > 0
    assert not report["new"], f"compiled in flight: {report['new']}"
