"""The GraphQL multipart request spec's ``map``: each file put at its paths in ``operations``.

Every path must lead, through objects and lists that exist, to a place that holds ``null``
(the placeholder the spec asks for) or, in an object, is absent; anything else is a
``JSONBodyError`` (400 BAD_REQUEST) naming the ``map`` entry and what is wrong with it.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from typing import Any

from ipalm.server.jsonbody import JSONBodyError


def _bad(where: str, message: str) -> JSONBodyError:
    return JSONBodyError("BAD_REQUEST", f"multipart map {where}: {message}")


def _step(
    node: Any, key: str, where: str, walked: str, last: bool = False
) -> tuple[Any, str | int]:
    """The container ``node`` and the key ``key`` names in it (an index for a list)."""
    if isinstance(node, list):
        if not key.isdigit() or len(key) > 9:
            raise _bad(where, f"{walked!r} is a list: {key!r} is not an index")
        index = int(key)
        if index >= len(node):
            raise _bad(where, f"{walked!r} has {len(node)} items: index {index} is missing")
        return node, index
    if isinstance(node, dict):
        if key not in node and not last:
            raise _bad(where, f"the key {key!r} is missing from {walked!r}")
        return node, key
    kind = "null" if node is None else type(node).__name__
    raise _bad(where, f"{walked!r} is {kind}, not an object or a list")


def place_files(operations: Any, files_map: Any, files: Mapping[str, Any]) -> Any:
    """A copy of ``operations`` with every file of ``files`` at the paths ``files_map`` gives."""
    if not isinstance(files_map, dict):
        raise JSONBodyError("BAD_REQUEST", "the multipart map must be a JSON object")
    # Copied along the paths only: the containers a file is put into, and those above them
    # (a deep copy of a document's long series cost more than the rest of the upload's
    # parsing); ``operations`` itself is left as it was.
    placed = copy.copy(operations)
    owned = {id(placed)}
    for part, paths in files_map.items():
        if part not in files:
            raise JSONBodyError("BAD_REQUEST", f"multipart map: the file part {part!r} is missing")
        if not isinstance(paths, list) or not all(isinstance(p, str) for p in paths):
            raise _bad(repr(part), "must be a list of paths (strings)")
        for i, path in enumerate(paths):
            where = f"{part!r}[{i}] ({path!r})"
            keys = path.split(".")
            node: Any = placed
            walked = "(operations)"
            for key in keys[:-1]:
                container, k = _step(node, key, where, walked)
                node = container[k]
                if isinstance(node, dict | list) and id(node) not in owned:
                    node = container[k] = copy.copy(node)
                    owned.add(id(node))
                walked = key if walked == "(operations)" else f"{walked}.{key}"
            container, k = _step(node, keys[-1], where, walked, last=True)
            current = container.get(k) if isinstance(container, dict) else container[k]
            if current is not None:
                raise _bad(where, "the place of a file must hold null")
            container[k] = files[part]
    return placed
