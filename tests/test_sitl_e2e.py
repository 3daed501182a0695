"""End to end: the whole stack as a user runs it. `pacnav-sim sitl --spawn` starts the world with its
MAVLink vehicles and one unmodified `pacnav-onboard` process per drone; 4 drones on the small forest
(config/scenarios/small.toml) take off, cross it to the goal without a collision, and every process exits
cleanly, in under 3 minutes. The flight is recorded (`--record`): the world and every service's
pipeline, which replays bit-identically."""

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SMALL = ROOT / "config" / "scenarios" / "small.toml"
WALL_LIMIT_S = 180.0

pytestmark = pytest.mark.timeout(240)


def _pacnav_sim() -> list[str]:
    script = Path(sys.executable).with_name("pacnav-sim")
    return [str(script)] if script.exists() else [sys.executable, "-m", "sim_bridge.cli"]


def _alive_services(pids) -> list[int]:
    """Those of `pids` that are still a pacnav-onboard process (a reused PID is not ours)."""
    alive = []
    for pid in pids:
        try:
            cmdline = Path(f"/proc/{pid}/cmdline").read_bytes()
        except (FileNotFoundError, ProcessLookupError):
            continue
        if b"pacnav-onboard" in cmdline or b"pacnav_onboard" in cmdline:
            alive.append(pid)
    return alive


def _small_with_more_time(tmp_path: Path) -> Path:
    """small.toml (the same forest, swarm and seed) with 90 s instead of 60 s to arrive: in real time
    on a loaded 2-core machine the swarm took 26–46 s where the in-process run takes 37 s, and a slow
    run is not what this test is about. The wall-time bound below still holds with the whole 90 s."""
    text, replaced = re.subn(r"(?m)^timeout_s = [0-9.]+", "timeout_s = 90.0", SMALL.read_text())
    assert replaced == 1 and 'name = "small"' in text
    path = tmp_path / "small.toml"
    path.write_text(text)
    return path


def test_four_onboard_services_fly_the_small_forest_to_the_goal_and_all_exit(tmp_path):
    out = tmp_path / "sitl"
    scenario = _small_with_more_time(tmp_path)
    started = time.monotonic()
    process = subprocess.Popen([*_pacnav_sim(), "sitl", "--scenario", str(scenario), "--spawn", "--out", str(out),
                                "--record", str(out / "rec")],
                               cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        stdout, _ = process.communicate(timeout=WALL_LIMIT_S + 30)
    finally:
        if process.poll() is None:          # hung: stop it the way a user would, then for good
            process.send_signal(signal.SIGINT)
            try:
                process.wait(20)
            except subprocess.TimeoutExpired:
                process.kill()              # its services get SIGTERM from the kernel (PR_SET_PDEATHSIG)
                process.wait()
    wall_s = time.monotonic() - started
    print(stdout)
    logs = {p.name: p.read_text() for p in sorted(out.glob("uav*.log"))}

    def explain() -> str:
        return stdout + "".join(f"\n--- {name} ---\n{text[-3000:]}" for name, text in logs.items())

    assert process.returncode == 0, explain()
    pids = json.loads((out / "pids.json").read_text())["services"]
    assert sorted(pids) == ["uav1", "uav2", "uav3", "uav4"]
    assert _alive_services(pids.values()) == [], "pacnav-onboard processes left behind"

    report = json.loads((out / "sitl.json").read_text())
    assert report["ok"], report["problems"]
    assert all(t is not None for t in report["episode"]["airborne_at_world_s"]), "a drone never took off"
    for service in report["services"]:
        assert service["exit_code"] == 0 and not service["killed"] and not service["exited_early"], service
        assert service["exit_after_sigterm_s"] < 5.0, service
    for name, text in logs.items():
        assert "offboard: navigating" in text, f"{name} never navigated:\n{text[-3000:]}"
        assert "exit 0" in text, f"{name} did not exit cleanly:\n{text[-3000:]}"

    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["runs"] == 1 and metrics["controller"] == "pacnav"
    assert metrics["collisions"] == {"uav_uav": 0, "uav_tree": 0}, explain()
    assert metrics["per_run"][0]["success"] is True, explain()
    assert metrics["success_rate"] == 1.0
    assert (out / "run.png").stat().st_size > 10_000
    assert wall_s < WALL_LIMIT_S, f"the full stack took {wall_s:.0f} s"
    _check_recordings(out / "rec")


def _check_recordings(directory: Path) -> None:
    from drivers.recording.reading import channel_stats, read_recording
    from sim_bridge.flight_recording import load_run
    from sim_bridge.replay import replay

    world = read_recording(directory / "world.mcap")
    assert world.complete and load_run(world).outcome.success
    for uav in ("uav1", "uav2", "uav3", "uav4"):
        recording = read_recording(directory / f"{uav}.mcap")
        assert recording.complete and recording.uavs() == [uav]
        assert recording.metadata["pacnav.recorder"]["dropped"] == "0"
        rates = {s.topic: s.rate_hz for s in channel_stats(recording)}
        assert 16.0 < rates[f"/{uav}/pipeline/input"] <= 20.5 and 16.0 < rates[f"/{uav}/service/supervisor"] <= 20.5
        [result] = replay(recording, [uav])
        assert result.steps > 400 and result.identical == result.steps


def test_no_service_outlives_a_killed_simulator(tmp_path):
    """SIGKILL gives the simulator no chance to stop its services: the kernel does it for them."""
    out = tmp_path / "sitl"
    process = subprocess.Popen([*_pacnav_sim(), "sitl", "--scenario", str(SMALL), "--spawn", "--out", str(out)],
                               cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                               start_new_session=True)
    pids: dict = {}
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and len(pids) < 4:
            try:
                pids = json.loads((out / "pids.json").read_text())["services"]
            except (FileNotFoundError, json.JSONDecodeError):
                time.sleep(0.2)
        assert len(pids) == 4
        time.sleep(1.0)                     # the services have exec'd into pacnav-onboard
        assert len(_alive_services(pids.values())) == 4
    finally:
        os.kill(process.pid, signal.SIGKILL)
        process.wait()
    deadline = time.monotonic() + 15
    while _alive_services(pids.values()) and time.monotonic() < deadline:
        time.sleep(0.2)
    left = _alive_services(pids.values())
    for pid in left:
        os.kill(pid, signal.SIGKILL)
    assert left == []

