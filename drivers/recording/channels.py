"""Channels of one drone's pipeline, JSON-encoded so that a recording replays bit for bit.

Floats are written in their shortest round-trip form (orjson, which is several times faster than the
standard library's encoder on the control loop's CPU budget), so a decoded value is the value
that was encoded; JSON has no inf or NaN, so a non-finite number is written as the string "inf", "-inf"
or "nan" (scans mark beams without a return that way). Every channel has a JSON schema, and belongs to a
group (`inputs`, `outputs`, `view`, `service`, `world`) that the `[record] channels` setting selects.

Per step of the pipeline: `/<uav>/pipeline/input` (the step's clock, own state, detection frames and
the sequence number of the scan it was handed), `/<uav>/pipeline/scan` (each scan once, when first
handed over: the pipeline converts a scan once and reuses it while the same one is handed again),
`/<uav>/pipeline/command` and `/<uav>/pipeline/diagnostics` (tracks, path histories, candidate scores,
target, navigation and avoidance vectors, mode). Steps are numbered, so a gap shows a dropped message.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
import orjson

from pacnav_onboard.config.schema import from_mapping, to_mapping
from pacnav_onboard.config.settings import OnboardConfig
from pacnav_onboard.core.messages import DetectionFrame, OwnState, Scan, VelocityCommand

GROUPS = ("inputs", "outputs", "view", "service", "world")
CONFIG_METADATA = "pacnav.config/"


def config_metadata(uav: str, config: OnboardConfig) -> tuple[str, dict[str, str]]:
    """Drone `uav`'s config as a metadata record, in exact JSON (floats round-trip), so that a replay
    flies exactly what was flown with nothing but the file."""
    return CONFIG_METADATA + uav, {"json": json.dumps(to_mapping(config))}


def config_from_metadata(metadata: dict[str, dict[str, str]], uav: str, source: str = "") -> OnboardConfig:
    return from_mapping(OnboardConfig, json.loads(metadata[CONFIG_METADATA + uav]["json"]), source)


@dataclass(frozen=True)
class ChannelSpec:
    """One MCAP channel: its topic, the group that selects it, its schema and message encoding."""

    topic: str
    group: str
    schema_name: str
    schema_encoding: str      # "jsonschema" or "protobuf"
    schema_data: bytes
    message_encoding: str     # "json" or "protobuf"


@dataclass(frozen=True, eq=False)
class Entry:
    """One message ready for a sink."""

    channel: ChannelSpec
    log_time_ns: int
    data: bytes


def time_ns(t_s: float) -> int:
    """Seconds (UNIX time on a drone, episode time in the simulator) as MCAP's nanoseconds (≥ 0)."""
    return max(0, round(t_s * 1e9))


def json_channel(topic: str, group: str, name: str, properties: dict[str, Any]) -> ChannelSpec:
    schema = {"title": name, "type": "object", "properties": properties}
    return ChannelSpec(topic, group, name, "jsonschema", json.dumps(schema).encode(), "json")


def encode_json(value: Any) -> bytes:
    """JSON with every float in its shortest round-trip form (orjson; numpy arrays as nested lists)."""
    return orjson.dumps(value, option=orjson.OPT_SERIALIZE_NUMPY)


# ---- exact numbers ----------------------------------------------------------------------------------

NUMBER = {"type": ["number", "string"], "description": "a float; 'inf', '-inf' or 'nan' when not finite"}
NUMBER_OR_NULL = {"type": ["number", "string", "null"]}


def _array(items: Any, depth: int) -> dict:
    schema = items
    for _ in range(depth):
        schema = {"type": "array", "items": schema}
    return schema


def number(x: float) -> float | str:
    x = float(x)
    return x if math.isfinite(x) else repr(x)


def numbers(array: np.ndarray) -> np.ndarray | list:
    """An array for `encode_json`: itself when finite (orjson writes it), else nested lists of exact
    floats with the non-finite ones as strings."""
    array = np.ascontiguousarray(array, dtype=float)
    finite = np.isfinite(array)
    if finite.all():
        return array
    flat = array.ravel().tolist()
    for i in np.flatnonzero(~finite.ravel()).tolist():
        flat[i] = repr(flat[i])
    return flat if array.ndim == 1 else np.array(flat, dtype=object).reshape(array.shape).tolist()


