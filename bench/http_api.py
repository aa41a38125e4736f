"""Time the GraphQL service over HTTP, on a store of N measurements shaped like the 2022 uploads.

Fills a fresh store in-process, starts ``ipalm serve`` on it and, with one keep-alive client,
times (after 20 warm-up requests each): (a) ``{ __typename }``; (b) a page of 50 measurements
with estimates, setup, object, poses and sensor outputs (no raw values); (c) one elasticity
measurement by id with its raw series (3 x 183 samples); (d) ``uploadMeasurement`` of one
document, with its files as a multipart request; (e) ``uploadMeasurements`` of 50 documents.
(a) to (e) run with the GraphQL response cache off, so every read reaches the store; then (f)
repeats the pages of (b) on a server with the cache on (the default): each page once (a miss,
kept), then the same pages again, answered from memory (every response's ``X-Ipalm-Cache``
header is checked).
For (b) and (c) the store call behind them is timed alone too, in this process, and printed
beside the request (the GraphQL layer's share). Latencies are of the request alone
(client-side checks are not timed); rates are requests or documents over the summed
latencies.

    python bench/http_api.py [-n 2000] [--backends sqlite,neo4j]

Neo4j: the server named by IPALM_TEST_NEO4J_URI (its data is deleted!), else one started with
tools/neo4j (see bench/store_ingest.py).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import random
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx

# tests/samples.py generates the upload documents; the repository root is not on sys.path
# when this script runs as bench/<name>.py.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import store_ingest as _ingest  # a sibling script: bench/ is sys.path[0] when this one runs

from ipalm.graph import open_store
from ipalm.graph.files import FileStore
from ipalm.graph.globalids import expect_global_id
from ipalm.graph.store import GraphStore, UploadItem
from ipalm.schema import auth
from ipalm.server.launch import serve
from tests.samples import legacy_shaped_document, sample_files

neo4j_uri = _ingest.neo4j_uri
percentile = _ingest.percentile

WARMUP = 20
BASELINE_2022 = {"b": "352 ms", "c": "19 ms", "d": "6.5/s"}
TARGETS_SQLITE = {"b": 35.0, "c": 5.0, "d": 150.0, "e": 1000.0}
"""(b), (c): p50 at most (ms); (d), (e): at least (documents/s). Neo4j: half as fast."""

WALK = """query($after: String) { measurements(first: 50, after: $after) {
  pageInfo { hasNextPage endCursor } edges { node { id method } } } }"""
PAGE = """query($after: String) { measurements(first: 50, after: $after) {
  edges { cursor node { id uploadId method
    objectInstance { id commonName datasetId category { name } }
    setup { elements { type name } }
    objectPose { translation rotation } gripperPose { translation rotation }
    estimates { __typename property { name }
      ... on ContinuousEstimate { elements { name mean std unit } }
      ... on CategoricalEstimate { probabilities { label p } } }
    sensorOutputs { sensor { name } quantity length file { url } } } } } }"""
ONE = """query($id: ID!) { measurement(id: $id) { id uploadId method
  estimates { property { name } ... on ContinuousEstimate { elements { name mean std unit } } }
  sensorOutputs { sensor { name } quantity unit values } } }"""
UPLOAD = """mutation($document: JSONObject!, $files: [FileInput!]) {
  uploadMeasurement(document: $document, files: $files) {
    accepted created uploadId errors { path message } measurementId } }"""
BATCH = """mutation($uploads: [UploadInput!]!) { uploadMeasurements(uploads: $uploads) {
  accepted created uploadId errors { path message } measurementId } }"""


def fill(url: str, files_dir: str, n: int) -> str:
    """Set up the store, write n sample documents (batches of 100); a token of user "bench"."""
    store = open_store(url, files_dir)
    try:
        store.setup()
        store.create_user("bench", "bench@example.org", "bench")
        token = auth.new_token()
        store.create_token("bench", auth.token_hash(token), "bench")
        docs = [legacy_shaped_document(i, object_count=100, seed=0) for i in range(n)]
        for start in range(0, n, 100):
            batch = [UploadItem(d, sample_files(d)) for d in docs[start : start + 100]]
            assert all(r.created for r in store.write_measurements(batch, "bench"))
    finally:
        store.close()
    return token


def request(
    client: httpx.Client,
    query: str,
    variables: dict[str, Any],
    token: str | None = None,
    files: dict[str, tuple[str, bytes]] | None = None,
) -> httpx.Request:
    """A GraphQL POST; ``files`` maps variable paths to (name, bytes): a multipart request."""
    headers = {"Authorization": f"Bearer {token}"} if token else {}
    operations = {"query": query, "variables": variables}
    if not files:
        return client.build_request("POST", "/graphql", headers=headers, json=operations)
    mapping = {str(i): [path] for i, path in enumerate(files)}
    parts = {
        str(i): (name, data, "application/octet-stream")
        for i, (name, data) in enumerate(files.values())
    }
    form = {"operations": json.dumps(operations), "map": json.dumps(mapping)}
    headers["GraphQL-Require-Preflight"] = "1"  # the server's CSRF check on multipart requests
    return client.build_request("POST", "/graphql", headers=headers, data=form, files=parts)


def upload_request(client: httpx.Client, token: str, doc: dict[str, Any]) -> httpx.Request:
    """``uploadMeasurement`` of one document with the files it refers to."""
    files = sample_files(doc)
    variables = {"document": doc, "files": [{"name": name, "file": None} for name in files]}
    parts = {f"variables.files.{i}.file": item for i, item in enumerate(files.items())}
    return request(client, UPLOAD, variables, token, parts)


def data_of(response: httpx.Response) -> dict[str, Any]:
    """The data of a response that must have succeeded."""
    body = response.json()
    assert response.status_code == 200 and "errors" not in body, body
    data: dict[str, Any] = body["data"]
    return data


def check_written(results: list[dict[str, Any]], count: int) -> None:
    """Assert that ``count`` documents were accepted and newly written."""
    assert len(results) == count, results
    assert all(r["accepted"] and r["created"] and not r["errors"] for r in results), results


def timed(
    client: httpx.Client,
    requests: list[httpx.Request],
    check: Callable[[dict[str, Any]], None],
) -> list[float]:
    """Milliseconds of each request after the first WARMUP (every response is checked)."""
    times = []
    for i, req in enumerate(requests):
        start = time.perf_counter()
        response = client.send(req)
        elapsed = (time.perf_counter() - start) * 1000
        check(data_of(response))
        if i >= WARMUP:
            times.append(elapsed)
    return times


def report(
    label: str,
    times: list[float],
    trivial: float,
    target: float | None = None,
    docs_per_request: int = 0,
) -> None:
    """Print one figure: p50, p95, ratio to the trivial p50, rate, target and 2022 baseline.

    The target is a p50 in ms at most, or (for uploads) documents/s at least.
    """
    p50 = percentile(times, 0.5)
    rate = max(docs_per_request, 1) * len(times) / (sum(times) / 1000)
    ratio = f"({p50 / trivial:.1f} x trivial)"
    line = f"  {label:<37} p50 {p50:6.1f} ms  p95 {percentile(times, 0.95):6.1f} ms  {ratio:>18}"
    line += f"  {rate:6.0f} {'documents/s' if docs_per_request else 'requests/s '}"
    if target is not None:
        met = rate >= target if docs_per_request else p50 <= target
        wanted = f">= {target:.0f}/s" if docs_per_request else f"<= {target:.0f} ms"
        line += f"  target {wanted:<9} {'ok' if met else 'MISSED'}"
    if label[1] in BASELINE_2022:
        line += f"  (2022: {BASELINE_2022[label[1]]})"
    print(line.rstrip())


def store_call_ms(call: Callable[[], Any], repeats: int = 100) -> float:
    """The median milliseconds of ``call`` (a store read, in this process), after 5 warm-ups."""
    times = []
    for i in range(repeats + 5):
        start = time.perf_counter()
        call()
        if i >= 5:
            times.append((time.perf_counter() - start) * 1000)
    return percentile(times, 0.5)


def share(label: str, request_p50: float, store_p50: float) -> None:
    """Print the store call's own time beside the request's, so the GraphQL layer's share shows."""
    print(
        f"      {label}: the store call alone {store_p50:.1f} ms,"
        f" {request_p50 / store_p50:.1f} x of it for the request"
    )


