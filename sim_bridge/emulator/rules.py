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
(`ArduCopter/...`, `libraries/GCS_MAVLink/...`).

The answers are the real ones: PX4's commander answers every refused mode change, arming, disarming
and take-off with MAV_RESULT_TEMPORARILY_REJECTED (Commander.cpp `handle_command`: a transition that
is not allowed now); ArduPilot answers them with MAV_RESULT_FAILED (GCS_Common.cpp
`_set_mode_common`, `handle_command_component_arm_disarm`; ArduCopter/GCS_Mavlink.cpp
`handle_MAV_CMD_NAV_TAKEOFF`), DENIED only for malformed requests. The emulated vehicles have no RC
and an empty mission store, which decides some of the answers.

One module although it is over 400 lines: the two flavours share one `RulesState` and one `supervise`
step, and most rules are one function with a branch per flavour, so a reader compares PX4 and ArduPilot
line by line.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Mapping

from drivers.autopilot import Flavour, Mode
from drivers.mavlink_tables import (ARM_MAGIC_FORCE, FLAVOURS, FlavourTable, LandedState, MavResult, MavSeverity,
                                    ModeFlag, px4_custom_mode, px4_main_sub)

#: local up above which an armed vehicle counts as airborne (the land detector's "not landed")
AIRBORNE_UP_M = 0.1
#: local up at or below which a descending vehicle has touched down
GROUND_UP_M = 0.05
#: a vehicle still sinking faster than this has not touched down yet
TOUCHDOWN_SINK_M_S = 0.3
#: take-off is complete within this of the take-off height
TAKEOFF_REACHED_M = 0.1
#: PX4 navigator/takeoff.cpp: a take-off altitude raised by less than this is raised without a complaint
PX4_TAKEOFF_RAISE_QUIET_M = 0.1
#: ArduCopter/land_detector.cpp: LAND_DETECTOR_TRIGGER_SEC, after which Land mode disarms
#: (ArduCopter/mode_land.cpp disarms as soon as land_complete is set)
ARDUPILOT_LAND_DETECT_S = 1.0

# ArduCopter/mode.h `allows_arming` true: stabilize 0, acro 1, alt-hold 2, guided 4 and guided-nogps 20
# (ModeGuided: always from a ground station), loiter 5, drift 11, sport 13, poshold 16, throw 18,
# flowhold 22, zigzag 24. False: auto 3 (unless AUTO_OPTIONS bit 0), RTL 6, circle 7, land 9, flip 14,
# autotune 15, brake 17, avoid-ADSB 19, smart-RTL 21, follow 23, system-id 25.
_ARDUPILOT_ARMABLE_MODES = frozenset({0, 1, 2, 4, 5, 11, 13, 16, 18, 20, 22, 24})
# ArduCopter/mode.h `has_user_takeoff(must_navigate)`: guided 4, loiter 5 and poshold 16 always;
# alt-hold 2, sport 13 and flowhold 22 only when the pilot may navigate (`!must_navigate`, and
# GCS_Mavlink.cpp passes must_navigate = is_zero(param3)).
_ARDUPILOT_TAKEOFF_MODES = frozenset({4, 5, 16})
_ARDUPILOT_TAKEOFF_MODES_PILOT_NAVIGATES = frozenset({2, 13, 22})
_ARDUPILOT_AUTO = 3
# PX4 ModeUtil/mode_requirements.cpp: `mode_req_prevent_arming` is set for Land, Return, precision land
# (all Mode.LAND / Mode.RTL here) and follow-target (among others the emulator does not fly: orbit,
# descend, termination).
_PX4_NOT_ARMABLE = frozenset({Mode.LAND, Mode.RTL})
_PX4_FOLLOW_TARGET = px4_custom_mode(4, 8)
# Commander.cpp `handle_command` DO_SET_MODE: the main modes it maps to a navigation state (manual 1,
# altitude 2, position 3, auto 4, acro 5, offboard 6, stabilized 7; any other changes nothing and is
# accepted), and the auto sub-modes (0 = mission; ready 1, the old RTGS 7 and VTOL take-off 10 are
# "Unsupported auto mode"; the external modes 11-18 of ROS 2 mode executors are refused the same way
# here, since the emulator has none, where PX4 would take one as the intention while disarmed).
_PX4_MAIN_MODES = frozenset(range(1, 8))
_PX4_AUTO = 4
_PX4_AUTO_SUB_MODES = frozenset({0, 2, 3, 4, 5, 6, 8, 9})
# mode_requirements.cpp `mode_req_manual_control`: manual 1, altitude 2, position 3, acro 5,
# stabilized 7 cannot run without RC, which the emulated vehicle never has.
_PX4_NEEDS_RC = frozenset({1, 2, 3, 5, 7})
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
    while a take-off runs (PX4, disarmed in Takeoff mode: the one that starts on arming);
    `setpoint_expired` is ArduPilot's GUIDED target having timed out; `custom_mode_after_disarm` is
    where PX4 returns on disarming (None: the vehicle keeps its mode, ArduPilot)."""

    flavour: Flavour
    custom_mode: int
    armed: bool = False
    armed_s: float = -math.inf
    airborne: bool = False
    touchdown_s: float | None = None
    takeoff_up_m: float | None = None
    last_setpoint_s: float = -math.inf
    setpoint_expired: bool = False
    custom_mode_after_disarm: int | None = None

    @property
    def table(self) -> FlavourTable:
        return FLAVOURS[self.flavour]

    @property
    def mode(self) -> Mode:
        return self.table.mode_of(self.custom_mode)


@dataclass(frozen=True)
class Outcome:
    """A rule applied: the new state, the answer to a request (None for time-driven rules), what
    happened as event texts in order, and what the autopilot tells a ground station (STATUSTEXT)."""

    state: RulesState
    result: MavResult | None = None
    events: tuple[str, ...] = ()
    statustexts: tuple[tuple[MavSeverity, str], ...] = ()


def boot(flavour: Flavour) -> RulesState:
    custom_mode = _BOOT_CUSTOM_MODE[flavour]
    return RulesState(flavour, custom_mode, custom_mode_after_disarm=custom_mode if flavour is Flavour.PX4 else None)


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


def set_mode(state: RulesState, mode: Mode, why: str, *, intended: bool = True) -> Outcome:
    """Enter `mode` without checks: a pilot's switch or a command (`intended`), or a failsafe."""
    return _enter(state, state.table.custom_mode_for(mode), why, intended)


