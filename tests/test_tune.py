"""`pacnav-sim tune`: the search space each controller gets, the objective's order (success before time),
the best config's file, and whole studies end to end that continue from their storage."""

import dataclasses
from pathlib import Path

import optuna
import pytest

from pacnav_onboard.config.schema import SettingsError, param, section
from pacnav_onboard.config.settings import BoidsSettings, OnboardConfig, load_config
from pacnav_onboard.core.planning.navigators import NAVIGATORS
from sim_bridge.cli import main
from sim_bridge.tune import (
    Evaluation, SearchKey, best_toml, configure, objective_value, restrict, search_space, value_of,
)

ROOT = Path(__file__).resolve().parents[1]


def keys_of(controller):
    return [k.key for k in search_space(NAVIGATORS[controller].sections)]


def test_each_controller_searches_its_own_sections():
    assert keys_of("boids") == ["boids.separation_radius_m", "boids.separation_weight", "boids.alignment_weight",
                                "boids.cohesion_weight", "boids.goal_weight"]
    assert keys_of("couzin") == ["couzin.repulsion_radius_m", "couzin.goal_weight", "couzin.speed_fraction"]
    pacnav = search_space(NAVIGATORS["pacnav"].sections)
    keys = {k.key: k for k in pacnav}
    assert {k.split(".")[0] for k in keys} == {"planner", "tracker"}
    assert keys["planner.switching_margin"] == SearchKey("planner.switching_margin", False, 0.0, 1.5)
    assert keys["tracker.confirm_hits"].integer and not keys["tracker.delete_after_s"].integer
    for unsearched in ("planner.faithful", "planner.max_speed_m_s", "planner.navigator", "tracker.max_range_m"):
        assert unsearched not in keys
    assert keys_of("nearest") == []


def test_a_range_on_a_boolean_or_a_fractional_range_on_an_integer_is_refused():
    @dataclasses.dataclass(frozen=True)
    class Flags:
        on: bool = param(True, "a switch", search=(0, 1))

    @dataclasses.dataclass(frozen=True)
    class Counts:
        n: int = param(3, "a count", search=(1, 4))
        m: int = param(3, "another", search=(1.5, 4))

    @dataclasses.dataclass(frozen=True)
    class Config:
        flags: Flags = section(Flags, "flags")
        counts: Counts = section(Counts, "counts")

    with pytest.raises(TypeError, match="flags.on"):
        search_space(["flags"], Config)
    with pytest.raises(TypeError, match="counts.m"):
        search_space(["counts"], Config)


def test_every_search_range_is_inside_its_bounds_and_holds_the_default():
    config = OnboardConfig()
    sections = [f.name for f in dataclasses.fields(config) if dataclasses.is_dataclass(getattr(config, f.name))]
    space = search_space(sections)
    declared = {f"{name}.{f.name}" for name in sections for f in dataclasses.fields(getattr(config, name))
                if f.metadata.get("search") is not None}
    assert {k.key for k in space} == declared and len(space) == len(declared)
    for k in space:
        section_name, name = k.key.split(".")
        meta = {f.name: f.metadata for f in dataclasses.fields(getattr(config, section_name))}[name]
        assert k.low <= value_of(config, k.key) <= k.high, k.key
        for bound in (k.low, k.high):
            assert meta["gt"] is None or bound > meta["gt"], k.key
            assert meta["ge"] is None or bound >= meta["ge"], k.key
            assert meta["lt"] is None or bound < meta["lt"], k.key
            assert meta["le"] is None or bound <= meta["le"], k.key
    # every corner of the space is a valid config, so no trial from the defaults is lost to a cross-field rule
    configure(config, {k.key: k.low for k in space})
    configure(config, {k.key: k.high for k in space})
    configure(config, {"tracker.confirm_hits": 4, "tracker.confirm_window": 4})


def test_restricting_to_named_keys_and_naming_an_unknown_one():
    space = search_space(NAVIGATORS["boids"].sections)
    assert [k.key for k in restrict(space, ["boids.goal_weight", "boids.cohesion_weight"])] == [
        "boids.goal_weight", "boids.cohesion_weight"]
    assert restrict(space, None) == space
    with pytest.raises(SettingsError) as error:
        restrict(space, ["boids.cohesion_wieght", "planner.switching_margin"])
    assert error.value.errors[0].startswith("--keys boids.cohesion_wieght: not a searched key")
    assert "did you mean 'boids.cohesion_weight'" in error.value.errors[0]
    assert error.value.errors[1].startswith("--keys planner.switching_margin")


def test_configure_sets_dotted_keys_and_refuses_what_a_config_file_would():
    tuned = configure(OnboardConfig(), {"boids.cohesion_weight": 0.4, "tracker.confirm_hits": 2})
    assert tuned.boids.cohesion_weight == 0.4 and tuned.tracker.confirm_hits == 2
    assert tuned.planner == OnboardConfig().planner
    with pytest.raises(SettingsError, match="tracker: confirm_hits"):
        configure(OnboardConfig(), {"tracker.confirm_hits": 5, "tracker.confirm_window": 4})


@pytest.mark.parametrize("runs", [1, 2, 4, 20, 50])
def test_one_more_success_always_beats_any_time_to_goal(runs):
    for successes in range(runs):
        slowest_more = objective_value(successes + 1, runs, 1.0)     # arriving just at the timeout
        fastest_fewer = objective_value(successes, runs, 1e-6)       # almost at once
        assert slowest_more > fastest_fewer
    assert objective_value(1, runs, 1.0) > objective_value(0, runs, 1.0)   # 1.0: the value when none arrived


