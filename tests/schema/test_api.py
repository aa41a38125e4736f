"""The GraphQL API through the real ASGI app, on both backends."""

from __future__ import annotations

import copy
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from starlette.testclient import TestClient

from ipalm.graph.store import GraphStore
from ipalm.schema import auth
from ipalm.schema.ids import to_global_id
from ipalm.schema.schema import schema_sdl
from ipalm.schema.settings import Settings
from ipalm.server.app import create_app
from tests.api_client import UPLOAD, Api
from tests.samples import legacy_shaped_document, sample_files

ROOT = Path(__file__).resolve().parents[2]


def make_api(store: GraphStore, **settings: Any) -> Iterator[Api]:
    app = create_app(Settings(seed_on_empty=False, **settings), store=store)
    with TestClient(app) as client:
        yield Api(client, store)


@pytest.fixture
def api(bare_store: GraphStore) -> Iterator[Api]:
    yield from make_api(bare_store)


def file_variables(
    doc: dict[str, Any],
) -> tuple[list[dict[str, Any]], dict[str, tuple[str, bytes]]]:
    """The files of a sample document as FileInput variables and multipart parts."""
    files = sample_files(doc)
    variables = [{"name": name, "file": None} for name in files]
    parts = {
        f"variables.files.{i}.file": (name, data) for i, (name, data) in enumerate(files.items())
    }
    return variables, parts


def upload(api: Api, token: str, doc: dict[str, Any]) -> dict[str, Any]:
    variables, parts = file_variables(doc)
    result: dict[str, Any] = api.gql(UPLOAD, {"document": doc, "files": variables}, token, parts)[
        "uploadMeasurement"
    ]
    return result


def test_the_committed_schema_is_the_served_schema() -> None:
    committed = (ROOT / "schema.graphql").read_text()
    assert committed == schema_sdl(), "schema changed: run `ipalm schema > schema.graphql`"


def test_healthz(api: Api) -> None:
    response = api.client.get("/healthz")
    assert response.status_code == 200
    assert response.json() == {"status": "ok", "store": api.store.backend}


# -- accounts ------------------------------------------------------------------------------

REGISTER = """mutation($input: RegisterInput!) { register(input: $input) { username email } }"""
LOGIN = """mutation($u: String!, $p: String!) { login(username: $u, password: $p) {
  token user { username email } } }"""


def test_register_login_and_me(api: Api) -> None:
    data = api.gql(
        REGISTER,
        {
            "input": {
                "username": "alice",
                "email": "alice@example.org",
                "organization": "CTU",
                "password": "correct horse",
            }
        },
    )
    assert data["register"] == {"username": "alice", "email": None}
    login = api.gql(LOGIN, {"u": "alice", "p": "correct horse"})["login"]
    assert login["user"] == {"username": "alice", "email": "alice@example.org"}
    me = api.gql("{ me { username email isAdmin } }", token=login["token"])["me"]
    assert me == {"username": "alice", "email": "alice@example.org", "isAdmin": False}
    assert api.gql("{ me { username } }")["me"] is None
    stored = api.store.get_user("alice")
    assert stored is not None and stored.password_hash is not None
    assert (
        stored.password_hash.startswith("$argon2") and "correct horse" not in stored.password_hash
    )
    assert [t.name for t in api.store.tokens("alice")] == ["login"]


def test_registration_problems_are_all_reported(api: Api) -> None:
    error = api.error(
        REGISTER,
        {
            "input": {
                "username": "a b",
                "email": "not-an-email",
                "organization": "",
                "password": "short",
            }
        },
    )
    assert error["extensions"]["code"] == "BAD_USER_INPUT"
    paths = {f["path"] for f in error["extensions"]["fields"]}
    assert paths == {"input.username", "input.email", "input.organization", "input.password"}
    assert api.store.counts()["users"] == 0


def test_duplicate_accounts_conflict(api: Api) -> None:
    account = {
        "username": "alice",
        "email": "alice@example.org",
        "organization": "CTU",
        "password": "correct horse",
    }
    api.gql(REGISTER, {"input": account})
    again = api.error(REGISTER, {"input": {**account, "email": "other@example.org"}})
    assert again["extensions"]["code"] == "CONFLICT"
    same_email = api.error(REGISTER, {"input": {**account, "username": "alice2"}})
    assert same_email["extensions"]["code"] == "CONFLICT"
    # One message whichever is taken: it never confirms that an email is registered.
    assert same_email["message"] == again["message"]
    assert "alice@example.org" not in same_email["message"]


