"""End-to-end timing of the onboard service: detection published on Zenoh → setpoint reflecting it.

The parent process plays the sensors: it publishes 10 neighbour detections at 15 Hz (±30 % jitter) and a 360-beam
scan at 10 Hz on Zenoh (loopback, peer mode), stamped with their capture time. The service runs unmodified
in a child process (`run_service` with the in-memory autopilot on the real clock), so its CPU time is its
own: the pipeline, the Zenoh threads, telemetry. Latency of a detection frame = wall time at which the
setpoint computed from it was handed to the autopilot link − the frame's capture stamp; that setpoint is
the first one whose pipeline step consumed the frame.

    .venv/bin/python benchmarks/bench_service.py [--seconds 30]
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

def child(endpoint: str, seconds: float, out_path: str) -> int:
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
    code = asyncio_run(run_service(config, autopilot=autopilot, pipeline=pipeline))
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


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=30.0, help="measurement window, s")
    parser.add_argument("--child", nargs=2, metavar=("ENDPOINT", "OUT"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        return child(args.child[0], args.seconds, args.child[1])

    endpoint = free_endpoint()
    stop = threading.Event()
    publisher = threading.Thread(target=publish_sensors, args=(endpoint, stop), daemon=True)
    publisher.start()
    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, "result.json")
        env = dict(os.environ, MAVLINK20="1")
        proc = subprocess.run([sys.executable, __file__, "--seconds", str(args.seconds), "--child", endpoint, out],
                              env=env, stderr=subprocess.PIPE, text=True, timeout=args.seconds + 60)
        stop.set()
        if proc.returncode != 0 or not os.path.exists(out):
            sys.stderr.write(proc.stderr)
            return 1
        with open(out) as f:
            r = json.load(f)

    latency, step = r["latency_s"], r["step_s"]
    rate_hz = 20.0
    rows = [
        ("detection → setpoint latency, median", f"{percentile_ms(latency, 50):.1f} ms"),
        ("detection → setpoint latency, p99", f"{percentile_ms(latency, 99):.1f} ms"),
        ("detection → setpoint latency, max", f"{1e3 * max(latency):.1f} ms"),
        ("pipeline step, median / p99", f"{percentile_ms(step, 50):.2f} / {percentile_ms(step, 99):.2f} ms"),
        ("service CPU (all threads)", f"{100 * r['cpu_s'] / r['wall_s']:.1f} % of one core"),
        ("tracked neighbours, mean", f"{np.mean(r['tracks']):.1f} of {NEIGHBOURS}"),
        ("setpoints sent / expected", f"{r['sent']} / {round(r['wall_s'] * rate_hz)}"),
        ("setpoint interval, p99 / max", f"{percentile_ms(np.diff(r['send_times']), 99):.1f} / "
                                         f"{1e3 * np.diff(r['send_times']).max():.1f} ms"),
        ("detection frames measured", f"{len(latency)}"),
    ]
    print(f"service benchmark: {rate_hz:g} Hz control loop, {NEIGHBOURS} neighbours in {DETECTION_HZ:g} Hz frames, "
          f"{BEAMS}-beam scan at {SCAN_HZ:g} Hz, Zenoh peer on loopback, {r['wall_s']:.0f} s")
    width = max(len(k) for k, _ in rows)
    print(f"| {'metric':<{width}} | value |")
    print(f"|{'-' * (width + 2)}|-------|")
    for key, value in rows:
        print(f"| {key:<{width}} | {value} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
