"""The asyncio shell on a fake clock: in-memory sensors, a scripted autopilot, every failsafe of §8."""

import asyncio
import logging
import math
import signal
import socket
from dataclasses import replace

import numpy as np
import pytest

from drivers.autopilot import Mode
from tests.fakes.autopilot import FakeAutopilot
from drivers.payloads import Telemetry
from drivers.sensor_source import Channel
from tests.fakes.sensor_bus import InMemoryBus
from tests.fakes.clock import FakeClock
from pacnav_onboard.core.messages import DetectionFrame, Scan
from pacnav_onboard.service.sd_notify import Notifier
from pacnav_onboard.service.inbox import Inbox
from pacnav_onboard.service.service import run_service
from pacnav_onboard.config.settings import AutopilotSettings, MissionSettings, OnboardConfig, ServiceSettings
from pacnav_onboard.core.messages import Request

UAV = "uav1"
TICK = 0.05


class Autopilot(FakeAutopilot):
    """The in-memory autopilot (real session logic, kinematic PX4 vehicle) on the test's clock, recording
    every setpoint the service sends (also those the session withholds) and able to freeze the local
    position the service sees, as a stalled estimator would."""

    def __init__(self, clock):
        super().__init__(AutopilotSettings(), clock=clock)
        self.sent = []            # (wall time, command) of every send_velocity call
        self.heartbeat_times = []
        self.freeze_state = False
        self._frozen = None
        self.entered = self.exited = False

    async def __aenter__(self):
        self.entered = True
        return await super().__aenter__()

    async def __aexit__(self, *exc):
        self.exited = True
        await super().__aexit__(*exc)

    def status(self):
        status = super().status()
        if not self.freeze_state:
            self._frozen = None
            return status
        self._frozen = self._frozen or status.state
        return replace(status, state=self._frozen)

    def send_heartbeat(self):
        self.heartbeat_times.append(self.clock.time())
        super().send_heartbeat()

    def send_velocity(self, command):
        self.sent.append((self.clock.time(), command))
        super().send_velocity(command)

    def modes_asked(self):
        return [c.argument for c in self.commands if c.name == "DO_SET_MODE"]


def config(**service) -> OnboardConfig:
    base = OnboardConfig()
    # the harness shows one neighbour: with the default regroup_min_neighbours (2) this informed drone
    # would rightly turn back for a second one instead of heading for the goal
    return replace(base, mission=MissionSettings(goal_enu_m=(40.0, 0.0)),
                   planner=replace(base.planner, regroup_min_neighbours=1),
                   service=replace(ServiceSettings(uav=UAV, auto_takeoff=True), **service))


class Harness:
    def __init__(self, cfg=None, notifier=None, telemetry=None, pipeline=None):
        self.clock = FakeClock()
        self.autopilot = Autopilot(self.clock)
        self.bus = InMemoryBus()
        self.io = self.bus.endpoint(UAV)
        self.cfg = cfg or config()
        self.telemetry = []
        self.feeding_scans = True
        self._args = dict(clock=self.clock, autopilot=self.autopilot, sensors=self.io,
                          telemetry=telemetry or self.io, notifier=notifier or Notifier({}), pipeline=pipeline)
        self.last_scan_t_s = -math.inf

    async def __aenter__(self):
        self._subscription = self.io.subscribe_telemetry(self.telemetry.append)
        self._subscription.__enter__()
        self.task = asyncio.create_task(run_service(self.cfg, **self._args))
        self.feeder = asyncio.create_task(self._feed())
        await self.clock.settle()
        return self

    async def __aexit__(self, *exc):
        self.feeder.cancel()
        if not self.task.done():
            self.task.cancel()
        await asyncio.gather(self.task, self.feeder, return_exceptions=True)
        self._subscription.__exit__(None, None, None)

    async def _feed(self):
        """A scan (one trunk 3 m to the left) and a detection frame at 10 Hz, stamped at capture."""
        k = 0
        start = self.clock.now()
        while True:
            t = self.clock.time()
            if self.feeding_scans:
                angles = np.linspace(-np.pi, np.pi, 72, endpoint=False)
                ranges = np.where(np.abs(angles - np.pi / 2) < 0.1, 3.0, np.inf)
                self.io.publish_scan(Scan(t, angles, ranges, 10.0))
                self.last_scan_t_s = t
            self.io.publish_detections(DetectionFrame.isotropic(t, [[6.0, 2.0, 0.0]], 0.1, [2]))
            k += 1
            await self.clock.sleep_until(start + k * 0.1)

    async def run(self, seconds):
        await self.clock.advance(seconds)

    async def until(self, predicate, timeout_s=30.0):
        deadline = self.clock.now() + timeout_s
        while not predicate():
            assert self.clock.now() < deadline, "condition not reached"
            await self.clock.advance(TICK)

    def moving(self, since_t_s):
        return [c for t, c in self.autopilot.sent if t >= since_t_s and np.any(c.velocity_enu_m_s[:2])]


