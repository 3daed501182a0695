"""One contract, every sensor/telemetry backend: in-memory and Zenoh on loopback."""

import contextlib
import json
import socket
import threading
import time

import numpy as np
import pytest

from drivers import payloads
from drivers.sensor_source import INPUTS, Channel
from tests.fakes.sensor_bus import InMemoryBus
from pacnav_onboard.core.messages import DetectionFrame, Scan
from pacnav_onboard.config.settings import ZenohSettings
from pacnav_onboard.core.messages import Request

UAV = "uav7"


class Recorder:
    """A SensorHandler that records what it is given, from whatever thread."""

    def __init__(self):
        self.cond = threading.Condition()
        self.items = []
        self.threads = set()

    def _add(self, item):
        with self.cond:
            self.items.append(item)
            self.threads.add(threading.get_ident())
            self.cond.notify_all()

    def on_detections(self, frame):
        self._add(("detections", frame))

    def on_scan(self, scan):
        self._add(("scan", scan))

    def on_request(self, request):
        self._add(("request", request))

    def on_reject(self, channel, reject):
        self._add(("reject", (channel, reject)))

    def wait(self, n, timeout=5.0):
        with self.cond:
            assert self.cond.wait_for(lambda: len(self.items) >= n, timeout), f"got {len(self.items)} of {n}"
            return list(self.items)

    def clear(self):
        with self.cond:
            self.items.clear()


def free_endpoint() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


@contextlib.contextmanager
def memory_backend():
    bus = InMemoryBus()
    yield bus.endpoint(UAV), bus.endpoint(UAV), bus.endpoint("other")


@contextlib.contextmanager
def zenoh_backend():
    from drivers.zenoh_io import ZenohIO

    endpoint = free_endpoint()
    service_side = ZenohSettings(mode="peer", listen=(endpoint,), connect=())
    producer_side = ZenohSettings(mode="peer", listen=(), connect=(endpoint,))
    with ZenohIO(service_side, UAV) as service, ZenohIO(producer_side, UAV) as producer, \
            ZenohIO(producer_side, "other") as other:
        yield service, producer, other


@pytest.fixture(params=["memory", "zenoh"])
def backend(request):
    with (memory_backend() if request.param == "memory" else zenoh_backend()) as ends:
        yield ends


@contextlib.contextmanager
def subscribed(service, producer):
    """Subscribe, then wait until the producer sees a subscriber on every input channel (Zenoh needs a
    moment to connect and propagate the subscription; what is put before goes nowhere)."""
    recorder = Recorder()
    with service.subscribe(recorder):
        for channel in INPUTS:
            assert producer.wait_for_subscriber_of(channel, 10.0), f"no subscriber of {channel.value}"
        yield recorder


def frame(t_s, n=4):
    return DetectionFrame.isotropic(t_s, np.arange(3 * n, dtype=float).reshape(n, 3), 0.1, np.arange(n))


def test_detections_arrive_decoded_in_order_on_a_backend_thread(backend):
    service, producer, _ = backend
    with subscribed(service, producer) as rec:
        for k in range(50):
            # At most two frames in flight: Zenoh drops a detection put while the link's transmit queue
            # (two messages) is full, which a burst faster than the link drains fills (drivers.zenoh_io).
            rec.wait(k - 1)
            producer.publish_detections(frame(1.7e9 + k * 0.05))
        items = rec.wait(50)
    assert [kind for kind, _ in items] == ["detections"] * 50
    assert [f.t_s for _, f in items] == [1.7e9 + k * 0.05 for k in range(50)]
    np.testing.assert_array_equal(items[0][1].positions_flu_m, frame(0).positions_flu_m)
    np.testing.assert_array_equal(items[0][1].identities, np.arange(4))


def test_scans_and_requests_arrive(backend):
    service, producer, _ = backend
    ranges = np.array([1.0, np.inf, np.nan, 2.5])
    with subscribed(service, producer) as rec:
        producer.publish_scan(Scan(1.7e9, np.linspace(-1, 1, 4), ranges, 8.0))
        producer.publish_request(Request.LAND)
        items = rec.wait(2)
    kinds = dict(items)
    np.testing.assert_allclose(kinds["scan"].ranges_m, ranges, atol=1e-6)
    assert kinds["request"] is Request.LAND


