"""The MAVLink vehicle emulator (sim_bridge/emulator/): the pure core on simulated time, then
its UDP endpoint on loopback."""

import math
import signal
import socket
import struct
import subprocess
import sys
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from drivers.autopilot import Flavour, Mode
from drivers.mavlink_tables import (
    ARDUPILOT, LandedState, MavAutopilot, MavCmd, MavResult, MsgId, ParamType, ProtocolCapability, TypeMask,
)
from sim_bridge.emulator.udp import EndpointConfig, sitl_endpoint
from sim_bridge.emulator.vehicle import VehicleEmulator
from sim_bridge.vehicles import initial_state

from tests.mavlink_support import EmulatorThread, free_udp_port

pytestmark = pytest.mark.timeout(30)

VELOCITY_YAW = 0x09C7
POSITION_ONLY = int(TypeMask.VELOCITY | TypeMask.ACCELERATION | TypeMask.YAW | TypeMask.YAW_RATE)
VELOCITY_YAW_RATE = 0x05C7
VELOCITY_ONLY = 0x0DC7


class Client:
    """A ground station or companion on simulated time: builds messages with a real header (packed
    and parsed again, as they would arrive) and steps the emulator."""

    def __init__(self, emulator: VehicleEmulator, system_id: int = 255, component_id: int = 190) -> None:
        self.emulator = emulator
        self.t_s = 0.0
        self._mav = mavlink.MAVLink(None, system_id, component_id)
        self._parser = mavlink.MAVLink(None)

    def wire(self, msg):
        buf = msg.pack(self._mav)
        self._mav.seq = (self._mav.seq + 1) % 256
        return self._parser.parse_buffer(buf)[0]

    def send(self, msg) -> list:
        return self.emulator.handle(self.wire(msg), self.t_s)

    def command(self, command: int, *params: float, target_system: int = 1) -> list:
        p = (list(params) + [0.0] * 7)[:7]
        return self.send(mavlink.MAVLink_command_long_message(target_system, 1, command, 0, *p))

    def ack(self, command: int, *params: float) -> int:
        acks = [m for m in self.command(command, *params) if m.get_type() == "COMMAND_ACK"]
        assert len(acks) == 1 and acks[0].command == command
        return acks[0].result

    def set_mode(self, mode: Mode) -> int:
        table = self.emulator.table
        return self.ack(MavCmd.DO_SET_MODE, *table.set_mode_params(table.custom_mode_for(mode)))

    def setpoint(self, velocity_ned=(0.0, 0.0, 0.0), *, yaw=0.0, yaw_rate=0.0, position_ned=(0.0, 0.0, 0.0),
                 mask=VELOCITY_YAW, frame=1):
        return self.send(mavlink.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, frame, mask, *position_ned, *velocity_ned, 0.0, 0.0, 0.0, yaw, yaw_rate))

    def run(self, duration_s: float, dt_s: float = 0.02, each_tick=None) -> list:
        out = []
        for _ in range(int(round(duration_s / dt_s))):
            self.t_s += dt_s
            if each_tick is not None:
                each_tick()
            out += self.emulator.tick(self.t_s, dt_s)
        return out


def vehicle(flavour: Flavour, **parameters) -> Client:
    return Client(VehicleEmulator(1, flavour, now_s=0.0, parameters=parameters))


def airborne(flavour: Flavour, height_m: float = 2.0) -> Client:
    client = vehicle(flavour)
    if flavour is Flavour.ARDUPILOT:
        assert client.set_mode(Mode.OFFBOARD) == MavResult.ACCEPTED
    assert client.ack(MavCmd.COMPONENT_ARM_DISARM, 1.0) == MavResult.ACCEPTED
    altitude = math.nan if flavour is Flavour.PX4 else height_m
    if flavour is Flavour.PX4:
        client.emulator.parameters.set("MIS_TAKEOFF_ALT", height_m)
    assert client.ack(MavCmd.NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, altitude) == MavResult.ACCEPTED
    client.run(4.0)
    return client


def up_m(client: Client) -> float:
    return float(client.emulator.state.local_position_enu_m()[2])


def of_type(messages, kind: str) -> list:
    return [m for m in messages if m.get_type() == kind]


# -- identity and telemetry --------------------------------------------------------------------------


