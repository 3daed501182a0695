"""`pacnav-sim run --record FILE.mcap`: the in-process simulator's episode as a flight recording.

The file holds what a drone's service records (`drivers.recording`: each drone's pipeline inputs,
outputs and view on `/<uav>/...`, its config in the metadata `pacnav.config/<uav>`) plus the world: the
scenario's draw in the metadata `pacnav.world` (trunks, start points, goal, who is informed), the forest
as a scene, and every drone's true pose per tick (`/world/truth`, JSON; `/world/drones`, a scene; `/tf`
from `world` to each drone's local frame). `pacnav-sim replay` and `pacnav-sim plot` read it back
(`replay.py`, `load_run`). The full-stack SITL records its world with the same channels
(`sitl_view.py`), each service its own pipeline.
"""

from __future__ import annotations

import functools
import json
from pathlib import Path
from typing import Sequence

import numpy as np

from drivers.recording.channels import (
    GROUPS, Entry, PipelineChannels, config_from_metadata, config_metadata, encode_json, json_channel, numbers, time_ns,
)
from drivers.recording.reading import Recording
from drivers.recording.view import WORLD_FRAME, drones_scene, forest_scene, foxglove_channel, odom_frame, transforms
from drivers.recording.writer import McapSink, Recorder
from pacnav_onboard.config.settings import OnboardConfig
from pacnav_onboard.core.messages import OwnState

from .world import Forest, World

WORLD_METADATA = "pacnav.world"
EPISODE_METADATA = "pacnav.episode"

TRUTH = json_channel("/world/truth", "world", "pacnav.Truth", {
    "t_s": {"type": "number"}, "positions_world_m": {"type": "array", "items": {"type": "array"}},
    "yaws_rad": {"type": "array", "items": {"type": "number"}}})


def _scene_channel(topic: str):
    from foxglove.messages import SceneUpdate

    return foxglove_channel(topic, "world", SceneUpdate)


FOREST = _scene_channel("/world/forest")
DRONES = _scene_channel("/world/drones")


def uav_name(i: int) -> str:
    return f"uav{i + 1}"


def config_of(recording: Recording, uav: str) -> OnboardConfig:
    return config_from_metadata(recording.metadata, uav, f"{recording.path} ({uav})")


def world_metadata(scenario, world: World, controller: str, seed: int) -> dict[str, str]:
    forest = world.forest
    return {"json": json.dumps({
        "scenario": scenario.name, "controller": controller, "seed": seed, "dt_s": scenario.run.dt_s,
        "arrival_radius_m": scenario.arrival_radius_m, "body_radius_m": scenario.swarm.body_radius_m,
        "timeout_s": scenario.run.timeout_s, "detection_range_m": scenario.sensors.detections.range_m,
        "size_m": forest.size_m.tolist(), "centers_m": forest.centers_m.tolist(), "radii_m": forest.radii_m.tolist(),
        "start_positions_m": world.start_positions_m.tolist(), "informed": world.informed.tolist(),
        "goal_m": world.goal_m.tolist(), "start_yaw_rad": world.start_yaw_rad})}


class WorldRecording:
    """The world's channels: the forest once (and again on `forest()`, for viewers joining late), every
    drone's true pose on `truth()`."""

    def __init__(self, recorder: Recorder, scenario, world: World) -> None:
        self.recorder, self.scenario, self.world = recorder, scenario, world
        self.uavs = [uav_name(i) for i in range(len(world.start_positions_m))]
        self.informed = world.informed.tolist()
        self.forest(0.0)

    def forest(self, t_s: float) -> bool:
        w = self.world
        return self.recorder.submit(lambda: [Entry(FOREST, time_ns(t_s), forest_scene(
            t_s, w.forest.centers_m, w.forest.radii_m, w.goal_m, self.scenario.arrival_radius_m))])

    def truth(self, t_s: float, positions_world_m: np.ndarray, yaws_rad: np.ndarray, local_enu_m: np.ndarray) -> bool:
        """Every drone's true pose at `t_s` (world frame) and where its local frame lies in the world."""
        return self.recorder.submit(functools.partial(self._truth, t_s, np.array(positions_world_m, float),
                                                      np.array(yaws_rad, float), np.array(local_enu_m, float)))

    def _truth(self, t_s: float, positions: np.ndarray, yaws: np.ndarray, local: np.ndarray) -> list[Entry]:
        t_ns = time_ns(t_s)
        origins = positions - local   # the odometry's origin (start point plus drift) in the world
        return [Entry(TRUTH, t_ns, encode_json({"t_s": t_s, "positions_world_m": numbers(positions),
                                               "yaws_rad": numbers(yaws)})),
                Entry(DRONES, t_ns, drones_scene(t_s, self.uavs, positions, self.informed)),
                transforms(t_s, [(WORLD_FRAME, odom_frame(u), o, 0.0) for u, o in zip(self.uavs, origins)])]


