"""End-to-end timing of the onboard service: detection published on Zenoh → setpoint reflecting it.

The parent process plays the sensors: it publishes 10 neighbour detections at 15 Hz (±30 % jitter) and a 360-beam
scan at 10 Hz on Zenoh (loopback, peer mode), stamped with their capture time. The service runs unmodified
in a child process (`run_service` with the in-memory autopilot on the real clock), so its CPU time is its
own: the pipeline, the Zenoh threads, telemetry. Latency of a detection frame = wall time at which the
setpoint computed from it was handed to the autopilot link − the frame's capture stamp; that setpoint is
the first one whose pipeline step consumed the frame.

    .venv/bin/python benchmarks/bench_service.py [--seconds 30] [--recording]

With `--recording` it runs the service alternately without and with the flight recorder (every channel,
to a temporary MCAP file: docs/recording.md) `--repeats` times each and prints the two side by side.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import replace

import numpy as np

NEIGHBOURS = 10
DETECTION_HZ = 15.0
SCAN_HZ = 10.0
BEAMS = 360


def free_endpoint() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


# ---- the service side (child process) ---------------------------------------------------------------

def child(endpoint: str, seconds: float, out_path: str, record_path: str = "") -> int:
    from tests.fakes.autopilot import FakeAutopilot
    from pacnav_onboard.service.clock import SystemClock
    from pacnav_onboard.core.pipeline import Pipeline, warm_up
    from pacnav_onboard.service.service import configure_logging, run_service
    from pacnav_onboard.config.settings import MissionSettings, OnboardConfig, ServiceSettings, ZenohSettings

    config = replace(OnboardConfig(), mission=MissionSettings(goal_enu_m=(200.0, 0.0)),
                     service=ServiceSettings(uav="bench", auto_takeoff=True),
                     zenoh=ZenohSettings(mode="peer", listen=(), connect=(endpoint,)))
    record = {"latency_s": [], "step_s": [], "tracks": [], "sent": 0, "send_times": []}
    measuring = threading.Event()
    consumed: list[float] = []

    class TimedPipeline(Pipeline):
        def step(self, own_state, frames, scan, now_s):
            start = time.perf_counter()
            out = super().step(own_state, frames, scan, now_s)
            if measuring.is_set():
                record["step_s"].append(time.perf_counter() - start)
                record["tracks"].append(out.diagnostics.track_count)
            consumed.extend(f.t_s for f in frames)
            return out

    class TimedAutopilot(FakeAutopilot):
        def send_velocity(self, command):
            super().send_velocity(command)
            now = time.time()
            if measuring.is_set():
                record["latency_s"].extend(now - t for t in consumed)
                record["sent"] += 1
                record["send_times"].append(now)
            consumed.clear()

    autopilot = TimedAutopilot(clock=SystemClock())

    def measure():
        while autopilot.vehicle_mode.value != "offboard":
            time.sleep(0.1)
        time.sleep(1.0)  # let the tracks confirm
        cpu0, wall0 = time.process_time(), time.monotonic()
        measuring.set()
        time.sleep(seconds)
        measuring.clear()
        record["cpu_s"], record["wall_s"] = time.process_time() - cpu0, time.monotonic() - wall0
        os.kill(os.getpid(), signal.SIGTERM)

    configure_logging()
    warm_up(config)   # as `pacnav-onboard` does before its control loop
    threading.Thread(target=measure, daemon=True).start()
    pipeline = TimedPipeline(config)
    from pathlib import Path

    record_to = Path(record_path) if record_path else None
    code = asyncio_run(run_service(config, autopilot=autopilot, pipeline=pipeline, record=record_to))
    if record_to is not None:
        from drivers.recording.reading import read_recording

        recording = read_recording(record_to)
        record["recording"] = {"bytes": record_to.stat().st_size, "messages": len(recording.messages),
                               "dropped": int(recording.metadata["pacnav.recorder"]["dropped"])}
    with open(out_path, "w") as f:
        json.dump(record, f)
    return code


def asyncio_run(coro):
    import asyncio

    return asyncio.run(coro)


# ---- the sensor side (parent process) ---------------------------------------------------------------

def publish_sensors(endpoint: str, stop: threading.Event, neighbours: int = NEIGHBOURS,
                    detection_hz: float = DETECTION_HZ, uav: str = "bench") -> None:
    """Publish `neighbours` detections in frames at `detection_hz` and the scan at SCAN_HZ until `stop`."""
    from drivers.zenoh_io import ZenohIO
    from pacnav_onboard.core.messages import DetectionFrame, Scan
    from pacnav_onboard.config.settings import ZenohSettings

    rng = np.random.default_rng(0)
    # a loose formation 5–15 m ahead; each neighbour drifts slowly so the tracks stay confirmed
    base = np.column_stack([rng.uniform(5, 15, neighbours), rng.uniform(-8, 8, neighbours), np.zeros(neighbours)])
    angles = np.linspace(-np.pi, np.pi, BEAMS, endpoint=False)
    trunks = rng.uniform(-np.pi, np.pi, 6)
    settings = ZenohSettings(mode="peer", listen=(endpoint,), connect=())
    with ZenohIO(settings, uav) as io:
        start = time.monotonic()
        next_detection = next_scan = start
        while not stop.is_set():
            now = time.monotonic()
            if now >= next_detection:
                t = now - start
                positions = base + np.column_stack([0.3 * np.sin(0.2 * t + np.arange(neighbours)),
                                                    0.3 * np.cos(0.2 * t + np.arange(neighbours)),
                                                    np.zeros(neighbours)])
                io.publish_detections(DetectionFrame.isotropic(
                    time.time(), positions + rng.normal(0, 0.05, positions.shape), 0.1, np.arange(neighbours)))
                # jittered, so the frames' phase against the 20 Hz ticks is not locked (15 and 20 Hz are)
                next_detection += rng.uniform(0.7, 1.3) / detection_hz
            if now >= next_scan:
                ranges = np.full(BEAMS, np.inf)
                for trunk in trunks:
                    ranges[np.abs(np.angle(np.exp(1j * (angles - trunk)))) < 0.05] = 4.0
                io.publish_scan(Scan(time.time(), angles, ranges + rng.normal(0, 0.01, BEAMS), 12.0))
                next_scan += 1 / SCAN_HZ
            time.sleep(max(0.0, min(next_detection, next_scan) - time.monotonic()))


def percentile_ms(values, q) -> float:
    return 1e3 * float(np.percentile(values, q)) if len(values) else math.nan


def run_child(endpoint: str, seconds: float, tmp: str, record: bool) -> dict | None:
    out = os.path.join(tmp, "result.json")
    record_path = os.path.join(tmp, "bench.mcap") if record else ""
    env = dict(os.environ, MAVLINK20="1")
    proc = subprocess.run([sys.executable, __file__, "--seconds", str(seconds), "--child", endpoint, out, record_path],
                          env=env, stderr=subprocess.PIPE, text=True, timeout=seconds + 60)
    if proc.returncode != 0 or not os.path.exists(out):
        sys.stderr.write(proc.stderr)
        return None
    with open(out) as f:
        return json.load(f)


def rows_of(r: dict, rate_hz: float) -> list[tuple[str, str]]:
    latency, step = r["latency_s"], r["step_s"]
    intervals = np.diff(r["send_times"])
    rows = [
        ("detection → setpoint latency, median", f"{percentile_ms(latency, 50):.1f} ms"),
        ("detection → setpoint latency, p99", f"{percentile_ms(latency, 99):.1f} ms"),
        ("detection → setpoint latency, max", f"{1e3 * max(latency):.1f} ms"),
        ("pipeline step, median / p99", f"{percentile_ms(step, 50):.2f} / {percentile_ms(step, 99):.2f} ms"),
        ("service CPU (all threads)", f"{100 * r['cpu_s'] / r['wall_s']:.1f} % of one core"),
        ("tracked neighbours, mean", f"{np.mean(r['tracks']):.1f} of {NEIGHBOURS}"),
        ("setpoints sent / expected", f"{r['sent']} / {round(r['wall_s'] * rate_hz)}"),
        ("setpoint interval, p99 / max", f"{percentile_ms(intervals, 99):.1f} / {1e3 * intervals.max():.1f} ms"),
        ("setpoint intervals > 1.5 periods", f"{int(np.sum(intervals > 1.5 / rate_hz))}"),
        ("detection frames measured", f"{len(latency)}"),
    ]
    if "recording" in r:
        rec = r["recording"]
        rows.append(("recording: size, messages, dropped ticks",
                     f"{rec['bytes'] / r['wall_s'] / 1024:.0f} KiB/s, {rec['messages']}, {rec['dropped']}"))
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=30.0, help="measurement window, s")
    parser.add_argument("--recording", action="store_true", help="compare without and with the flight recorder")
    parser.add_argument("--repeats", type=int, default=2, help="with --recording: runs of each (alternating)")
    parser.add_argument("--child", nargs="+", metavar="ARG", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        return child(args.child[0], args.seconds, args.child[1], *(args.child[2:3]))

    endpoint = free_endpoint()
    stop = threading.Event()
    publisher = threading.Thread(target=publish_sensors, args=(endpoint, stop), daemon=True)
    publisher.start()
    modes = [False, True] * args.repeats if args.recording else [False]
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for record in modes:
            r = run_child(endpoint, args.seconds, tmp, record)
            if r is None:
                stop.set()
                return 1
            results.append((record, r))
    stop.set()

    rate_hz = 20.0
    wall = results[0][1]["wall_s"]
    print(f"service benchmark: {rate_hz:g} Hz control loop, {NEIGHBOURS} neighbours in {DETECTION_HZ:g} Hz frames, "
          f"{BEAMS}-beam scan at {SCAN_HZ:g} Hz, Zenoh peer on loopback, {wall:.0f} s per run")
    columns = [(("recording" if record else "no recording") + (f" #{k // 2 + 1}" if args.recording else ""),
                rows_of(r, rate_hz)) for k, (record, r) in enumerate(results)]
    keys = [k for k, _ in max((rows for _, rows in columns), key=len)]
    values = [dict(rows) for _, rows in columns]
    width = max(len(k) for k in keys)
    print(f"| {'metric':<{width}} | " + " | ".join(name for name, _ in columns) + " |")
    print(f"|{'-' * (width + 2)}|" + "|".join("-" * (len(name) + 2) for name, _ in columns) + "|")
    for key in keys:
        print(f"| {key:<{width}} | " + " | ".join(v.get(key, "–") for v in values) + " |")
    if args.recording:
        cpu = {record: [100 * r["cpu_s"] / r["wall_s"] for rec, r in results if rec == record] for record in (False, True)}
        print(f"service CPU, mean of {args.repeats}: {np.mean(cpu[False]):.1f} % without, {np.mean(cpu[True]):.1f} % with "
              f"recording ({np.mean(cpu[True]) / np.mean(cpu[False]) - 1:+.0%})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
