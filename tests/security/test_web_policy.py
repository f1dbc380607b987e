"""The Host/Origin rule of `api.security` on its own (the process-level attacks are in
test_web_attacks.py): which names each kind of bind serves, and what counts as the own origin."""

from __future__ import annotations

import pytest

from groundstation.api.security import AuthLimiter, policy_for, split_host


@pytest.mark.parametrize(("text", "want"), [
    ("127.0.0.1:8000", ("127.0.0.1", 8000)), ("[::1]:8000", ("::1", 8000)), ("::1", ("::1", None)),
    ("LocalHost.:8000", ("localhost", 8000)), ("name", ("name", None)), ("a:b", ("a", -1)),
])
def test_split_host(text: str, want: tuple[str, int | None]) -> None:
    assert split_host(text) == want


def test_loopback_bind_serves_its_loopback_names_on_its_port_only() -> None:
    p = policy_for("127.0.0.1", 8000)
    for ok in ("127.0.0.1:8000", "localhost:8000", "[::1]:8000"):
        assert p.host_ok(ok), ok
    for bad in ("127.0.0.1:8001", "attacker.example:8000", "127.0.0.1", "10.0.0.5:8000", "", None,
                "127.0.0.1.nip.io:8000", "localhost.attacker.example:8000"):
        assert not p.host_ok(bad), bad


def test_wildcard_bind_serves_any_ip_literal_but_no_foreign_name() -> None:
    p = policy_for("0.0.0.0", 8000)
    assert p.host_ok("192.168.1.20:8000") and p.host_ok("[fe80::1]:8000") and p.host_ok("localhost:8000")
    assert not p.host_ok("attacker.example:8000") and not p.host_ok("192.168.1.20:9000")


def test_allowed_hosts_with_and_without_a_port() -> None:
    p = policy_for("127.0.0.1", 8000, allowed_hosts=["gs.lab", "proxy.lab:443"])
    assert p.host_ok("gs.lab:8000") and p.host_ok("gs.lab:1234") and p.host_ok("proxy.lab:443")
    assert not p.host_ok("proxy.lab:8000") and not p.host_ok("other.lab:8000")


def test_the_own_origin_is_the_requests_scheme_and_host() -> None:
    p = policy_for("0.0.0.0", 8000, allowed_origins=["https://Dash.Lab:8443/"])
    assert p.origin_ok("http://192.168.1.20:8000", "192.168.1.20:8000")
    # another machine on the same port is another origin, though its Host would be allowed
    assert not p.origin_ok("http://192.168.1.99:8000", "192.168.1.20:8000")
    assert not p.origin_ok("https://192.168.1.20:8000", "192.168.1.20:8000")  # the scheme counts
    assert not p.origin_ok("null", "192.168.1.20:8000")
    assert p.origin_ok("https://dash.lab:8443", "192.168.1.20:8000")  # listed, normalised
    tls = policy_for("127.0.0.1", 443, tls=True)
    assert tls.origin_ok("https://localhost", "localhost") and tls.host_ok("localhost")


def test_the_guess_limiter_blocks_after_the_limit_and_forgets_after_the_window() -> None:
    lim = AuthLimiter(max_failures=3, window_s=10.0)
    for t in (0.0, 1.0):
        lim.fail("a", t)
    assert lim.retry_after("a", 2.0) == 0.0
    lim.fail("a", 2.0)
    assert lim.retry_after("a", 3.0) == pytest.approx(7.0)
    assert lim.retry_after("b", 3.0) == 0.0  # per address
    assert lim.retry_after("a", 10.5) == 0.0  # the first guess left the window
