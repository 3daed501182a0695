"""Fuzzing of everything that takes outside bytes: generated inputs into each entry point, and the count
of what became of them (accepted, rejected by reason), with any exception counted as a crash.

Entry points: the Zenoh payload decoders (detections, scan, telemetry), operator requests, the
pymavlink link's inbound MAVLink path (`PymavlinkLink._on_bytes`, the function its socket calls),
onboard config TOML and scenario TOML. Inputs are drawn from a seeded generator, half of them
mutations of valid inputs (bit flips, truncations, extensions, non-finite numbers, replaced values,
wrong lengths, corrupted checksums, valid frames from foreign systems and components), so most
reach past the first check.

    .venv/bin/python benchmarks/fuzz_inputs.py [--inputs 10000] [--seed 1]

Exit status 1 if anything crashed. `tests/test_fuzz_inputs.py` runs the same entry points on a few
hundred hypothesis-generated inputs each.
"""

from __future__ import annotations

import argparse
import asyncio
import collections
import contextlib
import math
import random
import socket
import struct
import sys
import time
import tomllib
from pathlib import Path
from typing import Callable, Iterator

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from drivers import payloads  # noqa: E402
from drivers.pymavlink_link import PymavlinkLink  # noqa: E402
from pacnav_onboard.config.schema import SettingsError, from_mapping, render_toml  # noqa: E402
from pacnav_onboard.config.settings import AutopilotSettings, OnboardConfig  # noqa: E402
from pacnav_onboard.core.messages import DetectionFrame, Request, Scan  # noqa: E402
from sim_bridge.scenario import reference_toml, scenario_from_mapping  # noqa: E402

AUTOPILOT = (1, 1)       # the system and component the link binds to in the MAVLink runs


# -- byte mutations ----------------------------------------------------------------------------------


def mutate(rng: random.Random, data: bytes) -> bytes:
    """One random mutation of `data`."""
    data = bytearray(data)
    kind = rng.randrange(7)
    if kind == 0 and data:                                  # flip bits
        for _ in range(rng.randint(1, 4)):
            data[rng.randrange(len(data))] ^= 1 << rng.randrange(8)
    elif kind == 1 and data:                                # truncate
        del data[rng.randrange(len(data)):]
    elif kind == 2:                                         # extend
        data += rng.randbytes(rng.randint(1, 64))
    elif kind == 3 and len(data) >= 8:                      # a non-finite or huge number somewhere
        offset = rng.randrange(len(data) - 7)
        data[offset:offset + 8] = struct.pack("<d", rng.choice([math.nan, math.inf, -math.inf, 1e308, -1e308]))
    elif kind == 4 and len(data) >= 4:                      # a random 32-bit count or length
        offset = rng.randrange(len(data) - 3)
        data[offset:offset + 4] = struct.pack("<I", rng.choice([0, 1, 255, 256, 4096, 4097, 2**31, 2**32 - 1]))
    elif kind == 5 and data:                                # splice random bytes in
        offset = rng.randrange(len(data))
        data[offset:offset + rng.randint(1, 16)] = rng.randbytes(rng.randint(1, 16))
    else:                                                   # nothing of it left
        data = bytearray(rng.randbytes(rng.randint(0, 200)))
    return bytes(data)


def _valid_detections(rng: random.Random) -> bytes:
    n = rng.randint(0, 12)
    positions = np.array([[rng.uniform(-20, 20) for _ in range(3)] for _ in range(n)]).reshape(n, 3)
    ids = np.array([rng.randint(-1, 20) for _ in range(n)], dtype=np.int64)
    return payloads.encode_detections(DetectionFrame.isotropic(time.time(), positions, rng.uniform(0.01, 1.0), ids))


def _valid_scan(rng: random.Random) -> bytes:
    n = rng.randint(0, 360)
    angles = np.linspace(-math.pi, math.pi, n, endpoint=False)
    ranges = np.array([rng.choice([rng.uniform(0.1, 30.0), math.inf]) for _ in range(n)])
    return payloads.encode_scan(Scan(time.time(), angles, ranges, 30.0))


def _valid_request(rng: random.Random) -> bytes:
    return payloads.encode_request(rng.choice(list(Request)))


def _valid_telemetry(rng: random.Random) -> bytes:
    return payloads.encode_telemetry(payloads.Telemetry(time.time(), "uav1", "navigating",
                                                        (1.0, 2.0, 3.0), (0.0, 0.0, 0.0), 0.5))


def payload_inputs(valid: Callable[[random.Random], bytes], rng: random.Random, n: int) -> Iterator[bytes]:
    for _ in range(n):
        yield mutate(rng, valid(rng)) if rng.random() < 0.9 else valid(rng)


def decode_outcome(decoder: Callable[[bytes], object], data: bytes) -> str:
    """'accepted' or 'rejected:<reason>' (an exception propagates: a crash)."""
    result = decoder(data)
    return f"rejected:{result.reason}" if isinstance(result, payloads.Reject) else "accepted"


