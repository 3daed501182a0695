"""The sensor and telemetry ports of the service (their in-memory fake is `tests/fakes/sensor_bus.py`).

Inputs arrive on three channels (detections, scan, operator command) as encoded payloads
(`drivers.payloads`); every backend decodes them with the same `dispatch`, so a backend only moves bytes
and the contract tests hold for all of them. Handlers are called from the backend's own threads (Zenoh's
callback threads), never from the service's event loop: the handler must hand values over thread-safely.
"""

from __future__ import annotations

import enum
from typing import Callable, ContextManager, Protocol

from pacnav_onboard.core.messages import DetectionFrame, Request, Scan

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
