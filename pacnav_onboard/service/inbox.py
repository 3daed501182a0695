"""Where sensor inputs cross from the transport's threads into the service's event loop.

Overflow policy: detection frames queue up to service.detection_queue_frames between two ticks, beyond
which the oldest are dropped and counted; the scan is a latest-value slot (a newer scan replaces an
unconsumed one, counted); operator requests queue up to `REQUEST_QUEUE`.
"""

from __future__ import annotations

import asyncio
import collections

from drivers.payloads import Reject
from drivers.sensor_source import Channel
from pacnav_onboard.core.messages import DetectionFrame, Request, Scan

REQUEST_QUEUE = 8


class Inbox:
    """The latest inputs, owned by the loop thread (values arrive through `call_soon_threadsafe`)."""

    def __init__(self, max_frames: int, counters: collections.Counter[str]) -> None:
        self.frames: collections.deque[DetectionFrame] = collections.deque(maxlen=max_frames)
        self.requests: collections.deque[Request] = collections.deque(maxlen=REQUEST_QUEUE)
        self.scan: Scan | None = None
        self._scan_consumed = True
        self.counters = counters

    def put_detections(self, frame: DetectionFrame) -> None:
        self.counters["detections.received"] += 1
        if len(self.frames) == self.frames.maxlen:
            self.counters["detections.dropped"] += 1  # deque(maxlen) drops the oldest
        self.frames.append(frame)

    def put_scan(self, scan: Scan) -> None:
        self.counters["scans.received"] += 1
        if not self._scan_consumed:
            self.counters["scans.replaced"] += 1
        self.scan, self._scan_consumed = scan, False

    def put_request(self, request: Request) -> None:
        self.requests.append(request)

    def take_frames(self) -> tuple[DetectionFrame, ...]:
        frames = tuple(self.frames)
        self.frames.clear()
        return frames

    def take_requests(self) -> tuple[Request, ...]:
        requests = tuple(self.requests)
        self.requests.clear()
        return requests

    def latest_scan(self) -> Scan | None:
        self._scan_consumed = True
        return self.scan


class LoopHandoff:
    """The SensorHandler given to the backend: runs on its threads, forwards into the loop."""

    def __init__(self, loop: asyncio.AbstractEventLoop, inbox: Inbox, on_reject) -> None:
        self._loop, self._inbox, self._on_reject = loop, inbox, on_reject

    def _forward(self, fn, *args) -> None:
        try:
            self._loop.call_soon_threadsafe(fn, *args)
        except RuntimeError:
            pass  # the loop closed while Zenoh was still delivering: nobody is left to act on it

    def on_detections(self, frame: DetectionFrame) -> None:
        self._forward(self._inbox.put_detections, frame)

    def on_scan(self, scan: Scan) -> None:
        self._forward(self._inbox.put_scan, scan)

    def on_request(self, request: Request) -> None:
        self._forward(self._inbox.put_request, request)

    def on_reject(self, channel: Channel, reject: Reject) -> None:
        self._forward(self._on_reject, channel, reject)
