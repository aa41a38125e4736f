"""Categorical beliefs stay honest with overconfident and conflicting sources.

The three 2022 upload documents of the YCB banana (the detector's category: kettle 0.58,
box 0.42, fruit 0.0) plus ipalm's simulated look predicting fruit (0.80): the banana's stated
category settles its category; the same outputs on an object of unknown category leave every
label possible and none near certainty.
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import pytest

from ipalm.graph.store import GraphStore
from ipalm.ingest.legacy import convert_legacy, find_files_beside, load_legacy_json
from ipalm.priors.lookup import instance_belief
from ipalm.priors.reliability import DEFAULT_ERROR
from ipalm.priors.seed import SYSTEM_USER, YCB_DATASET, seed_reference_data
from ipalm.sim.actions import default_confusions

LEGACY = Path(__file__).resolve().parents[1] / "data" / "legacy"
UNKNOWN = {"maker": "lab", "common_name": "something yellow"}


def legacy_documents(pattern: str = "upload_dict_*.json") -> list[dict[str, Any]]:
    docs = []
    for path in sorted(LEGACY.glob(pattern)):
        conversion = convert_legacy(
            load_legacy_json(path), find_files_beside(path), skip_invalid_estimates=True
        )
        docs.append(conversion.document)
    return docs


def look_document(upload_id: str, instance: dict[str, str]) -> dict[str, Any]:
    """The simulated look's output when it predicts fruit (its calibrated posterior)."""
    posterior = default_confusions()["category"].posterior("fruit")
    return {
        "upload_id": upload_id,
        "object_instance": instance,
        "setup": [
            {"type": "sensor", "name": "simulated D435"},
            {"type": "algorithm", "name": "https://example.org/simulated-look"},
        ],
        "estimates": [
            {
                "property": "category",
                "probabilities": [{"label": k, "p": v} for k, v in posterior.items()],
            }
        ],
    }


def ranked(store: GraphStore, object_id: str) -> list[tuple[str, float]]:
    belief = instance_belief(store, object_id, "category")
    return sorted(((p.label, p.p) for p in belief.probabilities), key=lambda x: -x[1])


@pytest.fixture
def banana_store(bare_store: GraphStore) -> GraphStore:
    seed_reference_data(bare_store)
    for doc in legacy_documents():
        bare_store.write_measurement(doc, SYSTEM_USER)
    return bare_store


@pytest.mark.parametrize("bare_store", ["sqlite"], indirect=True)
def test_the_bananas_reference_category_settles_its_category(banana_store: GraphStore) -> None:
    banana = banana_store.find_object_instance(dataset=YCB_DATASET, dataset_id="011_banana")
    assert banana is not None and banana.category == "fruit"
    instance = {"dataset": YCB_DATASET, "dataset_id": "011_banana"}
    banana_store.write_measurement(look_document("look-banana", instance), SYSTEM_USER)
    top = ranked(banana_store, banana.id)
    assert top[0] == ("fruit", 1.0)
    belief = instance_belief(banana_store, banana.id, "category")
    assert any("stated category: fruit" in note for note in belief.notes)


@pytest.mark.parametrize("bare_store", ["sqlite"], indirect=True)
def test_disagreeing_sources_leave_an_unknown_object_uncertain(banana_store: GraphStore) -> None:
    (detector,) = legacy_documents("upload_dict_*_cat-vision_*.json")
    alone = copy.deepcopy(detector)
    alone["upload_id"], alone["object_instance"] = "unknown-detector", UNKNOWN
    banana_store.write_measurement(alone, SYSTEM_USER)
    found = banana_store.find_object_instance(**UNKNOWN)
    assert found is not None and found.category is None
    first = dict(ranked(banana_store, found.id))
    # the detector's exact 0.0 for fruit does not rule fruit out, nor its 0.58 make kettle sure
    assert first["fruit"] > 0.0 and first["kettle"] < 0.58
    banana_store.write_measurement(look_document("unknown-look", UNKNOWN), SYSTEM_USER)
    both = ranked(banana_store, found.id)
    # kettle first for one source, fruit for the other: the two together are less sure than
    # either, and the label neither ranked first (box) does not win
    assert both[0][1] <= 0.8
    assert both[0][1] < max(first.values()) + 0.2 and both[0][1] < 0.58
    assert both[0][0] != "box"
    belief = instance_belief(banana_store, found.id, "category")
    assert all(0.0 < p.p < 1.0 for p in belief.probabilities if p.label in ("fruit", "kettle"))
    # the detector was wrong on the one object of known label it saw (the banana): its error
    # rate is above the default, measured on that object
    (note,) = [n for n in belief.notes if "cat-vision" in n]
    assert "measured on 1 object of known label" in note
    assert float(note.split("error rate ")[1].split()[0]) > DEFAULT_ERROR["category"]


