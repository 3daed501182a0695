"""A MAVLink vehicle per simulated drone, flavoured like PX4 or ArduPilot Copter.

No PX4 or ArduPilot SITL can be installed here, so this plays the autopilot closely enough that real,
independent clients (MAVSDK, MAVProxy) and the project's own link fly it. `VehicleEmulator` is
sans-I/O: `handle(msg, now_s)` answers one message (`messages`), `control(now_s)` applies the
autopilot's time-driven rules (`rules`) and returns what the flight controller asks of the airframe,
`set_state(state)` hands back the stepped vehicle, and `telemetry(now_s)` returns the messages due
(`telemetry`). A simulator world that owns the vehicle states steps them lock-step between `control`
and `set_state`; `tick` does all three with `sim_bridge.vehicles.step` for the stand-alone case.
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass
from typing import Mapping

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from drivers.autopilot import Flavour, Mode
from drivers.mavlink_signing import UNSIGNED_ALWAYS_ACCEPTED
from drivers.mavlink_tables import FLAVOURS, LandedState, MavComponent, MavResult

from ..scenario import DynamicsSpec
from ..vehicles import VehicleState, initial_state, step
from . import messages, rules
from .messages import Setpoint
from .parameters import Parameters
from .telemetry import Streams

_POSITION_GAIN_PER_S = 1.5     # position error → velocity in hold, take-off and position setpoints
_HOLD_SPEED_MAX_M_S = 2.0
_VERTICAL_SPEED_MAX_M_S = 3.0
_RTL_ARRIVED_M = 0.3           # horizontally this close to home, RTL descends


@dataclass(frozen=True)
class EmulatorSnapshot:
    """What a test or the simulator may look at, taken on the emulator's own thread."""

    t_s: float
    mode: Mode
    custom_mode: int
    armed: bool
    landed_state: LandedState
    position_enu_m: np.ndarray
    velocity_enu_m_s: np.ndarray
    yaw_rad: float
    setpoints_received: int
    last_setpoint_s: float
    mode_commands_received: int
    events: tuple[tuple[float, str], ...]
    frames_rejected: Mapping[str, int]      # by reason: "unsigned", "bad signature", "malformed"


