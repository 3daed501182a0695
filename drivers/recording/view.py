"""What a viewer draws, as Foxglove's well-known schemas (protobuf, encoded by `foxglove-sdk`).

Frames: `<uav>/odom` is the drone's local ENU frame (docs/design.md §3), `<uav>/base_link` its body
(FLU); in the simulator `world` is the world frame and `world → <uav>/odom` is where the drone took off.
Per step: the body's transform and pose in its local frame (FrameTransform on `/tf`, PoseInFrame), the
scan (LaserScan), and a scene (SceneUpdate) with the confirmed tracks, their path histories and a line to
the target. The layout `config/foxglove/pacnav.json` arranges these.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np
from foxglove.messages import (
    Color, CylinderPrimitive, FrameTransform, FrameTransforms, LinePrimitive, LinePrimitiveLineType, Log, LogLevel,
    LaserScan, Point3, Pose, PoseInFrame, Quaternion, SceneEntity, SceneUpdate, SpherePrimitive, TextPrimitive,
    Timestamp, Vector3,
)

from pacnav_onboard.core.messages import OwnState, Scan

from .channels import ChannelSpec, Entry, time_ns

WORLD_FRAME = "world"
TRACK_COLOUR = Color(r=0.1, g=0.5, b=1.0, a=0.9)
TARGET_COLOUR = Color(r=1.0, g=0.2, b=0.1, a=1.0)
HISTORY_COLOUR = Color(r=0.1, g=0.5, b=1.0, a=0.5)
TRUNK_COLOUR = Color(r=0.45, g=0.3, b=0.15, a=0.9)
GOAL_COLOUR = Color(r=0.1, g=0.8, b=0.2, a=0.6)
DRONE_COLOUR = Color(r=0.2, g=0.2, b=0.2, a=1.0)
INFORMED_COLOUR = Color(r=0.9, g=0.6, b=0.0, a=1.0)


def foxglove_channel(topic: str, group: str, message_type) -> ChannelSpec:
    schema = message_type.get_schema()
    return ChannelSpec(topic, group, schema.name, schema.encoding, bytes(schema.data), "protobuf")


def stamp(t_s: float) -> Timestamp:
    ns = time_ns(t_s)
    return Timestamp(ns // 1_000_000_000, ns % 1_000_000_000)


def yaw_quaternion(yaw_rad: float) -> Quaternion:
    return Quaternion(x=0.0, y=0.0, z=math.sin(yaw_rad / 2), w=math.cos(yaw_rad / 2))


def vector(p) -> Vector3:
    return Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2]) if len(p) > 2 else 0.0)


def odom_frame(uav: str) -> str:
    return f"{uav}/odom"


def body_frame(uav: str) -> str:
    return f"{uav}/base_link"


TF = foxglove_channel("/tf", "view", FrameTransforms)


def transforms(t_s: float, parent_child_pose: Sequence[tuple[str, str, Sequence[float], float]]) -> Entry:
    """One `/tf` message: (parent, child, translation, yaw) per transform."""
    return Entry(TF, time_ns(t_s), FrameTransforms(transforms=[
        FrameTransform(timestamp=stamp(t_s), parent_frame_id=parent, child_frame_id=child,
                       translation=vector(translation), rotation=yaw_quaternion(yaw))
        for parent, child, translation, yaw in parent_child_pose]).encode())


class DroneView:
    """The Foxglove channels of one drone's view of the world, in its own local frame."""

    def __init__(self, uav: str) -> None:
        self.uav = uav
        self.pose = foxglove_channel(f"/{uav}/pose", "view", PoseInFrame)
        self.scan = foxglove_channel(f"/{uav}/scan", "view", LaserScan)
        self.scene = foxglove_channel(f"/{uav}/scene", "view", SceneUpdate)
        self.log = foxglove_channel(f"/{uav}/log", "service", Log)

    def channels(self) -> list[ChannelSpec]:
        return [TF, self.pose, self.scan, self.scene]

    def step(self, now_s: float, own_state: OwnState, scan: Scan | None, new_scan: bool, diagnostics,
             histories: tuple[tuple[int, ...], np.ndarray] | None) -> list[Entry]:
        t_ns, p = time_ns(now_s), own_state.position_enu_m
        pose = Pose(position=vector(p), orientation=yaw_quaternion(own_state.yaw_rad))
        entries = [transforms(now_s, [(odom_frame(self.uav), body_frame(self.uav), p, own_state.yaw_rad)]),
                   Entry(self.pose, t_ns, PoseInFrame(timestamp=stamp(now_s), frame_id=odom_frame(self.uav),
                                                      pose=pose).encode())]
        if scan is not None and new_scan:
            entries.append(Entry(self.scan, time_ns(scan.t_s), laser_scan(scan, body_frame(self.uav))))
        if diagnostics is not None:
            entries.append(Entry(self.scene, t_ns, self.scene_update(now_s, p, diagnostics, histories)))
        return entries

    def scene_update(self, now_s: float, position_enu_m, d, histories) -> bytes:
        return drone_scene(now_s, self.uav, position_enu_m, d.tracks.track_ids, d.tracks.position_enu_m,
                           d.target_id, d.target_enu_m, None if histories is None else histories[1])

    def log_entry(self, t_s: float, level: str, message: str) -> Entry:
        levels = {"info": LogLevel.Info, "warning": LogLevel.Warning, "error": LogLevel.Error}
        return Entry(self.log, time_ns(t_s), Log(timestamp=stamp(t_s), level=levels.get(level, LogLevel.Info),
                                                 message=message, name=f"pacnav.{self.uav}").encode())


