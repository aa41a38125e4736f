"""The leaderboard pages' view models, read from ``ipalm.benchmark``.

``benchmark_tasks`` lists the stored tasks with their entry counts; ``leaderboard_view`` ranks a
task's submissions by a metric with ``ipalm.benchmark.leaderboard`` (the same ``metric_info`` and
``rank`` as the GraphQL ``leaderboard`` query and ``ipalm bench leaderboard``), optionally for
one input modality, and builds the table, the modality tabs, the sortable headers and the plot
of the ranking metric with its 95 % bootstrap intervals. Nothing here scores or stores.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from urllib.parse import quote, urlencode, urlsplit

from ipalm.benchmark import leaderboard as lb
from ipalm.benchmark.cache import BoardCache
from ipalm.benchmark.metrics import MetricInfo, metric_infos
from ipalm.benchmark.tasks import MODALITIES, BenchmarkTask, resolve_modality
from ipalm.explorer.plots import Plot, fmt, interval_plot
from ipalm.graph.algorithms import canonical_algorithm
from ipalm.graph.errors import DocumentError
from ipalm.graph.model import SubmissionRecord

#: What each modality key means (the tabs' titles).
MODALITY_TEXT = dict(MODALITIES)
#: Short column titles of the metrics that are not their key.
METRIC_TITLES = {
    "log_loss": "log-loss",
    "coverage68": "coverage 68 %",
    "coverage95": "coverage 95 %",
    "time_per_estimate": "s / estimate",
}


class BadParameter(Exception):
    """A query parameter the page cannot use (a 400 page naming the valid values)."""

    def __init__(self, message: str, back: str, back_label: str) -> None:
        super().__init__(message)
        self.message = message
        self.back = back
        self.back_label = back_label


@dataclass(frozen=True)
class TaskSummary:
    """A benchmark task as the task list shows it."""

    name: str
    property: str
    kind: str
    unit: str | None
    element: str | None
    description: str
    ground_truth_source: str
    objects: int
    entries: int
    modalities: tuple[str, ...] = ()
    property_label: str = ""  # ``size (x)``, ``mass``


@dataclass(frozen=True)
class Column:
    """A metric column: its title, direction, and the link that sorts by it."""

    key: str
    title: str
    description: str
    lower_is_better: bool
    href: str
    sort: str | None  # aria-sort of the active column: "ascending" or "descending"


@dataclass(frozen=True)
class Tab:
    """A modality tab: ``all`` (key None) or one modality."""

    key: str | None
    label: str
    title: str
    href: str
    entries: int
    current: bool


@dataclass(frozen=True)
class LeaderboardRow:
    """One ranked entry: who (setup, algorithm), the metrics (formatted, by key), the counts."""

    rank: int
    submission_id: str
    setup: str
    algorithm: str
    algorithm_href: str | None  # only http(s) URLs are links
    algorithm_text: str  # the URL without its scheme, shortened
    version: str | None
    modality: str
    owner: str | None
    baseline: bool
    source: str
    n: int
    rejected: int
    missing: int
    point_only: int
    values: dict[str, str]
    interval: str  # the ranking metric's 95 % interval, formatted
    covered: int  # task objects the entry estimated itself
    filled_by_baseline: int  # task objects scored with the baseline's estimate
    too_few: bool  # listed unranked: it estimated less than half of the task


@dataclass(frozen=True)
class Leaderboard:
    """A task's leaderboard for one modality (None: all), ordered by ``metric``."""

    task: TaskSummary
    modality: str | None
    metric: str
    lower_is_better: bool
    descending: bool
    rows: tuple[LeaderboardRow, ...]
    columns: tuple[Column, ...]
    tabs: tuple[Tab, ...]
    plot: Plot | None
    modality_text: str | None = None


