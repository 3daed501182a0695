"""The service's lifecycle and failsafes (docs/design.md §8) as a pure state machine.

Each control tick the shell hands `step` what it observed (time, autopilot status, ages of the inputs,
the pipeline's command, requests, outcomes of the actions it ran, a shutdown flag) and gets back what to
do: the setpoint to stream (or none), actions to start, whether to send the heartbeat, health flags and
log events. No I/O and no clock: everything is in the arguments, so every failsafe is a unit test.

    CONNECTING ─link+fresh state─▶ READY ─start─▶ ARMING ─armed─▶ TAKING_OFF ─height─▶ PRESTREAM
    PRESTREAM ─streamed ≥ prestream_s → ask offboard; autopilot reports offboard─▶ NAVIGATING
    commanding phases ─link lost─▶ LINK_LOST ─link+fresh state─▶ NAVIGATING (still offboard) | READY
    commanding phases ─someone else changed the mode─▶ READY (external: no more commands until START)
    NAVIGATING, LINK_LOST ─failsafe hold after our own setpoint gap (retake_after_own_gap)─▶ PRESTREAM
    any phase ─shutdown─▶ STOPPING (zero velocity, hold or land) ─outcome or deadline─▶ DONE
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, replace
from typing import Callable

from pacnav_onboard.core.messages import Request, VelocityCommand
from pacnav_onboard.supervisor import overload
from pacnav_onboard.config.settings import OnboardConfig


class Phase(enum.Enum):
    CONNECTING = "connecting"    # waiting for the autopilot's heartbeat and a fresh local position
    READY = "ready"              # linked, not commanding; waits for a start (auto_takeoff or operator)
    ARMING = "arming"
    TAKING_OFF = "taking_off"
    PRESTREAM = "prestream"      # in the air, streaming zero velocity before asking for offboard
    NAVIGATING = "navigating"    # offboard: streaming the pipeline's command (or zero on a failsafe)
    LINK_LOST = "link_lost"      # heartbeat lost while commanding: silent until link and state are back
    STOPPING = "stopping"        # shutdown: zero velocity and hold/land, then exit
    DONE = "done"


class Action(enum.Enum):
    """Autopilot actions the shell runs asynchronously; each reports back an `Outcome`."""

    ARM = "arm"
    TAKEOFF = "takeoff"
    START_OFFBOARD = "start_offboard"
    HOLD = "hold"
    LAND = "land"


@dataclass(frozen=True)
class Outcome:
    action: Action
    ok: bool
    detail: str = ""


#: phases in which this service has taken (or is taking) control of the vehicle
COMMANDING = frozenset({Phase.ARMING, Phase.TAKING_OFF, Phase.PRESTREAM, Phase.NAVIGATING})


#: MAVLink's heartbeat rate (1 Hz), which autopilots use to judge a companion's link
HEARTBEAT_PERIOD_S = 1.0


def shutdown_action(config: OnboardConfig) -> Action:
    return Action.LAND if config.service.shutdown_action == "land" else Action.HOLD


@dataclass(frozen=True, eq=False)
class Inputs:
    """One tick's observations. Ages are in seconds (inf when nothing was ever received)."""

    now_s: float
    link_up: bool
    armed: bool
    in_air: bool
    offboard: bool                  # autopilot is in the companion-controlled mode
    holding: bool                   # autopilot is in its own position hold
    mode: str                       # the autopilot's mode, for log lines
    external_mode_change: bool      # the link's latched flag: a mode change this service did not ask for
    altitude_m: float | None        # own height in the local frame, None without a position
    yaw_rad: float                  # heading kept by the zero-velocity failsafe
    state_age_s: float
    scan_age_s: float
    command: VelocityCommand | None  # the pipeline's command this tick, None if it did not run
    requests: tuple[Request, ...] = ()
    outcomes: tuple[Outcome, ...] = ()
    shutdown: bool = False
    offboard_left_after_gap_s: float | None = None  # our setpoint gap when the vehicle left offboard
    input_age_s: float = 0.0        # command time - capture of its oldest input (state, scan)
    loop_late_s: float = 0.0        # how late this tick started after its deadline
    clearance_m: float = math.inf   # distance to the nearest scan return or tracked neighbour


@dataclass(frozen=True)
class Health:
    phase: Phase
    link_up: bool
    state_fresh: bool
    scan_fresh: bool
    streaming: bool
    failsafe: str | None            # why a zero velocity replaced the pipeline's command
    external_control: bool          # gave up control to an external mode change
    speed_limit_m_s: float = math.inf   # the overload rule's cap on this tick's command (overload.py)


@dataclass(frozen=True, eq=False)
class Output:
    command: VelocityCommand | None  # setpoint to send this tick; None = send nothing
    actions: tuple[Action, ...]
    heartbeat: bool
    health: Health
    events: tuple[str, ...]
    exit_code: int | None           # set once: the service should exit with it


