"""A MAVLink vehicle per simulated drone, flavoured like PX4 or ArduPilot Copter.

No PX4 or ArduPilot SITL can be installed here, so this plays the autopilot closely enough that real,
independent clients (MAVSDK, MAVProxy) and the project's own link fly it: heartbeat and telemetry
streams, commands with acknowledgements, the parameter and (empty) mission protocols, TIMESYNC,
SET_POSITION_TARGET_LOCAL_NED with its type mask, and the failsafes the service must survive: PX4
refuses OFFBOARD without a setpoint stream and leaves it after `COM_OF_LOSS_T` without setpoints;
ArduPilot stops when a GUIDED velocity is older than `GUID_TIMEOUT`.

`VehicleEmulator` is sans-I/O: `handle(msg, now_s)` answers one message, `control(now_s)` is what the
flight controller asks of the airframe, `set_state(state)` hands back the stepped vehicle, and
`telemetry(now_s)` returns the messages due. A simulator world that owns the vehicle states steps them
lock-step between `control` and `set_state`; `tick` does all three with `sim_bridge.vehicles.step`
for the stand-alone case. `EmulatorServer` puts emulators on UDP sockets (PX4 SITL convention:
vehicle k sends to 127.0.0.1:14540+k and also answers whoever talks to it); `EmulatorThread` runs a
server on its own event-loop thread so a client under test may block its own loop.
"""

from __future__ import annotations

import asyncio
import collections
import concurrent.futures
import math
import struct
import threading
import time
from dataclasses import dataclass
from typing import Callable, Mapping, Sequence

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from drivers.autopilot import Flavour, Mode
from drivers.frames import enu_to_ned, ned_to_enu, yaw_enu_to_ned, yaw_ned_to_enu
from drivers.mavlink_tables import (
    ARM_MAGIC_FORCE,
    FLAVOURS,
    LandedState,
    MavCmd,
    MavComponent,
    MavFrame,
    MavResult,
    MavState,
    MavType,
    MissionResult,
    ModeFlag,
    MsgId,
    ParamType,
    ProtocolCapability,
    TypeMask,
)

from .vehicles import VehicleParams, VehicleState, initial_state, step

# Parameters clients read or set, with the real autopilots' defaults: (value, MAV_PARAM_TYPE).
PX4_PARAMETERS: Mapping[str, tuple[float, ParamType]] = {
    "COM_OF_LOSS_T": (1.0, ParamType.REAL32),     # offboard setpoint loss timeout, s
    "COM_OBL_RC_ACT": (0, ParamType.INT32),       # after offboard loss: 0 position, 1 altitude, 2 manual, 3 RTL, 4 land, 5 hold
    "COM_OBC_LOSS_T": (5.0, ParamType.REAL32),    # onboard computer heartbeat loss warning, s
    "COM_DISARM_LAND": (2.0, ParamType.REAL32),   # auto-disarm after landing, s
    "COM_DISARM_PRFLT": (10.0, ParamType.REAL32),  # auto-disarm when armed but not taking off, s
    "MIS_TAKEOFF_ALT": (2.5, ParamType.REAL32),   # take-off height above home, m
    "MPC_TKO_SPEED": (1.5, ParamType.REAL32),     # m/s
    "MPC_LAND_SPEED": (0.7, ParamType.REAL32),    # m/s
    "MPC_XY_VEL_MAX": (12.0, ParamType.REAL32),   # m/s
    "MAV_SYS_ID": (1, ParamType.INT32),
    "MAV_COMP_ID": (1, ParamType.INT32),
    "NAV_DLL_ACT": (0, ParamType.INT32),
    "NAV_RCL_ACT": (2, ParamType.INT32),
    "COM_RCL_EXCEPT": (4, ParamType.INT32),       # bit 2: no RC-loss failsafe in offboard
    "SYS_AUTOSTART": (4001, ParamType.INT32),
}
ARDUPILOT_PARAMETERS: Mapping[str, tuple[float, ParamType]] = {
    "SYSID_THISMAV": (1, ParamType.INT16),
    "MAV_GCS_SYSID": (255, ParamType.INT16),      # SYSID_MYGCS before 4.6: whose heartbeat the GCS failsafe watches
    "GUID_TIMEOUT": (3.0, ParamType.REAL32),      # GUIDED velocity/accel target expiry, s
    "GUID_OPTIONS": (0, ParamType.INT32),
    "WPNAV_SPEED": (500.0, ParamType.REAL32),     # cm/s
    "WPNAV_SPEED_UP": (250.0, ParamType.REAL32),  # cm/s, also the GUIDED take-off climb rate
    "LAND_SPEED": (50, ParamType.INT16),          # cm/s
    "DISARM_DELAY": (10, ParamType.INT8),         # auto-disarm on the ground, s
    "FS_GCS_ENABLE": (0, ParamType.INT8),
    "FRAME_CLASS": (1, ParamType.INT8),
    "SERIAL1_PROTOCOL": (2, ParamType.INT8),      # MAVLink 2
    "SERIAL2_PROTOCOL": (2, ParamType.INT8),
}
_SYSID_PARAMETER = {Flavour.PX4: "MAV_SYS_ID", Flavour.ARDUPILOT: "SYSID_THISMAV"}
_FRAMES = {
    Flavour.PX4: frozenset({MavFrame.LOCAL_NED, MavFrame.BODY_NED}),
    Flavour.ARDUPILOT: frozenset(MavFrame),
}
_BOOT_CUSTOM_MODE = {Flavour.PX4: FLAVOURS[Flavour.PX4].custom_mode_for(Mode.HOLD),   # no RC: Hold
                     Flavour.ARDUPILOT: 0}                                           # stabilize
