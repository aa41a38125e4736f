"""Cross-site request forgery: a browser sends a multipart (or form, or text) POST to any
origin without asking first, so such a request must carry a header that a simple cross-site
request cannot have (as Apollo's and other GraphQL servers' CSRF prevention does).
A request whose body is ``application/json`` needs no extra header: a browser preflights it.
"""

from __future__ import annotations

from starlette.datastructures import Headers

#: Headers of which any one, with a non-empty value, marks a request as not a simple one.
PREFLIGHT_HEADERS = (
    "graphql-require-preflight",
    "apollo-require-preflight",
    "x-apollo-operation-name",
)

#: Content types a cross-site form or ``fetch`` may send without a preflight.
SIMPLE_TYPES = ("multipart/form-data", "application/x-www-form-urlencoded", "text/plain")


def preflight_problem(method: str, headers: Headers) -> str | None:
    """Why a request could be a forged cross-site one (None if it cannot be)."""
    if method != "POST":
        return None
    content_type = headers.get("content-type", "").split(";", 1)[0].strip().lower()
    if content_type not in SIMPLE_TYPES:
        return None
    if any(headers.get(name, "").strip() for name in PREFLIGHT_HEADERS):
        return None
    return (
        f"a request of the content type {content_type} must carry the header"
        " 'GraphQL-Require-Preflight: 1'"
        " (a protection against cross-site request forgery)"
    )
