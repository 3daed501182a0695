"""The onboard configuration: one TOML file per drone, validated into frozen settings.

Every key, its unit, default and bounds are declared here once; `config/default.toml` is rendered from
these declarations (`python -m pacnav_onboard.config.settings > config/default.toml`) and a test keeps the two
equal. Defaults marked (ref) come from the authors' reference implementation (docs/design.md §4).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from typing import Literal

from pacnav_onboard.config.endpoints import (
    connection_error, key_prefix_error, listen_endpoint_error, name_error, zenoh_endpoint_error,
)
from pacnav_onboard.config.schema import load_toml, param, render_toml, section

#: the navigators `planner.navigator` may name; the registry in pacnav_onboard/core/planning/navigators.py
#: maps each to its factory (a test keeps the two the same)
NavigatorName = Literal["pacnav", "nearest", "boids", "couzin"]


@dataclass(frozen=True)
class PlannerSettings:
    """PACNav parameters (docs/design.md §4); the baselines read the shared ones (speeds, gains, radii)."""

    navigator: NavigatorName = param("pacnav", "what picks the target and navigation vector: PACNav or a baseline")
    rate_hz: float = param(20.0, "decision and setpoint rate, Hz (ref)", gt=0, le=200)
    proximity_radius_m: float = param(
        4.0, "R^f: neighbours closer than this are not target candidates, m (ref)", gt=0, search=(2.0, 8.0))
    safety_radius_m: float = param(1.0, "r: clearance is distance minus this, m (ref)", gt=0, search=(0.6, 1.6))
    influence_radius_m: float = param(
        1.5, "R^o: obstacles with clearance beyond this are ignored, m (ref)", gt=0, search=(0.5, 3.0))
    navigation_gain: float = param(
        1.2, "K^n: navigation vector per metre to the look-ahead point, 1/s (ref)", gt=0, search=(0.5, 3.0))
    avoidance_gain: float = param(
        1.0, "K^c: scale of the summed avoidance vectors, m^2/s (ref)", ge=0, search=(0.25, 3.0))
    min_normalised_speed: float = param(
        0.3, "V^m: floor of the informed drone's slow-down factor, in (0, 1)", gt=0, lt=1, search=(0.1, 0.9))
    lookahead_m: float = param(
        1.5, "distance to the look-ahead point a_n on the way to the target, m", gt=0, search=(0.5, 4.0))
    max_speed_m_s: float = param(1.0, "horizontal command saturation, m/s (ref)", gt=0)
    max_accel_m_s2: float = param(2.0, "limit on the change of the horizontal command, m/s^2 (0 = off)", ge=0)
    clamp_clearance_m: float = param(0.05, "smallest clearance used in 1/clearance terms, m", gt=0)
    repulsion_below_speed_m_s: float = param(0.05, "below this previous command speed, avoidance is pure repulsion, m/s", ge=0)
    history_window_s: float = param(4.0, "length of each neighbour's path history, s (ref)", gt=0, search=(2.0, 8.0))
    history_sample_s: float = param(0.5, "resampling interval of the path history, s", gt=0)
    min_history_elements: int = param(3, "criterion (iii): resampled history elements needed to be a candidate", ge=3)
    motion_threshold_m: float = param(0.02, "displacements shorter than this count as no motion, m", ge=0)
    switching_margin: float = param(
        0.3, "keep the current target unless another scores higher by this (0 = plain argmax)", ge=0, search=(0.0, 1.5))
    altitude_m: float = param(2.0, "flight height held by the vertical channel, m above the local origin", gt=0)
    altitude_gain_per_s: float = param(1.0, "vertical speed per metre of height error, 1/s", gt=0)
    max_vertical_speed_m_s: float = param(0.5, "vertical command saturation, m/s", gt=0)
    heading_mode: Literal["neighbours", "motion"] = param(
        "neighbours", "face the mean bearing of visible neighbours (camera FoV) or the direction of motion")
    scan_cluster_gap_m: float = param(0.3, "neighbouring scan returns closer than this belong to one obstacle, m", gt=0)
    faithful: bool = param(False, "true = the paper's rules exactly; false = with this project's improvements")
    gate_criterion_ii_on_tracked: bool = param(
        True, "improvement: apply criterion (ii) only while the previous target is still tracked")
    loop_aware_persistence: bool = param(
        True, "improvement: weight persistence by straightness (net displacement / path length)")
    cohesion: bool = param(
        True, "improvement: add a pull towards the centroid of the tracked neighbours to n (docs/design.md §4)")
    cohesion_follower_weight: float = param(
        0.3, "w_f: a follower's pull, as a fraction of K^n (centroid offset, capped at the look-ahead)",
        ge=0, search=(0.0, 1.0))
    cohesion_informed_weight: float = param(
        0.0, "w_i: an informed drone's pull towards the neighbours it sees, as a fraction of K^n (0 = off)",
        ge=0, search=(0.0, 0.6))
    cohesion_ramp_m: float = param(
        3.0, "the pull is zero within R^f of the centroid and grows to full over this distance beyond, m",
        gt=0, search=(0.5, 8.0))
    lost_follower: bool = param(
        True, "improvement: a follower with no target flies to where its target was last seen, then searches")
    lost_extrapolate_s: float = param(
        2.0, "the lost follower's aim is the target's last position plus its last velocity times this, s",
        ge=0, search=(0.0, 6.0))
    lost_arrival_m: float = param(
        1.0, "within this distance of its aim a lost follower stops and searches, m", gt=0, search=(0.3, 3.0))
    lost_timeout_s: float = param(
        15.0, "a lost follower that has not reached its aim by then searches where it is, s",
        gt=0, search=(3.0, 40.0))
    lost_search_s: float = param(
        10.0, "a lost follower that has searched this long without finding a target flies on a leg, s",
        gt=0, search=(3.0, 30.0))
    lost_leg_m: float = param(
        10.0, "length of each leg the way the swarm took the follower so far, m (0 = search where it is until found)",
        ge=0, search=(0.0, 20.0))
    informed_regroup: bool = param(
        True, "improvement: an informed drone that leaves its neighbours behind waits or turns back for a while")
    regroup_distance_m: float = param(
        10.0, "neighbours beyond this no longer count as kept (keep it below the detection range), m",
        gt=0, search=(5.0, 14.0))
    regroup_min_neighbours: int = param(
        2, "an informed drone regroups when fewer neighbours than this are within regroup_distance_m",
        ge=1, search=(1, 3))
    regroup_rejoin_m: float = param(
        6.0, "a regroup ends once regroup_min_neighbours are within this distance again, m",
        gt=0, search=(4.0, 12.0))
    regroup_wait_s: float = param(
        8.0, "longest a single regroup lasts before the drone goes on, s", gt=0, search=(1.0, 30.0))
    regroup_cooldown_s: float = param(
        10.0, "after a regroup that timed out, the drone goes on for at least this long, s",
        ge=0, search=(0.0, 30.0))
    regroup_return_speed_m_s: float = param(
        0.5, "speed back towards where the neighbours were last seen while regrouping (0 = stop and wait), m/s",
        ge=0, search=(0.0, 1.0))
    stall_escape: bool = param(
        True, "improvement: an informed drone held in place by trunks for stall_window_s flies unslowed by eq. (5)")
    stall_window_s: float = param(
        5.0, "a drone within stall_distance_m of one point for this long is stalled, s", gt=0, search=(2.0, 15.0))
    stall_distance_m: float = param(
        1.0, "a stalled drone is one that has not left this distance of a point, m", gt=0, search=(0.3, 3.0))
    detour: bool = param(
        True, "improvement: turn PACNav's n to the nearest direction the scan shows clear for detour_lookahead_m")
    detour_lookahead_m: float = param(
        3.0, "length of the segment along n that must be clear of scan obstacles, m",
        gt=0, search=(1.0, 6.0))
    detour_clearance_m: float = param(
        1.0, "an obstacle closer than this to the segment blocks it, m (about r)", gt=0, search=(0.5, 2.0))
    search_yaw_rate_rad_s: float = param(
        0.5, "improvement: with no neighbour in view, turn at this rate to look for them (0 = off), rad/s",
        ge=0, search=(0.0, 1.5))

    def __post_init__(self) -> None:
        if self.history_sample_s * self.min_history_elements > self.history_window_s + 1e-9:
            raise ValueError(
                "history_window_s must hold min_history_elements samples of history_sample_s "
                f"({self.min_history_elements} × {self.history_sample_s} s > {self.history_window_s} s)")
        if self.regroup_rejoin_m > self.regroup_distance_m:
            raise ValueError(f"regroup_rejoin_m ({self.regroup_rejoin_m} m) must be <= regroup_distance_m "
                             f"({self.regroup_distance_m} m)")


@dataclass(frozen=True)
class TrackerSettings:
    """Multi-target tracker (docs/design.md §5)."""

    process_accel_std_m_s2: float = param(
        1.0, "white-acceleration noise of the constant-velocity model, m/s^2", gt=0, search=(0.3, 3.0))
    initial_speed_std_m_s: float = param(
        1.5, "velocity standard deviation of a new track, m/s", gt=0, search=(0.5, 3.0))
    gate_probability: float = param(0.999, "chi-square gate: probability mass of the 3-D Mahalanobis gate", gt=0, lt=1)
    confirm_hits: int = param(3, "M: hits needed among the last N frames to confirm a track", ge=1, search=(2, 4))
    confirm_window: int = param(5, "N: frames over which M hits confirm a track", ge=1, search=(4, 8))
    delete_after_s: float = param(
        1.0, "a track with no update for this long is deleted, s (ref)", gt=0, search=(0.5, 3.0))
    max_range_m: float = param(50.0, "detections farther than this are rejected, m", gt=0)
    max_frame_age_s: float = param(0.5, "frames older than the newest processed one by more than this are rejected, s", ge=0)
    max_frame_future_s: float = param(0.2, "frames stamped later than the pipeline's clock by more than this are rejected, s", ge=0)
    min_position_std_m: float = param(0.02, "floor on a detection's position standard deviation, m", gt=0)

    def __post_init__(self) -> None:
        if self.confirm_hits > self.confirm_window:
            raise ValueError(f"confirm_hits ({self.confirm_hits}) must be <= confirm_window ({self.confirm_window})")


@dataclass(frozen=True)
class BoidsSettings:
    """Weights of the boids baseline (pacnav_onboard/core/planning/baselines.py, BoidsNavigator). Defaults
    picked on forest seeds 1000–1002 (3 of 10 informed): a stronger cohesion makes every drone rush to the
    centroid against the separation and the pipeline's avoidance, and the swarm jitters in place."""

    separation_radius_m: float = param(
        2.5, "r_s: neighbours closer than this push away (= r + R^o of the avoidance), m", gt=0, search=(1.0, 5.0))
    separation_weight: float = param(0.5, "w_s: scale of the r_s/d push, m/s at d = r_s", ge=0, search=(0.0, 2.0))
    alignment_weight: float = param(
        1.0, "w_a: fraction of the neighbours' mean velocity adopted", ge=0, search=(0.0, 2.0))
    cohesion_weight: float = param(
        0.125, "w_c: fraction of K^n (centroid - p_i) adopted, i.e. 0.15 m/s per metre at K^n = 1.2", ge=0,
        search=(0.0, 1.0))
    goal_weight: float = param(1.0, "w_g: fraction of the max speed towards the goal (informed drones)", ge=0,
                               search=(0.25, 2.0))