def _px4_prevents_arming(state: RulesState) -> bool:
    return state.mode in _PX4_NOT_ARMABLE or state.custom_mode == _PX4_FOLLOW_TARGET


def _remember_intention(state: RulesState) -> RulesState:
    """PX4 UserModeIntention.cpp `change`: a mode asked for (RC or MAVLink) that neither prevents arming
    nor is Takeoff is where `onDisarm` returns the vehicle to (so it can be armed again after a landing).
    A failsafe's mode is not an intention."""
    if state.flavour is not Flavour.PX4 or _px4_prevents_arming(state) or state.mode is Mode.TAKEOFF:
        return state
    return dataclasses.replace(state, custom_mode_after_disarm=state.custom_mode)


def _enter(state: RulesState, custom_mode: int, why: str, intended: bool = True) -> Outcome:
    previous, mode = state.mode, state.table.mode_of(custom_mode)
    takeoff_up_m = state.takeoff_up_m
    # A take-off ends when its mode is left: PX4's Takeoff mode, or ArduPilot's GUIDED take-off.
    if mode is not Mode.TAKEOFF and (state.flavour is Flavour.PX4 or mode is not Mode.OFFBOARD):
        takeoff_up_m = None
    new = dataclasses.replace(state, custom_mode=custom_mode, takeoff_up_m=takeoff_up_m)
    if state.flavour is Flavour.ARDUPILOT and mode is Mode.OFFBOARD and previous is not Mode.OFFBOARD:
        # ArduCopter/mode_guided.cpp `init`: GUIDED starts holding the current position; no target yet.
        new = dataclasses.replace(new, last_setpoint_s=-math.inf, setpoint_expired=False)
    if intended:
        new = _remember_intention(new)
    return Outcome(new, MavResult.ACCEPTED, (f"mode {previous.value} -> {mode.value} ({why})",))


def setpoint_recent(state: RulesState, now_s: float, params: Mapping[str, float]) -> bool:
    """PX4 HealthAndArmingChecks/checks/offboardCheck.cpp: the offboard signal is there while
    `now < last setpoint + COM_OF_LOSS_T`. ArduPilot: the GUIDED target is younger than GUID_TIMEOUT
    (mode_guided.cpp compares with a strict "older than"; the instant itself does not matter here)."""
    return now_s < state.last_setpoint_s + offboard_loss_s(state, params)


def offboard_accepted(state: RulesState, now_s: float, params: Mapping[str, float]) -> bool:
    """PX4: OFFBOARD can run while the offboard signal is there; one setpoint is enough (the user
    guide's "stream for a second" is advice to the companion, not a check of the code).
    ArduCopter/mode_guided.cpp `init`: GUIDED needs no setpoint."""
    return state.flavour is not Flavour.PX4 or setpoint_recent(state, now_s, params)


