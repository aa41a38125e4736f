"""The HTTP layer's defences (issue 21): security headers, trusted hosts, the CSRF header on
multipart requests, one Authorization header, GraphQL-over-HTTP media types and status codes,
checked multipart maps and Upload arguments, category names with '/', the access log."""

from __future__ import annotations

import json
import logging
from collections.abc import Iterator
from typing import Any

import pytest
from starlette.testclient import TestClient

from ipalm.graph.store import GraphStore
from ipalm.schema.settings import Settings
from ipalm.server.app import create_app
from tests.api_client import UPLOAD, Api
from tests.samples import legacy_shaped_document
from tests.schema.test_api import make_api

REGISTER = (
    'mutation { register(input: {username: "mallory", email: "m@example.org",'
    ' organization: "Evil", password: "a long passphrase"}) { username } }'
)
GRAPHQL_RESPONSE = "application/graphql-response+json"


@pytest.fixture
def api(bare_store: GraphStore) -> Iterator[Api]:
    yield from make_api(bare_store)


def client_with(store: GraphStore, **settings: Any) -> TestClient:
    """A TestClient of an app over ``store`` with ``settings`` (start it with ``with``)."""
    return TestClient(create_app(Settings(seed_on_empty=False, **settings), store=store))


# -- 2. security headers on pages and /graphql ------------------------------------------------


@pytest.mark.parametrize("path", ["/", "/categories", "/objects", "/docs", "/no-such-page"])
def test_pages_have_a_policy_against_framing_and_referrers(api: Api, path: str) -> None:
    response = api.client.get(path)
    assert response.headers["content-type"].startswith("text/html")
    csp = response.headers["content-security-policy"]
    assert "frame-ancestors 'none'" in csp and "object-src 'none'" in csp
    assert "default-src 'self'" in csp
    script_src = csp.split("script-src", 1)[1].split(";", 1)[0]
    assert "'unsafe-inline'" not in script_src and "'unsafe-eval'" not in script_src
    assert response.headers["x-frame-options"] == "DENY"
    assert response.headers["referrer-policy"] == "no-referrer"
    assert response.headers["x-content-type-options"] == "nosniff"


def test_graphql_answers_and_the_playground_have_policies(api: Api) -> None:
    answer = api.client.post("/graphql", json={"query": "{ __typename }"})
    assert answer.headers["content-security-policy"].startswith("default-src 'none'")
    assert answer.headers["x-frame-options"] == "DENY"
    assert answer.headers["referrer-policy"] == "no-referrer"
    page = api.client.get("/graphql", headers={"Accept": "text/html"})
    assert page.status_code == 200 and "GraphiQL" in page.text
    csp = page.headers["content-security-policy"]
    script_src = csp.split("script-src", 1)[1].split(";", 1)[0]
    assert "'sha256-" in script_src and "'unsafe-inline'" not in script_src
    assert "frame-ancestors 'none'" in csp
    assert page.headers["x-frame-options"] == "DENY"


def test_hsts_only_over_https(api: Api, bare_store: GraphStore) -> None:
    assert "strict-transport-security" not in api.client.get("/healthz").headers
    secure = TestClient(
        create_app(Settings(seed_on_empty=False), store=bare_store), base_url="https://testserver"
    )
    with secure:
        for path in ("/healthz", "/"):
            hsts = secure.get(path).headers["strict-transport-security"]
            assert hsts == "max-age=31536000", path
    with client_with(bare_store, public_url="https://ipalm.example.org") as client:
        # behind a TLS proxy that is not trusted to say so, the public URL decides
        assert client.get("/healthz").headers["strict-transport-security"].startswith("max-age=")


# -- 3. the Host header -----------------------------------------------------------------------


def test_an_untrusted_host_is_refused(api: Api) -> None:
    for path in ("/healthz", "/objects/", "/graphql"):
        response = api.client.get(path, headers={"Host": "evil.example"})
        assert response.status_code == 400, path
        assert "Host" in response.json()["errors"][0]["message"]
        assert "evil.example" not in response.headers.get("location", "")


