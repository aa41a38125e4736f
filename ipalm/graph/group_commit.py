"""Group commit: jobs submitted by concurrent threads are written in shared transactions.

A store takes one write transaction at a time. Under many concurrent uploads each one waited
for the write lock in turn, and every statement of the holder's transaction had to win the
GIL back from the request threads, so a lock held for 1 ms alone was held for tens of ms
under load and uploads queued for half a second. With group commit the first caller to find
no write in progress becomes the *leader*: it takes every job queued so far (its own first),
hands them to ``write_batch`` as one list, delivers each job's outcome to its waiting caller,
and hands the leadership to the oldest job queued meanwhile. Jobs arriving during a write
wait for the next batch, so the queue drains in a few transactions instead of one per job.
No thread is started: each batch is written by one of the callers.

What a batch means (one transaction, or one per job after a failure) is ``write_batch``'s
business; it returns one outcome per job, a result or the exception that job must raise.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Generic, TypeVar

J = TypeVar("J")
R = TypeVar("R")


@dataclass(eq=False)
class _Ticket(Generic[J, R]):
    job: J
    ready: threading.Event = field(default_factory=threading.Event)
    lead: bool = False
    result: R | None = None
    error: BaseException | None = None


class GroupCommit(Generic[J, R]):
    """Writes the jobs of concurrent callers together, through ``write_batch``."""

    def __init__(
        self,
        write_batch: Callable[[Sequence[J]], Sequence[R | BaseException]],
        max_batch: int = 64,
    ) -> None:
        self._write_batch = write_batch
        self.max_batch = max_batch
        self._mutex = threading.Lock()
        self._queue: list[_Ticket[J, R]] = []
        self._writing = False
        #: Batches written and jobs written in them (for tests and benches).
        self.batches = 0
        self.jobs = 0

    @property
    def pending(self) -> int:
        """Jobs queued for a batch that has not started yet."""
        with self._mutex:
            return len(self._queue)

    def run(self, job: J) -> R:
        """Write ``job`` (with whatever else is queued) and return its result, or raise the
        exception ``write_batch`` gave for it. Blocks until its batch is written."""
        ticket: _Ticket[J, R] = _Ticket(job)
        with self._mutex:
            self._queue.append(ticket)
            if not self._writing:
                self._writing = ticket.lead = True
        if not ticket.lead:
            ticket.ready.wait()
        if ticket.lead:
            self._lead()
        if ticket.error is not None:
            raise ticket.error
        return ticket.result  # type: ignore[return-value]

    def _lead(self) -> None:
        """Write one batch from the head of the queue, then hand the leadership on."""
        with self._mutex:
            batch, self._queue = self._queue[: self.max_batch], self._queue[self.max_batch :]
        try:
            try:
                outcomes = list(self._write_batch([t.job for t in batch]))
                if len(outcomes) != len(batch):
                    raise RuntimeError(
                        f"write_batch returned {len(outcomes)} outcomes for {len(batch)} jobs"
                    )
            except BaseException as exc:  # every caller of the batch must hear of it
                outcomes = [exc] * len(batch)
            for ticket, outcome in zip(batch, outcomes, strict=True):
                if isinstance(outcome, BaseException):
                    ticket.error = outcome
                else:
                    ticket.result = outcome
            self.batches += 1
            self.jobs += len(batch)
        finally:
            with self._mutex:
                if self._queue:
                    successor = self._queue[0]
                    successor.lead = True
                    successor.ready.set()
                else:
                    self._writing = False
            for ticket in batch:
                ticket.lead = False
                ticket.ready.set()