def to_array(values: Any, shape: tuple[int, ...] | None = None) -> np.ndarray:
    """Nested lists from `numbers` back to a float64 array (of `shape` when given, for empty lists)."""
    array = np.array(values, dtype=float) if values else np.zeros(shape or (0,))
    return array.reshape(shape) if shape is not None else array


# ---- core values ------------------------------------------------------------------------------------

def own_state_json(s: OwnState) -> dict:
    return {"t_s": s.t_s, "position_enu_m": numbers(s.position_enu_m),
            "velocity_enu_m_s": numbers(s.velocity_enu_m_s), "yaw_rad": number(s.yaw_rad)}


def own_state_of(d: dict) -> OwnState:
    return OwnState(d["t_s"], to_array(d["position_enu_m"]), to_array(d["velocity_enu_m_s"]), float(d["yaw_rad"]))


def frame_json(f: DetectionFrame) -> dict:
    return {"t_s": f.t_s, "positions_flu_m": numbers(f.positions_flu_m),
            "covariances_m2": numbers(f.covariances_m2), "identities": f.identities.tolist()}


def frame_of(d: dict) -> DetectionFrame:
    n = len(d["identities"])
    return DetectionFrame(d["t_s"], to_array(d["positions_flu_m"], (n, 3)), to_array(d["covariances_m2"], (n, 3, 3)),
                          np.array(d["identities"], dtype=np.int64))


def scan_json(s: Scan, seq: int) -> dict:
    return {"seq": seq, "t_s": s.t_s, "angles_rad": numbers(s.angles_rad), "ranges_m": numbers(s.ranges_m),
            "range_max_m": s.range_max_m}


def scan_of(d: dict) -> Scan:
    return Scan(d["t_s"], to_array(d["angles_rad"]), to_array(d["ranges_m"]), d["range_max_m"])


def command_json(c: VelocityCommand) -> dict:
    return {"velocity_enu_m_s": numbers(c.velocity_enu_m_s), "yaw_rad": number(c.yaw_rad)}


def command_of(d: dict) -> VelocityCommand:
    return VelocityCommand(to_array(d["velocity_enu_m_s"]), float(d["yaw_rad"]))


VECTOR = _array(NUMBER, 1)
OWN_STATE = {"type": "object", "properties": {"t_s": {"type": "number"}, "position_enu_m": VECTOR,
                                              "velocity_enu_m_s": VECTOR, "yaw_rad": NUMBER}}
FRAME = {"type": "object", "properties": {"t_s": {"type": "number"}, "positions_flu_m": _array(NUMBER, 2),
                                          "covariances_m2": _array(NUMBER, 3),
                                          "identities": _array({"type": "integer"}, 1)}}
COMMAND = {"type": "object", "properties": {"velocity_enu_m_s": VECTOR, "yaw_rad": NUMBER}}


