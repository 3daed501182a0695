"""`python -m sim_bridge.demo`: one run of the default `forest` scenario, its outcome and its picture.

    python -m sim_bridge.demo [--seed S] [--controller NAME] [--out DIR]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .plots import plot_run
from .runner import run_episode
from .scenario import CONTROLLERS, load_scenario

FOREST = Path(__file__).resolve().parents[1] / "config" / "scenarios" / "forest.toml"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sim_bridge.demo", description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--controller", choices=CONTROLLERS, default="pacnav")
    parser.add_argument("--out", type=Path, default=Path("out/demo"))
    args = parser.parse_args(argv)

    scenario = load_scenario(FOREST)
    result = run_episode(scenario, args.seed, args.controller)
    o = result.outcome
    informed = ", ".join(str(i) for i in result.world.informed.nonzero()[0])
    print(f"{scenario.name}: {scenario.swarm.count} drones (informed: {informed}), {len(result.world.forest)} trees, "
          f"controller {result.controller}, seed {result.seed}")
    if o.success:
        print(f"  success: the whole swarm within {result.arrival_radius_m:.1f} m of the goal "
              f"after {o.time_to_goal_s:.1f} s")
    else:
        reason = "collision" if o.collisions else f"not all drones arrived within {scenario.run.timeout_s:.0f} s"
        print(f"  failed: {reason}")
    print(f"  collisions: {o.uav_uav} UAV-UAV, {o.uav_tree} UAV-tree; min separation {o.min_separation_m:.2f} m, "
          f"min trunk clearance {o.min_tree_clearance_m:.2f} m")
    print(f"  {result.sim_time_s:.1f} s simulated in {result.wall_time_s:.1f} s "
          f"({result.sim_time_s / result.wall_time_s:.0f}x real time)")
    print(f"  picture: {plot_run(result, args.out / 'run.png')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
