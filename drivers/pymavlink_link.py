"""The default autopilot backend: pymavlink's MAVLink 2 codec on asyncio sockets or a serial port.

Only bytes and waiting live here; what the messages mean (link supervision, mode ownership, the offboard
rules, frames) is `mavlink_session.AutopilotSession`. pymavlink's `mavutil` connections are blocking and,
on `udpin`, reply to whoever sent the last packet (a foreign packet would redirect our setpoints), so the
transports are asyncio's own and only the codec is pymavlink's. The codec is the generated MAVLink 2
dialect, which frames MAVLink 2 whatever `MAVLINK20` says and whoever imported `mavutil` first.

One module of about 400 lines: the three transports (UDP in, UDP out, serial) and the command-ack
waiting share the reconnect loop and its owned tasks.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import os
import random
import termios
import time
from typing import Callable

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from pacnav_onboard.core.messages import VelocityCommand
from pacnav_onboard.config.settings import AutopilotSettings

from pacnav_onboard.config.endpoints import SERIAL_BAUDS, Endpoint, parse_connection

from .autopilot import AutopilotCommandError, AutopilotStatus, CommandUnanswered, Mode
from .mavlink_session import (
    AttitudeNed,
    AutopilotSession,
    CommandAck,
    CommandLong,
    ExtendedSysState,
    Heartbeat,
    Inbound,
    LinkEvent,
    LocalPositionNed,
    ParamSet,
    ParamValue,
    reconnect_delay_s,
)
from .mavlink_signing import UNSIGNED_ALWAYS_ACCEPTED, TimestampStore, load_key, timestamp_path, wall_ticks
from .mavlink_tables import MavCmd, MavResult, MsgId
from .owned_tasks import OwnedTasks

log = logging.getLogger(__name__)

_STREAM_RATES_HZ = {MsgId.LOCAL_POSITION_NED: 30.0, MsgId.ATTITUDE: 30.0, MsgId.EXTENDED_SYS_STATE: 2.0}
_BAUD = {rate: getattr(termios, f"B{rate}") for rate in SERIAL_BAUDS if hasattr(termios, f"B{rate}")}


def _name(enum_type, value: int) -> str:
    try:
        return enum_type(value).name
    except ValueError:
        return str(value)


def decode(msg, own_system: int, own_component: int) -> Inbound | None:
    """The session's view of a pymavlink message; None for types it does not use, and for
    acknowledgements addressed to someone else."""
    kind = msg.get_type()
    if kind == "HEARTBEAT":
        return Heartbeat(msg.type, msg.autopilot, msg.base_mode, msg.custom_mode, msg.system_status)
    if kind == "LOCAL_POSITION_NED":
        return LocalPositionNed((msg.x, msg.y, msg.z), (msg.vx, msg.vy, msg.vz))
    if kind == "ATTITUDE":
        return AttitudeNed(msg.yaw)
    if kind == "EXTENDED_SYS_STATE":
        return ExtendedSysState(msg.landed_state)
    if kind == "COMMAND_ACK" and msg.target_system in (0, own_system) and msg.target_component in (0, own_component):
        return CommandAck(msg.command, msg.result)
    if kind == "PARAM_VALUE":
        return ParamValue(msg.param_id, msg.param_value)
    return None


class _Udp(asyncio.DatagramProtocol):
    """`udpin` listens and answers the address the autopilot speaks from; `udpout` sends to a fixed
    address (the autopilot learns ours from our heartbeats)."""

    def __init__(self, on_bytes: Callable[[bytes, object], None], remote, connected: bool) -> None:
        self._on_bytes = on_bytes
        self.remote = remote
        self._connected = connected        # udpout: the socket is connected to `remote`
        self._transport: asyncio.DatagramTransport | None = None

    def connection_made(self, transport) -> None:
        self._transport = transport

    def datagram_received(self, data: bytes, addr) -> None:
        self._on_bytes(data, addr)

    def error_received(self, exc) -> None:
        pass   # ICMP port unreachable while the autopilot is not there: the heartbeat timeout judges that

    def send(self, frame: bytes) -> None:
        if self._transport is not None and self.remote is not None:
            self._transport.sendto(frame, None if self._connected else self.remote)

    def close(self) -> None:
        if self._transport is not None:
            self._transport.close()
            self._transport = None


class _Serial:
    """A raw tty (8N1, no flow control) read through the event loop; writes that would block are dropped,
    a late setpoint is worse than none."""

    def __init__(self, endpoint: Endpoint, on_bytes: Callable[[bytes, object], None]) -> None:
        if endpoint.baud not in _BAUD:
            raise OSError(f"unsupported baud rate {endpoint.baud}")
        self._fd = os.open(endpoint.device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        attributes = termios.tcgetattr(self._fd)
        attributes[0] = 0                                               # iflag: raw
        attributes[1] = 0                                               # oflag: raw
        attributes[2] = termios.CS8 | termios.CREAD | termios.CLOCAL    # cflag
        attributes[3] = 0                                               # lflag: no echo, no canonical mode
        attributes[4] = attributes[5] = _BAUD[endpoint.baud]
        attributes[6][termios.VMIN], attributes[6][termios.VTIME] = 0, 0
        termios.tcsetattr(self._fd, termios.TCSANOW, attributes)
        self._loop = asyncio.get_running_loop()
        self._on_bytes = on_bytes
        self._loop.add_reader(self._fd, self._read)
        self.remote = endpoint.device

    def _read(self) -> None:
        try:
            data = os.read(self._fd, 4096)
        except BlockingIOError:
            return
        except OSError as error:   # unplugged: stop reading, the heartbeat timeout triggers the reconnect
            log.warning("serial read failed: %s", error)
            self._loop.remove_reader(self._fd)
            return
        if data:
            self._on_bytes(data, self.remote)

    def send(self, frame: bytes) -> None:
        with contextlib.suppress(BlockingIOError, OSError):
            os.write(self._fd, frame)

    def close(self) -> None:
        if self._fd >= 0:
            self._loop.remove_reader(self._fd)
            os.close(self._fd)
            self._fd = -1


class PymavlinkLink:
    """`AutopilotLink` over pymavlink. `async with PymavlinkLink(settings) as link:` opens the connection
    and starts the supervisor task; it does not wait for the autopilot (watch `status().link_up`).

    `reconnects` counts transport re-opens after a link loss. Commands are sent up to `command_retries`
    times, waiting `command_timeout_s` for the first acknowledgement and twice as long for each retry
    (a lossy radio gets time, a dead one is given up within the service's action timeout), with the
    confirmation field counting the retransmissions as the MAVLink command protocol asks; they raise
    `AutopilotCommandError` when refused (the waits are capped at `command_wait_max_s`, so that the
    default four tries end within the service's action timeout). Every command is idempotent: arming an armed vehicle or asking
    for the mode it is in sends nothing, and a retransmission of an accepted command changes nothing.

    With `signing_key_file` every outgoing frame is signed (MAVLink 2 signing, pymavlink's
    `MAVLinkSigning`, link id = our component id) and every frame of the autopilot must be signed with
    the same key: a wrongly signed one is dropped, an unsigned one too unless `signing_unsigned =
    "accept"` (a radio's RADIO_STATUS and traffic reports always pass, as on PX4); each is counted in
    `signature_rejects` and `packets_rejected`. The timestamp is saved every second and at exit.
    """

    def __init__(self, settings: AutopilotSettings, *, clock: Callable[[], float] = time.time,
                 rng: random.Random | None = None, command_timeout_s: float = 0.5, command_retries: int = 4,
                 command_wait_max_s: float = 1.0) -> None:
        self.settings = settings
        self._endpoint = parse_connection(settings.connection)
        self._clock = clock
        self._rng = rng or random.Random()
        self._command_timeout_s = command_timeout_s
        self._command_retries = command_retries
        self._command_wait_max_s = command_wait_max_s
        self._session = AutopilotSession(settings)
        self._mav = mavlink.MAVLink(self, settings.system_id or 1, settings.component_id)
        self._key: bytes | None = None
        self._timestamps: TimestampStore | None = None
        self._stream_timestamps: dict = {}   # the autopilot's signing streams, kept across parser resets
        self.signature_rejects = 0
        if settings.signing_key_file:
            self._key = load_key(settings.signing_key_file)
            self._timestamps = TimestampStore(timestamp_path(settings.signing_key_file, settings.signing_timestamp_file))
            signing = self._mav.signing
            signing.secret_key, signing.sign_outgoing, signing.link_id = self._key, True, settings.component_id & 0xFF
            signing.timestamp = self._timestamps.initial(time.time())
        self._parser = self._new_parser()
        self._transport: _Udp | _Serial | None = None
        self._waiters: dict[tuple, list[asyncio.Future]] = {}
        self._link_up = asyncio.Event()
        self._start_s = clock()
        self._owned = OwnedTasks()
        self._stack: contextlib.AsyncExitStack | None = None
        self.reconnects = 0

    # -- lifecycle -----------------------------------------------------------------------------------

    async def __aenter__(self) -> PymavlinkLink:
        self._stack = contextlib.AsyncExitStack()
        await self._owned.open(self._stack)
        self._stack.callback(self._close_transport)
        try:
            await self._open_transport()
        except OSError as error:   # e.g. the serial adapter is not plugged in yet: the supervisor retries
            log.warning("cannot open %s: %s", self.settings.connection, error)
        self._owned.spawn(self._supervise(), "autopilot-supervisor")
        return self

    async def __aexit__(self, *exc) -> None:
        assert self._stack is not None
        self._owned.cancel_all()
        await self._stack.aclose()
        self._save_timestamp()

    def _save_timestamp(self) -> None:
        if self._timestamps is not None:
            try:
                self._timestamps.save(self._mav.signing.timestamp)
            except OSError as error:   # a read-only disk must not stop the link; the next start says so
                log.warning("signing timestamp not saved to %s: %s", self._timestamps.path, error.strerror)

    async def _open_transport(self) -> None:
        endpoint = self._endpoint
        self._parser = self._new_parser()
        if endpoint.kind == "serial":
            self._transport = _Serial(endpoint, self._on_bytes)
            return
        loop = asyncio.get_running_loop()
        if endpoint.kind == "udpin":
            _, protocol = await loop.create_datagram_endpoint(lambda: _Udp(self._on_bytes, None, False),
                                                              local_addr=(endpoint.host, endpoint.port))
        else:
            remote = (endpoint.host, endpoint.port)   # a connected socket: only that address is heard
            _, protocol = await loop.create_datagram_endpoint(lambda: _Udp(self._on_bytes, remote, True),
                                                              remote_addr=remote)
        self._transport = protocol

    def _close_transport(self) -> None:
        if self._transport is not None:
            self._transport.close()
            self._transport = None

    async def _supervise(self) -> None:
        """Link supervision at 10 Hz; on loss (or a transport that never opened) re-open with backoff. The
        signing timestamp is saved once a second."""
        ticks = 0
        while True:
            ticks += 1
            if ticks % 10 == 0:
                self._save_timestamp()
            if self._session.poll(self._clock()) is LinkEvent.LOST:
                self._link_up.clear()
                log.warning("autopilot silent for %.1f s: setpoints withheld, reconnecting",
                            self.settings.heartbeat_timeout_s)
                await self._reconnect()
            elif self._transport is None:
                await self._reconnect()
            await asyncio.sleep(0.1)

    async def _reconnect(self) -> None:
        attempt = 0
        while True:
            self._close_transport()
            await asyncio.sleep(reconnect_delay_s(attempt, self.settings.reconnect_backoff_max_s, self._rng))
            attempt += 1
            try:
                await self._open_transport()
            except OSError as error:
                log.warning("reconnect %d: cannot open %s: %s", attempt, self.settings.connection, error)
                continue
            self.reconnects += 1
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(self.settings.heartbeat_timeout_s):
                    await self._link_up.wait()
                log.info("autopilot link back after %d attempt(s)", attempt)
                return

    # -- bytes in ------------------------------------------------------------------------------------

    def _new_parser(self):
        parser = mavlink.MAVLink(None)
        parser.robust_parsing = True    # bad bytes become BAD_DATA messages instead of exceptions
        if self._key is not None:
            parser.signing.secret_key = self._key
            parser.signing.stream_timestamps = self._stream_timestamps
            parser.signing.allow_unsigned_callback = self._accept_unsigned
        return parser

    def _accept_unsigned(self, _parser, message_id: int) -> bool:
        return self.settings.signing_unsigned == "accept" or message_id in UNSIGNED_ALWAYS_ACCEPTED

    def _on_bytes(self, data: bytes, source) -> None:
        now_s = self._clock()
        session = self._session
        try:
            messages = self._parser.parse_buffer(data) or []
        except mavlink.MAVError:
            messages = []
            session.reject()
        if self._endpoint.kind != "serial" and self._parser.buf_len():
            session.reject("truncated")           # a truncated frame: UDP frames never continue
            self._parser = self._new_parser()
        for msg in messages:
            if msg.get_type() == "BAD_DATA":
                signature = "signature" in getattr(msg, "reason", "")
                self.signature_rejects += signature
                session.reject("signature" if signature else "malformed")
                continue
            inbound = decode(msg, session.system_id, self.settings.component_id)
            received = session.receive(msg.get_srcSystem(), msg.get_srcComponent(), inbound, now_s)
            if not received.accepted:
                continue
            if self._endpoint.kind == "udpin" and isinstance(self._transport, _Udp):
                self._transport.remote = source   # answer the autopilot, never a stranger
            if received.event is LinkEvent.UP:
                self._on_link_up()
            if isinstance(inbound, CommandAck) and inbound.result != MavResult.IN_PROGRESS:
                self._resolve(("ack", inbound.command), inbound.result)
            elif isinstance(inbound, ParamValue):
                self._resolve(("param", inbound.name), inbound.value)

    def _on_link_up(self) -> None:
        self._link_up.set()
        status = self._session.status(self._clock())
        log.info("autopilot %s system %d up", status.flavour.value, status.system_id)
        self._owned.spawn(self._request_streams(), "autopilot-stream-rates")

    async def _request_streams(self) -> None:
        """Ask for the state at the rates the control loop needs (ArduPilot streams little unasked)."""
        for message_id, rate_hz in _STREAM_RATES_HZ.items():
            try:
                await self._command(self._session.message_interval_command(message_id, rate_hz))
            except AutopilotCommandError as error:
                log.info("stream rate of message %d not set: %s", message_id, error)

    def _resolve(self, key: tuple, value) -> None:
        for future in self._waiters.pop(key, []):
            if not future.done():
                future.set_result(value)

    # -- bytes out -----------------------------------------------------------------------------------

    def write(self, frame: bytes) -> None:
        """pymavlink's output file: frames go to the transport, or nowhere while it is closed."""
        if self._transport is not None:
            self._transport.send(frame)

    def _send(self, msg) -> None:
        self._mav.srcSystem = self._session.system_id or self.settings.system_id or 1
        if self._key is not None:   # the signing clock follows the wall clock where it is ahead
            self._mav.signing.timestamp = max(self._mav.signing.timestamp, wall_ticks(time.time()))
        self._mav.send(msg)

    def _boot_ms(self) -> int:
        return int((self._clock() - self._start_s) * 1000) & 0xFFFFFFFF

    def status(self) -> AutopilotStatus:
        return self._session.status(self._clock())

    def send_heartbeat(self) -> None:
        hb = self._session.heartbeat()
        self._send(mavlink.MAVLink_heartbeat_message(hb.mav_type, hb.autopilot, hb.base_mode, hb.custom_mode,
                                                     hb.system_status, 3))

    def send_velocity(self, command: VelocityCommand) -> None:
        target = self._session.setpoint(command, self._clock())
        if target is None:
            return
        vn, ve, vd = target.velocity_ned_m_s
        self._send(mavlink.MAVLink_set_position_target_local_ned_message(
            self._boot_ms(), target.target_system, target.target_component, target.frame, target.type_mask,
            0.0, 0.0, 0.0, vn, ve, vd, 0.0, 0.0, 0.0, target.yaw_ned_rad, 0.0))

    # -- commands ------------------------------------------------------------------------------------

    def _wait_for(self, key: tuple) -> asyncio.Future:
        future = asyncio.get_running_loop().create_future()
        self._waiters.setdefault(key, []).append(future)
        return future

    def _ack_timeout_s(self, attempt: int) -> float:
        return min(self._command_timeout_s * 2.0 ** attempt, self._command_wait_max_s)

    async def _command(self, command: CommandLong) -> None:
        name = _name(MavCmd, command.command)
        for confirmation in range(self._command_retries):
            future = self._wait_for(("ack", command.command))
            self._send(mavlink.MAVLink_command_long_message(command.target_system, command.target_component,
                                                            command.command, confirmation, *command.params))
            try:
                result = await asyncio.wait_for(future, self._ack_timeout_s(confirmation))
            except TimeoutError:
                continue
            if result != MavResult.ACCEPTED:
                raise AutopilotCommandError(f"{name} refused: {_name(MavResult, result)}")
            return
        raise CommandUnanswered(f"{name}: no acknowledgement after {self._command_retries} tries")

    async def _set_param(self, param: ParamSet) -> None:
        for attempt in range(self._command_retries):
            future = self._wait_for(("param", param.name))
            self._send(mavlink.MAVLink_param_set_message(param.target_system, param.target_component,
                                                         param.name.encode(), param.value, param.param_type))
            try:
                value = await asyncio.wait_for(future, self._ack_timeout_s(attempt))
            except TimeoutError:
                continue
            if not math.isclose(value, param.value, rel_tol=1e-6, abs_tol=1e-6):
                raise AutopilotCommandError(f"{param.name} stayed {value} instead of {param.value}")
            return
        raise CommandUnanswered(f"{param.name}: no PARAM_VALUE after {self._command_retries} tries")

    async def _mode(self, mode: Mode, timeout_s: float = 3.0) -> None:
        """Ask for `mode` and wait until the heartbeat shows it; in it already, only claim it."""
        if self._session.mode is mode:
            self._session.expect_modes(frozenset({mode}), self._clock())
            return
        try:
            await self._command(self._session.mode_command(mode, self._clock()))
        except CommandUnanswered:
            self._session.command_unconfirmed(self._clock())
            raise
        except AutopilotCommandError:
            self._session.command_failed()
            raise
        try:
            await self._until(lambda s: s.mode is mode, timeout_s, f"mode {mode.value} not reached")
        except AutopilotCommandError:
            self._session.command_unconfirmed(self._clock())   # accepted: its heartbeat may be late
            raise

    async def _until(self, predicate: Callable[[AutopilotStatus], bool], timeout_s: float, what: str) -> None:
        deadline_s = time.monotonic() + timeout_s
        while not predicate(self.status()):
            if time.monotonic() > deadline_s:
                raise AutopilotCommandError(f"{what} within {timeout_s:.1f} s")
            await asyncio.sleep(0.05)

    async def arm(self) -> None:
        table = self._require_table()
        if table.arm_mode is not None and self._session.mode is not table.arm_mode:
            await self._mode(table.arm_mode)
        if self.status().armed:
            return
        await self._command(self._session.arm_command())
        await self._until(lambda s: s.armed, 3.0, "not armed")

    async def takeoff(self, altitude_m: float) -> None:
        table = self._require_table()
        if table.takeoff_mode is not None and self._session.mode is not table.takeoff_mode:
            await self._mode(table.takeoff_mode)
        param = self._session.takeoff_altitude_param(altitude_m)
        if param is not None:
            await self._set_param(param)
        try:
            await self._command(self._session.takeoff_command(altitude_m, self._clock()))
        except CommandUnanswered:
            self._session.command_unconfirmed(self._clock())
            raise
        except AutopilotCommandError:
            self._session.command_failed()
            raise

    async def start_offboard(self) -> None:
        deadline_s = time.monotonic() + self.settings.offboard_prestream_s + 1.0
        while (blocker := self._session.offboard_blocker(self._clock())) is not None:
            if time.monotonic() > deadline_s:
                raise AutopilotCommandError(f"offboard refused locally: {blocker}")
            await asyncio.sleep(0.05)
        await self._mode(Mode.OFFBOARD)

    async def hold(self) -> None:
        await self._mode(Mode.HOLD)

    async def land(self) -> None:
        await self._mode(Mode.LAND)

    def _require_table(self):
        table = self._session.table
        if table is None or not self._session.link_up:
            raise AutopilotCommandError("autopilot link is down")
        return table
