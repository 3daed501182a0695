"""The README's results grid: pacnav and 3 baselines × open/forest/dense (10 drones) and harsh (its 8
drones, worse sensors) × 1, 2, 4 informed drones.

Anonymous detections throughout. Prints a Markdown table of success rate (95 % Wilson interval), the
mean fraction of drones that arrived, the failed runs per class (`sim_bridge.metrics.FAILURE_CLASSES`),
median time to goal over the successful runs, collisions and the minimum separation; each cell's
metrics JSON is kept in --out, and --reuse skips cells already there (a long grid can resume, and a
subset chosen with --scenarios/--informed/--controllers can be re-run without --reuse).
With pacnav and a baseline among the controllers it also prints, per cell, PACNav against each
baseline on the same seeds (`sim_bridge.metrics.compare_paired`).

    .venv/bin/python benchmarks/results_table.py [--runs R] [--workers W] [--seed S] [--out DIR] [--reuse]
        [--scenarios NAME ...] [--informed K ...] [--controllers NAME ...]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

from pacnav_onboard.core.planning.navigators import NAVIGATORS
from sim_bridge.metrics import FAILURE_CLASSES, METRICS_KEYS, compare_paired
from sim_bridge.executor import run_batch
from sim_bridge.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = {"open": 10, "forest": 10, "dense": 10, "harsh": 8}   # name → drones
INFORMED = (1, 2, 4)
CONTROLLERS = tuple(NAVIGATORS)


def cell(scenario_name: str, informed: int, controller: str, args) -> dict:
    path = args.out / f"{scenario_name}-{informed}informed-{controller}.json"
    if args.reuse and path.exists():
        metrics = json.loads(path.read_text())
        # with every key of the current metrics JSON: cells written before a key was added are re-run
        if metrics["runs"] == args.runs and metrics["seed"] == args.seed and set(METRICS_KEYS) <= set(metrics):
            return metrics
    base = load_scenario(ROOT / "config" / "scenarios" / f"{scenario_name}.toml")
    detections = dataclasses.replace(base.sensors.detections, ids=False)
    scenario = dataclasses.replace(
        base, swarm=dataclasses.replace(base.swarm, count=SCENARIOS[scenario_name], informed=informed),
        sensors=dataclasses.replace(base.sensors, detections=detections))
    started = time.perf_counter()
    metrics = run_batch(scenario, args.runs, args.seed, controller, workers=args.workers, progress=False)
    print(f"  {scenario_name:6s} {informed} informed {controller:8s} success {metrics['success_rate']:.0%} "
          f"({time.perf_counter() - started:.0f} s)", file=sys.stderr, flush=True)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(metrics, indent=2) + "\n")
    return metrics


def row(scenario_name: str, informed: int, metrics: dict) -> str:
    lo, hi = metrics["success_ci95"]
    ttg = metrics["time_to_goal_s"]
    sep = metrics["min_separation_m"]
    c = metrics["collisions"]
    failures = " / ".join(str(metrics["failures"][name]) for name in FAILURE_CLASSES)
    return (f"| {scenario_name} | {SCENARIOS[scenario_name]} | {informed} | {metrics['controller']} | "
            f"{metrics['success_rate']:.0%} [{lo:.0%}, {hi:.0%}] | {metrics['arrived_fraction']:.0%} | {failures} | "
            f"{'–' if ttg is None else format(ttg['median'], '.0f') + ' s'} | "
            f"{c['uav_uav']} / {c['uav_tree']} | {'–' if sep is None else format(sep, '.2f') + ' m'} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=50, help="runs per cell (default 50)")
    parser.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    # Seeds 1000–1002 tuned the baselines' weights ([boids], [couzin] in pacnav_onboard/config/settings.py):
    # the table uses other ones.
    parser.add_argument("--seed", type=int, default=2000, help="first seed of every cell (default 2000)")
    parser.add_argument("--out", type=Path, default=ROOT / "out" / "results", help="per-cell metrics JSON")
    parser.add_argument("--reuse", action="store_true", help="keep cells already computed with these runs/seed")
    parser.add_argument("--scenarios", nargs="+", default=list(SCENARIOS), choices=list(SCENARIOS))
    parser.add_argument("--informed", nargs="+", type=int, default=list(INFORMED))
    parser.add_argument("--controllers", nargs="+", default=list(CONTROLLERS), choices=CONTROLLERS)
    args = parser.parse_args()

    lines = [f"{args.runs} runs per cell, seeds {args.seed}–{args.seed + args.runs - 1}, anonymous detections",
             "",
             "| scenario | drones | informed | controller | success [95 % CI] | drones arrived | failed: "
             f"{' / '.join(FAILURE_CLASSES)} | median time to goal | collisions UAV–UAV / UAV–tree | min separation |",
             "|---|---:|---:|---|---|---:|---:|---:|---:|---:|"]
    cells = {(s, k, c): cell(s, k, c, args)
             for s in args.scenarios for k in args.informed for c in args.controllers}
    lines += [row(s, k, metrics) for (s, k, _), metrics in cells.items()]
    baselines = [c for c in args.controllers if c != "pacnav"]
    if "pacnav" in args.controllers and baselines:
        lines += ["", "PACNav against each baseline on the same seeds (level/ahead/behind: Wilson intervals; "
                  "McNemar: exact, on the seeds only one brought in)", "",
                  "| scenario | informed | against | seeds only PACNav / only it | McNemar p | PACNav is | "
                  "both arrived: PACNav sooner / later | median difference in time to goal |",
                  "|---|---:|---|---:|---:|---|---:|---:|"]
        for s in args.scenarios:
            for k in args.informed:
                for c in baselines:
                    lines.append(paired_row(s, k, c, compare_paired(cells[s, k, "pacnav"]["per_run"],
                                                                    cells[s, k, c]["per_run"])))
    print("\n".join(lines))


def paired_row(scenario_name: str, informed: int, baseline: str, p) -> str:
    median = "–" if p.median_difference_s is None else f"{p.median_difference_s:+.0f} s"
    return (f"| {scenario_name} | {informed} | {baseline} | {len(p.only_a)} / {len(p.only_b)} | {p.mcnemar_p:.2f} | "
            f"{p.verdict} | {p.a_sooner} / {p.b_sooner} | {median} |")


if __name__ == "__main__":
    main()
