"""The optional TLS listener (`--tls-cert/--tls-key`, `[web] tls_cert/tls_key`): HTTPS and WSS
with a self-signed certificate made here, plain HTTP refused on that port, the Origin rule
applied with the https scheme, and a bad key pair is a clear start-up error."""

from __future__ import annotations

import argparse
import asyncio
import datetime
import ipaddress
import json
import ssl
from pathlib import Path

import httpx
import pytest
import websockets
from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import NameOID

from groundstation.app import GroundStation
from groundstation.commands.common import add_endpoint_flags, load_config
from groundstation.core.config import Config, ConfigError
from groundstation.dashboard.service import WebSettings

TOKEN = "tls-token-0123456789abcdef"


def self_signed(tmp: Path) -> tuple[Path, Path]:
    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "groundstation test")])
    now = datetime.datetime.now(datetime.UTC)
    cert = (x509.CertificateBuilder().subject_name(name).issuer_name(name).public_key(key.public_key())
            .serial_number(x509.random_serial_number()).not_valid_before(now - datetime.timedelta(minutes=5))
            .not_valid_after(now + datetime.timedelta(days=1))
            .add_extension(x509.SubjectAlternativeName([x509.IPAddress(ipaddress.ip_address("127.0.0.1")),
                                                        x509.DNSName("localhost")]), critical=False)
            .sign(key, hashes.SHA256()))
    cert_path, key_path = tmp / "cert.pem", tmp / "key.pem"
    cert_path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    key_path.write_bytes(key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                           serialization.NoEncryption()))
    return cert_path, key_path


def test_the_flags_set_the_web_table(tmp_path: Path) -> None:
    p = argparse.ArgumentParser()
    add_endpoint_flags(p, ["http"])
    args = p.parse_args(["--tls-cert", "c.pem", "--tls-key", "k.pem"])
    cfg = load_config(args, ["http"])
    assert cfg.sections["web"] == {"tls_cert": "c.pem", "tls_key": "k.pem"}


async def test_https_and_wss_with_a_self_signed_certificate(tmp_path: Path) -> None:
    cert, key = self_signed(tmp_path)
    cfg = Config(http="127.0.0.1:0", sections={"web": {"tls_cert": str(cert), "tls_key": str(key)}})
    cfg.token = TOKEN
    gs = GroundStation(cfg, services=["groundstation.dashboard"])
    await gs.start()
    try:
        port = gs.http_port
        assert gs.urls["dashboard"] == f"https://127.0.0.1:{port}/"
        ctx = ssl.create_default_context(cafile=str(cert))
        auth = {"Authorization": f"Bearer {TOKEN}"}
        async with httpx.AsyncClient(base_url=f"https://127.0.0.1:{port}", verify=ctx, timeout=10) as c:
            r = await c.get("/api/web/auth", headers=auth)
            assert r.status_code == 200 and r.json() == {"required": True, "ok": True}
            # the Origin rule with the https scheme: the page's own origin passes, http:// does not
            own = {**auth, "Origin": f"https://127.0.0.1:{port}", "Content-Type": "application/json"}
            assert (await c.post("/api/alarms/ack", json={"id": "*"}, headers=own)).status_code == 200
            other = {**own, "Origin": f"http://127.0.0.1:{port}"}
            assert (await c.post("/api/alarms/ack", json={"id": "*"}, headers=other)).status_code == 403
        # plain HTTP on the TLS port gets no answer from the API
        async with httpx.AsyncClient(base_url=f"http://127.0.0.1:{port}", timeout=5) as c:
            try:
                r = await c.get("/api/web/auth", headers=auth)
            except httpx.HTTPError:
                pass  # the TLS server hung up on the clear-text request
            else:
                assert r.status_code >= 400 and "required" not in r.text, r.text
        ws = await websockets.connect(f"wss://127.0.0.1:{port}/ws", ssl=ctx, origin=f"https://127.0.0.1:{port}",
                                      additional_headers=auth, open_timeout=10)
        try:
            assert json.loads(await asyncio.wait_for(ws.recv(), 10))["type"] == "hello"
        finally:
            await ws.close()
    finally:
        await gs.stop()


async def test_a_key_that_does_not_match_is_a_clear_error(tmp_path: Path) -> None:
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    cert, _ = self_signed(tmp_path / "a")
    _, other_key = self_signed(tmp_path / "b")
    cfg = Config(http="127.0.0.1:0", sections={"web": {"tls_cert": str(cert), "tls_key": str(other_key)}})
    gs = GroundStation(cfg, services=["groundstation.dashboard"])
    with pytest.raises(ConfigError, match="tls_cert/tls_key"):
        await gs.start()
    await gs.stop()
    with pytest.raises(ConfigError, match="give both"):
        Config(sections={"web": {"tls_cert": str(cert)}}).section("web", WebSettings)
