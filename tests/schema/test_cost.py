"""Every request's cost is bounded: estimated before execution, series metered while it runs,
a time limit for the expensive ones, and a cap on the response's bytes."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest
from graphql import parse

from ipalm.graph.store import GraphStore, UploadItem
from ipalm.schema import cost
from ipalm.schema.schema import build_schema
from tests.api_client import Api
from tests.samples import legacy_shaped_document, sample_files
from tests.schema.test_api import make_api

PROBE = "{categories{instances(first:500){edges{node{measurements(first:500){totalCount}}}}}}"
PAGE = """query($first: Int) { measurements(first: $first) { edges { node { id uploadId
  objectInstance { id commonName } setup { elements { name type } }
  estimates { property { name } ... on CategoricalEstimate { probabilities { label p } }
              ... on ContinuousEstimate { elements { mean std unit } } }
  sensorOutputs { quantity values } } } } }"""
SERIES = "query($id: ID!) { measurement(id: $id) { sensorOutputs { values } } }"


def estimate(query: str, variables: dict[str, Any] | None = None) -> int:
    return cost.estimate_cost(build_schema()._schema, parse(query), None, variables)


def test_the_estimate_multiplies_pages_and_counts_aliases_and_fragments() -> None:
    assert estimate(PROBE) > cost.SIGNED_IN.nodes  # 200 x 500 x 500 counts
    page = estimate(PAGE, {"first": 50})
    assert page < cost.ANONYMOUS.nodes
    assert estimate(PAGE, {"first": 100}) == pytest.approx(2 * page, rel=0.01)
    one = estimate("{ categories { name } }")
    aliased = estimate("{ " + " ".join(f"a{i}: categories {{ name }}" for i in range(30)) + " }")
    assert aliased == 30 * one
    fragment = "fragment F on Category { name parents { name } } "
    spread = estimate(fragment + "{ a: categories { ...F } b: categories { ...F } }")
    assert spread == 2 * estimate("{ categories { name parents { name } } }")
    # a series counts more than a number
    assert estimate(SERIES, {"id": "x"}) > estimate(SERIES.replace("values", "quantity"))


@pytest.fixture
def api(bare_store: GraphStore) -> Iterator[Api]:
    # without the response cache, whose version read would count as a round trip
    yield from make_api(bare_store, response_cache_bytes=0)


@pytest.mark.parametrize("bare_store", ["sqlite"], indirect=True)
def test_a_query_over_its_budget_is_refused_before_it_runs(api: Api) -> None:
    api.store.round_trips = 0
    refused = api.error(PROBE)
    assert refused["extensions"]["code"] == "QUERY_TOO_COSTLY"
    assert refused["extensions"]["estimate"] > refused["extensions"]["budget"]
    assert refused["extensions"]["budget"] == cost.ANONYMOUS.nodes
    assert "estimated cost" in refused["message"]
    assert api.store.round_trips == 0  # nothing was read
    # between the two budgets: refused anonymous, answered signed in
    middle = (
        "{ "
        + " ".join(
            f"a{i}: measurements(first: 500) {{ edges {{ node {{ id uploadId created"
            " estimates { property { name } } objectInstance { id commonName category { name } }"
            " } } }"
            for i in range(28)
        )
        + " }"
    )
    assert cost.ANONYMOUS.nodes < estimate(middle) < cost.SIGNED_IN.nodes
    assert api.error(middle)["extensions"]["code"] == "QUERY_TOO_COSTLY"
    token = api.user("alice")
    assert api.gql(middle, token=token)["a0"]["edges"] == []


def series_document(samples: int) -> dict[str, Any]:
    return {
        "upload_id": "long-series",
        "object_instance": {"maker": "lab", "common_name": "cup", "category": "cup"},
        "setup": [{"type": "sensor", "name": "mic"}],
        "sensor_outputs": [{"sensor": "mic", "quantity": "pressure", "values": [0.5] * samples}],
        "estimates": [{"property": "mass", "elements": [{"mean": 10.0, "std": 1.0, "unit": "g"}]}],
    }


@pytest.mark.parametrize("bare_store", ["sqlite", "neo4j"], indirect=True)
def test_series_samples_are_metered_against_the_budget(api: Api) -> None:
    api.user("lab")
    assert api.store.write_measurement(series_document(300_000), "lab").created
    mid = api.gql("{ measurements(first: 1) { edges { node { id } } } }")["measurements"]
    measurement = mid["edges"][0]["node"]["id"]
    # three copies: 900,000 samples, within the anonymous budget of 1,000,000
    three = (
        "query($id: ID!) { "
        + " ".join(f"m{i}: measurement(id: $id) {{ sensorOutputs {{ values }} }}" for i in range(3))
        + " }"
    )
    data = api.gql(three, {"id": measurement})
    assert len(data["m2"]["sensorOutputs"][0]["values"]) == 300_000
    four = (
        "query($id: ID!) { "
        + " ".join(f"m{i}: measurement(id: $id) {{ sensorOutputs {{ values }} }}" for i in range(4))
        + " }"
    )
    status, body = api.post(four, {"id": measurement})
    assert status == 200
    codes = {e["extensions"]["code"] for e in body["errors"]}
    assert codes == {"QUERY_TOO_COSTLY"}
    assert "series samples" in body["errors"][0]["message"]


@pytest.mark.parametrize("bare_store", ["sqlite"], indirect=True)
def test_an_expensive_query_stops_at_the_time_limit(bare_store: GraphStore) -> None:
    query = (
        "{ measurements(first: 500) { edges { node { id uploadId created"
        " estimates { property { name } } } } } }"
    )
    assert estimate(query) > cost.INLINE_MAX
    bare_store.create_user("lab", "lab@example.org", "Lab")
    bare_store.write_measurements(
        [UploadItem(series_document(3) | {"upload_id": f"m{i}"}) for i in range(300)], "lab"
    )
    for api in make_api(bare_store, max_query_seconds=1e-6):
        stopped = api.error(query)
        assert stopped["extensions"]["code"] == "QUERY_TIMEOUT"
        assert "stopped" in stopped["message"]
        # a cheap query runs as always
        assert api.gql("{ __typename }")["__typename"] == "Query"
    for api in make_api(bare_store):
        # the same query with the default limit runs in a worker thread, and in time
        assert len(api.gql(query)["measurements"]["edges"]) == 300


@pytest.mark.parametrize("bare_store", ["sqlite"], indirect=True)
def test_a_response_over_the_byte_limit_is_replaced_by_an_error(bare_store: GraphStore) -> None:
    from ipalm.priors.seed import seed_reference_data

    seed_reference_data(bare_store)
    for api in make_api(bare_store, max_response_bytes=2_000):
        status, body = api.post("{ categories { name parents { name } } }")
        assert status == 200 and "data" not in body
        (error,) = body["errors"]
        assert error["extensions"] == {"code": "RESPONSE_TOO_LARGE", "limit": 2_000}
        assert api.gql("{ __typename }")["__typename"] == "Query"


OFF_LOOP_PAGE = """query($first: Int, $after: String) { measurements(first: $first, after: $after) {
  pageInfo { hasNextPage endCursor }
  edges { cursor node { id uploadId created objectInstance { id commonName }
    setup { elements { name type } }
    estimates { __typename property { name }
      ... on CategoricalEstimate { probabilities { label p } }
      ... on ContinuousEstimate { elements { name mean std unit } } } } } } }"""


def fill_legacy(store: GraphStore, count: int) -> None:
    store.create_user("lab", "lab@example.org", "Lab")
    docs = [legacy_shaped_document(i, object_count=20, seed=3) for i in range(count)]
    store.write_measurements([UploadItem(d, sample_files(d)) for d in docs], "lab")


@pytest.mark.parametrize("bare_store", ["sqlite"], indirect=True)
def test_a_costly_page_answers_what_cheap_pages_answer(bare_store: GraphStore) -> None:
    # the costly page runs on a background loop, which encodes its data there; the cheap
    # pages run on the event loop and are encoded there
    assert estimate(OFF_LOOP_PAGE, {"first": 40}) > cost.INLINE_MAX
    assert estimate(OFF_LOOP_PAGE, {"first": 2}) <= cost.INLINE_MAX
    fill_legacy(bare_store, 40)
    for api in make_api(bare_store, response_cache_bytes=0):
        whole = api.gql(OFF_LOOP_PAGE, {"first": 40})["measurements"]
        edges: list[dict[str, Any]] = []
        after = None
        while True:
            page = api.gql(OFF_LOOP_PAGE, {"first": 2, "after": after})["measurements"]
            edges += page["edges"]
            if not page["pageInfo"]["hasNextPage"]:
                break
            after = page["pageInfo"]["endCursor"]
        assert len(whole["edges"]) == 40
        assert whole["edges"] == edges
        assert any(e["node"]["estimates"] for e in edges)


@pytest.mark.parametrize("bare_store", ["sqlite"], indirect=True)
def test_a_costly_response_over_the_byte_limit_is_replaced_by_an_error(
    bare_store: GraphStore,
) -> None:
    fill_legacy(bare_store, 60)
    for api in make_api(bare_store, max_response_bytes=20_000, response_cache_bytes=0):
        status, body = api.post(OFF_LOOP_PAGE, {"first": 60})
        assert status == 200 and "data" not in body
        (error,) = body["errors"]
        assert error["extensions"] == {"code": "RESPONSE_TOO_LARGE", "limit": 20_000}
        small = api.gql(OFF_LOOP_PAGE, {"first": 1})
        assert len(small["measurements"]["edges"]) == 1
