"""Tests of the neighbour tracker (docs/design.md §5; issue 2, item 3).

Scenarios are simulated here: true targets move in the observer's local ENU frame, the observer itself
moves and yaws, and detections are the targets expressed in the observer's body FLU frame plus noise —
so every scenario also exercises the frame transform. All randomness is seeded.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from pacnav_onboard.core.messages import DetectionFrame
from pacnav_onboard.core.tracking import kalman
from pacnav_onboard.config.settings import TrackerSettings
from pacnav_onboard.core.tracking.tracker import REJECT_REASONS, FrameReport, Tracker
from tests.test_tracking_kalman import filterpy_kf

DT = 0.05  # 20 Hz


def rot_z(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def to_flu(points_enu: np.ndarray, pos: np.ndarray, yaw: float) -> np.ndarray:
    """ENU points as the observer at (pos, yaw) sees them in its body FLU frame."""
    return (np.asarray(points_enu) - pos) @ rot_z(yaw)  # row-vector form of R(yaw)ᵀ (p - pos)


def observer_pose(t: float) -> tuple[np.ndarray, float]:
    """A moving, turning observer, so detections in FLU differ from ENU in every frame."""
    tau = t - 1000.0
    return np.array([0.3 * tau, -4.0 + 0.1 * tau, 2.0]), 0.4 * math.sin(0.5 * tau) + 0.8


def simulate(truth, duration_s, rng, noise_m=0.1, p_detect=1.0, false_alarms_per_frame=0.0,
             fa_radius_m=30.0, ids=False, tracker=None, on_frame=None):
    """Run a tracker over a scenario. `truth(t)` returns the (n, 3) true ENU positions at t.
    `on_frame(t, truth_t, tracker)` is called after each frame. Returns the tracker."""
    tracker = tracker if tracker is not None else Tracker(TrackerSettings())
    for k in range(int(round(duration_s / DT))):
        t = 1000.0 + k * DT
        true = truth(t)
        pos, yaw = observer_pose(t)
        seen = rng.random(len(true)) < p_detect
        z = to_flu(true[seen], pos, yaw) + rng.normal(0.0, noise_m, (int(seen.sum()), 3))
        labels = np.flatnonzero(seen) + 1 if ids else np.full(int(seen.sum()), -1)
        n_fa = rng.poisson(false_alarms_per_frame) if false_alarms_per_frame else 0
        if n_fa:
            r = fa_radius_m * np.sqrt(rng.random(n_fa))
            a = rng.uniform(0, 2 * math.pi, n_fa)
            fa = np.column_stack([r * np.cos(a), r * np.sin(a), rng.uniform(-2, 3, n_fa)])
            z = np.vstack([z, fa])
            labels = np.concatenate([labels, np.full(n_fa, -1)])
        order = rng.permutation(len(z))  # detections come in no particular order
        frame = DetectionFrame.isotropic(t, z[order], noise_m, identities=labels[order])
        report = tracker.process(frame, pos, yaw)
        assert report.accepted == len(frame) and not report.rejected
        if on_frame:
            on_frame(t, true, tracker)
    return tracker


class IdentityLedger:
    """Follows which true target each confirmed track id sits on, frame by frame.

    Every confirmed track must be within `max_error_m` of some target in every frame after warm-up.
    Which target a track belongs to is only well defined while the targets are apart, so ownership
    (and "no two tracks on one target") is checked in the frames where all targets are more than
    `separation_m` from each other: a track that sits on target A before a crossing must sit on A after.
    """

    def __init__(self, warmup_s: float, max_error_m: float = 1.0, separation_m: float = 1.0):
        self.warmup_until = 1000.0 + warmup_s
        self.max_error_m = max_error_m
        self.separation_m = separation_m
        self.owner: dict[int, int] = {}
        self.sq_errors: list[float] = []
        self.worst_m = 0.0
        self.ambiguous_frames = 0

    def __call__(self, t, true, tracker):
        tracks = tracker.confirmed(t)
        if t < self.warmup_until:
            return
        gaps = np.linalg.norm(true[:, None] - true[None, :], axis=2) + np.eye(len(true)) * 1e9
        separated = gaps.min() > self.separation_m
        self.ambiguous_frames += not separated
        for tr in tracks:
            d = np.linalg.norm(true - tr.position_enu_m, axis=1)
            j = int(np.argmin(d))
            self.worst_m = max(self.worst_m, float(d[j]))
            self.sq_errors.append(float(d[j] ** 2))
            assert d[j] < self.max_error_m, f"t={t:.2f}: track {tr.track_id} is {d[j]:.2f} m from any target"
            if separated:
                assert self.owner.setdefault(tr.track_id, j) == j, (
                    f"t={t:.2f}: track {tr.track_id} moved from target {self.owner[tr.track_id]} to {j}")
        if separated:
            owners = [self.owner[tr.track_id] for tr in tracks]
            assert len(owners) == len(set(owners)), f"t={t:.2f}: two confirmed tracks on one target"

    @property
    def rms_m(self) -> float:
        return math.sqrt(sum(self.sq_errors) / len(self.sq_errors))


# ---------------------------------------------------------------------- frames and transform


def test_yaw_90_rotates_forward_to_north_and_adds_position():
    tracker = Tracker(TrackerSettings(confirm_hits=1, confirm_window=1))
    cov_flu = np.diag([0.04, 0.01, 0.09])  # widest along body forward (x) and up
    frame = DetectionFrame(5.0, [[1.0, 0.0, 0.0]], [cov_flu], [-1])
    report = tracker.process(frame, np.array([10.0, 20.0, 2.0]), math.pi / 2)
    assert (report.accepted, report.started, report.confirmed) == (1, 1, 1)
    (track,) = tracker.confirmed(5.0)
    np.testing.assert_allclose(track.position_enu_m, [10.0, 21.0, 2.0], atol=1e-12)
    np.testing.assert_allclose(track.velocity_enu_m_s, 0.0)
    # Body forward points north at yaw 90°, so the forward variance now lies along ENU y.
    np.testing.assert_allclose(track.position_covariance_m2, np.diag([0.01, 0.04, 0.09]), atol=1e-12)
    assert track.t_s == 5.0 and track.last_update_s == 5.0 and track.identity == -1


def test_body_left_at_yaw_zero_is_north_and_covariance_is_floored():
    s = TrackerSettings(confirm_hits=1, confirm_window=1, min_position_std_m=0.05)
    tracker = Tracker(s)
    tracker.process(DetectionFrame(0.0, [[0.0, 2.0, 0.5]], [np.zeros((3, 3))], [-1]), np.zeros(3), 0.0)
    (track,) = tracker.confirmed(0.0)
    np.testing.assert_allclose(track.position_enu_m, [0.0, 2.0, 0.5])
    np.testing.assert_allclose(track.position_covariance_m2, np.eye(3) * 0.05**2, atol=1e-15)


# ---------------------------------------------------------------------- crossing targets


def crossing(headings_deg, z_offsets_m, speed=1.0, t_cross=1010.0):
    """Targets flying straight lines through one point at one time, one per heading."""
    dirs = np.array([[math.cos(math.radians(h)), math.sin(math.radians(h)), 0.0] for h in headings_deg])
    offsets = np.column_stack([np.zeros((len(dirs), 2)), z_offsets_m]) + [5.0, 5.0, 2.0]
    return lambda t: offsets + dirs * speed * (t - t_cross)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_two_crossing_targets_keep_their_track_ids(seed):
    ledger = IdentityLedger(warmup_s=0.5)
    tracker = simulate(crossing([0, 90], [0.0, 0.2]), 20.0, np.random.default_rng(seed), on_frame=ledger)
    assert sorted(ledger.owner.values()) == [0, 1]  # exactly one track per target, all through
    assert ledger.ambiguous_frames > 0  # the targets really came within 1 m of each other
    # A detection outside its 99.9 % gate (about 1 in 1000) starts a tentative track, which must die.
    assert tracker.counters["tracks_confirmed"] == 2


@pytest.mark.parametrize("seed", [4, 5, 6])
def test_three_targets_crossing_at_one_point_keep_their_track_ids(seed):
    ledger = IdentityLedger(warmup_s=0.5)
    tracker = simulate(crossing([0, 60, 120], [0.0, 0.15, 0.3]), 20.0, np.random.default_rng(seed),
                       on_frame=ledger)
    assert sorted(ledger.owner.values()) == [0, 1, 2]
    assert ledger.ambiguous_frames > 0
    assert tracker.counters["tracks_confirmed"] == 3


def test_crossing_with_dropouts_keeps_track_ids():
    ledger = IdentityLedger(warmup_s=1.0)
    simulate(crossing([0, 90], [0.0, 0.2]), 20.0, np.random.default_rng(7), p_detect=0.7, on_frame=ledger)
    assert sorted(ledger.owner.values()) == [0, 1]


# ---------------------------------------------------------------------- clutter and dropouts


def swarm_truth(t):
    """Five neighbours: two circling, two on straight lines, one hovering."""
    tau = t - 1000.0
    return np.array([
        [6 + 4 * math.cos(0.25 * tau), 4 * math.sin(0.25 * tau), 2.0],
        [-6 + 3 * math.cos(-0.3 * tau + 1), 2 + 3 * math.sin(-0.3 * tau + 1), 2.5],
        [-10 + 0.8 * tau, 8.0, 1.8],
        [4.0, -10 + 0.7 * tau, 2.2],
        [0.0, 12.0, 3.0],
    ])


@pytest.mark.parametrize("seed", [11, 12, 13])
def test_dropout_and_false_alarms_give_no_confirmed_ghosts(seed):
    ledger = IdentityLedger(warmup_s=1.0, max_error_m=1.0)
    tracker = simulate(swarm_truth, 20.0, np.random.default_rng(seed), p_detect=0.7,
                       false_alarms_per_frame=1.0, on_frame=ledger)
    end = 1000.0 + 20.0 - DT
    final = tracker.confirmed(end)
    owners = sorted({int(np.argmin(np.linalg.norm(swarm_truth(end) - tr.position_enu_m, axis=1)))
                     for tr in final})
    assert len(final) == 5 and owners == [0, 1, 2, 3, 4]  # all true targets, each once, no ghost
    assert set(ledger.owner.values()) == {0, 1, 2, 3, 4}
    # Clutter did start tentative tracks, and none of them survived to confirmation.
    assert tracker.counters["tracks_started"] > 5 + 100
    print(f"\nseed {seed}: RMS position error of confirmed tracks {ledger.rms_m * 100:.1f} cm "
          f"(worst {ledger.worst_m * 100:.1f} cm, {len(ledger.sq_errors)} track-frames; "
          f"tracks started {tracker.counters['tracks_started']}, "
          f"confirmed {tracker.counters['tracks_confirmed']})")
    assert ledger.rms_m < 0.10  # 0.1 m per-axis detection noise (0.17 m 3-D) filtered down
    assert ledger.worst_m < 0.5


# ---------------------------------------------------------------------- identities


def merge_then_split(t):
    """Two targets converge, fly side by side 5 cm apart for 3 s (long enough for a constant-velocity
    filter to forget how they came in), then split, each continuing across to the other's side. By
    position alone, which track leaves with which target after the split is a coin toss."""
    tau = t - 1000.0
    lateral = 3.0 * max(0.0, 8.0 - tau) / 8.0 - 3.0 * max(0.0, tau - 11.0) / 8.0
    x = 0.5 * tau
    return np.array([[x, 0.025 + lateral, 2.0], [x, -0.025 - lateral, 2.0]])


def owners_before_and_after(tracker_run):
    """Which target each surviving track id sat on at t = 1004 s and at the end."""
    at = {}

    def record(t, true, tracker):
        if abs(t - 1004.0) < 1e-6 or abs(t - (1000.0 + 20.0 - DT)) < 1e-6:
            for tr in tracker.confirmed(t):
                at.setdefault(tr.track_id, []).append(int(np.argmin(np.linalg.norm(true - tr.position_enu_m, axis=1))))
    tracker_run(record)
    return {tid: tuple(v) for tid, v in at.items() if len(v) == 2}


def test_identities_keep_two_close_targets_apart():
    seen_ids: dict[int, int] = {}

    def check(t, true, tracker):
        for tr in tracker.confirmed(t):
            assert tr.identity in (1, 2), "a labelled target's track is labelled from its first frame"
            assert seen_ids.setdefault(tr.track_id, tr.identity) == tr.identity
            # identity k is target k-1 at every instant, side by side included
            assert np.linalg.norm(tr.position_enu_m - true[tr.identity - 1]) < 0.3, f"t={t:.2f}"

    for seed in range(21, 27):
        seen_ids.clear()
        tracker = simulate(merge_then_split, 20.0, np.random.default_rng(seed), p_detect=0.8, ids=True,
                           on_frame=check)
        assert sorted(seen_ids.values()) == [1, 2]  # one track per identity for the whole run
        assert tracker.counters["tracks_confirmed"] == 2


def test_without_identities_the_merge_split_scenario_is_ambiguous():
    """The control for the test above: anonymous detections of the same scenario swap the targets
    between tracks in some seeds, so it is the identities that keep them apart, not the kinematics."""
    swapped = 0
    for seed in range(21, 27):
        owners = owners_before_and_after(
            lambda cb: simulate(merge_then_split, 20.0, np.random.default_rng(seed), p_detect=0.8, on_frame=cb))
        assert len(owners) == 2
        swapped += any(before != after for before, after in owners.values())
    assert 0 < swapped < 6


def test_detection_never_goes_to_a_track_with_another_identity():
    s = TrackerSettings(confirm_hits=1, confirm_window=1)
    tracker = Tracker(s)
    frame = DetectionFrame.isotropic(0.0, [[5.0, 0.0, 0.0], [5.0, 3.0, 0.0]], 0.1, identities=[1, 2])
    tracker.process(frame, np.zeros(3), 0.0)
    first = {tr.identity: tr.track_id for tr in tracker.confirmed(0.0)}
    # Identity 2 is now seen exactly where track 1 is, and identity 1 is not seen: track 1 must not
    # take it. It starts a new track labelled 2 (confirmed at once with M = 1), and the old, not updated
    # track labelled 2 is deleted as a stale duplicate of the same identity.
    report = tracker.process(DetectionFrame.isotropic(0.05, [[5.0, 0.0, 0.0]], 0.1, identities=[2]),
                             np.zeros(3), 0.0)
    assert (report.assigned, report.started, report.deleted) == (0, 1, 1)
    tracks = {tr.identity: tr for tr in tracker.confirmed(0.05)}
    assert set(tracks) == {1, 2}
    assert tracks[1].track_id == first[1] and tracks[1].last_update_s == 0.0
    assert tracks[2].track_id not in first.values()
    np.testing.assert_allclose(tracks[2].position_enu_m, [5.0, 0.0, 0.0])


def test_unlabelled_track_adopts_identity_and_keeps_it():
    tracker = Tracker(TrackerSettings(confirm_hits=1, confirm_window=1))
    tracker.process(DetectionFrame.isotropic(0.0, [[5.0, 0.0, 0.0]], 0.1), np.zeros(3), 0.0)
    (anon,) = tracker.confirmed(0.0)
    assert anon.identity == -1
    tracker.process(DetectionFrame.isotropic(0.05, [[5.0, 0.0, 0.0]], 0.1, identities=[7]), np.zeros(3), 0.0)
    tracker.process(DetectionFrame.isotropic(0.10, [[5.0, 0.0, 0.0]], 0.1), np.zeros(3), 0.0)
    (labelled,) = tracker.confirmed(0.10)
    assert (labelled.track_id, labelled.identity, labelled.last_update_s) == (anon.track_id, 7, 0.10)


# ---------------------------------------------------------------------- bad input


def good_frames(n=30):
    rng = np.random.default_rng(31)
    truth = crossing([0, 90], [0.0, 0.5])
    frames = []
    for k in range(n):
        t = 1000.0 + k * DT
        pos, yaw = observer_pose(t)
        z = to_flu(truth(t), pos, yaw) + rng.normal(0, 0.1, (2, 3))
        frames.append((DetectionFrame.isotropic(t, z, 0.1), pos, yaw))
    return frames


def with_bad_detections(frame: DetectionFrame) -> DetectionFrame:
    bad_z = [[math.nan, 1.0, 0.0], [1.0, math.inf, 0.0], [1e9, 0.0, 0.0], [3.0, 3.0, 0.0], [3.0, 3.0, 1.0],
             [-3.0, 0.0, 0.0]]
    bad_c = [np.eye(3) * 0.01, np.eye(3) * 0.01, np.eye(3) * 0.01,
             -np.eye(3) * 0.01,                                   # negative definite
             np.array([[0.01, 0, 0], [0, 0.01, 0], [0, 0, math.nan]]),  # non-finite covariance
             np.array([[0.01, 0.05, 0], [0.0, 0.01, 0], [0, 0, 0.01]])]  # grossly asymmetric
    z = np.vstack([bad_z[:3], frame.positions_flu_m, bad_z[3:]])
    c = np.concatenate([bad_c[:3], frame.covariances_m2, bad_c[3:]])
    return DetectionFrame(frame.t_s, z, c, np.full(len(z), -1))


def snapshot(tracker: Tracker, t: float):
    return [(tr.track_id, tr.t_s, tr.identity, tr.last_update_s, tr.position_enu_m.tolist(),
             tr.velocity_enu_m_s.tolist(), tr.position_covariance_m2.tolist()) for tr in tracker.confirmed(t)]


def test_bad_detections_are_counted_by_reason_and_change_nothing():
    clean, dirty = Tracker(TrackerSettings()), Tracker(TrackerSettings())
    for frame, pos, yaw in good_frames():
        clean.process(frame, pos, yaw)
        report = dirty.process(with_bad_detections(frame), pos, yaw)
        assert report.accepted == 2
        assert report.rejected == {"nonfinite": 2, "range": 1, "covariance": 3}
        assert report.assigned + report.started == 2
    t = 1000.0 + 29 * DT
    assert snapshot(dirty, t) == snapshot(clean, t) and len(snapshot(clean, t)) == 2
    c = dirty.counters
    assert (c["accepted"], c["rejected_nonfinite"], c["rejected_range"], c["rejected_covariance"]) == (60, 60, 30, 90)
    assert c["tracks_started"] == clean.counters["tracks_started"] == 2
    assert all(np.isfinite(v) for row in snapshot(dirty, t) for v in row[4] + row[5])


@pytest.mark.parametrize(
    "make, reason",
    [
        (lambda f, p, y: (replace(f, t_s=f.t_s - 0.6), p, y), "stale_frame"),   # older than newest by > 0.5 s
        (lambda f, p, y: (replace(f, t_s=math.nan), p, y), "time"),
        (lambda f, p, y: (f, np.array([math.nan, 0.0, 0.0]), y), "pose"),
        (lambda f, p, y: (f, p, math.inf), "pose"),
        (lambda f, p, y: (f, np.zeros(2), y), "pose"),
        (lambda f, p, y: (f, np.full(3, 1e300), y), "pose"),
    ],
)
def test_a_refused_frame_leaves_the_tracker_untouched(make, reason):
    frames = good_frames()
    a, b = Tracker(TrackerSettings()), Tracker(TrackerSettings())
    for frame, pos, yaw in frames[:20]:
        a.process(frame, pos, yaw)
        b.process(frame, pos, yaw)
    t = frames[19][0].t_s
    before = (snapshot(a, t), a.track_count, a.newest_frame_s)
    report = a.process(*make(*frames[20]))
    assert report.frame_rejected == reason
    assert report == FrameReport(0, {reason: 2}, 0, 0, 0, 0, reason)
    assert (snapshot(a, t), a.track_count, a.newest_frame_s) == before
    assert a.counters[f"rejected_{reason}"] == 2 and a.counters["frames_rejected"] == 1
    # ...and it behaves exactly like a tracker that never saw the bad frame.
    for frame, pos, yaw in frames[20:]:
        a.process(frame, pos, yaw)
        b.process(frame, pos, yaw)
    assert snapshot(a, frames[-1][0].t_s) == snapshot(b, frames[-1][0].t_s)


def test_frames_slightly_out_of_order_are_used():
    frames = good_frames(40)
    in_order, shuffled = Tracker(TrackerSettings()), Tracker(TrackerSettings())
    for frame, pos, yaw in frames:
        in_order.process(frame, pos, yaw)
    late = []
    for k, (frame, pos, yaw) in enumerate(frames):
        if k % 4 == 1:
            late.append((frame, pos, yaw))  # delivered 0.1 s late, after the next two frames
            continue
        shuffled.process(frame, pos, yaw)
        if k % 4 == 3:
            report = shuffled.process(*late.pop())
            assert report.frame_rejected is None and report.accepted == 2
            if k > 3:
                assert report.assigned == 2  # matched against the tracks predicted back 0.1 s
    assert shuffled.counters["rejected_stale_frame"] == 0
    assert shuffled.newest_frame_s == frames[-1][0].t_s
    t = frames[-1][0].t_s + 0.05
    a, b = in_order.confirmed(t), shuffled.confirmed(t)
    assert [tr.track_id for tr in a] == [tr.track_id for tr in b] and len(a) == 2
    for x, y in zip(a, b):  # same answer to within a fraction of the noise
        assert np.linalg.norm(x.position_enu_m - y.position_enu_m) < 0.03
        assert y.t_s == t


# ---------------------------------------------------------------------- confirmation and deletion


def run_hits(pattern: str, settings: TrackerSettings | None = None):
    """Feed one stationary target, present in frames marked 'x', absent in '.'; returns per-frame
    (confirmed count, live track count) after each frame."""
    tracker = Tracker(settings or TrackerSettings(confirm_hits=3, confirm_window=5))
    out = []
    for k, ch in enumerate(pattern):
        z = [[5.0, 1.0, 0.0]] if ch == "x" else np.zeros((0, 3))
        tracker.process(DetectionFrame.isotropic(k * DT, z, 0.05), np.zeros(3), 0.0)
        out.append((len(tracker.confirmed(k * DT)), tracker.track_count))
    return out, tracker


def test_confirmation_needs_m_hits_in_n_frames():
    out, _ = run_hits("xxx")
    assert [c for c, _ in out] == [0, 0, 1]
    out, _ = run_hits("x.x.x")
    assert [c for c, _ in out] == [0, 0, 0, 0, 1]
    out, tracker = run_hits("xx..x")
    assert [c for c, _ in out] == [0, 0, 0, 0, 1]
    assert tracker.counters["tracks_confirmed"] == 1


def test_tentative_track_dies_when_m_of_n_is_out_of_reach():
    out, tracker = run_hits("x..")
    assert out == [(0, 1), (0, 1), (0, 1)]       # 1 hit + 2 frames to go can still make 3
    out, tracker = run_hits("x...")
    assert out[-1] == (0, 0)                     # 1 hit + 1 frame left cannot: deleted at frame 4
    assert tracker.counters["tracks_deleted"] == 1
    out, tracker = run_hits("xx...")
    assert out[3] == (0, 1) and out[4] == (0, 0)  # 2 hits, out of frames at the 5th


def test_confirmed_track_coasts_then_is_deleted_after_timeout():
    s = TrackerSettings(confirm_hits=3, confirm_window=5, delete_after_s=1.0)
    tracker = Tracker(s)
    pos = np.zeros(3)
    for k in range(10):  # target moving east at 1 m/s
        tracker.process(DetectionFrame.isotropic(k * DT, [[5.0 + k * DT, 0.0, 0.0]], 0.02), pos, 0.0)
    last = 9 * DT
    (track,) = tracker.confirmed(last)
    # Coasting: a confirmed track survives frames without detections and keeps predicting.
    for k in range(10, 29):
        report = tracker.process(DetectionFrame.isotropic(k * DT, np.zeros((0, 3)), 0.02), pos, 0.0)
        assert report.deleted == 0
    (coasting,) = tracker.confirmed(28 * DT)
    assert coasting.track_id == track.track_id and coasting.last_update_s == pytest.approx(last)
    assert coasting.position_enu_m[0] == pytest.approx(5.0 + 28 * DT, abs=0.15)
    assert coasting.velocity_enu_m_s[0] == pytest.approx(1.0, abs=0.3)
    assert np.trace(coasting.position_covariance_m2) > np.trace(track.position_covariance_m2)
    # Queried between frames: there until delete_after_s past the last update, gone just after.
    assert len(tracker.confirmed(last + 1.0 - 1e-6)) == 1
    assert tracker.counters["tracks_deleted"] == 0
    assert len(tracker.confirmed(last + 1.0 + 1e-6)) == 0
    assert tracker.counters["tracks_deleted"] == 1 and tracker.track_count == 0


def test_deletion_happens_in_process_too():
    tracker = Tracker(TrackerSettings(confirm_hits=1, confirm_window=1, delete_after_s=0.5))
    tracker.process(DetectionFrame.isotropic(0.0, [[5.0, 0.0, 0.0]], 0.1), np.zeros(3), 0.0)
    assert tracker.process(DetectionFrame.isotropic(0.5, np.zeros((0, 3)), 0.1), np.zeros(3), 0.0).deleted == 0
    assert tracker.process(DetectionFrame.isotropic(0.55, np.zeros((0, 3)), 0.1), np.zeros(3), 0.0).deleted == 1
    assert tracker.track_count == 0 and tracker.counters["tracks_deleted"] == 1


def test_confirmed_predicts_without_changing_state():
    out, tracker = run_hits("xxxxx")
    a = snapshot(tracker, 0.2)
    far = tracker.confirmed(0.9)
    assert far[0].t_s == pytest.approx(0.9)
    assert np.all(np.diag(far[0].position_covariance_m2) > np.diag(tracker.confirmed(0.2)[0].position_covariance_m2))
    assert snapshot(tracker, 0.2) == a
    (nan_query,) = tracker.confirmed(math.nan)  # no prediction, no NaN
    assert nan_query.t_s == 0.2 and np.all(np.isfinite(nan_query.position_enu_m))


def test_confirmed_prediction_equals_the_filters_own_prediction():
    """`confirmed(t)` extrapolates on copies; an empty frame at t makes filterpy predict for real.
    Both must give the same state and covariance."""
    tracker = Tracker(TrackerSettings())
    for k in range(8):
        tracker.process(DetectionFrame.isotropic(k * DT, [[5.0 + 0.8 * k * DT, 1.0 - 0.3 * k * DT, 2.0]], 0.1),
                        np.zeros(3), 0.0)
    t = 7 * DT + 0.37
    (queried,) = tracker.confirmed(t)
    tracker.process(DetectionFrame.isotropic(t, np.zeros((0, 3)), 0.1), np.zeros(3), 0.0)
    (predicted,) = tracker.confirmed(t)
    assert queried.t_s == predicted.t_s == t
    np.testing.assert_allclose(queried.position_enu_m, predicted.position_enu_m, rtol=0, atol=1e-12)
    np.testing.assert_allclose(queried.velocity_enu_m_s, predicted.velocity_enu_m_s, rtol=0, atol=1e-12)
    np.testing.assert_allclose(queried.position_covariance_m2, predicted.position_covariance_m2, rtol=1e-12)
    assert not queried.position_enu_m.flags.writeable


def test_duplicate_detections_do_not_confirm_a_second_track():
    tracker = Tracker(TrackerSettings())
    for k in range(20):
        z = [[5.0, 0.0, 0.0], [5.02, 0.01, 0.0], [5.0, 0.0, 0.01]]  # one drone, reported three times
        tracker.process(DetectionFrame.isotropic(k * DT, z, 0.05), np.zeros(3), 0.0)
    assert len(tracker.confirmed(19 * DT)) == 1 and tracker.track_count == 1
    assert tracker.counters["births_suppressed"] == 2 * 20


# ---------------------------------------------------------------------- the filter, end to end


def test_tracker_filters_exactly_like_one_filterpy_filter_per_target():
    """End to end: three far-apart targets observed at irregular times (one frame late) from an observer
    at the origin with yaw 0, so the ENU detections are the frame's own; each confirmed track must be
    what a filterpy `KalmanFilter` started and run on that target's detections gives."""
    settings = TrackerSettings()
    tracker = Tracker(settings)
    rng = np.random.default_rng(41)
    std = 0.1
    R = np.eye(3) * std**2
    starts = np.array([[5.0, 0.0, 2.0], [-8.0, 6.0, 1.5], [0.0, -12.0, 3.0]])
    velocity = np.array([[0.8, 0.2, 0.0], [-0.3, 0.5, 0.1], [0.0, 1.0, -0.1]])
    times = [0.0, 0.05, 0.1, 0.2, 0.15, 0.3, 0.32, 0.45, 0.5, 0.9]  # 0.15 s arrives late
    filters = []
    for t in times:
        z = starts + velocity * t + rng.normal(0.0, std, starts.shape)
        report = tracker.process(DetectionFrame.isotropic(t, z, std), np.zeros(3), 0.0)
        assert report.accepted == 3 and report.started + report.assigned == 3
        if not filters:
            for zk in z:
                P0 = np.zeros((6, 6))
                P0[:3, :3] = R
                P0[3:, 3:] = np.eye(3) * settings.initial_speed_std_m_s**2
                filters.append(filterpy_kf(np.concatenate([zk, np.zeros(3)]), P0, R))
            t_prev = t
            continue
        F, Q = kalman.constant_velocity_model(t - t_prev, settings.process_accel_std_m_s2**2)
        for kf, zk in zip(filters, z):
            kf.predict(F=F, Q=Q)
            kf.update(zk)
        t_prev = t
    tracks = tracker.confirmed(times[-1])
    assert len(tracks) == 3
    for tr, kf in zip(tracks, filters):
        np.testing.assert_allclose(tr.position_enu_m, kf.x[:3, 0], rtol=0, atol=1e-10)
        np.testing.assert_allclose(tr.velocity_enu_m_s, kf.x[3:, 0], rtol=0, atol=1e-10)
        np.testing.assert_allclose(tr.position_covariance_m2, kf.P[:3, :3], rtol=1e-9, atol=1e-15)


