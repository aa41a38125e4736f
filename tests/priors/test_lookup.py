"""The ``prior`` query, computed from the stored measurements, on both backends."""

from __future__ import annotations

import math
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from ipalm.graph.store import GraphStore, UploadItem
from ipalm.schema.ids import to_global_id
from tests.api_client import Api
from tests.schema.test_api import make_api

PRIOR = """query($c: String!, $p: String!, $e: String) { prior(category: $c, property: $p,
  element: $e) { family unit noData mean median quantiles { p value } instanceCount
  measurementCount flagged { objectInstanceId reason } sources notes
  probabilities { label p lower upper } } }"""


@pytest.fixture
def api(bare_store: GraphStore) -> Iterator[Api]:
    yield from make_api(bare_store)


def mass_document(
    i: int,
    name: str,
    grams: float,
    std: float | None,
    category: str = "mug",
    ground_truth: bool = False,
) -> dict[str, Any]:
    element: dict[str, Any] = {"mean": grams, "unit": "g"}
    if std is not None:
        element["std"] = std
    return {
        "upload_id": f"mass-{i}",
        "ground_truth": ground_truth,
        "object_instance": {"maker": "lab", "common_name": name, "category": category},
        "setup": [{"type": "sensor", "name": "scale"}],
        "estimates": [{"property": "mass", "elements": [element]}],
    }


def upload(api: Api, docs: list[dict[str, Any]]) -> None:
    api.user("lab")
    api.store.write_measurements([UploadItem(d) for d in docs], "lab")


def test_a_continuous_prior_from_instances(api: Api) -> None:
    rng = np.random.default_rng(3)
    truth = 300.0
    masses = truth * np.exp(rng.normal(0, 0.2, size=12))
    docs = [mass_document(i, f"mug {i}", float(m), 0.05 * float(m)) for i, m in enumerate(masses)]
    docs += [mass_document(100 + k, "mug 0", float(masses[0]), 0.5) for k in range(30)]
    upload(api, docs)
    prior = api.gql(PRIOR, {"c": "mug", "p": "mass"})["prior"]
    assert prior["family"] == "lognormal-mixture" and prior["unit"] == "kg"
    assert (prior["instanceCount"], prior["measurementCount"]) == (12, 42)
    assert not prior["noData"] and prior["flagged"] == []
    assert math.isclose(prior["median"], truth / 1000, rel_tol=0.2)
    q = {x["p"]: x["value"] for x in prior["quantiles"]}
    assert q[0.05] < q[0.5] < q[0.95]
    assert q[0.05] < float(masses.min()) / 1000 * 1.1 and q[0.95] > float(masses.max()) / 1000 * 0.9


def test_an_outlier_is_flagged_and_left_out(api: Api) -> None:
    rng = np.random.default_rng(5)
    masses = 300.0 * np.exp(rng.normal(0, 0.2, size=20))
    docs = [mass_document(i, f"mug {i}", float(m), 0.05 * float(m)) for i, m in enumerate(masses)]
    clean_docs = list(docs)
    docs.append(mass_document(99, "the wrong unit", 300.0 * 1000, 15000.0))
    upload(api, docs)
    prior = api.gql(PRIOR, {"c": "mug", "p": "mass"})["prior"]
    (flagged,) = prior["flagged"]
    assert "outlier" in flagged["reason"]
    assert prior["instanceCount"] == 21
    for d in clean_docs:  # the same numbers as a prior without that instance
        d["upload_id"] += "-clean"
        d["object_instance"] = {
            **d["object_instance"],
            "category": "cup",
            "common_name": d["object_instance"]["common_name"] + " copy",
        }
    api.store.write_measurements([UploadItem(d) for d in clean_docs], "lab")
    clean = api.gql(PRIOR, {"c": "cup", "p": "mass"})["prior"]
    assert math.isclose(prior["median"], clean["median"], rel_tol=1e-9)


def test_subcategories_count_and_unknowns_are_not_found(api: Api) -> None:
    upload(api, [mass_document(i, f"mug {i}", 300.0 + i, 10.0) for i in range(4)])
    api.store.upsert_category("mug", parents=["drinkware"])
    parent = api.gql(PRIOR, {"c": "drinkware", "p": "mass"})["prior"]
    assert parent["instanceCount"] == 4
    empty = api.gql(PRIOR, {"c": "drinkware", "p": "elasticity"})["prior"]
    assert empty["noData"] and empty["median"] is None and empty["quantiles"] == []
    for category, prop in (("teapot", "mass"), ("mug", "karma")):
        error = api.error(PRIOR, {"c": category, "p": prop})
        assert error["extensions"]["code"] == "NOT_FOUND"
    size = api.error(PRIOR, {"c": "mug", "p": "size"})
    assert size["extensions"]["code"] == "BAD_USER_INPUT"


