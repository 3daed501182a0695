"""TLS and mutual TLS of the Zenoh session (`[zenoh]` tls_* keys; docs/faults.md, "Zenoh TLS").

Zenoh's own TLS link (zenoh-link-tls, keys under `transport/link/tls`) does the handshake; this module
maps the settings onto those keys and checks the files before a session opens, so a missing, unreadable
or mismatched certificate is one clear line at start-up instead of a session that never connects. The
check loads the files with Python's `ssl` (PEM parsing, key matches certificate), not Zenoh's parser:
a file both accept is what reaches Zenoh.
"""

from __future__ import annotations

import json
import ssl
from pathlib import Path

from pacnav_onboard.config.settings import ZenohSettings


class TlsConfigError(ValueError):
    """A certificate or key named in [zenoh] cannot be used; the message is one line."""


def tls_enabled(settings: ZenohSettings) -> bool:
    return bool(settings.tls_root_ca_certificate)


def check_tls(settings: ZenohSettings) -> None:
    """Raise `TlsConfigError` naming the key and the file when TLS is configured with unusable files."""
    if not tls_enabled(settings):
        return
    for key in ("tls_root_ca_certificate", "tls_certificate", "tls_private_key"):
        path = getattr(settings, key)
        if path and not Path(path).is_file():
            raise TlsConfigError(f"zenoh.{key}: no such file: {path}")
    context = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
    try:
        context.load_verify_locations(cafile=settings.tls_root_ca_certificate)
    except (ssl.SSLError, OSError, ValueError) as exc:
        raise TlsConfigError(f"zenoh.tls_root_ca_certificate: not a PEM certificate: "
                             f"{settings.tls_root_ca_certificate} ({_reason(exc)})") from None
    if settings.tls_certificate:
        try:
            context.load_cert_chain(settings.tls_certificate, settings.tls_private_key)
        except (ssl.SSLError, OSError, ValueError) as exc:
            raise TlsConfigError(f"zenoh.tls_certificate / tls_private_key: unusable pair "
                                 f"{settings.tls_certificate}, {settings.tls_private_key} ({_reason(exc)})") from None


def _reason(exc: Exception) -> str:
    return getattr(exc, "reason", None) or str(exc).splitlines()[0]


def tls_entries(settings: ZenohSettings) -> dict[str, str]:
    """Zenoh config key → JSON5 value for the TLS settings (empty without TLS)."""
    if not tls_enabled(settings):
        return {}
    entries = {"root_ca_certificate": settings.tls_root_ca_certificate, "enable_mtls": settings.tls_mutual}
    if settings.tls_certificate:
        entries |= {"listen_certificate": settings.tls_certificate, "listen_private_key": settings.tls_private_key}
        if settings.tls_mutual:
            entries |= {"connect_certificate": settings.tls_certificate,
                        "connect_private_key": settings.tls_private_key}
    return {f"transport/link/tls/{k}": json.dumps(v) for k, v in entries.items()}