_ARDUPILOT_ARMABLE = frozenset({Mode.MANUAL, Mode.OFFBOARD, Mode.HOLD})
_PX4_NOT_ARMABLE = frozenset({Mode.LAND, Mode.RTL})
_FLIGHT_SW_VERSION = {Flavour.PX4: (1, 15, 0), Flavour.ARDUPILOT: (4, 5, 7)}

_DEFAULT_INTERVALS_S: Mapping[int, float] = {
    MsgId.HEARTBEAT: 1.0,
    MsgId.SYS_STATUS: 1.0,
    MsgId.ATTITUDE: 0.04,
    MsgId.LOCAL_POSITION_NED: 0.04,
    MsgId.GLOBAL_POSITION_INT: 0.2,
    MsgId.EXTENDED_SYS_STATE: 0.5,
    MsgId.HOME_POSITION: 5.0,
    mavlink.MAVLINK_MSG_ID_VFR_HUD: 0.25,
}
_POSITION_GAIN_PER_S = 1.5     # position error → velocity in hold, take-off and position setpoints
_HOLD_SPEED_MAX_M_S = 2.0
_VERTICAL_SPEED_MAX_M_S = 3.0
_STREAM_GAP_S = 0.5            # PX4 wants setpoints at ≥ 2 Hz
_PREFLIGHT_STREAM_S = 1.0      # ... for more than a second before OFFBOARD
_GROUND_M = 0.05
_ARDUPILOT_LAND_DETECT_S = 1.0
_EARTH_RADIUS_M = 6_378_137.0


@dataclass(frozen=True)
class Setpoint:
    """A decoded SET_POSITION_TARGET_LOCAL_NED in local ENU; NaN marks an ignored axis, None an ignored
    yaw or yaw rate."""

    t_s: float
    position_enu_m: np.ndarray
    velocity_enu_m_s: np.ndarray
    yaw_rad: float | None
    yaw_rate_rad_s: float | None


@dataclass(frozen=True)
class EmulatorSnapshot:
    """What a test or the simulator may look at, taken on the emulator's own thread."""

    t_s: float
    mode: Mode
    custom_mode: int
    armed: bool
    landed_state: LandedState
    position_enu_m: np.ndarray
    velocity_enu_m_s: np.ndarray
    yaw_rad: float
    setpoints_received: int
    last_setpoint_s: float
    mode_commands_received: int
    events: tuple[tuple[float, str], ...]


def _is_param(value: float) -> bool:
    return math.isfinite(value)


def _body_to_ned(vector_frd: np.ndarray, yaw_ned_rad: float) -> np.ndarray:
    """Forward/right/down → north/east/down by the heading; an ignored (NaN) axis stays ignored."""
    c, s = math.cos(yaw_ned_rad), math.sin(yaw_ned_rad)
    x, y, z = vector_frd
    return np.array([c * x - s * y, s * x + c * y, z])


