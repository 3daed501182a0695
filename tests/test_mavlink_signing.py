"""MAVLink 2 signing: the key file's checks, the timestamp kept across restarts, the emulated autopilot
signing and checking as PX4 does, and the pymavlink link signing its frames and refusing the
autopilot's unsigned ones by its policy."""

from __future__ import annotations

import asyncio
import os
import random
import socket
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from drivers.autopilot import Flavour
from drivers.mavlink_signing import (
    KEY_BYTES, SIGNING_EPOCH_S, TICKS_PER_S, SigningError, TimestampStore, load_key, wall_ticks, write_key,
)
from drivers.mavlink_tables import ARM_MAGIC_FORCE, MavCmd, MsgId
from drivers.mavsdk_link import MavsdkLink
from drivers.pymavlink_link import PymavlinkLink
from pacnav_onboard.config.settings import AutopilotSettings
from pacnav_onboard.core.messages import VelocityCommand

from tests.mavlink_support import emulator_thread, free_udp_port, wait_until

pytestmark = pytest.mark.timeout(60)

KEY = bytes(range(1, KEY_BYTES + 1))


def test_key_file_must_be_32_bytes_readable_by_its_owner_only(tmp_path):
    good = tmp_path / "uav1.key"
    write_key(good, KEY)
    assert os.stat(good).st_mode & 0o777 == 0o600 and load_key(good) == KEY
    os.chmod(good, 0o644)
    with pytest.raises(SigningError, match="chmod 600") as refused:
        load_key(good)
    assert KEY.hex() not in str(refused.value) and repr(KEY) not in str(refused.value)   # never the key
    short = tmp_path / "short.key"
    write_key(good, KEY)
    fd = os.open(short, os.O_WRONLY | os.O_CREAT, 0o600)
    os.write(fd, KEY[:16])
    os.close(fd)
    with pytest.raises(SigningError, match="16 bytes, expected 32"):
        load_key(short)
    with pytest.raises(SigningError, match="No such file"):
        load_key(tmp_path / "missing.key")
    with pytest.raises(SigningError, match="not a regular file"):
        load_key(tmp_path)


def test_the_timestamp_survives_a_restart_even_when_the_clock_does_not(tmp_path):
    store = TimestampStore(tmp_path / "uav1.key.timestamp")
    now_s = SIGNING_EPOCH_S + 10 * 365 * 86400
    assert store.initial(now_s) == wall_ticks(now_s)                 # nothing stored: the wall clock
    sent = wall_ticks(now_s) + 5_000                                 # the last timestamp the link used
    store.save(sent)
    assert os.stat(store.path).st_mode & 0o777 == 0o600
    booted_without_rtc_s = SIGNING_EPOCH_S + 60                      # a companion that lost its clock
    assert store.initial(booted_without_rtc_s) > sent + TICKS_PER_S  # above anything sent before a crash
    later_s = now_s + 3600
    assert store.initial(later_s) == wall_ticks(later_s)             # a correct clock ahead of it wins


def _signer(key: bytes | None, system_id: int, component_id: int, timestamp: int | None = None):
    mav = mavlink.MAVLink(None, system_id, component_id)
    if key is not None:
        mav.signing.secret_key, mav.signing.sign_outgoing = key, True
        mav.signing.timestamp, mav.signing.link_id = timestamp or wall_ticks(time.time()), 7
    return mav


