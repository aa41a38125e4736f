"""Shared fixtures: a real SQLite file and, when configured, a real Neo4j server.

The Neo4j tests run when ``IPALM_TEST_NEO4J_URI`` names a server (``.ci/run`` starts one with
``tools/neo4j/neo4j_server.py``); then a server that does not answer fails the run. Without the
variable they are skipped with a one-line reason.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest

from ipalm.graph.files import FileStore
from ipalm.graph.store import GraphStore, open_store

NEO4J_URI = os.environ.get("IPALM_TEST_NEO4J_URI")
NEO4J_SKIP = (
    "no Neo4j configured: set IPALM_TEST_NEO4J_URI (start one with"
    " `python tools/neo4j/neo4j_server.py start`)"
)


@pytest.fixture(scope="session")
def neo4j_session(tmp_path_factory: pytest.TempPathFactory) -> Iterator[GraphStore]:
    """One driver for the whole run; each test empties the database first."""
    if not NEO4J_URI:
        pytest.skip(NEO4J_SKIP)
    from ipalm.graph.neo4j_store import Neo4jStore

    store = Neo4jStore(NEO4J_URI, FileStore(tmp_path_factory.mktemp("neo4j-files")))
    store.ping()
    yield store
    store.close()


def make_store(backend: str, tmp_path: Path, request: pytest.FixtureRequest) -> GraphStore:
    """A freshly set-up, empty store of one backend with its files under ``tmp_path``."""
    if backend == "sqlite":
        store = open_store(f"sqlite:///{tmp_path}/ipalm.db", str(tmp_path / "files"))
        request.addfinalizer(store.close)
    else:
        from ipalm.graph.neo4j_store import Neo4jStore

        store = request.getfixturevalue("neo4j_session")
        assert isinstance(store, Neo4jStore)
        store.drop_everything()
        store.files = FileStore(tmp_path / "files")
        store.round_trips = 0
    store.setup()
    return store


@pytest.fixture(params=["sqlite", "neo4j"])
def bare_store(request: pytest.FixtureRequest, tmp_path: Path) -> GraphStore:
    """An empty store, on each backend in turn."""
    return make_store(request.param, tmp_path, request)


@pytest.fixture
def store(bare_store: GraphStore) -> GraphStore:
    """An empty store with one user, ``alice``, on each backend in turn."""
    bare_store.create_user("alice", "alice@example.org", "CTU")
    return bare_store


def pytest_report_header(config: pytest.Config) -> str:
    """Say in one line which Neo4j the contract tests run against, or why they are skipped."""
    if NEO4J_URI:
        return f"neo4j: {NEO4J_URI} (mandatory: a server that does not answer fails the run)"
    return f"neo4j: skipped, {NEO4J_SKIP}"
