"""Time ipalm against @neo4j/graphql on the same Neo4j data (issue 23, "peer comparison").

Method: a fresh ipalm Neo4j store is filled with N documents shaped like the 2022 uploads
(``bench/http_api.py``'s ``fill``); ``ipalm serve`` runs on it with the GraphQL response cache
off (IPALM_RESPONSE_CACHE_BYTES=0, so every read reaches the store), and beside it the Node
peer of ``bench/peers/`` (@neo4j/graphql 7 + Apollo Server 4, type definitions mapping the
graph exactly as ipalm stores it) on the same Neo4j. One keep-alive httpx client sends each
request to both, interleaved (the order within a pair alternates), and times: (a)
``{ __typename }``; (b) a page of 50 measurements with the nested selection of the issue
(object with category and file, setup elements, estimates with their property, elements and
label probabilities, sensor outputs with sensor, length and file, poses, image), the same
data selected in both schemas (the peer pages by offset, in the same order: created, id);
(c) one elasticity measurement by id with its raw series (3 x 183 samples). Every pair of
answers (warm-up ones included) is normalised to the same plain structure (ids, names,
numbers; setup elements sorted, the rest in their stored order) and checked equal, outside
the timed span. Target (issue 23): ipalm's page p50 <= 0.6 x the peer's.

    python bench/peers.py [-n 400] [--runs 200]

Neo4j: the server named by IPALM_TEST_NEO4J_URI (its data is deleted!), else one started with
tools/neo4j (see bench/store_ingest.py). The peer needs ``npm ci --prefix bench/peers``.

Measured 2026-12-24 on the 2-core machine while 3 other agents ran tests (heavily loaded,
load average 10-14, so only the ratios count: ``{ __typename }`` alone took ~12 ms, against
~3.5 ms in issue 23's run), ``IPALM_TEST_NEO4J_URI=bolt://127.0.0.1:45001 python
bench/peers.py`` (n 400, 200 timed runs each, 20 warm-up; one Neo4j started with
``tools/neo4j/neo4j_server.py start``, its test JIT settings; @neo4j/graphql 7.6.8, Apollo
Server 4.13.0, neo4j-driver 6.3.0, Node 20), the last of three runs in a row:

    every one of the 860 pairs of answers was equal
    operation (ms)           ipalm p50    p95  peer p50    p95 ipalm/peer  target
    (a) { __typename }            11.8   24.1      12.6   26.6       0.93
    (b) page of 50, nested       175.1  322.7     239.9  402.6       0.73  <= 0.6 MISSED
    (c) one, raw series           24.1   47.2      32.4   59.7       0.74

The two runs before it (p50 ms, ipalm / peer): (a) 14.7 / 14.1 and 13.0 / 12.4; (b) 202.0 /
291.1 (0.69) and 165.6 / 227.9 (0.73); (c) 42.9 / 55.5 (0.77) and 44.9 / 57.1 (0.79). The
first page holds 572 label probabilities. On the page ipalm is 0.69-0.73 x the peer (issue
23 reported 1.08 when it was filed): the target 0.6 is missed. A fourth run without
IPALM_TEST_NEO4J_URI (a Neo4j started for the run with the full JIT, as bench/store_ingest.py
does) gave the same ratios: (a) 10.0 / 9.4 ms (1.06), (b) 191.6 / 261.7 ms (0.73), (c)
56.0 / 71.3 ms (0.79), all 860 pairs equal.
"""

from __future__ import annotations

import argparse
import base64
import binascii
import contextlib
import os
import random
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import http_api as _http  # a sibling script: bench/ is sys.path[0] when this one runs
import store_ingest as _ingest

from ipalm.graph.files import FileStore
from ipalm.graph.globalids import STORE_ID
from ipalm.graph.neo4j import Neo4jStore
from ipalm.graph.neo4j.connection import parse_url
from ipalm.server.launch import free_port, serve

BENCH = Path(__file__).resolve().parent
PEER = BENCH / "peers"
WARMUP = 20
PAGE_TARGET = 0.6
"""The page's p50 ratio ipalm / peer at most (issue 23)."""


fill = _http.fill
neo4j_uri = _ingest.neo4j_uri
percentile = _ingest.percentile