def test_usernames_and_emails_are_unique_case_insensitively(api: Api) -> None:
    account = {
        "username": "victim1",
        "email": "victim1@x.org",
        "organization": "CTU",
        "password": "correct horse",
    }
    api.gql(REGISTER, {"input": account})
    for variant in (
        {"username": "VICTIM1", "email": "other@x.org"},
        {"username": "other1", "email": "VICTIM1@X.ORG"},
    ):
        error = api.error(REGISTER, {"input": {**account, **variant}})
        assert error["extensions"]["code"] == "CONFLICT", variant
    assert api.store.counts()["users"] == 1


def test_registrations_are_limited_per_address(api: Api) -> None:
    def account(i: int) -> dict[str, str]:
        return {
            "username": f"user{i}",
            "email": f"user{i}@example.org",
            "organization": "CTU",
            "password": "correct horse",
        }

    for i in range(5):
        api.gql(REGISTER, {"input": account(i)})
    limited = api.error(REGISTER, {"input": account(5)})
    assert limited["extensions"]["code"] == "RATE_LIMITED"
    assert limited["extensions"]["retryAfter"] > 0
    assert api.store.get_user("user5") is None
    # Another worker of the same store counts the same registrations.
    for other in make_api(api.store):
        again = other.error(REGISTER, {"input": account(6)})
        assert again["extensions"]["code"] == "RATE_LIMITED"


def test_failed_logins_are_limited(api: Api) -> None:
    api.user("alice", password="correct horse")
    for _ in range(5):
        error = api.error(LOGIN, {"u": "alice", "p": "wrong password"})
        assert error["extensions"]["code"] == "UNAUTHENTICATED"
    limited = api.error(LOGIN, {"u": "alice", "p": "correct horse"})
    assert limited["extensions"]["code"] == "RATE_LIMITED"
    assert limited["extensions"]["retryAfter"] > 0
    assert api.error(LOGIN, {"u": "ALICE", "p": "x"})["extensions"]["code"] == "RATE_LIMITED"
    # Another worker of the same store (another process with --workers 2) shares the count
    # (five more failures first: starting an app may take longer than the first 1 s delay).
    limiter = auth.LoginLimiter()
    for _ in range(5):
        limiter.record(api.store, *limiter.login_key("alice", "testclient"))
    for other in make_api(api.store):
        shared = other.error(LOGIN, {"u": "alice", "p": "correct horse"})
        assert shared["extensions"]["code"] == "RATE_LIMITED"
    # Another username from this address is not delayed by alice's failures.
    unknown = api.error(LOGIN, {"u": "nobody", "p": "whatever pass"})
    assert unknown["extensions"]["code"] == "UNAUTHENTICATED"


def test_login_delays_are_per_address_and_grow(store: GraphStore) -> None:
    limiter = auth.LoginLimiter(max_failures=5, window=900.0)
    for _ in range(5):
        limiter.record(store, "alice", "10.0.0.1")
    first = limiter.retry_after(store, "alice", "10.0.0.1")
    assert 0 < first <= 1.0
    assert limiter.retry_after(store, "alice", "10.0.0.2") == 0.0  # the victim's own address
    limiter.record(store, "alice", "10.0.0.1")
    limiter.record(store, "alice", "10.0.0.1")
    assert 2.0 < limiter.retry_after(store, "alice", "10.0.0.1") <= 4.0
    assert [limiter.delay(n) for n in (4, 5, 6, 7, 20)] == [0.0, 1.0, 2.0, 4.0, 900.0]
    limiter.clear(store, "alice", "10.0.0.1")
    assert limiter.retry_after(store, "alice", "10.0.0.1") == 0.0


