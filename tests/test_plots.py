"""The run plot explains itself: every drone named (legend and path end), informed drones marked, the end
markers and symbols explained, the arrival count in the title, the legends outside the arena."""

import dataclasses
from pathlib import Path

import matplotlib.pyplot as plt
import pytest

from sim_bridge.plots import LEGEND_MAX_DRONES, run_figure
from sim_bridge.runner import run_episode
from sim_bridge.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def failed_run():
    scenario = load_scenario(ROOT / "config" / "scenarios" / "small.toml")
    short = dataclasses.replace(scenario, run=dataclasses.replace(scenario.run, timeout_s=3.0))
    result = run_episode(short, 0)
    assert not result.outcome.success
    return result


def test_every_drone_is_named_with_its_arrival_and_the_title_counts_the_arrived(failed_run):
    n = failed_run.positions_world_m.shape[1]
    informed = {f"uav{i + 1}" for i in range(n) if failed_run.world.informed[i]}
    fig = run_figure(failed_run)
    try:
        arena = fig.axes[0]
        drones, symbols = arena.artists[0], arena.get_legend()
        names = [t.get_text() for t in drones.get_texts()]
        assert names == [f"uav{i + 1}{' (informed)' if f'uav{i + 1}' in informed else ''}: not arrived"
                         for i in range(n)]
        assert {t.get_text() for t in arena.texts} >= {f"uav{i + 1}" for i in range(n)}   # at the path ends
        explained = " ".join(t.get_text() for t in symbols.get_texts())
        assert "end, arrived ■" in explained and "end, not arrived □" in explained and "informed drone" in explained
        assert f"failed ({failed_run.outcome.failure}): 0 of {n} drones arrived within 3 s" in arena.get_title()
        fig.canvas.draw()
        box = arena.get_window_extent()
        for legend in (drones, symbols):
            assert legend.get_window_extent().x0 >= box.x1 - 1   # beside the arena, not over it
    finally:
        plt.close(fig)


def small_crowd(count: int, timeout_s: float):
    """The `small` scenario with `count` drones, 2 of them informed, cut at `timeout_s`."""
    scenario = load_scenario(ROOT / "config" / "scenarios" / "small.toml")
    return dataclasses.replace(scenario, swarm=dataclasses.replace(scenario.swarm, count=count, informed=2),
                               run=dataclasses.replace(scenario.run, timeout_s=timeout_s))


def test_a_large_swarm_names_its_informed_drones_and_sums_up_the_others():
    result = run_episode(small_crowd(30, 2.0), 0)
    informed = [f"uav{i + 1}" for i in range(30) if result.world.informed[i]]
    times = [t for t, i in zip(result.outcome.arrival_times_s, result.world.informed) if not i and t is not None]
    assert 0 < len(times) < 28      # some arrived (a wide arrival circle) and some did not, in 2 s
    fig = run_figure(result)
    try:
        arena = fig.axes[0]
        drones, symbols = arena.artists[0], arena.get_legend()
        names = [t.get_text() for t in drones.get_texts()]
        assert [n.split(":")[0] for n in names[:-1]] == [f"{name} (informed)" for name in informed]
        assert names[-1] == f"28 uninformed drones: {len(times)} arrived (at {min(times):.0f}–{max(times):.0f} s)"
        assert {t.get_text() for t in arena.texts if t.get_text().startswith("uav")} == set(informed)
        assert not any(t.get_text().startswith("uav") for t in symbols.get_texts())
        fig.canvas.draw()
        assert drones.get_window_extent().y0 > symbols.get_window_extent().y1   # the two legends do not overlap
    finally:
        plt.close(fig)


def test_up_to_the_limit_every_drone_is_named_and_the_legends_do_not_overlap():
    n = LEGEND_MAX_DRONES
    fig = run_figure(run_episode(small_crowd(n, 1.0), 0))
    try:
        arena = fig.axes[0]
        drones, symbols = arena.artists[0], arena.get_legend()
        assert [t.get_text().split(" ")[0].rstrip(":") for t in drones.get_texts()] == [f"uav{i + 1}" for i in range(n)]
        fig.canvas.draw()
        assert drones.get_window_extent().y0 > symbols.get_window_extent().y1
    finally:
        plt.close(fig)
