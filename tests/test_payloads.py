import json
import math
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers import payloads as p
from pacnav_onboard.core.messages import DetectionFrame, Scan
from pacnav_onboard.core.messages import Request


def frame(n=3, t_s=1.7e9 + 0.25) -> DetectionFrame:
    rng = np.random.default_rng(1)
    return DetectionFrame.isotropic(t_s, rng.normal(size=(n, 3)) * 5, 0.1, np.arange(n) - 1)


def scan(n=8) -> Scan:
    ranges = np.linspace(1.0, 9.0, n)
    ranges[1], ranges[2] = np.inf, np.nan
    return Scan(1.7e9 + 0.5, np.linspace(-np.pi, np.pi, n, endpoint=False), ranges, 10.0)


def test_detections_round_trip_exactly():
    f = frame()
    g = p.decode_detections(p.encode_detections(f))
    assert isinstance(g, DetectionFrame)
    assert g.t_s == f.t_s
    np.testing.assert_array_equal(g.positions_flu_m, f.positions_flu_m)
    np.testing.assert_array_equal(g.covariances_m2, f.covariances_m2)
    np.testing.assert_array_equal(g.identities, f.identities)
    assert len(p.decode_detections(p.encode_detections(frame(0)))) == 0


def test_scan_round_trips_with_no_return_beams():
    s = scan()
    g = p.decode_scan(p.encode_scan(s))
    assert isinstance(g, Scan) and g.t_s == s.t_s and g.range_max_m == 10.0
    np.testing.assert_allclose(g.angles_rad, s.angles_rad, atol=1e-6)   # beams travel as float32
    np.testing.assert_allclose(g.ranges_m, s.ranges_m, atol=1e-6)
    assert np.isinf(g.ranges_m[1]) and np.isnan(g.ranges_m[2])


def test_request_and_telemetry_round_trip():
    for r in Request:
        assert p.decode_request(p.encode_request(r)) is r
    t = p.Telemetry(t_s=1.7e9, uav="uav3", phase="navigating", position_enu_m=(1.0, 2.0, 2.0),
                    velocity_enu_m_s=(0.5, 0.0, 0.0), yaw_rad=0.1, command_enu_m_s=(1.0, math.inf, 0.0),
                    command_yaw_rad=0.2, informed=True, target_id=4, target_enu_m=(5.0, 6.0),
                    tracks=(p.TrackSummary(4, -1, (5.0, 6.0, 2.0), (1.0, 0.0, 0.0)),),
                    health={"link_up": True, "failsafe": None}, counters={"rejected.scan.non_finite": 2})
    g = p.decode_telemetry(p.encode_telemetry(t))
    assert isinstance(g, p.Telemetry)
    assert (g.uav, g.phase, g.position_enu_m, g.target_id, g.target_enu_m) == ("uav3", "navigating",
                                                                              (1.0, 2.0, 2.0), 4, (5.0, 6.0))
    assert math.isnan(g.command_enu_m_s[1])  # JSON has no inf: it travels as null
    assert g.tracks[0].position_enu_m == (5.0, 6.0, 2.0) and g.counters == {"rejected.scan.non_finite": 2}
    assert g.health == {"link_up": True, "failsafe": None} and g.informed


def test_telemetry_health_with_numpy_scalars_encodes_as_plain_json():
    # a freshness test on NumPy times gives np.bool_, which json cannot encode by itself
    t = p.Telemetry(t_s=1.0, uav="uav1", phase="navigating",
                    health={"state_fresh": np.bool_(True), "scan_fresh": np.bool_(False), "age_s": np.float64(0.5)})
    assert p.decode_telemetry(p.encode_telemetry(t)).health == {"state_fresh": True, "scan_fresh": False,
                                                                "age_s": 0.5}


def with_header(version=p.VERSION, kind=p.Kind.DETECTIONS, magic=p.MAGIC) -> bytes:
    return struct.pack("<2sBB", magic, version, kind)


