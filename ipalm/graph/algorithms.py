"""How ipalm names its own algorithms: a package URL, never an invented web address.

An estimate's or a benchmark entry's algorithm is a URL of its code. ipalm's own code (the
simulated lab's actions, the benchmark's baseline, the grasp scorers) is named by the package
URL of the installed release and the file, ``pkg:pypi/ipalm@0.1.0#ipalm/sim/actions.py``: it
is true wherever ipalm is installed, whereas a repository URL would name a project host that
the operator may not have. Stores written before this hold
``https://github.com/ipalm/ipalm/...`` addresses of a repository that does not exist;
``canonical_algorithm`` reads them as the package URL they meant.
"""

from __future__ import annotations

import re
from importlib import metadata

#: The package URL scheme's prefix of ipalm's own algorithms.
OWN_PREFIX = "pkg:pypi/ipalm"

#: The invented repository addresses older releases wrote for their own algorithms.
_INVENTED = re.compile(
    r"https?://github\.com/ipalm/ipalm/(?:tree|blob)/(?P<ref>[^/#?]+)/(?P<path>[^#?]*)"
    r"(?:#(?P<fragment>.*))?"
)


def ipalm_version() -> str:
    """The installed ipalm's version ("0" in a source checkout without an install)."""
    try:
        return metadata.version("ipalm")
    except metadata.PackageNotFoundError:  # pragma: no cover - a checkout without install
        return "0"


def own_algorithm(path: str, version: str | None = None) -> str:
    """The package URL of ipalm's code at ``path`` (``ipalm/sim/actions.py``), at
    ``version`` (default: the installed one)."""
    return f"{OWN_PREFIX}@{version or ipalm_version()}#{path}"


def is_own_algorithm(value: str) -> bool:
    """Whether ``value`` names ipalm's own code by its package URL."""
    return value == OWN_PREFIX or value.startswith((OWN_PREFIX + "@", OWN_PREFIX + "#"))


def canonical_algorithm(value: str) -> str:
    """``value``, or the package URL an invented ``github.com/ipalm/ipalm`` address of an
    older release meant (its tag's version; a branch, which names no release, none)."""
    match = _INVENTED.fullmatch(value.strip())
    if match is None:
        return value
    ref, path = match["ref"], match["path"].rstrip("/")
    if match["fragment"]:
        path = f"{path}/{match['fragment']}"
    version = ref[1:] if re.fullmatch(r"v\d[\w.+-]*", ref) else None
    return f"{OWN_PREFIX}@{version}#{path}" if version else f"{OWN_PREFIX}#{path}"


#: A well-formed package URL of ipalm's own code: ``pkg:pypi/ipalm[@version]#path``.
_OWN_FORM = re.compile(r"pkg:pypi/ipalm(?:@[0-9A-Za-z.+!_-]+)?#[0-9A-Za-z_./-]+")


def is_own_form(value: str) -> bool:
    """Whether ``value`` is a well-formed package URL of ipalm's own code."""
    return _OWN_FORM.fullmatch(value) is not None


def own_path(value: str) -> str | None:
    """The file ``value`` (or the invented address it replaces) names in ipalm's own code, or
    None for anyone else's algorithm."""
    canonical = canonical_algorithm(value)
    if not is_own_algorithm(canonical):
        return None
    return canonical.partition("#")[2] or None


def is_invented(value: str) -> bool:
    """Whether ``value`` is one of the invented ``github.com/ipalm/ipalm`` addresses."""
    return canonical_algorithm(value) != value
