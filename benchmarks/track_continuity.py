"""Track continuity: how well each drone's tracker keeps the neighbours it could see, per scenario and
tracker settings, over whole simulated episodes (the drones fly on those tracks). Prints a Markdown
table of the `sim_bridge.continuity` measures: coverage of truly visible neighbours, identity swaps and
fragmentations per drone-minute, ghost tracks, and the flights' own outcome (tracker settings change
what the planner is given).

    .venv/bin/python benchmarks/track_continuity.py [--scenarios harsh forest] [--config FILE ...]
        [--runs 20] [--seed 3000] [--workers 2] [--match-radius-m 1.0]

Every --config (an onboard TOML, e.g. with [tracker] keys) is one row per scenario, after the defaults.
"""

from __future__ import annotations

import argparse
import multiprocessing
import sys
import time
from functools import partial
from pathlib import Path

import numpy as np

from pacnav_onboard.config.settings import OnboardConfig, load_config
from sim_bridge.continuity import Continuity, measure
from sim_bridge.metrics import wilson_interval
from sim_bridge.scenario import Scenario, load_scenario

ROOT = Path(__file__).resolve().parents[1]


def cell(scenario: Scenario, config: OnboardConfig, seeds: range, workers: int,
         match_radius_m: float) -> list[Continuity]:
    work = partial(measure, scenario=scenario, config=config, match_radius_m=match_radius_m)
    if workers <= 1:
        return [work(s) for s in seeds]
    with multiprocessing.get_context("spawn").Pool(min(workers, len(seeds))) as pool:
        return pool.map(work, seeds)


def row(scenario: str, label: str, runs: list[Continuity]) -> str:
    coverage = np.array([r.covered / r.visible for r in runs if r.visible])
    visible, covered = sum(r.visible for r in runs), sum(r.covered for r in runs)
    minutes = sum(r.drone_minutes for r in runs)
    swaps, fragmentations = sum(r.swaps for r in runs) / minutes, sum(r.fragmentations for r in runs) / minutes
    spread = coverage.std(ddof=1) if len(coverage) > 1 else 0.0
    ghosts = sum(r.ghost_ticks for r in runs) / max(sum(r.track_ticks for r in runs), 1)
    successes = sum(r.success for r in runs)
    lo, hi = wilson_interval(successes, len(runs))
    return (f"| {scenario} | {label} | {len(runs)} | {covered / visible:.1%} ± {spread:.1%} | "
            f"{swaps:.2f} | {fragmentations:.2f} | {ghosts:.1%} | {successes / len(runs):.0%} [{lo:.0%}, {hi:.0%}] | "
            f"{np.mean([r.arrived_fraction for r in runs]):.0%} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", nargs="+", default=["harsh", "forest"], help="names in config/scenarios")
    parser.add_argument("--config", nargs="*", type=Path, default=[], help="onboard TOML files, one row each")
    parser.add_argument("--runs", type=int, default=20, help="runs per row (default 20)")
    parser.add_argument("--seed", type=int, default=3000, help="first seed (default 3000: development seeds)")
    parser.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    parser.add_argument("--match-radius-m", type=float, default=1.0,
                        help="a track this close to a drone's true position is on it, m (default 1.0)")
    args = parser.parse_args()

    settings = [("default", OnboardConfig())] + [(path.stem, load_config(path)) for path in args.config]
    seeds = range(args.seed, args.seed + args.runs)
    lines = [f"{args.runs} runs per row, seeds {seeds[0]}–{seeds[-1]}, match radius {args.match_radius_m:g} m",
             "",
             "| scenario | tracker | runs | visible neighbours tracked (± sd over runs) | identity swaps per "
             "drone-minute | fragmentations per drone-minute | ghost tracks | success [95 % CI] | drones arrived |",
             "|---|---|---:|---:|---:|---:|---:|---|---:|"]
    for name in args.scenarios:
        scenario = load_scenario(ROOT / "config" / "scenarios" / f"{name}.toml")
        for label, config in settings:
            started = time.perf_counter()
            runs = cell(scenario, config, seeds, args.workers, args.match_radius_m)
            lines.append(row(name, label, runs))
            print(f"  {lines[-1]} ({time.perf_counter() - started:.0f} s)", file=sys.stderr, flush=True)
    print("\n".join(lines))


if __name__ == "__main__":
    main()