@dataclass(frozen=True)
class SupervisorState:
    phase: Phase = Phase.CONNECTING
    since_s: float = -math.inf          # when the current phase was entered
    pending: Action | None = None       # lifecycle action awaiting its outcome
    start_wanted: bool = False
    auto_start_used: bool = False
    retry_at_s: float = -math.inf       # no lifecycle action before this
    next_heartbeat_s: float = -math.inf
    external: bool = False
    seen_external_flag: bool = False    # last value of the link's latched flag; its rising edge counts
    stop_deadline_s: float = math.inf


@dataclass(frozen=True, eq=False)
class _Tick:
    """What the rules look at: the inputs, the state and the config, with the freshness verdicts."""

    i: Inputs
    s: SupervisorState
    c: OnboardConfig

    @property
    def state_fresh(self) -> bool:
        return self.i.state_age_s <= self.c.service.state_timeout_s

    @property
    def scan_fresh(self) -> bool:
        return self.i.scan_age_s <= self.c.service.scan_timeout_s

    def outcome(self, action: Action) -> Outcome | None:
        if self.s.pending is not action:
            return None  # late outcome of an abandoned action
        return next((o for o in self.i.outcomes if o.action is action), None)

    def succeeded(self, action: Action) -> bool:
        o = self.outcome(action)
        return o is not None and o.ok

    def failed(self, action: Action) -> bool:
        o = self.outcome(action)
        return o is not None and not o.ok

    @property
    def at_height(self) -> bool:
        alt = self.i.altitude_m
        return self.i.in_air and alt is not None and alt >= self.c.autopilot.takeoff_altitude_m - self.c.autopilot.takeoff_tolerance_m

    @property
    def takeoff_overdue(self) -> bool:
        return self.i.now_s - self.s.since_s > self.c.service.takeoff_timeout_s

    @property
    def failsafe_after_own_gap(self) -> bool:
        """The vehicle holds in the air after leaving offboard while our setpoints had been missing for
        at least the autopilot's loss timeout: its setpoint-loss failsafe (PX4 COM_OF_LOSS_T →
        COM_OBL_RC_ACT; without RC every choice but Land, Return, Terminate and Disarm ends in Hold),
        not a pilot, left it there, and the config says whether to take it back. A pilot's or ground
        station's change comes while we stream, or as another mode than Hold: never taken back."""
        gap_s = self.i.offboard_left_after_gap_s
        return (self.c.service.retake_after_own_gap and gap_s is not None
                and gap_s >= self.c.autopilot.offboard_loss_timeout_s and self.i.holding and self.i.in_air)

    @property
    def may_act(self) -> bool:
        return self.s.pending is None and self.i.now_s >= self.s.retry_at_s

    @property
    def start_due(self) -> bool:
        wanted = self.s.start_wanted or (self.c.service.auto_takeoff and not self.s.auto_start_used)
        return wanted and self.may_act and self.state_fresh


@dataclass(frozen=True)
class _Rule:
    """In `phase`, when `guard` holds: go to `to` (None = stay), start `action`, log `event`."""

    phase: Phase
    guard: Callable[[_Tick], bool]
    to: Phase | None
    action: Action | None = None
    event: str = ""
    retry: bool = False     # try again after the retry delay (a failure, or offboard asked for)
    gives_up: bool = False  # hand the vehicle to whoever changed its mode: no commands until START


