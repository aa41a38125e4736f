"""Strict JSON for request bodies: UTF-8 only, no duplicate keys, bounded nesting.

Python's ``json.loads`` keeps the last of duplicate keys (so ``{"mean": 1, "mean": "x"}``
silently becomes ``{"mean": "x"}``), raises ``UnicodeDecodeError`` on bytes that are not UTF-8
and ``RecursionError`` on deep nesting. Each of those is a client's mistake; here each becomes
a :class:`JSONBodyError` that the app answers with HTTP 400 and a message naming the place.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

MAX_DEPTH = 64
"""Deepest nesting of arrays and objects a request body may have."""


@dataclass(frozen=True)
class JSONBodyError(Exception):
    """A request body that is not acceptable JSON.

    ``code`` is ``BAD_REQUEST`` for a body that cannot be read at all and ``BAD_USER_INPUT``
    for a problem at a place (``path``, such as ``variables.document.upload_id``).
    """

    code: str
    message: str
    path: str | None = None

    def __str__(self) -> str:
        return f"{self.path}: {self.message}" if self.path else self.message


class _Object(dict[str, Any]):
    """A decoded JSON object that remembers the keys it was given twice."""

    duplicates: tuple[str, ...] = ()


def _pairs(pairs: list[tuple[str, Any]]) -> _Object:
    obj = _Object(pairs)
    if len(obj) != len(pairs):
        seen: set[str] = set()
        obj.duplicates = tuple(k for k, _ in pairs if k in seen or seen.add(k))  # type: ignore[func-returns-value]
    return obj


def _child(path: str, key: str | int) -> str:
    if isinstance(key, int):
        return f"{path}[{key}]"
    return f"{path}.{key}" if path else key


def _check(value: Any) -> None:
    """Raise JSONBodyError for the first duplicate key or over-deep nesting (iteratively)."""
    stack: list[tuple[Any, str, int]] = [(value, "", 0)]
    while stack:
        node, path, depth = stack.pop()
        if not isinstance(node, dict | list):
            continue
        if depth >= MAX_DEPTH:
            raise JSONBodyError(
                "BAD_USER_INPUT", f"nested deeper than {MAX_DEPTH} levels", path or "(body)"
            )
        if isinstance(node, _Object) and node.duplicates:
            key = node.duplicates[0]
            raise JSONBodyError(
                "BAD_USER_INPUT",
                f"the key {key!r} appears more than once in one object",
                _child(path, key),
            )
        if isinstance(node, dict):
            stack += [(child, _child(path, k), depth + 1) for k, child in node.items()]
        else:
            stack += [(child, _child(path, i), depth + 1) for i, child in enumerate(node)]


def loads(data: str | bytes) -> Any:
    """Decode a JSON request body strictly (see the module docstring)."""
    if isinstance(data, bytes | bytearray):
        try:
            data = bytes(data).decode("utf-8")
        except UnicodeDecodeError as exc:
            raise JSONBodyError(
                "BAD_REQUEST", f"the request body is not valid UTF-8 (at byte {exc.start})"
            ) from None
    try:
        value = json.loads(data, object_pairs_hook=_pairs)
    except RecursionError:
        raise JSONBodyError(
            "BAD_USER_INPUT", f"nested deeper than {MAX_DEPTH} levels", "(body)"
        ) from None
    except json.JSONDecodeError as exc:
        raise JSONBodyError(
            "BAD_REQUEST",
            f"the request body is not JSON: {exc.msg} (line {exc.lineno}, column {exc.colno})",
        ) from None
    except ValueError as exc:  # an integer over Python's limit of digits (sys.int_info)
        raise JSONBodyError(
            "BAD_REQUEST", f"the request body has a number that cannot be read: {exc}"
        ) from None
    _check(value)
    return value


def expect_object(value: Any, what: str) -> dict[str, Any]:
    """``value`` if it is a JSON object, else JSONBodyError (BAD_REQUEST) naming ``what``."""
    if not isinstance(value, dict):
        raise JSONBodyError("BAD_REQUEST", f"{what} must be a JSON object")
    return value
