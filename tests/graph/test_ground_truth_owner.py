"""Only an object's owner or an admin states its ground truth; anyone else's flags are stored
as ordinary estimates, each with a warning (both backends)."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest

from ipalm.benchmark.ground_truth import measured
from ipalm.graph.model import MeasurementFilter
from ipalm.graph.store import GraphStore, UploadItem
from tests.api_client import Api
from tests.hardening_docs import document
from tests.schema.test_api import make_api

BATCH = """mutation($uploads: [UploadInput!]!) {
  uploadMeasurements(uploads: $uploads) { accepted warnings errors { path } } }"""


def flagged(upload_id: str, mass: float) -> dict[str, Any]:
    """A document stating a mass of the object lab/obj-1 as ground truth, twice flagged."""
    doc = document(upload_id=upload_id, ground_truth=True)
    doc["estimates"][0]["ground_truth"] = True
    doc["estimates"][0]["elements"][0]["mean"] = mass
    return doc


@pytest.fixture
def owners(store: GraphStore) -> GraphStore:
    """alice owns lab/obj-1; bob is another user, root an admin."""
    store.create_user("bob", "bob@example.org", "TUD")
    store.create_user("root", "root@example.org", "CTU", is_admin=True)
    store.write_measurement(document(upload_id="alice-0"), "alice")
    return store


def test_someone_elses_ground_truth_is_stored_as_an_ordinary_estimate(owners: GraphStore) -> None:
    result = owners.write_measurement(flagged("bob-1", 9.0), "bob")
    assert result.created
    assert [w.split(":")[0] for w in result.warnings[:2]] == [
        "ground_truth",
        "estimates[0].ground_truth",
    ]
    assert all("only the object's owner (alice) or an admin" in w for w in result.warnings[:2])
    (record,) = owners.get_measurements([result.measurement_id])
    assert record is not None and record.ground_truth is False
    assert [e.ground_truth for e in record.estimates] == [False]
    assert owners.list_measurements(MeasurementFilter(ground_truth=True)).items == ()
    assert measured(owners, "mass") == []


def test_the_owner_and_an_admin_state_ground_truth(owners: GraphStore) -> None:
    mine = owners.write_measurement(flagged("alice-1", 0.31), "alice")
    admins = owners.write_measurement(flagged("root-1", 0.33), "root")
    assert not any("ground_truth" in w for w in (*mine.warnings, *admins.warnings))
    truth = owners.list_measurements(MeasurementFilter(ground_truth=True)).items
    assert sorted(m.upload_id for m in truth) == ["alice-1", "root-1"]
    (item,) = measured(owners, "mass")
    assert item.value == pytest.approx(0.32)


def test_a_new_object_is_its_uploaders_to_state(owners: GraphStore) -> None:
    doc = flagged("bob-2", 1.0)
    doc["object_instance"] = {"dataset": "lab", "dataset_id": "obj-2", "common_name": "a cup"}
    result = owners.write_measurement(doc, "bob")
    assert not any("ground_truth" in w for w in result.warnings)
    (record,) = owners.get_measurements([result.measurement_id])
    assert record is not None and record.ground_truth is True


def test_a_batch_mixes_own_and_others_objects(owners: GraphStore) -> None:
    other = flagged("bob-3", 2.0)
    other["object_instance"] = {"dataset": "lab", "dataset_id": "obj-3", "common_name": "a jar"}
    results = owners.write_measurements(
        [UploadItem(flagged("bob-4", 9.0)), UploadItem(other)], "bob"
    )
    assert any(w.startswith("[0].ground_truth") for w in results[0].warnings)
    assert not any("ground_truth" in w for w in results[1].warnings)
    stored = owners.get_measurements([r.measurement_id for r in results])
    assert [m.ground_truth for m in stored if m is not None] == [False, True]


@pytest.fixture
def api(owners: GraphStore) -> Iterator[Api]:
    yield from make_api(owners)


def test_the_upload_result_reports_the_dropped_flags(api: Api) -> None:
    bob = api.user("bob2")
    uploads = [{"document": flagged("bob2-1", 9.0)}]
    (result,) = api.gql(BATCH, {"uploads": uploads}, bob)["uploadMeasurements"]
    assert result["accepted"] is True and result["errors"] == []
    assert sum("only the object's owner" in w for w in result["warnings"]) == 2
