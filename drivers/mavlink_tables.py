"""MAVLink numbers the project uses, and one table per autopilot flavour.

Everything flavour-specific (mode numbers, how a mode change is encoded, how take-off works, which
type mask a velocity setpoint uses) lives in `FLAVOURS`, so the link, the session logic and the
vehicle emulator never branch on the autopilot by hand. The numbers are checked against pymavlink's
generated dialect in the tests, so a typo here fails loudly.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from types import MappingProxyType
from typing import Callable, Mapping

from .autopilot import Flavour, Mode


class MavAutopilot(enum.IntEnum):
    GENERIC = 0
    ARDUPILOTMEGA = 3
    INVALID = 8
    PX4 = 12


class MavType(enum.IntEnum):
    QUADROTOR = 2
    GCS = 6
    ONBOARD_CONTROLLER = 18


class MavState(enum.IntEnum):
    STANDBY = 3
    ACTIVE = 4


class MavComponent(enum.IntEnum):
    ALL = 0
    AUTOPILOT1 = 1
    ONBOARD_COMPUTER = 191


class ModeFlag(enum.IntFlag):
    CUSTOM_MODE_ENABLED = 1
    AUTO_ENABLED = 4
    GUIDED_ENABLED = 8
    STABILIZE_ENABLED = 16
    MANUAL_INPUT_ENABLED = 64
    SAFETY_ARMED = 128


class MavCmd(enum.IntEnum):
    NAV_RETURN_TO_LAUNCH = 20
    NAV_LAND = 21
    NAV_TAKEOFF = 22
    DO_SET_MODE = 176
    DO_CHANGE_SPEED = 178
    COMPONENT_ARM_DISARM = 400
    GET_HOME_POSITION = 410
    GET_MESSAGE_INTERVAL = 510
    SET_MESSAGE_INTERVAL = 511
    REQUEST_MESSAGE = 512
    REQUEST_AUTOPILOT_CAPABILITIES = 520


class MavResult(enum.IntEnum):
    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4
    IN_PROGRESS = 5


class MavFrame(enum.IntEnum):
    LOCAL_NED = 1
    LOCAL_OFFSET_NED = 7
    BODY_NED = 8
    BODY_OFFSET_NED = 9


class LandedState(enum.IntEnum):
    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


class MavSeverity(enum.IntEnum):
    """STATUSTEXT severity (RFC 5424 levels)."""

    CRITICAL = 2
    WARNING = 4
    INFO = 6


class ParamType(enum.IntEnum):
    INT8 = 2
    INT16 = 4
    INT32 = 6
    REAL32 = 9


class MissionResult(enum.IntEnum):
    ACCEPTED = 0
    UNSUPPORTED = 3
    NO_SPACE = 4


class ProtocolCapability(enum.IntFlag):
    MISSION_INT = 4
    COMMAND_INT = 8
    PARAM_ENCODE_BYTEWISE = 16
    SET_POSITION_TARGET_LOCAL_NED = 128
    MAVLINK2 = 8192
    PARAM_ENCODE_C_CAST = 131072


class MsgId(enum.IntEnum):
    HEARTBEAT = 0
    SYS_STATUS = 1
    ATTITUDE = 30
    LOCAL_POSITION_NED = 32
    GLOBAL_POSITION_INT = 33
    AUTOPILOT_VERSION = 148
    HOME_POSITION = 242
    EXTENDED_SYS_STATE = 245


class TypeMask(enum.IntFlag):
    """SET_POSITION_TARGET_*: a set bit means "ignore this field"."""

    X = 1
    Y = 2
    Z = 4
    VX = 8
    VY = 16
    VZ = 32
    AX = 64
    AY = 128
    AZ = 256
    FORCE = 512
    YAW = 1024
    YAW_RATE = 2048

    POSITION = X | Y | Z
    VELOCITY = VX | VY | VZ
    ACCELERATION = AX | AY | AZ


# Velocity plus explicit yaw (docs/design.md §7: with yaw and yaw rate both ignored ArduPilot turns to face
# its direction of travel, so the yaw is always given).
TYPE_MASK_VELOCITY_YAW = int(TypeMask.POSITION | TypeMask.ACCELERATION | TypeMask.YAW_RATE)  # 0x09C7

ARM_MAGIC_FORCE = 21196  # COMPONENT_ARM_DISARM param2: arm/disarm regardless of checks


def px4_custom_mode(main_mode: int, sub_mode: int = 0) -> int:
    """PX4's heartbeat custom_mode: main mode in bits 16–23, sub mode in bits 24–31."""
    return (main_mode << 16) | (sub_mode << 24)