@pytest.mark.parametrize("flavour, autopilot, mode", [
    (Flavour.PX4, MavAutopilot.PX4, Mode.HOLD), (Flavour.ARDUPILOT, MavAutopilot.ARDUPILOTMEGA, Mode.MANUAL)])
def test_heartbeat_and_telemetry_rates(flavour, autopilot, mode):
    client = vehicle(flavour)
    out = client.run(2.0)
    heartbeats = of_type(out, "HEARTBEAT")
    assert len(heartbeats) == 2
    assert heartbeats[0].autopilot == autopilot and heartbeats[0].type == 2
    assert client.emulator.table.mode_of(heartbeats[0].custom_mode) is mode
    assert 45 <= len(of_type(out, "LOCAL_POSITION_NED")) <= 55       # 25 Hz
    assert 45 <= len(of_type(out, "ATTITUDE")) <= 55
    assert len(of_type(out, "EXTENDED_SYS_STATE")) == 4
    assert of_type(out, "EXTENDED_SYS_STATE")[0].landed_state == LandedState.ON_GROUND
    assert of_type(out, "SYS_STATUS") and of_type(out, "GLOBAL_POSITION_INT")


def test_message_interval_requests():
    client = vehicle(Flavour.PX4)
    assert client.ack(MavCmd.SET_MESSAGE_INTERVAL, MsgId.LOCAL_POSITION_NED, 100_000) == MavResult.ACCEPTED
    assert client.ack(MavCmd.SET_MESSAGE_INTERVAL, MsgId.ATTITUDE, -1) == MavResult.ACCEPTED
    out = client.run(1.0)
    assert 9 <= len(of_type(out, "LOCAL_POSITION_NED")) <= 11 and not of_type(out, "ATTITUDE")
    reply = client.command(MavCmd.GET_MESSAGE_INTERVAL, MsgId.LOCAL_POSITION_NED)
    assert of_type(reply, "MESSAGE_INTERVAL")[0].interval_us == 100_000
    assert client.ack(MavCmd.SET_MESSAGE_INTERVAL, MsgId.ATTITUDE, 0) == MavResult.ACCEPTED   # back to default
    assert 20 <= len(of_type(client.run(1.0), "ATTITUDE")) <= 30
    assert client.ack(MavCmd.SET_MESSAGE_INTERVAL, 9999, 100_000) == MavResult.UNSUPPORTED


@pytest.mark.parametrize("flavour, encoding", [
    (Flavour.PX4, ProtocolCapability.PARAM_ENCODE_BYTEWISE), (Flavour.ARDUPILOT, ProtocolCapability.PARAM_ENCODE_C_CAST)])
def test_requested_messages(flavour, encoding):
    client = vehicle(flavour)
    version = of_type(client.command(MavCmd.REQUEST_MESSAGE, MsgId.AUTOPILOT_VERSION), "AUTOPILOT_VERSION")[0]
    assert version.capabilities & ProtocolCapability.MAVLINK2
    assert version.capabilities & ProtocolCapability.SET_POSITION_TARGET_LOCAL_NED
    assert version.capabilities & encoding
    assert of_type(client.command(MavCmd.REQUEST_AUTOPILOT_CAPABILITIES, 1), "AUTOPILOT_VERSION")
    home = of_type(client.command(MavCmd.REQUEST_MESSAGE, MsgId.HOME_POSITION), "HOME_POSITION")[0]
    assert home.latitude == pytest.approx(47.397742e7, abs=2) and home.altitude == 488_000
    assert client.ack(MavCmd.REQUEST_MESSAGE, 12345) == MavResult.UNSUPPORTED


def test_unknown_commands_and_other_targets():
    client = vehicle(Flavour.PX4)
    assert client.ack(31000) == MavResult.UNSUPPORTED
    assert client.command(MavCmd.COMPONENT_ARM_DISARM, 1.0, target_system=2) == []   # not for us: silence
    assert not client.emulator.armed
    reply = client.send(mavlink.MAVLink_command_int_message(1, 1, 0, MavCmd.COMPONENT_ARM_DISARM, 0, 0,
                                                            1.0, 0, 0, 0, 0, 0, 0.0))
    assert of_type(reply, "COMMAND_ACK")[0].result == MavResult.ACCEPTED and client.emulator.armed


# -- parameters, mission, time -------------------------------------------------------------------------


