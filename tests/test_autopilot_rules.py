"""The autopilot's flight rules (sim_bridge/emulator/rules.py), pure: every rule on explicit times,
for the PX4 and the ArduPilot flavour."""

import dataclasses
import math

import pytest

from drivers.autopilot import Flavour, Mode
from drivers.mavlink_tables import ARM_MAGIC_FORCE, PX4, LandedState, MavResult, MavSeverity, ModeFlag, px4_custom_mode
from sim_bridge.emulator import rules
from sim_bridge.emulator.parameters import Parameters

HOME_AMSL_M = 488.0
NAN = math.nan


def params(flavour: Flavour, **overrides) -> Parameters:
    return Parameters(flavour, 1, overrides)


def px4(mode: Mode = Mode.HOLD, **fields) -> rules.RulesState:
    return dataclasses.replace(rules.boot(Flavour.PX4), custom_mode=PX4.custom_mode_for(mode), **fields)


def ardupilot(custom_mode: int = 4, **fields) -> rules.RulesState:
    return dataclasses.replace(rules.boot(Flavour.ARDUPILOT), custom_mode=custom_mode, **fields)


def takeoff_params(param7: float, param3: float = 0.0) -> tuple[float, ...]:
    return (0.0, 0.0, param3, NAN, NAN, NAN, param7)


def test_boot_modes():
    assert rules.boot(Flavour.PX4).mode is Mode.HOLD                       # no RC: Auto Loiter
    assert rules.boot(Flavour.ARDUPILOT).custom_mode == 0                   # stabilize
    assert not rules.boot(Flavour.PX4).armed


# -- OFFBOARD / GUIDED acceptance ---------------------------------------------------------------------


def request(state, custom_mode, now_s, p, base_mode=int(ModeFlag.CUSTOM_MODE_ENABLED)):
    return rules.request_mode(state, base_mode, custom_mode, now_s, p)


def test_px4_armed_offboard_needs_one_setpoint_newer_than_com_of_loss_t():
    p, offboard = params(Flavour.PX4), PX4.custom_mode_for(Mode.OFFBOARD)
    refused = request(px4(armed=True), offboard, 10.0, p)
    assert refused.result == MavResult.TEMPORARILY_REJECTED and refused.state.mode is Mode.HOLD
    one = rules.setpoint(px4(armed=True), 10.0)
    assert request(one, offboard, 10.99, p).state.mode is Mode.OFFBOARD                 # a single setpoint will do
    assert request(one, offboard, 11.0, p).result == MavResult.TEMPORARILY_REJECTED     # exactly COM_OF_LOSS_T old
    assert request(one, offboard, 10.6, params(Flavour.PX4, COM_OF_LOSS_T=0.5)).result == MavResult.TEMPORARILY_REJECTED


def test_px4_takes_any_mode_it_knows_while_disarmed_and_checks_it_on_arming():
    p = params(Flavour.PX4)
    offboard = request(px4(), PX4.custom_mode_for(Mode.OFFBOARD), 10.0, p)
    assert offboard.result == MavResult.ACCEPTED and offboard.state.mode is Mode.OFFBOARD
    assert rules.arm(offboard.state, 10.0, p).result == MavResult.TEMPORARILY_REJECTED       # no setpoint
    assert rules.arm(rules.setpoint(offboard.state, 10.0), 10.5, p).state.armed
    position = request(px4(), px4_custom_mode(3), 0.0, p)
    assert position.result == MavResult.ACCEPTED and position.state.mode is Mode.MANUAL
    assert rules.arm(position.state, 0.0, p).result == MavResult.TEMPORARILY_REJECTED        # no RC
    assert request(px4(armed=True), px4_custom_mode(3), 0.0, p).result == MavResult.TEMPORARILY_REJECTED
    assert request(px4(armed=True), PX4.custom_mode_for(Mode.MISSION), 0.0, p).result == MavResult.TEMPORARILY_REJECTED
    assert request(px4(armed=True), PX4.custom_mode_for(Mode.LAND), 0.0, p).state.mode is Mode.LAND


