"""Sans-I/O MAVLink session with one autopilot: decoded messages in, status and link events out,
commands in, message descriptions out (the h11 pattern).

Time is always passed in (`now_s`), nothing here reads a clock, opens a socket or sleeps, so link loss,
foreign mode changes and the offboard rules are tested without a network. The backends only move
bytes and wait for acknowledgements: `pymavlink_link` feeds it pymavlink messages, `mavsdk_link`
MAVSDK telemetry. The session speaks NED/FRD on its MAVLink side and ENU on the service side; the
conversion is `drivers.frames`.

One module of about 400 lines: link supervision, mode ownership and the offboard rules read and write
the same session state on every message.
"""

from __future__ import annotations

import collections
import enum
import math
import random
from dataclasses import dataclass

import numpy as np

from pacnav_onboard.core.messages import OwnState, VelocityCommand
from pacnav_onboard.config.settings import AutopilotSettings

from .autopilot import AutopilotCommandError, AutopilotStatus, Flavour, Mode
from .frames import enu_to_ned, ned_to_enu, yaw_enu_to_ned, yaw_ned_to_enu
from .mavlink_tables import (
    FLAVOURS,
    FlavourTable,
    LandedState,
    MavAutopilot,
    MavCmd,
    MavFrame,
    MavState,
    MavType,
    ModeFlag,
    ParamType,
    table_for_autopilot,
)

# ---------------------------------------------------------------------------------------------------
# Messages in (already decoded and stripped to what the session needs)


@dataclass(frozen=True)
class Heartbeat:
    mav_type: int
    autopilot: int
    base_mode: int
    custom_mode: int
    system_status: int


@dataclass(frozen=True)
class LocalPositionNed:
    position_ned_m: tuple[float, float, float]
    velocity_ned_m_s: tuple[float, float, float]


@dataclass(frozen=True)
class AttitudeNed:
    yaw_ned_rad: float


@dataclass(frozen=True)
class ExtendedSysState:
    landed_state: int


@dataclass(frozen=True)
class CommandAck:
    command: int
    result: int


@dataclass(frozen=True)
class ParamValue:
    name: str
    value: float


Inbound = Heartbeat | LocalPositionNed | AttitudeNed | ExtendedSysState | CommandAck | ParamValue

# ---------------------------------------------------------------------------------------------------
# Messages out


@dataclass(frozen=True)
class CompanionHeartbeat:
    mav_type: int = MavType.ONBOARD_CONTROLLER
    autopilot: int = MavAutopilot.INVALID
    base_mode: int = 0
    custom_mode: int = 0
    system_status: int = MavState.ACTIVE


@dataclass(frozen=True)
class CommandLong:
    target_system: int
    target_component: int
    command: int
    params: tuple[float, float, float, float, float, float, float]


@dataclass(frozen=True)
class ParamSet:
    target_system: int
    target_component: int
    name: str
    value: float
    param_type: int


@dataclass(frozen=True)
class PositionTargetLocalNed:
    target_system: int
    target_component: int
    frame: int
    type_mask: int
    velocity_ned_m_s: tuple[float, float, float]
    yaw_ned_rad: float


class LinkEvent(enum.Enum):
    UP = "up"
    LOST = "lost"


@dataclass(frozen=True)
class Received:
    """What the session made of one message: `accepted` is False for ignored and rejected ones."""

    accepted: bool
    event: LinkEvent | None = None


# ---------------------------------------------------------------------------------------------------
# Reconnect pacing (connection strings: pacnav_onboard/config/endpoints.py)


def reconnect_delay_s(attempt: int, max_s: float, rng: random.Random) -> float:
    """Exponential backoff from 0.5 s, capped at `max_s`, with jitter in [50 %, 100 %] so a swarm of
    companions that lost their autopilots together does not retry in lock-step."""
    return min(max_s, 0.5 * 2.0 ** max(attempt, 0)) * rng.uniform(0.5, 1.0)


#: a failsafe's mode change is seen at most this long after our setpoint gap ended (heartbeats at 1 Hz,
#: two of them lost); a gap further back did not cause it
GAP_SEEN_WITHIN_S = 3.0

# ---------------------------------------------------------------------------------------------------


