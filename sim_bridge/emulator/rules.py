"""The autopilot's flight rules, PX4 and ArduPilot Copter flavours, as pure state and functions.

What a flight controller decides about the vehicle, apart from how it flies: which mode and arming
requests it accepts, when the companion's setpoints count as lost and what it does then, when a
take-off starts and ends, when the vehicle has landed and when it disarms by itself. Time is passed
in; nothing here does I/O. Every function returns the new `RulesState` (and, for requests, the
MAVLink result), and the events it caused as text, so that the MAVLink vehicle emulator
(`sim_bridge.emulator.vehicle`) and the in-memory `tests.fakes.autopilot.FakeAutopilot` share one copy
of every rule and differ only in how they move the airframe.

Parameters are read by their real names from a mapping (`parameters.defaults` gives the autopilots'
defaults), so a client that sets `COM_OF_LOSS_T` or `GUID_TIMEOUT` over MAVLink changes the rule.
Sources are cited as paths in PX4-Autopilot (`src/modules/commander/...`) and ardupilot
(`ArduCopter/...`).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Mapping

from drivers.autopilot import Flavour, Mode
from drivers.mavlink_tables import ARM_MAGIC_FORCE, FLAVOURS, FlavourTable, LandedState, MavResult

#: local up above which an armed vehicle counts as airborne (the land detector's "not landed")
AIRBORNE_UP_M = 0.1
#: local up at or below which a descending vehicle has touched down
GROUND_UP_M = 0.05
#: a vehicle still sinking faster than this has not touched down yet
TOUCHDOWN_SINK_M_S = 0.3
#: take-off is complete within this of the take-off height
TAKEOFF_REACHED_M = 0.1
#: ArduCopter/land_detector.cpp: LAND_DETECTOR_TRIGGER_SEC, after which Land mode disarms
#: (ArduCopter/mode_land.cpp disarms as soon as land_complete is set)
ARDUPILOT_LAND_DETECT_S = 1.0

# ArduCopter/mode.h `allows_arming`: stabilize 0, acro 1, alt-hold 2, guided 4 (from a ground station),
# loiter 5, drift 11, sport 13, poshold 16. Not auto 3 (unless AUTO_OPTIONS), RTL 6, circle 7, land 9,
# brake 17.
_ARDUPILOT_ARMABLE_MODES = frozenset({0, 1, 2, 4, 5, 11, 13, 16})
# ArduCopter/mode.h `has_user_takeoff(must_navigate)`: guided 4, loiter 5 and poshold 16 always;
# alt-hold 2 and sport 13 only when the pilot may navigate (NAV_TAKEOFF param3 non-zero).
_ARDUPILOT_TAKEOFF_MODES = frozenset({4, 5, 16})
_ARDUPILOT_TAKEOFF_MODES_PILOT_NAVIGATES = frozenset({2, 13})
# PX4 ModeUtil/mode_requirements.cpp: `mode_req_prevent_arming` is set for Land and Return (among
# others the emulator does not fly: follow-target, precision land, orbit, descend, termination).
_PX4_NOT_ARMABLE = frozenset({Mode.LAND, Mode.RTL})
# src/modules/commander/failsafe/failsafe.cpp `fromOffboardLossActParam` (COM_OBL_RC_ACT): 0 Position,
# 1 Altitude, 2 Stabilized, 3 Return, 4 Land, 5 Hold, 6 Terminate, 7 Disarm. Position, Altitude and
# Stabilized need manual control; framework.cpp `getSelectedAction` falls through to Hold when the mode
# cannot run, which is always the case here (no RC). The mode fallback is immediate: it allows user
# takeover "Always", so the COM_FAIL_ACT_T delay (only for "Auto") does not apply.
_PX4_OFFBOARD_LOSS_MODE = {3: Mode.RTL, 4: Mode.LAND, 5: Mode.HOLD}
_PX4_OFFBOARD_LOSS_MOTORS_OFF = frozenset({6, 7})
#: boot mode: PX4 without RC sits in Hold (Auto Loiter); ArduCopter boots in stabilize (0)
_BOOT_CUSTOM_MODE = {Flavour.PX4: FLAVOURS[Flavour.PX4].custom_mode_for(Mode.HOLD), Flavour.ARDUPILOT: 0}

# Event texts the emulator's and the fake's users look for.
TAKEOFF_COMPLETE = "take-off complete"
TOUCHDOWN = "touchdown"
OFFBOARD_LOST = "offboard setpoints lost"
GUIDED_EXPIRED = "guided velocity expired: stop"


@dataclass(frozen=True)
class RulesState:
    """What the rules remember about one vehicle. `takeoff_up_m` is the take-off height above home
    while a take-off runs; `setpoint_expired` is ArduPilot's GUIDED target having timed out."""

    flavour: Flavour
    custom_mode: int
    armed: bool = False
    armed_s: float = -math.inf
    airborne: bool = False
    touchdown_s: float | None = None
    takeoff_up_m: float | None = None
    last_setpoint_s: float = -math.inf
    setpoint_expired: bool = False

    @property
    def table(self) -> FlavourTable:
        return FLAVOURS[self.flavour]

    @property
    def mode(self) -> Mode:
        return self.table.mode_of(self.custom_mode)


