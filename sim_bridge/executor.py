"""One executor for every set of episodes (docs/design.md §6): `pacnav-sim batch`, `sweep` and `tune`'s
trial evaluations fly their episodes through `execute`, in this process, in local worker processes or on
a Dask cluster (`backend`).

Episodes finish in any order; each one's summary is appended, as it arrives, to a results file of JSON
lines (`ResultsFile`: scenario, overrides, controller, seed, metrics) that a rerun reads back, so an
interrupted set resumes without flying a finished episode again. An episode's identity is its scenario
name, overrides, controller and seed; its fingerprint (the whole scenario, the onboard config and the
version of the sources) must match the stored one, so stale results are refused rather than mixed in.

A Dask worker lost mid-set costs only the episodes it held: the scheduler runs them again elsewhere, and
each future yields its result once, so nothing is counted twice. Ctrl-C (or SIGTERM, which
`interrupt_on_sigterm` turns into the same) stops the workers at once; `execute` returns what finished,
marked interrupted, and the caller writes it as partial results.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import multiprocessing
import os
import signal
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterator, Protocol, Sequence

from tqdm import tqdm

from pacnav_onboard.config.schema import SettingsError, to_mapping
from pacnav_onboard.config.settings import OnboardConfig

from .metrics import CollisionEvent, RunOutcome, RunSummary, summarize
from .runner import controller_name, run_summary
from .scenario import Scenario
from .world import uav_index

# The digest of the sources that the kernel cache directory is named for (pacnav_onboard/__init__.py):
# results of other code are not this code's results.
SOURCES_VERSION = Path(os.environ["NUMBA_CACHE_DIR"]).name


@dataclass(frozen=True)
class Episode:
    """One episode to fly: `scenario` already has the `overrides` (dotted key, value) of its sweep cell
    applied (none for a batch)."""

    scenario: Scenario
    controller: str
    seed: int
    config: OnboardConfig
    overrides: tuple[tuple[str, Any], ...] = ()

    def identity(self) -> dict:
        return {"scenario": self.scenario.name, "overrides": dict(self.overrides), "controller": self.controller,
                "seed": self.seed}

    @property
    def key(self) -> str:
        return json.dumps(self.identity(), sort_keys=True)

    @property
    def fingerprint(self) -> str:
        """What decides the episode's result besides its identity: scenario, config, sources."""
        scenario = {**to_mapping(self.scenario), "planner": dict(self.scenario.planner)}
        text = json.dumps([scenario, to_mapping(self.config), SOURCES_VERSION], sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:16]


def fly(episode: Episode, tick: Callable[[], None] | None = None) -> RunSummary:
    """One episode reduced to its summary: the work item every backend runs. `tick`, if given, is called
    between the simulator's ticks."""
    return run_summary(episode.seed, episode.scenario, episode.controller, episode.config,
                       None if tick is None else lambda *_: tick())


def row(episode: Episode, summary: RunSummary) -> dict:
    """The results file's line for a finished episode; `summary_from_row` reads it back."""
    events = [[e.t_s, e.kind, e.a, e.b, *e.position_m] for e in summary.outcome.collisions]
    return {**episode.identity(), "fingerprint": episode.fingerprint, "metrics": summary.as_json(),
            "collision_events": events}


def summary_from_row(data: dict) -> RunSummary:
    """The `RunSummary` a results-file line was written from (`row`)."""
    m = data["metrics"]
    events = tuple(CollisionEvent(t, kind, a, b, tuple(position)) for t, kind, a, b, *position in data["collision_events"])
    outcome = RunOutcome(
        m["success"], m["time_to_goal_s"], events,
        float("inf") if m["min_separation_m"] is None else m["min_separation_m"],
        float("inf") if m["min_tree_clearance_m"] is None else m["min_tree_clearance_m"],
        tuple(m["arrival_time_s"]), m["failure"])
    return RunSummary(m["seed"], outcome, len(m["arrival_time_s"]), m["target_switches"], m["sim_time_s"],
                      m["wall_time_s"], {k: tuple(v) for k, v in m["time_s"].items()}, tuple(m["target_losses"]),
                      tuple(m["forced_switches"]), tuple(uav_index(name) for name in m["informed_drones"]))


