"""GraphQL-shaped JSON error responses for failures outside GraphQL execution."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from starlette.responses import JSONResponse


def error_response(
    status: int,
    code: str,
    message: str,
    fields: list[dict[str, str]] | None = None,
    headers: Mapping[str, str] | None = None,
) -> JSONResponse:
    """A GraphQL-shaped error body for failures outside GraphQL execution."""
    extensions: dict[str, Any] = {"code": code}
    if fields:
        extensions["fields"] = fields
    return JSONResponse(
        {"errors": [{"message": message, "extensions": extensions}]},
        status_code=status,
        headers=dict(headers) if headers else None,
    )
