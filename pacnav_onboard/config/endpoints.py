"""The syntax of the addresses a config names: the autopilot's MAVLink connection string, Zenoh
endpoints, and the names that become parts of Zenoh key expressions.

Checked when the file is read (`param(check=...)`), so `pacnav-onboard check-config` rejects what the
drivers would reject later, after the service has spent seconds warming up. Each `*_error` function
returns what is wrong in one phrase (the caller names the key and the value), or None.
"""

from __future__ import annotations

import ipaddress
import re
from dataclasses import dataclass

_HOSTNAME = re.compile(r"[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?(\.[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?)*")
_SERIAL_DEVICE = re.compile(r"/\S+|COM[0-9]+")   # a device path, or a Windows port name
_NAME = re.compile(r"[A-Za-z0-9_-]+")
_KEY_CHUNK = re.compile(r"[^*$#?/\s]+")
#: Zenoh link protocols; the ones in `_ZENOH_HOST_PORT` take HOST:PORT as their address
_ZENOH_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws", "unixsock-stream", "unixpipe", "serial", "vsock")
_ZENOH_HOST_PORT = ("tcp", "udp", "tls", "quic", "ws")
#: baud rates a serial link can be opened at (the pymavlink backend sets them with termios)
SERIAL_BAUDS = (9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000, 921600, 1000000, 1500000, 2000000,
                3000000)


@dataclass(frozen=True)
class Endpoint:
    kind: str           # "udpin" (listen), "udpout" (send to), "serial"
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0


def parse_connection(text: str) -> Endpoint:
    """`udpin:HOST:PORT`, `udpout:HOST:PORT`, `udp:HOST:PORT` (= udpin, as in mavutil) or
    `serial:DEVICE:BAUD`; raises ValueError naming what is wrong."""
    kind, sep, rest = text.partition(":")
    if not sep:
        raise ValueError(f"connection {text!r}: expected KIND:..., KIND one of udpin, udpout, serial")
    if kind in ("udpin", "udpout", "udp"):
        host, sep, port_text = rest.rpartition(":")
        if not sep or not port_text.isdigit() or not 0 < int(port_text) < 65536:
            raise ValueError(f"connection {text!r}: expected {kind}:HOST:PORT with PORT in 1..65535")
        if host and not _is_host(host):
            raise ValueError(f"connection {text!r}: {host!r} is neither an IPv4 address nor a host name")
        if kind == "udpout" and not host:
            raise ValueError(f"connection {text!r}: udpout needs the HOST to send to")
        return Endpoint("udpout" if kind == "udpout" else "udpin", host or "0.0.0.0", int(port_text))
    if kind == "serial":
        device, sep, baud_text = rest.rpartition(":")
        if not sep or not device or not baud_text.isdigit() or int(baud_text) == 0:
            raise ValueError(f"connection {text!r}: expected serial:DEVICE:BAUD with BAUD a positive integer")
        if not _SERIAL_DEVICE.fullmatch(device):
            raise ValueError(f"connection {text!r}: the device must be a path such as /dev/ttyAMA0 (or COMn)")
        if int(baud_text) not in SERIAL_BAUDS:
            raise ValueError(f"connection {text!r}: baud rate {baud_text} is not one of "
                             f"{', '.join(map(str, SERIAL_BAUDS))}")
        return Endpoint("serial", device=device, baud=int(baud_text))
    raise ValueError(f"connection {text!r}: unknown kind {kind!r} (udpin, udpout, serial)")


def _is_host(text: str) -> bool:
    try:
        return ipaddress.ip_address(text).version == 4
    except ValueError:
        return not text.replace(".", "").isdigit() and bool(_HOSTNAME.fullmatch(text))


def connection_error(text: str) -> str | None:
    try:
        parse_connection(text)
    except ValueError as exc:
        return str(exc).split(": ", 1)[1]
    return None


def zenoh_endpoint_error(text: str, *, listen: bool = False) -> str | None:
    """What is wrong with a Zenoh endpoint `PROTOCOL/ADDRESS[?metadata][#config]`; a listening port may
    be 0 (any free port)."""
    protocol, sep, address = text.partition("/")
    address = re.split(r"[?#]", address, maxsplit=1)[0]
    if not sep or not address:
        return "expected PROTOCOL/ADDRESS, e.g. tcp/127.0.0.1:7447"
    if protocol not in _ZENOH_PROTOCOLS:
        return f"unknown protocol {protocol!r} ({', '.join(_ZENOH_PROTOCOLS)})"
    if protocol in _ZENOH_HOST_PORT:
        host, sep, port = address.rpartition(":")
        low = 0 if listen else 1
        if not sep or not port.isdigit() or not low <= int(port) <= 65535:
            return f"expected {protocol}/HOST:PORT with PORT in {low}..65535"
        bracketed = host.startswith("[") and host.endswith("]")
        if host and not (bracketed or _is_host(host)):
            return f"{host!r} is not an IPv4 address, [IPv6] address or host name"
    return None


def listen_endpoint_error(text: str) -> str | None:
    return zenoh_endpoint_error(text, listen=True)


def name_error(text: str) -> str | None:
    """A name used as one chunk of a key expression (`service.uav`)."""
    return None if _NAME.fullmatch(text) else "only letters, digits, '_' and '-' are allowed"


def key_prefix_error(text: str) -> str | None:
    """A key expression prefix: '/'-separated chunks, none empty, without '*', '$', '#', '?' or spaces."""
    if all(_KEY_CHUNK.fullmatch(chunk) for chunk in text.split("/")):
        return None
    return "expected chunks separated by '/', none empty, without '*', '$', '#', '?' or spaces"
