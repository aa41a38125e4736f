"""The SQLite backend's users and API tokens."""

from __future__ import annotations

from collections.abc import Sequence
from datetime import datetime, timedelta
from typing import Any

from ipalm.graph.errors import NotFound
from ipalm.graph.model import (
    TokenRecord,
    UserRecord,
)
from ipalm.graph.sqlite.connection import SQLiteConnection
from ipalm.graph.sqlite.rows import chunks, placeholders
from ipalm.graph.store import ATTEMPT_PURGE_BATCH
from ipalm.graph.timestamps import format_time, new_id, parse_time, utc_now
from ipalm.graph.validation import name_key, username_taken


class SQLiteAccounts(SQLiteConnection):
    """Users and API tokens."""

    def _insert_user(self, user: UserRecord) -> None:
        with self._write():
            # lower(): the case-variants a store held before version 8 have no key but clash.
            taken = self._q(
                "SELECT username FROM users WHERE lower(username) = ? OR lower(email) = ?",
                (name_key(user.username), name_key(user.email)),
            )
            if taken:
                raise username_taken(user, taken[0][0])
            self._q(
                "INSERT INTO users (id, username, email, organization, password_hash, is_admin,"
                " created, active, username_key, email_key) VALUES (?, ?, ?, ?, ?, ?, ?, 1, ?, ?)",
                (
                    user.id,
                    user.username,
                    user.email,
                    user.organization,
                    user.password_hash,
                    int(user.is_admin),
                    format_time(user.created),
                    name_key(user.username),
                    name_key(user.email),
                ),
            )

    def get_user(self, username: str) -> UserRecord | None:
        """The user with this username, if any."""
        return self.get_users([username])[0]

    _USER_SELECT = (
        "SELECT id, username, email, organization, is_admin, created, password_hash, active"
        " FROM users"
    )

    @staticmethod
    def _user_record(r: Sequence[Any]) -> UserRecord:
        return UserRecord(r[0], r[1], r[2], r[3], bool(r[4]), parse_time(r[5]), r[6], bool(r[7]))

    def get_users(self, usernames: Sequence[str]) -> list[UserRecord | None]:
        """Users by username, in the order asked (None where unknown), in one query."""
        found: dict[str, UserRecord] = {}
        for chunk in chunks(list(dict.fromkeys(usernames))):
            for r in self._q(
                f"{self._USER_SELECT} WHERE username IN ({placeholders(len(chunk))})", chunk
            ):
                found[r[1]] = self._user_record(r)
        return [found.get(u) for u in usernames]

    def users(self) -> list[UserRecord]:
        """Every user, sorted by username, in one query."""
        return [self._user_record(r) for r in self._q(f"{self._USER_SELECT} ORDER BY username")]

    def set_user_active(self, username: str, active: bool) -> None:
        """Activate or deactivate an account; a deactivated account's tokens stop working."""
        with self._write() as conn:
            self.round_trips += 1
            if (
                conn.execute(
                    "UPDATE users SET active = ? WHERE username = ?", (int(active), username)
                ).rowcount
                == 0
            ):
                raise NotFound(f"no user {username!r}")

    def create_token(self, username: str, token_hash: str, name: str | None = None) -> TokenRecord:
        """Store a new token's hash for a user."""
        user = self.require_user(username)
        record = TokenRecord(new_id(), username, name, utc_now(), None)
        with self._write():
            self._q(
                "INSERT INTO api_tokens VALUES (?, ?, ?, ?, ?, NULL)",
                (record.id, user.id, token_hash, name, format_time(record.created)),
            )
        return record

    def user_for_token(self, token_hash: str) -> UserRecord | None:
        """The active user owning this unrevoked token, if any."""
        rows = self._q(
            "SELECT u.id, u.username, u.email, u.organization, u.is_admin, u.created,"
            " u.password_hash, u.active FROM api_tokens t JOIN users u ON u.id = t.user_id"
            " WHERE t.token_hash = ? AND t.revoked IS NULL AND u.active = 1",
            (token_hash,),
        )
        return self._user_record(rows[0]) if rows else None

    def revoke_token(self, token_hash: str) -> bool:
        """Revoke a token; False if no unrevoked token has this hash."""
        with self._write() as conn:
            self.round_trips += 1
            cursor = conn.execute(
                "UPDATE api_tokens SET revoked = ? WHERE token_hash = ? AND revoked IS NULL",
                (format_time(utc_now()), token_hash),
            )
            return cursor.rowcount > 0

    def tokens(self, username: str) -> list[TokenRecord]:
        """The tokens of a user, newest first."""
        rows = self._q(
            "SELECT t.id, u.username, t.name, t.created, t.revoked FROM api_tokens t"
            " JOIN users u ON u.id = t.user_id WHERE u.username = ? ORDER BY t.created DESC",
            (username,),
        )
        return [
            TokenRecord(r[0], r[1], r[2], parse_time(r[3]), parse_time(r[4]) if r[4] else None)
            for r in rows
        ]

    def attempts(self, key: str) -> tuple[int, datetime] | None:
        """How many attempts ``key`` made and when the last was (None: none counted)."""
        rows = self._q("SELECT count, last FROM attempts WHERE key = ?", (key,))
        return (int(rows[0][0]), parse_time(rows[0][1])) if rows else None

    def record_attempt(self, key: str, forget_after: float) -> int:
        """Count an attempt of ``key`` (starting again from 1 when the last one is more than
        ``forget_after`` seconds old) in one transaction, deleting up to ``ATTEMPT_PURGE_BATCH``
        expired counters of any key; the count."""
        now = utc_now()
        expires = now + timedelta(seconds=forget_after)
        with self._write():
            rows = self._q("SELECT count, last FROM attempts WHERE key = ?", (key,))
            fresh = rows and (now - parse_time(rows[0][1])).total_seconds() <= forget_after
            count = int(rows[0][0]) + 1 if fresh else 1
            self._q(
                "INSERT INTO attempts VALUES (?, ?, ?, ?) ON CONFLICT (key) DO UPDATE"
                " SET count = excluded.count, last = excluded.last, expires = excluded.expires",
                (key, count, format_time(now), format_time(expires)),
            )
            self._q(
                "DELETE FROM attempts WHERE key IN"
                " (SELECT key FROM attempts WHERE expires < ? LIMIT ?)",
                (format_time(now), ATTEMPT_PURGE_BATCH),
            )
        return count

    def clear_attempts(self, key: str) -> None:
        """Forget the attempts of ``key``."""
        with self._write():
            self._q("DELETE FROM attempts WHERE key = ?", (key,))
