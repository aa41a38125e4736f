"""Documents and mutations take an object's or a measurement's id as the store id or as the
API's global ID of the right type, and refuse a global ID of another type with its path."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from ipalm.graph.errors import DocumentError
from ipalm.graph.store import GraphStore
from ipalm.schema.ids import to_global_id
from tests.api_client import UPLOAD, Api
from tests.hardening_docs import document
from tests.schema.test_api import SAME, UPSERT, make_api

DELETE = "mutation($id: ID!) { deleteMeasurement(id: $id) { id deleted } }"
OBJECT_OF = "query($id: ID!) { measurement(id: $id) { objectInstance { id } } }"


@pytest.fixture
def api(bare_store: GraphStore) -> Iterator[Api]:
    bare_store.setup()
    yield from make_api(bare_store)


def test_a_document_names_its_object_by_either_id(api: Api) -> None:
    token = api.user("alice")
    first = api.gql(UPLOAD, {"document": document()}, token)["uploadMeasurement"]
    object_gid = api.gql(OBJECT_OF, {"id": first["measurement"]["id"]})["measurement"][
        "objectInstance"
    ]["id"]
    raw = api.store.list_object_instances().items[0].id
    assert object_gid == to_global_id("ObjectInstance", raw)
    for i, given in enumerate([object_gid, raw]):
        doc = document(upload_id=f"by-id-{i}", object_instance={"id": given})
        result = api.gql(UPLOAD, {"document": doc}, token)["uploadMeasurement"]
        assert result["accepted"] is True
        found = api.gql(OBJECT_OF, {"id": result["measurement"]["id"]})["measurement"]
        assert found["objectInstance"]["id"] == object_gid
    assert api.store.counts()["objectInstances"] == 1


def test_a_document_refuses_the_global_id_of_another_type(api: Api) -> None:
    token = api.user("alice")
    first = api.gql(UPLOAD, {"document": document()}, token)["uploadMeasurement"]
    before = api.store.digest()
    doc = document(upload_id="wrong", object_instance={"id": first["measurement"]["id"]})
    error = api.error(UPLOAD, {"document": doc}, token)
    assert error["extensions"]["code"] == "BAD_USER_INPUT"
    (field,) = error["extensions"]["fields"]
    assert field["path"] == "object_instance.id"
    assert "Measurement" in field["message"] and "ObjectInstance" in field["message"]
    assert api.store.digest() == before


def test_upsert_object_instance_takes_its_global_id(api: Api) -> None:
    token = api.user("alice")
    made = api.gql(UPSERT, {"input": {"maker": "CTU", "common_name": "sponge"}}, token)
    gid = made["upsertObjectInstance"]["objectInstance"]["id"]
    again = api.gql(UPSERT, {"input": {"id": gid}}, token)["upsertObjectInstance"]
    assert again["created"] is False and again["objectInstance"]["id"] == gid
    wrong = api.error(UPSERT, {"input": {"id": to_global_id("Setup", "x")}}, token)
    assert [f["path"] for f in wrong["extensions"]["fields"]] == ["object_instance.id"]


def test_the_store_takes_either_id_in_a_document(store: GraphStore) -> None:
    record, _, _ = store.upsert_object_instance({"maker": "CTU", "common_name": "sponge"}, "alice")
    gid = to_global_id("ObjectInstance", record.id)
    result = store.write_measurement(document(object_instance={"id": gid}), "alice")
    (stored,) = store.get_measurements([result.measurement_id])
    assert stored is not None and stored.object_instance.id == record.id
    with pytest.raises(DocumentError) as caught:
        store.write_measurement(
            document(upload_id="x", object_instance={"id": to_global_id("User", "alice")}),
            "alice",
        )
    assert [e.path for e in caught.value.errors] == ["object_instance.id"]


def test_mutations_take_store_ids_and_refuse_other_types(api: Api) -> None:
    token = api.user("alice")
    first = api.gql(UPLOAD, {"document": document()}, token)["uploadMeasurement"]
    gid = first["measurement"]["id"]
    raw = api.store.list_measurements().items[0].id
    wrong = api.error(DELETE, {"id": to_global_id("ObjectInstance", raw)}, token)
    assert wrong["extensions"]["code"] == "BAD_USER_INPUT"
    assert [f["path"] for f in wrong["extensions"]["fields"]] == ["id"]
    mine = api.gql(UPSERT, {"input": {"maker": "CTU", "common_name": "sponge"}}, token)
    other = api.store.list_object_instances().items
    raws = sorted(o.id for o in other)
    assert mine["upsertObjectInstance"]["created"] is True
    linked = api.gql(SAME, {"a": raws[0], "b": raws[1]}, token)["markSameObject"]
    assert sorted(o["commonName"] for o in linked) == ["a mug", "sponge"]
    deleted = api.gql(DELETE, {"id": raw}, token)["deleteMeasurement"]
    assert deleted == {"id": gid, "deleted": True}
    assert api.store.counts()["measurements"] == 0


def test_every_id_argument_takes_the_store_id_the_pages_show(api: Api) -> None:
    """Issue 22: pages show store ids; every ID argument takes them as well as global IDs."""
    from ipalm.graph.model import GraspProposalInput

    token = api.user("alice")
    api.store.upsert_material("ceramic")
    api.gql(UPLOAD, {"document": document()}, token)
    (m,) = api.store.list_measurements().items
    obj, setup = m.object_instance.id, m.setup.id
    (proposal,) = api.store.write_grasp_proposals(
        obj,
        "robotiq_2f85",
        [GraspProposalInput((0.0, 0.0, 0.1), (0.0, 0.0, 0.0, 1.0), 0.04, (0.0, 0.0, -1.0), 0.5)],
        "alice",
    )
    queries = [
        ("query($id: ID!) { objectInstance(id: $id) { id } }", obj, "ObjectInstance"),
        ("query($id: ID!) { measurement(id: $id) { id } }", m.id, "Measurement"),
        ("query($id: ID!) { node(id: $id) { id } }", obj, "ObjectInstance"),
        ("query($id: ID!) { node(id: $id) { id } }", m.id, "Measurement"),
        ("query($id: ID!) { node(id: $id) { id } }", setup, "Setup"),
        (
            'query($id: ID!) { belief(objectInstance: $id, property: "mass")'
            " { measurementCount } }",
            obj,
            "ObjectInstance",
        ),
        (
            "query($id: ID!) { graspProposals(objectInstance: $id) { totalCount } }",
            obj,
            "ObjectInstance",
        ),
        (
            "query($id: ID!) { measurements(filter: {objectInstance: $id}) { totalCount } }",
            obj,
            "ObjectInstance",
        ),
        (
            'query($id: ID!) { materialPrior(material: "ceramic", property: "density",'
            " setup: $id) { instanceCount } }",
            setup,
            "Setup",
        ),
    ]
    for query, raw, type_name in queries:
        by_raw = api.gql(query, {"id": raw})
        by_global = api.gql(query, {"id": to_global_id(type_name, raw)})
        assert by_raw == by_global, query
        assert "null" not in str(by_raw.values()), (query, by_raw)
    assert api.gql("query($id: ID!) { node(id: $id) { id } }", {"id": m.id})["node"] == {
        "id": to_global_id("Measurement", m.id)
    }
    assert (
        api.gql(
            "query($id: ID!) { measurements(filter: {objectInstance: $id}) { totalCount } }",
            {"id": obj},
        )["measurements"]["totalCount"]
        == 1
    )
    outcome = api.gql(
        "mutation($p: ID!, $m: ID) { recordGraspOutcome(proposal: $p, success: true,"
        " measurement: $m) { id } }",
        {"p": proposal.id, "m": m.id},
        token,
    )["recordGraspOutcome"]
    assert outcome == {"id": to_global_id("GraspProposal", proposal.id)}


def test_a_value_that_is_no_kind_of_id_names_its_argument(api: Api) -> None:
    error = api.error('{ node(id: "garbage") { id } }')
    assert error["extensions"]["code"] == "BAD_USER_INPUT"
    assert error["extensions"]["fields"][0]["path"] == "id"
    assert "store id" in error["extensions"]["fields"][0]["message"]
    missing = api.gql('{ node(id: "0123456789abcdef0123456789ab") { id } }')
    assert missing == {"node": None}
    wrong = api.error(
        'query($id: ID!) { belief(objectInstance: $id, property: "mass") { instanceCount } }',
        {"id": to_global_id("Measurement", "0123456789abcdef0123456789ab")},
    )
    assert [f["path"] for f in wrong["extensions"]["fields"]] == ["objectInstance"]
