"""An in-memory `AutopilotLink`: a kinematic vehicle behind the same session logic as the MAVLink
backends, on an injected clock, for service tests.

The link side is the real `AutopilotSession` (link supervision, mode ownership, the offboard rules,
frames), so a service tested against the fake meets the behaviour it will meet over MAVLink. The vehicle
side executes the session's commands and setpoints exactly as messages would carry them: velocity is
followed at once (no lag), take-off climbs and landing descends at fixed rates, and the failsafes are
the real ones (PX4: OFFBOARD refused without a 1 s setpoint stream, Hold after `offboard_loss_s`
without setpoints; ArduPilot: a GUIDED velocity expires after `guided_timeout_s`). Time only moves when
the clock does; the vehicle is advanced lazily, event by event, whenever the link is used.

Tests script it (`drop_link`, `restore_link`, `set_mode_externally`, `inject_malformed`,
`inject_foreign`, `place`) and inspect it (`vehicle_mode`, `vehicle_position_enu_m`, `commands`,
`setpoints`, `events`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from pacnav_onboard.service.clock import Clock, SystemClock
from pacnav_onboard.core.messages import VelocityCommand
from pacnav_onboard.config.settings import AutopilotSettings

from drivers.autopilot import AutopilotCommandError, AutopilotStatus, Flavour, Mode
from drivers.frames import ned_to_enu, enu_to_ned, yaw_enu_to_ned, yaw_ned_to_enu
from drivers.mavlink_session import (
    AttitudeNed,
    AutopilotSession,
    CommandLong,
    ExtendedSysState,
    Heartbeat,
    LocalPositionNed,
    ParamSet,
    PositionTargetLocalNed,
)
from drivers.mavlink_tables import FLAVOURS, LandedState, MavCmd, MavResult, MavState, MavType, ModeFlag

_AUTOPILOT_COMPONENT = 1
_STREAM_GAP_S = 0.5


@dataclass(frozen=True)
class RecordedCommand:
    """A command that reached the vehicle: e.g. ("DO_SET_MODE", "offboard", "ACCEPTED")."""

    t_s: float
    name: str
    argument: str
    result: str


@dataclass
class _Vehicle:
    """The in-memory autopilot and airframe (local ENU, SI units)."""

    flavour: Flavour
    t_s: float
    offboard_loss_s: float
    guided_timeout_s: float
    climb_m_s: float
    land_m_s: float
    disarm_after_touchdown_s: float
    position_enu_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    yaw_rad: float = 0.0
    armed: bool = False
    custom_mode: int = 0
    takeoff_up_m: float | None = None
    takeoff_param_m: float = 2.5
    velocity_sp_enu_m_s: np.ndarray | None = None
    last_setpoint_s: float = -math.inf
    stream_start_s: float = -math.inf
    touchdown_s: float | None = None
    events: list[tuple[float, str]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.table = FLAVOURS[self.flavour]
        self.custom_mode = self.table.custom_mode_for(Mode.HOLD if self.flavour is Flavour.PX4 else Mode.MANUAL)

    @property
    def mode(self) -> Mode:
        return self.table.mode_of(self.custom_mode)

    @property
    def airborne(self) -> bool:
        return self.position_enu_m[2] > 1e-6

    def set_mode(self, mode: Mode, why: str) -> None:
        self.events.append((self.t_s, f"mode {self.mode.value} -> {mode.value} ({why})"))
        self.custom_mode = self.table.custom_mode_for(mode)
        if mode is not Mode.TAKEOFF and (self.flavour is Flavour.PX4 or mode is not Mode.OFFBOARD):
            self.takeoff_up_m = None

    # -- inputs --------------------------------------------------------------------------------------

    def command(self, cmd: CommandLong) -> MavResult:
        p = cmd.params
        if cmd.command == MavCmd.COMPONENT_ARM_DISARM:
            if p[0] != 1.0:
                if self.airborne:
                    return MavResult.DENIED
                self.armed = False
                return MavResult.ACCEPTED
            self.armed = True
            self.events.append((self.t_s, "armed"))
            return MavResult.ACCEPTED
        if cmd.command == MavCmd.NAV_TAKEOFF:
            if not self.armed or self.airborne:
                return MavResult.DENIED
            if self.flavour is Flavour.PX4:
                self.set_mode(Mode.TAKEOFF, "NAV_TAKEOFF")
                self.takeoff_up_m = self.takeoff_param_m
            elif self.mode is Mode.OFFBOARD and p[6] > 0:
                self.takeoff_up_m = p[6]
            else:
                return MavResult.FAILED
            return MavResult.ACCEPTED
        if cmd.command == MavCmd.DO_SET_MODE:
            mode = self.table.mode_of(self.table.custom_mode_from_params(*p[:3]))
            if (mode is Mode.OFFBOARD and self.table.offboard_needs_prestream and self.mode is not Mode.OFFBOARD
                    and not (self.t_s - self.last_setpoint_s <= _STREAM_GAP_S
                             and self.t_s - self.stream_start_s >= 1.0)):
                return MavResult.DENIED
            self.set_mode(mode, "commanded")
            return MavResult.ACCEPTED
        return MavResult.UNSUPPORTED

    def param_set(self, param: ParamSet) -> None:
        self.takeoff_param_m = param.value

    def setpoint(self, sp: PositionTargetLocalNed) -> None:
        if self.t_s - self.last_setpoint_s > _STREAM_GAP_S:
            self.stream_start_s = self.t_s
        self.last_setpoint_s = self.t_s
        self.velocity_sp_enu_m_s = ned_to_enu(sp.velocity_ned_m_s)
        self.yaw_rad = yaw_ned_to_enu(sp.yaw_ned_rad) if self.mode is Mode.OFFBOARD else self.yaw_rad

    # -- time ----------------------------------------------------------------------------------------

    def _velocity(self) -> np.ndarray:
        if not self.armed:
            return np.zeros(3)
        if self.takeoff_up_m is not None:
            return np.array([0.0, 0.0, self.climb_m_s])
        mode = self.mode
        if mode is Mode.LAND and self.airborne:
            return np.array([0.0, 0.0, -self.land_m_s])
        if mode is Mode.OFFBOARD and self.velocity_sp_enu_m_s is not None:
            if self.flavour is Flavour.PX4 or self.airborne:
                return self.velocity_sp_enu_m_s.copy()
        return np.zeros(3)

    def _next_event(self, velocity: np.ndarray) -> tuple[float, str] | None:
        mode, candidates = self.mode, []
        if self.armed and mode is Mode.OFFBOARD:
            if self.flavour is Flavour.PX4:
                candidates.append((self.last_setpoint_s + self.offboard_loss_s, "offboard lost"))
            elif self.velocity_sp_enu_m_s is not None:
                candidates.append((self.last_setpoint_s + self.guided_timeout_s, "guided expired"))
        if self.takeoff_up_m is not None:
            candidates.append((self.t_s + max(0.0, self.takeoff_up_m - self.position_enu_m[2]) / self.climb_m_s,
                               "take-off complete"))
        if velocity[2] < 0:
            candidates.append((self.t_s + self.position_enu_m[2] / -velocity[2], "touchdown"))
        if self.armed and self.touchdown_s is not None:
            candidates.append((self.touchdown_s + self.disarm_after_touchdown_s, "disarm"))
        return min(candidates) if candidates else None

    def advance(self, t_s: float) -> None:
        """Integrate to `t_s`, stopping at each event (failsafe, take-off done, touchdown) on the way."""
        while self.t_s < t_s:
            velocity = self._velocity()
            event = self._next_event(velocity)
            until_s = t_s if event is None else min(t_s, max(event[0], self.t_s))
            self.position_enu_m = self.position_enu_m + velocity * (until_s - self.t_s)
            self.position_enu_m[2] = max(0.0, self.position_enu_m[2])
            self.t_s = until_s
            if event is not None and event[0] <= t_s:
                self._apply(event[1])

    def _apply(self, event: str) -> None:
        self.events.append((self.t_s, event))
        if event == "offboard lost":
            self.set_mode(Mode.HOLD, "offboard setpoints lost")
        elif event == "guided expired":
            self.velocity_sp_enu_m_s = None
        elif event == "take-off complete":
            self.position_enu_m[2] = self.takeoff_up_m
            self.takeoff_up_m = None
            if self.flavour is Flavour.PX4:
                self.custom_mode = self.table.custom_mode_for(Mode.HOLD)
        elif event == "touchdown":
            self.position_enu_m[2] = 0.0
            self.touchdown_s = self.t_s
        elif event == "disarm":
            self.armed, self.touchdown_s = False, None

    # -- outputs -------------------------------------------------------------------------------------

    def heartbeat(self) -> Heartbeat:
        base = ModeFlag.CUSTOM_MODE_ENABLED | (ModeFlag.SAFETY_ARMED if self.armed else 0)
        return Heartbeat(MavType.QUADROTOR, self.table.autopilot, int(base), self.custom_mode,
                         MavState.ACTIVE if self.armed else MavState.STANDBY)

    def local_position(self) -> LocalPositionNed:
        velocity = self._velocity()
        return LocalPositionNed(tuple(enu_to_ned(self.position_enu_m)), tuple(enu_to_ned(velocity)))

    def landed_state(self) -> LandedState:
        if self.takeoff_up_m is not None and self.armed:
            return LandedState.TAKEOFF
        if not self.airborne:
            return LandedState.ON_GROUND
        return LandedState.LANDING if self.mode is Mode.LAND else LandedState.IN_AIR


class FakeAutopilot:
    """`AutopilotLink` with an in-memory vehicle. `clock` is a `pacnav_onboard.service.clock.Clock` (a
    `FakeClock` in service tests); nothing happens between calls except the clock moving."""

    def __init__(self, settings: AutopilotSettings = AutopilotSettings(), *, flavour: Flavour = Flavour.PX4,
                 system_id: int = 1, clock: Clock | None = None, offboard_loss_s: float = 1.0,
                 guided_timeout_s: float = 3.0, climb_m_s: float = 1.0, land_m_s: float = 0.7,
                 disarm_after_touchdown_s: float = 0.5) -> None:
        self.settings = settings
        self.clock = clock or SystemClock()
        self.system_id = system_id
        self._session = AutopilotSession(settings, poll_gap_s=math.inf)   # it reads everything at once
        self._vehicle = _Vehicle(flavour, self.clock.time(), offboard_loss_s, guided_timeout_s, climb_m_s, land_m_s,
                                 disarm_after_touchdown_s)
        self._link_dropped = False
        self.commands: list[RecordedCommand] = []
        self.setpoints: list[tuple[float, VelocityCommand]] = []
        self.heartbeats_sent = 0

    async def __aenter__(self) -> FakeAutopilot:
        return self

    async def __aexit__(self, *exc) -> None:
        return None

    # -- scripting and inspection --------------------------------------------------------------------

    def drop_link(self) -> None:
        """The cable is cut: nothing reaches the vehicle, nothing comes back."""
        self._vehicle.advance(self.clock.time())
        self._link_dropped = True

    def restore_link(self) -> None:
        self._sync()
        self._link_dropped = False

    def set_mode_externally(self, mode: Mode) -> None:
        """A pilot or ground station switches the vehicle's mode."""
        self._sync()
        self._vehicle.set_mode(mode, "external")

    def inject_malformed(self, count: int = 1) -> None:
        for _ in range(count):
            self._session.reject()

    def inject_foreign(self, system_id: int) -> None:
        """A heartbeat from another vehicle on the same link."""
        hb = self._vehicle.heartbeat()
        self._session.receive(system_id, _AUTOPILOT_COMPONENT, hb, self.clock.time())

    def place(self, position_enu_m, yaw_rad: float = 0.0) -> None:
        """Put the vehicle somewhere (its local frame)."""
        self._sync()
        self._vehicle.position_enu_m = np.asarray(position_enu_m, dtype=float).copy()
        self._vehicle.yaw_rad = float(yaw_rad)

    @property
    def vehicle_mode(self) -> Mode:
        self._sync()
        return self._vehicle.mode

    @property
    def vehicle_armed(self) -> bool:
        self._sync()
        return self._vehicle.armed

    @property
    def vehicle_position_enu_m(self) -> np.ndarray:
        self._sync()
        return self._vehicle.position_enu_m.copy()

    @property
    def events(self) -> list[tuple[float, str]]:
        """What the vehicle did and when (clock.time() seconds)."""
        self._sync()
        return list(self._vehicle.events)

    # -- the link ------------------------------------------------------------------------------------

    def _sync(self) -> float:
        now_s = self.clock.time()
        vehicle = self._vehicle
        vehicle.advance(now_s)
        if not self._link_dropped:
            session = self._session
            session.receive(self.system_id, _AUTOPILOT_COMPONENT, vehicle.heartbeat(), now_s)
            session.receive(self.system_id, _AUTOPILOT_COMPONENT, AttitudeNed(yaw_enu_to_ned(vehicle.yaw_rad)), now_s)
            session.receive(self.system_id, _AUTOPILOT_COMPONENT, vehicle.local_position(), now_s)
            session.receive(self.system_id, _AUTOPILOT_COMPONENT, ExtendedSysState(vehicle.landed_state()), now_s)
        self._session.poll(now_s)
        return now_s

    def status(self) -> AutopilotStatus:
        return self._session.status(self._sync())

    def send_heartbeat(self) -> None:
        self.heartbeats_sent += 1

    def send_velocity(self, command: VelocityCommand) -> None:
        now_s = self._sync()
        target = self._session.setpoint(command, now_s)
        if target is None:
            return
        self.setpoints.append((now_s, command))
        if not self._link_dropped:
            self._vehicle.setpoint(target)

    def _send(self, command: CommandLong, argument: str = "") -> None:
        now_s = self._sync()
        name = MavCmd(command.command).name
        if self._link_dropped:
            raise AutopilotCommandError(f"{name}: no acknowledgement")
        result = self._vehicle.command(command)
        self.commands.append(RecordedCommand(now_s, name, argument, MavResult(result).name))
        if result != MavResult.ACCEPTED:
            raise AutopilotCommandError(f"{name} refused: {MavResult(result).name}")
        self._sync()

    def _table(self):
        table = self._session.table
        if table is None or not self._session.link_up:
            raise AutopilotCommandError("autopilot link is down")
        return table

    def _mode(self, mode: Mode) -> None:
        try:
            self._send(self._session.mode_command(mode, self.clock.time()), mode.value)
        except AutopilotCommandError:
            self._session.command_failed()
            raise

    async def arm(self) -> None:
        self._sync()
        table = self._table()
        if table.arm_mode is not None and self._session.mode is not table.arm_mode:
            self._mode(table.arm_mode)
        self._send(self._session.arm_command())

    async def takeoff(self, altitude_m: float) -> None:
        self._sync()
        table = self._table()
        if table.takeoff_mode is not None and self._session.mode is not table.takeoff_mode:
            self._mode(table.takeoff_mode)
        param = self._session.takeoff_altitude_param(altitude_m)
        if param is not None and not self._link_dropped:
            self._vehicle.param_set(param)
        try:
            self._send(self._session.takeoff_command(altitude_m, self.clock.time()), f"{altitude_m:g} m")
        except AutopilotCommandError:
            self._session.command_failed()
            raise

    async def start_offboard(self) -> None:
        deadline_s = self.clock.now() + self.settings.offboard_prestream_s + 1.0
        while (blocker := self._session.offboard_blocker(self._sync())) is not None:
            if self.clock.now() > deadline_s:
                raise AutopilotCommandError(f"offboard refused locally: {blocker}")
            await self.clock.sleep_until(self.clock.now() + 0.05)
        self._mode(Mode.OFFBOARD)

    async def hold(self) -> None:
        self._sync()
        self._mode(Mode.HOLD)

    async def land(self) -> None:
        self._sync()
        self._mode(Mode.LAND)