# -- the link's inbound MAVLink path -------------------------------------------------------------------


def _autopilot_messages(rng: random.Random) -> list:
    return [
        mavlink.MAVLink_heartbeat_message(2, 12, 1 | (128 if rng.random() < 0.5 else 0), rng.choice([4 << 16 | 3 << 24,
                                                                                                       6 << 16]), 4, 3),
        mavlink.MAVLink_local_position_ned_message(0, rng.uniform(-9, 9), rng.uniform(-9, 9), -2.0, 0.5, 0.0, 0.0),
        mavlink.MAVLink_attitude_message(0, 0.0, 0.0, rng.uniform(-3, 3), 0.0, 0.0, 0.0),
        mavlink.MAVLink_extended_sys_state_message(0, rng.randint(0, 4)),
        mavlink.MAVLink_command_ack_message(rng.choice([176, 400, 22, 511]), rng.randint(0, 5), 0, 0, 1, 191),
        mavlink.MAVLink_param_value_message(b"MIS_TAKEOFF_ALT", 2.0, 9, 1, 0),
        mavlink.MAVLink_sys_status_message(0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0),
        mavlink.MAVLink_statustext_message(4, b"fuzz"),
    ]


def mavlink_inputs(rng: random.Random, n: int) -> Iterator[bytes]:
    """Datagrams: random bytes, valid frames of the bound autopilot, of foreign systems and of other
    components, frames with a wrong length byte, a corrupted CRC, cut short or concatenated."""
    encoders = {key: mavlink.MAVLink(None, *key) for key in (AUTOPILOT, (7, 1), (1, 154), (255, 190))}
    for _ in range(n):
        source = rng.choice([AUTOPILOT] * 4 + [(7, 1), (1, 154), (255, 190)])
        frame = bytearray(rng.choice(_autopilot_messages(rng)).pack(encoders[source]))
        kind = rng.randrange(7)
        if kind == 0:
            yield rng.randbytes(rng.randint(0, 300))
        elif kind == 1:                                     # as sent
            yield bytes(frame)
        elif kind == 2:                                     # a wrong payload length
            frame[1] = rng.randrange(256)
            yield bytes(frame)
        elif kind == 3:                                     # a corrupted CRC
            frame[-rng.randint(1, 2)] ^= 1 << rng.randrange(8)
            yield bytes(frame)
        elif kind == 4:                                     # cut short
            yield bytes(frame[:rng.randrange(len(frame))])
        elif kind == 5:                                     # several frames, junk between them
            other = rng.choice(_autopilot_messages(rng)).pack(encoders[AUTOPILOT])
            yield bytes(frame) + rng.randbytes(rng.randint(0, 8)) + bytes(other)
        else:
            yield mutate(rng, bytes(frame))


class LinkHarness:
    """A pymavlink link on a loopback port (nothing sends to it), fed datagrams by hand as its socket
    would; `feed` classifies one datagram by what the link counted for it: rejected (by its first
    reason; one datagram of junk may hold several rejected frames, all counted in `rejections`),
    ignored (another component of our vehicle), or accepted."""

    def __init__(self, link: PymavlinkLink) -> None:
        self.link = link
        self.rejections = 0

    def feed(self, data: bytes) -> str:
        session = self.link._session
        rejected, ignored = collections.Counter(session.rejected_by_reason), session.ignored
        self.link._on_bytes(data, ("127.0.0.1", 9))
        new = session.rejected_by_reason - rejected
        self.rejections += sum(new.values())
        if new:
            return f"rejected:{next(iter(new))}"
        return "ignored:other_component" if session.ignored > ignored else "accepted"


@contextlib.asynccontextmanager
async def link_harness():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    async with PymavlinkLink(AutopilotSettings(connection=f"udpin:127.0.0.1:{port}", system_id=AUTOPILOT[0]),
                             rng=random.Random(0)) as link:
        yield LinkHarness(link)


# -- TOML documents ------------------------------------------------------------------------------------

_VALUES = ["0", "-1", "1e309", "-1e309", "nan", "inf", "-inf", '""', '"x"', "true", "[]", "[1, 2]", "{}",
           '"udpin:0.0.0.0:99999"', "1979-05-27", "99999999999999999999", "0.0", "3.5", "'\\u0000'"]


def mutate_toml(rng: random.Random, text: str) -> str:
    """One to three line-level mutations of a TOML document."""
    lines = text.splitlines()
    for _ in range(rng.randint(1, 3)):
        index = rng.randrange(len(lines))
        line = lines[index]
        kind = rng.randrange(6)
        if kind == 0 and "=" in line and not line.lstrip().startswith("#"):   # another value
            lines[index] = line.split("=", 1)[0] + "= " + rng.choice(_VALUES)
        elif kind == 1:                                                       # a line gone
            del lines[index]
        elif kind == 2:                                                       # an unknown key
            lines.insert(index, f"{rng.choice(['max_sped_m_s', 'x', 'rate', 'gaol'])} = {rng.choice(_VALUES)}")
        elif kind == 3:                                                       # an unknown or repeated table
            lines.insert(index, rng.choice(["[nonsense]", "[planner]", "[autopilot.x]", "[[planner]]"]))
        elif kind == 4:                                                       # bytes of nothing
            lines[index] = rng.randbytes(rng.randint(1, 20)).decode("latin-1")
        else:                                                                 # a cut-off line
            lines[index] = line[:rng.randrange(len(line) + 1)]
        if not lines:
            lines = [""]
    return "\n".join(lines) + "\n"