def test_px4_mode_requests_it_does_not_know():
    p, hold = params(Flavour.PX4), px4()
    for unknown_main in (0, 8, 9, 12):                                 # accepted, nothing changes
        unchanged = request(hold, px4_custom_mode(unknown_main), 0.0, p)
        assert unchanged.result == MavResult.ACCEPTED and unchanged.state == hold
    for unsupported_sub in (1, 7, 10):                                 # "Unsupported auto mode"
        assert request(hold, px4_custom_mode(4, unsupported_sub), 0.0, p).result == MavResult.TEMPORARILY_REJECTED
    assert request(px4(Mode.OFFBOARD), px4_custom_mode(4, 0), 0.0, p).state.mode is Mode.MISSION
    # without the custom-mode flag the base mode's flags are read
    assert request(hold, 0, 0.0, p, base_mode=int(ModeFlag.AUTO_ENABLED)).state.mode is Mode.MISSION
    assert request(hold, 0, 0.0, p, base_mode=int(ModeFlag.MANUAL_INPUT_ENABLED)).state.custom_mode == px4_custom_mode(1)
    assert request(hold, 0, 0.0, p, base_mode=0).state == hold


def test_ardupilot_mode_requests():
    p = params(Flavour.ARDUPILOT)
    outcome = request(ardupilot(0), 4, 10.0, p)
    assert outcome.result == MavResult.ACCEPTED and outcome.state.mode is Mode.OFFBOARD      # GUIDED: no setpoint needed
    assert request(ardupilot(), 99, 0.0, p).result == MavResult.FAILED                     # no such mode
    assert request(ardupilot(), 3, 0.0, p).result == MavResult.FAILED                      # Auto, empty mission
    assert request(ardupilot(), 4, 0.0, p, base_mode=0).result == MavResult.DENIED         # no custom-mode flag


def test_px4_takeoff_mode_takes_off_when_armed():
    p = params(Flavour.PX4, MIS_TAKEOFF_ALT=4.0)
    started = request(px4(armed=True), PX4.custom_mode_for(Mode.TAKEOFF), 0.0, p)
    assert started.state.mode is Mode.TAKEOFF and started.state.takeoff_up_m == 4.0
    disarmed = request(px4(), PX4.custom_mode_for(Mode.TAKEOFF), 0.0, p)
    assert disarmed.state.takeoff_up_m is None
    assert rules.arm(disarmed.state, 1.0, p).state.takeoff_up_m == 4.0


# -- setpoint-loss failsafes --------------------------------------------------------------------------


def _px4_offboard(last_setpoint_s: float = 10.0) -> rules.RulesState:
    return px4(Mode.OFFBOARD, armed=True, airborne=True, last_setpoint_s=last_setpoint_s)


@pytest.mark.parametrize("action, mode", [(0, Mode.HOLD), (1, Mode.HOLD), (2, Mode.HOLD), (3, Mode.RTL),
                                          (4, Mode.LAND), (5, Mode.HOLD)])
def test_px4_offboard_loss_after_com_of_loss_t_takes_com_obl_rc_act(action, mode):
    p = params(Flavour.PX4, COM_OBL_RC_ACT=action)
    assert rules.supervise(_px4_offboard(), 10.99, 2.0, 0.0, p).state.mode is Mode.OFFBOARD
    lost = rules.supervise(_px4_offboard(), 11.0, 2.0, 0.0, p)
    assert lost.state.mode is mode and lost.state.armed
    assert lost.events == (f"mode offboard -> {mode.value} ({rules.OFFBOARD_LOST})",)
    assert rules.failsafe_deadline_s(_px4_offboard(), p) == 11.0


def test_px4_offboard_loss_disarm_action_and_no_failsafe_when_disarmed():
    lost = rules.supervise(_px4_offboard(), 11.0, 2.0, 0.0, params(Flavour.PX4, COM_OBL_RC_ACT=7))
    assert not lost.state.armed and lost.events[0] == f"disarmed ({rules.OFFBOARD_LOST})"
    idle = px4(Mode.OFFBOARD, last_setpoint_s=0.0)
    assert rules.supervise(idle, 50.0, 0.0, 0.0, params(Flavour.PX4)).state.mode is Mode.OFFBOARD
    assert rules.failsafe_deadline_s(idle, params(Flavour.PX4)) is None


