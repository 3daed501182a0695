"""Soak of the onboard service: ten minutes and more at 20 Hz with 30 neighbours in a 10× detection flood.

The parent plays the sensors (`bench_service.publish_sensors`: 30 neighbours in detection frames at
150 Hz, ten times the usual 15 Hz, and a 360-beam scan at 10 Hz, on Zenoh over loopback) and samples
the service's resident memory (/proc/PID/status VmRSS) every 5 s. The service runs unmodified in a
child process (`run_service` with the in-memory autopilot on the real clock); the child records the
wall time of every setpoint into a preallocated array, so the measurement itself does not grow the
memory it measures. The service's own counters (overruns, skipped ticks, dropped frames, the overload
rule's maxima) come from its telemetry.

    .venv/bin/python benchmarks/soak_service.py [--seconds 600] [--rss-bound-mb 10]

Memory counts as flat when the resident size at the end is within --rss-bound-mb of its size one
minute into the measurement (after the tracks, histories and Zenoh buffers have filled).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_service import DETECTION_HZ, SCAN_HZ, free_endpoint, percentile_ms, publish_sensors  # noqa: E402

NEIGHBOURS = 30
FLOOD = 10
UAV = "soak"
RATE_HZ = 20.0


def child(endpoints: str, seconds: float, out_path: str) -> int:
    from tests.fakes.autopilot import FakeAutopilot
    from pacnav_onboard.core.pipeline import warm_up
    from pacnav_onboard.service.clock import SystemClock
    from pacnav_onboard.service.service import configure_logging, run_service
    from pacnav_onboard.config.settings import MissionSettings, OnboardConfig, ServiceSettings, ZenohSettings

    config = replace(OnboardConfig(), mission=MissionSettings(goal_enu_m=(200.0, 0.0)),
                     service=ServiceSettings(uav=UAV, auto_takeoff=True),
                     zenoh=ZenohSettings(mode="peer", listen=(), connect=tuple(endpoints.split(","))))
    sends = np.full(int((seconds + 120) * RATE_HZ * 1.2), np.nan)
    count = [0]
    measuring = threading.Event()

    class TimedAutopilot(FakeAutopilot):
        def send_velocity(self, command):
            super().send_velocity(command)
            if measuring.is_set() and count[0] < len(sends):
                sends[count[0]] = time.monotonic()
                count[0] += 1

    autopilot = TimedAutopilot(clock=SystemClock())

    def measure():
        while autopilot.vehicle_mode.value != "offboard":
            time.sleep(0.1)
        print("measuring", flush=True)
        measuring.set()
        time.sleep(seconds)
        measuring.clear()
        os.kill(os.getpid(), signal.SIGTERM)

    configure_logging()
    warm_up(config)
    threading.Thread(target=measure, daemon=True).start()
    import asyncio

    code = asyncio.run(run_service(config, autopilot=autopilot))
    np.save(out_path, sends[:count[0]])
    return code


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=600.0, help="measurement window, s (default 600)")
    parser.add_argument("--rss-bound-mb", type=float, default=10.0, help="allowed growth after the first minute, MB")
    parser.add_argument("--log", default="soak_service.log", help="the service's log (default soak_service.log)")
    parser.add_argument("--child", nargs=2, metavar=("ENDPOINTS", "OUT"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        return child(args.child[0], args.seconds, args.child[1])

    from drivers import payloads
    from drivers.zenoh_io import ZenohIO
    from pacnav_onboard.config.settings import ZenohSettings

    endpoint, watch_endpoint = free_endpoint(), free_endpoint()   # the sensors' and the telemetry watcher's
    stop = threading.Event()
    publisher = threading.Thread(target=publish_sensors, args=(endpoint, stop, NEIGHBOURS, FLOOD * DETECTION_HZ, UAV),
                                 daemon=True)
    publisher.start()
    counters: dict[str, int] = {}

    def on_telemetry(telemetry):
        if not isinstance(telemetry, payloads.Reject):
            counters.update(telemetry.counters)

    rss: list[tuple[float, float]] = []
    with tempfile.TemporaryDirectory() as tmp, \
            ZenohIO(ZenohSettings(mode="peer", listen=(watch_endpoint,), connect=()), UAV) as watcher, \
            watcher.subscribe_telemetry(on_telemetry):
        out = os.path.join(tmp, "sends.npy")
        log = open(args.log, "w")   # a file, not a pipe: a full pipe would block the service's logging
        proc = subprocess.Popen([sys.executable, __file__, "--seconds", str(args.seconds), "--child",
                                 f"{endpoint},{watch_endpoint}", out],
                                env=dict(os.environ, MAVLINK20="1"), stdout=subprocess.PIPE, stderr=log, text=True)
        assert proc.stdout is not None
        for line in proc.stdout:
            if line.strip() == "measuring":
                break
        started = time.monotonic()
        while proc.poll() is None:
            rss.append((time.monotonic() - started, rss_mb(proc.pid)))
            time.sleep(5.0)
        stop.set()
        log.close()
        if proc.returncode != 0 or not os.path.exists(out):
            sys.stderr.write(Path(args.log).read_text()[-3000:])
            return 1
        sends = np.load(out)

    times, sizes = np.array(rss).T
    kept = np.isfinite(sizes) & (times <= args.seconds)   # not the exit
    times, sizes = times[kept], sizes[kept]
    after_minute = sizes[np.searchsorted(times, 60.0)]
    growth = float(sizes[-1] - after_minute)
    slope = float(np.polyfit(times[times >= 60.0], sizes[times >= 60.0], 1)[0] * 60.0)
    intervals = np.diff(sends)
    rows = [
        ("duration", f"{sends[-1] - sends[0]:.0f} s"),
        ("setpoints sent / expected", f"{len(sends)} / {round(args.seconds * RATE_HZ)}"),
        ("setpoint interval, median / p99 / max", f"{percentile_ms(intervals, 50):.1f} / "
                                                  f"{percentile_ms(intervals, 99):.1f} / {1e3 * intervals.max():.1f} ms"),
        ("intervals > 75 ms (1.5 periods)", f"{int(np.sum(intervals > 1.5 / RATE_HZ))}"),
        ("control overruns / skipped ticks", f"{counters.get('control.overruns', 0)} / "
                                             f"{counters.get('control.skipped_ticks', 0)}"),
        ("detection frames received / dropped", f"{counters.get('detections.received', 0)} / "
                                                f"{counters.get('detections.dropped', 0)}"),
        ("max input age at the command / max loop lateness", f"{counters.get('overload.max_input_age_ms', 0)} / "
                                                             f"{counters.get('overload.max_loop_late_ms', 0)} ms"),
        ("resident memory: 1 min / end / peak", f"{after_minute:.1f} / {sizes[-1]:.1f} / {sizes.max():.1f} MB"),
        ("resident memory growth after 1 min (slope)", f"{growth:+.1f} MB ({slope:+.2f} MB/min); "
                                                       f"{'flat' if abs(growth) <= args.rss_bound_mb else 'NOT flat'} "
                                                       f"within {args.rss_bound_mb:g} MB"),
    ]
    print(f"service soak: {RATE_HZ:g} Hz control loop, {NEIGHBOURS} neighbours in {FLOOD * DETECTION_HZ:g} Hz "
          f"detection frames ({FLOOD}x flood), {SCAN_HZ:g} Hz scan, Zenoh peer on loopback")
    width = max(len(k) for k, _ in rows)
    print(f"| {'metric':<{width}} | value |")
    print(f"|{'-' * (width + 2)}|-------|")
    for key, value in rows:
        print(f"| {key:<{width}} | {value} |")
    print(json.dumps({"rss_mb": rss, "counters": counters}), file=sys.stderr)
    return 0 if abs(growth) <= args.rss_bound_mb else 1


if __name__ == "__main__":
    sys.exit(main())
