"""The registry of navigators: every name `planner.navigator` (and the simulator's `--controller`) may
give, the factory that builds that navigator from a drone's onboard config, and the config sections that
hold its own parameters. Every list of navigator names in the project is read from here.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from pacnav_onboard.config.settings import OnboardConfig
from pacnav_onboard.core.planning.baselines import BoidsNavigator, CouzinNavigator, NearestNavigator
from pacnav_onboard.core.planning.navigator import Navigator
from pacnav_onboard.core.planning.pacnav import PacnavNavigator


@dataclass(frozen=True)
class NavigatorEntry:
    """How to build one navigator, and which onboard config sections are its own parameters (what a
    parameter search for it may vary: `pacnav-sim tune`)."""

    factory: Callable[[OnboardConfig], Navigator]
    sections: tuple[str, ...]


NAVIGATORS: dict[str, NavigatorEntry] = {
    "pacnav": NavigatorEntry(lambda config: PacnavNavigator(config.planner), ("planner", "tracker")),
    "nearest": NavigatorEntry(lambda config: NearestNavigator(), ()),
    "boids": NavigatorEntry(lambda config: BoidsNavigator(config.boids), ("boids",)),
    "couzin": NavigatorEntry(lambda config: CouzinNavigator(config.couzin), ("couzin",)),
}


def make_navigator(config: OnboardConfig) -> Navigator:
    """A new navigator of the kind `config.planner.navigator` names, with its parameters from `config`."""
    name = config.planner.navigator
    if name not in NAVIGATORS:
        raise ValueError(f"unknown navigator {name!r} (known: {', '.join(NAVIGATORS)})")
    return NAVIGATORS[name].factory(config)
