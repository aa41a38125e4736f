"""Which stored files ``/files/{sha256}`` serves inline: a passive type its content confirms."""

from __future__ import annotations

import pytest

from ipalm.server.files_route import inline_type

PNG = b"\x89PNG\r\n\x1a\n" + b"\x00" * 32


@pytest.mark.parametrize(
    ("claimed", "head", "served"),
    [
        ("image/png", PNG, "image/png"),
        ("IMAGE/PNG; x=1", PNG, "image/png"),
        ("image/jpeg", b"\xff\xd8\xff\xe0\x00\x10JFIF", "image/jpeg"),
        ("audio/x-wav", b"RIFF\x24\x00\x00\x00WAVEfmt ", "audio/x-wav"),
        ("text/plain", "mass 0.3 kg, µ".encode(), "text/plain; charset=utf-8"),
        ("application/json", b' {"a": 1}', "application/json"),
        ("text/plain", b"  <script>alert(1)</script>", None),
        ("text/plain", b"\x00\x01binary", None),
        ("application/json", b"<svg/onload=alert(1)>", None),
        ("image/jpeg", PNG, None),
        ("audio/wav", b"RIFF\x24\x00\x00\x00WEBPVP8 ", None),
        ("text/html", b"hello", None),
        ("image/svg+xml", b"<svg/>", None),
        (None, PNG, None),
    ],
)
def test_inline_type(claimed: str | None, head: bytes, served: str | None) -> None:
    assert inline_type(claimed, head) == served