@dataclass(frozen=True)
class Outcome:
    """A rule applied: the new state, the answer to a request (None for time-driven rules) and what
    happened, as event texts in order."""

    state: RulesState
    result: MavResult | None = None
    events: tuple[str, ...] = ()


def boot(flavour: Flavour) -> RulesState:
    return RulesState(flavour, _BOOT_CUSTOM_MODE[flavour])


def offboard_loss_s(state: RulesState, params: Mapping[str, float]) -> float:
    """How long setpoints may be missing: PX4 COM_OF_LOSS_T; ArduPilot GUID_TIMEOUT
    (ArduCopter/mode_guided.cpp `get_timeout_ms`, at least 0.1 s)."""
    if state.flavour is Flavour.PX4:
        return params["COM_OF_LOSS_T"]
    return max(params["GUID_TIMEOUT"], 0.1)


def climb_speed_m_s(flavour: Flavour, params: Mapping[str, float]) -> float:
    """Take-off climb rate: PX4 MPC_TKO_SPEED; ArduPilot WPNAV_SPEED_UP (cm/s)."""
    return params["MPC_TKO_SPEED"] if flavour is Flavour.PX4 else params["WPNAV_SPEED_UP"] / 100.0


def land_speed_m_s(flavour: Flavour, params: Mapping[str, float]) -> float:
    """Landing descent rate: PX4 MPC_LAND_SPEED; ArduPilot LAND_SPEED (cm/s)."""
    return params["MPC_LAND_SPEED"] if flavour is Flavour.PX4 else params["LAND_SPEED"] / 100.0


def set_mode(state: RulesState, mode: Mode, why: str) -> Outcome:
    """Enter `mode` without checks (a pilot's switch, or a failsafe)."""
    return _enter(state, state.table.custom_mode_for(mode), why)


def _enter(state: RulesState, custom_mode: int, why: str) -> Outcome:
    previous, mode = state.mode, state.table.mode_of(custom_mode)
    takeoff_up_m = state.takeoff_up_m
    # A take-off ends when its mode is left: PX4's Takeoff mode, or ArduPilot's GUIDED take-off.
    if mode is not Mode.TAKEOFF and (state.flavour is Flavour.PX4 or mode is not Mode.OFFBOARD):
        takeoff_up_m = None
    new = dataclasses.replace(state, custom_mode=custom_mode, takeoff_up_m=takeoff_up_m)
    if state.flavour is Flavour.ARDUPILOT and mode is Mode.OFFBOARD and previous is not Mode.OFFBOARD:
        # ArduCopter/mode_guided.cpp `init`: GUIDED starts holding the current position; no target yet.
        new = dataclasses.replace(new, last_setpoint_s=-math.inf, setpoint_expired=False)
    return Outcome(new, MavResult.ACCEPTED, (f"mode {previous.value} -> {mode.value} ({why})",))