# Ordered: the first rule whose phase and guard match fires; at most one per tick.
RULES: tuple[_Rule, ...] = (
    _Rule(Phase.CONNECTING, lambda t: t.i.link_up and t.state_fresh, Phase.READY, event="autopilot link ready"),
    _Rule(Phase.READY, lambda t: t.start_due and t.i.armed and t.i.in_air, Phase.PRESTREAM,
          event="start: already flying, streaming before offboard"),
    _Rule(Phase.READY, lambda t: t.start_due and t.i.armed, Phase.TAKING_OFF, Action.TAKEOFF, "start: taking off"),
    _Rule(Phase.READY, lambda t: t.start_due, Phase.ARMING, Action.ARM, "start: arming"),
    _Rule(Phase.ARMING, lambda t: t.succeeded(Action.ARM), Phase.TAKING_OFF, Action.TAKEOFF, "armed: taking off"),
    _Rule(Phase.ARMING, lambda t: t.failed(Action.ARM), Phase.READY, event="arming failed", retry=True),
    _Rule(Phase.TAKING_OFF, lambda t: t.at_height, Phase.PRESTREAM, event="at take-off height: streaming"),
    _Rule(Phase.TAKING_OFF, lambda t: t.failed(Action.TAKEOFF) and not t.i.in_air, Phase.READY,
          event="take-off refused", retry=True),
    _Rule(Phase.TAKING_OFF, lambda t: t.takeoff_overdue and t.i.in_air, Phase.PRESTREAM,
          event="take-off height not reached in time: streaming from here"),
    _Rule(Phase.TAKING_OFF, lambda t: t.takeoff_overdue, Phase.READY, event="take-off timed out", retry=True),
    _Rule(Phase.PRESTREAM, lambda t: t.i.offboard and t.state_fresh, Phase.NAVIGATING, event="offboard: navigating"),
    _Rule(Phase.PRESTREAM, lambda t: t.failed(Action.START_OFFBOARD), None, event="offboard refused", retry=True),
    # accepted, but the mode has not shown up yet: ask again after the retry delay if it never does
    _Rule(Phase.PRESTREAM, lambda t: t.succeeded(Action.START_OFFBOARD), None, retry=True),
    _Rule(Phase.PRESTREAM, lambda t: (t.may_act and t.state_fresh and t.i.now_s - t.s.since_s >= t.c.autopilot.offboard_prestream_s),
          None, Action.START_OFFBOARD, "asking for offboard", retry=True),
    _Rule(Phase.LINK_LOST, lambda t: t.i.link_up and t.state_fresh and t.i.offboard, Phase.NAVIGATING,
          event="link back, still offboard: navigating"),
    _Rule(Phase.LINK_LOST, lambda t: t.i.link_up and t.state_fresh and t.failsafe_after_own_gap, Phase.PRESTREAM,
          event="link back, autopilot holding after our own setpoint gap: taking the vehicle back"),
    # Otherwise a hold found after the outage may be a pilot's choice: the service does not take the
    # vehicle back by itself (an operator START does).
    _Rule(Phase.LINK_LOST, lambda t: t.i.link_up and t.state_fresh and t.i.in_air and t.i.holding, Phase.READY,
          event="link back, autopilot holding: not re-entering offboard until START", gives_up=True),
    _Rule(Phase.LINK_LOST, lambda t: t.i.link_up and t.state_fresh and not t.i.in_air, Phase.READY,
          event="link back, on the ground"),
    _Rule(Phase.LINK_LOST, lambda t: t.i.link_up and t.state_fresh, Phase.READY,
          event="link back in a mode this service does not fight: not commanding", gives_up=True),
    _Rule(Phase.STOPPING, lambda t: t.outcome(shutdown_action(t.c)) is not None or t.i.now_s >= t.s.stop_deadline_s,
          Phase.DONE, event="stopped"),
)


def _enter(s: SupervisorState, phase: Phase, now_s: float) -> SupervisorState:
    return replace(s, phase=phase, since_s=now_s, pending=None)


def _overrides(t: _Tick) -> tuple[SupervisorState, list[Action], list[str]] | None:
    """Transitions that apply whatever the phase: shutdown, link loss, external mode change, requests."""
    i, s, c = t.i, t.s, t.c
    if s.phase is Phase.DONE:
        return s, [], []
    if i.shutdown and s.phase is not Phase.STOPPING:
        if s.phase in COMMANDING and i.link_up and i.in_air:
            stopping = replace(_enter(s, Phase.STOPPING, i.now_s), pending=shutdown_action(c),
                               stop_deadline_s=i.now_s + c.service.shutdown_timeout_s)
            return stopping, [shutdown_action(c)], [f"shutdown: zero velocity, {shutdown_action(c).value}"]
        return _enter(s, Phase.DONE, i.now_s), [], ["shutdown: not commanding, exiting"]
    if not i.link_up:
        if s.phase in COMMANDING:
            return _enter(s, Phase.LINK_LOST, i.now_s), [], ["autopilot link lost: setpoint stream stopped"]
        if s.phase is Phase.READY:
            return _enter(s, Phase.CONNECTING, i.now_s), [], ["autopilot link lost"]
        if s.phase is Phase.STOPPING:
            return _enter(s, Phase.DONE, i.now_s), [], ["autopilot link lost while stopping: exiting"]
        return None
    taken_over = i.external_mode_change and not s.seen_external_flag
    if s.phase is Phase.NAVIGATING and not i.offboard and not taken_over and t.failsafe_after_own_gap:
        return (_enter(s, Phase.PRESTREAM, i.now_s), [],
                ["autopilot failsafe after our own setpoint gap: taking the vehicle back"])
    if s.phase in COMMANDING and (taken_over or (s.phase is Phase.NAVIGATING and not i.offboard)):
        ready = replace(_enter(s, Phase.READY, i.now_s), external=True, start_wanted=False)
        return ready, [], [f"mode changed to {i.mode} by someone else: not commanding until START"]
    for request in i.requests:
        if request is Request.START and s.phase is Phase.READY:
            return replace(s, start_wanted=True, external=False, retry_at_s=-math.inf), [], ["operator: start"]
        if request in (Request.HOLD, Request.LAND) and s.phase in COMMANDING | {Phase.READY} and i.in_air:
            action = Action.HOLD if request is Request.HOLD else Action.LAND
            ready = replace(_enter(s, Phase.READY, i.now_s), start_wanted=False)
            return ready, [action], [f"operator: {action.value}"]
    return None


