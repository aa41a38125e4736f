"""``/files/{sha256}``: inline only for a passive type that the content confirms, every file
sandboxed; through the ASGI app and through a real uvicorn on 127.0.0.1."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from ipalm.graph.store import GraphStore
from ipalm.schema import auth
from tests.api_client import UPLOAD, Api
from tests.live_server import serve_in_thread
from tests.samples import legacy_shaped_document
from tests.schema.test_api import file_variables, make_api

PNG = b"\x89PNG\r\n\x1a\n" + b"\x00" * 32
SCRIPT = b"<html><script>alert(document.domain)</script></html>"

FILE_URL = "query($id: ID!) { measurement(id: $id) { sensorOutputs { file { url } } } }"

#: File names a browser would run as markup or script if served as their type, inline.
ACTIVE_NAMES = ["x.html", "x.htm", "X.HTML", "x.svg", "x.xhtml", "x.xml", "x.js", "k.png;.html"]


@pytest.fixture
def api(bare_store: GraphStore) -> Iterator[Api]:
    yield from make_api(bare_store)


def upload_image(api: Api, token: str, name: str, content: bytes, index: int) -> str:
    """Upload a document whose camera image is ``name`` with ``content``; the file's URL."""
    doc = legacy_shaped_document(index, kind="cat-vision")
    doc["sensor_outputs"][0]["file"] = name
    variables, parts = file_variables(doc)
    parts = {path: (name, content) for path in parts}  # the one file, under its new name
    variables = [{"name": name, "file": None}]
    out = api.gql(UPLOAD, {"document": doc, "files": variables}, token, parts)
    out = out["uploadMeasurement"]
    assert out["accepted"], out
    data = api.gql(FILE_URL, {"id": out["measurement"]["id"]})
    url: str = data["measurement"]["sensorOutputs"][0]["file"]["url"]
    return url


def assert_attachment(response: Any) -> None:
    assert response.status_code == 200
    assert response.headers["content-type"] == "application/octet-stream"
    assert response.headers["content-disposition"].startswith("attachment")
    assert response.headers["content-security-policy"].startswith("sandbox")
    assert response.headers["x-content-type-options"] == "nosniff"


@pytest.mark.parametrize("name", ACTIVE_NAMES)
def test_markup_and_scripts_are_served_as_sandboxed_attachments(api: Api, name: str) -> None:
    token = api.user("alice")
    url = upload_image(api, token, name, SCRIPT, 0)
    served = api.client.get(url)
    assert served.content == SCRIPT
    assert_attachment(served)


def test_a_png_claim_that_the_content_does_not_confirm_is_an_attachment(api: Api) -> None:
    token = api.user("alice")
    url = upload_image(api, token, "x.png", SCRIPT, 0)
    assert_attachment(api.client.get(url))


def test_a_real_png_is_served_inline_and_sandboxed(api: Api) -> None:
    token = api.user("alice")
    served = api.client.get(upload_image(api, token, "x.png", PNG, 0))
    assert served.status_code == 200 and served.content == PNG
    assert served.headers["content-type"] == "image/png"
    assert "content-disposition" not in served.headers
    assert served.headers["content-security-policy"].startswith("sandbox")
    assert served.headers["x-content-type-options"] == "nosniff"


def test_through_a_real_uvicorn(bare_store: GraphStore, tmp_path: Path) -> None:
    bare_store.setup()
    bare_store.create_user("alice", "a@example.org", "CTU", auth.hash_password("a long pass"))
    token = auth.new_token()
    bare_store.create_token("alice", auth.token_hash(token), "t")
    with (
        serve_in_thread(bare_store.url, tmp_path / "files") as base,
        httpx.Client(base_url=base, timeout=30) as client,
    ):
        doc = legacy_shaped_document(0, kind="cat-vision")
        doc["sensor_outputs"][0]["file"] = "k.png;.html"
        variables = {"document": doc, "files": [{"name": "k.png;.html", "file": None}]}
        response = client.post(
            "/graphql",
            data={
                "operations": json.dumps({"query": UPLOAD, "variables": variables}),
                "map": json.dumps({"0": ["variables.files.0.file"]}),
            },
            files={"0": ("k.png;.html", SCRIPT, "text/html")},
            headers={"Authorization": f"Bearer {token}", "GraphQL-Require-Preflight": "1"},
        )
        out = response.json()["data"]["uploadMeasurement"]
        assert out["accepted"], out
        mid = out["measurement"]["id"]
        data = client.post("/graphql", json={"query": FILE_URL, "variables": {"id": mid}})
        data = data.json()["data"]
        file_url = data["measurement"]["sensorOutputs"][0]["file"]["url"]
        assert file_url.startswith(base + "/files/")
        assert_attachment(client.get(file_url))
