"""``ipalm.client`` against a real ``ipalm serve`` process, on both backends (and a few offline
cases with a mock transport)."""

from __future__ import annotations

import dataclasses
import json
import math
import threading
import time
from collections.abc import Iterator, Mapping
from datetime import datetime
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from graphql import GraphQLObjectType, OperationDefinitionNode, build_schema, parse
from graphql.language import FieldNode
from scipy import integrate

from ipalm.client import (
    BadUserInputError,
    Client,
    ClientError,
    ConnectionFailedError,
    NoDataError,
    NotFoundError,
    PriorResult,
    ServiceUnavailableError,
    StoreUnavailableError,
    UnauthenticatedError,
    is_retryable,
)
from ipalm.graph.store import GraphStore, UploadItem
from ipalm.priors.cache import VERSION_TTL
from ipalm.priors.seed import seed_reference_data
from ipalm.schema import auth
from ipalm.schema.ids import to_global_id
from ipalm.server.launch import free_port
from tests.live_server import serve_in_thread
from tests.snapshots import StoreSnapshots

ROOT = Path(__file__).resolve().parent.parent

# Written here, not taken from the client: the client must give the same as this query.
ALL_FIELDS = """category property element family parameters unit noData mean std median
  quantiles { p value } probabilities { label p lower upper } instanceCount measurementCount
  flagged { objectInstanceId reason } sources notes updated basedOn
  setupBiases { setupId factor logBias std instances }"""
RAW_PRIOR = f"""query($c: String!, $p: String!, $e: String) {{
  prior(category: $c, property: $p, element: $e) {{ {ALL_FIELDS} }} }}"""
RAW_BELIEF = f"""query($o: ID!, $p: String!) {{
  belief(objectInstance: $o, property: $p) {{ {ALL_FIELDS} }} }}"""
RAW_MATERIAL = f"""query($m: String!, $p: String!) {{
  materialPrior(material: $m, property: $p) {{ {ALL_FIELDS} }} }}"""


def written_elsewhere() -> None:
    """Wait until a server sees a write made by this process, not through it (its cache of
    computed priors re-reads the store's counter every VERSION_TTL seconds)."""
    time.sleep(VERSION_TTL + 0.05)


def mass_document(
    upload_id: str, name: str, grams: float, category: str = "teacup", setup: str = "scale"
) -> dict[str, Any]:
    """One mass measurement (5 % std) of the instance ``name`` by the setup ``setup``."""
    return {
        "upload_id": upload_id,
        "object_instance": {"maker": "lab", "common_name": name, "category": category},
        "setup": [{"type": "sensor", "name": setup}],
        "estimates": [
            {"property": "mass", "elements": [{"mean": grams, "std": 0.05 * grams, "unit": "g"}]}
        ],
    }


def teacups() -> list[dict[str, Any]]:
    """13 teacups: 12 near 300 g (4 also weighed by a second scale) and one 1000 x too heavy."""
    rng = np.random.default_rng(7)
    masses = 300.0 * np.exp(rng.normal(0.0, 0.2, size=12))
    docs = [mass_document(f"cup-{i}", f"teacup {i}", float(m)) for i, m in enumerate(masses)]
    docs += [
        mass_document(f"cup-b-{i}", f"teacup {i}", 1.05 * float(masses[i]), setup="scale-b")
        for i in range(4)
    ]
    docs.append(mass_document("cup-wrong", "teacup in the wrong unit", 300_000.0))
    return docs


@dataclasses.dataclass
class Served:
    """A served store: its base URL, the store itself, alice's token."""

    base: str
    store: GraphStore
    token: str

    def raw(self, query: str, variables: dict[str, Any]) -> dict[str, Any]:
        """The data of a GraphQL request sent without the client under test."""
        response = httpx.post(
            f"{self.base}/graphql", json={"query": query, "variables": variables}, timeout=30
        )
        body = response.json()
        assert response.status_code == 200 and "errors" not in body, body
        data: dict[str, Any] = body["data"]
        return data

    def object_id(self, name: str) -> str:
        """The global ID of the lab's object ``name``."""
        record, _, _ = self.store.upsert_object_instance(
            {"maker": "lab", "common_name": name}, "alice"
        )
        return to_global_id("ObjectInstance", record.id)