def corrupt(data: bytes, offset: int, fmt: str, value) -> bytes:
    out = bytearray(data)
    struct.pack_into(fmt, out, offset, value)
    return bytes(out)


HEAD = p.HEADER.size + p.DETECTIONS_HEAD.size
SCAN_HEAD = p.HEADER.size + p.SCAN_HEAD.size
GOOD_DETECTIONS = p.encode_detections(frame())
GOOD_SCAN = p.encode_scan(scan())


REJECTIONS = [
    (b"\0" * (p.MAX_BYTES[p.Kind.DETECTIONS] + 1), p.decode_detections, "too_large"),
    (b"\0" * (p.MAX_BYTES[p.Kind.SCAN] + 1), p.decode_scan, "too_large"),
    (b"PN", p.decode_detections, "truncated"),
    (with_header(), p.decode_detections, "truncated"),
    (with_header(kind=p.Kind.SCAN) + b"\0" * 8, p.decode_scan, "truncated"),
    (b"XX" + GOOD_DETECTIONS[2:], p.decode_detections, "bad_magic"),
    (corrupt(GOOD_DETECTIONS, 2, "<B", 2), p.decode_detections, "wrong_version"),
    (corrupt(GOOD_SCAN, 2, "<B", 0), p.decode_scan, "wrong_version"),
    (GOOD_SCAN, p.decode_detections, "wrong_kind"),
    (GOOD_DETECTIONS, p.decode_scan, "wrong_kind"),
    (corrupt(GOOD_DETECTIONS, 3, "<B", 99), p.decode_detections, "wrong_kind"),
    (corrupt(GOOD_DETECTIONS, 12, "<I", p.MAX_DETECTIONS + 1), p.decode_detections, "too_many"),
    (corrupt(GOOD_SCAN, 20, "<I", p.MAX_BEAMS + 1), p.decode_scan, "too_many"),
    (GOOD_DETECTIONS[:-8], p.decode_detections, "wrong_shape"),
    (corrupt(GOOD_DETECTIONS, 12, "<I", 2), p.decode_detections, "wrong_shape"),
    (GOOD_SCAN + b"\0", p.decode_scan, "wrong_shape"),
    (corrupt(GOOD_DETECTIONS, 4, "<d", math.nan), p.decode_detections, "non_finite"),
    (corrupt(GOOD_DETECTIONS, HEAD, "<d", math.inf), p.decode_detections, "non_finite"),
    (corrupt(GOOD_DETECTIONS, HEAD + 3 * 24, "<d", math.nan), p.decode_detections, "non_finite"),
    (corrupt(GOOD_SCAN, 4, "<d", math.inf), p.decode_scan, "non_finite"),
    (corrupt(GOOD_SCAN, 12, "<d", math.nan), p.decode_scan, "non_finite"),
    (corrupt(GOOD_SCAN, SCAN_HEAD, "<f", math.nan), p.decode_scan, "non_finite"),
    (corrupt(GOOD_DETECTIONS, HEAD + 3 * 24, "<d", -1.0), p.decode_detections, "invalid"),      # variance < 0
    (corrupt(GOOD_DETECTIONS, HEAD + 3 * 24 + 8, "<d", 0.5), p.decode_detections, "invalid"),   # asymmetric
    (corrupt(GOOD_DETECTIONS, HEAD + 3 * 96, "<q", -7), p.decode_detections, "invalid"),        # identity
    (corrupt(GOOD_SCAN, 12, "<d", 0.0), p.decode_scan, "invalid"),                              # range_max
    (corrupt(GOOD_SCAN, SCAN_HEAD + 8 * 4, "<f", -1.0), p.decode_scan, "invalid"),               # range < 0
    (with_header(kind=p.Kind.REQUEST) + b"{nope", p.decode_request, "bad_json"),
    (with_header(kind=p.Kind.REQUEST) + b"\xff\xfe", p.decode_request, "bad_json"),
    (with_header(kind=p.Kind.REQUEST) + b"[1]", p.decode_request, "bad_json"),
    (with_header(kind=p.Kind.REQUEST) + b'{"action": "loop"}', p.decode_request, "invalid"),
    (with_header(kind=p.Kind.TELEMETRY) + b'{"uav": "u"}', p.decode_telemetry, "invalid"),
    (with_header(kind=p.Kind.TELEMETRY) + json.dumps({"t_s": 1, "uav": "u", "phase": "x", "tracks": [
        {"id": 1, "identity": -1, "position_enu_m": [1, 2], "velocity_enu_m_s": [0, 0, 0]}]}).encode(),
     p.decode_telemetry, "wrong_shape"),
    (with_header(kind=p.Kind.TELEMETRY) + b'{"t_s": 1e999, "uav": "u", "phase": "x"}', p.decode_telemetry,
     "non_finite"),
    (with_header(kind=p.Kind.TELEMETRY) + b"[" * 100_000, p.decode_telemetry, "bad_json"),
]