FILE = "{ sha256 size }"
IPALM_PAGE = f"""query($after: String) {{ measurements(first: 50, after: $after) {{
  edges {{ node {{ id uploadId method
    objectInstance {{ id commonName datasetId category {{ name }} file {FILE} }}
    setup {{ id elements {{ id type name }} }}
    objectPose {{ translation rotation }} gripperPose {{ translation rotation }}
    image {FILE}
    estimates {{ __typename id property {{ name }}
      ... on ContinuousEstimate {{ elements {{ name mean std unit file {FILE} }} }}
      ... on CategoricalEstimate {{ probabilities {{ label p }} }} }}
    sensorOutputs {{ id quantity unit length sensor {{ id name }} file {FILE} }} }} }} }} }}"""
PEER_PAGE = f"""query($offset: Int) {{
  measurements(limit: 50, offset: $offset, sort: [{{created: ASC}}, {{id: ASC}}]) {{
    id uploadId method
    objectInstance {{ id commonName datasetId category {{ name }} file {FILE} }}
    setup {{ id elements {{ id type name }} }}
    objectPoseTranslation objectPoseRotation gripperPoseTranslation gripperPoseRotation
    image {FILE}
    estimates(sort: [{{position: ASC}}]) {{ id kind property {{ name }}
      elements(sort: [{{position: ASC}}]) {{ name mean std unit file {FILE} }}
      labelsConnection(sort: [{{edge: {{position: ASC}}}}]) {{
        edges {{ properties {{ p }}
          node {{ ... on Category {{ name }} ... on Material {{ name }} }} }} }} }}
    sensorOutputs(sort: [{{position: ASC}}]) {{
      id quantity unit length sensor {{ id name }} file {FILE} }} }} }}"""
IPALM_ONE = """query($id: ID!) { measurement(id: $id) { id uploadId method
  estimates { __typename id property { name }
    ... on ContinuousEstimate { elements { name mean std unit } } }
  sensorOutputs { id quantity unit sensor { id name } values } } }"""
PEER_ONE = """query($id: ID!) { measurements(where: {id: {eq: $id}}) { id uploadId method
  estimates(sort: [{position: ASC}]) { id kind property { name }
    elements(sort: [{position: ASC}]) { name mean std unit } }
  sensorOutputs(sort: [{position: ASC}]) { id quantity unit sensor { id name } values } } }"""
WALK = """query($after: String) { measurements(first: 50, after: $after) {
  pageInfo { hasNextPage endCursor } edges { node { id method } } } }"""
KINDS = {"ContinuousEstimate": "continuous", "CategoricalEstimate": "categorical"}


def raw_id(value: str) -> str:
    """The store id of an ipalm ID: ``base64("<Type>:<store id>")`` for nodes and setup
    elements alike; the value itself if it is not one (estimates, sensor outputs)."""
    with contextlib.suppress(ValueError, UnicodeError, binascii.Error):
        type_name, _, raw = base64.urlsafe_b64decode(value.encode("ascii")).decode().partition(":")
        if type_name.isidentifier() and STORE_ID.fullmatch(raw):
            return raw
    return value


def one(items: list[Any]) -> Any:
    """The single item of a peer's to-one relationship (a list there), None if empty."""
    assert len(items) <= 1, items
    return items[0] if items else None


def plain_file(f: dict[str, Any] | None) -> tuple[str, int] | None:
    """A file as (sha256, size)."""
    return (f["sha256"], f["size"]) if f else None


def plain_pose(translation: list[float] | None, rotation: list[float] | None) -> Any:
    """A pose as (translation, rotation), None without one."""
    return None if translation is None else (tuple(translation), tuple(rotation or ()))


def element(e: dict[str, Any]) -> tuple[Any, ...]:
    """An estimate element as (name, mean, std, unit, file)."""
    return (e["name"], e["mean"], e["std"], e["unit"], plain_file(e.get("file")))


