"""GraphQL errors with ``extensions.code``; unexpected errors are masked and logged."""

from __future__ import annotations

import logging
import uuid
from typing import Any

from graphql import GraphQLError

from ipalm.graph.errors import DocumentError, Forbidden, IpalmError

log = logging.getLogger("ipalm.errors")

__all__ = ["Forbidden", "RateLimited", "Unauthenticated", "format_error"]


class Unauthenticated(IpalmError):
    """The operation needs a valid bearer token."""

    code = "UNAUTHENTICATED"


class RateLimited(IpalmError):
    """Too many attempts; ``retry_after`` seconds until the next one is accepted."""

    code = "RATE_LIMITED"

    def __init__(self, message: str, retry_after: float) -> None:
        super().__init__(message)
        self.retry_after = retry_after


def format_error(error: GraphQLError) -> dict[str, Any]:
    """One error of a GraphQL response, as the client sees it.

    Errors raised on purpose (``IpalmError``) keep their message and code; BAD_USER_INPUT
    adds the list of field errors. GraphQL syntax and validation errors keep graphql-core's
    message. Anything else is logged with its traceback under a new id, and the client gets
    only that id.
    """
    original = error.original_error
    formatted: dict[str, Any] = {"message": error.message}
    if error.locations:
        formatted["locations"] = [
            {"line": loc.line, "column": loc.column} for loc in error.locations
        ]
    if error.path:
        formatted["path"] = list(error.path)
    if original is None or (not isinstance(original, IpalmError) and error.path is None):
        # Found before execution: a syntax error, a validation error, a bad variable value.
        code = "GRAPHQL_VALIDATION_FAILED"
        if error.message.startswith("Syntax Error"):
            code = "GRAPHQL_PARSE_FAILED"
        elif error.message.startswith("Variable '$"):
            code = "BAD_USER_INPUT"
        formatted["extensions"] = {"code": code, **(error.extensions or {})}
        return formatted
    if isinstance(original, GraphQLError):
        return format_error(original)
    if isinstance(original, IpalmError):
        extensions: dict[str, Any] = {"code": original.code}
        if isinstance(original, DocumentError):
            extensions["fields"] = [{"path": e.path, "message": e.message} for e in original.errors]
        if isinstance(original, RateLimited):
            extensions["retryAfter"] = round(original.retry_after, 1)
        formatted["message"] = str(original)
        formatted["extensions"] = extensions
        return formatted
    error_id = uuid.uuid4().hex
    log.error("internal error %s in %s", error_id, error.path, exc_info=original)
    formatted["message"] = f"Internal server error (id {error_id})"
    formatted["extensions"] = {"code": "INTERNAL_SERVER_ERROR", "errorId": error_id}
    return formatted