def _summary(task: BenchmarkTask, submissions: list[SubmissionRecord]) -> TaskSummary:
    present = {s.modality for s in submissions}
    return TaskSummary(
        name=task.name,
        property=task.property,
        kind=task.kind,
        unit=task.unit,
        element=task.element,
        description=task.description,
        ground_truth_source=task.ground_truth_source,
        objects=len(task.objects),
        entries=len(submissions),
        modalities=tuple(k for k, _ in MODALITIES if k in present),
        property_label=f"{task.property} ({task.element})" if task.element else task.property,
    )


def benchmark_tasks(boards: BoardCache) -> list[TaskSummary]:
    """Every stored benchmark task with its number of entries, by name (through the
    leaderboards' cache, which parses a task's definition once)."""
    out = []
    for record in boards.store.benchmark_tasks():
        task = boards.task(boards.store, record.name)
        entries = boards.board(task.name).entries
        out.append(_summary(task, [e.submission for e in entries]))
    return out


def _href(task: str, modality: str | None, order: str | None, direction: str | None) -> str:
    params = {k: v for k, v in (("modality", modality), ("order", order), ("dir", direction)) if v}
    base = f"/benchmark/{quote(task, safe='')}"
    return f"{base}?{urlencode(params)}" if params else base


def _link(url: str) -> str | None:
    try:
        parts = urlsplit(url)
    except ValueError:
        return None
    return url if parts.scheme in ("http", "https") and parts.netloc else None


def _short(url: str, limit: int = 36) -> str:
    """``github.com/…/benchmark/baselines.py``: a URL's host and path, at most ``limit`` long."""
    text = url.split("://", 1)[-1].rstrip("/") if _link(url) else url
    if len(text) <= limit:
        return text
    host, _, path = text.partition("/")
    tail = path[-(limit - len(host) - 2) :] if len(host) < limit - 8 else ""
    return f"{host}/\u2026{tail}" if tail else text[: limit - 1] + "\u2026"


def _row(
    entry: lb.Entry, keys: tuple[str, ...], info: MetricInfo, task_objects: int
) -> LeaderboardRow:
    s = entry.submission
    score = s.score
    ci = (score.get("ci") or {}).get(info.key)
    interval = f"{fmt(ci[0])}\u2013{fmt(ci[1])}" if ci else "\u2013"
    return LeaderboardRow(
        rank=entry.rank,
        submission_id=s.id,
        setup=s.setup,
        algorithm=canonical_algorithm(s.algorithm),
        algorithm_href=_link(canonical_algorithm(s.algorithm)),
        algorithm_text=_short(canonical_algorithm(s.algorithm)),
        version=s.version,
        modality=s.modality,
        owner=s.owner,
        baseline=s.baseline,
        source=s.source,
        n=int(score.get("n") or 0),
        rejected=int(score.get("rejected") or 0),
        missing=int(score.get("missing") or 0),
        point_only=int(score.get("point_only") or 0),
        values={k: fmt(entry.metric(k)) for k in keys},
        interval=interval,
        covered=int(score.get("objects") or 0),
        filled_by_baseline=int(score.get("filled_by_baseline") or 0),
        too_few=not lb.covers_enough(s, task_objects),
    )


def _entry_label(entry: lb.Entry, seen: Counter[str]) -> str:
    """``2. lab-arm v1``: the rank and the setup; a repeated label gets ``(2)``, ``(3)``."""
    s = entry.submission
    version = f" v{s.version}" if s.version else ""
    rank = str(entry.rank) if entry.rank else "\u2013"
    label = f"{rank}. {s.setup}{version}"
    seen[label] += 1
    return label if seen[label] == 1 else f"{label} ({seen[label]})"