def test_ardupilot_guided_velocity_expires_after_guid_timeout_and_stays_guided():
    p = params(Flavour.ARDUPILOT, GUID_TIMEOUT=2.0)
    flying = ardupilot(4, armed=True, airborne=True, last_setpoint_s=10.0)
    assert not rules.supervise(flying, 11.99, 2.0, 0.0, p).state.setpoint_expired
    expired = rules.supervise(flying, 12.0, 2.0, 0.0, p)
    assert expired.state.setpoint_expired and expired.state.mode is Mode.OFFBOARD
    assert expired.events == (rules.GUIDED_EXPIRED,)
    assert rules.supervise(expired.state, 13.0, 2.0, 0.0, p).events == ()         # once
    assert not rules.setpoint(expired.state, 13.0).setpoint_expired               # a new target
    never = ardupilot(4, armed=True, airborne=True)
    assert rules.supervise(never, 100.0, 2.0, 0.0, p).events == ()                # nothing to expire


def test_entering_guided_starts_without_a_target_and_setpoints_count_only_in_guided():
    old = ardupilot(5, armed=True, airborne=True, last_setpoint_s=9.0, setpoint_expired=True)
    entered = rules.set_mode(old, Mode.OFFBOARD, "pilot").state
    assert not rules.setpoint_active(entered) and rules.failsafe_deadline_s(entered, params(Flavour.ARDUPILOT)) is None
    assert rules.set_mode(old, Mode.HOLD, "pilot").state.last_setpoint_s == 9.0
    assert not rules.accepts_setpoints(ardupilot(5)) and rules.accepts_setpoints(ardupilot(4))
    assert rules.accepts_setpoints(px4(Mode.HOLD))                                # PX4: whatever the mode
    assert rules.setpoint_active(rules.setpoint(entered, 10.0))


# -- arming -------------------------------------------------------------------------------------------


def test_px4_arming_is_refused_in_land_and_return():
    p = params(Flavour.PX4)
    assert rules.arm(px4(Mode.LAND), 0.0, p).result == MavResult.TEMPORARILY_REJECTED
    assert rules.arm(px4(Mode.RTL), 0.0, p).result == MavResult.TEMPORARILY_REJECTED
    armed = rules.arm(px4(Mode.HOLD), 3.0, p)
    assert armed.result == MavResult.ACCEPTED and armed.state.armed and armed.state.armed_s == 3.0
    assert rules.arm(armed.state, 4.0, p).result == MavResult.ACCEPTED and rules.arm(armed.state, 4.0, p).events == ()


@pytest.mark.parametrize("custom_mode, result", [(0, MavResult.ACCEPTED), (2, MavResult.ACCEPTED),
                                                 (4, MavResult.ACCEPTED), (5, MavResult.ACCEPTED),
                                                 (13, MavResult.ACCEPTED), (16, MavResult.ACCEPTED),
                                                 (18, MavResult.ACCEPTED), (20, MavResult.ACCEPTED),
                                                 (24, MavResult.ACCEPTED), (3, MavResult.FAILED),
                                                 (6, MavResult.FAILED), (7, MavResult.FAILED), (9, MavResult.FAILED),
                                                 (17, MavResult.FAILED), (21, MavResult.FAILED)])
def test_ardupilot_arms_only_in_modes_that_allow_it(custom_mode, result):
    outcome = rules.arm(ardupilot(custom_mode), 0.0, params(Flavour.ARDUPILOT))
    assert outcome.result == result and outcome.state.armed == (result == MavResult.ACCEPTED)


@pytest.mark.parametrize("flavour, refused", [(Flavour.PX4, MavResult.TEMPORARILY_REJECTED),
                                              (Flavour.ARDUPILOT, MavResult.FAILED)])
def test_disarm_is_refused_in_the_air_unless_forced(flavour, refused):
    flying = dataclasses.replace(rules.boot(flavour), armed=True, airborne=True)
    assert rules.disarm(flying, 0.0).result == refused and rules.disarm(flying, 0.0).state.armed
    forced = rules.disarm(flying, ARM_MAGIC_FORCE)
    assert forced.result == MavResult.ACCEPTED and not forced.state.armed
    on_ground = rules.disarm(dataclasses.replace(rules.boot(flavour), armed=True), 0.0)
    assert not on_ground.state.armed and on_ground.events == ("disarmed (commanded)",)
    assert rules.disarm(rules.boot(flavour), 0.0).result == MavResult.ACCEPTED                 # already disarmed


