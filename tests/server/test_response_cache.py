"""The GraphQL response cache: repeated reads answered from memory while the store's content
version stands still; every write, through this app or another process, shows; viewers' private
answers never cross; mutations, errors and oversized answers are never kept."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest
from graphql import GraphQLObjectType, parse

from ipalm.graph.registry import open_store
from ipalm.graph.store import GraphStore
from ipalm.schema.auth import VIEWER_DEPENDENT_FIELDS
from ipalm.schema.schema import build_schema
from ipalm.schema.settings import Settings
from ipalm.server.response_cache import ResponseCache, query_shape
from tests.api_client import Api
from tests.samples import legacy_shaped_document
from tests.schema.test_api import make_api, upload

PAGE = "{ measurements(first: 5) { totalCount edges { node { id } } } }"
VIEWER = "{ me { username email } }"


@pytest.fixture
def api(bare_store: GraphStore) -> Iterator[Api]:
    yield from make_api(bare_store)


def ask(api: Api, query: str, token: str | None = None, **extra: Any) -> tuple[str | None, Any]:
    """POST ``query``; the response's cache header and its JSON."""
    headers = {"Authorization": f"Bearer {token}"} if token else {}
    response = api.client.post("/graphql", json={"query": query, **extra}, headers=headers)
    assert response.status_code == 200, response.text
    return response.headers.get("x-ipalm-cache"), response.json()


def total(body: Any) -> int:
    count: int = body["data"]["measurements"]["totalCount"]
    return count


def test_a_repeated_read_is_answered_from_the_cache_without_the_store(api: Api) -> None:
    token = api.user("alice")
    upload(api, token, legacy_shaped_document(0))
    first = ask(api, PAGE)
    trips = api.store.round_trips
    second = ask(api, PAGE)
    assert first[0] == "miss" and second[0] == "hit"
    assert second[1] == first[1] and total(first[1]) == 1
    # the hit made no store call but, at most, one read of the content version
    assert api.store.round_trips - trips <= 1


def test_the_key_is_the_normalised_query_and_its_variables(api: Api) -> None:
    ask(api, PAGE)
    spaced = (
        "# the same query\n{\n  measurements(first: 5) {\n totalCount, edges { node { id } } }\n}"
    )
    assert ask(api, spaced)[0] == "hit"
    query = "query Page($n: Int) { measurements(first: $n) { totalCount } }"
    assert ask(api, query, variables={"n": 3})[0] == "miss"
    assert ask(api, query, variables={"n": 3})[0] == "hit"
    assert ask(api, query, variables={"n": 4})[0] == "miss"
    # GET and POST of one query share the entry
    response = api.client.get("/graphql", params={"query": query, "variables": '{"n": 4}'})
    assert response.headers["x-ipalm-cache"] == "hit"


def test_an_upload_through_the_app_shows_at_once(api: Api) -> None:
    token = api.user("alice")
    assert total(ask(api, PAGE)[1]) == 0
    assert ask(api, PAGE)[0] == "hit"
    upload(api, token, legacy_shaped_document(1))
    state, body = ask(api, PAGE)
    assert state == "miss" and total(body) == 1


def test_a_write_of_another_process_shows_once_the_version_is_read_again(api: Api) -> None:
    api.user("alice")
    assert total(ask(api, PAGE)[1]) == 0
    other = open_store(api.store.url, str(api.store.files.root))
    try:
        other.write_measurement(legacy_shaped_document(2), owner="alice")
    finally:
        other.close()
    responses: ResponseCache = api.client.app.state.responses  # type: ignore[attr-defined]
    responses.version_ttl = 0.0  # as if the version's time to live had passed
    state, body = ask(api, PAGE)
    assert state == "miss" and total(body) == 1


def test_anonymous_and_signed_in_answers_are_kept_apart(api: Api) -> None:
    alice, bob = api.user("alice"), api.user("bob")
    assert ask(api, PAGE)[0] == "miss"
    assert ask(api, PAGE, alice)[0] == "miss"  # another cost budget: another entry
    assert ask(api, PAGE, bob)[0] == "hit"  # public data: one answer for every signed-in user
    assert ask(api, PAGE)[0] == "hit"


