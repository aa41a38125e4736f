"""The expensive queries of the 2026 black-box probe, against ``ipalm serve`` on 127.0.0.1.

Fills a fresh SQLite store with ``--measurements`` (default 6,000) 2022-shaped documents and
one measurement holding a 1,000,000-sample series, starts ``ipalm serve`` on it (one worker),
and for each query prints its cost estimate (``ipalm.schema.cost``), whether it was refused and
with which code, its time and the response's bytes, anonymous and signed in; while each query
runs, a second connection polls ``/healthz`` and the largest latency it saw is printed too
(the issue's target: under 100 ms).

    python bench/query_cost.py [--measurements 6000]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import httpx
from graphql import parse

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from ipalm.graph import open_store
from ipalm.graph.store import UploadItem
from ipalm.schema import auth, cost
from ipalm.schema.ids import to_global_id
from ipalm.schema.schema import build_schema
from ipalm.server.launch import serve
from tests.samples import legacy_shaped_document, sample_files

SERIES = 1_000_000


def aliased(body: str, times: int) -> str:
    """``body`` (a selection) ``times`` times under aliases."""
    return "{ " + " ".join(f"a{i}: {body}" for i in range(times)) + " }"


def queries(series_id: str) -> dict[str, str]:
    """The probe's queries, by name."""
    one_series = f'measurement(id: "{series_id}") {{ sensorOutputs {{ values }} }}'
    return {
        "typename": "{ __typename }",
        "page of 50": "{ measurements(first: 50) { edges { node { id uploadId estimates {"
        " property { name } ... on CategoricalEstimate { probabilities { label p } } } } } } }",
        "categories x instances(500) x measurements(500)": "{categories{instances(first:500)"
        "{edges{node{measurements(first:500){totalCount}}}}}}",
        "same x 30 aliases": aliased(
            "categories{instances(first:500){edges{node{measurements(first:500){totalCount}}}}}",
            30,
        ),
        "nested measurements(200) with series": "{ measurements(first: 200) { edges { node {"
        " objectInstance { measurements(first: 200) { edges { node { sensorOutputs { values }"
        " } } } } } } } }",
        "1M-sample series": "{ " + one_series + " }",
        "1M-sample series x 30 aliases": aliased(one_series, 30),
    }


def fill(url: str, files: Path, count: int) -> str:
    """Write the documents; the id of the measurement with the long series."""
    store = open_store(url, str(files))
    store.setup()
    store.create_user("bench", "bench@example.org", "Bench")
    docs = [legacy_shaped_document(i) for i in range(count)]
    for start in range(0, count, 500):
        batch = [UploadItem(d, sample_files(d)) for d in docs[start : start + 500]]
        store.write_measurements(batch, "bench")
    long = {
        "upload_id": "long-series",
        "object_instance": {"maker": "bench", "common_name": "microphone test"},
        "setup": [{"type": "sensor", "name": "mic"}],
        "sensor_outputs": [{"sensor": "mic", "quantity": "pressure", "values": [0.25] * SERIES}],
        "estimates": [{"property": "mass", "elements": [{"mean": 1.0, "std": 0.1, "unit": "g"}]}],
    }
    result = store.write_measurement(long, "bench")
    token = auth.new_token()
    store.create_token("bench", auth.token_hash(token), "bench")
    store.close()
    return f"{to_global_id('Measurement', str(result.measurement_id))}|{token}"


def run(base: str, query: str, token: str | None) -> dict[str, Any]:
    """One request, timed, with ``/healthz`` polled from another connection meanwhile."""
    worst: float | None = None
    stop = threading.Event()

    def poll() -> None:
        nonlocal worst
        with httpx.Client(base_url=base, timeout=60) as health:
            while not stop.is_set():
                started = time.perf_counter()
                health.get("/healthz")
                took = time.perf_counter() - started
                worst = took if worst is None else max(worst, took)
                time.sleep(0.01)

    poller = threading.Thread(target=poll)
    headers = {"Authorization": f"Bearer {token}"} if token else {}
    with httpx.Client(base_url=base, timeout=300) as client:
        poller.start()
        started = time.perf_counter()
        response = client.post("/graphql", json={"query": query}, headers=headers)
        elapsed = time.perf_counter() - started
        stop.set()
        poller.join()
    body = response.json()
    codes = sorted({e.get("extensions", {}).get("code", "?") for e in body.get("errors", [])})
    return {
        "status": response.status_code,
        "codes": ",".join(codes) or "-",
        "seconds": elapsed,
        "bytes": len(response.content),
        "healthz_ms": "-" if worst is None else f"{worst * 1000:.1f}",
    }


def main() -> None:
    """Fill, serve, run every query anonymous and signed in, print the table."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--measurements", type=int, default=6000)
    args = parser.parse_args()
    root = Path(tempfile.mkdtemp(prefix="ipalm-cost-"))
    url = f"sqlite:///{root}/ipalm.db"
    series_id, token = fill(url, root / "files", args.measurements).split("|")
    schema = build_schema()._schema
    print(f"store: {args.measurements} measurements + one {SERIES:,}-sample series")
    print(f"budgets: anonymous {cost.ANONYMOUS}, signed in {cost.SIGNED_IN}")
    print(
        f"{'query':<48} {'who':<9} {'estimate':>12} {'status':>6} {'codes':<18}"
        f" {'seconds':>8} {'bytes':>11} {'healthz max ms':>15}"
    )
    with serve(url, root / "files") as base:
        for name, query in queries(series_id).items():
            estimate = cost.estimate_cost(schema, parse(query), None, {})
            for who, bearer in (("anonymous", None), ("signed in", token)):
                r = run(base, query, bearer)
                print(
                    f"{name:<48} {who:<9} {estimate:>12,} {r['status']:>6} {r['codes']:<18}"
                    f" {r['seconds']:>8.3f} {r['bytes']:>11,} {r['healthz_ms']:>15}"
                )


if __name__ == "__main__":
    main()
