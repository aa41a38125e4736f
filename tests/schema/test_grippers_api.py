"""The gripper registry through the real ASGI app, on both backends."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest

from ipalm.graph.store import GraphStore
from tests.api_client import Api
from tests.schema.test_api import make_api


@pytest.fixture
def api(bare_store: GraphStore) -> Iterator[Api]:
    yield from make_api(bare_store)


FIELDS = """name displayName stroke padWidth padHeight fingerDepth palmSize minForce maxForce
  continuousForce holdingForce padFriction sources builtin owner { username }"""
LIST = "{ grippers { " + FIELDS + " } }"
ONE = "query($n: String!) { gripper(name: $n) { " + FIELDS + " } }"
UPSERT = (
    "mutation($i: GripperInput!) { upsertGripper(input: $i) { created gripper { "
    + FIELDS
    + " } } }"
)


def lab_jaw(**changes: Any) -> dict[str, Any]:
    values: dict[str, Any] = {
        "name": "lab_jaw",
        "displayName": "Our jaw",
        "stroke": 0.1,
        "padWidth": 0.02,
        "padHeight": 0.03,
        "fingerDepth": 0.05,
        "palmSize": [0.08, 0.16, 0.06],
        "maxForce": 80.0,
        "padFriction": 0.6,
        "sources": {"stroke": "measured with calipers"},
    }
    values.update(changes)
    return values


def test_the_builtin_grippers_are_listed_with_their_sources(api: Api) -> None:
    found = api.gql(LIST)["grippers"]
    assert [g["name"] for g in found] == ["franka_hand", "robotiq_2f140", "robotiq_2f85"]
    franka = found[0]
    assert (franka["stroke"], franka["continuousForce"], franka["holdingForce"]) == (0.08, 70, 70)
    assert franka["builtin"] and franka["owner"] is None
    assert "datasheet" in franka["sources"]["stroke"]
    assert api.gql(ONE, {"n": "robotiq_2f140"})["gripper"]["stroke"] == 0.14
    assert api.gql(ONE, {"n": "nope"})["gripper"] is None


def test_upsert_gripper_by_its_owner_or_an_admin(api: Api) -> None:
    alice = api.user("alice")
    bob = api.user("bob")
    root = api.user("root", admin=True)
    assert api.error(UPSERT, {"i": lab_jaw()})["extensions"]["code"] == "UNAUTHENTICATED"
    made = api.gql(UPSERT, {"i": lab_jaw()}, alice)["upsertGripper"]
    assert made["created"] and made["gripper"]["owner"] == {"username": "alice"}
    assert made["gripper"]["sources"] == {"stroke": "measured with calipers"}
    assert api.error(UPSERT, {"i": lab_jaw(stroke=0.2)}, bob)["extensions"]["code"] == "FORBIDDEN"
    changed = api.gql(UPSERT, {"i": lab_jaw(stroke=0.12)}, root)["upsertGripper"]
    assert not changed["created"] and changed["gripper"]["stroke"] == 0.12
    assert api.gql(ONE, {"n": "lab_jaw"})["gripper"]["stroke"] == 0.12
    franka = {**lab_jaw(), "name": "franka_hand"}
    assert api.error(UPSERT, {"i": franka}, alice)["extensions"]["code"] == "FORBIDDEN"
    assert len(api.gql(LIST)["grippers"]) == 4


@pytest.mark.parametrize(
    ("changes", "path"),
    [
        ({"stroke": -0.1}, "input.stroke"),
        ({"fingerDepth": 0.01}, "input.fingerDepth"),
        ({"palmSize": [0.1]}, "input.palmSize"),
        ({"name": "Bad Name"}, "input.name"),
        ({"minForce": 500.0}, "input.minForce"),
    ],
)
def test_a_bad_gripper_is_bad_user_input_naming_the_field(
    api: Api, changes: dict[str, Any], path: str
) -> None:
    alice = api.user("alice")
    before = api.store.digest()
    error = api.error(UPSERT, {"i": lab_jaw(**changes)}, alice)
    assert error["extensions"]["code"] == "BAD_USER_INPUT"
    assert path in [f["path"] for f in error["extensions"]["fields"]], error
    assert api.store.digest() == before