def measure(base: str, token: str, factor: float, store: GraphStore) -> float:
    """Time (a) to (e) against the service at ``base``; target times are ``factor`` x SQLite's.
    Returns the p50 of (b).

    ``store`` (the same store, opened in this process) times the store calls behind (b) and
    (c) alone."""
    rng = random.Random(0)
    targets = {k: v * factor if k in "bc" else v / factor for k, v in TARGETS_SQLITE.items()}
    with httpx.Client(base_url=base, timeout=120.0) as client:
        trivial = timed(
            client,
            [request(client, "{ __typename }", {}) for _ in range(WARMUP + 500)],
            lambda d: None,
        )
        p50 = percentile(trivial, 0.5)
        report("(a) { __typename }", trivial, p50)

        cursors: list[str | None] = [None]  # the `after` of every full page
        elasticity: list[str] = []
        while True:
            page = data_of(client.send(request(client, WALK, {"after": cursors[-1]})))
            page = page["measurements"]
            nodes = [e["node"] for e in page["edges"]]
            elasticity += [n["id"] for n in nodes if n["method"] == "elasticity"]
            if len(nodes) < 50:
                cursors.pop()
            if not page["pageInfo"]["hasNextPage"]:
                break
            cursors.append(page["pageInfo"]["endCursor"])
        assert cursors and elasticity, "too few measurements"

        def full_page(data: dict[str, Any]) -> None:
            assert len(data["measurements"]["edges"]) == 50

        pages = [request(client, PAGE, {"after": rng.choice(cursors)}) for _ in range(WARMUP + 200)]
        page_times = timed(client, pages, full_page)
        page_p50 = percentile(page_times, 0.5)
        report("(b) page of 50 measurements", page_times, p50, targets["b"])
        share(
            "(b)",
            percentile(page_times, 0.5),
            store_call_ms(
                lambda: store.list_measurements(None, 50, rng.choice(cursors), "created", False)
            ),
        )

        def raw_series(data: dict[str, Any]) -> None:
            outputs = data["measurement"]["sensorOutputs"]
            assert [len(o["values"]) for o in outputs] == [183] * 3, outputs

        ones = [request(client, ONE, {"id": rng.choice(elasticity)}) for _ in range(WARMUP + 500)]
        times = timed(client, ones, raw_series)
        report("(c) one measurement with raw values", times, p50, targets["c"])
        raw_ids = [expect_global_id(g, "Measurement") for g in elasticity]
        share(
            "(c)",
            percentile(times, 0.5),
            store_call_ms(lambda: store.get_measurements([rng.choice(raw_ids)])),
        )

        docs = [legacy_shaped_document(i, seed=7) for i in range(WARMUP + 300)]
        uploads = [upload_request(client, token, d) for d in docs]
        times = timed(client, uploads, lambda d: check_written([d["uploadMeasurement"]], 1))
        report("(d) uploadMeasurement, 1 document", times, p50, targets["d"], 1)

        plain = (legacy_shaped_document(i, seed=8) for i in range(10**6))
        no_files = (d for d in plain if not sample_files(d))  # density and elasticity
        batches = [
            request(
                client, BATCH, {"uploads": [{"document": next(no_files)} for _ in range(50)]}, token
            )
            for _ in range(WARMUP + 20)
        ]
        times = timed(client, batches, lambda d: check_written(d["uploadMeasurements"], 50))
        report("(e) uploadMeasurements, 50 documents", times, p50, targets["e"], 50)
    return page_p50


