"""An in-memory fake of the sensor and telemetry ports, for the service's tests and the contract suite."""

from __future__ import annotations

import contextlib
import threading
from typing import Callable, ContextManager, Iterator

from drivers import payloads
from drivers.payloads import Reject, Telemetry
from drivers.sensor_source import INPUTS, Channel, SensorHandler, dispatch
from pacnav_onboard.core.messages import DetectionFrame, Request, Scan


class InMemoryBus:
    """A process-local stand-in for the Zenoh network: payloads published on (uav, channel) reach
    every subscriber of it synchronously, in the publisher's thread."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._subscribers: dict[tuple[str, Channel], list[Callable[[bytes], None]]] = {}

    def endpoint(self, uav: str) -> InMemoryIO:
        return InMemoryIO(self, uav)

    @contextlib.contextmanager
    def _subscription(self, uav: str, channel: Channel, callback: Callable[[bytes], None]) -> Iterator[None]:
        with self._lock:
            self._subscribers.setdefault((uav, channel), []).append(callback)
        try:
            yield
        finally:
            with self._lock:
                self._subscribers[(uav, channel)].remove(callback)

    def _publish(self, uav: str, channel: Channel, payload: bytes) -> None:
        with self._lock:
            callbacks = list(self._subscribers.get((uav, channel), ()))
        for callback in callbacks:
            callback(bytes(payload))


class InMemoryIO:
    """One drone's view of an `InMemoryBus`: a SensorSource, TelemetrySink, SensorPublisher and
    TelemetrySource, like `drivers.zenoh_io.ZenohIO`."""

    def __init__(self, bus: InMemoryBus, uav: str) -> None:
        self.bus, self.uav = bus, uav

    @contextlib.contextmanager
    def subscribe(self, handler: SensorHandler) -> Iterator[None]:
        with contextlib.ExitStack() as stack:
            for channel in INPUTS:
                stack.enter_context(self.bus._subscription(
                    self.uav, channel, lambda payload, c=channel: dispatch(c, payload, handler)))
            yield

    def subscribe_telemetry(self, callback: Callable[[Telemetry | Reject], None]) -> ContextManager[None]:
        return self.bus._subscription(self.uav, Channel.TELEMETRY,
                                      lambda payload: callback(payloads.decode_telemetry(payload)))

    def publish(self, telemetry: Telemetry) -> None:
        self.bus._publish(self.uav, Channel.TELEMETRY, payloads.encode_telemetry(telemetry))

    def publish_detections(self, frame: DetectionFrame) -> None:
        self.bus._publish(self.uav, Channel.DETECTIONS, payloads.encode_detections(frame))

    def publish_scan(self, scan: Scan) -> None:
        self.bus._publish(self.uav, Channel.SCAN, payloads.encode_scan(scan))

    def publish_request(self, request: Request) -> None:
        self.bus._publish(self.uav, Channel.COMMAND, payloads.encode_request(request))

    def publish_raw(self, channel: Channel, payload: bytes) -> None:
        self.bus._publish(self.uav, channel, payload)

    def wait_for_subscriber_of(self, channel: Channel, timeout_s: float) -> bool:
        """Subscriptions take effect at once here: whether `channel` has a subscriber now."""
        with self.bus._lock:
            return bool(self.bus._subscribers.get((self.uav, channel)))
