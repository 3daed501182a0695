"""Zenoh over TLS and mutual TLS with certificates this test makes (openssl), and the start-up errors
of bad ones (drivers/zenoh_tls.py, docs/faults.md)."""

import shutil
import socket
import subprocess
import threading
from dataclasses import replace

import pytest

from drivers.zenoh_io import ZenohSession
from drivers.zenoh_tls import TlsConfigError, check_tls
from pacnav_onboard.config.schema import SettingsError
from pacnav_onboard.config.settings import OnboardConfig, ZenohSettings, load_config
from pacnav_onboard.config.schema import render_toml
from pacnav_onboard.service import cli

pytestmark = pytest.mark.skipif(shutil.which("openssl") is None, reason="needs the openssl command")

DELIVERY_S = 10.0   # generous: a TLS handshake on a loaded 2-core machine


def _openssl(*args, cwd):
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True)


@pytest.fixture(scope="module")
def certs(tmp_path_factory):
    """A CA, and two leaf certificates it signs for 127.0.0.1 (one per side), PEM files."""
    d = tmp_path_factory.mktemp("certs")
    _openssl("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", "ca.key", "-out", "ca.pem", "-days", "2",
             "-subj", "/CN=pacnav test CA", cwd=d)
    (d / "san.cnf").write_text("subjectAltName=IP:127.0.0.1,DNS:localhost\n")
    for name in ("server", "client"):
        _openssl("req", "-newkey", "rsa:2048", "-nodes", "-keyout", f"{name}.key", "-out", f"{name}.csr",
                 "-subj", "/CN=localhost", cwd=d)
        _openssl("x509", "-req", "-in", f"{name}.csr", "-CA", "ca.pem", "-CAkey", "ca.key", "-CAcreateserial",
                 "-out", f"{name}.pem", "-days", "2", "-extfile", "san.cnf", cwd=d)
    (d / "other.key").write_text((d / "client.key").read_text())
    return d


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _delivered(listener: ZenohSettings, connector: ZenohSettings) -> bool:
    """Whether a put from the connecting session reaches a subscriber on the listening one."""
    got = threading.Event()
    with ZenohSession(listener) as server, server.subscription("pacnav/tls/test", lambda payload: got.set()):
        with ZenohSession(connector) as client:
            for _ in range(int(DELIVERY_S / 0.1)):   # puts before the link is up go nowhere: repeat
                client.put("pacnav/tls/test", b"x")
                if got.wait(0.1):
                    break
    return got.is_set()


def _pair(certs, mutual: bool, client_cert: bool = True):
    endpoint = f"tls/127.0.0.1:{_port()}"
    ca = str(certs / "ca.pem")
    listener = ZenohSettings(mode="peer", listen=(endpoint,), connect=(), tls_root_ca_certificate=ca,
                             tls_certificate=str(certs / "server.pem"), tls_private_key=str(certs / "server.key"),
                             tls_mutual=mutual)
    own = {"tls_certificate": str(certs / "client.pem"), "tls_private_key": str(certs / "client.key")} if client_cert else {}
    connector = ZenohSettings(mode="peer", listen=(), connect=(endpoint,), tls_root_ca_certificate=ca,
                              tls_mutual=mutual and client_cert, **own)
    return listener, connector


def test_endpoints_default_to_loopback_without_tls():
    settings = ZenohSettings()
    assert settings.listen == () and all(e.startswith("tcp/127.0.0.1:") for e in settings.connect)
    assert not settings.tls_root_ca_certificate


def test_a_tls_session_carries_messages(certs):
    assert _delivered(*_pair(certs, mutual=False))


def test_mutual_tls_admits_a_certified_peer_and_refuses_one_without_a_certificate(certs):
    assert _delivered(*_pair(certs, mutual=True))
    assert not _delivered(*_pair(certs, mutual=True, client_cert=False))


def test_tls_keys_must_agree_with_the_endpoints():
    with pytest.raises(ValueError, match="need tls_root_ca_certificate"):
        ZenohSettings(connect=("tls/127.0.0.1:7447",))
    with pytest.raises(ValueError, match="no listen or connect endpoint is tls"):
        ZenohSettings(tls_root_ca_certificate="/ca.pem")
    with pytest.raises(ValueError, match="needs tls_certificate and tls_private_key"):
        ZenohSettings(listen=("tls/127.0.0.1:7447",), connect=(), tls_root_ca_certificate="/ca.pem")


def test_bad_certificates_are_named_before_anything_opens(certs, tmp_path):
    ca, cert, key = str(certs / "ca.pem"), str(certs / "server.pem"), str(certs / "server.key")
    base = ZenohSettings(listen=("tls/127.0.0.1:7447",), connect=(), tls_root_ca_certificate=ca,
                         tls_certificate=cert, tls_private_key=key)
    check_tls(base)   # the good files pass
    junk = tmp_path / "junk.pem"
    junk.write_text("-----BEGIN CERTIFICATE-----\nnot base64\n-----END CERTIFICATE-----\n")
    cases = {replace(base, tls_root_ca_certificate=str(tmp_path / "missing.pem")): "tls_root_ca_certificate: no such file",
             replace(base, tls_root_ca_certificate=str(junk)): "tls_root_ca_certificate: not a PEM certificate",
             replace(base, tls_private_key=str(certs / "other.key")): "unusable pair"}
    for settings, message in cases.items():
        with pytest.raises(TlsConfigError, match=message):
            check_tls(settings)


def test_the_service_refuses_to_start_with_a_bad_certificate_in_one_line_and_exit_2(certs, tmp_path, capsys):
    config = OnboardConfig(zenoh=ZenohSettings(connect=("tls/127.0.0.1:7447",),
                                               tls_root_ca_certificate=str(tmp_path / "nowhere.pem")))
    path = tmp_path / "drone.toml"
    path.write_text(render_toml(config, "test"))
    assert load_config(path) == config
    assert cli.main(["--config", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("pacnav-onboard: zenoh.tls_root_ca_certificate: no such file")


def test_a_tls_endpoint_without_a_ca_is_a_config_error(tmp_path):
    path = tmp_path / "drone.toml"
    path.write_text('[zenoh]\nconnect = ["tls/127.0.0.1:7447"]\n')
    with pytest.raises(SettingsError, match="need tls_root_ca_certificate"):
        load_config(path)