def setpoint_recent(state: RulesState, now_s: float, params: Mapping[str, float]) -> bool:
    """PX4 HealthAndArmingChecks/checks/offboardCheck.cpp: the offboard signal is there while
    `now < last setpoint + COM_OF_LOSS_T`. ArduPilot: the GUIDED target is younger than GUID_TIMEOUT
    (mode_guided.cpp compares with a strict "older than"; the instant itself does not matter here)."""
    return now_s < state.last_setpoint_s + offboard_loss_s(state, params)


def offboard_accepted(state: RulesState, now_s: float, params: Mapping[str, float]) -> bool:
    """PX4: OFFBOARD may be entered while the offboard signal is there; one setpoint is enough (the
    user guide's "stream for a second" is advice to the companion, not a check of the code).
    ArduCopter/mode_guided.cpp `init`: GUIDED needs no setpoint."""
    return state.flavour is not Flavour.PX4 or setpoint_recent(state, now_s, params)


def request_mode(state: RulesState, custom_mode: int, now_s: float, params: Mapping[str, float]) -> Outcome:
    """DO_SET_MODE / SET_MODE: a mode the autopilot does not have is denied, PX4 refuses OFFBOARD
    without a recent setpoint, and PX4's Takeoff mode selected armed on the ground starts a take-off
    to MIS_TAKEOFF_ALT (src/modules/navigator/takeoff.cpp)."""
    table = state.table
    if custom_mode not in table.modes and (custom_mode & ~table.sub_mode_mask) not in table.modes:
        return Outcome(state, MavResult.DENIED)
    mode = table.mode_of(custom_mode)
    if mode is Mode.OFFBOARD and state.mode is not Mode.OFFBOARD and not offboard_accepted(state, now_s, params):
        return Outcome(state, MavResult.DENIED, ("OFFBOARD refused: no recent setpoint",))
    outcome = _enter(state, custom_mode, "commanded")
    if mode is Mode.TAKEOFF and state.armed and not state.airborne:
        outcome = dataclasses.replace(outcome, state=dataclasses.replace(outcome.state,
                                                                         takeoff_up_m=params["MIS_TAKEOFF_ALT"]))
    return outcome


def arm(state: RulesState, now_s: float) -> Outcome:
    """COMPONENT_ARM_DISARM param1 = 1: PX4 refuses in modes that prevent arming; ArduPilot arms only
    in modes that allow it (AP_Arming::arm → MAV_RESULT_FAILED otherwise)."""
    if state.armed:
        return Outcome(state, MavResult.ACCEPTED)
    if state.flavour is Flavour.ARDUPILOT and state.custom_mode not in _ARDUPILOT_ARMABLE_MODES:
        return Outcome(state, MavResult.FAILED)
    if state.flavour is Flavour.PX4 and state.mode in _PX4_NOT_ARMABLE:
        return Outcome(state, MavResult.DENIED)
    return Outcome(dataclasses.replace(state, armed=True, armed_s=now_s), MavResult.ACCEPTED, ("armed",))


def disarm(state: RulesState, magic: float, why: str = "commanded") -> Outcome:
    """COMPONENT_ARM_DISARM param1 = 0: refused in the air unless param2 is the force magic (PX4
    Commander::disarm "Disarming denied! Not landed"; ArduCopter AP_Arming_Copter::disarm)."""
    if state.airborne and int(magic) != ARM_MAGIC_FORCE:
        return Outcome(state, MavResult.DENIED)
    return _disarmed(state, why)


def _disarmed(state: RulesState, why: str) -> Outcome:
    if not state.armed:
        return Outcome(state, MavResult.ACCEPTED)
    return Outcome(dataclasses.replace(state, armed=False, takeoff_up_m=None, touchdown_s=None),
                   MavResult.ACCEPTED, (f"disarmed ({why})",))


