"""Names users give are NFC and hold no control or invisible characters (both backends)."""

from __future__ import annotations

import copy
from collections.abc import Iterator
from typing import Any

import pytest

from ipalm.graph.errors import DocumentError
from ipalm.graph.model import AlgorithmRecord, GraspProposalInput
from ipalm.graph.store import GraphStore
from tests.api_client import UPLOAD, Api
from tests.hardening_docs import document
from tests.schema.test_api import make_api

REFUSED = {
    "nul": "\x00",
    "esc": "\x1b",
    "newline": "\n",
    "zero-width-space": "\u200b",
    "zero-width-joiner": "\u200d",
    "bom": "\ufeff",
    "right-to-left-override": "\u202e",
    "soft-hyphen": "\u00ad",
    "line-separator": "\u2028",
    "hangul-filler": "\u3164",
}

#: (path in the document as keys, the field path reported)
FIELDS: list[tuple[list[str | int], str]] = [
    (["object_instance", "category"], "object_instance.category"),
    (["object_instance", "common_name"], "object_instance.common_name"),
    (["object_instance", "dataset_id"], "object_instance.dataset_id"),
    (["setup", 0, "name"], "setup[0].name"),
    (["setup", 0, "type"], "setup[0].type"),
    (["estimates", 0, "property"], "estimates[0].property"),
    (["estimates", 0, "elements", 0, "unit"], "estimates[0].elements[0].unit"),
    (["estimates", 1, "probabilities", 0, "label"], "estimates[1].probabilities[0].label"),
]


def with_labels() -> dict[str, Any]:
    doc = document()
    doc["estimates"].append(
        {"property": "material", "probabilities": [{"label": "ceramic", "p": 1.0}]}
    )
    return doc


def put(doc: dict[str, Any], path: list[str | int], value: str) -> dict[str, Any]:
    doc = copy.deepcopy(doc)
    node: Any = doc
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = f"m{value}ug" if path[-1] != "unit" else f"k{value}g"
    return doc


@pytest.mark.parametrize("char", list(REFUSED.values()), ids=list(REFUSED))
@pytest.mark.parametrize(("path", "field"), FIELDS, ids=[f for _, f in FIELDS])
def test_a_name_with_a_control_or_invisible_character_is_refused(
    store: GraphStore, path: list[str | int], field: str, char: str
) -> None:
    before = store.counts()
    with pytest.raises(DocumentError) as caught:
        store.write_measurement(put(with_labels(), path, char), "alice")
    assert [e.path for e in caught.value.errors] == [field]
    assert f"U+{ord(char):04X}" in caught.value.errors[0].message
    assert store.counts() == before


def test_names_are_stored_in_nfc(store: GraphStore) -> None:
    decomposed = document()
    decomposed["object_instance"]["category"] = "cafe\u0301 cup"
    decomposed["object_instance"]["common_name"] = "cafe\u0301"
    store.write_measurement(decomposed, "alice")
    composed = document(upload_id="composed")
    composed["object_instance"]["category"] = "caf\u00e9 cup"
    composed["object_instance"]["common_name"] = "caf\u00e9"
    result = store.write_measurement(composed, "alice")
    (record,) = store.list_measurements().items[:1]
    assert record.object_instance.category == "caf\u00e9 cup"
    assert record.object_instance.common_name == "caf\u00e9"
    assert [c.name for c in store.categories() if c.name.startswith("caf")] == ["caf\u00e9 cup"]
    assert result.warnings == ()


def test_upsert_object_instance_refuses_an_invisible_name(store: GraphStore) -> None:
    with pytest.raises(DocumentError) as caught:
        store.upsert_object_instance({"maker": "CTU", "common_name": "sp\ufeffonge"}, "alice")
    assert [e.path for e in caught.value.errors] == ["object_instance.common_name"]
    assert store.counts()["objectInstances"] == 0


def test_a_grasp_proposals_gripper_and_score_names_are_checked(store: GraphStore) -> None:
    (obj, _, _) = store.upsert_object_instance({"maker": "CTU", "common_name": "sponge"}, "alice")
    proposal = GraspProposalInput(
        translation=(0.0, 0.0, 0.1),
        rotation=(0.0, 0.0, 0.0, 1.0),
        width=0.05,
        approach=(0.0, 0.0, -1.0),
        score=0.5,
        scores={"geo\x00metric": 0.5},
        algorithm=AlgorithmRecord("https://example.org/grasps", "1"),
    )
    with pytest.raises(DocumentError) as caught:
        store.write_grasp_proposals(obj.id, "robotiq\u200b2f85", [proposal], "alice")
    assert [e.path for e in caught.value.errors] == ["gripper", "proposals[0].scores"]
    assert store.counts()["graspProposals"] == 0


@pytest.mark.parametrize(
    ("username", "organization", "field"),
    [("al\x00ice", "CTU", "username"), ("alice2", "C\u200bTU", "organization")],
)
def test_the_store_refuses_a_bad_username_or_organization(
    bare_store: GraphStore, username: str, organization: str, field: str
) -> None:
    bare_store.setup()
    with pytest.raises(DocumentError) as caught:
        bare_store.create_user(username, "x@example.org", organization)
    assert [e.path for e in caught.value.errors] == [field]
    assert bare_store.get_user(username) is None


@pytest.fixture
def api(bare_store: GraphStore) -> Iterator[Api]:
    bare_store.setup()
    yield from make_api(bare_store)


REGISTER = """mutation($input: RegisterInput!) { register(input: $input) { username } }"""


def test_register_refuses_an_invisible_organization(api: Api) -> None:
    variables = {
        "input": {
            "username": "dora",
            "email": "dora@example.org",
            "organization": "C\x1bTU",
            "password": "a long enough passphrase",
        }
    }
    error = api.error(REGISTER, variables)
    assert error["extensions"]["code"] == "BAD_USER_INPUT"
    assert [f["path"] for f in error["extensions"]["fields"]] == ["input.organization"]
    assert api.store.get_user("dora") is None


def test_no_look_alike_category_reaches_the_categories_page(api: Api) -> None:
    token = api.user("alice")
    doc = document()
    doc["object_instance"]["category"] = "\x00m\u200bug"
    error = api.error(UPLOAD, {"document": doc}, token)
    assert [f["path"] for f in error["extensions"]["fields"]] == ["object_instance.category"]
    page = api.client.get("/categories")
    assert page.status_code == 200
    assert "\x00" not in page.text and "\u200b" not in page.text
