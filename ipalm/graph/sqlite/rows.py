"""Converting between SQLite rows and records: JSON and sample blobs, files, parameter lists."""

from __future__ import annotations

import sys
from array import array
from collections.abc import Iterator, Sequence
from typing import Any

from ipalm.graph.model import (
    FileRecord,
    ObjectInstanceRecord,
)
from ipalm.graph.normalize import loads_or_none
from ipalm.graph.timestamps import parse_time

MAX_VARIABLES = 900


IN_CATEGORY_OR_BELOW = (
    "o.category IN (WITH RECURSIVE sub(n) AS (SELECT ? UNION SELECT child FROM"
    " category_is_a JOIN sub ON parent = sub.n) SELECT n FROM sub)"
)


def samples_to_blob(values: Sequence[float]) -> bytes:
    """A series of samples as little-endian float64 bytes (how SQLite stores them)."""
    data = array("d", values)
    if sys.byteorder != "little":
        data.byteswap()
    return data.tobytes()


#: Samples converted per step when reading a series: each step holds the GIL a few
#: milliseconds, so a long series read in a worker thread never stalls the event loop.
SAMPLES_PER_STEP = 100_000


def blob_to_samples(blob: bytes) -> tuple[float, ...]:
    """The inverse of :func:`samples_to_blob`."""
    data = array("d")
    data.frombytes(blob)
    if sys.byteorder != "little":
        data.byteswap()
    if len(data) <= SAMPLES_PER_STEP:
        return tuple(data)
    samples: list[float] = []
    for start in range(0, len(data), SAMPLES_PER_STEP):
        samples.extend(data[start : start + SAMPLES_PER_STEP])
    return tuple(samples)


def bool_or_none(value: int | None) -> bool | None:
    """A stored 0/1 as a bool, None for NULL."""
    return None if value is None else bool(value)


def file_record(
    sha: str | None, size: int | None, media: str | None, name: str | None
) -> FileRecord | None:
    """The file of a row's (sha256, size, media type, name) columns, None without a sha256."""
    return None if sha is None else FileRecord(sha, int(size or 0), media, name)


def chunks(items: Sequence[str]) -> Iterator[Sequence[str]]:
    """``items`` in slices small enough for one statement's variables (``MAX_VARIABLES``)."""
    for start in range(0, len(items), MAX_VARIABLES):
        yield items[start : start + MAX_VARIABLES]


def placeholders(n: int) -> str:
    """``?,?,...``: ``n`` parameter marks for an ``IN (...)`` list."""
    return ",".join("?" * n)


#: The columns of an object instance row, with its file and owner.
OBJECT_COLUMNS = (
    " o.id, o.dataset, o.dataset_id, o.maker, o.common_name, o.category, o.other,"
    " o.file_sha, f.size, f.media_type, o.file_name, o.created, ou.username"
    " FROM object_instances o LEFT JOIN files f ON f.sha256 = o.file_sha"
    " LEFT JOIN users ou ON ou.id = o.owner_id"
)

OBJECT_SELECT_KEYED = "SELECT o.identity_key," + OBJECT_COLUMNS

OBJECT_SELECT = "SELECT" + OBJECT_COLUMNS


def object_record(r: Sequence[Any]) -> ObjectInstanceRecord:
    """The object instance of a row of ``OBJECT_SELECT``."""
    return ObjectInstanceRecord(
        r[0],
        r[1],
        r[2],
        r[3],
        r[4],
        r[5],
        loads_or_none(r[6]),
        file_record(r[7], r[8], r[9], r[10]),
        parse_time(r[11]),
        r[12],
    )