class VehicleEmulator:
    """One simulated autopilot (component 1 of `system_id`) flying `state` with the
    `sim_bridge.vehicles` model."""

    def __init__(self, system_id: int, flavour: Flavour, *, now_s: float, start_world_m=(0.0, 0.0, 0.0),
                 yaw_rad: float = 0.0, vehicle_params: VehicleParams = VehicleParams(),
                 parameters: Mapping[str, float] | None = None, message_intervals_s: Mapping[int, float] | None = None,
                 component_id: int = MavComponent.AUTOPILOT1,
                 home_lat_deg: float = 47.397742, home_lon_deg: float = 8.545594, home_alt_m: float = 488.0) -> None:
        self.system_id = system_id
        self.component_id = component_id
        self.flavour = flavour
        self.table = FLAVOURS[flavour]
        self.vehicle_params = vehicle_params
        self.state: VehicleState = initial_state(start_world_m, yaw_rad)
        self._mav = mavlink.MAVLink(None, system_id, component_id)
        self._boot_s = now_s
        defaults = PX4_PARAMETERS if flavour is Flavour.PX4 else ARDUPILOT_PARAMETERS
        self._params: dict[str, list] = {name: [float(v), t] for name, (v, t) in defaults.items()}
        self._params[_SYSID_PARAMETER[flavour]][0] = float(system_id)
        for name, value in (parameters or {}).items():
            if name not in self._params:
                raise KeyError(f"unknown {flavour.value} parameter {name!r}")
            self._params[name][0] = float(value)
        self._home = (home_lat_deg, home_lon_deg, home_alt_m)
        self._intervals_s: dict[int, float | None] = {**_DEFAULT_INTERVALS_S, **(message_intervals_s or {})}
        self._next_due_s: dict[int, float] = {}
        self._custom_mode = _BOOT_CUSTOM_MODE[flavour]
        self._armed = False
        self._armed_s = now_s
        self._airborne = False
        self._touchdown_s: float | None = None
        self._takeoff_up_m: float | None = None
        self._hold_enu_m = self.state.local_position_enu_m()
        self._setpoint: Setpoint | None = None
        self._setpoint_expired = False
        self._stream_start_s = -math.inf
        self._last_setpoint_s = -math.inf
        self._yaw_target_rad: float | None = None
        self._last_control_s = now_s
        self.setpoints_received = 0
        self.mode_commands_received = 0
        self.events: collections.deque[tuple[float, str]] = collections.deque(maxlen=200)

    # -- small helpers -------------------------------------------------------------------------------

    @property
    def mode(self) -> Mode:
        return self.table.mode_of(self._custom_mode)

    @property
    def armed(self) -> bool:
        return self._armed

    def param(self, name: str) -> float:
        return self._params[name][0]

    def _event(self, now_s: float, text: str) -> None:
        self.events.append((now_s, text))

    def _boot_ms(self, now_s: float) -> int:
        return int((now_s - self._boot_s) * 1000) & 0xFFFFFFFF

    def _local(self) -> tuple[np.ndarray, np.ndarray]:
        return self.state.local_position_enu_m(), self.state.velocity_world_m_s

    def encode(self, msg) -> bytes:
        """Frame one outgoing message (MAVLink 2, this vehicle's ids and sequence)."""
        buf = msg.pack(self._mav)
        self._mav.seq = (self._mav.seq + 1) % 256
        return bytes(buf)

    def _ack(self, msg, command: int, result: MavResult):
        return mavlink.MAVLink_command_ack_message(command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())

    def _for_me(self, msg, with_component: bool = True) -> bool:
        if msg.target_system not in (0, self.system_id):
            return False
        return not with_component or msg.target_component in (MavComponent.ALL, self.component_id)

    def _set_mode(self, custom_mode: int, now_s: float, why: str) -> None:
        mode = self.table.mode_of(custom_mode)
        previous = self.mode
        self._custom_mode = custom_mode
        position, _ = self._local()
        if mode is not Mode.TAKEOFF and (self.flavour is Flavour.PX4 or mode is not Mode.OFFBOARD):
            self._takeoff_up_m = None
        if mode is not previous or mode is Mode.HOLD:
            self._hold_enu_m = position
        if mode is Mode.OFFBOARD and previous is not Mode.OFFBOARD:
            self._setpoint_expired = False
        self._event(now_s, f"mode {previous.value} -> {mode.value} ({why})")

    def set_mode(self, mode: Mode, now_s: float, why: str = "pilot") -> None:
        """Change mode as a pilot's switch would (no checks, no acknowledgement)."""
        self._set_mode(self.table.custom_mode_for(mode), now_s, why)

    # -- messages in ---------------------------------------------------------------------------------

    def handle(self, msg, now_s: float) -> list:
        """Answer one received message; returns the messages to send back."""
        handler = self._HANDLERS.get(msg.get_type())
        return handler(self, msg, now_s) if handler else []

    def _on_command_long(self, msg, now_s: float) -> list:
        if not self._for_me(msg):
            return []
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        return self._command(msg, msg.command, params, now_s)

    def _on_command_int(self, msg, now_s: float) -> list:
        if not self._for_me(msg):
            return []
        params = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
        return self._command(msg, msg.command, params, now_s)

    def _command(self, msg, command: int, p: tuple[float, ...], now_s: float) -> list:
        handler = self._COMMANDS.get(command)
        if handler is None:
            return [self._ack(msg, command, MavResult.UNSUPPORTED)]
        result, extra = handler(self, p, now_s)
        return [*extra, self._ack(msg, command, result)]

    def _cmd_arm(self, p, now_s):
        if p[0] == 1.0:
            return self._arm(now_s), []
        if self._airborne and int(p[1]) != ARM_MAGIC_FORCE:
            return MavResult.DENIED, []
        self._disarm(now_s, "commanded")
        return MavResult.ACCEPTED, []

    def _arm(self, now_s: float) -> MavResult:
        if self._armed:
            return MavResult.ACCEPTED
        mode = self.mode
        if self.flavour is Flavour.ARDUPILOT and mode not in _ARDUPILOT_ARMABLE:
            return MavResult.FAILED
        if self.flavour is Flavour.PX4 and mode in _PX4_NOT_ARMABLE:
            return MavResult.DENIED
        self._armed, self._armed_s = True, now_s
        self._hold_enu_m = self._local()[0]
        self._event(now_s, "armed")
        return MavResult.ACCEPTED

    def _disarm(self, now_s: float, why: str) -> None:
        if self._armed:
            self._armed = False
            self._takeoff_up_m = None
            self._event(now_s, f"disarmed ({why})")

    def _cmd_takeoff(self, p, now_s):
        if not self._armed:
            return MavResult.DENIED, []
        if self._airborne:
            return MavResult.FAILED, []
        if self.flavour is Flavour.PX4:
            height_m = p[6] - self._home[2] if _is_param(p[6]) else self.param("MIS_TAKEOFF_ALT")
            self._set_mode(self.table.custom_mode_for(Mode.TAKEOFF), now_s, "NAV_TAKEOFF")
        else:
            if self.mode is not Mode.OFFBOARD or not (_is_param(p[6]) and p[6] > 0):
                return MavResult.FAILED, []
            height_m = p[6]
        self._takeoff_up_m = float(height_m)
        self._event(now_s, f"take-off to {height_m:.2f} m")
        return MavResult.ACCEPTED, []

    def _cmd_land(self, p, now_s):
        self._set_mode(self.table.custom_mode_for(Mode.LAND), now_s, "NAV_LAND")
        return MavResult.ACCEPTED, []

    def _cmd_rtl(self, p, now_s):
        self._set_mode(self.table.custom_mode_for(Mode.RTL), now_s, "NAV_RETURN_TO_LAUNCH")
        return MavResult.ACCEPTED, []

    def _cmd_set_mode(self, p, now_s):
        self.mode_commands_received += 1
        if not int(p[0]) & ModeFlag.CUSTOM_MODE_ENABLED:
            return MavResult.DENIED, []
        return self._request_mode(self.table.custom_mode_from_params(p[0], p[1], p[2]), now_s), []

    def _request_mode(self, custom_mode: int, now_s: float) -> MavResult:
        table = self.table
        if custom_mode not in table.modes and (custom_mode & ~table.sub_mode_mask) not in table.modes:
            return MavResult.DENIED
        mode = table.mode_of(custom_mode)
        if (mode is Mode.OFFBOARD and table.offboard_needs_prestream and self.mode is not Mode.OFFBOARD
                and not self._streaming(now_s)):
            self._event(now_s, "OFFBOARD refused: no setpoint stream")
            return MavResult.DENIED
        if mode is Mode.TAKEOFF and self._armed and not self._airborne:
            self._takeoff_up_m = self.param("MIS_TAKEOFF_ALT")
        self._set_mode(custom_mode, now_s, "commanded")
        return MavResult.ACCEPTED

    def _streaming(self, now_s: float) -> bool:
        return now_s - self._last_setpoint_s <= _STREAM_GAP_S and now_s - self._stream_start_s >= _PREFLIGHT_STREAM_S

    def _cmd_set_message_interval(self, p, now_s):
        message_id, interval_us = int(p[0]), p[1]
        if message_id not in _PRODUCERS:
            return MavResult.UNSUPPORTED, []
        if interval_us < 0:
            self._intervals_s[message_id] = None
        elif interval_us == 0:
            self._intervals_s[message_id] = _DEFAULT_INTERVALS_S.get(message_id)
        else:
            self._intervals_s[message_id] = interval_us / 1e6
        self._next_due_s.pop(message_id, None)
        return MavResult.ACCEPTED, []

    def _cmd_get_message_interval(self, p, now_s):
        message_id = int(p[0])
        if message_id not in _PRODUCERS:
            return MavResult.UNSUPPORTED, []
        interval_s = self._intervals_s.get(message_id)
        interval_us = -1 if interval_s is None else int(interval_s * 1e6)
        return MavResult.ACCEPTED, [mavlink.MAVLink_message_interval_message(message_id, interval_us)]

    def _cmd_request_message(self, p, now_s):
        return self._send_once(int(p[0]), now_s)

    def _cmd_request_autopilot_capabilities(self, p, now_s):
        return self._send_once(MsgId.AUTOPILOT_VERSION, now_s)

    def _cmd_get_home_position(self, p, now_s):
        return self._send_once(MsgId.HOME_POSITION, now_s)

    def _send_once(self, message_id: int, now_s: float):
        producer = _PRODUCERS.get(message_id)
        if producer is None:
            return MavResult.UNSUPPORTED, []
        return MavResult.ACCEPTED, [producer(self, now_s)]

    def _on_set_mode(self, msg, now_s: float) -> list:
        if not self._for_me(msg, with_component=False):
            return []
        self.mode_commands_received += 1
        result = (self._request_mode(msg.custom_mode, now_s) if msg.base_mode & ModeFlag.CUSTOM_MODE_ENABLED
                  else MavResult.DENIED)
        command = MavCmd.DO_SET_MODE if self.flavour is Flavour.PX4 else mavlink.MAVLINK_MSG_ID_SET_MODE
        return [self._ack(msg, command, result)]

    def _on_setpoint(self, msg, now_s: float) -> list:
        if not self._for_me(msg):
            return []
        self.setpoints_received += 1
        setpoint = self._decode_setpoint(msg, now_s)
        if setpoint is None:
            if self.flavour is Flavour.ARDUPILOT:   # ArduPilot stops on a target it cannot use
                self._setpoint = Setpoint(now_s, np.full(3, np.nan), np.zeros(3), None, None)
                self._event(now_s, "invalid setpoint: stop")
            return []
        if now_s - self._last_setpoint_s > _STREAM_GAP_S:
            self._stream_start_s = now_s
        self._last_setpoint_s = now_s
        self._setpoint = setpoint
        self._setpoint_expired = False
        if setpoint.yaw_rate_rad_s is None:
            self._yaw_target_rad = None
        return []

    def _decode_setpoint(self, msg, now_s: float) -> Setpoint | None:
        if msg.coordinate_frame not in _FRAMES[self.flavour]:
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
            yaw_ned = yaw_enu_to_ned(self.state.yaw_rad)
            position_ned, velocity_ned = _body_to_ned(position_ned, yaw_ned), _body_to_ned(velocity_ned, yaw_ned)
        position_enu = ned_to_enu(position_ned)
        if frame != MavFrame.LOCAL_NED:   # the offset and body frames give positions relative to the vehicle
            position_enu = position_enu + self._local()[0]
        yaw = None if TypeMask.YAW & mask else yaw_ned_to_enu(msg.yaw)
        yaw_rate = None if TypeMask.YAW_RATE & mask else -msg.yaw_rate   # NED (CW+) → ENU (CCW+)
        return Setpoint(now_s, position_enu, ned_to_enu(velocity_ned), yaw, yaw_rate)

    def _on_param_request_list(self, msg, now_s: float) -> list:
        if not self._for_me(msg):
            return []
        return [self._param_value(name) for name in self._params]

    def _on_param_request_read(self, msg, now_s: float) -> list:
        if not self._for_me(msg):
            return []
        names = list(self._params)
        if msg.param_index >= 0:
            return [self._param_value(names[msg.param_index])] if msg.param_index < len(names) else []
        return [self._param_value(msg.param_id)] if msg.param_id in self._params else []

    def _on_param_set(self, msg, now_s: float) -> list:
        if not self._for_me(msg) or msg.param_id not in self._params:
            return []          # as the real ones: an unknown name gets no answer
        entry = self._params[msg.param_id]
        entry[0] = self._decode_param(msg.param_value, entry[1])
        self._event(now_s, f"param {msg.param_id} = {entry[0]:g}")
        return [self._param_value(msg.param_id)]

    def _bytewise(self) -> bool:
        return self.table.param_encoding_capability is ProtocolCapability.PARAM_ENCODE_BYTEWISE

    def _decode_param(self, wire: float, ptype: ParamType) -> float:
        if ptype is ParamType.REAL32 or not self._bytewise():
            return float(wire)
        return float(struct.unpack("<i", struct.pack("<f", wire))[0])

    def _param_value(self, name: str):
        value, ptype = self._params[name]
        wire = value
        if ptype is not ParamType.REAL32 and self._bytewise():   # PX4 sends an int's bytes in the float
            wire = struct.unpack("<f", struct.pack("<i", int(value)))[0]
        index = list(self._params).index(name)
        return mavlink.MAVLink_param_value_message(name.encode(), wire, ptype, len(self._params), index)

    def _on_mission_request_list(self, msg, now_s: float) -> list:
        if not self._for_me(msg):
            return []
        return [mavlink.MAVLink_mission_count_message(msg.get_srcSystem(), msg.get_srcComponent(), 0,
                                                      msg.mission_type)]

    def _on_mission_count(self, msg, now_s: float) -> list:
        if not self._for_me(msg):
            return []
        result = MissionResult.ACCEPTED if msg.count == 0 else MissionResult.NO_SPACE
        return [mavlink.MAVLink_mission_ack_message(msg.get_srcSystem(), msg.get_srcComponent(), result,
                                                    msg.mission_type)]

    def _on_mission_clear_all(self, msg, now_s: float) -> list:
        if not self._for_me(msg):
            return []
        return [mavlink.MAVLink_mission_ack_message(msg.get_srcSystem(), msg.get_srcComponent(),
                                                    MissionResult.ACCEPTED, msg.mission_type)]

    def _on_timesync(self, msg, now_s: float) -> list:
        if msg.tc1 != 0:
            return []       # an answer to someone else's request
        return [mavlink.MAVLink_timesync_message(int(now_s * 1e9), msg.ts1)]

    def _on_ping(self, msg, now_s: float) -> list:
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

    # -- flight controller ---------------------------------------------------------------------------

    def control(self, now_s: float) -> tuple[np.ndarray, float | None]:
        """Apply the time-driven rules (failsafes, take-off done, touchdown) and return the velocity
        (local ENU) and heading the flight controller asks of the airframe now."""
        dt_s = max(0.0, now_s - self._last_control_s)
        self._last_control_s = now_s
        self._supervise(now_s)
        position = self.state.local_position_enu_m()
        if not self._armed:
            return np.zeros(3), None
        if self._takeoff_up_m is not None:
            climb_m_s = self._climb_speed_m_s()
            target = np.array([self._hold_enu_m[0], self._hold_enu_m[1], self._takeoff_up_m])
            return self._towards(target, position, vertical_max_m_s=climb_m_s), None
        mode = self.mode
        if mode is Mode.OFFBOARD:
            return self._offboard(position, dt_s)
        if mode is Mode.LAND:
            return self._descend(position), None
        if mode is Mode.RTL:
            if np.hypot(*position[:2]) > 0.3:
                return self._towards(np.array([0.0, 0.0, max(position[2], 0.0)]), position), None
            return self._descend(position), None
        if not self._airborne:
            return np.zeros(3), None
        return self._towards(self._hold_enu_m, position), None

    def _climb_speed_m_s(self) -> float:
        return self.param("MPC_TKO_SPEED") if self.flavour is Flavour.PX4 else self.param("WPNAV_SPEED_UP") / 100.0

    def _land_speed_m_s(self) -> float:
        return self.param("MPC_LAND_SPEED") if self.flavour is Flavour.PX4 else self.param("LAND_SPEED") / 100.0

    def _max_speed_m_s(self) -> float:
        return self.param("MPC_XY_VEL_MAX") if self.flavour is Flavour.PX4 else self.param("WPNAV_SPEED") / 100.0

    def _descend(self, position: np.ndarray) -> np.ndarray:
        command = self._towards(np.array([self._hold_enu_m[0], self._hold_enu_m[1], position[2]]), position)
        command[2] = -self._land_speed_m_s() if self._airborne or position[2] > _GROUND_M else 0.0
        return command

    @staticmethod
    def _towards(target: np.ndarray, position: np.ndarray, *, vertical_max_m_s: float = _VERTICAL_SPEED_MAX_M_S,
                 horizontal_max_m_s: float = _HOLD_SPEED_MAX_M_S) -> np.ndarray:
        command = _POSITION_GAIN_PER_S * (target - position)
        horizontal = float(np.hypot(command[0], command[1]))
        if horizontal > horizontal_max_m_s:
            command[:2] *= horizontal_max_m_s / horizontal
        command[2] = float(np.clip(command[2], -vertical_max_m_s, vertical_max_m_s))
        return command

    def _offboard(self, position: np.ndarray, dt_s: float):
        setpoint = self._setpoint
        if setpoint is None or self._setpoint_expired or (self.flavour is Flavour.ARDUPILOT and not self._airborne):
            return (self._towards(self._hold_enu_m, position) if self._airborne else np.zeros(3)), None
        command = np.zeros(3)
        for axis in range(3):
            target_m, feed_m_s = setpoint.position_enu_m[axis], setpoint.velocity_enu_m_s[axis]
            if math.isfinite(target_m):
                command[axis] = _POSITION_GAIN_PER_S * (target_m - position[axis]) + (feed_m_s if math.isfinite(feed_m_s) else 0.0)
            elif math.isfinite(feed_m_s):
                command[axis] = feed_m_s
        horizontal, limit = float(np.hypot(command[0], command[1])), self._max_speed_m_s()
        if horizontal > limit:
            command[:2] *= limit / horizontal
        command[2] = float(np.clip(command[2], -_VERTICAL_SPEED_MAX_M_S, _VERTICAL_SPEED_MAX_M_S))
        if setpoint.yaw_rad is not None:
            return command, setpoint.yaw_rad
        if setpoint.yaw_rate_rad_s is not None:
            base = self.state.yaw_rad if self._yaw_target_rad is None else self._yaw_target_rad
            self._yaw_target_rad = base + setpoint.yaw_rate_rad_s * dt_s
            return command, self._yaw_target_rad
        if self.flavour is Flavour.ARDUPILOT and np.hypot(command[0], command[1]) > 0.3:
            return command, math.atan2(command[1], command[0])   # faces its direction of travel
        return command, None

    def _supervise(self, now_s: float) -> None:
        mode = self.mode
        position, velocity = self._local()
        if self._armed and not self._airborne and position[2] > 0.1:
            self._airborne, self._touchdown_s = True, None
        if mode is Mode.OFFBOARD and self._armed:
            self._offboard_failsafes(now_s, position)
        if self._takeoff_up_m is not None and position[2] >= self._takeoff_up_m - 0.1:
            self._event(now_s, "take-off complete")
            self._hold_enu_m = np.array([position[0], position[1], self._takeoff_up_m])
            self._takeoff_up_m = None
            if self.flavour is Flavour.PX4:
                self._custom_mode = self.table.custom_mode_for(Mode.HOLD)
        if self._armed and self._airborne and position[2] <= _GROUND_M and velocity[2] > -0.3 and mode in (
                Mode.LAND, Mode.RTL):
            self._airborne, self._touchdown_s = False, now_s
            self._event(now_s, "touchdown")
        if self._armed and not self._airborne and self._takeoff_up_m is None:
            self._auto_disarm(now_s)

    def _offboard_failsafes(self, now_s: float, position: np.ndarray) -> None:
        if self.flavour is Flavour.PX4 and now_s - self._last_setpoint_s > self.param("COM_OF_LOSS_T"):
            action = int(self.param("COM_OBL_RC_ACT"))
            # Position/altitude/manual need RC sticks; there is no RC here, so PX4 falls back to Hold.
            mode = {3: Mode.RTL, 4: Mode.LAND}.get(action, Mode.HOLD)
            self._set_mode(self.table.custom_mode_for(mode), now_s, "offboard setpoints lost")
        elif (self.flavour is Flavour.ARDUPILOT and not self._setpoint_expired and self._setpoint is not None
              and now_s - self._setpoint.t_s > self.param("GUID_TIMEOUT")):
            self._setpoint_expired = True
            self._hold_enu_m = position
            self._event(now_s, "guided velocity expired: stop")

    def _auto_disarm(self, now_s: float) -> None:
        if self._touchdown_s is not None:
            if self.flavour is Flavour.PX4:
                delay_s = self.param("COM_DISARM_LAND")
            else:
                delay_s = _ARDUPILOT_LAND_DETECT_S if self.mode in (Mode.LAND, Mode.RTL) else self.param("DISARM_DELAY")
            since_s = self._touchdown_s
        else:
            delay_s = self.param("COM_DISARM_PRFLT" if self.flavour is Flavour.PX4 else "DISARM_DELAY")
            since_s = self._armed_s
        if delay_s > 0 and now_s - since_s >= delay_s:
            self._disarm(now_s, "landed" if self._touchdown_s is not None else "no take-off")
            self._touchdown_s = None

    def set_state(self, state: VehicleState) -> None:
        """Take the stepped vehicle back; the ground stops it (local up = 0 is the ground)."""
        local = state.local_position_enu_m()
        if local[2] < 0.0:
            position = state.position_world_m.copy()
            position[2] -= local[2]
            velocity = state.velocity_world_m_s.copy()
            velocity[2] = max(velocity[2], 0.0)
            state = VehicleState(position, velocity, state.yaw_rad, state.origin_world_m, state.drift_m)
        self.state = state

    def tick(self, now_s: float, dt_s: float, rng: np.random.Generator | None = None) -> list:
        """Stand-alone step: control, the vehicle model, and the telemetry due."""
        velocity, yaw = self.control(now_s)
        self.set_state(step(self.state, velocity, yaw, dt_s, self.vehicle_params, rng))
        return self.telemetry(now_s)

    # -- messages out --------------------------------------------------------------------------------

    def telemetry(self, now_s: float) -> list:
        """The periodic messages due at `now_s`, at the rates clients asked for."""
        out = []
        for message_id, producer in _PRODUCERS.items():
            interval_s = self._intervals_s.get(message_id)
            if interval_s is None:
                continue
            due_s = self._next_due_s.get(message_id, now_s)
            if now_s >= due_s:
                out.append(producer(self, now_s))
                self._next_due_s[message_id] = max(due_s + interval_s, now_s)
        return out

    def landed_state(self) -> LandedState:
        if self._takeoff_up_m is not None and self._armed:
            return LandedState.TAKEOFF
        if not self._airborne:
            return LandedState.ON_GROUND
        if self.mode is Mode.LAND:
            return LandedState.LANDING
        return LandedState.IN_AIR

    def _heartbeat(self, now_s: float):
        mode = self.mode
        base = ModeFlag.CUSTOM_MODE_ENABLED | ModeFlag.STABILIZE_ENABLED
        if mode in (Mode.OFFBOARD, Mode.HOLD, Mode.TAKEOFF, Mode.LAND, Mode.RTL, Mode.MISSION):
            base |= ModeFlag.GUIDED_ENABLED | ModeFlag.AUTO_ENABLED
        if self._armed:
            base |= ModeFlag.SAFETY_ARMED
        status = MavState.ACTIVE if self._armed else MavState.STANDBY
        return mavlink.MAVLink_heartbeat_message(MavType.QUADROTOR, self.table.autopilot, int(base),
                                                 self._custom_mode, status, 3)

    def _sys_status(self, now_s: float):
        sensors = 0x3F | 0x20000 | 0x200000   # gyro, accel, mag, pressures, GPS, AHRS, battery
        return mavlink.MAVLink_sys_status_message(sensors, sensors, sensors, 200, 16200, -1, 100,
                                                  0, 0, 0, 0, 0, 0)

    def _attitude(self, now_s: float):
        return mavlink.MAVLink_attitude_message(self._boot_ms(now_s), 0.0, 0.0, yaw_enu_to_ned(self.state.yaw_rad),
                                                0.0, 0.0, 0.0)

    def _local_position(self, now_s: float):
        position, velocity = self._local()
        p, v = enu_to_ned(position), enu_to_ned(velocity)
        return mavlink.MAVLink_local_position_ned_message(self._boot_ms(now_s), *map(float, p), *map(float, v))

    def _geodetic(self, position_enu: np.ndarray) -> tuple[int, int, int]:
        lat0, lon0, alt0 = self._home
        lat = lat0 + math.degrees(position_enu[1] / _EARTH_RADIUS_M)
        lon = lon0 + math.degrees(position_enu[0] / (_EARTH_RADIUS_M * math.cos(math.radians(lat0))))
        return int(lat * 1e7), int(lon * 1e7), int((alt0 + position_enu[2]) * 1000)

    def _global_position(self, now_s: float):
        position, velocity = self._local()
        lat, lon, alt = self._geodetic(position)
        v = enu_to_ned(velocity) * 100
        heading_cdeg = int(math.degrees(yaw_enu_to_ned(self.state.yaw_rad)) * 100) % 36000
        return mavlink.MAVLink_global_position_int_message(self._boot_ms(now_s), lat, lon, alt,
                                                           int(position[2] * 1000), *map(int, v), heading_cdeg)

    def _extended_sys_state(self, now_s: float):
        return mavlink.MAVLink_extended_sys_state_message(0, self.landed_state())

    def _home_position(self, now_s: float):
        lat, lon, alt = self._geodetic(np.zeros(3))
        return mavlink.MAVLink_home_position_message(lat, lon, alt, 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0],
                                                     0.0, 0.0, 0.0, int(now_s * 1e6))

    def _vfr_hud(self, now_s: float):
        position, velocity = self._local()
        heading_deg = int(math.degrees(yaw_enu_to_ned(self.state.yaw_rad))) % 360
        return mavlink.MAVLink_vfr_hud_message(float(np.hypot(*velocity[:2])), float(np.hypot(*velocity[:2])),
                                               heading_deg, 50 if self._armed else 0,
                                               float(self._home[2] + position[2]), float(velocity[2]))

    def _autopilot_version(self, now_s: float):
        major, minor, patch = _FLIGHT_SW_VERSION[self.flavour]
        capabilities = (ProtocolCapability.MAVLINK2 | ProtocolCapability.COMMAND_INT | ProtocolCapability.MISSION_INT
                        | ProtocolCapability.SET_POSITION_TARGET_LOCAL_NED
                        | self.table.param_encoding_capability)
        version = (major << 24) | (minor << 16) | (patch << 8) | 255   # 255: official release
        return mavlink.MAVLink_autopilot_version_message(int(capabilities), version, 0, 0, 0, [0] * 8, [0] * 8,
                                                         [0] * 8, 0, 0, self.system_id)

    def snapshot(self, now_s: float) -> EmulatorSnapshot:
        position, velocity = self._local()
        return EmulatorSnapshot(now_s, self.mode, self._custom_mode, self._armed, self.landed_state(), position,
                                velocity.copy(), self.state.yaw_rad, self.setpoints_received,
                                self._last_setpoint_s, self.mode_commands_received, tuple(self.events))


