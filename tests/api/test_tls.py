"""The console over TLS with a certificate from `make-cert`: HTTPS and WSS for a client that
trusts the generated CA, refused for one that does not or that asked for another name.
Certificate errors are never ignored: every client verifies against `ca.pem` or the system's
CAs."""

from __future__ import annotations

import asyncio
import json
import socket
import ssl
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from websockets.asyncio.client import connect as aconnect
from websockets.sync.client import connect

from server.config import Config
from server.tls import CertFiles, make_certificates

from .live import AUTH, TOKEN, Console, running_console


@pytest.fixture(scope="module")
def certs(tmp_path_factory: pytest.TempPathFactory) -> CertFiles:
    return make_certificates(["127.0.0.1", "localhost"], tmp_path_factory.mktemp("tls"))


@pytest.fixture(scope="module")
def tls_console(config: Config, certs: CertFiles) -> Iterator[Console]:
    tls = config.replace(**{"server.tls_cert": str(certs.cert), "server.tls_key": str(certs.key)})
    with running_console(tls) as console:
        yield console


@pytest.fixture(scope="module")
def trusting(certs: CertFiles) -> ssl.SSLContext:
    """A client context that trusts the generated CA and nothing else, verifying names."""
    return ssl.create_default_context(cafile=str(certs.ca_cert))


def test_the_console_serves_https_to_a_client_that_trusts_the_ca(
    tls_console: Console, trusting: ssl.SSLContext
) -> None:
    assert tls_console.base_url.startswith("https://127.0.0.1:")
    with httpx.Client(base_url=tls_console.base_url, verify=trusting, timeout=30.0) as client:
        r = client.get("/api/health")
        assert r.status_code == 200
        assert r.json() == {"status": "ok"}
        assert client.get("/api/state", headers=AUTH).status_code == 200
        assert client.get("/api/state").status_code == 401  # TLS changes nothing about the token


def test_the_websocket_runs_over_wss(tls_console: Console, trusting: ssl.SSLContext) -> None:
    assert tls_console.ws_url.startswith("wss://127.0.0.1:")
    message = asyncio.run(_first_text_over_wss(f"{tls_console.ws_url}?token={TOKEN}", trusting))
    assert "type" in json.loads(message)


async def _first_text_over_wss(url: str, trusting: ssl.SSLContext) -> str:
    """The first text event (the hello or telemetry), decoded from the TLS stream. With
    websockets' asyncio client: its sync one has lost its upgrade request over TLS about
    once in 250 connections (tests/api/test_viser_proxy.py)."""
    async with aconnect(url, ssl=trusting, open_timeout=30) as ws:
        assert ws.protocol.state.name == "OPEN"
        while isinstance(message := await asyncio.wait_for(ws.recv(), timeout=30), bytes):
            pass
        return message


def test_a_client_that_does_not_trust_the_ca_is_refused(tls_console: Console) -> None:
    # The system's CAs (certifi for httpx): the console's CA is none of them.
    with (
        httpx.Client(base_url=tls_console.base_url, timeout=30.0) as client,
        pytest.raises(httpx.ConnectError, match="unable to get local issuer certificate"),
    ):
        client.get("/api/health")
    with pytest.raises(
        ssl.SSLCertVerificationError, match="unable to get local issuer certificate"
    ):
        with connect(f"{tls_console.ws_url}?token={TOKEN}", open_timeout=10):
            pass


def test_a_name_the_certificate_does_not_give_is_refused(
    tls_console: Console, trusting: ssl.SSLContext
) -> None:
    port = int(tls_console.base_url.rsplit(":", 1)[1])
    with socket.create_connection(("127.0.0.1", port), timeout=10) as raw:
        with trusting.wrap_socket(raw, server_hostname="localhost") as tls:
            assert tls.version() in ("TLSv1.2", "TLSv1.3")  # a SAN: accepted
    with socket.create_connection(("127.0.0.1", port), timeout=10) as raw:
        with pytest.raises(ssl.SSLCertVerificationError, match="Hostname mismatch"):
            trusting.wrap_socket(raw, server_hostname="topside.local")


def test_plain_http_gets_no_page_from_the_tls_port(tls_console: Console) -> None:
    plain = tls_console.base_url.replace("https://", "http://")
    with (
        httpx.Client(base_url=plain, timeout=30.0) as client,
        pytest.raises(httpx.RemoteProtocolError, match="without sending a response"),
    ):
        client.get("/api/health")


def test_the_served_certificate_is_the_one_given(tls_console: Console, certs: CertFiles) -> None:
    port = int(tls_console.base_url.rsplit(":", 1)[1])
    served = ssl.get_server_certificate(("127.0.0.1", port), ca_certs=str(certs.ca_cert))
    assert ssl.PEM_cert_to_DER_cert(served) == ssl.PEM_cert_to_DER_cert(
        Path(certs.cert).read_text()
    )
