"""The sans-I/O MAVLink session (drivers/mavlink_session.py) and the flavour tables, without sockets:
link supervision on passed-in time, foreign and malformed packets, mode ownership, the offboard rules."""

import math
import random

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from drivers.autopilot import AutopilotCommandError, Flavour, Mode
from drivers.mavlink_session import (
    AttitudeNed, AutopilotSession, CommandLong, ExtendedSysState, Heartbeat, LinkEvent, LocalPositionNed,
    reconnect_delay_s,
)
from pacnav_onboard.config.endpoints import Endpoint, parse_connection
from drivers.mavlink_tables import (
    ARDUPILOT, FLAVOURS, PX4, TYPE_MASK_VELOCITY_YAW, LandedState, MavAutopilot, MavCmd, MavComponent, MavFrame,
    MavResult, MavSeverity, MavState, MavType, ModeFlag, MsgId, ParamType, ProtocolCapability, px4_custom_mode,
)
from pacnav_onboard.core.messages import VelocityCommand
from pacnav_onboard.config.settings import AutopilotSettings

# -- tables against pymavlink's generated dialect ---------------------------------------------------


@pytest.mark.parametrize("enum_type, prefix", [
    (MavAutopilot, "MAV_AUTOPILOT_"), (MavType, "MAV_TYPE_"), (MavState, "MAV_STATE_"), (MavCmd, "MAV_CMD_"),
    (MavResult, "MAV_RESULT_"), (MavFrame, "MAV_FRAME_"), (LandedState, "MAV_LANDED_STATE_"),
    (ParamType, "MAV_PARAM_TYPE_"), (MavSeverity, "MAV_SEVERITY_"), (ModeFlag, "MAV_MODE_FLAG_"), (MavComponent, "MAV_COMP_ID_"),
    (ProtocolCapability, "MAV_PROTOCOL_CAPABILITY_"), (MsgId, "MAVLINK_MSG_ID_"),
])
def test_numbers_match_the_dialect(enum_type, prefix):
    for member in enum_type:
        assert getattr(mavlink, prefix + member.name) == member.value, member


def test_velocity_yaw_type_mask():
    assert TYPE_MASK_VELOCITY_YAW == 0x09C7 == 2503


def test_px4_modes_agree_with_pymavlink():
    names = {"LOITER": Mode.HOLD, "OFFBOARD": Mode.OFFBOARD, "TAKEOFF": Mode.TAKEOFF, "LAND": Mode.LAND,
             "RTL": Mode.RTL, "MISSION": Mode.MISSION, "POSCTL": Mode.MANUAL, "ALTCTL": Mode.MANUAL,
             "MANUAL": Mode.MANUAL, "STABILIZED": Mode.MANUAL, "ACRO": Mode.MANUAL}
    for name, mode in names.items():
        _, main, sub = mavutil.px4_map[name]
        assert PX4.mode_of(px4_custom_mode(main, sub)) is mode, name
    for mode, custom in PX4.mode_requests.items():
        assert PX4.mode_of(custom) is mode
    assert PX4.mode_of(px4_custom_mode(3, 1)) is Mode.MANUAL          # position mode's orbit sub-mode
    assert PX4.mode_of(px4_custom_mode(4, 15)) is Mode.OTHER          # an AUTO sub-mode we do not know


def test_ardupilot_modes_agree_with_pymavlink():
    expected = {"GUIDED": Mode.OFFBOARD, "LOITER": Mode.HOLD, "BRAKE": Mode.HOLD, "LAND": Mode.LAND,
                "RTL": Mode.RTL, "AUTO": Mode.MISSION, "STABILIZE": Mode.MANUAL, "ALT_HOLD": Mode.MANUAL}
    by_name = {name: number for number, name in mavutil.mode_mapping_acm.items()}
    for name, mode in expected.items():
        assert ARDUPILOT.mode_of(by_name[name]) is mode, name
    for mode, custom in ARDUPILOT.mode_requests.items():
        assert ARDUPILOT.mode_of(custom) is mode
    assert ARDUPILOT.mode_of(99) is Mode.OTHER


