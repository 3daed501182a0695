"""Real-time factor of the in-process simulator on the `forest` scenario against the swarm size, on one core.

Each episode is a whole `run_episode` call (world generation, every drone's pipeline, sensors, dynamics and
the metrics afterwards) timed from outside, after every compiled kernel is loaded (`kernels.prepare`) and
one short episode is flown; the
10-drone episodes run to their end (arrival or timeout), larger swarms are cut at `--max-sim-s` of
simulated time. Also reports the share of the wall time spent
inside the drones' pipelines, the rest being the simulator (sensors, dynamics, bookkeeping).

Each episode (a seed) is flown `--repeats` times. A shared virtual machine's speed drifts by up to 2×
over minutes (the same episode's CPU time varies as much as its wall time), so the table gives the
median over episodes of each episode's fastest repeat, the code's speed, beside the median of every
run, what a user got on the machine as it was, and the median over every run of the simulated time per
second of CPU time, which a machine shared with other work inflates less than the wall time.

Memory per episode (`--memory-counts`, default 100 and 300 drones): each size flies one episode cut at
`--memory-sim-s` in a fresh process, after the same short episode that loads the kernels; the table gives
the process's peak resident memory and that peak less the resident memory just before the episode: at
most what the episode itself took (trackers, histories, the trajectory and the recorder's offsets, 32 bytes
per drone and tick of the timeout), exactly that when the episode set the peak.

    .venv/bin/python benchmarks/bench_sim.py [--episodes K] [--repeats R] [--counts 10 30 100] [--max-sim-s S]
                                             [--memory-counts 100 300] [--memory-sim-s S]
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")      # one core, whatever BLAS is installed

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import multiprocessing  # noqa: E402
import resource  # noqa: E402
import time  # noqa: E402
from concurrent.futures import ProcessPoolExecutor  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from pacnav_onboard.config.settings import OnboardConfig  # noqa: E402
from sim_bridge import kernels, runner  # noqa: E402
from sim_bridge.scenario import load_scenario  # noqa: E402

FOREST = Path(__file__).resolve().parents[1] / "config" / "scenarios" / "forest.toml"


class TimedPipeline(runner.Pipeline):
    """The real pipeline, with the wall time spent in `step` accumulated on the class."""

    spent_s = 0.0

    def step(self, *args, **kwargs):
        started = time.perf_counter()
        try:
            return super().step(*args, **kwargs)
        finally:
            TimedPipeline.spent_s += time.perf_counter() - started


def episode(scenario, seed: int) -> tuple[float, float, float, float, bool]:
    """(simulated s, wall s, share of wall in pipelines, CPU s of the process, success) of one episode."""
    TimedPipeline.spent_s = 0.0
    started, cpu_started = time.perf_counter(), time.process_time()
    result = runner.run_episode(scenario, seed)
    wall, cpu = time.perf_counter() - started, time.process_time() - cpu_started
    return result.sim_time_s, wall, TimedPipeline.spent_s / wall, cpu, result.outcome.success


def cut(scenario, count: int, timeout_s: float):
    """`scenario` with `count` drones and at most `timeout_s` of simulated time."""
    return dataclasses.replace(scenario, swarm=dataclasses.replace(scenario.swarm, count=count),
                               run=dataclasses.replace(scenario.run, timeout_s=min(scenario.run.timeout_s, timeout_s)))


def warm_up(base, seed: int) -> float:
    """Load every compiled kernel, as a batch does before its first episode (`kernels.prepare`: the
    pipeline's warm-up, which reaches the kernels a short episode may not, such as the lost follower's),
    then fly the short episode; returns the wall seconds."""
    started = time.perf_counter()
    kernels.prepare(base, OnboardConfig())
    runner.run_episode(cut(base, base.swarm.count, 3.0), seed)
    return time.perf_counter() - started


def resident_kib() -> int:
    """The process's resident memory now, KiB (Linux)."""
    with open("/proc/self/statm") as statm:
        return int(statm.read().split()[1]) * resource.getpagesize() // 1024