@dataclass(frozen=True)
class CouzinSettings:
    """Parameters of the Couzin et al. (2005) baseline (pacnav_onboard/core/planning/baselines.py,
    CouzinNavigator)."""

    repulsion_radius_m: float = param(1.5, "alpha: zone of repulsion, m", gt=0, search=(0.5, 3.0))
    # Not searched: beyond the detection range every value means "every track", the default.
    interaction_radius_m: float = param(
        1e9, "rho: zone of attraction and orientation, m (default: every track seen)", gt=0)
    # omega = 0.5 (a value of the paper's range) let 10 drones with 3 informed drift off with the group's
    # heading on forest seeds 1000–1002; omega = 1 brought all three runs home.
    goal_weight: float = param(
        1.0, "omega: weight of the preferred direction on informed drones", ge=0, search=(0.1, 3.0))
    speed_fraction: float = param(
        1.0, "s / V_max: the model's constant speed as a fraction of planner.max_speed_m_s", gt=0, le=1,
        search=(0.3, 1.0))


@dataclass(frozen=True)
class MissionSettings:
    """What this drone knows of the mission."""

    goal_enu_m: tuple[float, float] | None = param(
        None, "goal in this drone's local ENU frame, m; set only on informed drones")


@dataclass(frozen=True)
class AutopilotSettings:
    """MAVLink link to the flight controller (docs/design.md §7)."""

    backend: Literal["pymavlink", "mavsdk"] = param("pymavlink", "MAVLink implementation (pacnav_onboard/service/backends.py)")
    connection: str = param("udpin:0.0.0.0:14540", "connection string: udpin:HOST:PORT, udpout:HOST:PORT, serial:DEV:BAUD",
                            check=connection_error)
    flavour: Literal["auto", "px4", "ardupilot"] = param("auto", "autopilot type; auto = from its heartbeat")
    system_id: int = param(0, "vehicle system id; 0 = take it from the autopilot's heartbeat", ge=0, le=255)
    component_id: int = param(191, "this companion's component id (MAV_COMP_ID_ONBOARD_COMPUTER)", ge=1, le=255)
    heartbeat_timeout_s: float = param(
        5.0, "silence of every frame of the autopilot that counts as link loss (MAVLink: 4-5 missed 1 Hz heartbeats), s",
        gt=0)
    offboard_prestream_s: float = param(1.2, "PX4: setpoints streamed before asking for OFFBOARD, s", ge=1.0)
    takeoff_altitude_m: float = param(2.0, "take-off height above home, m", gt=0)
    takeoff_tolerance_m: float = param(
        0.3, "take-off counts as done within this of the take-off height (estimators and autopilots differ), m", ge=0)
    reconnect_backoff_max_s: float = param(5.0, "upper bound of the reconnect backoff, s", gt=0)
    signing_key_file: str = param(
        "", "MAVLink 2 signing: file with the 32-byte key shared with the autopilot (mode 600); empty = no signing")
    signing_timestamp_file: str = param(
        "", "where the signing timestamp is kept across restarts (writable); empty = <signing_key_file>.timestamp")
    signing_unsigned: Literal["reject", "accept"] = param(
        "reject", "with signing on, what to do with unsigned frames of the autopilot (wrongly signed ones are always "
        "dropped); every one is counted")
    offboard_loss_timeout_s: float = param(
        1.0, "the autopilot's setpoint-loss timeout (PX4 COM_OF_LOSS_T): a vehicle that left offboard after a gap "
        "of our setpoints this long left it by its failsafe (larger is the safe side), s", gt=0)


