"""The GraphQL layer's cost per field, with and without ipalm's synchronous fast path.

Fills a fresh SQLite store with ``-n`` (default 400) documents shaped like the 2022 uploads and
runs, in-process through the real ASGI app (no sockets), ``{ __typename }``, bench/http_api.py's
nested page of 50 measurements and its one measurement with raw values, each ``--repeat``
times, on an app whose GraphQL execution completes prefetched subtrees by plans
(``ipalm.schema.fastpath``) and on one that leaves every field to graphql-core. It prints the
process CPU time per request (less sensitive to other load than wall time), the store call's
own CPU time for the page, the number of fields in each response, and the cost per field:
(request - trivial request - store call) / fields. The target is at most 4 µs per field.

    python bench/graphql_fields.py [-n 400] [--repeat 200]
"""

from __future__ import annotations

import argparse
import asyncio
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import http_api  # a sibling script: bench/ is sys.path[0] when this one runs
from strawberry.schema.schema import StrawberryGraphQLCoreExecutionContext

import ipalm.schema.schema as schema_module
from ipalm.graph import open_store
from ipalm.graph.model import MeasurementFilter
from ipalm.schema.fastpath import FastExecutionContext
from ipalm.schema.ids import to_global_id
from ipalm.schema.settings import Settings
from ipalm.server.app import create_app

TARGET_US_PER_FIELD = 4.0


def fields_in(value: Any) -> int:
    """How many field values a response's data holds (keys of every object in it)."""
    if isinstance(value, dict):
        return len(value) + sum(fields_in(v) for v in value.values())
    if isinstance(value, list):
        return sum(fields_in(v) for v in value)
    return 0


async def cpu_per_request(
    client: httpx.AsyncClient, query: str, variables: dict[str, Any], repeat: int
) -> tuple[float, dict[str, Any]]:
    """The median process CPU seconds of one request (after 20 warm-up ones), and its data."""
    body = {"query": query, "variables": variables}
    data: dict[str, Any] = {}
    samples = []
    for i in range(20 + repeat):
        start = time.process_time()
        response = await client.post("/graphql", json=body)
        spent = time.process_time() - start
        payload = response.json()
        assert response.status_code == 200 and "errors" not in payload, payload
        data = payload["data"]
        if i >= 20:
            samples.append(spent)
    return statistics.median(samples), data


async def measure(url: str, files: str, fast: bool, repeat: int, one_id: str) -> dict[str, Any]:
    """The figures of one app (fast path on or off)."""
    # build_schema reads the execution context class from its module when it is called
    setattr(  # noqa: B010 (mypy refuses the assignment of the other class)
        schema_module,
        "FastExecutionContext",
        FastExecutionContext if fast else StrawberryGraphQLCoreExecutionContext,
    )
    store = open_store(url, files)
    app = create_app(Settings(seed_on_empty=False, response_cache_bytes=0), store=store)
    transport = httpx.ASGITransport(app=app)
    out: dict[str, Any] = {}
    async with httpx.AsyncClient(transport=transport, base_url="http://127.0.0.1") as client:
        out["trivial"], _ = await cpu_per_request(client, "{ __typename }", {}, repeat)
        out["page"], page = await cpu_per_request(client, http_api.PAGE, {"after": None}, repeat)
        out["one"], one = await cpu_per_request(client, http_api.ONE, {"id": one_id}, repeat)
    out["page_fields"], out["one_fields"] = fields_in(page), fields_in(one)
    calls = []
    for _ in range(repeat):
        start = time.process_time()
        store.list_measurements(MeasurementFilter(), 50, series=False)  # as the page asks
        calls.append(time.process_time() - start)
    out["store"] = statistics.median(calls)
    store.close()
    return out


def main() -> None:
    """Fill a store, measure both apps, print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("-n", type=int, default=400, help="measurements in the store")
    parser.add_argument("--repeat", type=int, default=200, help="timed requests per query")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        url, files = f"sqlite:///{tmp}/bench.db", f"{tmp}/files"
        http_api.fill(url, files, args.n)
        store = open_store(url, files)
        page = store.list_measurements(MeasurementFilter(), 1)
        one_id = to_global_id("Measurement", page.items[0].id)
        store.close()
        print(f"graphql fields: {args.n} measurements (SQLite), in-process ASGI, CPU time p50")
        for fast in (False, True):
            r = asyncio.run(measure(url, files, fast, args.repeat, one_id))
            per_field = (r["page"] - r["trivial"] - r["store"]) / r["page_fields"] * 1e6
            label = "fast path" if fast else "graphql-core"
            verdict = "met" if per_field <= TARGET_US_PER_FIELD else "MISSED"
            print(
                f"  {label:12}  trivial {r['trivial'] * 1e3:6.2f} ms"
                f"  page of 50 {r['page'] * 1e3:6.2f} ms ({r['page_fields']:,} fields,"
                f" store call {r['store'] * 1e3:5.2f} ms)"
                f"  one with values {r['one'] * 1e3:5.2f} ms ({r['one_fields']} fields)"
                f"  per field {per_field:5.2f} µs (target <= {TARGET_US_PER_FIELD:g}: {verdict})"
            )


if __name__ == "__main__":
    main()
