"""The joint belief: exact against brute-force integration, agreeing with the per-property
beliefs where they overlap, and coupled in the right direction (a dense weighing raises metal)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from scipy import stats

from ipalm.graph.errors import NotFound
from ipalm.graph.evidence import to_log
from ipalm.graph.store import GraphStore
from ipalm.priors.joint import CONTAINER_DENSITY, SOLID_SHARE, joint_belief, material_moments
from ipalm.priors.lookup import (
    TABLE_FLOOR,
    _categorical_prior,
    _property,
    _Reads,
    instance_belief,
    label_prior,
)
from ipalm.priors.seed import seed_reference_data
from tests.priors.test_exploration import doc

THING = {"maker": "lab", "common_name": "thing"}


def look(uid: str, probabilities: dict[str, float]) -> dict[str, Any]:
    return {
        "upload_id": uid,
        "object_instance": THING,
        "setup": [{"type": "sensor", "name": "camera"}],
        "method": "mat-vision",
        "estimates": [
            {
                "property": "material",
                "method": "mat-vision",
                "probabilities": [{"label": k, "p": v} for k, v in probabilities.items()],
            }
        ],
    }


@pytest.fixture
def lab(bare_store: GraphStore) -> GraphStore:
    seed_reference_data(bare_store)
    bare_store.create_user("lab", "lab@example.org", "Lab")
    return bare_store


def thing(store: GraphStore) -> str:
    found = store.find_object_instance(**THING)
    assert found is not None
    return found.id


def material_map(store: GraphStore, oid: str) -> dict[str, float]:
    belief = joint_belief(store, oid)
    return dict(zip(belief.materials, belief.material.tolist(), strict=True))


@pytest.mark.parametrize("bare_store", ["sqlite", "neo4j"], indirect=True)
def test_with_looks_only_the_material_marginal_is_the_per_property_belief(
    lab: GraphStore,
) -> None:
    lab.write_measurement(look("l1", {"metal": 0.7, "plastic": 0.3}), "lab")
    lab.write_measurement(look("l2", {"metal": 0.6, "glass": 0.4}), "lab")
    oid = thing(lab)
    joint = material_map(lab, oid)
    per_property = {p.label: p.p for p in instance_belief(lab, oid, "material").probabilities}
    assert joint.keys() == per_property.keys()
    for label, p in per_property.items():
        assert joint[label] == pytest.approx(p, rel=1e-9, abs=1e-12)
    # an output on metal is one on steel and aluminium too (kinds of metal)
    assert max(joint, key=lambda k: joint[k]) in {"metal", "steel", "aluminium"}
    assert joint["metal"] == pytest.approx(joint["steel"], rel=1e-9)


@pytest.mark.parametrize("bare_store", ["sqlite"], indirect=True)
def test_without_a_weighing_the_volume_marginal_is_the_per_property_belief(
    lab: GraphStore,
) -> None:
    lab.write_measurement(
        doc("v", "thing", "ruler", "measure_volume", "volume", 4e-4, 2e-5, "m^3"), "lab"
    )
    oid = thing(lab)
    volume = joint_belief(lab, oid).volume()
    per_property = instance_belief(lab, oid, "volume")
    assert volume is not None and per_property.distribution is not None
    for q, value in per_property.quantiles:
        assert float(volume.ppf(q)) == pytest.approx(value, rel=1e-9)


def brute_force(
    store: GraphStore, oid: str, mass: tuple[float, float], volume: tuple[float, float]
) -> dict[str, float]:
    """The material posterior by a 2-D grid over (log density, log volume) per material and
    density branch: the same model, integrated numerically."""
    labels = joint_belief(store, oid).materials
    moments = material_moments(_Reads(store), "density")
    known = [moments[m] for m in labels if m in moments]
    pooled_mean = float(np.mean([m for m, _ in known]))
    pooled_sd = math.sqrt(float(np.mean([s**2 + (m - pooled_mean) ** 2 for m, s in known])))
    prior = {p.label: p.p for p in instance_belief(store, oid, "material").probabilities}
    prior = prior or dict.fromkeys(labels, 1.0 / len(labels))  # nothing known: uniform
    vol, reading = to_log(*volume), to_log(*mass)
    d = np.linspace(-2.0, 14.0, 1601)[:, None]
    v = np.linspace(vol.x - 8 * vol.sigma, vol.x + 8 * vol.sigma, 801)[None, :]
    cell = (d[1, 0] - d[0, 0]) * (v[0, 1] - v[0, 0])
    volume_density = stats.norm.pdf(v, vol.x, vol.sigma)
    likelihood = stats.norm.pdf(reading.x, d + v, reading.sigma)
    posterior = {}
    for label in labels:
        solid = moments.get(label, (pooled_mean, pooled_sd))
        total = 0.0
        for share, (m_d, s_d) in ((SOLID_SHARE, solid), (1 - SOLID_SHARE, CONTAINER_DENSITY)):
            dens = stats.norm.pdf(d, m_d, s_d) * volume_density * likelihood
            total += share * float(dens.sum() * cell)
        posterior[label] = prior.get(label, 0.0) * total
    norm = sum(posterior.values())
    return {k: x / norm for k, x in posterior.items()}


@pytest.mark.parametrize("bare_store", ["sqlite"], indirect=True)
def test_a_weighing_updates_the_material_exactly(lab: GraphStore) -> None:
    lab.write_measurement(
        doc("v", "thing", "ruler", "measure_volume", "volume", 6.4e-5, 3.2e-6, "m^3"), "lab"
    )
    before = material_map(lab, thing(lab))
    # 0.5 kg in 64 cm³: about 7,800 kg/m³, a metal's density
    lab.write_measurement(doc("m", "thing", "scale", "weigh", "mass", 0.5, 0.005, "kg"), "lab")
    oid = thing(lab)
    after = material_map(lab, oid)
    expected = brute_force(lab, oid, (0.5, 0.005), (6.4e-5, 3.2e-6))
    for label, p in expected.items():
        assert after[label] == pytest.approx(p, rel=2e-3, abs=1e-9)
    assert after["metal"] > 2 * before["metal"]
    assert after["foam"] < before["foam"]
    belief = joint_belief(lab, oid)
    mass = belief.mass()
    assert mass is not None
    # the weighing dominates the mass marginal: its median within 1 % of the reading
    assert float(mass.median()) == pytest.approx(0.5, rel=0.01)
    assert 0.0 < belief.solid_probability < 1.0


@pytest.mark.parametrize("bare_store", ["sqlite"], indirect=True)
def test_a_light_weighing_lowers_the_dense_materials(lab: GraphStore) -> None:
    lab.write_measurement(
        doc("v", "thing", "ruler", "measure_volume", "volume", 1e-3, 5e-5, "m^3"), "lab"
    )
    before = material_map(lab, thing(lab))
    # 30 g in a litre: 30 kg/m³, foam
    lab.write_measurement(doc("m", "thing", "scale", "weigh", "mass", 0.03, 0.001, "kg"), "lab")
    after = material_map(lab, thing(lab))
    assert after["foam"] > before["foam"]
    assert after["metal"] < before["metal"]


@pytest.mark.parametrize("bare_store", ["sqlite"], indirect=True)
def test_without_a_volume_the_size_and_a_fill_factor_give_it(lab: GraphStore) -> None:
    size = {
        "upload_id": "size",
        "object_instance": THING,
        "setup": [{"type": "sensor", "name": "ruler"}],
        "method": "measure_size",
        "estimates": [
            {
                "property": "size",
                "method": "measure_size",
                "elements": [
                    {"name": axis, "mean": 0.04, "std": 0.0004, "unit": "m"} for axis in "xyz"
                ],
            }
        ],
    }
    lab.write_measurement(size, "lab")
    oid = thing(lab)
    belief = joint_belief(lab, oid)
    assert any("fill factor" in n for n in belief.notes)
    volume = belief.volume()
    assert volume is not None
    # 64 cm³ of box times the fill factor's median 0.6
    assert float(volume.median()) == pytest.approx(0.6 * 0.04**3, rel=0.05)
    before = material_map(lab, oid)
    lab.write_measurement(doc("m", "thing", "scale", "weigh", "mass", 0.3, 0.003, "kg"), "lab")
    after = material_map(lab, oid)
    assert after["metal"] > before["metal"]


@pytest.mark.parametrize("bare_store", ["sqlite"], indirect=True)
def test_a_ground_truth_material_settles_it(lab: GraphStore) -> None:
    truth = look("gt", {"wood": 1.0})
    truth["ground_truth"] = True
    lab.write_measurement(truth, "lab")
    lab.write_measurement(look("l1", {"metal": 0.9, "plastic": 0.1}), "lab")
    lab.write_measurement(
        doc("v", "thing", "ruler", "measure_volume", "volume", 6.4e-5, 3.2e-6, "m^3"), "lab"
    )
    lab.write_measurement(doc("m", "thing", "scale", "weigh", "mass", 0.5, 0.005, "kg"), "lab")
    joint = material_map(lab, thing(lab))
    assert joint["wood"] == 1.0
    assert sum(joint.values()) == pytest.approx(1.0)


@pytest.mark.parametrize("bare_store", ["sqlite"], indirect=True)
def test_an_unknown_object_is_not_found(lab: GraphStore) -> None:
    with pytest.raises(NotFound, match="no object instance"):
        joint_belief(lab, "no-such-object")


@pytest.mark.parametrize("bare_store", ["sqlite"], indirect=True)
def test_readings_raise_a_label_the_categorys_table_leaves_out(lab: GraphStore) -> None:
    # the CTU table gives a bottle no "cardboard": the belief starts it at the table's floor,
    # and each look saying cardboard raises it (the default error rate 0.757 makes each
    # look worth a factor of about 6)
    bottle = {"maker": "lab", "common_name": "a carton", "category": "bottle"}
    seen = []
    for k in range(4):
        reading = look(f"c{k}", {"cardboard": 0.9, "glass": 0.1})
        reading["object_instance"] = bottle
        lab.write_measurement(reading, "lab")
        found = lab.find_object_instance(maker="lab", common_name="a carton")
        assert found is not None
        belief = {p.label: p.p for p in instance_belief(lab, found.id, "material").probabilities}
        seen.append(belief["cardboard"])
        assert material_map(lab, found.id)["cardboard"] == pytest.approx(seen[-1], rel=1e-9)
    assert 0.0 < seen[0] < seen[1] < seen[2] < seen[3]
    assert seen[3] > 0.3


@pytest.mark.parametrize("bare_store", ["sqlite"], indirect=True)
def test_through_the_category_belief_a_label_its_table_leaves_out_is_floored_too(
    lab: GraphStore,
) -> None:
    # no stated category, but looks saying "bottle": the material prior mixes the bottle's
    # table, which gives no cardboard; there too cardboard starts at the table's floor, so
    # looks saying cardboard raise it as they do on an instance stated to be a bottle
    def cardboard_after_looks(where: dict[str, str], prefix: str) -> float:
        for k in range(4):
            reading = look(f"{prefix}{k}", {"cardboard": 0.9, "glass": 0.1})
            reading["object_instance"] = where
            lab.write_measurement(reading, "lab")
        found = lab.find_object_instance(maker="lab", common_name=where["common_name"])
        assert found is not None
        return material_map(lab, found.id)["cardboard"]

    carton = {"maker": "lab", "common_name": "an unnamed carton"}
    for k in range(3):
        category_look = look(f"k{k}", {"bottle": 1.0})
        category_look["method"] = "cat-vision"
        category_look["estimates"][0].update(property="category", method="cat-vision")
        category_look["object_instance"] = carton
        lab.write_measurement(category_look, "lab")
    through_belief = cardboard_after_looks(carton, "u")
    unnamed = lab.find_object_instance(maker="lab", common_name="an unnamed carton")
    assert unnamed is not None
    category = {p.label: p.p for p in instance_belief(lab, unnamed.id, "category").probabilities}
    assert category["bottle"] > 0.999
    # (written after: the stated bottle's own looks would otherwise be in the bottle's table)
    as_stated = cardboard_after_looks(
        {"maker": "lab", "common_name": "a stated carton", "category": "bottle"}, "s"
    )
    assert as_stated > 0.3
    assert through_belief == pytest.approx(as_stated, abs=0.01)


@pytest.mark.parametrize("bare_store", ["sqlite"], indirect=True)
def test_a_label_below_one_the_table_covers_shares_its_proportion(lab: GraphStore) -> None:
    # the box's table covers paper and metal but not cardboard (under paper) nor steel and
    # aluminium (under metal): each covered share is split equally with the labels at 0 below
    # it, the total kept; enamel, under nothing the table covers, starts at the table's floor
    reads = _Reads(lab)
    table = _categorical_prior(reads, "box", "material")
    before = dict(zip([p.label for p in table.probabilities], table.alpha, strict=True))
    assert before["paper"] > 0 and before["metal"] > 0
    assert before["cardboard"] == before["steel"] == before["aluminium"] == before["enamel"] == 0
    box = {"maker": "lab", "common_name": "a box", "category": "box"}
    reading = look("b0", {"cardboard": 0.9, "glass": 0.1})
    reading["object_instance"] = box
    lab.write_measurement(reading, "lab")
    found = lab.find_object_instance(maker="lab", common_name="a box")
    assert found is not None
    prior = label_prior(reads, found.id, "box", _property(reads, "material"))
    after = dict(zip([p.label for p in prior.probabilities], prior.alpha, strict=True))
    assert after["paper"] == pytest.approx(before["paper"] / 2)
    assert after["cardboard"] == pytest.approx(before["paper"] / 2)
    for name in ("metal", "steel", "aluminium"):
        assert after[name] == pytest.approx(before["metal"] / 3)
    total = sum(before.values())
    assert after["enamel"] == pytest.approx(TABLE_FLOOR * total)
    assert sum(after.values()) == pytest.approx(
        total
        + TABLE_FLOOR
        * total
        * sum(
            1 for k, v in before.items() if v == 0 and k not in ("cardboard", "steel", "aluminium")
        )
    )
    # the served probabilities are those of the shared alphas
    probs = {p.label: p.p for p in prior.probabilities}
    assert probs["cardboard"] == pytest.approx(after["cardboard"] / sum(after.values()))
    # one look saying cardboard then puts it above paper, in both beliefs
    material = {p.label: p.p for p in instance_belief(lab, found.id, "material").probabilities}
    assert material["cardboard"] > 2 * material["paper"]
    assert material_map(lab, found.id)["cardboard"] == pytest.approx(
        material["cardboard"], rel=1e-9
    )
