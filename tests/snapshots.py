"""Seeded stores built once per test worker and restored, whole, for every test that needs one.

Seeding the reference data and the benchmark costs seconds on Neo4j, and many tests only need
the seeded store as a starting point. ``StoreSnapshots.restore`` runs a builder (``populate``,
say) once per worker and backend, keeps what it stored, and gives each test a store holding
exactly that, in its own database and file store:

- SQLite: the database file is copied with SQLite's backup API;
- Neo4j: every node and relationship (labels, types, properties) is read once and written back
  into the emptied database in one transaction; constraints and indexes stay from ``setup``.

The first restore of each snapshot is checked against the built store with ``store_digest`` (the
same content, ids and files), so a snapshot that lost anything fails the test that uses it.
"""

from __future__ import annotations

import shutil
import sqlite3
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import pytest
from neo4j import Driver, GraphDatabase, ManagedTransaction

from ipalm.graph.files import FileStore
from ipalm.graph.neo4j import Neo4jStore
from ipalm.graph.registry import open_store
from ipalm.graph.store import GraphStore
from tests.store_digest import store_digest

T = TypeVar("T")


@dataclass
class GraphDump:
    """Every node (by label set) and relationship (by type) of a Neo4j database."""

    nodes: dict[tuple[str, ...], list[dict[str, Any]]] = field(default_factory=dict)
    relationships: dict[str, list[dict[str, Any]]] = field(default_factory=dict)


@dataclass
class Snapshot:
    """What a builder stored and returned."""

    value: Any
    files: Path
    digest: str
    sqlite: Path | None = None
    graph: GraphDump | None = None
    checked: bool = False


def dump_graph(driver: Driver) -> GraphDump:
    """Read every node and relationship of the driver's default database."""
    nodes: dict[tuple[str, ...], list[dict[str, Any]]] = defaultdict(list)
    relationships: dict[str, list[dict[str, Any]]] = defaultdict(list)
    records, _, _ = driver.execute_query(
        # the content version is not content: a restored store keeps (and moves on) its own
        "MATCH (n) WHERE NOT n:ContentVersion"
        " RETURN elementId(n) AS key, labels(n) AS labels, properties(n) AS props"
    )
    for r in records:
        nodes[tuple(sorted(r["labels"]))].append({"key": r["key"], "props": r["props"]})
    records, _, _ = driver.execute_query(
        "MATCH (a)-[r]->(b) RETURN elementId(a) AS a, elementId(b) AS b, type(r) AS type,"
        " properties(r) AS props"
    )
    for r in records:
        relationships[r["type"]].append({"a": r["a"], "b": r["b"], "props": r["props"]})
    return GraphDump(dict(nodes), dict(relationships))


def restore_graph(driver: Driver, dump: GraphDump) -> None:
    """Write ``dump`` into the driver's (empty) default database, in one transaction."""

    # One query for the nodes and one for the relationships, with dynamic labels and types:
    # planning a query costs more than running it on a test's few thousand rows.
    nodes = [{**row, "labels": list(labels)} for labels, rows in dump.nodes.items() for row in rows]

    def work(tx: ManagedTransaction) -> None:
        new_id = {
            r["key"]: r["id"]
            for r in tx.run(
                "UNWIND $rows AS row CREATE (n:$(row.labels)) SET n = row.props"
                " RETURN row.key AS key, elementId(n) AS id",
                rows=nodes,
            )
        }
        relationships = [
            {**row, "type": rel_type, "a": new_id[row["a"]], "b": new_id[row["b"]]}
            for rel_type, rows in dump.relationships.items()
            for row in rows
        ]
        if not relationships:
            return
        tx.run(
            "UNWIND $rows AS row MATCH (a) WHERE elementId(a) = row.a"
            " MATCH (b) WHERE elementId(b) = row.b"
            " CREATE (a)-[r:$(row.type)]->(b) SET r = row.props",
            rows=relationships,
        ).consume()

    if nodes:
        with driver.session() as session:
            session.execute_write(work)


#: The snapshot that this worker's Neo4j database was last restored from, while its cached query
#: plans were made on it; ``None`` after the database was emptied for anything else.
_plans_made_for: str | None = None


