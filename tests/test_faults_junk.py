"""The hostile-input faults without sockets: the plan's `junk` and `foreign_commands` keys, the junk
generators (sim_bridge/faults/junk.py: seeded, never in the swarm's name, sensor payloads the decoders
reject) and what an emulated autopilot makes of foreign commands with and without signing."""

import asyncio
import contextlib
import math
import random

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from drivers import payloads
from drivers.autopilot import Flavour, Mode
from pacnav_onboard.config.schema import SettingsError
from sim_bridge.emulator.udp import VehicleEndpoint
from sim_bridge.faults import junk
from pacnav_onboard.config.settings import ZenohSettings
from sim_bridge.faults.junk_sender import JunkSender, Ports, zenoh_tcp_address
from sim_bridge.faults.plan import parse_plan

from tests.test_vehicle_emulator import airborne

SWARM = range(1, 5)   # system ids of 4 vehicles (and of their services)


def test_junk_and_foreign_commands_take_their_keys_with_defaults():
    plan = parse_plan({"fault": [{"kind": "junk", "at_s": 0.0, "clock": "world"},
                                 {"kind": "foreign_commands", "at_s": 5, "rate_hz": 2}]}, ["uav1", "uav2"])
    flood, commands = plan.faults
    assert (flood.params, flood.duration_s) == ({"duration_s": math.inf, "rate_hz": 50.0}, math.inf)
    assert commands.params == {"duration_s": math.inf, "rate_hz": 2.0}
    with pytest.raises(SettingsError) as raised:
        parse_plan({"fault": [{"kind": "junk", "at_s": 0.0, "rate_hz": 0.0, "rate": 5}]})
    assert sorted(raised.value.errors) == ["fault[0].rate: unknown key (did you mean 'rate_hz'?)",
                                           "fault[0].rate_hz: must be in [0.1, 1000.0], got 0.0"]


def _parse(datagrams) -> tuple[list, int]:
    """(the well-formed messages, the count of frames pymavlink refused) of a datagram stream."""
    good, bad = [], 0
    for data in datagrams:
        parser = mavlink.MAVLink(None)
        parser.robust_parsing = True
        try:
            messages = parser.parse_buffer(data) or []
        except mavlink.MAVError:
            bad += 1
            continue
        bad += sum(m.get_type() == "BAD_DATA" for m in messages) + bool(parser.buf_len())
        good += [m for m in messages if m.get_type() != "BAD_DATA" and not m.get_type().startswith("UNKNOWN_")]
    return good, bad


def test_the_junk_datagrams_are_seeded_and_never_in_the_swarms_name():
    sources = junk.foreign_systems(random.Random(3), SWARM)
    assert len(sources) == 4 and not {s for s, _ in sources} & set(SWARM)
    first = list(junk.mavlink_datagrams(random.Random(7), 400, sources))
    assert first == list(junk.mavlink_datagrams(random.Random(7), 400, sources))
    good, bad = _parse(first)
    assert len(good) > 50 and bad > 100                       # both kinds, in numbers
    assert {(m.get_srcSystem(), m.get_srcComponent()) for m in good} <= set(sources)


@pytest.mark.parametrize("valid, decoder", [(junk.valid_detections, payloads.decode_detections),
                                            (junk.valid_scan, payloads.decode_scan)], ids=["detections", "scan"])
def test_junk_sensor_payloads_are_ones_the_decoder_rejects(valid, decoder):
    rng = random.Random(11)
    sent = [junk.rejected_payload(rng, valid, decoder, 1.7e9) for _ in range(300)]
    assert all(isinstance(decoder(data), payloads.Reject) for data in sent)
    assert len({decoder(data).reason for data in sent}) >= 3   # mutations of several kinds, not one trick
    assert not isinstance(decoder(valid(rng, 1.7e9)), payloads.Reject)


def _attack(client, count: int) -> dict:
    """`count` foreign commands into the emulator's UDP endpoint; what was sent, by kind."""
    endpoint = VehicleEndpoint(client.emulator, None, lambda: client.t_s)
    rng, encoder, sent = random.Random(5), mavlink.MAVLink(None, 201, 190), {}
    for _ in range(count):
        kind, frame = junk.foreign_command(rng, encoder, client.emulator.system_id, client.emulator.flavour)
        sent[kind] = sent.get(kind, 0) + 1
        endpoint.datagram_received(frame, ("127.0.0.1", 9))
    return sent


