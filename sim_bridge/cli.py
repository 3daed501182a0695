"""`pacnav-sim`: the simulator's command line (docs/design.md §7).

    pacnav-sim run   --scenario FILE [--controller NAME] [--seed S] [--out DIR]
    pacnav-sim batch --scenario FILE --runs R [--controller NAME] [--seed S] --json FILE [--workers W | --scheduler URL]
    pacnav-sim sweep --scenario FILE --set KEY=V1,V2 [--set ...] --runs R [--out DIR] [--workers W | --scheduler URL]
    pacnav-sim sitl  --scenario FILE [--spawn] [--out DIR]
    pacnav-sim tune  --scenario FILE... --trials N --storage sqlite:///FILE.db [--controller NAME] [--out FILE]

`run`, `batch` and `sweep` fly the in-process simulator (batches and sweeps through `sim_bridge.executor`:
local processes or a Dask cluster, streamed to a results file a rerun resumes, Ctrl-C keeps the finished
runs and exits 130); `sitl` runs the full stack (MAVLink bridge plus, with
--spawn, one onboard service per drone); `tune` searches the onboard config (`sim_bridge.tune`). `--config` gives the onboard config every drone starts from.
Exit status: 0 done, 2 bad arguments or an invalid scenario/config file, 130 interrupted (Ctrl-C, SIGTERM).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from pacnav_onboard.config.settings import OnboardConfig, load_config
from pacnav_onboard.config.schema import SettingsError

from . import executor
from .executor import ResultsFile
from .metrics import summarize
from .runner import run_episode
from .scenario import CONTROLLERS, Scenario, load_scenario


SCHEDULER_HELP = ("Dask scheduler to fly the episodes on, e.g. tcp://10.0.0.5:8786 (default: "
                  "$DASK_SCHEDULER_ADDRESS if set, else local processes; see docs/scaling.md)")


def executor_flags(sub: argparse.ArgumentParser, results_default: str) -> None:
    """Where the episodes fly and the results file that streams them (`sim_bridge.executor`)."""
    sub.add_argument("--workers", type=int, default=1, help="worker processes (default 1; 0 = all cores)")
    sub.add_argument("--scheduler", help=SCHEDULER_HELP)
    sub.add_argument("--results", type=Path,
                     help=f"episodes file (JSON lines) a rerun resumes from (default: {results_default})")
    sub.add_argument("--fresh", action="store_true", help="start the episodes file anew instead of resuming")


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="pacnav-sim", description="PACNav forest simulator")
    commands = parser.add_subparsers(dest="command", required=True)

    def common(sub: argparse.ArgumentParser) -> None:
        sub.add_argument("--scenario", required=True, type=Path, help="scenario TOML file")
        sub.add_argument("--controller", choices=CONTROLLERS, help="override the scenario's [controller] name")
        sub.add_argument("--seed", type=int, help="seed (of the first run); default: the scenario's")
        sub.add_argument("--config", type=Path, help="onboard config TOML the drones start from (default: built-in)")

    run = commands.add_parser("run", help="one run: metrics.json and run.png in --out")
    common(run)
    run.add_argument("--out", type=Path, default=Path("out"), help="output directory (default: out)")

    batch = commands.add_parser("batch", help="Monte Carlo: R runs with seeds S, S+1, ...; metrics JSON")
    common(batch)
    batch.add_argument("--runs", type=int, required=True, help="number of runs")
    batch.add_argument("--json", type=Path, required=True, help="metrics JSON file to write")
    batch.add_argument("--quiet", action="store_true", help="no progress bar")
    executor_flags(batch, "the --json path with .episodes.jsonl")

    sweep = commands.add_parser("sweep", help="every combination of --set values, R runs each: table and curves")
    common(sweep)
    sweep.add_argument("--set", dest="axes", action="append", required=True, metavar="KEY=V1,V2,...",
                       help="a scenario key and its values, e.g. swarm.count=5,10,20 (repeat for more keys)")
    sweep.add_argument("--runs", type=int, required=True, help="runs per combination (seeds S, S+1, ...)")
    sweep.add_argument("--out", type=Path, default=Path("out/sweep"),
                       help="directory for sweep.json, sweep.md, sweep.png (default out/sweep)")
    sweep.add_argument("--quiet", action="store_true", help="no progress bar")
    executor_flags(sweep, "episodes.jsonl in --out")

    sitl = commands.add_parser("sitl", help="full stack: MAVLink bridge (+ --spawn: one service per drone)")
    sitl.add_argument("--scenario", required=True, type=Path, help="scenario TOML file")
    sitl.add_argument("--spawn", action="store_true", help="also start one pacnav-onboard service per drone")
    sitl.add_argument("--out", type=Path, default=Path("out"), help="output directory (default: out)")
    sitl.add_argument("--seed", type=int, help="seed (default: the scenario's)")
    sitl.add_argument("--config", type=Path, help="onboard config every service starts from (default: built-in)")
    sitl.add_argument("--flavour", choices=("px4", "ardupilot"), default="px4", help="emulated autopilot (default px4)")

    tune = commands.add_parser("tune", help="search the controller's config keys (Optuna TPE), validate the best")
    tune.add_argument("--scenario", required=True, nargs="+", type=Path, help="scenario TOML file(s) to tune on")
    tune.add_argument("--controller", choices=CONTROLLERS, help="override the scenarios' [controller] name")
    tune.add_argument("--config", type=Path, help="onboard config the search starts from (default: built-in)")
    tune.add_argument("--trials", type=int, required=True, help="trials to add to the study")
    tune.add_argument("--storage", required=True, help="Optuna storage URL, e.g. sqlite:///out/tune.db")
    tune.add_argument("--study-name", help="default: the scenario names and the controller, e.g. dense-boids")
    tune.add_argument("--keys", nargs="+", help="search only these dotted keys, e.g. boids.cohesion_weight")
    tune.add_argument("--train-seeds", type=int, default=3000, help="first training seed (default 3000)")
    tune.add_argument("--runs-per-trial", type=int, default=4, help="runs per scenario and trial (default 4)")
    tune.add_argument("--validation-seed", type=int, default=5000, help="first validation seed (default 5000)")
    tune.add_argument("--validation-runs", type=int, default=20, help="validation runs per scenario (default 20)")
    tune.add_argument("--sampler-seed", type=int, default=0, help="seed of the TPE sampler (default 0)")
    tune.add_argument("--workers", type=int, default=1, help="worker processes (default 1; 0 = all cores)")
    tune.add_argument("--scheduler", help=SCHEDULER_HELP)
    tune.add_argument("--out", type=Path, default=Path("out/best.toml"), help="best config (default out/best.toml)")
    return parser


def _load(args) -> tuple[Scenario, OnboardConfig]:
    scenario = load_scenario(args.scenario)
    config = load_config(args.config) if args.config else OnboardConfig()
    return scenario, config


def _write_json(path: Path, data: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=2, allow_nan=False) + "\n")


def _headline(metrics: dict) -> str:
    ci = metrics["success_ci95"]
    ttg = metrics["time_to_goal_s"]
    return (f"{metrics['scenario']} / {metrics['controller']}: success {metrics['success_rate']:.0%} "
            f"[{ci[0]:.0%}, {ci[1]:.0%}] of {metrics['runs']}, time to goal "
            f"{'-' if ttg is None else format(ttg['median'], '.1f') + ' s'}, collisions "
            f"{metrics['collisions']['uav_uav']} UAV-UAV / {metrics['collisions']['uav_tree']} UAV-tree, "
            f"real-time factor {metrics['realtime_factor']:.1f}")


def _failure_line(metrics: dict) -> str:
    """Why runs failed (counts per `metrics.FAILURE_CLASSES`), how many drones arrived, and the
    per-drone tallies."""
    failures = ", ".join(f"{name} {count}" for name, count in metrics["failures"].items())
    no_track = metrics["time_fraction"].get("no_track", 0.0)
    return (f"  failed runs by class: {failures}; drones arrived {metrics['arrived_fraction']:.0%} (mean per run); "
            f"no confirmed track {no_track:.1%} of drone time; "
            f"per drone-minute: target losses {metrics['target_losses_per_uav_min']:.2f}, switches forced by "
            f"the target's track ending {metrics['forced_switches_per_uav_min']:.2f} of "
            f"{metrics['target_switches_per_uav_min']:.2f}")


def cmd_run(args) -> int:
    from .plots import plot_run   # matplotlib only when a picture is drawn

    scenario, config = _load(args)
    started = time.perf_counter()
    result = run_episode(scenario, args.seed, args.controller, config)
    metrics = summarize([result.summary()], scenario.name, result.controller, result.seed,
                        time.perf_counter() - started)
    _write_json(args.out / "metrics.json", metrics)
    png = plot_run(result, args.out / "run.png")
    print(_headline(metrics))
    print(_failure_line(metrics))
    print(f"wrote {args.out / 'metrics.json'} and {png}")
    return 0


def cmd_batch(args) -> int:
    if args.runs < 1:
        print("pacnav-sim batch: --runs must be >= 1", file=sys.stderr)
        return 2
    scenario, config = _load(args)
    seed = scenario.seed if args.seed is None else args.seed
    results = ResultsFile(args.results or args.json.with_suffix(".episodes.jsonl"), args.fresh)
    episodes = executor.batch(scenario, args.runs, seed, args.controller, config)
    outcome = executor.execute(episodes, executor.backend(args.workers, args.scheduler), results,
                               not args.quiet, f"{scenario.name}/{episodes[0].controller}")
    metrics = executor.report(outcome, seed)
    _write_json(args.json, metrics)
    if outcome.interrupted:
        return _interrupted(outcome, f"wrote {args.json} (partial)", results)
    print(_headline(metrics))
    print(_failure_line(metrics))
    print(f"wrote {args.json} ({results.path}: one line per episode)")
    return 0


def cmd_sweep(args) -> int:
    from . import sweep   # matplotlib only when a sweep is drawn

    if args.runs < 1:
        print("pacnav-sim sweep: --runs must be >= 1", file=sys.stderr)
        return 2
    scenario, config = _load(args)
    axes = [sweep.parse_axis(text) for text in args.axes]
    seed = scenario.seed if args.seed is None else args.seed
    grid, episodes = sweep.sweep_episodes(scenario, axes, args.runs, seed, args.controller, config)
    results = ResultsFile(args.results or args.out / "episodes.jsonl", args.fresh)
    outcome = executor.execute(episodes, executor.backend(args.workers, args.scheduler), results,
                               not args.quiet, f"sweep {scenario.name}")
    flown = "" if any(a.key == "controller.name" for a in axes) else f" / {episodes[0].controller}"
    title = (f"{scenario.name}{flown}: {args.runs} runs per cell, seeds "
             f"{seed}-{seed + args.runs - 1}")
    written = sweep.write(sweep.cell_metrics(outcome, grid, seed), axes, args.out, title, outcome.interrupted)
    if outcome.interrupted:
        return _interrupted(outcome, f"wrote {', '.join(map(str, written))} (partial)", results)
    print((args.out / "sweep.md").read_text(), end="")
    print(f"wrote {', '.join(map(str, written))} ({results.path}: one line per episode)")
    return 0


def _interrupted(outcome: executor.Outcome, wrote: str, results: ResultsFile) -> int:
    print(f"interrupted: {outcome.finished_of()}; {wrote}; the same command resumes from {results.path}",
          file=sys.stderr)
    return 130


def cmd_sitl(args) -> int:
    from drivers.autopilot import Flavour

    from .sitl import run_sitl   # the full-stack bridge; imported only when asked for

    config = load_config(args.config) if args.config else None
    return int(run_sitl(args.scenario, args.spawn, args.out, flavour=Flavour(args.flavour), config=config,
                        seed=args.seed) or 0)


def cmd_tune(args) -> int:
    from .tune import run_tune   # optuna only when tuning

    return run_tune(args)


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    command = {"run": cmd_run, "batch": cmd_batch, "sweep": cmd_sweep, "sitl": cmd_sitl, "tune": cmd_tune}
    if args.command not in ("batch", "sweep", "tune"):
        return _guarded(command[args.command], args)
    with executor.interrupt_on_sigterm():
        status = _guarded(command[args.command], args)
    if status == 130 and argv is None:
        # Interrupted on the command line: everything is written and closed. The interpreter's teardown
        # (freeing the compiled kernels) would take another second or two; the user asked to stop now.
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(status)
    return status


def _guarded(command, args) -> int:
    try:
        return command(args)
    except SettingsError as exc:
        print(exc, file=sys.stderr)
        return 2
    except KeyboardInterrupt:   # before or after the episodes, which `executor.execute` interrupts itself
        print(f"pacnav-sim {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
