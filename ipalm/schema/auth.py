"""Accounts: password hashing (argon2), API tokens (random, stored as SHA-256) and login limits."""

from __future__ import annotations

import hashlib
import secrets
import threading
import time
from collections import defaultdict, deque

from argon2 import PasswordHasher
from argon2.exceptions import InvalidHashError, VerificationError, VerifyMismatchError

from ipalm.graph.errors import FieldError

TOKEN_PREFIX = "ipalm_"
MIN_PASSWORD_LENGTH = 10
MAX_PASSWORD_LENGTH = 1024

_hasher = PasswordHasher()
# A hash to verify against when the user does not exist, so that both cases take as long.
_DUMMY_HASH = _hasher.hash("not a password of anyone")


def hash_password(password: str) -> str:
    """An argon2id hash of ``password``."""
    return _hasher.hash(password)


def verify_password(password_hash: str | None, password: str) -> bool:
    """Whether ``password`` matches the hash (always False, but as slow, without a hash)."""
    try:
        return _hasher.verify(password_hash or _DUMMY_HASH, password) and bool(password_hash)
    except (VerifyMismatchError, VerificationError, InvalidHashError):
        return False


def password_problems(
    password: str, username: str, email: str, path: str = "password"
) -> list[FieldError]:
    """Why a password is refused (empty if it is acceptable)."""
    problems: list[FieldError] = []
    if len(password) < MIN_PASSWORD_LENGTH:
        problems.append(FieldError(path, f"must have at least {MIN_PASSWORD_LENGTH} characters"))
    if len(password) > MAX_PASSWORD_LENGTH:
        problems.append(FieldError(path, f"must have at most {MAX_PASSWORD_LENGTH} characters"))
    lowered = password.lower()
    if lowered in (username.lower(), email.lower()) or lowered == email.split("@")[0].lower():
        problems.append(FieldError(path, "must not be the username or the email"))
    if password and len(set(password)) < 4:
        problems.append(FieldError(path, "must use at least 4 different characters"))
    return problems


def new_token() -> str:
    """A new random API token (shown once; only its hash is stored)."""
    return TOKEN_PREFIX + secrets.token_urlsafe(32)


def token_hash(token: str) -> str:
    """The SHA-256 hex digest a token is stored and looked up by."""
    return hashlib.sha256(token.encode("utf-8")).hexdigest()


class LoginLimiter:
    """Failed logins per username and per client address in a sliding window.

    After ``max_failures`` failures within ``window`` seconds, further attempts for that
    username or from that address are refused until the oldest failure leaves the window.
    """

    def __init__(self, max_failures: int = 5, window: float = 900.0) -> None:
        self.max_failures = max_failures
        self.window = window
        self._failures: dict[str, deque[float]] = defaultdict(deque)
        self._lock = threading.Lock()

    def _recent(self, key: str, now: float) -> deque[float]:
        times = self._failures[key]
        while times and times[0] <= now - self.window:
            times.popleft()
        return times

    def retry_after(self, username: str, address: str) -> float:
        """Seconds until a login may be tried again (0 when it may be tried now)."""
        now = time.monotonic()
        with self._lock:
            waits = [
                times[0] + self.window - now
                for key in (f"user:{username.lower()}", f"addr:{address}")
                if len(times := self._recent(key, now)) >= self.max_failures
            ]
        return max(waits, default=0.0)

    def failed(self, username: str, address: str) -> None:
        """Record a failed login."""
        now = time.monotonic()
        with self._lock:
            for key in (f"user:{username.lower()}", f"addr:{address}"):
                self._recent(key, now).append(now)

    def succeeded(self, username: str) -> None:
        """Forget the failures of a username after a successful login."""
        with self._lock:
            self._failures.pop(f"user:{username.lower()}", None)
