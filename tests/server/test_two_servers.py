"""Two ``ipalm serve`` processes on different ports against one Neo4j, as two machines of a
deployment would run them: an upload through one is read through the other within the caches'
version bound; one upload id sent to both at once is stored once; concurrent uploads of one
category through both leave the priors equal to a rebuild; failed logins count across both."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import httpx
import pytest

from ipalm.graph.files import FileStore
from ipalm.graph.neo4j import Neo4jStore
from ipalm.graph.store import GraphStore
from ipalm.priors.cache import VERSION_TTL
from ipalm.priors.seed import seed_reference_data
from ipalm.schema import auth
from tests.samples import legacy_shaped_document
from tests.server_process import ServerProcess
from tests.snapshots import StoreSnapshots

pytestmark = [pytest.mark.slow, pytest.mark.neo4j]

UPLOAD = (
    "mutation U($document: JSONObject!) {"
    " uploadMeasurement(document: $document) { accepted created uploadId measurementId } }"
)
COUNT = '{ measurements(filter: {category: "mug"}) { totalCount } }'
PRIOR = '{ prior(category: "mug", property: "mass") { measurementCount median } }'
LOGIN = "mutation($u: String!, $p: String!) { login(username: $u, password: $p) { token } }"


@dataclass
class Pair:
    """Two servers on one store, and a token of user alice."""

    a: ServerProcess
    b: ServerProcess
    store: GraphStore
    token: str

    def client(self, server: ServerProcess, token: str | None = None) -> httpx.Client:
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        return httpx.Client(base_url=server.base, headers=headers, timeout=60)


@pytest.fixture(scope="module")
def pair(
    neo4j_session: GraphStore,
    store_snapshots: StoreSnapshots,
    tmp_path_factory: pytest.TempPathFactory,
) -> Iterator[Pair]:
    """Two servers for the module's tests (each test's data is its own; the login test,
    which leaves alice's address limited, runs last)."""
    tmp = tmp_path_factory.mktemp("two-servers")
    store = neo4j_session
    assert isinstance(store, Neo4jStore)
    store.files = FileStore(tmp / "files")
    store_snapshots.set_up_neo4j(store)
    seed_reference_data(store)  # not empty: neither server seeds at start
    store.create_user("alice", "alice@example.org", "CTU", auth.hash_password("correct horse"))
    token = auth.new_token()
    store.create_token("alice", auth.token_hash(token), "two servers")
    files = store.files.root  # shared storage, as a deployment's file store must be
    a = ServerProcess(store.url, files, tmp / "a.log")
    b = ServerProcess(store.url, files, tmp / "b.log")
    try:
        a.start()
        b.start()
        yield Pair(a, b, store, token)
    finally:
        a.stop()
        b.stop()


def data(response: httpx.Response) -> dict[str, Any]:
    body = response.json()
    assert response.status_code == 200 and "errors" not in body, body
    result: dict[str, Any] = body["data"]
    return result


def mug(index: int, grams: float) -> dict[str, Any]:
    """A mass measurement of one of three mugs."""
    doc = legacy_shaped_document(index, object_count=3, kind="density", seed=5)
    doc["object_instance"]["category"] = "mug"
    doc["estimates"] = [
        {"property": "mass", "elements": [{"mean": grams, "std": 0.05 * grams, "unit": "g"}]}
    ]
    doc.pop("sensor_outputs", None)
    return doc


def upload(client: httpx.Client, doc: dict[str, Any]) -> dict[str, Any]:
    result: dict[str, Any] = data(
        client.post("/graphql", json={"query": UPLOAD, "variables": {"document": doc}})
    )["uploadMeasurement"]
    assert result["accepted"], result
    return result


def test_an_upload_through_one_server_is_read_through_the_other(pair: Pair) -> None:
    with pair.client(pair.a, pair.token) as a, pair.client(pair.b) as b:
        before_count = data(b.post("/graphql", json={"query": COUNT}))
        before_prior = data(b.post("/graphql", json={"query": PRIOR}))
        data(b.post("/graphql", json={"query": COUNT}))  # cached on b now
        upload(a, mug(0, 350.0))
        time.sleep(VERSION_TTL)  # the documented bound: b re-reads the store's versions
        count = data(b.post("/graphql", json={"query": COUNT}))
        prior = data(b.post("/graphql", json={"query": PRIOR}))
    total = before_count["measurements"]["totalCount"]
    assert count["measurements"]["totalCount"] == total + 1
    assert prior["prior"]["measurementCount"] == before_prior["prior"]["measurementCount"] + 1


def test_one_upload_id_sent_to_both_at_once_is_stored_once(pair: Pair) -> None:
    doc = mug(1, 320.0)
    results: list[dict[str, Any]] = []
    barrier = threading.Barrier(2)

    def send(server: ServerProcess) -> None:
        with pair.client(server, pair.token) as client:
            barrier.wait(timeout=30)
            results.append(upload(client, doc))

    threads = [threading.Thread(target=send, args=(s,)) for s in (pair.a, pair.b)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=120)
    assert len(results) == 2
    assert sorted(r["created"] for r in results) == [False, True]
    assert results[0]["measurementId"] == results[1]["measurementId"]
    page = pair.store.list_measurements(None, 500)
    assert [m.upload_id for m in page.items].count(doc["upload_id"]) == 1


def test_concurrent_uploads_of_one_category_through_both_leave_the_priors_exact(
    pair: Pair,
) -> None:
    docs = [mug(10 + i, 250.0 + 7.0 * i) for i in range(24)]
    with pair.client(pair.a) as client:
        before = data(client.post("/graphql", json={"query": PRIOR}))["prior"]
    created: list[bool] = []

    def send(server: ServerProcess, mine: list[dict[str, Any]]) -> None:
        with pair.client(server, pair.token) as client:
            created.extend(upload(client, doc)["created"] for doc in mine)

    threads = [
        threading.Thread(target=send, args=(pair.a, docs[0::2])),
        threading.Thread(target=send, args=(pair.b, docs[1::2])),
    ]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=300)
    assert created == [True] * 24
    check = pair.store.rebuild_priors(apply=False)
    assert check.equal, check.mismatches[:5]
    assert check.max_difference < 1e-9
    time.sleep(VERSION_TTL)
    answers = []
    for server in (pair.a, pair.b):
        with pair.client(server) as client:
            answers.append(data(client.post("/graphql", json={"query": PRIOR}))["prior"])
    assert answers[0] == answers[1]
    assert answers[0]["measurementCount"] == before["measurementCount"] + 24


def test_failed_logins_through_one_server_limit_the_other(pair: Pair) -> None:
    wrong = {"u": "alice", "p": "wrong password"}
    with pair.client(pair.a) as a, pair.client(pair.b) as b:
        for _ in range(auth.LoginLimiter().free):
            body = a.post("/graphql", json={"query": LOGIN, "variables": wrong}).json()
            assert body["errors"][0]["extensions"]["code"] == "UNAUTHENTICATED", body
        right = {"u": "alice", "p": "correct horse"}
        body = b.post("/graphql", json={"query": LOGIN, "variables": right}).json()
    error = body["errors"][0]
    assert error["extensions"]["code"] == "RATE_LIMITED", body
    assert error["extensions"]["retryAfter"] > 0
