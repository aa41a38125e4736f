"""The category-prior baseline estimates each task object without seeing that object."""

from __future__ import annotations

import pytest

from ipalm.benchmark.baselines import baseline_estimates
from ipalm.benchmark.scoring import score
from ipalm.benchmark.tasks import BenchmarkTask, ycb_tasks
from ipalm.graph.store import GraphStore
from ipalm.priors.lookup import category_prior


def ycb_mass(store: GraphStore) -> tuple[BenchmarkTask, dict[str, float]]:
    (task,) = [t for t in ycb_tasks() if t.name == "ycb-mass"]
    estimates = {str(e["dataset_id"]): float(e["mean"]) for e in baseline_estimates(store, task)}
    return task, estimates


def test_a_one_instance_category_is_not_estimated_by_its_own_value(seeded: GraphStore) -> None:
    task, estimates = ycb_mass(seeded)
    (mug,) = [o for o in task.objects if o.category == "mug"]
    assert mug.value is not None
    found = seeded.find_object_instance(dataset=mug.dataset, dataset_id=mug.dataset_id)
    assert found is not None
    in_sample = dict(category_prior(seeded, "mug", "mass").quantiles)[0.5]
    left_out = category_prior(seeded, "mug", "mass", exclude={found.id})
    assert abs(in_sample / mug.value - 1) < 0.05  # the mug's own value is the in-sample answer
    assert left_out.based_on is not None  # no other mug: the ancestors answer
    assert estimates[mug.dataset_id] == pytest.approx(dict(left_out.quantiles)[0.5])
    assert abs(estimates[mug.dataset_id] / mug.value - 1) > 0.05


def test_no_baseline_estimate_is_its_objects_own_prior(seeded: GraphStore) -> None:
    task, estimates = ycb_mass(seeded)
    for o in task.objects:
        if o.dataset_id not in estimates or o.category is None:
            continue
        found = seeded.find_object_instance(dataset=o.dataset, dataset_id=o.dataset_id)
        assert found is not None
        left_out = category_prior(seeded, o.category, "mass", exclude={found.id})
        assert estimates[o.dataset_id] == pytest.approx(dict(left_out.quantiles)[0.5]), o
    result = score(task, baseline_estimates(seeded, task))
    assert result["missing"] == 0 and result["crps"] is not None


def test_an_entry_of_two_objects_is_scored_on_the_task_and_listed_unranked(
    seeded: GraphStore,
) -> None:
    from ipalm.benchmark import seed_benchmark
    from ipalm.benchmark.leaderboard import board
    from ipalm.benchmark.service import submit_estimates

    seed_benchmark(seeded)
    task, _ = ycb_mass(seeded)
    two = [
        {
            "dataset": o.dataset,
            "dataset_id": o.dataset_id,
            "trial": 0,
            "mean": o.value,
            "std": 0.001,
            "time_s": None,
        }
        for o in task.objects[:2]
    ]
    record, _ = submit_estimates(
        seeded,
        task,
        two,
        setup="lab scale",
        algorithm="https://example.org/scale",
        version="1",
        modality="reference",
        owner=None,
        source="test",
        key="two-objects",
    )
    assert (record.score["objects"], record.score["missing"]) == (2, len(task.objects) - 2)
    assert record.score["filled_by_baseline"] == len(task.objects) - 2
    assert record.score["own"]["crps"] < 0.01  # perfect on its own two objects
    result = board(seeded, "ycb-mass")
    baseline = next(e for e in result.entries if e.submission.baseline)
    mine = next(e for e in result.entries if e.submission.id == record.id)
    assert baseline.rank == 1 and mine.rank == 0
    assert result.entries.index(mine) > result.entries.index(baseline)
    # on the whole task it is the baseline but for two objects: nearly its CRPS
    assert mine.metric("crps") == pytest.approx(baseline.metric("crps"), rel=0.1)
