"""Checking and writing entity chunks into a store, the measurements in worker processes.

A load or a copy checks every chunk first and then writes them in order (``load_chunks``).
Measurements are nearly all of a load's work (parsing, checking, validating and planning each
document, then its transaction). With ``jobs`` > 1:

- **checking** (``MeasurementChecks``): workers check each chunk of measurements on its own
  while this process reads the archive on; this process then checks it against the chunks
  before it (no entity twice);
- **writing** (``MeasurementWriters``): workers write the chunks of measurements, each with
  store connections of its own (``GraphStore.reopen``); the other kinds are written by this
  process, in order, once the measurements before them are all written. A worker writes a
  whole chunk in its own transactions (one per owner), so a load stopped midway leaves whole
  chunks, as a load in one process does, and running it again writes only what is missing.

The workers are forked (at the first chunk of measurements, after the objects), so that they
start with the loader's state and nothing to import; where ``fork`` is not available, or the
backend cannot ``reopen``, everything is done in this process.
"""

from __future__ import annotations

import gc
import multiprocessing
import os
import signal
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Mapping
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from contextlib import closing, nullcontext
from functools import partial
from typing import Generic, TypeVar

from ipalm.graph.portable import (
    BlobBuffer,
    CheckSummary,
    Chunk,
    ChunkOutcome,
    DumpFilter,
    EncodedChunk,
    Loader,
    LoadError,
    LoadReport,
    ProgressCallback,
    iter_chunks,
)
from ipalm.graph.store import GraphStore

#: Most worker processes ``default_jobs`` gives: past that, the store's writes (one at a
#: time on SQLite) are the limit.
MAX_DEFAULT_JOBS = 4

#: Chunks sent to the workers ahead of those done, per worker (memory stays a few chunks).
AHEAD_PER_JOB = 2

#: How often a worker checks that the process that started it is still there.
PARENT_CHECK_SECONDS = 0.2

R = TypeVar("R")

_worker_loader: Loader | None = None


def default_jobs() -> int:
    """The worker processes a load uses unless told: one per CPU this process may run on,
    at most ``MAX_DEFAULT_JOBS``."""
    try:
        cpus = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        cpus = os.cpu_count() or 1
    return max(1, min(MAX_DEFAULT_JOBS, cpus))


def parallel_possible(loader: Loader, jobs: int) -> bool:
    """Whether ``jobs`` workers can check and write for ``loader``: more than one asked for,
    a ``fork`` start method, and a store that can be opened again in a worker."""
    if jobs <= 1 or "fork" not in multiprocessing.get_all_start_methods():
        return False
    try:
        loader.store.reopen().close()
    except NotImplementedError:
        return False
    return True


def _exit_with(parent: int) -> None:
    while os.getppid() == parent:
        time.sleep(PARENT_CHECK_SECONDS)
    os._exit(1)  # the transaction under way rolls back


def _start_worker(loader: Loader, own_store: bool) -> None:
    global _worker_loader
    # Ctrl-C stops the parent, which lets each worker finish the chunk it is on.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # A parent that is killed cannot stop its workers; they would wait on its queue forever.
    threading.Thread(target=_exit_with, args=(os.getppid(),), daemon=True).start()
    if own_store:
        loader.store = loader.store.reopen()
    _worker_loader = loader


def _summarise_in_worker(where: str, chunk: EncodedChunk) -> CheckSummary:
    assert _worker_loader is not None, "not a worker process of a load"
    return _worker_loader.summarise(chunk.decode(where), where)


def _write_in_worker(where: str, chunk: EncodedChunk) -> ChunkOutcome:
    assert _worker_loader is not None, "not a worker process of a load"
    return _worker_loader.write_measurement_chunk(chunk.decode(where), where)


class _Workers(Generic[R]):
    """Worker processes forked from this one at the first chunk sent, each with a copy of
    the loader as it was then; their results are taken in the order the chunks were sent."""

    def __init__(self, loader: Loader, jobs: int, own_store: bool) -> None:
        self.loader = loader
        self.jobs = jobs
        self._own_store = own_store
        self._pool: ProcessPoolExecutor | None = None
        self._sent: dict[str, tuple[Future[R], int]] = {}

    def _send(
        self, work: Callable[[str, EncodedChunk], R], where: str, chunk: EncodedChunk
    ) -> None:
        while len(self._sent) >= self.jobs * AHEAD_PER_JOB:
            self._finish(next(iter(self._sent)))
        if self._pool is None:
            self._pool = ProcessPoolExecutor(
                self.jobs,
                mp_context=multiprocessing.get_context("fork"),
                initializer=_start_worker,
                initargs=(self.loader, self._own_store),
            )
            # The first submit forks the workers. Frozen objects are left out of garbage
            # collection, so a worker's collections do not touch (and copy) every page it
            # shares with this process.
            gc.freeze()
            try:
                future = self._pool.submit(work, where, chunk)
            finally:
                gc.unfreeze()
        else:
            future = self._pool.submit(work, where, chunk)
        self._sent[where] = (future, chunk.count)

    def _finish(self, where: str) -> None:
        sent = self._sent.pop(where, None)
        if sent is None:
            return
        future, count = sent
        try:
            result = future.result()
        except BrokenProcessPool:
            raise LoadError(
                f"{where}: a worker process of the load stopped (killed, or out of memory);"
                " the chunks written are whole: run the load again to write the rest"
            ) from None
        self._done(where, result, count)

    def _done(self, where: str, result: R, count: int) -> None:
        raise NotImplementedError

    def finish_all(self) -> None:
        """Wait for every chunk sent, in the order they were sent."""
        while self._sent:
            self._finish(next(iter(self._sent)))

    def close(self) -> None:
        """Stop the workers: those busy with a chunk finish it, the chunks not started are
        dropped."""
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None
        self._sent.clear()


