"""The flight recorder: exact encodings, drops, a file cut by SIGKILL, replay of a recorded simulator
episode and of a recorded service, Foxglove's schemas and its WebSocket protocol."""

from __future__ import annotations

import asyncio
import dataclasses
import json
import math
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from drivers.recording import channels as ch
from drivers.recording.reading import channel_stats, read_recording
from drivers.recording.writer import McapSink, Recorder, rotated_path
from pacnav_onboard.config.settings import OnboardConfig, RecordSettings
from pacnav_onboard.core.messages import DetectionFrame, OwnState, Scan
from sim_bridge.replay import replay, report
from sim_bridge.runner import run_episode
from sim_bridge.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
# a fresh tree compiles the pipeline's kernels in the first simulated episode: on a loaded 2-core
# machine that alone can take minutes
pytestmark = pytest.mark.timeout(900)
SPEC = ch.json_channel("/test/counter", "inputs", "test.Counter", {"i": {"type": "integer"}})


def test_values_round_trip_bit_for_bit_through_json():
    rng = np.random.default_rng(3)
    own = OwnState(1.7e9 + 0.123456789, rng.normal(size=3), rng.normal(size=3), 2.0943951023931953)
    frame = DetectionFrame(own.t_s - 0.01, rng.normal(size=(2, 3)), np.stack([np.eye(3) * 0.1] * 2), [4, -1])
    ranges = rng.uniform(0.5, 8, 16)
    ranges[[2, 5]] = [np.inf, np.nan]
    scan = Scan(own.t_s, np.linspace(-np.pi, np.pi, 16, endpoint=False), ranges, 8.0)

    own2 = ch.own_state_of(json.loads(ch.encode_json(ch.own_state_json(own))))
    frame2 = ch.frame_of(json.loads(ch.encode_json(ch.frame_json(frame))))
    scan2 = ch.scan_of(json.loads(ch.encode_json(ch.scan_json(scan, 0))))
    assert own2.t_s == own.t_s and own2.yaw_rad == own.yaw_rad
    assert np.array_equal(own2.position_enu_m, own.position_enu_m)
    assert np.array_equal(frame2.positions_flu_m, frame.positions_flu_m)
    assert np.array_equal(frame2.covariances_m2, frame.covariances_m2)
    assert frame2.identities.tolist() == [4, -1]
    assert np.array_equal(scan2.ranges_m, scan.ranges_m, equal_nan=True)
    assert np.isposinf(scan2.ranges_m[2]) and np.isnan(scan2.ranges_m[5])
    empty = ch.frame_of(json.loads(ch.encode_json(ch.frame_json(DetectionFrame.isotropic(0.0, np.zeros((0, 3)), 0.1)))))
    assert len(empty) == 0 and empty.covariances_m2.shape == (0, 3, 3)


class BlockingSink:
    """A sink whose first write blocks until released, as a stalled disk would."""

    def __init__(self):
        self.writing, self.release = threading.Event(), threading.Event()
        self.written, self.closed = [], None

    def write(self, entries):
        self.writing.set()
        self.release.wait()
        self.written += entries

    def tick(self, now_s):
        pass

    def close(self, metadata):
        self.closed = metadata["pacnav.recorder"]


def _job(i):
    return lambda: [ch.Entry(SPEC, i, ch.encode_json({"i": i}))]


def test_a_full_queue_drops_and_counts_instead_of_waiting():
    sink = BlockingSink()
    recorder = Recorder([sink], queue_size=2)
    assert recorder.submit(_job(0))
    assert sink.writing.wait(5)              # the writer holds job 0 inside the stalled sink
    accepted = [recorder.submit(_job(i)) for i in range(1, 5)]
    assert accepted == [True, True, False, False]
    sink.release.set()
    recorder.close()
    assert [json.loads(e.data)["i"] for e in sink.written] == [0, 1, 2]
    assert recorder.dropped == 2 and sink.closed["dropped"] == "2"


def test_a_lossless_recorder_keeps_every_job(tmp_path):
    sink = McapSink(tmp_path / "a.mcap", {"m": {"k": "v"}}, fsync=False)
    with Recorder([sink], queue_size=1, lossless=True) as recorder:
        for i in range(50):
            recorder.submit(_job(i))
    recording = read_recording(tmp_path / "a.mcap")
    assert recording.complete and [m.json()["i"] for m in recording.messages] == list(range(50))
    assert recording.metadata["m"] == {"k": "v"} and recording.metadata["pacnav.recorder"]["dropped"] == "0"