def test_with_equal_success_the_quicker_swarm_scores_higher():
    assert objective_value(3, 4, 0.4) > objective_value(3, 4, 0.6)
    assert objective_value(4, 4, 0.4) == pytest.approx(1 - 0.4 / 5)


def test_time_to_goal_counts_as_a_fraction_of_each_scenario_timeout():
    def metrics(*times):
        return {"runs": len(times), "per_run": [{"success": t is not None, "time_to_goal_s": t} for t in times]}

    e = Evaluation((metrics(50.0, None), metrics(100.0, 150.0)), (100.0, 200.0))
    assert (e.successes, e.runs) == (3, 4)
    assert e.mean_time_fraction == pytest.approx((0.5 + 0.5 + 0.75) / 3)
    assert e.value == objective_value(3, 4, e.mean_time_fraction)
    assert Evaluation((metrics(None, None),), (100.0,)).mean_time_fraction == 1.0


def test_the_best_file_holds_only_the_changed_keys_and_loads_back(tmp_path):
    base = OnboardConfig()
    tuned = dataclasses.replace(configure(base, {"boids.cohesion_weight": 0.3125}),
                                planner=dataclasses.replace(base.planner, navigator="boids"))
    text = best_toml(tuned, "study x\nbest of 3")
    assert text.startswith("# study x\n# best of 3\n")
    body = [line for line in text.splitlines() if line and not line.startswith("#")]
    assert body == ["[planner]", 'navigator = "boids"', "[boids]", "cohesion_weight = 0.3125"]
    path = tmp_path / "best.toml"
    path.write_text(text)
    assert load_config(path) == tuned
    assert load_config(path).boids == BoidsSettings(cohesion_weight=0.3125)


@pytest.fixture
def tiny(tmp_path):
    """The small scenario with a 3 s timeout: nobody arrives, every episode is a fraction of a second."""
    text = (ROOT / "config" / "scenarios" / "small.toml").read_text().replace("timeout_s = 60.0", "timeout_s = 3.0")
    assert "timeout_s = 3.0" in text
    path = tmp_path / "tiny.toml"
    path.write_text(text)
    return path


def tune(tiny, storage, out, trials, *extra):
    return main(["tune", "--scenario", str(tiny), "--trials", str(trials), "--runs-per-trial", "1",
                 "--validation-runs", "1", "--storage", storage, "--out", str(out), *extra])


def trials_of(storage, name="small-pacnav"):
    return optuna.load_study(study_name=name, storage=storage).trials


def test_a_study_runs_end_to_end_and_continues_from_its_storage(tiny, tmp_path, capsys):
    storage, out = f"sqlite:///{tmp_path / 'study.db'}", tmp_path / "best.toml"
    assert tune(tiny, storage, out, 2) == 0
    printed = capsys.readouterr().out
    assert "trial 0 (defaults): success 0/1" in printed and "trial 1:" in printed
    assert "| small | defaults | 0% [0%, 79%] |" in printed and "| small | best (trial 0) |" in printed
    assert load_config(out) == OnboardConfig()       # nobody arrived: the defaults stay the best
    first = trials_of(storage)
    assert len(first) == 2 and first[0].params == {k.key: value_of(OnboardConfig(), k.key)
                                                   for k in search_space(NAVIGATORS["pacnav"].sections)}

    assert tune(tiny, storage, out, 2) == 0
    assert "'small-pacnav' in " in capsys.readouterr().out
    again = trials_of(storage)
    assert len(again) == 4
    assert [t.params for t in again[:2]] == [t.params for t in first]                  # kept
    assert [t.value for t in again[:2]] == [t.value for t in first]
    assert again[2].params != again[1].params and again[3].params != again[1].params  # new points

    # Same commands, new storage: the same study (the sampler is seeded).
    other = f"sqlite:///{tmp_path / 'other.db'}"
    assert tune(tiny, other, out, 2) == 0 and tune(tiny, other, out, 2) == 0
    assert [t.params for t in trials_of(other)] == [t.params for t in again]


def test_a_study_is_continued_only_with_the_same_settings(tiny, tmp_path, capsys):
    storage, out = f"sqlite:///{tmp_path / 'study.db'}", tmp_path / "best.toml"
    assert tune(tiny, storage, out, 1, "--controller", "boids") == 0
    capsys.readouterr()
    assert main(["tune", "--scenario", str(tiny), "--trials", "1", "--runs-per-trial", "2", "--controller", "boids",
                 "--storage", storage, "--out", str(out)]) == 2
    error = capsys.readouterr().err
    assert "--study-name small-boids" in error and "another --runs-per-trial" in error
    assert len(trials_of(storage, "small-boids")) == 1


def test_bad_flags_are_named_with_exit_status_2(tiny, tmp_path, capsys):
    storage, out = f"sqlite:///{tmp_path / 'study.db'}", tmp_path / "best.toml"
    assert tune(tiny, storage, out, 0, "--validation-seed", "3000") == 2
    error = capsys.readouterr().err
    assert "--trials: must be >= 1, got 0" in error and "--validation-seed: seeds 3000" in error
    assert tune(tiny, storage, out, 1, "--controller", "nearest") == 2
    assert "--controller nearest: nothing to search" in capsys.readouterr().err
    assert tune(tiny, storage, out, 1, "--keys", "boids.goal_weight") == 2
    assert "--keys boids.goal_weight: not a searched key" in capsys.readouterr().err
    assert tune(tiny, "nosuchdb://x", out, 1) == 2
    assert "--storage nosuchdb://x" in capsys.readouterr().err
    assert not out.exists()