def seed_teacups(store: GraphStore) -> str:
    """The reference data, alice and her teacups; alice's new token."""
    store.create_user("alice", "alice@example.org", "CTU")
    seed_reference_data(store)
    store.write_measurements([UploadItem(d) for d in teacups()], "alice")
    token = auth.new_token()
    store.create_token("alice", auth.token_hash(token), "test")
    return token


@pytest.fixture(params=["sqlite", "neo4j"])
def served(
    request: pytest.FixtureRequest, tmp_path: Path, store_snapshots: StoreSnapshots
) -> Iterator[Served]:
    """The reference data and the teacups, restored from a snapshot and served by a real
    uvicorn on 127.0.0.1 (``serve_in_thread``) over the same store."""
    store, token = store_snapshots.restore(
        request.param, "teacups", seed_teacups, tmp_path, request
    )
    with serve_in_thread(store.url, tmp_path / "files") as base:
        yield Served(base, store, token)


class Requests:
    """An httpx request hook recording the root fields of every GraphQL request sent."""

    def __init__(self) -> None:
        self.fields: list[str] = []
        self._lock = threading.Lock()

    def __call__(self, request: httpx.Request) -> None:
        body = json.loads(request.content)
        names = []
        for definition in parse(body["query"]).definitions:
            assert isinstance(definition, OperationDefinitionNode)
            for selection in definition.selection_set.selections:
                assert isinstance(selection, FieldNode)
                names.append(selection.name.value)
        with self._lock:
            self.fields.append("+".join(names))

    def take(self) -> list[str]:
        """The root fields of the requests since the last call (and forget them)."""
        with self._lock:
            out, self.fields = self.fields, []
        return out


def counted(client: Client) -> Requests:
    """Record every request ``client`` sends from now on."""
    hook = Requests()
    client.http.event_hooks = {"request": [hook], "response": []}
    return hook


class Clock:
    """A monotonic clock the test moves by hand."""

    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


def thaw(value: Any) -> Any:
    """A read-only JSON value as plain dicts and lists."""
    if isinstance(value, Mapping):
        return {k: thaw(v) for k, v in value.items()}
    if isinstance(value, tuple):
        return [thaw(v) for v in value]
    return value


def plain(result: PriorResult) -> dict[str, Any]:
    """A result's fields as plain Python values, to compare with a GraphQL answer."""
    return {
        "category": result.category,
        "property": result.property,
        "element": result.element,
        "family": result.family,
        "parameters": thaw(result.parameters),
        "unit": result.unit,
        "no_data": result.no_data,
        "mean": result.mean,
        "std": result.std,
        "median": result.median,
        "quantiles": dict(result.quantiles),
        "probabilities": {k: (v.p, v.lower, v.upper) for k, v in result.probabilities.items()},
        "instance_count": result.instance_count,
        "measurement_count": result.measurement_count,
        "flagged": [(f.object_instance_id, f.reason) for f in result.flagged],
        "sources": list(result.sources),
        "notes": list(result.notes),
        "updated": result.updated,
        "based_on": result.based_on,
        "setup_biases": [
            (b.setup_id, b.factor, b.log_bias, b.std, b.instances) for b in result.setup_biases
        ],
    }


def expected(raw: dict[str, Any]) -> dict[str, Any]:
    """The same shape as :func:`plain`, from a GraphQL ``Prior`` object."""
    return {
        "category": raw["category"],
        "property": raw["property"],
        "element": raw["element"],
        "family": raw["family"],
        "parameters": raw["parameters"],
        "unit": raw["unit"],
        "no_data": raw["noData"],
        "mean": raw["mean"],
        "std": raw["std"],
        "median": raw["median"],
        "quantiles": {q["p"]: q["value"] for q in raw["quantiles"]},
        "probabilities": {
            x["label"]: (x["p"], x["lower"], x["upper"]) for x in raw["probabilities"]
        },
        "instance_count": raw["instanceCount"],
        "measurement_count": raw["measurementCount"],
        "flagged": [(f["objectInstanceId"], f["reason"]) for f in raw["flagged"]],
        "sources": raw["sources"],
        "notes": raw["notes"],
        "updated": datetime.fromisoformat(raw["updated"]) if raw["updated"] else None,
        "based_on": raw["basedOn"],
        "setup_biases": [
            (b["setupId"], b["factor"], b["logBias"], b["std"], b["instances"])
            for b in raw["setupBiases"]
        ],
    }


