"""A cache of leaderboards, kept while no benchmark task or submission is added.

Reading a leaderboard means decoding its task's definition (every object with its ground
truth: 10,000 of them for a big task) and every submission's score, then ranking them; asking
whether anything changed takes one tiny query of the store's ``benchmark_version`` counter,
which the store increments in the same transaction as every new task and every new submission.
The machinery is the priors' cache (``ipalm.priors.cache``): the counter is re-read at most
every ``version_ttl`` seconds and at once after any write of this process, so a client always
reads its own submissions and other processes' show within ``version_ttl``.

A new submission invalidates the leaderboards, not the tasks: a task's definition never changes
once stored, so its parsed objects are kept while a task of that name has the same creation
time (one tiny query), which spares a leaderboard read after a submission most of its work.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from datetime import datetime

from ipalm.benchmark import leaderboard as lb
from ipalm.benchmark.tasks import BenchmarkTask, load_task
from ipalm.graph.store import GraphStore
from ipalm.priors.cache import MAX_ENTRIES, VERSION_TTL, PriorCache


class BoardCache(PriorCache):
    """Leaderboards of one store, keyed by (task, modality, metric); thread-safe. ``get`` and
    ``peek`` cache anything else derived from the leaderboards under keys of the caller's."""

    def __init__(
        self,
        store: GraphStore,
        version_ttl: float = VERSION_TTL,
        max_entries: int = MAX_ENTRIES,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        super().__init__(store, version_ttl, max_entries, clock, version=store.benchmark_version)
        self._tasks: dict[str, tuple[datetime, BenchmarkTask]] = {}

    def task(self, store: GraphStore, name: str) -> BenchmarkTask:
        """``tasks.load_task``, parsing a task's definition only when it is not the one kept
        (DocumentError naming ``task`` for an unknown one)."""
        created = store.benchmark_task_created(name)
        with self._lock:
            kept = self._tasks.get(name)
        if kept is not None and created is not None and kept[0] == created:
            return kept[1]
        record = store.benchmark_task(name)
        if record is None:
            return load_task(store, name)  # DocumentError naming the known tasks
        task = BenchmarkTask.from_record(record)
        with self._lock:
            self._tasks[name] = (record.created, task)
            while len(self._tasks) > self.max_entries:
                self._tasks.pop(next(iter(self._tasks)))
        return task

    def board(
        self, task: str, modality: str | None = None, order_by: str | None = None
    ) -> lb.Board:
        """``leaderboard.board`` of the store, cached (errors are not)."""
        return self.get(
            ("board", task, modality, order_by),
            lambda: lb.board(self.store, task, modality, order_by, self.task),
        )
