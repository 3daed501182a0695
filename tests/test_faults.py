"""The fault-injection pieces that are pure: the plan's validation, the lossy link's model, the sensor
faults and the reaction monitor (sim_bridge/faults/, docs/faults.md)."""

import math

import numpy as np
import pytest

from drivers.autopilot import Mode
from pacnav_onboard.config.schema import SettingsError
from pacnav_onboard.core.messages import Scan
from sim_bridge.faults.link import CLEAN, REORDER_EXTRA_S, ImpairedChannel, Impairment
from sim_bridge.faults.plan import Fault, load_plan, parse_plan
from sim_bridge.faults.reactions import ReactionMonitor, Sample
from sim_bridge.faults.runner import FaultRunner
from sim_bridge.faults.sensors import SensorFaults

UAVS = ["uav1", "uav2", "uav3"]


def test_a_plan_fills_defaults_and_keeps_its_times(tmp_path):
    path = tmp_path / "plan.toml"
    path.write_text('seed = 4\n[[fault]]\nkind = "sensor_stall"\nuav = "uav2"\nat_s = 5\nduration_s = 2.5\n'
                    '[[fault]]\nkind = "service_kill"\nat_s = 1.0\nclock = "world"\n')
    plan = load_plan(path, UAVS)
    stall, kill = plan.faults
    assert plan.seed == 4
    assert (stall.kind, stall.uav, stall.at_s, stall.duration_s, stall.params["channel"]) == \
        ("sensor_stall", "uav2", 5.0, 2.5, "both")
    assert (kill.uav, kill.clock, kill.duration_s) == ("all", "world", 1.0)   # restart after systemd's 1 s
    assert stall.targets(UAVS) == [1] and kill.targets(UAVS) == [0, 1, 2]


def test_every_error_of_a_plan_is_named_by_its_key_path():
    with pytest.raises(SettingsError) as raised:
        parse_plan({"fault": [
            {"kind": "sensor_stal", "at_s": 1.0},
            {"kind": "mavlink_loss", "at_s": 1.0, "los": 0.3, "loss": 1.5, "uav": "uav9"},
            {"kind": "sensor_delay", "at_s": -1.0, "duration_s": 1.0},
            {"kind": "mavlink_loss", "at_s": 0.0, "delay_s": 0.01, "jitter_s": 0.02, "clock": "gps"},
        ], "sed": 1}, UAVS, "plan.toml")
    errors = raised.value.errors
    assert "sed: unknown key (did you mean 'seed'?)" in errors
    assert any(e.startswith("fault[0].kind: unknown kind 'sensor_stal' (did you mean 'sensor_stall'?)") for e in errors)
    assert "fault[1].los: unknown key (did you mean 'loss'?)" in errors
    assert "fault[1].loss: must be in [0.0, 1.0], got 1.5" in errors
    assert any(e.startswith("fault[1].uav: no drone 'uav9'") for e in errors)
    assert "fault[2].delay_s: missing (required for kind 'sensor_delay')" in errors
    assert "fault[2].at_s: must be >= 0, got -1.0" in errors
    assert any(e.startswith("fault[3].jitter_s: must be <= delay_s") for e in errors)
    assert any(e.startswith("fault[3].clock: must be one of") for e in errors)
    assert str(raised.value).startswith("plan.toml: 9 error(s)")


def test_the_lossy_channel_drops_duplicates_and_reorders_at_its_rates():
    channel = ImpairedChannel(np.random.default_rng(0))
    impairment = Impairment(loss=0.3, delay_s=0.05, jitter_s=0.02, duplicate=0.1, reorder=0.2)
    fates = [channel.fate(impairment) for _ in range(20000)]
    lost = sum(not f for f in fates) / len(fates)
    copies = [d for f in fates for d in f]
    assert lost == pytest.approx(0.3, abs=0.015)
    assert sum(len(f) == 2 for f in fates) / (len(fates) * 0.7) == pytest.approx(0.1, abs=0.01)
    assert min(copies) >= 0.03 - 1e-12 and max(copies) <= 0.07 + REORDER_EXTRA_S + 1e-12
    assert channel.counts["reordered"] / len(copies) == pytest.approx(0.2, abs=0.015)
    assert channel.counts["dropped_loss"] == sum(not f for f in fates)


