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


#: A container met while checking: (node, depth, the entry of its parent, its key there).
_Entry = tuple[Any, int, "_Entry | None", "str | int | None"]


def _path(entry: _Entry) -> str:
    """The path of a checked container, as ``variables.document.estimates[0]``."""
    keys: list[str | int] = []
    current: _Entry | None = entry
    while current is not None and current[2] is not None:
        keys.append(current[3])  # type: ignore[arg-type]
        current = current[2]
    path = ""
    for key in reversed(keys):
        path = _child(path, key)
    return path


def _check(value: Any) -> None:
    """Raise JSONBodyError for the first duplicate key or over-deep nesting (iteratively).

    Only containers are visited (a series of 100,000 numbers costs one pass over the list),
    and a path is only spelt out for the error that names it."""
    stack: list[_Entry] = [(value, 0, None, None)]
    while stack:
        entry = stack.pop()
        node, depth = entry[0], entry[1]
        if not isinstance(node, dict | list):
            continue
        if depth >= MAX_DEPTH:
            raise JSONBodyError(
                "BAD_USER_INPUT", f"nested deeper than {MAX_DEPTH} levels", _path(entry) or "(body)"
            )
        if isinstance(node, _Object) and node.duplicates:
            key = node.duplicates[0]
            raise JSONBodyError(
                "BAD_USER_INPUT",
                f"the key {key!r} appears more than once in one object",
                _child(_path(entry), key),
            )
        children = node.items() if isinstance(node, dict) else enumerate(node)
        stack += [
            (child, depth + 1, entry, k) for k, child in children if isinstance(child, dict | list)
        ]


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
