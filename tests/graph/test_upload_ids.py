"""An upload id is unique per owner: the same id from another user is a different upload."""

from __future__ import annotations

import sqlite3
from functools import partial
from pathlib import Path
from typing import Any

from ipalm.graph.neo4j import Neo4jStore
from ipalm.graph.registry import open_store
from ipalm.graph.sqlite import SQLiteStore
from ipalm.graph.store import GraphStore
from ipalm.ingest.uploader import Ledger, account_key
from tests.samples import legacy_shaped_document, sample_files
from tests.sqlite_versions import downgrade, latest_version


def document(index: int, upload_id: str) -> dict[str, Any]:
    """A sample document carrying ``upload_id``."""
    return {**legacy_shaped_document(index, object_count=3), "upload_id": upload_id}


def test_the_same_upload_id_from_another_user_is_another_upload(store: GraphStore) -> None:
    store.create_user("bob", "bob@example.org", "CTU")
    bobs = document(0, "alice-3")
    alices = document(1, "alice-3")
    by_bob = store.write_measurement(bobs, "bob", sample_files(bobs))
    by_alice = store.write_measurement(alices, "alice", sample_files(alices))
    assert by_bob.created and by_alice.created
    assert by_alice.measurement_id != by_bob.measurement_id
    stored = store.get_measurement(by_alice.measurement_id)
    assert stored is not None and stored.owner == "alice" and stored.upload_id == "alice-3"
    again = store.write_measurement(alices, "alice", sample_files(alices))
    assert (again.created, again.measurement_id) == (False, by_alice.measurement_id)
    assert store.counts()["measurements"] == 2


def test_a_sqlite_store_of_version_6_is_migrated_keeping_its_rows(tmp_path: Path) -> None:
    store = open_store(f"sqlite:///{tmp_path}/old.db", str(tmp_path / "files"))
    assert isinstance(store, SQLiteStore)
    store.setup()
    store.create_user("alice", "alice@example.org", "CTU")
    store.create_user("bob", "bob@example.org", "CTU")
    first = store.write_measurement(
        document(0, "alice-3"), "alice", sample_files(document(0, "alice-3"))
    )
    before = store.counts()
    store.close()
    downgrade(tmp_path / "old.db", 6)
    with sqlite3.connect(tmp_path / "old.db") as conn:
        (sql,) = conn.execute(
            "SELECT sql FROM sqlite_master WHERE name = 'measurements'"
        ).fetchone()
        assert "upload_id TEXT NOT NULL UNIQUE" in sql
    store = open_store(f"sqlite:///{tmp_path}/old.db", str(tmp_path / "files"))
    assert isinstance(store, SQLiteStore)
    store.setup()
    assert store.schema_version() == latest_version()
    assert store.counts() == before  # nothing cascaded away with the rebuilt table
    assert store._conn().execute("PRAGMA foreign_keys").fetchone() == (1,)
    bobs = document(1, "alice-3")
    assert store.write_measurement(bobs, "bob", sample_files(bobs)).created
    again = store.write_measurement(
        document(0, "alice-3"), "alice", sample_files(document(0, "alice-3"))
    )
    assert (again.created, again.measurement_id) == (False, first.measurement_id)
    store.close()


def test_a_neo4j_store_before_version_5_is_migrated(store: GraphStore) -> None:
    if not isinstance(store, Neo4jStore):
        return
    store.create_user("bob", "bob@example.org", "CTU")
    doc = document(0, "alice-3")
    first = store.write_measurement(doc, "alice", sample_files(doc))
    for query in (
        "DROP CONSTRAINT measurement_owner_upload_unique",
        "MATCH (m:Measurement) REMOVE m.owner_id",
        "CREATE CONSTRAINT measurement_upload_id_unique FOR (n:Measurement)"
        " REQUIRE n.upload_id IS UNIQUE",
    ):
        store._write(partial(store._run, query=query), counted=False)  # schema statements
    store.setup()
    bobs = document(1, "alice-3")
    assert store.write_measurement(bobs, "bob", sample_files(bobs)).created
    again = store.write_measurement(doc, "alice", sample_files(doc))
    assert (again.created, again.measurement_id) == (False, first.measurement_id)


def test_the_ledger_counts_an_upload_only_for_the_account_that_made_it(tmp_path: Path) -> None:
    ledger = Ledger(tmp_path / "uploaded.jsonl")
    alice, bob = account_key("ipalm_alice"), account_key("ipalm_bob")
    assert alice != bob and "ipalm_alice" not in alice
    ledger.record("https://x", "alice-3", "m1", bob)
    assert ledger.measurement("https://x", "alice-3", alice) is None
    assert Ledger(tmp_path / "uploaded.jsonl").measurement("https://x", "alice-3", bob) == "m1"
    # An entry of an older ledger (no account) counts for no one: the document is sent again.
    with (tmp_path / "uploaded.jsonl").open("a") as f:
        f.write('{"server": "https://x", "upload_id": "old-1", "measurement": "m0"}\n')
    assert Ledger(tmp_path / "uploaded.jsonl").measurement("https://x", "old-1", alice) is None
