"""Milliseconds per nextActions query with 6 actions (target <= 20 ms).

A fresh SQLite store: the reference data, the three 2022 documents of the YCB banana (one setup:
mat-sound and cat-vision), a scale that weighed four boxes and a ruler that measured the
object's volume. The goal ``material`` of an object of unknown material then has 6 actions:
mat-sound (CTU-seeded), weigh (through density and volume), and ctu:mat-vision, ctu:density,
ctu:elasticity, plus measure_volume for the goal ``material,volume``. Timed uncached (the
function the resolver calls; the app caches an answer until the next upload) and over HTTP
through the real app with a new upload before each query (so that nothing is cached).

    PYTHONPATH=. python bench/explore_next.py [--repeats 50]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from starlette.testclient import TestClient

from ipalm.graph.registry import open_store
from ipalm.priors.exploration import next_actions
from ipalm.priors.seed import SYSTEM_USER, seed_reference_data
from ipalm.schema.ids import to_global_id
from ipalm.schema.settings import Settings
from ipalm.server.app import create_app

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from tests.priors.test_categorical_beliefs import legacy_documents
from tests.priors.test_exploration import doc

QUERY = """query N($o: ID!, $goal: [String!]!) { nextActions(objectInstance: $o, goal: $goal) {
  stop ranking { action gain costSeconds gainPerSecond goals { property gain via } } } }"""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=50)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        store = open_store(f"sqlite:///{tmp}/ipalm.db", f"{tmp}/files")
        store.setup()
        seed_reference_data(store)
        store.create_user("lab", "lab@example.org", "Lab")
        for d in legacy_documents():
            store.write_measurement(d, SYSTEM_USER)
        for i in range(4):
            store.write_measurement(
                doc(f"w{i}", f"box {i}", "scale", "weigh", "mass", 0.2 + 0.1 * i, 0.01, "kg"), "lab"
            )
        store.write_measurement(
            doc("v", "thing", "ruler", "measure_volume", "volume", 4e-4, 2e-5, "m^3"), "lab"
        )
        oid = next(
            o.id for o in store.list_object_instances(first=500).items if o.common_name == "thing"
        )
        goal = ["material", "volume"]
        result = next_actions(store, oid, goal)
        print(f"{len(result.ranking)} actions:")
        for a in result.ranking:
            print(f"  {a.action.method:16s} {a.gain:.3f} nats, {a.gain_per_second:.4f} nats/s")
        times = []
        for _ in range(args.repeats):
            started = time.perf_counter()
            next_actions(store, oid, goal)
            times.append((time.perf_counter() - started) * 1000)
        print(f"direct: median {statistics.median(times):.1f} ms, max {max(times):.1f} ms")
        app = create_app(Settings(seed_on_empty=False, response_cache_bytes=0), store=store)
        http: list[float] = []
        with TestClient(app) as client:
            variables: dict[str, Any] = {"o": to_global_id("ObjectInstance", oid), "goal": goal}
            for i in range(args.repeats):
                store.write_measurement(
                    doc(f"x{i}", f"other {i}", "scale", "weigh", "mass", 0.3, 0.01, "kg"), "lab"
                )
                started = time.perf_counter()
                r = client.post("/graphql", json={"query": QUERY, "variables": variables})
                http.append((time.perf_counter() - started) * 1000)
                assert r.status_code == 200 and "errors" not in r.json(), r.text
        print(f"HTTP, uncached: median {statistics.median(http):.1f} ms, max {max(http):.1f} ms")
        store.close()


if __name__ == "__main__":
    main()