def test_px4_parameters_bytewise():
    client = vehicle(Flavour.PX4)
    values = of_type(client.send(mavlink.MAVLink_param_request_list_message(1, 1)), "PARAM_VALUE")
    names = {v.param_id: v for v in values}
    for name in ("COM_OF_LOSS_T", "COM_OBL_RC_ACT", "MIS_TAKEOFF_ALT", "MAV_SYS_ID"):
        assert name in names
    assert all(v.param_count == len(values) for v in values)
    assert sorted(v.param_index for v in values) == list(range(len(values)))
    rc_act = names["COM_OBL_RC_ACT"]
    assert rc_act.param_type == ParamType.INT32
    assert struct.unpack("<i", struct.pack("<f", rc_act.param_value))[0] == 0     # an int's bytes in the float
    wire_5 = struct.unpack("<f", struct.pack("<i", 5))[0]
    echo = client.send(mavlink.MAVLink_param_set_message(1, 1, b"COM_OBL_RC_ACT", wire_5, ParamType.INT32))
    assert of_type(echo, "PARAM_VALUE")[0].param_value == wire_5 and client.emulator.param("COM_OBL_RC_ACT") == 5
    echo = client.send(mavlink.MAVLink_param_set_message(1, 1, b"MIS_TAKEOFF_ALT", 4.5, ParamType.REAL32))
    assert of_type(echo, "PARAM_VALUE")[0].param_value == 4.5
    read = client.send(mavlink.MAVLink_param_request_read_message(1, 1, b"COM_OF_LOSS_T", -1))
    assert of_type(read, "PARAM_VALUE")[0].param_value == pytest.approx(1.0)
    assert client.send(mavlink.MAVLink_param_request_read_message(1, 1, b"NO_SUCH_PARAM", -1)) == []
    assert client.send(mavlink.MAVLink_param_set_message(1, 1, b"NO_SUCH_PARAM", 1.0, ParamType.REAL32)) == []


def test_ardupilot_parameters_c_cast():
    client = Client(VehicleEmulator(7, Flavour.ARDUPILOT, now_s=0.0))
    read = client.send(mavlink.MAVLink_param_request_read_message(7, 1, b"SYSID_THISMAV", -1))
    assert of_type(read, "PARAM_VALUE")[0].param_value == 7.0                       # C cast: the plain value
    read = client.send(mavlink.MAVLink_param_request_read_message(7, 1, b"GUID_TIMEOUT", -1))
    assert of_type(read, "PARAM_VALUE")[0].param_value == pytest.approx(3.0)
    with pytest.raises(KeyError):
        VehicleEmulator(1, Flavour.ARDUPILOT, now_s=0.0, parameters={"COM_OF_LOSS_T": 1.0})


def test_mission_list_is_empty_and_timesync_answers():
    client = vehicle(Flavour.PX4)
    count = of_type(client.send(mavlink.MAVLink_mission_request_list_message(1, 1, 0)), "MISSION_COUNT")[0]
    assert (count.count, count.target_system, count.target_component) == (0, 255, 190)
    ack = of_type(client.send(mavlink.MAVLink_mission_clear_all_message(1, 1, 0)), "MISSION_ACK")[0]
    assert ack.type == 0
    empty = of_type(client.send(mavlink.MAVLink_mission_count_message(1, 1, 0, 0)), "MISSION_ACK")[0]   # upload of 0
    assert empty.type == mavlink.MAV_MISSION_ACCEPTED
    one = of_type(client.send(mavlink.MAVLink_mission_count_message(1, 1, 1, 0)), "MISSION_ACK")[0]
    assert one.type == mavlink.MAV_MISSION_NO_SPACE
    client.t_s = 12.5
    reply = of_type(client.send(mavlink.MAVLink_timesync_message(0, 777)), "TIMESYNC")[0]
    assert (reply.tc1, reply.ts1) == (12_500_000_000, 777)
    assert client.send(mavlink.MAVLink_timesync_message(5, 777)) == []           # someone's answer, not a request