def zero(command):
    return not np.any(command.velocity_enu_m_s)


async def fly(h: Harness) -> None:
    await h.until(lambda: h.autopilot.vehicle_mode is Mode.OFFBOARD)
    await h.run(1.0)
    assert h.moving(h.clock.time() - 0.5)


def test_takes_off_enters_offboard_after_prestreaming_and_navigates():
    async def main():
        async with Harness() as h:
            await fly(h)
            ap = h.autopilot
            assert [(c.name, c.result) for c in ap.commands] == [
                ("COMPONENT_ARM_DISARM", "ACCEPTED"), ("NAV_TAKEOFF", "ACCEPTED"), ("DO_SET_MODE", "ACCEPTED")]
            offboard_t = ap.commands[-1].t_s
            streamed = [t for t, _ in ap.setpoints if t < offboard_t]
            assert streamed and offboard_t - streamed[0] >= 1.2 - 1e-5   # PX4: stream ≥ 1 s first
            assert ap.sent[-1][1].velocity_enu_m_s[0] > 0.5           # towards the goal at +x
            assert ap.vehicle_position_enu_m[0] > 0.2
            return h

    h = asyncio.run(main())
    assert h.autopilot.entered and h.autopilot.exited


def test_control_loop_runs_at_rate_without_drift_and_heartbeats_at_1_hz():
    async def main():
        async with Harness() as h:
            await fly(h)
            sent, beats = len(h.autopilot.sent), len(h.autopilot.heartbeat_times)
            t0 = h.clock.time()
            await h.run(10.0)
            times = [t for t, _ in h.autopilot.sent if t > t0]
            assert len(h.autopilot.sent) - sent == 200
            assert np.allclose(np.diff(times), TICK)
            assert len(h.autopilot.heartbeat_times) - beats == 10

    asyncio.run(main())


def test_stale_scan_gives_zero_velocity_within_one_tick():
    async def main():
        async with Harness() as h:
            await fly(h)
            h.feeding_scans = False
            last = h.last_scan_t_s
            await h.run(1.5)
            after = [(t, c) for t, c in h.autopilot.sent if t > last]
            stale = [(t, c) for t, c in after if t - last > 0.5]
            fresh = [(t, c) for t, c in after if t - last <= 0.5]
            assert fresh and not any(zero(c) for _, c in fresh)
            assert stale and all(zero(c) for _, c in stale)
            assert stale[0][0] - last <= 0.5 + TICK          # the first tick past the timeout
            assert h.telemetry[-1].health["failsafe"] == "scan_stale"
            h.feeding_scans = True
            await h.run(0.5)
            assert not zero(h.autopilot.sent[-1][1])

    asyncio.run(main())


def test_stale_own_state_gives_zero_velocity():
    async def main():
        async with Harness() as h:
            await fly(h)
            h.autopilot.freeze_state = True
            frozen = h.autopilot.status().state.t_s
            await h.run(1.5)
            stale = [c for t, c in h.autopilot.sent if t - frozen > 0.5]
            assert stale and all(zero(c) for c in stale)
            assert h.telemetry[-1].health["failsafe"] == "state_stale"

    asyncio.run(main())


