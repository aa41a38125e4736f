"""The HTTP layer's defences through a real uvicorn on 127.0.0.1: headers, hosts, forwarded
headers (the login limit's client address) and the access log."""

from __future__ import annotations

import logging
from pathlib import Path

import httpx
import pytest

from ipalm.graph.store import GraphStore
from ipalm.schema.settings import Settings
from ipalm.server.accesslog import ACCESS_LOGGER
from ipalm.server.workers import serve_options
from tests.live_server import serve_in_thread

LOGIN = 'mutation { login(username: "%s", password: "wrong password") { token } }'


def failed_logins_from(base: str, forwarded: bool) -> list[str]:
    """The codes of 7 failed logins of one username, each from a new forwarded address (the
    limit counts per username and address)."""
    codes = []
    with httpx.Client(base_url=base, timeout=30) as client:
        for i in range(7):
            headers = {"X-Forwarded-For": f"203.0.113.{i}"} if forwarded else {}
            body = client.post("/graphql", json={"query": LOGIN % "victim"}, headers=headers)
            codes.append(body.json()["errors"][0]["extensions"]["code"])
    return codes


def test_forwarded_for_is_ignored_by_default(bare_store: GraphStore, tmp_path: Path) -> None:
    bare_store.setup()
    with serve_in_thread(bare_store.url, tmp_path / "files") as base:
        codes = failed_logins_from(base, forwarded=True)
    # One address (127.0.0.1) whatever the header says: delayed after 5 failures.
    assert codes[:5] == ["UNAUTHENTICATED"] * 5
    assert codes[5:] == ["RATE_LIMITED"] * 2


def test_forwarded_for_is_believed_from_a_trusted_proxy(
    bare_store: GraphStore, tmp_path: Path
) -> None:
    bare_store.setup()
    settings = Settings(trusted_proxies=("127.0.0.1",))
    with serve_in_thread(bare_store.url, tmp_path / "files", settings=settings) as base:
        codes = failed_logins_from(base, forwarded=True)
    assert codes == ["UNAUTHENTICATED"] * 7  # seven addresses, one failure each


def test_ipalm_serve_trusts_no_proxy_unless_configured(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("IPALM_TRUSTED_PROXIES", raising=False)
    options = serve_options("127.0.0.1", 8000, "info")
    assert options["proxy_headers"] is False
    monkeypatch.setenv("IPALM_TRUSTED_PROXIES", "10.0.0.1, 10.0.0.2")
    options = serve_options("127.0.0.1", 8000, "info")
    assert options["proxy_headers"] is True
    assert options["forwarded_allow_ips"] == "10.0.0.1,10.0.0.2"


def test_headers_hosts_and_access_log_through_uvicorn(
    bare_store: GraphStore, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    bare_store.setup()
    with (
        caplog.at_level(logging.INFO, logger=ACCESS_LOGGER),
        serve_in_thread(
            bare_store.url, tmp_path / "files", log_config=None, log_level="info"
        ) as base,
        httpx.Client(base_url=base, timeout=30) as client,
    ):
        page = client.get("/")
        assert "frame-ancestors 'none'" in page.headers["content-security-policy"]
        assert page.headers["x-frame-options"] == "DENY"
        assert page.headers["referrer-policy"] == "no-referrer"
        answer = client.post("/graphql", json={"query": "{ __typename }"})
        assert answer.headers["content-security-policy"].startswith("default-src 'none'")
        evil = client.get("/objects/", headers={"Host": "evil.example"})
        assert evil.status_code == 400 and "location" not in evil.headers
        refused = client.get(
            "/graphql",
            params={
                "query": 'mutation { login(username: "a", password: "hunter2hunter2") { token } }'
            },
            headers={"Accept": "application/json"},
        )
        assert refused.status_code == 405 and refused.headers["allow"] == "POST"
        two = client.post(
            "/graphql",
            json={"query": "{ __typename }"},
            headers=[("Authorization", "Bearer a"), ("Authorization", "Bearer b")],
        )
        assert two.status_code == 400
    access = [r.getMessage() for r in caplog.records if r.name == ACCESS_LOGGER]
    assert any("GET /graphql?…" in line for line in access), access
    assert not any("hunter2" in line for line in access), access
