"""The priors' stored statistics: incremental updates, deletions, rebuilds, migrations, on both
backends."""

from __future__ import annotations

import math
import threading
from typing import Any

import numpy as np
import pytest

from ipalm.graph.sqlite import SQLiteStore
from ipalm.graph.store import GraphStore, UploadItem
from ipalm.priors.lookup import category_prior, instance_belief, prior_updated
from tests.sqlite_versions import downgrade, latest_version


def mass_doc(
    uid: str,
    name: str,
    grams: float,
    std: float | None,
    *,
    category: str | None = "mug",
    setup: str = "scale",
    material: tuple[str, float] | None = None,
    soft: dict[str, float] | None = None,
) -> dict[str, Any]:
    """A document with a mass estimate, and optionally a material label or classifier output."""
    element: dict[str, Any] = {"mean": grams, "unit": "g"}
    if std is not None:
        element["std"] = std
    estimates: list[dict[str, Any]] = [{"property": "mass", "elements": [element]}]
    if material is not None:
        estimates.append(
            {
                "property": "material",
                "ground_truth": True,
                "probabilities": [{"label": material[0], "p": material[1]}],
            }
        )
    if soft is not None:
        estimates.append(
            {
                "property": "mat-vision",
                "probabilities": [{"label": k, "p": v} for k, v in soft.items()],
            }
        )
    obj: dict[str, Any] = {"maker": "lab", "common_name": name}
    if category is not None:
        obj["category"] = category
    return {
        "upload_id": uid,
        "object_instance": obj,
        "setup": [{"type": "sensor", "name": setup}],
        "estimates": estimates,
    }


@pytest.fixture
def lab(bare_store: GraphStore) -> GraphStore:
    bare_store.create_user("lab", "lab@example.org", "Lab")
    for material in ("ceramic", "glass", "metal"):
        bare_store.upsert_material(material)
    return bare_store


def _quantiles(store: GraphStore, category: str, prop: str) -> tuple[float, ...]:
    return tuple(v for _, v in category_prior(store, category, prop).quantiles)


def test_incremental_statistics_equal_a_rebuild_after_random_uploads_and_deletions(
    lab: GraphStore,
) -> None:
    rng = np.random.default_rng(42)
    ids: list[str] = []
    for step in range(120):
        if ids and rng.random() < 0.3:
            victim = ids.pop(int(rng.integers(len(ids))))
            assert lab.delete_measurement(victim)
            continue
        k = int(rng.integers(12))
        grams = float(300 * math.exp(rng.normal(0, 0.3)))
        std = [None, 0.0, 0.02 * grams, 0.3 * grams][int(rng.integers(4))]
        label = ("ceramic", "glass", "metal")[int(rng.integers(3))]
        doc = mass_doc(
            f"u{step}",
            f"mug {k}",
            grams,
            std,
            category=("mug", "bowl")[k % 2],
            setup=("scale", "arm")[int(rng.integers(2))],
            material=(label, 1.0) if rng.random() < 0.3 else None,
            soft={label: 0.7, "glass" if label != "glass" else "metal": 0.3}
            if rng.random() < 0.4
            else None,
        )
        ids.append(lab.write_measurement(doc, "lab").measurement_id)
    before = {c: _quantiles(lab, c, "mass") for c in ("mug", "bowl")}
    material_before = category_prior(lab, "mug", "material").probabilities
    check = lab.rebuild_priors(apply=False)
    assert check.equal, check.mismatches[:5]
    assert check.max_difference < 1e-9
    assert check.measurements == len(ids) and check.rebuilt_rows == check.stored_rows > 0
    applied = lab.rebuild_priors()
    assert applied.applied and applied.equal
    for category in ("mug", "bowl"):
        after = _quantiles(lab, category, "mass")
        assert np.allclose(after, before[category], rtol=1e-9, atol=0)
    material_after = category_prior(lab, "mug", "material").probabilities
    assert [p.label for p in material_after] == [p.label for p in material_before]
    assert np.allclose([p.p for p in material_after], [p.p for p in material_before], rtol=1e-9)


