"""sensorModel and nextActions through the real app, on both backends."""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from ipalm.graph.store import GraphStore
from ipalm.priors.reliability import DEFAULT_ERROR, PRIOR_OBJECTS
from ipalm.priors.seed import SYSTEM_USER, YCB_DATASET, seed_reference_data
from ipalm.schema.ids import to_global_id
from tests.api_client import Api
from tests.priors.test_categorical_beliefs import legacy_documents
from tests.schema.test_api import make_api
from tests.snapshots import StoreSnapshots

SENSOR = """
query S($setup: ID!, $property: String!, $method: String) {
  sensorModel(setup: $setup, property: $property, method: $method) {
    setupId method property kind source objects estimates labels accuracy ctuLabels
    columns { label probabilities } relStd absStd reportedRelStd checkedRelStd notes
  }
}
"""
NEXT = """
query N($o: ID!, $goal: [String!]!, $actions: [String!], $first: Int) {
  nextActions(objectInstance: $o, goal: $goal, actions: $actions, first: $first) {
    objectInstanceId goal stop notes
    goals { property kind value threshold reached note }
    ranking {
      action setupId method gain unconditionalGain successProbability costSeconds
      gainPerSecond modelSources notes
      goals { property gain via entropyBefore expectedEntropyAfter logStdBefore logStdAfter
              cvBefore cvAfter outcomes { report probability topLabel topProbability } }
    }
  }
}
"""


def seed_with_2022(store: GraphStore) -> None:
    seed_reference_data(store)
    store.create_user("lab", "lab@example.org", "Lab")
    for doc in legacy_documents():
        store.write_measurement(doc, SYSTEM_USER)


@pytest.fixture(params=["sqlite", "neo4j"])
def api(
    request: pytest.FixtureRequest, tmp_path: Path, store_snapshots: StoreSnapshots
) -> Iterator[Api]:
    store, _ = store_snapshots.restore(
        request.param, "explore-2022", seed_with_2022, tmp_path, request
    )
    yield from make_api(store)


def banana(api: Api) -> str:
    obj = api.store.find_object_instance(dataset=YCB_DATASET, dataset_id="011_banana")
    assert obj is not None
    return to_global_id("ObjectInstance", obj.id)


def setup_2022(api: Api) -> str:
    for s in api.store.list_setups(first=100).items:
        if any(e.name == "robotiq_2f85" for e in s.elements):
            return to_global_id("Setup", s.id)
    raise AssertionError("no 2022 setup")


def all_finite(value: Any) -> bool:
    if isinstance(value, float):
        return math.isfinite(value)
    if isinstance(value, dict):
        return all(all_finite(v) for v in value.values())
    if isinstance(value, list):
        return all(all_finite(v) for v in value)
    return True


def test_the_2022_sound_model_is_seeded_by_the_ctu_matrix(api: Api) -> None:
    (model,) = api.gql(SENSOR, {"setup": setup_2022(api), "property": "material"})["sensorModel"]
    assert model["method"] == "mat-sound" and model["kind"] == "confusion"
    assert model["source"] == "ctu-measured" and model["objects"] == 0
    assert set(model["ctuLabels"]) == {
        "ceramic",
        "glass",
        "metal",
        "soft-plastic",
        "hard-plastic",
        "wood",
        "paper",
        "foam",
    }
    assert any("scarce data" in n for n in model["notes"])
    labels = model["labels"]
    for col in model["columns"]:
        assert sum(col["probabilities"]) == pytest.approx(1.0)
    # CTU: a metal object is reported soft-plastic 99.3 % of the time by the sound model
    metal = next(c for c in model["columns"] if c["label"] == "metal")
    assert metal["probabilities"][labels.index("soft-plastic")] == pytest.approx(0.99305, abs=1e-4)


def labelled_look(uid: str, name: str, material: str) -> dict[str, Any]:
    return {
        "upload_id": uid,
        "object_instance": {"maker": "lab", "common_name": name},
        "setup": [{"type": "camera", "name": "lab camera"}],
        "estimates": [
            {
                "property": "material",
                "ground_truth": True,
                "probabilities": [{"label": material, "p": 1.0}],
            },
        ],
    }


def classified(uid: str, name: str) -> dict[str, Any]:
    return {
        "upload_id": uid,
        "object_instance": {"maker": "lab", "common_name": name},
        "setup": [{"type": "camera", "name": "lab camera"}],
        "method": "look-material",
        "estimates": [
            {
                "property": "material",
                "method": "look-material",
                "probabilities": [{"label": "wood", "p": 0.8}, {"label": "metal", "p": 0.2}],
            }
        ],
    }