_PRODUCERS: Mapping[int, Callable] = {
    MsgId.HEARTBEAT: VehicleEmulator._heartbeat,
    MsgId.SYS_STATUS: VehicleEmulator._sys_status,
    MsgId.ATTITUDE: VehicleEmulator._attitude,
    MsgId.LOCAL_POSITION_NED: VehicleEmulator._local_position,
    MsgId.GLOBAL_POSITION_INT: VehicleEmulator._global_position,
    MsgId.EXTENDED_SYS_STATE: VehicleEmulator._extended_sys_state,
    MsgId.HOME_POSITION: VehicleEmulator._home_position,
    MsgId.AUTOPILOT_VERSION: VehicleEmulator._autopilot_version,
    mavlink.MAVLINK_MSG_ID_VFR_HUD: VehicleEmulator._vfr_hud,
}


# ---------------------------------------------------------------------------------------------------
# UDP transport


@dataclass(frozen=True)
class EndpointConfig:
    """Where one emulator listens, and where it sends unasked (None: only to whoever talked to it)."""

    bind_host: str = "127.0.0.1"
    bind_port: int = 0
    target: tuple[str, int] | None = ("127.0.0.1", 14540)


def sitl_endpoint(instance: int, *, bind_host: str = "127.0.0.1", target_host: str = "127.0.0.1",
                  bind_port_base: int = 14580, target_port_base: int = 14540) -> EndpointConfig:
    """PX4 SITL's ports for vehicle `instance` (0-based): binds 14580+k, sends to 14540+k."""
    return EndpointConfig(bind_host, bind_port_base + instance, (target_host, target_port_base + instance))


