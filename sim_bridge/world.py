"""The simulated world: a seeded forest of vertical trunks (circles in the horizontal plane), the swarm's
start positions and which drones are informed. Pure: every random draw comes from an injected Generator.

All positions are in the world frame (ENU, metres, horizontal plane only: trunks are infinitely tall).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from .scenario import Scenario, SwarmSpec, WorldSpec

START_JITTER_FRACTION = 0.15   # of spacing_m, per axis (SwarmSpec validates bodies cannot start overlapping)
START_POINT_CLEARANCE_M = 1.0  # trunks are also kept this far from every start point, so large swarms start free


def uav_name(instance: int) -> str:
    """Drone `instance`'s (0-based) name in reports, plots and the SITL's key expressions: uav1, uav2, ..."""
    return f"uav{instance + 1}"


def uav_index(name: str) -> int:
    """The instance `uav_name` gave `name`."""
    return int(name.removeprefix("uav")) - 1


@dataclass(frozen=True, eq=False)
class Forest:
    """Trunks as circles, with a KD-tree over their centres for range-limited queries."""

    size_m: np.ndarray          # (2,)
    centers_m: np.ndarray       # (n, 2)
    radii_m: np.ndarray         # (n,)
    kdtree: cKDTree

    @classmethod
    def from_trees(cls, size_m, centers_m, radii_m) -> Forest:
        centers = np.asarray(centers_m, dtype=float).reshape(-1, 2)
        radii = np.asarray(radii_m, dtype=float).reshape(-1)
        if radii.shape[0] != centers.shape[0]:
            raise ValueError(f"{centers.shape[0]} tree centres but {radii.shape[0]} radii")
        return cls(np.asarray(size_m, dtype=float), centers, radii, cKDTree(centers))

    def __len__(self) -> int:
        return self.radii_m.shape[0]

    @property
    def max_radius_m(self) -> float:
        return float(self.radii_m.max()) if len(self) else 0.0

    def clearance_m(self, points_m) -> np.ndarray:
        """Distance from each point to the nearest trunk surface (negative inside a trunk; inf without trees).

        Nearest centre is not nearest surface when radii differ, so take the k nearest centres and widen the
        search (any trunk closer than c has its centre within c + r_max) for the rare points where a
        farther, thicker trunk could still be closer."""
        points = np.asarray(points_m, dtype=float).reshape(-1, 2)
        if len(self) == 0:
            return np.full(points.shape[0], np.inf)
        k = min(8, len(self))
        dist, idx = self.kdtree.query(points, k=k)
        dist, idx = dist.reshape(len(points), k), idx.reshape(len(points), k)
        clearance = (dist - self.radii_m[idx]).min(axis=1)
        unsure = np.flatnonzero(clearance > dist[:, -1] - self.max_radius_m) if k < len(self) else []
        for row in unsure:
            near = self.kdtree.query_ball_point(points[row], clearance[row] + self.max_radius_m)
            clearance[row] = np.min(np.hypot(*(self.centers_m[near] - points[row]).T) - self.radii_m[near])
        return clearance


@dataclass(frozen=True, eq=False)
class World:
    """Everything drawn for one run."""

    forest: Forest
    start_positions_m: np.ndarray   # (N, 2) world frame
    informed: np.ndarray            # (N,) bool
    goal_m: np.ndarray              # (2,) world frame
    start_yaw_rad: float            # every drone starts facing the goal


def start_lattice(spec: SwarmSpec, center_m, rng: np.random.Generator) -> np.ndarray:
    """`count` points on a square lattice of `spacing_m` centred on `center_m`, each jittered uniformly by
    up to ±15 % of the spacing per axis."""
    n = spec.count
    columns = math.ceil(math.sqrt(n))
    rows = math.ceil(n / columns)
    ix, iy = np.arange(n) % columns, np.arange(n) // columns
    offsets = np.column_stack([ix - (columns - 1) / 2, iy - (rows - 1) / 2]) * spec.spacing_m
    jitter = rng.uniform(-START_JITTER_FRACTION, START_JITTER_FRACTION, (n, 2)) * spec.spacing_m
    return np.asarray(center_m, dtype=float) + offsets + jitter


def poisson_forest(spec: WorldSpec, keep_clear_m: np.ndarray, keep_clear_radius_m: np.ndarray,
                   rng: np.random.Generator) -> Forest:
    """Homogeneous Poisson trunks over the arena with uniform radii; trunks whose surface would come
    within `keep_clear_radius_m[k]` of `keep_clear_m[k]` are removed (the clearings)."""
    size = np.asarray(spec.size_m, dtype=float)
    count = rng.poisson(spec.tree_density_per_100m2 * size[0] * size[1] / 100.0)
    centers = rng.uniform(0.0, 1.0, (count, 2)) * size
    radii = rng.uniform(*spec.tree_radius_m, count)
    if count and len(keep_clear_m):
        gap = np.linalg.norm(centers[:, None, :] - keep_clear_m[None, :, :], axis=2) - radii[:, None]
        keep = np.all(gap >= keep_clear_radius_m[None, :], axis=1)
        centers, radii = centers[keep], radii[keep]
    return Forest.from_trees(size, centers, radii)


def make_world(scenario: Scenario, rng: np.random.Generator) -> World:
    """Draw the start lattice, the forest (clear at the start, the goal and every start point) and the
    informed drones, in that order, from `rng`."""
    spec = scenario.world
    starts = start_lattice(scenario.swarm, spec.start_center_m, rng)
    goal = np.asarray(spec.goal_m, dtype=float)
    anchors = np.vstack([np.asarray(spec.start_center_m, dtype=float), goal, starts])
    radii = np.concatenate([[spec.clearing_radius_m] * 2, np.full(len(starts), START_POINT_CLEARANCE_M)])
    forest = poisson_forest(spec, anchors, radii, rng)
    informed = np.zeros(scenario.swarm.count, dtype=bool)
    informed[rng.choice(scenario.swarm.count, scenario.swarm.informed, replace=False)] = True
    heading = goal - np.asarray(spec.start_center_m, dtype=float)
    return World(forest, starts, informed, goal, float(math.atan2(heading[1], heading[0])))
