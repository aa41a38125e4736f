"""Security headers on every response: a Content-Security-Policy, no framing, no referrer.

The explorer's pages draw plots with the vendored Vega, its expressions evaluated by
vega-embed's interpreter (no ``Function``, so no ``'unsafe-eval'``); Vega injects its own
``<style>`` (hence ``'unsafe-inline'`` for styles); the plots' data sits in
``<script type="application/json">``, which is not executed. The GraphiQL playground has one
inline script, allowed by its hash. Responses that set their own policy (``/files/...``) keep
it. Over HTTPS (the request's scheme, which uvicorn takes from a trusted proxy's
``X-Forwarded-Proto``, or a public URL that is ``https``) every response also carries
``Strict-Transport-Security``, so browsers never fall back to plain HTTP; over HTTP, where
browsers ignore it, it is not sent.
"""

from __future__ import annotations

import base64
import hashlib
import re

from starlette.datastructures import MutableHeaders
from starlette.types import ASGIApp, Message, Receive, Scope, Send

#: The policy of the explorer's HTML pages.
PAGE_CSP = (
    "default-src 'self'; script-src 'self'; style-src 'self' 'unsafe-inline';"
    " img-src 'self' data:; font-src 'self' data:; connect-src 'self'; object-src 'none';"
    " base-uri 'none'; form-action 'self'; frame-ancestors 'none'"
)

#: The policy of everything that is not HTML (JSON answers of /graphql, /healthz, exports).
DATA_CSP = "default-src 'none'; frame-ancestors 'none'; sandbox"

#: Headers every response carries.
COMMON = {
    "X-Frame-Options": "DENY",
    "Referrer-Policy": "no-referrer",
    "X-Content-Type-Options": "nosniff",
}

#: The HSTS header over HTTPS: a year, as browsers' preload lists ask at least.
HSTS = "max-age=31536000"

_INLINE_SCRIPT = re.compile(r"<script>(.*?)</script>", re.DOTALL)


def playground_csp(html: str) -> str:
    """The policy of the GraphiQL page ``html``: its assets from /static, its inline
    scripts by their SHA-256 hashes."""
    hashes = " ".join(
        "'sha256-" + base64.b64encode(hashlib.sha256(s.encode("utf-8")).digest()).decode() + "'"
        for s in _INLINE_SCRIPT.findall(html)
    )
    return (
        f"default-src 'self'; script-src 'self' {hashes}; style-src 'self' 'unsafe-inline';"
        " img-src 'self' data:; font-src 'self' data:; connect-src 'self'; object-src 'none';"
        " base-uri 'none'; form-action 'self'; frame-ancestors 'none'"
    )


class SecurityHeaders:
    """ASGI middleware: add :data:`COMMON` and a Content-Security-Policy to every response
    that does not set them itself (``graphql_page_csp`` for HTML under /graphql), and
    :data:`HSTS` over HTTPS (always when ``https_only``: the public URL is https)."""

    def __init__(self, app: ASGIApp, graphql_page_csp: str, https_only: bool = False) -> None:
        self.app = app
        self.graphql_page_csp = graphql_page_csp
        self.https_only = https_only

    def policy(self, path: str, content_type: str) -> str:
        """The Content-Security-Policy of a response at ``path`` of ``content_type``."""
        if not content_type.startswith("text/html"):
            return DATA_CSP
        return self.graphql_page_csp if path.startswith("/graphql") else PAGE_CSP

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        """Pass the request on, adding the headers to the response's start."""
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return

        async def send_with_headers(message: Message) -> None:
            if message["type"] == "http.response.start":
                headers = MutableHeaders(scope=message)
                for name, value in COMMON.items():
                    headers.setdefault(name, value)
                policy = self.policy(scope["path"], headers.get("content-type", ""))
                headers.setdefault("Content-Security-Policy", policy)
                if self.https_only or scope.get("scheme") == "https":
                    headers.setdefault("Strict-Transport-Security", HSTS)
            await send(message)

        await self.app(scope, receive, send_with_headers)
