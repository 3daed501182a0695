"""The lifecycle and failsafe state machine, driven tick by tick with hand-made inputs."""

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from pacnav_onboard.config.settings import OnboardConfig, ServiceSettings
from pacnav_onboard.core.messages import VelocityCommand
from pacnav_onboard.supervisor.supervisor import (
    Action,
    Health,
    Inputs,
    Outcome,
    Phase,
    Request,
    SupervisorState,
    on_fault,
    shutdown_action,
    step,
)

def configured(**service) -> OnboardConfig:
    """The defaults (0.5 s state and scan timeouts, 2 m take-off, 1.2 s pre-stream, hold on shutdown) with
    auto take-off on and `service` keys overridden."""
    return OnboardConfig(service=ServiceSettings(**{"auto_takeoff": True, **service}))


CONFIG = configured()
DT = 0.05
GO = VelocityCommand(np.array([1.0, 0.0, 0.0]), 0.3)


def observe(now_s, **kw) -> Inputs:
    """A linked, fresh, on-the-ground vehicle unless overridden."""
    base = dict(now_s=now_s, link_up=True, armed=False, in_air=False, offboard=False, holding=False,
                mode="manual", external_mode_change=False, altitude_m=0.0, yaw_rad=0.3, state_age_s=0.02,
                scan_age_s=0.05, command=GO)
    base.update(kw)
    return Inputs(**base)


class Drive:
    """Steps the supervisor on a 20 Hz grid over a mutable picture of the vehicle."""

    def __init__(self, config=CONFIG, **vehicle):
        self.config, self.state, self.t = config, SupervisorState(), 0.0
        self.vehicle = dict(vehicle)
        self.outputs = []

    def tick(self, **once):
        self.t += DT
        self.state, out = step(self.state, observe(self.t, **{**self.vehicle, **once}), self.config)
        self.outputs.append(out)
        return out

    def run(self, seconds, **once):
        return [self.tick(**once) for _ in range(round(seconds / DT))]

    @property
    def phase(self):
        return self.state.phase


def arm(drive: Drive) -> None:
    """From the first tick to taking off: the start arms, the autopilot accepts, take-off is asked for."""
    assert drive.tick().health.phase is Phase.READY
    out = drive.tick()
    assert out.actions == (Action.ARM,) and drive.phase is Phase.ARMING
    drive.vehicle.update(armed=True)
    out = drive.tick(outcomes=(Outcome(Action.ARM, True),))
    assert out.actions == (Action.TAKEOFF,) and drive.phase is Phase.TAKING_OFF


def fly_to_navigating(drive: Drive) -> None:
    """Arm, take off, pre-stream and enter offboard, answering each action like an autopilot would."""
    arm(drive)
    drive.vehicle.update(in_air=True, altitude_m=1.9, mode="hold", holding=True)
    out = drive.tick(outcomes=(Outcome(Action.TAKEOFF, True),))
    assert drive.phase is Phase.PRESTREAM
    outs = drive.run(1.3)
    assert all(o.command is not None and not o.command.velocity_enu_m_s.any() for o in outs)
    asked = [o for o in outs if Action.START_OFFBOARD in o.actions]
    assert len(asked) == 1
    drive.vehicle.update(mode="offboard", offboard=True, holding=False)
    drive.tick(outcomes=(Outcome(Action.START_OFFBOARD, True),))
    assert drive.phase is Phase.NAVIGATING


def is_zero(command) -> bool:
    return command is not None and not np.any(command.velocity_enu_m_s)


def test_connects_only_with_link_and_fresh_state():
    d = Drive(CONFIG)
    assert d.tick(link_up=False).health.phase is Phase.CONNECTING
    assert d.tick(state_age_s=math.inf).health.phase is Phase.CONNECTING
    assert d.tick().health.phase is Phase.READY


def test_full_lifecycle_to_navigation_streams_the_pipeline_command():
    d = Drive(CONFIG)
    fly_to_navigating(d)
    out = d.tick()
    assert out.command is GO and out.health.failsafe is None and out.health.streaming


