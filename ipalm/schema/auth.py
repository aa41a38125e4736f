"""Accounts: password hashing (argon2), API tokens (random, stored as SHA-256), and the limits
of logins and registrations (counted in the store)."""

from __future__ import annotations

import hashlib
import secrets

from argon2 import PasswordHasher
from argon2.exceptions import InvalidHashError, VerificationError, VerifyMismatchError

from ipalm.graph.errors import FieldError
from ipalm.graph.store import GraphStore
from ipalm.graph.timestamps import utc_now
from ipalm.graph.validation import name_key

TOKEN_PREFIX = "ipalm_"
MIN_PASSWORD_LENGTH = 10
MAX_PASSWORD_LENGTH = 1024

#: The (type, field) pairs whose answer depends on who asks, beyond the cost budget: the
#: viewer itself and a user's email (its owner and admins only). A query reading none of them
#: has the same answer for every signed-in user (the GraphQL response cache relies on this).
VIEWER_DEPENDENT_FIELDS = frozenset({("Query", "me"), ("User", "email")})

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


class AttemptLimiter:
    """Attempts per key counted in the store, so that every worker serving it shares them.

    The first ``free`` attempts within a run pass at once; each further one must wait a delay
    that doubles from ``first_delay`` seconds up to ``max_delay`` after the previous one. A key
    is forgotten ``forget_after`` seconds after its last attempt.
    """

    def __init__(
        self,
        prefix: str,
        free: int,
        forget_after: float,
        first_delay: float = 1.0,
        max_delay: float | None = None,
    ) -> None:
        self.prefix = prefix
        self.free = free
        self.forget_after = forget_after
        self.first_delay = first_delay
        self.max_delay = forget_after if max_delay is None else max_delay

    def key(self, *parts: str) -> str:
        """The store's key of these parts (a username, an address)."""
        return "|".join((self.prefix, *parts))

    def delay(self, count: int) -> float:
        """Seconds an attempt must wait after the previous one when ``count`` were made."""
        if count < self.free:
            return 0.0
        return float(min(self.first_delay * 2.0 ** min(count - self.free, 60), self.max_delay))

    def retry_after(self, store: GraphStore, *parts: str) -> float:
        """Seconds until the next attempt may be made (0: now)."""
        found = store.attempts(self.key(*parts))
        if found is None:
            return 0.0
        count, last = found
        since = (utc_now() - last).total_seconds()
        if since > self.forget_after:
            return 0.0
        return max(0.0, self.delay(count) - since)

    def record(self, store: GraphStore, *parts: str) -> int:
        """Count an attempt; the count."""
        return store.record_attempt(self.key(*parts), self.forget_after)

    def clear(self, store: GraphStore, *parts: str) -> None:
        """Forget the attempts of these parts."""
        store.clear_attempts(self.key(*parts))


class LoginLimiter(AttemptLimiter):
    """Failed logins per (username, client address), shared by every worker through the store.

    After ``max_failures`` failures each next attempt of that username from that address waits
    a doubling delay (1 s, 2 s, 4 s, ... up to ``window`` seconds); failures from one address
    never delay anyone signing in from another, and a success forgets them. Usernames are
    compared case-insensitively.
    """

    def __init__(self, max_failures: int = 5, window: float = 900.0) -> None:
        super().__init__("login", max_failures, window)

    def login_key(self, username: str, address: str) -> tuple[str, str]:
        """The parts a login is counted by."""
        return name_key(username), address


class RegistrationLimiter(AttemptLimiter):
    """Registrations per client address, shared by every worker through the store: the first
    ``free`` within an hour pass, then each waits a doubling delay (1 min up to an hour)."""

    def __init__(self, free: int = 5, window: float = 3600.0) -> None:
        super().__init__("register", free, window, first_delay=60.0)
