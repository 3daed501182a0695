"""The onboard service: the asyncio shell around the pipeline and the supervisor (docs/design.md §8).

Structure: one TaskGroup with named tasks — `control` (the pipeline, the supervisor, the heartbeat and
the setpoint stream, on absolute deadlines at planner.rate_hz), `telemetry`, and one `action:<name>`
task per autopilot request (arm, take-off, offboard, hold, land; each bounded by a timeout scope). The
autopilot link and the sensor subscription are context managers around the group, so nothing outlives
it. Setpoints and the heartbeat leave from the control loop only: if the loop stalls, the stream stops
and the autopilot's own failsafe takes over instead of a thread flying on the last setpoint.

Sensor data arrives on Zenoh's threads and crosses into the loop with `call_soon_threadsafe` into the
`Inbox` (`inbox.py`, with its overflow policy). Bad payloads are counted per reason and logged
at most once per service.log_interval_s per kind.

Exit codes: 0 after SIGTERM/SIGINT (zero velocity, hold or land, exit within 2 s); 1 after a crash in
any task (zero velocity and hold first), so systemd's Restart=on-failure restarts the service.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import dataclasses
import logging
import math
import os
import signal
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, NoReturn

from drivers.autopilot import AutopilotLink, AutopilotStatus, Mode
from drivers.payloads import Reject, Telemetry, TrackSummary
from drivers.sensor_source import Channel, SensorSource, TelemetrySink

from pacnav_onboard.supervisor import overload
from pacnav_onboard.supervisor import supervisor as sv
from pacnav_onboard.service.backends import open_autopilot, open_sensor_io
from pacnav_onboard.service.clock import Clock, SystemClock
from pacnav_onboard.service.inbox import Inbox, LoopHandoff
from pacnav_onboard.service.logs import ChangeLog, RateLimitedLog, configure_logging
from pacnav_onboard.core.compiled import compiling
from pacnav_onboard.core.messages import Scan, VelocityCommand
from pacnav_onboard.core.pipeline import Pipeline, PipelineOutput, warm_up
from pacnav_onboard.service.sd_notify import Notifier
from pacnav_onboard.config.settings import OnboardConfig

if TYPE_CHECKING:
    from pacnav_onboard.service.recording import ServiceRecording

log = logging.getLogger("pacnav.service")

#: bounds the autopilot calls of the crash failsafe, so a dead link cannot hold up the exit
FAULT_ACTION_TIMEOUT_S = 1.0


class _Exit(Exception):
    """Raised by the control task to end the task group with an exit code."""

    def __init__(self, code: int) -> None:
        super().__init__(code)
        self.code = code


def _describe_failsafe(failsafe: str | None) -> tuple[int, str]:
    if failsafe is None:
        return logging.INFO, "failsafe cleared: streaming the pipeline's command"
    return logging.WARNING, f"failsafe {failsafe}: streaming zero velocity"


def state_age_s(status: AutopilotStatus) -> float:
    """Age of the link's local position; the link stamps its state and its status on one clock,
    whatever that clock is."""
    return math.inf if status.state is None else status.t_s - status.state.t_s


def _inputs(status: AutopilotStatus, now_s: float, wall_s: float, scan: Scan | None, yaw_rad: float,
            command: VelocityCommand | None, requests, outcomes, shutdown: bool) -> sv.Inputs:
    state = status.state
    return sv.Inputs(
        now_s=now_s, link_up=status.link_up, armed=status.armed, in_air=status.in_air,
        offboard=status.mode is Mode.OFFBOARD, holding=status.mode is Mode.HOLD, mode=status.mode.value,
        external_mode_change=status.mode_changed_externally, offboard_left_after_gap_s=status.offboard_left_after_gap_s,
        altitude_m=None if state is None else float(state.position_enu_m[2]), yaw_rad=yaw_rad,
        state_age_s=state_age_s(status),
        scan_age_s=math.inf if scan is None else wall_s - scan.t_s,
        command=command, requests=tuple(requests), outcomes=tuple(outcomes), shutdown=shutdown)


class Service:
    def __init__(self, config: OnboardConfig, clock: Clock, link: AutopilotLink, sensors: SensorSource,
                 telemetry: TelemetrySink, notifier: Notifier, pipeline: Pipeline | None = None,
                 recording: ServiceRecording | None = None) -> None:
        self.config, self.clock, self.link = config, clock, link
        self.recording = recording
        self.sensors, self.telemetry, self.notifier = sensors, telemetry, notifier
        self.pipeline = pipeline if pipeline is not None else Pipeline(config)
        self.sv_state = sv.SupervisorState()
        self.counters: collections.Counter[str] = collections.Counter()
        self.inbox = Inbox(config.service.detection_queue_frames, self.counters)
        self.limited = RateLimitedLog(log, clock, config.service.log_interval_s)
        self.failsafe_log = ChangeLog(log, clock, config.service.log_interval_s, _describe_failsafe)
        self.shutdown_requested = False
        self._outcomes: list[sv.Outcome] = []
        self._actions: dict[sv.Action, asyncio.Task] = {}
        self._group: asyncio.TaskGroup | None = None
        self._last_inputs: sv.Inputs | None = None
        self._last_output: sv.Output | None = None
        self._last_pipeline: PipelineOutput | None = None
        self._last_status: AutopilotStatus | None = None
        self._yaw_rad = 0.0
        self._last_failsafe: str | None = None
        self._next_watchdog_s = -math.inf

    # -- entry ---------------------------------------------------------------------------------------

    async def run(self) -> int:
        loop = asyncio.get_running_loop()
        handoff = LoopHandoff(loop, self.inbox, self._on_reject)
        signals = self._install_signal_handlers(loop)
        code = 1
        try:
            with self.sensors.subscribe(handoff):
                async with asyncio.TaskGroup() as group:
                    self._group = group
                    group.create_task(self._control_loop(), name="control")
                    group.create_task(self._telemetry_loop(), name="telemetry")
        except* _Exit as exits:
            code = exits.exceptions[0].code
        except* Exception as crashes:
            for crash in crashes.exceptions:
                log.error("crash: %s: %s", type(crash).__name__, crash, exc_info=crash)
            await self._fault_failsafe()
            code = 1
        finally:
            for sig in signals:
                loop.remove_signal_handler(sig)
            self.notifier.stopping(f"exiting with code {code}")
        log.info("exit %d", code)
        return code

    def request_shutdown(self, reason: str = "") -> None:
        if not self.shutdown_requested:
            log.info("shutdown requested%s", f" ({reason})" if reason else "")
        self.shutdown_requested = True

    def _install_signal_handlers(self, loop: asyncio.AbstractEventLoop) -> list[int]:
        installed = []
        for sig in (signal.SIGTERM, signal.SIGINT):
            try:
                loop.add_signal_handler(sig, self.request_shutdown, signal.Signals(sig).name)
                installed.append(sig)
            except (NotImplementedError, RuntimeError, ValueError):
                pass  # not on the main thread (embedded in a test or a tool): the caller stops us
        return installed

    # -- control -------------------------------------------------------------------------------------

    async def _control_loop(self) -> None:
        period = 1.0 / self.config.planner.rate_hz
        start, k = self.clock.now(), 0
        self.notifier.ready("connecting")
        while True:
            self._tick(start + k * period)
            k += 1
            now = self.clock.now()
            if now > start + k * period:  # overran: skip the missed ticks rather than burst to catch up
                missed = math.floor((now - start) / period) - k + 1
                self.counters["control.overruns"] += 1
                self.counters["control.skipped_ticks"] += missed
                k += missed
            await self.clock.sleep_until(start + k * period)

    def _tick(self, deadline_s: float | None = None) -> None:
        now, wall = self.clock.now(), self.clock.time()
        late_s = 0.0 if deadline_s is None else max(0.0, now - deadline_s)
        status = self.link.status()
        self._last_status = status
        frames, requests = self.inbox.take_frames(), self.inbox.take_requests()
        outcomes, self._outcomes = self._outcomes, []
        scan = self.inbox.latest_scan()
        state = status.state
        if state is not None:
            self._yaw_rad = state.yaw_rad
        result = scan_in = None
        if state is not None and state_age_s(status) <= self.config.service.state_timeout_s:
            scan_in = scan if scan is not None and wall - scan.t_s <= self.config.service.scan_timeout_s else None
            result = self.pipeline.step(state, frames, scan_in, wall)
            self._last_pipeline = result
            for reason, count in result.diagnostics.rejected_detections.items():
                self.counters[f"tracker.rejected.{reason}"] += count
        elif frames:
            self.counters["detections.discarded_without_state"] += len(frames)
        overload_inputs = self._overload_inputs(status, wall, scan_in, result, late_s)

        inputs = dataclasses.replace(
            _inputs(status, now, wall, scan, self._yaw_rad, result.command if result else None, requests,
                    outcomes, self.shutdown_requested), **overload_inputs)
        previous_phase = self.sv_state.phase
        self.sv_state, out = sv.step(self.sv_state, inputs, self.config)
        self._last_inputs, self._last_output = inputs, out
        if self.recording is not None:
            # the path-history samples are a read-only view of an array the histories replace, never write
            step = None if result is None else (state, frames, scan_in, result, (
                self.pipeline.histories.track_ids, self.pipeline.histories.positions()))
            if not self.recording.tick(wall, step, inputs, out, status):
                self.counters["recorder.dropped_ticks"] += 1

        if out.heartbeat:
            self.link.send_heartbeat()
        if out.command is not None:
            self.link.send_velocity(out.command)
            self.counters["setpoints.sent"] += 1
            if out.health.phase is sv.Phase.NAVIGATING and out.health.failsafe is None \
                    and out.command is not inputs.command:   # the overload rule capped it
                self.counters["overload.limited_ticks"] += 1
        for action in out.actions:
            self._start_action(action)
        for event in out.events:
            log.info("%s", event)
        if out.health.phase is not previous_phase:
            self.notifier.status(out.health.phase.value)
        failsafe = out.health.failsafe
        if failsafe is not None and failsafe != self._last_failsafe:
            self.counters[f"failsafe.{failsafe}"] += 1
        self._last_failsafe = failsafe
        self.failsafe_log.update(failsafe)
        self._ping_watchdog(now)
        if out.exit_code is not None:
            raise _Exit(out.exit_code)

    def _overload_inputs(self, status: AutopilotStatus, wall: float, scan: Scan | None,
                         result: PipelineOutput | None, late_s: float) -> dict[str, float]:
        """What the overload rule (supervisor/overload.py) needs: the age of the command's oldest input
        now (capture to command), how late this tick ran, the clearance seen; the maxima are counted."""
        if result is None:
            return {"loop_late_s": late_s}
        elapsed = self.clock.time() - wall
        age = state_age_s(status) + elapsed
        if scan is not None:
            age = max(age, wall + elapsed - scan.t_s)
        state = status.state
        tracks = result.diagnostics.tracks.position_enu_m
        clearance = overload.clearance_m(scan, state.position_enu_m, tracks)
        for key, value in (("overload.max_input_age_ms", age), ("overload.max_loop_late_ms", late_s)):
            self.counters[key] = max(self.counters[key], int(value * 1000))
        return {"input_age_s": age, "loop_late_s": late_s, "clearance_m": clearance}

    def _ping_watchdog(self, now: float) -> None:
        interval = self.notifier.watchdog_interval_s
        if interval is not None and now >= self._next_watchdog_s:
            self.notifier.watchdog()
            self._next_watchdog_s = now + interval / 4  # systemd's advice: ping well within WatchdogSec

    def _on_reject(self, channel: Channel, reject: Reject) -> None:
        self.counters[f"rejected.{channel.value}.{reject.reason}"] += 1
        self.limited(logging.WARNING, f"reject.{channel.value}.{reject.reason}",
                     f"rejected {channel.value} payload: {reject}")

    # -- autopilot actions ---------------------------------------------------------------------------

    def _start_action(self, action: sv.Action) -> None:
        if action in (sv.Action.HOLD, sv.Action.LAND):  # hold and land pre-empt whatever is in flight
            for task in self._actions.values():
                task.cancel()
        assert self._group is not None
        self._actions[action] = self._group.create_task(self._run_action(action), name=f"action:{action.value}")

    async def _call(self, action: sv.Action) -> None:
        calls = {sv.Action.ARM: self.link.arm, sv.Action.START_OFFBOARD: self.link.start_offboard,
                 sv.Action.HOLD: self.link.hold, sv.Action.LAND: self.link.land,
                 sv.Action.TAKEOFF: lambda: self.link.takeoff(self.config.autopilot.takeoff_altitude_m)}
        await calls[action]()

    async def _run_action(self, action: sv.Action) -> None:
        ok, detail = False, ""
        try:
            async with asyncio.timeout(self.config.service.action_timeout_s):
                await self._call(action)
            ok = True
        except TimeoutError:
            detail = "no answer before action_timeout_s"
        except asyncio.CancelledError:
            detail = "pre-empted"
            raise
        except Exception as exc:  # the autopilot refused, or the link failed: an outcome, not a crash
            detail = f"{type(exc).__name__}: {exc}"
        finally:
            self._outcomes.append(sv.Outcome(action, ok, detail))
            if self._actions.get(action) is asyncio.current_task():
                del self._actions[action]
            (log.info if ok else log.warning)("%s %s%s", action.value, "done" if ok else "failed",
                                              f": {detail}" if detail else "")

    async def _fault_failsafe(self) -> None:
        """After a crash: zero velocity and hold (if this service was commanding), bounded in time."""
        if self._last_inputs is None:
            return
        out = sv.on_fault(self.sv_state, self._last_inputs, self.config)
        try:
            if out.command is not None:
                self.link.send_velocity(out.command)
            for action in out.actions:
                async with asyncio.timeout(FAULT_ACTION_TIMEOUT_S):
                    await self._call(action)
            log.warning("fault failsafe: %s", "zero velocity and " + ", ".join(a.value for a in out.actions)
                        if out.command is not None else "not commanding, nothing to do")
        except Exception as exc:
            log.error("fault failsafe incomplete: %s: %s", type(exc).__name__, exc)

    # -- telemetry -----------------------------------------------------------------------------------

    async def _telemetry_loop(self) -> None:
        period = 1.0 / self.config.service.telemetry_rate_hz
        start, k = self.clock.now(), 0
        while True:
            k += 1
            await self.clock.sleep_until(start + k * period)
            if self._last_output is not None:
                self.telemetry.publish(self.snapshot())
                self.counters["telemetry.published"] += 1
            k = max(k, math.floor((self.clock.now() - start) / period))

    def snapshot(self) -> Telemetry:
        status, out, result = self._last_status, self._last_output, self._last_pipeline
        state = status.state if status is not None else None
        command = out.command if out is not None else None
        health: dict[str, Any] = {}
        if out is not None:
            h = out.health
            health = {"link_up": h.link_up, "state_fresh": h.state_fresh, "scan_fresh": h.scan_fresh,
                      "streaming": h.streaming, "failsafe": h.failsafe, "external_control": h.external_control}
        if status is not None:
            health.update(mode=status.mode.value, armed=status.armed, in_air=status.in_air,
                          flavour=status.flavour.value)
        d = result.diagnostics if result is not None else None
        return Telemetry(
            t_s=self.clock.time(), uav=self.config.service.uav, phase=self.sv_state.phase.value,
            position_enu_m=None if state is None else tuple(state.position_enu_m),
            velocity_enu_m_s=None if state is None else tuple(state.velocity_enu_m_s),
            yaw_rad=None if state is None else state.yaw_rad,
            command_enu_m_s=None if command is None else tuple(command.velocity_enu_m_s),
            command_yaw_rad=None if command is None else command.yaw_rad,
            informed=self.config.mission.goal_enu_m is not None,
            target_id=None if d is None else d.target_id,
            target_enu_m=None if d is None or d.target_enu_m is None else tuple(d.target_enu_m),
            tracks=() if d is None else tuple(
                TrackSummary(t.track_id, t.identity, tuple(t.position_enu_m), tuple(t.velocity_enu_m_s))
                for t in d.tracks),
            health=health,
            counters={**self.counters, "autopilot.packets_rejected": status.packets_rejected if status else 0})


async def run_service(config: OnboardConfig, *, clock: Clock = SystemClock(), autopilot: AutopilotLink | None = None,
                      sensors: SensorSource | None = None, telemetry: TelemetrySink | None = None,
                      notifier: Notifier | None = None, pipeline: Pipeline | None = None,
                      record: Path | None = None) -> int:
    """Run the service until SIGTERM/SIGINT (exit 0) or a crash (exit 1). Backends not given are opened
    from the config by the registries of `pacnav_onboard.service.backends`. `record` is the file to
    record to (else `[record]` decides); the recorder closes last, after the link."""
    async with contextlib.AsyncExitStack() as stack:
        recording = None
        if record is not None or config.record.enabled or config.telemetry.foxglove_ws:
            from pacnav_onboard.service.recording import ServiceRecording, open_recorder   # mcap only when asked

            recorder = open_recorder(config, record)
            stack.callback(recorder.close)
            recording = ServiceRecording(recorder, config)
        described = type(autopilot).__name__
        if autopilot is None:
            autopilot = open_autopilot(config)
            described = f"{config.autopilot.backend} on {config.autopilot.connection}"
        if sensors is None or telemetry is None:
            io = stack.enter_context(open_sensor_io(config))
            sensors, telemetry = sensors or io, telemetry or io
        link = await stack.enter_async_context(autopilot)
        service = Service(config, clock, link, sensors, telemetry, notifier or Notifier(), pipeline, recording)
        log.info("started: uav %s, %g Hz, autopilot %s", config.service.uav, config.planner.rate_hz, described)
        return await service.run()


def _announce_compiling() -> Callable[[str], None]:
    """A callback that logs once, at the first kernel that compiles, why this start is slow."""
    said: list[str] = []

    def on_compile(name: str) -> None:
        if not said:
            said.append(name)
            log.info("compiling the pipeline's kernels: the first start after an install or an upgrade (about "
                     "25 s on 2 cores, minutes on a small board); later starts load them from the cache")
    return on_compile


def end_process(code: int) -> NoReturn:
    """End the process with `code` once its output is flushed. Everything the service opened is closed
    by then; the interpreter's own teardown (freeing numba's compiled modules) took 2.5-7.6 s on a
    loaded 2-core machine, past systemd's TimeoutStopSec and the SITL's SIGTERM bound."""
    logging.shutdown()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def run(config: OnboardConfig, record: Path | None = None) -> int:
    """Entry point of `pacnav-onboard --config FILE [--record FILE.mcap]`."""
    configure_logging()
    started = time.monotonic()
    # Before anything opens: a kernel compiled on the first control tick would stall it for seconds.
    with compiling(_announce_compiling()):
        ticks = warm_up(config)
    log.info("pipeline warmed up: %d ticks in %.1f s (first start compiles, later ones load the cache)",
             ticks, time.monotonic() - started)
    try:
        return asyncio.run(run_service(config, record=record))
    except Exception as exc:  # opening or closing a backend failed: say so in one line, let systemd retry
        log.error("fatal: %s: %s", type(exc).__name__, exc, exc_info=True)
        return 1
