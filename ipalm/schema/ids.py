"""Relay global IDs: ``base64("<Type>:<store id>")``, opaque to clients."""

from __future__ import annotations

import base64
import binascii

from ipalm.graph.errors import DocumentError, FieldError

NODE_TYPES = frozenset({"ObjectInstance", "Measurement", "Setup", "User", "GraspProposal"})
#: Every type a global ID may name: the nodes and the leaderboards' submissions.
ID_TYPES = NODE_TYPES | {"Submission"}


def to_global_id(type_name: str, raw_id: str) -> str:
    """The global ID of the ``type_name`` node whose store id is ``raw_id``."""
    return base64.urlsafe_b64encode(f"{type_name}:{raw_id}".encode()).decode()


def parse_global_id(global_id: str, path: str = "id") -> tuple[str, str]:
    """(type name, store id) of a global ID; BAD_USER_INPUT if it is not one of ours."""
    try:
        text = base64.urlsafe_b64decode(global_id.encode("ascii")).decode("utf-8")
        type_name, raw_id = text.split(":", 1)
    except (ValueError, UnicodeError, binascii.Error):
        raise DocumentError([FieldError(path, "not a valid ID")]) from None
    if type_name not in ID_TYPES or not raw_id:
        raise DocumentError([FieldError(path, "not a valid ID")])
    return type_name, raw_id


def expect_global_id(global_id: str, type_name: str, path: str = "id") -> str:
    """The store id of a global ID that must name a ``type_name``; BAD_USER_INPUT otherwise."""
    found, raw_id = parse_global_id(global_id, path)
    if found != type_name:
        raise DocumentError([FieldError(path, f"names a {found}, not a {type_name}")])
    return raw_id
