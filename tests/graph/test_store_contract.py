"""The store contract, run against both backends (a real SQLite file and a real Neo4j)."""

from __future__ import annotations

import copy
import math
import threading
from datetime import timedelta
from typing import Any

import pytest

from ipalm.graph.errors import Conflict, DocumentError, NotFound, PayloadTooLarge
from ipalm.graph.files import FileStore
from ipalm.graph.model import MeasurementFilter, ObjectFilter
from ipalm.graph.paging import MAX_PAGE_SIZE
from ipalm.graph.store import COUNTED_KINDS, GraphStore, UploadItem
from ipalm.graph.timestamps import utc_now
from tests.samples import legacy_shaped_document, sample_files


def full_document(upload_id: str = "full-1") -> dict[str, Any]:
    return {
        "upload_id": upload_id,
        "object_instance": {
            "dataset": "ycb",
            "dataset_id": "011_banana",
            "common_name": "banana",
            "category": "banana",
            "other": {"colour": "yellow"},
        },
        "setup": [
            {"type": "arm", "name": "kinova_gen3_6dof", "parameters": {"dof": 6}},
            {"type": "gripper", "name": "robotiq_2f85", "output_quantities": ["current"]},
            {"type": "camera", "name": "intel_d435"},
        ],
        "sensor_outputs": [
            {
                "sensor": "robotiq_2f85",
                "quantity": "current",
                "unit": "A",
                "values": [0.0, 0.07999999821186066, 0.98, 1e-300],
            },
            {"sensor": "intel_d435", "quantity": "image", "file": "C:\\Users\\jhart\\img_cam1.png"},
        ],
        "estimates": [
            {
                "property": "mass",
                "method": "scale",
                "ground_truth": True,
                "algorithm": {"repository": "https://example.org/weigh", "version": "1.2"},
                "elements": [{"mean": 118.0, "std": 2.0, "unit": "g", "other": {"n": 3}}],
            },
            {
                "property": "size",
                "elements": [
                    {"name": "x", "mean": 85.0, "std": 5.0, "unit": "mm"},
                    {"name": "y", "mean": 35.0, "std": 5.0, "unit": "mm"},
                    {"name": "z", "mean": 190.0, "std": 5.0, "unit": "mm"},
                ],
            },
            {
                "property": "mat-vision",
                "algorithm": {"repository": "https://github.com/hartvjir/detectron2"},
                "probabilities": [
                    {"label": "plastic", "p": 0.3},
                    {"label": "banana-peel", "p": 0.7},
                ],
            },
        ],
        "grasp": {
            "translation": [0.0, 0.0, 0.02],
            "rotation": {"quaternion": [0, 0, 0, 1]},
            "grasped": True,
            "closing_speed": 0.05,
            "max_effort": 40,
            "effort_unit": "N",
        },
        "object_pose": {
            "translation": [0.465, -0.013, 0.081],
            "rotation": {"euler": [173.309, 15.525, -21.009], "unit": "deg"},
        },
        "gripper_pose": {
            "translation": [0.4, 0.03, 0.16],
            "rotation": {"euler": [-180.0, 0.0, 0.0], "unit": "deg"},
            "grasped": True,
        },
        "ground_truth": False,
        "method": "elasticity",
        "image": "photo.png",
        "measured_at": "2022-04-29T16:51:04Z",
    }


FULL_FILES = {"C:\\Users\\jhart\\img_cam1.png": b"\x89PNG fake image", "photo.png": b"photo bytes"}


def snapshot(store: GraphStore) -> tuple[str, dict[str, int]]:
    return store.digest(), store.counts()


# -- schema --------------------------------------------------------------------------------


def test_setup_is_idempotent(store: GraphStore) -> None:
    store.write_measurement(full_document(), "alice", FULL_FILES)
    before = snapshot(store)
    store.setup()
    store.setup()
    assert snapshot(store) == before
    names = {p.name for p in store.properties()}
    assert {"mass", "density", "elasticity", "volume", "size", "material", "category"} <= names


# -- writing and reading -------------------------------------------------------------------


