"""Measurements are read without their series' samples unless the query selects them."""

from __future__ import annotations

from typing import Any

import pytest

from ipalm.graph.model import MeasurementFilter
from ipalm.graph.store import GraphStore, UploadItem
from ipalm.schema.ids import to_global_id
from tests.api_client import Api
from tests.samples import legacy_shaped_document, sample_files
from tests.schema.test_api import make_api


def with_series(store: GraphStore) -> str:
    """Store three documents, the last with three series of 183 samples; that one's id."""
    docs = [legacy_shaped_document(i, object_count=10, seed=1) for i in (1, 2, 3)]
    written = store.write_measurements([UploadItem(d, sample_files(d)) for d in docs], "alice")
    return str(written[-1].measurement_id)


def test_the_store_reads_measurements_with_or_without_samples(store: GraphStore) -> None:
    mid = with_series(store)
    (full,) = store.get_measurements([mid])
    (bare,) = store.get_measurements([mid], series=False)
    assert full is not None and bare is not None
    assert [len(o.values or ()) for o in full.sensor_outputs] == [183, 183, 183]
    assert [o.sample_count for o in full.sensor_outputs] == [183, 183, 183]
    assert [(o.values, o.sample_count) for o in bare.sensor_outputs] == [(None, 183)] * 3
    assert bare.estimates == full.estimates and bare.object_instance == full.object_instance
    page = store.list_measurements(MeasurementFilter(), 10, series=False)
    assert len(page.items) == 3
    assert all(o.values is None for m in page.items for o in m.sensor_outputs)
    counts = {m.id: [o.sample_count for o in m.sensor_outputs] for m in page.items}
    assert counts[mid] == [183, 183, 183]
    assert store.list_measurements(MeasurementFilter(), 10).items == (
        store.list_measurements(MeasurementFilter(), 10, series=True).items
    )


def spy(monkeypatch: pytest.MonkeyPatch, store: GraphStore, calls: list[bool]) -> None:
    """Record in ``calls`` the ``series`` argument of every read of measurements."""
    for name in ("list_measurements", "get_measurements"):
        real = getattr(store, name)

        def recorded(*args: Any, _real: Any = real, **kwargs: Any) -> Any:
            positional = args[-1] if args and isinstance(args[-1], bool) else True
            calls.append(kwargs.get("series", positional))
            return _real(*args, **kwargs)

        monkeypatch.setattr(store, name, recorded)


def test_the_api_reads_samples_only_for_queries_that_select_them(
    store: GraphStore, monkeypatch: pytest.MonkeyPatch
) -> None:
    mid = with_series(store)
    gid = to_global_id("Measurement", mid)
    calls: list[bool] = []
    reads: list[list[bool]] = []
    api: Api
    for api in make_api(store):
        spy(monkeypatch, store, calls)  # after the app's start, whose warm-up reads both ways
        page = api.gql("{ measurements(first: 5) { edges { node { sensorOutputs { length } } } } }")
        lengths = [
            o["length"] for e in page["measurements"]["edges"] for o in e["node"]["sensorOutputs"]
        ]
        assert sorted(x for x in lengths if x) == [50, 183, 183, 183]
        reads.append(calls[:])
        calls.clear()
        one = api.gql(
            "query($id: ID!) { measurement(id: $id) { sensorOutputs { length } } }", {"id": gid}
        )
        assert [o["length"] for o in one["measurement"]["sensorOutputs"]] == [183] * 3
        reads.append(calls[:])
        calls.clear()
        full = api.gql(
            "query($id: ID!) { measurement(id: $id) { sensorOutputs { length values } } }",
            {"id": gid},
        )
        assert [len(o["values"]) for o in full["measurement"]["sensorOutputs"]] == [183] * 3
        reads.append(calls[:])
        calls.clear()
        fragment = api.gql(
            "{ measurements(first: 5) { edges { node { ...raw } } } }"
            " fragment raw on Measurement { sensorOutputs { values } }"
        )
        series = [
            o["values"]
            for e in fragment["measurements"]["edges"]
            for o in e["node"]["sensorOutputs"]
        ]
        assert sorted(len(v) for v in series if v) == [50, 183, 183, 183]
        reads.append(calls[:])
    # each query read its measurements (once or, on SQLite, page then details) with the
    # samples exactly when it selects values
    assert [set(r) for r in reads] == [{False}, {False}, {True}, {True}]