def test_without_auto_start_waits_for_an_operator_start():
    d = Drive(configured(auto_takeoff=False))
    outs = d.run(5.0)
    assert d.phase is Phase.READY and not any(o.actions for o in outs)
    d.tick(requests=(Request.START,))
    assert d.tick().actions == (Action.ARM,)


def test_a_restart_in_the_air_skips_arming_and_take_off():
    d = Drive(CONFIG, armed=True, in_air=True, altitude_m=2.0, holding=True, mode="hold")
    d.run(0.1)
    assert d.phase is Phase.PRESTREAM


def test_stale_scan_or_state_or_missing_command_streams_zero_velocity_within_one_tick():
    d = Drive(CONFIG)
    fly_to_navigating(d)
    for stale, reason in ((dict(scan_age_s=0.6), "scan_stale"), (dict(state_age_s=0.6), "state_stale"),
                          (dict(command=None), "no_command")):
        out = d.tick(**stale)
        assert is_zero(out.command) and out.command.yaw_rad == 0.3 and out.health.failsafe == reason
        assert d.phase is Phase.NAVIGATING
        assert d.tick().command is GO


def test_link_loss_stops_the_stream_and_a_hold_not_known_as_our_gap_is_not_overridden():
    d = Drive(CONFIG)
    fly_to_navigating(d)
    d.vehicle.update(link_up=False, state_age_s=math.inf)
    assert all(o.command is None for o in d.run(2.0))
    assert d.phase is Phase.LINK_LOST
    d.vehicle.update(link_up=True)           # heartbeat back, no new local position yet
    assert all(o.command is None for o in d.run(1.0))
    d.vehicle.update(state_age_s=0.01)       # PX4 fell back to hold meanwhile, or a pilot chose it
    d.vehicle.update(offboard=False, holding=True, mode="hold")
    outs = d.run(5.0)
    assert d.phase is Phase.READY and d.state.external          # the hold is not overridden
    assert all(o.command is None and not o.actions for o in outs)
    d.tick(requests=(Request.START,))                            # the operator takes it back
    outs = d.run(1.5)
    assert d.phase is Phase.PRESTREAM and any(Action.START_OFFBOARD in o.actions for o in outs)


def test_link_back_holding_after_our_own_gap_is_taken_back_unless_configured_not_to():
    for retake, phase in ((True, Phase.PRESTREAM), (False, Phase.READY)):
        d = Drive(configured(retake_after_own_gap=retake))
        fly_to_navigating(d)
        d.vehicle.update(link_up=False, state_age_s=math.inf)
        d.run(6.0)
        # PX4's COM_OF_LOSS_T failsafe held the vehicle: it left offboard 6 s after our last setpoint
        d.vehicle.update(link_up=True, state_age_s=0.01, offboard=False, holding=True, mode="hold",
                         offboard_left_after_gap_s=6.0)
        outs = d.run(1.5)
        assert d.phase is phase and d.state.external is not retake
        asked = [o for o in outs if Action.START_OFFBOARD in o.actions]
        assert (len(asked) == 1) is retake and all(o.command is None for o in outs) is not retake
        if retake:
            assert all(is_zero(o.command) for o in outs)                   # the pre-stream, then offboard


def test_failsafe_hold_while_linked_after_our_gap_is_taken_back_a_pilots_change_never():
    d = Drive(CONFIG)
    fly_to_navigating(d)
    d.vehicle.update(offboard=False, holding=True, mode="hold", offboard_left_after_gap_s=1.2)   # > COM_OF_LOSS_T
    out = d.tick()
    assert d.phase is Phase.PRESTREAM and not out.health.external_control
    assert out.events == ("autopilot failsafe after our own setpoint gap: taking the vehicle back",)
    for change in (dict(offboard_left_after_gap_s=0.6),                     # shorter than the autopilot's timeout
                   dict(offboard_left_after_gap_s=None),                    # left while we streamed
                   dict(offboard_left_after_gap_s=1.2, holding=False, mode="manual"),   # not the failsafe's hold
                   dict(offboard_left_after_gap_s=1.2, external_mode_change=True)):     # the link saw someone
        d = Drive(CONFIG)
        fly_to_navigating(d)
        d.vehicle.update({"offboard": False, "holding": True, "mode": "hold", **change})
        outs = d.run(5.0)
        assert d.phase is Phase.READY and d.state.external, change
        assert all(o.command is None and not o.actions for o in outs), change