def test_a_full_document_round_trips(store: GraphStore) -> None:
    result = store.write_measurement(full_document(), "alice", FULL_FILES)
    assert result.created and result.warnings == ()
    m = store.get_measurement(result.measurement_id)
    assert m is not None
    assert (m.upload_id, m.owner, m.method, m.ground_truth) == (
        "full-1",
        "alice",
        "elasticity",
        False,
    )
    assert m.measured_at is not None and m.measured_at.isoformat() == "2022-04-29T16:51:04+00:00"
    obj = m.object_instance
    assert (obj.dataset, obj.dataset_id, obj.common_name, obj.category) == (
        "ycb",
        "011_banana",
        "banana",
        "banana",
    )
    assert obj.other == {"colour": "yellow"}
    assert sorted((e.type, e.name) for e in m.setup.elements) == [
        ("arm", "kinova_gen3_6dof"),
        ("camera", "intel_d435"),
        ("gripper", "robotiq_2f85"),
    ]
    arm = next(e for e in m.setup.elements if e.type == "arm")
    assert arm.parameters == {"dof": 6}
    current, image = m.sensor_outputs
    assert current.sensor_name == "robotiq_2f85" and current.unit == "A"
    assert current.values == (0.0, 0.07999999821186066, 0.98, 1e-300)
    assert image.values is None and image.file is not None
    assert image.file.name == "C:\\Users\\jhart\\img_cam1.png"
    assert store.files.read(image.file.sha256) == FULL_FILES["C:\\Users\\jhart\\img_cam1.png"]
    assert m.image is not None and store.files.read(m.image.sha256) == b"photo bytes"
    assert m.image.media_type == "image/png"
    mass, size, material = m.estimates
    assert (mass.property, mass.kind, mass.method, mass.ground_truth) == (
        "mass",
        "continuous",
        "scale",
        True,
    )
    assert mass.algorithm is not None and mass.algorithm.version == "1.2"
    (element,) = mass.elements
    assert element.mean == pytest.approx(0.118) and element.std == pytest.approx(0.002)
    assert (element.unit, element.input_unit, element.other) == ("kg", "g", {"n": 3})
    assert [e.name for e in size.elements] == ["x", "y", "z"]
    assert [e.mean for e in size.elements] == pytest.approx([0.085, 0.035, 0.19])
    assert (material.property, material.method) == ("material", "mat-vision")
    assert [(p.label, p.label_kind, p.p) for p in material.probabilities] == [
        ("plastic", "material", 0.3),
        ("banana-peel", "material", 0.7),
    ]
    assert m.grasp is not None
    assert (m.grasp.grasped, m.grasp.closing_speed, m.grasp.max_effort, m.grasp.effort_unit) == (
        True,
        0.05,
        40.0,
        "N",
    )
    assert m.object_pose is not None and m.gripper_pose is not None
    assert m.object_pose.translation == (0.465, -0.013, 0.081)
    assert math.isclose(sum(c * c for c in m.object_pose.rotation), 1.0)
    assert m.gripper_pose.grasped is True
    assert m.gripper_pose.rotation == pytest.approx((1.0, 0.0, 0.0, 0.0), abs=1e-12)


def test_the_same_upload_id_writes_nothing_the_second_time(store: GraphStore) -> None:
    first = store.write_measurement(full_document(), "alice", FULL_FILES)
    before = snapshot(store)
    again = store.write_measurement(full_document(), "alice", FULL_FILES)
    assert (again.created, again.measurement_id) == (False, first.measurement_id)
    assert snapshot(store) == before


def test_a_batch_is_one_transaction_and_dedupes_within_itself(store: GraphStore) -> None:
    docs = [legacy_shaped_document(i, object_count=3) for i in range(6)]
    items = [UploadItem(d, sample_files(d)) for d in docs]
    items.append(UploadItem(docs[0], sample_files(docs[0])))
    results = store.write_measurements(items, "alice")
    assert [r.created for r in results] == [True] * 6 + [False]
    assert results[-1].measurement_id == results[0].measurement_id
    counts = store.counts()
    assert tuple(counts) == COUNTED_KINDS
    assert counts["measurements"] == 6 and counts["objectInstances"] == 3
    assert counts["setups"] == 1 and counts["setupElements"] == 5


def test_a_bad_document_in_a_batch_stores_nothing(store: GraphStore) -> None:
    store.write_measurement(full_document("earlier"), "alice", FULL_FILES)
    before = snapshot(store)
    docs = [legacy_shaped_document(i) for i in range(4)]
    docs[2]["estimates"][0]["elements"][0]["mean"] = math.nan
    docs[3]["setup"] = []
    with pytest.raises(DocumentError) as info:
        store.write_measurements([UploadItem(d, sample_files(d)) for d in docs], "alice")
    paths = {e.path for e in info.value.errors}
    assert "[2].estimates[0].elements[0].mean" in paths
    assert "[3].setup" in paths
    assert snapshot(store) == before


