"""Zenoh backend of the sensor and telemetry ports (docs/design.md §7, README, "Zenoh").

One session per process: peer mode by default, multicast scouting off (a drone's data stays on the
endpoints it is told about), explicit listen/connect endpoints from the config (loopback by default;
TLS or mutual TLS with the `tls_*` keys, `zenoh_tls.py`). `router` mode lets a
Python process act as the rendezvous point where `zenohd` is not available. Everything is published
with `express` (no batching: latency matters more than throughput here). Congestion control is chosen
per channel (`CONGESTION_CONTROL`):

- Detections, scans and telemetry: DROP. When a link's transmit queue is full (two batches per priority
  by default) for longer than `wait_before_drop` (1 ms), the message being put is discarded. At sensor
  and telemetry rates (tens of Hz, one small message each) that queue never fills, even on a loaded
  onboard computer; it fills only in bursts of many puts in a row, or behind a stalled subscriber. Then
  the next frame supersedes the lost one within a period, while BLOCK would stall the producer (the
  perception process, or the simulator's world) behind a stalled service and finally close the session
  (`wait_before_close`). A lost frame is one stale period; a blocked producer is every frame stale.
- Requests (START, HOLD, LAND): BLOCK. They are rare and each one matters: a dropped LAND is not
  superseded by anything.
"""

from __future__ import annotations

import contextlib
import json
import threading
from typing import Callable, ContextManager, Iterator

import zenoh

from pacnav_onboard.core.messages import DetectionFrame, Scan
from pacnav_onboard.config.settings import ZenohSettings
from pacnav_onboard.core.messages import Request

from . import payloads
from .zenoh_tls import check_tls, tls_entries
from .payloads import Reject, Telemetry
from .sensor_source import INPUTS, Channel, SensorHandler, dispatch

CONGESTION_CONTROL = {
    Channel.DETECTIONS: zenoh.CongestionControl.DROP,
    Channel.SCAN: zenoh.CongestionControl.DROP,
    Channel.TELEMETRY: zenoh.CongestionControl.DROP,
    Channel.COMMAND: zenoh.CongestionControl.BLOCK,
}


def key_expr(settings: ZenohSettings, uav: str, channel: Channel) -> str:
    return f"{settings.key_prefix}/{uav}/{channel.value}"


def session_config(settings: ZenohSettings) -> zenoh.Config:
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps(settings.mode))
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("connect/endpoints", json.dumps(list(settings.connect)))
    if settings.mode != "client":  # clients only connect
        config.insert_json5("listen/endpoints", json.dumps(list(settings.listen)))
    for key, value in tls_entries(settings).items():
        config.insert_json5(key, value)
    return config


class ZenohSession:
    """One process's Zenoh session (the module docstring says how it is configured) and the
    publishers it declares on first use of a key. A context manager that owns the session; `put` may
    be called from several threads; subscriber callbacks run on Zenoh's own threads."""

    def __init__(self, settings: ZenohSettings) -> None:
        self.settings = settings
        self._session: zenoh.Session | None = None
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._lock = threading.Lock()

    def __enter__(self) -> ZenohSession:
        zenoh.try_init_log_from_env()  # Zenoh's own logs only when RUST_LOG asks for them
        check_tls(self.settings)
        self._session = zenoh.open(session_config(self.settings))
        return self

    def __exit__(self, *exc) -> None:
        with self._lock:
            for publisher in self._publishers.values():
                publisher.undeclare()
            self._publishers.clear()
            session, self._session = self._session, None
        if session is not None:
            session.close()

    @property
    def is_open(self) -> bool:
        return self._session is not None

    @property
    def session(self) -> zenoh.Session:
        if self._session is None:
            raise RuntimeError(f"{type(self).__name__} used outside its context")
        return self._session

    def publisher(self, key: str, congestion_control: zenoh.CongestionControl = zenoh.CongestionControl.DROP
                  ) -> zenoh.Publisher:
        """The publisher of `key`, declared on first use with `congestion_control`."""
        with self._lock:
            publisher = self._publishers.get(key)
            if publisher is None:
                publisher = self.session.declare_publisher(key, express=True, congestion_control=congestion_control)
                self._publishers[key] = publisher
        return publisher

    def put(self, key: str, payload: bytes,
            congestion_control: zenoh.CongestionControl = zenoh.CongestionControl.DROP) -> None:
        self.publisher(key, congestion_control).put(payload)

    def wait_for_subscriber(self, key: str, timeout_s: float,
                            congestion_control: zenoh.CongestionControl = zenoh.CongestionControl.DROP) -> bool:
        """Whether a subscriber matches `key` within `timeout_s`: from then on what is put on it is routed
        to that subscriber (before, Zenoh sends it nowhere)."""
        publisher = self.publisher(key, congestion_control)
        matched = threading.Event()
        listener = publisher.declare_matching_listener(lambda status: status.matching and matched.set())
        try:
            return publisher.matching_status.matching or matched.wait(timeout_s)
        finally:
            listener.undeclare()

    @contextlib.contextmanager
    def subscription(self, key: str, on_payload: Callable[[bytes], None]) -> Iterator[None]:
        """Deliver every payload published on `key` (a key expression) while inside."""
        subscriber = self.session.declare_subscriber(key, lambda sample: on_payload(sample.payload.to_bytes()))
        try:
            yield
        finally:
            if self._session is not None:
                subscriber.undeclare()


class ZenohIO(ZenohSession):
    """One drone's Zenoh endpoints: SensorSource, TelemetrySink, SensorPublisher and TelemetrySource,
    on its own session."""

    def __init__(self, settings: ZenohSettings, uav: str) -> None:
        super().__init__(settings)
        self.uav = uav

    def __enter__(self) -> ZenohIO:
        super().__enter__()
        return self

    def key(self, channel: Channel) -> str:
        return key_expr(self.settings, self.uav, channel)

    @contextlib.contextmanager
    def subscribe(self, handler: SensorHandler) -> Iterator[None]:
        with contextlib.ExitStack() as stack:
            for channel in INPUTS:
                stack.enter_context(self.subscription(self.key(channel), lambda p, c=channel: dispatch(c, p, handler)))
            yield

    def subscribe_telemetry(self, callback: Callable[[Telemetry | Reject], None]) -> ContextManager[None]:
        return self.subscription(self.key(Channel.TELEMETRY), lambda p: callback(payloads.decode_telemetry(p)))

    def _put(self, channel: Channel, payload: bytes) -> None:
        self.put(self.key(channel), payload, CONGESTION_CONTROL[channel])

    def wait_for_subscriber_of(self, channel: Channel, timeout_s: float) -> bool:
        """Whether this drone's `channel` has a subscriber within `timeout_s` (see `wait_for_subscriber`)."""
        return self.wait_for_subscriber(self.key(channel), timeout_s, CONGESTION_CONTROL[channel])

    def publish(self, telemetry: Telemetry) -> None:
        self._put(Channel.TELEMETRY, payloads.encode_telemetry(telemetry))

    def publish_detections(self, frame: DetectionFrame) -> None:
        self._put(Channel.DETECTIONS, payloads.encode_detections(frame))

    def publish_scan(self, scan: Scan) -> None:
        self._put(Channel.SCAN, payloads.encode_scan(scan))

    def publish_request(self, request: Request) -> None:
        self._put(Channel.COMMAND, payloads.encode_request(request))

    def publish_raw(self, channel: Channel, payload: bytes) -> None:
        self._put(channel, payload)
