"""Usernames and emails are unique case-insensitively, also in stores that already hold
case-variants (which the migration keeps)."""

from __future__ import annotations

import sqlite3
from functools import partial
from pathlib import Path

import pytest

from ipalm.graph.errors import Conflict
from ipalm.graph.neo4j import Neo4jStore
from ipalm.graph.registry import open_store
from ipalm.graph.sqlite import SQLiteStore
from ipalm.graph.store import GraphStore
from tests.sqlite_versions import downgrade, latest_version


def test_case_variants_conflict(store: GraphStore) -> None:
    for username, email in (("ALICE", "new@example.org"), ("alice2", "Alice@Example.ORG")):
        with pytest.raises(Conflict) as caught:
            store.create_user(username, email, "CTU")
        assert "example.org" not in str(caught.value)
    assert store.counts()["users"] == 1


def test_a_sqlite_store_with_case_variants_is_migrated(tmp_path: Path) -> None:
    store = open_store(f"sqlite:///{tmp_path}/old.db", str(tmp_path / "files"))
    assert isinstance(store, SQLiteStore)
    store.setup()
    store.close()
    downgrade(tmp_path / "old.db", 7)
    with sqlite3.connect(tmp_path / "old.db") as conn:
        for i, (name, email) in enumerate(
            (("victim1", "victim1@x.org"), ("VICTIM1", "VICTIM1@X.ORG"))
        ):
            conn.execute(
                "INSERT INTO users VALUES (?, ?, ?, 'CTU', NULL, 0, ?, 1)",
                (f"u{i}", name, email, f"2026-01-0{i + 1}T00:00:00.000000Z"),
            )
    store = open_store(f"sqlite:///{tmp_path}/old.db", str(tmp_path / "files"))
    assert isinstance(store, SQLiteStore)
    store.setup()
    assert store.schema_version() == latest_version()
    keys = store._q("SELECT username, username_key, email_key FROM users ORDER BY created")
    assert [tuple(r) for r in keys] == [
        ("victim1", "victim1", "victim1@x.org"),
        ("VICTIM1", None, None),
    ]
    assert store.get_user("VICTIM1") is not None  # the later variant still signs in
    with pytest.raises(Conflict):
        store.create_user("Victim1", "third@x.org", "CTU")
    store.close()


def test_a_neo4j_store_with_case_variants_is_migrated(bare_store: GraphStore) -> None:
    if not isinstance(bare_store, Neo4jStore):
        return
    store = bare_store
    for i, name in enumerate(("victim1", "VICTIM1")):
        store._write(
            partial(
                store._run,
                query="CREATE (:User {id: $id, username: $u, email: $e, organization: 'CTU',"
                " is_admin: false, created: $c, active: true})",
                id=f"u{i}",
                u=name,
                e=f"{name}@X.org",
                c=f"2026-01-0{i + 1}T00:00:00.000000Z",
            )
        )
    store.setup()
    rows = store._query(
        "MATCH (u:User) RETURN u.username AS name, u.username_key AS k, u.email_key AS e,"
        " u.created AS created ORDER BY created"
    )
    assert [(r["name"], r["k"], r["e"]) for r in rows] == [
        ("victim1", "victim1", "victim1@x.org"),
        ("VICTIM1", None, None),
    ]
    with pytest.raises(Conflict):
        store.create_user("Victim1", "third@x.org", "CTU")