# -- flight ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("flavour", [Flavour.PX4, Flavour.ARDUPILOT])
def test_arm_takeoff_land_disarm(flavour):
    client = airborne(flavour, 2.0)
    emulator = client.emulator
    assert up_m(client) == pytest.approx(2.0, abs=0.12)
    assert emulator.landed_state() is LandedState.IN_AIR
    assert emulator.mode is (Mode.HOLD if flavour is Flavour.PX4 else Mode.OFFBOARD)
    not_landed = MavResult.TEMPORARILY_REJECTED if flavour is Flavour.PX4 else MavResult.FAILED
    assert client.ack(MavCmd.COMPONENT_ARM_DISARM, 0.0) == not_landed               # not in the air
    assert client.ack(MavCmd.NAV_LAND) == MavResult.ACCEPTED
    client.run(1.0)
    assert emulator.landed_state() is LandedState.LANDING
    client.run(6.0)
    assert up_m(client) == pytest.approx(0.0, abs=1e-9)
    assert not emulator.armed and emulator.landed_state() is LandedState.ON_GROUND
    texts = [text for _, text in emulator.events]
    landed = ["touchdown", "disarmed (landed)"]
    if flavour is Flavour.PX4:                                                  # back to Hold, armable again
        assert texts[-3:] == [*landed, "mode land -> hold (after disarming)"]
    else:
        assert texts[-2:] == landed and emulator.mode is Mode.LAND


def test_px4_takeoff_waits_for_arming_and_ardupilot_takeoff_needs_arming_and_guided():
    px4 = vehicle(Flavour.PX4)
    assert px4.ack(MavCmd.NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, math.nan) == MavResult.ACCEPTED
    px4.run(1.0)
    assert px4.emulator.mode is Mode.TAKEOFF and up_m(px4) == pytest.approx(0.0, abs=1e-9)   # disarmed: waits
    assert px4.ack(MavCmd.COMPONENT_ARM_DISARM, 1.0) == MavResult.ACCEPTED
    px4.run(3.0)
    assert up_m(px4) == pytest.approx(px4.emulator.param("MIS_TAKEOFF_ALT"), abs=0.12) and px4.emulator.mode is Mode.HOLD
    ardupilot = vehicle(Flavour.ARDUPILOT)
    assert ardupilot.ack(MavCmd.NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 2.0) == MavResult.FAILED  # not armed
    assert ardupilot.ack(MavCmd.COMPONENT_ARM_DISARM, 1.0) == MavResult.ACCEPTED       # stabilize is armable
    assert ardupilot.ack(MavCmd.NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 2.0) == MavResult.FAILED  # not in GUIDED
    assert ardupilot.set_mode(Mode.OFFBOARD) == MavResult.ACCEPTED
    assert ardupilot.ack(MavCmd.NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 2.0) == MavResult.ACCEPTED


def test_px4_takeoff_altitude_amsl_in_param7():
    client = vehicle(Flavour.PX4)
    client.ack(MavCmd.COMPONENT_ARM_DISARM, 1.0)
    client.ack(MavCmd.NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, 488.0 + 3.0)   # home is 488 m AMSL
    client.run(4.0)
    assert up_m(client) == pytest.approx(3.0, abs=0.12)


def test_px4_offboard_takes_one_setpoint_younger_than_com_of_loss_t_and_holds_once_they_stop():
    client = airborne(Flavour.PX4)
    emulator = client.emulator
    assert client.set_mode(Mode.OFFBOARD) == MavResult.TEMPORARILY_REJECTED         # no setpoints yet
    client.setpoint((0.0, 1.0, 0.0), yaw=math.pi / 2)
    client.run(1.02)
    assert client.set_mode(Mode.OFFBOARD) == MavResult.TEMPORARILY_REJECTED         # last one COM_OF_LOSS_T old
    client.run(0.6, each_tick=lambda: client.setpoint((0.0, 1.0, 0.0), yaw=math.pi / 2))
    assert client.set_mode(Mode.OFFBOARD) == MavResult.ACCEPTED                     # a recent setpoint is enough
    x0 = emulator.state.local_position_enu_m()[0]
    client.run(3.0, each_tick=lambda: client.setpoint((0.0, 1.0, 0.0), yaw=math.pi / 2))
    assert emulator.state.local_position_enu_m()[0] - x0 == pytest.approx(3.0, abs=0.35)   # east at 1 m/s
    assert emulator.state.yaw_rad == pytest.approx(0.0, abs=0.01)                        # NED 90° = ENU 0
    last_setpoint_s = client.t_s
    client.run(2.0)
    assert emulator.mode is Mode.HOLD
    (failsafe_s, text), = [(t, s) for t, s in emulator.events if "lost" in s]
    assert failsafe_s - last_setpoint_s == pytest.approx(emulator.param("COM_OF_LOSS_T"), abs=0.03)
    held = emulator.state.local_position_enu_m()
    client.run(2.0)
    np.testing.assert_allclose(emulator.state.local_position_enu_m(), held, atol=0.2)   # holds, does not drift


