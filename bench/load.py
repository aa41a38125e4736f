"""Load test: N concurrent clients for T seconds against ``ipalm serve`` on 127.0.0.1.

Each client (its own keep-alive connection) loops until the time is up or the request budget
is spent, mixing uploads (``uploadMeasurement`` of one 2022-shaped document, with its files as
a multipart request when it has any), page reads (a page of 20 measurements with their
estimates, object and setup) and prior lookups (``prior(category, property)``). It prints the
throughput, p50/p95/p99 latency per operation and the error counts, then checks that the store
holds exactly the uploads it acknowledged (plus the preloaded ones); the exit status is 1 when
there was an unexpected error or the check failed.

    python bench/load.py [--clients 32] [--seconds 60] [--warmup 10] [--backend sqlite|neo4j]
    python bench/load.py --server http://127.0.0.1:8000 --token ipalm_...

Without ``--server`` it fills a fresh store (SQLite in a temporary directory, or the Neo4j of
``--neo4j-uri``/IPALM_TEST_NEO4J_URI, whose data is DELETED) with 40 documents and starts
``ipalm serve`` on it. Retryable answers (``ipalm.client.is_retryable``) are counted apart
and retried, as the client and the uploader do.

The clients first run for ``--warmup`` seconds (default 10) whose latencies are not counted:
a freshly started server compiles each query on first use (Neo4j's Cypher planner takes up
to 3 s for the first requests), which a long-running service has long done. Everything else
counts from the start: errors, the request budget, and the uploads the count check expects.

The clients are aiohttp sessions: client and server share the same cores, and httpx spent
1.5 ms of CPU per request (aiohttp: 0.3 ms), a sixth of the machine taken from the server.
The server runs one worker process per core by default (``--workers``).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import random
import statistics
import sys
import tempfile
import time
from collections import defaultdict
from collections.abc import Callable
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import aiohttp

# tests/samples.py generates the upload documents; the repository root is not on sys.path
# when this script runs as bench/<name>.py.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from ipalm.client import is_retryable
from ipalm.graph import open_store
from ipalm.schema import auth
from ipalm.server.launch import serve, stored_upload_ids
from tests.samples import legacy_shaped_document, sample_files

UPLOAD = (
    "mutation U($document: JSONObject!, $files: [FileInput!]) {"
    " uploadMeasurement(document: $document, files: $files) { accepted created uploadId } }"
)
PAGE = (
    "query P($category: String) { measurements(first: 20, filter: {category: $category}) {"
    " totalCount edges { node { id uploadId objectInstance { commonName category { name } }"
    " setup { elements { type name } } estimates { property { name } method } } } } }"
)
PRIOR = (
    "query Q($category: String!, $property: String!) {"
    " prior(category: $category, property: $property) { median instanceCount } }"
)
CATEGORIES = ("mug", "banana", "box", "sponge")
PROPERTIES = ("density", "elasticity", "material", "mass")
PRELOADED = 40


@dataclass
class Stats:
    """Latencies and outcomes of every request."""

    latencies: dict[str, list[float]] = field(default_factory=lambda: defaultdict(list))
    #: Latencies of requests started before this ``time.monotonic()`` are not recorded.
    measure_from: float = float("-inf")
    retryable: dict[str, int] = field(default_factory=lambda: defaultdict(int))
    unexpected: list[str] = field(default_factory=list)
    acknowledged: set[str] = field(default_factory=set)
    unknown: set[str] = field(default_factory=set)
    requests: int = 0


def percentile(values: list[float], q: float) -> float:
    """The q-th percentile (0-100) of ``values``, by the nearest-rank method."""
    ordered = sorted(values)
    rank = max(1, round(q / 100 * len(ordered)))
    return ordered[min(rank, len(ordered)) - 1]


async def request(
    session: aiohttp.ClientSession,
    op: str,
    stats: Stats,
    body: Callable[[], bytes | aiohttp.FormData],
    content_type: str | None = "application/json",
) -> dict[str, Any] | None:
    """POST /graphql with ``body()`` (rebuilt for a retry); time it, classify the answer; the
    response body if it succeeded."""
    headers = {"Content-Type": content_type} if content_type else {}
    for attempt in range(10):
        stats.requests += 1
        started = time.monotonic()
        try:
            async with session.post("/graphql", data=body(), headers=headers) as response:
                status = response.status
                text = await response.read()
        except (aiohttp.ClientError, TimeoutError) as exc:
            stats.unexpected.append(f"{op}: {type(exc).__name__}: {exc}")
            return None
        if started >= stats.measure_from:
            stats.latencies[op].append(time.monotonic() - started)
        try:
            answer: dict[str, Any] = json.loads(text)
        except ValueError:
            stats.unexpected.append(f"{op}: HTTP {status}, not JSON")
            return None
        codes = {e.get("extensions", {}).get("code") for e in answer.get("errors") or []}
        if status == 200 and not codes:
            return answer
        if is_retryable(status, codes):
            stats.retryable[op] += 1
            await asyncio.sleep(min(2.0, 0.05 * 2**attempt))
            continue
        stats.unexpected.append(f"{op}: HTTP {status} {json.dumps(answer)[:300]}")
        return None
    stats.unexpected.append(f"{op}: still retryable after 10 attempts")
    return None


def query_body(query: str, variables: dict[str, Any]) -> Callable[[], bytes]:
    """A JSON GraphQL request, encoded once."""
    encoded = json.dumps({"query": query, "variables": variables}).encode()
    return lambda: encoded


async def upload(session: aiohttp.ClientSession, doc: dict[str, Any], stats: Stats) -> None:
    """Upload one document (multipart when it has files); record its acknowledgement."""
    files = sample_files(doc)
    variables = {"document": doc, "files": [{"name": n, "file": None} for n in files]}
    operations = json.dumps({"query": UPLOAD, "variables": variables})
    stats.unknown.add(doc["upload_id"])
    if files:
        mapping = json.dumps({str(i): [f"variables.files.{i}.file"] for i in range(len(files))})

        def multipart() -> aiohttp.FormData:
            form = aiohttp.FormData()
            form.add_field("operations", operations)
            form.add_field("map", mapping)
            for i, (name, data) in enumerate(files.items()):
                form.add_field(str(i), data, filename=name, content_type="application/octet-stream")
            return form

        answer = await request(session, "upload", stats, multipart, content_type=None)
    else:
        answer = await request(session, "upload", stats, lambda: operations.encode())
    if answer is not None and answer["data"]["uploadMeasurement"]["accepted"]:
        stats.acknowledged.add(doc["upload_id"])
        stats.unknown.discard(doc["upload_id"])


async def run_client(
    number: int, base: str, token: str, deadline: float, budget: int, seed: int, stats: Stats
) -> None:
    """One client's loop: 30% uploads, 40% page reads, 30% prior lookups."""
    rng = random.Random(f"{seed}:{number}")
    headers = {"Authorization": f"Bearer {token}", "GraphQL-Require-Preflight": "1"}
    timeout = aiohttp.ClientTimeout(total=60)
    # One connection per client, kept alive: each client waits for its answer before asking again.
    connector = aiohttp.TCPConnector(limit=1)
    async with aiohttp.ClientSession(
        base, headers=headers, timeout=timeout, connector=connector
    ) as session:
        n = 0
        while time.monotonic() < deadline and stats.requests < budget:
            pick = rng.random()
            if pick < 0.3:
                doc = legacy_shaped_document(n, object_count=50, seed=seed * 1000 + number)
                doc["upload_id"] = f"load-{seed}-{number}-{n}"
                n += 1
                await upload(session, doc, stats)
            elif pick < 0.7:
                variables = {"category": rng.choice((*CATEGORIES, None))}
                await request(session, "page", stats, query_body(PAGE, variables))
            else:
                variables = {"category": rng.choice(CATEGORIES), "property": rng.choice(PROPERTIES)}
                await request(session, "prior", stats, query_body(PRIOR, variables))