def drone_scene(t_s: float, uav: str, position_enu_m, track_ids: Sequence[int], track_positions_enu_m,
                target_id: int | None, target_enu_m, histories_enu_m: np.ndarray | None = None) -> bytes:
    """Drone `uav`'s view in its local frame: its tracks (the target in red, each labelled with its id),
    their path histories and a line from the drone to its target."""
    z = float(position_enu_m[2])
    positions = np.asarray(track_positions_enu_m, float).reshape(-1, 3)
    spheres = [SpherePrimitive(pose=Pose(position=vector(p)), size=Vector3(x=0.5, y=0.5, z=0.5),
                               color=TARGET_COLOUR if track_id == target_id else TRACK_COLOUR)
               for track_id, p in zip(track_ids, positions)]
    texts = [TextPrimitive(pose=Pose(position=vector(p + [0.0, 0.0, 0.5])), billboard=True, font_size=14.0,
                           scale_invariant=True, color=TRACK_COLOUR, text=str(track_id))
             for track_id, p in zip(track_ids, positions)]
    lines = []
    for samples in () if histories_enu_m is None else histories_enu_m:
        points = [Point3(x=x, y=y, z=z) for x, y in samples.tolist() if not math.isnan(x)]
        if len(points) > 1:
            lines.append(LinePrimitive(type=LinePrimitiveLineType.LineStrip, thickness=0.05, points=points,
                                       color=HISTORY_COLOUR))
    if target_enu_m is not None:
        lines.append(LinePrimitive(
            type=LinePrimitiveLineType.LineStrip, thickness=0.08, color=TARGET_COLOUR,
            points=[Point3(x=float(position_enu_m[0]), y=float(position_enu_m[1]), z=z),
                    Point3(x=float(target_enu_m[0]), y=float(target_enu_m[1]), z=z)]))
    entity = SceneEntity(timestamp=stamp(t_s), frame_id=odom_frame(uav), id=f"{uav}/view", spheres=spheres,
                         texts=texts, lines=lines)
    return SceneUpdate(entities=[entity]).encode()


def laser_scan(scan: Scan, frame_id: str) -> bytes:
    """Foxglove's LaserScan assumes evenly spaced beams from start to end angle, as the sensors give."""
    angles = scan.angles_rad
    return LaserScan(timestamp=stamp(scan.t_s), frame_id=frame_id, pose=Pose(orientation=yaw_quaternion(0.0)),
                     start_angle=float(angles[0]) if len(angles) else 0.0,
                     end_angle=float(angles[-1]) if len(angles) else 0.0,
                     ranges=scan.ranges_m.tolist()).encode()


def forest_scene(t_s: float, centers_m: np.ndarray, radii_m: np.ndarray, goal_m, arrival_radius_m: float,
                 height_m: float = 6.0) -> bytes:
    """The trunks as cylinders and the goal's arrival disc, in the world frame."""
    cylinders = [CylinderPrimitive(pose=Pose(position=Vector3(x=float(x), y=float(y), z=height_m / 2)),
                                   size=Vector3(x=2 * float(r), y=2 * float(r), z=height_m), bottom_scale=1.0,
                                   top_scale=1.0, color=TRUNK_COLOUR)
                 for (x, y), r in zip(np.asarray(centers_m).tolist(), np.asarray(radii_m).tolist())]
    cylinders.append(CylinderPrimitive(
        pose=Pose(position=Vector3(x=float(goal_m[0]), y=float(goal_m[1]), z=0.02)),
        size=Vector3(x=2 * arrival_radius_m, y=2 * arrival_radius_m, z=0.04), bottom_scale=1.0, top_scale=1.0,
        color=GOAL_COLOUR))
    return SceneUpdate(entities=[SceneEntity(timestamp=stamp(t_s), frame_id=WORLD_FRAME, id="forest",
                                             cylinders=cylinders)]).encode()


def drones_scene(t_s: float, uavs: Sequence[str], positions_m: np.ndarray, informed: Sequence[bool]) -> bytes:
    """Every drone's true position (world frame) as a sphere with its name."""
    spheres, texts = [], []
    for uav, p, is_informed in zip(uavs, np.asarray(positions_m, float), informed):
        colour = INFORMED_COLOUR if is_informed else DRONE_COLOUR
        spheres.append(SpherePrimitive(pose=Pose(position=vector(p)), size=Vector3(x=0.5, y=0.5, z=0.3), color=colour))
        texts.append(TextPrimitive(pose=Pose(position=vector(p + [0.0, 0.0, 0.6])), billboard=True, font_size=14.0,
                                   scale_invariant=True, color=colour, text=uav))
    return SceneUpdate(entities=[SceneEntity(timestamp=stamp(t_s), frame_id=WORLD_FRAME, id="drones",
                                             spheres=spheres, texts=texts)]).encode()