def px4_main_sub(custom_mode: int) -> tuple[int, int]:
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


# PX4 main modes (px4_custom_mode.h) and AUTO sub-modes.
_PX4_MODES = {
    px4_custom_mode(1): Mode.MANUAL,      # manual
    px4_custom_mode(2): Mode.MANUAL,      # altitude
    px4_custom_mode(3): Mode.MANUAL,      # position
    px4_custom_mode(4, 1): Mode.OTHER,    # auto ready
    px4_custom_mode(4, 2): Mode.TAKEOFF,
    px4_custom_mode(4, 3): Mode.HOLD,     # loiter
    px4_custom_mode(4, 4): Mode.MISSION,
    px4_custom_mode(4, 5): Mode.RTL,
    px4_custom_mode(4, 6): Mode.LAND,
    px4_custom_mode(4, 7): Mode.RTL,      # return to ground station
    px4_custom_mode(4, 8): Mode.OTHER,    # follow target
    px4_custom_mode(4, 9): Mode.LAND,     # precision land
    px4_custom_mode(5): Mode.MANUAL,      # acro
    px4_custom_mode(6): Mode.OFFBOARD,
    px4_custom_mode(7): Mode.MANUAL,      # stabilized
    px4_custom_mode(8): Mode.MANUAL,      # rattitude (legacy)
}
_PX4_REQUESTS = {
    Mode.MANUAL: px4_custom_mode(3),
    Mode.HOLD: px4_custom_mode(4, 3),
    Mode.TAKEOFF: px4_custom_mode(4, 2),
    Mode.MISSION: px4_custom_mode(4, 4),
    Mode.RTL: px4_custom_mode(4, 5),
    Mode.LAND: px4_custom_mode(4, 6),
    Mode.OFFBOARD: px4_custom_mode(6),
}

# ArduCopter flight modes (ArduCopter/mode.h).
_ARDUCOPTER_MODES = {
    0: Mode.MANUAL,     # stabilize
    1: Mode.MANUAL,     # acro
    2: Mode.MANUAL,     # alt-hold
    3: Mode.MISSION,    # auto
    4: Mode.OFFBOARD,   # guided
    5: Mode.HOLD,       # loiter
    6: Mode.RTL,
    7: Mode.OTHER,      # circle
    9: Mode.LAND,
    11: Mode.MANUAL,    # drift
    13: Mode.MANUAL,    # sport
    14: Mode.OTHER,     # flip
    15: Mode.OTHER,     # autotune
    16: Mode.HOLD,      # poshold
    17: Mode.HOLD,      # brake
    18: Mode.OTHER,     # throw
    19: Mode.OTHER,     # avoid ADS-B
    20: Mode.OTHER,     # guided without GPS: attitude targets only
    21: Mode.RTL,       # smart RTL
    22: Mode.MANUAL,    # flow hold
    23: Mode.OTHER,     # follow
    24: Mode.MANUAL,    # zigzag
    25: Mode.OTHER,     # system id
    26: Mode.OTHER,     # autorotate
    27: Mode.RTL,       # auto RTL
    28: Mode.OTHER,     # turtle
}
_ARDUCOPTER_REQUESTS = {
    Mode.MANUAL: 2,     # alt-hold: flies without GPS or RC sticks moving
    Mode.HOLD: 17,      # brake: stops and holds without pilot input (MAVSDK's "hold" on Copter too)
    Mode.MISSION: 3,
    Mode.RTL: 6,
    Mode.LAND: 9,
    Mode.OFFBOARD: 4,   # guided
}


