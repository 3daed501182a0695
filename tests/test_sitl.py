"""The pure parts of the full-stack SITL (sim_bridge/sitl_config.py, sim_bridge/sitl_swarm.py): the episode
referee, the lock-step world, the generated service configs, the port choice, the telemetry watch.
The real processes fly in tests/test_sitl_e2e.py."""

import dataclasses
import math
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from drivers.autopilot import Flavour
from drivers.mavlink_tables import MavCmd, MavResult
from drivers.payloads import Reject, Telemetry
from pacnav_onboard.config.settings import load_config
from sim_bridge.runner import controller_name, run_episode
from sim_bridge.scenario import load_scenario
from sim_bridge.sitl_config import (
    SitlPorts, choose_ports, load_vehicles, load_world, service_config, write_service_configs,
)
from sim_bridge.sensors import SensorClock
from sim_bridge.sitl_swarm import Episode, EpisodeEnd, SwarmWorld, TelemetryWatch
from sim_bridge.emulator.vehicle import VehicleEmulator

ROOT = Path(__file__).resolve().parents[1]
SMALL = ROOT / "config" / "scenarios" / "small.toml"

pytestmark = pytest.mark.timeout(60)


def _episode(**kw) -> Episode:
    args = dict(count=2, goal_m=(10.0, 0.0), arrival_radius_m=2.0, timeout_s=30.0, airborne_height_m=2.0,
                startup_timeout_s=20.0)
    return Episode(**{**args, **kw})


def test_episode_clock_starts_when_every_drone_is_airborne_and_ends_on_arrival():
    e = _episode()
    ground, goal = np.zeros((2, 2)), np.array([[10.0, 0.0], [9.0, 0.5]])
    assert e.update(1.0, ground, np.array([1.8, 0.5]), [True, True]) is None     # 1.8 ≥ 2 − 0.3: airborne
    assert e.airborne_at_s == [1.0, None] and e.start_s is None
    assert e.update(2.0, goal, np.array([2.0, 1.0]), [True, True]) is None       # not yet airborne: no arrival
    assert e.update(3.0, ground, np.array([2.0, 1.9]), [True, True]) is None
    assert e.start_s == 3.0 and e.elapsed_s(5.0) == 2.0
    assert e.update(4.0, goal, np.array([2.0, 2.0]), [True, True]) == EpisodeEnd.ARRIVED
    assert e.end_s == 4.0 and e.update(5.0, goal, np.full(2, 2.0), [True, True]) is None   # ends once


def test_episode_times_out_after_the_clock_started_and_fails_without_take_off():
    e = _episode()
    e.update(5.0, np.zeros((2, 2)), np.full(2, 2.0), [True, True])
    assert e.update(34.9, np.zeros((2, 2)), np.full(2, 2.0), [True, True]) is None
    assert e.update(35.0, np.zeros((2, 2)), np.full(2, 2.0), [True, True]) == EpisodeEnd.TIMEOUT
    never = _episode()
    assert never.update(19.9, np.zeros((2, 2)), np.full(2, 2.0), [True, False]) is None   # disarmed: not airborne
    assert never.update(20.0, np.zeros((2, 2)), np.full(2, 2.0), [True, False]) == EpisodeEnd.NO_TAKEOFF
    assert never.start_s is None


def test_sensor_clock_fires_at_its_rate_on_an_irregular_clock_without_bursts():
    clock = SensorClock(10.0)
    fired = [t for t in np.arange(0.0, 1.0, 0.02) if clock.due(float(t))]
    assert len(fired) == 10 and fired[0] == 0.0
    late = SensorClock(10.0)
    assert late.due(0.0) and late.due(0.55) and not late.due(0.58) and late.due(0.6)   # one shot after a stall


def test_the_sitl_world_is_the_in_process_world_of_the_same_seed():
    scenario, world, _ = load_world(SMALL)
    short = dataclasses.replace(scenario, run=dataclasses.replace(scenario.run, timeout_s=0.1))
    reference = run_episode(short).world
    np.testing.assert_array_equal(world.start_positions_m, reference.start_positions_m)
    np.testing.assert_array_equal(world.forest.centers_m, reference.forest.centers_m)
    np.testing.assert_array_equal(world.informed, reference.informed)
    vehicles = load_vehicles(SMALL)
    assert [v.system_id for v in vehicles] == [1, 2, 3, 4]
    assert vehicles[2].start_world_m == (*map(float, reference.start_positions_m[2]), 0.0)


