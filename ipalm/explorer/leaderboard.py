"""The leaderboard pages' boundary: plain data structures, and the two functions that fill them.

The benchmark (``ipalm.benchmark``) is built separately. The pages only depend on
``benchmark_tasks`` and ``leaderboard_view`` below, which return the dataclasses of this module;
until they are wired to ``ipalm.benchmark`` they report that there are no tasks, and the pages
say so. No benchmark data is made up here.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from ipalm.graph.store import GraphStore


@dataclass(frozen=True)
class TaskSummary:
    """A benchmark task as the task list shows it."""

    name: str
    property: str
    description: str
    modalities: tuple[str, ...] = ()
    submissions: int = 0


@dataclass(frozen=True)
class LeaderboardRow:
    """One ranked entry: who (setup and algorithm), the ranking metric with its 95 % interval,
    and the other metrics by name."""

    rank: int
    submission_id: str
    setup: str
    algorithm: str
    owner: str
    metric: float
    lower: float
    upper: float
    metrics: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class Leaderboard:
    """A task's leaderboard for one modality (None: all modalities)."""

    task: TaskSummary
    modality: str | None
    metric: str
    lower_is_better: bool
    rows: tuple[LeaderboardRow, ...]
    metric_names: tuple[str, ...] = ()


def benchmark_available() -> bool:
    """Whether the leaderboards are wired to a benchmark implementation."""
    return False


def benchmark_tasks(store: GraphStore) -> list[TaskSummary]:
    """Every benchmark task (none until wired to ``ipalm.benchmark``)."""
    return []


def leaderboard_view(store: GraphStore, task: str, modality: str | None) -> Leaderboard | None:
    """The leaderboard of ``task`` for ``modality``; None for an unknown task."""
    return None