def report(stats: Stats, elapsed: float, clients: int, warmup: float) -> None:
    """Print throughput, latency percentiles and error counts (of the measured time)."""
    total = sum(len(v) for v in stats.latencies.values())
    print(
        f"{clients} clients, {elapsed:.1f} s after {warmup:g} s of warm-up, {total} requests,"
        f" {total / elapsed:.1f} req/s"
    )
    print(
        f"{'operation':<10}{'count':>8}{'req/s':>9}{'p50 ms':>9}{'p95 ms':>9}{'p99 ms':>9}"
        f"{'max ms':>9}{'retried':>9}"
    )
    for op in ("upload", "page", "prior"):
        values = stats.latencies.get(op) or [float("nan")]
        print(
            f"{op:<10}{len(stats.latencies.get(op, [])):>8}"
            f"{len(stats.latencies.get(op, [])) / elapsed:>9.1f}"
            f"{statistics.median(values) * 1e3:>9.1f}{percentile(values, 95) * 1e3:>9.1f}"
            f"{percentile(values, 99) * 1e3:>9.1f}{max(values) * 1e3:>9.1f}"
            f"{stats.retryable.get(op, 0):>9}"
        )
    print(f"unexpected errors: {len(stats.unexpected)}")
    for line in stats.unexpected[:10]:
        print(f"  {line}")