def test_singular_pair_covariance_does_not_raise():
    """With a floor so small that its square underflows, two zero-covariance detections at one point
    make S = R_a + R_b singular: they are not taken for one target, and nothing raises."""
    tracker = Tracker(TrackerSettings(min_position_std_m=1e-200, confirm_hits=1, confirm_window=1))
    frame = DetectionFrame(0.0, [[5.0, 0.0, 0.0], [5.0, 0.0, 0.0], [9.0, 0.0, 0.0]], np.zeros((3, 3, 3)), [-1] * 3)
    report = tracker.process(frame, np.zeros(3), 0.0)
    assert (report.accepted, report.started) == (3, 3)
    assert tracker.counters["births_suppressed"] == 0


# ---------------------------------------------------------------------- properties

SPECIAL = [math.nan, math.inf, -math.inf, 0.0, 1e300, -1e300, 1e-300, 50.0, 50.000001]
plain = st.floats(-60, 60)
weird = st.one_of(plain, st.sampled_from(SPECIAL))


def mostly(regular, odd):
    """`regular` about three times in four, else `odd` (so that most frames get far enough to build
    tracks while every special value still turns up)."""
    return st.one_of(regular, regular, regular, odd)


detection = st.tuples(
    mostly(st.tuples(plain, plain, plain), st.tuples(weird, weird, weird)),
    mostly(st.floats(0, 0.5), st.sampled_from([0.0, -1.0, math.nan, math.inf, 1e300, 4.0])),  # covariance scale
    mostly(st.floats(-0.3, 0.3), st.floats(-1, 1)),                                          # off-diagonal ratio
    st.integers(-1, 3),                                                                      # identity
)
frame_spec = st.tuples(
    mostly(st.sampled_from([0.05, 0.05, 0.1, 0.0]), st.one_of(st.floats(-0.7, 1.5), st.sampled_from([math.nan, 1e6]))),
    st.lists(detection, max_size=6),
    st.booleans(),                                                           # repeat the first detection
    mostly(st.tuples(st.floats(-100, 100), st.floats(-100, 100), st.floats(-5, 5)),
           st.tuples(weird, weird, weird)),                                  # observer position
    mostly(st.floats(-10, 10), st.sampled_from([math.nan, math.inf, 1e300])),  # yaw
)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(frame_spec, max_size=30), st.integers(1, 3), st.floats(-2, 2))
def test_any_input_gives_finite_outputs_and_consistent_counts(specs, m, query_offset):
    tracker = Tracker(TrackerSettings(confirm_hits=m, confirm_window=3))
    t, total = 0.0, 0
    for dt, dets, duplicate, pos, yaw in specs:
        t = t + dt if math.isfinite(t + dt) else t
        t_frame = dt if not math.isfinite(dt) else t
        if duplicate and dets:
            dets = dets + [dets[0]]
        z = np.array([d[0] for d in dets], dtype=float).reshape(-1, 3)
        with np.errstate(all="ignore"):  # inf * 0 in building the test covariances
            c = np.array([np.eye(3) * d[1] + (np.ones((3, 3)) - np.eye(3)) * d[2] * d[1] for d in dets])
        ids = np.array([d[3] for d in dets], dtype=np.int64)
        frame = DetectionFrame(t_frame, z, c.reshape(-1, 3, 3), ids)
        live, newest = tracker.track_count, tracker.newest_frame_s
        report = tracker.process(frame, np.array(pos), yaw)
        total += len(frame)
        assert report.accepted + sum(report.rejected.values()) == len(frame)
        if report.frame_rejected:
            assert report.accepted == 0 and (tracker.track_count, tracker.newest_frame_s) == (live, newest)
        else:
            assert tracker.newest_frame_s == max(newest, t_frame)
        assert set(report.rejected) <= set(REJECT_REASONS)
        assert report.assigned + report.started <= report.accepted
        for tr in tracker.confirmed(t + query_offset):
            for arr in (tr.position_enu_m, tr.velocity_enu_m_s, tr.position_covariance_m2):
                assert np.all(np.isfinite(arr))
            assert np.all(np.linalg.eigvalsh(tr.position_covariance_m2) > 0)
            assert math.isfinite(tr.t_s) and math.isfinite(tr.last_update_s)
    c = tracker.counters
    assert c["accepted"] + sum(c[f"rejected_{r}"] for r in REJECT_REASONS) == total
    assert c["tracks_started"] - c["tracks_deleted"] == tracker.track_count >= 0
    ids = [tr.track_id for tr in tracker.confirmed(t)]
    assert ids == sorted(set(ids))
