"""A small hypothesis run over every entry point that takes outside bytes (benchmarks/fuzz_inputs.py
runs 10⁴ generated inputs each): no input crashes, and each is accepted or rejected with a known reason."""

from __future__ import annotations

import asyncio
import importlib.util
import random
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drivers import payloads
from sim_bridge.faults import junk

_SPEC = importlib.util.spec_from_file_location("fuzz_inputs", Path(__file__).resolve().parents[1] / "benchmarks"
                                               / "fuzz_inputs.py")
fuzz = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(fuzz)

PAYLOAD_OUTCOMES = {"accepted", *(f"rejected:{reason}" for reason in payloads.REASONS)}
DECODERS = {"detections": (junk.valid_detections, payloads.decode_detections),
            "scan": (junk.valid_scan, payloads.decode_scan),
            "telemetry": (junk.valid_telemetry, payloads.decode_telemetry),
            "request": (junk.valid_request, payloads.decode_request)}
FAST = settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
#: generators seeded by hypothesis: each example is one seed, so a failing input replays exactly
SEEDED = st.integers(0, 2**32 - 1).map(random.Random)


def mutated(valid):
    """A valid input, or one to three mutations of it, drawn from hypothesis' seed."""
    return st.tuples(SEEDED, st.integers(0, 3)).map(
        lambda pair: _mutate(pair[0], valid(pair[0], 1.7e9), pair[1]))


def _mutate(rng, data, times):
    for _ in range(times):
        data = junk.mutate(rng, data)
    return data


@pytest.mark.parametrize("name", sorted(DECODERS))
def test_payload_decoders_accept_or_reject_with_a_reason(name):
    valid, decoder = DECODERS[name]

    @FAST
    @given(st.one_of(st.binary(max_size=600), mutated(valid)))
    def check(data):
        assert fuzz.decode_outcome(decoder, data) in PAYLOAD_OUTCOMES

    check()


def test_the_links_inbound_path_counts_every_rejection():
    async def main():
        async with fuzz.link_harness() as harness:
            outcomes = []

            @FAST
            @given(st.one_of(st.binary(max_size=400),
                             SEEDED.map(lambda r: next(fuzz.mavlink_inputs(r, 1)))))
            def check(data):
                before = harness.link.status().packets_rejected
                outcome = harness.feed(data)
                rejected = harness.link.status().packets_rejected - before
                assert (rejected > 0) == outcome.startswith("rejected:")
                assert outcome in {"accepted", "ignored:other_component"} or outcome.split(":")[1] in (
                    "malformed", "truncated", "signature", "foreign_system", "non_finite")
                outcomes.append(outcome)

            check()
            assert "accepted" in outcomes and any(o.startswith("rejected:") for o in outcomes)

    asyncio.run(main())


@pytest.mark.parametrize("text, build", [(fuzz.CONFIG_TEXT, fuzz.build_config),
                                         (fuzz.SCENARIO_TEXT, fuzz.build_scenario)], ids=["config", "scenario"])
def test_toml_documents_are_accepted_or_rejected_with_a_reason(text, build):
    @FAST
    @given(st.one_of(st.text(max_size=300), SEEDED.map(lambda r: fuzz.mutate_toml(r, text))))
    def check(document):
        outcome = fuzz.toml_outcome(build, document)
        assert outcome == "accepted" or outcome.split(":")[1] in (
            "not_toml", "unknown_key", "bounds", "wrong_type", "not_allowed", "invalid")

    check()
    assert fuzz.toml_outcome(build, text) == "accepted"


def test_the_script_counts_every_input_and_finds_no_crash():
    counts, crashes = asyncio.run(fuzz.fuzz_all(60, seed=5))
    assert crashes == []
    for name, counter in counts.items():
        classified = sum(v for k, v in counter.items() if k == "accepted" or k.split(":")[0] in ("rejected", "ignored"))
        assert counter["inputs"] == 60 == classified, name
