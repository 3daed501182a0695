"""The executor of batches, sweeps and tuning: the results file reads back exactly what was flown, a rerun
flies only what is missing, stale results are refused, and a sweep covers every combination, draws its
curves and resumes. Ctrl-C and SIGTERM on a real `pacnav-sim` process are in test_interrupt.py, the Dask
cluster in test_dask_executor.py."""

import dataclasses
import json
import math
import signal
from pathlib import Path

import pytest

from pacnav_onboard.config.schema import SettingsError
from pacnav_onboard.config.settings import OnboardConfig
from sim_bridge import executor, sweep
from sim_bridge.cli import main
from sim_bridge.metrics import CollisionEvent
from sim_bridge.executor import LocalBackend, ResultsFile, batch, execute, summary_from_row
from sim_bridge.runner import run_episode
from sim_bridge.scenario import scenario_from_mapping

TINY = {"name": "tiny", "world": {"size_m": [30.0, 16.0], "tree_density_per_100m2": 3.0,
                                  "start_center_m": [5.0, 8.0], "goal_m": [25.0, 8.0]},
        "swarm": {"count": 3, "informed": 1}, "run": {"timeout_s": 2.0}}


def tiny(**sections):
    return scenario_from_mapping({**TINY, **sections})


def tiny_file(tmp_path: Path) -> Path:
    path = tmp_path / "tiny.toml"
    path.write_text('name = "tiny"\n[world]\nsize_m = [30.0, 16.0]\ntree_density_per_100m2 = 3.0\n'
                    'start_center_m = [5.0, 8.0]\ngoal_m = [25.0, 8.0]\n[swarm]\ncount = 3\ninformed = 1\n'
                    '[run]\ntimeout_s = 2.0\n')
    return path


def without_wall_time(per_run: dict) -> dict:
    return {k: v for k, v in per_run.items() if k != "wall_time_s"}


class Recording:
    """A backend that flies in this process, records what it was asked to fly, and can be made to stop
    (as Ctrl-C stops it) after a number of episodes."""

    def __init__(self, stop_after: int | None = None):
        self.asked: list[int] = []
        self.stop_after = stop_after

    def run(self, episodes):
        self.asked += [e.seed for e in episodes]
        for i, pair in enumerate(LocalBackend(1).run(episodes)):
            if i == self.stop_after:
                raise KeyboardInterrupt
            yield pair


class Unreachable:
    """A cluster that must not be contacted."""

    def run(self, episodes):
        raise AssertionError(f"asked to fly {len(episodes)} episodes")


def test_a_results_line_reads_back_to_the_summary_it_was_written_from():
    episodes = batch(tiny(), 2, 20)
    flown = [executor.fly(e) for e in episodes]
    touch = (CollisionEvent(0.25, "uav_uav", 0, 2, (3.5, 1.25)), CollisionEvent(1.5, "uav_tree", 1, -1, (4.0, 8.0)))
    flown[1] = dataclasses.replace(flown[1], outcome=dataclasses.replace(flown[1].outcome, collisions=touch,
                                                                         min_separation_m=math.inf))
    for e, x in zip(episodes, flown):
        line = json.loads(json.dumps(executor.row(e, x)))
        assert summary_from_row(line) == x
        assert {k: line[k] for k in ("scenario", "overrides", "controller", "seed")} == e.identity()


def test_the_executor_gives_each_seed_the_summary_of_its_own_episode():
    s = tiny()
    outcome = execute(batch(s, 3, 7), Recording(), progress=False)
    assert not outcome.interrupted and outcome.finished_of() == "3 of 3 finished"
    for seed, x in zip((7, 8, 9), outcome.summaries):
        assert without_wall_time(x.as_json()) == without_wall_time(run_episode(s, seed).summary().as_json())


def test_an_interrupted_set_keeps_what_finished_and_a_rerun_flies_only_the_rest(tmp_path):
    s, results = tiny(), ResultsFile(tmp_path / "r.jsonl")
    first = execute(batch(s, 4, 0), Recording(stop_after=2), results, progress=False)
    assert first.interrupted and first.finished_of() == "2 of 4 finished"
    assert len(results.path.read_text().splitlines()) == 2
    again = Recording()
    second = execute(batch(s, 4, 0), again, results, progress=False)
    assert again.asked == [2, 3] and not second.interrupted
    assert second.summaries[:2] == first.summaries[:2]
    reference = execute(batch(s, 4, 0), Recording(), progress=False)
    assert [without_wall_time(x.as_json()) for x in second.summaries] == \
           [without_wall_time(x.as_json()) for x in reference.summaries]
    assert [json.loads(line)["seed"] for line in results.path.read_text().splitlines()] == [0, 1, 2, 3]
    third = execute(batch(s, 4, 0), Unreachable(), results, progress=False)   # all there: no backend asked
    assert third.summaries == second.summaries


