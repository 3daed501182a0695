"""Per-tick cost of the decision pipeline against the number of tracked neighbours.

Each tick gets a detection frame of every neighbour (the worst case: detections at the 20 Hz tick
rate) and a 360-beam scan every other tick; histories are full (4 s) before timing starts. Prints a
Markdown table of the median and p90 per tick, and the cost per neighbour pair.

    .venv/bin/python benchmarks/bench_pipeline.py [--ticks N]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from pacnav_onboard.core.messages import DetectionFrame, OwnState, Scan
from pacnav_onboard.core.pipeline import Pipeline
from pacnav_onboard.config.settings import OnboardConfig


def measure(neighbours: int, ticks: int, warmup_ticks: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    pipeline = Pipeline(OnboardConfig())
    dt = 1.0 / pipeline.settings.rate_hz
    side = int(np.ceil(np.sqrt(neighbours)))
    lattice = np.stack(np.meshgrid(np.arange(side), np.arange(side)), -1).reshape(-1, 2)[:neighbours] * 5.0
    start = np.concatenate([lattice - lattice.mean(axis=0) + [0, 3.0], np.zeros((neighbours, 1))], axis=1)
    velocity = np.array([0.8, 0.1, 0.0])
    angles = np.linspace(-np.pi, np.pi, 360, endpoint=False)
    costs = []
    for k in range(warmup_ticks + ticks):
        t = 1000.0 + k * dt
        own = OwnState(t, velocity * (t - 1000.0) + [0, 0, 2], velocity, 0.0)
        relative = start + velocity * (t - 1000.0) - own.position_enu_m + rng.normal(0, 0.1, start.shape)
        frame = DetectionFrame.isotropic(t, relative, 0.1)
        ranges = np.where(rng.random(360) < 0.1, rng.uniform(1, 10, 360), np.inf)
        scan = Scan(t, angles, ranges, 30.0) if k % 2 == 0 else None
        begin = time.perf_counter()
        pipeline.step(own, [frame], scan, t)
        if k >= warmup_ticks:
            costs.append(time.perf_counter() - begin)
    return np.array(costs)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ticks", type=int, default=400)
    args = parser.parse_args()
    print("| neighbours | median ms/tick | p90 ms/tick | µs per neighbour pair (median) |")
    print("|---:|---:|---:|---:|")
    for n in (5, 10, 30, 100):
        costs = measure(n, args.ticks, warmup_ticks=100) * 1e3
        pairs = n * (n - 1) / 2
        print(f"| {n} | {np.median(costs):.3f} | {np.percentile(costs, 90):.3f} | {1e3 * np.median(costs) / pairs:.2f} |",
              flush=True)


if __name__ == "__main__":
    main()