def ipalm_measurement(m: dict[str, Any]) -> dict[str, Any]:
    """An ipalm measurement as plain data (what ``peer_measurement`` makes of the peer's)."""
    out: dict[str, Any] = {"id": raw_id(m["id"]), "uploadId": m["uploadId"], "method": m["method"]}
    if "objectInstance" in m:
        o = m["objectInstance"]
        out["object"] = (
            raw_id(o["id"]),
            o["commonName"],
            o["datasetId"],
            o["category"]["name"] if o["category"] else None,
            plain_file(o["file"]),
        )
        out["setup"] = (
            raw_id(m["setup"]["id"]),
            sorted((raw_id(e["id"]), e["type"], e["name"]) for e in m["setup"]["elements"]),
        )
        out["poses"] = tuple(
            plain_pose(p["translation"], p["rotation"]) if p else None
            for p in (m["objectPose"], m["gripperPose"])
        )
        out["image"] = plain_file(m["image"])
    out["estimates"] = [
        (
            x["id"],
            KINDS[x["__typename"]],
            x["property"]["name"],
            [element(e) for e in x.get("elements", [])],
            [(p["label"], p["p"]) for p in x.get("probabilities", [])],
        )
        for x in m["estimates"]
    ]
    out["outputs"] = [
        (
            s["id"],
            s["quantity"],
            s["unit"],
            s.get("length"),
            (raw_id(s["sensor"]["id"]), s["sensor"]["name"]),
            plain_file(s.get("file")),
            s.get("values"),
        )
        for s in m["sensorOutputs"]
    ]
    return out


def peer_measurement(m: dict[str, Any], labels: bool = True) -> dict[str, Any]:
    """A peer's measurement as plain data; ``labels``: its estimates selected label edges."""
    out: dict[str, Any] = {"id": m["id"], "uploadId": m["uploadId"], "method": m["method"]}
    if "objectInstance" in m:
        o = one(m["objectInstance"])
        category = one(o["category"])
        out["object"] = (
            o["id"],
            o["commonName"],
            o["datasetId"],
            category["name"] if category else None,
            plain_file(one(o["file"])),
        )
        s = one(m["setup"])
        out["setup"] = (s["id"], sorted((e["id"], e["type"], e["name"]) for e in s["elements"]))
        out["poses"] = (
            plain_pose(m["objectPoseTranslation"], m["objectPoseRotation"]),
            plain_pose(m["gripperPoseTranslation"], m["gripperPoseRotation"]),
        )
        out["image"] = plain_file(one(m["image"]))

    def estimate(x: dict[str, Any]) -> tuple[Any, ...]:
        edges = x["labelsConnection"]["edges"] if labels else []
        elements = [
            element({**e, "file": one(e["file"])}) if "file" in e else element(e)
            for e in x["elements"]
        ]
        if x["kind"] == "categorical":
            elements = []  # ipalm's selections ask elements of continuous estimates only
        return (
            x["id"],
            x["kind"],
            one(x["property"])["name"],
            elements,
            [(e["node"]["name"], e["properties"]["p"]) for e in edges],
        )

    out["estimates"] = [estimate(x) for x in m["estimates"]]
    out["outputs"] = [
        (
            s["id"],
            s["quantity"],
            s["unit"],
            s.get("length"),
            (one(s["sensor"])["id"], one(s["sensor"])["name"]),
            plain_file(one(s["file"])) if "file" in s else None,
            s.get("values"),
        )
        for s in m["sensorOutputs"]
    ]
    return out


def peer_installed() -> bool:
    """Whether node and the peer's packages are installed."""
    return shutil.which("node") is not None and (PEER / "node_modules" / "@neo4j/graphql").is_dir()


@contextlib.contextmanager
def peer(url: str, log: Path, timeout: float = 120.0) -> Iterator[str]:
    """Run the Node peer on the Neo4j of the store ``url``; yield its GraphQL endpoint."""
    uri, auth, database = parse_url(url)
    env = {**os.environ, "NEO4J_URI": uri, "NEO4J_DATABASE": database}
    if auth:
        env.update(NEO4J_USER=auth[0], NEO4J_PASSWORD=auth[1])
    port = free_port()
    env["PEER_PORT"] = str(port)
    endpoint = f"http://127.0.0.1:{port}/"
    with log.open("w") as out:
        process = subprocess.Popen(
            ["node", str(PEER / "server.js")], env=env, stdout=out, stderr=subprocess.STDOUT
        )
    try:
        deadline = time.monotonic() + timeout
        while True:
            if process.poll() is not None:
                raise RuntimeError(f"the peer exited: {log.read_text()[-2000:]}")
            with contextlib.suppress(httpx.HTTPError):
                response = httpx.post(endpoint, json={"query": "{ __typename }"}, timeout=5)
                if response.status_code == 200:
                    break
            if time.monotonic() > deadline:
                raise RuntimeError(f"the peer did not start: {log.read_text()[-2000:]}")
            time.sleep(0.2)
        yield endpoint
    finally:
        process.terminate()
        process.wait(timeout=30)


