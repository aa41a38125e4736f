"""``GET /files/{sha256}``: a stored file, inline only when it is of a passive type.

The media type stored with a file is what its uploader claimed (from a name such as
``x.html`` or ``k.png;.html``), so it is not trusted: a file is served inline only when its
type is on :data:`INLINE` and its first bytes confirm that type. Every other file is served as
``application/octet-stream`` with ``Content-Disposition: attachment``. Every file carries
``Content-Security-Policy: sandbox`` and ``X-Content-Type-Options: nosniff``, so that even a
file a browser renders cannot run a script on the service's origin.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from starlette.requests import Request
from starlette.responses import FileResponse, Response

from ipalm.graph.files import is_sha256
from ipalm.graph.store import GraphStore
from ipalm.graph.storecalls import store_call
from ipalm.server.responses import error_response

#: The Content-Security-Policy of every served file: no script, no plugin, no framing.
FILE_CSP = (
    "sandbox; default-src 'none'; img-src 'self' data:; media-src 'self'; style-src 'unsafe-inline'"
)

#: How many leading bytes are read to confirm a file's type.
SNIFF_BYTES = 4096


def _is_png(head: bytes) -> bool:
    return head.startswith(b"\x89PNG\r\n\x1a\n")


def _is_jpeg(head: bytes) -> bool:
    return head.startswith(b"\xff\xd8\xff")


def _is_gif(head: bytes) -> bool:
    return head.startswith((b"GIF87a", b"GIF89a"))


def _is_webp(head: bytes) -> bool:
    return head[:4] == b"RIFF" and head[8:12] == b"WEBP"


def _is_wav(head: bytes) -> bool:
    return head[:4] == b"RIFF" and head[8:12] == b"WAVE"


def _is_text(head: bytes) -> bool:
    """UTF-8 text without NUL bytes or a leading ``<`` (which a browser might take for markup)."""
    if b"\x00" in head:
        return False
    try:
        text = head.decode("utf-8")
    except UnicodeDecodeError as exc:
        # A multi-byte character cut at the end of the sniffed bytes is still text.
        if exc.start < len(head) - 3:
            return False
        text = head[: exc.start].decode("utf-8")
    return not text.lstrip().startswith("<")


def _is_json(head: bytes) -> bool:
    return _is_text(head) and head.lstrip()[:1] in (b"{", b"[")


#: The passive types served inline, each with the check its content must pass.
INLINE: dict[str, Callable[[bytes], bool]] = {
    "image/png": _is_png,
    "image/jpeg": _is_jpeg,
    "image/gif": _is_gif,
    "image/webp": _is_webp,
    "audio/wav": _is_wav,
    "audio/x-wav": _is_wav,
    "audio/wave": _is_wav,
    "text/plain": _is_text,
    "text/csv": _is_text,
    "application/json": _is_json,
}


def inline_type(claimed: str | None, head: bytes) -> str | None:
    """The media type to serve a file inline as, or None to serve it as an attachment.

    ``claimed`` is the stored media type (parameters ignored, case-insensitive), ``head`` the
    file's first bytes.
    """
    if not claimed:
        return None
    base = claimed.split(";", 1)[0].strip().lower()
    check = INLINE.get(base)
    if check is None or not check(head):
        return None
    return f"{base}; charset=utf-8" if base.startswith("text/") else base


def _head(path: Path) -> bytes:
    with path.open("rb") as f:
        return f.read(SNIFF_BYTES)


async def serve_file(request: Request) -> Response:
    """A stored file by its SHA-256 (only files the graph refers to)."""
    store: GraphStore = request.app.state.store
    sha = request.path_params["sha256"]
    if not is_sha256(sha):
        return error_response(404, "NOT_FOUND", "not a SHA-256 digest")
    record = await store_call(store, store.get_file, sha)
    path = store.files.path_for(sha)
    if record is None or not path.is_file():
        return error_response(404, "NOT_FOUND", "no such file")
    headers = {
        "Cache-Control": "public, max-age=31536000, immutable",
        "X-Content-Type-Options": "nosniff",
        "Content-Security-Policy": FILE_CSP,
    }
    media_type = inline_type(record.media_type, _head(path))
    if media_type is None:
        media_type = "application/octet-stream"
        headers["Content-Disposition"] = f'attachment; filename="{sha}"'
    return FileResponse(path, media_type=media_type, headers=headers)