def main() -> int:
    """Run the load test; 0 when there was no unexpected error and the count check passed."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--clients", type=int, default=32)
    parser.add_argument("--seconds", type=float, default=60.0, help="measured time")
    parser.add_argument(
        "--warmup", type=float, default=10.0, help="seconds of load before the measured time"
    )
    parser.add_argument("--max-requests", type=int, default=200_000, help="request budget")
    parser.add_argument("--backend", choices=("sqlite", "neo4j"), default="sqlite")
    parser.add_argument("--neo4j-uri", default=os.environ.get("IPALM_TEST_NEO4J_URI"))
    parser.add_argument("--server", help="a running server (default: start one)")
    parser.add_argument(
        "--workers",
        type=int,
        default=os.cpu_count() or 1,
        help="server processes when starting one (ipalm serve --workers; default: one per core)",
    )
    parser.add_argument("--token", default=os.environ.get("IPALM_TOKEN"), help="for --server")
    parser.add_argument("--owner", help="the token's username, for --server's count check")
    parser.add_argument("--seed", type=int, default=int(time.time()) % 100_000)
    args = parser.parse_args()
    with ExitStack() as stack:
        preloaded: set[str] = set()
        if args.server:
            if not (args.token and args.owner):
                parser.error("--server needs --token (or $IPALM_TOKEN) and --owner")
            base, token, owner = args.server.rstrip("/"), args.token, args.owner
            preloaded = set(stored_upload_ids(base, token, owner))
        else:
            tmp = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="ipalm-load-")))
            if args.backend == "sqlite":
                store = open_store(f"sqlite:///{tmp}/ipalm.db", str(tmp / "files"))
            else:
                if not args.neo4j_uri:
                    parser.error("--backend neo4j needs --neo4j-uri or $IPALM_TEST_NEO4J_URI")
                from ipalm.graph.files import FileStore
                from ipalm.graph.neo4j import Neo4jStore

                store = Neo4jStore(args.neo4j_uri, FileStore(tmp / "files"))
                store.drop_everything()
            stack.callback(store.close)
            store.setup()
            owner = "loadtest"
            store.create_user(owner, "load@example.org", "bench")
            token = auth.new_token()
            store.create_token(owner, auth.token_hash(token), "load")
            for i in range(PRELOADED):
                doc = legacy_shaped_document(i, object_count=50, seed=args.seed)
                store.write_measurement(doc, owner, sample_files(doc))
                preloaded.add(doc["upload_id"])
            base = stack.enter_context(serve(store.url, store.files.root, workers=args.workers))
        started = time.monotonic() + args.warmup
        stats = Stats(measure_from=started)
        deadline = started + args.seconds

        async def everyone() -> None:
            await asyncio.gather(
                *(
                    run_client(n, base, token, deadline, args.max_requests, args.seed, stats)
                    for n in range(args.clients)
                )
            )

        asyncio.run(everyone())
        elapsed = time.monotonic() - started
        report(stats, elapsed, args.clients, args.warmup)
        stored = stored_upload_ids(base, token, owner)
        expected = preloaded | stats.acknowledged
        duplicates = len(stored) - len(set(stored))
        missing = expected - set(stored)
        extra = set(stored) - expected - stats.unknown
        ok = not duplicates and not missing and not extra
        print(
            f"count check: stored {len(stored)}, acknowledged {len(stats.acknowledged)}"
            f" + preloaded {len(preloaded)}; missing {len(missing)}, duplicates {duplicates},"
            f" unacknowledged but stored {len(set(stored) & stats.unknown)}, unexplained"
            f" {len(extra)}: {'PASS' if ok else 'FAIL'}"
        )
        return 0 if ok and not stats.unexpected else 1


if __name__ == "__main__":
    sys.exit(main())
