"""Multi-target neighbour tracker: body-frame detections → confirmed neighbour tracks in local ENU.

Implements DESIGN.md §5. Per accepted frame:

1. validate (time, observer pose, array shapes, staleness of the whole frame, then each detection:
   finite position, usable covariance, range) and count every rejection by reason — data never raises;
2. rotate each detection from the body FLU frame into the local ENU frame with the observer's yaw and
   position *at the frame's timestamp* (DESIGN.md §3), rotating and flooring its covariance too;
3. delete tracks not updated for `delete_after_s`, then predict every track to the frame time with a
   constant-velocity filterpy `KalmanFilter` (state x, y, z, vx, vy, vz; discrete white-noise
   acceleration);
4. gate every (track, detection) pair by its squared Mahalanobis distance against the pair's innovation
   covariance S = H P Hᵀ + R, at the chi-square quantile of `gate_probability` with 3 degrees of freedom;
   identities, when present, forbid pairs whose identities differ;
5. assign by global nearest neighbour (`scipy.optimize.linear_sum_assignment`) on the gated cost
   d² + ln det S (the pair's negative log-likelihood up to a constant, so a vague coasting or tentative
   track does not win a detection from a sharp one just because its d² is small);
6. update assigned tracks; start tentative tracks from unassigned detections; confirm a track after
   M hits in its last N frames; drop tentative tracks that can no longer reach M within N frames;
   confirmed tracks coast through dropouts until the deletion timeout.

Only confirmed tracks leave the tracker (`Tracker.confirmed`), which is what PACNav consumes.

The module is pure: time comes in with the frame and with `confirmed(now_s)`, there is no clock, no
logging and no randomness; diagnostics leave in `FrameReport` and `Tracker.counters`.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import KalmanFilter
from scipy.optimize import linear_sum_assignment
from scipy.stats import chi2

from .messages import DetectionFrame, Track
from .settings import TrackerSettings

#: Reasons a detection (or a whole frame) is rejected; each is counted as ``rejected_<reason>``.
REJECT_REASONS = ("time", "pose", "shape", "stale_frame", "nonfinite", "covariance", "range")

#: Observer positions beyond this magnitude are treated as a broken pose, not as a place: no local
#: autopilot frame spans a million kilometres, and the bound keeps every sum below float overflow.
MAX_ABS_POSITION_M = 1e9

#: Cost of a forbidden (gated-out or identity-incompatible) pair. It only has to dominate every allowed
#: cost (d² ≤ gate ≈ 16, |ln det S| ≲ 100); such assignments are discarded after the solver.
_FORBIDDEN_COST = 1e9

_H = np.hstack([np.eye(3), np.zeros((3, 3))])


@dataclass(frozen=True)
class FrameReport:
    """What one call of `Tracker.process` did.

    `accepted + sum(rejected.values()) == len(frame)`. `rejected` maps a reason of `REJECT_REASONS` to
    the number of detections rejected for it (only reasons that occurred; a rejected empty frame still
    lists its reason with 0). `frame_rejected` names the reason when the whole frame was refused.
    `assigned` detections updated existing tracks, `started` tentative tracks were begun, `confirmed`
    tracks became confirmed and `deleted` tracks were removed during this frame.
    """

    accepted: int
    rejected: dict[str, int]
    assigned: int
    started: int
    deleted: int
    confirmed: int = 0
    frame_rejected: str | None = None


@dataclass(eq=False)
class _TrackState:
    """One track's filter and bookkeeping (internal)."""

    track_id: int
    kf: KalmanFilter
    t_s: float
    last_update_s: float
    identity: int
    hits: deque = field(default_factory=deque)  # 1/0 per processed frame, newest last, at most N
    frames_seen: int = 0
    is_confirmed: bool = False


