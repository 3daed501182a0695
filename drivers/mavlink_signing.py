"""MAVLink 2 message signing for the companion's link: the shared secret from a key file, the signing
timestamp kept across restarts, and the policy for unsigned frames from the autopilot.

The key is 32 raw bytes in a file only its owner may read (like an SSH private key): a file that group
or others can read or write is refused, and the key itself is never logged or put in an error
message. The timestamp (10 µs units since 2015-01-01, MAVLink's signing clock) must grow with every
frame on a link, or the autopilot drops the frames as replays; a companion without a real-time clock
boots with a wrong time, so the last timestamp is persisted and a restart continues above it.
"""

from __future__ import annotations

import os
import stat
import time
from dataclasses import dataclass
from pathlib import Path

KEY_BYTES = 32
#: MAVLink's signing epoch, 2015-01-01 00:00:00 UTC, in UNIX seconds
SIGNING_EPOCH_S = 1_420_070_400
#: the signing clock's unit: 10 µs
TICKS_PER_S = 100_000
#: messages the autopilot's radio or traffic receivers send and cannot sign; accepted unsigned, as PX4's
#: mavlink_sign_control.cpp does (RADIO_STATUS, ADSB_VEHICLE, COLLISION)
UNSIGNED_ALWAYS_ACCEPTED = frozenset({109, 246, 247})


class SigningError(ValueError):
    """A key file that cannot be used; the message names the file and what is wrong, never the key."""


def load_key(path: str | os.PathLike) -> bytes:
    """The 32-byte key in `path`, after checking that only its owner can read or write it."""
    path = Path(path)
    try:
        info = path.stat()
    except OSError as error:
        raise SigningError(f"signing key file {path}: {error.strerror}") from None
    if not stat.S_ISREG(info.st_mode):
        raise SigningError(f"signing key file {path}: not a regular file")
    if info.st_mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise SigningError(f"signing key file {path}: mode {stat.S_IMODE(info.st_mode):04o} lets others read it; "
                           f"chmod 600 {path}")
    key = path.read_bytes()
    if len(key) != KEY_BYTES:
        raise SigningError(f"signing key file {path}: {len(key)} bytes, expected {KEY_BYTES}")
    return key


def write_key(path: str | os.PathLike, key: bytes) -> None:
    """Create a key file readable by its owner only (provisioning, tests)."""
    if len(key) != KEY_BYTES:
        raise SigningError(f"a signing key has {KEY_BYTES} bytes, not {len(key)}")
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as file:
        file.write(key)


def wall_ticks(unix_s: float) -> int:
    """MAVLink's signing timestamp for a UNIX time."""
    return max(0, int((unix_s - SIGNING_EPOCH_S) * TICKS_PER_S))


@dataclass
class TimestampStore:
    """The signing timestamp, persisted to `path` every `interval_s`. A restart starts at
    max(wall clock, stored + 2 intervals of ticks): between two saves the timestamp grows by at most
    one interval of wall time plus one tick per frame, so it never repeats one already sent."""

    path: Path
    interval_s: float = 1.0

    @property
    def _margin(self) -> int:
        return int(2 * self.interval_s * TICKS_PER_S) + 10_000

    def initial(self, unix_s: float) -> int:
        try:
            stored = int(self.path.read_text().strip())
        except (OSError, ValueError):
            stored = None
        wall = wall_ticks(unix_s)
        return wall if stored is None else max(wall, stored + self._margin)

    def save(self, timestamp: int) -> None:
        """Write atomically (a crash mid-write leaves the previous value), owner-only."""
        partial = self.path.with_name(self.path.name + ".partial")
        fd = os.open(partial, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w") as file:
            file.write(f"{int(timestamp)}\n")
        os.replace(partial, self.path)


def timestamp_path(key_file: str, timestamp_file: str) -> Path:
    """Where the timestamp of `key_file` is kept: `timestamp_file`, or beside the key."""
    return Path(timestamp_file) if timestamp_file else Path(key_file + ".timestamp")


def now_ticks() -> int:
    return wall_ticks(time.time())
