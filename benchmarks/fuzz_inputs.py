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
import random
import socket
import sys
import time
import tomllib
from collections.abc import Callable, Iterator
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


from drivers import payloads
from drivers.pymavlink_link import PymavlinkLink
from pacnav_onboard.config.schema import SettingsError, from_mapping, render_toml
from pacnav_onboard.config.settings import AutopilotSettings, OnboardConfig
from sim_bridge.faults.junk import (
    mavlink_datagrams,
    mutate,
    valid_detections,
    valid_request,
    valid_scan,
    valid_telemetry,
)
from sim_bridge.scenario import reference_toml, scenario_from_mapping

AUTOPILOT = (1, 1)       # the system and component the link binds to in the MAVLink runs


def payload_inputs(valid: Callable[[random.Random, float], bytes], rng: random.Random, n: int) -> Iterator[bytes]:
    for _ in range(n):
        yield mutate(rng, valid(rng, time.time())) if rng.random() < 0.9 else valid(rng, time.time())


def decode_outcome(decoder: Callable[[bytes], object], data: bytes) -> str:
    """'accepted' or 'rejected:<reason>' (an exception propagates: a crash)."""
    result = decoder(data)
    return f"rejected:{result.reason}" if isinstance(result, payloads.Reject) else "accepted"


# -- the link's inbound MAVLink path -------------------------------------------------------------------


def mavlink_inputs(rng: random.Random, n: int) -> Iterator[bytes]:
    """Datagrams (`junk.mavlink_datagram`): random bytes, valid frames of the bound autopilot (4 in 7),
    of foreign systems and of other components, frames with a wrong length byte, a corrupted CRC, cut
    short or concatenated."""
    return mavlink_datagrams(rng, n, [AUTOPILOT] * 4 + [(7, 1), (1, 154), (255, 190)])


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
    for name, valid, decoder in (("zenoh detections", valid_detections, payloads.decode_detections),
                                 ("zenoh scan", valid_scan, payloads.decode_scan),
                                 ("zenoh telemetry", valid_telemetry, payloads.decode_telemetry),
                                 ("operator request", valid_request, payloads.decode_request)):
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
