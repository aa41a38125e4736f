"""``Upload`` arguments: a file part of a multipart request, never a value written in the query.

strawberry's ``Upload`` scalar takes whatever a query or its JSON variables give it; a string or
an object there is the client's mistake, reported as BAD_USER_INPUT at its field path.
"""

from __future__ import annotations

from typing import Any

from starlette.datastructures import UploadFile

from ipalm.graph.errors import DocumentError, FieldError


def expect_upload(value: Any, path: str) -> UploadFile:
    """``value`` if it is an uploaded file, else DocumentError naming ``path``."""
    if isinstance(value, UploadFile):
        return value
    kind = "null" if value is None else type(value).__name__
    raise DocumentError(
        [
            FieldError(
                path,
                f"must be a file sent as a part of a multipart request (its map names this"
                f" place), not a {kind} value",
            )
        ]
    )