def test_zero_and_missing_std_are_floored_and_assumed(api: Api) -> None:
    upload(api, [mass_document(0, "a", 300.0, 0.0), mass_document(1, "b", 320.0, None)])
    prior = api.gql(PRIOR, {"c": "mug", "p": "mass"})["prior"]
    assert any("raised to 0.1 %" in n for n in prior["notes"])
    assert any("25 %" in n for n in prior["notes"])


def test_a_categorical_prior_from_hard_and_soft_labels(api: Api) -> None:
    api.user("lab")
    docs = []
    for i in range(30):
        label = "ceramic" if i < 24 else "glass"
        docs.append(
            {
                "upload_id": f"m-{i}",
                "ground_truth": True,
                "object_instance": {"maker": "lab", "common_name": f"mug {i}", "category": "mug"},
                "setup": [{"type": "camera", "name": "d435"}],
                "estimates": [
                    {
                        "property": "material",
                        "ground_truth": True,
                        "probabilities": [{"label": label, "p": 1.0}],
                    }
                ],
            }
        )
    api.store.write_measurements([UploadItem(d) for d in docs], "lab")
    prior = api.gql(PRIOR, {"c": "mug", "p": "material"})["prior"]
    probabilities = {x["label"]: x for x in prior["probabilities"]}
    assert prior["family"] == "dirichlet" and prior["instanceCount"] == 30
    assert probabilities["ceramic"]["p"] > 0.6 and probabilities["glass"]["p"] > 0.1
    assert (
        probabilities["ceramic"]["lower"]
        < probabilities["ceramic"]["p"]
        < probabilities["ceramic"]["upper"]
    )
    assert abs(sum(x["p"] for x in probabilities.values()) - 1) < 1e-9


BELIEF = """query($o: ID!, $p: String!) { belief(objectInstance: $o, property: $p) {
  noData median quantiles { p value } instanceCount measurementCount } }"""


def test_beliefs_combine_the_category_prior_and_the_instance(api: Api) -> None:
    rng = np.random.default_rng(11)
    masses = 300.0 * np.exp(rng.normal(0, 0.3, size=15))
    upload(
        api, [mass_document(i, f"mug {i}", float(m), 0.05 * float(m)) for i, m in enumerate(masses)]
    )
    fresh, _, _ = api.store.upsert_object_instance(
        {"maker": "lab", "common_name": "new mug", "category": "mug"}, "lab"
    )
    measured, _, _ = api.store.upsert_object_instance(
        {"maker": "lab", "common_name": "mug 0"}, "lab"
    )
    stranger, _, _ = api.store.upsert_object_instance(
        {"maker": "lab", "common_name": "mystery"}, "lab"
    )
    prior = api.gql(PRIOR, {"c": "mug", "p": "mass"})["prior"]
    new = api.gql(BELIEF, {"o": to_global_id("ObjectInstance", fresh.id), "p": "mass"})["belief"]
    assert (new["instanceCount"], new["measurementCount"]) == (15, 0)
    assert math.isclose(new["median"], prior["median"], rel_tol=1e-9)
    known = api.gql(BELIEF, {"o": to_global_id("ObjectInstance", measured.id), "p": "mass"})
    known = known["belief"]
    assert (known["instanceCount"], known["measurementCount"]) == (14, 1)
    q = {x["p"]: x["value"] for x in known["quantiles"]}
    assert math.isclose(q[0.5], float(masses[0]) / 1000, rel_tol=0.06)  # the 5 % measurement
    assert q[0.95] / q[0.05] < 1.3  # much narrower than the category's spread
    root = api.gql(BELIEF, {"o": to_global_id("ObjectInstance", stranger.id), "p": "mass"})
    assert root["belief"]["instanceCount"] == 15 and not root["belief"]["noData"]
    nothing = api.gql(BELIEF, {"o": to_global_id("ObjectInstance", fresh.id), "p": "elasticity"})[
        "belief"
    ]
    assert nothing["noData"] and nothing["median"] is None
    missing = api.error(BELIEF, {"o": to_global_id("ObjectInstance", "nope"), "p": "mass"})
    assert missing["extensions"]["code"] == "NOT_FOUND"


def test_the_seeded_mug_mass_prior_is_near_the_ycb_mug(bare_store: GraphStore) -> None:
    from ipalm.priors.lookup import category_prior
    from ipalm.priors.seed import seed_reference_data

    report = seed_reference_data(bare_store)
    assert report.observations.created == 74
    assert seed_reference_data(bare_store).observations.present == 74
    mug = category_prior(bare_store, "mug", "mass")
    assert mug.instance_count == 1 and not mug.no_data
    median = dict(mug.quantiles)[0.5]
    assert abs(median / 0.118 - 1) < 0.2
    fruit = category_prior(bare_store, "fruit", "mass")
    assert fruit.instance_count >= 5
    assert any("reference:ycb" in s for s in fruit.sources)


