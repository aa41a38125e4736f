"""The trivial baseline every real method should beat: the category prior.

For a continuous task, each object's estimate is its category's prior predictive
(``ipalm.priors.lookup``): its median, with the std of a Gaussian of the same 5-95 % range; for a
categorical one, the category's prior over the labels (material),
or the label frequencies of the task (category: a category's own prior would be the answer).
Each prior is computed without the object it estimates (leave one out): without its own
measurements and reference values and those of the instances linked to it as the same object,
so that the baseline never sees the answer it is scored on.
"""

from __future__ import annotations

from collections import Counter

from ipalm.benchmark.service import submit_estimates
from ipalm.benchmark.tasks import BenchmarkTask
from ipalm.graph.algorithms import own_algorithm
from ipalm.graph.errors import DocumentError, NotFound
from ipalm.graph.model import JsonObject, SubmissionRecord
from ipalm.graph.store import GraphStore
from ipalm.priors.lookup import PriorAnswer, category_prior

BASELINE_ALGORITHM = own_algorithm("ipalm/benchmark/baselines.py")
BASELINE_SETUP = "category prior (no sensing)"


def _prior(
    store: GraphStore, task: BenchmarkTask, category: str | None, exclude: frozenset[str]
) -> PriorAnswer | None:
    """The category's prior of the task's property without ``exclude`` (None: no answer)."""
    if category is None:
        return None
    try:
        answer = category_prior(store, category, task.property, task.element, exclude)
    except (NotFound, DocumentError):
        return None
    return None if answer.no_data else answer


def left_out_instances(store: GraphStore, dataset: str, dataset_id: str) -> frozenset[str]:
    """The stored instance of a task object and the instances linked to it as the same one:
    what its leave-one-out prior leaves out (empty when it is not stored)."""
    found = store.find_object_instance(dataset=dataset, dataset_id=dataset_id)
    if found is None:
        return frozenset()
    return frozenset((found.id, *store.same_objects(found.id)))


def _median_and_std(prior: PriorAnswer) -> tuple[float, float] | None:
    """The prior's median, and the std of the Gaussian with its 5-95 % range.

    Not the prior's mean: a log-space predictive with a wide spread has a mean (and std)
    dominated by its upper tail, orders of magnitude off the typical value.
    """
    q = dict(prior.quantiles)
    if not {0.05, 0.5, 0.95} <= q.keys():
        return None
    std = (q[0.95] - q[0.05]) / (2.0 * 1.6448536269514722)
    return q[0.5], std if std > 0 else abs(q[0.5]) * 0.5


def baseline_estimates(store: GraphStore, task: BenchmarkTask) -> list[JsonObject]:
    """One estimate per task object from its category's prior without that object (objects
    without a prior skipped)."""
    out: list[JsonObject] = []
    frequencies = Counter(o.label for o in task.objects if o.label is not None)
    total = sum(frequencies.values())
    for o in task.objects:
        base: JsonObject = {"dataset": o.dataset, "dataset_id": o.dataset_id, "trial": 0}
        if task.kind == "continuous":
            left_out = left_out_instances(store, o.dataset, o.dataset_id)
            prior = _prior(store, task, o.category, left_out)
            point = None if prior is None else _median_and_std(prior)
            if point is None:
                continue
            out.append({**base, "mean": point[0], "std": point[1], "time_s": None})
        elif task.property == "category":
            probs = {label: n / total for label, n in sorted(frequencies.items())}
            out.append({**base, "probabilities": probs, "time_s": None})
        else:
            left_out = left_out_instances(store, o.dataset, o.dataset_id)
            prior = _prior(store, task, o.category, left_out)
            if prior is None or not prior.probabilities:
                probs = {label: n / total for label, n in sorted(frequencies.items())}
            else:
                probs = {p.label: p.p for p in prior.probabilities}
                norm = sum(probs.values())
                probs = {k: v / norm for k, v in sorted(probs.items()) if v > 0}
            out.append({**base, "probabilities": probs, "time_s": None})
    return out


def submit_baseline(store: GraphStore, task: BenchmarkTask) -> tuple[SubmissionRecord, bool]:
    """Score and store the baseline entry of a task (once: idempotent)."""
    estimates = baseline_estimates(store, task)
    return submit_estimates(
        store,
        task,
        estimates,
        setup=BASELINE_SETUP,
        algorithm=BASELINE_ALGORITHM,
        version="3",
        modality="reference",
        owner=None,
        source="baseline",
        key=f"baseline:{task.name}:v3",
        baseline=True,
    )