def test_px4_offboard_loss_action_land():
    client = airborne(Flavour.PX4)
    client.send(mavlink.MAVLink_param_set_message(1, 1, b"COM_OBL_RC_ACT", struct.unpack("<f", struct.pack("<i", 4))[0],
                                                  ParamType.INT32))
    client.run(1.2, each_tick=lambda: client.setpoint())
    assert client.set_mode(Mode.OFFBOARD) == MavResult.ACCEPTED
    client.run(1.5)
    assert client.emulator.mode is Mode.LAND


def test_ardupilot_guided_velocity_expires():
    client = airborne(Flavour.ARDUPILOT)
    emulator = client.emulator
    client.setpoint((0.0, 1.0, 0.0), yaw=math.pi / 2)
    client.run(2.5)
    assert emulator.state.velocity_world_m_s[0] == pytest.approx(1.0, abs=0.05)          # still flying east
    client.run(1.0)
    assert any("expired" in text for _, text in emulator.events)
    client.run(2.0)
    assert np.linalg.norm(emulator.state.velocity_world_m_s) < 0.05 and emulator.mode is Mode.OFFBOARD


def test_ardupilot_ignores_velocity_on_the_ground_and_stops_on_bad_targets():
    client = vehicle(Flavour.ARDUPILOT)
    client.set_mode(Mode.OFFBOARD)
    client.ack(MavCmd.COMPONENT_ARM_DISARM, 1.0)
    client.run(1.0, each_tick=lambda: client.setpoint((0.0, 1.0, -1.0)))
    np.testing.assert_allclose(client.emulator.state.local_position_enu_m(), 0.0)       # take off first
    flying = airborne(Flavour.ARDUPILOT)
    flying.run(1.0, each_tick=lambda: flying.setpoint((0.0, 1.0, 0.0)))
    flying.setpoint((0.0, 1.0, 0.0), frame=3)                                           # a global frame: stop
    flying.run(1.5)
    assert np.linalg.norm(flying.emulator.state.velocity_world_m_s) < 0.05


def test_type_mask_position_target():
    client = airborne(Flavour.PX4)
    target_ned = (1.0, -2.0, -2.5)
    client.run(1.2, each_tick=lambda: client.setpoint(position_ned=target_ned, mask=POSITION_ONLY))
    client.set_mode(Mode.OFFBOARD)
    client.run(8.0, each_tick=lambda: client.setpoint(position_ned=target_ned, mask=POSITION_ONLY))
    np.testing.assert_allclose(client.emulator.state.local_position_enu_m(), [-2.0, 1.0, 2.5], atol=0.05)


def test_type_mask_yaw_rate_and_body_frame():
    client = airborne(Flavour.PX4)
    client.run(1.2, each_tick=lambda: client.setpoint(mask=VELOCITY_YAW_RATE, yaw_rate=0.5))
    client.set_mode(Mode.OFFBOARD)
    yaw0 = client.emulator.state.yaw_rad
    client.run(1.0, each_tick=lambda: client.setpoint(mask=VELOCITY_YAW_RATE, yaw_rate=0.5))   # 0.5 rad/s clockwise
    assert math.remainder(client.emulator.state.yaw_rad - yaw0, 2 * math.pi) == pytest.approx(-0.5, abs=0.1)
    heading = client.emulator.state.yaw_rad
    start = client.emulator.state.local_position_enu_m()
    client.run(2.0, each_tick=lambda: client.setpoint((1.0, 0.0, 0.0), mask=VELOCITY_YAW_RATE, frame=8))
    moved = client.emulator.state.local_position_enu_m() - start
    assert math.atan2(moved[1], moved[0]) == pytest.approx(heading, abs=0.1)            # forward, whatever the heading


