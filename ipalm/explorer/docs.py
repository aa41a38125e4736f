"""The documentation pages: the repository's ``docs/*.md`` rendered with markdown-it-py.

The markdown files ship inside the package (``ipalm/explorer/docs`` is a link to the
repository's ``docs/`` folder, and setuptools copies the files it points to into a wheel), so
an installed ipalm serves the same pages as a checkout.
"""

from __future__ import annotations

import functools
import re
from dataclasses import dataclass
from importlib import resources
from importlib.resources.abc import Traversable

from markdown_it import MarkdownIt

#: A page name: what ``/docs/{name}`` accepts (no dots or slashes, so no path tricks).
NAME = re.compile(r"^[a-z0-9][a-z0-9_-]{0,63}$")
_LINK = re.compile(r'href="(?:\./|docs/)?([a-z0-9][a-z0-9_-]*)\.md(#[^"]*)?"')
_CODE_LINK = re.compile(r"<code>docs/([a-z0-9][a-z0-9_-]*)\.md</code>")


@dataclass(frozen=True)
class DocPage:
    """A rendered page: its name, title (its first heading) and HTML."""

    name: str
    title: str
    html: str


def _folder() -> Traversable:
    return resources.files("ipalm.explorer").joinpath("docs")


def _markdown() -> MarkdownIt:
    # html=False: raw HTML in the markdown is shown as text, never passed through.
    return MarkdownIt("commonmark", {"html": False, "linkify": False}).enable("table")


def _title(text: str, name: str) -> str:
    for line in text.splitlines():
        if line.startswith("# "):
            return line[2:].strip()
    return name


@functools.cache
def doc_pages() -> dict[str, DocPage]:
    """Every page, by name, rendered once per process."""
    md = _markdown()
    pages: dict[str, DocPage] = {}
    folder = _folder()
    if not folder.is_dir():
        return pages
    for entry in sorted(folder.iterdir(), key=lambda e: e.name):
        if not entry.name.endswith(".md"):
            continue
        name = entry.name[:-3]
        if not NAME.match(name):
            continue
        text = entry.read_text("utf-8")
        html = md.render(text)
        html = _LINK.sub(lambda m: f'href="/docs/{m.group(1)}{m.group(2) or ""}"', html)
        html = _CODE_LINK.sub(
            lambda m: f'<a href="/docs/{m.group(1)}"><code>docs/{m.group(1)}.md</code></a>', html
        )
        pages[name] = DocPage(name, _title(text, name), html)
    return pages