@pytest.mark.parametrize("flavour, other", [(Flavour.PX4, None), (Flavour.ARDUPILOT, MavResult.UNSUPPORTED)])
def test_arm_disarm_reads_param1(flavour, other):
    p = params(flavour)
    state = px4() if flavour is Flavour.PX4 else ardupilot(4)
    assert rules.arm_disarm(state, (1.0, 0.0), 0.0, p).state.armed
    assert not rules.arm_disarm(dataclasses.replace(state, armed=True), (0.0, 0.0), 0.0, p).state.armed
    assert rules.arm_disarm(state, (2.0, 0.0), 0.0, p).result == other        # PX4: no acknowledgement at all


# -- take-off -----------------------------------------------------------------------------------------


def test_px4_takeoff_takes_param7_as_amsl_or_mis_takeoff_alt_and_waits_for_arming():
    p = params(Flavour.PX4, MIS_TAKEOFF_ALT=3.5)
    by_param = rules.takeoff(px4(armed=True), takeoff_params(NAN), HOME_AMSL_M, p)
    assert by_param.result == MavResult.ACCEPTED
    assert by_param.state.mode is Mode.TAKEOFF and by_param.state.takeoff_up_m == 3.5
    amsl = rules.takeoff(px4(armed=True), takeoff_params(HOME_AMSL_M + 6.0), HOME_AMSL_M, p)
    assert amsl.state.takeoff_up_m == pytest.approx(6.0)
    pending = rules.takeoff(px4(), takeoff_params(HOME_AMSL_M + 6.0), HOME_AMSL_M, p)         # disarmed: accepted
    assert pending.result == MavResult.ACCEPTED and pending.state.mode is Mode.TAKEOFF
    assert rules.landed_state(pending.state) is LandedState.ON_GROUND
    assert rules.supervise(pending.state, 1.0, 0.0, 0.0, p).state.takeoff_up_m == pytest.approx(6.0)   # waits
    armed = rules.arm(pending.state, 2.0, p).state
    assert armed.takeoff_up_m == pytest.approx(6.0) and rules.landed_state(armed) is LandedState.TAKEOFF
    in_air = rules.takeoff(px4(armed=True, airborne=True), takeoff_params(NAN), HOME_AMSL_M, p, up_m=8.0)
    assert in_air.result == MavResult.ACCEPTED and in_air.state.takeoff_up_m == pytest.approx(11.5)  # 8 m + 3.5 m
    done = rules.supervise(in_air.state, 1.0, 11.45, 0.0, p)
    assert done.state.mode is Mode.HOLD and done.events == (rules.TAKEOFF_COMPLETE,)


def test_px4_raises_a_takeoff_altitude_below_the_minimum_and_says_so():
    p = params(Flavour.PX4)                                                                     # MIS_TAKEOFF_ALT 2.5
    mavproxy = rules.takeoff(px4(armed=True), takeoff_params(3.0), HOME_AMSL_M, p)             # `takeoff 3`: AMSL
    assert mavproxy.state.takeoff_up_m == pytest.approx(2.5)
    assert mavproxy.statustexts == ((MavSeverity.CRITICAL, "Using minimum takeoff altitude: 2.50 m"),)
    assert rules.supervise(mavproxy.state, 1.0, 0.0, 0.0, p).state.takeoff_up_m == pytest.approx(2.5)  # not done
    quiet = rules.takeoff(px4(armed=True), takeoff_params(HOME_AMSL_M + 2.45), HOME_AMSL_M, p)  # within 10 cm
    assert quiet.state.takeoff_up_m == pytest.approx(2.5) and quiet.statustexts == ()
    default = rules.takeoff(px4(armed=True), takeoff_params(NAN), HOME_AMSL_M, p)
    assert default.statustexts == ((MavSeverity.INFO, "Using minimum takeoff altitude: 2.50 m"),)
    higher = rules.takeoff(px4(armed=True), takeoff_params(HOME_AMSL_M + 2.6), HOME_AMSL_M, p)
    assert higher.state.takeoff_up_m == pytest.approx(2.6) and higher.statustexts == ()


