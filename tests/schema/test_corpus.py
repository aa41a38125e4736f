"""The bad-input corpus (``tests/corpus/*.jsonl``) through the real ASGI app, on both backends.

Every case must be answered below 500 with its documented code and a message (or field path)
naming what is wrong, and must leave the store exactly as it was (``store_digest``). A
hypothesis test breaks one field of a valid document at a time with a value of the wrong kind.
"""

from __future__ import annotations

import copy
import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from starlette.testclient import TestClient

from ipalm.benchmark.tasks import install_tasks
from ipalm.graph.files import FileStore
from ipalm.graph.registry import open_store
from ipalm.graph.store import GraphStore
from ipalm.schema import auth
from ipalm.schema.settings import Settings
from ipalm.server.app import create_app
from tests.conftest import NEO4J_SKIP, NEO4J_URI
from tests.corpus.make_corpus import BASE_FILES, UPLOAD, base
from tests.store_digest import store_digest

CORPUS = Path(__file__).resolve().parents[1] / "corpus"
MAX_BODY = 20 * 1024 * 1024
BATCH = (
    "mutation B($uploads: [UploadInput!]!) { uploadMeasurements(uploads: $uploads) {"
    " accepted uploadId errors { path message } } }"
)


def load_cases() -> list[dict[str, Any]]:
    """Every case of every corpus file."""
    cases = []
    for path in sorted(CORPUS.glob("*.jsonl")):
        cases += [json.loads(line) for line in path.read_text("utf-8").splitlines() if line]
    return cases


CASES = load_cases()


def expand(value: Any) -> Any:
    """Replace every ``{"$repeat": v, "$times": n}`` by a list of n copies of v."""
    if isinstance(value, dict):
        if set(value) == {"$repeat", "$times"}:
            return [copy.deepcopy(value["$repeat"]) for _ in range(value["$times"])]
        return {k: expand(v) for k, v in value.items()}
    if isinstance(value, list):
        return [expand(v) for v in value]
    return value


@dataclass
class Target:
    """An app over a store holding one valid upload, and a token of its user."""

    client: TestClient
    store: GraphStore
    token: str

    def headers(self, token: str | None) -> dict[str, str]:
        """The Authorization header for a case's ``token``."""
        if token in (None, "valid"):
            return {"Authorization": f"Bearer {self.token}"}
        if token == "none":
            return {}
        return {"Authorization": token}

    def send(self, request: dict[str, Any]) -> tuple[int, Any]:
        """Send one corpus request; the status and the JSON body."""
        request = expand(request)
        headers = self.headers(request.get("token"))
        # Multipart requests carry the header of the CSRF check unless a case leaves it out.
        preflight = {"GraphQL-Require-Preflight": "1"} if request.get("preflight", True) else {}
        kind = request["kind"]
        if kind == "upload":
            files = request.get("files") or {}
            if request.get("batch"):
                query = BATCH
                variables: dict[str, Any] = {
                    "uploads": [
                        {
                            "document": request["document"],
                            "files": [{"name": n, "file": None} for n in files],
                        }
                    ]
                }
                paths = [f"variables.uploads.0.files.{i}.file" for i in range(len(files))]
            else:
                query = UPLOAD
                variables = {
                    "document": request["document"],
                    "files": [{"name": n, "file": None} for n in files],
                }
                paths = [f"variables.files.{i}.file" for i in range(len(files))]
            operations = json.dumps({"query": query, "variables": variables})
            if not files:
                response = self.client.post(
                    "/graphql",
                    content=operations,
                    headers={**headers, "Content-Type": "application/json"},
                )
            else:
                response = self.client.post(
                    "/graphql",
                    headers={**headers, **preflight},
                    data={
                        "operations": operations,
                        "map": json.dumps({str(i): [p] for i, p in enumerate(paths)}),
                    },
                    files={
                        str(i): (name, content.encode(), "application/octet-stream")
                        for i, (name, content) in enumerate(files.items())
                    },
                )
        elif kind == "graphql":
            body = {"query": request["query"], "variables": request.get("variables") or {}}
            response = self.client.post(
                "/graphql", json=body, headers={**headers, **request.get("headers", {})}
            )
        elif kind == "raw":
            if "body_hex" in request:
                content = bytes.fromhex(request["body_hex"])
            else:
                content = request["body"].encode("utf-8")
            if request.get("pad_to_limit"):
                content = content.ljust(MAX_BODY + 1, b" ")
            response = self.client.post(
                "/graphql",
                content=content,
                headers={**headers, "Content-Type": request["content_type"]},
            )
        else:
            assert kind == "multipart"
            response = self.client.post(
                "/graphql",
                headers={**headers, **preflight, **request.get("headers", {})},
                data={"operations": request["operations"], "map": request["map"]},
                files={
                    key: (name, content.encode(), "application/octet-stream")
                    for key, (name, content) in request["files"].items()
                },
            )
        try:
            payload = response.json()
        except ValueError:
            payload = response.text
        return response.status_code, payload


def names_field(path: str, field: str) -> bool:
    """Whether an error path is the expected field or lies inside it."""
    return path == field or path.startswith((f"{field}.", f"{field}["))