def test_service_configs_connect_each_drone_to_its_vehicle_and_give_only_informed_ones_the_goal(tmp_path):
    scenario, world, _ = load_world(SMALL)
    ports = SitlPorts(4, 24540, 24580, 27447)
    paths = write_service_configs(scenario, world, ports, tmp_path)
    assert [p.name for p in paths] == ["uav1.toml", "uav2.toml", "uav3.toml", "uav4.toml"]
    for k, path in enumerate(paths):
        config = load_config(path)
        assert config == service_config(scenario, world, k, ports)      # the file says what was meant
        assert config.autopilot.connection == f"udpin:127.0.0.1:{24540 + k}"
        assert (config.autopilot.system_id, config.autopilot.flavour) == (k + 1, "px4")
        assert config.autopilot.takeoff_altitude_m == config.planner.altitude_m
        assert config.zenoh.mode == "peer" and config.zenoh.listen == ()
        assert config.zenoh.connect == ("tcp/127.0.0.1:27447",)
        assert config.service.uav == f"uav{k + 1}" and config.service.auto_takeoff
        if world.informed[k]:
            goal_local = world.goal_m - world.start_positions_m[k]      # origin = its own start point
            np.testing.assert_allclose(config.mission.goal_enu_m, goal_local)
        else:
            assert config.mission.goal_enu_m is None
    check = subprocess.run([sys.executable, "-m", "pacnav_onboard.service.cli", "check-config", str(paths[0])],
                           capture_output=True, text=True, timeout=30)
    assert check.returncode == 0, check.stderr


def test_scenario_planner_overrides_reach_the_service_configs(tmp_path):
    text = SMALL.read_text() + "\n[planner]\nswitching_margin = 0.7\naltitude_m = 3.0\n"
    (tmp_path / "s.toml").write_text(text)
    scenario, world, _ = load_world(tmp_path / "s.toml")
    config = service_config(scenario, world, 0, SitlPorts(4))
    assert config.planner.switching_margin == 0.7
    assert config.planner.altitude_m == config.autopilot.takeoff_altitude_m == 3.0


def test_ports_move_to_a_free_block_when_the_convention_is_taken_and_spawning():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as held, \
            socket.socket(socket.AF_INET, socket.SOCK_STREAM) as listening:
        held.bind(("127.0.0.1", 0))
        listening.bind(("127.0.0.1", 0))
        listening.listen()
        taken, zenoh_taken = held.getsockname()[1], listening.getsockname()[1]
        wanted = SitlPorts(3, taken - 1, taken + 100, zenoh_taken)
        moved = choose_ports(wanted, spawn=True)
        assert moved.target_base != wanted.target_base and moved.bind_base == moved.target_base + 3
        assert 20000 <= moved.target_base < 30000 and moved.zenoh_port != zenoh_taken
        assert not moved.overlaps()
        kept = choose_ports(wanted, spawn=False)           # by hand: the vehicles' own bind decides
        assert (kept.target_base, kept.bind_base) == (wanted.target_base, wanted.bind_base)


def _wire(msg):
    """A message as it arrives: packed by a companion (system 255) and parsed again."""
    return mavlink.MAVLink(None).parse_buffer(msg.pack(mavlink.MAVLink(None, 255, 190)))[0]


def _world(scenario_path=SMALL):
    scenario, world, rngs = load_world(scenario_path)
    params = scenario.dynamics
    emulators = [VehicleEmulator(v.system_id, Flavour.PX4, now_s=0.0, start_world_m=v.start_world_m,
                                 yaw_rad=v.yaw_rad, dynamics=params) for v in load_vehicles(scenario_path)]
    episode = Episode(len(emulators), world.goal_m, scenario.arrival_radius_m, scenario.run.timeout_s, 2.0, 60.0)
    sim = SwarmWorld(scenario, world, emulators, params, episode, start_s=0.0, detect_rng=rngs[0],
                     lidar_rng=rngs[1], odometry_rng=rngs[2])
    return scenario, world, emulators, sim


