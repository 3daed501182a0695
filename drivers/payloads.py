"""Versioned wire schema of everything the service exchanges on Zenoh (documented in README, "Zenoh").

Every payload starts with a 4-byte header: the magic `b"PN"`, the schema version (u8) and the payload
kind (u8). Sensor inputs follow as little-endian binary (they are high-rate and carry inf/NaN ranges,
which JSON cannot); telemetry and operator requests follow as UTF-8 JSON, for tools and people.

Decoders never raise: they return the value or a `Reject` with a stable reason (the service's counter
key) and a human-readable detail.
"""

from __future__ import annotations

import enum
import json
import math
import struct
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from pacnav_onboard.core.messages import DetectionFrame, Scan
from pacnav_onboard.core.messages import Request

MAGIC = b"PN"
VERSION = 1


class Kind(enum.IntEnum):
    DETECTIONS = 1
    SCAN = 2
    TELEMETRY = 3
    REQUEST = 4


HEADER = struct.Struct("<2sBB")
DETECTIONS_HEAD = struct.Struct("<dI")        # t_s, n
SCAN_HEAD = struct.Struct("<ddI")             # t_s, range_max_m, n
DETECTION_BYTES = 8 * (3 + 9 + 1)             # position f64×3, covariance f64×9, identity i64
BEAM_BYTES = 4 * 2                            # angle f32, range f32

MAX_DETECTIONS = 256      # per frame; a UVDAR-like sensor sees a few dozen at most
MAX_BEAMS = 4096          # per scan; 0.1° resolution over a full turn
MAX_BYTES = {
    Kind.DETECTIONS: HEADER.size + DETECTIONS_HEAD.size + MAX_DETECTIONS * DETECTION_BYTES,
    Kind.SCAN: HEADER.size + SCAN_HEAD.size + MAX_BEAMS * BEAM_BYTES,
    Kind.TELEMETRY: 256 * 1024,
    Kind.REQUEST: 256,
}
#: every reason a decoder can give, in the order they are checked
REASONS = ("too_large", "truncated", "bad_magic", "wrong_version", "wrong_kind", "too_many", "wrong_shape",
           "non_finite", "invalid", "bad_json")


@dataclass(frozen=True)
class Reject:
    reason: str
    detail: str

    def __str__(self) -> str:
        return f"{self.reason}: {self.detail}"


def _header(kind: Kind) -> bytes:
    return HEADER.pack(MAGIC, VERSION, kind)


def _check_header(data: bytes, kind: Kind) -> Reject | None:
    if len(data) > MAX_BYTES[kind]:
        return Reject("too_large", f"{len(data)} bytes > {MAX_BYTES[kind]} for {kind.name.lower()}")
    if len(data) < HEADER.size:
        return Reject("truncated", f"{len(data)} bytes, shorter than the {HEADER.size}-byte header")
    magic, version, got = HEADER.unpack_from(data)
    if magic != MAGIC:
        return Reject("bad_magic", f"starts with {magic!r}, expected {MAGIC!r}")
    if version != VERSION:
        return Reject("wrong_version", f"schema version {version}, this decoder reads {VERSION}")
    if got != kind:
        name = Kind(got).name.lower() if got in {k.value for k in Kind} else str(got)
        return Reject("wrong_kind", f"kind {name} on the {kind.name.lower()} key")
    return None


# ---- detections -----------------------------------------------------------------------------------

def encode_detections(frame: DetectionFrame) -> bytes:
    n = len(frame)
    return b"".join((
        _header(Kind.DETECTIONS), DETECTIONS_HEAD.pack(frame.t_s, n),
        frame.positions_flu_m.astype("<f8").tobytes(), frame.covariances_m2.astype("<f8").tobytes(),
        frame.identities.astype("<i8").tobytes()))


def decode_detections(data: bytes) -> DetectionFrame | Reject:
    data = bytes(data)
    if (bad := _check_header(data, Kind.DETECTIONS)) is not None:
        return bad
    head = HEADER.size + DETECTIONS_HEAD.size
    if len(data) < head:
        return Reject("truncated", f"{len(data)} bytes, shorter than the detections header")
    t_s, n = DETECTIONS_HEAD.unpack_from(data, HEADER.size)
    if n > MAX_DETECTIONS:
        return Reject("too_many", f"{n} detections > {MAX_DETECTIONS}")
    if len(data) != head + n * DETECTION_BYTES:
        return Reject("wrong_shape", f"{len(data)} bytes for {n} detections, expected {head + n * DETECTION_BYTES}")
    positions = np.frombuffer(data, "<f8", n * 3, head).reshape(n, 3)
    covariances = np.frombuffer(data, "<f8", n * 9, head + n * 24).reshape(n, 3, 3)
    identities = np.frombuffer(data, "<i8", n, head + n * 96)
    if not (math.isfinite(t_s) and np.isfinite(positions).all() and np.isfinite(covariances).all()):
        return Reject("non_finite", "time, position or covariance is not finite")
    if n and ((np.diagonal(covariances, axis1=1, axis2=2) < 0).any()
              or not np.allclose(covariances, covariances.transpose(0, 2, 1), rtol=1e-6, atol=1e-12)):
        return Reject("invalid", "covariance is not symmetric with a non-negative diagonal")
    if (identities < -1).any():
        return Reject("invalid", "identity below -1 (-1 means anonymous)")
    return DetectionFrame(t_s, positions, covariances, identities)