def measure_cached(base: str, uncached_page_p50: float, rounds: int = 20) -> None:
    """Time (f): the pages of (b), first each once (misses, kept), then ``rounds`` times each
    from the response cache; print both beside (b)'s uncached p50."""
    with httpx.Client(base_url=base, timeout=120.0) as client:
        cursors: list[str | None] = [None]
        while True:
            page = data_of(client.send(request(client, WALK, {"after": cursors[-1]})))
            info = page["measurements"]["pageInfo"]
            if not info["hasNextPage"]:
                break
            cursors.append(info["endCursor"])

        def send(after: str | None, expected: str) -> float:
            req = request(client, PAGE, {"after": after})
            start = time.perf_counter()
            response = client.send(req)
            elapsed = (time.perf_counter() - start) * 1000
            assert response.headers.get("x-ipalm-cache") == expected, response.headers
            assert len(data_of(response)["measurements"]["edges"]) >= 1
            return elapsed

        misses = [send(after, "miss") for after in cursors]
        hits = [send(after, "hit") for _ in range(rounds) for after in cursors]
        miss_p50, hit_p50 = percentile(misses, 0.5), percentile(hits, 0.5)
        print(
            f"  (f) the pages of (b), response cache on: first read (miss) p50 {miss_p50:6.1f} ms,"
            f" repeated (hit) p50 {hit_p50:5.2f} ms  p95 {percentile(hits, 0.95):5.2f} ms"
            f"  ({uncached_page_p50 / hit_p50:.0f} x faster than (b) uncached,"
            f" {len(cursors)} pages x {rounds})"
        )


def run(backend: str, n: int) -> None:
    """Fill a fresh store of ``backend``, serve it, time it and print the figures."""
    with tempfile.TemporaryDirectory() as tmp, contextlib.ExitStack() as stack:
        files_dir = f"{tmp}/files"
        if backend == "sqlite":
            url = f"sqlite:///{tmp}/bench.db"
        else:
            from ipalm.graph.neo4j import Neo4jStore

            url = stack.enter_context(neo4j_uri())
            neo = Neo4jStore(url, FileStore(files_dir))
            neo.drop_everything()
            stack.callback(neo.close)
            stack.callback(neo.drop_everything)
        start = time.perf_counter()
        token = fill(url, files_dir, n)
        print(f"\n{backend}: {n} measurements written in {time.perf_counter() - start:.1f} s")
        reader = open_store(url, files_dir)
        stack.callback(reader.close)
        os.environ["IPALM_RESPONSE_CACHE_BYTES"] = "0"
        try:
            with serve(url, Path(files_dir)) as base:
                page_p50 = measure(base, token, 1.0 if backend == "sqlite" else 2.0, reader)
        finally:
            del os.environ["IPALM_RESPONSE_CACHE_BYTES"]
        with serve(url, Path(files_dir)) as base:
            measure_cached(base, page_p50)


def main() -> None:
    """Parse arguments and run the benchmark on each backend asked for."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("-n", type=int, default=2000, help="measurements in the store")
    parser.add_argument("--backends", default="sqlite,neo4j")
    args = parser.parse_args()
    print(
        f"http: ipalm serve over {args.n} measurements shaped like the 2022 uploads,"
        f" one keep-alive client, on {os.cpu_count()} cores"
    )
    for backend in args.backends.split(","):
        run(backend, args.n)


if __name__ == "__main__":
    main()