def test_bad_revoked_and_deactivated_tokens_are_refused(api: Api) -> None:
    token = api.user("alice")
    for header in ("Token abc", "Bearer ", "Bearer nonsense", "Basic YWxpY2U6YWxpY2U="):
        response = api.client.post(
            "/graphql", headers={"Authorization": header}, json={"query": "{ me { username } }"}
        )
        assert response.status_code == 401, header
        assert response.json()["errors"][0]["extensions"]["code"] == "UNAUTHENTICATED"
    assert api.gql("mutation { revokeToken }", token=token)["revokeToken"] is True
    status, body = api.post("{ me { username } }", token=token)
    assert status == 401 and body["errors"][0]["extensions"]["code"] == "UNAUTHENTICATED"
    other = api.user("bob")
    api.store.set_user_active("bob", False)
    status, _ = api.post("{ me { username } }", token=other)
    assert status == 401


def test_nobody_sees_another_users_email_or_any_hash(api: Api) -> None:
    alice = api.user("alice")
    bob = api.user("bob")
    admin = api.user("root", admin=True)
    upload(api, alice, legacy_shaped_document(1))
    query = "{ measurements { edges { node { owner { username email } } } } }"

    def owner(token: str | None) -> Any:
        return api.gql(query, token=token)["measurements"]["edges"][0]["node"]["owner"]

    assert owner(None) == {"username": "alice", "email": None}
    assert owner(bob) == {"username": "alice", "email": None}
    assert owner(alice)["email"] == "alice@example.org"
    assert owner(admin)["email"] == "alice@example.org"
    fields = api.gql('{ __type(name: "User") { fields { name } } }')["__type"]["fields"]
    names = {f["name"] for f in fields}
    assert names == {"id", "username", "organization", "isAdmin", "created", "email"}


# -- uploads -------------------------------------------------------------------------------


def test_upload_with_files_and_read_it_back(api: Api) -> None:
    token = api.user("alice")
    doc = legacy_shaped_document(0)  # cat-vision, with a camera image file
    doc["image"] = "photo.png"
    variables, parts = file_variables(doc)
    variables.append({"name": "photo.png", "file": None})
    png = b"\x89PNG\r\n\x1a\n fake"  # the PNG signature: served inline as image/png
    parts[f"variables.files.{len(variables) - 1}.file"] = ("photo.png", png)
    result = api.gql(UPLOAD, {"document": doc, "files": variables}, token, parts)
    out = result["uploadMeasurement"]
    assert out["accepted"] and out["created"] and out["uploadId"] == doc["upload_id"]
    image = out["measurement"]["image"]
    assert image["mediaType"] == "image/png"
    served = api.client.get(image["url"])
    assert served.status_code == 200 and served.content == png
    assert served.headers["content-type"] == "image/png"
    query = """query($id: ID!) { measurement(id: $id) {
      estimates { __typename property { name } method
        ... on CategoricalEstimate { probabilities { label kind p } } }
      sensorOutputs { sensor { name type } quantity length values file { url name } } } }"""
    m = api.gql(query, {"id": out["measurement"]["id"]})["measurement"]
    (estimate,) = m["estimates"]
    assert estimate["__typename"] == "CategoricalEstimate"
    assert estimate["property"] == {"name": "category"} and estimate["method"] == "cat-vision"
    assert len(estimate["probabilities"]) == 36
    assert abs(sum(p["p"] for p in estimate["probabilities"]) - 1) < 1e-9
    (output,) = m["sensorOutputs"]
    assert output["file"]["name"] == "img_cam1.png" and output["values"] is None
    assert api.client.get(output["file"]["url"]).content == sample_files(doc)["img_cam1.png"]


def test_raw_series_come_back_as_one_array(api: Api) -> None:
    token = api.user("alice")
    doc = legacy_shaped_document(3)  # elasticity: 3 series of 183 samples
    out = upload(api, token, doc)
    query = """query($id: ID!) { measurement(id: $id) { sensorOutputs { quantity length values }
      estimates { ... on ContinuousEstimate { elements { name mean std unit inputUnit } } } } }"""
    m = api.gql(query, {"id": out["measurement"]["id"]})["measurement"]
    by_quantity = {s["quantity"]: s for s in m["sensorOutputs"]}
    for quantity in ("current", "position", "time"):
        sent = next(s for s in doc["sensor_outputs"] if s["quantity"] == quantity)["values"]
        assert by_quantity[quantity]["values"] == sent
        assert by_quantity[quantity]["length"] == 183
    (element,) = m["estimates"][0]["elements"]
    assert element["unit"] == "Pa" and element["inputUnit"] == "Pa"
    assert element["mean"] == doc["estimates"][0]["elements"][0]["mean"]