# ---- scans ----------------------------------------------------------------------------------------

def encode_scan(scan: Scan) -> bytes:
    return b"".join((
        _header(Kind.SCAN), SCAN_HEAD.pack(scan.t_s, scan.range_max_m, scan.angles_rad.shape[0]),
        scan.angles_rad.astype("<f4").tobytes(), scan.ranges_m.astype("<f4").tobytes()))


def decode_scan(data: bytes) -> Scan | Reject:
    data = bytes(data)
    if (bad := _check_header(data, Kind.SCAN)) is not None:
        return bad
    head = HEADER.size + SCAN_HEAD.size
    if len(data) < head:
        return Reject("truncated", f"{len(data)} bytes, shorter than the scan header")
    t_s, range_max_m, n = SCAN_HEAD.unpack_from(data, HEADER.size)
    if n > MAX_BEAMS:
        return Reject("too_many", f"{n} beams > {MAX_BEAMS}")
    if len(data) != head + n * BEAM_BYTES:
        return Reject("wrong_shape", f"{len(data)} bytes for {n} beams, expected {head + n * BEAM_BYTES}")
    with np.errstate(invalid="ignore"):  # a signalling NaN warns when widened; it is a no-return beam
        angles = np.frombuffer(data, "<f4", n, head).astype(np.float64)
        ranges = np.frombuffer(data, "<f4", n, head + n * 4).astype(np.float64)
    if not (math.isfinite(t_s) and math.isfinite(range_max_m) and np.isfinite(angles).all()):
        return Reject("non_finite", "time, maximum range or a beam angle is not finite")
    if range_max_m <= 0:
        return Reject("invalid", f"range_max_m {range_max_m} <= 0")
    if (ranges < 0).any():  # +inf and NaN mean "no return"; NaN compares false
        return Reject("invalid", "negative range")
    return Scan(t_s, angles, ranges, range_max_m)


# ---- JSON payloads: telemetry and operator requests ---------------------------------------------------

def _encode_json(kind: Kind, value: Any) -> bytes:
    return _header(kind) + json.dumps(value, separators=(",", ":"), allow_nan=False).encode()


def _decode_json(data: bytes, kind: Kind) -> Any:
    data = bytes(data)
    if (bad := _check_header(data, kind)) is not None:
        return bad
    try:
        value = json.loads(data[HEADER.size:])
    except (ValueError, RecursionError) as exc:  # UnicodeDecodeError is a ValueError
        return Reject("bad_json", str(exc)[:120])
    if not isinstance(value, dict):
        return Reject("bad_json", f"expected an object, got {type(value).__name__}")
    return value


def encode_request(request: Request) -> bytes:
    return _encode_json(Kind.REQUEST, {"action": request.value})


def decode_request(data: bytes) -> Request | Reject:
    value = _decode_json(data, Kind.REQUEST)
    if isinstance(value, Reject):
        return value
    action = value.get("action")
    known = {r.value: r for r in Request}
    if not isinstance(action, str) or action not in known:
        return Reject("invalid", f"action must be one of {sorted(known)}, got {action!r}")
    return known[action]


def _finite_or_none(values) -> list[float | None] | None:
    """JSON has no inf/NaN: non-finite numbers travel as null."""
    if values is None:
        return None
    return [float(v) if math.isfinite(v) else None for v in np.asarray(values, float).ravel()]


@dataclass(frozen=True, eq=False)
class TrackSummary:
    track_id: int
    identity: int
    position_enu_m: tuple[float, ...]
    velocity_enu_m_s: tuple[float, ...]


@dataclass(frozen=True, eq=False)
class Telemetry:
    """What the service publishes about itself, in its local ENU frame. `phase` is the supervisor
    phase; `health` its flags; `counters` the service's monotone counters (rejects, drops, overruns)."""

    t_s: float
    uav: str
    phase: str
    position_enu_m: tuple[float, ...] | None = None
    velocity_enu_m_s: tuple[float, ...] | None = None
    yaw_rad: float | None = None
    command_enu_m_s: tuple[float, ...] | None = None
    command_yaw_rad: float | None = None
    informed: bool = False
    target_id: int | None = None
    target_enu_m: tuple[float, ...] | None = None
    tracks: tuple[TrackSummary, ...] = ()
    health: Mapping[str, Any] = field(default_factory=dict)
    counters: Mapping[str, int] = field(default_factory=dict)