def test_a_blackout_drops_everything_and_a_clean_link_delivers_at_once():
    channel = ImpairedChannel(np.random.default_rng(1))
    assert [channel.fate(Impairment(blackout=True)) for _ in range(5)] == [[]] * 5
    assert channel.fate(CLEAN) == [0.0]
    assert channel.counts["dropped_blackout"] == 5


def _scan(t_s: float) -> Scan:
    return Scan(t_s, np.zeros(1), np.ones(1), 10.0)


def _filter(*faults: Fault) -> SensorFaults:
    return SensorFaults(faults, UAVS, lambda f, t: f.at_s <= t < f.at_s + f.duration_s)


def test_a_stall_publishes_nothing_of_its_channel_while_it_lasts():
    stall = Fault(0, "sensor_stall", "uav2", 1.0, "world", {"duration_s": 1.0, "channel": "scan"})
    faults = _filter(stall)
    released = []
    for k in range(30):
        t = k * 0.1
        faults.push(t, 1, "scan", _scan(t))
        faults.push(t, 1, "detections", "frame")
        released += [(t, ch) for _, ch, _ in faults.due(t)]
    scan_times = [round(t, 1) for t, ch in released if ch == "scan"]
    assert scan_times == [round(k * 0.1, 1) for k in range(30) if not 1.0 <= k * 0.1 < 2.0 - 1e-9]
    assert sum(ch == "detections" for _, ch in released) == 30
    assert faults.counts["scan.stalled"] == 10
    assert faults.newest_capture_s["scan"][1] == pytest.approx(2.9)


def test_a_delay_and_a_burst_release_late_and_an_offset_restamps_on_time():
    delay = Fault(0, "sensor_delay", "uav1", 0.0, "world", {"duration_s": 10.0, "channel": "both", "delay_s": 0.3})
    burst = Fault(1, "sensor_burst", "uav2", 0.0, "world", {"duration_s": 10.0, "channel": "scan", "burst_s": 1.0})
    offset = Fault(2, "sensor_clock_offset", "uav3", 0.0, "world", {"duration_s": 10.0, "channel": "scan",
                                                                      "offset_s": -2.0})
    faults = _filter(delay, burst, offset)
    out = {}
    for k in range(25):
        t = k * 0.1
        for i in range(3):
            faults.push(t, i, "scan", _scan(100.0 + t))
        for i, _, item in faults.due(t):
            out.setdefault(i, []).append((round(t, 1), round(item.t_s - 100.0, 1)))
    assert out[0][0] == (0.3, 0.0) and all(r - c == pytest.approx(0.3) for r, c in out[0])
    assert {r for r, _ in out[1]} == {1.0, 2.0} and len([1 for r, _ in out[1] if r == 1.0]) == 10
    assert out[2][:2] == [(0.0, -2.0), (0.1, -1.9)]           # published on time, stamped 2 s early
    assert faults.newest_capture_s["scan"][2] == pytest.approx(2.4)   # its true capture, not its stamp


def _sample(speed: float, scan_age: float = 0.0, setpoint_age: float = 0.0, mode: Mode = Mode.OFFBOARD) -> Sample:
    return Sample(speed, mode, True, scan_age, setpoint_age)


def test_the_monitor_times_the_stop_and_sums_flight_on_stale_input():
    monitor = ReactionMonitor(["uav1"], scan_bound_s=0.5, setpoint_bound_s=1.0, settle_s=0.5)
    stall = Fault(0, "sensor_stall", "uav1", 0.0, "world", {"duration_s": 1.0, "channel": "scan"})
    monitor.observe(0.0, [_sample(1.0)])
    reaction = monitor.start(stall, 0.0, [_sample(1.0)])
    for k in range(1, 40):   # the scan stops at 0; the drone flies on until 0.6 s, then zero velocity
        t = k * 0.02
        monitor.observe(t, [_sample(1.0 if t < 0.6 - 1e-9 else 0.0, scan_age=t)])
    monitor.end(stall, 0.8)
    for k in range(40, 80):
        monitor.observe(k * 0.02, [_sample(1.0)])
    drone = reaction.drones[0]
    assert drone.time_to_stop_s == pytest.approx(0.6) and drone.stopped_by == "zero velocity"
    # flying at 0.52, 0.54, 0.56, 0.58 with a scan older than 0.5 s: 4 ticks of 20 ms
    assert drone.stale_scan_flight_s == pytest.approx(0.08) == monitor.stale_scan_flight_s[0]
    assert drone.resumed_after_s == pytest.approx(0.0)
    assert drone.speed_at_start_m_s == 1.0