def test_link_loss_stops_streaming_and_without_retake_the_hold_is_kept_until_start():
    async def main():
        async with Harness(config(retake_after_own_gap=False)) as h:
            await fly(h)
            ap = h.autopilot
            ap.drop_link()
            cut_t = h.clock.time()
            await h.run(5.0 + 2 * TICK)   # heartbeat_timeout_s: the link counts as lost from here
            lost_t = h.clock.time()
            assert all(zero(c) for t, c in ap.sent if t > cut_t + 0.5 + TICK)  # stale position: zero
            await h.run(3.0)
            assert not [t for t, _ in ap.sent if t > lost_t]
            assert ap.heartbeat_times[-1] > lost_t + 2.0          # keeps announcing itself
            assert ap.vehicle_mode is Mode.HOLD                    # PX4's offboard-loss failsafe
            ap.restore_link()
            await h.run(5.0)                 # retake_after_own_gap = false: the failsafe's hold is kept
            assert ap.vehicle_mode is Mode.HOLD and not [t for t, _ in ap.sent if t > lost_t]
            assert h.telemetry[-1].health["external_control"] is True
            h.io.publish_request(Request.START)                     # the operator takes it back
            start_t = h.clock.time()
            await h.until(lambda: ap.vehicle_mode is Mode.OFFBOARD)
            resumed = [(t, c) for t, c in ap.sent if t > lost_t]
            assert resumed[0][0] >= start_t and all(zero(c) for t, c in resumed)  # pre-stream first
            assert ap.modes_asked()[-1] == "offboard"
            await h.run(1.0)
            assert h.moving(h.clock.time() - 0.5)

    asyncio.run(main())


def test_failsafe_hold_after_our_own_gap_is_taken_back_once_the_link_is_healthy():
    async def main():
        async with Harness() as h:                          # retake_after_own_gap = true by default
            await fly(h)
            ap = h.autopilot
            ap.drop_link()
            await h.run(5.0 + 2 * TICK + 0.3)                 # lost, and a telemetry message has said so
            lost_t = h.clock.time()
            assert ap.vehicle_mode is Mode.HOLD and h.telemetry[-1].phase == "link_lost"
            ap.restore_link()
            back_t = h.clock.time()
            await h.until(lambda: ap.vehicle_mode is Mode.OFFBOARD, timeout_s=10.0)
            resumed = [(t, c) for t, c in ap.sent if t > lost_t]
            assert resumed[0][0] >= back_t and all(zero(c) for t, c in resumed)   # pre-stream first
            assert h.telemetry[-1].health["external_control"] is False
            await h.run(1.0)
            assert h.moving(h.clock.time() - 0.5)

    asyncio.run(main())


def test_a_pilots_hold_is_not_taken_back():
    async def main():
        async with Harness() as h:                          # even with retake_after_own_gap
            await fly(h)
            ap = h.autopilot
            ap.set_mode_externally(Mode.HOLD)                 # while we stream
            changed_t = h.clock.time()
            await h.run(5.0)
            assert not [t for t, _ in ap.sent if t > changed_t + TICK + 1e-6]
            assert ap.vehicle_mode is Mode.HOLD and h.telemetry[-1].health["external_control"] is True

    asyncio.run(main())


def test_external_mode_change_is_not_fought():
    async def main():
        async with Harness() as h:
            await fly(h)
            ap = h.autopilot
            ap.set_mode_externally(Mode.MANUAL)
            changed_t = h.clock.time()
            commands = len(ap.commands)
            await h.run(5.0)
            assert not [t for t, _ in ap.sent if t > changed_t + TICK + 1e-6]
            assert len(ap.commands) == commands and ap.vehicle_mode is Mode.MANUAL
            assert h.telemetry[-1].health["external_control"] is True
            h.io.publish_request(Request.START)                     # the operator hands it back
            await h.until(lambda: ap.vehicle_mode is Mode.OFFBOARD)
            await h.run(1.0)
            assert h.moving(h.clock.time() - 0.5)

    asyncio.run(main())