@pytest.mark.parametrize("custom_mode, param3, result", [(4, 0.0, MavResult.ACCEPTED), (5, 0.0, MavResult.ACCEPTED),
                                                         (16, 0.0, MavResult.ACCEPTED), (2, 0.0, MavResult.FAILED),
                                                         (2, 1.0, MavResult.ACCEPTED), (13, 0.0, MavResult.FAILED),
                                                         (13, 1.0, MavResult.ACCEPTED), (0, 1.0, MavResult.FAILED)])
def test_ardupilot_takeoff_only_in_modes_with_user_takeoff(custom_mode, param3, result):
    outcome = rules.takeoff(ardupilot(custom_mode, armed=True), takeoff_params(2.0, param3), HOME_AMSL_M,
                            params(Flavour.ARDUPILOT))
    assert outcome.result == result
    assert outcome.state.takeoff_up_m == (2.0 if result == MavResult.ACCEPTED else None)


def test_ardupilot_takeoff_needs_arming_and_a_height_above_the_vehicle():
    p = params(Flavour.ARDUPILOT)
    assert rules.takeoff(ardupilot(4), takeoff_params(2.0), HOME_AMSL_M, p).result == MavResult.FAILED
    assert rules.takeoff(ardupilot(4, armed=True), takeoff_params(0.0), HOME_AMSL_M, p).result == MavResult.FAILED
    flying = ardupilot(4, armed=True, airborne=True)
    assert rules.takeoff(flying, takeoff_params(2.0), HOME_AMSL_M, p).result == MavResult.FAILED


def test_takeoff_completes_near_its_height_px4_then_holds_ardupilot_stays_guided():
    p4 = rules.takeoff(px4(armed=True), takeoff_params(NAN), HOME_AMSL_M, params(Flavour.PX4)).state   # 2.5 m
    assert rules.supervise(p4, 1.0, 2.3, 1.5, params(Flavour.PX4)).state.takeoff_up_m == 2.5
    done = rules.supervise(p4, 1.0, 2.4, 1.5, params(Flavour.PX4))
    assert done.state.takeoff_up_m is None and done.state.mode is Mode.HOLD and done.state.airborne
    assert done.events[-1] == rules.TAKEOFF_COMPLETE
    ap = ardupilot(4, armed=True, takeoff_up_m=2.0)
    assert rules.supervise(ap, 1.0, 2.0, 0.0, params(Flavour.ARDUPILOT)).state.mode is Mode.OFFBOARD


def test_leaving_the_takeoff_mode_ends_the_take_off():
    climbing = px4(Mode.TAKEOFF, armed=True, takeoff_up_m=2.5)
    assert rules.set_mode(climbing, Mode.HOLD, "pilot").state.takeoff_up_m is None
    guided = ardupilot(4, armed=True, takeoff_up_m=2.0)
    assert rules.set_mode(guided, Mode.OFFBOARD, "again").state.takeoff_up_m == 2.0
    assert rules.set_mode(guided, Mode.LAND, "pilot").state.takeoff_up_m is None


# -- landing and disarm -------------------------------------------------------------------------------


def test_touchdown_in_land_when_on_the_ground_and_no_longer_sinking():
    landing = px4(Mode.LAND, armed=True, airborne=True)
    p = params(Flavour.PX4)
    assert rules.supervise(landing, 5.0, 0.05, -0.7, p).state.airborne               # still sinking
    assert rules.supervise(landing, 5.0, 0.2, 0.0, p).state.airborne                 # not down yet
    down = rules.supervise(landing, 5.0, 0.04, -0.1, p)
    assert not down.state.airborne and down.state.touchdown_s == 5.0 and down.events == (rules.TOUCHDOWN,)
    holding = px4(Mode.HOLD, armed=True, airborne=True)
    assert rules.supervise(holding, 5.0, 0.0, 0.0, p).state.airborne                # Hold does not land


def test_airborne_latches_once_armed_and_above_the_ground():
    p = params(Flavour.PX4)
    assert not rules.supervise(px4(armed=True, takeoff_up_m=2.5), 1.0, 0.1, 1.5, p).state.airborne
    assert rules.supervise(px4(armed=True, takeoff_up_m=2.5), 1.0, 0.11, 1.5, p).state.airborne
    assert not rules.supervise(px4(), 1.0, 5.0, 0.0, p).state.airborne                # carried, disarmed


