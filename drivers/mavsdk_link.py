"""The `mavsdk` 4.x backend (in-process native MAVSDK, no mavsdk_server) behind `AutopilotLink`.

MAVSDK does the MAVLink plumbing: connection, telemetry (position, attitude, landed state), arming,
take-off, hold and landing through its Action plugin, and command retransmission. Two things are kept
out of its hands:

- Setpoints. The Offboard plugin re-sends the last setpoint at 20 Hz from MAVSDK's own thread, even
  while the Python loop is stalled (MAVSDK-Python issue 374), so a hung service would keep the vehicle
  flying. Setpoints go out through MavlinkDirect's `send_message` instead, one message per call and
  nothing in between: when the control loop stops, the stream stops, and the autopilot's own failsafe
  (PX4 `COM_OF_LOSS_T`, ArduPilot `GUID_TIMEOUT`) takes over. The Offboard plugin is never created.
- Mode switching into OFFBOARD/GUIDED: a DO_SET_MODE from the flavour table, since only the Offboard
  plugin would otherwise do it.

Link supervision and mode ownership are the same `AutopilotSession` as the pymavlink backend, fed with
the autopilot's heartbeats (MavlinkDirect) and MAVSDK's telemetry. Differences: MAVSDK sends its own
1 Hz heartbeat from its thread (it cannot be turned off), so `send_heartbeat` has nothing to add; it
reconnects by itself, so there is no backoff loop here; it drops malformed packets and files other
systems' traffic under other `System`s before we see them, so `packets_rejected` stays 0. MAVLink 2
signing is not supported (MAVSDK 4's Python API has none): a config with `signing_key_file` is refused.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import time
from typing import AsyncIterator, Callable

from mavsdk.asyncio import Configuration, Mavsdk, MavsdkError
from mavsdk.asyncio.plugins.action import ActionAsync, ActionError
from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync, MavlinkDirectError, MavlinkMessage
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

from pacnav_onboard.core.messages import VelocityCommand
from pacnav_onboard.config.settings import AutopilotSettings
from pacnav_onboard.config.endpoints import Endpoint, parse_connection

from .autopilot import AutopilotCommandError, AutopilotStatus, Mode
from .mavlink_session import (
    AttitudeNed,
    AutopilotSession,
    CommandLong,
    ExtendedSysState,
    Heartbeat,
    LinkEvent,
    LocalPositionNed,
)
from .mavlink_tables import MavResult
from .owned_tasks import OwnedTasks

log = logging.getLogger(__name__)

_TELEMETRY_RATE_HZ = 30.0


def mavsdk_url(endpoint: Endpoint) -> str:
    """The MAVSDK connection URL of a parsed pymavlink-style connection string."""
    if endpoint.kind == "serial":
        return f"serial://{endpoint.device}:{endpoint.baud}"
    return f"{endpoint.kind}://{endpoint.host}:{endpoint.port}"


class MavsdkLink:
    """`AutopilotLink` over MAVSDK. `async with MavsdkLink(settings) as link:` adds the connection and
    starts discovery; it does not wait for the autopilot (watch `status().link_up`). With
    `system_id = 0` MAVSDK identifies itself as system 1 (it needs an id before it has heard anyone)."""

    def __init__(self, settings: AutopilotSettings, *, clock: Callable[[], float] = time.time) -> None:
        if settings.signing_key_file:
            raise ValueError("autopilot.signing_key_file: the mavsdk backend cannot sign MAVLink (MAVSDK 4's "
                             "Python API has no signing); use backend = \"pymavlink\"")
        self.settings = settings
        self._url = mavsdk_url(parse_connection(settings.connection))
        self._clock = clock
        self._session = AutopilotSession(settings)
        self._own_system = settings.system_id or 1
        self._mavsdk: Mavsdk | None = None
        self._action: ActionAsync | None = None
        self._direct: MavlinkDirectAsync | None = None
        self._start_s = clock()
        self._stack: contextlib.AsyncExitStack | None = None
        self._owned = OwnedTasks()

    # -- lifecycle -----------------------------------------------------------------------------------

    async def __aenter__(self) -> MavsdkLink:
        self._stack = contextlib.AsyncExitStack()
        configuration = Configuration.create_manual(self._own_system, self.settings.component_id, False)
        self._mavsdk = await self._stack.enter_async_context(Mavsdk(configuration))
        await self._owned.open(self._stack)
        await self._mavsdk.add_any_connection(self._url)
        self._owned.spawn(self._discover(), "mavsdk-discover")
        self._owned.spawn(self._supervise(), "mavsdk-supervisor")
        return self

    async def __aexit__(self, *exc) -> None:
        assert self._stack is not None
        self._owned.cancel_all()
        await self._stack.aclose()

    async def _discover(self) -> None:
        assert self._mavsdk is not None
        system = None
        while system is None:
            system = await self._mavsdk.first_autopilot(timeout_s=1.0)
        self._action = ActionAsync(system)
        self._direct = MavlinkDirectAsync(system)
        telemetry = TelemetryAsync(system)
        self._owned.spawn(self._heartbeats(self._direct), "mavsdk-heartbeats")
        self._owned.spawn(self._follow(telemetry.subscribe_position_velocity_ned(), self._on_position), "mavsdk-position")
        self._owned.spawn(self._follow(telemetry.subscribe_attitude_euler(), self._on_attitude), "mavsdk-attitude")
        self._owned.spawn(self._follow(telemetry.subscribe_landed_state(), self._on_landed), "mavsdk-landed")
        for set_rate in (telemetry.set_rate_position_velocity_ned, telemetry.set_rate_attitude_euler):
            with contextlib.suppress(MavsdkError):   # best effort: the defaults are usable too
                await set_rate(_TELEMETRY_RATE_HZ)

    async def _supervise(self) -> None:
        while True:
            if self._session.poll(self._clock()) is LinkEvent.LOST:
                log.warning("autopilot heartbeat lost for %.1f s: setpoints withheld until it is back",
                            self.settings.heartbeat_timeout_s)
            await asyncio.sleep(0.1)

    # -- messages in ---------------------------------------------------------------------------------

    async def _heartbeats(self, direct: MavlinkDirectAsync) -> None:
        async for message in direct.subscribe_message("HEARTBEAT"):
            fields = json.loads(message.fields_json)
            heartbeat = Heartbeat(fields["type"], fields["autopilot"], fields["base_mode"], fields["custom_mode"],
                                  fields["system_status"])
            received = self._session.receive(message.system_id, message.component_id, heartbeat, self._clock())
            if received.event is LinkEvent.UP:
                status = self.status()
                log.info("autopilot %s system %d up", status.flavour.value, status.system_id)

    async def _follow(self, stream: AsyncIterator, handler: Callable) -> None:
        async for item in stream:
            handler(item)

    def _from_autopilot(self, message) -> None:
        session = self._session
        if session.component_id:   # MAVSDK has already filed it under our autopilot's System
            session.receive(session.system_id, session.component_id, message, self._clock())

    def _on_position(self, pv) -> None:
        p, v = pv.position, pv.velocity
        self._from_autopilot(LocalPositionNed((p.north_m, p.east_m, p.down_m), (v.north_m_s, v.east_m_s, v.down_m_s)))

    def _on_attitude(self, euler) -> None:
        self._from_autopilot(AttitudeNed(math.radians(euler.yaw_deg)))

    def _on_landed(self, landed_state) -> None:
        self._from_autopilot(ExtendedSysState(int(landed_state)))   # MAVSDK's enum has MAVLink's numbers

    # -- messages out --------------------------------------------------------------------------------

    def status(self) -> AutopilotStatus:
        return self._session.status(self._clock())

    def send_heartbeat(self) -> None:
        """Nothing to do: MAVSDK's own thread sends this component's heartbeat (see the module doc)."""

    def send_velocity(self, command: VelocityCommand) -> None:
        target = self._session.setpoint(command, self._clock())
        if target is None or self._direct is None:
            return
        vn, ve, vd = target.velocity_ned_m_s
        fields = {"time_boot_ms": int((self._clock() - self._start_s) * 1000) & 0xFFFFFFFF,
                  "target_system": target.target_system, "target_component": target.target_component,
                  "coordinate_frame": target.frame, "type_mask": target.type_mask,
                  "x": 0.0, "y": 0.0, "z": 0.0, "vx": vn, "vy": ve, "vz": vd,
                  "afx": 0.0, "afy": 0.0, "afz": 0.0, "yaw": target.yaw_ned_rad, "yaw_rate": 0.0}
        message = MavlinkMessage("SET_POSITION_TARGET_LOCAL_NED", self._own_system, self.settings.component_id,
                                 target.target_system, target.target_component, json.dumps(fields))
        # The blocking call only queues the message. The async wrapper would hop through an executor
        # thread per setpoint, which reorders them and can leave sends queued behind a stalled loop.
        with contextlib.suppress(MavlinkDirectError):
            self._direct._plugin.send_message(message)

    # -- commands ------------------------------------------------------------------------------------

    def _require(self):
        table = self._session.table
        if table is None or not self._session.link_up or self._action is None or self._direct is None:
            raise AutopilotCommandError("autopilot link is down")
        return table

    async def _act(self, what: str, call) -> None:
        try:
            await call
        except ActionError as error:
            self._session.command_failed()
            raise AutopilotCommandError(f"{what} refused: {error}") from error

    async def _command(self, command: CommandLong) -> None:
        assert self._direct is not None
        params = {f"param{i + 1}": value for i, value in enumerate(command.params)}
        fields = {"target_system": command.target_system, "target_component": command.target_component,
                  "command": command.command, "confirmation": 0, **params}
        message = MavlinkMessage("COMMAND_LONG", self._own_system, self.settings.component_id,
                                 command.target_system, command.target_component,
                                 json.dumps(fields))
        try:
            ack = await self._direct.send_command(message)
        except MavlinkDirectError as error:
            raise AutopilotCommandError(f"command {command.command}: {error}") from error
        result = json.loads(ack.fields_json).get("result", MavResult.FAILED)
        if result != MavResult.ACCEPTED:
            raise AutopilotCommandError(f"command {command.command} refused: result {result}")

    async def _until(self, predicate: Callable[[AutopilotStatus], bool], timeout_s: float, what: str) -> None:
        deadline_s = time.monotonic() + timeout_s
        while not predicate(self.status()):
            if time.monotonic() > deadline_s:
                raise AutopilotCommandError(f"{what} within {timeout_s:.1f} s")
            await asyncio.sleep(0.05)

    async def arm(self) -> None:
        self._require()
        assert self._action is not None
        if self.status().armed:
            return                       # idempotent, as the pymavlink backend
        await self._act("arm", self._action.arm())
        await self._until(lambda s: s.armed, 2.0, "not armed")

    async def takeoff(self, altitude_m: float) -> None:
        table = self._require()
        assert self._action is not None
        await self._act("take-off altitude", self._action.set_takeoff_altitude(float(altitude_m)))
        self._session.expect_modes(table.takeoff_modes, self._clock())
        await self._act("take-off", self._action.takeoff())

    async def start_offboard(self) -> None:
        deadline_s = time.monotonic() + self.settings.offboard_prestream_s + 1.0
        while (blocker := self._session.offboard_blocker(self._clock())) is not None:
            if time.monotonic() > deadline_s:
                raise AutopilotCommandError(f"offboard refused locally: {blocker}")
            await asyncio.sleep(0.05)
        self._require()
        try:
            await self._command(self._session.mode_command(Mode.OFFBOARD, self._clock()))
            await self._until(lambda s: s.mode is Mode.OFFBOARD, 3.0, "mode offboard not reached")
        except AutopilotCommandError:
            self._session.command_failed()
            raise

    async def hold(self) -> None:
        self._require()
        assert self._action is not None
        self._session.expect_modes(frozenset({Mode.HOLD}), self._clock())
        await self._act("hold", self._action.hold())

    async def land(self) -> None:
        self._require()
        assert self._action is not None
        self._session.expect_modes(frozenset({Mode.LAND}), self._clock())
        await self._act("land", self._action.land())
