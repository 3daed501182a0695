"""Scenario files: every docs/design.md §7 key accepted, documented defaults, errors that name the key path."""

import dataclasses
import math
import pickle
from pathlib import Path

import pytest

from pacnav_onboard.config.settings import OnboardConfig
from pacnav_onboard.config.schema import SettingsError
from sim_bridge.scenario import Scenario, load_scenario, reference_toml, scenario_from_mapping

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "config" / "scenarios"

EVERY_DESIGN_KEY = {
    "name": "all-keys", "seed": 3,
    "world": {"size_m": [50, 20], "tree_density_per_100m2": 1.0, "tree_radius_m": [0.1, 0.3],
              "start_center_m": [5, 10], "goal_m": [45, 10], "clearing_radius_m": 5},
    "swarm": {"count": 6, "informed": 2, "spacing_m": 2.5, "body_radius_m": 0.3},
    "sensors": {"detections": {"rate_hz": 8, "range_m": 12, "fov_deg": 180, "position_noise_m": 0.2,
                               "detection_prob": 0.8, "false_alarms_per_scan": 0.1, "ids": True, "occlusion": False},
                "lidar": {"rate_hz": 5, "range_m": 6, "beams": 90, "noise_m": 0.05}},
    "dynamics": {"max_accel_m_s2": 2, "time_constant_s": 0.4},
    "run": {"dt_s": 0.1, "timeout_s": 100, "arrival_radius_m": 5},
    "controller": {"name": "couzin"},
    "planner": {"switching_margin": 0.5, "max_speed_m_s": 1.5},
}


def errors_of(data) -> list[str]:
    with pytest.raises(SettingsError) as info:
        scenario_from_mapping(data)
    return info.value.errors


def test_every_design_key_is_accepted():
    s = scenario_from_mapping(EVERY_DESIGN_KEY)
    assert (s.name, s.seed, s.swarm.count, s.controller.name) == ("all-keys", 3, 6, "couzin")
    assert s.sensors.detections.ids is True and s.sensors.detections.fov_deg == 180
    assert s.sensors.lidar.beams == 90 and s.run.arrival_radius_m == 5 == s.arrival_radius_m
    planner = s.planner_settings()
    assert planner.switching_margin == 0.5 and planner.max_speed_m_s == 1.5
    assert planner.proximity_radius_m == OnboardConfig().planner.proximity_radius_m


def test_everything_may_be_left_out():
    s = scenario_from_mapping({})
    assert s == Scenario()
    assert s.planner_settings() == OnboardConfig().planner
    assert math.isclose(s.arrival_radius_m, math.sqrt(3 * 10) * 2)   # the √(3N)·2 m rule


def test_overrides_apply_on_top_of_a_given_onboard_config():
    base = OnboardConfig().planner
    custom = dataclasses.replace(base, proximity_radius_m=5.0)
    s = scenario_from_mapping({"planner": {"switching_margin": 0.1}})
    merged = s.planner_settings(custom)
    assert (merged.proximity_radius_m, merged.switching_margin) == (5.0, 0.1)


def test_unknown_keys_are_errors_naming_the_key_path():
    errors = errors_of({"colour": 1, "world": {"size": [1, 2]}, "sensors": {"detections": {"idz": True}},
                        "planner": {"max_sped_m_s": 1}})
    assert any(e.startswith("colour: unknown key") for e in errors)
    assert any(e.startswith("world.size: unknown key") for e in errors)
    assert any(e.startswith("sensors.detections.idz: unknown key") for e in errors)
    assert any(e.startswith("planner.max_sped_m_s: unknown key") for e in errors)
    assert len(errors) == 4


def test_bad_values_are_errors_naming_the_key_path():
    errors = errors_of({"swarm": {"count": 0}, "sensors": {"detections": {"detection_prob": 1.5, "ids": "no"}},
                        "controller": {"name": "ants"}, "run": {"dt_s": -1}, "planner": {"max_speed_m_s": 0}})
    for key in ("swarm.count", "sensors.detections.detection_prob", "sensors.detections.ids", "controller.name",
                "run.dt_s", "planner.max_speed_m_s"):
        assert any(e.startswith(key + ":") for e in errors), (key, errors)


@pytest.mark.parametrize("data, section", [
    ({"swarm": {"count": 3, "informed": 4}}, "swarm"),
    ({"world": {"tree_radius_m": [0.5, 0.2]}}, "world"),
    ({"world": {"goal_m": [100, 10]}}, "world"),
    ({"swarm": {"spacing_m": 0.5, "body_radius_m": 0.25}}, "swarm"),
])
def test_cross_field_errors_name_the_section(data, section):
    errors = errors_of(data)
    assert len(errors) == 1 and errors[0].startswith(section + ":")


def test_planner_must_be_a_table():
    assert errors_of({"planner": 3}) == ["planner: expected a table, got int"]


def test_load_reports_the_file_and_defaults_the_name_to_its_stem(tmp_path):
    path = tmp_path / "mine.toml"
    path.write_text("[swarm]\ncount = 5\ninformed = 1\n")
    assert load_scenario(path).name == "mine"
    path.write_text("[swarm]\ncount = 'five'\n")
    with pytest.raises(SettingsError, match="mine.toml") as info:
        load_scenario(path)
    assert info.value.errors[0].startswith("swarm.count:")
    with pytest.raises(SettingsError, match="file not found"):
        load_scenario(tmp_path / "missing.toml")


def test_shipped_scenarios_load():
    names = {p.stem for p in SCENARIOS.glob("*.toml")}
    assert {"open", "forest", "dense", "small"} <= names
    for path in SCENARIOS.glob("*.toml"):
        assert load_scenario(path).name == path.stem


def test_forest_is_the_realistic_default():
    s = load_scenario(SCENARIOS / "forest.toml")
    d, lidar = s.sensors.detections, s.sensors.lidar
    assert (s.swarm.count, s.swarm.informed) == (10, 3)
    assert math.isclose(math.dist(s.world.start_center_m, s.world.goal_m), 45.0, abs_tol=3.0)
    assert (d.position_noise_m, d.detection_prob, d.occlusion, d.ids) == (0.1, 0.9, True, False)
    assert lidar.noise_m > 0 and s.world.tree_density_per_100m2 > 0
    assert s.controller.name == "pacnav"
    dense, open_ = load_scenario(SCENARIOS / "dense.toml"), load_scenario(SCENARIOS / "open.toml")
    assert dense.world.tree_density_per_100m2 > s.world.tree_density_per_100m2
    assert open_.world.tree_density_per_100m2 == 0


def test_scenarios_pickle_for_worker_processes():
    s = scenario_from_mapping(EVERY_DESIGN_KEY)
    assert pickle.loads(pickle.dumps(s)) == s


def test_readme_embeds_the_generated_reference():
    readme = (SCENARIOS / "README.md").read_text()
    assert reference_toml() in readme, "regenerate: python -m sim_bridge.scenario"


def test_planner_is_a_known_section():
    errors = errors_of({"planer": {"switching_margin": 0.5}})
    assert len(errors) == 1 and errors[0].startswith("planer: unknown key") and "planner" in errors[0]
