"""The autopilots' parameters the emulator knows (clients read and set them; the rules and the flight
controller read them by name) and the MAVLink parameter protocol over them.

PX4 packs an integer parameter's bytes into PARAM_VALUE's float (PARAM_ENCODE_BYTEWISE); ArduPilot
sends the value cast to float (PARAM_ENCODE_C_CAST). An unknown name gets no answer, as on the real ones.
"""

from __future__ import annotations

import struct
from typing import Iterator, Mapping

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from drivers.autopilot import Flavour
from drivers.mavlink_tables import FLAVOURS, ParamType, ProtocolCapability

# Parameters clients read or set, with the real autopilots' defaults: (value, MAV_PARAM_TYPE).
PX4_PARAMETERS: Mapping[str, tuple[float, ParamType]] = {
    "COM_OF_LOSS_T": (1.0, ParamType.REAL32),     # offboard setpoint loss timeout, s
    # after offboard loss: 0 position, 1 altitude, 2 stabilized, 3 RTL, 4 land, 5 hold, 6 terminate, 7 disarm
    "COM_OBL_RC_ACT": (0, ParamType.INT32),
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
    "MAV_SIGN_CFG": (0, ParamType.INT32),         # signing: 0 optional, 1 required but on USB, 2 always required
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
_DEFAULTS = {Flavour.PX4: PX4_PARAMETERS, Flavour.ARDUPILOT: ARDUPILOT_PARAMETERS}
_SYSID_PARAMETER = {Flavour.PX4: "MAV_SYS_ID", Flavour.ARDUPILOT: "SYSID_THISMAV"}


class Parameters(Mapping[str, float]):
    """One vehicle's parameter values (a read-only mapping for the rules) and their MAVLink types."""

    def __init__(self, flavour: Flavour, system_id: int, overrides: Mapping[str, float] | None = None) -> None:
        self.flavour = flavour
        self._bytewise = FLAVOURS[flavour].param_encoding_capability is ProtocolCapability.PARAM_ENCODE_BYTEWISE
        self._values = {name: float(v) for name, (v, _) in _DEFAULTS[flavour].items()}
        self._types = {name: t for name, (_, t) in _DEFAULTS[flavour].items()}
        self._values[_SYSID_PARAMETER[flavour]] = float(system_id)
        for name, value in (overrides or {}).items():
            self.set(name, value)

    def set(self, name: str, value: float) -> None:
        if name not in self._values:
            raise KeyError(f"unknown {self.flavour.value} parameter {name!r}")
        self._values[name] = float(value)

    def __getitem__(self, name: str) -> float:
        return self._values[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._values)

    def __len__(self) -> int:
        return len(self._values)

    # -- the parameter protocol ----------------------------------------------------------------------

    def value_message(self, name: str):
        """PARAM_VALUE for `name`."""
        value, ptype = self._values[name], self._types[name]
        wire = value
        if ptype is not ParamType.REAL32 and self._bytewise:   # PX4 sends an int's bytes in the float
            wire = struct.unpack("<f", struct.pack("<i", int(value)))[0]
        index = list(self._values).index(name)
        return mavlink.MAVLink_param_value_message(name.encode(), wire, ptype, len(self._values), index)

    def on_request_list(self) -> list:
        return [self.value_message(name) for name in self._values]

    def on_request_read(self, param_id: str, param_index: int) -> list:
        names = list(self._values)
        if param_index >= 0:
            return [self.value_message(names[param_index])] if param_index < len(names) else []
        return [self.value_message(param_id)] if param_id in self._values else []

    def on_set(self, param_id: str, wire: float) -> float | None:
        """PARAM_SET: the decoded value stored, or None for an unknown name."""
        if param_id not in self._values:
            return None
        ptype = self._types[param_id]
        value = float(wire)
        if ptype is not ParamType.REAL32 and self._bytewise:
            value = float(struct.unpack("<i", struct.pack("<f", wire))[0])
        self._values[param_id] = value
        return value