def _px4_cannot_run(state: RulesState, custom_mode: int, now_s: float, params: Mapping[str, float]) -> str | None:
    """Why PX4's HealthAndArmingChecks `canRun` / `canArm` fail for `custom_mode` (the failsafe flags
    against ModeUtil/mode_requirements.cpp), or None."""
    main_mode, _ = px4_main_sub(custom_mode)
    mode = state.table.mode_of(custom_mode)
    if main_mode in _PX4_NEEDS_RC:
        return "no manual control input"
    if mode is Mode.OFFBOARD and not offboard_accepted(state, now_s, params):
        return "no recent setpoint"
    if mode is Mode.MISSION:
        return "no mission"
    return None


def _px4_requested_mode(base_mode: int, custom_mode: int) -> int | None | MavResult:
    """Commander.cpp `handle_command` DO_SET_MODE (SET_MODE arrives there too, mavlink_receiver.cpp
    `handle_message_set_mode`): the custom mode asked for, None when the request names no mode it
    knows (accepted, nothing changes), TEMPORARILY_REJECTED for an auto sub-mode it does not have."""
    if not base_mode & ModeFlag.CUSTOM_MODE_ENABLED:
        # the base-mode flags: AUTO → mission, MANUAL_INPUT → position / stabilized / manual
        if base_mode & ModeFlag.AUTO_ENABLED:
            return px4_custom_mode(_PX4_AUTO, 4)
        if base_mode & ModeFlag.MANUAL_INPUT_ENABLED:
            return px4_custom_mode(3 if base_mode & ModeFlag.GUIDED_ENABLED else
                                   7 if base_mode & ModeFlag.STABILIZE_ENABLED else 1)
        return None
    main_mode, sub_mode = px4_main_sub(custom_mode)
    if main_mode not in _PX4_MAIN_MODES:
        return None
    if main_mode != _PX4_AUTO:
        return px4_custom_mode(main_mode)
    if sub_mode not in _PX4_AUTO_SUB_MODES:
        return MavResult.TEMPORARILY_REJECTED
    return px4_custom_mode(_PX4_AUTO, sub_mode or 4)


def request_mode(state: RulesState, base_mode: int, custom_mode: int, now_s: float,
                 params: Mapping[str, float]) -> Outcome:
    """DO_SET_MODE / SET_MODE (param1 / base_mode, and the flavour's custom mode).

    PX4 (`_px4_requested_mode`, then UserModeIntention.cpp `change`): disarmed, any mode it knows is
    taken ("Always allow mode change while disarmed": OFFBOARD without setpoints too, its checks wait
    for arming); armed, only a mode that can run (`_px4_cannot_run`), TEMPORARILY_REJECTED otherwise.
    Takeoff mode entered armed starts a take-off to MIS_TAKEOFF_ALT (navigator/takeoff.cpp; in the air
    it climbs to that height, or is done at once when already higher).
    ArduPilot (GCS_Common.cpp `_set_mode_common` → ArduCopter/mode.cpp `Copter::set_mode`): DENIED
    without MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, FAILED for a mode number it does not have and for Auto
    with an empty mission (mode_auto.cpp `init` wants more than the home item)."""
    table = state.table
    if state.flavour is Flavour.PX4:
        requested = _px4_requested_mode(base_mode, custom_mode)
        if requested is None:
            return Outcome(state, MavResult.ACCEPTED)
        if isinstance(requested, MavResult):
            return Outcome(state, requested, ("unsupported auto mode",))
        custom_mode = requested
        reason = _px4_cannot_run(state, custom_mode, now_s, params) if state.armed else None
        if reason is not None and custom_mode != state.custom_mode:
            return Outcome(state, MavResult.TEMPORARILY_REJECTED, (f"{table.mode_of(custom_mode).value} refused: {reason}",))
    else:
        if not base_mode & ModeFlag.CUSTOM_MODE_ENABLED:
            return Outcome(state, MavResult.DENIED)
        if custom_mode not in table.modes or custom_mode == _ARDUPILOT_AUTO:
            return Outcome(state, MavResult.FAILED)
    outcome = _enter(state, custom_mode, "commanded")
    if state.flavour is Flavour.PX4 and outcome.state.mode is Mode.TAKEOFF and state.armed:
        outcome = dataclasses.replace(outcome, state=_px4_start_takeoff(outcome.state, params))
    return outcome


