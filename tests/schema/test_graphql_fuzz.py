"""Generated requests (schemathesis in GraphQL mode, ``tests/graphql_fuzz.py``) through the real
ASGI app, on both backends: a few per query and mutation field, anonymously and with a token,
and not one may be answered with a 5xx or an ``INTERNAL_SERVER_ERROR``.

``bench/graphql_fuzz.py`` runs the same probe with a larger budget against ``ipalm serve``.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import graphql
import pytest
from starlette.testclient import TestClient

from ipalm.graph.store import GraphStore
from ipalm.schema import auth
from ipalm.schema.schema import schema_sdl
from ipalm.schema.settings import Settings
from ipalm.server.app import create_app
from tests import graphql_fuzz
from tests.explorer_data import populate, seed_leaderboards
from tests.snapshots import StoreSnapshots

EXAMPLES = 4
"""Generated requests per operation and generation mode (positive, negative)."""


def populate_for_fuzzing(store: GraphStore) -> None:
    populate(store, uploads=12)
    seed_leaderboards(store)


@pytest.fixture(params=["sqlite", "neo4j"])
def fuzzed_store(
    request: pytest.FixtureRequest, tmp_path: Path, store_snapshots: StoreSnapshots
) -> GraphStore:
    store, _ = store_snapshots.restore(
        request.param, "graphql-fuzz", populate_for_fuzzing, tmp_path, request
    )
    return store


@pytest.fixture
def client(fuzzed_store: GraphStore) -> Iterator[TestClient]:
    with TestClient(create_app(Settings(seed_on_empty=False), store=fuzzed_store)) as c:
        yield c


def root_fields() -> set[str]:
    """Every query and mutation field of the served schema, as ``Query.name``."""
    schema = graphql.build_schema(schema_sdl())
    return {
        f"{root.name}.{name}"
        for root in (schema.query_type, schema.mutation_type)
        if root is not None
        for name in root.fields
    }


def test_every_custom_scalar_has_a_strategy() -> None:
    schema = graphql.build_schema(schema_sdl())
    custom = {
        name
        for name, type_ in schema.type_map.items()
        if isinstance(type_, graphql.GraphQLScalarType)
        and name not in graphql.specified_scalar_types
    }
    assert custom == set(graphql_fuzz.CUSTOM_SCALARS)
    assert custom <= set(graphql_fuzz.scalar_strategies([], {}))


@pytest.mark.slow  # 20-30 s on SQLite alone, more on a busy machine
def test_generated_requests_get_no_server_error(
    client: TestClient, fuzzed_store: GraphStore
) -> None:
    def post(body: dict[str, object], token: str | None) -> tuple[int, bytes]:
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        response = client.post("/graphql", json=body, headers=headers)
        return response.status_code, response.content

    def mint() -> str:
        token = auth.new_token()
        fuzzed_store.create_token("alice", auth.token_hash(token), "graphql-fuzz")
        return token

    probe = graphql_fuzz.Probe(post, mint, lambda config: graphql_fuzz.load_schema(post, config))
    assert probe.known_ids and len(probe.vocabulary) > 5
    for minter in (None, mint):
        results = probe.run(minter, EXAMPLES)
        # Every field was sent requests, so the probe cannot pass by testing nothing.
        assert {r.label for r in results if r.requests} == root_fields()
        failures = [f"{r.label}: {f}" for r in results for f in r.failures]
        assert not any(r.failed for r in results), "\n\n".join(failures)
        answered = {code for r in results for code in r.outcomes}
        # Some requests were carried out, and some refused by the schema and by ipalm.
        assert {"ok", "GRAPHQL_VALIDATION_FAILED", "BAD_USER_INPUT"} <= answered
        if minter is None:
            assert "UNAUTHENTICATED" in answered