def test_unsigned_foreign_commands_take_an_open_vehicle_from_its_service():
    client = airborne(Flavour.PX4)
    assert client.emulator.armed
    sent = _attack(client, 30)
    assert set(sent) == {"set_mode", "force_disarm", "setpoint"}
    emulator = client.emulator
    assert not emulator.armed                                  # force-disarmed in the air
    assert emulator.mode_commands_received == sent["set_mode"]
    assert emulator.setpoints_received == sent["setpoint"]
    assert emulator.frames_rejected == {}


def test_a_vehicle_that_requires_signing_refuses_and_counts_them():
    client = airborne(Flavour.PX4)
    emulator = client.emulator
    emulator.parameters.set("MAV_SIGN_CFG", 2)
    emulator.setup_signing(bytes(range(32)), 1, client.t_s)
    mode = emulator.mode
    sent = _attack(client, 30)
    assert emulator.armed and emulator.mode is mode is not Mode.LAND
    assert emulator.mode_commands_received == emulator.setpoints_received == 0
    assert emulator.frames_rejected == {"unsigned": sum(sent.values())}


def test_the_zenoh_listener_address_is_read_from_its_endpoint():
    assert zenoh_tcp_address("tcp/127.0.0.1:7447") == ("127.0.0.1", 7447)


class _Hub:
    """What the sender needs of the simulator's Zenoh session: its settings, is_open and put."""

    settings = ZenohSettings(key_prefix="pacnav")
    is_open = True

    def __init__(self) -> None:
        self.puts: list[tuple[str, bytes]] = []

    def put(self, key: str, payload: bytes) -> None:
        self.puts.append((key, payload))


class _Inbox(asyncio.DatagramProtocol):
    def __init__(self) -> None:
        self.datagrams: list[bytes] = []

    def datagram_received(self, data, addr) -> None:
        self.datagrams.append(data)


@pytest.mark.timeout(30)
def test_the_sender_reaches_every_port_of_its_drones_and_counts_what_it_sent():
    async def main():
        loop = asyncio.get_running_loop()
        inboxes, addresses = [], []
        for _ in range(2):   # drone uav2's service and autopilot
            transport, inbox = await loop.create_datagram_endpoint(_Inbox, local_addr=("127.0.0.1", 0))
            inboxes.append((transport, inbox))
            addresses.append(transport.get_extra_info("sockname")[:2])
        received = []

        async def on_connection(reader, writer):
            received.append(await reader.read())
            writer.close()

        server = await asyncio.start_server(on_connection, "127.0.0.1", 0)
        fault = parse_plan({"fault": [{"kind": "junk", "uav": "uav2", "at_s": 0.0, "rate_hz": 200}]},
                           ["uav1", "uav2"]).faults[0]
        unused = ("127.0.0.1", 9)
        ports = Ports([unused, addresses[0]], [unused, addresses[1]], server.sockets[0].getsockname()[:2])
        hub = _Hub()
        sender = JunkSender(fault, ["uav1", "uav2"], ports, hub, Flavour.PX4, seed=3)
        task = asyncio.create_task(sender.run())
        while len(received) < 5 or any(len(inbox.datagrams) < 5 for _, inbox in inboxes):
            await asyncio.sleep(0.01)
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task
        report = sender.report()
        counts = report["sent"]["uav2"]
        while (len(inboxes[0][1].datagrams) < counts["service_udp"]
               or len(inboxes[1][1].datagrams) < counts["autopilot_udp"]):
            await asyncio.sleep(0.01)   # the last datagrams sent are still on their way
        server.close()
        for transport, _ in inboxes:
            transport.close()
        assert list(report["sent"]) == ["uav2"]   # only the targeted drone
        assert counts["service_udp"] == len(inboxes[0][1].datagrams)
        assert counts["autopilot_udp"] == len(inboxes[1][1].datagrams)
        assert counts["zenoh_detections"] == counts["zenoh_scan"] == counts["service_udp"]
        assert {key for key, _ in hub.puts} == {"pacnav/uav2/detections", "pacnav/uav2/scan"}
        assert all(isinstance((payloads.decode_scan if key.endswith("scan") else payloads.decode_detections)(data),
                              payloads.Reject) for key, data in hub.puts)
        assert report["zenoh_tcp"]["connections"] >= len(received) >= 5
        assert sum(map(len, received)) <= report["zenoh_tcp"]["bytes"]

    asyncio.run(main())
