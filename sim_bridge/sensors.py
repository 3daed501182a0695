"""Simulated onboard sensors, computed for the whole swarm at once: relative detections of other drones
(UVDAR-like) and planar LiDAR scans. Pure functions of the true world state, with every random draw taken
from an injected Generator in a fixed order, so a run is reproducible from its seed.

Geometry is horizontal (trunks are infinitely tall, drones fly level): occlusion and ray casting are
circle tests in the world's x–y plane. Only trunks occlude detections: drone bodies are small next to
the spread of the markers a UVDAR-like sensor sees. Outputs are in each observer's body frame (FLU), as real sensors
report them; no ground truth beyond what a sensor would measure reaches the pipeline.
"""

from __future__ import annotations

import math

import numpy as np

from pacnav_onboard.core.angles import wrap_angle
from pacnav_onboard.core.compiled import kernel
from pacnav_onboard.core.messages import DetectionFrame, Scan

from .scenario import DetectionSpec, LidarSpec
from .world import Forest

FALSE_ALARM_HEIGHT_STD_M = 0.3  # false detections scatter around the observer's height
REACH_MARGIN_M = 1e-6           # widens a line of sight's reach past floating-point rounding


def visible_pairs(forest: Forest, positions_world_m: np.ndarray, yaws_rad: np.ndarray,
                  spec: DetectionSpec) -> np.ndarray:
    """Directed (observer, target) pairs in range, inside the observer's field of view and, with
    occlusion on, with a clear line of sight; sorted by observer then target."""
    positions = np.ascontiguousarray(positions_world_m, dtype=float).reshape(-1, 3)
    visible = _mutual_visibility(positions, forest.centers_m, forest.radii_m, float(spec.range_m),
                                 bool(spec.occlusion))
    directed = np.argwhere(visible)          # row-major: sorted by observer, then target
    if spec.fov_deg < 360.0 and len(directed):
        rel = positions[directed[:, 1]] - positions[directed[:, 0]]
        bearing = wrap_angle.py_func(np.arctan2(rel[:, 1], rel[:, 0]) - yaws_rad[directed[:, 0]])
        directed = directed[np.abs(bearing) <= np.radians(spec.fov_deg) / 2]
    return directed


@kernel
def _mutual_visibility(positions, centers, radii, range_m, occlusion):
    """(n, n) symmetric mask of the drone pairs within `range_m` (3-D) whose horizontal line of sight
    no trunk crosses (when `occlusion`). A trunk can cross a line of sight from observer i only if its
    centre lies within `range_m` + its radius of i (the sight line is at most `range_m` long), so each
    observer first keeps the trunks within that reach (`_trunks_within`) and tests its pairs against
    those alone: the answer of testing every trunk at a fraction of the cost, since a sight line's reach
    holds a few dozen of a forest's hundreds of trunks."""
    n = positions.shape[0]
    visible = np.zeros((n, n), dtype=np.bool_)
    reach_m = range_m + (radii.max() if radii.shape[0] else 0.0) + REACH_MARGIN_M
    near = np.empty(centers.shape[0], dtype=np.int64)
    for i in range(n):
        count = _trunks_within(near, positions[i, 0], positions[i, 1], reach_m, centers) if occlusion else 0
        for j in range(i + 1, n):
            d_x = positions[j, 0] - positions[i, 0]
            d_y = positions[j, 1] - positions[i, 1]
            d_z = positions[j, 2] - positions[i, 2]
            if d_x * d_x + d_y * d_y + d_z * d_z > range_m * range_m:
                continue
            if occlusion and _segment_blocked(positions[i, 0], positions[i, 1], d_x, d_y, centers, radii,
                                              near[:count]):
                continue
            visible[i, j] = visible[j, i] = True
    return visible


@kernel
def _trunks_within(near, a_x, a_y, reach_m, centers):
    """Write into `near` the indices, ascending, of the trunks whose centre is within `reach_m` of
    (a_x, a_y); returns how many."""
    count = 0
    for k in range(centers.shape[0]):
        ac_x, ac_y = centers[k, 0] - a_x, centers[k, 1] - a_y
        if ac_x * ac_x + ac_y * ac_y <= reach_m * reach_m:
            near[count] = k
            count += 1
    return count


@kernel
def _segment_blocked(a_x, a_y, ab_x, ab_y, centers, radii, trunks):
    """Whether one of the trunks of index `trunks` crosses the segment from (a_x, a_y) along (ab_x, ab_y):
    the closest point of the segment to its centre lies inside that trunk."""
    length2 = max(ab_x * ab_x + ab_y * ab_y, 1e-12)
    for k in trunks:
        ac_x, ac_y = centers[k, 0] - a_x, centers[k, 1] - a_y
        u = min(max((ac_x * ab_x + ac_y * ab_y) / length2, 0.0), 1.0)
        gap_x, gap_y = ac_x - u * ab_x, ac_y - u * ab_y
        if gap_x * gap_x + gap_y * gap_y < radii[k] * radii[k]:
            return True
    return False


