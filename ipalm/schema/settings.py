"""Service settings, from the command line or the environment."""

from __future__ import annotations

import os
from dataclasses import dataclass, field


def _int_env(name: str, default: int) -> int:
    value = os.environ.get(name)
    return int(value) if value else default


def _list_env(name: str) -> tuple[str, ...]:
    """A comma-separated environment variable as a tuple of its non-empty items."""
    return tuple(v.strip() for v in os.environ.get(name, "").split(",") if v.strip())


@dataclass(frozen=True)
class Settings:
    """How the service runs: store, limits and CORS."""

    store_url: str | None = None
    files_dir: str | None = None
    max_body_bytes: int = field(
        default_factory=lambda: _int_env("IPALM_MAX_BODY_BYTES", 512 * 1024 * 1024)
    )
    max_file_bytes: int = field(
        default_factory=lambda: _int_env("IPALM_MAX_FILE_BYTES", 256 * 1024 * 1024)
    )
    max_query_depth: int = 15
    max_aliases: int = 30
    max_tokens: int = 5000
    cors_origins: tuple[str, ...] = field(
        default_factory=lambda: tuple(
            o for o in os.environ.get("IPALM_CORS_ORIGINS", "").split(",") if o
        )
    )
    #: A request running longer is stopped with QUERY_TIMEOUT (queries whose estimate is over
    #: ``cost.INLINE_MAX``; cheaper ones finish in milliseconds).
    max_query_seconds: float = 10.0
    #: A response body larger than this is replaced by a RESPONSE_TOO_LARGE error.
    max_response_bytes: int = field(
        default_factory=lambda: _int_env("IPALM_MAX_RESPONSE_BYTES", 64 * 1024 * 1024)
    )
    #: Bytes of encoded answers the GraphQL response cache of each server process holds
    #: (``ipalm.server.response_cache``); 0 turns it off.
    response_cache_bytes: int = field(
        default_factory=lambda: _int_env("IPALM_RESPONSE_CACHE_BYTES", 64 * 1024 * 1024)
    )
    #: Whether answers that read a viewer-dependent field are cached too (per user, never
    #: shared); off by default.
    response_cache_private: bool = field(
        default_factory=lambda: (
            os.environ.get("IPALM_RESPONSE_CACHE_PRIVATE", "").lower() in ("1", "true", "yes", "on")
        )
    )
    login_max_failures: int = 5
    login_window_seconds: float = 900.0
    seed_on_empty: bool = True
    # -- the HTTP layer's trust: public URL, hosts, proxies ----------------------------------
    #: The service's public base URL (``https://ipalm.example.org``): absolute URLs are built
    #: from it. Unset: from the address of the socket a request came in on.
    public_url: str | None = field(
        default_factory=lambda: os.environ.get("IPALM_PUBLIC_URL") or None
    )
    #: Host names (besides the public URL's, the loopback names and the socket's address) that
    #: requests may name in ``Host``; ``*`` allows any.
    allowed_hosts: tuple[str, ...] = field(default_factory=lambda: _list_env("IPALM_ALLOWED_HOSTS"))
    #: Addresses of reverse proxies whose ``X-Forwarded-For``/``-Proto`` are believed (none by
    #: default; ``*`` any).
    trusted_proxies: tuple[str, ...] = field(
        default_factory=lambda: _list_env("IPALM_TRUSTED_PROXIES")
    )