def upload_with_an_image(api: Api) -> str:
    """Upload a 2022-shaped document with its camera image; the measurement's global ID."""
    token = api.user("alice")
    doc = legacy_shaped_document(0, kind="cat-vision")
    out = api.gql(
        UPLOAD,
        {"document": doc, "files": [{"name": "img_cam1.png", "file": None}]},
        token,
        {"variables.files.0.file": ("img_cam1.png", b"\x89PNG\r\n\x1a\n")},
    )["uploadMeasurement"]
    measurement: str = out["measurement"]["id"]
    return measurement


def image_url(api: Api, measurement: str, host: str) -> str:
    """The URL the API gives for the measurement's image, asked with ``Host: host``."""
    query = "query($id: ID!) { measurement(id: $id) { sensorOutputs { file { url } } } }"
    response = api.client.post(
        "/graphql", json={"query": query, "variables": {"id": measurement}}, headers={"Host": host}
    )
    url: str = response.json()["data"]["measurement"]["sensorOutputs"][0]["file"]["url"]
    return url


def test_file_urls_come_from_the_public_url_not_from_host(bare_store: GraphStore) -> None:
    with client_with(bare_store, public_url="https://ipalm.example.org/") as client:
        api = Api(client, bare_store)
        measurement = upload_with_an_image(api)
        for host in ("ipalm.example.org", "localhost:8000"):
            url = image_url(api, measurement, host)
            assert url.startswith("https://ipalm.example.org/files/"), url
        refused = client.get("/healthz", headers={"Host": "evil.example"})
        assert refused.status_code == 400


def test_without_a_public_url_file_urls_use_the_socket_address(api: Api) -> None:
    measurement = upload_with_an_image(api)
    url = image_url(api, measurement, "localhost:9999")  # trusted (loopback), not reflected
    assert url.startswith("http://testserver/files/"), url  # the TestClient's server address


def test_allowed_hosts_star_trusts_any_host(bare_store: GraphStore) -> None:
    with client_with(bare_store, allowed_hosts=("*",)) as client:
        assert client.get("/healthz", headers={"Host": "anything.example"}).status_code == 200


# -- 4. CSRF: multipart requests need a non-simple header -----------------------------------


def multipart_register(client: TestClient, headers: dict[str, str]) -> Any:
    return client.post(
        "/graphql",
        data={"operations": json.dumps({"query": REGISTER}), "map": json.dumps({"0": []})},
        files={"0": ("x.txt", b"x", "text/plain")},
        headers=headers,
    )


def test_a_cross_site_multipart_request_is_refused(api: Api) -> None:
    response = multipart_register(api.client, {"Origin": "http://evil.example"})
    assert response.status_code == 400
    error = response.json()["errors"][0]
    assert error["extensions"]["code"] == "BAD_REQUEST"
    assert "GraphQL-Require-Preflight" in error["message"]
    assert api.store.get_user("mallory") is None


def test_a_multipart_request_with_the_header_runs(api: Api) -> None:
    response = multipart_register(api.client, {"GraphQL-Require-Preflight": "1"})
    assert response.status_code == 200, response.text
    assert response.json()["data"]["register"]["username"] == "mallory"


# -- 6. 401 and GraphQL-over-HTTP -------------------------------------------------------------


def test_a_bad_token_is_401_with_www_authenticate(api: Api) -> None:
    response = api.client.post(
        "/graphql", json={"query": "{ __typename }"}, headers={"Authorization": "Bearer nope"}
    )
    assert response.status_code == 401
    assert response.headers["www-authenticate"].startswith("Bearer")


@pytest.mark.parametrize("query", ["{ nope }", "{ measurements(", "query($a: Int!) { __typename }"])
def test_request_errors_have_no_data(api: Api, query: str) -> None:
    legacy = api.client.post("/graphql", json={"query": query})
    assert legacy.status_code == 200
    assert legacy.headers["content-type"].startswith("application/json")
    assert "data" not in legacy.json() and legacy.json()["errors"]
    spec = api.client.post("/graphql", json={"query": query}, headers={"Accept": GRAPHQL_RESPONSE})
    assert spec.status_code == 400
    assert spec.headers["content-type"].startswith(GRAPHQL_RESPONSE)
    assert "data" not in spec.json() and spec.json()["errors"]


