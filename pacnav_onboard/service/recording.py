"""The service's flight recorder and live view (docs/recording.md): the shell side of `drivers.recording`.

Per control tick the loop hands over references to values that are never mutated afterwards (the
pipeline's inputs and output, the path-history samples, the supervisor's inputs and output) and goes
on; the writer thread encodes them: the pipeline's channels (`/<uav>/pipeline/...`, what replay needs),
its Foxglove view, and the service's own channels: `/<uav>/service/supervisor` (phase, failsafe reason,
the setpoint sent, the actions started, every tick), `/<uav>/service/link` (the autopilot link's state,
when it changes), `/<uav>/service/requests` (operator requests, when there are some) and `/<uav>/log`
(the supervisor's events as Foxglove Log messages).
"""

from __future__ import annotations

import datetime
import functools
import logging
import math
from pathlib import Path

from drivers.autopilot import AutopilotStatus
from drivers.recording.channels import (
    GROUPS, Entry, PipelineChannels, command_json, config_metadata, encode_json, json_channel, time_ns,
)
from drivers.recording.writer import FoxgloveSink, McapSink, Recorder

from pacnav_onboard.config.settings import OnboardConfig
from pacnav_onboard.supervisor import supervisor as sv

log = logging.getLogger("pacnav.service")


def recording_path(config: OnboardConfig, now: datetime.datetime) -> Path:
    """`[record] directory`/<uav>-<UTC start time>.mcap"""
    stamp = now.astimezone(datetime.timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    return Path(config.record.directory) / f"{config.service.uav}-{stamp}.mcap"


def open_recorder(config: OnboardConfig, path: Path | None) -> Recorder | None:
    """The recorder the config (and `--record FILE`) asks for: an MCAP file, Foxglove's live server,
    both, or None."""
    r = config.record
    sinks = []
    if path is None and r.enabled:
        path = recording_path(config, datetime.datetime.now(datetime.timezone.utc))
    if path is not None:
        sink = McapSink(path, dict([config_metadata(config.service.uav, config)]), r.channels,
                        chunk_bytes=r.chunk_kib * 1024, rotate_bytes=round(r.rotate_mib * 2**20),
                        flush_interval_s=r.flush_interval_s)
        sinks.append(sink)
        log.info("recording to %s (%s)", path, ", ".join(r.channels))
    if config.telemetry.foxglove_ws:
        live = FoxgloveSink(config.telemetry.foxglove_ws, name=f"pacnav {config.service.uav}")
        sinks.append(live)
        log.info("Foxglove live view on ws://%s (port %d)", config.telemetry.foxglove_ws, live.port)
    return Recorder(sinks, queue_size=r.queue_ticks) if sinks else None


def _status_json(status: AutopilotStatus) -> dict:
    return {"link_up": status.link_up, "armed": status.armed, "in_air": status.in_air, "mode": status.mode.value,
            "flavour": status.flavour.value, "external_mode_change": status.mode_changed_externally,
            "packets_rejected": status.packets_rejected}


class ServiceRecording:
    """Turns the control loop's ticks into recorder jobs for drone `uav`."""

    def __init__(self, recorder: Recorder, config: OnboardConfig) -> None:
        uav = config.service.uav
        # the live view gets every group, the file those configured (each sink filters); nothing else is encoded
        self.recorder = recorder
        self.pipeline = PipelineChannels(uav, GROUPS if config.telemetry.foxglove_ws else config.record.channels)
        prefix = f"/{uav}/service"
        self.supervisor = json_channel(f"{prefix}/supervisor", "service", "pacnav.Supervisor", {
            "now_s": {"type": "number"}, "phase": {"type": "string"}, "failsafe": {"type": ["string", "null"]},
            "streaming": {"type": "boolean"}, "heartbeat": {"type": "boolean"},
            "command": {"type": ["object", "null"], "description": "the setpoint sent to the autopilot"},
            "actions": {"type": "array", "items": {"type": "string"}},
            "state_age_s": {"type": ["number", "null"]}, "scan_age_s": {"type": ["number", "null"]}})
        self.link = json_channel(f"{prefix}/link", "service", "pacnav.Link", {
            "t_s": {"type": "number"}, "link_up": {"type": "boolean"}, "armed": {"type": "boolean"},
            "in_air": {"type": "boolean"}, "mode": {"type": "string"}, "flavour": {"type": "string"},
            "external_mode_change": {"type": "boolean"}, "packets_rejected": {"type": "integer"}})
        self.requests = json_channel(f"{prefix}/requests", "service", "pacnav.Requests", {
            "t_s": {"type": "number"}, "requests": {"type": "array", "items": {"type": "string"}}})
        self._link: dict | None = None

    def tick(self, wall_s: float, step: tuple | None, inputs: sv.Inputs, out: sv.Output,
             status: AutopilotStatus) -> bool:
        """One control tick; `step` is (own state, frames, scan, PipelineOutput, histories) when the
        pipeline ran. False when the recorder's queue was full and the tick was dropped."""
        return self.recorder.submit(functools.partial(self._entries, wall_s, step, inputs, out, status))

    def _entries(self, wall_s: float, step, inputs: sv.Inputs, out: sv.Output, status: AutopilotStatus) -> list[Entry]:
        t_ns = time_ns(wall_s)
        entries = []
        if step is not None:
            state, frames, scan, result, histories = step
            entries += self.pipeline.step(wall_s, state, frames, scan, result, histories)
        link = _status_json(status)
        if link != self._link:
            self._link = link
            entries.append(Entry(self.link, t_ns, encode_json({"t_s": wall_s, **link})))
        if inputs.requests:
            entries.append(Entry(self.requests, t_ns, encode_json(
                {"t_s": wall_s, "requests": [r.value for r in inputs.requests]})))
        entries.append(Entry(self.supervisor, t_ns, encode_json({
            "now_s": wall_s, "phase": out.health.phase.value, "failsafe": out.health.failsafe,
            "streaming": out.health.streaming, "heartbeat": out.heartbeat,
            "command": None if out.command is None else command_json(out.command),
            "actions": [a.value for a in out.actions],
            "state_age_s": _finite(inputs.state_age_s), "scan_age_s": _finite(inputs.scan_age_s)})))
        for event in out.events:
            entries.append(self.pipeline.view.log_entry(wall_s, "info", str(event)))
        return entries


def _finite(x: float) -> float | None:
    return x if math.isfinite(x) else None
