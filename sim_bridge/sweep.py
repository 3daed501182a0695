"""`pacnav-sim sweep`: a scenario flown over every combination of the values of a few of its keys
(`--set swarm.count=5,10,20 --set swarm.informed=1,2,4`), the same seeds in every cell.

The episodes of all cells go through one `executor.execute`, so a sweep runs, streams its results and
resumes exactly as a batch does. Each cell is summarised like a batch (`metrics.summarize`); the sweep
writes the cells' metrics (sweep.json), a Markdown table of success with its Wilson 95 % interval and time
to goal (sweep.md), and success curves (sweep.png): against the first key (swarm size when swept), one
curve per value of the others, and, when swarm size and informed count are both swept, against the
informed fraction, one curve per swarm size.
"""

from __future__ import annotations

import itertools
import json
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

from pacnav_onboard.config.schema import SettingsError, to_mapping
from pacnav_onboard.config.settings import OnboardConfig

from .executor import Episode, Outcome, batch
from .metrics import summarize
from .scenario import Scenario, scenario_from_mapping

Overrides = tuple[tuple[str, Any], ...]
COUNT, INFORMED = "swarm.count", "swarm.informed"
LOG_AXIS_RATIO = 8.0     # an x axis whose largest value is at least this many times its smallest is drawn log


@dataclass(frozen=True)
class Axis:
    """One swept key (dotted path into the scenario file) and the values it takes."""

    key: str
    values: tuple[Any, ...]


def parse_axis(text: str) -> Axis:
    """`KEY=V1,V2,...` (values as TOML reads them: 5, 0.5, true, "name"; a bare word is a string)."""
    key, sep, values = text.partition("=")
    key = key.strip()
    if not sep or not key or not values.strip():
        raise SettingsError([f"--set {text}: expected KEY=VALUE[,VALUE...], e.g. swarm.count=5,10,20"])
    parsed = []
    for value in values.split(","):
        try:
            parsed.append(tomllib.loads(f"v = {value.strip()}")["v"])
        except tomllib.TOMLDecodeError:
            parsed.append(value.strip())
    return Axis(key, tuple(parsed))


def cells(axes: Sequence[Axis]) -> list[Overrides]:
    """Every combination of the axes' values, the first axis varying slowest."""
    return [tuple(zip((a.key for a in axes), combination)) for combination in
            itertools.product(*(a.values for a in axes))]


def apply(scenario: Scenario, overrides: Overrides) -> Scenario:
    """`scenario` with the dotted keys of `overrides` set, validated like the file."""
    data = {**to_mapping(scenario), "planner": dict(scenario.planner)}
    for key, value in overrides:
        *sections, name = key.split(".")
        table = data
        for part in sections:
            table = table.setdefault(part, {})
            if not isinstance(table, dict):
                raise SettingsError([f"--set {key}: {part} is not a section"])
        table[name] = value
    source = "--set " + " ".join(f"{k}={v}" for k, v in overrides)
    return scenario_from_mapping(data, source, default_name=scenario.name)


def sweep_episodes(scenario: Scenario, axes: Sequence[Axis], runs: int, seed: int, controller: str | None,
                   config: OnboardConfig) -> tuple[list[Overrides], tuple[Episode, ...]]:
    """The cells and their episodes, cell after cell, seeds seed … seed+runs−1 in each. Every cell is
    validated before anything flies: one bad combination is an error naming it."""
    grid = cells(axes)
    errors, episodes = [], []
    for overrides in grid:
        try:
            cell = apply(scenario, overrides)
        except SettingsError as exc:
            errors.append(str(exc).replace("\n", " "))
            continue
        episodes += [Episode(e.scenario, e.controller, e.seed, e.config, overrides)
                     for e in batch(cell, runs, seed, controller, config)]
    if errors:
        raise SettingsError(errors, "pacnav-sim sweep")
    return grid, tuple(episodes)


def cell_metrics(outcome: Outcome, grid: Sequence[Overrides], seed: int) -> list[dict]:
    """Per cell: its overrides, the metrics JSON of its finished runs, and the runs planned."""
    out = []
    for overrides in grid:
        mine = [(e, s) for e, s in zip(outcome.episodes, outcome.summaries) if e.overrides == overrides]
        finished = [s for _, s in mine if s is not None]
        first = mine[0][0]
        metrics = summarize(finished, first.scenario.name, first.controller, seed,
                            sum(s.wall_time_s for s in finished))
        out.append({"overrides": dict(overrides), "runs_planned": len(mine), **metrics})
    return out


def _value(value: Any) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)


def _failures(counts: dict) -> str:
    """`stragglers 3, split 1`: the failed runs of a cell per class, "-" when none failed."""
    return ", ".join(f"{c} {n}" for c, n in counts.items() if n) or "-"


def table(metrics: Sequence[dict], axes: Sequence[Axis]) -> str:
    """Markdown: one row per cell, success with its Wilson 95 % interval, time to goal of the successful
    runs, collisions, the drones that arrived and the failed runs by class (`metrics.FAILURE_CLASSES`)."""
    keys = [a.key for a in axes]
    fraction = COUNT in keys and INFORMED in keys
    head = keys + (["informed fraction"] if fraction else []) + [
        "runs", "success [95 % CI]", "time to goal median (p90)", "collisions UAV-UAV / UAV-tree",
        "drones arrived", "failures"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(keys) + "---:|" * (len(head) - len(keys))]
    for m in metrics:
        o = m["overrides"]
        lo, hi = m["success_ci95"]
        ttg = m["time_to_goal_s"]
        runs = str(m["runs"]) if m["runs"] == m["runs_planned"] else f"{m['runs']} of {m['runs_planned']}"
        cols = [_value(o[k]) for k in keys] + ([f"{o[INFORMED] / o[COUNT]:.2f}"] if fraction else []) + [
            runs, f"{m['success_rate']:.0%} [{lo:.0%}, {hi:.0%}]" if m["runs"] else "-",
            f"{ttg['median']:.1f} s ({ttg['p90']:.1f} s)" if ttg else "-",
            f"{m['collisions']['uav_uav']} / {m['collisions']['uav_tree']}",
            f"{m['arrived_fraction']:.0%}" if m["runs"] else "-", _failures(m["failures"])]
        lines.append("| " + " | ".join(cols) + " |")
    return "\n".join(lines) + "\n"