class VehicleEmulator:
    """One simulated autopilot (component 1 of `system_id`) flying `state` with the
    `sim_bridge.vehicles` model."""

    def __init__(self, system_id: int, flavour: Flavour, *, now_s: float, start_world_m=(0.0, 0.0, 0.0),
                 yaw_rad: float = 0.0, dynamics: DynamicsSpec = DynamicsSpec(),
                 parameters: Mapping[str, float] | None = None, message_intervals_s: Mapping[int, float] | None = None,
                 component_id: int = MavComponent.AUTOPILOT1,
                 home_lat_deg: float = 47.397742, home_lon_deg: float = 8.545594, home_alt_m: float = 488.0) -> None:
        self.system_id = system_id
        self.component_id = component_id
        self.flavour = flavour
        self.table = FLAVOURS[flavour]
        self.dynamics = dynamics
        self.parameters = Parameters(flavour, system_id, parameters)
        self.state: VehicleState = initial_state(start_world_m, yaw_rad)
        self.rules = rules.boot(flavour)
        self.streams = Streams(message_intervals_s)
        self.home = (home_lat_deg, home_lon_deg, home_alt_m)
        self.boot_s = now_s
        self._mav = mavlink.MAVLink(None, system_id, component_id)
        self._hold_enu_m = self.state.local_position_enu_m()
        self._setpoint: Setpoint | None = None
        self._yaw_target_rad: float | None = None
        self._last_control_s = now_s
        self.setpoints_received = 0
        self.mode_commands_received = 0
        self.signing_key: bytes | None = None          # provisioned by SETUP_SIGNING
        self._stream_timestamps: dict = {}             # the signing streams heard, across parser resets
        self.frames_rejected: collections.Counter[str] = collections.Counter()
        self.events: collections.deque[tuple[float, str]] = collections.deque(maxlen=200)
        self._statustexts: list = []       # STATUSTEXT the rules announced, sent with the next telemetry

    @property
    def mode(self) -> Mode:
        return self.rules.mode

    @property
    def armed(self) -> bool:
        return self.rules.armed

    def param(self, name: str) -> float:
        return self.parameters[name]

    def landed_state(self) -> LandedState:
        return rules.landed_state(self.rules)

    # -- MAVLink 2 signing, as PX4's mavlink_sign_control.cpp (ArduPilot's GCS_Signing.cpp alike) ------

    def setup_signing(self, key: bytes, initial_timestamp: int, now_s: float) -> None:
        """SETUP_SIGNING: a key (all zeros with timestamp 0 switches signing off). From then on outgoing
        frames are signed, and unsigned ones are refused where `signing_required`."""
        enabled = initial_timestamp != 0 or any(key)
        self.signing_key = bytes(key) if enabled else None
        signing = self._mav.signing
        signing.secret_key, signing.sign_outgoing = self.signing_key, enabled
        signing.timestamp, signing.link_id = int(initial_timestamp), 0
        self.events.append((now_s, "signing on" if enabled else "signing off"))

    def signing_required(self) -> bool:
        """PX4: MAV_SIGN_CFG 1 (all but USB, and this vehicle has none) or 2; ArduPilot: whenever a key
        is set (GCS_Signing.cpp lets unsigned frames in over USB only)."""
        return self.signing_key is not None and (self.flavour is Flavour.ARDUPILOT or self.param("MAV_SIGN_CFG") != 0)

    def _accept_unsigned(self, _parser, message_id: int) -> bool:
        return not self.signing_required() or message_id in UNSIGNED_ALWAYS_ACCEPTED

    def configure_parser(self, parser) -> None:
        """Give a pymavlink parser this vehicle's signing checks (before each datagram)."""
        signing = parser.signing
        signing.secret_key = self.signing_key
        signing.stream_timestamps = self._stream_timestamps
        signing.allow_unsigned_callback = self._accept_unsigned
        signing.timestamp = max(signing.timestamp, self._mav.signing.timestamp)

    def reject(self, bad) -> None:
        """Count a frame pymavlink could not accept (its BAD_DATA), by why."""
        if "signature" in bad.reason:
            signed = len(bad.data) > 2 and bad.data[0] == 0xFD and bad.data[2] & 0x01   # MAVLINK_IFLAG_SIGNED
            self.frames_rejected["bad signature" if signed else "unsigned"] += 1
        else:
            self.frames_rejected["malformed"] += 1

    def encode(self, msg) -> bytes:
        """Frame one outgoing message (MAVLink 2, this vehicle's ids and sequence; signed once provisioned)."""
        buf = msg.pack(self._mav)
        self._mav.seq = (self._mav.seq + 1) % 256
        return bytes(buf)

    def apply(self, outcome: rules.Outcome, now_s: float) -> MavResult | None:
        """Take a rule's outcome: the new rules state, its events logged, and the flight controller's
        hold point moved where the autopilot moves it (mode changes, arming, take-off done, GUIDED
        velocity expired)."""
        before, after = self.rules, outcome.state
        self.rules = after
        position = self.state.local_position_enu_m()
        for severity, text in outcome.statustexts:
            self.events.append((now_s, f"statustext: {text}"))
            self._statustexts.append(mavlink.MAVLink_statustext_message(int(severity), text.encode()[:50]))
        for text in outcome.events:
            self.events.append((now_s, text))
            if text == rules.TAKEOFF_COMPLETE:   # holds there, or where it is when it was already higher
                self._hold_enu_m = np.array([position[0], position[1], max(position[2], before.takeoff_up_m)])
            elif text == rules.GUIDED_EXPIRED or text == "armed":
                self._hold_enu_m = position
            elif text.startswith("mode ") and (after.mode is not before.mode or after.mode is Mode.HOLD):
                self._hold_enu_m = position
        return outcome.result

    def set_mode(self, mode: Mode, now_s: float, why: str = "pilot") -> None:
        """Change mode as a pilot's switch would (no checks, no acknowledgement)."""
        self.apply(rules.set_mode(self.rules, mode, why), now_s)

    def handle(self, msg, now_s: float) -> list:
        """Answer one received message; returns the messages to send back."""
        return messages.handle(self, msg, now_s)

    def receive_setpoint(self, setpoint: Setpoint, now_s: float) -> None:
        self.rules = rules.setpoint(self.rules, now_s)
        self._setpoint = setpoint
        if setpoint.yaw_rate_rad_s is None:
            self._yaw_target_rad = None

    def stop_on_bad_setpoint(self, now_s: float) -> None:
        """ArduPilot (GCS_Mavlink.cpp handle_message_set_position_target_local_ned): a frame it does
        not support, or non-finite values, and GUIDED re-initialises: the vehicle stops."""
        self._setpoint = Setpoint(now_s, np.full(3, np.nan), np.zeros(3), None, None)
        self.events.append((now_s, "invalid setpoint: stop"))

    # -- flight controller ---------------------------------------------------------------------------

    def control(self, now_s: float) -> tuple[np.ndarray, float | None]:
        """Apply the time-driven rules (failsafes, take-off done, touchdown, auto-disarm) and return
        the velocity (local ENU) and heading the flight controller asks of the airframe now."""
        dt_s = max(0.0, now_s - self._last_control_s)
        self._last_control_s = now_s
        position = self.state.local_position_enu_m()
        self.apply(rules.supervise(self.rules, now_s, float(position[2]), float(self.state.velocity_world_m_s[2]),
                                   self.parameters), now_s)
        state = self.rules
        if not state.armed:
            return np.zeros(3), None
        if state.takeoff_up_m is not None:
            target = np.array([self._hold_enu_m[0], self._hold_enu_m[1], state.takeoff_up_m])
            return self._towards(target, position, vertical_max_m_s=rules.climb_speed_m_s(self.flavour,
                                                                                          self.parameters)), None
        mode = state.mode
        if mode is Mode.OFFBOARD:
            return self._offboard(position, dt_s)
        if mode is Mode.LAND:
            return self._descend(position), None
        if mode is Mode.RTL:
            if np.hypot(*position[:2]) > _RTL_ARRIVED_M:
                return self._towards(np.array([0.0, 0.0, max(position[2], 0.0)]), position), None
            return self._descend(position), None
        if not state.airborne:
            return np.zeros(3), None
        return self._towards(self._hold_enu_m, position), None

    def _max_speed_m_s(self) -> float:
        return self.param("MPC_XY_VEL_MAX") if self.flavour is Flavour.PX4 else self.param("WPNAV_SPEED") / 100.0

    def _descend(self, position: np.ndarray) -> np.ndarray:
        command = self._towards(np.array([self._hold_enu_m[0], self._hold_enu_m[1], position[2]]), position)
        descending = self.rules.airborne or position[2] > rules.GROUND_UP_M
        command[2] = -rules.land_speed_m_s(self.flavour, self.parameters) if descending else 0.0
        return command

    @staticmethod
    def _towards(target: np.ndarray, position: np.ndarray, *, vertical_max_m_s: float = _VERTICAL_SPEED_MAX_M_S,
                 horizontal_max_m_s: float = _HOLD_SPEED_MAX_M_S) -> np.ndarray:
        command = _POSITION_GAIN_PER_S * (target - position)
        horizontal = float(np.hypot(command[0], command[1]))
        if horizontal > horizontal_max_m_s:
            command[:2] *= horizontal_max_m_s / horizontal
        command[2] = float(np.clip(command[2], -vertical_max_m_s, vertical_max_m_s))
        return command

    def _offboard(self, position: np.ndarray, dt_s: float):
        setpoint, airborne = self._setpoint, self.rules.airborne
        # ArduCopter/mode_guided.cpp: velocity targets act only armed and flying (is_disarmed_or_landed).
        if (setpoint is None or not rules.setpoint_active(self.rules)
                or (self.flavour is Flavour.ARDUPILOT and not airborne)):
            return (self._towards(self._hold_enu_m, position) if airborne else np.zeros(3)), None
        command = np.zeros(3)
        for axis in range(3):
            target_m, feed_m_s = setpoint.position_enu_m[axis], setpoint.velocity_enu_m_s[axis]
            if math.isfinite(target_m):
                feed = feed_m_s if math.isfinite(feed_m_s) else 0.0
                command[axis] = _POSITION_GAIN_PER_S * (target_m - position[axis]) + feed
            elif math.isfinite(feed_m_s):
                command[axis] = feed_m_s
        horizontal, limit = float(np.hypot(command[0], command[1])), self._max_speed_m_s()
        if horizontal > limit:
            command[:2] *= limit / horizontal
        command[2] = float(np.clip(command[2], -_VERTICAL_SPEED_MAX_M_S, _VERTICAL_SPEED_MAX_M_S))
        if setpoint.yaw_rad is not None:
            return command, setpoint.yaw_rad
        if setpoint.yaw_rate_rad_s is not None:
            base = self.state.yaw_rad if self._yaw_target_rad is None else self._yaw_target_rad
            self._yaw_target_rad = base + setpoint.yaw_rate_rad_s * dt_s
            return command, self._yaw_target_rad
        if self.flavour is Flavour.ARDUPILOT and np.hypot(command[0], command[1]) > 0.3:
            return command, math.atan2(command[1], command[0])   # faces its direction of travel
        return command, None

    def set_state(self, state: VehicleState) -> None:
        """Take the stepped vehicle back; the ground stops it (local up = 0 is the ground)."""
        local = state.local_position_enu_m()
        if local[2] < 0.0:
            position = state.position_world_m.copy()
            position[2] -= local[2]
            velocity = state.velocity_world_m_s.copy()
            velocity[2] = max(velocity[2], 0.0)
            state = VehicleState(position, velocity, state.yaw_rad, state.origin_world_m, state.drift_m)
        self.state = state

    def tick(self, now_s: float, dt_s: float, rng: np.random.Generator | None = None) -> list:
        """Stand-alone step: control, the vehicle model, and the telemetry due."""
        velocity, yaw = self.control(now_s)
        self.set_state(step(self.state, velocity, yaw, dt_s, self.dynamics, rng))
        return self.telemetry(now_s)

    def telemetry(self, now_s: float) -> list:
        """The periodic messages due at `now_s`, at the rates clients asked for, after the STATUSTEXT
        announced since the last call."""
        announced, self._statustexts = self._statustexts, []
        return announced + self.streams.due(self, now_s)

    def snapshot(self, now_s: float) -> EmulatorSnapshot:
        position = self.state.local_position_enu_m()
        return EmulatorSnapshot(now_s, self.mode, self.rules.custom_mode, self.armed, self.landed_state(), position,
                                self.state.velocity_world_m_s.copy(), self.state.yaw_rad, self.setpoints_received,
                                self.rules.last_setpoint_s, self.mode_commands_received, tuple(self.events),
                                dict(self.frames_rejected))
