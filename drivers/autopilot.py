"""The autopilot port: what the service needs from a flight controller, whatever speaks to it.

Backends (pymavlink, mavsdk, in-memory fake) implement `AutopilotLink`; the service depends only on this
module. Everything here is in the local ENU frame; conversion to NED lives in the MAVLink backends.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Protocol

from pacnav_onboard.core.messages import OwnState, VelocityCommand


class Flavour(enum.Enum):
    UNKNOWN = "unknown"
    PX4 = "px4"
    ARDUPILOT = "ardupilot"


class Mode(enum.Enum):
    """Flight modes the service distinguishes; each backend maps its autopilot's modes onto these."""

    UNKNOWN = "unknown"
    MANUAL = "manual"        # any pilot-flown mode (manual, stabilize, altitude, position, acro…)
    HOLD = "hold"            # PX4 Hold/Loiter, ArduPilot Loiter/Brake/PosHold
    TAKEOFF = "takeoff"
    OFFBOARD = "offboard"    # PX4 Offboard, ArduPilot Guided: the companion commands
    LAND = "land"
    RTL = "rtl"
    MISSION = "mission"
    OTHER = "other"


@dataclass(frozen=True, eq=False)
class AutopilotStatus:
    """Latest view of the autopilot. `state` is None until a local position has been received;
    `link_up` is false once the autopilot has been silent for the configured timeout."""

    t_s: float
    link_up: bool
    flavour: Flavour
    system_id: int
    armed: bool
    in_air: bool
    mode: Mode
    state: OwnState | None
    mode_changed_externally: bool = False
    packets_rejected: int = 0
    #: how long no setpoint had gone out when the vehicle was last seen leaving OFFBOARD/GUIDED (None:
    #: it has not left, or the service asked for a mode since); the supervisor tells our own gap by it
    offboard_left_after_gap_s: float | None = None


class AutopilotLink(Protocol):
    """One autopilot connection. Used as an async context manager that owns its I/O tasks."""

    async def __aenter__(self) -> AutopilotLink: ...

    async def __aexit__(self, *exc) -> None: ...

    def status(self) -> AutopilotStatus:
        """Latest status; never blocks."""
        ...

    def send_heartbeat(self) -> None:
        """Send the companion heartbeat; called from the control loop (1 Hz)."""
        ...

    def send_velocity(self, command: VelocityCommand) -> None:
        """Send one velocity setpoint with explicit yaw; called from the control loop each tick."""
        ...

    async def arm(self) -> None: ...

    async def takeoff(self, altitude_m: float) -> None: ...

    async def start_offboard(self) -> None:
        """Enter the companion-controlled mode (PX4 OFFBOARD, ArduPilot GUIDED). The caller must
        already be streaming setpoints (PX4 refuses otherwise)."""
        ...

    async def hold(self) -> None: ...

    async def land(self) -> None: ...


class AutopilotCommandError(RuntimeError):
    """A command the autopilot refused, did not acknowledge, or that cannot be sent in the link's
    current state (link down, no fresh state, no setpoint stream); the message says which."""


class CommandUnanswered(AutopilotCommandError):
    """No acknowledgement after every try. Unlike a refusal, the autopilot may have acted on it: on a
    lossy or overloaded link the answer can be lost or arrive after the last wait."""
