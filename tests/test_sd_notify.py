import os
import socket
import uuid

import pytest

from pacnav_onboard.service.sd_notify import Notifier


@pytest.fixture
def listener(tmp_path):
    path = str(tmp_path / "notify.sock")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(path)
    sock.settimeout(1.0)
    yield path, sock
    sock.close()


def test_ready_watchdog_stopping_reach_the_socket(listener):
    path, sock = listener
    n = Notifier({"NOTIFY_SOCKET": path})
    assert n.enabled
    assert n.ready("connecting")
    assert sock.recv(256) == b"READY=1\nSTATUS=connecting"
    assert n.watchdog()
    assert sock.recv(256) == b"WATCHDOG=1"
    assert n.status("navigating")
    assert sock.recv(256) == b"STATUS=navigating"
    assert n.stopping()
    assert sock.recv(256) == b"STOPPING=1"
    n.close()


def test_abstract_namespace_socket():
    name = f"pacnav-test-{uuid.uuid4().hex}"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind("\0" + name)
    sock.settimeout(1.0)
    try:
        assert Notifier({"NOTIFY_SOCKET": "@" + name}).ready()
        assert sock.recv(64) == b"READY=1"
    finally:
        sock.close()


def test_without_notify_socket_everything_is_a_silent_no_op():
    n = Notifier({})
    assert not n.enabled and n.watchdog_interval_s is None
    assert not n.ready() and not n.watchdog() and not n.stopping()


def test_a_vanished_socket_is_not_fatal(tmp_path):
    assert not Notifier({"NOTIFY_SOCKET": str(tmp_path / "gone.sock")}).ready()


def test_watchdog_interval_from_the_environment():
    assert Notifier({"WATCHDOG_USEC": "4000000"}).watchdog_interval_s == 4.0
    assert Notifier({"WATCHDOG_USEC": "4000000", "WATCHDOG_PID": str(os.getpid())}).watchdog_interval_s == 4.0
    assert Notifier({"WATCHDOG_USEC": "4000000", "WATCHDOG_PID": "1"}).watchdog_interval_s is None  # not us
    assert Notifier({"WATCHDOG_USEC": "0"}).watchdog_interval_s is None
    assert Notifier({"WATCHDOG_USEC": "x"}).watchdog_interval_s is None


def test_a_reader_that_lags_never_blocks_the_sender(listener):
    path, sock = listener
    n = Notifier({"NOTIFY_SOCKET": path})
    results = [n.watchdog() for _ in range(1000)]  # far beyond the datagram queue; must not block
    assert results[0] and not all(results)
