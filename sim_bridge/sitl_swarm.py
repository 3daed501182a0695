"""The real-time world of the full-stack SITL (`pacnav-sim sitl`): one loop owns the truth of every
vehicle, the emulated autopilots decide what the airframes are asked to do, and the simulated sensors
report on the truth to each drone's service over Zenoh.

Per world tick (real time, `rate_hz`, 50 Hz by default) `SwarmWorld.step`:
  1. asks every `VehicleEmulator` for its flight controller's velocity and heading (`control`),
  2. advances the whole fleet with `world_step.WorldStep` (the in-process simulator's dynamics, the
     scenario's [dynamics]), in sub-steps of at most `max_substep_s` when the loop was late, and by at
     most `max_step_s` (one sensor period in the SITL): a loop that cannot keep real time slows the
     world's clock instead of letting the vehicles fly ahead of the sensors that report on them; how
     far the world fell behind is `truncated_s`,
  3. hands every emulator its stepped vehicle back (`set_state`: the ground stops it),
  4. records the positions (the trajectory the metrics and the plot are computed from),
  5. fires the detection and LiDAR sensors that are due (`WorldStep.sense`, as the in-process
     simulator does) on the true positions, stamped with the UNIX capture time the services judge
     staleness by,
  6. updates the `Episode` (take-off latch, the clock, arrival, timeout).
The caller then sends each emulator's due telemetry and publishes the sensor outputs. Everything runs
on one event loop, so MAVLink messages are handled between ticks, never during one.

`Episode` is the referee, pure: the episode clock starts when every drone has been airborne at its
take-off height (take-off is not counted in `run.timeout_s`, so times to goal compare with `pacnav-sim
run`, whose drones start in the air); the trajectory still includes the take-off, at negative times.
`ZenohHub` is the simulator's one Zenoh session: it listens on loopback, publishes every drone's
detections and scans on `<prefix>/<uav>/detections|scan`, and watches every service's telemetry.
"""

from __future__ import annotations

import contextlib
import math
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from drivers import payloads
from drivers.payloads import Reject, Telemetry
from drivers.sensor_source import Channel
from drivers.zenoh_io import ZenohSession, key_expr
from pacnav_onboard.config.settings import AutopilotSettings, ZenohSettings

from .emulator.vehicle import VehicleEmulator
from .scenario import DynamicsSpec, Scenario
from .vehicles import FleetState
from .world import World
from .world_step import SensorOutput, WorldStep

class EpisodeEnd:
    ARRIVED = "arrived"          # every drone within the arrival radius
    TIMEOUT = "timeout"          # run.timeout_s after the clock started
    NO_TAKEOFF = "no_takeoff"    # not every drone airborne within the start-up bound
    STOPPED = "stopped"          # ended from outside (interrupt, a service died)


@dataclass
class Episode:
    """When the episode clock starts and when the episode ends; times are world seconds (0 = the
    world loop started, vehicles on the ground)."""

    count: int
    goal_m: np.ndarray
    arrival_radius_m: float
    timeout_s: float
    airborne_height_m: float
    startup_timeout_s: float
    #: a drone counts as airborne once armed and within this of its take-off height (the service's rule)
    airborne_tolerance_m: float = AutopilotSettings.takeoff_tolerance_m
    airborne_at_s: list[float | None] = field(init=False)
    start_s: float | None = field(default=None, init=False)   # the clock's zero: all airborne
    end_s: float | None = field(default=None, init=False)
    end: str | None = field(default=None, init=False)

    def __post_init__(self) -> None:
        self.goal_m = np.asarray(self.goal_m, dtype=float)
        self.airborne_at_s = [None] * self.count

    @property
    def ended(self) -> bool:
        return self.end is not None

    def elapsed_s(self, t_s: float) -> float | None:
        """Episode time (on the clock that starts with everyone airborne), None before it starts."""
        return None if self.start_s is None else t_s - self.start_s

    def update(self, t_s: float, positions_xy_m: np.ndarray, heights_m: np.ndarray, armed: Sequence[bool]) -> str | None:
        """Look at one tick; returns how the episode ended, once, at the tick it ends."""
        if self.ended:
            return None
        for i in range(self.count):
            if self.airborne_at_s[i] is None and armed[i] and heights_m[i] >= self.airborne_height_m - self.airborne_tolerance_m:
                self.airborne_at_s[i] = t_s
        if self.start_s is None and all(t is not None for t in self.airborne_at_s):
            self.start_s = t_s
        if self.start_s is None:
            if t_s >= self.startup_timeout_s:
                return self.finish(t_s, EpisodeEnd.NO_TAKEOFF)
            return None
        distance2 = np.sum((np.asarray(positions_xy_m, dtype=float) - self.goal_m) ** 2, axis=1)
        if np.all(distance2 <= self.arrival_radius_m ** 2):
            return self.finish(t_s, EpisodeEnd.ARRIVED)
        if t_s - self.start_s >= self.timeout_s:
            return self.finish(t_s, EpisodeEnd.TIMEOUT)
        return None

    def finish(self, t_s: float, end: str) -> str:
        if not self.ended:
            self.end_s, self.end = t_s, end
        return self.end