def assert_quantiles_match(result: PriorResult) -> None:
    """The distribution's quantiles, median, mean and std are the server's (rel 1e-6)."""
    dist = result.dist()
    assert result.quantiles and result.median is not None
    for p, value in result.quantiles.items():
        assert math.isclose(float(dist.ppf(p)), value, rel_tol=1e-6), (p, value)
        assert math.isclose(float(dist.cdf(value)), p, rel_tol=1e-6, abs_tol=1e-9)
    assert math.isclose(float(dist.median()), result.median, rel_tol=1e-6)
    assert result.mean is not None and result.std is not None
    assert math.isclose(float(dist.mean()), result.mean, rel_tol=1e-6)
    assert math.isclose(float(dist.std()), result.std, rel_tol=1e-6)


# -- the answers ----------------------------------------------------------------------------


def test_every_field_of_prior_is_in_the_result() -> None:
    schema = build_schema((ROOT / "schema.graphql").read_text())
    prior_type = schema.get_type("Prior")
    assert isinstance(prior_type, GraphQLObjectType)
    camel = set(prior_type.fields)
    snake = {"".join(f"_{c.lower()}" if c.isupper() else c for c in name) for name in camel}
    fields = {f.name for f in dataclasses.fields(PriorResult) if not f.name.startswith("_")}
    assert fields == snake


def test_a_mixture_prior_is_the_graphql_answer_and_its_quantiles(served: Served) -> None:
    with Client(served.base) as client:
        result = client.prior("teacup", "mass")
    raw = served.raw(RAW_PRIOR, {"c": "teacup", "p": "mass"})["prior"]
    assert plain(result) == expected(raw)
    assert result.family == "lognormal-mixture" and result.unit == "kg"
    assert (result.instance_count, result.measurement_count) == (13, 17)
    assert len(result.flagged) == 1 and "outlier" in result.flagged[0].reason
    assert {b.instances for b in result.setup_biases} == {4}
    assert isinstance(result.updated, datetime) and result.updated.tzinfo is not None
    assert len(result.parameters["weights"]) > 1  # a real mixture, not one log-normal
    dist = result.dist()
    assert dist is result.dist() and dist is result.frozen()
    assert dist.dist.name == "lognormal_mixture"
    assert_quantiles_match(result)
    lo, hi = dist.interval(0.9)
    assert math.isclose(lo, result.quantiles[0.05], rel_tol=1e-6)
    assert math.isclose(hi, result.quantiles[0.95], rel_tol=1e-6)
    mass, _ = integrate.quad(dist.pdf, result.quantiles[0.05], result.quantiles[0.5])
    assert math.isclose(mass, 0.45, rel_tol=1e-6)
    draws = dist.rvs(size=20_000, random_state=np.random.default_rng(1))
    assert draws.shape == (20_000,) and np.all(draws > 0)
    same = dist.rvs(size=20_000, random_state=np.random.default_rng(1))
    assert np.array_equal(draws, same)
    assert abs(float(np.mean(draws <= result.median)) - 0.5) < 0.02


def test_a_belief_is_the_graphql_answer(served: Served) -> None:
    measured = served.object_id("teacup 0")
    with Client(served.base) as client:
        belief = client.belief(measured, "mass")
    raw = served.raw(RAW_BELIEF, {"o": measured, "p": "mass"})["belief"]
    assert plain(belief) == expected(raw)
    assert (belief.instance_count, belief.measurement_count) == (12, 2)
    assert_quantiles_match(belief)
    assert belief.quantiles[0.95] / belief.quantiles[0.05] < 1.3  # its own measurements


def test_a_dirichlet_and_a_single_log_normal(served: Served) -> None:
    with Client(served.base) as client:
        material = client.prior("mug", "material")
        density = client.material_prior("ceramic", "density")
    raw = served.raw(RAW_PRIOR, {"c": "mug", "p": "material"})["prior"]
    assert plain(material) == expected(raw)
    assert material.family == "dirichlet"
    labels, alpha = raw["parameters"]["labels"], raw["parameters"]["alpha"]
    kept = [(label, a) for label, a in zip(labels, alpha, strict=True) if a > 0]
    assert 0 < len(kept) < len(labels)  # the reference table gives some labels 0
    dirichlet = material.dist()
    assert dirichlet.labels == tuple(label for label, _ in kept)
    assert np.array_equal(dirichlet.alpha, [a for _, a in kept])
    for label, p in zip(dirichlet.labels, dirichlet.mean(), strict=True):
        assert math.isclose(p, material.probabilities[label].p, rel_tol=1e-9)

    raw = served.raw(RAW_MATERIAL, {"m": "ceramic", "p": "density"})["materialPrior"]
    assert plain(density) == expected(raw)
    (sd,) = raw["parameters"]["logSds"]
    (mean,) = raw["parameters"]["logMeans"]
    dist = density.dist()
    assert dist.dist.name == "lognorm"
    assert dist.kwds == {"s": sd, "scale": math.exp(mean)}
    assert_quantiles_match(density)


