"""SQLite specifics: migrations, store URLs, pragmas."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import pytest

from ipalm.graph.errors import StoreUnavailable
from ipalm.graph.registry import open_store
from ipalm.graph.sqlite import SQLiteStore, sqlite_path
from ipalm.graph.sqlite.connection import migrations
from tests.sqlite_versions import latest_version


def test_migrations_are_recorded_and_applied_once(tmp_path: Path) -> None:
    store = open_store(f"sqlite:///{tmp_path}/a.db", str(tmp_path / "files"))
    assert isinstance(store, SQLiteStore)
    assert store.schema_version() == 0
    store.setup()
    store.setup()
    assert store.schema_version() == latest_version()
    store.close()
    with sqlite3.connect(tmp_path / "a.db") as conn:
        # every migration shipped is recorded once (their numbers need not be contiguous)
        recorded = [v for (v,) in conn.execute("SELECT version FROM schema_version ORDER BY 1")]
        assert recorded == [v for v, _ in migrations()]
        assert conn.execute("PRAGMA journal_mode").fetchone() == ("wal",)


def test_foreign_keys_are_enforced(tmp_path: Path) -> None:
    store = open_store(f"sqlite:///{tmp_path}/a.db", str(tmp_path / "files"))
    assert isinstance(store, SQLiteStore)
    store.setup()
    with pytest.raises(sqlite3.IntegrityError):
        store._conn().execute(
            "INSERT INTO measurements VALUES ('m', 'u', 'no-object', 'no-setup', 'no-user',"
            " '2026-01-01T00:00:00.000000Z', NULL, 0, NULL, NULL, NULL)"
        )


def test_store_urls() -> None:
    assert sqlite_path("sqlite:///./ipalm-data/ipalm.db") == "./ipalm-data/ipalm.db"
    assert sqlite_path("sqlite:////abs/x.db") == "/abs/x.db"
    with pytest.raises(ValueError):
        sqlite_path("sqlite:///:memory:")
    with pytest.raises(ValueError, match="unsupported store URL"):
        open_store("postgres://x")


def test_an_unopenable_file_is_store_unavailable(tmp_path: Path) -> None:
    (tmp_path / "dir.db").mkdir()
    store = open_store(f"sqlite:///{tmp_path}/dir.db", str(tmp_path / "files"))
    with pytest.raises(StoreUnavailable):
        store.setup()