class SwarmWorld:
    """The vehicles' truth, stepped lock-step with their emulated autopilots; sans-I/O."""

    def __init__(self, scenario: Scenario, world: World, emulators: Sequence[VehicleEmulator], params: DynamicsSpec,
                 episode: Episode, *, start_s: float, detect_rng: np.random.Generator,
                 lidar_rng: np.random.Generator, odometry_rng: np.random.Generator,
                 max_substep_s: float = 0.05, max_step_s: float = 0.5) -> None:
        self.scenario, self.world, self.params, self.episode = scenario, world, params, episode
        self.emulators = list(emulators)
        self.start_s = start_s
        self._world_step = WorldStep(scenario, world, params, detect_rng=detect_rng, lidar_rng=lidar_rng,
                                     odometry_rng=odometry_rng)
        self.max_substep_s, self.max_step_s = max_substep_s, max_step_s
        self.times_s: list[float] = []
        self.positions_m: list[np.ndarray] = []
        self.recording = True
        self.ticks = 0
        self.late_ticks = 0          # ticks that needed sub-steps (the loop was late)
        self.truncated_s = 0.0       # wall time not integrated because a tick exceeded max_step_s
        self.world_s = 0.0           # the world's clock: integrated time since the start
        self.frames_published = 0
        self.scans_published = 0
        self.commands_enu_m_s = np.zeros((len(self.emulators), 3))   # what each flight controller last asked
        self._record(0.0)

    @property
    def count(self) -> int:
        return len(self.emulators)

    def _fleet(self) -> FleetState:
        return FleetState.of([e.state for e in self.emulators])

    def _record(self, t_s: float) -> None:
        if self.recording:
            self.times_s.append(t_s)
            self.positions_m.append(self._fleet().positions_world_m.copy())

    def step(self, now_s: float, dt_s: float, stamp_s: float) -> SensorOutput:
        """Advance the world by `dt_s` of the emulators' clock at `now_s` (by at most `max_step_s`);
        `stamp_s` is the UNIX time the sensor outputs are stamped with."""
        self.ticks += 1
        n = self.count
        commands, yaws = np.zeros((n, 3)), np.full(n, np.nan)
        for i, emulator in enumerate(self.emulators):
            velocity, yaw = emulator.control(now_s)
            commands[i] = velocity
            if yaw is not None:
                yaws[i] = yaw
        self.commands_enu_m_s = commands
        if dt_s > self.max_step_s:
            self.truncated_s += dt_s - self.max_step_s
            dt_s = self.max_step_s
        substeps = max(1, math.ceil(dt_s / self.max_substep_s - 1e-9))
        if substeps > 1:
            self.late_ticks += 1
        fleet = self._world_step.advance(self._fleet(), commands, yaws, dt_s, substeps)
        for i, emulator in enumerate(self.emulators):
            emulator.set_state(fleet.vehicle(i))

        self.world_s += dt_s
        t_s = self.world_s
        self._record(t_s)
        truth = self._fleet()   # as the emulators keep it: the ground has stopped what sank below it
        out = self._world_step.sense(truth, t_s, stamp_s)
        if not self.episode.ended:
            heights = np.array([e.state.local_position_enu_m()[2] for e in self.emulators])
            if self.episode.update(t_s, truth.positions_world_m[:, :2], heights, [e.armed for e in self.emulators]):
                self.recording = False
        return out

    def stop_recording(self, t_s: float, why: str = EpisodeEnd.STOPPED) -> None:
        """End the episode from outside (interrupt, a service died); the trajectory ends here."""
        if not self.episode.ended:
            self.episode.finish(t_s, why)
        self.recording = False

    def trajectory(self) -> tuple[np.ndarray, np.ndarray]:
        """(times (T,), positions (T, N, 3)) in the world frame on the episode clock: 0 = every drone
        airborne (negative during take-off); on the world clock if the episode clock never started."""
        times = np.asarray(self.times_s, dtype=float)
        offset = self.episode.start_s if self.episode.start_s is not None else 0.0
        return times - offset, np.asarray(self.positions_m, dtype=float).reshape(len(times), self.count, 3)