BAD_DOCUMENTS: list[tuple[str, Any, str]] = [
    ("missing object", lambda d: d.pop("object_instance"), "object_instance"),
    ("missing setup", lambda d: d.pop("setup"), "setup"),
    ("wrong type", lambda d: d.update(sensor_outputs="many"), "sensor_outputs"),
    (
        "NaN mean",
        lambda d: d["estimates"][0]["elements"][0].update(mean=math.nan),
        "estimates[0].elements[0].mean",
    ),
    (
        "infinite std",
        lambda d: d["estimates"][0]["elements"][0].update(std=math.inf),
        "estimates[0].elements[0].std",
    ),
    (
        "huge after conversion",
        lambda d: d["estimates"][0]["elements"][0].update(mean=1e308, unit="Gg"),
        "estimates[0].elements[0].mean",
    ),
    (
        "probability outside",
        lambda d: d["estimates"][2]["probabilities"][0].update(p=1.5),
        "estimates[2].probabilities[0].p",
    ),
    (
        "probabilities sum to 7",
        lambda d: d["estimates"][2].update(probabilities=[{"label": "a", "p": 1.0}] * 7),
        "estimates[2]",
    ),
    (
        "negative std",
        lambda d: d["estimates"][0]["elements"][0].update(std=-1.0),
        "estimates[0].elements[0].std",
    ),
    (
        "std over 100 times the mean",
        lambda d: d["estimates"][0]["elements"][0].update(mean=118.0, std=11_801.0),
        "estimates[0].elements[0].std",
    ),
    ("2-vector", lambda d: d["grasp"].update(translation=[0.0, 1.0]), "grasp.translation"),
    (
        "non-unit quaternion",
        lambda d: d["grasp"].update(rotation={"quaternion": [1, 1, 1, 1]}),
        "grasp.rotation.quaternion",
    ),
    (
        "unknown unit",
        lambda d: d["estimates"][0]["elements"][0].update(unit="bananas"),
        "estimates[0].elements[0].unit",
    ),
    (
        "wrong dimension",
        lambda d: d["estimates"][1]["elements"][0].update(unit="kg"),
        "estimates[1].elements[0].unit",
    ),
    ("missing file", lambda d: d.update(image="absent.png"), "image"),
    (
        "unknown property",
        lambda d: d["estimates"][0].update(property="karma"),
        "estimates[0].property",
    ),
    (
        "unknown sensor",
        lambda d: d["sensor_outputs"][0].update(sensor="lidar"),
        "sensor_outputs[0].sensor",
    ),
    ("unknown key", lambda d: d["grasp"].update(position=[0, 0, 0]), "grasp.position"),
]


@pytest.mark.parametrize("name, mutate, path", BAD_DOCUMENTS, ids=[b[0] for b in BAD_DOCUMENTS])
def test_a_rejected_document_leaves_the_store_unchanged(
    store: GraphStore, name: str, mutate: Any, path: str
) -> None:
    store.write_measurement(full_document("kept"), "alice", FULL_FILES)
    before = snapshot(store)
    blobs = list(store.files)
    doc = full_document("rejected")
    mutate(doc)
    with pytest.raises(DocumentError) as info:
        store.write_measurement(
            doc, "alice", {**FULL_FILES, "new.bin": b"new"} if False else FULL_FILES
        )
    assert path in {e.path for e in info.value.errors}, info.value.errors
    assert snapshot(store) == before
    assert list(store.files) == blobs


def test_an_unknown_object_id_is_rejected_by_the_store_with_nothing_written(
    store: GraphStore,
) -> None:
    before = snapshot(store)
    doc = full_document()
    doc["object_instance"] = {"id": "no-such-object"}
    with pytest.raises(DocumentError) as info:
        store.write_measurement(doc, "alice", FULL_FILES)
    assert [e.path for e in info.value.errors] == ["object_instance.id"]
    assert snapshot(store) == before
    assert list(store.files) == []