def test_a_line_cut_short_is_dropped_and_flown_again(tmp_path):
    s, results = tiny(), ResultsFile(tmp_path / "r.jsonl")
    execute(batch(s, 2, 0), Recording(), results, progress=False)
    text = results.path.read_text()
    results.path.write_text(text[:-20])   # the second line lost its end
    again = Recording()
    execute(batch(s, 2, 0), again, results, progress=False)
    lines = results.path.read_text().splitlines()
    assert again.asked == [1] and lines[0] == text.splitlines()[0]
    assert without_wall_time(json.loads(lines[1])["metrics"]) == without_wall_time(json.loads(text.splitlines()[1])["metrics"])


def test_results_of_another_config_are_refused_until_fresh(tmp_path):
    s = tiny()
    execute(batch(s, 1, 0), Recording(), ResultsFile(tmp_path / "r.jsonl"), progress=False)
    other = dataclasses.replace(OnboardConfig(), planner=dataclasses.replace(OnboardConfig().planner,
                                                                             switching_margin=0.9))
    with pytest.raises(SettingsError, match="another scenario, config or version of the code"):
        execute(batch(s, 1, 0, config=other), Recording(), ResultsFile(tmp_path / "r.jsonl"), progress=False)
    again = Recording()
    execute(batch(s, 1, 0, config=other), again, ResultsFile(tmp_path / "r.jsonl", fresh=True), progress=False)
    assert again.asked == [0]


def test_set_values_are_read_as_toml_and_a_bad_one_is_named():
    assert sweep.parse_axis("swarm.count=5, 10") == sweep.Axis("swarm.count", (5, 10))
    assert sweep.parse_axis("controller.name=boids,pacnav").values == ("boids", "pacnav")
    assert sweep.parse_axis("sensors.detections.occlusion=false").values == (False,)
    with pytest.raises(SettingsError, match="--set swarm.count: expected KEY=VALUE"):
        sweep.parse_axis("swarm.count")
    axes = [sweep.parse_axis("swarm.count=2,3"), sweep.parse_axis("swarm.informed=1,3")]
    with pytest.raises(SettingsError, match=r"swarm.count=2 swarm.informed=3.*informed \(3\) must be <= count \(2\)"):
        sweep.sweep_episodes(tiny(), axes, 1, 0, None, OnboardConfig())


def test_the_sweep_table_counts_each_cells_failed_runs_by_class():
    cell = {"overrides": {"swarm.count": 50}, "runs": 4, "runs_planned": 4, "success_rate": 0.25,
            "success_ci95": [0.05, 0.7], "time_to_goal_s": {"median": 90.0, "p90": 90.0},
            "collisions": {"uav_uav": 0, "uav_tree": 0}, "arrived_fraction": 0.8,
            "failures": {"collision": 0, "stragglers": 2, "split": 0, "stuck": 0, "timeout_moving": 1}}
    passed = {**cell, "success_rate": 1.0, "failures": dict.fromkeys(cell["failures"], 0)}
    lines = sweep.table([cell, passed], [sweep.parse_axis("swarm.count=50")]).splitlines()
    assert lines[0].endswith("| drones arrived | failures |")
    assert lines[2].endswith("| 80% | stragglers 2, timeout_moving 1 |")
    assert lines[3].endswith("| 80% | - |")


@pytest.mark.parametrize("counts, scale", [((5, 10, 20, 50, 100), "log"), ((2, 3), "linear")])
def test_swarm_sizes_over_a_wide_range_are_drawn_on_a_log_axis_with_a_tick_at_each(counts, scale):
    import matplotlib.pyplot as plt

    cells = [{"overrides": {"swarm.count": n}, "runs": 10, "success_rate": 0.5, "success_ci95": [0.2, 0.8]}
             for n in counts]
    fig = sweep.figure(cells, [sweep.Axis("swarm.count", counts)], "t")
    try:
        panel = fig.axes[0]
        assert panel.get_xscale() == scale
        if scale == "log":
            assert [t.get_text() for t in panel.get_xticklabels()] == [str(n) for n in counts]
    finally:
        plt.close(fig)


