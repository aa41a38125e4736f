"""Failure-aware gains: a grasping action's P(success), from the object's size belief against the
gripper's stroke, weighs its expected gain in nextActions (hand-computed CDFs; SQLite and, when
IPALM_TEST_NEO4J_URI names a server, Neo4j)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from scipy import stats

from ipalm.graph.store import GraphStore
from ipalm.priors.continuous import PredictiveDistribution
from ipalm.priors.exploration import ActionGain, next_actions
from ipalm.priors.grasp import (
    CLEARANCE_M,
    LYING_SHARE,
    UNKNOWN_SUCCESS,
    fit_probability,
    needs_grasp,
)

GRIPPER_SETUP = [{"type": "gripper", "name": "robotiq_2f85"}, {"type": "arm", "name": "wrist"}]
LIMIT = 0.085 - CLEARANCE_M  # the Robotiq 2F-85's stroke less the clearance
REL = 0.05  # the size readings' relative std


def estimate_doc(
    uid: str, name: str, setup: list[dict[str, str]], method: str, estimate: dict[str, Any]
) -> dict[str, Any]:
    return {
        "upload_id": uid,
        "object_instance": {"maker": "lab", "common_name": name},
        "setup": setup,
        "method": method,
        "estimates": [{"method": method, **estimate}],
    }


def mass(value: float) -> dict[str, Any]:
    return {"property": "mass", "elements": [{"mean": value, "std": 0.01 * value, "unit": "kg"}]}


def size(x: float, y: float, z: float) -> dict[str, Any]:
    return {
        "property": "size",
        "elements": [
            {"name": n, "mean": v, "std": REL * v, "unit": "m"}
            for n, v in (("x", x), ("y", y), ("z", z))
        ],
    }


def material(label: str) -> dict[str, Any]:
    other = "plastic"
    return {
        "property": "material",
        "probabilities": [{"label": label, "p": 0.8}, {"label": other, "p": 0.2}],
    }


@pytest.fixture
def lab(bare_store: GraphStore) -> GraphStore:
    """Three boxes weighed in a gripper (no size), and looked at by a camera: the weighing and
    the look are actions; nothing else has a size."""
    bare_store.create_user("lab", "lab@example.org", "Lab")
    for i, label in enumerate(("wood", "metal", "glass")):
        box = f"box {i}"
        bare_store.write_measurement(
            estimate_doc(f"w{i}", box, GRIPPER_SETUP, "weigh", mass(0.2 + 0.1 * i)), "lab"
        )
        bare_store.write_measurement(
            estimate_doc(
                f"l{i}", box, [{"type": "camera", "name": "cam"}], "mat-vision", material(label)
            ),
            "lab",
        )
    return bare_store


def measured(store: GraphStore, name: str, sides: tuple[float, float, float]) -> str:
    """A new object whose size (x, y, z; longest first) a ruler measured; its id."""
    ruler = [{"type": "sensor", "name": "ruler"}]
    store.write_measurement(estimate_doc(f"s-{name}", name, ruler, "ruler", size(*sides)), "lab")
    return object_id(store, name)


def object_id(store: GraphStore, name: str) -> str:
    found = store.list_object_instances(first=500).items
    return next(o.id for o in found if o.common_name == name)


def weigh_of(ranking: tuple[ActionGain, ...]) -> ActionGain:
    return next(a for a in ranking if a.action.method == "weigh")


def test_success_is_the_pose_mixture_of_the_size_cdfs_at_the_stroke(lab: GraphStore) -> None:
    # y = 80 mm (lying, too wide for 73 mm but not surely), z = 70 mm (standing, fits)
    oid = measured(lab, "probe", (0.2, 0.08, 0.07))
    weigh = weigh_of(next_actions(lab, oid, ["mass"]).ranking)
    # by hand: the only size readings are its own, so each side's belief is the log-normal of
    # median the reading and log-sd its relative std
    f_y = stats.norm.cdf((math.log(LIMIT) - math.log(0.08)) / REL)
    f_z = stats.norm.cdf((math.log(LIMIT) - math.log(0.07)) / REL)
    expected = LYING_SHARE * f_y + (1 - LYING_SHARE) * f_z
    assert 0.3 < expected < 0.5  # neither extreme: the case tells the CDF from a threshold
    assert weigh.success_probability == pytest.approx(expected, rel=1e-9)
    assert weigh.unconditional_gain == pytest.approx(sum(g.gain for g in weigh.goals))
    assert weigh.gain == pytest.approx(expected * weigh.unconditional_gain, rel=1e-12)
    assert weigh.gain_per_second == pytest.approx(weigh.gain / weigh.cost_seconds)
    assert any("P(success) 0.4" in n and "robotiq_2f85" in n for n in weigh.notes)


def test_an_object_far_wider_than_the_stroke_drops_the_weighing(lab: GraphStore) -> None:
    oid = measured(lab, "crate", (0.4, 0.3, 0.25))
    ranking = next_actions(lab, oid, ["material", "mass"]).ranking
    weigh = weigh_of(ranking)
    look = next(a for a in ranking if a.action.method == "mat-vision")
    assert weigh.success_probability < 1e-6
    assert math.isfinite(weigh.gain) and 0.0 <= weigh.gain < 1e-5
    # given success the weighing would be the best action; its chance of failing puts it last
    assert weigh.unconditional_gain / weigh.cost_seconds > look.gain_per_second
    assert ranking.index(weigh) > ranking.index(look)
    # so are the CTU lab's density and elasticity (assumed in the same gripper)
    ctu = [a for a in ranking if a.action.method in ("density", "elasticity")]
    assert ctu and all(a.success_probability < 1e-6 for a in ctu)


def test_an_object_far_narrower_than_the_stroke_keeps_its_gain(lab: GraphStore) -> None:
    oid = measured(lab, "pen", (0.14, 0.012, 0.01))
    ranking = next_actions(lab, oid, ["material", "mass"]).ranking
    weigh = weigh_of(ranking)
    assert weigh.success_probability == pytest.approx(1.0, abs=1e-12)
    assert weigh.gain == pytest.approx(weigh.unconditional_gain, rel=1e-12)
    assert ranking[0] == weigh


def test_with_no_size_known_anywhere_success_is_the_documented_fallback(
    lab: GraphStore,
) -> None:
    oid = object_id(lab, "box 0")  # nothing in the store has a size
    for goal in (["mass"], ["material", "mass"]):
        result = next_actions(lab, oid, goal)
        weigh = weigh_of(result.ranking)
        assert weigh.success_probability == UNKNOWN_SUCCESS
        assert weigh.gain == pytest.approx(UNKNOWN_SUCCESS * weigh.unconditional_gain)
        assert any("nothing is known of the object's size" in n for n in weigh.notes)
        for a in result.ranking:
            assert 0.0 <= a.success_probability <= 1.0
            assert all(map(math.isfinite, (a.gain, a.unconditional_gain, a.gain_per_second)))
        looks = [a for a in result.ranking if a.action.method == "mat-vision"]
        assert all(a.success_probability == 1.0 for a in looks) and len(looks) == len(goal) - 1


def test_a_scale_needs_no_grasp_and_a_wider_gripper_takes_more(lab: GraphStore) -> None:
    oid = measured(lab, "pot", (0.2, 0.1, 0.09))  # too wide for 73 mm, fits 140 - 12 mm
    scale = [{"type": "sensor", "name": "scale"}]
    wide = [{"type": "gripper", "name": "sim_robotiq_2f140"}, {"type": "arm", "name": "wrist"}]
    lab.write_measurement(estimate_doc("scale", "box 0", scale, "weigh", mass(0.25)), "lab")
    lab.write_measurement(estimate_doc("wide", "box 1", wide, "weigh", mass(0.35)), "lab")
    by_setup: dict[str, float] = {}
    for a in next_actions(lab, oid, ["mass"]).ranking:
        (setup,) = lab.get_setups([a.action.setup_id or ""])
        assert setup is not None
        names = {e.name for e in setup.elements}
        by_setup[next(iter(names & {"scale", "robotiq_2f85", "sim_robotiq_2f140"}))] = (
            a.success_probability
        )
    assert by_setup["scale"] == 1.0
    assert by_setup["robotiq_2f85"] < 1e-4
    # sim_robotiq_2f140 is the registry's robotiq_2f140 (the name it ends with): 128 mm
    assert by_setup["sim_robotiq_2f140"] > 1 - 1e-6


def test_which_actions_grasp() -> None:
    assert not needs_grasp("mat-vision", None)
    assert needs_grasp("density", None)  # a CTU lab action: measured in its gripper
    assert needs_grasp("elasticity", None)


def test_fit_probability_by_hand_and_at_the_extremes() -> None:
    lying = PredictiveDistribution([0.3, 0.7], np.log([0.05, 0.1]), [0.2, 0.4])
    standing = PredictiveDistribution([1.0], [math.log(0.04)], [0.3])
    limit = 0.073
    f_lying = 0.3 * stats.norm.cdf((math.log(limit) - math.log(0.05)) / 0.2) + 0.7 * (
        stats.norm.cdf((math.log(limit) - math.log(0.1)) / 0.4)
    )
    f_standing = stats.norm.cdf((math.log(limit) - math.log(0.04)) / 0.3)
    p = fit_probability(lying, standing, limit)
    assert p == pytest.approx(LYING_SHARE * f_lying + (1 - LYING_SHARE) * f_standing)
    # one side alone when the other is unknown; None when neither is
    assert fit_probability(None, standing, limit) == pytest.approx(f_standing)
    assert fit_probability(None, None, limit) is None
    huge = PredictiveDistribution([1.0], [math.log(50.0)], [0.01])
    tiny = PredictiveDistribution([1.0], [math.log(1e-4)], [0.01])
    assert fit_probability(huge, huge, limit) == 0.0
    assert fit_probability(tiny, tiny, limit) == 1.0