def test_ardupilot_faces_travel_without_yaw():
    client = airborne(Flavour.ARDUPILOT)
    client.run(3.0, each_tick=lambda: client.setpoint((1.0, 0.0, 0.0), mask=VELOCITY_ONLY))   # north
    assert client.emulator.state.yaw_rad == pytest.approx(math.pi / 2, abs=0.05)


def test_legacy_set_mode_and_pilot_switch():
    client = vehicle(Flavour.ARDUPILOT)
    ack = of_type(client.send(mavlink.MAVLink_set_mode_message(1, 1, ARDUPILOT.custom_mode_for(Mode.HOLD))), "COMMAND_ACK")
    assert ack[0].result == MavResult.ACCEPTED and client.emulator.mode is Mode.HOLD
    assert client.emulator.mode_commands_received == 1
    px4 = vehicle(Flavour.PX4)
    px4.emulator.set_mode(Mode.LAND, 0.0)
    assert px4.emulator.mode is Mode.LAND and px4.emulator.mode_commands_received == 0
    assert px4.ack(MavCmd.DO_SET_MODE, 1.0, 9.0, 0.0) == MavResult.ACCEPTED                   # no such main mode:
    assert px4.emulator.mode is Mode.LAND                                                      # nothing changes
    assert px4.ack(MavCmd.DO_SET_MODE, 1.0, 4.0, 1.0) == MavResult.TEMPORARILY_REJECTED       # auto "ready"
    assert px4.ack(MavCmd.COMPONENT_ARM_DISARM, 1.0) == MavResult.TEMPORARILY_REJECTED       # not armable in LAND
    assert px4.command(MavCmd.COMPONENT_ARM_DISARM, 2.0) == []                                # param1 neither 0 nor 1
    ardupilot = vehicle(Flavour.ARDUPILOT)
    assert ardupilot.ack(MavCmd.DO_SET_MODE, 1.0, 99.0) == MavResult.FAILED                    # no such mode
    assert ardupilot.ack(MavCmd.COMPONENT_ARM_DISARM, 2.0) == MavResult.UNSUPPORTED
    wrong_frame = mavlink.MAVLink_command_int_message(1, 1, mavlink.MAV_FRAME_GLOBAL, MavCmd.NAV_TAKEOFF, 0, 0,
                                                      0, 0, 0, 0, 0, 0, 2.0)
    assert of_type(ardupilot.send(wrong_frame), "COMMAND_ACK")[0].result == MavResult.DENIED


def test_ground_stops_the_vehicle():
    emulator = VehicleEmulator(1, Flavour.PX4, now_s=0.0)
    state = initial_state([5.0, 5.0, 1.0])
    sunk = type(state)(np.array([5.0, 5.0, 0.7]), np.array([0.0, 0.0, -1.0]), 0.0, state.origin_world_m, state.drift_m)
    emulator.set_state(sunk)
    np.testing.assert_allclose(emulator.state.position_world_m, [5.0, 5.0, 1.0])
    np.testing.assert_allclose(emulator.state.velocity_world_m_s, 0.0)


def test_sitl_ports():
    assert sitl_endpoint(0) == EndpointConfig("127.0.0.1", 14580, ("127.0.0.1", 14540))
    assert sitl_endpoint(3).target == ("127.0.0.1", 14543)


# -- UDP -----------------------------------------------------------------------------------------------


def _receive(sock: socket.socket, kind: str, timeout_s: float = 3.0):
    parser = mavlink.MAVLink(None)
    deadline_s = time.monotonic() + timeout_s
    while time.monotonic() < deadline_s:
        sock.settimeout(max(0.01, deadline_s - time.monotonic()))
        try:
            data, _ = sock.recvfrom(4096)
        except socket.timeout:
            break
        for msg in parser.parse_buffer(data) or []:
            if msg.get_type() == kind:
                return msg
    raise AssertionError(f"no {kind} within {timeout_s} s")