class SimRecording(WorldRecording):
    """Records one in-process episode into `path`: the world and every drone's pipeline. Every
    submission waits for room (lossless): the simulator has no deadline to keep."""

    def __init__(self, path: str | Path, scenario, world: World, configs: Sequence[OnboardConfig], controller: str,
                 seed: int, groups: Sequence[str] = GROUPS) -> None:
        uavs = [uav_name(i) for i in range(len(configs))]
        metadata = {WORLD_METADATA: world_metadata(scenario, world, controller, seed)}
        metadata.update(config_metadata(u, c) for u, c in zip(uavs, configs))
        # no fsync: a simulated flight is not cut by a power loss, and fsync would slow the episode down
        self.sink = McapSink(path, metadata, groups, fsync=False)
        super().__init__(Recorder([self.sink], lossless=True), scenario, world)
        self.drones = [PipelineChannels(u, groups) for u in uavs]

    @property
    def paths(self) -> list[Path]:
        return self.sink.paths

    def step(self, i: int, t_s: float, own_state: OwnState, frames, scan, output, histories) -> None:
        """Drone i's pipeline step (histories: the pipeline's `PathHistories` after it)."""
        self.recorder.submit(functools.partial(self.drones[i].step, t_s, own_state, frames, scan, output,
                                               (histories.track_ids, histories.positions())))

    def close(self) -> None:
        self.recorder.close()


def load_run(recording: Recording):
    """The `runner.RunResult` of a recorded episode (its metrics recomputed from the recorded truth),
    for `plots.plot_run`; who followed whom from each drone's recorded target."""
    from .metrics import analyse_run
    from .runner import RunResult

    meta = json.loads(recording.metadata[WORLD_METADATA]["json"])
    # the SITL records world time; its episode clock starts when every drone is airborne
    start_s = float(recording.metadata.get(EPISODE_METADATA, {}).get("start_s") or 0.0)
    forest = Forest.from_trees(meta["size_m"], meta["centers_m"], meta["radii_m"])
    world = World(forest, np.array(meta["start_positions_m"], float), np.array(meta["informed"], bool),
                  np.array(meta["goal_m"], float), meta["start_yaw_rad"])
    truth = [m.json() for m in recording.on(TRUTH.topic)]
    times = np.array([t["t_s"] for t in truth]) - start_s
    positions = np.array([t["positions_world_m"] for t in truth], float)[:, :, :2]
    n = positions.shape[1]
    offsets = np.full((len(times), n, 2), np.nan)
    row_of = {t["t_s"]: k for k, t in enumerate(truth)}
    local: dict[tuple[str, int], np.ndarray] = {}
    uavs = [uav_name(i) for i in range(n)]
    for i, uav in enumerate(uavs):
        for m in recording.on(f"/{uav}/pipeline/input"):
            d = m.json()
            local[(uav, d["step"])] = np.array(d["own_state"]["position_enu_m"][:2], float)
        for m in recording.on(f"/{uav}/pipeline/diagnostics"):
            d = m.json()
            k, own = row_of.get(d["now_s"]), local.get((uav, d["step"]))
            if k is None or own is None or d["target_id"] is None:
                continue
            # as recorder.PipelineRecorder: the followed track's estimate, else the navigator's target
            track = next((t for t in d["tracks"] if t["id"] == d["target_id"]), None)
            target = d["target_enu_m"] if track is None else track["position_enu_m"]
            if target is not None:
                offsets[k, i] = np.array(target[:2], float) - own
    switches = np.array([sum(m.json()["target_switched"] for m in recording.on(f"/{u}/pipeline/diagnostics"))
                         for u in uavs], dtype=np.int64)
    outcome = analyse_run(times, positions, forest, world.goal_m, meta["arrival_radius_m"], meta["body_radius_m"],
                          meta["timeout_s"], meta["detection_range_m"])
    has_targets = bool(np.isfinite(offsets).any())
    return RunResult(meta["scenario"], meta["controller"], meta["seed"], world, meta["arrival_radius_m"],
                     meta["body_radius_m"], times, positions, switches, outcome, 0.0,
                     offsets if has_targets else None)