def takeoff(state: RulesState, params7: tuple[float, ...], home_amsl_m: float, params: Mapping[str, float]) -> Outcome:
    """NAV_TAKEOFF. PX4 (Commander.cpp, navigator/takeoff.cpp): switches to Takeoff mode; param7 is the
    altitude AMSL, NaN meaning MIS_TAKEOFF_ALT above home. ArduPilot (GCS_Mavlink.cpp
    handle_MAV_CMD_NAV_TAKEOFF → mode.cpp `do_user_takeoff`): armed, on the ground, in a mode with user
    take-off (GUIDED, Loiter, PosHold; AltHold and Sport when param3 lets the pilot navigate), param7
    the height above home, which must be above the vehicle; MAV_RESULT_FAILED otherwise."""
    p7 = params7[6]
    if state.flavour is Flavour.PX4:
        if not state.armed:
            return Outcome(state, MavResult.DENIED)
        if state.airborne:
            return Outcome(state, MavResult.FAILED)
        height_m = p7 - home_amsl_m if math.isfinite(p7) else params["MIS_TAKEOFF_ALT"]
        outcome = set_mode(state, Mode.TAKEOFF, "NAV_TAKEOFF")
        state, events = outcome.state, outcome.events
    else:
        modes = _ARDUPILOT_TAKEOFF_MODES | (_ARDUPILOT_TAKEOFF_MODES_PILOT_NAVIGATES if params7[2] != 0 else set())
        if not state.armed or state.airborne or state.custom_mode not in modes or not (math.isfinite(p7) and p7 > 0):
            return Outcome(state, MavResult.FAILED)
        height_m, events = p7, ()
    return Outcome(dataclasses.replace(state, takeoff_up_m=float(height_m)), MavResult.ACCEPTED,
                   (*events, f"take-off to {height_m:.2f} m"))


def accepts_setpoints(state: RulesState) -> bool:
    """Whether a SET_POSITION_TARGET_LOCAL_NED is taken at all: PX4's mavlink_receiver publishes
    offboard_control_mode (the signal offboardCheck watches) whatever the mode; ArduCopter's
    GCS_Mavlink.cpp drops it unless the vehicle is in GUIDED."""
    return state.flavour is Flavour.PX4 or state.mode is Mode.OFFBOARD


def setpoint(state: RulesState, now_s: float) -> RulesState:
    """A usable setpoint arrived (`accepts_setpoints`): PX4's offboard signal is renewed, so is
    ArduPilot's GUIDED target (mode_guided.cpp `update_time_ms`)."""
    return dataclasses.replace(state, last_setpoint_s=now_s, setpoint_expired=False)


def setpoint_active(state: RulesState) -> bool:
    """The last setpoint still commands the vehicle: there is one and (ArduPilot) it has not expired."""
    return state.last_setpoint_s > -math.inf and not state.setpoint_expired


def supervise(state: RulesState, now_s: float, up_m: float, climb_m_s: float, params: Mapping[str, float]) -> Outcome:
    """The time-driven rules at `now_s`, given the vehicle's local height and vertical speed:
    airborne latch, setpoint-loss failsafes, take-off complete, touchdown, auto-disarm."""
    events: list[str] = []

    def apply(outcome: Outcome) -> RulesState:
        events.extend(outcome.events)
        return outcome.state

    if state.armed and not state.airborne and up_m > AIRBORNE_UP_M:
        state = dataclasses.replace(state, airborne=True, touchdown_s=None)
    if failsafe_deadline_s(state, params) is not None and not setpoint_recent(state, now_s, params):
        if state.flavour is Flavour.PX4:
            state = apply(_px4_offboard_loss(state, params))
        else:
            # ArduCopter/mode_guided.cpp velaccel_control_run: a velocity older than GUID_TIMEOUT is
            # replaced by zero (the vehicle stops and holds, still in GUIDED).
            state = dataclasses.replace(state, setpoint_expired=True)
            events.append(GUIDED_EXPIRED)
    if state.takeoff_up_m is not None and up_m >= state.takeoff_up_m - TAKEOFF_REACHED_M:
        # PX4 navigator/takeoff.cpp: the take-off item done, the vehicle loiters (Auto Loiter = Hold);
        # ArduPilot's GUIDED take-off hands over to position control, still GUIDED.
        custom_mode = state.table.custom_mode_for(Mode.HOLD) if state.flavour is Flavour.PX4 else state.custom_mode
        state = dataclasses.replace(state, takeoff_up_m=None, custom_mode=custom_mode)
        events.append(TAKEOFF_COMPLETE)
    if (state.armed and state.airborne and up_m <= GROUND_UP_M and climb_m_s > -TOUCHDOWN_SINK_M_S
            and state.mode in (Mode.LAND, Mode.RTL)):
        state = dataclasses.replace(state, airborne=False, touchdown_s=now_s)
        events.append(TOUCHDOWN)
    if state.armed and not state.airborne and state.takeoff_up_m is None:
        state = apply(_auto_disarm(state, now_s, params))
    return Outcome(state, None, tuple(events))


