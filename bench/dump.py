"""``ipalm dump`` and ``ipalm load`` of N measurements with files, on each backend.

Writes N documents shaped like the 2022 uploads (every one with a file or a long series) in
batches (the store's batched-write speed, the figure a load is held to), dumps the store to an
archive and loads the archive into an empty store of the same backend, with ``--jobs`` worker
processes writing the measurements (default: ``ipalm load``'s, one per CPU up to 4), then again
into another empty store in one process (``--jobs 1``). Prints measurements/s for the batched
write, the dump (and a second dump, whose Neo4j read plans are warm) and the loads, and the
memory of this process and its worker processes (PSS, sampled every 100 ms): its peak
during the dump and during the load above what it was just before each (flat in N when the
dump and the load stream).

    python bench/dump.py [-n 10000] [--batch 100] [--backends sqlite,neo4j] [--jobs N]

Neo4j: the server named by IPALM_TEST_NEO4J_URI, else one started with tools/neo4j.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TypeVar

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import store_ingest as _ingest  # a sibling script: bench/ is sys.path[0] when this one runs

from ipalm.graph.archive import dump_store, load_archive
from ipalm.graph.files import FileStore
from ipalm.graph.loading import default_jobs
from ipalm.graph.registry import open_store
from ipalm.graph.store import GraphStore

neo4j_uri = _ingest.neo4j_uri
items = _ingest.items

T = TypeVar("T")
PAGE = os.sysconf("SC_PAGE_SIZE")


def rss_bytes() -> int:
    """This process's resident set size now."""
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * PAGE


def _children() -> list[str]:
    found = []
    for task in Path("/proc/self/task").iterdir():
        try:
            found += (task / "children").read_text().split()
        except OSError:
            continue
    return found


def memory_bytes() -> int:
    """The proportional set size (PSS) of this process and its children (the worker
    processes of a load, whose pages shared with this one count once in all)."""
    total = 0
    for pid in ["self", *_children()]:
        try:
            with open(f"/proc/{pid}/smaps_rollup") as f:
                for line in f:
                    if line.startswith("Pss:"):
                        total += int(line.split()[1]) * 1024
                        break
        except OSError:  # a child that just ended
            continue
    return total


@contextmanager
def peak_memory() -> Iterator[list[int]]:
    """Sample ``memory_bytes`` every 100 ms while the block runs (a sample costs 1-2 ms a
    process: more often, the sampling would slow what it measures); yields [baseline, peak]."""
    found = [memory_bytes(), memory_bytes()]
    done = threading.Event()

    def sample() -> None:
        while not done.wait(0.1):
            found[1] = max(found[1], memory_bytes())

    thread = threading.Thread(target=sample, daemon=True)
    thread.start()
    try:
        yield found
    finally:
        done.set()
        thread.join()
        found[1] = max(found[1], memory_bytes())


def timed(work: Callable[[], T]) -> tuple[T, float, float, int]:
    """Run ``work``: its result, wall seconds, this process's CPU seconds, and the peak memory
    above the start (bytes). On a machine shared with other work the CPU time is the
    figure an idle machine would show (a Neo4j server's own CPU is not in it)."""
    with peak_memory() as rss:
        start, cpu = time.perf_counter(), time.process_time()
        result = work()
        seconds, cpu = time.perf_counter() - start, time.process_time() - cpu
    return result, seconds, cpu, rss[1] - rss[0]


