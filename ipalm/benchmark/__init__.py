"""The property-estimation benchmark: tasks with ground truth, metrics, submissions,
leaderboards (``docs/benchmark.md``)."""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:  # the command line imports this package for its parser: kept light
    from ipalm.graph.store import GraphStore


def seed_benchmark(store: GraphStore) -> dict[str, int]:
    """The first entries: the YCB tasks (and, when the graph has ground-truth measurements of
    their properties, the same tasks with those as ground truth: ``tasks.measured_task``), their
    baselines and the entries derived from the graph's estimates. Idempotent; returns how many
    of each were stored now."""
    from ipalm.benchmark.baselines import submit_baseline
    from ipalm.benchmark.derive import submit_derived
    from ipalm.benchmark.tasks import BenchmarkTask, install_tasks, measured_task, ycb_tasks

    counts = {"tasks": len(install_tasks(store)), "baselines": 0, "derived": 0}
    extra = [t for t in (measured_task(store, base) for base in ycb_tasks()) if t is not None]
    counts["tasks"] += len(install_tasks(store, extra)) if extra else 0
    for record in store.benchmark_tasks():
        task = BenchmarkTask.from_record(record)
        if task.kind == "exploration":  # scored runs of the loop (bench/explore.py), no rows
            continue
        counts["baselines"] += int(submit_baseline(store, task)[1])
        counts["derived"] += sum(created for _, created in submit_derived(store, task))
    return counts
