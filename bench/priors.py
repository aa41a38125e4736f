"""Time the priors: the statistics update of each upload, prior lookups over HTTP, cached reads.

On a fresh store of each backend, with mass estimates of objects of one category (``mug``,
objects ``maker=bench, common_name=mug i``, one scale, 5 % std):

(a) The per-upload update: fill the category with ``--small`` measurements (over 100
    instances), then time ``--uploads`` single uploads (``store.write_measurement``, one mass
    estimate of an existing instance each) and, inside them, the store's in-transaction
    statistics update (the backend's ``_apply_evidence``, wrapped with a timer). Then grow the
    category to ``--large`` measurements (batches of 500 documents, over 1,000 instances) and time
    again. Prints both medians and their ratio (target: at most 1.2: the update does not grow
    with the category).
(b) ``prior(category: "mug", property: "mass")`` over HTTP (the query ``ipalm.client`` sends,
    with every field) against ``ipalm serve`` on the same store, p50 against the p50 of
    ``{ __typename }`` (requests interleaved, one keep-alive client; target ratio at most 1.3),
    at both sizes, with the instance counts; also ``priorUpdated``, the client's cheap check.
(c) ``Client.prior`` answered from the client's cache: the median of ``--cache-calls`` calls
    (target at most 50 us).

    python bench/priors.py [--quick] [--backends sqlite,neo4j] [--small 1000] [--large 100000]

``--quick``: 10,000 measurements at the large size, 300 uploads and 200 requests per figure.
Neo4j: the server named by IPALM_TEST_NEO4J_URI (its data is deleted!), else one started with
tools/neo4j (see bench/store_ingest.py).
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import statistics
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import store_ingest as _ingest  # a sibling script: bench/ is sys.path[0] when this one runs

from ipalm.client import PRIOR_QUERY, PRIOR_UPDATED_QUERY, Client
from ipalm.graph import open_store
from ipalm.graph.files import FileStore
from ipalm.graph.store import GraphStore, UploadItem
from ipalm.server.launch import serve

neo4j_uri = _ingest.neo4j_uri
percentile = _ingest.percentile

CATEGORY = "mug"
BATCH = 500
WARMUP = 20
SMALL_INSTANCES = 100
LARGE_INSTANCES = 1000
TARGET_UPDATE_RATIO = 1.2
TARGET_LOOKUP_RATIO = 1.3
TARGET_CACHE_US = 50.0


def mass_document(upload_id: str, instance: int, rng: np.random.Generator) -> dict[str, Any]:
    """One mass estimate (5 % std) of mug ``instance``, whose true mass is set by its number."""
    truth = 300.0 * math.exp(0.3 * math.sin(instance * 12.9898) * 1.7)  # spread ~ 0.36 in log
    grams = truth * math.exp(float(rng.normal(0.0, 0.05)))
    return {
        "upload_id": upload_id,
        "object_instance": {"maker": "bench", "common_name": f"mug {instance}", "category": "mug"},
        "setup": [{"type": "sensor", "name": "bench scale"}],
        "estimates": [
            {"property": "mass", "elements": [{"mean": grams, "std": 0.05 * grams, "unit": "g"}]}
        ],
    }


@dataclass
class Filler:
    """Writes mass documents into the category and counts them."""

    store: GraphStore
    rng: np.random.Generator = field(default_factory=lambda: np.random.default_rng(0))
    written: int = 0

    def fill(self, total: int, instances: int) -> float:
        """Write batches until the category holds ``total`` measurements over ``instances``
        instances (round robin); the seconds it took."""
        start = time.perf_counter()
        while self.written < total:
            size = min(BATCH, total - self.written)
            docs = [
                mass_document(f"fill-{self.written + k}", (self.written + k) % instances, self.rng)
                for k in range(size)
            ]
            results = self.store.write_measurements([UploadItem(d) for d in docs], "bench")
            assert all(r.created for r in results)
            self.written += size
        return time.perf_counter() - start


@dataclass
class UploadTimes:
    """Milliseconds of whole single uploads and of the statistics update inside each."""

    whole: list[float]
    update: list[float]

    def medians(self) -> tuple[float, float]:
        """The two medians (ms)."""
        return statistics.median(self.whole), statistics.median(self.update)


def timed_uploads(filler: Filler, count: int, instances: int, label: str) -> UploadTimes:
    """Time ``count`` single uploads (after WARMUP) into existing instances of the category."""
    store = filler.store
    updates: list[float] = []
    # A backend method, not part of the GraphStore interface.
    original: Callable[..., None] = getattr(store, "_apply_evidence")  # noqa: B009

    def timed_apply(*args: Any) -> None:
        start = time.perf_counter()
        try:
            original(*args)
        finally:
            updates.append((time.perf_counter() - start) * 1000)

    setattr(store, "_apply_evidence", timed_apply)  # noqa: B010 (an instance attribute shadows it)
    whole: list[float] = []
    try:
        for k in range(WARMUP + count):
            doc = mass_document(f"{label}-{k}", int(filler.rng.integers(instances)), filler.rng)
            start = time.perf_counter()
            result = store.write_measurement(doc, "bench")
            whole.append((time.perf_counter() - start) * 1000)
            assert result.created
    finally:
        delattr(store, "_apply_evidence")
    filler.written += WARMUP + count
    assert len(updates) == len(whole), "one statistics update per upload"
    return UploadTimes(whole[WARMUP:], updates[WARMUP:])


#: What action-selection code typically asks for (the full query is every field of Prior, as
#: ``ipalm.client`` sends it).
TYPICAL_QUERY = """query($category: String!, $property: String!, $element: String) {
  prior(category: $category, property: $property, element: $element) {
    family unit mean std quantiles { p value } instanceCount updated } }"""


@dataclass
class Lookup:
    """p50s (ms) of the trivial query, the prior and priorUpdated, and the prior's counts."""

    trivial: float
    prior: float
    updated: float
    instances: int
    measurements: int
    typical: float

    @property
    def ratio(self) -> float:
        """The prior's p50 over the trivial query's."""
        return self.prior / self.trivial


