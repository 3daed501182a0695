"""Which navigator the simulated drones fly: --controller, else the scenario's [controller] name, else the
onboard config's planner.navigator (after the scenario's [planner] overrides)."""

import dataclasses

from pacnav_onboard.config.settings import OnboardConfig
from pacnav_onboard.core.planning.navigators import NAVIGATORS
from sim_bridge import runner
from sim_bridge.runner import controller_name, run_episode
from sim_bridge.scenario import CONTROLLERS, scenario_from_mapping

BOIDS_CONFIG = dataclasses.replace(OnboardConfig(), planner=dataclasses.replace(OnboardConfig().planner,
                                                                                 navigator="boids"))


def scenario(**sections):
    return scenario_from_mapping({"swarm": {"count": 2, "informed": 1}, "run": {"timeout_s": 0.2}, **sections})


def test_command_line_beats_scenario_beats_config():
    named = scenario(controller={"name": "couzin"})
    assert controller_name(named, "nearest", BOIDS_CONFIG) == "nearest"
    assert controller_name(named, None, BOIDS_CONFIG) == "couzin"
    assert controller_name(scenario(), None, BOIDS_CONFIG) == "boids"
    assert controller_name(scenario(), None, None) == "pacnav"
    assert controller_name(scenario(planner={"navigator": "couzin"}), None, BOIDS_CONFIG) == "couzin"


def test_the_drones_fly_the_resolved_navigator(monkeypatch):
    flown = []

    class Spy(runner.Pipeline):
        def __init__(self, config, navigator=None):
            super().__init__(config, navigator)
            flown.append(self.navigator.name)

    monkeypatch.setattr(runner, "Pipeline", Spy)
    result = run_episode(scenario(), seed=0, config=BOIDS_CONFIG)
    assert result.controller == "boids" and flown == ["boids", "boids"]
    flown.clear()
    assert run_episode(scenario(), seed=0, controller="nearest", config=BOIDS_CONFIG).controller == "nearest"
    assert flown == ["nearest", "nearest"]


def test_the_scenario_accepts_exactly_the_registry_names():
    assert CONTROLLERS == tuple(NAVIGATORS)
    for name in NAVIGATORS:
        assert scenario(controller={"name": name}).controller.name == name