def _apply_rules(t: _Tick) -> tuple[SupervisorState, list[Action], list[str]]:
    s, now = t.s, t.i.now_s
    for rule in RULES:
        if rule.phase is not s.phase or not rule.guard(t):
            continue
        # a firing rule settles the pending action (a transition abandons it) and may start the next one
        nxt = _enter(s, rule.to, now) if rule.to is not None else replace(s, pending=None)
        nxt = replace(nxt, pending=rule.action)
        if rule.phase is Phase.READY:  # every READY rule is a start: consume it
            nxt = replace(nxt, auto_start_used=True, start_wanted=False, external=False)
        if rule.retry:
            # back to READY after a failure means: start again once the delay is over
            nxt = replace(nxt, retry_at_s=now + t.c.service.retry_delay_s,
                          start_wanted=nxt.start_wanted or rule.to is Phase.READY)
        if rule.gives_up:
            nxt = replace(nxt, external=True, start_wanted=False)
        return nxt, [rule.action] if rule.action else [], [rule.event] if rule.event else []
    return s, [], []


def _command(t: _Tick, phase: Phase) -> tuple[VelocityCommand | None, str | None]:
    stop = VelocityCommand.stop(t.i.yaw_rad)
    if phase in (Phase.PRESTREAM, Phase.STOPPING):
        return stop, None
    if phase is not Phase.NAVIGATING:
        return None, None
    if not t.state_fresh:
        return stop, "state_stale"
    if not t.scan_fresh:
        return stop, "scan_stale"
    if t.i.command is None:
        return stop, "no_command"
    return overload.limit(t.i.command, _speed_limit_m_s(t)), None


def _speed_limit_m_s(t: _Tick) -> float:
    exposure = overload.exposure_s(t.i.input_age_s, 1.0 / t.c.planner.rate_hz, t.i.loop_late_s)
    return overload.speed_limit_m_s(t.i.clearance_m, exposure, t.c.service.stale_share_of_clearance)


def step(state: SupervisorState, inputs: Inputs, config: OnboardConfig) -> tuple[SupervisorState, Output]:
    """Advance the supervisor by one control tick."""
    tick = _Tick(inputs, state, config)
    nxt, actions, events = _overrides(tick) or _apply_rules(tick)
    nxt = replace(nxt, seen_external_flag=inputs.external_mode_change)
    tick = _Tick(inputs, nxt, config)
    command, failsafe = _command(tick, nxt.phase)

    # 1 µs of slack: ticks land on a float grid, and rounding must not slip a beat by a whole tick
    heartbeat = nxt.phase is not Phase.DONE and inputs.now_s >= nxt.next_heartbeat_s - 1e-6
    if heartbeat:  # on a fixed grid; resynchronised after a stall rather than sent in a burst
        due = nxt.next_heartbeat_s + HEARTBEAT_PERIOD_S
        nxt = replace(nxt, next_heartbeat_s=due if due > inputs.now_s else inputs.now_s + HEARTBEAT_PERIOD_S)

    health = Health(phase=nxt.phase, link_up=inputs.link_up, state_fresh=tick.state_fresh,
                    scan_fresh=tick.scan_fresh, streaming=command is not None, failsafe=failsafe,
                    external_control=nxt.external, speed_limit_m_s=_speed_limit_m_s(tick))
    return nxt, Output(command=command, actions=tuple(actions), heartbeat=heartbeat, health=health,
                       events=tuple(events), exit_code=0 if nxt.phase is Phase.DONE else None)


def on_fault(state: SupervisorState, inputs: Inputs, config: OnboardConfig) -> Output:
    """What to do when the service is crashing: if it was commanding a flying vehicle, a zero velocity
    and the shutdown action (hold or land), so the autopilot does not fly on the last setpoint."""
    commanding = state.phase in COMMANDING | {Phase.STOPPING} and inputs.link_up
    health = Health(phase=state.phase, link_up=inputs.link_up, state_fresh=False, scan_fresh=False,
                    streaming=commanding, failsafe="fault", external_control=state.external)
    return Output(command=VelocityCommand.stop(inputs.yaw_rad) if commanding else None,
                  actions=(shutdown_action(config),) if commanding and inputs.in_air else (),
                  heartbeat=False, health=health, events=("fault: failsafe",), exit_code=1)
