"""Names users give (objects, categories, materials, labels, setup elements, units, files,
usernames): in Unicode NFC, without control or invisible characters.

A name is shown on pages and compared as text: ``m\\u200bug`` would be a second category that
looks like ``mug``, and a NUL or an ESC would reach a page or a terminal as it is. Such names
are refused, never silently cleaned; NFC makes the two Unicode spellings of ``café`` one name.
"""

from __future__ import annotations

import re
import unicodedata

from ipalm.graph.errors import DocumentError, FieldError

USERNAME_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.\-]{1,39}$")
"""A username: 2-40 ASCII letters, digits, '.', '_' or '-', starting with a letter or digit."""

USERNAME_RULE = "2-40 letters, digits, '.', '_' or '-', starting with a letter or digit"

#: General categories refused anywhere in a name: controls (NUL, ESC, newline, tab, DEL, C1),
#: format characters (zero-width space and joiners, BOM, soft hyphen, bidi controls),
#: surrogates, private use, unassigned code points, line and paragraph separators.
REFUSED_CATEGORIES = frozenset({"Cc", "Cf", "Cs", "Co", "Cn", "Zl", "Zp"})

#: Characters of other categories that render as nothing (fillers, the grapheme joiner).
INVISIBLE = frozenset("\u034f\u115f\u1160\u17b4\u17b5\u2800\u3164\uffa0")


def refused_characters(text: str) -> list[str]:
    """The distinct characters of ``text`` a name may not hold, as ``U+XXXX`` codes, in order."""
    if text.isascii() and text.isprintable():
        return []  # printable ASCII holds no refused character (the ASCII ones are Cc)
    found = dict.fromkeys(
        c for c in text if c in INVISIBLE or unicodedata.category(c) in REFUSED_CATEGORIES
    )
    return [f"U+{ord(c):04X}" for c in found]


def name_problem(text: str) -> str | None:
    """Why ``text`` (already NFC) is not an acceptable name, or None."""
    refused = refused_characters(text)
    if refused:
        return "must not contain control or invisible characters, found " + ", ".join(refused)
    return None


def check_name(text: str) -> str:
    """``text`` as it is; ValueError (with the reason) if it holds a refused character.

    For names that must match other names byte for byte (a document's file keys and the names
    of the files sent with it), which NFC could change.
    """
    problem = name_problem(text)
    if problem is not None:
        raise ValueError(problem)
    return text


def normalize_name(text: str) -> str:
    """``text`` in NFC; ValueError (with the reason) if it holds a refused character."""
    normal = unicodedata.normalize("NFC", text)
    problem = name_problem(normal)
    if problem is not None:
        raise ValueError(problem)
    return normal


def checked_account(username: str, organization: str) -> str:
    """The organization of a new account in NFC; DocumentError naming ``username`` or
    ``organization`` when either is not acceptable."""
    errors: list[FieldError] = []
    if not USERNAME_PATTERN.match(username):
        errors.append(FieldError("username", USERNAME_RULE))
    try:
        organization = normalize_name(organization)
    except ValueError as exc:
        errors.append(FieldError("organization", str(exc)))
    if errors:
        raise DocumentError(errors)
    return organization