class ResultsFile:
    """Finished episodes as JSON lines, appended one by one as they finish. A line cut short by an
    interruption is dropped on reading."""

    def __init__(self, path: Path, fresh: bool = False) -> None:
        self.path = Path(path)
        if fresh and self.path.exists():
            self.path.unlink()

    def load(self, episodes: Sequence[Episode], flag: str = "--results") -> dict[str, RunSummary]:
        """The stored summaries of `episodes`, by key. A stored episode with the same identity but another
        fingerprint raises `SettingsError`: its scenario, config or code differ from this run's."""
        if not self.path.exists():
            return {}
        text = self.path.read_text()
        if text and not text.endswith("\n"):   # cut short mid-write: keep the whole lines only
            text = text[:text.rfind("\n") + 1]
            self.path.write_text(text)
        wanted = {e.key: e for e in episodes}
        found, stale = {}, 0
        for line in text.splitlines():
            data = json.loads(line)
            key = json.dumps({k: data[k] for k in ("scenario", "overrides", "controller", "seed")}, sort_keys=True)
            if key not in wanted:
                continue
            if data["fingerprint"] != wanted[key].fingerprint:
                stale += 1
            else:
                found[key] = summary_from_row(data)
        if stale:
            raise SettingsError([f"{flag} {self.path}: {stale} of its episodes were flown with another scenario, "
                                 "config or version of the code; give another file, or --fresh to start it anew"])
        return found

    def append(self, episode: Episode, summary: RunSummary) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with self.path.open("a") as f:
            f.write(json.dumps(row(episode, summary), allow_nan=False) + "\n")


class Backend(Protocol):
    """Where episodes fly: `run` yields (index into `episodes`, summary) as each finishes, and stops
    every worker promptly when closed early."""

    def run(self, episodes: Sequence[Episode]) -> Iterator[tuple[int, RunSummary]]: ...


@dataclass(frozen=True)
class LocalBackend:
    """`workers` processes of this machine (1: this process)."""

    workers: int = 1

    def run(self, episodes: Sequence[Episode]) -> Iterator[tuple[int, RunSummary]]:
        if self.workers <= 1 or len(episodes) <= 1:
            with _signals_between_ticks() as tick:
                for i, episode in enumerate(episodes):
                    yield i, fly(episode, tick)
            return
        # spawn, not fork: workers start clean of the parent's threads (tqdm's monitor, BLAS pools). They
        # ignore SIGINT: a Ctrl-C reaches the whole process group, and the parent alone decides.
        pool = multiprocessing.get_context("spawn").Pool(min(self.workers, len(episodes)), _ignore_sigint)
        try:
            yield from pool.imap_unordered(_fly_indexed, enumerate(episodes))
            pool.close()
        finally:
            pool.terminate()
            pool.join()


class _Deferred:
    """Signal handlers that only note a signal; `__call__`, at a safe point, runs the handler each replaced."""

    def __init__(self) -> None:
        self.replaced: dict[int, Callable] = {}
        self.pending: list[int] = []

    def note(self, signum: int, frame: object) -> None:
        self.pending.append(signum)

    def __call__(self) -> None:
        while self.pending:
            signum = self.pending.pop(0)
            self.replaced[signum](signum, None)


@contextlib.contextmanager
def _signals_between_ticks() -> Iterator[Callable[[], None]]:
    """Within, SIGINT's and SIGTERM's Python handlers (KeyboardInterrupt, `interrupt_on_sigterm`'s, tune's)
    run only when the yielded check is called, between the simulator's ticks: run where the signal lands,
    a KeyboardInterrupt can land inside a compiled kernel or numba's cache loading, which turn it into a
    SystemError or a crash."""
    deferred = _Deferred()
    if threading.current_thread() is threading.main_thread():   # handlers can be set only there
        for signum in (signal.SIGINT, signal.SIGTERM):
            previous = signal.getsignal(signum)
            if callable(previous):
                deferred.replaced[signum] = previous
                signal.signal(signum, deferred.note)
    try:
        yield deferred
        deferred()   # one noted after the last tick
    finally:
        for signum, previous in deferred.replaced.items():
            signal.signal(signum, previous)


def _ignore_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _fly_indexed(item: tuple[int, Episode]) -> tuple[int, RunSummary]:
    return item[0], fly(item[1])


@dataclass(frozen=True)
class DaskBackend:
    """The workers of the Dask scheduler at `address` (e.g. tcp://10.0.0.5:8786). They must run the same
    version of the project: episodes travel as references to `fly`."""

    address: str
    connect_timeout_s: float = 10.0

    def run(self, episodes: Sequence[Episode]) -> Iterator[tuple[int, RunSummary]]:
        from distributed import Client, as_completed   # only when a cluster is asked for

        try:
            client = Client(self.address, timeout=self.connect_timeout_s, set_as_default=False)
        except (OSError, TimeoutError, ValueError) as exc:
            raise SettingsError([f"--scheduler {self.address}: cannot connect ({exc})"]) from None
        try:
            others = {w: v for w, v in client.run(_sources_version).items() if v != SOURCES_VERSION}
            if others:
                raise SettingsError([f"--scheduler {self.address}: workers {', '.join(sorted(others))} run another "
                                     f"version of the code ({', '.join(sorted(set(others.values())))}, here "
                                     f"{SOURCES_VERSION}); install the same commit on every machine"])
        except BaseException:
            client.close(timeout=2)
            raise
        futures = {client.submit(fly, e, pure=False): i for i, e in enumerate(episodes)}
        try:
            # the client is not the default one (a caller may have its own), so as_completed is told its loop
            for future in as_completed(futures, loop=client.loop):
                yield futures[future], future.result()
        finally:
            client.cancel(list(futures))
            client.close(timeout=2)