class VehicleEndpoint(asyncio.DatagramProtocol):
    """One emulator on one UDP socket. Sends to its configured target and to every address that sent
    it something in the last `peer_timeout_s`. `silent` simulates a pulled cable: nothing goes out, and
    what comes in is only counted by message type (`received_while_silent`)."""

    def __init__(self, emulator: VehicleEmulator, target: tuple[str, int] | None, clock: Callable[[], float],
                 peer_timeout_s: float = 10.0) -> None:
        self.emulator = emulator
        self.target = target
        self._clock = clock
        self._peer_timeout_s = peer_timeout_s
        self._peers: dict[tuple[str, int], float] = {}
        self._transport: asyncio.DatagramTransport | None = None
        self._parser = self._new_parser()
        self.silent = False
        self.received_while_silent: collections.Counter[str] = collections.Counter()

    @staticmethod
    def _new_parser():
        parser = mavlink.MAVLink(None)
        parser.robust_parsing = True
        return parser

    @property
    def local_port(self) -> int:
        assert self._transport is not None
        return self._transport.get_extra_info("sockname")[1]

    def connection_made(self, transport) -> None:
        self._transport = transport

    def connection_lost(self, exc) -> None:
        self._transport = None

    def error_received(self, exc) -> None:
        pass   # ICMP port-unreachable while nobody listens on the target yet: normal for UDP

    def datagram_received(self, data: bytes, addr) -> None:
        try:
            messages = self._parser.parse_buffer(data) or []
        except mavlink.MAVError:
            messages = []
        if self._parser.buf_len():
            self._parser = self._new_parser()   # a MAVLink frame never continues into the next datagram
        if self.silent:
            self.received_while_silent.update(msg.get_type() for msg in messages)
            return
        now_s = self._clock()
        self._peers[addr] = now_s
        for msg in messages:
            if msg.get_type() != "BAD_DATA":
                self.send(self.emulator.handle(msg, now_s))

    def send(self, messages: Sequence) -> None:
        if self.silent or self._transport is None or not messages:
            return
        now_s = self._clock()
        self._peers = {a: t for a, t in self._peers.items() if now_s - t <= self._peer_timeout_s}
        destinations = set(self._peers)
        if self.target is not None:
            destinations.add(self.target)
        for msg in messages:
            frame = self.emulator.encode(msg)
            for destination in destinations:
                self._transport.sendto(frame, destination)