def _settings_reason(error: str) -> str:
    message = error.split(": ", 1)[-1]
    for needle, reason in (("unknown key", "unknown_key"), ("unknown section", "unknown_key"), ("must be", "bounds"),
                           ("expected", "wrong_type"), ("one of", "not_allowed"), ("not allowed", "not_allowed")):
        if needle in message:
            return reason
    return "invalid"


def toml_outcome(build: Callable[[dict], object], text: str) -> str:
    """'accepted', 'rejected:not_toml' or 'rejected:<kind of the first error>'."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError:
        return "rejected:not_toml"
    try:
        build(data)
    except SettingsError as error:
        return f"rejected:{_settings_reason(error.errors[0])}"
    return "accepted"


def build_config(data: dict) -> object:
    return from_mapping(OnboardConfig, data, "fuzz")


def build_scenario(data: dict) -> object:
    return scenario_from_mapping(data, "fuzz")


CONFIG_TEXT = render_toml(OnboardConfig())
SCENARIO_TEXT = reference_toml()


# -- the run -------------------------------------------------------------------------------------------


def run_entry(name: str, inputs: Iterator, classify: Callable[[object], list[str] | str],
              counts: dict[str, collections.Counter], crashes: list[str]) -> None:
    counter = counts.setdefault(name, collections.Counter())
    for item in inputs:
        counter["inputs"] += 1
        try:
            outcome = classify(item)
        except Exception as error:          # a crash: the one thing that must never happen
            counter["crash"] += 1
            crashes.append(f"{name}: {type(error).__name__}: {error} on {item[:80]!r}")
            continue
        counter.update([outcome] if isinstance(outcome, str) else outcome)


async def fuzz_all(n: int, seed: int) -> tuple[dict[str, collections.Counter], list[str]]:
    counts: dict[str, collections.Counter] = {}
    crashes: list[str] = []
    for name, valid, decoder in (("zenoh detections", _valid_detections, payloads.decode_detections),
                                 ("zenoh scan", _valid_scan, payloads.decode_scan),
                                 ("zenoh telemetry", _valid_telemetry, payloads.decode_telemetry),
                                 ("operator request", _valid_request, payloads.decode_request)):
        rng = random.Random(f"{seed}/{name}")
        run_entry(name, payload_inputs(valid, rng, n), lambda d, f=decoder: decode_outcome(f, d), counts, crashes)
    async with link_harness() as harness:
        run_entry("mavlink inbound", mavlink_inputs(random.Random(f"{seed}/mavlink"), n), harness.feed, counts, crashes)
        counts["mavlink inbound"]["frames rejected"] = harness.rejections
        counts["mavlink inbound"]["link packets_rejected"] = harness.link.status().packets_rejected
    for name, text, build in (("config toml", CONFIG_TEXT, build_config), ("scenario toml", SCENARIO_TEXT, build_scenario)):
        rng = random.Random(f"{seed}/{name}")
        run_entry(name, (mutate_toml(rng, text) for _ in range(n)), lambda t, b=build: toml_outcome(b, t), counts,
                  crashes)
    return counts, crashes


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--inputs", type=int, default=10_000, help="generated inputs per entry point (default 10000)")
    parser.add_argument("--seed", type=int, default=1, help="generator seed (default 1)")
    args = parser.parse_args()
    started = time.perf_counter()
    counts, crashes = asyncio.run(fuzz_all(args.inputs, args.seed))
    print("| entry point | inputs | accepted | rejected (by reason) | ignored | crashes |")
    print("|---|---:|---:|---|---:|---:|")
    for name, counter in counts.items():
        rejected = sorted((key.split(":", 1)[1], value) for key, value in counter.items() if key.startswith("rejected:"))
        ignored = sum(value for key, value in counter.items() if key.startswith("ignored:"))
        print(f"| {name} | {counter['inputs']} | {counter['accepted']} | "
              f"{', '.join(f'{reason} {value}' for reason, value in rejected) or '-'} | {ignored} | {counter['crash']} |")
    link = counts["mavlink inbound"]
    print(f"mavlink inbound: {link['frames rejected']} frames rejected in all (a datagram may hold several), "
          f"the link's packets_rejected counter says {link['link packets_rejected']}")
    print(f"{sum(c['inputs'] for c in counts.values())} inputs in {time.perf_counter() - started:.1f} s, "
          f"{len(crashes)} crashes (seed {args.seed})")
    for line in crashes[:20]:
        print("  " + line)
    return 1 if crashes else 0


if __name__ == "__main__":
    sys.exit(main())