@pytest.mark.parametrize("bare_store", ["sqlite"], indirect=True)
def test_one_certain_source_never_makes_a_label_certain(bare_store: GraphStore) -> None:
    bare_store.create_user("lab", "lab@example.org", "Lab")
    sure = {
        "upload_id": "sure",
        "object_instance": UNKNOWN,
        "setup": [{"type": "sensor", "name": "camera"}],
        "estimates": [{"property": "category", "probabilities": [{"label": "mug", "p": 1.0}]}],
    }
    seed_reference_data(bare_store)
    bare_store.write_measurement(sure, "lab")
    found = bare_store.find_object_instance(**UNKNOWN)
    assert found is not None
    belief = {p.label: p.p for p in instance_belief(bare_store, found.id, "category").probabilities}
    # its output 1.0 enters as (1 - e) + e / L against e / L: strong, not absolute
    assert 0.5 < belief["mug"] < 0.99
    assert min(belief.values()) > 0.0


@pytest.mark.parametrize("bare_store", ["sqlite", "neo4j"], indirect=True)
def test_every_look_counts_as_an_independent_reading(bare_store: GraphStore) -> None:
    seed_reference_data(bare_store)
    instance = {"maker": "lab", "common_name": "a looked-at thing"}
    beliefs = []
    for k in range(3):
        bare_store.write_measurement(look_document(f"look-{k}", instance), SYSTEM_USER)
        found = bare_store.find_object_instance(**instance)
        assert found is not None
        beliefs.append(instance_belief(bare_store, found.id, "category"))
    p_fruit = [{p.label: p.p for p in b.probabilities}["fruit"] for b in beliefs]
    # the same output three times is three readings: each moves the belief further
    assert p_fruit[0] < p_fruit[1] < p_fruit[2]
    # exactly the prior times the product of the readings' likelihoods (1 - e) p + e / L
    (note,) = [n for n in beliefs[2].notes if "error rate" in n]
    assert "the default: no object of known label" in note
    error = DEFAULT_ERROR["category"]
    posterior = default_confusions()["category"].posterior("fruit")
    labels = [p.label for p in beliefs[2].probabilities]
    one = beliefs[0]
    prior = {p.label: p.p for p in one.probabilities}
    vec = [posterior.get(label, 0.0) for label in labels]
    total = sum(vec)
    # an output on a category is one on every category below it: each label's own share plus
    # its is-a ancestors'
    parents = {c.name: c.parents for c in bare_store.categories()}

    def ancestors(label: str) -> set[str]:
        found: set[str] = set()
        todo = list(parents.get(label, ()))
        while todo:
            up = todo.pop()
            if up not in found:
                found.add(up)
                todo.extend(parents.get(up, ()))
        return found

    share = dict(zip(labels, (v / total for v in vec), strict=True))
    inherited = [
        share[label] + sum(share.get(a, 0.0) for a in ancestors(label)) for label in labels
    ]
    lik = [(1 - error) * v + error / len(labels) for v in inherited]
    # the first belief is prior x lik; the third is prior x lik^3, so third ∝ first x lik^2
    expected = [prior[label] * lik[i] ** 2 for i, label in enumerate(labels)]
    norm = sum(expected)
    third = {p.label: p.p for p in beliefs[2].probabilities}
    for i, label in enumerate(labels):
        assert third[label] == pytest.approx(expected[i] / norm, rel=1e-9, abs=1e-12)