def test_unknown_names_and_no_data(served: Served) -> None:
    with Client(served.base) as client:
        with pytest.raises(NotFoundError) as missing:
            client.prior("teapot", "mass")
        assert missing.value.code == "NOT_FOUND"
        assert missing.value.message == "no category 'teapot'"
        assert missing.value.path == ("prior",)
        assert "no category 'teapot'" in str(missing.value)
        with pytest.raises(NotFoundError, match="karma"):
            client.prior("teacup", "karma")
        with pytest.raises(NotFoundError):
            client.belief(to_global_id("ObjectInstance", "nope"), "mass")
        with pytest.raises(BadUserInputError) as no_element:
            client.prior("teacup", "size")
        assert no_element.value.code == "BAD_USER_INPUT" and no_element.value.fields
        assert isinstance(no_element.value, ClientError)
        nothing = client.prior("teacup", "friction")
        assert nothing.no_data and nothing.median is None and not nothing.quantiles
        with pytest.raises(NoDataError, match="no data"):
            nothing.dist()
        assert client.query('{ category(name: "teacup") { name } }') == {
            "category": {"name": "teacup"}
        }


# -- the cache ------------------------------------------------------------------------------


def test_a_fresh_entry_is_answered_without_a_request(served: Served) -> None:
    teacup = served.object_id("teacup 1")
    with Client(served.base, max_age=3600) as client:
        requests = counted(client)
        first = client.prior("teacup", "mass")
        belief = client.belief(teacup, "mass")
        density = client.material_prior("ceramic", "density")
        assert requests.take() == ["prior", "belief", "materialPrior"]
        for _ in range(100):
            assert client.prior("teacup", "mass") is first
            assert client.belief(teacup, "mass") is belief
            assert client.material_prior("ceramic", "density") is density
        assert requests.take() == []
        other = client.prior("teacup", "mass", element="mass")  # another key: its own entry
        assert other is not first and plain(other) == plain(first)
        assert requests.take() == ["prior"]
        client.invalidate()
        again = client.prior("teacup", "mass")
        assert requests.take() == ["prior"]
        assert again is not first and plain(again) == plain(first)


def test_an_old_prior_is_checked_cheaply_and_refetched_after_an_upload(served: Served) -> None:
    clock = Clock()
    with Client(served.base, max_age=5.0, clock=clock) as client:
        requests = counted(client)
        first = client.prior("teacup", "mass")
        assert requests.take() == ["prior"]
        clock.now += 4.9
        assert client.prior("teacup", "mass") is first
        assert requests.take() == []
        clock.now += 0.2  # older than max_age, nothing changed: one cheap check
        assert client.prior("teacup", "mass") is first
        assert requests.take() == ["priorUpdated"]
        clock.now += 4.9  # the check made it fresh again
        assert client.prior("teacup", "mass") is first
        assert requests.take() == []

        served.store.write_measurement(mass_document("cup-new", "teacup 99", 310.0), "alice")
        written_elsewhere()
        assert client.prior("teacup", "mass") is first  # still fresh: not asked
        assert requests.take() == []
        clock.now += 5.1
        changed = client.prior("teacup", "mass")
        assert requests.take() == ["priorUpdated", "prior"]
        assert changed.instance_count == first.instance_count + 1
        assert changed.measurement_count == first.measurement_count + 1
        assert first.updated is not None and changed.updated is not None
        assert changed.updated > first.updated
        assert client.prior("teacup", "mass") is changed
        assert requests.take() == []


