"""Relay global IDs: ``base64("<Type>:<store id>")``, as the API hands them out.

They live in the ground layer because documents name objects by id too, and a client may
give either the store id or the global ID it was handed (``store_id``).
"""

from __future__ import annotations

import base64
import binascii
import re

from ipalm.graph.errors import DocumentError, FieldError

NODE_TYPES = frozenset({"ObjectInstance", "Measurement", "Setup", "User", "GraspProposal"})
#: Every type a global ID may name: the nodes and the leaderboards' submissions.
ID_TYPES = NODE_TYPES | {"Submission"}
#: The form of a store id (``timestamps.new_id``: hex time, counter, random).
STORE_ID = re.compile(r"[0-9a-f]{28}")


def to_global_id(type_name: str, raw_id: str) -> str:
    """The global ID of the ``type_name`` node whose store id is ``raw_id``."""
    return base64.urlsafe_b64encode(f"{type_name}:{raw_id}".encode()).decode()


def decode_global_id(value: str) -> tuple[str, str] | None:
    """(type name, store id) if ``value`` is the global ID of one of our node types, else None."""
    try:
        text = base64.urlsafe_b64decode(value.encode("ascii")).decode("utf-8")
        type_name, raw_id = text.split(":", 1)
    except (ValueError, UnicodeError, binascii.Error):
        return None
    if type_name not in ID_TYPES or not raw_id:
        return None
    return type_name, raw_id


def parse_global_id(global_id: str, path: str = "id") -> tuple[str, str]:
    """(type name, store id) of a global ID; BAD_USER_INPUT if it is not one of ours."""
    decoded = decode_global_id(global_id)
    if decoded is None:
        raise DocumentError([FieldError(path, "not a valid ID")])
    return decoded


def expect_global_id(global_id: str, type_name: str, path: str = "id") -> str:
    """The store id of a global ID that must name a ``type_name``; BAD_USER_INPUT otherwise."""
    found, raw_id = parse_global_id(global_id, path)
    if found != type_name:
        raise DocumentError([FieldError(path, f"names a {found}, not a {type_name}")])
    return raw_id


def store_id(value: str, type_name: str, path: str = "id") -> str:
    """The store id ``value`` stands for: the store id itself, or the global ID of a
    ``type_name``; BAD_USER_INPUT for the global ID of another type."""
    decoded = decode_global_id(value)
    if decoded is None:
        return value
    found, raw_id = decoded
    if found != type_name:
        raise DocumentError([FieldError(path, f"names a {found}, not a {type_name}")])
    return raw_id


def any_id(value: str, path: str = "id") -> tuple[str | None, str]:
    """(type name, store id) of a global ID, or (None, value) for a store id of a type not
    known yet; BAD_USER_INPUT for a value that is neither."""
    decoded = decode_global_id(value)
    if decoded is not None:
        return decoded
    if STORE_ID.fullmatch(value) is None:
        raise DocumentError([FieldError(path, "not a valid ID: give a global ID or a store id")])
    return None, value


def given_id(value: str, type_name: str, path: str = "id") -> str:
    """The store id of a ``type_name`` given as its global ID or as its store id (what the
    pages show); BAD_USER_INPUT for the global ID of another type or a value that is neither."""
    found, raw_id = any_id(value, path)
    if found is not None and found != type_name:
        raise DocumentError([FieldError(path, f"names a {found}, not a {type_name}")])
    return raw_id
