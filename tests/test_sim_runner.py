"""The lock-step runner: determinism for a seed, what each pipeline is given (its own frame, never ground
truth), the fleet dynamics, scenario validation at the command line, and short runs end to end."""

import json
from pathlib import Path

import numpy as np
import pytest

from pacnav_onboard.core.pipeline import Pipeline
from sim_bridge import runner
from sim_bridge.cli import main
from sim_bridge.executor import run_batch
from sim_bridge.metrics import METRICS_KEYS, PER_RUN_KEYS
from sim_bridge.runner import drone_config, run_episode
from sim_bridge.scenario import load_scenario, scenario_from_mapping
from sim_bridge.scenario import DynamicsSpec
from sim_bridge.vehicles import FleetState, initial_state, step, step_fleet

ROOT = Path(__file__).resolve().parents[1]
SMALL = ROOT / "config" / "scenarios" / "small.toml"


def short(seconds=3.0, **sections):
    base = load_scenario(SMALL)
    data = {"name": "short", "world": {"size_m": [30.0, 16.0], "tree_density_per_100m2": 3.0,
                                       "start_center_m": [5.0, 8.0], "goal_m": [25.0, 8.0]},
            "swarm": {"count": base.swarm.count, "informed": 2}, "run": {"timeout_s": seconds}}
    data.update(sections)
    return scenario_from_mapping(data)


def test_same_seed_same_run_other_seed_other_run():
    s = short()
    a, b, c = run_episode(s, seed=3), run_episode(s, seed=3), run_episode(s, seed=4)
    assert np.array_equal(a.positions_world_m, b.positions_world_m)
    assert np.array_equal(a.target_switches, b.target_switches)
    assert a.outcome == b.outcome
    assert not np.array_equal(a.positions_world_m, c.positions_world_m)
    assert a.times_s[-1] == pytest.approx(3.0) and a.positions_world_m.shape == (61, 4, 2)


def test_each_drone_gets_the_goal_in_its_own_local_frame_only_if_informed():
    s = short()
    result = run_episode(s, seed=1)
    world = result.world
    for i in range(s.swarm.count):
        config = drone_config(runner.OnboardConfig(), s, world, i)
        if world.informed[i]:
            assert np.allclose(config.mission.goal_enu_m, world.goal_m - world.start_positions_m[i])
        else:
            assert config.mission.goal_enu_m is None


def test_scenario_planner_overrides_reach_every_pipeline(monkeypatch):
    seen = []

    class Spy(Pipeline):
        def __init__(self, config, navigator=None):
            seen.append(config.planner.switching_margin)
            super().__init__(config, navigator)

    monkeypatch.setattr(runner, "Pipeline", Spy)
    run_episode(short(0.2, planner={"switching_margin": 0.7}), seed=0)
    assert seen == [0.7] * 4


def test_pipelines_see_only_their_own_frame_and_sensors(monkeypatch):
    calls = {}

    class Spy(Pipeline):
        def step(self, own_state, detection_frames, scan, now_s):
            calls.setdefault(id(self), []).append((own_state, list(detection_frames), scan, now_s))
            return super().step(own_state, detection_frames, scan, now_s)

    monkeypatch.setattr(runner, "Pipeline", Spy)
    s = short(1.0)
    run_episode(s, seed=2)
    assert len(calls) == 4
    for history in calls.values():
        first_state = history[0][0]
        assert np.allclose(first_state.position_enu_m, [0.0, 0.0, s.run.start_altitude_m])   # local origin
        frame_ticks = [k for k, (_, frames, _, _) in enumerate(history) if frames]
        assert frame_ticks == list(range(0, 20, 2))        # detections at 10 Hz on the 20 Hz tick
        scans = [scan for _, _, scan, _ in history]
        assert all(scan is not None for scan in scans)       # the latest scan is handed over every tick
        assert len({id(scan) for scan in scans}) == 10       # ... and a new one arrives at 10 Hz
        assert [now for *_, now in history] == pytest.approx(list(np.arange(20) * 0.05))


def test_fleet_step_is_the_single_vehicle_step_on_every_row():
    params = DynamicsSpec(drift_std_m_per_sqrt_s=0.05)
    rng = np.random.default_rng(0)
    vehicles = [initial_state(rng.normal(size=3), rng.uniform(-3, 3)) for _ in range(4)]
    fleet = FleetState.of(vehicles)
    commands, yaws = rng.normal(size=(4, 3)), np.array([0.5, np.nan, -3.0, 2.0])
    stepped = step_fleet(fleet, commands, yaws, 0.05, params, np.random.default_rng(1))
    drift_rng = np.random.default_rng(1)
    drift_noise = drift_rng.normal(0.0, 0.05 * np.sqrt(0.05), (4, 3))
    for i, v in enumerate(vehicles):
        single = step(v, commands[i], None if np.isnan(yaws[i]) else yaws[i], 0.05,
                      DynamicsSpec(), None)
        assert np.allclose(stepped.positions_world_m[i], single.position_world_m)
        assert stepped.yaws_rad[i] == pytest.approx(single.yaw_rad)
        assert np.allclose(stepped.drifts_m[i], drift_noise[i] * [1, 1, 0])
    assert np.allclose(stepped.local_positions_enu_m(),
                       stepped.positions_world_m - stepped.origins_world_m - stepped.drifts_m)


