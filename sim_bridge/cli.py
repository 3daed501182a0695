"""`pacnav-sim`: the simulator's command line (docs/design.md §7).

    pacnav-sim run   --scenario FILE [--controller NAME] [--seed S] [--out DIR] [--force]
    pacnav-sim batch --scenario FILE --runs R [--controller NAME] [--seed S] --json FILE [--workers W | --scheduler URL] [--force]
    pacnav-sim sweep --scenario FILE --set KEY=V1,V2 [--set ...] --runs R [--out DIR] [--workers W | --scheduler URL]
    pacnav-sim sitl  --scenario FILE [--spawn] [--out DIR] [--force]
    pacnav-sim tune  --scenario FILE... --trials N --storage sqlite:///FILE.db [--controller NAME] [--out FILE]
    pacnav-sim replay FILE.mcap [--uav NAME] [--config OTHER.toml] [--out DIR]
    pacnav-sim plot FILE.mcap [--out FILE.png]
    pacnav-sim mcap-info FILE.mcap

`run`, `batch` and `sweep` fly the in-process simulator (batches and sweeps through `sim_bridge.executor`:
local processes or a Dask cluster, streamed to a results file a rerun resumes; Ctrl-C keeps the finished
runs); `sitl` runs the full stack (MAVLink bridge plus, with --spawn, one onboard service per drone);
`tune` searches the onboard config (`sim_bridge.tune`). `--config` gives the onboard config every drone
starts from.

Every argument and output path is checked before any work starts; an earlier run's results are never
overwritten without `--force` (`run` and `sitl` without `--out` pick a new directory).
Exit status: 0 done, 2 a bad argument, an output path that cannot be written, or an invalid
scenario/config file (one line per error, no traceback), 130 interrupted (Ctrl-C, SIGTERM).
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

from pacnav_onboard import code_revision
from pacnav_onboard.command_line import Parser, Version, count, seed, workers
from pacnav_onboard.config.settings import OnboardConfig, load_config
from pacnav_onboard.config.schema import SettingsError, to_mapping

from . import executor
from .executor import ResultsFile
from .metrics import describe_runs, summarize
from .runner import controller_name, run_episode
from .scenario import CONTROLLERS, Scenario, load_scenario

#: files a run leaves in its directory; one of them there means an earlier run's results
RUN_OUTPUTS = ("metrics.json", "run.png", "sitl.json")

EXAMPLES = {
    "run": """examples:
  pacnav-sim run --scenario config/scenarios/forest.toml                 # into a new out/forest-pacnav-seed<S>
  pacnav-sim run --scenario config/scenarios/dense.toml --controller boids --seed 7 --out out/dense-boids
  pacnav-sim run --scenario config/scenarios/forest.toml --out out/forest --force   # replace an earlier run""",
    "batch": """examples:
  pacnav-sim batch --scenario config/scenarios/forest.toml --runs 50 --workers 2 --json out/forest.json
  pacnav-sim batch --scenario config/scenarios/harsh.toml --runs 20 --seed 5000 --controller boids --json out/h.json""",
    "sweep": """examples:
  pacnav-sim sweep --scenario config/scenarios/small.toml --set swarm.count=5,10,20 --set swarm.informed=1,2,4 \\
      --runs 10 --workers 2 --out out/scaling
  pacnav-sim sweep --scenario config/scenarios/forest.toml --set controller.name=pacnav,boids --runs 50 \\
      --scheduler tcp://10.0.0.5:8786 --out out/forest-controllers""",
    "sitl": """examples:
  pacnav-sim sitl --scenario config/scenarios/small.toml --spawn --out out/sitl   # the whole stack, then exit
  pacnav-sim sitl --scenario config/scenarios/small.toml                         # vehicles only, until Ctrl-C""",
    "tune": """examples:
  pacnav-sim tune --scenario config/scenarios/harsh.toml --trials 40 --storage sqlite:///out/tune.db \\
      --workers 2 --out out/pacnav-harsh.toml
  pacnav-sim tune --scenario config/scenarios/dense.toml --controller boids --trials 15 \\
      --storage sqlite:///out/tune.db --out out/dense-boids.toml""",
    "replay": """examples:
  pacnav-sim run --scenario config/scenarios/small.toml --record out/small.mcap   # record a run first
  pacnav-sim replay out/small.mcap                                   # the same commands: the pipeline is deterministic
  pacnav-sim replay out/small.mcap --uav uav2 --config other.toml --out out/replay   # what other keys would do""",
    "plot": """examples:
  pacnav-sim plot out/small.mcap                                     # out/small.png
  pacnav-sim plot out/sitl/world.mcap --out out/sitl/world.png       # a SITL world (sitl --record out/sitl)""",
    "mcap-info": """examples:
  pacnav-sim mcap-info out/small.mcap
  pacnav-sim mcap-info out/sitl/uav1.mcap                            # one service's recording""",
}