def test_every_seeded_continuous_prior_has_moments_that_describe_it(seeded: GraphStore) -> None:
    from ipalm.priors.lookup import category_prior

    checked = 0
    for prop in seeded.properties():
        if prop.kind != "continuous":
            continue
        for element in prop.elements or (None,):
            for category in seeded.categories():
                answer = category_prior(seeded, category.name, prop.name, element)
                if answer.no_data:
                    continue
                dist = answer.distribution
                assert dist is not None and answer.mean is not None and answer.std is not None
                q01, q05, q99 = dist.quantiles((0.01, 0.05, 0.99))
                where = (category.name, prop.name, element)
                assert math.isfinite(answer.mean) and math.isfinite(answer.std), where
                assert q05 <= answer.mean <= q99, (where, answer.mean, q05, q99)
                assert answer.std <= q99 - q01, (where, answer.std, q01, q99)
                assert answer.log_mean == pytest.approx(float(dist.weights @ dist.means))
                assert answer.log_std is not None and 0 < answer.log_std < 2.0, where
                checked += 1
    assert checked >= 200


def test_the_seeded_mug_mass_has_a_mean_and_std_a_planner_can_use(seeded: GraphStore) -> None:
    from ipalm.priors.lookup import category_prior

    mug = category_prior(seeded, "mug", "mass")
    assert mug.instance_count == 1
    assert mug.mean is not None and 0.09 <= mug.mean <= 0.35
    assert mug.std is not None and mug.std <= 0.5
    assert mug.log_mean is not None and mug.log_std is not None
    assert math.exp(mug.log_mean) == pytest.approx(0.118, rel=0.2)


def test_instances_linked_as_one_object_count_once(api: Api) -> None:
    docs = [mass_document(i, f"mug {i}", 300.0 + 10 * i, 3.0) for i in range(4)]
    docs.append(mass_document(9, "mug 0 again", 400.0, 3.0))  # another record of mug 0
    upload(api, docs)
    store = api.store
    ids = {o.common_name: o.id for o in store.list_object_instances(first=50).items}
    before = api.gql(PRIOR, {"c": "mug", "p": "mass"})["prior"]
    assert before["instanceCount"] == 5
    store.mark_same_object(ids["mug 0"], ids["mug 0 again"])
    from ipalm.priors.lookup import category_prior, instance_belief

    after = category_prior(store, "mug", "mass")
    assert (after.instance_count, after.measurement_count) == (4, 5)
    belief = instance_belief(store, ids["mug 0 again"], "mass")
    assert belief.measurement_count == 2  # its own and mug 0's, as one object
    linked_median = dict(belief.quantiles)[0.5]
    assert 0.3 < linked_median < 0.4  # between the two records (300 g and 400 g)


def test_removing_a_same_object_link_changes_the_priors_back(api: Api) -> None:
    docs = [mass_document(i, f"mug {i}", 300.0 + 10 * i, 3.0) for i in range(4)]
    docs.append(mass_document(9, "mug 0 again", 400.0, 3.0))
    upload(api, docs)
    store = api.store
    ids = {o.common_name: o.id for o in store.list_object_instances(first=50).items}
    versions = [store.priors_version()]
    store.mark_same_object(ids["mug 0"], ids["mug 0 again"], "lab")
    versions.append(store.priors_version())
    linked = api.gql(PRIOR, {"c": "mug", "p": "mass"})["prior"]
    assert linked["instanceCount"] == 4
    assert store.unmark_same_object(ids["mug 0 again"], ids["mug 0"])
    versions.append(store.priors_version())
    assert versions[0] < versions[1] < versions[2]  # other workers' caches see both changes
    from ipalm.priors.lookup import instance_belief

    unlinked = api.gql(PRIOR, {"c": "mug", "p": "mass"})["prior"]
    assert (unlinked["instanceCount"], unlinked["measurementCount"]) == (5, 5)
    assert instance_belief(store, ids["mug 0 again"], "mass").measurement_count == 1
    assert not store.unmark_same_object(ids["mug 0"], ids["mug 0 again"])


MATERIAL_PRIOR = """query($m: String!, $p: String!, $s: ID) {
  materialPrior(material: $m, property: $p, setup: $s) { mean instanceCount } }"""


def test_a_material_prior_of_a_setup_that_does_not_exist_is_not_found(
    seeded: GraphStore,
) -> None:
    for api in make_api(seeded):
        assert api.gql(MATERIAL_PRIOR, {"m": "wood", "p": "density"})["materialPrior"]["mean"] > 0
        missing = to_global_id("Setup", "no-such-setup")
        error = api.error(MATERIAL_PRIOR, {"m": "wood", "p": "density", "s": missing})
        assert error["extensions"]["code"] == "NOT_FOUND"
        assert error["message"] == "no setup 'no-such-setup'"
        assert error["path"] == ["materialPrior"]