def test_a_graph_model_counts_its_labelled_objects(api: Api) -> None:
    for i in range(3):
        api.store.write_measurement(labelled_look(f"gt-{i}", f"plank {i}", "wood"), "lab")
        api.store.write_measurement(classified(f"look-{i}", f"plank {i}"), "lab")
    setup = next(
        s for s in api.store.list_setups(first=100).items if s.elements[0].name == "lab camera"
    )
    models = api.gql(SENSOR, {"setup": to_global_id("Setup", setup.id), "property": "material"})[
        "sensorModel"
    ]
    model = next(m for m in models if m["method"] == "look-material")
    assert model["source"] == "graph" and model["objects"] == 3 and model["estimates"] == 3
    labels = model["labels"]
    e, n = DEFAULT_ERROR["material"], len(labels)
    wood = next(c for c in model["columns"] if c["label"] == "wood")["probabilities"]
    total = PRIOR_OBJECTS + 3
    assert wood[labels.index("wood")] == pytest.approx(
        (PRIOR_OBJECTS * ((1 - e) + e / n) + 3 * 0.8) / total
    )
    assert wood[labels.index("metal")] == pytest.approx((PRIOR_OBJECTS * e / n + 3 * 0.2) / total)
    # a label no labelled object has keeps the default column
    glass = next(c for c in model["columns"] if c["label"] == "glass")["probabilities"]
    assert glass[labels.index("glass")] == pytest.approx((1 - e) + e / n)


def test_next_actions_for_the_bananas_material(api: Api) -> None:
    out = api.gql(NEXT, {"o": banana(api), "goal": ["material"]})["nextActions"]
    assert all_finite(out)
    ranking = out["ranking"]
    assert ranking, out
    (state,) = out["goals"]
    assert state["kind"] == "entropy" and state["value"] > 0 and not state["reached"]
    names = [a["action"] for a in ranking]
    assert "ctu:density" in names and "ctu:elasticity" in names and "ctu:mat-vision" in names
    sound = next(a for a in ranking if a["method"] == "mat-sound")
    assert sound["action"] == f"mat-sound@{setup_2022(api)}"
    assert sound["modelSources"] == ["material: ctu-measured"]
    per_second = [a["gainPerSecond"] for a in ranking]
    assert per_second == sorted(per_second, reverse=True)
    for a in ranking:
        assert 0.0 <= a["gain"] <= state["value"] + 1e-9
        assert a["gainPerSecond"] == pytest.approx(a["gain"] / a["costSeconds"])
        (g,) = a["goals"]
        assert g["expectedEntropyAfter"] == pytest.approx(state["value"] - g["gain"])
    density = next(a for a in ranking if a["action"] == "ctu:density")
    assert density["goals"][0]["via"] == "ctu-matrix:density"
    first = api.gql(NEXT, {"o": banana(api), "goal": ["material"], "first": 2})["nextActions"]
    assert [a["action"] for a in first["ranking"]] == names[:2]


def test_a_grasping_action_gains_its_gain_given_success_times_its_chance(api: Api) -> None:
    out = api.gql(NEXT, {"o": banana(api), "goal": ["material"]})["nextActions"]
    assert all_finite(out)
    by_name = {a["action"]: a for a in out["ranking"]}
    for a in out["ranking"]:
        assert 0.0 <= a["successProbability"] <= 1.0
        assert a["gain"] == pytest.approx(a["unconditionalGain"] * a["successProbability"])
        assert a["unconditionalGain"] == pytest.approx(sum(g["gain"] for g in a["goals"]))
    # listening and looking hold nothing: certain to succeed, whatever the gripper
    sound = by_name[f"mat-sound@{setup_2022(api)}"]
    assert sound["successProbability"] == 1.0
    assert not any(n.startswith("grasp:") for n in sound["notes"])
    # the CTU lab's density is measured in its gripper (assumed the 2F-85, noted); the banana
    # (the YCB table: 198 x 69 x 37 mm, measured closely) fits its 85 - 12 = 73 mm
    density = by_name["ctu:density"]
    assert density["successProbability"] > 0.99
    assert any("assumed robotiq_2f85" in n for n in density["notes"])


def test_a_certain_belief_gains_nothing(api: Api) -> None:
    # the banana's stated category settles its category
    out = api.gql(NEXT, {"o": banana(api), "goal": ["category"]})["nextActions"]
    assert out["stop"] is True and out["goals"][0]["value"] == 0.0
    assert out["ranking"] and all(a["gain"] == 0.0 for a in out["ranking"])