def check(status: int, body: Any, expect: dict[str, Any], batch: bool = False) -> None:
    """Assert that a response is the expected refusal."""
    assert status < 500, body
    assert status == expect["status"], body
    assert isinstance(body, dict), body
    field = expect["field"]
    if batch:
        (result,) = body["data"]["uploadMeasurements"]
        assert result["accepted"] is False, body
        assert any(names_field(e["path"], field) for e in result["errors"]), body
        return
    assert body.get("errors"), body
    error = body["errors"][0]
    extensions = error.get("extensions", {})
    assert extensions.get("code") == expect["code"], body
    if extensions.get("fields"):
        paths = [f["path"] for f in extensions["fields"]]
        assert any(names_field(p, field) for p in paths), (field, paths)
        assert all(f["message"] for f in extensions["fields"]), body
    else:
        assert field.lower() in error["message"].lower(), (field, error["message"])


def make_target(store: GraphStore) -> Iterator[Target]:
    """An app over ``store`` with user alice, her token and one valid upload stored."""
    store.setup()
    install_tasks(store)  # the benchmark's tasks, for the hardening-accounts cases
    store.create_user("alice", "alice@example.org", "CTU")
    token = auth.new_token()
    store.create_token("alice", auth.token_hash(token), "corpus")
    app = create_app(Settings(seed_on_empty=False, max_body_bytes=MAX_BODY), store=store)
    with TestClient(app) as client:
        target = Target(client, store, token)
        seed = base()
        seed["upload_id"] = "corpus-seed"
        status, body = target.send({"kind": "upload", "document": seed, "files": BASE_FILES})
        assert status == 200 and "errors" not in body, body
        assert body["data"]["uploadMeasurement"]["accepted"] is True
        yield target


@pytest.fixture(scope="module", params=["sqlite", "neo4j"])
def target(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[Target]:
    """The corpus target on each backend."""
    tmp = tmp_path_factory.mktemp(f"corpus-{request.param}")
    if request.param == "sqlite":
        store = open_store(f"sqlite:///{tmp}/ipalm.db", str(tmp / "files"))
        yield from make_target(store)
        store.close()
        return
    if not NEO4J_URI:
        pytest.skip(NEO4J_SKIP)
    from ipalm.graph.neo4j import Neo4jStore

    neo = request.getfixturevalue("neo4j_session")
    assert isinstance(neo, Neo4jStore)
    neo.drop_everything()
    neo.files = FileStore(tmp / "files")
    yield from make_target(neo)


def test_the_corpus_is_big_enough() -> None:
    assert len(CASES) >= 200
    assert len({c["id"] for c in CASES}) == len(CASES), "case ids must be unique"


@pytest.mark.parametrize("case", CASES, ids=[c["id"] for c in CASES])
def test_corpus_case(target: Target, case: dict[str, Any]) -> None:
    before = store_digest(target.store)
    status, body = target.send(case["request"])
    check(status, body, case["expect"], batch=bool(case["request"].get("batch")))
    assert store_digest(target.store) == before, "a refused request changed the store"


# -- hypothesis: one field of a valid document broken --------------------------------------


def leaves(node: Any, path: tuple[str | int, ...] = ()) -> list[tuple[tuple[str | int, ...], Any]]:
    """Every leaf of a document (a list of numbers counts as one leaf) with its path."""
    if isinstance(node, dict):
        return [leaf for k, v in node.items() for leaf in leaves(v, (*path, k))]
    if isinstance(node, list) and node and not all(isinstance(v, float | int) for v in node):
        return [leaf for i, v in enumerate(node) for leaf in leaves(v, (*path, i))]
    return [(path, node)]


LEAVES = leaves(base())


def served_path(path: tuple[str | int, ...]) -> tuple[str | int, ...]:
    """The path as the server names it: an euler rotation's keys under ``rotation.euler``."""
    if len(path) >= 2 and path[-2] == "rotation" and path[-1] in ("unit", "order"):
        return (*path[:-1], "euler", path[-1])
    return path


def show(path: tuple[str | int, ...]) -> str:
    """A path as the server writes it: ``estimates[0].elements[0].mean``."""
    out = ""
    for key in path:
        out += f"[{key}]" if isinstance(key, int) else (f".{key}" if out else key)
    return out


def wrong_for(value: Any) -> st.SearchStrategy[Any]:
    """Values of a JSON kind other than ``value``'s."""
    text = st.text(max_size=20)
    number = st.floats(allow_nan=False, allow_infinity=False) | st.integers(-(10**6), 10**6)
    containers = st.lists(st.integers(), max_size=3) | st.dictionaries(text, text, max_size=2)
    if isinstance(value, bool):
        return text | number | containers
    if isinstance(value, int | float):
        return text | st.booleans() | containers
    if isinstance(value, str):
        return number | st.booleans() | containers
    return text | number | st.booleans() | st.dictionaries(text, number, max_size=2)


@st.composite
def one_field_broken(draw: st.DrawFn) -> tuple[dict[str, Any], str]:
    """A valid document with one leaf replaced by a value of the wrong kind, and its path."""
    path, value = draw(st.sampled_from(LEAVES))
    doc = base()
    doc["upload_id"] = f"hypothesis-{draw(st.integers(0, 10**9))}"
    node: Any = doc
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = draw(wrong_for(value))
    return doc, show(served_path(path))


@settings(
    max_examples=60,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(broken=one_field_broken())
def test_one_broken_field_is_refused_by_name(
    target: Target, broken: tuple[dict[str, Any], str]
) -> None:
    doc, field = broken
    before = store_digest(target.store)
    status, body = target.send({"kind": "upload", "document": doc, "files": BASE_FILES})
    assert status == 200, body
    error = body["errors"][0]
    assert error["extensions"]["code"] == "BAD_USER_INPUT", body
    paths = [f["path"] for f in error["extensions"]["fields"]]
    assert any(names_field(p, field) for p in paths), (field, paths)
    assert store_digest(target.store) == before