def test_beliefs_and_borrowed_priors_are_revalidated_by_refetching(served: Served) -> None:
    served.store.write_measurement(mass_document("lone", "lone saucer", 150.0, "saucer"), "alice")
    written_elsewhere()
    served.store.upsert_category("teabowl", parents=["teacup"])  # no data of its own
    teacup = served.object_id("teacup 2")
    clock = Clock()
    with Client(served.base, max_age=1.0, clock=clock) as client:
        requests = counted(client)
        lone = client.prior("saucer", "mass")  # one instance: the spread comes from elsewhere
        borrowed = client.prior("teabowl", "mass")  # no data: the teacups' prior
        belief = client.belief(teacup, "mass")
        assert borrowed.based_on == "teacup" and borrowed.instance_count == 13
        assert lone.instance_count == 1 and lone.based_on is None
        assert requests.take() == ["prior", "prior", "belief"]
        clock.now += 2.0
        assert plain(client.prior("saucer", "mass")) == plain(lone)
        assert plain(client.prior("teabowl", "mass")) == plain(borrowed)
        assert plain(client.belief(teacup, "mass")) == plain(belief)
        assert requests.take() == ["prior", "prior", "belief"]

        served.store.write_measurement(mass_document("cup-2b", "teacup 2", 330.0), "alice")
        written_elsewhere()
        clock.now += 2.0
        assert client.belief(teacup, "mass").measurement_count == belief.measurement_count + 1
        # The teabowl's own priorUpdated stays null; a refetch sees the teacups' new data.
        assert client.prior_updated("mass", "teabowl") is None
        assert client.prior("teabowl", "mass").measurement_count == borrowed.measurement_count + 1
        assert requests.take() == ["belief", "priorUpdated", "prior"]


def test_max_age_zero_checks_on_every_call(served: Served) -> None:
    with Client(served.base, max_age=0) as client:
        requests = counted(client)
        first = client.prior("teacup", "mass")
        for _ in range(3):
            assert client.prior("teacup", "mass") is first
        assert requests.take() == ["prior"] + ["priorUpdated"] * 3


# -- tokens ---------------------------------------------------------------------------------


def test_tokens_and_the_environment(served: Served, monkeypatch: pytest.MonkeyPatch) -> None:
    with (
        Client(served.base, token="ipalm_not-a-token") as bad,
        pytest.raises(UnauthenticatedError) as refused,
    ):
        bad.prior("teacup", "mass")
    assert refused.value.code == "UNAUTHENTICATED" and refused.value.status == 401
    assert "HTTP 401" in str(refused.value)
    with Client(served.base, token="") as anonymous:
        assert anonymous.query("{ me { username } }") == {"me": None}
        with pytest.raises(UnauthenticatedError) as write:
            anonymous.query("mutation { revokeToken }")
        assert write.value.status == 200 and write.value.path == ("revokeToken",)
    monkeypatch.setenv("IPALM_SERVER", served.base + "/")
    monkeypatch.setenv("IPALM_TOKEN", served.token)
    with Client() as from_env:
        assert from_env.server == served.base
        assert from_env.query("{ me { username } }") == {"me": {"username": "alice"}}
        assert from_env.prior("teacup", "mass").instance_count == 13


# -- offline --------------------------------------------------------------------------------

PRIOR_JSON: dict[str, Any] = {
    "category": "cup",
    "property": "mass",
    "element": "mass",
    "family": "lognormal-mixture",
    "parameters": {"weights": [1.0], "logMeans": [-1.5], "logSds": [0.25]},
    "unit": "kg",
    "noData": False,
    "mean": 0.2293,
    "std": 0.0582,
    "median": 0.2231,
    "quantiles": [{"p": 0.5, "value": 0.2231}],
    "probabilities": [],
    "instanceCount": 5,
    "measurementCount": 9,
    "flagged": [],
    "sources": ["lab"],
    "notes": [],
    "updated": "2025-03-01T10:00:00.123456+00:00",
    "basedOn": None,
    "setupBiases": [],
}


def mock_client(handler: Any, **kwargs: Any) -> Client:
    return Client("http://ipalm.test", transport=httpx.MockTransport(handler), **kwargs)


@pytest.mark.parametrize(
    ("status", "codes", "retryable"),
    [
        (429, set(), True),
        (503, {"STORE_UNAVAILABLE"}, True),
        (502, set(), True),
        (200, {"STORE_UNAVAILABLE"}, True),  # a resolver's store call failed, nothing written
        (200, {"RATE_LIMITED", "STORE_UNAVAILABLE"}, True),
        (200, {"STORE_UNAVAILABLE", "BAD_USER_INPUT"}, False),  # one error is the request's
        (400, set(), False),
        (200, set(), False),
        (500, {"INTERNAL_SERVER_ERROR"}, False),
        (401, {"UNAUTHENTICATED"}, False),
    ],
)
def test_which_answers_are_retryable(status: int, codes: set[str], retryable: bool) -> None:
    assert is_retryable(status, codes) is retryable