def detect(forest: Forest, positions_world_m: np.ndarray, yaws_rad: np.ndarray, spec: DetectionSpec,
           t_s: float, rng: np.random.Generator) -> list[DetectionFrame]:
    """One detection frame per drone: visible neighbours detected with probability `detection_prob`,
    their relative position in the observer's body frame with isotropic Gaussian noise, plus Poisson
    false alarms uniform over the observed sector. Identities are the drone index when `spec.ids`;
    a false alarm then carries a random wrong identity (a mis-decoded blink code)."""
    positions = np.ascontiguousarray(positions_world_m, dtype=float)
    yaws = np.ascontiguousarray(yaws_rad, dtype=float)
    n = len(positions)
    pairs = visible_pairs(forest, positions, yaws, spec)
    pairs = pairs[rng.random(len(pairs)) < spec.detection_prob]
    noise = rng.normal(0.0, spec.position_noise_m, (len(pairs), 3))

    alarms = rng.poisson(spec.false_alarms_per_scan, n)
    owner = np.repeat(np.arange(n), alarms)
    half_fov = np.radians(spec.fov_deg) / 2
    bearing = rng.uniform(-half_fov, half_fov, len(owner))
    distance = spec.range_m * np.sqrt(rng.random(len(owner)))     # uniform over the sector's area
    height = rng.normal(0.0, FALSE_ALARM_HEIGHT_STD_M, len(owner))
    wrong_id = (owner + rng.integers(1, max(n, 2), len(owner))) % max(n, 1)
    # Shuffled within each frame: with anonymous detections the order must not give identities away.
    shuffle = rng.random(len(pairs) + len(owner))

    body, ids, bounds = _frame_rows(positions, np.cos(yaws), np.sin(yaws), pairs, noise, owner,
                                    distance * np.cos(bearing), distance * np.sin(bearing), height, wrong_id, shuffle)
    if not spec.ids:
        ids[:] = -1
    # Every frame's rows are views of these fresh arrays, handed over without a copy each.
    covariance = np.tile(np.eye(3) * spec.position_noise_m**2, (int(np.diff(bounds).max(initial=0)), 1, 1))
    return [DetectionFrame._of_fresh_arrays(t_s, body[lo:hi], covariance[:hi - lo], ids[lo:hi])
            for lo, hi in zip(bounds[:-1].tolist(), bounds[1:].tolist())]


@kernel
def _frame_rows(positions, cos_yaw, sin_yaw, pairs, noise, alarm_owner, alarm_x, alarm_y, alarm_z, alarm_id,
                shuffle):
    """Every drone's detections as rows of one array, grouped by observer and shuffled within each group
    (by `shuffle`), with the group bounds: the true neighbours, relative position rotated into the
    observer's body FLU frame plus noise, then the false alarms. Compiled: a frame per drone at 10 Hz
    was dozens of NumPy calls on a few rows."""
    n, detected = positions.shape[0], pairs.shape[0]
    total = detected + alarm_owner.shape[0]
    observer = np.empty(total, dtype=np.int64)
    rows = np.empty((total, 3))
    identity = np.empty(total, dtype=np.int64)
    for r in range(detected):
        i, j = pairs[r, 0], pairs[r, 1]
        d_x, d_y = positions[j, 0] - positions[i, 0], positions[j, 1] - positions[i, 1]
        rows[r, 0] = cos_yaw[i] * d_x + sin_yaw[i] * d_y + noise[r, 0]
        rows[r, 1] = -sin_yaw[i] * d_x + cos_yaw[i] * d_y + noise[r, 1]
        rows[r, 2] = positions[j, 2] - positions[i, 2] + noise[r, 2]
        observer[r], identity[r] = i, j
    for q in range(alarm_owner.shape[0]):
        r = detected + q
        rows[r, 0], rows[r, 1], rows[r, 2] = alarm_x[q], alarm_y[q], alarm_z[q]
        observer[r], identity[r] = alarm_owner[q], alarm_id[q]
    # by observer, then by the shuffle key: a stable counting sort of the rows in shuffle order
    bounds = np.zeros(n + 1, dtype=np.int64)
    for r in range(total):
        bounds[observer[r] + 1] += 1
    bounds = np.cumsum(bounds)
    filled = bounds[:-1].copy()
    order = np.empty(total, dtype=np.int64)
    for r in np.argsort(shuffle, kind="mergesort"):
        order[filled[observer[r]]] = r
        filled[observer[r]] += 1
    return rows[order], identity[order], bounds