@dataclass(frozen=True)
class ZenohSettings:
    """Zenoh session used for sensor inputs and telemetry inside the drone (docs/design.md §7)."""

    mode: Literal["peer", "router", "client"] = param("peer", "session mode")
    listen: tuple[str, ...] = param((), "endpoints to listen on, e.g. tcp/127.0.0.1:7447", check=listen_endpoint_error)
    connect: tuple[str, ...] = param(("tcp/127.0.0.1:7447",), "endpoints to connect to", check=zenoh_endpoint_error)
    key_prefix: str = param("pacnav", "key expressions are <key_prefix>/<uav>/...", check=key_prefix_error)
    tls_root_ca_certificate: str = param(
        "", "TLS (endpoints tls/HOST:PORT): CA certificate (PEM file) that must sign the other side's certificate")
    tls_certificate: str = param("", "TLS: this node's certificate (PEM file), shown when listening (and connecting, with mTLS)")
    tls_private_key: str = param("", "TLS: the private key (PEM file) of tls_certificate")
    tls_mutual: bool = param(False, "mutual TLS: both sides show a certificate signed by tls_root_ca_certificate")

    def __post_init__(self) -> None:
        tls_endpoints = [e for e in (*self.listen, *self.connect) if e.startswith("tls/")]
        if tls_endpoints and not self.tls_root_ca_certificate:
            raise ValueError(f"tls endpoints ({', '.join(tls_endpoints)}) need tls_root_ca_certificate")
        if self.tls_root_ca_certificate and not tls_endpoints:
            raise ValueError("tls_root_ca_certificate is set but no listen or connect endpoint is tls/HOST:PORT")
        needs_own = any(e.startswith("tls/") for e in self.listen) or (self.tls_mutual and tls_endpoints)
        if needs_own and not (self.tls_certificate and self.tls_private_key):
            raise ValueError("listening on tls/ (or mutual TLS) needs tls_certificate and tls_private_key")


