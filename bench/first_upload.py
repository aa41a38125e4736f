"""Time the first uploads after ``ipalm serve`` starts, a fresh server process each repeat.

Fills a store once (N measurements shaped like the 2022 uploads), then, for each repeat,
starts ``ipalm serve`` on it, waits until it answers ``/healthz`` (its start-up, the store's
warm-up included, is timed too), and sends ``uploadMeasurement`` of one new document (a
multipart request with its files, as ``bench/http_api.py`` (d)), then 4 more; then stops the
server. The repeats cycle through the four kinds of document (cat-vision with an image,
mat-sound with a recording, density, elasticity with 3 x 183 samples), so the first upload
of a process is of each shape in turn. On Neo4j each repeat runs twice: with the Neo4j
server's query plans as the previous process left them (a restart of ipalm alone), and with
its plan cache cleared first (``db.clearQueryCaches()``: as after a restart of Neo4j).

    python bench/first_upload.py [-n 500] [--repeats 8] [--backends neo4j,sqlite]

Neo4j: the server named by IPALM_TEST_NEO4J_URI (its data is deleted!), else one started with
tools/neo4j (see bench/store_ingest.py).
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import http_api as _http  # a sibling script: bench/ is sys.path[0] when this one runs
import store_ingest as _ingest

from ipalm.graph.files import FileStore
from ipalm.server.launch import serve
from tests.samples import KINDS, legacy_shaped_document

TARGET_MS = 100.0
"""The first Neo4j upload after start: at most (ms)."""


percentile = _ingest.percentile


def uploads_after_start(
    url: str, files_dir: str, token: str, docs: list[dict[str, Any]]
) -> tuple[float, list[float]]:
    """Start a server, upload ``docs`` one by one; (seconds to start, ms of each upload)."""
    started = time.perf_counter()
    with serve(url, Path(files_dir)) as base:
        start_s = time.perf_counter() - started
        times = []
        with httpx.Client(base_url=base, timeout=120.0) as client:
            for doc in docs:
                req = _http.upload_request(client, token, doc)
                t0 = time.perf_counter()
                response = client.send(req)
                times.append((time.perf_counter() - t0) * 1000)
                _http.check_written([_http.data_of(response)["uploadMeasurement"]], 1)
    return start_s, times


def run(backend: str, n: int, repeats: int) -> None:
    """Fill a store of ``backend``, then time the first uploads of ``repeats`` server starts."""
    with tempfile.TemporaryDirectory() as tmp, contextlib.ExitStack() as stack:
        files_dir = f"{tmp}/files"
        neo = None
        if backend == "sqlite":
            url = f"sqlite:///{tmp}/bench.db"
        else:
            from ipalm.graph.neo4j import Neo4jStore

            url = stack.enter_context(_ingest.neo4j_uri())
            neo = Neo4jStore(url, FileStore(files_dir))
            neo.drop_everything()
            stack.callback(neo.close)
            stack.callback(neo.drop_everything)
        token = _http.fill(url, files_dir, n)
        print(f"\n{backend}: {n} measurements stored; {repeats} server starts")
        modes = [("plans kept", False)]
        if neo is not None:
            modes.append(("plan cache cleared", True))
        index = 0
        results: dict[str, tuple[list[float], list[float], list[float]]] = {
            m: ([], [], []) for m, _ in modes
        }
        for repeat in range(repeats):
            for mode, clear in modes:
                if clear and neo is not None:
                    with neo._driver.session(database=neo.database) as session:
                        session.run("CALL db.clearQueryCaches()").consume()
                kind = KINDS[repeat % len(KINDS)]
                docs = []
                for _ in range(5):
                    docs.append(legacy_shaped_document(10**6 + index, seed=11, kind=kind))
                    index += 1
                start_s, times = uploads_after_start(url, files_dir, token, docs)
                starts, firsts, laters = results[mode]
                starts.append(start_s)
                firsts.append(times[0])
                laters.extend(times[1:])
                print(
                    f"  {mode:<19} {kind:<10} start {start_s:5.1f} s  first upload"
                    f" {times[0]:7.1f} ms  next {' '.join(f'{t:.0f}' for t in times[1:])} ms"
                )
        for mode, _ in modes:
            starts, firsts, laters = results[mode]
            met = "ok" if max(firsts) <= TARGET_MS else "MISSED"
            print(
                f"  {backend} {mode}: first upload p50 {percentile(firsts, 0.5):.1f} ms,"
                f" max {max(firsts):.1f} ms (target <= {TARGET_MS:.0f} ms: {met});"
                f" the next 4 p50 {percentile(laters, 0.5):.1f} ms;"
                f" start p50 {percentile(starts, 0.5):.1f} s"
            )


def main() -> None:
    """Parse arguments and run the benchmark on each backend asked for."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("-n", type=int, default=500, help="measurements in the store")
    parser.add_argument("--repeats", type=int, default=8, help="server starts per mode")
    parser.add_argument("--backends", default="neo4j,sqlite")
    args = parser.parse_args()
    for backend in args.backends.split(","):
        run(backend, args.n, args.repeats)


if __name__ == "__main__":
    main()