def test_px4_auto_disarm_after_landing_and_before_take_off():
    p = params(Flavour.PX4, COM_DISARM_LAND=2.0, COM_DISARM_PRFLT=10.0)
    landed = px4(Mode.LAND, armed=True, touchdown_s=5.0)
    assert rules.disarm_deadline_s(landed, p) == 7.0
    assert rules.supervise(landed, 6.99, 0.0, 0.0, p).state.armed
    disarmed = rules.supervise(landed, 7.0, 0.0, 0.0, p)
    assert disarmed.events == ("disarmed (landed)", "mode land -> hold (after disarming)")   # armable again
    idle = px4(armed=True, armed_s=1.0)
    assert rules.supervise(idle, 10.99, 0.0, 0.0, p).state.armed
    assert rules.supervise(idle, 11.0, 0.0, 0.0, p).events == ("disarmed (no take-off)",)
    assert rules.disarm_deadline_s(idle, params(Flavour.PX4, COM_DISARM_PRFLT=-1.0)) is None
    assert rules.disarm_deadline_s(px4(armed=True, armed_s=1.0, takeoff_up_m=2.5), p) is None


def test_px4_returns_to_the_last_intended_armable_mode_on_disarming():
    p = params(Flavour.PX4)
    streaming = rules.setpoint(px4(armed=True, airborne=True), 1.0)
    offboard = request(streaming, PX4.custom_mode_for(Mode.OFFBOARD), 1.5, p).state
    lost = rules.supervise(offboard, 10.0, 2.0, 0.0, p).state                     # failsafe Hold: no intention
    landing = rules.set_mode(lost, Mode.LAND, "NAV_LAND").state                    # prevents arming: not kept
    landed = dataclasses.replace(landing, airborne=False)
    back = rules.disarm(landed, 0.0)
    assert back.state.mode is Mode.OFFBOARD and back.events[-1] == "mode land -> offboard (after disarming)"
    climbed = rules.supervise(rules.takeoff(px4(armed=True), takeoff_params(NAN), HOME_AMSL_M, p).state,
                              1.0, 2.5, 0.0, p).state                               # take-off done: Hold intended
    assert rules.disarm(dataclasses.replace(rules.set_mode(climbed, Mode.LAND, "x").state, airborne=False),
                        0.0).state.mode is Mode.HOLD
    ap = dataclasses.replace(ardupilot(9, armed=True), airborne=False)
    assert rules.disarm(ap, 0.0).state.custom_mode == 9                             # ArduPilot stays in Land


def test_ardupilot_auto_disarm_land_detector_in_land_disarm_delay_otherwise():
    p = params(Flavour.ARDUPILOT, DISARM_DELAY=10)
    assert rules.disarm_deadline_s(ardupilot(9, armed=True, touchdown_s=5.0), p) == 5.0 + rules.ARDUPILOT_LAND_DETECT_S
    assert rules.disarm_deadline_s(ardupilot(4, armed=True, touchdown_s=5.0), p) == 15.0
    assert rules.disarm_deadline_s(ardupilot(4, armed=True, armed_s=2.0), p) == 12.0
    never = params(Flavour.ARDUPILOT, DISARM_DELAY=0)
    assert rules.disarm_deadline_s(ardupilot(4, armed=True, armed_s=2.0), never) is None


def test_landed_state():
    assert rules.landed_state(px4()) is LandedState.ON_GROUND
    assert rules.landed_state(px4(armed=True, takeoff_up_m=2.5)) is LandedState.TAKEOFF
    assert rules.landed_state(px4(Mode.LAND, armed=True, airborne=True)) is LandedState.LANDING
    assert rules.landed_state(px4(Mode.OFFBOARD, armed=True, airborne=True)) is LandedState.IN_AIR


def test_speeds_are_the_autopilots_parameters():
    assert rules.climb_speed_m_s(Flavour.PX4, params(Flavour.PX4, MPC_TKO_SPEED=2.0)) == 2.0
    assert rules.climb_speed_m_s(Flavour.ARDUPILOT, params(Flavour.ARDUPILOT, WPNAV_SPEED_UP=150.0)) == 1.5
    assert rules.land_speed_m_s(Flavour.ARDUPILOT, params(Flavour.ARDUPILOT, LAND_SPEED=80)) == 0.8