def timed_lookups(base: str, requests: int) -> Lookup:
    """Interleave ``{ __typename }``, the prior and priorUpdated on one keep-alive client."""
    variables = {"category": CATEGORY, "property": "mass", "element": None}
    times: dict[str, list[float]] = {"trivial": [], "prior": [], "updated": [], "typical": []}
    bodies = {
        "trivial": {"query": "{ __typename }", "variables": {}},
        "prior": {"query": PRIOR_QUERY, "variables": variables},
        "typical": {"query": TYPICAL_QUERY, "variables": variables},
        "updated": {
            "query": PRIOR_UPDATED_QUERY,
            "variables": {"property": "mass", "category": "mug"},
        },
    }
    last: dict[str, Any] = {}
    with httpx.Client(base_url=base, timeout=120.0) as client:
        built = {k: client.build_request("POST", "/graphql", json=v) for k, v in bodies.items()}
        for i in range(WARMUP + requests):
            for name, request in built.items():
                start = time.perf_counter()
                response = client.send(request)
                elapsed = (time.perf_counter() - start) * 1000
                body = response.json()
                assert response.status_code == 200 and "errors" not in body, body
                last[name] = body["data"]
                if i >= WARMUP:
                    times[name].append(elapsed)
    prior = last["prior"]["prior"]
    return Lookup(
        percentile(times["trivial"], 0.5),
        percentile(times["prior"], 0.5),
        percentile(times["updated"], 0.5),
        prior["instanceCount"],
        prior["measurementCount"],
        percentile(times["typical"], 0.5),
    )