def empty_neo4j(store: Neo4jStore, snapshot: str | None = None) -> None:
    """Empty the worker's Neo4j database before a test, to be restored from ``snapshot`` (or to
    start empty, ``None``).

    The server's cached query plans are kept when the database was last restored from the same
    snapshot, whose data come back alike; otherwise they are cleared, since plans made on an
    empty or a different graph can be poor ones for this one (and planning is most of what a
    small test costs on Neo4j).
    """
    global _plans_made_for
    store.drop_everything(keep_query_plans=snapshot is not None and snapshot == _plans_made_for)
    _plans_made_for = snapshot


class StoreSnapshots:
    """Built stores of one test worker, by backend and name."""

    def __init__(self, root: Path, neo4j_uri: str | None) -> None:
        self.root = root
        self._driver = GraphDatabase.driver(neo4j_uri, auth=None) if neo4j_uri else None
        self._built: dict[tuple[str, str], Snapshot] = {}
        self._set_up: tuple[GraphDump, str] | None = None
        self._set_up_checked = False

    def set_up_neo4j(self, store: Neo4jStore) -> None:
        """Empty the worker's Neo4j database and bring it to what ``store.setup()`` makes.

        ``setup`` runs once per worker; afterwards its nodes (the property definitions, the
        schema version) are restored, since its constraints and indexes outlive
        ``drop_everything``: one query instead of ~30 schema statements, each planned anew.
        """
        assert self._driver is not None
        empty_neo4j(store)
        if self._set_up is None:
            store.setup()
            self._set_up = (dump_graph(self._driver), store.digest())
            return
        dump, digest = self._set_up
        restore_graph(self._driver, dump)
        if not self._set_up_checked:
            assert store.digest() == digest, "the set-up Neo4j snapshot lost data"
            self._set_up_checked = True

    def close(self) -> None:
        """Close the Neo4j driver, if any."""
        if self._driver is not None:
            self._driver.close()

    def restore(
        self,
        backend: str,
        name: str,
        build: Callable[[GraphStore], T],
        tmp_path: Path,
        request: pytest.FixtureRequest,
    ) -> tuple[GraphStore, T]:
        """A store of ``backend`` holding what ``build`` stores in an empty store, and what it
        returned; built on the first call, restored on every call."""
        from tests.conftest import make_store

        key = (backend, name)
        if backend == "neo4j":
            request.getfixturevalue("neo4j_session")  # skips the test when no Neo4j is set
        if key not in self._built:
            home = self.root / f"{backend}-{name}"
            shutil.rmtree(home, ignore_errors=True)  # a build that failed before
            home.mkdir(parents=True)
            store = make_store(backend, home, request)
            value = build(store)
            snapshot = Snapshot(value, home / "files-snapshot", store_digest(store))
            shutil.copytree(store.files.root, snapshot.files)
            if backend == "sqlite":
                snapshot.sqlite = home / "snapshot.db"
                _sqlite_copy(home / "ipalm.db", snapshot.sqlite)
            else:
                assert self._driver is not None
                snapshot.graph = dump_graph(self._driver)
            self._built[key] = snapshot
        snapshot = self._built[key]
        shutil.copytree(snapshot.files, tmp_path / "files")
        if snapshot.sqlite is not None:
            _sqlite_copy(snapshot.sqlite, tmp_path / "ipalm.db")
            restored = open_store(f"sqlite:///{tmp_path}/ipalm.db", str(tmp_path / "files"))
            request.addfinalizer(restored.close)
        else:
            assert self._driver is not None and snapshot.graph is not None
            restored = request.getfixturevalue("neo4j_session")
            assert isinstance(restored, Neo4jStore)
            empty_neo4j(restored, name)
            restore_graph(self._driver, snapshot.graph)
            restored.files = FileStore(tmp_path / "files")
        if not snapshot.checked:
            assert store_digest(restored) == snapshot.digest, f"snapshot {key} lost data"
            snapshot.checked = True
        return restored, snapshot.value


def _sqlite_copy(source: Path, target: Path) -> None:
    src, dst = sqlite3.connect(source), sqlite3.connect(target)
    try:
        src.backup(dst)
    finally:
        src.close()
        dst.close()