def test_set_mode_params_round_trip():
    for table in FLAVOURS.values():
        for custom in table.mode_requests.values():
            assert table.custom_mode_from_params(*table.set_mode_params(custom)) == custom
    assert PX4.set_mode_params(PX4.custom_mode_for(Mode.OFFBOARD)) == (1.0, 6.0, 0.0)
    assert PX4.set_mode_params(PX4.custom_mode_for(Mode.HOLD)) == (1.0, 4.0, 3.0)
    assert ARDUPILOT.set_mode_params(ARDUPILOT.custom_mode_for(Mode.OFFBOARD)) == (1.0, 4.0, 0.0)


# -- connection strings and backoff ------------------------------------------------------------------


def test_parse_connection():
    assert parse_connection("udpin:0.0.0.0:14540") == Endpoint("udpin", "0.0.0.0", 14540)
    assert parse_connection("udp:127.0.0.1:14550") == Endpoint("udpin", "127.0.0.1", 14550)
    assert parse_connection("udpout:192.168.1.2:14550") == Endpoint("udpout", "192.168.1.2", 14550)
    assert parse_connection("serial:/dev/ttyACM0:921600") == Endpoint("serial", device="/dev/ttyACM0", baud=921600)
    for bad in ("14540", "udpin:0.0.0.0", "udpin:host:99999", "serial:/dev/ttyS0", "tcp:1.2.3.4:5760"):
        with pytest.raises(ValueError, match="connection"):
            parse_connection(bad)


def test_mavsdk_urls():
    from drivers.mavsdk_link import mavsdk_url

    assert mavsdk_url(parse_connection("udpin:0.0.0.0:14540")) == "udpin://0.0.0.0:14540"
    assert mavsdk_url(parse_connection("udpout:10.0.0.2:14550")) == "udpout://10.0.0.2:14550"
    assert mavsdk_url(parse_connection("serial:/dev/ttyACM0:921600")) == "serial:///dev/ttyACM0:921600"


def test_reconnect_delay_grows_to_the_cap_with_jitter():
    rng = random.Random(7)
    delays = [reconnect_delay_s(k, 5.0, rng) for k in range(12)]
    for k, delay in enumerate(delays):
        nominal = min(5.0, 0.5 * 2 ** k)
        assert 0.5 * nominal <= delay <= nominal
    assert max(delays) <= 5.0
    assert len({round(d, 6) for d in delays[6:]}) > 1       # jittered, not lock-step
    assert reconnect_delay_s(3, 5.0, random.Random(1)) == reconnect_delay_s(3, 5.0, random.Random(1))


# -- the session -------------------------------------------------------------------------------------

SETTINGS = AutopilotSettings(heartbeat_timeout_s=3.0)


def hb(custom_mode: int, *, armed: bool = False, autopilot: int = MavAutopilot.PX4) -> Heartbeat:
    base = ModeFlag.CUSTOM_MODE_ENABLED | (ModeFlag.SAFETY_ARMED if armed else 0)
    return Heartbeat(MavType.QUADROTOR, autopilot, int(base), custom_mode, MavState.STANDBY)


HOLD = PX4.custom_mode_for(Mode.HOLD)
OFFBOARD = PX4.custom_mode_for(Mode.OFFBOARD)
POSITION = PX4.custom_mode_for(Mode.MANUAL)
TAKEOFF = PX4.custom_mode_for(Mode.TAKEOFF)
ORIGIN = LocalPositionNed((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))


def connected(settings=SETTINGS, t_s: float = 100.0, custom_mode: int = HOLD, armed: bool = False):
    session = AutopilotSession(settings)
    assert session.receive(1, 1, hb(custom_mode, armed=armed), t_s).event is LinkEvent.UP
    session.receive(1, 1, ORIGIN, t_s)
    return session


def stream(session, t0_s: float, t1_s: float, rate_hz: float = 20.0, command=None):
    """Setpoints (and the autopilot's messages) from t0 to t1; returns the last target."""
    command = command or VelocityCommand([1.0, 0.0, 0.0], 0.0)
    target = None
    for t in np.arange(t0_s, t1_s, 1.0 / rate_hz):
        session.receive(session.system_id, session.component_id, ORIGIN, t)
        target = session.setpoint(command, t)
    return target


