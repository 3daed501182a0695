"""The full-stack SITL's recording and live view (`pacnav-sim sitl --record DIR`, `--foxglove`).

The simulator process knows the truth and what the services say about themselves (their 5 Hz Zenoh
telemetry), not their pipelines: it records and serves the world (`flight_recording.WorldRecording`:
forest, true poses) and, per drone, the pose, tracks and target of its telemetry in its own local frame.
Each service records its own pipeline at full rate into DIR/uavN.mcap (`pacnav-onboard --record`).
The world loop never waits for the recorder: full queues drop and count. Everything is stamped with
UNIX time, the services' clock, so the world and the services' files line up in one timeline.
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np

from drivers.payloads import Telemetry
from drivers.recording.channels import Entry, time_ns
from drivers.recording.view import DroneView, drone_scene, transforms, body_frame, odom_frame
from drivers.recording.writer import FoxgloveSink, McapSink, Recorder

from .flight_recording import EPISODE_METADATA, WORLD_METADATA, WorldRecording, world_metadata
from .vehicles import FleetState

TRUTH_RATE_HZ = 20.0      # true poses recorded and served at this rate (the world loop runs faster)
FOREST_EVERY_S = 2.0      # the live view re-sends the forest for viewers that join later


class SitlView:
    def __init__(self, scenario, world, record_dir: Path | None, foxglove: str | None) -> None:
        sinks, self.live = [], None
        if record_dir is not None:
            metadata = {WORLD_METADATA: world_metadata(scenario, world, "pacnav (sitl)", scenario.seed)}
            sinks.append(McapSink(Path(record_dir) / "world.mcap", metadata))
        if foxglove:
            self.live = FoxgloveSink(foxglove, name=f"pacnav sitl {scenario.name}")
            sinks.append(self.live)
        self.recorder = Recorder(sinks)
        self.world = WorldRecording(self.recorder, scenario, world)
        self.views = {u: DroneView(u) for u in self.world.uavs}
        self._next_truth_s = self._next_forest_s = 0.0

    def tick(self, t_s: float, emulators) -> None:
        """After a world step stamped `t_s` (UNIX time, the clock the services stamp with)."""
        if t_s >= self._next_truth_s:
            fleet = FleetState.of([e.state for e in emulators])
            self.world.truth(t_s, fleet.positions_world_m, fleet.yaws_rad, fleet.local_positions_enu_m())
            self._next_truth_s = t_s + 1.0 / TRUTH_RATE_HZ
        if self.live is not None and t_s >= self._next_forest_s:
            self.world.forest(t_s)
            self._next_forest_s = t_s + FOREST_EVERY_S

    def telemetry(self, telemetry: Telemetry) -> None:
        view = self.views.get(telemetry.uav)
        if view is not None and telemetry.position_enu_m is not None:
            self.recorder.submit(functools.partial(self._telemetry, view, telemetry))

    @staticmethod
    def _telemetry(view: DroneView, t: Telemetry) -> list[Entry]:
        position = np.array(t.position_enu_m, float)
        target = None if t.target_enu_m is None else np.array(t.target_enu_m, float)
        tracks = [k.track_id for k in t.tracks]
        track_positions = np.array([k.position_enu_m for k in t.tracks], float).reshape(-1, 3)
        return [transforms(t.t_s, [(odom_frame(view.uav), body_frame(view.uav), position, t.yaw_rad or 0.0)]),
                Entry(view.scene, time_ns(t.t_s), drone_scene(t.t_s, view.uav, position, tracks, track_positions,
                                                              t.target_id, target))]

    def close(self, episode_start_s: float | None) -> None:
        """`episode_start_s`: the UNIX time the episode clock started (None: it never did)."""
        self.recorder.close({EPISODE_METADATA: {"start_s": "" if episode_start_s is None else repr(episode_start_s)}})