def test_sigterm_streams_zero_holds_and_exits_zero():
    async def main():
        async with Harness() as h:
            await fly(h)
            signal.raise_signal(signal.SIGTERM)
            t = h.clock.time()
            await h.until(h.task.done, timeout_s=2.0)
            assert h.clock.time() - t < 2.0
            assert h.task.result() == 0
            assert h.autopilot.modes_asked()[-1] == "hold" and h.autopilot.vehicle_mode is Mode.HOLD
            after = [c for s, c in h.autopilot.sent if s >= t]
            assert after and all(zero(c) for c in after)
        assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # handlers removed on exit

    asyncio.run(main())


class FailingSink:
    def __init__(self, after):
        self.after, self.calls = after, 0

    def publish(self, telemetry):
        self.calls += 1
        if self.calls > self.after:
            raise RuntimeError("telemetry backend exploded")


class FailingPipeline:
    """The real pipeline until `fail` is set."""

    def __init__(self, cfg):
        from pacnav_onboard.core.pipeline import Pipeline

        self.inner, self.fail = Pipeline(cfg), False

    def step(self, *args):
        if self.fail:
            raise FloatingPointError("pipeline bug")
        return self.inner.step(*args)


@pytest.mark.parametrize("where", ["telemetry", "control"])
def test_crash_in_a_task_sends_the_failsafe_then_exits_non_zero(where, caplog):
    async def main():
        cfg = config()
        pipeline = FailingPipeline(cfg)
        sink = FailingSink(after=math.inf)
        async with Harness(cfg, telemetry=sink, pipeline=pipeline) as h:
            await fly(h)
            sink.after = sink.calls if where == "telemetry" else math.inf
            pipeline.fail = where == "control"
            t = h.clock.time()
            await h.until(h.task.done, timeout_s=2.0)
            assert h.task.result() == 1
            assert zero(h.autopilot.sent[-1][1]) and h.autopilot.sent[-1][0] >= t
            assert h.autopilot.modes_asked()[-1] == "hold" and h.autopilot.vehicle_mode is Mode.HOLD

    with caplog.at_level(logging.INFO, logger="pacnav"):
        asyncio.run(main())
    assert any("crash" in r.message for r in caplog.records)


def test_bad_payloads_are_counted_and_logged_rate_limited(caplog):
    async def main():
        async with Harness() as h:
            await h.run(0.5)
            for _ in range(200):
                h.io.publish_raw(Channel.SCAN, b"PN\x07\x02")
            await h.run(1.0)
            return h.telemetry[-1]

    with caplog.at_level(logging.WARNING, logger="pacnav"):
        last = asyncio.run(main())
    assert last.counters["rejected.scan.wrong_version"] == 200
    lines = [r for r in caplog.records if "rejected scan" in r.message]
    assert len(lines) == 1 and "wrong_version" in lines[0].message


def test_telemetry_carries_state_target_tracks_command_and_health():
    async def main():
        async with Harness() as h:
            await fly(h)
            n = len(h.telemetry)
            await h.run(2.0)
            assert len(h.telemetry) - n == 10                  # 5 Hz
            return h.telemetry[-1]

    t = asyncio.run(main())
    assert isinstance(t, Telemetry) and t.uav == UAV and t.phase == "navigating" and t.informed
    assert t.position_enu_m[0] > 0.5 and t.position_enu_m[2] == pytest.approx(2.0, abs=0.2)
    assert t.command_enu_m_s[0] > 0
    assert t.health["link_up"] and t.health["mode"] == "offboard" and t.health["failsafe"] is None
    assert len(t.tracks) == 1 and t.tracks[0].identity == 2
    assert t.counters["scans.received"] > 0 and t.counters["setpoints.sent"] > 0


def test_detection_overflow_drops_the_oldest_and_counts():
    from collections import Counter

    counters = Counter()
    inbox = Inbox(3, counters)
    for k in range(5):
        inbox.put_detections(DetectionFrame.isotropic(float(k), np.zeros((0, 3)), 0.1))
    assert [f.t_s for f in inbox.take_frames()] == [2.0, 3.0, 4.0]
    assert counters["detections.dropped"] == 2 and inbox.take_frames() == ()
    inbox.put_scan(Scan(1.0, [0.0], [1.0], 5.0))
    inbox.put_scan(Scan(2.0, [0.0], [1.0], 5.0))
    assert inbox.latest_scan().t_s == 2.0 and counters["scans.replaced"] == 1
    inbox.put_scan(Scan(3.0, [0.0], [1.0], 5.0))
    assert counters["scans.replaced"] == 1     # the previous one had been consumed