def timed_cache(base: str, calls: int) -> tuple[float, float]:
    """Median and mean microseconds of ``Client.prior`` answered from the cache."""
    with Client(base, max_age=1e9) as client:
        sent: list[httpx.Request] = []
        client.http.event_hooks = {"request": [sent.append], "response": []}
        first = client.prior(CATEGORY, "mass")
        times = []
        clock = time.perf_counter_ns
        start_all = clock()
        for _ in range(calls):
            start = clock()
            result = client.prior(CATEGORY, "mass")
            times.append(clock() - start)
        total = clock() - start_all
        assert result is first and len(sent) == 1, "every call but the first from the cache"
    return statistics.median(times) / 1000, total / calls / 1000


@dataclass
class Figures:
    """What one backend measured."""

    backend: str
    small: int
    large: int
    uploads: tuple[UploadTimes, UploadTimes] | None = None
    lookups: list[Lookup] = field(default_factory=list)
    cache: tuple[float, float] | None = None


def print_uploads(times: UploadTimes, state: str) -> None:
    """Print the figures of (a) at one size."""
    whole, update = times.medians()
    print(
        f"  (a) single upload at {state}: median {whole:6.2f} ms whole"
        f" (p95 {percentile(times.whole, 0.95):6.2f}), statistics update median {update:6.3f} ms"
        f" (p95 {percentile(times.update, 0.95):6.3f}); {len(times.whole)} uploads"
    )


def print_lookup(look: Lookup, state: str) -> None:
    """Print the figures of (b) at one size."""
    print(
        f"  (b) HTTP at {state} ({look.instances} instances, {look.measurements} measurements):"
        f" {{ __typename }} p50 {look.trivial:5.2f} ms, prior p50 {look.prior:6.2f} ms"
        f" ({look.ratio:.2f} x), priorUpdated p50 {look.updated:5.2f} ms"
        f" ({look.updated / look.trivial:.2f} x), prior with the typical fields p50"
        f" {look.typical:5.2f} ms ({look.typical / look.trivial:.2f} x)"
    )


def empty(neo: Any) -> None:
    """Empty a Neo4j database, relationships first when ``drop_everything`` runs out of memory.

    ``Neo4jStore.drop_everything`` deletes each node with all its relationships in one inner
    transaction; the setup node of 100,000 measurements exceeds the test server's memory pool.
    """
    from neo4j.exceptions import TransientError

    try:
        neo.drop_everything()
    except TransientError:
        with neo._driver.session(database=neo.database) as session:
            session.run(
                "MATCH ()-[r]->() CALL (r) { DELETE r } IN TRANSACTIONS OF 5000 ROWS"
            ).consume()
        neo.drop_everything()


def run(backend: str, args: argparse.Namespace) -> Figures:
    """Measure (a), (b) and (c) on a fresh store of ``backend``."""
    figures = Figures(backend, args.small, args.large)
    with tempfile.TemporaryDirectory() as tmp, contextlib.ExitStack() as stack:
        files_dir = f"{tmp}/files"
        if backend == "sqlite":
            url = f"sqlite:///{tmp}/bench.db"
        else:
            from ipalm.graph.neo4j import Neo4jStore

            url = stack.enter_context(neo4j_uri())
            neo = Neo4jStore(url, FileStore(files_dir))
            empty(neo)
            stack.callback(neo.close)
            stack.callback(empty, neo)
        store = open_store(url, files_dir)
        stack.callback(store.close)
        store.setup()
        store.create_user("bench", "bench@example.org", "bench")
        filler = Filler(store)
        small_state = f"{args.small:,}"
        seconds = filler.fill(args.small, SMALL_INSTANCES)
        print(
            f"\n{backend}: {args.small:,} measurements over {SMALL_INSTANCES} instances"
            f" written in {seconds:.1f} s"
        )
        # Served after the fill: a server on an empty store would seed the reference data.
        base = stack.enter_context(serve(url, Path(files_dir)))
        look = timed_lookups(base, args.requests)
        figures.lookups.append(look)
        print_lookup(look, small_state)
        figures.cache = timed_cache(base, args.cache_calls)
        print(
            f"  (c) Client.prior from the cache: median {figures.cache[0]:.2f} us,"
            f" mean {figures.cache[1]:.2f} us ({args.cache_calls:,} calls)"
        )
        before = timed_uploads(filler, args.uploads, SMALL_INSTANCES, "small")
        print_uploads(before, small_state)

        seconds = filler.fill(args.large, LARGE_INSTANCES)
        large_state = f"{filler.written:,}"
        print(
            f"{backend}: grown to {filler.written:,} measurements over {LARGE_INSTANCES:,}"
            f" instances in {seconds:.1f} s"
        )
        after = timed_uploads(filler, args.uploads, LARGE_INSTANCES, "large")
        print_uploads(after, large_state)
        figures.uploads = (before, after)
        look = timed_lookups(base, args.requests)
        figures.lookups.append(look)
        print_lookup(look, large_state)
    return figures


