"""Simulated onboard sensors, computed for the whole swarm at once: relative detections of other drones
(UVDAR-like) and planar LiDAR scans. Pure functions of the true world state, with every random draw taken
from an injected Generator in a fixed order, so a run is reproducible from its seed.

Geometry is horizontal (trunks are infinitely tall, drones fly level): occlusion and ray casting are
circle tests in the world's x–y plane. Only trunks occlude detections: drone bodies are small next to
the spread of the markers a UVDAR-like sensor sees. Outputs are in each observer's body frame (FLU), as real sensors
report them; no ground truth beyond what a sensor would measure reaches the pipeline.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
from scipy.spatial import cKDTree

from pacnav_onboard.messages import DetectionFrame, Scan

from .scenario import DetectionSpec, LidarSpec
from .world import Forest

FALSE_ALARM_HEIGHT_STD_M = 0.3  # false detections scatter around the observer's height


def wrap_angle(angle_rad):
    return (np.asarray(angle_rad) + np.pi) % (2 * np.pi) - np.pi


def world_to_body(vectors_world: np.ndarray, yaw_rad: np.ndarray) -> np.ndarray:
    """Rotate rows of world ENU vectors into the body FLU frame of a level vehicle with the given yaw."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    x, y = vectors_world[..., 0], vectors_world[..., 1]
    return np.stack([c * x + s * y, -s * x + c * y, vectors_world[..., 2]], axis=-1)


def _flatten(lists: list[list[int]]) -> tuple[np.ndarray, np.ndarray]:
    """Ragged neighbour lists as (row, item) index arrays, without a Python loop over rows."""
    counts = np.fromiter(map(len, lists), dtype=np.intp, count=len(lists))
    items = np.fromiter(itertools.chain.from_iterable(lists), dtype=np.intp, count=int(counts.sum()))
    return np.repeat(np.arange(len(lists)), counts), items


def segment_blocked(forest: Forest, a_m: np.ndarray, b_m: np.ndarray) -> np.ndarray:
    """For each segment a[k]→b[k] (horizontal), whether any trunk intersects it."""
    a, b = np.asarray(a_m, dtype=float)[:, :2], np.asarray(b_m, dtype=float)[:, :2]
    blocked = np.zeros(len(a), dtype=bool)
    if len(forest) == 0 or len(a) == 0:
        return blocked
    half = 0.5 * np.linalg.norm(b - a, axis=1)
    seg, tree = _flatten(forest.trees_within(0.5 * (a + b), half))
    if len(seg) == 0:
        return blocked
    ab = b[seg] - a[seg]
    ac = forest.centers_m[tree] - a[seg]
    u = np.clip(np.einsum("ij,ij->i", ac, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-12), 0.0, 1.0)
    gap = np.linalg.norm(ac - u[:, None] * ab, axis=1)
    np.logical_or.at(blocked, seg[gap < forest.radii_m[tree]], True)
    return blocked


def visible_pairs(forest: Forest, positions_world_m: np.ndarray, yaws_rad: np.ndarray,
                  spec: DetectionSpec) -> np.ndarray:
    """Directed (observer, target) pairs in range, inside the observer's field of view and, with
    occlusion on, with a clear line of sight; sorted by observer then target."""
    positions = np.asarray(positions_world_m, dtype=float)
    if len(positions) < 2:
        return np.empty((0, 2), dtype=np.intp)
    pairs = cKDTree(positions).query_pairs(spec.range_m, output_type="ndarray")
    if len(pairs) and spec.occlusion:
        pairs = pairs[~segment_blocked(forest, positions[pairs[:, 0]], positions[pairs[:, 1]])]
    directed = np.vstack([pairs, pairs[:, ::-1]]).reshape(-1, 2)
    if spec.fov_deg < 360.0 and len(directed):
        rel = positions[directed[:, 1]] - positions[directed[:, 0]]
        bearing = wrap_angle(np.arctan2(rel[:, 1], rel[:, 0]) - yaws_rad[directed[:, 0]])
        directed = directed[np.abs(bearing) <= np.radians(spec.fov_deg) / 2]
    return directed[np.lexsort((directed[:, 1], directed[:, 0]))]


