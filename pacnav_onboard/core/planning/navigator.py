"""The navigator port: how a drone picks where to go, given what it perceives.

PACNav (`pacnav.PacnavNavigator`) is one navigator; the simulator's baselines (nearest, boids, couzin)
are others. All of them sit behind the same sensors, tracker and collision avoidance in the pipeline, so
a comparison between them measures only the choice of target and navigation vector.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Mapping, Protocol

import numpy as np

from pacnav_onboard.core.messages import TrackSet
from pacnav_onboard.core.planning.navigation import horizontal_distances
from pacnav_onboard.core.planning.path_history import PathHistories
from pacnav_onboard.config.settings import PlannerSettings


@dataclass(frozen=True, eq=False)
class NavigationContext:
    """Everything a navigator may use at one tick, in the drone's local ENU frame (horizontal plane)."""

    t_s: float
    position_enu_m: np.ndarray          # p_i, (2,)
    velocity_enu_m_s: np.ndarray        # (2,)
    previous_command_enu_m_s: np.ndarray  # u_i[k-1], (2,)
    tracks: TrackSet                    # N_i: confirmed neighbour tracks, predicted to t_s
    histories: PathHistories            # H_ij for every track in `tracks`
    goal_enu_m: np.ndarray | None       # g, (2,), only on informed drones
    settings: PlannerSettings

    @property
    def neighbours_enu_m(self) -> np.ndarray:
        """p̌_ij of every track, horizontal, (n, 2) (a read-only view)."""
        return self.tracks.position_enu_m[:, :2]

    @property
    def neighbour_distances_m(self) -> np.ndarray:
        """‖p̌_ij − p_i‖ of every track, horizontal, (n,), computed on first use. (Kept in the instance's
        dictionary, not a field: a memo of the frozen fields. `functools.cached_property` takes a lock at
        each instance's first read in Python 3.11, and every drone's every tick makes a new context.)"""
        distances = self.__dict__.get("_neighbour_distances_m")
        if distances is None:
            distances = self.__dict__["_neighbour_distances_m"] = horizontal_distances(
                self.tracks.position_enu_m, self.position_enu_m)
        return distances


#: The candidate scores of a decision that weighed no candidates (read-only, shared).
NO_CANDIDATES: Mapping[int, float] = MappingProxyType({})


@dataclass(frozen=True, eq=False)
class NavigationDecision:
    """A navigator's output: the navigation vector n and what it was aimed at."""

    navigation_enu_m_s: np.ndarray            # n, (2,)
    target_id: int | None = None              # followed track id; None when heading for the goal or holding
    target_enu_m: np.ndarray | None = None    # d_i[k], (2,)
    candidate_scores: Mapping[int, float] = field(default_factory=dict)
    mode: str | None = None                   # behaviour this tick (pipeline.Diagnostics.mode); None = derived


class Navigator(Protocol):
    """Stateful per drone (it may remember its previous target); pure apart from that state."""

    name: str
    # whether n aims at a place (a look-ahead point, the goal), so that the pipeline's detour
    # (`detour.py`) may turn it round a trunk; a steering sum (boids, couzin) is no aim and is left alone
    detours: bool

    def decide(self, context: NavigationContext) -> NavigationDecision: ...