class Tracker:
    """Global-nearest-neighbour multi-target tracker with M-of-N confirmation (DESIGN.md §5).

    `process` is called once per detection frame with the observer's pose at that frame's time;
    `confirmed` is called whenever the planner needs the neighbours, at its own time.
    """

    def __init__(self, settings: TrackerSettings):
        self._s = settings
        self._gate_d2 = float(chi2.ppf(settings.gate_probability, 3))
        self._min_var = settings.min_position_std_m**2
        self._max_var = settings.max_range_m**2
        self._accel_var = settings.process_accel_std_m_s2**2
        self._tracks: list[_TrackState] = []
        self._next_id = 1
        self._newest_s = -math.inf
        self._model_cache: dict[float, tuple[np.ndarray, np.ndarray]] = {}
        self._counters: dict[str, int] = {
            "frames_processed": 0,
            "frames_rejected": 0,
            "accepted": 0,
            **{f"rejected_{r}": 0 for r in REJECT_REASONS},
            "births_suppressed": 0,
            "tracks_started": 0,
            "tracks_confirmed": 0,
            "tracks_deleted": 0,
        }

    # ------------------------------------------------------------------ public API

    @property
    def counters(self) -> Mapping[str, int]:
        """Cumulative counts since construction (a read-only snapshot).

        Detection counts: `accepted` and `rejected_<reason>` for each of `REJECT_REASONS` (they add up to
        every detection ever passed in); frame counts: `frames_processed`, `frames_rejected`; track
        counts: `tracks_started`, `tracks_confirmed`, `tracks_deleted` (tentative deaths included);
        `births_suppressed`: unassigned detections inside the gate of a track updated in the same frame,
        which are taken as duplicates of that target rather than new targets.
        """
        return MappingProxyType(dict(self._counters))

    @property
    def newest_frame_s(self) -> float:
        """Time of the newest processed frame (-inf before the first); staleness is judged against it."""
        return self._newest_s

    @property
    def track_count(self) -> int:
        """Number of live tracks, tentative and confirmed. (A property, not `__len__`, so that an empty
        tracker is still truthy.)"""
        return len(self._tracks)

    def process(self, frame: DetectionFrame, position_enu_m: np.ndarray, yaw_rad: float) -> FrameReport:
        """Fuse one detection frame; `position_enu_m` (3,) and `yaw_rad` (ENU, 0 = east, CCW positive)
        are the observer's pose at `frame.t_s`, supplied by the caller because only it knows the pose
        history (DESIGN.md §3: detections are rotated with the yaw at their timestamp).

        A frame slightly older than the newest processed one (by at most `max_frame_age_s`) is still
        used: every track is predicted *backwards* to its time. The constant-velocity mean transition is
        exactly invertible, so the late measurement is compared with where the target was then, instead
        of being mistaken for where it is now (a bias of speed × lateness); the process noise added on
        the way back only makes the covariance conservative. Older frames are refused untouched.
        """
        n = self._row_count(frame)
        t_s = _as_float(getattr(frame, "t_s", math.nan))
        if not math.isfinite(t_s):
            return self._reject_frame("time", n)
        position, yaw = _as_pose(position_enu_m, yaw_rad)
        if position is None:
            return self._reject_frame("pose", n)
        arrays = _as_arrays(frame)
        if arrays is None:
            return self._reject_frame("shape", n)
        if t_s < self._newest_s - self._s.max_frame_age_s:
            return self._reject_frame("stale_frame", n)

        z_enu, r_enu, ids, rejected = self._accept_detections(*arrays, position, yaw)
        accepted = int(z_enu.shape[0])
        self._counters["frames_processed"] += 1
        self._counters["accepted"] += accepted
        for reason, count in rejected.items():
            self._counters[f"rejected_{reason}"] += count

        deleted = self._delete_timed_out(t_s)
        for track in self._tracks:
            self._predict(track, t_s)

        pairs, allowed = self._associate(z_enu, r_enu, ids)
        updated: set[int] = set()
        for ti, dj in pairs:
            track = self._tracks[ti]
            track.kf.update(z_enu[dj], R=r_enu[dj])
            track.last_update_s = max(track.last_update_s, t_s)
            if track.identity < 0 <= ids[dj]:
                track.identity = int(ids[dj])  # an unlabelled track adopts the identity it is seen with
            updated.add(ti)

        # M-of-N bookkeeping for the tracks that existed before this frame.
        window = self._s.confirm_window
        newly_confirmed = 0
        survivors: list[_TrackState] = []
        for ti, track in enumerate(self._tracks):
            track.hits.append(1 if ti in updated else 0)
            if len(track.hits) > window:
                track.hits.popleft()
            track.frames_seen += 1
            if not track.is_confirmed:
                if sum(track.hits) >= self._s.confirm_hits:
                    track.is_confirmed = True
                    newly_confirmed += 1
                elif sum(track.hits) + max(0, window - track.frames_seen) < self._s.confirm_hits:
                    deleted += 1  # a tentative track that can no longer collect M hits in N frames
                    continue
            survivors.append(track)
        survivors_updated = {id(self._tracks[ti]) for ti in updated}

        # Unassigned detections start tentative tracks, unless they sit inside the gate of a track that
        # was just updated or just started: such a detection is far likelier a duplicate or a reflection
        # of that target than a second drone within the gate (drones keep a safety radius apart), and
        # starting a track from it would confirm a ghost on top of a real neighbour.
        assigned_dets = {dj for _, dj in pairs}
        started = 0
        born: list[int] = []
        for dj in range(accepted):
            if dj in assigned_dets:
                continue
            if (allowed is not None and any(allowed[ti, dj] for ti in updated)) or any(
                    self._same_target(z_enu[b], r_enu[b], ids[b], z_enu[dj], r_enu[dj], ids[dj]) for b in born):
                self._counters["births_suppressed"] += 1
                continue
            born.append(dj)
            track = self._start_track(z_enu[dj], r_enu[dj], int(ids[dj]), t_s)
            survivors.append(track)
            survivors_updated.add(id(track))
            started += 1
            if track.is_confirmed:  # M = 1
                newly_confirmed += 1

        self._tracks = survivors
        deleted += self._resolve_identity_duplicates(survivors_updated)
        deleted += self._drop_nonfinite()
        self._newest_s = max(self._newest_s, t_s)

        self._counters["tracks_started"] += started
        self._counters["tracks_confirmed"] += newly_confirmed
        self._counters["tracks_deleted"] += deleted
        return FrameReport(
            accepted=accepted,
            rejected={k: v for k, v in rejected.items() if v},
            assigned=len(pairs),
            started=started,
            deleted=deleted,
            confirmed=newly_confirmed,
        )

    def confirmed(self, now_s: float) -> tuple[Track, ...]:
        """Confirmed tracks predicted to `now_s`, ordered by track id.

        The prediction uses copies and leaves every filter as it was; the only state change is that
        tracks whose last update is more than `delete_after_s` before `now_s` are deleted (so a planner
        polling between frames never sees a neighbour that is already lost). The prediction horizon is
        clamped to the window within which the tracker itself ever extrapolates, so an absurd `now_s`
        cannot inflate a track to infinity; a non-finite `now_s` returns the tracks at their own time.
        """
        now = _as_float(now_s)
        if math.isfinite(now):
            before = len(self._tracks)
            self._tracks = [t for t in self._tracks if not now - t.last_update_s > self._s.delete_after_s]
            self._counters["tracks_deleted"] += before - len(self._tracks)
        tracks = [t for t in self._tracks if t.is_confirmed]
        if not tracks:
            return ()
        # One batched constant-velocity extrapolation for all tracks (the same F x, F P Fᵀ + Q that
        # filterpy's predict computes, on copies); tracks share a time except after a late frame.
        lo = -(self._s.max_frame_age_s + self._s.delete_after_s)
        hi = self._s.delete_after_s + self._s.max_frame_age_s
        t0 = np.array([t.t_s for t in tracks])
        dt = np.clip(now - t0, lo, hi) if math.isfinite(now) else np.zeros(len(tracks))
        x = np.array([t.kf.x[:, 0] for t in tracks])
        P = np.array([t.kf.P for t in tracks])
        pos = x[:, :3] + x[:, 3:] * dt[:, None]
        # Position block of F P Fᵀ + Q for F = [[I, dt I], [0, I]] and the white-acceleration Q.
        d = dt[:, None, None]
        cov = (P[:, :3, :3] + d * (P[:, :3, 3:] + P[:, 3:, :3]) + d**2 * P[:, 3:, 3:]
               + np.eye(3) * (0.25 * self._accel_var * dt**4)[:, None, None])
        cov = 0.5 * (cov + np.swapaxes(cov, 1, 2))
        vel = x[:, 3:]
        bad = ~(np.all(np.isfinite(pos), axis=1) & np.all(np.isfinite(cov), axis=(1, 2)))
        if np.any(bad):  # cannot happen with finite filters and a clamped horizon; never emit NaN
            pos[bad], cov[bad], dt[bad] = x[bad, :3], P[bad, :3, :3], 0.0
        for arr in (pos, vel, cov):
            arr.flags.writeable = False  # shared with the planner and telemetry, like every message
        out = [
            Track(
                track_id=t.track_id,
                t_s=t.t_s + float(dt[k]),
                position_enu_m=pos[k],
                velocity_enu_m_s=vel[k],
                position_covariance_m2=cov[k],
                identity=t.identity,
                last_update_s=t.last_update_s,
            )
            for k, t in enumerate(tracks)
        ]
        out.sort(key=lambda tr: tr.track_id)
        return tuple(out)

    # ------------------------------------------------------------------ validation

    @staticmethod
    def _row_count(frame) -> int:
        """Detections claimed by a frame, for counting rejections even when its arrays are broken."""
        try:
            return int(np.shape(frame.positions_flu_m)[0])
        except Exception:  # noqa: BLE001 - any malformed frame counts as one rejected item
            return 1

    def _reject_frame(self, reason: str, n: int) -> FrameReport:
        """Refuse a whole frame: count it, leave every track as it was."""
        self._counters["frames_rejected"] += 1
        self._counters[f"rejected_{reason}"] += n
        return FrameReport(accepted=0, rejected={reason: n}, assigned=0, started=0, deleted=0,
                           frame_rejected=reason)

    def _accept_detections(self, z_flu, cov_flu, ids, position, yaw):
        """Validate each detection and move the good ones into the local ENU frame.

        Returns ENU positions (k, 3), floored ENU covariances (k, 3, 3), identities (k,) and the
        rejection counts by reason. A covariance is usable when it is finite, symmetric to rounding,
        positive semi-definite, and no wider than the sensor range (a wider one carries no information
        and would only swamp the sums).
        """
        rejected = {"nonfinite": 0, "covariance": 0, "range": 0}
        n = z_flu.shape[0]
        if n == 0:
            return np.zeros((0, 3)), np.zeros((0, 3, 3)), np.zeros(0, dtype=np.int64), rejected
        finite = np.all(np.isfinite(z_flu), axis=1)
        cov_finite = np.all(np.isfinite(cov_flu), axis=(1, 2))
        good_cov = np.zeros(n, dtype=bool)
        w = np.ones((n, 3))
        v = np.tile(np.eye(3), (n, 1, 1))
        if np.any(cov_finite):
            c = cov_flu[cov_finite]
            ct = np.swapaxes(c, 1, 2)
            scale = np.max(np.abs(c), axis=(1, 2))
            symmetric = np.max(np.abs(c - ct), axis=(1, 2)) <= 1e-6 * scale + 1e-12
            with np.errstate(all="ignore"):
                wc, vc = np.linalg.eigh(0.5 * (c + ct))
            psd = (wc[:, 0] >= -1e-9 * np.maximum(wc[:, -1], 0.0) - 1e-15) & (wc[:, -1] <= self._max_var)
            good_cov[cov_finite] = symmetric & psd & np.all(np.isfinite(wc), axis=1)
            w[cov_finite], v[cov_finite] = wc, vc
        with np.errstate(all="ignore"):
            rng = np.linalg.norm(np.where(finite[:, None], z_flu, 0.0), axis=1)
        in_range = rng <= self._s.max_range_m
        rejected["nonfinite"] = int(np.count_nonzero(~finite))
        rejected["covariance"] = int(np.count_nonzero(finite & ~good_cov))
        rejected["range"] = int(np.count_nonzero(finite & good_cov & ~in_range))
        keep = finite & good_cov & in_range

        c, s_ = math.cos(yaw), math.sin(yaw)
        rot = np.array([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]])
        z_enu = z_flu[keep] @ rot.T + position
        # Floor the spread in every direction (eigenvalues at min_position_std_m²): an over-confident
        # sensor, or a zero covariance, must not make the filter trust one detection absolutely, nor
        # make S singular. Rotating the eigenvectors rotates the covariance: R C Rᵀ = (R V) W (R V)ᵀ.
        rv = rot @ v[keep]
        r_enu = (rv * np.maximum(w[keep], self._min_var)[:, None, :]) @ np.swapaxes(rv, 1, 2)
        r_enu = 0.5 * (r_enu + np.swapaxes(r_enu, 1, 2))
        return z_enu, r_enu, ids[keep], rejected

    # ------------------------------------------------------------------ filter

    def _model(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Constant-velocity transition F and discrete white-noise-acceleration Q for a step of `dt`
        (cached: within a frame every track shares the same step). A negative `dt` predicts backwards;
        Q = G Gᵀ σ² with G = [dt²/2, dt] stays positive semi-definite."""
        cached = self._model_cache.get(dt)
        if cached is not None:
            return cached
        F = np.eye(6)
        F[:3, 3:] = np.eye(3) * dt
        Q = Q_discrete_white_noise(2, dt=dt, var=self._accel_var, block_size=3, order_by_dim=False)
        if len(self._model_cache) > 64:
            self._model_cache.clear()
        self._model_cache[dt] = (F, Q)
        return F, Q

    def _predict(self, track: _TrackState, t_s: float) -> None:
        dt = t_s - track.t_s
        if dt != 0.0:
            F, Q = self._model(dt)
            track.kf.predict(F=F, Q=Q)
        track.t_s = t_s

    def _start_track(self, z: np.ndarray, r: np.ndarray, identity: int, t_s: float) -> _TrackState:
        """A tentative track at the detection, at rest, with the detection's position covariance and
        `initial_speed_std_m_s` on each velocity component (a neighbour's speed is unknown at first
        sight, but bounded by what drones fly)."""
        kf = KalmanFilter(dim_x=6, dim_z=3)
        kf.H = _H.copy()
        kf.x = np.concatenate([z, np.zeros(3)]).reshape(6, 1)
        P = np.zeros((6, 6))
        P[:3, :3] = r
        P[3:, 3:] = np.eye(3) * self._s.initial_speed_std_m_s**2
        kf.P = P
        kf.R = r.copy()
        track = _TrackState(self._next_id, kf, t_s, t_s, identity if identity >= 0 else -1,
                            deque([1]), frames_seen=1)
        track.is_confirmed = self._s.confirm_hits <= 1
        self._next_id += 1
        return track

    # ------------------------------------------------------------------ association

    def _associate(self, z: np.ndarray, r: np.ndarray, ids: np.ndarray):
        """Gate and assign; returns the (track index, detection index) pairs and the gate mask.

        The gate is evaluated exactly only for pairs that pass a cheap necessary test: d² ≥ |ν|²/λmax(S)
        and λmax(S) ≤ tr(HPHᵀ) + tr(R), so |ν|² > gate · (tr P + tr R) cannot pass. With neighbours metres
        apart and gates decimetres wide this leaves about one candidate per track, so the 3×3 solves stay
        O(tracks) while the distance matrix is one vectorised O(tracks × detections) pass.
        """
        n_t, n_d = len(self._tracks), z.shape[0]
        if n_t == 0 or n_d == 0:
            return [], None
        xs = np.array([t.kf.x[:3, 0] for t in self._tracks])
        ps = np.array([t.kf.P[:3, :3] for t in self._tracks])
        ps = 0.5 * (ps + np.swapaxes(ps, 1, 2))
        tids = np.array([t.identity for t in self._tracks])

        nu = z[None, :, :] - xs[:, None, :]  # (T, D, 3)
        dist2 = np.einsum("tdk,tdk->td", nu, nu)
        bound = self._gate_d2 * (np.trace(ps, axis1=1, axis2=2)[:, None] + np.trace(r, axis1=1, axis2=2)[None, :])
        compatible = (tids[:, None] < 0) | (ids[None, :] < 0) | (tids[:, None] == ids[None, :])
        ti, dj = np.nonzero((dist2 <= bound) & compatible)
        allowed = np.zeros((n_t, n_d), dtype=bool)
        if ti.size == 0:
            return [], allowed

        s = ps[ti] + r[dj]
        v = nu[ti, dj]
        with np.errstate(all="ignore"):
            try:
                chol = np.linalg.cholesky(s)
                ok = np.ones(ti.size, dtype=bool)
            except np.linalg.LinAlgError:
                chol, ok = _cholesky_each(s)
            # Whitened innovation: solve L w = ν, d² = |w|², ln det S = 2 Σ ln diag L.
            w = np.linalg.solve(np.where(ok[:, None, None], chol, np.eye(3)), v[:, :, None])[:, :, 0]
            d2 = np.einsum("ki,ki->k", w, w)
            logdet = 2.0 * np.sum(np.log(np.diagonal(chol, axis1=1, axis2=2)), axis=1)
        inside = ok & np.isfinite(d2) & np.isfinite(logdet) & (d2 <= self._gate_d2)
        if not np.any(inside):
            return [], allowed
        ti, dj = ti[inside], dj[inside]
        allowed[ti, dj] = True
        cost = np.full((n_t, n_d), _FORBIDDEN_COST)
        cost[ti, dj] = d2[inside] + logdet[inside]

        # Solve only over the rows and columns that have an allowed pair: a smaller problem, same answer.
        rows, cols = np.unique(ti), np.unique(dj)
        sub = cost[np.ix_(rows, cols)]
        ri, ci = linear_sum_assignment(sub)
        pairs = [(int(rows[a]), int(cols[b])) for a, b in zip(ri, ci) if allowed[rows[a], cols[b]]]
        return pairs, allowed

    def _same_target(self, z_a, r_a, id_a, z_b, r_b, id_b) -> bool:
        """Whether two detections of one frame fall in each other's gate (S = R_a + R_b) with compatible
        identities, i.e. are better explained as one drone reported twice."""
        if id_a >= 0 and id_b >= 0 and id_a != id_b:
            return False
        nu = z_b - z_a
        try:
            d2 = float(nu @ np.linalg.solve(r_a + r_b, nu))
        except np.linalg.LinAlgError:
            return False
        return d2 <= self._gate_d2

    # ------------------------------------------------------------------ track management

    def _delete_timed_out(self, t_s: float) -> int:
        before = len(self._tracks)
        self._tracks = [t for t in self._tracks if not t_s - t.last_update_s > self._s.delete_after_s]
        return before - len(self._tracks)

    def _resolve_identity_duplicates(self, updated: set[int]) -> int:
        """Identities are unique: when a confirmed track with identity k was updated in this frame, any
        other track labelled k that was *not* updated is a stale copy (the target was re-acquired after a
        jump the gate could not follow) and is deleted at once rather than coasting as a ghost. Tracks
        labelled k that were all updated in the same frame are kept: the data then really shows two."""
        fresh_confirmed = {t.identity for t in self._tracks
                           if t.identity >= 0 and t.is_confirmed and id(t) in updated}
        if not fresh_confirmed:
            return 0
        before = len(self._tracks)
        self._tracks = [t for t in self._tracks if t.identity not in fresh_confirmed or id(t) in updated]
        return before - len(self._tracks)

    def _drop_nonfinite(self) -> int:
        """Last line of defence against NaN: a filter whose state stopped being finite is deleted."""
        before = len(self._tracks)
        # A sum is non-finite when any term is (or when it overflows, which is just as broken).
        self._tracks = [t for t in self._tracks if math.isfinite(t.kf.x.sum() + t.kf.P.sum())]
        return before - len(self._tracks)


# ---------------------------------------------------------------------- helpers


def _as_float(value) -> float:
    try:
        return float(value)
    except (TypeError, ValueError, OverflowError):
        return math.nan


def _as_pose(position, yaw):
    """The observer pose as a finite (3,) array and a float, or (None, None) when unusable."""
    try:
        p = np.asarray(position, dtype=float).reshape(3)
        y = float(yaw)
    except (TypeError, ValueError, OverflowError):
        return None, None
    if not (np.all(np.isfinite(p)) and math.isfinite(y)) or np.max(np.abs(p)) > MAX_ABS_POSITION_M:
        return None, None
    return p, y


def _as_arrays(frame):
    """The frame's arrays with the shapes DetectionFrame promises, or None. DetectionFrame already
    checks them; this guards against frames built by other means (duck-typed or mutated)."""
    try:
        z = np.asarray(frame.positions_flu_m, dtype=float)
        c = np.asarray(frame.covariances_m2, dtype=float)
        ids = np.asarray(frame.identities)
        if z.ndim != 2 or z.shape[1] != 3 or c.shape != (z.shape[0], 3, 3) or ids.shape != (z.shape[0],):
            return None
        ids = ids.astype(np.int64)
    except (TypeError, ValueError, OverflowError, AttributeError):
        return None
    return z, c, ids


def _cholesky_each(s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-matrix Cholesky for the rare batch in which one S is not positive definite."""
    chol = np.tile(np.eye(3), (s.shape[0], 1, 1))
    ok = np.zeros(s.shape[0], dtype=bool)
    for k in range(s.shape[0]):
        try:
            chol[k] = np.linalg.cholesky(s[k])
            ok[k] = True
        except np.linalg.LinAlgError:
            pass
    return chol, ok
