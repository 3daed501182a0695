"""The sensor and telemetry ports of the service, and their in-memory backend.

Inputs arrive on three channels (detections, scan, operator command) as encoded payloads
(`drivers.payloads`); every backend decodes them with the same `dispatch`, so a backend only moves bytes
and the contract tests hold for all of them. Handlers are called from the backend's own threads (Zenoh's
callback threads), never from the service's event loop: the handler must hand values over thread-safely.
"""

from __future__ import annotations

import contextlib
import enum
import threading
from typing import Callable, ContextManager, Iterator, Protocol

from pacnav_onboard.messages import DetectionFrame, Scan
from pacnav_onboard.supervisor import Request

from . import payloads
from .payloads import Reject, Telemetry


class Channel(enum.Enum):
    """The per-drone channels; on Zenoh each is the key `<key_prefix>/<uav>/<value>`."""

    DETECTIONS = "detections"
    SCAN = "scan"
    COMMAND = "command"
    TELEMETRY = "telemetry"


INPUTS = (Channel.DETECTIONS, Channel.SCAN, Channel.COMMAND)


class SensorHandler(Protocol):
    """Receives decoded inputs; called from any thread."""

    def on_detections(self, frame: DetectionFrame) -> None: ...

    def on_scan(self, scan: Scan) -> None: ...

    def on_request(self, request: Request) -> None: ...

    def on_reject(self, channel: Channel, reject: Reject) -> None: ...


class SensorSource(Protocol):
    def subscribe(self, handler: SensorHandler) -> ContextManager[None]:
        """Deliver this drone's inputs to `handler` until the context exits."""
        ...


class TelemetrySink(Protocol):
    def publish(self, telemetry: Telemetry) -> None:
        """Publish without blocking; a slow or absent consumer must never stall the caller."""
        ...


class SensorPublisher(Protocol):
    """The producer side: sensor drivers, the simulator, tests and benchmarks."""

    def publish_detections(self, frame: DetectionFrame) -> None: ...

    def publish_scan(self, scan: Scan) -> None: ...

    def publish_request(self, request: Request) -> None: ...

    def publish_raw(self, channel: Channel, payload: bytes) -> None: ...


class TelemetrySource(Protocol):
    def subscribe_telemetry(self, callback: Callable[[Telemetry | Reject], None]) -> ContextManager[None]:
        """Deliver this drone's decoded telemetry to `callback` (from any thread) until the context exits."""
        ...


_DECODE = {Channel.DETECTIONS: payloads.decode_detections, Channel.SCAN: payloads.decode_scan,
           Channel.COMMAND: payloads.decode_request, Channel.TELEMETRY: payloads.decode_telemetry}


def dispatch(channel: Channel, payload: bytes, handler: SensorHandler) -> None:
    """Decode one input payload and hand the value (or the reason it was rejected) to `handler`."""
    value = _DECODE[channel](payload)
    if isinstance(value, Reject):
        handler.on_reject(channel, value)
    elif channel is Channel.DETECTIONS:
        handler.on_detections(value)
    elif channel is Channel.SCAN:
        handler.on_scan(value)
    else:
        handler.on_request(value)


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