class EmulatorServer:
    """Emulators on UDP sockets, ticked in real time at `rate_hz`. Use as an async context manager,
    then `await run()` until cancelled."""

    def __init__(self, emulators: Sequence[VehicleEmulator], endpoints: Sequence[EndpointConfig], *,
                 rate_hz: float = 50.0, clock: Callable[[], float] = time.monotonic) -> None:
        if len(emulators) != len(endpoints):
            raise ValueError("one endpoint per emulator")
        self.emulators = list(emulators)
        self._configs = list(endpoints)
        self._dt_s = 1.0 / rate_hz
        self._clock = clock
        self.endpoints: list[VehicleEndpoint] = []

    async def __aenter__(self) -> EmulatorServer:
        loop = asyncio.get_running_loop()
        try:
            for emulator, config in zip(self.emulators, self._configs):
                _, endpoint = await loop.create_datagram_endpoint(
                    lambda e=emulator, c=config: VehicleEndpoint(e, c.target, self._clock),
                    local_addr=(config.bind_host, config.bind_port))
                self.endpoints.append(endpoint)
        except BaseException:
            await self.__aexit__(None, None, None)
            raise
        return self

    async def __aexit__(self, *exc) -> None:
        for endpoint in self.endpoints:
            if endpoint._transport is not None:
                endpoint._transport.close()
        self.endpoints.clear()

    async def run(self) -> None:
        last_s = self._clock()
        while True:
            await asyncio.sleep(self._dt_s)
            now_s = self._clock()
            dt_s = min(now_s - last_s, 0.1)   # after a stall, do not integrate one huge step
            last_s = now_s
            for endpoint in self.endpoints:
                endpoint.send(endpoint.emulator.tick(now_s, dt_s))