def test_systemd_readiness_watchdog_and_stopping(tmp_path):
    path = str(tmp_path / "notify.sock")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(path)
    sock.setblocking(False)

    messages = []

    def drain():
        while True:
            try:
                messages.append(sock.recv(256).decode())
            except BlockingIOError:
                return

    async def main():
        notifier = Notifier({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "2000000"})
        async with Harness(config(auto_takeoff=False), notifier=notifier) as h:
            for _ in range(40):               # systemd reads as they come; the queue holds only ~10
                await h.run(0.1)
                drain()
            signal.raise_signal(signal.SIGTERM)
            await h.until(h.task.done, timeout_s=2.0)

    asyncio.run(main())
    drain()
    sock.close()
    assert messages[0].startswith("READY=1")
    assert 7 <= messages.count("WATCHDOG=1") <= 9            # every WatchdogSec/4 of 4 s
    assert "STATUS=ready" in messages and messages[-1].startswith("STOPPING=1")


SERVICE_PROCESS = """
import asyncio, sys, threading, time
import numpy as np
from dataclasses import replace
from tests.fakes.autopilot import FakeAutopilot
from tests.fakes.sensor_bus import InMemoryBus
from pacnav_onboard.service.clock import SystemClock
from pacnav_onboard.core.messages import Scan
from pacnav_onboard.service.logs import configure_logging
from pacnav_onboard.service.service import end_process, run_service
from pacnav_onboard.config.settings import MissionSettings, OnboardConfig, ServiceSettings

config = replace(OnboardConfig(), mission=MissionSettings(goal_enu_m=(40.0, 0.0)),
                 service=ServiceSettings(uav="uav1", auto_takeoff=True))
bus = InMemoryBus()
io = bus.endpoint("uav1")
autopilot = FakeAutopilot(clock=SystemClock())

def feed():
    while True:
        io.publish_scan(Scan(time.time(), np.linspace(-3, 3, 36), np.full(36, np.inf), 10.0))
        time.sleep(0.1)

def on_telemetry(t):
    print(t.phase, flush=True)

threading.Thread(target=feed, daemon=True).start()
configure_logging()
with io.subscribe_telemetry(on_telemetry):
    code = asyncio.run(run_service(config, autopilot=autopilot, sensors=io, telemetry=io))
print("exit", code, "vehicle", autopilot.vehicle_mode.value, flush=True)
end_process(code)   # as pacnav-onboard ends
"""


def test_sigterm_to_the_real_process_exits_cleanly_within_two_seconds():
    import subprocess
    import sys
    import time

    proc = subprocess.Popen([sys.executable, "-c", SERVICE_PROCESS], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 30
        for line in proc.stdout:
            if line.strip() == "navigating" or time.monotonic() > deadline:
                break
        assert line.strip() == "navigating"
        sent = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=5)
        elapsed = time.monotonic() - sent
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    assert elapsed < 2.0
    assert out.strip().splitlines()[-1] == "exit 0 vehicle hold"
    assert "shutdown requested (SIGTERM)" in err


def test_failsafe_log_is_rate_limited_but_always_ends_on_the_current_state(caplog):
    from pacnav_onboard.service.logs import ChangeLog
    from pacnav_onboard.service.service import _describe_failsafe

    async def main():
        clock = FakeClock(start_s=0.0)
        log = ChangeLog(logging.getLogger("pacnav.test"), clock, 5.0, _describe_failsafe)
        for k in range(400):                  # flapping every tick for 7.5 s, then settled in failsafe
            log.update("scan_stale" if k % 2 or k > 150 else None)
            await clock.advance(TICK)

    with caplog.at_level(logging.INFO, logger="pacnav.test"):
        asyncio.run(main())
    lines = [r.getMessage() for r in caplog.records]
    assert 2 <= len(lines) <= 4
    assert lines[-1].startswith("failsafe scan_stale")
