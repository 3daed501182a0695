"""PACNav Onboard: collective navigation for drone swarms without radio or GNSS (docs/design.md §1).

Importing any part of the project first points numba's on-disk cache of compiled kernels at a directory
named for a digest of the project's sources. Numba re-validates a cached kernel against its own file
only, and the kernels call each other across files (the tracker's components, the angle wrap): an edit
to one file would otherwise leave the kernels of other files running stale machine code. The directory
is under NUMBA_CACHE_DIR when it is set (the systemd unit sets it), else under the user's cache directory;
child processes inherit the variable, so batch workers and SITL services share one cache.
"""

from __future__ import annotations

import hashlib
import os
import sys
from collections.abc import Iterable, Mapping
from pathlib import Path


def kernel_cache_dir(packages: Iterable[Path], environ: Mapping[str, str]) -> str:
    """The cache directory for the sources under `packages`, given the process environment."""
    digest = hashlib.sha256()
    for package in packages:
        for path in sorted(package.rglob("*.py")):
            digest.update(path.read_bytes())
    leaf = f"sources-{digest.hexdigest()[:16]}"
    configured = environ.get("NUMBA_CACHE_DIR")
    if configured and Path(configured).name == leaf:
        return configured   # inherited from the process that chose it
    base = configured or os.path.join(environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"),
                                      "pacnav-onboard", "numba")
    return os.path.join(base, leaf)


def _configure_kernel_cache() -> None:
    here = Path(__file__).resolve().parent
    os.environ["NUMBA_CACHE_DIR"] = kernel_cache_dir([here, here.parent / "sim_bridge"], os.environ)
    if "numba" in sys.modules:   # imported before the project: its config has read the variable already
        sys.modules["numba"].config.CACHE_DIR = os.environ["NUMBA_CACHE_DIR"]


_configure_kernel_cache()