def test_a_file_over_the_limit_is_refused_before_anything_is_kept(
    store: GraphStore, tmp_path: Any
) -> None:
    store.files = FileStore(tmp_path / "small-files", max_bytes=10)
    before = snapshot(store)
    with pytest.raises(PayloadTooLarge, match=r"photo\.png"):
        store.write_measurement(
            full_document(),
            "alice",
            {"C:\\Users\\jhart\\img_cam1.png": b"ok", "photo.png": b"x" * 11},
        )
    assert snapshot(store) == before
    assert list(store.files) == []


def test_an_unknown_owner_is_not_found(store: GraphStore) -> None:
    with pytest.raises(NotFound):
        store.write_measurement(full_document(), "mallory", FULL_FILES)


def test_file_names_from_documents_never_become_paths(store: GraphStore, tmp_path: Any) -> None:
    doc = full_document()
    names = ["..\\..\\x", "/etc/passwd", "C:\\Users\\evil.png", "../../../tmp/owned"]
    doc["sensor_outputs"] = [
        {"sensor": "intel_d435", "quantity": f"q{i}", "file": n} for i, n in enumerate(names)
    ]
    doc.pop("image")
    files = {n: f"content {i}".encode() for i, n in enumerate(names)}
    result = store.write_measurement(doc, "alice", files)
    m = store.get_measurement(result.measurement_id)
    assert m is not None
    assert [o.file.name for o in m.sensor_outputs if o.file] == names
    root = store.files.root.resolve()
    stored = [p for p in root.rglob("*") if p.is_file()]
    assert len(stored) == 4
    assert all(p.resolve().is_relative_to(root) and len(p.name) == 64 for p in stored)
    assert not (tmp_path.parent / "owned").exists()


# -- objects -------------------------------------------------------------------------------


def test_objects_are_matched_by_dataset_id_and_differences_are_reported(store: GraphStore) -> None:
    first = store.write_measurement(full_document("a"), "alice", FULL_FILES)
    doc = full_document("b")
    doc["object_instance"] = {
        "dataset": "ycb",
        "dataset_id": "011_banana",
        "common_name": "banana_ycb",
        "maker": "YCB",
    }
    second = store.write_measurement(doc, "alice", FULL_FILES)
    a = store.get_measurement(first.measurement_id)
    b = store.get_measurement(second.measurement_id)
    assert a is not None and b is not None
    assert a.object_instance.id == b.object_instance.id
    assert b.object_instance.common_name == "banana"
    assert b.object_instance.maker == "YCB"
    assert second.warnings == (
        "object_instance.common_name: 'banana_ycb' differs from the stored 'banana';"
        " the stored value is kept",
    )
    assert store.counts()["objectInstances"] == 1


def test_upsert_and_find_objects(store: GraphStore) -> None:
    sponge, created, warnings = store.upsert_object_instance(
        {"maker": "Spontex", "common_name": "sponge", "category": "sponge"}, "alice"
    )
    assert created and warnings == []
    again, created_again, _ = store.upsert_object_instance(
        {"maker": "Spontex", "common_name": "sponge"}, "alice"
    )
    assert (again.id, created_again) == (sponge.id, False)
    assert store.find_object_instance(maker="Spontex", common_name="sponge") == sponge
    assert store.find_object_instance(common_name="sponge") is None
    assert store.find_object_instance(dataset="ycb", dataset_id="nope") is None
    assert store.get_object_instances([sponge.id, "missing"]) == [sponge, None]
    filled, _, _ = store.upsert_object_instance({"id": sponge.id, "other": {"w": 1}}, "alice")
    assert filled.other == {"w": 1} and filled.category == "sponge"
    with pytest.raises(DocumentError) as info:
        store.upsert_object_instance({"common_name": "nameless"}, "alice")
    assert info.value.errors[0].path == "object_instance"


def test_same_object_links_are_transitive(store: GraphStore) -> None:
    ids = [
        store.upsert_object_instance({"dataset": ds, "dataset_id": "banana"}, "alice")[0].id
        for ds in ("ycb", "lab", "other", "unrelated")
    ]
    store.mark_same_object(ids[0], ids[1])
    store.mark_same_object(ids[2], ids[1])
    store.mark_same_object(ids[1], ids[0])
    assert store.same_objects(ids[0]) == sorted(ids[1:3])
    assert store.same_objects(ids[3]) == []
    assert store.counts()["sameObjectLinks"] == 2
    assert store.same_object_links() == sorted(
        [tuple(sorted((ids[0], ids[1]))), tuple(sorted((ids[1], ids[2])))]
    )
    with pytest.raises(NotFound):
        store.mark_same_object(ids[0], "missing")
    with pytest.raises(DocumentError):
        store.mark_same_object(ids[0], ids[0])


