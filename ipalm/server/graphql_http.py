"""GraphQL-over-HTTP: the response media type a client accepts, and the status it implies.

With ``Accept: application/graphql-response+json`` a request error (the document does not
parse or validate, a variable's value is refused: nothing was executed) is HTTP 400 and the
body has no ``data``; with ``application/json`` (the default) it stays 200, also without
``data``. Errors during execution are 200 with both in either media type.
"""

from __future__ import annotations

from graphql import GraphQLError
from starlette.datastructures import Headers

GRAPHQL_RESPONSE = "application/graphql-response+json"
JSON = "application/json"


def _accepted(header: str) -> dict[str, float]:
    """The media types of an ``Accept`` header with their quality (absent: 1)."""
    found: dict[str, float] = {}
    for item in header.split(","):
        media, *params = (p.strip() for p in item.split(";"))
        quality = 1.0
        for param in params:
            key, _, value = param.partition("=")
            if key.strip().lower() == "q":
                try:
                    quality = float(value)
                except ValueError:
                    quality = 0.0
        if media:
            found[media.lower()] = quality
    return found


def wants_graphql_response(headers: Headers) -> bool:
    """Whether the client prefers ``application/graphql-response+json`` to JSON."""
    accepted = _accepted(headers.get("accept", ""))
    ours = accepted.get(GRAPHQL_RESPONSE, 0.0)
    return ours > 0 and ours >= accepted.get(JSON, 0.0)


def is_request_error(data: object, errors: list[GraphQLError] | None) -> bool:
    """Whether a result is a request error: no data, and no error from execution (those have
    a path)."""
    return data is None and bool(errors) and all(e.path is None for e in errors or [])