SCHEDULER_HELP = ("Dask scheduler to fly the episodes on, e.g. tcp://10.0.0.5:8786 (default: "
                  "$DASK_SCHEDULER_ADDRESS if set, else local processes; see docs/scaling.md)")


def executor_flags(sub: Parser, results_default: str) -> None:
    """Where the episodes fly and the results file that streams them (`sim_bridge.executor`)."""
    sub.add_argument("--workers", type=workers, default=1, help="worker processes (default 1; 0 = all cores)")
    sub.add_argument("--scheduler", help=SCHEDULER_HELP)
    sub.add_argument("--results", type=Path,
                     help=f"episodes file (JSON lines) a rerun resumes from (default: {results_default})")
    sub.add_argument("--fresh", action="store_true", help="start the episodes file anew instead of resuming")


def _parser() -> Parser:
    parser = Parser(prog="pacnav-sim", description="PACNav forest simulator: one run, a Monte Carlo batch, the "
                    "full stack (SITL), or a search of the onboard config.",
                    epilog="Each command has its own help and examples: pacnav-sim COMMAND --help.")
    parser.add_argument("--version", action=Version)
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND", parser_class=Parser)

    def command(name: str, summary: str, description: str) -> Parser:
        return commands.add_parser(name, help=summary, description=description, epilog=EXAMPLES[name])

    def common(sub: Parser) -> None:
        sub.add_argument("--scenario", required=True, type=Path, help="scenario TOML file")
        sub.add_argument("--controller", choices=CONTROLLERS, help="override the scenario's [controller] name")
        sub.add_argument("--seed", type=seed, help="seed (of the first run), >= 0; default: the scenario's")
        sub.add_argument("--config", type=Path, help="onboard config TOML the drones start from (default: built-in)")

    force = "overwrite the results of an earlier run there"
    run = command("run", "one run: metrics.json and run.png",
                  "Fly one episode in the in-process simulator (lock-step, faster than real time) and write its "
                  "metrics (metrics.json) and picture (run.png).")
    common(run)
    run.add_argument("--out", type=Path, help="output directory (default: a new out/SCENARIO-CONTROLLER-seedS)")
    run.add_argument("--force", action="store_true", help=force)
    run.add_argument("--record", type=Path, help="also record the episode to this MCAP file (docs/recording.md)")

    batch = command("batch", "Monte Carlo: R runs with seeds S, S+1, ...; metrics JSON",
                    "Fly R episodes with seeds S, S+1, ... (in worker processes with --workers) and write the "
                    "batch's metrics: success rate with its Wilson interval, failure classes, per-run values.")
    common(batch)
    batch.add_argument("--runs", type=count, required=True, help="number of runs, >= 1")
    batch.add_argument("--json", type=Path, required=True, help="metrics JSON file to write")
    batch.add_argument("--quiet", action="store_true", help="no progress bar")
    batch.add_argument("--force", action="store_true", help="overwrite an existing --json file")
    executor_flags(batch, "the --json path with .episodes.jsonl")

    sweep = command("sweep", "every combination of --set values, R runs each: table and curves",
                    "Fly R episodes for every combination of the --set values (any scenario key), through the "
                    "same executor as batch, and write sweep.json, sweep.md (success with Wilson intervals, "
                    "time to goal) and sweep.png (success against each key).")
    common(sweep)
    sweep.add_argument("--set", dest="axes", action="append", required=True, metavar="KEY=V1,V2,...",
                       help="a scenario key and its values, e.g. swarm.count=5,10,20 (repeat for more keys)")
    sweep.add_argument("--runs", type=count, required=True, help="runs per combination (seeds S, S+1, ...)")
    sweep.add_argument("--out", type=Path, default=Path("out/sweep"),
                       help="directory for sweep.json, sweep.md, sweep.png (default out/sweep)")
    sweep.add_argument("--quiet", action="store_true", help="no progress bar")
    executor_flags(sweep, "episodes.jsonl in --out")

    sitl = command("sitl", "full stack: MAVLink bridge (+ --spawn: one service per drone)",
                   "Run the world in real time behind one emulated autopilot per drone and publish each drone's "
                   "sensors on Zenoh. With --spawn, start one pacnav-onboard service per drone, fly the episode "
                   "and write metrics.json, run.png and sitl.json; without it, serve services, MAVSDK or "
                   "MAVProxy started by hand until Ctrl-C.")
    sitl.add_argument("--scenario", required=True, type=Path, help="scenario TOML file")
    sitl.add_argument("--spawn", action="store_true", help="also start one pacnav-onboard service per drone")
    sitl.add_argument("--out", type=Path, help="output directory (default: a new out/sitl-SCENARIO-seedS)")
    sitl.add_argument("--seed", type=seed, help="seed, >= 0 (default: the scenario's)")
    sitl.add_argument("--config", type=Path, help="onboard config every service starts from (default: built-in)")
    sitl.add_argument("--flavour", choices=("px4", "ardupilot"), default="px4", help="emulated autopilot (default px4)")
    sitl.add_argument("--mavlink-signing", action="store_true",
                      help="MAVLink 2 signing: one key per vehicle, unsigned frames refused (docs/mavlink.md)")
    sitl.add_argument("--force", action="store_true", help=force)
    sitl.add_argument("--faults", type=Path, help="fault plan TOML to apply (docs/faults.md); needs --spawn")
    sitl.add_argument("--record", type=Path, metavar="DIR",
                      help="record the world (DIR/world.mcap) and every service (DIR/uavN.mcap)")
    sitl.add_argument("--foxglove", nargs="?", const="127.0.0.1:8765", metavar="HOST:PORT",
                      help="serve the whole swarm live to Foxglove (default 127.0.0.1:8765)")

    tune = command("tune", "search the controller's config keys (Optuna TPE), validate the best",
                   "Search the onboard config keys that declare a search range, for one controller, with "
                   "Optuna's seeded TPE sampler on training seeds; then fly the best trial and the defaults on "
                   "separate validation seeds and write the best as an onboard config. A second invocation "
                   "with the same --storage adds trials to the study.")
    tune.add_argument("--scenario", required=True, nargs="+", type=Path, help="scenario TOML file(s) to tune on")
    tune.add_argument("--controller", choices=CONTROLLERS, help="override the scenarios' [controller] name")
    tune.add_argument("--config", type=Path, help="onboard config the search starts from (default: built-in)")
    tune.add_argument("--trials", type=int, required=True, help="trials to add to the study")
    tune.add_argument("--storage", required=True, help="Optuna storage URL, e.g. sqlite:///out/tune.db")
    tune.add_argument("--study-name", help="default: the scenario names and the controller, e.g. dense-boids")
    tune.add_argument("--keys", nargs="+", help="search only these dotted keys, e.g. boids.cohesion_weight")
    tune.add_argument("--train-seeds", type=seed, default=3000, help="first training seed (default 3000)")
    tune.add_argument("--runs-per-trial", type=int, default=4, help="runs per scenario and trial (default 4)")
    tune.add_argument("--validation-seed", type=seed, default=5000, help="first validation seed (default 5000)")
    tune.add_argument("--validation-runs", type=int, default=20, help="validation runs per scenario (default 20)")
    tune.add_argument("--sampler-seed", type=seed, default=0, help="seed of the TPE sampler (default 0)")
    tune.add_argument("--workers", type=int, default=1, help="worker processes (default 1; 0 = all cores)")
    tune.add_argument("--scheduler", help=SCHEDULER_HELP)
    tune.add_argument("--out", type=Path, default=Path("out/best.toml"), help="best config (default out/best.toml)")

    replay = command("replay", "feed a recording's inputs through a fresh pipeline, compare",
                     "Rebuild each recorded drone's pipeline from the config in the file, feed it the recorded "
                     "inputs and compare its commands and targets with the recorded ones (docs/recording.md).")
    replay.add_argument("file", type=Path, help="MCAP recording (pacnav-sim run --record, pacnav-onboard --record)")
    replay.add_argument("--uav", action="append", help="replay only this drone (repeatable; default: all)")
    replay.add_argument("--config", type=Path, help="replace these keys of the recorded config (TOML)")
    replay.add_argument("--out", type=Path, help="write the replayed flight as DIR/replay.mcap and DIR/replay.png")

    plot = command("plot", "the run plot of a recorded pacnav-sim run or SITL world",
                   "Draw the run plot (trajectories, trunks, goal, who followed whom) from a recording that has "
                   "the world in it.")
    plot.add_argument("file", type=Path, help="MCAP recording with the world (run --record, sitl --record)")
    plot.add_argument("--out", type=Path, help="PNG to write (default: next to the recording)")

    info = command("mcap-info", "message count and rate per channel of a recording",
                   "List each channel of a recording with its message count and rate, and say whether the file "
                   "was closed.")
    info.add_argument("file", type=Path, help="MCAP recording")
    return parser