@dataclass(frozen=True)
class ServiceSettings:
    """Lifecycle and failsafes of the onboard service (docs/design.md §8)."""

    uav: str = param("uav1", "this drone's name in key expressions and logs (letters, digits, _ and -)",
                     check=name_error)
    sensor_transport: Literal["zenoh"] = param("zenoh", "transport of the sensor inputs and the telemetry")
    state_timeout_s: float = param(0.5, "own state older than this → zero velocity, s", gt=0)
    scan_timeout_s: float = param(0.5, "scan older than this → zero velocity, s", gt=0)
    telemetry_rate_hz: float = param(5.0, "telemetry publishing rate, Hz", gt=0)
    auto_takeoff: bool = param(False, "arm, take off and start navigating as soon as the link is ready")
    shutdown_action: Literal["hold", "land"] = param("hold", "what to command on SIGTERM")
    shutdown_timeout_s: float = param(
        1.5, "on SIGTERM, wait this long for the hold/land to be acknowledged, s", gt=0, le=10)
    action_timeout_s: float = param(
        5.0, "an arm, take-off, offboard, hold or land request not acknowledged by then has failed, s", gt=0)
    takeoff_timeout_s: float = param(
        30.0, "take-off height not reached by then: stream from where it is (or retry on the ground), s", gt=0)
    retry_delay_s: float = param(3.0, "wait before retrying a refused arm, take-off or offboard request, s", gt=0)
    retake_after_own_gap: bool = param(
        True, "take the vehicle back (offboard again) when the autopilot's failsafe put it in hold after a gap in "
        "our own setpoints, once the link is healthy; a pilot's or ground station's mode change is never overridden")
    detection_queue_frames: int = param(
        16, "detection frames buffered between ticks; beyond this the oldest are dropped and counted", ge=1, le=1024)
    log_interval_s: float = param(
        5.0, "a repeating log line (rejects, drops, failsafes) is printed at most once per this, s", gt=0)
    stale_share_of_clearance: float = param(
        0.25, "overload: a command covers at most this share of the clearance while its inputs are old "
        "(capture to command, plus a period and the loop's lateness; docs/faults.md)", gt=0, le=1)


