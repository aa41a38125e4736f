"""The shared attempt counters (failed logins, registrations) expire and are deleted."""

from __future__ import annotations

import sqlite3
from pathlib import Path

from ipalm.graph.registry import open_store
from ipalm.graph.sqlite import SQLiteStore
from ipalm.graph.store import ATTEMPT_PURGE_BATCH, GraphStore
from tests.sqlite_versions import downgrade, latest_version


def test_counting_an_attempt_deletes_expired_counters(store: GraphStore) -> None:
    for i in range(ATTEMPT_PURGE_BATCH + 5):
        store.record_attempt(f"login|old{i}|10.0.0.1", 0.0)  # expired as soon as it is made
    store.record_attempt("login|kept|10.0.0.1", 900.0)
    assert store.attempts("login|kept|10.0.0.1") is not None
    left = sum(store.attempts(f"login|old{i}|10.0.0.1") is not None for i in range(105))
    assert left <= 5  # the last few may not have expired yet when the next attempt came
    store.record_attempt("register|10.0.0.2", 3600.0)
    assert all(store.attempts(f"login|old{i}|10.0.0.1") is None for i in range(105))
    assert store.attempts("login|kept|10.0.0.1") is not None
    assert store.record_attempt("login|kept|10.0.0.1", 900.0) == 2


def test_counters_of_an_older_sqlite_store_expire_after_the_upgrade(tmp_path: Path) -> None:
    store = open_store(f"sqlite:///{tmp_path}/old.db", str(tmp_path / "files"))
    assert isinstance(store, SQLiteStore)
    store.setup()
    store.close()
    downgrade(tmp_path / "old.db", 9)
    with sqlite3.connect(tmp_path / "old.db") as conn:
        conn.execute("INSERT INTO attempts VALUES ('login|a|x', 3, '2026-01-01T00:00:00.000000Z')")
    store = open_store(f"sqlite:///{tmp_path}/old.db", str(tmp_path / "files"))
    assert isinstance(store, SQLiteStore)
    store.setup()
    assert store.schema_version() == latest_version()
    assert store.attempts("login|a|x") is not None
    store.record_attempt("login|b|x", 900.0)
    assert store.attempts("login|a|x") is None
    store.close()