def encode_telemetry(t: Telemetry) -> bytes:
    def vec(v):
        return _finite_or_none(v)

    def num(x):
        return float(x) if x is not None and math.isfinite(x) else None

    return _encode_json(Kind.TELEMETRY, {
        "t_s": num(t.t_s), "uav": t.uav, "phase": t.phase,
        "state": None if t.position_enu_m is None else {
            "position_enu_m": vec(t.position_enu_m), "velocity_enu_m_s": vec(t.velocity_enu_m_s),
            "yaw_rad": num(t.yaw_rad)},
        "command": None if t.command_enu_m_s is None else {
            "velocity_enu_m_s": vec(t.command_enu_m_s), "yaw_rad": num(t.command_yaw_rad)},
        "informed": bool(t.informed),
        "target": None if t.target_id is None and t.target_enu_m is None else {
            "id": t.target_id, "position_enu_m": vec(t.target_enu_m)},
        "tracks": [{"id": k.track_id, "identity": k.identity, "position_enu_m": vec(k.position_enu_m),
                    "velocity_enu_m_s": vec(k.velocity_enu_m_s)} for k in t.tracks],
        # NumPy scalars (a freshness test on NumPy times gives np.bool_) travel as the JSON values they are
        "health": {k: v.item() if isinstance(v, np.generic) else v for k, v in t.health.items()},
        "counters": {k: int(v) for k, v in t.counters.items()},
    })


def _number(x: Any) -> float | None:
    """A JSON number as a float, else None (JSON integers may be too large for a float)."""
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        return None
    try:
        return float(x)
    except OverflowError:
        return None


def _vector(value: Any, n: int) -> tuple[float, ...] | None:
    """A list of n numbers (null = non-finite → NaN), else None."""
    if not isinstance(value, list) or len(value) != n:
        return None
    out = tuple(math.nan if v is None else _number(v) for v in value)
    return None if None in out else out


def decode_telemetry(data: bytes) -> Telemetry | Reject:
    value = _decode_json(data, Kind.TELEMETRY)
    if isinstance(value, Reject):
        return value
    t_s, uav, phase = _number(value.get("t_s")), value.get("uav"), value.get("phase")
    if t_s is None or not isinstance(uav, str) or not isinstance(phase, str):
        return Reject("invalid", "t_s (number), uav and phase (strings) are required")
    if not math.isfinite(t_s):
        return Reject("non_finite", f"t_s {t_s}")
    state = value.get("state") if isinstance(value.get("state"), dict) else {}
    command = value.get("command") if isinstance(value.get("command"), dict) else {}
    target = value.get("target") if isinstance(value.get("target"), dict) else {}
    tracks = []
    for k in value.get("tracks") if isinstance(value.get("tracks"), list) else []:
        if not (isinstance(k, dict) and isinstance(k.get("id"), int) and isinstance(k.get("identity"), int)):
            return Reject("invalid", "a track needs integer id and identity")
        position, velocity = _vector(k.get("position_enu_m"), 3), _vector(k.get("velocity_enu_m_s"), 3)
        if position is None or velocity is None:
            return Reject("wrong_shape", "a track needs 3-vectors position_enu_m and velocity_enu_m_s")
        tracks.append(TrackSummary(k["id"], k["identity"], position, velocity))

    health = value.get("health") if isinstance(value.get("health"), dict) else {}
    counters = value.get("counters") if isinstance(value.get("counters"), dict) else {}
    return Telemetry(
        t_s=t_s, uav=uav, phase=phase,
        position_enu_m=_vector(state.get("position_enu_m"), 3),
        velocity_enu_m_s=_vector(state.get("velocity_enu_m_s"), 3), yaw_rad=_number(state.get("yaw_rad")),
        command_enu_m_s=_vector(command.get("velocity_enu_m_s"), 3),
        command_yaw_rad=_number(command.get("yaw_rad")), informed=value.get("informed") is True,
        target_id=target.get("id") if isinstance(target.get("id"), int) else None,
        target_enu_m=_vector(target.get("position_enu_m"), 2), tracks=tuple(tracks), health=health,
        counters={k: v for k, v in counters.items() if isinstance(v, int)})


DECODERS = {Kind.DETECTIONS: decode_detections, Kind.SCAN: decode_scan, Kind.TELEMETRY: decode_telemetry,
            Kind.REQUEST: decode_request}