def test_invalid_scenario_exits_2_naming_every_bad_key(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('[swarm]\ncount = 0\ncolour = "red"\n'
                   '[sensors.detections]\nids = "yes"\n'
                   '[planner]\nmax_sped_m_s = 1\n')
    assert main(["run", "--scenario", str(bad), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    for key in ("swarm.count", "swarm.colour", "sensors.detections.ids", "planner.max_sped_m_s"):
        assert key in err
    assert not (tmp_path / "out").exists()


def test_small_scenario_end_to_end(tmp_path, capsys):
    assert main(["run", "--scenario", str(SMALL), "--seed", "0", "--out", str(tmp_path)]) == 0
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert set(METRICS_KEYS) <= set(metrics) and set(PER_RUN_KEYS) <= set(metrics["per_run"][0])
    assert (metrics["scenario"], metrics["controller"], metrics["runs"], metrics["seed"]) == ("small", "pacnav", 1, 0)
    assert metrics["success_rate"] == 1.0 and metrics["collisions"] == {"uav_uav": 0, "uav_tree": 0}
    assert metrics["realtime_factor"] > 1.0
    assert (tmp_path / "run.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "small / pacnav: success 100%" in capsys.readouterr().out


def test_batch_in_worker_processes_matches_in_process(tmp_path):
    s = short(2.0, controller={"name": "boids"})
    parallel = run_batch(s, runs=2, seed=5, workers=2, progress=False)
    serial = run_batch(s, runs=2, seed=5, workers=1, progress=False)
    assert parallel["controller"] == "boids" and [r["seed"] for r in parallel["per_run"]] == [5, 6]
    for a, b in zip(parallel["per_run"], serial["per_run"]):
        assert {k: a[k] for k in PER_RUN_KEYS} == {k: b[k] for k in PER_RUN_KEYS}


def test_batch_command_writes_the_metrics_json(tmp_path, capsys):
    out = tmp_path / "m.json"
    args = ["batch", "--scenario", str(SMALL), "--runs", "1", "--controller", "nearest", "--seed", "2",
            "--json", str(out), "--quiet"]
    assert main(args) == 0
    metrics = json.loads(out.read_text())
    assert metrics["controller"] == "nearest" and metrics["runs"] == 1 and metrics["seed"] == 2
    failure = metrics["per_run"][0]["failure"]
    printed = capsys.readouterr().out
    assert "failed runs by class: collision " in printed
    assert (failure is None) == (f"{failure} 1" not in printed)


def test_identified_detections_and_odometry_drift_run(monkeypatch):
    states = []

    class Spy(Pipeline):
        def step(self, own_state, detection_frames, scan, now_s):
            for frame in detection_frames:
                states.append(frame.identities.copy())
            return super().step(own_state, detection_frames, scan, now_s)

    monkeypatch.setattr(runner, "Pipeline", Spy)
    s = short(1.0, sensors={"detections": {"ids": True}}, dynamics={"drift_std_m_per_sqrt_s": 0.05})
    result = run_episode(s, seed=0)
    identities = np.concatenate(states)
    assert len(identities) and np.all((identities >= 0) & (identities < 4))
    assert result.times_s[-1] == pytest.approx(1.0)


def test_the_runner_records_each_pipelines_diagnostics(monkeypatch):
    without_tracks, targets = {}, {}

    class Spy(Pipeline):
        def step(self, own_state, detection_frames, scan, now_s):
            out = super().step(own_state, detection_frames, scan, now_s)
            key = self.goal_enu_m is not None, id(self)
            without_tracks[key] = without_tracks.get(key, 0) + (out.diagnostics.track_count == 0)
            targets.setdefault(key, []).append(out.diagnostics.target_id)
            return out

    monkeypatch.setattr(runner, "Pipeline", Spy)
    s = short(3.0)
    result = run_episode(s, seed=3)
    order = list(without_tracks)                       # pipelines in drone order (dicts keep insertion)
    assert result.time_s["no_track"] == pytest.approx([without_tracks[k] * 0.05 for k in order])
    assert [informed for informed, _ in order] == result.world.informed.tolist()
    followed = result.followed(np.arange(len(result.times_s) - 1))
    for i, key in enumerate(order):
        has_target = np.array([t is not None for t in targets[key]])
        assert np.array_equal(followed[:, i] >= 0, has_target)
        assert not np.any(followed[:, i] == i)
        if result.world.informed[i]:
            assert not has_target.any()
    assert (followed >= 0).sum() > 10                  # followers had targets for a while
    assert result.target_losses.shape == (4,) and result.summary().target_losses == tuple(result.target_losses)
    assert result.summary().forced_switches == tuple(result.forced_switches)
    assert np.all(result.forced_switches <= result.target_switches)
    assert np.isnan(result.target_offsets_m[-1]).all()  # no pipeline steps at the final instant


def test_the_probe_sees_the_true_state_and_every_pipelines_diagnostics_each_tick():
    seen = []

    def probe(world, t_s, positions, yaws, local, diagnostics):
        seen.append((t_s, positions[:, :2].copy(), yaws.copy(), local.copy(), len(diagnostics)))

    result = run_episode(short(1.0), seed=2, probe=probe)
    assert [t for t, *_ in seen] == pytest.approx(result.times_s[:-1].tolist())
    for k, (_, positions, yaws, local, count) in enumerate(seen):
        assert np.array_equal(positions, result.positions_world_m[k]) and count == 4
        assert np.allclose(local[:, :2], positions - result.world.start_positions_m)   # no drift here
