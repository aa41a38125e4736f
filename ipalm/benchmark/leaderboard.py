"""Leaderboards: a task's scored submissions, ordered by a metric, grouped by modality and
setup, with ranks (ties share one) and baselines flagged. Every entry is scored on the whole
task (objects it did not estimate are filled by the baseline, ``service.submit_estimates``); an
entry that estimated less than half of the task's objects is listed, unranked, below."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from ipalm.benchmark.metrics import (
    DEFAULT_METRIC,
    EXPLORATION_METRICS,
    MetricInfo,
    metric_infos,
)
from ipalm.benchmark.tasks import BenchmarkTask, load_task, task_and_modality
from ipalm.graph.errors import DocumentError, FieldError
from ipalm.graph.model import JsonObject, SubmissionRecord
from ipalm.graph.store import GraphStore

#: Metric values equal to this many significant digits tie.
TIE_DIGITS = 12
#: The keys of an entry's metrics, by task kind (the JSON of ``ipalm bench leaderboard``).
METRIC_KEYS = {
    "continuous": ("mae", "rmse", "mre", "nll", "crps", "coverage68", "coverage95"),
    "categorical": ("accuracy", "log_loss", "brier", "ece"),
    "exploration": tuple(i.key for i in EXPLORATION_METRICS),
}


@dataclass(frozen=True)
class Entry:
    """One ranked submission."""

    rank: int
    submission: SubmissionRecord

    def metric(self, key: str) -> float | None:
        """A metric's value (None where undefined, or not finite as a store from before the
        numbers were checked may hold)."""
        return finite_metric(self.submission.score.get(key))

    def to_json(self) -> JsonObject:
        """The entry as ``ipalm bench leaderboard --json`` prints it."""
        s = self.submission
        kind = s.score.get("kind", "continuous")
        out: JsonObject = {"rank": self.rank}
        out.update({key: s.score.get(key) for key in METRIC_KEYS[kind]})
        out.update(
            {
                "n": s.score.get("n"),
                "rejected": s.score.get("rejected"),
                "missing": s.score.get("missing"),
                "covered": s.score.get("objects"),
                "filled_by_baseline": s.score.get("filled_by_baseline"),
                "point_only": s.score.get("point_only"),
                "time_per_estimate": s.score.get("time_per_estimate"),
                "ci": s.score.get("ci"),
                "setup": s.setup,
                "setup_id": s.setup_id,
                "algorithm": s.algorithm,
                "version": s.version,
                "modality": s.modality,
                "baseline": s.baseline,
                "source": s.source,
                "submission": s.id,
                "created": s.created.isoformat(),
            }
        )
        return out


def metric_info(kind: str, key: str | None, path: str = "orderBy") -> MetricInfo:
    """The metric to order by (default: the task kind's); DocumentError for an unknown one."""
    key = key or DEFAULT_METRIC[kind]
    for info in metric_infos(kind):
        if info.key == key:
            return info
    known = ", ".join(i.key for i in metric_infos(kind))
    raise DocumentError([FieldError(path, f"unknown metric {key!r} for this task ({known})")])


def finite_metric(value: object) -> float | None:
    """A stored metric as a number, None when it is missing or not a finite number."""
    if not isinstance(value, int | float) or isinstance(value, bool):
        return None
    number = float(value)
    return number if math.isfinite(number) else None


def _sort_key(value: float | None, info: MetricInfo) -> tuple[int, float]:
    value = finite_metric(value)
    if value is None:
        return (1, 0.0)
    rounded = float(f"{value:.{TIE_DIGITS}g}")
    return (0, rounded if info.lower_is_better else -rounded)


def covers_enough(submission: SubmissionRecord, task_objects: int | None) -> bool:
    """Whether an entry estimated at least half of the task's objects (and so is ranked)."""
    if task_objects is None or submission.baseline:
        return True
    return 2 * int(submission.score.get("objects") or 0) >= task_objects


def rank(
    submissions: Sequence[SubmissionRecord], info: MetricInfo, task_objects: int | None = None
) -> list[Entry]:
    """Order by the metric (its direction); entries without it last. Equal values share a
    rank (1, 2, 2, 4) and are listed oldest first. Entries without the metric, and entries
    covering less than half of the ``task_objects`` (baselines always count), are unranked
    (rank 0) and listed after the ranked ones."""

    def unranked(s: SubmissionRecord) -> bool:
        return _sort_key(s.score.get(info.key), info)[0] == 1 or not covers_enough(s, task_objects)

    ordered = sorted(
        submissions,
        key=lambda s: (unranked(s), _sort_key(s.score.get(info.key), info), s.created, s.id),
    )
    out: list[Entry] = []
    previous: tuple[int, float] | None = None
    current = 0
    for position, s in enumerate(ordered, start=1):
        key = _sort_key(s.score.get(info.key), info)
        if unranked(s):
            out.append(Entry(0, s))
            continue
        if key != previous:
            current = position
            previous = key
        out.append(Entry(current, s))
    return out


@dataclass(frozen=True)
class Group:
    """The entries of one modality and setup, ranked among themselves."""

    modality: str
    setup: str
    entries: tuple[Entry, ...]


def groups(
    entries: Sequence[Entry], info: MetricInfo, task_objects: int | None = None
) -> list[Group]:
    """Entries grouped by (modality, setup), ranked again within each group; groups sorted by
    modality then setup."""
    by_key: dict[tuple[str, str], list[SubmissionRecord]] = {}
    for e in entries:
        by_key.setdefault((e.submission.modality, e.submission.setup), []).append(e.submission)
    return [
        Group(modality, setup, tuple(rank(items, info, task_objects)))
        for (modality, setup), items in sorted(by_key.items())
    ]


@dataclass(frozen=True)
class Board:
    """A task's leaderboard: its entries of one modality (None: all), ranked by ``info``, and
    the same entries grouped by modality and setup."""

    task: BenchmarkTask
    modality: str | None
    info: MetricInfo
    entries: tuple[Entry, ...]
    groups: tuple[Group, ...]


def board(
    store: GraphStore,
    task: str,
    modality: str | None = None,
    order_by: str | None = None,
    load: Callable[[GraphStore, str], BenchmarkTask] = load_task,
) -> Board:
    """Read and rank a task's leaderboard (two queries: the task, its submissions' scores).

    DocumentError naming ``task``, ``modality`` or ``orderBy`` for an unknown one (every
    problem of the first two at once). ``load`` reads the task (``tasks.load_task``).
    ``ipalm.benchmark.cache.BoardCache`` keeps the result until a task or submission is added.
    """
    the_task, modality = task_and_modality(store, task, modality, load=load)
    info = metric_info(the_task.kind, order_by)
    size = len(the_task.objects)
    entries = rank(store.submissions(the_task.name, modality), info, size)
    return Board(the_task, modality, info, tuple(entries), tuple(groups(entries, info, size)))