# -- listing -------------------------------------------------------------------------------


def _load_samples(store: GraphStore, n: int, **kw: Any) -> list[str]:
    docs = [legacy_shaped_document(i, **kw) for i in range(n)]
    results = store.write_measurements([UploadItem(d, sample_files(d)) for d in docs], "alice")
    return [r.measurement_id for r in results]


def test_pages_cover_everything_once_in_order(store: GraphStore) -> None:
    ids = _load_samples(store, 23, object_count=5)
    seen: list[str] = []
    after = None
    while True:
        page = store.list_measurements(first=5, after=after)
        assert page.total_count == 23
        seen += [m.id for m in page.items]
        if not page.has_next_page:
            break
        after = page.end_cursor
    assert len(seen) == 23 and set(seen) == set(ids)
    created = [store.get_measurement(i).created for i in seen]  # type: ignore[union-attr]
    assert created == sorted(created)
    backwards = store.list_measurements(first=50, order="-created")
    assert [m.id for m in backwards.items] == seen[::-1]


def test_filters(store: GraphStore) -> None:
    _load_samples(store, 16, object_count=8)
    store.create_user("bob", "bob@example.org", "TUD")
    gt = full_document("gt")
    gt["ground_truth"] = True
    gt_id = store.write_measurement(gt, "bob", FULL_FILES).measurement_id
    store.upsert_category("mug", parents=["drinkware"])
    store.upsert_category("drinkware", parents=["container"])

    def count(**kw: Any) -> int:
        return store.list_measurements(MeasurementFilter(**kw), first=50).total_count

    assert count() == 17
    assert count(dataset="sample") == 16 and count(dataset="ycb") == 1
    assert count(owner="bob") == 1 and count(owner="nobody") == 0
    assert count(ground_truth=True) == 1 and count(ground_truth=False) == 16
    assert count(property="elasticity") == 4 and count(property="mat-sound") == 5
    assert count(property="material") == 5
    assert (
        count(setup_element="robotiq_2f85") == 17 and count(setup_element="kinova_gen3_6dof") == 17
    )
    assert count(setup_element="intel_d435") == 17 and count(setup_element="lidar") == 0
    assert count(category="mug") == 4 and count(category="container") == 4
    assert count(category="banana") == 5
    some = store.list_measurements(first=1).items[0]
    assert count(object_instance=some.object_instance.id) == 2
    now = utc_now()
    assert count(created_after=now - timedelta(hours=1)) == 17
    assert count(created_before=now - timedelta(hours=1)) == 0
    page = store.list_measurements(MeasurementFilter(ground_truth=True, owner="bob"))
    assert [m.id for m in page.items] == [gt_id]
    with pytest.raises(DocumentError):
        count(property="karma")


def test_bad_paging_arguments_are_rejected(store: GraphStore) -> None:
    with pytest.raises(DocumentError, match="first"):
        store.list_measurements(first=MAX_PAGE_SIZE + 1)
    with pytest.raises(DocumentError, match="first"):
        store.list_measurements(first=0)
    with pytest.raises(DocumentError, match="cursor"):
        store.list_measurements(after="not-a-cursor")


def test_reading_a_page_costs_the_same_round_trips_for_5_and_50(store: GraphStore) -> None:
    _load_samples(store, 60, object_count=7)
    costs = []
    for size in (5, 50):
        store.round_trips = 0
        page = store.list_measurements(first=size)
        assert len(page.items) == size
        assert all(m.estimates and m.sensor_outputs and m.setup.elements for m in page.items)
        costs.append(store.round_trips)
    assert costs[0] == costs[1]
    store.round_trips = 0
    assert (
        len(store.get_measurements([m.id for m in store.list_measurements(first=50).items])) == 50
    )


# -- deleting ------------------------------------------------------------------------------


def test_delete_removes_the_measurement_and_what_it_owns(store: GraphStore) -> None:
    keep = store.write_measurement(full_document("keep"), "alice", FULL_FILES)
    before = store.counts()
    gone = store.write_measurement(full_document("gone"), "alice", FULL_FILES)
    assert store.delete_measurement(gone.measurement_id)
    assert store.get_measurement(gone.measurement_id) is None
    assert store.counts() == before
    assert store.get_measurement(keep.measurement_id) is not None
    assert not store.delete_measurement(gone.measurement_id)