def _px4_start_takeoff(state: RulesState, params: Mapping[str, float]) -> RulesState:
    """Navigator's Takeoff mode runs armed (navigator_main.cpp runs no mode while disarmed): to the
    NAV_TAKEOFF height if one is pending, else MIS_TAKEOFF_ALT."""
    height_m = state.takeoff_up_m if state.takeoff_up_m is not None else params["MIS_TAKEOFF_ALT"]
    return dataclasses.replace(state, takeoff_up_m=float(height_m))


def arm_disarm(state: RulesState, p: tuple[float, ...], now_s: float, params: Mapping[str, float]) -> Outcome:
    """COMPONENT_ARM_DISARM: param1 1 arms, 0 disarms (param2 the force magic). Any other param1: PX4
    (Commander.cpp) logs "Unsupported ARM_DISARM param" and sends no acknowledgement (result None);
    ArduPilot (GCS_Common.cpp `handle_command_component_arm_disarm`) answers UNSUPPORTED."""
    action = round(p[0]) if state.flavour is Flavour.PX4 and math.isfinite(p[0]) else p[0]
    if action == 1:
        return arm(state, now_s, params)
    if action == 0:
        return disarm(state, p[1])
    return Outcome(state, None if state.flavour is Flavour.PX4 else MavResult.UNSUPPORTED)


def arm(state: RulesState, now_s: float, params: Mapping[str, float]) -> Outcome:
    """Arming; already armed is ACCEPTED on both. PX4 (Commander.cpp `arm` → HealthAndArmingChecks
    `canArm` for the current mode; a MAVLink request runs the checks even with the force magic):
    refused with TEMPORARILY_REJECTED in a mode that prevents arming or cannot run (`_px4_cannot_run`);
    armed in Takeoff mode, the take-off starts. ArduPilot (AP_Arming_Copter.cpp `arm_checks`: "Mode not
    armable"): FAILED unless the mode allows arming."""
    if state.armed:
        return Outcome(state, MavResult.ACCEPTED)
    if state.flavour is Flavour.ARDUPILOT:
        if state.custom_mode not in _ARDUPILOT_ARMABLE_MODES:   # AP_Arming::check_failed prefixes "Arm: "
            return Outcome(state, MavResult.FAILED, ("arming refused: mode not armable",),
                           ((MavSeverity.CRITICAL, "Arm: Mode not armable"),))
    else:
        reason = ("mode prevents arming" if _px4_prevents_arming(state)
                  else _px4_cannot_run(state, state.custom_mode, now_s, params))
        if reason is not None:
            return Outcome(state, MavResult.TEMPORARILY_REJECTED, (f"arming refused: {reason}",))
    armed = dataclasses.replace(state, armed=True, armed_s=now_s)
    if state.flavour is Flavour.PX4 and state.mode is Mode.TAKEOFF:
        armed = _px4_start_takeoff(armed, params)
    return Outcome(armed, MavResult.ACCEPTED, ("armed",))


def disarm(state: RulesState, magic: float, why: str = "commanded") -> Outcome:
    """Disarming; already disarmed is ACCEPTED on both. In the air it needs param2 = the force magic:
    PX4 Commander.cpp `disarm` ("Disarming denied: not landed") → TEMPORARILY_REJECTED; ArduCopter
    AP_Arming_Copter.cpp `disarm` ("do not allow disarm via mavlink if we think we are flying") →
    FAILED."""
    if state.armed and state.airborne and int(magic) != ARM_MAGIC_FORCE:
        if state.flavour is Flavour.PX4:
            return Outcome(state, MavResult.TEMPORARILY_REJECTED, ("disarm refused: not landed",),
                           ((MavSeverity.CRITICAL, "Disarming denied: not landed"),))
        return Outcome(state, MavResult.FAILED, ("disarm refused: not landed",))
    return _disarmed(state, why)


def _disarmed(state: RulesState, why: str) -> Outcome:
    """Motors off; PX4 (Commander.cpp `disarm` → UserModeIntention `onDisarm`) goes back to the last
    intended mode that allows arming, e.g. from Land to Hold or Offboard."""
    if not state.armed:
        return Outcome(state, MavResult.ACCEPTED)
    disarmed = dataclasses.replace(state, armed=False, takeoff_up_m=None, touchdown_s=None)
    events: tuple[str, ...] = (f"disarmed ({why})",)
    after = state.custom_mode_after_disarm
    if after is not None and after != state.custom_mode:
        back = _enter(disarmed, after, "after disarming", intended=False)
        disarmed, events = back.state, events + back.events
    return Outcome(disarmed, MavResult.ACCEPTED, events)


