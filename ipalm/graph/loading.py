"""Writing checked entity chunks into a store, the measurements in worker processes.

A load or a copy checks every chunk first (``Loader.check``) and then writes them in order
(``load_chunks``). Measurements, nearly all of a load's work (parsing, validating and planning
each document, then its transaction), are written by ``jobs`` worker processes, each with
connections of its own (``GraphStore.reopen``); the other kinds are written by this process,
in order, once the measurements before them are all written. A worker writes a whole chunk
in its own transactions (one per owner), so a load stopped midway leaves whole chunks, as a
load in one process does, and running it again writes only what is missing.

The workers are forked once the objects are written, so that they start with the loader's
state (what ``check`` found, the objects created) and nothing to import; where ``fork`` is
not available, or the backend cannot ``reopen``, the measurements are written here too.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
from collections.abc import Iterable, Iterator, Mapping
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager
from functools import partial

from ipalm.graph.portable import (
    BlobBuffer,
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

#: Chunks sent to the workers ahead of those written, per worker (memory stays a few chunks).
AHEAD_PER_JOB = 2

_worker_loader: Loader | None = None


def default_jobs() -> int:
    """The worker processes a load uses unless told: one per CPU this process may run on,
    at most ``MAX_DEFAULT_JOBS``."""
    try:
        cpus = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        cpus = os.cpu_count() or 1
    return max(1, min(MAX_DEFAULT_JOBS, cpus))


def _start_worker(loader: Loader) -> None:
    global _worker_loader
    # Ctrl-C stops the parent, which lets each worker finish the chunk it is writing.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    loader.store = loader.store.reopen()
    _worker_loader = loader


def _write_in_worker(where: str, chunk: EncodedChunk) -> ChunkOutcome:
    assert _worker_loader is not None, "not a worker process of a load"
    return _worker_loader.write_measurements(chunk.decode(), where)


def _can_reopen(store: GraphStore) -> bool:
    try:
        store.reopen().close()
    except NotImplementedError:
        return False
    return True


class MeasurementWriters:
    """The worker processes writing a load's measurement chunks, started at the first one.

    ``submit`` sends a chunk (after waiting for the chunks it depends on, and while too many
    are ahead); ``finish_all`` waits for every chunk sent and adds what each did to the
    loader's report, in the order they were sent. A chunk a worker refuses raises its
    LoadError here, from the call that waits for it.
    """

    def __init__(self, loader: Loader, jobs: int, progress: ProgressCallback | None) -> None:
        self.loader = loader
        self.jobs = jobs
        self.progress = progress
        self._pool: ProcessPoolExecutor | None = None
        self._sent: dict[str, tuple[Future[ChunkOutcome], int]] = {}

    @staticmethod
    def usable(loader: Loader, jobs: int) -> bool:
        """Whether ``jobs`` workers can write for ``loader``: more than one asked for, a
        ``fork`` start method, and a store that can be opened again in a worker."""
        return (
            jobs > 1
            and "fork" in multiprocessing.get_all_start_methods()
            and _can_reopen(loader.store)
        )

    def submit(self, where: str, chunk: Chunk | EncodedChunk) -> None:
        """Send one checked chunk of measurements to a worker."""
        for before in self.loader.waits_for(where):
            self._finish(before)
        while len(self._sent) >= self.jobs * AHEAD_PER_JOB:
            self._finish(next(iter(self._sent)))
        encoded = chunk if isinstance(chunk, EncodedChunk) else EncodedChunk.encode(chunk)
        if self._pool is None:
            self._pool = ProcessPoolExecutor(
                self.jobs,
                mp_context=multiprocessing.get_context("fork"),
                initializer=_start_worker,
                initargs=(self.loader,),
            )
        future = self._pool.submit(_write_in_worker, where, encoded)
        self._sent[where] = (future, encoded.count)

    def _finish(self, where: str) -> None:
        sent = self._sent.pop(where, None)
        if sent is None:
            return
        future, count = sent
        try:
            outcome = future.result()
        except BrokenProcessPool:
            raise LoadError(
                f"{where}: a worker process of the load stopped (killed, or out of memory);"
                " the chunks written are whole: run the load again to write the rest"
            ) from None
        self.loader.merge(outcome)
        if self.progress is not None:
            self.progress("measurements", count)

    def finish_all(self) -> None:
        """Wait for every chunk sent, in the order they were sent."""
        while self._sent:
            self._finish(next(iter(self._sent)))

    def close(self) -> None:
        """Stop the workers: those writing a chunk finish it, the chunks not started are
        dropped."""
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None
        self._sent.clear()


@contextmanager
def _writers(
    loader: Loader, jobs: int, progress: ProgressCallback | None
) -> Iterator[MeasurementWriters | None]:
    if not MeasurementWriters.usable(loader, jobs):
        yield None
        return
    writers = MeasurementWriters(loader, jobs, progress)
    try:
        yield writers
    finally:
        writers.close()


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
    with _writers(loader, jobs, progress) as writers:
        for where, chunk in chunks:
            if chunk.kind == "measurements" and writers is not None:
                writers.submit(where, chunk)
                continue
            if writers is not None:
                writers.finish_all()
            decoded = chunk.decode() if isinstance(chunk, EncodedChunk) else chunk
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


__all__ = ["MeasurementWriters", "copy_store", "default_jobs", "load_chunks"]
