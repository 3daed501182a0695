"""PACNav Onboard: collective navigation for drone swarms without radio or GNSS (docs/design.md §1).

Importing any part of the project first points numba's on-disk cache of compiled kernels at a directory
named for a digest of the project's sources. Numba re-validates a cached kernel against its own file
only, and the kernels call each other across files (the tracker's components, the angle wrap): an edit
to one file would otherwise leave the kernels of other files running stale machine code. The directory
is under NUMBA_CACHE_DIR when it is set (the systemd unit sets it), else under the user's cache directory;
child processes inherit the variable, so batch workers and SITL services share one cache.

The same digest identifies the code in what the commands write (`code_revision`): an installed copy
has no git checkout to ask.
"""

from __future__ import annotations

import hashlib
import os
import sys
from collections.abc import Iterable, Mapping
from pathlib import Path


def sources_digest(packages: Iterable[Path]) -> str:
    """16 hex digits of a SHA-256 over every Python source under `packages`."""
    digest = hashlib.sha256()
    for package in packages:
        for path in sorted(package.rglob("*.py")):
            digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def kernel_cache_dir(packages: Iterable[Path], environ: Mapping[str, str]) -> str:
    """The cache directory for the sources under `packages`, given the process environment."""
    leaf = f"sources-{sources_digest(packages)}"
    configured = environ.get("NUMBA_CACHE_DIR")
    if configured and Path(configured).name == leaf:
        return configured   # inherited from the process that chose it
    base = configured or os.path.join(environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"),
                                      "pacnav-onboard", "numba")
    return os.path.join(base, leaf)


_HERE = Path(__file__).resolve().parent
_SOURCES = (_HERE, _HERE.parent / "sim_bridge")


def code_revision() -> dict:
    """What code this is: the package version, the digest of its sources (the kernel cache's), and the
    git commit with whether the checkout had uncommitted changes (None outside a git checkout)."""
    import subprocess
    from importlib import metadata

    try:
        version = metadata.version("pacnav-onboard")
    except metadata.PackageNotFoundError:
        version = None
    commit = dirty = None
    try:
        git = ["git", "-C", str(_HERE.parent)]
        commit = subprocess.run([*git, "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5,
                                check=True).stdout.strip()
        dirty = bool(subprocess.run([*git, "status", "--porcelain", "--untracked-files=no"], capture_output=True,
                                    text=True, timeout=5, check=True).stdout.strip())
    except (OSError, subprocess.SubprocessError):
        pass
    return {"version": version, "sources_digest": sources_digest(_SOURCES), "git_commit": commit,
            "git_dirty": dirty}


def _configure_kernel_cache() -> None:
    os.environ["NUMBA_CACHE_DIR"] = kernel_cache_dir(_SOURCES, os.environ)
    if "numba" in sys.modules:   # imported before the project: its config has read the variable already
        sys.modules["numba"].config.CACHE_DIR = os.environ["NUMBA_CACHE_DIR"]


_configure_kernel_cache()