def test_execution_errors_keep_data_and_200_in_the_spec_media_type(api: Api) -> None:
    response = api.client.post(
        "/graphql",
        json={"query": "mutation { revokeToken }"},
        headers={"Accept": f"{GRAPHQL_RESPONSE}, application/json;q=0.9"},
    )
    assert response.status_code == 200
    assert response.headers["content-type"].startswith(GRAPHQL_RESPONSE)
    body = response.json()
    assert "data" in body and body["errors"][0]["extensions"]["code"] == "UNAUTHENTICATED"
    ok = api.client.post(
        "/graphql", json={"query": "{ __typename }"}, headers={"Accept": GRAPHQL_RESPONSE}
    )
    assert ok.status_code == 200 and ok.json() == {"data": {"__typename": "Query"}}


def test_a_mutation_by_get_is_405(api: Api) -> None:
    query = {"query": "mutation { revokeToken }"}
    response = api.client.get("/graphql", params=query, headers={"Accept": GRAPHQL_RESPONSE})
    assert response.status_code == 405 and response.headers["allow"] == "POST"
    assert "GET" in response.json()["errors"][0]["message"]


def test_json_preferred_over_the_spec_media_type_stays_json(api: Api) -> None:
    response = api.client.post(
        "/graphql",
        json={"query": "{ nope }"},
        headers={"Accept": f"application/json, {GRAPHQL_RESPONSE};q=0.5"},
    )
    assert response.status_code == 200
    assert response.headers["content-type"].startswith("application/json")


# -- 7. bad multipart maps and huge integers ------------------------------------------------

OPS = json.dumps(
    {
        "query": "mutation($f: [FileInput!]) { uploadMeasurement(document: {}, files: $f)"
        " { accepted } }",
        "variables": {"f": [{"name": "a", "file": None}], "s": "text", "n": None},
    }
)


@pytest.mark.parametrize(
    ("mapping", "phrase"),
    [
        ({"0": ["variables.f.5.file"]}, "index 5 is missing"),
        ({"0": ["variables.f.x.file"]}, "'x' is not an index"),
        ({"0": ["variables.s.x"]}, "is str"),
        ({"0": ["variables.n.x"]}, "is null"),
        ({"0": ["variables.f.0.name"]}, "must hold null"),
        ({"0": ["variables.nothere.0"]}, "is missing"),
        ({"0": "variables.f.0.file"}, "list of paths"),
        ({"0": [5]}, "list of paths"),
        ([5], "JSON object"),
        ({"9": ["variables.f.0.file"]}, "missing"),
    ],
)
def test_a_bad_map_path_is_400_naming_it(api: Api, mapping: Any, phrase: str) -> None:
    token = api.user("alice")
    response = api.client.post(
        "/graphql",
        data={"operations": OPS, "map": json.dumps(mapping)},
        files={"0": ("a", b"x", "text/plain")},
        headers={"Authorization": f"Bearer {token}", "GraphQL-Require-Preflight": "1"},
    )
    assert response.status_code == 400, response.text
    error = response.json()["errors"][0]
    assert error["extensions"]["code"] == "BAD_REQUEST"
    assert phrase in error["message"], error["message"]


@pytest.mark.parametrize("where", ["variables", "operations"])
def test_an_integer_of_5000_digits_is_400(api: Api, where: str) -> None:
    body = '{"query": "{ __typename }", "variables": {"n": ' + "7" * 5000 + "}}"
    if where == "variables":
        response = api.client.post(
            "/graphql", content=body, headers={"Content-Type": "application/json"}
        )
    else:
        response = api.client.post(
            "/graphql",
            data={"operations": body, "map": "{}"},
            files={"0": ("a", b"x", "text/plain")},
            headers={"GraphQL-Require-Preflight": "1"},
        )
    assert response.status_code == 400, response.text
    message = response.json()["errors"][0]["message"]
    assert "4300 digits" in message