def test_http_failures_are_client_errors() -> None:
    def html_503(request: httpx.Request) -> httpx.Response:
        return httpx.Response(503, text="<html>down for maintenance</html>")

    with mock_client(html_503) as client, pytest.raises(ServiceUnavailableError) as down:
        client.prior("cup", "mass")
    assert down.value.code == "SERVICE_UNAVAILABLE" and down.value.status == 503
    assert "HTTP 503" in str(down.value) and "down for maintenance" in str(down.value)

    def store_503(request: httpx.Request) -> httpx.Response:
        body = {
            "errors": [{"message": "neo4j is down", "extensions": {"code": "STORE_UNAVAILABLE"}}]
        }
        return httpx.Response(503, json=body)

    with mock_client(store_503) as client, pytest.raises(StoreUnavailableError) as store:
        client.prior("cup", "mass")
    assert store.value.code == "STORE_UNAVAILABLE" and store.value.message == "neo4j is down"

    def teapot(request: httpx.Request) -> httpx.Response:
        return httpx.Response(418, text="I'm a teapot")

    with mock_client(teapot) as client, pytest.raises(ClientError) as odd:
        client.query("{ __typename }")
    assert odd.value.code == "HTTP_ERROR" and odd.value.status == 418

    with (
        Client(f"http://127.0.0.1:{free_port()}", timeout=2) as nowhere,
        pytest.raises(ConnectionFailedError) as unreachable,
    ):
        nowhere.prior("cup", "mass")
    assert unreachable.value.code == "CONNECTION_FAILED" and unreachable.value.status is None


def test_a_single_component_is_scipy_lognorm_and_results_are_read_only() -> None:
    result = PriorResult.from_json(PRIOR_JSON)
    dist = result.dist()
    assert dist.dist.name == "lognorm" and dist.kwds == {"s": 0.25, "scale": math.exp(-1.5)}
    assert math.isclose(dist.median(), math.exp(-1.5))
    assert result.updated == datetime.fromisoformat("2025-03-01T10:00:00.123456+00:00")
    with pytest.raises(dataclasses.FrozenInstanceError):
        result.instance_count = 6  # type: ignore[misc]
    with pytest.raises(TypeError):
        result.quantiles[0.5] = 1.0  # type: ignore[index]
    with pytest.raises(TypeError):
        result.parameters["weights"] = [0.5]  # type: ignore[index]
    changed = dataclasses.replace(
        result, parameters={"weights": [1.0], "logMeans": [-1.0], "logSds": [0.25]}
    )
    assert changed.dist().kwds["scale"] == math.exp(-1.0) and result.dist() is dist


def test_concurrent_calls_share_one_entry() -> None:
    sent: list[str] = []

    def answer(request: httpx.Request) -> httpx.Response:
        sent.append(json.loads(request.content)["query"])
        return httpx.Response(200, json={"data": {"prior": PRIOR_JSON}})

    with mock_client(answer, max_age=3600) as client:
        first = client.prior("cup", "mass")
        results: list[PriorResult] = []

        def work() -> None:
            for _ in range(2000):
                results.append(client.prior("cup", "mass"))

        threads = [threading.Thread(target=work) for _ in range(8)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    assert len(sent) == 1 and len(results) == 16_000
    assert all(r is first for r in results)


def test_next_actions_through_the_client(served: Served) -> None:
    from ipalm.client import NEXT_ACTIONS_QUERY

    teacup = served.object_id("teacup 2")
    with Client(served.base) as client:
        got = client.next_actions(teacup, ["mass"], first=5)
        raw = served.raw(
            NEXT_ACTIONS_QUERY, {"object": teacup, "goal": ["mass"], "actions": None, "first": 5}
        )["nextActions"]
        assert got == raw
        assert got["goal"] == ["mass"] and got["goals"][0]["kind"] == "cv"
        methods = {a["method"] for a in got["ranking"]}
        assert methods, got  # the scales that weighed the teacups
        for a in got["ranking"]:
            assert a["goals"][0]["via"] == "direct" and a["gain"] >= 0.0
        with pytest.raises(NotFoundError, match="karma"):
            client.next_actions(teacup, ["karma"])
