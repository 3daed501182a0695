"""The emulator's telemetry: the messages a client expects from a vehicle, and the streams that send
them at the rates clients ask for (MAV_CMD_SET_MESSAGE_INTERVAL / GET_MESSAGE_INTERVAL)."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Callable, Mapping

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from drivers.autopilot import Flavour, Mode
from drivers.frames import enu_to_ned, yaw_enu_to_ned
from drivers.mavlink_tables import MavResult, MavState, MavType, ModeFlag, MsgId, ProtocolCapability

from . import rules

if TYPE_CHECKING:
    from .vehicle import VehicleEmulator

DEFAULT_INTERVALS_S: Mapping[int, float] = {
    MsgId.HEARTBEAT: 1.0,
    MsgId.SYS_STATUS: 1.0,
    MsgId.ATTITUDE: 0.04,
    MsgId.LOCAL_POSITION_NED: 0.04,
    MsgId.GLOBAL_POSITION_INT: 0.2,
    MsgId.EXTENDED_SYS_STATE: 0.5,
    MsgId.HOME_POSITION: 5.0,
    mavlink.MAVLINK_MSG_ID_VFR_HUD: 0.25,
}
_FLIGHT_SW_VERSION = {Flavour.PX4: (1, 15, 0), Flavour.ARDUPILOT: (4, 5, 7)}
_EARTH_RADIUS_M = 6_378_137.0
_AUTO_MODES = (Mode.OFFBOARD, Mode.HOLD, Mode.TAKEOFF, Mode.LAND, Mode.RTL, Mode.MISSION)


def _boot_ms(v: VehicleEmulator, now_s: float) -> int:
    return int((now_s - v.boot_s) * 1000) & 0xFFFFFFFF


def _geodetic(v: VehicleEmulator, position_enu: np.ndarray) -> tuple[int, int, int]:
    lat0, lon0, alt0 = v.home
    lat = lat0 + math.degrees(position_enu[1] / _EARTH_RADIUS_M)
    lon = lon0 + math.degrees(position_enu[0] / (_EARTH_RADIUS_M * math.cos(math.radians(lat0))))
    return int(lat * 1e7), int(lon * 1e7), int((alt0 + position_enu[2]) * 1000)


def heartbeat(v: VehicleEmulator, now_s: float):
    base = ModeFlag.CUSTOM_MODE_ENABLED | ModeFlag.STABILIZE_ENABLED
    if v.mode in _AUTO_MODES:
        base |= ModeFlag.GUIDED_ENABLED | ModeFlag.AUTO_ENABLED
    if v.armed:
        base |= ModeFlag.SAFETY_ARMED
    status = MavState.ACTIVE if v.armed else MavState.STANDBY
    return mavlink.MAVLink_heartbeat_message(MavType.QUADROTOR, v.table.autopilot, int(base),
                                             v.rules.custom_mode, status, 3)


def sys_status(v: VehicleEmulator, now_s: float):
    sensors = 0x3F | 0x20000 | 0x200000   # gyro, accel, mag, pressures, GPS, AHRS, battery
    return mavlink.MAVLink_sys_status_message(sensors, sensors, sensors, 200, 16200, -1, 100, 0, 0, 0, 0, 0, 0)


def attitude(v: VehicleEmulator, now_s: float):
    return mavlink.MAVLink_attitude_message(_boot_ms(v, now_s), 0.0, 0.0, yaw_enu_to_ned(v.state.yaw_rad),
                                            0.0, 0.0, 0.0)


def local_position(v: VehicleEmulator, now_s: float):
    p, vel = enu_to_ned(v.state.local_position_enu_m()), enu_to_ned(v.state.velocity_world_m_s)
    return mavlink.MAVLink_local_position_ned_message(_boot_ms(v, now_s), *map(float, p), *map(float, vel))


def global_position(v: VehicleEmulator, now_s: float):
    position, velocity = v.state.local_position_enu_m(), v.state.velocity_world_m_s
    lat, lon, alt = _geodetic(v, position)
    ned_cm_s = enu_to_ned(velocity) * 100
    heading_cdeg = int(math.degrees(yaw_enu_to_ned(v.state.yaw_rad)) * 100) % 36000
    return mavlink.MAVLink_global_position_int_message(_boot_ms(v, now_s), lat, lon, alt, int(position[2] * 1000),
                                                       *map(int, ned_cm_s), heading_cdeg)


def extended_sys_state(v: VehicleEmulator, now_s: float):
    return mavlink.MAVLink_extended_sys_state_message(0, rules.landed_state(v.rules))


def home_position(v: VehicleEmulator, now_s: float):
    lat, lon, alt = _geodetic(v, np.zeros(3))
    return mavlink.MAVLink_home_position_message(lat, lon, alt, 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0],
                                                 0.0, 0.0, 0.0, int(now_s * 1e6))


def vfr_hud(v: VehicleEmulator, now_s: float):
    position, velocity = v.state.local_position_enu_m(), v.state.velocity_world_m_s
    heading_deg = int(math.degrees(yaw_enu_to_ned(v.state.yaw_rad))) % 360
    speed = float(np.hypot(*velocity[:2]))
    return mavlink.MAVLink_vfr_hud_message(speed, speed, heading_deg, 50 if v.armed else 0,
                                           float(v.home[2] + position[2]), float(velocity[2]))


def autopilot_version(v: VehicleEmulator, now_s: float):
    major, minor, patch = _FLIGHT_SW_VERSION[v.flavour]
    capabilities = (ProtocolCapability.MAVLINK2 | ProtocolCapability.COMMAND_INT | ProtocolCapability.MISSION_INT
                    | ProtocolCapability.SET_POSITION_TARGET_LOCAL_NED | v.table.param_encoding_capability)
    version = (major << 24) | (minor << 16) | (patch << 8) | 255   # 255: official release
    return mavlink.MAVLink_autopilot_version_message(int(capabilities), version, 0, 0, 0, [0] * 8, [0] * 8,
                                                     [0] * 8, 0, 0, v.system_id)


PRODUCERS: Mapping[int, Callable] = {
    MsgId.HEARTBEAT: heartbeat,
    MsgId.SYS_STATUS: sys_status,
    MsgId.ATTITUDE: attitude,
    MsgId.LOCAL_POSITION_NED: local_position,
    MsgId.GLOBAL_POSITION_INT: global_position,
    MsgId.EXTENDED_SYS_STATE: extended_sys_state,
    MsgId.HOME_POSITION: home_position,
    MsgId.AUTOPILOT_VERSION: autopilot_version,
    mavlink.MAVLINK_MSG_ID_VFR_HUD: vfr_hud,
}


class Streams:
    """Which messages go out unasked, how often, and when each is next due."""

    def __init__(self, intervals_s: Mapping[int, float] | None = None) -> None:
        self._intervals_s: dict[int, float | None] = {**DEFAULT_INTERVALS_S, **(intervals_s or {})}
        self._next_due_s: dict[int, float] = {}

    def due(self, v: VehicleEmulator, now_s: float) -> list:
        """The periodic messages due at `now_s`."""
        out = []
        for message_id, producer in PRODUCERS.items():
            interval_s = self._intervals_s.get(message_id)
            if interval_s is None:
                continue
            due_s = self._next_due_s.get(message_id, now_s)
            if now_s >= due_s:
                out.append(producer(v, now_s))
                self._next_due_s[message_id] = max(due_s + interval_s, now_s)
        return out

    def set_interval(self, message_id: int, interval_us: float) -> MavResult:
        """SET_MESSAGE_INTERVAL: < 0 stops the stream, 0 restores the default rate."""
        if message_id not in PRODUCERS:
            return MavResult.UNSUPPORTED
        if interval_us < 0:
            self._intervals_s[message_id] = None
        elif interval_us == 0:
            self._intervals_s[message_id] = DEFAULT_INTERVALS_S.get(message_id)
        else:
            self._intervals_s[message_id] = interval_us / 1e6
        self._next_due_s.pop(message_id, None)
        return MavResult.ACCEPTED

    def interval_us(self, message_id: int) -> int | None:
        """GET_MESSAGE_INTERVAL: −1 when not streamed, None for a message this vehicle never sends."""
        if message_id not in PRODUCERS:
            return None
        interval_s = self._intervals_s.get(message_id)
        return -1 if interval_s is None else int(interval_s * 1e6)


def once(v: VehicleEmulator, message_id: int, now_s: float):
    """REQUEST_MESSAGE and its older forms: (result, [message])."""
    producer = PRODUCERS.get(message_id)
    if producer is None:
        return MavResult.UNSUPPORTED, []
    return MavResult.ACCEPTED, [producer(v, now_s)]
