"""Compiled inner loops (numba `njit`, cached on disk next to the modules).

One drone's tick works on a handful of neighbours and a few dozen scan returns: at that size the cost
of NumPy is its per-call overhead (about a microsecond a call, tens of calls a tick), not arithmetic,
and the in-process simulator runs that tick for every drone of every Monte Carlo run. The few loops
that dominate are written once, as plain Python over arrays, and compiled.

`NUMBA_DISABLE_JIT=1` runs the very same functions as interpreted Python: the hardened systemd unit
sets it, because its MemoryDenyWriteExecute forbids what any JIT needs (writable memory made
executable); at one drone's 20 Hz that costs a fraction of a millisecond a tick. Each kernel keeps
its Python original as `.py_func`, and the tests check the two agree.
"""

from __future__ import annotations

import numba


def kernel(function):
    """Compile `function` in nopython mode, caching the machine code between processes."""
    return numba.njit(cache=True, nogil=True)(function)