class MeasurementChecks(_Workers[CheckSummary]):
    """``ArchiveReader.verify``'s check with the chunks of measurements checked by workers.

    Called with each chunk in order: a chunk of measurements (as JSON Lines) is checked on
    its own by a worker (``Loader.summarise``) while this process reads on, then against the
    chunks before it (``Loader.add_summary``), in order; the other kinds are checked here,
    after every chunk before them. Call ``finish_all`` after the last chunk.
    """

    def __init__(self, loader: Loader, jobs: int) -> None:
        super().__init__(loader, jobs, own_store=False)

    def __call__(self, chunk: Chunk | EncodedChunk, where: str) -> None:
        """Check one chunk (a worker checks a chunk of measurements given as JSON Lines)."""
        if isinstance(chunk, EncodedChunk) and chunk.kind == "measurements":
            self.loader.check_kind(chunk.kind, chunk.count, where)
            self._send(_summarise_in_worker, where, chunk)
            return
        self.finish_all()
        self.loader.check(chunk, where)

    def _done(self, where: str, result: CheckSummary, count: int) -> None:
        self.loader.add_summary("measurements", where, result)


class MeasurementWriters(_Workers[ChunkOutcome]):
    """The worker processes writing a load's chunks of measurements, each with store
    connections of its own.

    ``submit`` sends a chunk (after waiting for the chunks it depends on, and while too many
    are ahead); ``finish_all`` waits for every chunk sent and adds what each did to the
    loader's report, in the order they were sent. A chunk a worker refuses raises its
    LoadError here, from the call that waits for it.
    """

    def __init__(self, loader: Loader, jobs: int, progress: ProgressCallback | None) -> None:
        super().__init__(loader, jobs, own_store=True)
        self.progress = progress

    def submit(self, where: str, chunk: Chunk | EncodedChunk) -> None:
        """Send one checked chunk of measurements to a worker."""
        for before in self.loader.waits_for(where):
            self._finish(before)
        encoded = chunk if isinstance(chunk, EncodedChunk) else EncodedChunk.encode(chunk)
        self._send(_write_in_worker, where, encoded)

    def _done(self, where: str, result: ChunkOutcome, count: int) -> None:
        self.loader.merge(result)
        if self.progress is not None:
            self.progress("measurements", count)


def load_chunks(
    loader: Loader,
    chunks: Iterable[tuple[str, Chunk | EncodedChunk]],
    progress: ProgressCallback | None = None,
    jobs: int = 1,
) -> LoadReport:
    """Write chunks, each checked by ``loader`` under the same name and in the same order,
    into its store: the measurements by ``jobs`` worker processes (``jobs`` 1: all in this
    process); the report. Each chunk's files must be in the store's file store before the
    iterator yields it."""
    writers = (
        MeasurementWriters(loader, jobs, progress) if parallel_possible(loader, jobs) else None
    )
    with closing(writers) if writers is not None else nullcontext():
        for where, chunk in chunks:
            if chunk.kind == "measurements" and writers is not None:
                writers.submit(where, chunk)
                continue
            if writers is not None:
                writers.finish_all()
            decoded = chunk.decode(where) if isinstance(chunk, EncodedChunk) else chunk
            loader.load(decoded, where)
            if progress is not None:
                progress(decoded.kind, len(decoded.lines))
        if writers is not None:
            writers.finish_all()
    return loader.finish()


def copy_store(
    source: GraphStore,
    target: GraphStore,
    map_user: Mapping[str, str] | None = None,
    progress: ProgressCallback | None = None,
    where: DumpFilter | None = None,
    jobs: int = 1,
) -> LoadReport:
    """Copy every entity of ``source`` (that ``where`` keeps) into ``target``, with no archive
    in between: the chunks are all checked first (nothing written on a problem), then written
    (the measurements by ``jobs`` worker processes), their files copied blob by blob before
    the chunk that needs them."""
    loader = Loader(target, map_user)
    for i, chunk in enumerate(iter_chunks(source, where)):
        loader.check(chunk, f"{chunk.kind} chunk {i}")

    def with_files() -> Iterator[tuple[str, Chunk]]:
        blobs = BlobBuffer(target.files)
        for i, chunk in enumerate(iter_chunks(source, where)):
            for record in chunk.files:
                blobs.add(record.sha256, partial(source.files.read, record.sha256))
            blobs.flush()
            yield f"{chunk.kind} chunk {i}", chunk

    return load_chunks(loader, with_files(), progress, jobs)


__all__ = [
    "MeasurementChecks",
    "MeasurementWriters",
    "copy_store",
    "default_jobs",
    "load_chunks",
    "parallel_possible",
]
