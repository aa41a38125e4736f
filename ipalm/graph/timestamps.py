"""Ids ordered by creation time, and the store's UTC timestamps (fixed-width ISO 8601)."""

from __future__ import annotations

import itertools
import logging
import re
import secrets
import time
from datetime import UTC, datetime

from ipalm.graph.errors import DocumentError, FieldError

log = logging.getLogger("ipalm.store")

_id_counter = itertools.count()

EARLIEST_TIME = datetime(1900, 1, 1, tzinfo=UTC)
"""The earliest time a document or a filter may give (inclusive)."""

LATEST_TIME = datetime(2200, 1, 1, tzinfo=UTC)
"""The latest time a document or a filter may give (exclusive)."""

#: The form ``format_time`` wrote before years were zero-padded: ``1-01-01T00:00:00.000000Z``.
_UNPADDED_YEAR = re.compile(r"^(\d{1,3})-")


def new_id() -> str:
    """A new opaque id, ordered by creation time within a process (hex time, counter, random)."""
    return f"{time.time_ns():016x}{next(_id_counter) % 0x10000:04x}{secrets.token_hex(4)}"


def utc_now() -> datetime:
    """The current time, timezone-aware UTC."""
    return datetime.now(UTC)


def time_range_problem(value: datetime) -> str | None:
    """Why ``value`` is not a time ipalm takes (no zone, or outside [1900, 2200) UTC), or None.

    Comparing aware times never overflows, unlike converting one near year 1 or 9999 to UTC.
    """
    if value.utcoffset() is None:
        return "needs a time zone (ISO 8601 with Z or an offset)"
    if not EARLIEST_TIME <= value < LATEST_TIME:
        return (
            f"must lie from {EARLIEST_TIME.year}-01-01 to before {LATEST_TIME.year}-01-01 UTC,"
            f" got {value.isoformat()}"
        )
    return None


def check_time(value: datetime | None, path: str) -> datetime | None:
    """``value`` if it is a time ipalm takes (or None); DocumentError at ``path`` otherwise."""
    problem = None if value is None else time_range_problem(value)
    if problem is not None:
        raise DocumentError([FieldError(path, problem)])
    return value


def format_time(value: datetime) -> str:
    """A UTC time as fixed-width ISO 8601 (four-digit year), so that text order is time order.

    ``value`` must be aware and in range (``time_range_problem``): ValueError otherwise.
    """
    problem = time_range_problem(value)
    if problem is not None:
        raise ValueError(problem)
    utc = value.astimezone(UTC)
    return (
        f"{utc.year:04d}-{utc.month:02d}-{utc.day:02d}T{utc.hour:02d}:{utc.minute:02d}"
        f":{utc.second:02d}.{utc.microsecond:06d}Z"
    )


def parse_time(text: str) -> datetime:
    """The inverse of ``format_time``; also reads the unpadded years (``1-01-01T...Z``) that
    stores written before years were padded may hold. ValueError for anything else."""
    value = datetime.fromisoformat(_UNPADDED_YEAR.sub(lambda m: f"{m[1]:0>4}-", text, count=1))
    if value.tzinfo is None:
        raise ValueError(f"not a UTC time: {text!r}")
    return value


def read_stored_time(text: str | None, what: str) -> datetime | None:
    """A stored optional time (``measured_at``) as a datetime; None, logged, if it is none or
    cannot be read, so that one malformed value never breaks a page or a query."""
    if text is None:
        return None
    try:
        return parse_time(text)
    except (ValueError, TypeError):
        log.warning("unreadable stored time %r of %s: read as none", text, what)
        return None