def test_link_back_still_offboard_resumes_navigation():
    d = Drive(CONFIG)
    fly_to_navigating(d)
    d.tick(link_up=False)
    out = d.tick()
    assert d.phase is Phase.NAVIGATING and out.command is GO


def test_link_back_in_a_foreign_mode_is_not_fought():
    d = Drive(CONFIG)
    fly_to_navigating(d)
    d.tick(link_up=False)
    d.vehicle.update(offboard=False, mode="rtl")
    outs = d.run(5.0)
    assert d.phase is Phase.READY and d.state.external and all(o.command is None and not o.actions for o in outs)


def test_external_mode_change_stops_commanding_until_start():
    d = Drive(CONFIG)
    fly_to_navigating(d)
    d.vehicle.update(offboard=False, mode="manual", external_mode_change=True)
    out = d.tick()
    assert d.phase is Phase.READY and out.command is None and out.health.external_control
    assert all(o.command is None and not o.actions for o in d.run(10.0))  # auto start is not re-used
    d.tick(requests=(Request.START,))
    d.vehicle.update(mode="hold", holding=True)
    outs = d.run(1.5)
    assert d.phase is Phase.PRESTREAM  # the latched flag is not a new take-over
    assert any(Action.START_OFFBOARD in o.actions for o in outs)


def test_external_change_during_take_off_is_respected():
    d = Drive(CONFIG)
    arm(d)
    assert d.phase is Phase.TAKING_OFF
    d.tick(external_mode_change=True, mode="land")
    assert d.phase is Phase.READY


def test_sigterm_while_navigating_streams_zero_holds_and_exits():
    d = Drive(CONFIG)
    fly_to_navigating(d)
    out = d.tick(shutdown=True)
    assert d.phase is Phase.STOPPING and is_zero(out.command) and out.actions == (Action.HOLD,)
    out = d.tick(shutdown=True)
    assert is_zero(out.command) and out.exit_code is None
    out = d.tick(shutdown=True, outcomes=(Outcome(Action.HOLD, True),))
    assert d.phase is Phase.DONE and out.exit_code == 0 and out.command is None


def test_sigterm_hold_that_never_answers_exits_at_the_deadline():
    d = Drive(CONFIG)
    fly_to_navigating(d)
    outs = d.run(2.0, shutdown=True)
    done = [k for k, o in enumerate(outs) if o.exit_code == 0]
    assert done and 1.5 <= done[0] * DT <= 1.5 + 2 * DT


def test_sigterm_lands_when_configured_and_exits_at_once_when_not_commanding():
    d = Drive(configured(shutdown_action="land"))
    fly_to_navigating(d)
    assert d.tick(shutdown=True).actions == (Action.LAND,)
    idle = Drive(configured(auto_takeoff=False))
    idle.tick()
    out = idle.tick(shutdown=True)
    assert out.exit_code == 0 and out.command is None and not out.actions


def test_refused_arming_is_retried_after_the_delay():
    d = Drive(CONFIG)
    d.tick()
    assert d.tick().actions == (Action.ARM,)
    d.tick(outcomes=(Outcome(Action.ARM, False, "pre-arm check"),))
    assert d.phase is Phase.READY
    arms = [k for k, o in enumerate(d.run(4.0)) if Action.ARM in o.actions]
    assert len(arms) == 1 and arms[0] * DT >= 3.0 - 2 * DT


def test_late_outcomes_of_abandoned_actions_are_ignored():
    d = Drive(CONFIG)
    d.tick()
    d.tick()                                        # ARM pending
    d.tick(link_up=False)                           # abandoned
    d.tick()
    d.tick(outcomes=(Outcome(Action.ARM, True),))   # arrives late
    assert d.phase is not Phase.TAKING_OFF


