"""`python -m sim_bridge.demo` (`make demo`): the full stack on a 6-drone forest. Six unmodified
`pacnav-onboard` services take off from the ground and fly emulated PX4 autopilots to the goal, seeing
each other and the trunks only through their simulated sensors on Zenoh (`pacnav-sim sitl --spawn` on
config/scenarios/demo.toml); about a minute in real time.

    python -m sim_bridge.demo [--seed S] [--out DIR] [--in-process]

`--in-process` flies the same scenario in the lock-step simulator instead: a few seconds once the
kernels are compiled; the first run on a machine (or after an edit) compiles them first, 20-40 s on
2 cores, and says so.
Exit status: the SITL's (0 when every process behaved), 2 for an invalid scenario.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

DEMO = Path(__file__).resolve().parents[1] / "config" / "scenarios" / "demo.toml"


def _summary(metrics: dict) -> str:
    run = metrics["per_run"][0]
    collisions = run["collisions"]
    head = (f"success in {run['time_to_goal_s']:.1f} s after take-off" if run["success"]
            else "arrived, but collided" if run["time_to_goal_s"] is not None
            else "the swarm did not all arrive")
    return (f"outcome: {head}; collisions {collisions['uav_uav']} UAV-UAV, {collisions['uav_tree']} UAV-tree; "
            f"min separation {run['min_separation_m']:.2f} m, min trunk clearance {run['min_tree_clearance_m']:.2f} m")


def _in_process(seed: int | None, out: Path) -> int:
    from pacnav_onboard.config.settings import OnboardConfig

    from .kernels import prepared
    from .metrics import summarize
    from .plots import plot_run
    from .runner import run_episode
    from .scenario import load_scenario

    scenario = load_scenario(DEMO)
    prepared(scenario, OnboardConfig())
    result = run_episode(scenario, seed)
    metrics = summarize([result.summary()], scenario.name, result.controller, result.seed, result.wall_time_s)
    out.mkdir(parents=True, exist_ok=True)
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2, allow_nan=False) + "\n")
    png = plot_run(result, out / "run.png")
    informed = ", ".join(f"uav{i + 1}" for i in result.world.informed.nonzero()[0])
    print(f"{scenario.name} in-process: {scenario.swarm.count} drones (informed: {informed}), "
          f"{len(result.world.forest)} trees, seed {result.seed}; {result.sim_time_s:.1f} s simulated in "
          f"{result.wall_time_s:.1f} s")
    print(_summary(metrics))
    print(f"picture: {png}\nmetrics: {out / 'metrics.json'}")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sim_bridge.demo", description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, help="seed (default: the scenario's)")
    parser.add_argument("--out", type=Path, default=Path("out/demo"), help="output directory, replaced by each demo (default: out/demo)")
    parser.add_argument("--in-process", action="store_true",
                        help="the lock-step simulator instead of the full stack: seconds, but the first run on a "
                             "machine compiles the kernels first (20-40 s on 2 cores)")
    args = parser.parse_args(argv)

    from pacnav_onboard.config.schema import SettingsError

    try:
        if args.in_process:
            return _in_process(args.seed, args.out)
        from .sitl import run_sitl

        print(f"PACNav full-stack demo: {DEMO.name}, one pacnav-onboard process per drone against emulated "
              f"PX4 autopilots; output in {args.out}", flush=True)
        code = run_sitl(DEMO, spawn=True, out_dir=args.out, seed=args.seed)
    except SettingsError as exc:
        print(exc, file=sys.stderr)
        return 2
    metrics_path = args.out / "metrics.json"
    if metrics_path.exists():
        print(_summary(json.loads(metrics_path.read_text())))
        print(f"picture: {args.out / 'run.png'}\nmetrics: {metrics_path}\n"
              f"services: {args.out}/uavN.log (configs {args.out}/uavN.toml), processes: {args.out / 'sitl.json'}")
    return code


if __name__ == "__main__":
    sys.exit(main())