def test_a_rejected_upload_names_every_problem_and_stores_nothing(api: Api) -> None:
    token = api.user("alice")
    before = api.store.digest()
    doc = legacy_shaped_document(2)
    doc["estimates"][0]["elements"][0]["mean"] = "heavy"
    doc["object_pose"]["translation"] = [1, 2]
    error = api.error(UPLOAD, {"document": doc}, token)
    assert error["extensions"]["code"] == "BAD_USER_INPUT"
    paths = {f["path"] for f in error["extensions"]["fields"]}
    assert paths == {"estimates[0].elements[0].mean", "object_pose.translation"}
    assert api.store.digest() == before


def test_anonymous_writes_are_unauthenticated_and_change_nothing(api: Api) -> None:
    token = api.user("alice")
    out = upload(api, token, legacy_shaped_document(2))
    before = api.store.digest()
    error = api.error(UPLOAD, {"document": legacy_shaped_document(3)})
    assert error["extensions"]["code"] == "UNAUTHENTICATED"
    delete = api.error(
        "mutation($id: ID!) { deleteMeasurement(id: $id) { deleted } }",
        {"id": out["measurement"]["id"]},
    )
    assert delete["extensions"]["code"] == "UNAUTHENTICATED"
    obj = api.error(
        'mutation { upsertObjectInstance(input: {maker: "x", common_name: "y"}) { created } }'
    )
    assert obj["extensions"]["code"] == "UNAUTHENTICATED"
    assert api.store.digest() == before


def test_the_same_upload_id_twice_is_not_a_duplicate(api: Api) -> None:
    token = api.user("alice")
    first = upload(api, token, legacy_shaped_document(2))
    before = api.store.digest()
    second = upload(api, token, legacy_shaped_document(2))
    assert (second["accepted"], second["created"]) == (True, False)
    assert second["measurement"]["id"] == first["measurement"]["id"]
    assert api.store.digest() == before


BATCH = """mutation($uploads: [UploadInput!]!) { uploadMeasurements(uploads: $uploads) {
  index accepted created uploadId errors { path message } measurement { id } } }"""


def test_a_batch_reports_on_each_document(api: Api) -> None:
    token = api.user("alice")
    docs = [legacy_shaped_document(i) for i in (2, 3, 6, 7)]
    docs[1]["estimates"][0]["elements"][0]["std"] = -1.0
    docs[3]["setup"] = []
    results = api.gql(BATCH, {"uploads": [{"document": d} for d in docs]}, token)
    results = results["uploadMeasurements"]
    assert [r["accepted"] for r in results] == [True, False, True, False]
    assert results[1]["errors"] == [
        {"path": "estimates[0].elements[0].std", "message": "must not be negative"}
    ]
    assert results[3]["errors"][0]["path"] == "setup"
    assert results[1]["uploadId"] == docs[1]["upload_id"]
    assert api.store.counts()["measurements"] == 2
    again = api.gql(BATCH, {"uploads": [{"document": docs[0]}]}, token)["uploadMeasurements"]
    assert (again[0]["accepted"], again[0]["created"]) == (True, False)


def test_a_batch_with_files_per_document(api: Api) -> None:
    token = api.user("alice")
    docs = [legacy_shaped_document(i) for i in (0, 1)]  # each refers to one file
    uploads = []
    parts = {}
    for i, doc in enumerate(docs):
        ((name, data),) = sample_files(doc).items()
        uploads.append({"document": doc, "files": [{"name": name, "file": None}]})
        parts[f"variables.uploads.{i}.files.0.file"] = (name, data)
    results = api.gql(BATCH, {"uploads": uploads}, token, parts)["uploadMeasurements"]
    assert [r["accepted"] for r in results] == [True, True]
    assert api.store.counts()["files"] == 2


# -- ownership -----------------------------------------------------------------------------

DELETE = "mutation($id: ID!) { deleteMeasurement(id: $id) { id deleted } }"