# -- 8. Upload arguments given a string or an object -----------------------------------------

SUBMIT = (
    'mutation { submitBenchmark(task: "ycb-mass", setup: "s", algorithm: "https://x.org/a",'
    ' modality: "depth", file: %s) { accepted } }'
)
ONE = 'mutation { uploadMeasurement(document: {}, files: [{name: "a", file: %s}]) { accepted } }'
BATCH = (
    'mutation { uploadMeasurements(uploads: [{document: {upload_id: "u"},'
    ' files: [{name: "a", file: %s}]}]) { accepted errors { path message } } }'
)


@pytest.mark.parametrize("value", ['"abc"', "{}", '{read: "x"}', "5"])
@pytest.mark.parametrize(("query", "path"), [(SUBMIT, "file"), (ONE, "files[0].file")])
def test_an_upload_given_a_value_is_bad_user_input(
    api: Api, query: str, path: str, value: str
) -> None:
    token = api.user("alice")
    error = api.error(query % value, token=token)
    assert error["extensions"]["code"] == "BAD_USER_INPUT", error
    assert [f["path"] for f in error["extensions"]["fields"]] == [path]
    assert "multipart" in error["extensions"]["fields"][0]["message"]


@pytest.mark.parametrize("value", ["abc", {}, {"read": "x"}, 5])
def test_an_upload_given_a_json_variable_is_bad_user_input(api: Api, value: Any) -> None:
    token = api.user("alice")
    query = "mutation($f: [FileInput!]) { uploadMeasurement(document: {}, files: $f) { accepted } }"
    error = api.error(query, {"f": [{"name": "a", "file": value}]}, token)
    assert error["extensions"]["code"] == "BAD_USER_INPUT", error
    assert [f["path"] for f in error["extensions"]["fields"]] == ["files[0].file"]


def test_an_upload_in_a_batch_given_a_string_refuses_that_document(api: Api) -> None:
    token = api.user("alice")
    data = api.gql(BATCH % '"abc"', token=token)
    (result,) = data["uploadMeasurements"]
    assert result["accepted"] is False
    assert [e["path"] for e in result["errors"]] == ["uploads[0].files[0].file"]


# -- 9. category names with '/', two Authorization headers, the access log -------------------


def test_a_category_whose_name_has_a_slash_has_a_page(api: Api) -> None:
    api.store.upsert_category("cups/mugs", ["container"])
    listing = api.client.get("/categories")
    assert 'href="/categories/cups/mugs"' in listing.text
    page = api.client.get("/categories/cups/mugs")
    assert page.status_code == 200, page.text
    assert "cups/mugs" in page.text


def test_two_authorization_headers_are_refused(api: Api) -> None:
    token = api.user("alice")
    response = api.client.post(
        "/graphql",
        json={"query": "{ __typename }"},
        headers=[("Authorization", f"Bearer {token}"), ("Authorization", "Bearer other")],
    )
    assert response.status_code == 400
    assert "Authorization" in response.json()["errors"][0]["message"]


def test_a_get_mutation_leaves_no_password_in_the_access_log(
    bare_store: GraphStore, caplog: pytest.LogCaptureFixture
) -> None:
    from ipalm.server.accesslog import ACCESS_LOGGER

    with client_with(bare_store):
        logger = logging.getLogger(ACCESS_LOGGER)
        with caplog.at_level(logging.INFO, logger=ACCESS_LOGGER):
            # What uvicorn logs for a request (uvicorn/protocols/http/h11_impl.py).
            logger.info(
                '%s - "%s %s HTTP/%s" %d',
                "127.0.0.1:5000",
                "GET",
                '/graphql?query=mutation{login(username:"a",password:"hunter2hunter2")}',
                "1.1",
                405,
            )
            logger.info(
                '%s - "%s %s HTTP/%s" %d', "127.0.0.1:5000", "GET", "/objects?q=x", "1.1", 200
            )
    text = caplog.text
    assert "hunter2" not in text and "/graphql?…" in text
    assert "/objects?q=x" in text