class EmulatorThread:
    """An `EmulatorServer` on its own thread and event loop, so the client under test may block its
    loop (the stalled-loop tests do) while the vehicles keep flying. A context manager; `call` runs a
    function on the emulator thread and returns its result, which is how tests read and script the
    emulators safely."""

    def __init__(self, emulators: Sequence[VehicleEmulator], endpoints: Sequence[EndpointConfig], *,
                 rate_hz: float = 50.0, clock: Callable[[], float] = time.monotonic) -> None:
        self._server = EmulatorServer(emulators, endpoints, rate_hz=rate_hz, clock=clock)
        self.clock = clock
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._main, name="vehicle-emulators", daemon=True)

    @property
    def emulators(self) -> list[VehicleEmulator]:
        return self._server.emulators

    def _main(self) -> None:
        asyncio.run(self._serve())

    async def _serve(self) -> None:
        self._loop, self._stop = asyncio.get_running_loop(), asyncio.Event()
        try:
            async with self._server, asyncio.TaskGroup() as tasks:
                ticker = tasks.create_task(self._server.run(), name="emulator-tick")
                self._ready.set()
                await self._stop.wait()
                ticker.cancel()
        except BaseException as error:   # surfaced to the test thread by __enter__
            self._error = error
            self._ready.set()

    def __enter__(self) -> EmulatorThread:
        self._thread.start()
        self._ready.wait(10.0)
        if self._error is not None:
            raise self._error
        return self

    def __exit__(self, *exc) -> None:
        if self._loop is not None and self._stop is not None:
            self._loop.call_soon_threadsafe(self._stop.set)
        self._thread.join(10.0)

    def call(self, fn: Callable, *args):
        """Run `fn(*args)` on the emulator thread; returns its result."""
        assert self._loop is not None
        future: concurrent.futures.Future = concurrent.futures.Future()

        def run() -> None:
            try:
                future.set_result(fn(*args))
            except BaseException as error:
                future.set_exception(error)

        self._loop.call_soon_threadsafe(run)
        return future.result(10.0)

    def snapshot(self, index: int = 0) -> EmulatorSnapshot:
        return self.call(lambda: self.emulators[index].snapshot(self.clock()))

    def local_port(self, index: int = 0) -> int:
        return self.call(lambda: self._server.endpoints[index].local_port)

    def endpoint(self, index: int = 0) -> VehicleEndpoint:
        """The endpoint object; only touch it through `call`."""
        return self._server.endpoints[index]
