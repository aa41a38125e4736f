"""One cap, ±MAX_MAGNITUDE, for every number the API takes: documents' free-form objects,
grasp proposals and outcomes, GraphQL arguments (both backends)."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest

from ipalm.graph.documents import MAX_MAGNITUDE
from ipalm.graph.errors import DocumentError
from ipalm.graph.model import GraspOutcome
from ipalm.graph.store import GraphStore
from ipalm.schema.ids import to_global_id
from tests.api_client import Api
from tests.graph.test_grasp_proposals import RECORD, proposal
from tests.hardening_docs import document
from tests.schema.test_api import make_api

TOO_LARGE = [1e308, -1.5e100, 10**400]


@pytest.fixture
def api(bare_store: GraphStore) -> Iterator[Api]:
    bare_store.setup()
    yield from make_api(bare_store)


def sponge(store: GraphStore) -> str:
    record, _, _ = store.upsert_object_instance({"maker": "CTU", "common_name": "sponge"}, "alice")
    return record.id


@pytest.mark.parametrize("value", TOO_LARGE, ids=["1e308", "-1.5e100", "10**400"])
def test_recorded_lifted_height_beyond_the_cap_names_its_argument(api: Api, value: Any) -> None:
    alice = api.user("alice")
    (g,) = api.store.write_grasp_proposals(sponge(api.store), "a", [proposal(0.9)], "alice")
    before = api.store.digest()
    variables = {"p": to_global_id("GraspProposal", g.id), "s": True, "h": value}
    error = api.error(RECORD, variables, alice)
    assert error["extensions"]["code"] == "BAD_USER_INPUT", error
    if isinstance(value, float):  # an int beyond 2**53 is refused by GraphQL's Float itself
        assert [f["path"] for f in error["extensions"]["fields"]] == ["liftedHeight"]
    assert api.store.digest() == before


def test_a_lifted_height_at_the_cap_is_stored(api: Api) -> None:
    alice = api.user("alice")
    (g,) = api.store.write_grasp_proposals(sponge(api.store), "a", [proposal(0.9)], "alice")
    variables = {"p": to_global_id("GraspProposal", g.id), "s": False, "h": -MAX_MAGNITUDE}
    done = api.gql(RECORD, variables, alice)["recordGraspOutcome"]
    assert done["outcome"]["liftedHeight"] == -MAX_MAGNITUDE


def test_the_store_caps_outcomes_and_proposals(store: GraphStore) -> None:
    oid = sponge(store)
    (g,) = store.write_grasp_proposals(oid, "a", [proposal(0.9)], "alice")
    with pytest.raises(DocumentError) as caught:
        store.record_grasp_outcome(g.id, GraspOutcome(True, 1e308), None, "alice")
    assert [e.path for e in caught.value.errors] == ["outcome.lifted_height"]
    big = proposal(0.5, width=1e101, scores={"geometric": -1e300}, assumed_properties={"m": 1e200})
    with pytest.raises(DocumentError) as caught:
        store.write_grasp_proposals(oid, "a", [big], "alice")
    assert [e.path for e in caught.value.errors] == [
        "proposals[0].width",
        "proposals[0].scores.geometric",
        "proposals[0].assumed_properties.m",
    ]
    assert store.counts()["graspProposals"] == 1
    assert store.get_grasp_proposals([g.id])[0].outcome is None  # type: ignore[union-attr]


@pytest.mark.parametrize("value", TOO_LARGE, ids=["1e308", "-1.5e100", "10**400"])
def test_numbers_in_free_form_objects_are_capped(store: GraphStore, value: Any) -> None:
    doc = document()
    doc["object_instance"]["other"] = {"volume": {"ml": [1, value]}}
    doc["setup"][0]["parameters"] = {"gain": value}
    doc["estimates"][0]["other"] = {"n": value}
    with pytest.raises(DocumentError) as caught:
        store.write_measurement(doc, "alice")
    assert sorted(e.path for e in caught.value.errors) == [
        "estimates[0].other.n",
        "object_instance.other.volume.ml[1]",
        "setup[0].parameters.gain",
    ]
    assert all("1e+100" in e.message for e in caught.value.errors)
    assert store.counts()["measurements"] == 0
