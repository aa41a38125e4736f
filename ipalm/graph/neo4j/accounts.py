"""The Neo4j backend's users and API tokens."""

from __future__ import annotations

from collections.abc import Sequence
from datetime import datetime, timedelta

from neo4j import ManagedTransaction
from neo4j.exceptions import ConstraintError

from ipalm.graph.errors import NotFound
from ipalm.graph.model import (
    TokenRecord,
    UserRecord,
)
from ipalm.graph.neo4j.connection import Neo4jConnection
from ipalm.graph.neo4j.rows import user_record
from ipalm.graph.store import ATTEMPT_PURGE_BATCH
from ipalm.graph.timestamps import format_time, new_id, parse_time, utc_now
from ipalm.graph.validation import name_key, username_taken


class Neo4jAccounts(Neo4jConnection):
    """Users and API tokens."""

    def _insert_user(self, user: UserRecord) -> None:
        def work(tx: ManagedTransaction) -> None:
            taken = self._run(
                tx,
                "OPTIONAL MATCH (a:User {username_key: $uk})"
                " OPTIONAL MATCH (b:User {email_key: $ek})"
                " WITH coalesce(a, b) AS u WHERE u IS NOT NULL RETURN u.username AS username",
                uk=name_key(user.username),
                ek=name_key(user.email),
            )
            if taken:
                raise username_taken(user, taken[0]["username"])
            self._run(
                tx,
                "CREATE (u:User {id: $id, username: $u, email: $e, organization: $o,"
                " password_hash: $h, is_admin: $a, created: $c, active: true,"
                " username_key: $uk, email_key: $ek})",
                id=user.id,
                u=user.username,
                e=user.email,
                uk=name_key(user.username),
                ek=name_key(user.email),
                o=user.organization,
                h=user.password_hash,
                a=user.is_admin,
                c=format_time(user.created),
            )

        try:
            self._write(work)
        except ConstraintError as exc:
            raise username_taken(user, user.username) from exc

    def get_user(self, username: str) -> UserRecord | None:
        """The user with this username, if any."""
        return self.get_users([username])[0]

    def get_users(self, usernames: Sequence[str]) -> list[UserRecord | None]:
        """Users by username, in the order asked (None where unknown), in one query."""
        rows = self._query(
            "UNWIND $names AS n MATCH (u:User {username: n}) RETURN u {.*} AS u",
            names=list(dict.fromkeys(usernames)),
        )
        found = {r["u"]["username"]: user_record(r["u"]) for r in rows}
        return [found.get(u) for u in usernames]

    def users(self) -> list[UserRecord]:
        """Every user, sorted by username, in one query."""
        rows = self._query("MATCH (u:User) RETURN u {.*} AS u ORDER BY u.username")
        return [user_record(r["u"]) for r in rows]

    def set_user_active(self, username: str, active: bool) -> None:
        """Activate or deactivate an account; a deactivated account's tokens stop working."""
        rows = self._write(
            lambda tx: self._run(
                tx,
                "MATCH (u:User {username: $u}) SET u.active = $a RETURN u.id AS id",
                u=username,
                a=active,
            )
        )
        if not rows:
            raise NotFound(f"no user {username!r}")

    def create_token(self, username: str, token_hash: str, name: str | None = None) -> TokenRecord:
        """Store a new token's hash for a user."""
        record = TokenRecord(new_id(), username, name, utc_now(), None)
        rows = self._write(
            lambda tx: self._run(
                tx,
                "MATCH (u:User {username: $u}) CREATE (u)-[:HAS_TOKEN]->(:ApiToken {id: $id,"
                " token_hash: $h, name: $name, created: $c}) RETURN u.id AS id",
                u=username,
                id=record.id,
                h=token_hash,
                name=name,
                c=format_time(record.created),
            )
        )
        if not rows:
            raise NotFound(f"no user {username!r}")
        return record

    def user_for_token(self, token_hash: str) -> UserRecord | None:
        """The active user owning this unrevoked token, if any."""
        rows = self._query(
            "MATCH (u:User)-[:HAS_TOKEN]->(t:ApiToken {token_hash: $h})"
            " WHERE t.revoked IS NULL AND u.active RETURN u {.*} AS u",
            h=token_hash,
        )
        return user_record(rows[0]["u"]) if rows else None

    def revoke_token(self, token_hash: str) -> bool:
        """Revoke a token; False if no unrevoked token has this hash."""
        rows = self._write(
            lambda tx: self._run(
                tx,
                "MATCH (t:ApiToken {token_hash: $h}) WHERE t.revoked IS NULL"
                " SET t.revoked = $now RETURN t.id AS id",
                h=token_hash,
                now=format_time(utc_now()),
            )
        )
        return bool(rows)

    def tokens(self, username: str) -> list[TokenRecord]:
        """The tokens of a user, newest first."""
        rows = self._query(
            "MATCH (:User {username: $u})-[:HAS_TOKEN]->(t:ApiToken) RETURN t {.*} AS t"
            " ORDER BY t.created DESC",
            u=username,
        )
        return [
            TokenRecord(
                r["t"]["id"],
                username,
                r["t"].get("name"),
                parse_time(r["t"]["created"]),
                parse_time(r["t"]["revoked"]) if r["t"].get("revoked") else None,
            )
            for r in rows
        ]

    def attempts(self, key: str) -> tuple[int, datetime] | None:
        """How many attempts ``key`` made and when the last was (None: none counted)."""
        rows = self._query(
            "MATCH (a:Attempts {key: $key}) RETURN a.count AS count, a.last AS last", key=key
        )
        return (int(rows[0]["count"]), parse_time(rows[0]["last"])) if rows else None

    def record_attempt(self, key: str, forget_after: float) -> int:
        """Count an attempt of ``key`` (from 1 again after ``forget_after`` quiet seconds) in
        one transaction, the node locked by the MERGE, deleting up to ``ATTEMPT_PURGE_BATCH``
        expired counters of any key; the count."""
        now = utc_now()
        expires = now + timedelta(seconds=forget_after)

        def work(tx: ManagedTransaction) -> int:
            rows = self._run(
                tx,
                "MERGE (a:Attempts {key: $key}) ON CREATE SET a.count = 0, a.last = $now"
                " SET a._lock = true REMOVE a._lock RETURN a.count AS count, a.last AS last",
                key=key,
                now=format_time(now),
            )
            count, last = int(rows[0]["count"]), parse_time(rows[0]["last"])
            count = count + 1 if (now - last).total_seconds() <= forget_after else 1
            self._run(
                tx,
                "MATCH (a:Attempts {key: $key})"
                " SET a.count = $count, a.last = $now, a.expires = $expires",
                key=key,
                count=count,
                now=format_time(now),
                expires=format_time(expires),
            )
            self._run(
                tx,
                "MATCH (a:Attempts) WHERE a.expires < $now WITH a LIMIT $batch DELETE a",
                now=format_time(now),
                batch=ATTEMPT_PURGE_BATCH,
            )
            return count

        return self._write(work)

    def clear_attempts(self, key: str) -> None:
        """Forget the attempts of ``key``."""
        self._write(lambda tx: self._run(tx, "MATCH (a:Attempts {key: $key}) DELETE a", key=key))