def beam_angles_rad(beams: int) -> np.ndarray:
    """Body-frame beam directions, evenly spread over 360° starting straight ahead."""
    return wrap_angle.py_func(np.arange(beams) * (2 * np.pi / beams))


def cast_rays(origins_m: np.ndarray, yaws_rad: np.ndarray, beams: int, centers_m: np.ndarray,
              radii_m: np.ndarray, body_radius_m: float) -> np.ndarray:
    """Ranges (N, beams) from each origin along its body-frame beams to the nearest trunk (circles
    `centers_m`/`radii_m`) or other drone (a circle of `body_radius_m` about each other origin); inf for
    no return, 0 from inside a circle."""
    origins = np.ascontiguousarray(origins_m, dtype=float)[:, :2].copy()
    return _cast_rays(origins, np.ascontiguousarray(yaws_rad, dtype=float), int(beams),
                      np.ascontiguousarray(centers_m, dtype=float).reshape(-1, 2),
                      np.ascontiguousarray(radii_m, dtype=float).reshape(-1), float(body_radius_m))


@kernel
def _cast_rays(origins, yaws, beams, centers, radii, body_radius_m):
    ranges = np.full((origins.shape[0], beams), np.inf)
    for i in range(origins.shape[0]):
        for k in range(centers.shape[0]):
            _cast_circle(ranges[i], origins[i, 0], origins[i, 1], yaws[i], centers[k, 0], centers[k, 1], radii[k])
        for j in range(origins.shape[0]):
            if j != i:
                _cast_circle(ranges[i], origins[i, 0], origins[i, 1], yaws[i], origins[j, 0], origins[j, 1],
                             body_radius_m)
    return ranges


@kernel
def _cast_circle(ranges, o_x, o_y, yaw, c_x, c_y, radius):
    """Lower `ranges` (one scan) where its beams hit the circle. Only the beams inside the angle the
    circle subtends, ±asin(r/D) about its bearing, are intersected: along = f·d, t = along −
    √(r² − (|f|² − along²)) with f the vector to the centre and d the beam."""
    beams = ranges.shape[0]
    step = 2.0 * math.pi / beams
    f_x, f_y = c_x - o_x, c_y - o_y
    distance2 = f_x * f_x + f_y * f_y
    if distance2 <= radius * radius:          # inside the circle: every beam returns 0
        for b in range(beams):
            ranges[b] = 0.0
        return
    half = math.asin(min(radius / math.sqrt(distance2), 1.0))
    bearing = math.atan2(f_y, f_x) - yaw
    first = int(math.ceil((bearing - half) / step))
    count = min(max(int(math.floor((bearing + half) / step)) - first + 1, 0), beams)
    for b in range(first, first + count):
        beam = b % beams
        angle = yaw + beam * step
        along = f_x * math.cos(angle) + f_y * math.sin(angle)
        chord2 = radius * radius - (distance2 - along * along)
        if chord2 < 0.0:                      # edge beams can graze past
            continue
        t = along - math.sqrt(chord2)
        if t >= 0.0 and t < ranges[beam]:
            ranges[beam] = t


def scan(forest: Forest, positions_world_m: np.ndarray, yaws_rad: np.ndarray, body_radius_m: float,
         spec: LidarSpec, t_s: float, rng: np.random.Generator) -> list[Scan]:
    """One 360° scan per drone, ray cast against the trunks and the other drones' bodies (circles of
    `body_radius_m`); returns get Gaussian range noise, beams without a return or beyond range are inf."""
    positions = np.asarray(positions_world_m, dtype=float)
    ranges = cast_rays(positions, yaws_rad, spec.beams, forest.centers_m, forest.radii_m, body_radius_m)
    returns = np.isfinite(ranges)
    ranges[returns] = np.maximum(ranges[returns] + rng.normal(0.0, spec.noise_m, int(returns.sum())), 0.0)
    ranges[ranges > spec.range_m] = np.inf
    angles = beam_angles_rad(spec.beams)   # one array for every drone's scan, handed over with its row
    return [Scan._of_fresh_arrays(t_s, angles, row, spec.range_m) for row in ranges]


class SensorClock:
    """Fires at `rate_hz` on the world clock (first at t = 0), without accumulating rounding drift; a
    late tick fires once, never in a burst."""

    def __init__(self, rate_hz: float) -> None:
        self.period_s = 1.0 / rate_hz
        self.count = 0

    def due(self, t_s: float) -> bool:
        if t_s + 1e-9 >= self.count * self.period_s:
            self.count = math.floor((t_s + 1e-9) / self.period_s) + 1
            return True
        return False