def test_refused_offboard_is_retried_and_the_stream_continues():
    d = Drive(CONFIG, armed=True, in_air=True, altitude_m=2.0, holding=True, mode="hold")
    outs = d.run(1.4)
    assert sum(Action.START_OFFBOARD in o.actions for o in outs) == 1
    out = d.tick(outcomes=(Outcome(Action.START_OFFBOARD, False, "denied"),))
    assert is_zero(out.command) and d.phase is Phase.PRESTREAM
    outs = d.run(3.1)
    assert sum(Action.START_OFFBOARD in o.actions for o in outs) == 1 and all(is_zero(o.command) for o in outs)


def test_take_off_that_never_reaches_the_height_streams_from_where_it_is():
    d = Drive(configured(takeoff_timeout_s=2.0))
    arm(d)
    d.vehicle.update(in_air=True, altitude_m=1.0)
    d.run(2.1)
    assert d.phase is Phase.PRESTREAM


def test_operator_hold_hands_the_vehicle_back():
    d = Drive(CONFIG)
    fly_to_navigating(d)
    out = d.tick(requests=(Request.HOLD,))
    assert out.actions == (Action.HOLD,) and out.command is None and d.phase is Phase.READY


def test_heartbeat_at_one_hertz_also_while_the_link_is_down():
    d = Drive(CONFIG)
    outs = d.run(3.0) + d.run(3.0, link_up=False)
    beats = [k for k, o in enumerate(outs) if o.heartbeat]
    assert len(beats) == 6 and np.allclose(np.diff(beats), 20)


def test_fault_failsafe_zeroes_and_holds_only_when_commanding():
    d = Drive(CONFIG)
    fly_to_navigating(d)
    out = on_fault(d.state, observe(d.t, in_air=True), CONFIG)
    assert is_zero(out.command) and out.actions == (Action.HOLD,) and out.exit_code == 1
    assert out.health == Health(phase=Phase.NAVIGATING, link_up=True, state_fresh=False, scan_fresh=False,
                                streaming=True, failsafe="fault", external_control=False)
    assert out.heartbeat is False and out.events == ("fault: failsafe",)
    idle = Drive(configured(auto_takeoff=False))
    idle.tick()
    out = on_fault(idle.state, observe(idle.t), CONFIG)
    assert out.command is None and not out.actions and out.exit_code == 1


observation = st.fixed_dictionaries(dict(
    link_up=st.booleans(), armed=st.booleans(), in_air=st.booleans(), offboard=st.booleans(),
    holding=st.booleans(), external_mode_change=st.booleans(),
    state_age_s=st.sampled_from([0.01, 0.4, 0.6, math.inf]), scan_age_s=st.sampled_from([0.01, 0.6, math.inf]),
    command=st.sampled_from([GO, None]),
    requests=st.lists(st.sampled_from(list(Request)), max_size=1).map(tuple),
    outcomes=st.lists(st.builds(Outcome, st.sampled_from(list(Action)), st.booleans()), max_size=1).map(tuple),
    shutdown=st.booleans()))


@settings(max_examples=200, deadline=None)
@given(st.lists(observation, min_size=1, max_size=120))
def test_never_streams_motion_unless_navigating_with_fresh_inputs_and_never_without_link(sequence):
    state, t = SupervisorState(), 0.0
    for kw in sequence:
        t += DT
        state, out = step(state, observe(t, **kw), CONFIG)
        if out.command is not None:
            assert kw["link_up"]
            if np.any(out.command.velocity_enu_m_s):
                assert state.phase is Phase.NAVIGATING
                assert kw["state_age_s"] <= 0.5 and kw["scan_age_s"] <= 0.5 and kw["offboard"]
        if state.phase is Phase.DONE:
            assert out.exit_code == 0
            break


def test_each_input_is_judged_by_its_own_timeout_and_the_timeout_itself_is_fresh():
    d = Drive(configured(state_timeout_s=0.25, scan_timeout_s=1.0))
    fly_to_navigating(d)
    checks = (
        (dict(state_age_s=0.25, scan_age_s=1.0), None),             # both exactly at their timeout
        (dict(state_age_s=0.5, scan_age_s=0.05), "state_stale"),    # within the scan timeout, not its own
        (dict(state_age_s=0.02, scan_age_s=0.5), None),             # within its own, beyond the state timeout
        (dict(state_age_s=0.02, scan_age_s=1.0 + 1e-9), "scan_stale"),
        (dict(state_age_s=0.25 + 1e-9, scan_age_s=0.05), "state_stale"),
    )
    for ages, failsafe in checks:
        out = d.tick(**ages)
        assert d.phase is Phase.NAVIGATING, ages
        assert out.health.failsafe == failsafe, ages
        assert out.command is GO if failsafe is None else is_zero(out.command), ages
        assert out.health.state_fresh is (failsafe != "state_stale") and out.health.scan_fresh is (failsafe != "scan_stale")


