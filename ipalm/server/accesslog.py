"""Keep GraphQL queries out of the access log.

A GraphQL request by GET carries its whole operation in the query string, and a refused GET
mutation (``login(password: ...)``) would put a password into uvicorn's access log. The filter
replaces the query string of every ``/graphql`` line by ``?…``.
"""

from __future__ import annotations

import logging

ACCESS_LOGGER = "uvicorn.access"


class RedactGraphQLQuery(logging.Filter):
    """A filter of uvicorn's access log records: ``/graphql?...`` becomes ``/graphql?…``."""

    def filter(self, record: logging.LogRecord) -> bool:
        """Redact the record's path (uvicorn passes it as the third argument)."""
        args = record.args
        if isinstance(args, tuple) and len(args) >= 3 and isinstance(args[2], str):
            path, sep, _ = args[2].partition("?")
            if sep and path.rstrip("/") == "/graphql":
                record.args = (*args[:2], f"{path}?…", *args[3:])
        return True


def install() -> None:
    """Add the filter to uvicorn's access logger (once)."""
    logger = logging.getLogger(ACCESS_LOGGER)
    if not any(isinstance(f, RedactGraphQLQuery) for f in logger.filters):
        logger.addFilter(RedactGraphQLQuery())