def test_udp_endpoint_sends_to_target_and_answers_whoever_asks():
    target_port = free_udp_port()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as target, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as stranger:
        target.bind(("127.0.0.1", target_port))
        stranger.bind(("127.0.0.1", 0))
        emulator = VehicleEmulator(3, Flavour.PX4, now_s=time.monotonic())
        with EmulatorThread([emulator], [EndpointConfig("127.0.0.1", 0, ("127.0.0.1", target_port))]) as thread:
            heartbeat = _receive(target, "HEARTBEAT")
            assert heartbeat.get_srcSystem() == 3 and heartbeat.autopilot == MavAutopilot.PX4
            mav = mavlink.MAVLink(None, 255, 190)
            request = mavlink.MAVLink_param_request_read_message(3, 1, b"MAV_SYS_ID", -1).pack(mav)
            stranger.sendto(b"\xfd\x09garbage", ("127.0.0.1", thread.local_port()))      # a truncated frame
            stranger.sendto(request, ("127.0.0.1", thread.local_port()))
            value = _receive(stranger, "PARAM_VALUE")
            assert value.param_id == "MAV_SYS_ID"
            assert _receive(stranger, "LOCAL_POSITION_NED")                       # now a peer: gets telemetry
            thread.call(lambda: setattr(thread.endpoint(), "silent", True))
            time.sleep(0.2)
            target.settimeout(0.5)
            with pytest.raises(AssertionError):
                _receive(target, "HEARTBEAT", timeout_s=1.2)                       # the cable is pulled
            stranger.sendto(request, ("127.0.0.1", thread.local_port()))
            time.sleep(0.2)
            assert thread.call(lambda: thread.endpoint().received_while_silent["PARAM_REQUEST_READ"]) == 1


def _consecutive_udp_sockets(count: int) -> list[socket.socket]:
    """`count` bound sockets on consecutive loopback ports (the SITL port convention)."""
    for _ in range(50):
        base = free_udp_port()
        sockets = []
        try:
            for k in range(count):
                sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                sockets.append(sock)
                sock.bind(("127.0.0.1", base + k))
            return sockets
        except OSError:
            for sock in sockets:
                sock.close()
    raise RuntimeError("no consecutive free UDP ports")


def test_sitl_runs_one_vehicle_per_drone_until_interrupted(tmp_path):
    receivers = _consecutive_udp_sockets(4)            # config/scenarios/small.toml has 4 drones
    target_base = receivers[0].getsockname()[1]
    vehicle_ports = _consecutive_udp_sockets(4)        # free now; the SITL binds them a moment later
    bind_base = vehicle_ports[0].getsockname()[1]
    for sock in vehicle_ports:
        sock.close()
    code = ("from sim_bridge.sitl import run_sitl; import sys; "
            f"sys.exit(run_sitl('config/scenarios/small.toml', False, {str(tmp_path)!r}, "
            f"target_port_base={target_base}, bind_port_base={bind_base}))")
    process = subprocess.Popen([sys.executable, "-c", code])
    try:
        for k, receiver in enumerate(receivers):
            heartbeat = _receive(receiver, "HEARTBEAT", timeout_s=10.0)
            assert heartbeat.get_srcSystem() == k + 1 and heartbeat.autopilot == MavAutopilot.PX4
        endpoints = (tmp_path / "sitl_endpoints.json").read_text()
        assert f'"service_connection": "udpin:127.0.0.1:{target_base + 3}"' in endpoints
        process.send_signal(signal.SIGTERM)
        assert process.wait(10.0) == 0
    finally:
        if process.poll() is None:
            process.kill()
        for receiver in receivers:
            receiver.close()


def test_the_udp_endpoint_reads_every_waiting_datagram_at_each_wake_up():
    """A world tick longer than its period leaves the loop one wake-up per tick: the datagrams that
    queued meanwhile (the services' 20 Hz setpoints) are all read then, not one per tick."""
    import asyncio

    from sim_bridge.emulator.udp import EmulatorServer

    async def scenario():
        emulator = VehicleEmulator(1, Flavour.PX4, now_s=time.monotonic())
        port = free_udp_port()
        async with EmulatorServer([emulator], [EndpointConfig("127.0.0.1", port, None)]):
            client = mavlink.MAVLink(None, 1, 191)
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sender:
                for _ in range(40):   # sent while the loop is busy with this coroutine
                    frame = mavlink.MAVLink_set_position_target_local_ned_message(
                        0, 1, 1, 1, VELOCITY_YAW, 0, 0, 0, 0.5, 0, 0, 0, 0, 0, 0, 0).pack(client)
                    sender.sendto(frame, ("127.0.0.1", port))
                await asyncio.sleep(0)   # one wake-up for the endpoint (this task runs first in it)
                await asyncio.sleep(0)
                return emulator.setpoints_received

    assert asyncio.run(scenario()) == 40