def test_a_corrupted_statistic_is_found_by_the_check_and_repaired_by_the_rebuild(
    lab: GraphStore,
) -> None:
    for i in range(5):
        lab.write_measurement(mass_doc(f"u{i}", f"mug {i}", 300.0 + i, 5.0), "lab")
    (row, *_) = lab.continuous_stats("mass")
    row.w *= 2
    lab._replace_prior_stats([row, *lab.continuous_stats("mass")[1:]], [])
    report = lab.rebuild_priors(apply=False)
    assert not report.equal and any("continuous" in m for m in report.mismatches)
    assert not lab.rebuild_priors(apply=False).equal  # a check writes nothing
    assert lab.rebuild_priors().applied
    assert lab.rebuild_priors(apply=False).equal


def test_an_upload_changes_only_its_own_rows_and_a_deletion_takes_its_evidence_back(
    lab: GraphStore,
) -> None:
    for i in range(6):
        lab.write_measurement(mass_doc(f"u{i}", f"mug {i}", 280.0 + 10 * i, 5.0), "lab")
    rows = {r.key: (r.n, r.w, r.s) for r in lab.continuous_stats("mass")}
    prior = _quantiles(lab, "mug", "mass")
    stamp = prior_updated(lab, "mug", "mass")
    extra = lab.write_measurement(mass_doc("extra", "mug 2", 900.0, 5.0), "lab")
    changed = {r.key for r in lab.continuous_stats("mass") if rows.get(r.key) != (r.n, r.w, r.s)}
    assert len(changed) == 1  # mug 2's row of this setup and method, and nothing else
    assert _quantiles(lab, "mug", "mass") != prior
    assert lab.delete_measurement(extra.measurement_id)
    again = {r.key: (r.n, r.w, r.s) for r in lab.continuous_stats("mass")}
    for key, (n, w, s) in rows.items():
        assert again[key][0] == n
        assert math.isclose(again[key][1], w, rel_tol=1e-12)
        assert math.isclose(again[key][2], s, rel_tol=1e-12)
    assert np.allclose(_quantiles(lab, "mug", "mass"), prior, rtol=1e-9)
    later = prior_updated(lab, "mug", "mass")
    assert stamp is not None and later is not None and later > stamp
    assert not lab.delete_measurement(extra.measurement_id)


def test_deleting_an_instances_only_measurement_removes_the_instance_from_the_prior(
    lab: GraphStore,
) -> None:
    results = [
        lab.write_measurement(mass_doc(f"u{i}", f"mug {i}", 300.0 + i, 5.0), "lab")
        for i in range(4)
    ]
    assert category_prior(lab, "mug", "mass").instance_count == 4
    lab.delete_measurement(results[0].measurement_id)
    prior = category_prior(lab, "mug", "mass")
    assert (prior.instance_count, prior.measurement_count) == (3, 3)
    tombstones = [r for r in lab.continuous_stats("mass") if r.n == 0]
    assert len(tombstones) == 1 and tombstones[0].w == 0.0 and tombstones[0].s == 0.0