def _px4_offboard_loss(state: RulesState, params: Mapping[str, float]) -> Outcome:
    action = int(params["COM_OBL_RC_ACT"])
    if action in _PX4_OFFBOARD_LOSS_MOTORS_OFF:
        return _disarmed(state, OFFBOARD_LOST)
    return set_mode(state, _PX4_OFFBOARD_LOSS_MODE.get(action, Mode.HOLD), OFFBOARD_LOST)


def disarm_deadline_s(state: RulesState, params: Mapping[str, float]) -> float | None:
    """When the vehicle disarms by itself if nothing changes, or None. PX4 (Commander.cpp
    auto-disarm hysteresis): COM_DISARM_LAND after landing, COM_DISARM_PRFLT when armed without taking
    off; ≤ 0 disables. ArduPilot: Land and RTL disarm once the land detector has triggered
    (ARDUPILOT_LAND_DETECT_S); otherwise motors.cpp `auto_disarm_check` after DISARM_DELAY on the
    ground; 0 disables."""
    if not state.armed or state.airborne or state.takeoff_up_m is not None:
        return None
    if state.touchdown_s is not None:
        if state.flavour is Flavour.PX4:
            delay_s = params["COM_DISARM_LAND"]
        elif state.mode in (Mode.LAND, Mode.RTL):
            delay_s = ARDUPILOT_LAND_DETECT_S
        else:
            delay_s = params["DISARM_DELAY"]
        since_s = state.touchdown_s
    else:
        delay_s = params["COM_DISARM_PRFLT" if state.flavour is Flavour.PX4 else "DISARM_DELAY"]
        since_s = state.armed_s
    return since_s + delay_s if delay_s > 0 else None


def _auto_disarm(state: RulesState, now_s: float, params: Mapping[str, float]) -> Outcome:
    deadline_s = disarm_deadline_s(state, params)
    if deadline_s is None or now_s < deadline_s:
        return Outcome(state)
    return _disarmed(state, "landed" if state.touchdown_s is not None else "no take-off")


def failsafe_deadline_s(state: RulesState, params: Mapping[str, float]) -> float | None:
    """When the setpoint-loss failsafe fires if no setpoint arrives, or None: armed in OFFBOARD/GUIDED;
    on ArduPilot only while a GUIDED target exists and has not expired yet."""
    if not state.armed or state.mode is not Mode.OFFBOARD:
        return None
    if state.flavour is Flavour.ARDUPILOT and (state.setpoint_expired or state.last_setpoint_s == -math.inf):
        return None
    return state.last_setpoint_s + offboard_loss_s(state, params)


def landed_state(state: RulesState) -> LandedState:
    """EXTENDED_SYS_STATE.landed_state."""
    if state.takeoff_up_m is not None and state.armed:
        return LandedState.TAKEOFF
    if not state.airborne:
        return LandedState.ON_GROUND
    return LandedState.LANDING if state.mode is Mode.LAND else LandedState.IN_AIR