def test_only_the_owner_or_an_admin_deletes(api: Api) -> None:
    alice = api.user("alice")
    bob = api.user("bob")
    admin = api.user("root", admin=True)
    first = upload(api, alice, legacy_shaped_document(2))["measurement"]["id"]
    second = upload(api, alice, legacy_shaped_document(3))["measurement"]["id"]
    before = api.store.digest()
    forbidden = api.error(DELETE, {"id": first}, bob)
    assert forbidden["extensions"]["code"] == "FORBIDDEN"
    assert api.store.digest() == before
    assert api.gql(DELETE, {"id": first}, alice)["deleteMeasurement"] == {
        "id": first,
        "deleted": True,
    }
    assert api.gql(DELETE, {"id": second}, admin)["deleteMeasurement"]["deleted"] is True
    gone = api.error(DELETE, {"id": first}, alice)
    assert gone["extensions"]["code"] == "NOT_FOUND"
    assert api.store.counts()["measurements"] == 0


SAME = "mutation($a: ID!, $b: ID!) { markSameObject(a: $a, b: $b) { commonName } }"
UPSERT = """mutation($input: JSONObject!) { upsertObjectInstance(input: $input) {
  created warnings objectInstance { id commonName category { name } owner { username } } } }"""


def test_objects_are_changed_and_linked_by_their_owners(api: Api) -> None:
    alice = api.user("alice")
    bob = api.user("bob")
    mine = api.gql(UPSERT, {"input": {"maker": "CTU", "common_name": "sponge"}}, alice)[
        "upsertObjectInstance"
    ]
    assert mine["created"] and mine["objectInstance"]["owner"] == {"username": "alice"}
    theirs = api.gql(UPSERT, {"input": {"maker": "TUD", "common_name": "foam"}}, bob)[
        "upsertObjectInstance"
    ]
    meddling = api.gql(
        UPSERT, {"input": {"maker": "CTU", "common_name": "sponge", "category": "sponge"}}, bob
    )["upsertObjectInstance"]
    assert not meddling["created"] and meddling["objectInstance"]["category"] is None
    assert "only the object's owner" in meddling["warnings"][0]
    third = api.gql(UPSERT, {"input": {"maker": "X", "common_name": "z"}}, api.user("carol"))[
        "upsertObjectInstance"
    ]
    ids = [x["objectInstance"]["id"] for x in (mine, theirs, third)]
    linked = api.gql(SAME, {"a": ids[0], "b": ids[1]}, alice)["markSameObject"]
    assert sorted(o["commonName"] for o in linked) == ["foam", "sponge"]
    forbidden = api.error(SAME, {"a": ids[1], "b": ids[2]}, alice)
    assert forbidden["extensions"]["code"] == "FORBIDDEN"


UNSAME = """mutation($a: ID!, $b: ID!) { unmarkSameObject(a: $a, b: $b) { commonName } }"""
SAME_AS = (
    """query($id: ID!) { node(id: $id) { ... on ObjectInstance { sameAs { commonName } } } }"""
)


def test_same_object_links_are_removed_by_their_creator_an_owner_or_an_admin(api: Api) -> None:
    alice, bob, carol = api.user("alice"), api.user("bob"), api.user("carol")
    admin = api.user("root", admin=True)

    def make(token: str, name: str) -> str:
        made = api.gql(UPSERT, {"input": {"maker": "X", "common_name": name}}, token)
        return str(made["upsertObjectInstance"]["objectInstance"]["id"])

    hers, his, ycb = make(alice, "her mug"), make(bob, "his mug"), make(carol, "ycb mug")
    api.gql(SAME, {"a": hers, "b": his}, bob)
    api.gql(SAME, {"a": his, "b": ycb}, bob)
    group = api.gql(SAME_AS, {"id": hers})["node"]["sameAs"]
    assert sorted(o["commonName"] for o in group) == ["his mug", "ycb mug"]  # transitively
    # Carol owns the YCB object, not the link of alice's and bob's: she may not remove it.
    refused = api.error(UNSAME, {"a": hers, "b": his}, carol)
    assert refused["extensions"]["code"] == "FORBIDDEN"
    assert api.error(UNSAME, {"a": hers, "b": his})["extensions"]["code"] == "UNAUTHENTICATED"
    # Alice did not make the link but owns one of its objects.
    left = api.gql(UNSAME, {"a": hers, "b": his}, alice)["unmarkSameObject"]
    assert [o["commonName"] for o in left] == ["her mug"]
    assert api.gql(SAME_AS, {"id": hers})["node"]["sameAs"] == []
    missing = api.error(UNSAME, {"a": hers, "b": his}, alice)
    assert missing["extensions"]["code"] == "NOT_FOUND"
    assert api.error(UNSAME, {"a": hers, "b": ycb}, admin)["extensions"]["code"] == "NOT_FOUND"
    api.gql(SAME, {"a": hers, "b": ycb}, alice)
    api.gql(UNSAME, {"a": hers, "b": ycb}, admin)  # an admin removes any link
    api.gql(UNSAME, {"a": his, "b": ycb}, bob)  # the creator removes his own
    assert api.gql(SAME_AS, {"id": ycb})["node"]["sameAs"] == []