class AutopilotSession:
    """State of one companion↔autopilot link.

    Link supervision: the link is up from the first autopilot heartbeat until `heartbeat_timeout_s`
    passes without any valid frame of the bound autopilot (`poll`): its position and attitude arrive at
    20-50 Hz, so a lossy radio that drops heartbeats now and then does not flap the link, while a
    silent autopilot is still found out after the timeout. On loss the state stops counting as fresh
    and every mode expectation is dropped: setpoints are withheld until a new local position arrives
    after the link is back, and offboard is never re-entered by the session itself.

    Mode ownership: each mode request records the modes that may follow it (its flavour's table). A
    heartbeat showing another mode while armed means someone else (pilot, ground station, an autopilot
    failsafe) took over: `mode_changed_externally` is set and setpoints are withheld until the service
    asks for a mode again. Leaving OFFBOARD while our own setpoints had been missing for the autopilot's
    loss timeout (`offboard_loss_timeout_s`) is told apart: the gap is reported (`offboard_left_after_gap_s`) and the flag is
    not set, so the supervisor decides whether to take the vehicle back (docs/mavlink.md).
    """

    def __init__(self, settings: AutopilotSettings, *, state_max_age_s: float = 1.0,
                 stream_gap_s: float = 0.5, mode_grace_s: float = 3.0, poll_gap_s: float = 0.5) -> None:
        self._settings = settings
        self._state_max_age_s = state_max_age_s
        self._stream_gap_s = stream_gap_s      # PX4 counts a stream as broken below 2 Hz
        self._mode_grace_s = mode_grace_s      # time a requested mode may take to show up
        self._poll_gap_s = poll_gap_s          # polls further apart than this: we were not listening
        self._last_poll_s = -math.inf
        self._configured = FLAVOURS.get(Flavour(settings.flavour)) if settings.flavour != "auto" else None
        self.table: FlavourTable | None = self._configured
        self.system_id = settings.system_id
        self.component_id = 0
        self.packets_rejected = 0
        self.rejected_by_reason: collections.Counter[str] = collections.Counter()
        self.ignored = 0                     # frames of our vehicle's other components (camera, gimbal…)
        self._link_up = False
        self._last_heard_s = -math.inf     # last valid frame of the bound autopilot
        self._left_offboard_gap_s: float | None = None
        self._gaps: collections.deque[tuple[float, float]] = collections.deque(maxlen=8)   # (end, length)
        self._armed = False
        self._mode = Mode.UNKNOWN
        self._landed_state: int | None = None
        self._yaw_ned_rad = 0.0
        self._state: OwnState | None = None
        self._state_fresh = False
        self._expected: frozenset[Mode] | None = None
        self._pending: tuple[frozenset[Mode], float] | None = None
        self._requested: frozenset[Mode] | None = None     # the modes of the latest request
        self._external = False
        self._stream_start_s = -math.inf
        self._last_setpoint_s = -math.inf

    # -- input ---------------------------------------------------------------------------------------

    def receive(self, system_id: int, component_id: int, message: Inbound | None, now_s: float) -> Received:
        """Account for one well-formed message from (system_id, component_id); None stands for a type
        the session does not use, which still counts if it comes from a foreign system."""
        if isinstance(message, Heartbeat) and message.autopilot != MavAutopilot.INVALID and self._locks_on(
                system_id, component_id, message):
            return Received(True, self._on_heartbeat(message, now_s))
        if self.system_id and system_id != self.system_id:
            self.reject("foreign_system")    # another vehicle's (or a ground station's) traffic
            return Received(False)
        if not self.component_id or component_id != self.component_id:
            self.ignored += 1                # other components of our vehicle, or no autopilot yet
            return Received(False)
        if self._link_up:
            self._last_heard_s = now_s       # any valid frame of the autopilot proves the link alive
        if isinstance(message, LocalPositionNed):
            if not np.all(np.isfinite(message.position_ned_m + message.velocity_ned_m_s)):
                self.reject("non_finite")
                return Received(False)
            self._on_position(message, now_s)
        elif isinstance(message, AttitudeNed):
            self._yaw_ned_rad = message.yaw_ned_rad
        elif isinstance(message, ExtendedSysState):
            self._landed_state = message.landed_state
        return Received(not isinstance(message, Heartbeat))

    def reject(self, reason: str = "malformed") -> None:
        """Count a packet dropped: `malformed` (bad CRC, bad framing), `truncated`, `signature`,
        `foreign_system`, `non_finite`."""
        self.packets_rejected += 1
        self.rejected_by_reason[reason] += 1

    def poll(self, now_s: float) -> LinkEvent | None:
        """Supervise the link; returns LOST once when the autopilot has been silent for the timeout.

        Silence is only judged over time we were listening: after a gap between polls (the event loop
        itself stalled) the backlog of received packets is read first, so our own stall does not pass
        for the autopilot's."""
        listening = now_s - self._last_poll_s <= self._poll_gap_s
        self._last_poll_s = now_s
        if listening and self._link_up and now_s - self._last_heard_s > self._settings.heartbeat_timeout_s:
            self._link_up = False
            self._state_fresh = False
            self._expected = None
            self._pending = None
            self._stream_start_s = -math.inf
            return LinkEvent.LOST
        return None

    def _locks_on(self, system_id: int, component_id: int, hb: Heartbeat) -> bool:
        if self.component_id:
            return (system_id, component_id) == (self.system_id, self.component_id)
        if self.system_id and system_id != self.system_id:
            return False
        table = self._configured or table_for_autopilot(hb.autopilot)
        if table is None:
            return False
        self.system_id, self.component_id, self.table = system_id, component_id, table
        return True

    def _on_heartbeat(self, hb: Heartbeat, now_s: float) -> LinkEvent | None:
        assert self.table is not None
        self._last_heard_s = now_s
        self._armed = bool(hb.base_mode & ModeFlag.SAFETY_ARMED)
        previous = self._mode
        self._mode = self.table.mode_of(hb.custom_mode) if hb.base_mode & ModeFlag.CUSTOM_MODE_ENABLED else Mode.OTHER
        if self._mode is Mode.OFFBOARD:
            self._left_offboard_gap_s = None
        elif previous is Mode.OFFBOARD:
            self._left_offboard_gap_s = self._recent_gap_s(now_s)
        self._supervise_mode(now_s)
        if not self._link_up:
            self._link_up = True
            return LinkEvent.UP
        return None

    def _supervise_mode(self, now_s: float) -> None:
        if self._pending is not None:
            modes, deadline_s = self._pending
            if self._mode in modes:
                self._expected, self._pending = modes, None
                return
            if now_s <= deadline_s:
                return
            self._pending = None
        if not self._armed:
            self._expected = None            # on the ground nobody is being fought
        elif self._expected is not None and self._mode not in self._expected:
            # left our mode while we were streaming: someone else's choice; during our own gap the
            # supervisor judges (the autopilot's setpoint-loss failsafe is the likely cause)
            self._external = not self._own_gap()
            self._expected = None

    def _recent_gap_s(self, now_s: float) -> float:
        """The longest gap in our setpoints that is still going on or ended within `GAP_SEEN_WITHIN_S`:
        the heartbeat that shows a failsafe's mode change may come after our stream resumed (a lost
        heartbeat, or a backlog read after our own loop stalled, its older heartbeats still offboard)."""
        ended = [length for end_s, length in self._gaps if now_s - end_s <= GAP_SEEN_WITHIN_S]
        return max([now_s - self._last_setpoint_s, *ended])

    def _own_gap(self) -> bool:
        gap_s = self._left_offboard_gap_s
        return gap_s is not None and gap_s >= self._settings.offboard_loss_timeout_s

    def _on_position(self, msg: LocalPositionNed, now_s: float) -> None:
        self._state = OwnState(now_s, ned_to_enu(msg.position_ned_m), ned_to_enu(msg.velocity_ned_m_s),
                               yaw_ned_to_enu(self._yaw_ned_rad))
        self._state_fresh = self._link_up

    # -- output --------------------------------------------------------------------------------------

    @property
    def link_up(self) -> bool:
        return self._link_up

    @property
    def mode(self) -> Mode:
        return self._mode

    def status(self, now_s: float) -> AutopilotStatus:
        table = self.table
        return AutopilotStatus(
            t_s=now_s, link_up=self._link_up, flavour=table.flavour if table else Flavour.UNKNOWN,
            system_id=self.system_id, armed=self._armed, in_air=self._in_air(), mode=self._mode,
            state=self._state, mode_changed_externally=self._external, packets_rejected=self.packets_rejected,
            offboard_left_after_gap_s=self._left_offboard_gap_s)

    def _in_air(self) -> bool:
        if self._landed_state is not None:
            return self._landed_state in (LandedState.IN_AIR, LandedState.TAKEOFF, LandedState.LANDING)
        return self._armed and self._state is not None and self._state.position_enu_m[2] > 0.3

    def state_is_fresh(self, now_s: float) -> bool:
        """A local position arrived since the link came (back) up, and recently."""
        return (self._link_up and self._state_fresh and self._state is not None
                and now_s - self._state.t_s <= self._state_max_age_s)

    def heartbeat(self) -> CompanionHeartbeat:
        return CompanionHeartbeat()

    def setpoint(self, command: VelocityCommand, now_s: float) -> PositionTargetLocalNed | None:
        """The setpoint to send for `command`, or None while it must be withheld (link down, no fresh
        state, someone else has the vehicle). Sent setpoints count towards the offboard pre-stream."""
        if self.table is None or not self.state_is_fresh(now_s) or self._external:
            return None
        velocity = enu_to_ned(command.velocity_enu_m_s)
        if not (np.all(np.isfinite(velocity)) and math.isfinite(command.yaw_rad)):
            return None                      # ArduPilot stops on non-finite values; never send them
        if now_s - self._last_setpoint_s > self._stream_gap_s:
            self._stream_start_s = now_s
        if now_s - self._last_setpoint_s > self._stream_gap_s and self._last_setpoint_s > -math.inf:
            self._gaps.append((now_s, now_s - self._last_setpoint_s))
        self._last_setpoint_s = now_s
        return PositionTargetLocalNed(
            self.system_id, self.component_id, MavFrame.LOCAL_NED, self.table.velocity_type_mask,
            tuple(float(v) for v in velocity), yaw_enu_to_ned(command.yaw_rad))

    def streamed_s(self, now_s: float) -> float:
        """How long setpoints have been streaming without a gap (0 when not streaming now)."""
        if now_s - self._last_setpoint_s > self._stream_gap_s:
            return 0.0
        return now_s - self._stream_start_s

    def offboard_blocker(self, now_s: float) -> str | None:
        """Why offboard may not be entered now, or None. Clears a foreign-mode flag: asking for offboard
        is the service deciding to take the vehicle back, and setpoints must flow for the pre-stream."""
        self._external = False
        if self.table is None or not self._link_up:
            return "autopilot link is down"
        if not self.state_is_fresh(now_s):
            return "no fresh local position since the link came up"
        if self.table.offboard_needs_prestream and self.streamed_s(now_s) < self._settings.offboard_prestream_s:
            return (f"setpoints streamed for {self.streamed_s(now_s):.2f} s, "
                    f"{self._settings.offboard_prestream_s:.2f} s needed before OFFBOARD")
        return None

    def _table(self) -> FlavourTable:
        if self.table is None or not self._link_up:
            raise AutopilotCommandError("autopilot link is down")
        return self.table

    def _command(self, command: int, *params: float) -> CommandLong:
        padded = (tuple(float(p) for p in params) + (0.0,) * 7)[:7]
        return CommandLong(self.system_id, self.component_id, int(command), padded)  # type: ignore[arg-type]

    def expect_modes(self, modes: frozenset[Mode], now_s: float) -> None:
        """A request that leads to one of `modes` is on its way (backends whose library sends the
        command itself call this; the command builders below call it for theirs)."""
        self._external = False
        self._left_offboard_gap_s = None
        self._requested = modes
        self._pending = (modes, now_s + self._mode_grace_s)

    def mode_command(self, mode: Mode, now_s: float) -> CommandLong:
        """DO_SET_MODE for `mode`; from now on that mode is ours."""
        table = self._table()
        self.expect_modes(frozenset({mode}), now_s)
        return self._command(MavCmd.DO_SET_MODE, *table.set_mode_params(table.custom_mode_for(mode)))

    def arm_command(self) -> CommandLong:
        self._table()
        return self._command(MavCmd.COMPONENT_ARM_DISARM, 1.0)

    def takeoff_altitude_param(self, altitude_m: float) -> ParamSet | None:
        """PX4 takes the relative take-off height from a parameter (NAV_TAKEOFF's param7 is AMSL)."""
        table = self._table()
        if table.takeoff_altitude_param is None:
            return None
        return ParamSet(self.system_id, self.component_id, table.takeoff_altitude_param, float(altitude_m),
                        ParamType.REAL32)

    def takeoff_command(self, altitude_m: float, now_s: float) -> CommandLong:
        table = self._table()
        self.expect_modes(table.takeoff_modes, now_s)
        nan = math.nan
        if table.takeoff_altitude_param is not None:
            return self._command(MavCmd.NAV_TAKEOFF, nan, 0.0, 0.0, nan, nan, nan, nan)
        return self._command(MavCmd.NAV_TAKEOFF, 0.0, 0.0, 0.0, nan, 0.0, 0.0, float(altitude_m))

    def message_interval_command(self, message_id: int, rate_hz: float) -> CommandLong:
        self._table()
        return self._command(MavCmd.SET_MESSAGE_INTERVAL, float(message_id), 1e6 / rate_hz)

    def command_failed(self) -> None:
        """A mode-affecting command was refused: its mode never becomes ours."""
        self._pending = None

    def command_unconfirmed(self, now_s: float) -> None:
        """A mode-affecting command went unacknowledged after every try, or was accepted but its mode
        not seen in time (`now_s`: when the link gave up waiting): the autopilot may have acted on it
        all the same, so its modes stay ours if they show up within the grace period from now, rather
        than being taken for someone else's change."""
        if self._requested is not None:
            self._pending = (self._requested, now_s + self._mode_grace_s)
