"""Write N documents shaped like the 2022 uploads into each backend; time writes and page reads.

Prints, per backend: documents written per second (one transaction per document, and in
batches), and the p50/p95 of reading one page of 50 measurements with every nested part
(object, setup and elements, sensor outputs with their series, estimates with elements or
probabilities, grasp, poses, files).

    python bench/store_ingest.py [-n 2000] [--batch 100] [--backends sqlite,neo4j]

Neo4j: the server named by IPALM_TEST_NEO4J_URI, else one started with tools/neo4j (with the
full JIT, as a deployed server runs; the test server's default is C1 only, for a fast start).
"""

from __future__ import annotations

import argparse
import os
import random
import statistics
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

# tests/samples.py generates the upload documents; the repository root is not on sys.path
# when this script runs as bench/<name>.py.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from ipalm.graph.files import FileStore
from ipalm.graph.registry import open_store
from ipalm.graph.store import GraphStore, UploadItem
from tests.samples import legacy_shaped_document, sample_files

ROOT = Path(__file__).resolve().parent.parent


@contextmanager
def neo4j_uri() -> Iterator[str]:
    """The Neo4j to use: $IPALM_TEST_NEO4J_URI, or a server started for this run."""
    uri = os.environ.get("IPALM_TEST_NEO4J_URI")
    if uri:
        yield uri
        return
    sys.path.insert(0, str(ROOT / "tools" / "neo4j"))
    import neo4j_server

    # The test server limits the JIT to C1 so that it starts fast; a deployed server runs
    # the full JIT, which is what this measures.
    os.environ.setdefault("IPALM_NEO4J_JAVA_OPTS", "-XX:TieredStopAtLevel=4")

    with tempfile.TemporaryDirectory() as data_dir:
        info = neo4j_server.start(Path(data_dir) / "db")
        try:
            yield info.uri
        finally:
            neo4j_server.stop(Path(data_dir) / "db")


def percentile(values: list[float], q: float) -> float:
    """The q-quantile (0..1) of values, by linear interpolation (of one value: that value)."""
    if len(values) == 1:
        return values[0]
    return statistics.quantiles(values, n=100, method="inclusive")[round(q * 100) - 1]


def items(n: int, seed: int) -> list[UploadItem]:
    """N sample documents over 100 object instances, with their files."""
    docs = [legacy_shaped_document(i, object_count=100, seed=seed) for i in range(n)]
    return [UploadItem(d, sample_files(d)) for d in docs]


def timed_writes(store: GraphStore, batch: list[UploadItem], size: int) -> float:
    """Seconds to write ``batch`` in transactions of ``size`` documents."""
    start = time.perf_counter()
    for i in range(0, len(batch), size):
        results = store.write_measurements(batch[i : i + size], "bench")
        assert all(r.created for r in results)
    return time.perf_counter() - start


def timed_reads(read: Callable[[], int], repeats: int) -> list[float]:
    """Milliseconds of each of ``repeats`` calls of ``read`` (after 5 warm-up calls)."""
    for _ in range(5):
        read()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        assert read() == 50
        times.append((time.perf_counter() - start) * 1000)
    return times


def run(store: GraphStore, n: int, batch_size: int, repeats: int) -> None:
    """Run the benchmark on one (empty, set-up) store and print its figures."""
    store.create_user("bench", "bench@example.org", "bench")
    single = items(min(n, 500), seed=1)
    seconds = timed_writes(store, single, 1)
    print(
        f"  write, 1 document per transaction : {len(single) / seconds:8.0f} documents/s"
        f" ({len(single)} documents, {seconds:.2f} s)"
    )
    batched = items(n, seed=2)
    seconds = timed_writes(store, batched, batch_size)
    print(
        f"  write, {batch_size} documents per transaction: {n / seconds:8.0f} documents/s"
        f" ({n} documents, {seconds:.2f} s)"
    )
    ids = [m.id for m in store.list_measurements(first=500).items]
    rng = random.Random(0)
    cursors: list[str | None] = [None]
    page = store.list_measurements(first=50)
    while page.has_next_page and len(cursors) < 40:
        cursors.append(page.end_cursor)
        page = store.list_measurements(first=50, after=page.end_cursor)
    cursors = [
        c
        for c in cursors
        if c is not None and len(store.list_measurements(first=50, after=c).items) == 50
    ] or [None]

    def read_page() -> int:
        return len(store.list_measurements(first=50, after=rng.choice(cursors)).items)

    def read_ids() -> int:
        return len(store.get_measurements(rng.sample(ids, 50)))

    for name, read in (
        ("page of 50 (list_measurements)", read_page),
        ("50 by id (get_measurements)   ", read_ids),
    ):
        store.round_trips = 0
        times = timed_reads(read, repeats)
        trips = store.round_trips / (repeats + 5)
        print(
            f"  read {name}: p50 {percentile(times, 0.5):6.2f} ms,"
            f" p95 {percentile(times, 0.95):6.2f} ms ({repeats} reads,"
            f" {trips:.0f} round trips each)"
        )
    counts = store.counts()
    print(
        f"  stored: {counts['measurements']} measurements, {counts['objectInstances']} objects,"
        f" {counts['sensorOutputs']} sensor outputs, {counts['estimates']} estimates"
    )


def main() -> None:
    """Parse arguments and run the benchmark on each backend asked for."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("-n", type=int, default=2000, help="documents written in batches")
    parser.add_argument("--batch", type=int, default=100, help="documents per transaction")
    parser.add_argument("--repeats", type=int, default=200, help="timed page reads")
    parser.add_argument("--backends", default="sqlite,neo4j")
    args = parser.parse_args()
    print(
        f"store_ingest: {args.n} documents shaped like shared/data/legacy/, 100 objects,"
        f" on {os.cpu_count()} cores"
    )
    for backend in args.backends.split(","):
        print(f"\n{backend}:")
        with tempfile.TemporaryDirectory() as tmp:
            if backend == "sqlite":
                store = open_store(f"sqlite:///{tmp}/bench.db", f"{tmp}/files")
                store.setup()
                run(store, args.n, args.batch, args.repeats)
                store.close()
            else:
                from ipalm.graph.neo4j import Neo4jStore

                with neo4j_uri() as uri:
                    neo = Neo4jStore(uri, FileStore(f"{tmp}/files"))
                    neo.drop_everything()
                    neo.setup()
                    run(neo, args.n, args.batch, args.repeats)
                    neo.drop_everything()
                    neo.close()


if __name__ == "__main__":
    main()
