"""Compile the kernels before the simulator relies on them, and say so while it takes time.

A first run on a machine (or after an edit to the sources: the cache is per version) compiles every
numba kernel, 20–40 s on this machine; later runs load them from the cache in about a second. Without
a word that looks like a hang. `prepared` compiles them up front in this process, with a message at
the first compilation, a progress line and the time it took; the batch's worker processes then load
them from the cache instead of each compiling the same kernels at once.
"""

from __future__ import annotations

import contextlib
import dataclasses
import sys
import time
from typing import Iterator, TextIO

from pacnav_onboard.config.settings import OnboardConfig
from pacnav_onboard.core.compiled import KERNELS, compiling
from pacnav_onboard.core.pipeline import warm_up

from .scenario import Scenario

PRIMING_EPISODE_S = 1.0   # simulated time that reaches the simulator's own kernels (sensors, dynamics)


class CompileNotice:
    """What a shell prints while kernels compile: one message at the first, then a progress line
    (rewritten in place on a terminal, every `every_s` seconds otherwise), and the total at the end."""

    def __init__(self, stream: TextIO, clock=time.monotonic, every_s: float = 5.0) -> None:
        self.stream, self.clock, self.every_s = stream, clock, every_s
        self.compiled = 0
        self.started_s: float | None = None
        self._shown_s = -float("inf")
        self._tty = stream.isatty()

    def __call__(self, name: str) -> None:
        now = self.clock()
        if self.started_s is None:
            self.started_s = now
            print("compiling the numba kernels for this machine and this version of the code (20-40 s on 2 cores, "
                  "once; later runs load them from the cache)", file=self.stream, flush=True)
        self.compiled += 1
        if self._tty or now - self._shown_s >= self.every_s:
            self._shown_s = now
            line = f"  {self.compiled} of {len(KERNELS)} kernels compiled, {now - self.started_s:.0f} s: {name}"
            print(f"\r\033[K{line}" if self._tty else line, end="" if self._tty else "\n", file=self.stream,
                  flush=True)

    def finish(self) -> None:
        if self.started_s is not None:
            print(f"{chr(10) if self._tty else ''}{self.compiled} kernels compiled in "
                  f"{self.clock() - self.started_s:.1f} s; cached for the next runs", file=self.stream, flush=True)


@contextlib.contextmanager
def announced(stream: TextIO | None = None) -> Iterator[CompileNotice]:
    """Report, on `stream` (stderr), every kernel compiled while inside."""
    notice = CompileNotice(stream or sys.stderr)
    try:
        with compiling(notice):
            yield notice
    finally:
        notice.finish()


def prepare(scenario: Scenario, config: OnboardConfig, controller: str | None = None) -> None:
    """Compile (or load) every kernel a run of `scenario` calls: the pipeline's (`pipeline.warm_up`) and
    the simulator's, by flying `PRIMING_EPISODE_S` of the scenario."""
    from .runner import run_episode

    warm_up(config)
    short = dataclasses.replace(scenario, run=dataclasses.replace(scenario.run, timeout_s=PRIMING_EPISODE_S))
    run_episode(short, None, controller, config)


def prepared(scenario: Scenario, config: OnboardConfig, controller: str | None = None,
             stream: TextIO | None = None) -> None:
    """`prepare`, saying so on `stream` (stderr) if anything compiles."""
    with announced(stream):
        prepare(scenario, config, controller)
