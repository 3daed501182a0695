"""MAVLink messages into the emulated vehicle: commands with their acknowledgements, mode requests,
setpoints (SET_POSITION_TARGET_LOCAL_NED and its type mask), the parameter and (empty) mission
protocols, TIMESYNC and PING. `handle(vehicle, msg, now_s)` returns the messages to send back; what
the autopilot decides goes through `rules`."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable, Mapping

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from drivers.autopilot import Flavour, Mode
from drivers.frames import ned_to_enu, yaw_enu_to_ned, yaw_ned_to_enu
from drivers.mavlink_tables import MavCmd, MavComponent, MavFrame, MavResult, MissionResult, MsgId, TypeMask

from . import rules, telemetry

if TYPE_CHECKING:
    from .vehicle import VehicleEmulator

# PX4 mavlink_receiver.cpp handles LOCAL_NED and BODY_NED only; ArduCopter GCS_Mavlink.cpp also the
# two offset frames.
_FRAMES = {
    Flavour.PX4: frozenset({MavFrame.LOCAL_NED, MavFrame.BODY_NED}),
    Flavour.ARDUPILOT: frozenset(MavFrame),
}


@dataclass(frozen=True)
class Setpoint:
    """A decoded SET_POSITION_TARGET_LOCAL_NED in local ENU; NaN marks an ignored axis, None an ignored
    yaw or yaw rate."""

    t_s: float
    position_enu_m: np.ndarray
    velocity_enu_m_s: np.ndarray
    yaw_rad: float | None
    yaw_rate_rad_s: float | None


def handle(v: VehicleEmulator, msg, now_s: float) -> list:
    handler = _HANDLERS.get(msg.get_type())
    return handler(v, msg, now_s) if handler else []


def _for_me(v: VehicleEmulator, msg, with_component: bool = True) -> bool:
    if msg.target_system not in (0, v.system_id):
        return False
    return not with_component or msg.target_component in (MavComponent.ALL, v.component_id)


def _ack(msg, command: int, result: MavResult):
    return mavlink.MAVLink_command_ack_message(command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())


# -- commands ----------------------------------------------------------------------------------------


def _on_command_long(v: VehicleEmulator, msg, now_s: float) -> list:
    if not _for_me(v, msg):
        return []
    params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
    return _command(v, msg, msg.command, params, now_s)


def _on_command_int(v: VehicleEmulator, msg, now_s: float) -> list:
    if not _for_me(v, msg):
        return []
    if msg.command == MavCmd.NAV_TAKEOFF and (refused := _takeoff_frame_refused(v, msg)) is not None:
        return [_ack(msg, msg.command, refused)]
    params = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
    return _command(v, msg, msg.command, params, now_s)


def _command(v: VehicleEmulator, msg, command: int, p: tuple[float, ...], now_s: float) -> list:
    handler = _COMMANDS.get(command)
    if handler is None:
        return [_ack(msg, command, MavResult.UNSUPPORTED)]
    result, extra = handler(v, p, now_s)
    return [*extra] if result is None else [*extra, _ack(msg, command, result)]   # None: not acknowledged


def _cmd_arm(v: VehicleEmulator, p, now_s):
    return v.apply(rules.arm_disarm(v.rules, p, now_s, v.parameters), now_s), []


def _cmd_takeoff(v: VehicleEmulator, p, now_s):
    up_m = float(v.state.local_position_enu_m()[2])
    return v.apply(rules.takeoff(v.rules, p, v.home[2], v.parameters, up_m), now_s), []


def _takeoff_frame_refused(v: VehicleEmulator, msg) -> MavResult | None:
    """ArduCopter GCS_Mavlink.cpp `handle_MAV_CMD_NAV_TAKEOFF`: a COMMAND_INT take-off whose frame is
    not GLOBAL_RELATIVE_ALT is DENIED (a COMMAND_LONG one is taken as that frame)."""
    if v.flavour is Flavour.ARDUPILOT and msg.frame != mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT:
        return MavResult.DENIED
    return None


def _cmd_land(v: VehicleEmulator, p, now_s):
    return v.apply(rules.set_mode(v.rules, Mode.LAND, "NAV_LAND"), now_s), []


def _cmd_rtl(v: VehicleEmulator, p, now_s):
    return v.apply(rules.set_mode(v.rules, Mode.RTL, "NAV_RETURN_TO_LAUNCH"), now_s), []


def _cmd_set_mode(v: VehicleEmulator, p, now_s):
    v.mode_commands_received += 1
    custom_mode = v.table.custom_mode_from_params(p[0], p[1], p[2])
    return v.apply(rules.request_mode(v.rules, int(p[0]), custom_mode, now_s, v.parameters), now_s), []


def _on_set_mode(v: VehicleEmulator, msg, now_s: float) -> list:
    if not _for_me(v, msg, with_component=False):
        return []
    v.mode_commands_received += 1
    result = v.apply(rules.request_mode(v.rules, msg.base_mode, msg.custom_mode, now_s, v.parameters), now_s)
    # PX4 turns SET_MODE into a DO_SET_MODE command (its ack says so); ArduPilot acknowledges the message id
    command = MavCmd.DO_SET_MODE if v.flavour is Flavour.PX4 else mavlink.MAVLINK_MSG_ID_SET_MODE
    return [_ack(msg, command, result)]


def _cmd_set_message_interval(v: VehicleEmulator, p, now_s):
    return v.streams.set_interval(int(p[0]), p[1]), []


def _cmd_get_message_interval(v: VehicleEmulator, p, now_s):
    interval_us = v.streams.interval_us(int(p[0]))
    if interval_us is None:
        return MavResult.UNSUPPORTED, []
    return MavResult.ACCEPTED, [mavlink.MAVLink_message_interval_message(int(p[0]), interval_us)]


def _cmd_request_message(v: VehicleEmulator, p, now_s):
    return telemetry.once(v, int(p[0]), now_s)


def _cmd_request_autopilot_capabilities(v: VehicleEmulator, p, now_s):
    return telemetry.once(v, MsgId.AUTOPILOT_VERSION, now_s)


def _cmd_get_home_position(v: VehicleEmulator, p, now_s):
    return telemetry.once(v, MsgId.HOME_POSITION, now_s)


# -- setpoints ---------------------------------------------------------------------------------------


def _body_to_ned(vector_frd: np.ndarray, yaw_ned_rad: float) -> np.ndarray:
    """Forward/right/down → north/east/down by the heading; an ignored (NaN) axis stays ignored."""
    c, s = math.cos(yaw_ned_rad), math.sin(yaw_ned_rad)
    x, y, z = vector_frd
    return np.array([c * x - s * y, s * x + c * y, z])


def _on_setpoint(v: VehicleEmulator, msg, now_s: float) -> list:
    if not _for_me(v, msg):
        return []
    v.setpoints_received += 1
    if not rules.accepts_setpoints(v.rules):
        return []
    setpoint = decode_setpoint(v, msg, now_s)
    if setpoint is not None:
        v.receive_setpoint(setpoint, now_s)
    elif v.flavour is Flavour.ARDUPILOT:
        v.stop_on_bad_setpoint(now_s)
    return []


def decode_setpoint(v: VehicleEmulator, msg, now_s: float) -> Setpoint | None:
    """The setpoint in local ENU, or None when the frame is not supported or a used field is not finite."""
    if msg.coordinate_frame not in _FRAMES[v.flavour]:
        return None
    mask = TypeMask(msg.type_mask)
    fields = [(TypeMask.X, msg.x), (TypeMask.Y, msg.y), (TypeMask.Z, msg.z),
              (TypeMask.VX, msg.vx), (TypeMask.VY, msg.vy), (TypeMask.VZ, msg.vz),
              (TypeMask.YAW, msg.yaw), (TypeMask.YAW_RATE, msg.yaw_rate)]
    used = [math.nan if bit & mask else value for bit, value in fields]
    if any(not bit & mask and not math.isfinite(value) for bit, value in fields):
        return None
    position_ned, velocity_ned = np.array(used[0:3]), np.array(used[3:6])
    frame = msg.coordinate_frame
    if frame in (MavFrame.BODY_NED, MavFrame.BODY_OFFSET_NED):   # rotated by yaw only, as PX4 does
        yaw_ned = yaw_enu_to_ned(v.state.yaw_rad)
        position_ned, velocity_ned = _body_to_ned(position_ned, yaw_ned), _body_to_ned(velocity_ned, yaw_ned)
    position_enu = ned_to_enu(position_ned)
    if frame != MavFrame.LOCAL_NED:   # the offset and body frames give positions relative to the vehicle
        position_enu = position_enu + v.state.local_position_enu_m()
    yaw = None if TypeMask.YAW & mask else yaw_ned_to_enu(msg.yaw)
    yaw_rate = None if TypeMask.YAW_RATE & mask else -msg.yaw_rate   # NED (CW+) → ENU (CCW+)
    return Setpoint(now_s, position_enu, ned_to_enu(velocity_ned), yaw, yaw_rate)


# -- parameters, mission, time -----------------------------------------------------------------------


def _on_param_request_list(v: VehicleEmulator, msg, now_s: float) -> list:
    return v.parameters.on_request_list() if _for_me(v, msg) else []


def _on_param_request_read(v: VehicleEmulator, msg, now_s: float) -> list:
    return v.parameters.on_request_read(msg.param_id, msg.param_index) if _for_me(v, msg) else []


def _on_param_set(v: VehicleEmulator, msg, now_s: float) -> list:
    if not _for_me(v, msg):
        return []
    value = v.parameters.on_set(msg.param_id, msg.param_value)
    if value is None:
        return []
    v.events.append((now_s, f"param {msg.param_id} = {value:g}"))
    return [v.parameters.value_message(msg.param_id)]


def _on_mission_request_list(v: VehicleEmulator, msg, now_s: float) -> list:
    if not _for_me(v, msg):
        return []
    return [mavlink.MAVLink_mission_count_message(msg.get_srcSystem(), msg.get_srcComponent(), 0, msg.mission_type)]


def _mission_ack(msg, result: MissionResult):
    return mavlink.MAVLink_mission_ack_message(msg.get_srcSystem(), msg.get_srcComponent(), result, msg.mission_type)


def _on_mission_count(v: VehicleEmulator, msg, now_s: float) -> list:
    if not _for_me(v, msg):
        return []
    return [_mission_ack(msg, MissionResult.ACCEPTED if msg.count == 0 else MissionResult.NO_SPACE)]


def _on_mission_clear_all(v: VehicleEmulator, msg, now_s: float) -> list:
    return [_mission_ack(msg, MissionResult.ACCEPTED)] if _for_me(v, msg) else []


def _on_setup_signing(v: VehicleEmulator, msg, now_s: float) -> list:
    """PX4 mavlink_sign_control.cpp `check_for_signing`: the key and initial timestamp are stored and
    used from the next frame on; no answer. Once signing is required, an unsigned SETUP_SIGNING never
    gets here (the parser drops it), so only the key holder can change the key."""
    if not _for_me(v, msg):
        return []
    v.setup_signing(bytes(msg.secret_key), msg.initial_timestamp, now_s)
    return []


def _on_timesync(v: VehicleEmulator, msg, now_s: float) -> list:
    if msg.tc1 != 0:
        return []       # an answer to someone else's request
    return [mavlink.MAVLink_timesync_message(int(now_s * 1e9), msg.ts1)]


def _on_ping(v: VehicleEmulator, msg, now_s: float) -> list:
    if msg.target_system != 0:
        return []       # a response, not a request
    return [mavlink.MAVLink_ping_message(msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent())]


_HANDLERS: Mapping[str, Callable] = {
    "COMMAND_LONG": _on_command_long,
    "COMMAND_INT": _on_command_int,
    "SET_MODE": _on_set_mode,
    "SET_POSITION_TARGET_LOCAL_NED": _on_setpoint,
    "PARAM_REQUEST_LIST": _on_param_request_list,
    "PARAM_REQUEST_READ": _on_param_request_read,
    "PARAM_SET": _on_param_set,
    "MISSION_REQUEST_LIST": _on_mission_request_list,
    "MISSION_COUNT": _on_mission_count,
    "MISSION_CLEAR_ALL": _on_mission_clear_all,
    "SETUP_SIGNING": _on_setup_signing,
    "TIMESYNC": _on_timesync,
    "PING": _on_ping,
}
_COMMANDS: Mapping[int, Callable] = {
    MavCmd.COMPONENT_ARM_DISARM: _cmd_arm,
    MavCmd.NAV_TAKEOFF: _cmd_takeoff,
    MavCmd.NAV_LAND: _cmd_land,
    MavCmd.NAV_RETURN_TO_LAUNCH: _cmd_rtl,
    MavCmd.DO_SET_MODE: _cmd_set_mode,
    MavCmd.SET_MESSAGE_INTERVAL: _cmd_set_message_interval,
    MavCmd.GET_MESSAGE_INTERVAL: _cmd_get_message_interval,
    MavCmd.REQUEST_MESSAGE: _cmd_request_message,
    MavCmd.REQUEST_AUTOPILOT_CAPABILITIES: _cmd_request_autopilot_capabilities,
    MavCmd.GET_HOME_POSITION: _cmd_get_home_position,
}