def _plot(task: BenchmarkTask, info: MetricInfo, entries: list[lb.Entry]) -> Plot | None:
    points = []
    seen: Counter[str] = Counter()
    for e in entries:
        value = e.metric(info.key)
        if value is None:
            continue
        ci = (e.submission.score.get("ci") or {}).get(info.key)
        lower, upper = (float(ci[0]), float(ci[1])) if ci else (None, None)
        points.append((_entry_label(e, seen), value, lower, upper, e.submission.baseline))
    if not points:
        return None
    better = "lower" if info.lower_is_better else "higher"
    unit = task.unit if info.key in ("crps", "mae", "rmse") else ""
    title = f"{task.name}: {METRIC_TITLES.get(info.key, info.key)} ({better} is better)"
    return interval_plot("ranking-plot", title, info.key, unit, points)


def leaderboard_view(
    boards: BoardCache,
    task: str,
    modality: str | None,
    order: str | None = None,
    direction: str | None = None,
) -> Leaderboard | None:
    """The leaderboard of ``task`` for ``modality`` (a key or alias; None: all), ordered by the
    metric ``order`` (default: the task kind's ranking metric) best first, or the other way
    with ``direction`` (``asc``/``desc``). None for an unknown task; BadParameter for an
    unknown modality, metric or direction. The task and its ranked entries come from the
    leaderboards' cache (``ipalm.benchmark.cache.BoardCache``), as GraphQL's do."""
    try:
        the_task = boards.task(boards.store, task)
    except DocumentError:
        return None
    back = f"/benchmark/{quote(task, safe='')}"
    try:
        key = None if modality is None else resolve_modality(modality)
    except DocumentError as exc:
        raise BadParameter(exc.errors[0].message, back, f"the {task} leaderboard") from None
    try:
        info = lb.metric_info(the_task.kind, order, "order")
    except DocumentError as exc:
        raise BadParameter(exc.errors[0].message, back, f"the {task} leaderboard") from None
    natural = "asc" if info.lower_is_better else "desc"
    if direction not in (None, "asc", "desc"):
        raise BadParameter(
            f"unknown sort direction {direction!r}: use asc or desc",
            back,
            f"the {task} leaderboard",
        )
    chosen = direction or natural
    everything = boards.board(the_task.name, None, info.key)
    all_submissions = [e.submission for e in everything.entries]
    summary = _summary(the_task, all_submissions)
    shown = everything if key is None else boards.board(the_task.name, key, info.key)
    entries = list(shown.entries)
    if chosen != natural:  # worst first; entries without the metric stay last
        ranked = [e for e in entries if e.rank]
        entries = ranked[::-1] + [e for e in entries if not e.rank]
    keys = tuple(i.key for i in metric_infos(the_task.kind))
    columns = []
    for i in metric_infos(the_task.kind):
        own = "asc" if i.lower_is_better else "desc"
        if i.key == info.key:
            flip = "desc" if chosen == "asc" else "asc"
            href = _href(task, key, i.key, None if flip == own else flip)
            sort = "ascending" if chosen == "asc" else "descending"
        else:
            href, sort = _href(task, key, i.key, None), None
        columns.append(
            Column(
                i.key,
                METRIC_TITLES.get(i.key, i.key),
                i.description,
                i.lower_is_better,
                href,
                sort,
            )
        )
    counts = Counter(s.modality for s in all_submissions)
    order_key = None if order is None else info.key
    tabs = [
        Tab(
            None,
            "all",
            "every modality",
            _href(task, None, order_key, direction),
            len(all_submissions),
            key is None,
        )
    ]
    for m in (*summary.modalities, *((key,) if key and key not in summary.modalities else ())):
        tabs.append(
            Tab(
                m,
                m,
                MODALITY_TEXT.get(m, m),
                _href(task, m, order_key, direction),
                counts[m],
                m == key,
            )
        )
    return Leaderboard(
        task=summary,
        modality=key,
        metric=info.key,
        lower_is_better=info.lower_is_better,
        descending=chosen == "desc",
        rows=tuple(_row(e, keys, info, summary.objects) for e in entries),
        columns=tuple(columns),
        tabs=tuple(tabs),
        plot=_plot(the_task, info, entries),
        modality_text=None if key is None else MODALITY_TEXT.get(key),
    )