def test_locks_on_the_first_autopilot_and_counts_foreign_systems():
    session = AutopilotSession(SETTINGS)
    gcs = Heartbeat(MavType.GCS, MavAutopilot.INVALID, 0, 0, MavState.ACTIVE)
    assert not session.receive(255, 190, gcs, 1.0).accepted          # a ground station is nobody's autopilot
    assert session.status(1.0).link_up is False
    assert session.receive(3, 1, hb(HOLD), 1.1).event is LinkEvent.UP
    status = session.status(1.1)
    assert (status.link_up, status.system_id, status.flavour, status.mode) == (True, 3, Flavour.PX4, Mode.HOLD)
    assert status.state is None                                       # no local position yet
    assert not session.receive(4, 1, hb(OFFBOARD), 1.2).accepted      # another vehicle on the link
    assert not session.receive(4, 1, LocalPositionNed((9.0, 9.0, 9.0), (0.0, 0.0, 0.0)), 1.2).accepted
    assert not session.receive(255, 190, gcs, 1.3).accepted
    assert not session.receive(3, 191, None, 1.3).accepted            # our system, another component: ignored
    session.reject()                                                  # a bad CRC
    status = session.status(1.3)
    assert status.packets_rejected == 4
    assert status.mode is Mode.HOLD and status.system_id == 3


def test_configured_system_id_and_flavour():
    session = AutopilotSession(AutopilotSettings(system_id=2, flavour="ardupilot"))
    assert not session.receive(1, 1, hb(HOLD), 1.0).accepted and session.packets_rejected == 1
    assert session.receive(2, 1, hb(4, autopilot=MavAutopilot.ARDUPILOTMEGA), 1.0).event is LinkEvent.UP
    assert session.status(1.0).flavour is Flavour.ARDUPILOT and session.status(1.0).mode is Mode.OFFBOARD


def test_state_is_converted_to_enu():
    session = connected()
    session.receive(1, 1, AttitudeNed(0.0), 100.0)                    # facing north
    session.receive(1, 1, LocalPositionNed((1.0, 2.0, -3.0), (0.5, -0.5, -1.0)), 100.1)
    state = session.status(100.1).state
    np.testing.assert_allclose(state.position_enu_m, [2.0, 1.0, 3.0])
    np.testing.assert_allclose(state.velocity_enu_m_s, [-0.5, 0.5, 1.0])
    assert state.yaw_rad == pytest.approx(math.pi / 2)
    assert state.t_s == 100.1


def test_non_finite_position_is_rejected():
    session = connected()
    assert not session.receive(1, 1, LocalPositionNed((math.nan, 0.0, 0.0), (0.0, 0.0, 0.0)), 100.2).accepted
    assert session.packets_rejected == 1
    np.testing.assert_allclose(session.status(100.2).state.position_enu_m, 0.0)


def test_in_air_from_landed_state():
    session = connected()
    session.receive(1, 1, ExtendedSysState(LandedState.ON_GROUND), 100.0)
    assert not session.status(100.0).in_air
    session.receive(1, 1, ExtendedSysState(LandedState.TAKEOFF), 100.1)
    assert session.status(100.1).in_air


def test_setpoint_message():
    session = connected()
    target = session.setpoint(VelocityCommand([1.0, 2.0, 0.5], 0.0), 100.0)
    assert (target.target_system, target.target_component) == (1, 1)
    assert target.frame == MavFrame.LOCAL_NED and target.type_mask == 0x09C7
    np.testing.assert_allclose(target.velocity_ned_m_s, [2.0, 1.0, -0.5])
    assert target.yaw_ned_rad == pytest.approx(math.pi / 2)           # ENU 0 (east) is NED +90°
    assert session.setpoint(VelocityCommand([math.nan, 0.0, 0.0], 0.0), 100.05) is None
    assert session.setpoint(VelocityCommand([0.0, 0.0, 0.0], math.inf), 100.05) is None


def test_link_loss_withholds_setpoints_until_fresh_state():
    session = connected(t_s=100.0)
    assert session.setpoint(VelocityCommand.stop(0.0), 100.5) is not None
    assert session.poll(102.9) is None                                # 2.9 s of silence: still up
    assert session.poll(103.1) is LinkEvent.LOST                      # > heartbeat_timeout_s
    assert session.poll(103.2) is None                                # reported once
    assert not session.status(103.2).link_up
    assert session.setpoint(VelocityCommand.stop(0.0), 103.2) is None
    assert session.offboard_blocker(103.2) == "autopilot link is down"
    with pytest.raises(AutopilotCommandError):
        session.arm_command()
    assert session.receive(1, 1, hb(HOLD), 110.0).event is LinkEvent.UP
    assert session.setpoint(VelocityCommand.stop(0.0), 110.0) is None  # state is from before the loss
    assert "fresh" in session.offboard_blocker(110.0)
    session.receive(1, 1, ORIGIN, 110.1)
    assert session.setpoint(VelocityCommand.stop(0.0), 110.1) is not None