def test_a_sweep_whose_cells_all_failed_or_all_succeeded_is_drawn():
    import matplotlib.pyplot as plt

    from sim_bridge.metrics import wilson_interval

    cells = [{"overrides": {"swarm.count": n}, "runs": 10, "success_rate": k / 10,
              "success_ci95": list(wilson_interval(k, 10))} for n, k in ((10, 10), (100, 0))]
    fig = sweep.figure(cells, [sweep.Axis("swarm.count", (10, 100))], "t")
    try:
        (curve,) = fig.axes[0].containers
        assert list(curve.lines[0].get_ydata()) == [1.0, 0.0]
        (bars,) = curve.lines[2]          # each error bar from the interval's lower to its upper bound
        assert [(round(lo, 4), round(hi, 4)) for (_, lo), (_, hi) in bars.get_segments()] == [
            (round(wilson_interval(10, 10)[0], 4), 1.0), (0.0, round(wilson_interval(0, 10)[1], 4))]
    finally:
        plt.close(fig)


def test_many_values_on_a_log_axis_get_round_ticks_not_one_each():
    import matplotlib.pyplot as plt

    fractions = (0.02, 0.04, 0.05, 0.08, 0.1, 0.2, 0.4, 0.8)
    cells = [{"overrides": {"x": f}, "runs": 10, "success_rate": 0.5, "success_ci95": [0.2, 0.8]} for f in fractions]
    fig = sweep.figure(cells, [sweep.Axis("x", fractions)], "t")
    try:
        assert [t.get_text() for t in fig.axes[0].get_xticklabels()] == ["0.02", "0.05", "0.1", "0.2", "0.5"]
    finally:
        plt.close(fig)


def test_a_sweep_flies_every_combination_writes_table_and_curves_and_resumes(tmp_path, capsys):
    scenario, out = tiny_file(tmp_path), tmp_path / "sweep"
    args = ["sweep", "--scenario", str(scenario), "--set", "swarm.count=2,3", "--set", "swarm.informed=1,2",
            "--out", str(out), "--quiet", "--seed", "4"]
    assert main(args + ["--runs", "1"]) == 0
    lines = (out / "episodes.jsonl").read_text().splitlines()
    cells = {(json.loads(x)["overrides"]["swarm.count"], json.loads(x)["overrides"]["swarm.informed"]) for x in lines}
    assert cells == {(2, 1), (2, 2), (3, 1), (3, 2)} and len(lines) == 4
    table = capsys.readouterr().out
    assert "| swarm.count | swarm.informed | informed fraction | runs | success [95 % CI] |" in table
    assert "| 3 | 2 | 0.67 | 1 |" in table
    assert (out / "sweep.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    assert main(args + ["--runs", "2"]) == 0   # one more seed per cell: only those four are flown
    more = (out / "episodes.jsonl").read_text().splitlines()
    assert more[:4] == lines and len(more) == 8 and {json.loads(x)["seed"] for x in more[4:]} == {5}
    document = json.loads((out / "sweep.json").read_text())
    assert not document["partial"] and [c["runs"] for c in document["cells"]] == [2, 2, 2, 2]
    cell = next(c for c in document["cells"] if c["overrides"] == {"swarm.count": 3, "swarm.informed": 1})
    reference = [run_episode(sweep.apply(tiny(), (("swarm.count", 3), ("swarm.informed", 1))), seed).summary()
                 for seed in (4, 5)]
    assert [without_wall_time(r) for r in cell["per_run"]] == [without_wall_time(r.as_json()) for r in reference]


def test_a_ctrl_c_in_this_process_is_raised_between_ticks_not_where_it_lands(monkeypatch):
    """Raised where it lands, a Ctrl-C can land inside a compiled kernel (numba then reports a SystemError
    or crashes): the in-process backend notes it and raises it at the next tick."""
    ticks_after_signal = []

    def episode_with_a_ctrl_c_inside_its_second(seed, scenario, controller, config, probe):
        if seed == 1:
            signal.raise_signal(signal.SIGINT)      # lands "inside a kernel" of seed 1's episode
            ticks_after_signal.append("kernel returned")
        for _ in range(3):
            probe()
            if seed == 1:
                ticks_after_signal.append("tick")
        return run_episode(scenario, seed, controller, config).summary()

    monkeypatch.setattr(executor, "run_summary", episode_with_a_ctrl_c_inside_its_second)
    # as in an interactive shell (a shell's background job starts with SIGINT ignored)
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        outcome = execute(batch(tiny(), 3, 0), LocalBackend(1), progress=False)
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    finally:
        signal.signal(signal.SIGINT, previous)
    assert outcome.interrupted and outcome.finished_of() == "1 of 3 finished"
    assert ticks_after_signal == ["kernel returned"]         # raised at the first tick after it, not before
