"""A batch on a real Dask cluster on loopback (`dask scheduler`, two `dask worker` processes): one worker
is killed while it holds episodes, and the batch still completes with every seed exactly once and the
same per-seed results as the local executor."""

import json
import os
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest

distributed = pytest.importorskip("distributed")

from sim_bridge.executor import DaskBackend, LocalBackend, ResultsFile, batch, execute  # noqa: E402
from sim_bridge.runner import run_episode  # noqa: E402
from sim_bridge.scenario import scenario_from_mapping  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DASK = Path(sys.executable).with_name("dask")
SCENARIO = {"name": "tiny", "world": {"size_m": [30.0, 16.0], "tree_density_per_100m2": 3.0,
                                      "start_center_m": [5.0, 8.0], "goal_m": [25.0, 8.0]},
            "swarm": {"count": 3, "informed": 1}, "run": {"timeout_s": 4.0}}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def cluster(tmp_path):
    """(scheduler address, {worker address: its process}, a client); every process is killed afterwards."""
    run_episode(scenario_from_mapping(SCENARIO), 0)   # compiled once here: the workers load the cache
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    address = f"tcp://127.0.0.1:{free_port()}"
    processes = []

    def spawn(name: str, *args: str) -> subprocess.Popen:
        log = (tmp_path / f"{name}.log").open("w")
        process = subprocess.Popen([str(DASK), *args], env=env, cwd=tmp_path, stdout=log, stderr=log,
                                   start_new_session=True)
        processes.append(process)
        return process

    try:
        spawn("scheduler", "scheduler", "--host", "127.0.0.1", "--port", address.rsplit(":", 1)[1],
              "--no-dashboard")
        workers = {}
        for i in range(2):
            worker = f"tcp://127.0.0.1:{free_port()}"
            workers[worker] = spawn(f"worker{i}", "worker", address, "--host", "127.0.0.1", "--worker-port",
                                    worker.rsplit(":", 1)[1], "--nthreads", "1", "--no-nanny",
                                    "--no-dashboard", "--name", f"w{i}")
        # One client stays open throughout: the sync clients share its event loop, which would otherwise
        # stop and restart between them.
        with distributed.Client(address, timeout=60, set_as_default=False) as client:
            client.wait_for_workers(2, timeout=120)
            yield address, workers, client
    finally:
        for process in processes:
            if process.poll() is None:
                os.killpg(process.pid, signal.SIGKILL)
            process.wait(timeout=30)


def test_a_batch_completes_on_the_cluster_after_losing_a_worker(cluster, tmp_path):
    address, workers, watcher = cluster
    held_when_killed = []

    class LosingAWorker:
        """The cluster, with the first worker seen holding episodes killed after the first result."""

        def run(self, episodes):
            for n, pair in enumerate(DaskBackend(address).run(episodes)):
                if n == 0:
                    busy = {w: tasks for w, tasks in watcher.processing().items() if tasks}
                    victim = next(iter(busy))
                    os.killpg(workers[victim].pid, signal.SIGKILL)
                    held_when_killed.append(len(busy[victim]))
                yield pair

    episodes = batch(scenario_from_mapping(SCENARIO), 16, 100)
    results = ResultsFile(tmp_path / "episodes.jsonl")
    outcome = execute(episodes, LosingAWorker(), results, progress=False)
    assert held_when_killed and held_when_killed[0] >= 1
    assert sum(p.poll() is None for p in workers.values()) == 1   # the batch finished on the survivor
    assert not outcome.interrupted and outcome.finished_of() == "16 of 16 finished"
    seeds = [json.loads(line)["seed"] for line in results.path.read_text().splitlines()]
    assert sorted(seeds) == list(range(100, 116))   # every seed exactly once

    local = execute(episodes, LocalBackend(1), progress=False)
    strip = [{k: v for k, v in s.as_json().items() if k != "wall_time_s"} for s in outcome.summaries]
    assert strip == [{k: v for k, v in s.as_json().items() if k != "wall_time_s"} for s in local.summaries]
