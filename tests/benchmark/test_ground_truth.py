"""Ground truth from the graph's flagged measurements (source ``measured``), the 2022 lab
documents as entries, and the benchmark in the stores' content: on both backends."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from ipalm.benchmark import seed_benchmark
from ipalm.benchmark.ground_truth import MEASURED, YCB_REFERENCE, measured
from ipalm.benchmark.service import submit_file
from ipalm.benchmark.tasks import install_tasks, load_task, measured_task, ycb_tasks
from ipalm.graph.errors import DocumentError
from ipalm.graph.store import GraphStore
from ipalm.ingest.legacy import convert_legacy, find_files_beside, load_legacy_json
from ipalm.priors.seed import SYSTEM_USER, seed_reference_data

LEGACY = Path(__file__).parents[1] / "data" / "legacy"


def _mass(
    upload: str, dataset_id: str, kg: float, std: float | None, **flags: Any
) -> dict[str, Any]:
    element: dict[str, Any] = {"mean": kg, "unit": "kg"}
    if std is not None:
        element["std"] = std
    estimate: dict[str, Any] = {"property": "mass", "elements": [element]}
    if flags.get("estimate_gt"):
        estimate["ground_truth"] = True
    return {
        "upload_id": upload,
        "object_instance": {"dataset": "ycb", "dataset_id": dataset_id},
        "setup": [{"type": "sensor", "name": flags.get("device", "kern-pcb")}],
        "ground_truth": bool(flags.get("measurement_gt")),
        "estimates": [estimate],
    }


@pytest.mark.slow
def test_flagged_measurements_are_ground_truth_and_take_precedence(store: GraphStore) -> None:
    seed_reference_data(store)
    # The reference objects are the system's: an admin states their ground truth.
    store.create_user("curator", "curator@example.org", "CTU", is_admin=True)
    assert measured(store, "mass") == []  # the seeded YCB table is not a measurement
    store.write_measurement(
        _mass("gt-1", "011_banana", 0.070, 0.0004, measurement_gt=True), "curator"
    )
    store.write_measurement(_mass("gt-2", "011_banana", 0.072, 0.0002, estimate_gt=True), "curator")
    store.write_measurement(
        _mass("gt-3", "077_rubiks_cube", 0.0905, None, measurement_gt=True), "curator"
    )
    store.write_measurement(_mass("lab-1", "011_banana", 0.08, 0.01, device="lab"), "alice")
    truths = {g.dataset_id: g for g in measured(store, "mass")}
    assert set(truths) == {"011_banana", "077_rubiks_cube"}
    banana = truths["011_banana"]
    assert banana.source == MEASURED and banana.value == pytest.approx(0.071)
    assert banana.std == pytest.approx(((0.0004**2 + 0.0002**2) / 2) ** 0.5)
    assert truths["077_rubiks_cube"].std == 0.0
    counts = seed_benchmark(store)
    assert counts["tasks"] == 5  # the four YCB tasks and ycb-mass with the measured truth
    names = [t.name for t in store.benchmark_tasks()]
    (name,) = [n for n in names if n.startswith("ycb-mass-measured-")]
    task = load_task(store, name)
    reference = load_task(store, "ycb-mass")
    assert task.ground_truth_source == f"{MEASURED}, {YCB_REFERENCE}"
    assert task.truth("ycb", "011_banana").source == MEASURED  # type: ignore[union-attr]
    assert task.truth("ycb", "011_banana").value == pytest.approx(0.071)  # type: ignore[union-attr]
    assert task.truth("ycb", "003_cracker_box") == reference.truth("ycb", "003_cracker_box")
    cube_has_reference = reference.truth("ycb", "077_rubiks_cube") is not None
    assert len(task.objects) == len(reference.objects) + (0 if cube_has_reference else 1)
    # The lab's (unflagged) estimate is an entry of both; ground-truth measurements are not.
    for t in ("ycb-mass", name):
        sources = sorted(s.source for s in store.submissions(t))
        assert sources == ["baseline", "graph"]
        (derived,) = [s for s in store.submissions(t) if s.source == "graph"]
        assert derived.score["n"] == 1
    # the entry's own error on the banana (its score on the whole task fills the rest with
    # the baseline's estimates)
    banana_err = {
        t: s.score["own"]["mae"]
        for t in ("ycb-mass", name)
        for s in store.submissions(t)
        if s.source == "graph"
    }
    nominal = reference.truth("ycb", "011_banana")
    assert nominal is not None and nominal.source == YCB_REFERENCE
    assert banana_err["ycb-mass"] == pytest.approx(abs(0.08 - (nominal.value or 0.0)))
    assert banana_err[name] == pytest.approx(0.08 - 0.071)
    # Idempotent; a new ground-truth measurement makes a new task, the old one is unchanged.
    assert seed_benchmark(store)["tasks"] == 0
    store.write_measurement(
        _mass("gt-4", "011_banana", 0.074, 0.0004, measurement_gt=True), "curator"
    )
    again = measured_task(store, next(t for t in ycb_tasks() if t.name == "ycb-mass"))
    assert again is not None and again.name != name
    assert load_task(store, name).truth("ycb", "011_banana").value == pytest.approx(0.071)  # type: ignore[union-attr]


@pytest.mark.slow
def test_the_2022_documents_give_one_entry(store: GraphStore) -> None:
    seed_reference_data(store)
    skipped = []
    for path in sorted(LEGACY.glob("upload_dict_*.json")):
        conversion = convert_legacy(
            load_legacy_json(path), find_files_beside(path), skip_invalid_estimates=True
        )
        skipped += [e.path for e in conversion.skipped]
        store.write_measurement(conversion.document, SYSTEM_USER)
    assert skipped == ["entry.values[0].mean"]  # the elasticity's NaN
    counts = seed_benchmark(store)
    assert counts == {"tasks": 4, "baselines": 4, "derived": 1}
    assert [t.name for t in store.benchmark_tasks()] == [
        "ycb-category",
        "ycb-mass",
        "ycb-material",
        "ycb-size",
    ]
    (entry,) = [s for s in store.submissions("ycb-category") if not s.baseline]
    assert entry.source == "graph" and entry.modality == "rgb" and entry.score["n"] == 1
    assert entry.setup_id is not None
    # the 2022 classifier on its one object: kettle 0.58, box 0.42; truth fruit
    assert entry.score["own"]["accuracy"] == 0.0
    for task in ("ycb-mass", "ycb-material", "ycb-size"):
        assert [s.source for s in store.submissions(task)] == ["baseline"]
    assert seed_benchmark(store) == {"tasks": 0, "baselines": 0, "derived": 0}


def test_the_benchmark_is_in_the_content_and_a_refused_submission_changes_nothing(
    store: GraphStore,
) -> None:
    empty = store.content()
    install_tasks(store)
    with_tasks = store.content()
    assert len(with_tasks) > len(empty)
    assert any("ycb-mass" in line for line in set(with_tasks) - set(empty))
    before = store.digest()
    with pytest.raises(DocumentError):
        submit_file(
            store,
            task="ycb-mass",
            setup="lab",
            algorithm="https://example.org/a",
            modality="rgb",
            text="dataset,dataset_id,trial,mean,std,unit,time_s\nycb,nope,0,1,1,kg,\n",
            owner="alice",
        )
    assert store.digest() == before
    submit_file(
        store,
        task="ycb-mass",
        setup="lab",
        algorithm="https://example.org/a",
        modality="rgb",
        text="dataset,dataset_id,trial,mean,std,unit,time_s\nycb,011_banana,0,0.07,0.01,kg,\n",
        owner="alice",
    )
    added = set(store.content()) - set(with_tasks)
    # The submission, its score (SQLite rows; Neo4j nodes and their relationships).
    assert any("https://example.org/a" in line for line in added)
    assert any("crps" in line for line in added)
    assert store.digest() != before
