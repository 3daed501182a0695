"""Compiled inner loops (numba `njit`, cached on disk in a directory per version of the sources: see
`pacnav_onboard/__init__.py`).

One drone's tick works on a handful of neighbours and a few dozen scan returns: at that size the cost
of NumPy is its per-call overhead (about a microsecond a call, tens of calls a tick), not arithmetic,
and the in-process simulator runs that tick for every drone of every Monte Carlo run. The few loops
that dominate are written once, as plain Python over arrays, and compiled.

Kernels compile for the argument types they are first called with, which takes seconds: the service
runs `pipeline.warm_up` before its control loop, and a test checks that a simulated flight compiles
nothing more after it. Each kernel keeps its Python original as `.py_func`; the tests check the two
agree.
"""

from __future__ import annotations

import contextlib
from typing import Callable, Iterator

import numba
from numba.core import event


#: Every kernel, for `pipeline.warm_up`'s test that it leaves nothing to compile in flight.
KERNELS: list = []


def kernel(function):
    """Compile `function` in nopython mode, caching the machine code between processes."""
    compiled = numba.njit(cache=True, nogil=True)(function)
    KERNELS.append(compiled)
    return compiled


class _CompileListener(event.Listener):
    def __init__(self, on_compile: Callable[[str], None]) -> None:
        self.on_compile = on_compile

    def on_start(self, started: event.Event) -> None:
        dispatcher = started.data["dispatcher"]
        if any(dispatcher is k for k in KERNELS):   # not numba's own helpers, which compile on the way
            self.on_compile(dispatcher.py_func.__qualname__)

    def on_end(self, ended: event.Event) -> None:
        pass


@contextlib.contextmanager
def compiling(on_compile: Callable[[str], None]) -> Iterator[None]:
    """While inside, call `on_compile(name)` as each of `KERNELS` starts compiling in this process: only a
    kernel that is not in the on-disk cache compiles (a first run on a machine, or after an edit), so
    a shell can say why it is slow. Loading from the cache calls nothing."""
    with event.install_listener("numba:compile", _CompileListener(on_compile)):
        yield
