"""Refuse requests whose ``Host`` header names a host this service does not answer to.

Absolute URLs (file URLs, redirects) are built from the request; a forged ``Host`` would put
any host into them. The trusted hosts are the host of ``IPALM_PUBLIC_URL``, those of
``IPALM_ALLOWED_HOSTS`` (``*``: any), the loopback names and the address of the socket the
request came in on.
"""

from __future__ import annotations

from urllib.parse import urlsplit

from starlette.datastructures import Headers
from starlette.types import ASGIApp, Receive, Scope, Send

from ipalm.schema.settings import Settings
from ipalm.server.responses import error_response

LOOPBACK = frozenset({"localhost", "127.0.0.1", "::1"})


def host_name(host: str) -> str:
    """The host of a ``Host`` header value, without its port or IPv6 brackets, lowercased."""
    host = host.strip().lower()
    if host.startswith("["):
        return host[1 : host.find("]")] if "]" in host else host
    return host.rsplit(":", 1)[0] if host.count(":") == 1 else host


def trusted_hosts(settings: Settings) -> frozenset[str]:
    """The host names ``settings`` trusts besides the loopback names and the socket's own."""
    names = {host_name(h) for h in settings.allowed_hosts if h.strip()}
    if settings.public_url:
        names.add((urlsplit(settings.public_url).hostname or "").lower())
    return frozenset(names | LOOPBACK)


class TrustedHosts:
    """ASGI middleware: 400 BAD_REQUEST for a ``Host`` header that is not trusted."""

    def __init__(self, app: ASGIApp, settings: Settings) -> None:
        self.app = app
        self.hosts = trusted_hosts(settings)

    def trusts(self, scope: Scope) -> bool:
        """Whether the request's ``Host`` header (if any) names a trusted host."""
        values = Headers(scope=scope).getlist("host")
        if not values:
            return True
        if len(values) > 1:
            return False
        name = host_name(values[0])
        server = scope.get("server")
        own = str(server[0]).lower() if server else None
        return "*" in self.hosts or name in self.hosts or name == own

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        """Refuse an untrusted host, pass everything else on."""
        if scope["type"] in ("http", "websocket") and not self.trusts(scope):
            response = error_response(
                400,
                "BAD_REQUEST",
                "the Host header names a host this service does not answer to"
                " (its operator sets IPALM_PUBLIC_URL or IPALM_ALLOWED_HOSTS)",
            )
            await response(scope, receive, send)
            return
        await self.app(scope, receive, send)