def test_the_content_version_moves_with_every_write_and_only_then(store: GraphStore) -> None:
    start = store.content_version()
    written = store.write_measurement(full_document("v1"), "alice", FULL_FILES)
    after_write = store.content_version()
    assert after_write > start
    store.get_measurement(written.measurement_id)
    store.counts()
    assert store.content_version() == after_write  # reads leave it
    bad = legacy_shaped_document(1)
    bad["setup"] = []
    with pytest.raises(DocumentError):
        store.write_measurement(bad, "alice")
    assert store.content_version() == after_write  # a rolled-back write leaves it
    assert store.delete_measurement(written.measurement_id)
    after_delete = store.content_version()
    assert after_delete > after_write
    store.create_user("carol", "carol@example.org", "Lab", "hash")
    assert store.content_version() > after_delete


@pytest.mark.parametrize("bare_store", ["neo4j"], indirect=True)
def test_dropping_a_neo4j_store_moves_its_content_version_on(bare_store: GraphStore) -> None:
    from ipalm.graph.neo4j import Neo4jStore

    assert isinstance(bare_store, Neo4jStore)
    bare_store.create_user("dora", "dora@example.org", "Lab", "hash")
    before = bare_store.content_version()
    bare_store.drop_everything()
    # a cache of answers read before the drop never meets its version number again
    assert bare_store.content_version() > before


# -- vocabulary and users ------------------------------------------------------------------


def test_new_labels_become_vocabulary_introduced_by_the_uploader(store: GraphStore) -> None:
    store.upsert_material("plastic")
    store.upsert_material("soft-plastic", parent="plastic")
    store.write_measurement(full_document(), "alice", FULL_FILES)
    materials = {m.name: m for m in store.materials()}
    assert materials["banana-peel"].introduced_by == "alice"
    assert materials["plastic"].introduced_by is None
    assert materials["soft-plastic"].parent == "plastic"
    categories = {c.name: c for c in store.categories()}
    assert categories["banana"].introduced_by == "alice"
    store.set_label_alias("category", "foodbox", "box")
    assert store.label_aliases("category") == {"foodbox": "box"}
    with pytest.raises(DocumentError, match="cycle"):
        store.upsert_material("plastic", parent="soft-plastic")


def test_category_cycles_are_refused(store: GraphStore) -> None:
    store.upsert_category("mug", parents=["drinkware"])
    store.upsert_category("drinkware", parents=["container"])
    with pytest.raises(DocumentError, match="cycle"):
        store.upsert_category("container", parents=["mug"])
    assert {c.name: c.parents for c in store.categories()}["mug"] == ("drinkware",)


def test_usernames_and_emails_are_unique(store: GraphStore) -> None:
    with pytest.raises(Conflict, match="username"):
        store.create_user("alice", "other@example.org", "CTU")
    with pytest.raises(Conflict, match="email"):
        store.create_user("alice2", "alice@example.org", "CTU")
    user = store.get_user("alice")
    assert user is not None and user.organization == "CTU" and not user.is_admin


