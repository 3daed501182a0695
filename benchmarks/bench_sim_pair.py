"""Two versions of the simulator against each other, on one machine at the same time: what a change did to
the speed of `run_episode`, when the machine's own speed drifts more than the change.

Each version is a checkout (`--before` and `--after`, e.g. a `git worktree` of the commit before the
change, and this one). One long-lived process per version and swarm size imports that checkout, loads
the kernels and flies a short episode; then the two fly the same episode (`forest`, each seed of
`--seeds`, cut at `--max-sim-s`) in turn, before-after then after-before, `--rounds` times. Within a
pair the two ran seconds apart, so the ratio of their speeds is the change's, and the spread of the ratios
over the pairs is the machine's. Prints, per size, the median real-time factor on CPU time of each
version and the median and quartiles of the pairs' ratios (after / before: above 1 is faster).

    git worktree add /tmp/before HEAD~1
    .venv/bin/python benchmarks/bench_sim_pair.py --before /tmp/before --after . [--counts 10 100]
                     [--rounds R] [--seeds 0 1] [--max-sim-s S]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve()


def serve(root: Path, count: int, max_sim_s: float) -> None:
    """Worker: fly the episode of each seed read from stdin, print its simulated and CPU seconds."""
    sys.path[:0] = [str(root), str(root / "benchmarks")]
    import bench_sim   # of that checkout, with its imports
    from sim_bridge import runner
    from sim_bridge.scenario import load_scenario

    scenario = bench_sim.cut(load_scenario(root / "config" / "scenarios" / "forest.toml"), count, max_sim_s)
    bench_sim.warm_up(scenario, 0)
    print("ready", flush=True)
    for line in sys.stdin:
        started = time.process_time()
        result = runner.run_episode(scenario, int(line))
        print(result.sim_time_s, time.process_time() - started, flush=True)


class Version:
    """A worker process of one checkout."""

    def __init__(self, root: Path, count: int, max_sim_s: float) -> None:
        # PYTHONPATH first: the checkout's packages, not the ones installed in the environment
        env = {**os.environ, "PYTHONPATH": str(root), "OMP_NUM_THREADS": "1"}
        self.process = subprocess.Popen([sys.executable, str(HERE), "--serve", str(root), str(count), str(max_sim_s)],
                                        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env, cwd=root)
        if self.process.stdout.readline().strip() != "ready":
            raise SystemExit(f"{root}: the worker did not start (run it alone to see why)")

    def fly(self, seed: int) -> float:
        """Real-time factor on CPU time of one episode."""
        self.process.stdin.write(f"{seed}\n")
        self.process.stdin.flush()
        sim_s, cpu_s = map(float, self.process.stdout.readline().split())
        return sim_s / cpu_s

    def close(self) -> None:
        self.process.stdin.close()
        self.process.wait()


def compare(before: Path, after: Path, count: int, rounds: int, seeds: list[int], max_sim_s: float) -> tuple:
    versions = {"before": Version(before, count, max_sim_s), "after": Version(after, count, max_sim_s)}
    speeds: dict[str, list[float]] = {"before": [], "after": []}
    ratios = []
    try:
        for r in range(rounds):
            for seed in seeds:
                order = ("before", "after") if r % 2 == 0 else ("after", "before")
                pair = {name: versions[name].fly(seed) for name in order}
                for name, speed in pair.items():
                    speeds[name].append(speed)
                ratios.append(pair["after"] / pair["before"])
    finally:
        for version in versions.values():
            version.close()
    quartiles = statistics.quantiles(ratios, n=4) if len(ratios) > 1 else [ratios[0]] * 3
    return (len(ratios), statistics.median(speeds["before"]), statistics.median(speeds["after"]),
            statistics.median(ratios), quartiles[0], quartiles[2])


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "--serve":
        serve(Path(sys.argv[2]), int(sys.argv[3]), float(sys.argv[4]))
        return
    parser = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    parser.add_argument("--before", type=Path, required=True, help="checkout of the version before the change")
    parser.add_argument("--after", type=Path, required=True, help="checkout of the version after it")
    parser.add_argument("--counts", type=int, nargs="+", default=[10, 100], help="swarm sizes (default 10 100)")
    parser.add_argument("--rounds", type=int, default=8, help="rounds of pairs per seed (default 8)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1], help="episodes' seeds (default 0 1)")
    parser.add_argument("--max-sim-s", type=float, default=20.0, help="simulated seconds per episode (default 20)")
    args = parser.parse_args()
    for root in (args.before, args.after):
        if not (root / "sim_bridge" / "runner.py").is_file():
            parser.error(f"{root}: not a checkout of this project (no sim_bridge/runner.py)")
    print(f"forest scenario, seeds {args.seeds}, cut at {args.max_sim_s:g} s; before = {args.before}, "
          f"after = {args.after}")
    print("| drones | pairs | before, median | after, median | after / before, median of the pairs | quartiles |")
    print("|---:|---:|---:|---:|---:|---:|")
    for count in args.counts:
        pairs, before, after, ratio, low, high = compare(args.before.resolve(), args.after.resolve(), count,
                                                         args.rounds, args.seeds, args.max_sim_s)
        print(f"| {count} | {pairs} | {before:.2f}× | {after:.2f}× | {ratio:.2f} | {low:.2f}–{high:.2f} |", flush=True)


if __name__ == "__main__":
    main()