class TelemetryWatch:
    """What the services say about themselves (their Zenoh telemetry): the phases each went through
    (stamped in seconds after `t0_s`, a UNIX time), its latest counters, and target switches counted as
    the pipeline counts them (a new neighbour target replacing another) as far as the telemetry rate
    samples them."""

    def __init__(self, uavs: Sequence[str], t0_s: float = 0.0) -> None:
        self.uavs = list(uavs)
        self.t0_s = t0_s
        self.phase: dict[str, str | None] = {u: None for u in self.uavs}
        self.phases: dict[str, list[tuple[float, str]]] = {u: [] for u in self.uavs}
        self.received: dict[str, int] = {u: 0 for u in self.uavs}
        self.switches: dict[str, int] = {u: 0 for u in self.uavs}
        self.rejected = 0
        self.last: dict[str, Telemetry] = {}
        self._target: dict[str, int | None] = {u: None for u in self.uavs}

    def counters(self) -> dict[str, dict[str, int]]:
        return {u: dict(t.counters) for u, t in self.last.items()}

    def on_telemetry(self, telemetry: Telemetry | Reject) -> None:
        if isinstance(telemetry, Reject) or telemetry.uav not in self.phase:
            self.rejected += 1
            return
        uav = telemetry.uav
        self.received[uav] += 1
        self.last[uav] = telemetry
        if telemetry.phase != self.phase[uav]:
            self.phases[uav].append((round(telemetry.t_s - self.t0_s, 3), telemetry.phase))
        self.phase[uav] = telemetry.phase
        target = telemetry.target_id
        if target is not None:
            if self._target[uav] is not None and target != self._target[uav]:
                self.switches[uav] += 1
            self._target[uav] = target


class ZenohHub(ZenohSession):
    """The simulator's Zenoh session: peer mode, listening on `listen` (loopback), no multicast.
    `publish(output)` puts every drone's sensor outputs on its keys; telemetry of every drone is decoded
    and handed to `on_telemetry` on Zenoh's threads (wrap it to cross into a loop)."""

    def __init__(self, listen: str, uavs: Sequence[str], key_prefix: str = "pacnav",
                 on_telemetry: Callable[[Telemetry | Reject], None] | None = None) -> None:
        super().__init__(ZenohSettings(mode="peer", listen=(listen,), connect=(), key_prefix=key_prefix))
        self.uavs = list(uavs)
        self._on_telemetry = on_telemetry
        self._subscriptions = contextlib.ExitStack()

    def __enter__(self) -> ZenohHub:
        super().__enter__()
        try:
            self._subscribe()
        except BaseException:
            super().__exit__(None, None, None)
            raise
        return self

    def _subscribe(self) -> None:
        if self._on_telemetry is not None:
            callback = self._on_telemetry
            self._subscriptions.enter_context(self.subscription(
                f"{self.settings.key_prefix}/*/{Channel.TELEMETRY.value}",
                lambda payload: callback(payloads.decode_telemetry(payload))))

    def __exit__(self, *exc) -> None:
        self._subscriptions.close()
        super().__exit__(*exc)

    def pause(self) -> None:
        """Close the session (a Zenoh peer restart, sim_bridge.faults); `resume` opens it again."""
        self.__exit__(None, None, None)

    def resume(self) -> None:
        self.__enter__()

    def publish_one(self, i: int, channel: Channel, item) -> bool:
        """Publish drone `i`'s detection frame or scan; False while the session is closed."""
        if not self.is_open:
            return False
        encode = payloads.encode_detections if channel is Channel.DETECTIONS else payloads.encode_scan
        self.put(key_expr(self.settings, self.uavs[i], channel), encode(item))
        return True

    def publish(self, output: SensorOutput) -> tuple[int, int]:
        """Publish one tick's sensor outputs; returns (frames, scans) published."""
        frames = scans = 0
        for i in range(len(self.uavs)):
            if output.frames is not None:
                frames += self.publish_one(i, Channel.DETECTIONS, output.frames[i])
            if output.scans is not None:
                scans += self.publish_one(i, Channel.SCAN, output.scans[i])
        return frames, scans