def episode_memory(count: int, sim_s: float, seed: int) -> tuple[float, float, float, float, bool]:
    """(simulated s, wall s, peak resident MiB of the process, that peak less the resident MiB before the
    episode, whether the episode set the peak) of one `count`-drone episode cut at `sim_s`, in the calling
    (fresh) process after the warm-up episode. The warm-up sets the peak when it compiles the kernels (the
    first run after a change to their code): about 650 MiB, more than a 300-drone episode takes."""
    base = load_scenario(FOREST)
    warm_up(base, seed)
    peak_before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    before = resident_kib()
    started = time.perf_counter()
    result = runner.run_episode(cut(base, count, sim_s), seed)
    wall = time.perf_counter() - started
    after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss    # KiB on Linux
    return result.sim_time_s, wall, after / 1024, (after - before) / 1024, after > peak_before


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=5, help="episodes per swarm size (default 5)")
    parser.add_argument("--repeats", type=int, default=3, help="runs of each episode (default 3)")
    parser.add_argument("--counts", type=int, nargs="*", default=[10, 30, 100],
                        help="swarm sizes timed (none: only the memory table)")
    parser.add_argument("--max-sim-s", type=float, default=20.0,
                        help="simulated time after which episodes of more than 10 drones are cut (default 20)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--memory-counts", type=int, nargs="*", default=[100, 300],
                        help="swarm sizes whose memory per episode is measured, each in a fresh process")
    parser.add_argument("--memory-sim-s", type=float, default=5.0,
                        help="simulated time after which the memory episodes are cut (default 5)")
    args = parser.parse_args()
    runner.Pipeline = TimedPipeline
    base = load_scenario(FOREST)
    # The compiled kernels load from their on-disk cache (or compile, on a machine's very first run) on
    # first use in a process: a one-off cost, reported apart from the episodes.
    print(f"kernels ready after {warm_up(base, args.seed):.1f} s (a 3 s episode, once per process)")

    if args.counts:
        print(f"forest scenario, {args.episodes} episodes per size (seeds {args.seed}.."
              f"{args.seed + args.episodes - 1}), each flown {args.repeats} times")
        print("| drones | sim s / episode | wall s / episode (fastest repeat) | real-time factor, fastest repeat "
              "(median) | min–max | median of every run | on CPU time, every run | in pipelines |")
        print("|---:|---:|---:|---:|---:|---:|---:|---:|")
    for count in args.counts:
        scenario = cut(base, count, base.run.timeout_s if count <= 10 else args.max_sim_s)
        # runs[k, r] = (sim s, wall s, share in pipelines, CPU s) of repeat r of episode k
        runs = np.array([[episode(scenario, args.seed + k)[:4] for _ in range(args.repeats)]
                         for k in range(args.episodes)])
        fastest = runs[np.arange(args.episodes), np.argmin(runs[:, :, 1], axis=1)]
        sim, wall, share, _ = fastest.T
        factor = sim / wall
        every = runs[:, :, 0] / runs[:, :, 1]
        print(f"| {count} | {np.median(sim):.1f} | {np.median(wall):.2f} | **{np.median(factor):.1f}×** | "
              f"{factor.min():.1f}–{factor.max():.1f} | {np.median(every):.1f}× | "
              f"{np.median(runs[:, :, 0] / runs[:, :, 3]):.1f}× | {np.median(share):.0%} |", flush=True)

    if args.memory_counts:
        print(f"\nmemory per episode: seed {args.seed}, cut at {args.memory_sim_s:g} s, each in a fresh process")
        print("| drones | sim s | wall s | real-time factor | peak resident MiB | peak less resident before, MiB |")
        print("|---:|---:|---:|---:|---:|---:|")
    for count in args.memory_counts:
        with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as fresh:
            sim, wall, peak, added, episode_set_it = fresh.submit(
                episode_memory, count, args.memory_sim_s, args.seed).result()
        added_text = f"{added:.0f}" if episode_set_it else f"≤ {added:.0f} (the warm-up set the peak: compiling?)"
        print(f"| {count} | {sim:.1f} | {wall:.2f} | {sim / wall:.1f}× | {peak:.0f} | {added_text} |", flush=True)


if __name__ == "__main__":
    main()