def post(client: httpx.Client, url: str, query: str, variables: dict[str, Any]) -> httpx.Request:
    """A GraphQL POST to ``url``."""
    return client.build_request("POST", url, json={"query": query, "variables": variables})


def send(client: httpx.Client, req: httpx.Request) -> tuple[float, dict[str, Any]]:
    """(milliseconds, data) of a request that must succeed (only the exchange is timed)."""
    start = time.perf_counter()
    response = client.send(req)
    elapsed = (time.perf_counter() - start) * 1000
    body = response.json()
    assert response.status_code == 200 and "errors" not in body, body
    data: dict[str, Any] = body["data"]
    return elapsed, data


Pair = tuple[httpx.Request, httpx.Request]


def interleaved(
    client: httpx.Client, pairs: list[Pair], check: Callable[[dict[str, Any], dict[str, Any]], None]
) -> tuple[list[float], list[float]]:
    """Times (ms) of ipalm and of the peer for each (ipalm, peer) request pair after WARMUP;
    their answers are checked with ``check(ipalm data, peer data)``."""
    ours: list[float] = []
    theirs: list[float] = []
    for i, (a, b) in enumerate(pairs):
        if i % 2:
            tb, db = send(client, b)
            ta, da = send(client, a)
        else:
            ta, da = send(client, a)
            tb, db = send(client, b)
        check(da, db)
        if i >= WARMUP:
            ours.append(ta)
            theirs.append(tb)
    return ours, theirs


def walk(client: httpx.Client, base: str) -> tuple[list[str | None], list[str]]:
    """The ``after`` of every full page of 50 on ipalm (in order), and the elasticity ids."""
    cursors: list[str | None] = [None]
    elasticity: list[str] = []
    while True:
        _, data = send(client, post(client, base, WALK, {"after": cursors[-1]}))
        page = data["measurements"]
        nodes = [e["node"] for e in page["edges"]]
        elasticity += [n["id"] for n in nodes if n["method"] == "elasticity"]
        if len(nodes) < 50:
            cursors.pop()
        if not page["pageInfo"]["hasNextPage"]:
            break
        cursors.append(page["pageInfo"]["endCursor"])
    assert cursors and elasticity, "too few measurements"
    return cursors, elasticity


def same_page(ours: dict[str, Any], theirs: dict[str, Any]) -> None:
    """Assert that a page of ipalm and one of the peer hold the same data."""
    a = [ipalm_measurement(e["node"]) for e in ours["measurements"]["edges"]]
    b = [peer_measurement(m) for m in theirs["measurements"]]
    assert len(a) == 50 and a == b, (a[:1], b[:1])


def same_detail(ours: dict[str, Any], theirs: dict[str, Any]) -> None:
    """Assert that one measurement with its series reads the same from both."""
    (b,) = [peer_measurement(m, labels=False) for m in theirs["measurements"]]
    a = ipalm_measurement(ours["measurement"])
    assert [len(o[-1]) for o in a["outputs"]] == [183] * 3, a["outputs"]
    assert a == b, (a, b)


def label_count(data: dict[str, Any]) -> int:
    """How many label probabilities a page of ipalm holds."""
    nodes = (e["node"] for e in data["measurements"]["edges"])
    return sum(len(x.get("probabilities", [])) for n in nodes for x in n["estimates"])