def test_actions_restrict_the_ranking(api: Api) -> None:
    out = api.gql(NEXT, {"o": banana(api), "goal": ["material"], "actions": ["ctu:density"]})[
        "nextActions"
    ]
    assert [a["action"] for a in out["ranking"]] == ["ctu:density"]


def test_a_goal_no_action_informs_is_an_empty_ranking_with_a_note(api: Api) -> None:
    out = api.gql(NEXT, {"o": banana(api), "goal": ["friction"]})["nextActions"]
    assert out["ranking"] == []
    assert any("no available action informs friction" in n for n in out["notes"])


@pytest.mark.parametrize(
    ("variables", "code", "words"),
    [
        ({"goal": ["materiel"]}, "NOT_FOUND", ["goal[0]", "materiel"]),
        ({"goal": ["material"], "actions": ["ctu:nope"]}, "NOT_FOUND", ["actions[0]", "nope"]),
        ({"goal": ["material"], "actions": ["weigh"]}, "NOT_FOUND", ["actions[0]", "weigh"]),
        ({"goal": []}, "BAD_USER_INPUT", ["goal"]),
        ({"goal": ["material"], "first": 0}, "BAD_USER_INPUT", ["first"]),
        ({"goal": ["size"]}, "BAD_USER_INPUT", ["goal[0]", "size.x"]),
    ],
)
def test_bad_input_names_what_is_wrong(
    api: Api, variables: dict[str, Any], code: str, words: list[str]
) -> None:
    err = api.error(NEXT, {"o": banana(api), **variables})
    assert err["extensions"]["code"] == code, err
    text = str(err)
    for word in words:
        assert word in text, err


def test_an_unknown_object_or_setup_is_not_found(api: Api) -> None:
    err = api.error(NEXT, {"o": to_global_id("ObjectInstance", "nope"), "goal": ["material"]})
    assert err["extensions"]["code"] == "NOT_FOUND" and "nope" in err["message"]
    err = api.error(SENSOR, {"setup": to_global_id("Setup", "nope"), "property": "material"})
    assert err["extensions"]["code"] == "NOT_FOUND" and "nope" in err["message"]
    err = api.error(SENSOR, {"setup": setup_2022(api), "property": "colour"})
    assert err["extensions"]["code"] == "NOT_FOUND" and "colour" in err["message"]


JOINT = """
query J($o: ID!) {
  jointBelief(objectInstance: $o) {
    property family noData unit median quantiles { p value } probabilities { label p } notes
  }
}
"""


def test_the_joint_belief_is_what_next_actions_ranks_on(api: Api) -> None:
    out = {x["property"]: x for x in api.gql(JOINT, {"o": banana(api)})["jointBelief"]}
    assert {"material", "density", "volume", "mass"} <= out.keys()
    assert all(x["family"] == "joint" and not x["noData"] for x in out.values())
    material = {p["label"]: p["p"] for p in out["material"]["probabilities"]}
    assert sum(material.values()) == pytest.approx(1.0)
    assert all(0.0 <= p <= 1.0 for p in material.values())
    for name, unit in (("density", "kg/m^3"), ("volume", "m^3"), ("mass", "kg")):
        values = [q["value"] for q in out[name]["quantiles"]]
        assert out[name]["unit"] == unit
        assert all(math.isfinite(v) and v > 0.0 for v in values)
        assert values == sorted(values)
    # the YCB table weighed the banana at 66 g: its mass marginal stays there
    assert out["mass"]["median"] == pytest.approx(0.066, rel=0.02)
    # nextActions' material goal is the joint belief's marginal: the same entropy
    entropy = -sum(p * math.log(p) for p in material.values() if p > 0.0)
    ranked = api.gql(NEXT, {"o": banana(api), "goal": ["material"]})["nextActions"]
    assert ranked["goals"][0]["value"] == pytest.approx(entropy, rel=1e-9)


def test_the_joint_belief_of_an_unknown_object_is_not_found(api: Api) -> None:
    err = api.error(JOINT, {"o": to_global_id("ObjectInstance", "nope")})
    assert err["extensions"]["code"] == "NOT_FOUND" and "nope" in err["message"]
    err = api.error(JOINT, {"o": to_global_id("Setup", "nope")})
    assert err["extensions"]["code"] == "BAD_USER_INPUT" and "objectInstance" in str(err)