def test_concurrent_writes_of_one_upload_id_store_it_once(store: GraphStore) -> None:
    doc = legacy_shaped_document(3)
    results: list[Any] = []
    errors: list[BaseException] = []

    def upload() -> None:
        try:
            results.append(store.write_measurement(copy.deepcopy(doc), "alice", sample_files(doc)))
        except BaseException as exc:
            errors.append(exc)

    threads = [threading.Thread(target=upload) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
    assert sum(r.created for r in results) == 1
    assert len({r.measurement_id for r in results}) == 1
    assert store.counts()["measurements"] == 1


# -- accounts, listings and ownership ------------------------------------------------------


def test_tokens_identify_active_users_until_revoked(store: GraphStore) -> None:
    token = store.create_token("alice", "a" * 64, name="laptop")
    assert token.username == "alice" and token.revoked is None
    user = store.user_for_token("a" * 64)
    assert user is not None and user.username == "alice" and user.active
    assert store.user_for_token("b" * 64) is None
    store.set_user_active("alice", False)
    assert store.user_for_token("a" * 64) is None
    store.set_user_active("alice", True)
    assert store.user_for_token("a" * 64) is not None
    assert store.revoke_token("a" * 64)
    assert not store.revoke_token("a" * 64)
    assert store.user_for_token("a" * 64) is None
    (listed,) = store.tokens("alice")
    assert listed.name == "laptop" and listed.revoked is not None
    with pytest.raises(NotFound):
        store.create_token("nobody", "c" * 64)
    with pytest.raises(NotFound):
        store.set_user_active("nobody", False)
    assert [u.username if u else None for u in store.get_users(["alice", "x", "alice"])] == [
        "alice",
        None,
        "alice",
    ]


def test_only_the_owner_fills_an_objects_empty_fields(store: GraphStore) -> None:
    store.create_user("bob", "bob@example.org", "TUD")
    mine, _, _ = store.upsert_object_instance({"maker": "CTU", "common_name": "sponge"}, "alice")
    assert mine.owner == "alice"
    _, _, warnings = store.upsert_object_instance(
        {"maker": "CTU", "common_name": "sponge", "category": "sponge"}, "bob"
    )
    assert warnings == [
        "object_instance.category: 'sponge' is not stored; only the object's"
        " owner (alice) may change it"
    ]
    found = store.find_object_instance(maker="CTU", common_name="sponge")
    assert found is not None and found.category is None
    filled, _, warnings = store.upsert_object_instance(
        {"maker": "CTU", "common_name": "sponge", "category": "sponge"}, "alice"
    )
    assert warnings == [] and filled.category == "sponge"


def test_object_listing_filters_and_pages(store: GraphStore) -> None:
    _load_samples(store, 8, object_count=8)
    store.upsert_object_instance({"maker": "Spontex", "common_name": "Yellow Sponge"}, "alice")
    store.upsert_category("mug", parents=["drinkware"])

    def names(**kw: Any) -> list[str | None]:
        return [o.common_name for o in store.list_object_instances(ObjectFilter(**kw)).items]

    assert store.list_object_instances().total_count == 9
    assert names(search="yellow") == ["Yellow Sponge"]
    assert names(search="SPONTEX") == ["Yellow Sponge"]
    assert len(names(dataset="sample")) == 8
    assert names(category="drinkware") == ["object 0", "object 4"]
    assert names(has_measurements=False) == ["Yellow Sponge"]
    assert len(names(has_measurements=True)) == 8
    first = store.list_object_instances(first=4)
    second = store.list_object_instances(first=4, after=first.end_cursor)
    third = store.list_object_instances(first=4, after=second.end_cursor)
    seen = [o.id for page in (first, second, third) for o in page.items]
    assert len(seen) == len(set(seen)) == 9 and not third.has_next_page


def test_setups_are_listed_with_their_elements(store: GraphStore) -> None:
    _load_samples(store, 2)
    store.write_measurement(full_document(), "alice", FULL_FILES)
    page = store.list_setups()
    assert page.total_count == 2
    assert sorted(len(s.elements) for s in page.items) == [3, 5]
    ids = [s.id for s in page.items]
    assert [s.id if s else None for s in store.get_setups([ids[1], "nope", ids[0]])] == [
        ids[1],
        None,
        ids[0],
    ]


@pytest.mark.parametrize("kind", ["category", "material"])
def test_an_is_a_link_that_would_close_a_cycle_is_refused(store: GraphStore, kind: str) -> None:
    def link(name: str, parent: str) -> None:
        if kind == "category":
            store.upsert_category(name, parents=[parent])
        else:
            store.upsert_material(name, parent=parent)

    link("b", "a")
    link("c", "b")
    path = "parents" if kind == "category" else "parent"
    for name, parent in (("a", "c"), ("a", "a")):
        before = store.digest()
        with pytest.raises(DocumentError) as refused:
            link(name, parent)
        assert [(e.path, e.message) for e in refused.value.errors] == [
            (path, f"{name!r} is-a {parent!r} would make a cycle")
        ]
        assert store.digest() == before
    link("d", "a")  # a new branch below the top is no cycle


def test_a_std_of_100_times_the_mean_is_still_an_estimate(store: GraphStore) -> None:
    doc = full_document("vague")
    doc["estimates"][0]["elements"][0].update(mean=118.0, std=11_800.0)
    result = store.write_measurement(doc, "alice", FULL_FILES)
    (record,) = store.get_measurements([result.measurement_id])
    assert record is not None
    mass = next(e for e in record.estimates if e.property == "mass")
    assert mass.elements[0].std == pytest.approx(11.8)  # kg, as given in g