def test_the_longest_stretch_of_stale_flight_is_kept_beside_the_sum():
    monitor = ReactionMonitor(["uav1"], scan_bound_s=0.5, setpoint_bound_s=1.0)
    monitor.observe(0.0, [_sample(1.0)])
    for k in range(1, 100):   # bursts: the scan goes stale each second, the drone flies on 2 or 3 ticks
        t = k * 0.02
        age = t % 1.0 + 0.005
        limit = 0.565 if t < 1.0 else 0.545
        monitor.observe(t, [_sample(1.0 if age < limit - 1e-9 else 0.0, scan_age=age)])
    assert monitor.stale_scan_flight_s[0] == pytest.approx(0.06 + 0.04)
    assert monitor.longest_stale_scan_flight_s[0] == pytest.approx(0.06)
    assert monitor.longest_stale_setpoint_flight_s[0] == 0.0


def test_the_autopilots_hold_counts_as_a_stop_and_an_old_setpoint_as_stale():
    monitor = ReactionMonitor(["uav1"], scan_bound_s=0.5, setpoint_bound_s=1.0)
    kill = Fault(0, "service_kill", "uav1", 0.0, "world", {"restart_after_s": 1.0})
    monitor.observe(0.0, [_sample(1.0)])
    reaction = monitor.start(kill, 0.0)
    for k in range(1, 60):
        t = k * 0.02
        mode = Mode.OFFBOARD if t < 1.04 - 1e-9 else Mode.HOLD
        monitor.observe(t, [_sample(1.0, setpoint_age=t, mode=mode)])
    assert reaction.drones[0].stopped_by == "autopilot hold"
    assert reaction.drones[0].time_to_stop_s == pytest.approx(1.04)
    assert monitor.stale_setpoint_flight_s[0] == pytest.approx(0.02)   # only 1.02 flew beyond the 1 s bound


def test_episode_faults_wait_for_the_episode_clock_and_link_faults_pick_their_direction():
    plan = parse_plan({"fault": [
        {"kind": "mavlink_blackout", "uav": "uav1", "at_s": 2.0, "duration_s": 1.0, "direction": "to_vehicle"},
        {"kind": "mavlink_loss", "uav": "all", "at_s": 0.0, "clock": "world", "loss": 0.3}]}, UAVS)
    runner = FaultRunner(plan, UAVS, ReactionMonitor(UAVS, 0.5, 1.0))
    blackout = plan.faults[0]
    assert not runner.active(blackout, 100.0)                      # the episode clock has not started
    runner.episode_start_s = 10.0
    assert runner.active(blackout, 12.0) and not runner.active(blackout, 13.0)
    assert runner.impairment(0, "to_vehicle", 12.5) == Impairment(blackout=True)
    assert runner.impairment(0, "to_service", 12.5).loss == 0.3     # the blackout cuts one way only
    assert runner.impairment(2, "to_vehicle", 12.5).loss == 0.3
    assert math.isinf(plan.faults[1].duration_s)


def test_the_fault_matrix_plans_are_valid_for_the_small_forest():
    from pathlib import Path

    plans = sorted((Path(__file__).resolve().parents[1] / "benchmarks" / "faults").glob("*.toml"))
    kinds = {f.kind for path in plans for f in load_plan(path, ["uav1", "uav2", "uav3", "uav4"]).faults}
    assert len(plans) == 15
    assert kinds == {"mavlink_loss", "mavlink_blackout", "sensor_stall", "sensor_delay", "sensor_burst",
                     "sensor_clock_offset", "service_kill", "autopilot_reboot", "zenoh_restart", "cpu_starvation",
                     "junk", "foreign_commands"}