@dataclass(frozen=True)
class FlavourTable:
    """What differs between autopilots, as data.

    `modes` decodes a heartbeat's custom_mode; `mode_requests` gives the custom_mode to ask for to reach
    a `Mode`; `set_mode_params` / `custom_mode_from_params` are the DO_SET_MODE (param1, param2, param3)
    encoding and its inverse. `takeoff_mode` is the mode the vehicle must be in before NAV_TAKEOFF (None:
    NAV_TAKEOFF switches mode itself); `takeoff_modes` are the modes it passes through after an accepted
    take-off; `takeoff_altitude_param` is where the relative take-off height is set when NAV_TAKEOFF's
    param7 is an AMSL altitude (PX4: it takes NaN = "use the parameter"). `arm_mode` is a mode to enter
    before arming (None = arm in any mode). `offboard_needs_prestream`: the mode switch is refused unless
    setpoints are already streaming.
    """

    flavour: Flavour
    autopilot: MavAutopilot
    modes: Mapping[int, Mode]
    mode_requests: Mapping[Mode, int]
    set_mode_params: Callable[[int], tuple[float, float, float]]
    custom_mode_from_params: Callable[[float, float, float], int]
    sub_mode_mask: int
    takeoff_mode: Mode | None
    takeoff_modes: frozenset[Mode]
    takeoff_altitude_param: str | None
    arm_mode: Mode | None
    offboard_needs_prestream: bool
    velocity_type_mask: int
    param_encoding_capability: ProtocolCapability

    def mode_of(self, custom_mode: int) -> Mode:
        """Decode a heartbeat's custom_mode; sub-modes the table does not list count as their main mode."""
        mode = self.modes.get(custom_mode)
        if mode is None:
            mode = self.modes.get(custom_mode & ~self.sub_mode_mask, Mode.OTHER)
        return mode

    def custom_mode_for(self, mode: Mode) -> int:
        return self.mode_requests[mode]


PX4 = FlavourTable(
    flavour=Flavour.PX4,
    autopilot=MavAutopilot.PX4,
    modes=MappingProxyType(_PX4_MODES),
    mode_requests=MappingProxyType(_PX4_REQUESTS),
    set_mode_params=lambda c: (float(ModeFlag.CUSTOM_MODE_ENABLED), *map(float, px4_main_sub(c))),
    custom_mode_from_params=lambda p1, p2, p3: px4_custom_mode(int(p2), int(p3)),
    sub_mode_mask=0xFF << 24,
    takeoff_mode=None,
    takeoff_modes=frozenset({Mode.TAKEOFF, Mode.HOLD}),  # PX4 loiters once the take-off height is reached
    takeoff_altitude_param="MIS_TAKEOFF_ALT",
    arm_mode=None,
    offboard_needs_prestream=True,
    velocity_type_mask=TYPE_MASK_VELOCITY_YAW,
    param_encoding_capability=ProtocolCapability.PARAM_ENCODE_BYTEWISE,
)

ARDUPILOT = FlavourTable(
    flavour=Flavour.ARDUPILOT,
    autopilot=MavAutopilot.ARDUPILOTMEGA,
    modes=MappingProxyType(_ARDUCOPTER_MODES),
    mode_requests=MappingProxyType(_ARDUCOPTER_REQUESTS),
    set_mode_params=lambda c: (float(ModeFlag.CUSTOM_MODE_ENABLED), float(c), 0.0),
    custom_mode_from_params=lambda p1, p2, p3: int(p2),
    sub_mode_mask=0,
    takeoff_mode=Mode.OFFBOARD,          # NAV_TAKEOFF only in GUIDED, armed, on the ground
    takeoff_modes=frozenset({Mode.OFFBOARD}),
    takeoff_altitude_param=None,         # param7 is the height above home
    arm_mode=Mode.OFFBOARD,              # arm in GUIDED so the take-off can follow
    offboard_needs_prestream=False,
    velocity_type_mask=TYPE_MASK_VELOCITY_YAW,
    param_encoding_capability=ProtocolCapability.PARAM_ENCODE_C_CAST,
)

FLAVOURS: Mapping[Flavour, FlavourTable] = MappingProxyType({Flavour.PX4: PX4, Flavour.ARDUPILOT: ARDUPILOT})
_BY_AUTOPILOT = {table.autopilot: table for table in FLAVOURS.values()}


def table_for_autopilot(autopilot: int) -> FlavourTable | None:
    """The flavour table of a heartbeat's `autopilot` field, or None for one we do not fly."""
    return _BY_AUTOPILOT.get(autopilot)