def test_rotation_starts_new_files_each_with_the_metadata(tmp_path):
    sink = McapSink(tmp_path / "r.mcap", {"m": {"k": "v"}}, chunk_bytes=1024, rotate_bytes=4096, fsync=False)
    for i in range(600):
        sink.write([ch.Entry(SPEC, i, ch.encode_json({"i": i, "pad": "x" * 40}))])
    sink.close({})
    assert len(sink.paths) >= 3 and sink.paths[1] == rotated_path(tmp_path / "r.mcap", 1) == tmp_path / "r-001.mcap"
    parts = [read_recording(p) for p in sink.paths]
    assert all(p.complete and p.metadata["m"] == {"k": "v"} for p in parts)
    assert [m.json()["i"] for p in parts for m in p.messages] == list(range(600))


CHILD = """
import sys
from drivers.recording import channels as ch
from drivers.recording.writer import McapSink
spec = ch.json_channel("/test/counter", "inputs", "test.Counter", {"i": {"type": "integer"}})
sink = McapSink(sys.argv[1], {"m": {"k": "v"}}, chunk_bytes=2048)
size, i = 0, 0
while True:
    sink.write([ch.Entry(spec, i, ch.encode_json({"i": i, "pad": "x" * 30}))])
    i += 1
    if sink._file.tell() != size:          # a chunk reached the disk: messages 0 .. i-1 are in it
        size = sink._file.tell()
        print(i, flush=True)
"""


def test_a_file_cut_by_sigkill_reads_back_to_its_last_complete_chunk(tmp_path):
    path = tmp_path / "cut.mcap"
    child = subprocess.Popen([sys.executable, "-c", CHILD, str(path)], stdout=subprocess.PIPE, text=True,
                             cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})
    try:
        durable = 0
        for line in child.stdout:
            durable = int(line)
            if durable >= 500:
                break
        child.send_signal(signal.SIGKILL)
    finally:
        child.kill()
        child.wait()
    assert child.returncode == -signal.SIGKILL
    recording = read_recording(path)
    assert not recording.complete
    got = [m.json()["i"] for m in recording.messages]
    assert len(got) >= durable and got == list(range(len(got)))
    assert recording.metadata["m"] == {"k": "v"}


# ---- the simulator ---------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def sim_recording(tmp_path_factory):
    scenario = load_scenario(ROOT / "config/scenarios/small.toml")
    scenario = dataclasses.replace(scenario, run=dataclasses.replace(scenario.run, timeout_s=12.0))
    path = tmp_path_factory.mktemp("sim") / "run.mcap"
    result = run_episode(scenario, record=path)
    return result, read_recording(path)


def test_a_recorded_run_has_a_schema_on_every_channel_at_the_simulators_rates(sim_recording):
    result, recording = sim_recording
    assert recording.complete
    stats = {s.topic: s for s in channel_stats(recording)}
    n = result.positions_world_m.shape[1]
    assert recording.uavs() == [f"uav{i + 1}" for i in range(n)]
    steps = len(result.times_s) - 1
    for uav in recording.uavs():
        for topic in ("input", "command", "diagnostics"):
            assert stats[f"/{uav}/pipeline/{topic}"].count == steps
            assert stats[f"/{uav}/pipeline/{topic}"].rate_hz == pytest.approx(20.0, rel=1e-3)
        assert stats[f"/{uav}/scan"].rate_hz == pytest.approx(10.0, rel=0.02)
    assert stats["/world/truth"].count == steps + 1
    assert all(m.schema_name and m.schema_encoding in ("jsonschema", "protobuf") for m in recording.messages)


def test_a_recorded_run_replays_bit_identically(sim_recording):
    result, recording = sim_recording
    results = replay(recording, recording.uavs())
    steps = len(result.times_s) - 1
    assert [r.steps for r in results] == [steps] * len(results)
    assert all(r.identical == r.steps and r.missing_steps == 0 for r in results)
    assert report(results)[-1] == f"identical: {steps * len(results)} of {steps * len(results)} commands"


