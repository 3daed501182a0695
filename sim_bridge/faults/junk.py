"""Hostile input, generated: byte mutations, valid sensor payloads to mutate, MAVLink datagrams of junk
and of foreign systems, and foreign commands. Pure (each generator takes its `random.Random`); used
by the `junk` and `foreign_commands` faults of `pacnav-sim sitl --faults` (`junk_sender`) and by
benchmarks/fuzz_inputs.py, which feeds the same inputs to every entry point in-process.

The SITL's junk never claims to come from the bound autopilot or the service (their system ids): a
well-formed frame in their name is an attack only MAVLink signing answers, which `foreign_commands`
exercises with well-formed commands from a foreign system."""

from __future__ import annotations

import math
import random
import struct
from collections.abc import Callable, Iterator, Sequence

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from drivers import payloads
from drivers.autopilot import Mode
from drivers.mavlink_tables import (
    ARM_MAGIC_FORCE,
    FLAVOURS,
    TYPE_MASK_VELOCITY_YAW,
    MavCmd,
    ModeFlag,
)
from pacnav_onboard.core.messages import DetectionFrame, Request, Scan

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


# -- valid payloads, to mutate -------------------------------------------------------------------------


def valid_detections(rng: random.Random, t_s: float) -> bytes:
    n = rng.randint(0, 12)
    positions = np.array([[rng.uniform(-20, 20) for _ in range(3)] for _ in range(n)]).reshape(n, 3)
    ids = np.array([rng.randint(-1, 20) for _ in range(n)], dtype=np.int64)
    return payloads.encode_detections(DetectionFrame.isotropic(t_s, positions, rng.uniform(0.01, 1.0), ids))


def valid_scan(rng: random.Random, t_s: float) -> bytes:
    n = rng.randint(0, 360)
    angles = np.linspace(-math.pi, math.pi, n, endpoint=False)
    ranges = np.array([rng.choice([rng.uniform(0.1, 30.0), math.inf]) for _ in range(n)])
    return payloads.encode_scan(Scan(t_s, angles, ranges, 30.0))


def valid_request(rng: random.Random, t_s: float) -> bytes:
    return payloads.encode_request(rng.choice(list(Request)))


def valid_telemetry(rng: random.Random, t_s: float) -> bytes:
    return payloads.encode_telemetry(payloads.Telemetry(t_s, "uav1", "navigating", (1.0, 2.0, 3.0), (0.0, 0.0, 0.0),
                                                        0.5))


def rejected_payload(rng: random.Random, valid: Callable[[random.Random, float], bytes],
                     decoder: Callable[[bytes], object], t_s: float, tries: int = 16) -> bytes:
    """A mutation of a valid payload that `decoder` rejects. A mutation that still decodes (a plausible
    detection or scan) would be forged data, not junk, so it is drawn again; after `tries`, random bytes."""
    for _ in range(tries):
        data = mutate(rng, valid(rng, t_s))
        if isinstance(decoder(data), payloads.Reject):
            return data
    return b"\x00" + rng.randbytes(rng.randint(0, 64))   # every payload starts with the magic b"PN"


# -- MAVLink -------------------------------------------------------------------------------------------


def autopilot_messages(rng: random.Random) -> list:
    """Messages an autopilot sends (none of them a command)."""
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


class Encoders(dict):
    """pymavlink encoders by (system, component), made on first use."""

    def __missing__(self, source: tuple[int, int]):
        self[source] = encoder = mavlink.MAVLink(None, *source)
        return encoder


def mavlink_datagram(rng: random.Random, sources: Sequence[tuple[int, int]], encoders: Encoders) -> bytes:
    """One datagram: random bytes, a valid frame from one of `sources` (system, component), a frame with a
    wrong length byte or a corrupted CRC, one cut short, two concatenated with junk between (the second
    from `sources[0]`), or a mutation."""
    source = rng.choice(sources)
    frame = bytearray(rng.choice(autopilot_messages(rng)).pack(encoders[source]))
    kind = rng.randrange(7)
    if kind == 0:
        return rng.randbytes(rng.randint(0, 300))
    if kind == 1:                                           # as sent
        return bytes(frame)
    if kind == 2:                                           # a wrong payload length
        frame[1] = rng.randrange(256)
        return bytes(frame)
    if kind == 3:                                           # a corrupted CRC
        frame[-rng.randint(1, 2)] ^= 1 << rng.randrange(8)
        return bytes(frame)
    if kind == 4:                                           # cut short
        return bytes(frame[:rng.randrange(len(frame))])
    if kind == 5:                                           # several frames, junk between them
        other = rng.choice(autopilot_messages(rng)).pack(encoders[sources[0]])
        return bytes(frame) + rng.randbytes(rng.randint(0, 8)) + bytes(other)
    return mutate(rng, bytes(frame))


def mavlink_datagrams(rng: random.Random, n: int, sources: Sequence[tuple[int, int]]) -> Iterator[bytes]:
    encoders = Encoders()
    for _ in range(n):
        yield mavlink_datagram(rng, sources, encoders)


def foreign_systems(rng: random.Random, own_systems: Sequence[int], count: int = 4) -> list[tuple[int, int]]:
    """`count` (system, component) pairs of systems that are none of `own_systems` (the swarm's ids)."""
    systems = rng.sample(sorted(set(range(1, 256)) - set(own_systems)), count)
    return [(s, rng.choice([1, 154, 190, 191])) for s in systems]


def foreign_command(rng: random.Random, encoder, target_system: int, flavour) -> tuple[str, bytes]:
    """A well-formed, unsigned command to vehicle `target_system` that would take it from its service:
    a mode change (SET_MODE or DO_SET_MODE to Hold, Land or RTL), a force disarm, or a velocity setpoint.
    Returns (what it is, the frame)."""
    kind = rng.choice(["set_mode", "force_disarm", "setpoint"])
    if kind == "set_mode":
        custom = FLAVOURS[flavour].custom_mode_for(rng.choice([Mode.HOLD, Mode.LAND, Mode.RTL]))
        base = int(ModeFlag.CUSTOM_MODE_ENABLED)
        msg = (mavlink.MAVLink_set_mode_message(target_system, base, custom) if rng.random() < 0.5 else
               mavlink.MAVLink_command_long_message(target_system, 1, MavCmd.DO_SET_MODE, 0, base, custom,
                                                    0, 0, 0, 0, 0))
    elif kind == "force_disarm":
        msg = mavlink.MAVLink_command_long_message(target_system, 1, MavCmd.COMPONENT_ARM_DISARM, 0, 0.0,
                                                   ARM_MAGIC_FORCE, 0, 0, 0, 0, 0)
    else:
        velocity = [rng.uniform(-3.0, 3.0), rng.uniform(-3.0, 3.0), rng.uniform(-1.0, 1.0)]
        msg = mavlink.MAVLink_set_position_target_local_ned_message(0, target_system, 1, 1, TYPE_MASK_VELOCITY_YAW,
                                                                    0, 0, 0, *velocity, 0, 0, 0,
                                                                    rng.uniform(-math.pi, math.pi), 0)
    frame = bytes(msg.pack(encoder))
    encoder.seq = (encoder.seq + 1) % 256
    return kind, frame
