"""Scoring a submission's estimates against a task's ground truth (``docs/benchmark.md``)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ipalm.benchmark import metrics
from ipalm.benchmark.tasks import BenchmarkTask
from ipalm.graph.model import JsonObject

#: The seed of the bootstrap: the same estimates always get the same interval.
BOOTSTRAP_SEED = 0
#: Metrics that are means of a per-estimate loss: their intervals are bootstrapped.
_MEAN_METRICS = {
    "continuous": ("crps", "nll", "mae", "rmse", "mre", "coverage68", "coverage95"),
    "categorical": ("log_loss", "brier", "accuracy"),
}


def _times(estimates: Sequence[JsonObject]) -> float | None:
    times = [e["time_s"] for e in estimates if e.get("time_s") is not None]
    return float(np.mean(times)) if times else None


def score(
    task: BenchmarkTask,
    estimates: Sequence[JsonObject],
    rejected: int = 0,
    resamples: int = metrics.BOOTSTRAP_RESAMPLES,
    seed: int = BOOTSTRAP_SEED,
) -> JsonObject:
    """Every metric of ``estimates`` (as ``parse_submission`` returns them) on ``task``.

    Each estimate (an object and trial) counts once. The result holds the metrics under their
    keys (None where undefined), ``n`` (estimates scored), ``objects`` (distinct objects),
    ``missing`` (task objects without an estimate), ``rejected``, ``point_only`` (continuous
    estimates without a std: point metrics only) and ``ci`` (a seeded percentile bootstrap
    interval of each mean metric). Deterministic: the same input gives the same numbers.
    """
    rng = np.random.default_rng(seed)
    covered = {(e["dataset"], e["dataset_id"]) for e in estimates}
    out: JsonObject = {
        "kind": task.kind,
        "n": len(estimates),
        "objects": len(covered),
        "missing": sum(1 for o in task.objects if o.key not in covered),
        "rejected": rejected,
        "time_per_estimate": _times(estimates),
    }
    if task.kind == "continuous":
        losses = _continuous(task, estimates)
        out["point_only"] = int(sum(1 for e in estimates if e.get("std") is None))
    else:
        losses = _categorical(task, estimates)
        out["point_only"] = 0
    summary = metrics.summarise(losses) if estimates else {}
    for info in metrics.metric_infos(task.kind):
        if info.key != "time_per_estimate":
            out[info.key] = summary.get(info.key)
    if task.kind == "categorical":
        out["ece"] = (
            metrics.expected_calibration_error(losses["confidence"], losses["accuracy"])
            if estimates
            else None
        )
    ci: JsonObject = {}
    for key in _MEAN_METRICS[task.kind]:
        source = losses.get("se" if key == "rmse" else key)
        interval = (
            None
            if source is None
            else metrics.bootstrap_ci(source, rng, resamples, sqrt=key == "rmse")
        )
        ci[key] = None if interval is None else list(interval)
    out["ci"] = ci
    return out


def _continuous(task: BenchmarkTask, estimates: Sequence[JsonObject]) -> dict[str, np.ndarray]:
    truths = [task.truth(e["dataset"], e["dataset_id"]) for e in estimates]
    y = np.array([t.value if t and t.value is not None else np.nan for t in truths], float)
    y_std = np.array([t.std if t else 0.0 for t in truths], float)
    mu = np.array([e["mean"] for e in estimates], float)
    sigma = np.array([np.nan if e.get("std") is None else e["std"] for e in estimates], float)
    return metrics.continuous_losses(y, y_std, mu, sigma)


def _categorical(task: BenchmarkTask, estimates: Sequence[JsonObject]) -> dict[str, np.ndarray]:
    truths = [task.truth(e["dataset"], e["dataset_id"]) for e in estimates]
    labels = sorted(
        {t.label for t in truths if t and t.label}
        | {label for e in estimates for label in e["probabilities"]}
    )
    column = {label: i for i, label in enumerate(labels)}
    probs = np.zeros((len(estimates), max(len(labels), 1)))
    truth = np.zeros(len(estimates), dtype=np.int64)
    for i, (e, t) in enumerate(zip(estimates, truths, strict=True)):
        for label, p in e["probabilities"].items():
            probs[i, column[label]] = p
        truth[i] = column[t.label] if t and t.label else 0
    return metrics.categorical_losses(probs, truth)