# -- queries -------------------------------------------------------------------------------

PAGE = """query($first: Int!, $after: String, $filter: MeasurementFilterInput, $sort: Sort) {
  measurements(first: $first, after: $after, filter: $filter, sort: $sort) {
    totalCount pageInfo { hasNextPage endCursor }
    edges { cursor node { id uploadId groundTruth
      owner { username } objectInstance { id commonName category { name } }
      setup { id elements { type name } }
      objectPose { translation rotation } gripperPose { rotation grasped }
      estimates { __typename property { name unit } method
        ... on ContinuousEstimate { elements { name mean std unit } }
        ... on CategoricalEstimate { probabilities { label p } } }
      sensorOutputs { sensor { name } quantity length file { url } } } } } }"""


def load_samples(api: Api, token: str, n: int) -> None:
    docs = [legacy_shaped_document(i, object_count=7) for i in range(n)]
    uploads = [{"document": d} for d in docs if not sample_files(d)]
    api.gql(BATCH, {"uploads": uploads}, token)


def test_paging_filters_and_sorting(api: Api) -> None:
    token = api.user("alice")
    load_samples(api, token, 40)  # 20 density and elasticity documents without files
    seen: list[str] = []
    after = None
    while True:
        page = api.gql(PAGE, {"first": 6, "after": after})["measurements"]
        assert page["totalCount"] == 20
        seen += [e["node"]["uploadId"] for e in page["edges"]]
        if not page["pageInfo"]["hasNextPage"]:
            break
        after = page["pageInfo"]["endCursor"]
    assert len(seen) == len(set(seen)) == 20
    newest = api.gql(PAGE, {"first": 20, "sort": "CREATED_DESC"})["measurements"]
    assert [e["node"]["uploadId"] for e in newest["edges"]] == seen[::-1]
    elasticity = api.gql(PAGE, {"first": 50, "filter": {"property": "elasticity"}})
    assert elasticity["measurements"]["totalCount"] == 10
    mugs = api.gql(PAGE, {"first": 50, "filter": {"category": "mug", "owner": "alice"}})
    assert {
        e["node"]["objectInstance"]["category"]["name"] for e in mugs["measurements"]["edges"]
    } == {"mug"}
    some = newest["edges"][0]["node"]["objectInstance"]["id"]
    of_object = api.gql(PAGE, {"first": 50, "filter": {"objectInstance": some}})["measurements"]
    assert {e["node"]["objectInstance"]["id"] for e in of_object["edges"]} == {some}
    nothing = api.gql(PAGE, {"first": 5, "filter": {"groundTruth": True}})["measurements"]
    assert nothing["totalCount"] == 0 and nothing["edges"] == []


def test_page_size_cap_and_bad_cursors(api: Api) -> None:
    too_many = api.error(PAGE, {"first": 10_000})
    assert too_many["extensions"]["code"] == "BAD_USER_INPUT"
    assert too_many["extensions"]["fields"][0]["path"] == "first"
    bad_cursor = api.error(PAGE, {"first": 5, "after": "garbage"})
    assert bad_cursor["extensions"]["code"] == "BAD_USER_INPUT"


def test_store_round_trips_do_not_grow_with_the_page(api: Api) -> None:
    token = api.user("alice")
    load_samples(api, token, 120)  # 60 without files
    # the response cache's read of the content version is left out of the counts: read once
    # here, it stands for the test (nothing is written meanwhile)
    responses = api.client.app.state.responses  # type: ignore[attr-defined]
    responses.version_ttl = float("inf")
    responses.token()
    costs = []
    for size in (5, 50):
        api.store.round_trips = 0
        page = api.gql(PAGE, {"first": size})["measurements"]
        assert len(page["edges"]) == size
        assert all(e["node"]["estimates"] and e["node"]["sensorOutputs"] for e in page["edges"])
        costs.append(api.store.round_trips)
    assert costs[0] == costs[1], costs