def verdict(value: float, target: float) -> str:
    """``ok`` when ``value`` is at most ``target``."""
    return "ok" if value <= target else "MISSED"


def summary(all_figures: list[Figures]) -> None:
    """Print one table of every figure with its target."""
    print("\nsummary")
    print(f"  {'backend':<7} {'figure':<56} {'measured':<34} {'value':>9}  target")
    for f in all_figures:
        rows: list[tuple[str, str, float, float, str]] = []
        if f.uploads is not None:
            before, after = f.uploads
            (w0, u0), (w1, u1) = before.medians(), after.medians()
            sizes = f"{f.small:,} -> {f.large:,}"
            rows.append(
                (
                    f"(a) upload median, whole, {sizes}",
                    f"{w0:.2f} -> {w1:.2f} ms",
                    w1 / w0,
                    TARGET_UPDATE_RATIO,
                    "x",
                )
            )
            rows.append(
                (
                    f"(a) upload median, statistics update, {sizes}",
                    f"{u0:.3f} -> {u1:.3f} ms",
                    u1 / u0,
                    TARGET_UPDATE_RATIO,
                    "x",
                )
            )
        for look in f.lookups:
            rows.append(
                (
                    f"(b) prior p50 / trivial p50, {look.instances:,} instances",
                    f"{look.prior:.2f} / {look.trivial:.2f} ms",
                    look.ratio,
                    TARGET_LOOKUP_RATIO,
                    "x",
                )
            )
            rows.append(
                (
                    f"(b) prior, typical fields / trivial, {look.instances:,} instances",
                    f"{look.typical:.2f} / {look.trivial:.2f} ms",
                    look.typical / look.trivial,
                    TARGET_LOOKUP_RATIO,
                    "x",
                )
            )
        if f.cache is not None:
            rows.append(
                ("(c) Client.prior from the cache, median", "", f.cache[0], TARGET_CACHE_US, "us")
            )
        for name, detail, value, target, unit in rows:
            print(
                f"  {f.backend:<7} {name:<56} {detail:<34} {value:7.2f}{unit:<2}"
                f"  <= {target:g}{unit:<2}  {verdict(value, target)}"
            )


def main() -> None:
    """Parse arguments and run the benchmark on each backend asked for."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--backends", default="sqlite,neo4j")
    parser.add_argument("--quick", action="store_true", help="smaller sizes, fewer repeats")
    parser.add_argument("--small", type=int, default=1000, help="measurements at first")
    parser.add_argument("--large", type=int, default=None, help="measurements after growing")
    parser.add_argument("--uploads", type=int, default=None, help="timed single uploads per size")
    parser.add_argument("--requests", type=int, default=None, help="timed requests per query")
    parser.add_argument("--cache-calls", type=int, default=100_000)
    args = parser.parse_args()
    args.large = args.large or (10_000 if args.quick else 100_000)
    args.uploads = args.uploads or (300 if args.quick else 1000)
    args.requests = args.requests or (200 if args.quick else 500)
    if args.large <= args.small:
        parser.error("--large must be above --small")
    print(
        f"priors: mass estimates of category {CATEGORY!r}, {args.small:,} then {args.large:,}"
        f" measurements, {args.uploads} timed uploads per size, on {os.cpu_count()} cores"
    )
    summary([run(backend, args) for backend in args.backends.split(",")])


if __name__ == "__main__":
    main()