def _load(args) -> tuple[Scenario, OnboardConfig]:
    scenario = load_scenario(args.scenario)
    config = load_config(args.config) if args.config else OnboardConfig()
    return scenario, config


def _usage_error(args, message: str) -> SettingsError:
    return SettingsError([message], f"pacnav-sim {args.command}")


def _writable(args, flag: str, directory: Path) -> None:
    """`directory` exists or can be created, and files can be written in it."""
    existing = directory
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        raise _usage_error(args, f"{flag} {directory}: {existing} is a file, so the directory cannot be created")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise _usage_error(args, f"{flag} {directory}: {existing} is not writable")


def _holds_a_run(directory: Path) -> list[str]:
    return [name for name in RUN_OUTPUTS if (directory / name).exists()]


def output_dir(args, flag: str, directory: Path | None, default: Path) -> Path:
    """The directory a run writes into, checked before the run: `directory` (an error if it is a file,
    cannot be written, or holds an earlier run's results without --force), else the first of `default`,
    `default-2`, `default-3`, ... that holds no run."""
    if directory is None:
        directory, k = default, 1
        while _holds_a_run(directory):
            k += 1
            directory = default.with_name(f"{default.name}-{k}")
    elif directory.exists() and not directory.is_dir():
        raise _usage_error(args, f"{flag} {directory}: is a file, not a directory")
    elif _holds_a_run(directory) and not args.force:
        raise _usage_error(args, f"{flag} {directory}: holds an earlier run ({', '.join(_holds_a_run(directory))}); "
                                 "choose another directory, or add --force to overwrite it")
    _writable(args, flag, directory)
    return directory