def run(make: Callable[[str], GraphStore], n: int, batch: int, jobs: int, tmp: Path) -> None:
    """Write, dump and load on one backend (``make(name)`` gives an empty, set-up store)."""
    # One document written first, elsewhere, so that the timed write does not include what
    # the process does once (the units registry, the statements' first preparation).
    warm = make("warm")
    warm.create_user("bench", "bench@example.org", "bench")
    warm.write_measurements(items(1, 9), "bench")
    source = make("source")
    source.create_user("bench", "bench@example.org", "bench")
    docs = items(n, 3)

    def write() -> None:
        for i in range(0, n, batch):
            source.write_measurements(docs[i : i + batch], "bench")

    _, seconds, cpu, _ = timed(write)
    print(
        f"  write, {batch} a transaction: {n / seconds:7.0f} measurements/s ({seconds:.2f} s;"
        f" CPU {cpu:.2f} s: {n / cpu:.0f}/s)"
    )
    archive = tmp / "bench.tar"
    manifest, seconds, cpu, rss = timed(lambda: dump_store(source, archive))
    assert manifest["counts"]["measurements"] == n
    size = archive.stat().st_size
    print(
        f"  dump                  : {n / seconds:7.0f} measurements/s ({seconds:.2f} s;"
        f" CPU {cpu:.2f} s: {n / cpu:.0f}/s; {manifest['counts']['files']} files,"
        f" {size / 1e6:.1f} MB; peak memory +{rss / 1e6:.1f} MB)"
    )
    # Again, with what the first dump warmed (Neo4j plans its page read on the first dump).
    _, seconds, cpu, _ = timed(lambda: dump_store(source, archive))
    print(
        f"  dump again            : {n / seconds:7.0f} measurements/s ({seconds:.2f} s;"
        f" CPU {cpu:.2f} s: {n / cpu:.0f}/s)"
    )
    target = make("target")
    report, seconds, cpu, rss = timed(lambda: load_archive(target, archive, jobs=jobs))
    assert report.written["measurements"] == n
    print(
        f"  load, {jobs} worker(s)    : {n / seconds:7.0f} measurements/s ({seconds:.2f} s;"
        f" CPU of this process {cpu:.2f} s; peak memory +{rss / 1e6:.1f} MB)"
    )
    _, seconds, cpu, _ = timed(lambda: load_archive(target, archive, jobs=jobs))
    print(
        f"  load again (no change): {n / seconds:7.0f} measurements/s ({seconds:.2f} s;"
        f" CPU of this process {cpu:.2f} s)"
    )
    alone = make("alone")
    report, seconds, cpu, rss = timed(lambda: load_archive(alone, archive, jobs=1))
    assert report.written["measurements"] == n
    print(
        f"  load, one process     : {n / seconds:7.0f} measurements/s ({seconds:.2f} s;"
        f" CPU {cpu:.2f} s: {n / cpu:.0f}/s; peak memory +{rss / 1e6:.1f} MB)"
    )
    print(f"  process RSS           : {rss_bytes() / 1e6:.0f} MB at the end")


def on_sqlite(n: int, batch: int, jobs: int, tmp: Path) -> None:
    """The run on two SQLite files."""
    opened: list[GraphStore] = []

    def make(name: str) -> GraphStore:
        store = open_store(f"sqlite:///{tmp}/{name}.db", f"{tmp}/{name}-files")
        store.setup()
        opened.append(store)
        return store

    try:
        run(make, n, batch, jobs, tmp)
    finally:
        for store in opened:
            store.close()


def on_neo4j(n: int, batch: int, jobs: int, tmp: Path) -> None:
    """The run on one Neo4j server: the target replaces the source once it is dumped."""
    from ipalm.graph.neo4j import Neo4jStore

    with neo4j_uri() as uri:
        neo = Neo4jStore(uri, FileStore(tmp / "source-files"))

        def make(name: str) -> GraphStore:
            neo.drop_everything()
            neo.setup()
            neo.files = FileStore(tmp / f"{name}-files")
            return neo

        try:
            run(make, n, batch, jobs, tmp)
        finally:
            neo.drop_everything()
            neo.close()


def main() -> None:
    """Parse arguments and run on each backend asked for."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("-n", type=int, default=10_000, help="measurements")
    parser.add_argument("--batch", type=int, default=100, help="documents per write")
    parser.add_argument("--backends", default="sqlite,neo4j")
    parser.add_argument(
        "--jobs", type=int, default=default_jobs(), help="worker processes of the first load"
    )
    args = parser.parse_args()
    print(f"dump: {args.n} measurements shaped like shared/data/legacy/, on {os.cpu_count()} cores")
    for backend in args.backends.split(","):
        print(f"\n{backend}:")
        with tempfile.TemporaryDirectory() as tmp:
            (on_sqlite if backend == "sqlite" else on_neo4j)(
                args.n, args.batch, args.jobs, Path(tmp)
            )


if __name__ == "__main__":
    main()