def test_any_frame_of_the_bound_autopilot_keeps_the_link_up():
    session = connected(t_s=100.0)
    for t in np.arange(100.0, 110.0, 0.05):                           # positions only, no heartbeat for 10 s
        session.receive(1, 1, ORIGIN, t)
        assert session.poll(t) is None
    assert session.link_up
    foreign = connected(t_s=100.0)
    for t in np.arange(100.0, 104.0, 0.05):                            # another vehicle's frames do not count
        foreign.receive(2, 1, ORIGIN, t)
        foreign.receive(1, 191, ORIGIN, t)                             # nor another component of ours
        if foreign.poll(t) is LinkEvent.LOST:
            break
    assert not foreign.link_up and t == pytest.approx(103.05, abs=0.06)
    assert poll_until(session, 110.0, 114.0) == [LinkEvent.LOST]         # then silence: lost after 3 s
    assert session.receive(1, 1, ORIGIN, 114.1).event is None and not session.link_up   # only a heartbeat raises it


def test_30_percent_loss_does_not_flap_the_link():
    """10 minutes of a PX4's traffic (heartbeat 1 Hz, position 30 Hz) through a link that drops 30 % of
    the frames at random (seeded): judged by any frame, the link never drops; judged by the heartbeat
    alone with the same timeout it would have."""
    rng = random.Random(12)
    settings = AutopilotSettings(heartbeat_timeout_s=2.0)
    session, longest_heartbeat_gap_s, last_heartbeat_s, events = connected(settings, t_s=0.0), 0.0, 0.0, []
    for tick in range(1, 600 * 30):
        t = tick / 30.0
        if tick % 30 == 0 and rng.random() >= 0.3:
            session.receive(1, 1, hb(HOLD), t)
            longest_heartbeat_gap_s, last_heartbeat_s = max(longest_heartbeat_gap_s, t - last_heartbeat_s), t
        if rng.random() >= 0.3:
            session.receive(1, 1, ORIGIN, t)
        if tick % 3 == 0 and (event := session.poll(t)) is not None:
            events.append((t, event))
    assert events == [] and session.link_up
    assert longest_heartbeat_gap_s > settings.heartbeat_timeout_s      # heartbeats alone: lost at least once


def poll_until(session, t0_s: float, t1_s: float) -> list:
    return [event for t in np.arange(t0_s, t1_s, 0.1) if (event := session.poll(t)) is not None]


def test_own_stall_is_not_taken_for_link_loss():
    session = connected(t_s=100.0)
    assert poll_until(session, 100.0, 100.95) == []
    assert session.poll(105.0) is None               # the loop was stuck for 4 s: not listening, no verdict
    session.receive(1, 1, hb(HOLD), 105.01)          # the backlog holds a heartbeat
    assert poll_until(session, 105.1, 106.0) == [] and session.link_up
    silent = connected(t_s=100.0)
    poll_until(silent, 100.0, 100.95)
    assert silent.poll(105.0) is None
    assert silent.poll(105.1) is LinkEvent.LOST      # nothing in the backlog: it really is gone


def test_stale_state_withholds_setpoints():
    session = connected(t_s=100.0)
    session.receive(1, 1, hb(HOLD), 101.5)                            # heartbeats, but positions stopped
    assert session.setpoint(VelocityCommand.stop(0.0), 101.5) is None


def test_px4_offboard_needs_the_prestream():
    session = connected(t_s=100.0)
    assert "streamed" in session.offboard_blocker(100.0)
    stream(session, 100.0, 101.0)
    assert "streamed" in session.offboard_blocker(100.95)              # < offboard_prestream_s (1.2 s)
    stream(session, 101.0, 101.3)
    assert session.offboard_blocker(101.29) is None
    assert session.streamed_s(101.29) == pytest.approx(1.25, abs=0.06)
    assert session.streamed_s(102.0) == 0.0                            # a gap > 0.5 s breaks the stream