#: the channel groups a recording may hold (drivers/recording/channels.py)
RecordChannel = Literal["inputs", "outputs", "view", "service"]


@dataclass(frozen=True)
class RecordSettings:
    """Flight recorder (docs/recording.md): every pipeline input and output as MCAP, written off the loop."""

    enabled: bool = param(False, "record every flight into directory (pacnav-onboard --record FILE records to FILE)")
    directory: str = param("recordings", "where recordings go when enabled, as <uav>-<UTC start time>.mcap")
    channels: tuple[RecordChannel, ...] = param(
        ("inputs", "outputs", "view", "service"),
        "channel groups recorded: inputs and outputs replay, view is what Foxglove draws, service the lifecycle")
    rotate_mib: float = param(256.0, "a new file is started after this size, MiB (0 = one file)", ge=0)
    chunk_kib: int = param(256, "MCAP chunk size, KiB: a file cut by SIGKILL or power loss loses at most one chunk",
                           ge=1, le=65536)
    flush_interval_s: float = param(
        1.0, "a chunk is written and fsync'd at the latest this long after its first message, s", gt=0)
    queue_ticks: int = param(
        512, "control ticks waiting for the writer thread; when full, ticks are dropped and counted", ge=1)


@dataclass(frozen=True)
class TelemetrySettings:
    """Live view (docs/recording.md)."""

    foxglove_ws: str = param(
        "", "HOST:PORT of Foxglove's WebSocket server with the recorder's channels, e.g. 127.0.0.1:8765 "
        "(empty = off; a bare PORT binds loopback)")

    def __post_init__(self) -> None:
        if self.foxglove_ws:
            port = self.foxglove_ws.rpartition(":")[2]
            if not port.isdigit() or int(port) > 65535:
                raise ValueError(f"foxglove_ws must be HOST:PORT or PORT, got {self.foxglove_ws!r}")


@dataclass(frozen=True)
class OnboardConfig:
    """One drone's configuration file."""

    mission: MissionSettings = section(MissionSettings, "what this drone knows of the mission")
    planner: PlannerSettings = section(PlannerSettings, "PACNav target selection, navigation and avoidance")
    tracker: TrackerSettings = section(TrackerSettings, "neighbour tracker")
    boids: BoidsSettings = section(BoidsSettings, "boids baseline (planner.navigator = \"boids\")")
    couzin: CouzinSettings = section(CouzinSettings, "Couzin baseline (planner.navigator = \"couzin\")")
    autopilot: AutopilotSettings = section(AutopilotSettings, "MAVLink autopilot link")
    zenoh: ZenohSettings = section(ZenohSettings, "Zenoh session for sensors and telemetry")
    service: ServiceSettings = section(ServiceSettings, "service lifecycle and failsafes")
    record: RecordSettings = section(RecordSettings, "flight recorder (MCAP)")
    telemetry: TelemetrySettings = section(TelemetrySettings, "live view (Foxglove WebSocket)")


def load_config(path) -> OnboardConfig:
    """Read a drone's TOML config; raises `SettingsError` naming every bad key."""
    return load_toml(OnboardConfig, path)


DEFAULT_HEADER = """PACNav onboard configuration: every key with its default.
Generated from pacnav_onboard/config/settings.py (python -m pacnav_onboard.config.settings); any key may be left out.
Units are in the key names; (ref) marks values from the authors' reference implementation."""


if __name__ == "__main__":
    sys.stdout.write(render_toml(OnboardConfig(), DEFAULT_HEADER))