def test_concurrent_uploads_to_the_same_instances_lose_no_update(lab: GraphStore) -> None:
    errors: list[BaseException] = []

    def work(worker: int) -> None:
        try:
            for i in range(15):
                doc = mass_doc(f"w{worker}-{i}", f"mug {i % 3}", 300.0 + worker + i, 3.0)
                lab.write_measurement(doc, "lab")
        except BaseException as exc:
            errors.append(exc)

    threads = [threading.Thread(target=work, args=(w,)) for w in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
    prior = category_prior(lab, "mug", "mass")
    assert (prior.instance_count, prior.measurement_count) == (3, 60)
    assert lab.rebuild_priors(apply=False).equal


def test_an_instance_of_unknown_category_moves_to_its_category_once_known(
    lab: GraphStore,
) -> None:
    for i in range(8):
        lab.write_measurement(mass_doc(f"m{i}", f"mug {i}", 300.0 * (1 + 0.05 * i), 10.0), "lab")
    for i in range(8):
        lab.write_measurement(
            mass_doc(f"b{i}", f"bowl {i}", 900.0 * (1 + 0.05 * i), 10.0, category="bowl"), "lab"
        )
    stranger, _, _ = lab.upsert_object_instance({"maker": "lab", "common_name": "mystery"}, "lab")
    unknown = instance_belief(lab, stranger.id, "mass")
    assert unknown.category == "(every category)" and unknown.instance_count == 16
    stamp = prior_updated(lab, "mug", "mass")
    lab.write_measurement(
        mass_doc("late", "mystery", 310.0, 30.0, category=None), "lab"
    )  # no category yet: counts for the root only
    assert category_prior(lab, "mug", "mass").instance_count == 8
    lab.write_measurement(mass_doc("known", "mystery", 305.0, 30.0, category="mug"), "lab")
    known = instance_belief(lab, stranger.id, "mass")
    assert known.category == "mug" and known.instance_count == 8
    assert category_prior(lab, "mug", "mass").instance_count == 9
    after = prior_updated(lab, "mug", "mass")
    assert stamp is not None and after is not None and after > stamp


def test_setup_bias_is_estimated_from_shared_instances(lab: GraphStore) -> None:
    rng = np.random.default_rng(7)
    docs = []
    for i in range(12):
        true = float(300 * math.exp(rng.normal(0, 0.3)))
        docs.append(mass_doc(f"a{i}", f"mug {i}", true * math.exp(rng.normal(0, 0.01)), 3.0))
        docs.append(
            mass_doc(
                f"b{i}", f"mug {i}", 1.2 * true * math.exp(rng.normal(0, 0.01)), 3.6, setup="arm"
            )
        )
    lab.write_measurements([UploadItem(d) for d in docs], "lab")
    biases = {b.setup_id: b for b in category_prior(lab, "mug", "mass").setup_biases}
    assert len(biases) == 2
    factors = sorted(b.factor for b in biases.values())
    assert math.isclose(factors[0], 1 / 1.2, rel_tol=0.02)
    assert math.isclose(factors[1], 1.2, rel_tol=0.02)
    assert all(b.instances == 12 and 0 < b.std < 0.01 for b in biases.values())


def test_a_categorical_belief_follows_the_instances_own_labels(lab: GraphStore) -> None:
    docs = [
        mass_doc(f"g{i}", f"mug {i}", 300.0, 5.0, material=("ceramic" if i < 8 else "glass", 1.0))
        for i in range(10)
    ]
    docs.append(mass_doc("s", "odd mug", 300.0, 5.0, soft={"metal": 0.9, "ceramic": 0.1}))
    docs.append(mass_doc("h", "labelled mug", 300.0, 5.0, material=("glass", 1.0)))
    lab.write_measurements([UploadItem(d) for d in docs], "lab")
    odd = lab.find_object_instance(maker="lab", common_name="odd mug")
    labelled = lab.find_object_instance(maker="lab", common_name="labelled mug")
    fresh, _, _ = lab.upsert_object_instance(
        {"maker": "lab", "common_name": "new mug", "category": "mug"}, "lab"
    )
    assert odd is not None and labelled is not None
    prior = {p.label: p for p in category_prior(lab, "mug", "material").probabilities}
    new = {p.label: p for p in instance_belief(lab, fresh.id, "material").probabilities}
    assert math.isclose(new["ceramic"].p, prior["ceramic"].p, rel_tol=1e-9)
    soft = {p.label: p for p in instance_belief(lab, odd.id, "material").probabilities}
    # one classifier of unmeasured reliability: the default material error rate (the CTU
    # mat-vision's, 0.757) leaves its 0.9 weak evidence, never a certainty
    assert soft["metal"].p > 1.5 * prior["metal"].p and soft["metal"].p > new["metal"].p
    assert soft["metal"].p < 0.5 and soft["ceramic"].p > 0.5 * prior["ceramic"].p
    assert soft["metal"].lower < soft["metal"].p < soft["metal"].upper
    assert abs(sum(p.p for p in soft.values()) - 1) < 1e-9
    hard = {p.label: p.p for p in instance_belief(lab, labelled.id, "material").probabilities}
    assert hard["glass"] == 1.0 and hard["ceramic"] == 0.0


def test_a_sqlite_store_from_before_the_statistics_gets_them_on_setup(tmp_path: Any) -> None:
    from ipalm.graph import open_store

    store = open_store(f"sqlite:///{tmp_path}/old.db", str(tmp_path / "files"))
    assert isinstance(store, SQLiteStore)
    store.setup()
    store.create_user("lab", "lab@example.org", "Lab")
    for i in range(5):
        store.write_measurement(mass_doc(f"u{i}", f"mug {i}", 300.0 + i, 5.0), "lab")
    expected = _quantiles(store, "mug", "mass")
    store.close()
    downgrade(tmp_path / "old.db", 2)
    store = open_store(f"sqlite:///{tmp_path}/old.db", str(tmp_path / "files"))
    store.setup()
    assert store.schema_version() == latest_version()  # type: ignore[attr-defined]
    assert np.allclose(_quantiles(store, "mug", "mass"), expected, rtol=1e-12)
    store.close()


def test_a_neo4j_store_from_before_the_statistics_gets_them_on_setup(
    request: pytest.FixtureRequest, tmp_path: Any
) -> None:
    from tests.conftest import make_store

    store = make_store("neo4j", tmp_path, request)
    store.create_user("lab", "lab@example.org", "Lab")
    for i in range(5):
        store.write_measurement(mass_doc(f"u{i}", f"mug {i}", 300.0 + i, 5.0), "lab")
    expected = _quantiles(store, "mug", "mass")
    from ipalm.graph.neo4j import Neo4jStore

    assert isinstance(store, Neo4jStore)
    store._write(  # back to schema version 1
        lambda tx: store._run(
            tx,
            "MATCH (p:PriorEvidence) DELETE p WITH count(*) AS c"
            " MATCH (v:SchemaVersion) SET v.version = 1",
        )
    )
    assert store.counts()["continuousEvidence"] == 0
    store.setup()
    assert store.counts()["continuousEvidence"] == 5
    assert np.allclose(_quantiles(store, "mug", "mass"), expected, rtol=1e-12)


def test_a_zero_or_missing_std_is_floored_and_the_upload_says_so(lab: GraphStore) -> None:
    zero = lab.write_measurement(mass_doc("z", "mug z", 300.0, 0.0), "lab")
    (warning,) = zero.warnings
    assert warning.startswith("estimates[0].elements[0].std: 0.0 is below 0.1% of the value")
    missing = lab.write_measurement(mass_doc("n", "mug n", 300.0, None), "lab")
    assert missing.warnings == (
        "estimates[0].elements[0].std: no std; the priors take a relative std of 25%",
    )
    fine = lab.write_measurement(mass_doc("f", "mug f", 300.0, 9.0), "lab")
    assert fine.warnings == ()
    obj = lab.find_object_instance(maker="lab", common_name="mug z")
    assert obj is not None
    (row,) = lab.continuous_stats("mass", object_ids=[obj.id])
    assert row.floored == 1 and math.isclose(row.w, 1e6)


def test_a_ground_truth_category_estimate_gives_an_uncategorised_instance_its_category(
    lab: GraphStore,
) -> None:
    lab.create_user("other", "other@example.org", "Lab")
    for i in range(4):
        lab.write_measurement(mass_doc(f"m{i}", f"mug {i}", 300.0 + i, 5.0), "lab")
    doc = mass_doc("gt", "mystery", 310.0, 5.0, category=None)
    doc["estimates"].append(
        {"property": "category", "ground_truth": True, "probabilities": [{"label": "mug", "p": 1}]}
    )
    result = lab.write_measurement(doc, "lab")
    assert result.warnings == (
        "object_instance.category: 'mug', from the ground-truth estimate estimates[1]",
    )
    found = lab.find_object_instance(maker="lab", common_name="mystery")
    assert found is not None and found.category == "mug"
    assert category_prior(lab, "mug", "mass").instance_count == 5
    lab.write_measurement(mass_doc("x", "theirs", 1.0, 0.1, category=None), "other")
    doc = mass_doc("gt2", "theirs", 1.0, 0.1, category=None)
    doc["estimates"].append(
        {"property": "category", "ground_truth": True, "probabilities": [{"label": "mug", "p": 1}]}
    )
    refused = lab.write_measurement(doc, "lab")
    assert any("only the object's owner" in w for w in refused.warnings)
    theirs = lab.find_object_instance(maker="lab", common_name="theirs")
    assert theirs is not None and theirs.category is None