def output_file(args, flag: str, path: Path, *, force: bool) -> Path:
    """A file the command will write, checked before the work: not a directory, writable, and not an
    existing file unless `force`."""
    if path.is_dir():
        raise _usage_error(args, f"{flag} {path}: is a directory; give a file name, e.g. {path / 'metrics.json'}")
    if path.exists() and not force:
        raise _usage_error(args, f"{flag} {path}: exists (an earlier result); choose another name, or add "
                                 "--force to overwrite it")
    _writable(args, flag, path.parent)
    return path


def _write_json(path: Path, data: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=2, allow_nan=False) + "\n")


def _describe(metrics: dict, args, scenario: Scenario, config: OnboardConfig) -> dict:
    """The metrics with what produced them (`metrics.describe_runs`)."""
    return describe_runs(metrics, scenario_file=str(args.scenario), scenario=to_mapping(scenario),
                         config=to_mapping(config), code=code_revision())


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
    from .kernels import prepared
    from .plots import plot_run   # matplotlib only when a picture is drawn

    scenario, config = _load(args)
    controller = controller_name(scenario, args.controller, config)
    run_seed = scenario.seed if args.seed is None else args.seed
    out = output_dir(args, "--out", args.out, Path("out") / f"{scenario.name}-{controller}-seed{run_seed}")
    prepared(scenario, config, controller)
    started = time.perf_counter()
    result = run_episode(scenario, run_seed, controller, config, record=args.record)
    metrics = summarize([result.summary()], scenario.name, result.controller, result.seed,
                        time.perf_counter() - started)
    _write_json(out / "metrics.json", _describe(metrics, args, scenario, config))
    png = plot_run(result, out / "run.png")
    print(_headline(metrics))
    print(_failure_line(metrics))
    print(f"wrote {out / 'metrics.json'} and {png}" + (f"; recorded {args.record}" if args.record else ""))
    return 0


def cmd_batch(args) -> int:
    from .kernels import prepared

    scenario, config = _load(args)
    results_path = args.results or args.json.with_suffix(".episodes.jsonl")
    # a rerun that resumes its episodes file rewrites the summary it wrote before
    output_file(args, "--json", args.json, force=args.force or (results_path.exists() and not args.fresh))
    seed = scenario.seed if args.seed is None else args.seed
    results = ResultsFile(results_path, args.fresh)
    prepared(scenario, config, args.controller)   # once here: the workers load the cache
    episodes = executor.batch(scenario, args.runs, seed, args.controller, config)
    outcome = executor.execute(episodes, executor.backend(args.workers, args.scheduler), results,
                               not args.quiet, f"{scenario.name}/{episodes[0].controller}")
    metrics = _describe(executor.report(outcome, seed), args, scenario, config)
    _write_json(args.json, metrics)
    if outcome.interrupted:
        return _interrupted(outcome, f"wrote {args.json} (partial)", results)
    print(_headline(metrics))
    print(_failure_line(metrics))
    print(f"wrote {args.json} ({results.path}: one line per episode)")
    return 0