def test_viewer_dependent_answers_are_not_cached_by_default(api: Api) -> None:
    alice, bob = api.user("alice"), api.user("bob")
    # not cacheable: no cache header at all
    state, body = ask(api, VIEWER, alice)
    assert state is None and body["data"]["me"]["email"] == "alice@example.org"
    state, body = ask(api, VIEWER, bob)
    assert state is None and body["data"]["me"]["email"] == "bob@example.org"
    fragment = "{ me { ...Me } } fragment Me on User { username }"
    assert ask(api, fragment, alice)[0] is None
    assert ask(api, VIEWER)[1]["data"]["me"] is None


def test_viewer_dependent_answers_cached_per_user_when_enabled(bare_store: GraphStore) -> None:
    for api in make_api(bare_store, response_cache_private=True):
        alice, bob = api.user("alice"), api.user("bob")
        assert ask(api, VIEWER, alice)[0] == "miss"
        state, body = ask(api, VIEWER, alice)
        assert state == "hit" and body["data"]["me"]["username"] == "alice"
        state, body = ask(api, VIEWER, bob)
        assert state == "miss" and body["data"]["me"]["email"] == "bob@example.org"


def test_mutations_and_errors_are_never_kept(api: Api) -> None:
    api.user("alice")
    mutation = 'mutation { login(username: "alice", password: "a long passphrase") { token } }'
    first = api.client.post("/graphql", json={"query": mutation})
    second = api.client.post("/graphql", json={"query": mutation})
    assert "x-ipalm-cache" not in first.headers and "x-ipalm-cache" not in second.headers
    assert first.json()["data"]["login"]["token"] != second.json()["data"]["login"]["token"]
    missing = '{ prior(category: "no_such_category", property: "mass") { median } }'
    for _ in range(2):
        state, body = ask(api, missing)
        assert state == "bypass" and body["errors"][0]["extensions"]["code"] == "NOT_FOUND"


def test_a_zero_budget_turns_the_cache_off(bare_store: GraphStore) -> None:
    for api in make_api(bare_store, response_cache_bytes=0):
        assert ask(api, PAGE)[0] is None and ask(api, PAGE)[0] is None


def test_the_byte_budget_evicts_the_least_recently_used(bare_store: GraphStore) -> None:
    cache = ResponseCache(bare_store, max_bytes=800)
    token = cache.token()
    assert cache.max_entry_bytes == 100
    assert not cache.put("too big", token, b"x" * 101)
    for name in "abcdefgh":
        assert cache.put(name, token, b"y" * 100)
    assert cache.lookup("a", token) is not None  # a is now the most recently used
    assert cache.put("i", token, b"z" * 100)
    assert cache.size_bytes == 800
    assert cache.lookup("b", token) is None  # the least recently used went first
    assert cache.lookup("a", token) == b"y" * 100
    assert cache.lookup("a", (token[0] + 1, token[1])) is None  # another version: a miss


def test_the_shape_finds_viewer_fields_through_fragments_and_aliases() -> None:
    schema = build_schema(Settings())._schema

    def shape(query: str, name: str | None = None) -> Any:
        return query_shape(schema, parse(query), name)

    # every field the cache treats as private is a field of the schema (a rename would drop it)
    for type_name, field in VIEWER_DEPENDENT_FIELDS:
        named = schema.get_type(type_name)
        assert isinstance(named, GraphQLObjectType) and field in named.fields
    assert not shape(PAGE).viewer_dependent and shape(PAGE).is_query
    assert shape("{ who: me { username } }").viewer_dependent
    assert shape(
        "query { measurements(first: 1) { edges { node { owner { ...U } } } } }"
        " fragment U on User { mail: email }"
    ).viewer_dependent
    assert not shape('mutation { revokeToken(token: "x") }').is_query
    two = "query A { __typename } query B { me { username } }"
    assert shape(two) is None  # which operation is meant is execution's to report
    # a viewer field anywhere in the document counts, whichever operation runs (on the safe side)
    assert shape(two, "A").viewer_dependent and shape(two, "B").viewer_dependent
