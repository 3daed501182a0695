"""Ctrl-C (SIGINT) and SIGTERM on a real `pacnav-sim` batch, sweep and tune process: it stops within two
seconds, keeps the finished runs (written, marked partial), says how many of how many finished, exits
130, and shows no traceback."""

import json
import os
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import pytest

from sim_bridge.runner import run_episode
from sim_bridge.scenario import scenario_from_mapping

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ('name = "tiny"\n[world]\nsize_m = [30.0, 16.0]\ntree_density_per_100m2 = 3.0\n'
            'start_center_m = [5.0, 8.0]\ngoal_m = [25.0, 8.0]\n[swarm]\ncount = 3\ninformed = 1\n'
            '[run]\ntimeout_s = 2.0\n')
STOP_WITHIN_S = 2.0


@pytest.fixture(scope="module", autouse=True)
def compiled_kernels():
    """Compile (or load) the kernels here first: the processes below then find them in the on-disk cache
    that they share with this one, rather than each spending its first minute compiling."""
    run_episode(scenario_from_mapping(tomllib.loads(SCENARIO)), 0)


def start(tmp_path: Path, *args: str) -> subprocess.Popen:
    (tmp_path / "tiny.toml").write_text(SCENARIO)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    env.pop("DASK_SCHEDULER_ADDRESS", None)
    # A shell's background job ignores SIGINT and its children inherit that; a terminal's command does not.
    return subprocess.Popen([sys.executable, "-m", "sim_bridge.cli", *args, "--scenario", str(tmp_path / "tiny.toml")],
                            cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))


def wait_for(condition, process: subprocess.Popen, timeout_s: float = 240.0) -> None:
    """Poll an external process's progress (its files), failing if it ends or takes too long."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert process.poll() is None, process.communicate()
        assert time.monotonic() < deadline, "no progress"
        time.sleep(0.05)


def interrupt(process: subprocess.Popen, signum: int) -> tuple[float, str]:
    """Send `signum`; the seconds until the process ended, and what it wrote to stderr."""
    sent = time.monotonic()
    process.send_signal(signum)
    try:
        _, stderr = process.communicate(timeout=60)
    finally:
        process.kill()
    return time.monotonic() - sent, stderr


def lines(path: Path) -> list[str]:
    return path.read_text().splitlines() if path.exists() else []


@pytest.mark.parametrize("signum, workers", [(signal.SIGINT, "2"), (signal.SIGTERM, "1")])
def test_an_interrupted_batch_keeps_its_finished_runs(tmp_path, signum, workers):
    process = start(tmp_path, "batch", "--runs", "400", "--workers", workers, "--json", "m.json", "--quiet")
    episodes = tmp_path / "m.episodes.jsonl"
    wait_for(lambda: len(lines(episodes)) >= 2, process)
    elapsed, stderr = interrupt(process, signum)
    assert process.returncode == 130 and "Traceback" not in stderr, stderr
    assert elapsed < STOP_WITHIN_S
    metrics = json.loads((tmp_path / "m.json").read_text())
    assert metrics["partial"] is True and metrics["runs_planned"] == 400
    kept = len(lines(episodes))
    assert 2 <= kept <= metrics["runs"] < 400
    assert f"interrupted: {metrics['runs']} of 400 finished" in stderr
    assert sorted(r["seed"] for r in metrics["per_run"]) == [r["seed"] for r in metrics["per_run"]]


def test_an_interrupted_sweep_writes_its_partial_table_and_resumes(tmp_path):
    args = ("sweep", "--set", "swarm.informed=1,2", "--runs", "300", "--out", "s", "--quiet")
    process = start(tmp_path, *args)
    episodes = tmp_path / "s" / "episodes.jsonl"
    wait_for(lambda: len(lines(episodes)) >= 1, process)
    elapsed, stderr = interrupt(process, signal.SIGINT)
    assert process.returncode == 130 and "Traceback" not in stderr, stderr
    assert elapsed < STOP_WITHIN_S
    document = json.loads((tmp_path / "s" / "sweep.json").read_text())
    finished = sum(c["runs"] for c in document["cells"])
    assert document["partial"] is True and f"interrupted: {finished} of 600 finished" in stderr
    assert "Partial: the sweep was interrupted" in (tmp_path / "s" / "sweep.md").read_text()
    assert not (tmp_path / "s" / "sweep.png").exists()
    kept = lines(episodes)
    process = start(tmp_path, *args)   # resumed: the lines already there stay, new ones follow
    wait_for(lambda: len(lines(episodes)) > len(kept), process)
    interrupt(process, signal.SIGTERM)
    assert process.returncode == 130 and lines(episodes)[:len(kept)] == kept


def test_an_interrupted_tune_keeps_its_finished_trials(tmp_path):
    process = start(tmp_path, "tune", "--trials", "50", "--runs-per-trial", "1", "--storage",
                    f"sqlite:///{tmp_path / 't.db'}", "--validation-runs", "1", "--controller", "boids")
    stdout = []

    def a_trial_finished() -> bool:   # the first lines: the study, then the defaults' trial
        stdout.append(process.stdout.readline())
        return stdout[-1].startswith("trial 0")

    wait_for(a_trial_finished, process)
    elapsed, stderr = interrupt(process, signal.SIGINT)
    assert process.returncode == 130 and "Traceback" not in stderr, stderr
    assert elapsed < STOP_WITHIN_S
    assert "of 50 trials finished; they are kept in sqlite:///" in stderr