def _sources_version() -> str:
    return SOURCES_VERSION


def backend(workers: int = 1, scheduler: str | None = None) -> Backend:
    """The Dask cluster named by `scheduler` (or the environment's DASK_SCHEDULER_ADDRESS), else `workers`
    local processes (0: one per core)."""
    address = scheduler or os.environ.get("DASK_SCHEDULER_ADDRESS")
    if address:
        return DaskBackend(address)
    return LocalBackend(workers if workers > 0 else (os.cpu_count() or 1))


@dataclass(frozen=True)
class Outcome:
    """What `execute` got: each episode's summary in the order given (None: not finished)."""

    episodes: tuple[Episode, ...]
    summaries: tuple[RunSummary | None, ...]
    interrupted: bool
    wall_time_s: float   # this call's, plus the episodes' own wall times for those read back from results

    @property
    def finished(self) -> int:
        return sum(s is not None for s in self.summaries)

    def finished_of(self) -> str:
        return f"{self.finished} of {len(self.episodes)} finished"


def execute(episodes: Sequence[Episode], where: Backend, results: ResultsFile | None = None,
            progress: bool = True, desc: str = "episodes") -> Outcome:
    """Fly the `episodes` not already in `results` on `where`, appending each to `results` as it
    finishes. A KeyboardInterrupt stops the workers and returns what finished, marked interrupted."""
    episodes = tuple(episodes)
    stored = results.load(episodes) if results is not None else {}
    summaries: list[RunSummary | None] = [stored.get(e.key) for e in episodes]
    todo = [i for i, s in enumerate(summaries) if s is None]
    interrupted = False
    started = time.perf_counter() - sum(s.wall_time_s for s in stored.values())
    with tqdm(total=len(episodes), initial=len(episodes) - len(todo), desc=desc, unit="run",
              disable=not progress) as bar:
        try:
            if todo:   # a cluster is not even contacted when everything is in the results already
                with contextlib.closing(where.run([episodes[i] for i in todo])) as finished:
                    for j, summary in finished:
                        i = todo[j]
                        summaries[i] = summary
                        if results is not None:
                            results.append(episodes[i], summary)
                        bar.update()
        except KeyboardInterrupt:
            interrupted = True
    return Outcome(episodes, tuple(summaries), interrupted, time.perf_counter() - started)


def batch(scenario: Scenario, runs: int, seed: int, controller: str | None = None,
          config: OnboardConfig | None = None) -> tuple[Episode, ...]:
    """A Monte Carlo batch: seeds seed … seed+runs−1 of `scenario` (controller as `controller_name`
    resolves it)."""
    config = config or OnboardConfig()
    controller = controller_name(scenario, controller, config)
    return tuple(Episode(scenario, controller, s, config) for s in range(seed, seed + runs))


def report(outcome: Outcome, seed: int) -> dict:
    """The metrics JSON (`metrics.summarize`) of the finished episodes of one scenario and controller, in
    the order given; when interrupted, marked `partial` with the number of runs planned."""
    first = outcome.episodes[0]
    metrics = summarize([s for s in outcome.summaries if s is not None], first.scenario.name, first.controller,
                        seed, outcome.wall_time_s)
    if outcome.interrupted:
        metrics.update(partial=True, runs_planned=len(outcome.episodes))
    return metrics


def run_batch(scenario: Scenario, runs: int, seed: int, controller: str | None = None,
              config: OnboardConfig | None = None, workers: int | Backend = 1, progress: bool = True,
              results: ResultsFile | None = None) -> dict:
    """Monte Carlo (`batch`) on `workers` local processes or a `Backend`, with a progress bar; the
    metrics JSON mapping (`report`), runs in seed order."""
    episodes = batch(scenario, runs, seed, controller, config)
    where = backend(workers) if isinstance(workers, int) else workers
    return report(execute(episodes, where, results, progress, f"{scenario.name}/{episodes[0].controller}"), seed)


@contextlib.contextmanager
def interrupt_on_sigterm() -> Iterator[None]:
    """Within: SIGTERM (a service manager's stop, `kill`) interrupts like Ctrl-C."""
    previous = signal.signal(signal.SIGTERM, signal.default_int_handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)
