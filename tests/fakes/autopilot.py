"""An in-memory `AutopilotLink`: a kinematic vehicle behind the same session logic as the MAVLink
backends, on an injected clock, for service tests.

The link side is the real `AutopilotSession` (link supervision, mode ownership, the offboard rules,
frames), so a service tested against the fake meets the behaviour it will meet over MAVLink. The vehicle
side executes the session's commands and setpoints exactly as messages would carry them, under the
autopilot's own rules, the ones the MAVLink vehicle emulator follows (`sim_bridge.emulator.rules`:
OFFBOARD/GUIDED acceptance, the setpoint-loss failsafes after `COM_OF_LOSS_T` / `GUID_TIMEOUT`,
take-off, landing, disarm; `parameters` overrides the autopilot's parameters by name). Only the
airframe differs: velocity is followed at once (no lag), take-off climbs and landing descends at the
autopilot's rates. Time only moves when the clock does; the vehicle is advanced lazily, from one
instant where a rule may fire to the next, whenever the link is used.

Tests script it (`drop_link`, `restore_link`, `set_mode_externally`, `inject_malformed`,
`inject_foreign`, `place`) and inspect it (`vehicle_mode`, `vehicle_position_enu_m`, `commands`,
`setpoints`, `events`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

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
from sim_bridge.emulator import rules
from sim_bridge.emulator.parameters import Parameters

_AUTOPILOT_COMPONENT = 1
_HOME_AMSL_M = 488.0
# The autopilots' defaults, but for auto-disarm: quicker after landing, never before take-off (the
# service tests arm and wait on the ground).
_FAKE_PARAMETERS: Mapping[Flavour, Mapping[str, float]] = {
    Flavour.PX4: {"COM_DISARM_LAND": 0.5, "COM_DISARM_PRFLT": -1.0},
    Flavour.ARDUPILOT: {"DISARM_DELAY": 0},
}


@dataclass(frozen=True)
class RecordedCommand:
    """A command that reached the vehicle: e.g. ("DO_SET_MODE", "offboard", "ACCEPTED")."""

    t_s: float
    name: str
    argument: str
    result: str


class _Vehicle:
    """The in-memory autopilot (the shared rules, `sim_bridge.emulator.rules`) and a kinematic airframe
    (local ENU, SI units): velocity followed at once, take-off and landing at the autopilot's rates."""

    def __init__(self, flavour: Flavour, t_s: float, parameters: Mapping[str, float]) -> None:
        self.flavour = flavour
        self.table = FLAVOURS[flavour]
        self.t_s = t_s
        self.parameters = parameters
        self.rules = rules.boot(flavour)
        self.position_enu_m = np.zeros(3)
        self.yaw_rad = 0.0
        self.velocity_sp_enu_m_s: np.ndarray | None = None
        self.events: list[tuple[float, str]] = []

    def _apply(self, outcome: rules.Outcome) -> MavResult | None:
        before = self.rules
        self.rules = outcome.state
        for text in outcome.events:
            self.events.append((self.t_s, text))
            if text == rules.TAKEOFF_COMPLETE:
                self.position_enu_m[2] = max(self.position_enu_m[2], before.takeoff_up_m)
        return outcome.result

    def set_mode(self, mode: Mode, why: str) -> None:
        self._apply(rules.set_mode(self.rules, mode, why))

    # -- inputs --------------------------------------------------------------------------------------

    def command(self, cmd: CommandLong) -> MavResult | None:
        """The autopilot's answer, None for none (PX4's to an arm/disarm param1 it does not know)."""
        p = cmd.params
        if cmd.command == MavCmd.COMPONENT_ARM_DISARM:
            outcome = rules.arm_disarm(self.rules, p, self.t_s, self.parameters)
        elif cmd.command == MavCmd.NAV_TAKEOFF:
            outcome = rules.takeoff(self.rules, p, _HOME_AMSL_M, self.parameters, float(self.position_enu_m[2]))
        elif cmd.command == MavCmd.DO_SET_MODE:
            outcome = rules.request_mode(self.rules, int(p[0]), self.table.custom_mode_from_params(*p[:3]), self.t_s,
                                         self.parameters)
        else:
            return MavResult.UNSUPPORTED
        return self._apply(outcome)

    def param_set(self, param: ParamSet) -> None:
        self.parameters.set(param.name, param.value)

    def setpoint(self, sp: PositionTargetLocalNed) -> None:
        if not rules.accepts_setpoints(self.rules):
            return
        self.rules = rules.setpoint(self.rules, self.t_s)
        self.velocity_sp_enu_m_s = ned_to_enu(sp.velocity_ned_m_s)
        self.yaw_rad = yaw_ned_to_enu(sp.yaw_ned_rad) if self.rules.mode is Mode.OFFBOARD else self.yaw_rad

    # -- time ----------------------------------------------------------------------------------------

    def _velocity(self) -> np.ndarray:
        state = self.rules
        if not state.armed:
            return np.zeros(3)
        if state.takeoff_up_m is not None:
            return np.array([0.0, 0.0, rules.climb_speed_m_s(self.flavour, self.parameters)])
        if state.mode is Mode.LAND and self.position_enu_m[2] > 0.0:
            return np.array([0.0, 0.0, -rules.land_speed_m_s(self.flavour, self.parameters)])
        if state.mode is Mode.OFFBOARD and self.velocity_sp_enu_m_s is not None and rules.setpoint_active(state):
            if self.flavour is Flavour.PX4 or state.airborne:
                return self.velocity_sp_enu_m_s.copy()
        return np.zeros(3)

    def _next_event_s(self, velocity: np.ndarray) -> float | None:
        """When the next rule may fire (the rules' own deadlines, and the airframe reaching the take-off
        height or the ground)."""
        state, candidates = self.rules, []
        for deadline_s in (rules.failsafe_deadline_s(state, self.parameters),
                           rules.disarm_deadline_s(state, self.parameters)):
            if deadline_s is not None:
                candidates.append(deadline_s)
        if state.takeoff_up_m is not None and velocity[2] > 0:   # a take-off pending on arming does not climb
            candidates.append(self.t_s + max(0.0, state.takeoff_up_m - self.position_enu_m[2]) / velocity[2])
        if velocity[2] < 0:
            candidates.append(self.t_s + self.position_enu_m[2] / -velocity[2])
        return min(candidates) if candidates else None

    def _supervise(self) -> None:
        self._apply(rules.supervise(self.rules, self.t_s, float(self.position_enu_m[2]), float(self._velocity()[2]),
                                    self.parameters))

    def advance(self, t_s: float) -> None:
        """Integrate to `t_s`, stopping where a rule may fire (failsafe, take-off done, touchdown,
        auto-disarm) and applying the rules there."""
        self._supervise()
        while self.t_s < t_s:
            velocity = self._velocity()
            event_s = self._next_event_s(velocity)
            until_s = t_s if event_s is None else min(t_s, max(event_s, self.t_s))
            self.position_enu_m = self.position_enu_m + velocity * (until_s - self.t_s)
            self.position_enu_m[2] = max(0.0, self.position_enu_m[2])
            self.t_s = until_s
            self._supervise()

    # -- outputs -------------------------------------------------------------------------------------

    def heartbeat(self) -> Heartbeat:
        armed = self.rules.armed
        base = ModeFlag.CUSTOM_MODE_ENABLED | (ModeFlag.SAFETY_ARMED if armed else 0)
        return Heartbeat(MavType.QUADROTOR, self.table.autopilot, int(base), self.rules.custom_mode,
                         MavState.ACTIVE if armed else MavState.STANDBY)

    def local_position(self) -> LocalPositionNed:
        velocity = self._velocity()
        return LocalPositionNed(tuple(enu_to_ned(self.position_enu_m)), tuple(enu_to_ned(velocity)))

    def landed_state(self) -> LandedState:
        return rules.landed_state(self.rules)


class FakeAutopilot:
    """`AutopilotLink` with an in-memory vehicle. `clock` is a `pacnav_onboard.service.clock.Clock` (a
    `FakeClock` in service tests); nothing happens between calls except the clock moving."""

    def __init__(self, settings: AutopilotSettings = AutopilotSettings(), *, flavour: Flavour = Flavour.PX4,
                 system_id: int = 1, clock: Clock | None = None, parameters: Mapping[str, float] | None = None) -> None:
        self.settings = settings
        self.clock = clock or SystemClock()
        self.system_id = system_id
        self._session = AutopilotSession(settings, poll_gap_s=math.inf)   # it reads everything at once
        self._vehicle = _Vehicle(flavour, self.clock.time(),
                                 Parameters(flavour, system_id, {**_FAKE_PARAMETERS[flavour], **(parameters or {})}))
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
        return self._vehicle.rules.mode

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
        self.commands.append(RecordedCommand(now_s, name, argument, "none" if result is None else MavResult(result).name))
        if result is None:
            raise AutopilotCommandError(f"{name}: no acknowledgement")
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