def test_objects_categories_and_vocabulary(api: Api) -> None:
    token = api.user("alice")
    load_samples(api, token, 8)
    api.store.upsert_category("mug", parents=["drinkware"])
    objects = api.gql("""{ objectInstances(first: 3, filter: {category: "drinkware"}) {
      totalCount edges { node { commonName category { name parents { name } }
        measurements(first: 2) { totalCount } } } } }""")["objectInstances"]
    assert objects["totalCount"] == 1
    assert objects["edges"][0]["node"]["category"] == {
        "name": "mug",
        "parents": [{"name": "drinkware"}],
    }
    assert objects["edges"][0]["node"]["measurements"]["totalCount"] >= 1
    one = api.gql("""{ objectInstance(dataset: "sample", datasetId: "obj_0002") {
      commonName } }""")["objectInstance"]
    assert one == {"commonName": "object 2"}
    category = api.gql("""{ category(name: "drinkware") { children { name }
      instances { totalCount } } }""")["category"]
    assert category == {"children": [{"name": "mug"}], "instances": {"totalCount": 1}}
    properties = {
        p["name"]: p
        for p in api.gql("{ properties { name kind unit elements aliases } }")["properties"]
    }
    assert properties["size"]["elements"] == ["x", "y", "z"]
    assert properties["material"]["kind"] == "CATEGORICAL"
    assert "mat-vision" in properties["material"]["aliases"]
    setups = api.gql("{ setups { totalCount edges { node { elements { name } } } } }")["setups"]
    assert setups["totalCount"] == 1 and len(setups["edges"][0]["node"]["elements"]) == 5


def test_node_lookup_and_forged_ids(api: Api) -> None:
    token = api.user("alice")
    out = upload(api, token, legacy_shaped_document(2))
    mid = out["measurement"]["id"]
    node = api.gql(
        "query($id: ID!) { node(id: $id) { id ... on Measurement { uploadId } } }", {"id": mid}
    )["node"]
    assert node == {"id": mid, "uploadId": out["uploadId"]}
    forged = to_global_id("Measurement", "does-not-exist")
    assert (
        api.error("query($id: ID!) { measurement(id: $id) { id } }", {"id": forged})["extensions"][
            "code"
        ]
        == "NOT_FOUND"
    )
    assert api.gql("query($id: ID!) { node(id: $id) { id } }", {"id": forged})["node"] is None
    for bad in ("!!!", "bm90IGFuIGlk", to_global_id("Password", "x"), ""):
        error = api.error("query($id: ID!) { measurement(id: $id) { id } }", {"id": bad})
        assert error["extensions"]["code"] == "BAD_USER_INPUT", bad
    wrong_type = api.error(
        "query($id: ID!) { measurement(id: $id) { id } }", {"id": to_global_id("User", "alice")}
    )
    assert wrong_type["extensions"]["code"] == "BAD_USER_INPUT"
    delete = api.error(DELETE, {"id": forged}, token)
    assert delete["extensions"]["code"] == "NOT_FOUND"


# -- attacks and limits --------------------------------------------------------------------


def test_deep_wide_and_malformed_requests_are_refused_cleanly(api: Api) -> None:
    before = api.store.digest()
    deep = "{ " + 'category(name: "x") { parents { ' * 1000 + "name" + " } }" * 1000 + " }"
    error = api.error(deep)
    assert error["extensions"]["code"] in {"GRAPHQL_PARSE_FAILED", "GRAPHQL_VALIDATION_FAILED"}
    thousand = "{ " + " ".join(f"a{i}: me {{ username }}" for i in range(1000)) + " }"
    assert "5000 tokens" in api.error(thousand)["message"]
    hundred = "{ " + " ".join(f"a{i}: me {{ username }}" for i in range(100)) + " }"
    assert "aliases" in api.error(hundred)["message"].lower()
    tokens = "{ " + "me { username } " * 3000 + "}"
    assert api.error(tokens)["message"]
    syntax = api.error("{ measurements { ")
    assert syntax["extensions"]["code"] == "GRAPHQL_PARSE_FAILED"
    unknown = api.error("{ measurements { edges { node { passwordHash } } } }")
    assert unknown["extensions"]["code"] == "GRAPHQL_VALIDATION_FAILED"
    bad_json = api.client.post(
        "/graphql",
        content=b'{"query": "{ me { username',
        headers={"content-type": "application/json"},
    )
    assert bad_json.status_code == 400 and bad_json.json()["errors"][0]["message"]
    wrong_type = api.client.post(
        "/graphql", content=b"query=1", headers={"content-type": "text/plain"}
    )
    assert 400 <= wrong_type.status_code < 500
    not_object = api.client.post("/graphql", json=[1, 2, 3])
    assert 400 <= not_object.status_code < 500
    bad_variable = api.error(
        "query($f: Int!) { measurements(first: $f) { totalCount } }", {"f": "many"}
    )
    assert bad_variable["extensions"]["code"] == "BAD_USER_INPUT"
    assert api.store.digest() == before


