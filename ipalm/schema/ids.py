"""Relay global IDs: ``base64("<Type>:<store id>")`` (made in ``ipalm.graph.globalids``)."""

from __future__ import annotations

from ipalm.graph.globalids import (
    ID_TYPES,
    NODE_TYPES,
    any_id,
    decode_global_id,
    expect_global_id,
    given_id,
    parse_global_id,
    store_id,
    to_global_id,
)

__all__ = [
    "ID_TYPES",
    "NODE_TYPES",
    "any_id",
    "decode_global_id",
    "expect_global_id",
    "given_id",
    "parse_global_id",
    "store_id",
    "to_global_id",
]
