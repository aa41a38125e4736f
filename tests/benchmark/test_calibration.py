"""The priors' leave-one-out calibration on the YCB reference data (``docs/priors.md``)."""

from __future__ import annotations

import pytest

from ipalm.benchmark.baselines import left_out_instances
from ipalm.benchmark.calibration import CalibrationRow, calibration
from ipalm.graph.model import MeasurementFilter
from ipalm.graph.store import GraphStore
from ipalm.priors.lookup import category_prior
from ipalm.priors.seed import YCB_DATASET, seed_reference_data


@pytest.fixture(scope="module")
def table(seeded: GraphStore) -> dict[tuple[str, str], CalibrationRow]:
    return {(r.property, r.case): r for r in calibration(seeded)}


def test_mass_intervals_cover_as_often_as_they_say(
    table: dict[tuple[str, str], CalibrationRow],
) -> None:
    overall = table[("mass", "all")]
    assert overall.n >= 60
    assert 0.85 <= overall.coverage_90 <= 0.96, overall
    assert 0.38 <= overall.coverage_50 <= 0.62, overall
    assert sum(overall.pit_histogram) == overall.n


def test_an_ancestors_answer_carries_the_spread_between_its_categories(
    table: dict[tuple[str, str], CalibrationRow],
) -> None:
    ancestor = table[("mass", "ancestor")]
    assert ancestor.n >= 12
    assert ancestor.coverage_90 >= 0.75, ancestor


@pytest.mark.parametrize("element", ["x", "y", "z"])
def test_each_size_element_covers_within_bounds(
    table: dict[tuple[str, str], CalibrationRow], element: str
) -> None:
    row = table[(f"size.{element}", "all")]
    assert row.n >= 20
    assert 0.80 <= row.coverage_90 <= 0.98, row


def test_a_skillet_among_kitchenware_is_not_given_a_sponges_weight(seeded: GraphStore) -> None:
    # kitchenware's instances are mostly light (cutlery, a sponge, a spatula): pooled as
    # instances they put the 0.95 kg skillet above 99.7 % of the prior; as categories, in the
    # upper tail but inside the central 98 %
    left_out = left_out_instances(seeded, YCB_DATASET, "027_skillet")
    answer = category_prior(seeded, "pan", "mass", exclude=left_out)
    assert answer.based_on == "kitchenware"
    assert answer.distribution is not None
    assert 0.5 < float(answer.distribution.cdf(0.95)[()]) < 0.99
    assert any("between its" in note for note in answer.notes)


@pytest.mark.parametrize("dataset_id", ["011_banana", "027_skillet"])
@pytest.mark.parametrize("bare_store", ["sqlite"], indirect=True)
def test_leaving_an_object_out_is_deleting_its_reference_measurement(
    bare_store: GraphStore, dataset_id: str
) -> None:
    seed_reference_data(bare_store)
    found = bare_store.find_object_instance(dataset=YCB_DATASET, dataset_id=dataset_id)
    assert found is not None and found.category is not None
    left_out = category_prior(
        bare_store,
        found.category,
        "mass",
        exclude=left_out_instances(bare_store, YCB_DATASET, dataset_id),
    )
    page = bare_store.list_measurements(MeasurementFilter(object_instance=found.id), first=100)
    assert page.items
    for m in page.items:
        assert bare_store.delete_measurement(m.id)
    deleted = category_prior(bare_store, found.category, "mass")
    assert dict(left_out.quantiles) == pytest.approx(dict(deleted.quantiles), rel=1e-9)
    assert left_out.based_on == deleted.based_on
    assert left_out.instance_count == deleted.instance_count