def detect(forest: Forest, positions_world_m: np.ndarray, yaws_rad: np.ndarray, spec: DetectionSpec,
           t_s: float, rng: np.random.Generator) -> list[DetectionFrame]:
    """One detection frame per drone: visible neighbours detected with probability `detection_prob`,
    their relative position in the observer's body frame with isotropic Gaussian noise, plus Poisson
    false alarms uniform over the observed sector. Identities are the drone index when `spec.ids`;
    a false alarm then carries a random wrong identity (a mis-decoded blink code)."""
    positions = np.asarray(positions_world_m, dtype=float)
    yaws = np.asarray(yaws_rad, dtype=float)
    n = len(positions)
    pairs = visible_pairs(forest, positions, yaws, spec)
    pairs = pairs[rng.random(len(pairs)) < spec.detection_prob]
    rel_body = world_to_body(positions[pairs[:, 1]] - positions[pairs[:, 0]], yaws[pairs[:, 0]])
    rel_body = rel_body + rng.normal(0.0, spec.position_noise_m, rel_body.shape)

    alarms = rng.poisson(spec.false_alarms_per_scan, n)
    owner = np.repeat(np.arange(n), alarms)
    half_fov = np.radians(spec.fov_deg) / 2
    bearing = rng.uniform(-half_fov, half_fov, len(owner))
    distance = spec.range_m * np.sqrt(rng.random(len(owner)))     # uniform over the sector's area
    alarm_body = np.column_stack([distance * np.cos(bearing), distance * np.sin(bearing),
                                  rng.normal(0.0, FALSE_ALARM_HEIGHT_STD_M, len(owner))])
    alarm_ids = (owner + rng.integers(1, max(n, 2), len(owner))) % max(n, 1)

    observer = np.concatenate([pairs[:, 0], owner])
    body = np.vstack([rel_body, alarm_body])
    ids = np.concatenate([pairs[:, 1], alarm_ids]) if spec.ids else np.full(len(observer), -1)
    # Shuffled within each frame: with anonymous detections the order must not give identities away.
    order = np.lexsort((rng.random(len(observer)), observer))
    body, ids = body[order], ids[order]
    bounds = np.searchsorted(observer[order], np.arange(n + 1))
    covariance = np.broadcast_to(np.eye(3) * spec.position_noise_m**2, (int(np.diff(bounds).max(initial=0)), 3, 3))
    return [DetectionFrame(t_s, body[lo:hi], covariance[:hi - lo], ids[lo:hi])
            for lo, hi in zip(bounds[:-1].tolist(), bounds[1:].tolist())]


def beam_angles_rad(beams: int) -> np.ndarray:
    """Body-frame beam directions, evenly spread over 360° starting straight ahead."""
    return wrap_angle(np.arange(beams) * (2 * np.pi / beams))


def cast_rays(origins_m: np.ndarray, yaws_rad: np.ndarray, beams: int, centers_m: np.ndarray,
              radii_m: np.ndarray, owner: np.ndarray) -> np.ndarray:
    """Ranges (N, beams) from each origin along its body-frame beams to the nearest of the circles
    (P, 2)/(P,), circle k seen only by origin `owner[k]`; inf for no return, 0 from inside a circle.

    Only the few beams inside the angle a circle subtends, ±asin(r/D) about its bearing, are intersected:
    along = f·d, t = along − √(r² − (|f|² − along²)) with f the vector to the centre and d the beam."""
    n = len(origins_m)
    ranges = np.full(n * beams, np.inf)
    if len(owner) == 0:
        return ranges.reshape(n, beams)
    step = 2 * np.pi / beams
    f = centers_m - origins_m[owner]
    dist2 = np.einsum("pj,pj->p", f, f)
    inside = dist2 <= radii_m**2
    half = np.where(inside, np.pi, np.arcsin(np.minimum(radii_m / np.sqrt(np.maximum(dist2, 1e-18)), 1.0)))
    bearing = np.arctan2(f[:, 1], f[:, 0]) - yaws_rad[owner]
    lo = np.ceil((bearing - half) / step).astype(np.intp)
    count = np.maximum(np.floor((bearing + half) / step).astype(np.intp) - lo + 1, 0)
    count = np.where(inside, beams, np.minimum(count, beams))
    circle = np.repeat(np.arange(len(owner)), count)
    beam = (lo[circle] + np.arange(len(circle)) - np.repeat(np.cumsum(count) - count, count)) % beams
    angle = yaws_rad[owner[circle]] + beam * step
    along = f[circle, 0] * np.cos(angle) + f[circle, 1] * np.sin(angle)
    chord2 = radii_m[circle] ** 2 - (dist2[circle] - along**2)
    t = np.where(inside[circle], 0.0, along - np.sqrt(np.maximum(chord2, 0.0)))
    t = np.where((chord2 >= 0) & (t >= 0), t, np.inf)   # edge beams can graze past; circles behind miss
    np.minimum.at(ranges, owner[circle] * beams + beam, t)
    return ranges.reshape(n, beams)


def scan(forest: Forest, positions_world_m: np.ndarray, yaws_rad: np.ndarray, body_radius_m: float,
         spec: LidarSpec, t_s: float, rng: np.random.Generator) -> list[Scan]:
    """One 360° scan per drone, ray cast against the trunks and the other drones' bodies (circles of
    `body_radius_m`) within range; returns get Gaussian range noise, beams without a return are inf."""
    positions = np.asarray(positions_world_m, dtype=float)[:, :2]
    yaws = np.asarray(yaws_rad, dtype=float)
    n = len(positions)
    tree_owner, trees = _flatten(forest.trees_within(positions, spec.range_m))
    drones = cKDTree(positions).query_pairs(spec.range_m + body_radius_m, output_type="ndarray")
    drones = np.vstack([drones, drones[:, ::-1]]).reshape(-1, 2)
    owner = np.concatenate([tree_owner, drones[:, 0]])
    centers = np.vstack([forest.centers_m[trees].reshape(-1, 2), positions[drones[:, 1]]])
    radii = np.concatenate([forest.radii_m[trees], np.full(len(drones), body_radius_m)])
    ranges = cast_rays(positions, yaws, spec.beams, centers, radii, owner)
    returns = np.isfinite(ranges)
    ranges[returns] = np.maximum(ranges[returns] + rng.normal(0.0, spec.noise_m, int(returns.sum())), 0.0)
    ranges[ranges > spec.range_m] = np.inf
    angles = beam_angles_rad(spec.beams)
    return [Scan(t_s, angles, ranges[i], spec.range_m) for i in range(n)]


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