def px4_takeoff_height_m(p7: float, up_m: float, home_amsl_m: float,
                         params: Mapping[str, float]) -> tuple[float, tuple[tuple[MavSeverity, str], ...]]:
    """PX4 v1.14 navigator/takeoff.cpp `set_takeoff_position` (home valid): the take-off altitude is
    NAV_TAKEOFF's param7 (AMSL), at least the current altitude plus MIS_TAKEOFF_ALT; one below that is
    raised and, when more than 10 cm below, reported as critical "Using minimum takeoff altitude";
    NaN takes the minimum with the same text at info level. So MAVProxy's `takeoff 3` (3 m AMSL, far
    below home) climbs to MIS_TAKEOFF_ALT. (PX4's main branch later dropped the raise: there a
    take-off below the vehicle ends at once where it is, "Already higher than takeoff altitude".)"""
    minimum_m = up_m + params["MIS_TAKEOFF_ALT"]
    text = f"Using minimum takeoff altitude: {params['MIS_TAKEOFF_ALT']:.2f} m"
    if not math.isfinite(p7):
        return minimum_m, ((MavSeverity.INFO, text),)
    height_m = p7 - home_amsl_m
    if height_m >= minimum_m:
        return height_m, ()
    return minimum_m, ((MavSeverity.CRITICAL, text),) if height_m < minimum_m - PX4_TAKEOFF_RAISE_QUIET_M else ()


def takeoff(state: RulesState, params7: tuple[float, ...], home_amsl_m: float, params: Mapping[str, float],
            up_m: float = 0.0) -> Outcome:
    """NAV_TAKEOFF at local height `up_m`. PX4 (Commander.cpp `handle_command` → UserModeIntention
    `change` to Takeoff, which can always run here, so ACCEPTED armed or not, on the ground or in the
    air): Takeoff mode to `px4_takeoff_height_m`; disarmed, the take-off waits for arming
    (`_px4_start_takeoff`). ArduPilot (GCS_Mavlink.cpp `handle_MAV_CMD_NAV_TAKEOFF`: COMMAND_LONG is
    read as MAV_FRAME_GLOBAL_RELATIVE_ALT, param7 the height above home in metres, param3 = 0 "must
    navigate" → mode.cpp `do_user_takeoff`): armed, on the ground (land_complete), in a mode with user
    take-off (GUIDED, Loiter, PosHold; AltHold, Sport, FlowHold when param3 lets the pilot navigate),
    the height above the vehicle (`takeoff_alt_cm <= current_loc.alt` fails); MAV_RESULT_FAILED
    otherwise. ArduPilot never raises a height: it refuses it."""
    p7 = params7[6]
    if state.flavour is Flavour.PX4:
        height_m, texts = px4_takeoff_height_m(p7, up_m, home_amsl_m, params)
        outcome = set_mode(state, Mode.TAKEOFF, "NAV_TAKEOFF")
        pending = dataclasses.replace(outcome.state, takeoff_up_m=float(height_m))
        when = " on arming" if not state.armed else ""
        return Outcome(pending, MavResult.ACCEPTED, (*outcome.events, f"take-off to {height_m:.2f} m{when}"), texts)
    modes = _ARDUPILOT_TAKEOFF_MODES | (_ARDUPILOT_TAKEOFF_MODES_PILOT_NAVIGATES if params7[2] != 0 else set())
    if (not state.armed or state.airborne or state.custom_mode not in modes
            or not (math.isfinite(p7) and p7 > up_m)):
        return Outcome(state, MavResult.FAILED, ("take-off refused",))
    return Outcome(dataclasses.replace(state, takeoff_up_m=float(p7)), MavResult.ACCEPTED, (f"take-off to {p7:.2f} m",))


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
    if state.armed and state.takeoff_up_m is not None and up_m >= state.takeoff_up_m - TAKEOFF_REACHED_M:
        # PX4 navigator/takeoff.cpp: the take-off item done, the vehicle loiters (Auto Loiter = Hold);
        # ArduPilot's GUIDED take-off hands over to position control, still GUIDED.
        # Commander.cpp `checkForMissionUpdate` makes that Hold the user's intention.
        custom_mode = state.table.custom_mode_for(Mode.HOLD) if state.flavour is Flavour.PX4 else state.custom_mode
        state = _remember_intention(dataclasses.replace(state, takeoff_up_m=None, custom_mode=custom_mode))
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
    return set_mode(state, _PX4_OFFBOARD_LOSS_MODE.get(action, Mode.HOLD), OFFBOARD_LOST, intended=False)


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