def test_a_signing_vehicle_ignores_unsigned_and_wrongly_signed_commands_and_counts_them(tmp_path):
    key_file = tmp_path / "uav1.key"
    write_key(key_file, KEY)
    port = free_udp_port()
    settings = AutopilotSettings(connection=f"udpin:127.0.0.1:{port}", signing_key_file=str(key_file))

    async def main(thread):
        emulator = thread.emulators[0]
        thread.call(lambda: emulator.parameters.set("MAV_SIGN_CFG", 2))
        ground_station = _signer(None, 255, 190)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as gcs:
            vehicle = ("127.0.0.1", thread.local_port())
            gcs.sendto(mavlink.MAVLink_setup_signing_message(1, 1, KEY, wall_ticks(time.time())).pack(ground_station),
                       vehicle)                                    # provisioning: accepted before signing is on
            await wait_until(lambda: thread.call(lambda: emulator.signing_key) == KEY, 5.0, "the key")
            async with PymavlinkLink(settings, rng=random.Random(1)) as link:
                await wait_until(lambda: link.status().link_up and link.status().state is not None, 10.0, "link")
                await link.arm()                                    # signed: accepted
                assert thread.snapshot().armed

                foreign, forger = _signer(None, 77, 190), _signer(bytes(KEY_BYTES - 1) + b"x", 77, 190)
                attacks = [
                    mavlink.MAVLink_set_mode_message(1, 1, 6 << 16 | 0),                       # SET_MODE
                    mavlink.MAVLink_command_long_message(1, 1, MavCmd.DO_SET_MODE, 0, 1, 4, 6, 0, 0, 0, 0),  # land
                    mavlink.MAVLink_command_long_message(1, 1, MavCmd.COMPONENT_ARM_DISARM, 0, 0, ARM_MAGIC_FORCE,
                                                         0, 0, 0, 0, 0),                       # force disarm
                    mavlink.MAVLink_set_position_target_local_ned_message(0, 1, 1, 1, 0x09C7, 0, 0, 0, 5, 0, 0,
                                                                          0, 0, 0, 0, 0),      # a setpoint
                    mavlink.MAVLink_setup_signing_message(1, 1, bytes(KEY_BYTES), 0),          # switch signing off
                ]
                before = thread.snapshot()
                for message in attacks:
                    gcs.sendto(message.pack(foreign), vehicle)
                    gcs.sendto(message.pack(forger), vehicle)
                await asyncio.sleep(0.5)
                after = thread.snapshot()
                assert after.armed and after.mode is before.mode and after.custom_mode == before.custom_mode
                assert after.setpoints_received == before.setpoints_received
                assert after.mode_commands_received == before.mode_commands_received
                assert thread.call(lambda: emulator.signing_key) == KEY
                assert after.frames_rejected == {"unsigned": len(attacks), "bad signature": len(attacks)}
                assert link.signature_rejects == 0 and link.status().packets_rejected == 0
                link.send_velocity(VelocityCommand.stop(0.0))      # the link's own setpoints still arrive
                await wait_until(lambda: thread.snapshot().setpoints_received > after.setpoints_received, 2.0,
                                 "a signed setpoint")

    with emulator_thread(Flavour.PX4, port) as thread:
        asyncio.run(main(thread))


@pytest.mark.parametrize("policy, link_comes_up", [("reject", False), ("accept", True)])
def test_the_link_refuses_an_unsigned_autopilot_unless_told_to_accept(tmp_path, policy, link_comes_up):
    key_file = tmp_path / "uav1.key"
    write_key(key_file, KEY)
    port = free_udp_port()
    settings = AutopilotSettings(connection=f"udpin:127.0.0.1:{port}", signing_key_file=str(key_file),
                                 signing_unsigned=policy)

    async def main():
        async with PymavlinkLink(settings, rng=random.Random(1)) as link:
            await asyncio.sleep(2.0)                                 # two heartbeats and ~100 positions
            assert link.status().link_up is link_comes_up
            assert (link.signature_rejects > 50) is not link_comes_up
            assert link.status().packets_rejected == link.signature_rejects

    with emulator_thread(Flavour.PX4, port, intervals_s={MsgId.HEARTBEAT: 1.0}):   # never provisioned
        asyncio.run(main())


def test_the_mavsdk_backend_refuses_a_signing_config(tmp_path):
    with pytest.raises(ValueError, match="cannot sign"):
        MavsdkLink(AutopilotSettings(backend="mavsdk", signing_key_file=str(tmp_path / "k")))


def test_check_config_and_the_service_refuse_an_unusable_key_in_one_line(tmp_path, capsys):
    from pacnav_onboard.service.cli import main

    key_file, config_file = tmp_path / "uav1.key", tmp_path / "uav1.toml"
    write_key(key_file, KEY)
    config_file.write_text(f'[autopilot]\nsigning_key_file = "{key_file}"\n')
    assert main(["check-config", str(config_file)]) == 0
    capsys.readouterr()
    os.chmod(key_file, 0o640)
    for argv in (["check-config", str(config_file)], ["--config", str(config_file)]):
        assert main(argv) == 2                                      # before any work: no warm-up, no link
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "mode 0640" in err and "chmod 600" in err and KEY.hex() not in err
    os.chmod(key_file, 0o600)
    config_file.write_text(f'[autopilot]\nbackend = "mavsdk"\nsigning_key_file = "{key_file}"\n')
    assert main(["check-config", str(config_file)]) == 2 and "cannot sign" in capsys.readouterr().err