def test_every_reason_is_exercised():
    assert {reason for _, _, reason in REJECTIONS} == set(p.REASONS)


@pytest.mark.parametrize("data, decoder, reason", REJECTIONS)
def test_each_rejection_reason(data, decoder, reason):
    result = decoder(data)
    assert isinstance(result, p.Reject), result
    assert result.reason == reason and result.reason in p.REASONS and result.detail
    assert str(result).startswith(reason + ": ")


def test_oversize_bounds_fit_the_largest_valid_payloads():
    big = DetectionFrame.isotropic(1.0, np.zeros((p.MAX_DETECTIONS, 3)), 0.1)
    assert isinstance(p.decode_detections(p.encode_detections(big)), DetectionFrame)
    wide = Scan(1.0, np.zeros(p.MAX_BEAMS), np.ones(p.MAX_BEAMS), 5.0)
    assert isinstance(p.decode_scan(p.encode_scan(wide)), Scan)


DECODERS = list(p.DECODERS.values())


@settings(max_examples=400, deadline=None)
@given(st.binary(max_size=2048), st.sampled_from(DECODERS))
def test_decoders_never_raise_on_arbitrary_bytes(data, decoder):
    decoder(data)


@settings(max_examples=400, deadline=None)
@given(st.sampled_from(list(p.Kind)), st.binary(max_size=2048))
def test_decoders_never_raise_behind_a_valid_header(kind, body):
    p.DECODERS[kind](with_header(kind=kind) + body)


@settings(max_examples=300, deadline=None)
@given(st.sampled_from([GOOD_DETECTIONS, GOOD_SCAN]), st.lists(
    st.tuples(st.integers(0, 400), st.integers(0, 255)), min_size=1, max_size=8))
def test_decoders_never_raise_on_bit_flipped_payloads(good, flips):
    data = bytearray(good)
    for offset, value in flips:
        data[offset % len(data)] = value
    for decoder in (p.decode_detections, p.decode_scan):
        decoder(bytes(data))


json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False, allow_infinity=False) | st.text(max_size=8),
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=8), children, max_size=4),
    max_leaves=20)
telemetry_like = st.fixed_dictionaries({}, optional={
    "t_s": json_values, "uav": json_values, "phase": json_values, "state": json_values, "command": json_values,
    "target": json_values, "tracks": json_values, "health": json_values, "counters": json_values,
    "informed": json_values})


@settings(max_examples=400, deadline=None)
@given(st.one_of(telemetry_like, json_values))
def test_json_decoders_never_raise_on_arbitrary_json(value):
    body = json.dumps(value).encode()
    p.decode_telemetry(with_header(kind=p.Kind.TELEMETRY) + body)
    p.decode_request(with_header(kind=p.Kind.REQUEST) + body[:200])