def test_fault_while_flying_uncommanded_or_commanding_on_the_ground_starts_no_action():
    # READY in the air: someone else flies the vehicle; a crash here must not send it a hold
    d = Drive(CONFIG)
    fly_to_navigating(d)
    d.tick(requests=(Request.HOLD,))
    assert d.phase is Phase.READY
    out = on_fault(d.state, observe(d.t, in_air=True), CONFIG)
    assert out.command is None and not out.actions and not out.health.streaming
    # arming on the ground: zero velocity, but no hold or land for a vehicle that is not flying
    arming = Drive(CONFIG)
    arming.tick()
    arming.tick()
    assert arming.phase is Phase.ARMING
    out = on_fault(arming.state, observe(arming.t), CONFIG)
    assert is_zero(out.command) and not out.actions and out.health.streaming and out.health.failsafe == "fault"


def test_prestream_lasts_its_full_time_after_a_slow_take_off():
    d = Drive(CONFIG)
    arm(d)
    d.vehicle.update(in_air=True, altitude_m=1.0)
    d.run(2.0)                                           # climbing slowly
    d.vehicle.update(altitude_m=2.0)
    d.tick()
    assert d.phase is Phase.PRESTREAM
    asked = [k for k, o in enumerate(d.run(1.5)) if Action.START_OFFBOARD in o.actions]
    assert len(asked) == 1 and (asked[0] + 1) * DT >= CONFIG.autopilot.offboard_prestream_s - 1e-9


def test_start_after_an_operator_hold_that_interrupted_a_pending_offboard_request():
    d = Drive(CONFIG, armed=True, in_air=True, altitude_m=2.0, holding=True, mode="hold")
    outs = d.run(1.4)
    assert any(Action.START_OFFBOARD in o.actions for o in outs) and d.state.pending is Action.START_OFFBOARD
    assert d.tick(requests=(Request.HOLD,)).actions == (Action.HOLD,) and d.phase is Phase.READY
    d.tick(requests=(Request.START,))
    outs = d.run(1.5)
    assert d.phase is Phase.PRESTREAM and any(Action.START_OFFBOARD in o.actions for o in outs)


def test_an_operator_start_is_used_once_a_landing_during_link_loss_does_not_fly_again():
    d = Drive(configured(auto_takeoff=False))
    d.tick()
    d.tick(requests=(Request.START,))
    assert d.tick().actions == (Action.ARM,)
    d.vehicle.update(armed=True)
    d.tick(outcomes=(Outcome(Action.ARM, True),))
    d.vehicle.update(in_air=True, altitude_m=2.0, mode="hold", holding=True)
    d.run(1.5)
    d.vehicle.update(mode="offboard", offboard=True, holding=False)
    d.tick(outcomes=(Outcome(Action.START_OFFBOARD, True),))
    assert d.phase is Phase.NAVIGATING
    d.tick(link_up=False)
    d.vehicle.update(armed=False, in_air=False, altitude_m=0.0, offboard=False, mode="land")   # landed meanwhile
    d.tick()
    assert d.phase is Phase.READY
    assert not any(o.actions for o in d.run(5.0)) and d.phase is Phase.READY


def test_an_operator_start_acts_at_once_even_within_the_retry_delay():
    d = Drive(CONFIG)
    d.tick()
    assert d.tick().actions == (Action.ARM,)
    d.tick(outcomes=(Outcome(Action.ARM, False, "pre-arm check"),))
    d.run(0.5)
    out = d.tick(requests=(Request.START,))
    assert out.events == ("operator: start",) and not out.health.external_control
    out = d.tick()
    assert out.actions == (Action.ARM,) and out.health.external_control is False