def test_world_steps_the_emulated_vehicles_lock_step_and_fires_the_sensors_at_their_rates():
    scenario, world, emulators, sim = _world()
    stamps, frames, scans = [], 0, 0
    for k in range(1, 51):                                 # 1 s at 50 Hz, on the ground
        out = sim.step(k * 0.02, 0.02, 1000.0 + k * 0.02)
        if out.frames is not None:
            frames += 1
            stamps.append(out.frames[0].t_s)
            assert len(out.frames) == 4
        scans += out.scans is not None
    assert frames == scans == 11                           # 10 Hz from the first tick: t = 0.02, 0.1 … 1.0
    assert stamps[1] == pytest.approx(1000.1)              # stamped with the capture time given
    times, positions = sim.trajectory()
    assert positions.shape == (51, 4, 3) and times[-1] == pytest.approx(1.0)
    np.testing.assert_allclose(positions[-1, :, :2], world.start_positions_m)    # disarmed on the ground: still
    np.testing.assert_allclose(positions[-1, :, 2], 0.0)


def test_world_flies_what_the_emulated_autopilot_commands_and_the_clock_starts_when_all_are_up():
    scenario, world, emulators, sim = _world()
    for e in emulators:                                    # what the services do: arm, take off
        for command, p1 in ((MavCmd.COMPONENT_ARM_DISARM, 1.0), (MavCmd.NAV_TAKEOFF, 0.0)):
            nan = math.nan
            params = (p1, 0.0, 0.0, nan, nan, nan, nan) if command == MavCmd.NAV_TAKEOFF else (p1, 0, 0, 0, 0, 0, 0)
            acks = e.handle(_wire(mavlink.MAVLink_command_long_message(e.system_id, 1, command, 0, *params)), 0.0)
            assert acks[-1].result == MavResult.ACCEPTED
    t = 0.0
    while sim.episode.start_s is None and t < 10:
        t += 0.02
        sim.step(t, 0.02, t)
    assert sim.episode.start_s is not None and 1.0 < sim.episode.start_s < 5.0
    assert all(e.armed and e.state.local_position_enu_m()[2] >= 1.7 for e in emulators)
    start = np.array([e.state.position_world_m[:2] for e in emulators])
    sim.step(t + 0.5, 0.5, t + 0.5)                        # a stalled loop: integrated in sub-steps
    assert sim.late_ticks == 1
    times, positions = sim.trajectory()
    assert times[-1] == pytest.approx(t + 0.5 - sim.episode.start_s)
    assert times[0] < 0 < times[-1]                        # take-off is before the clock's zero
    np.testing.assert_allclose(positions[-1, :, :2], start, atol=0.05)   # holding
    assert np.all(positions[-1, :, 2] >= 1.7)                             # at the take-off height


def test_a_late_world_loop_slows_the_worlds_clock_instead_of_flying_ahead_of_its_sensors():
    scenario, world, emulators, sim = _world()
    sim.max_step_s = 0.1                                   # one sensor period, as pacnav-sim sitl sets it
    sim.step(0.02, 0.02, 0.02)
    out = sim.step(0.52, 0.5, 0.52)                        # the loop stalled for half a second
    assert sim.world_s == pytest.approx(0.12) and sim.truncated_s == pytest.approx(0.4)
    assert out.scans is not None                           # the sensors fire on the world's clock
    assert sim.trajectory()[0][-1] == pytest.approx(0.12)


def test_telemetry_watch_counts_target_switches_as_the_pipeline_does():
    watch = TelemetryWatch(["uav1", "uav2"], t0_s=100.0)
    watch.on_telemetry(Telemetry(t_s=101.0, uav="uav1", phase="ready"))
    for k, target in enumerate((None, 3, 3, None, 5)):
        watch.on_telemetry(Telemetry(t_s=102.0 + k, uav="uav1", phase="navigating", target_id=target))
    watch.on_telemetry(Telemetry(t_s=110.0, uav="uav1", phase="navigating", target_id=3,
                                 counters={"failsafe.scan_stale": 1}))
    watch.on_telemetry(Reject("bad_json", "x"))
    watch.on_telemetry(Telemetry(t_s=0.0, uav="stranger", phase="ready"))
    assert watch.switches == {"uav1": 2, "uav2": 0}        # 3 → 5 → 3; losing the target is no switch
    assert watch.received == {"uav1": 7, "uav2": 0} and watch.rejected == 2
    assert watch.phases == {"uav1": [(1.0, "ready"), (2.0, "navigating")], "uav2": []}
    assert watch.counters() == {"uav1": {"failsafe.scan_stale": 1}}


def test_small_scenario_suits_the_end_to_end_test():
    scenario = load_scenario(SMALL)
    assert scenario.swarm.count == 4 and scenario.swarm.informed >= 1
    assert controller_name(scenario) == "pacnav"