def measure(base: str, endpoint: str, runs: int) -> list[tuple[str, list[float], list[float]]]:
    """Time (a), (b) and (c) on ipalm at ``base`` and the peer at ``endpoint``."""
    rng = random.Random(0)
    ipalm_url = f"{base}/graphql"
    results = []
    with httpx.Client(timeout=120.0) as client:
        cursors, elasticity = walk(client, ipalm_url)
        _, sample = send(client, post(client, ipalm_url, IPALM_PAGE, {"after": cursors[0]}))
        print(f"  a page holds {label_count(sample)} label probabilities (the first page)")

        def trivial(a: dict[str, Any], b: dict[str, Any]) -> None:
            assert a == b == {"__typename": "Query"}, (a, b)

        pairs = [
            (
                post(client, ipalm_url, "{ __typename }", {}),
                post(client, endpoint, "{ __typename }", {}),
            )
            for _ in range(WARMUP + 2 * runs)
        ]
        results.append(("(a) { __typename }", *interleaved(client, pairs, trivial)))

        pages = [rng.randrange(len(cursors)) for _ in range(WARMUP + runs)]
        pairs = [
            (
                post(client, ipalm_url, IPALM_PAGE, {"after": cursors[k]}),
                post(client, endpoint, PEER_PAGE, {"offset": 50 * k}),
            )
            for k in pages
        ]
        results.append(("(b) page of 50, nested", *interleaved(client, pairs, same_page)))

        ids = [rng.choice(elasticity) for _ in range(WARMUP + runs)]
        pairs = [
            (
                post(client, ipalm_url, IPALM_ONE, {"id": g}),
                post(client, endpoint, PEER_ONE, {"id": raw_id(g)}),
            )
            for g in ids
        ]
        results.append(("(c) one, raw series", *interleaved(client, pairs, same_detail)))
    checked = sum(WARMUP + len(ours) for _, ours, _ in results)
    print(f"  every one of the {checked} pairs of answers was equal")
    return results


def table(results: list[tuple[str, list[float], list[float]]]) -> None:
    """Print operation, p50/p95 of each system, the ratio ipalm / peer and the target."""
    print(
        f"  {'operation (ms)':<24} {'ipalm p50':>9} {'p95':>6} {'peer p50':>9} {'p95':>6}"
        f" {'ipalm/peer':>10}  target"
    )
    for label, ours, theirs in results:
        a, b = percentile(ours, 0.5), percentile(theirs, 0.5)
        ratio = a / b
        target = ""
        if label.startswith("(b)"):
            target = f"<= {PAGE_TARGET} {'ok' if ratio <= PAGE_TARGET else 'MISSED'}"
        print(
            f"  {label:<24} {a:9.1f} {percentile(ours, 0.95):6.1f} {b:9.1f}"
            f" {percentile(theirs, 0.95):6.1f} {ratio:10.2f}  {target}".rstrip()
        )


def run(n: int, runs: int) -> None:
    """Fill a fresh Neo4j store, serve it with ipalm and the peer, time both and print."""
    with tempfile.TemporaryDirectory() as tmp, contextlib.ExitStack() as stack:
        files_dir = f"{tmp}/files"
        url = stack.enter_context(neo4j_uri())
        neo = Neo4jStore(url, FileStore(files_dir))
        neo.drop_everything()
        stack.callback(neo.close)
        stack.callback(neo.drop_everything)
        start = time.perf_counter()
        fill(url, files_dir, n)
        print(f"  {n} measurements written in {time.perf_counter() - start:.1f} s")
        os.environ["IPALM_RESPONSE_CACHE_BYTES"] = "0"
        try:
            base = stack.enter_context(serve(url, Path(files_dir)))
        finally:
            del os.environ["IPALM_RESPONSE_CACHE_BYTES"]
        endpoint = stack.enter_context(peer(url, Path(tmp) / "peer.log"))
        table(measure(base, endpoint, runs))


def main() -> None:
    """Parse arguments, check the peer's install and run the comparison."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("-n", type=int, default=400, help="measurements in the store")
    parser.add_argument("--runs", type=int, default=200, help="timed requests per operation")
    args = parser.parse_args()
    if not peer_installed():
        print(
            "the peer is not installed: install Node.js 20 and run"
            " `npm ci --prefix bench/peers` from the repository root",
            file=sys.stderr,
        )
        sys.exit(2)
    print(
        f"peers: ipalm serve (response cache off) and @neo4j/graphql 7 + Apollo Server 4 on the"
        f" same Neo4j, {args.n} measurements shaped like the 2022 uploads, one keep-alive"
        f" client, interleaved, {args.runs} timed runs each, on {os.cpu_count()} cores"
    )
    run(args.n, args.runs)


if __name__ == "__main__":
    main()