def test_requests_act_only_where_they_mean_something():
    d = Drive(CONFIG)
    fly_to_navigating(d)
    out = d.tick(requests=(Request.START,))              # already flying this service's mission
    assert d.phase is Phase.NAVIGATING and out.command is GO and not out.actions
    assert d.tick(requests=(Request.LAND,)).actions == (Action.LAND,) and d.phase is Phase.READY
    d.vehicle.update(offboard=False, mode="land")
    out = d.tick(requests=(Request.HOLD,))               # READY in the air: hold, and nothing else
    assert out.actions == (Action.HOLD,) and out.command is None
    assert not any(o.actions or o.command for o in d.run(2.0)) and d.phase is Phase.READY
    # a start that cannot act yet (stale state) is cancelled by a hold
    d.tick(requests=(Request.START,), state_age_s=5.0)
    assert d.tick(requests=(Request.HOLD,), state_age_s=5.0).actions == (Action.HOLD,)
    assert not any(o.actions or o.command for o in d.run(2.0)) and d.phase is Phase.READY
    # on the ground, and while the link is back without a fresh state, a hold does nothing
    ground = Drive(configured(auto_takeoff=False))
    ground.tick()
    assert not ground.tick(requests=(Request.HOLD,)).actions
    lost = Drive(CONFIG)
    fly_to_navigating(lost)
    lost.tick(link_up=False)
    assert not lost.tick(requests=(Request.HOLD,), state_age_s=5.0).actions and lost.phase is Phase.LINK_LOST


def test_shutdown_while_someone_else_flies_exits_without_touching_the_vehicle():
    d = Drive(CONFIG)
    fly_to_navigating(d)
    d.tick(requests=(Request.HOLD,))
    out = d.tick(shutdown=True)
    assert d.phase is Phase.DONE and out.exit_code == 0 and not out.actions and out.command is None


def test_heartbeat_keeps_its_grid_between_ticks_and_resynchronises_after_a_stall():
    drive = Drive(CONFIG)
    beats = []
    for k in range(1, 14):                               # ticks every 0.375 s: the grid is 0.375 + k s
        drive.t = k * 0.375 - DT
        if drive.tick().heartbeat:
            beats.append(drive.t)
    assert beats == [0.375, 1.5, 2.625, 3.375, 4.5]
    drive.t = 6.375 - DT                                 # a stall: the beat after the next one is due now
    assert drive.tick().heartbeat
    drive.t = 6.75 - DT
    assert not drive.tick().heartbeat                    # no burst: the next one is a period later
    drive.t = 7.375 - DT
    assert drive.tick().heartbeat


def test_the_health_reports_the_link_and_the_events_are_never_empty():
    d = Drive(CONFIG)
    out = d.tick()
    assert out.events == ("autopilot link ready",) and out.health.link_up is True
    assert d.tick(link_up=False).health.link_up is False
    d = Drive(CONFIG)
    fly_to_navigating(d)
    assert all(event for o in d.outputs for event in o.events)
    accepted = Drive(CONFIG, armed=True, in_air=True, altitude_m=2.0, holding=True, mode="hold")
    accepted.run(1.4)
    out = accepted.tick(outcomes=(Outcome(Action.START_OFFBOARD, True),))   # the mode has not changed yet
    assert out.events == () and accepted.phase is Phase.PRESTREAM


def test_link_loss_while_idle_reconnects_and_while_stopping_exits():
    d = Drive(configured(auto_takeoff=False))
    d.tick()
    assert d.tick(link_up=False).health.phase is Phase.CONNECTING
    assert d.tick().health.phase is Phase.READY
    stopping = Drive(CONFIG)
    fly_to_navigating(stopping)
    stopping.tick(shutdown=True)
    out = stopping.tick(shutdown=True, link_up=False)
    assert out.health.phase is Phase.DONE and out.exit_code == 0 and out.command is None


def test_the_shutdown_action_is_the_configured_one():
    assert shutdown_action(configured(shutdown_action="land")) is Action.LAND
    assert shutdown_action(configured(shutdown_action="hold")) is Action.HOLD