def test_ardupilot_guided_needs_no_prestream():
    session = AutopilotSession(SETTINGS)
    session.receive(1, 1, hb(0, autopilot=MavAutopilot.ARDUPILOTMEGA), 1.0)
    session.receive(1, 1, ORIGIN, 1.0)
    assert session.offboard_blocker(1.0) is None


def test_foreign_mode_change_stops_commanding():
    session = connected(armed=True)
    stream(session, 100.0, 101.5)
    command = session.mode_command(Mode.OFFBOARD, 101.5)
    assert command == CommandLong(1, 1, MavCmd.DO_SET_MODE, (1.0, 6.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    session.receive(1, 1, hb(HOLD, armed=True), 101.6)                 # not switched yet: within the grace
    assert not session.status(101.6).mode_changed_externally
    session.receive(1, 1, hb(OFFBOARD, armed=True), 102.0)
    stream(session, 101.5, 103.0)
    session.receive(1, 1, hb(POSITION, armed=True), 103.0)             # the pilot takes over
    status = session.status(103.0)
    assert status.mode_changed_externally and status.mode is Mode.MANUAL
    assert session.setpoint(VelocityCommand.stop(0.0), 103.05) is None
    # The service deciding to take the vehicle back clears it, and setpoints flow again.
    session.receive(1, 1, ORIGIN, 103.1)
    assert session.offboard_blocker(103.1) is None      # the stream was only 0.15 s ago: still unbroken
    assert not session.status(103.1).mode_changed_externally
    assert session.setpoint(VelocityCommand.stop(0.0), 103.1) is not None


def test_leaving_offboard_after_our_own_gap_is_reported_not_flagged():
    session = connected(armed=True)
    stream(session, 100.0, 101.5)
    session.mode_command(Mode.OFFBOARD, 101.5)
    session.receive(1, 1, hb(OFFBOARD, armed=True), 101.6)
    assert session.status(101.6).offboard_left_after_gap_s is None
    session.receive(1, 1, hb(HOLD, armed=True), 104.0)                 # COM_OF_LOSS_T expired on the vehicle
    status = session.status(104.0)
    assert not status.mode_changed_externally                          # our setpoints stopped at 101.45
    assert status.offboard_left_after_gap_s == pytest.approx(104.0 - 101.45)
    session.mode_command(Mode.OFFBOARD, 104.1)                         # the service takes it back
    assert session.status(104.1).offboard_left_after_gap_s is None


def test_a_gap_ended_before_the_heartbeat_showing_the_change_still_counts():
    session = connected(armed=True)
    stream(session, 100.0, 101.5)
    session.mode_command(Mode.OFFBOARD, 101.5)
    session.receive(1, 1, hb(OFFBOARD, armed=True), 101.6)
    stream(session, 103.0, 103.2)                                      # 1.5 s without setpoints, then back
    session.receive(1, 1, hb(HOLD, armed=True), 103.2)                 # the heartbeat arrives only now
    status = session.status(103.2)
    assert not status.mode_changed_externally and status.offboard_left_after_gap_s == pytest.approx(1.55)
    later = connected(armed=True)                                      # the same gap, 5 s before the change
    stream(later, 100.0, 101.5)
    later.mode_command(Mode.OFFBOARD, 101.5)
    later.receive(1, 1, hb(OFFBOARD, armed=True), 101.6)
    stream(later, 103.0, 108.0)
    later.receive(1, 1, hb(OFFBOARD, armed=True), 107.9)
    later.receive(1, 1, hb(HOLD, armed=True), 108.0)                   # a ground station's Hold
    assert later.status(108.0).mode_changed_externally


def test_leaving_offboard_while_we_stream_is_someone_elses_change():
    session = connected(armed=True)
    stream(session, 100.0, 101.5)
    session.mode_command(Mode.OFFBOARD, 101.5)
    session.receive(1, 1, hb(OFFBOARD, armed=True), 101.6)
    stream(session, 101.5, 103.0)
    session.receive(1, 1, hb(HOLD, armed=True), 103.0)                 # a ground station's Hold
    status = session.status(103.0)
    assert status.mode_changed_externally and status.offboard_left_after_gap_s == pytest.approx(0.05)


def test_own_mode_sequences_are_not_foreign():
    session = connected(armed=True)
    session.takeoff_command(2.0, 100.0)
    for t, custom in ((100.2, HOLD), (100.5, TAKEOFF), (103.0, HOLD)):  # PX4 loiters after its take-off
        session.receive(1, 1, hb(custom, armed=True), t)
        assert not session.status(t).mode_changed_externally
    session.receive(1, 1, hb(POSITION, armed=True), 104.0)
    assert session.status(104.0).mode_changed_externally


def test_mode_changes_on_the_ground_are_nobodys_business():
    session = connected(armed=False)
    session.mode_command(Mode.HOLD, 100.0)
    session.receive(1, 1, hb(HOLD), 100.1)
    session.receive(1, 1, hb(POSITION), 101.0)
    assert not session.status(101.0).mode_changed_externally


def test_refused_mode_request_keeps_the_old_expectation():
    session = connected(armed=True)
    session.mode_command(Mode.HOLD, 100.0)
    session.receive(1, 1, hb(HOLD, armed=True), 100.1)
    session.mode_command(Mode.OFFBOARD, 101.0)
    session.command_failed()
    session.receive(1, 1, hb(HOLD, armed=True), 101.1)
    assert not session.status(101.1).mode_changed_externally


def test_an_unconfirmed_mode_request_that_shows_up_late_is_still_ours():
    """The link gave up on DO_SET_MODE (no acknowledgement after every try, or accepted but the mode
    not in a heartbeat within the wait: both seen with 30 drones on 2 cores) after the request's grace
    had passed; the autopilot had switched all the same."""
    session = connected(armed=True)
    session.mode_command(Mode.HOLD, 100.0)
    session.receive(1, 1, hb(HOLD, armed=True), 100.1)
    session.mode_command(Mode.OFFBOARD, 101.0)
    session.receive(1, 1, hb(HOLD, armed=True), 104.5)           # the request's own grace has lapsed
    session.command_unconfirmed(104.6)
    session.receive(1, 1, hb(OFFBOARD, armed=True), 106.9)
    assert not session.status(106.9).mode_changed_externally
    refused = connected(armed=True)                              # a refusal is not
    refused.mode_command(Mode.HOLD, 100.0)
    refused.receive(1, 1, hb(HOLD, armed=True), 100.1)
    refused.mode_command(Mode.OFFBOARD, 101.0)
    refused.command_failed()
    refused.receive(1, 1, hb(OFFBOARD, armed=True), 102.0)
    assert refused.status(102.0).mode_changed_externally
    late = connected(armed=True)                                 # nor a switch long after the grace
    late.mode_command(Mode.HOLD, 100.0)
    late.receive(1, 1, hb(HOLD, armed=True), 100.1)
    late.mode_command(Mode.OFFBOARD, 101.0)
    late.receive(1, 1, hb(HOLD, armed=True), 104.5)
    late.command_unconfirmed(104.6)
    late.receive(1, 1, hb(HOLD, armed=True), 107.7)
    late.receive(1, 1, hb(OFFBOARD, armed=True), 108.0)
    assert late.status(108.0).mode_changed_externally


def test_takeoff_commands_per_flavour():
    px4 = connected()
    param = px4.takeoff_altitude_param(2.5)
    assert (param.name, param.value, param.param_type) == ("MIS_TAKEOFF_ALT", 2.5, ParamType.REAL32)
    command = px4.takeoff_command(2.5, 100.0)
    assert command.command == MavCmd.NAV_TAKEOFF and math.isnan(command.params[6])   # NaN: use the parameter
    ardupilot = AutopilotSession(SETTINGS)
    ardupilot.receive(1, 1, hb(4, autopilot=MavAutopilot.ARDUPILOTMEGA), 1.0)
    assert ardupilot.takeoff_altitude_param(2.5) is None
    assert ardupilot.takeoff_command(2.5, 1.0).params[6] == 2.5                     # height above home
    assert ardupilot.mode_command(Mode.HOLD, 1.0).params[:2] == (1.0, 17.0)          # brake


def test_message_interval_command():
    command = connected().message_interval_command(MsgId.LOCAL_POSITION_NED, 20.0)
    assert command.command == MavCmd.SET_MESSAGE_INTERVAL
    assert command.params[:2] == (32.0, 50000.0)
