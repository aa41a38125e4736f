"""Times a document or a filter gives: refused outside [1900, 2200) UTC with their path, stored
in one fixed-width form, and read back from older stores without breaking a page or a query."""

from __future__ import annotations

from collections.abc import Iterator
from datetime import UTC, datetime

import pytest

from ipalm.graph.errors import DocumentError
from ipalm.graph.model import MeasurementFilter
from ipalm.graph.store import GraphStore
from ipalm.graph.timestamps import format_time, parse_time
from ipalm.schema.ids import to_global_id
from tests.api_client import UPLOAD, Api
from tests.hardening_docs import document, set_stored_measured_at
from tests.schema.test_api import make_api

LIST = """query($filter: MeasurementFilterInput, $sort: Sort) {
  measurements(filter: $filter, sort: $sort) { totalCount edges { node { id measuredAt } } }
}"""
DELETE = "mutation($id: ID!) { deleteMeasurement(id: $id) { deleted } }"


@pytest.fixture
def api(bare_store: GraphStore) -> Iterator[Api]:
    bare_store.setup()
    yield from make_api(bare_store)


def test_format_time_pads_the_year_and_orders_as_text() -> None:
    early = datetime(1900, 1, 1, tzinfo=UTC)
    late = datetime(2199, 12, 31, 23, 59, 59, 999999, tzinfo=UTC)
    assert format_time(early) == "1900-01-01T00:00:00.000000Z"
    assert format_time(late) == "2199-12-31T23:59:59.999999Z"
    assert parse_time(format_time(late)) == late


def test_format_time_refuses_a_time_outside_the_range() -> None:
    with pytest.raises(ValueError, match="1900"):
        format_time(datetime(1, 1, 1, tzinfo=UTC))


def test_parse_time_reads_the_unpadded_years_of_older_stores() -> None:
    assert parse_time("1-01-01T00:00:00.000000Z") == datetime(1, 1, 1, tzinfo=UTC)
    assert parse_time("999-06-01T00:00:00.000000Z") == datetime(999, 6, 1, tzinfo=UTC)


def test_read_stored_time_reads_garbage_as_none() -> None:
    from ipalm.graph.timestamps import read_stored_time

    assert read_stored_time("yesterday", "m1") is None
    assert read_stored_time(None, "m1") is None


@pytest.mark.parametrize(
    "value",
    [
        "0001-01-01T00:00:00+00:00",
        "0999-06-01T00:00:00+00:00",
        "1000-01-01T00:30+01:00",
        "0001-01-01T00:00:00+05:00",
        "9999-12-31T23:59:59-23:59",
        "1899-12-31T23:59:59.999999+00:00",
        "2200-01-01T00:00:00+00:00",
    ],
)
def test_a_measured_at_outside_the_range_is_refused_with_its_path(api: Api, value: str) -> None:
    token = api.user("alice")
    error = api.error(UPLOAD, {"document": document(measured_at=value)}, token)
    assert error["extensions"]["code"] == "BAD_USER_INPUT"
    assert [f["path"] for f in error["extensions"]["fields"]] == ["measured_at"]
    assert "1900" in error["extensions"]["fields"][0]["message"]
    assert api.store.counts()["measurements"] == 0


def test_the_range_edges_are_accepted_and_read_back(api: Api) -> None:
    token = api.user("alice")
    for i, value in enumerate(["1900-01-01T00:00:00+00:00", "2199-12-31T23:59:59+00:30"]):
        doc = document(upload_id=f"edge-{i}", measured_at=value)
        assert api.gql(UPLOAD, {"document": doc}, token)["uploadMeasurement"]["accepted"]
    nodes = api.gql(LIST, {"sort": "CREATED_ASC"})["measurements"]["edges"]
    assert [n["node"]["measuredAt"] for n in nodes] == [
        "1900-01-01T00:00:00+00:00",
        "2199-12-31T23:29:59+00:00",
    ]


@pytest.mark.parametrize(
    ("argument", "value"),
    [
        ("createdAfter", "0001-01-01T00:00:00+00:00"),
        ("createdBefore", "9999-12-31T23:59:59-23:59"),
        ("createdAfter", "0001-01-01T00:00:00+05:00"),
    ],
)
def test_a_filter_time_outside_the_range_names_its_argument(
    api: Api, argument: str, value: str
) -> None:
    error = api.error(LIST, {"filter": {argument: value}})
    assert error["extensions"]["code"] == "BAD_USER_INPUT"
    assert [f["path"] for f in error["extensions"]["fields"]] == [f"filter.{argument}"]


def test_the_store_refuses_a_filter_time_outside_the_range(bare_store: GraphStore) -> None:
    bare_store.setup()
    where = MeasurementFilter(created_before=datetime(9999, 12, 31, tzinfo=UTC))
    with pytest.raises(DocumentError) as caught:
        bare_store.list_measurements(where)
    assert [e.path for e in caught.value.errors] == ["where.created_before"]


@pytest.mark.parametrize(
    ("stored", "shown"),
    [
        ("1-01-01T00:00:00.000000Z", "0001-01-01T00:00:00+00:00"),
        ("not a time", None),
    ],
)
def test_an_older_stores_times_break_no_page_or_query(
    api: Api, stored: str, shown: str | None
) -> None:
    """An unpadded year (what ipalm wrote before) is read as its time; anything unreadable
    as no time, so the measurement still shows, sorts and can be deleted."""
    token = api.user("alice")
    result = api.gql(UPLOAD, {"document": document(measured_at="2024-05-01T10:00:00Z")}, token)
    mid = api.store.list_measurements().items[0].id
    set_stored_measured_at(api.store, mid, stored)
    for sort in ("CREATED_ASC", "CREATED_DESC"):
        (edge,) = api.gql(LIST, {"sort": sort})["measurements"]["edges"]
        assert edge["node"]["measuredAt"] == shown
    after = api.gql(LIST, {"filter": {"createdAfter": "1900-01-01T00:00:00+00:00"}})
    assert after["measurements"]["totalCount"] == 1
    record = api.store.list_measurements().items[0]
    for path in ("/", f"/measurements/{mid}", f"/objects/{record.object_instance.id}"):
        response = api.client.get(path)
        assert response.status_code == 200, (path, response.text[:300])
    gid = result["uploadMeasurement"]["measurement"]["id"]
    assert gid == to_global_id("Measurement", mid)
    assert api.gql(DELETE, {"id": gid}, token)["deleteMeasurement"]["deleted"] is True
    assert api.store.counts()["measurements"] == 0