@pytest.mark.parametrize("channel", [Channel.DETECTIONS, Channel.SCAN, Channel.COMMAND])
def test_bad_payloads_are_rejected_with_a_reason_and_never_delivered(backend, channel):
    service, producer, _ = backend
    with subscribed(service, producer) as rec:
        producer.publish_raw(channel, b"PN\x09\x01garbage")
        producer.publish_raw(channel, b"")
        items = rec.wait(2)
    assert [kind for kind, _ in items] == ["reject", "reject"]
    assert [(c, r.reason) for _, (c, r) in items] == [(channel, "wrong_version"), (channel, "truncated")]


def test_only_this_drones_inputs_are_delivered(backend):
    service, producer, other = backend
    with subscribed(service, producer) as rec:
        other.publish_detections(frame(1.0))
        producer.publish_detections(frame(2.0))
        items = rec.wait(1)
        time.sleep(0.1)
    assert [f.t_s for _, f in rec.items] == [2.0] and items


def test_nothing_is_delivered_after_unsubscribing(backend):
    service, producer, _ = backend
    with subscribed(service, producer) as rec:
        pass
    producer.publish_detections(frame(3.0))
    time.sleep(0.1)
    assert rec.items == []


def test_telemetry_reaches_its_subscribers(backend):
    service, producer, _ = backend
    got, arrived = [], threading.Event()

    def on_telemetry(t):
        got.append(t)
        arrived.set()

    with producer.subscribe_telemetry(on_telemetry):
        deadline = time.monotonic() + 10.0
        while not arrived.wait(0.02):
            assert time.monotonic() < deadline
            service.publish(payloads.Telemetry(t_s=1.7e9, uav=UAV, phase="ready", counters={"x": 1}))
    assert isinstance(got[0], payloads.Telemetry) and got[0].uav == UAV and got[0].counters == {"x": 1}


def test_zenoh_session_config_is_explicit_and_without_multicast():
    from drivers.zenoh_io import key_expr, session_config

    settings = ZenohSettings(mode="peer", listen=("tcp/127.0.0.1:7450",), connect=("tcp/127.0.0.1:7447",))
    config = session_config(settings)
    assert json.loads(config.get_json("mode")) == "peer"
    assert json.loads(config.get_json("scouting/multicast/enabled")) is False
    assert json.loads(config.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7450"]
    assert json.loads(config.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7447"]
    assert key_expr(settings, "uav2", Channel.SCAN) == "pacnav/uav2/scan"


def test_a_python_router_is_a_rendezvous_point_for_peers_and_clients():
    from drivers.zenoh_io import ZenohIO

    endpoint = free_endpoint()
    with ZenohIO(ZenohSettings(mode="router", listen=(endpoint,), connect=()), "router"), \
            ZenohIO(ZenohSettings(mode="peer", connect=(endpoint,)), UAV) as service, \
            ZenohIO(ZenohSettings(mode="client", connect=(endpoint,)), UAV) as producer:
        with subscribed(service, producer) as rec:
            producer.publish_detections(frame(5.0))
            assert rec.wait(1)[0][1].t_s == 5.0


def test_zenoh_requests_wait_for_the_link_and_sensor_frames_never_block_it():
    import zenoh

    from drivers.zenoh_io import ZenohIO

    with ZenohIO(ZenohSettings(mode="peer", listen=(free_endpoint(),), connect=()), UAV) as io:
        io.publish_request(Request.START)
        io.publish_detections(frame(1.0))
        io.publish_scan(Scan(1.0, np.zeros(1), np.ones(1), 8.0))
        io.publish(payloads.Telemetry(t_s=1.0, uav=UAV, phase="ready", counters={}))
        declared = {c: io.publisher(io.key(c)).congestion_control for c in Channel}
    assert declared == {Channel.COMMAND: zenoh.CongestionControl.BLOCK, Channel.DETECTIONS: zenoh.CongestionControl.DROP,
                        Channel.SCAN: zenoh.CongestionControl.DROP, Channel.TELEMETRY: zenoh.CongestionControl.DROP}