def test_a_replay_with_another_proximity_radius_reports_the_differences(sim_recording, tmp_path):
    # R^f decides who is a target candidate (and how much eq. (5) slows the informed drone): in this
    # short flight, unlike the switching margin, it changes whom the followers pick
    _, recording = sim_recording
    results = replay(recording, recording.uavs(), {"planner": {"proximity_radius_m": 2.0}}, tmp_path / "replay.mcap")
    assert all(r.config.planner.proximity_radius_m == 2.0 for r in results)
    assert sum(r.target_differences() for r in results) > 0
    assert sum(r.identical for r in results) < sum(r.steps for r in results)
    lines = report(results)
    assert any("target differs at" in line for line in lines)
    replayed = read_recording(tmp_path / "replay.mcap")
    assert replayed.complete and replayed.uavs() == recording.uavs()
    again = replay(replayed, replayed.uavs())   # the replayed flight, with its own config, replays identically
    assert all(r.identical == r.steps > 0 for r in again)


def test_the_foxglove_channels_decode_with_foxgloves_schema_types(sim_recording):
    from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
    from foxglove_schemas_protobuf.LaserScan_pb2 import LaserScan
    from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

    _, recording = sim_recording
    types = {"foxglove.LaserScan": LaserScan, "foxglove.SceneUpdate": SceneUpdate,
             "foxglove.PoseInFrame": PoseInFrame, "foxglove.FrameTransforms": FrameTransforms}
    decoded = {}
    for m in recording.messages:
        if m.schema_encoding == "protobuf":
            value = types[m.schema_name]()
            value.ParseFromString(m.data)
            decoded.setdefault(m.topic, value)
    assert {"/uav1/scan", "/uav1/scene", "/uav1/pose", "/tf", "/world/forest", "/world/drones"} <= set(decoded)
    assert decoded["/uav1/scan"].frame_id == "uav1/base_link" and len(decoded["/uav1/scan"].ranges) > 0
    forest = decoded["/world/forest"].entities[0]
    meta = json.loads(recording.metadata["pacnav.world"]["json"])
    assert forest.frame_id == "world" and len(forest.cylinders) == len(meta["radii_m"]) + 1   # trunks and goal
    assert decoded["/uav1/pose"].frame_id == "uav1/odom"


def test_plot_and_mcap_info_read_a_recorded_run(sim_recording, tmp_path, capsys):
    from sim_bridge.cli import main
    from sim_bridge.flight_recording import load_run

    result, recording = sim_recording
    loaded = load_run(recording)
    assert np.array_equal(loaded.positions_world_m, result.positions_world_m)
    assert loaded.outcome.success == result.outcome.success
    np.testing.assert_array_equal(loaded.target_offsets_m, result.target_offsets_m)   # who followed whom
    assert main(["plot", str(recording.path), "--out", str(tmp_path / "p.png")]) == 0
    assert (tmp_path / "p.png").stat().st_size > 10_000
    assert main(["mcap-info", str(recording.path)]) == 0
    out = capsys.readouterr().out
    line = next(x for x in out.splitlines() if x.startswith("/uav1/pipeline/input "))
    assert line.split()[-1] == "20.00"


# ---- the service -----------------------------------------------------------------------------------

def test_a_recorded_service_replays_identically_and_records_its_lifecycle(tmp_path):
    from tests.test_service import Harness, config, fly

    path = tmp_path / "service.mcap"
    cfg = dataclasses.replace(config(), record=RecordSettings(flush_interval_s=0.5))

    async def main():
        h = Harness(cfg)
        h._args["record"] = path
        async with h:
            await fly(h)
            await h.run(3.0)
        return h

    h = asyncio.run(main())
    recording = read_recording(path)
    assert recording.complete and recording.uavs() == ["uav1"]
    stats = {s.topic: s for s in channel_stats(recording)}
    assert stats["/uav1/pipeline/input"].rate_hz == pytest.approx(20.0, rel=1e-6)
    assert stats["/uav1/service/supervisor"].count >= stats["/uav1/pipeline/input"].count
    phases = [m.json()["phase"] for m in recording.on("/uav1/service/supervisor")]
    assert "navigating" in phases
    sent = [m.json()["command"] for m in recording.on("/uav1/service/supervisor") if m.json()["command"]]
    assert len(sent) == len(h.autopilot.sent)
    assert any(m.json()["armed"] for m in recording.on("/uav1/service/link"))
    results = replay(recording, ["uav1"])
    assert results[0].steps > 80 and results[0].identical == results[0].steps


# ---- the live view ---------------------------------------------------------------------------------

