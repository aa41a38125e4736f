"""The synchronous fast path answers exactly as graphql-core does, and is actually taken."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest
from strawberry.schema.schema import StrawberryGraphQLCoreExecutionContext

import ipalm.schema.schema as schema_module
from ipalm.graph.store import GraphStore, UploadItem
from ipalm.schema.fastpath import FastExecutionContext
from ipalm.schema.ids import to_global_id
from tests.api_client import Api
from tests.samples import legacy_shaped_document, sample_files
from tests.schema.test_api import make_api

PAGE = """query($after: String) { measurements(first: 20, after: $after) {
  pageInfo { hasNextPage endCursor }
  edges { cursor node { id uploadId method createdAt: created groundTruth
    objectInstance { id commonName datasetId category { name } file { url } }
    setup { id elements { type name } }
    objectPose { translation rotation } gripperPose { translation rotation }
    grasp { grasped translation }
    estimates { __typename id property { name kind unit labelKind }
      ... on ContinuousEstimate { elements { name mean std unit inputUnit } }
      ... on CategoricalEstimate { probabilities { label kind p } } }
    sensorOutputs { __typename id sensor { name type } quantity unit length file { url } }
    ...more } } } }
fragment more on Measurement { image { url } again: method }"""

WITH_VALUES = """query($id: ID!) { measurement(id: $id) {
  a: sensorOutputs { values length } b: sensorOutputs { values } } }"""

CONDITIONAL = """query($id: ID!, $with: Boolean!) { measurement(id: $id) {
  id estimates @include(if: $with) { property { name } } method @skip(if: $with) } }"""

#: A selection with an async field (the owner, read by a DataLoader) inside the subtree.
MIXED = """{ measurements(first: 5) { edges { node { id owner { username } setup { id } } } } }"""


#: Samples of the long series: three of them are within the anonymous budget, five are not.
LONG = 300_000


def fill(store: GraphStore, count: int) -> list[str]:
    """``count`` 2022-shaped uploads by ``alice`` (the fourth has three raw series of 183
    samples), then one with a series of ``LONG`` samples; their global measurement ids."""
    docs = [legacy_shaped_document(i, object_count=10, seed=1) for i in range(count)]
    docs.append(
        {
            "upload_id": "long-series",
            "object_instance": {"maker": "lab", "common_name": "microphone test"},
            "setup": [{"type": "sensor", "name": "mic"}],
            "sensor_outputs": [{"sensor": "mic", "quantity": "pressure", "values": [0.5] * LONG}],
            "estimates": [
                {"property": "mass", "elements": [{"mean": 1.0, "std": 0.1, "unit": "g"}]}
            ],
        }
    )
    written = store.write_measurements([UploadItem(d, sample_files(d)) for d in docs], "alice")
    assert all(w.created for w in written)
    return [to_global_id("Measurement", str(w.measurement_id)) for w in written]


@pytest.fixture
def both(
    store: GraphStore, monkeypatch: pytest.MonkeyPatch
) -> Iterator[tuple[Api, Api, list[str]]]:
    """An app with the fast path and one leaving every field to graphql-core, on one store."""
    ids = fill(store, 30)
    fast_apps = make_api(store)
    fast = next(fast_apps)
    monkeypatch.setattr(
        schema_module, "FastExecutionContext", StrawberryGraphQLCoreExecutionContext
    )
    plain_apps = make_api(store)
    plain = next(plain_apps)
    yield fast, plain, ids
    for apps in (fast_apps, plain_apps):
        for _ in apps:
            pass


def same(fast: Api, plain: Api, query: str, variables: dict[str, Any] | None = None) -> Any:
    """The one answer both apps give to ``query``."""
    answers = [api.post(query, variables) for api in (fast, plain)]
    assert answers[0] == answers[1]
    return answers[0][1]


def test_the_answers_are_the_same(both: tuple[Api, Api, list[str]]) -> None:
    fast, plain, ids = both
    first = same(fast, plain, PAGE)
    page = first["data"]["measurements"]
    assert len(page["edges"]) == 20 and page["pageInfo"]["hasNextPage"]
    kinds = {e["__typename"] for edge in page["edges"] for e in edge["node"]["estimates"]}
    assert kinds == {"ContinuousEstimate", "CategoricalEstimate"}
    same(fast, plain, PAGE, {"after": page["pageInfo"]["endCursor"]})
    values = same(fast, plain, WITH_VALUES, {"id": ids[3]})["data"]["measurement"]
    assert [len(o["values"]) for o in values["a"]] == [183, 183, 183]
    assert values["a"] == [{**o, "length": 183} for o in values["b"]]
    same(fast, plain, MIXED)


def test_variables_that_decide_the_selection_are_honoured(
    both: tuple[Api, Api, list[str]],
) -> None:
    fast, plain, ids = both
    shown = same(fast, plain, CONDITIONAL, {"id": ids[1], "with": True})["data"]["measurement"]
    hidden = same(fast, plain, CONDITIONAL, {"id": ids[1], "with": False})["data"]["measurement"]
    assert "estimates" in shown and "method" not in shown
    assert "estimates" not in hidden and "method" in hidden
    again = same(fast, plain, CONDITIONAL, {"id": ids[1], "with": True})["data"]["measurement"]
    assert again == shown


def test_an_error_inside_a_subtree_is_reported_as_graphql_core_reports_it(
    both: tuple[Api, Api, list[str]],
) -> None:
    fast, plain, ids = both

    def aliased(times: int) -> str:
        fields = " ".join(
            f"m{i}: measurement(id: $id) {{ id sensorOutputs {{ length values }} }}"
            for i in range(times)
        )
        return "query($id: ID!) { " + fields + " }"

    within = same(fast, plain, aliased(3), {"id": ids[-1]})  # 900,000 samples: in budget
    assert "errors" not in within
    assert [len(within["data"][f"m{i}"]["sensorOutputs"][0]["values"]) for i in range(3)] == [
        LONG
    ] * 3
    # the fourth series passes the anonymous budget of 1,000,000 samples: the meter raises
    # inside the subtree the fast path is completing, which graphql-core completes again
    over = same(fast, plain, aliased(5), {"id": ids[-1]})
    assert [(e["extensions"]["code"], e["path"]) for e in over["errors"]] == [
        ("QUERY_TOO_COSTLY", [f"m{i}", "sensorOutputs", 0, "values"]) for i in (3, 4)
    ]
    assert over["data"]["m3"]["sensorOutputs"][0] == {"length": LONG, "values": None}
    assert len(over["data"]["m2"]["sensorOutputs"][0]["values"]) == LONG


def test_the_fast_path_completes_the_page_without_graphql_core_per_field(
    both: tuple[Api, Api, list[str]], monkeypatch: pytest.MonkeyPatch
) -> None:
    fast, _plain, _ids = both
    calls = {"fields": 0}
    original = FastExecutionContext.execute_field

    def counted(self: Any, *args: Any, **kwargs: Any) -> Any:
        calls["fields"] += 1
        return original(self, *args, **kwargs)

    monkeypatch.setattr(FastExecutionContext, "execute_field", counted)
    fast.gql(PAGE)
    assert calls["fields"] <= 2  # the root field; everything below by the plan
    calls["fields"] = 0
    data = fast.gql(MIXED)
    assert len(data["measurements"]["edges"]) == 5
    # the async owner field needs graphql-core: the edges and nodes go through it, the setup
    # subtrees still by plans
    assert 5 * 3 <= calls["fields"] <= 5 * 6 + 5