def _curves(ax, metrics: Sequence[dict], x_of, group_of, xlabel: str) -> None:
    """Success with Wilson 95 % error bars against `x_of(cell)`, one curve per `group_of(cell)`."""
    groups: dict[str, list[dict]] = {}
    for m in metrics:
        if m["runs"]:
            groups.setdefault(group_of(m["overrides"]), []).append(m)
    xs = sorted({x_of(m["overrides"]) for m in metrics}, key=lambda v: (not isinstance(v, (int, float)), v))
    numeric = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in xs)
    position = (lambda v: v) if numeric else {v: i for i, v in enumerate(xs)}.__getitem__
    # Swarm sizes such as 5 … 100 read best on a log axis (equal steps for equal ratios).
    log_x = numeric and min(xs) > 0 and max(xs) / min(xs) >= LOG_AXIS_RATIO
    # Curves at the same point (e.g. several at 100 %) are drawn slightly apart, so none hides another.
    span = (max(map(position, xs)) - min(map(position, xs))) or 1.0
    for g, (label, cell) in enumerate(groups.items()):
        cell = sorted(cell, key=lambda m: position(x_of(m["overrides"])))
        shift = (g - (len(groups) - 1) / 2) * 0.012
        at = [position(x_of(m["overrides"])) for m in cell]
        x = [v * (1.0 + 2 * shift) for v in at] if log_x else [v + shift * span for v in at]
        y = [m["success_rate"] for m in cell]
        err = [[m["success_rate"] - m["success_ci95"][0] for m in cell],
               [m["success_ci95"][1] - m["success_rate"] for m in cell]]
        ax.errorbar(x, y, yerr=err, marker="o", capsize=3, label=label)
    if not numeric:
        ax.set_xticks(range(len(xs)), [_value(v) for v in xs])
    elif log_x:
        ax.set_xscale("log")
        ticks = xs if len(xs) <= 6 else _one_two_five(min(xs), max(xs))   # many values: their labels would collide
        ax.set_xticks(ticks, [_value(v) for v in ticks])
        ax.minorticks_off()
    ax.set_xlabel(xlabel)
    ax.set_ylabel("success rate (Wilson 95 % interval)")
    ax.set_ylim(-0.03, 1.03)
    ax.grid(alpha=0.3)
    ax.legend(fontsize="small")


def _one_two_five(lo: float, hi: float) -> list[float]:
    """1, 2 and 5 times the powers of ten between `lo` and `hi`: round ticks for a log axis."""
    return [m * 10.0 ** k for k in range(math.floor(math.log10(lo)), math.ceil(math.log10(hi)) + 1)
            for m in (1, 2, 5) if lo <= m * 10.0 ** k * (1 + 1e-9) and m * 10.0 ** k <= hi * (1 + 1e-9)]


def plot(metrics: Sequence[dict], axes: Sequence[Axis], path: Path, title: str) -> Path:
    """sweep.png: `figure` written to `path`."""
    import matplotlib.pyplot as plt

    fig = figure(metrics, axes, title)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def figure(metrics: Sequence[dict], axes: Sequence[Axis], title: str):
    """Success against the swarm size (or the first key), one curve per value of the other keys; beside
    it, when both are swept, against the informed fraction, one curve per swarm size."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = [a.key for a in axes]
    x_key = COUNT if COUNT in keys else keys[0]
    others = [k for k in keys if k != x_key]
    fraction = COUNT in keys and INFORMED in keys
    fig, panels = plt.subplots(1, 2 if fraction else 1, figsize=(12 if fraction else 6.5, 4.5), squeeze=False)
    _curves(panels[0][0], metrics, lambda o: o[x_key],
            lambda o: ", ".join(f"{k.split('.')[-1]} {_value(o[k])}" for k in others) or "all", x_key)
    if fraction:
        rest = [k for k in others if k != INFORMED]
        _curves(panels[0][1], metrics, lambda o: o[INFORMED] / o[COUNT],
                lambda o: ", ".join(f"{k.split('.')[-1]} {_value(o[k])}" for k in [COUNT] + rest),
                "informed fraction (swarm.informed / swarm.count)")
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def write(metrics: Sequence[dict], axes: Sequence[Axis], out: Path, title: str, partial: bool) -> list[Path]:
    """sweep.json, sweep.md and, for a complete sweep, sweep.png in `out`. An interrupted sweep is not
    drawn (drawing takes seconds, and the user asked to stop) and an earlier figure is removed."""
    out.mkdir(parents=True, exist_ok=True)
    document = {"partial": partial, "axes": {a.key: list(a.values) for a in axes}, "cells": list(metrics)}
    (out / "sweep.json").write_text(json.dumps(document, indent=2, allow_nan=False) + "\n")
    note = ("\nPartial: the sweep was interrupted; the same command resumes it and draws sweep.png.\n"
            if partial else "")
    (out / "sweep.md").write_text(f"{title}\n\n{table(metrics, axes)}{note}")
    if partial:
        (out / "sweep.png").unlink(missing_ok=True)
        return [out / "sweep.json", out / "sweep.md"]
    return [out / "sweep.json", out / "sweep.md", plot(metrics, axes, out / "sweep.png", title)]
