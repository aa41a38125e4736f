"""The gripper registry in the store, on both backends: seeded, upserted, owner-checked."""

from __future__ import annotations

from typing import Any

import pytest

from ipalm.graph.errors import DocumentError, Forbidden
from ipalm.graph.grippers import builtin_grippers, parse_gripper
from ipalm.graph.store import GraphStore


def spec(**changes: Any) -> dict[str, Any]:
    values: dict[str, Any] = {
        "name": "lab_jaw",
        "display_name": "Our lab's jaw",
        "stroke_m": 0.1,
        "pad_width_m": 0.02,
        "pad_height_m": 0.03,
        "finger_depth_m": 0.05,
        "palm_size_m": [0.08, 0.16, 0.06],
        "min_force_n": 5.0,
        "max_force_n": 80.0,
        "pad_friction": 0.6,
        "sources": {"stroke_m": "measured with calipers"},
    }
    values.update(changes)
    return values


def test_builtin_grippers_carry_their_datasheet_values_and_sources() -> None:
    by_name = {g.name: g for g in builtin_grippers()}
    assert set(by_name) == {"robotiq_2f85", "robotiq_2f140", "franka_hand"}
    assert by_name["robotiq_2f85"].stroke_m == 0.085
    assert (by_name["robotiq_2f85"].min_force_n, by_name["robotiq_2f85"].max_force_n) == (20, 235)
    assert by_name["robotiq_2f140"].stroke_m == 0.14
    assert (by_name["robotiq_2f140"].min_force_n, by_name["robotiq_2f140"].max_force_n) == (
        10,
        125,
    )
    franka = by_name["franka_hand"]
    assert (franka.stroke_m, franka.continuous_force_n, franka.max_force_n) == (0.08, 70, 140)
    assert franka.holding_force_n == 70
    for g in by_name.values():
        # every value has a source, and the guessed ones say so
        assert {"stroke_m", "max_force_n", "pad_width_m", "pad_friction"} <= set(g.sources)
        assert g.sources["pad_width_m"].startswith("approximate")
        assert not g.sources["stroke_m"].startswith("approximate")


def test_a_new_store_holds_the_builtin_grippers_without_owner(store: GraphStore) -> None:
    found = store.grippers()
    assert [g.name for g in found] == ["franka_hand", "robotiq_2f140", "robotiq_2f85"]
    assert all(g.builtin and g.owner is None for g in found)
    assert store.gripper("robotiq_2f85") == found[2]
    assert store.gripper("no_such_gripper") is None
    assert store.counts()["grippers"] == 3
    store.setup()  # idempotent
    assert len(store.grippers()) == 3


def test_upsert_creates_then_only_its_owner_or_an_admin_changes_it(store: GraphStore) -> None:
    store.create_user("bob", "bob@example.org", "CTU")
    store.create_user("root", "root@example.org", "CTU", is_admin=True)
    record, created = store.upsert_gripper(parse_gripper(spec()), "alice")
    assert created and record.owner == "alice" and not record.builtin
    assert record.spec.stroke_m == 0.1
    assert store.gripper("lab_jaw") == record

    changed, created = store.upsert_gripper(parse_gripper(spec(stroke_m=0.11)), "alice")
    assert not created and changed.spec.stroke_m == 0.11 and changed.owner == "alice"
    assert changed.created == record.created and changed.updated >= record.updated

    with pytest.raises(Forbidden, match="owner or an admin"):
        store.upsert_gripper(parse_gripper(spec(stroke_m=0.2)), "bob")
    assert store.gripper("lab_jaw").spec.stroke_m == 0.11  # type: ignore[union-attr]

    by_admin, _ = store.upsert_gripper(parse_gripper(spec(stroke_m=0.12)), "root")
    assert by_admin.spec.stroke_m == 0.12 and by_admin.owner == "alice"


def test_a_builtin_gripper_is_changed_by_an_admin_only(store: GraphStore) -> None:
    store.create_user("root", "root@example.org", "CTU", is_admin=True)
    franka = store.gripper("franka_hand")
    assert franka is not None
    new = parse_gripper({**franka.spec.to_json(), "pad_friction": 0.7})
    with pytest.raises(Forbidden):
        store.upsert_gripper(new, "alice")
    record, created = store.upsert_gripper(new, "root")
    assert not created and record.builtin and record.spec.pad_friction == 0.7
    store.setup()  # a second setup does not put the shipped values back
    assert store.gripper("franka_hand").spec.pad_friction == 0.7  # type: ignore[union-attr]


@pytest.mark.parametrize(
    ("changes", "path", "words"),
    [
        ({"stroke_m": -0.1}, "input.stroke_m", "greater than 0"),
        ({"stroke_m": "85 mm"}, "input.stroke_m", "valid number"),
        ({"palm_size_m": [0.1, 0.1]}, "input.palm_size_m", "at least 3"),
        ({"name": "Bad Name!"}, "input.name", "lowercase"),
        ({"finger_depth_m": 0.01}, "input.finger_depth_m", "pad_height_m"),
        ({"min_force_n": 100.0}, "input.min_force_n", "max_force_n"),
        ({"continuous_force_n": 100.0}, "input.continuous_force_n", "max_force_n"),
        ({"pad_friction": 0.0}, "input.pad_friction", "greater than 0"),
        ({"sources": {"colour": "blue"}}, "input.sources", "unknown fields"),
        ({"stroke": 0.1}, "input.stroke", "Extra inputs"),
        ({"stroke_m": float("nan")}, "input.stroke_m", "finite"),
    ],
)
def test_a_bad_gripper_names_the_field(changes: dict[str, Any], path: str, words: str) -> None:
    with pytest.raises(DocumentError) as info:
        parse_gripper(spec(**changes))
    assert any(e.path == path and words in e.message for e in info.value.errors), info.value.errors


def test_a_missing_field_is_named() -> None:
    data = spec()
    del data["max_force_n"]
    with pytest.raises(DocumentError) as info:
        parse_gripper(data)
    assert [e.path for e in info.value.errors] == ["input.max_force_n"]
