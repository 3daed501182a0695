"""Config validation: every error at once, named by key path; the default file is the rendered schema."""

import subprocess
import sys
from pathlib import Path

import pytest

from pacnav_onboard.config.settings import DEFAULT_HEADER, OnboardConfig, load_config
from pacnav_onboard.config.schema import SettingsError, from_mapping, render_toml

ROOT = Path(__file__).resolve().parents[1]


def test_default_file_lists_every_key_and_matches_the_schema():
    text = (ROOT / "config" / "default.toml").read_text()
    assert text == render_toml(OnboardConfig(), DEFAULT_HEADER), "regenerate: python -m pacnav_onboard.config.settings"
    assert load_config(ROOT / "config" / "default.toml") == OnboardConfig()


def test_all_errors_are_reported_with_key_paths():
    with pytest.raises(SettingsError) as info:
        from_mapping(OnboardConfig, {
            "planner": {"max_sped_m_s": 1.0, "max_speed_m_s": -1.0, "heading_mode": "sideways"},
            "tracker": {"confirm_hits": "three"},
            "mission": {"goal_enu_m": [1.0]},
            "extra": {},
        })
    errors = info.value.errors
    assert any(e.startswith("planner.max_sped_m_s: unknown key (did you mean 'max_speed_m_s'?)") for e in errors)
    assert "planner.max_speed_m_s: must be > 0, got -1.0" in errors
    assert any(e.startswith("planner.heading_mode: must be one of") for e in errors)
    assert any(e.startswith("tracker.confirm_hits: expected an integer") for e in errors)
    assert any(e.startswith("mission.goal_enu_m:") for e in errors)
    assert any(e.startswith("extra: unknown key") for e in errors)
    assert len(errors) == 6


def test_cross_field_errors_name_the_section():
    with pytest.raises(SettingsError) as info:
        from_mapping(OnboardConfig, {"tracker": {"confirm_hits": 6, "confirm_window": 5}})
    assert info.value.errors[0].startswith("tracker: confirm_hits (6) must be <= confirm_window (5)")


def test_values_are_typed_and_frozen():
    config = from_mapping(OnboardConfig, {"mission": {"goal_enu_m": [40, 3]}, "planner": {"rate_hz": 10}})
    assert config.mission.goal_enu_m == (40.0, 3.0) and isinstance(config.planner.rate_hz, float)
    with pytest.raises(AttributeError):
        config.planner.rate_hz = 5.0


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "pacnav_onboard.service.cli", *args], capture_output=True, text=True)


def test_check_config_accepts_the_default_file():
    result = run_cli("check-config", str(ROOT / "config" / "default.toml"))
    assert result.returncode == 0, result.stderr
    assert "max_speed_m_s = 1.0" in result.stdout


def test_check_config_rejects_misspelt_key_and_negative_speed(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[planner]\nmax_sped_m_s = 1.0\nmax_speed_m_s = -1.0\n")
    result = run_cli("check-config", str(bad))
    assert result.returncode != 0
    assert "planner.max_sped_m_s: unknown key" in result.stderr
    assert "planner.max_speed_m_s: must be > 0" in result.stderr


def test_check_config_reports_broken_toml(tmp_path):
    bad = tmp_path / "broken.toml"
    bad.write_text("[planner\n")
    result = run_cli("check-config", str(bad))
    assert result.returncode != 0 and "not valid TOML" in result.stderr