def test_oversized_bodies_and_files_are_payload_too_large(bare_store: GraphStore) -> None:
    for api in make_api(bare_store, max_body_bytes=20_000):
        token = api.user("alice")
        before = api.store.digest()
        big = api.client.post(
            "/graphql", content=b"x" * 30_000, headers={"content-type": "application/json"}
        )
        assert big.status_code == 413
        assert big.json()["errors"][0]["extensions"]["code"] == "PAYLOAD_TOO_LARGE"
        api.store.files.max_bytes = 100
        doc = legacy_shaped_document(0)
        name = next(iter(sample_files(doc)))
        error = api.error(
            UPLOAD,
            {"document": doc, "files": [{"name": name, "file": None}]},
            token,
            {"variables.files.0.file": (name, b"x" * 101)},
        )
        assert error["extensions"]["code"] == "PAYLOAD_TOO_LARGE"
        assert api.store.digest() == before


def test_internal_errors_are_masked_with_an_id(
    api: Api, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    def broken(*args: Any, **kwargs: Any) -> Any:
        raise RuntimeError("secret detail of the failure")

    monkeypatch.setattr(api.store, "list_setups", broken)
    status, body = api.post("{ setups { totalCount } }")
    assert status == 200
    (error,) = body["errors"]
    assert error["extensions"]["code"] == "INTERNAL_SERVER_ERROR"
    assert "secret" not in str(body) and "Traceback" not in str(body)
    assert error["extensions"]["errorId"] in error["message"]
    assert error["extensions"]["errorId"] in caplog.text and "secret detail" in caplog.text


def test_the_playground_page_is_served_with_local_assets(api: Api) -> None:
    page = api.client.get("/graphql", headers={"Accept": "text/html"})
    assert page.status_code == 200 and "GraphiQL" in page.text
    assert "unpkg" not in page.text and "cdn" not in page.text.lower()
    for asset in ("graphiql.min.js", "graphiql.min.css", "react.production.min.js"):
        assert api.client.get(f"/static/graphiql/{asset}").status_code == 200


def test_unknown_files_are_not_found(api: Api) -> None:
    assert api.client.get("/files/" + "0" * 64).status_code == 404
    assert api.client.get("/files/..%2F..%2Fetc%2Fpasswd").status_code == 404
    assert api.client.get("/files/not-a-digest").status_code == 404


def test_documents_are_not_changed_by_the_api(api: Api) -> None:
    token = api.user("alice")
    doc = legacy_shaped_document(2)
    sent = copy.deepcopy(doc)
    upload(api, token, doc)
    assert doc == sent


def test_cors_is_off_by_default_and_configurable(bare_store: GraphStore) -> None:
    preflight = {
        "Origin": "http://lab.example",
        "Access-Control-Request-Method": "POST",
        "Access-Control-Request-Headers": "authorization,content-type",
    }
    for api in make_api(bare_store):
        response = api.client.options("/graphql", headers=preflight)
        assert "access-control-allow-origin" not in response.headers
    for api in make_api(bare_store, cors_origins=("http://lab.example",)):
        response = api.client.options("/graphql", headers=preflight)
        assert response.headers["access-control-allow-origin"] == "http://lab.example"
        other = api.client.options("/graphql", headers={**preflight, "Origin": "http://evil"})
        assert "access-control-allow-origin" not in other.headers