class PipelineChannels:
    """The channels of drone `uav`'s pipeline (and its Foxglove view, `view.DroneView`), and the
    messages of one step (called in order, on the writer's thread: the scan numbering follows the
    objects the pipeline was handed)."""

    def __init__(self, uav: str, groups: Sequence[str] = GROUPS) -> None:
        self.uav = uav
        self.groups = frozenset(groups)
        prefix = f"/{uav}/pipeline"
        self.input = json_channel(f"{prefix}/input", "inputs", "pacnav.PipelineInput", {
            "step": {"type": "integer"}, "now_s": {"type": "number"}, "own_state": OWN_STATE,
            "frames": {"type": "array", "items": FRAME},
            "scan_seq": {"type": ["integer", "null"], "description": "the scan handed to this step, null for none"}})
        self.scan = json_channel(f"{prefix}/scan", "inputs", "pacnav.Scan", {
            "seq": {"type": "integer"}, "t_s": {"type": "number"}, "angles_rad": VECTOR, "ranges_m": VECTOR,
            "range_max_m": {"type": "number"}})
        self.command = json_channel(f"{prefix}/command", "outputs", "pacnav.Command", {
            "step": {"type": "integer"}, "now_s": {"type": "number"}, **COMMAND["properties"]})
        track = {"type": "object", "properties": {
            "id": {"type": "integer"}, "identity": {"type": "integer"}, "position_enu_m": VECTOR,
            "velocity_enu_m_s": VECTOR, "position_std_m": VECTOR, "last_update_s": NUMBER,
            "history_enu_m": {**_array(NUMBER_OR_NULL, 2), "description": "H_ij samples, newest first"}}}
        self.diagnostics = json_channel(f"{prefix}/diagnostics", "outputs", "pacnav.Diagnostics", {
            "step": {"type": "integer"}, "now_s": {"type": "number"}, "mode": {"type": "string"},
            "informed": {"type": "boolean"}, "target_id": {"type": ["integer", "null"]},
            "target_enu_m": {"type": ["array", "null"], "items": NUMBER}, "target_switched": {"type": "boolean"},
            "candidate_scores": {"type": "object", "additionalProperties": NUMBER},
            "navigation_enu_m_s": VECTOR, "avoidance_enu_m_s": VECTOR, "obstacle_count": {"type": "integer"},
            "rejected_detections": {"type": "object", "additionalProperties": {"type": "integer"}},
            "tracks": {"type": "array", "items": track}})
        from .view import DroneView   # the view's module builds on this one's ChannelSpec

        self.view = DroneView(uav)
        self._step = 0
        self._scan: Scan | None = None
        self._scan_seq = -1

    def channels(self) -> list[ChannelSpec]:
        return [c for c in (self.input, self.scan, self.command, self.diagnostics, *self.view.channels())
                if c.group in self.groups]

    def step(self, now_s: float, own_state: OwnState, frames: Sequence[DetectionFrame], scan: Scan | None,
             output, histories: tuple[tuple[int, ...], np.ndarray] | None = None) -> list[Entry]:
        """The messages of one pipeline step: its inputs, `output` (a PipelineOutput) and the path
        histories (track ids, samples (n, slots, 2)) after it."""
        t_ns, step, entries = time_ns(now_s), self._step, []
        self._step += 1
        new_scan = scan is not None and scan is not self._scan
        if new_scan:
            self._scan, self._scan_seq = scan, self._scan_seq + 1
        if "inputs" in self.groups:
            if new_scan:
                entries.append(Entry(self.scan, time_ns(scan.t_s), encode_json(scan_json(scan, self._scan_seq))))
            entries.append(Entry(self.input, t_ns, encode_json({
                "step": step, "now_s": now_s, "own_state": own_state_json(own_state),
                "frames": [frame_json(f) for f in frames], "scan_seq": None if scan is None else self._scan_seq})))
        if "outputs" in self.groups:
            entries.append(Entry(self.command, t_ns, encode_json(
                {"step": step, "now_s": now_s, **command_json(output.command)})))
            entries.append(Entry(self.diagnostics, t_ns, encode_json(
                diagnostics_json(step, now_s, output.diagnostics, histories))))
        if "view" in self.groups:
            entries += self.view.step(now_s, own_state, scan, new_scan, output.diagnostics, histories)
        return entries


def diagnostics_json(step: int, now_s: float, d, histories) -> dict:
    tracks = d.tracks
    samples = {}
    if histories is not None:
        ids, positions = histories
        samples = {track_id: positions[row] for row, track_id in enumerate(ids)}
    std = np.sqrt(np.diagonal(tracks.position_covariance_m2, axis1=1, axis2=2))
    return {
        "step": step, "now_s": now_s, "mode": d.mode, "informed": d.informed, "target_id": d.target_id,
        "target_enu_m": None if d.target_enu_m is None else numbers(d.target_enu_m),
        "target_switched": d.target_switched,
        "candidate_scores": {str(k): number(v) for k, v in d.candidate_scores.items()},
        "navigation_enu_m_s": numbers(d.navigation_enu_m_s), "avoidance_enu_m_s": numbers(d.avoidance_enu_m_s),
        "obstacle_count": d.obstacle_count, "rejected_detections": dict(d.rejected_detections),
        "tracks": [{"id": track_id, "identity": int(tracks.identities[row]),
                    "position_enu_m": numbers(tracks.position_enu_m[row]),
                    "velocity_enu_m_s": numbers(tracks.velocity_enu_m_s[row]), "position_std_m": numbers(std[row]),
                    "last_update_s": number(tracks.last_update_s[row]),
                    "history_enu_m": _history(samples.get(track_id))}
                   for row, track_id in enumerate(tracks.track_ids)]}


def _history(samples: np.ndarray | None) -> list:
    """Path-history samples, newest first, with missing slots (NaN) as null."""
    if samples is None:
        return []
    return [None if math.isnan(x) else [x, y] for x, y in samples.tolist()]