def test_a_foxglove_websocket_client_subscribes_and_decodes_messages():
    """Foxglove's WebSocket protocol (subprotocol foxglove.sdk.v1, the ws-protocol's successor): serverInfo
    and advertise as JSON, a subscribe request, then binary message data: opcode 1, subscription id
    (u32), log time (u64), payload."""
    import websockets
    from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame

    from drivers.recording.writer import FoxgloveSink

    config = OnboardConfig()
    pipeline_channels = ch.PipelineChannels("uav7")
    live = FoxgloveSink("127.0.0.1:0", name="test")
    recorder = Recorder([live])
    own = OwnState(5.0, [1.0, 2.0, 3.0], [0.0, 0.0, 0.0], 0.5)
    from pacnav_onboard.core.pipeline import Pipeline

    pipeline = Pipeline(config)

    def step(t):
        state = dataclasses.replace(own, t_s=t)
        out = pipeline.step(state, [], None, t)
        recorder.submit(lambda: pipeline_channels.step(t, state, [], None, out, None))

    async def client():
        async with websockets.connect(f"ws://127.0.0.1:{live.port}", subprotocols=["foxglove.sdk.v1"]) as ws:
            info = json.loads(await ws.recv())
            assert info["op"] == "serverInfo"
            step(5.0)   # the channels are advertised once they exist
            channels = {}
            while "/uav7/pose" not in channels:
                message = json.loads(await ws.recv())
                if message["op"] == "advertise":
                    channels.update({c["topic"]: c for c in message["channels"]})
            pose = channels["/uav7/pose"]
            assert pose["encoding"] == "protobuf" and pose["schemaName"] == "foxglove.PoseInFrame"
            await ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 11, "channelId": pose["id"]}]}))
            for k in range(1, 200):
                step(5.0 + 0.05 * k)
                try:
                    data = await asyncio.wait_for(ws.recv(), 0.2)
                except TimeoutError:
                    continue
                if isinstance(data, bytes) and data[0] == 1:
                    return int.from_bytes(data[1:5], "little"), int.from_bytes(data[5:13], "little"), data[13:]
            raise AssertionError("no message data")

    try:
        subscription, log_time_ns, payload = asyncio.run(client())
    finally:
        recorder.close()
    assert subscription == 11 and log_time_ns >= 5_000_000_000
    value = PoseInFrame()
    value.ParseFromString(payload)
    assert value.frame_id == "uav7/odom"
    assert (value.pose.position.x, value.pose.position.y, value.pose.position.z) == (1.0, 2.0, 3.0)
    assert math.isclose(2 * math.atan2(value.pose.orientation.z, value.pose.orientation.w), 0.5)


def test_the_foxglove_layout_shows_topics_the_recorder_writes(sim_recording):
    _, recording = sim_recording
    layout = json.loads((ROOT / "config/foxglove/pacnav.json").read_text())
    panels = layout["configById"]
    written = set(recording.topics()) | {"/uav1/service/supervisor", "/uav1/log"}   # + the service's own
    shown = {t for p in panels.values() for t in p.get("topics", {})}
    shown |= {p["topicPath"] for p in panels.values() if "topicPath" in p}
    shown |= {path["value"].split(".")[0] for p in panels.values() for path in p.get("paths", [])}
    assert shown - {f"/uav{i}/scene" for i in range(5, 7)} <= written      # small.toml flies 4 drones
    assert {p.get("followTf") for p in panels.values()} - {None} == {"world", "uav1/base_link"}


def test_the_live_view_setting_is_checked_and_opens_a_server_beside_the_file(tmp_path):
    from pacnav_onboard.config.schema import SettingsError, from_mapping
    from pacnav_onboard.service.recording import open_recorder

    with pytest.raises(SettingsError, match="foxglove_ws must be HOST:PORT or PORT"):
        from_mapping(OnboardConfig, {"telemetry": {"foxglove_ws": "localhost:web"}})
    assert from_mapping(OnboardConfig, {"telemetry": {"foxglove_ws": "8765"}}).telemetry.foxglove_ws == "8765"
    assert open_recorder(OnboardConfig(), None) is None                     # both off by default
    config = from_mapping(OnboardConfig, {"telemetry": {"foxglove_ws": "127.0.0.1:0"},
                                          "record": {"channels": ["inputs"]}})
    recorder = open_recorder(config, tmp_path / "f.mcap")
    mcap, live = recorder.sinks
    assert live.port > 0 and mcap.groups == {"inputs"}
    recorder.close()
    assert read_recording(tmp_path / "f.mcap").complete