def cmd_sweep(args) -> int:
    from . import sweep   # matplotlib only when a sweep is drawn
    from .kernels import prepared

    scenario, config = _load(args)
    axes = [sweep.parse_axis(text) for text in args.axes]
    seed = scenario.seed if args.seed is None else args.seed
    grid, episodes = sweep.sweep_episodes(scenario, axes, args.runs, seed, args.controller, config)
    # every kernel loaded before the first episode, as for batch: a Ctrl-C that lands while numba loads
    # one from its cache mid-run can crash the process
    prepared(scenario, config, args.controller)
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

    scenario = load_scenario(args.scenario)
    config = load_config(args.config) if args.config else None
    run_seed = scenario.seed if args.seed is None else args.seed
    out = output_dir(args, "--out", args.out, Path("out") / f"sitl-{scenario.name}-seed{run_seed}")
    faults = None
    if args.faults is not None:
        from .faults.plan import load_plan
        from .world import uav_name

        if not args.spawn:
            print("pacnav-sim sitl: --faults needs --spawn (the faults act on the services it starts)", file=sys.stderr)
            return 2
        faults = load_plan(args.faults, [uav_name(k) for k in range(scenario.swarm.count)])
    return int(run_sitl(args.scenario, args.spawn, out, flavour=Flavour(args.flavour), config=config,
                        seed=args.seed, mavlink_signing=args.mavlink_signing, faults=faults,
                        record_dir=args.record, foxglove=args.foxglove) or 0)


def cmd_tune(args) -> int:
    from .tune import run_tune   # optuna only when tuning

    if args.out.is_dir():
        raise _usage_error(args, f"--out {args.out}: is a directory; give the file for the best config, e.g. "
                                 f"{args.out / 'best.toml'}")
    _writable(args, "--out", args.out.parent)
    return run_tune(args)


def _read(path: Path):
    from drivers.recording.reading import read_recording

    recording = read_recording(path)
    if not recording.complete:
        print(f"{path}: not closed ({recording.error or 'ends early'}): read up to its last complete chunk",
              file=sys.stderr)
    return recording


def cmd_replay(args) -> int:
    from pacnav_onboard.config.schema import read_toml

    from .replay import plot_replay, replay, report

    recording = _read(args.file)
    uavs = args.uav or recording.uavs()
    unknown = sorted(set(uavs) - set(recording.uavs()))
    if unknown or not uavs:
        print(f"pacnav-sim replay: {args.file} records {', '.join(recording.uavs()) or 'no pipeline'}; "
              f"not {', '.join(unknown)}", file=sys.stderr)
        return 2
    overrides = read_toml(args.config) if args.config else None
    out = None if args.out is None else args.out / "replay.mcap"
    results = replay(recording, uavs, overrides, out)
    for line in report(results):
        print(line)
    if args.out is not None:
        png = plot_replay(results, args.out / "replay.png")
        print(f"wrote {out} and {png}")
    return 0


def cmd_plot(args) -> int:
    from .flight_recording import WORLD_METADATA, load_run
    from .plots import plot_run

    recording = _read(args.file)
    if WORLD_METADATA not in recording.metadata:
        print(f"pacnav-sim plot: {args.file} has no world (record with pacnav-sim run --record or sitl --record)",
              file=sys.stderr)
        return 2
    png = plot_run(load_run(recording), args.out or args.file.with_suffix(".png"))
    print(f"wrote {png}")
    return 0


def cmd_mcap_info(args) -> int:
    from drivers.recording.reading import channel_stats

    recording = _read(args.file)
    stats = channel_stats(recording)
    width = max((len(s.topic) for s in stats), default=5)
    print(f"{args.file}: {len(recording.messages)} messages on {len(stats)} channels, "
          f"{'complete' if recording.complete else 'cut short'}; metadata: {', '.join(recording.metadata) or 'none'}")
    print(f"{'topic':<{width}}  {'schema':<26} {'encoding':<9} {'messages':>9} {'rate Hz':>8}")
    for s in stats:
        print(f"{s.topic:<{width}}  {s.schema_name:<26} {s.message_encoding:<9} {s.count:>9} {s.rate_hz:>8.2f}")
    return 0


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    command = {"run": cmd_run, "batch": cmd_batch, "sweep": cmd_sweep, "sitl": cmd_sitl, "tune": cmd_tune,
               "replay": cmd_replay, "plot": cmd_plot, "mcap-info": cmd_mcap_info}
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
