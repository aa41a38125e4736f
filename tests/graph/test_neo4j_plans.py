"""The Neo4j statements of a page, a measurement's detail and an upload find their nodes
through indexes: every statement the store sends for them is planned with ``EXPLAIN`` on a real
server, and no plan scans every node, or every node of a label that grows with the data; and
the statements are parameterised, so that another document reuses the same plans."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest
from neo4j import Session
from neo4j._sync.work.transaction import TransactionBase

from ipalm.graph.model import MeasurementFilter
from ipalm.graph.neo4j import Neo4jStore
from ipalm.graph.store import GraphStore, UploadItem
from tests.samples import KINDS, legacy_shaped_document, sample_files

pytestmark = pytest.mark.parametrize("bare_store", ["neo4j"], indirect=True)

#: Labels of the reference vocabulary: tens of nodes, read whole when the vocabulary is loaded.
VOCABULARY_LABELS = {"Property", "Category", "Material"}

Statement = tuple[str, dict[str, Any]]


@pytest.fixture
def sent(monkeypatch: pytest.MonkeyPatch) -> Iterator[list[Statement]]:
    """Every statement the driver sends to the server (auto-commit or in a transaction)."""
    statements: list[Statement] = []
    session_run, transaction_run = Session.run, TransactionBase.run

    def in_session(self: Session, query: Any, parameters: Any = None, **kwargs: Any) -> Any:
        statements.append((str(query), {**(parameters or {}), **kwargs}))
        return session_run(self, query, parameters, **kwargs)

    def in_transaction(self: Any, query: Any, parameters: Any = None, **kwargs: Any) -> Any:
        statements.append((str(query), {**(parameters or {}), **kwargs}))
        return transaction_run(self, query, parameters, **kwargs)

    monkeypatch.setattr(Session, "run", in_session)
    monkeypatch.setattr(TransactionBase, "run", in_transaction)
    yield statements


def operators(plan: dict[str, Any]) -> Iterator[tuple[str, str]]:
    """(operator, details) of every operator of an ``EXPLAIN`` plan, depth first."""
    yield plan["operatorType"].split("@")[0], str(plan.get("args", {}).get("Details", ""))
    for child in plan.get("children", []):
        yield from operators(child)


def scans(store: Neo4jStore, statement: Statement) -> list[str]:
    """The operators of the statement's plan that read nodes without an index seek, except
    scans of the vocabulary (its label or the index of its names: with the name in the
    parameters' map, the planner may read a few dozen categories rather than seek one) and
    the ordered index scan of a page by creation time."""
    query, parameters = statement
    with store._driver.session(database=store.database) as session:
        plan = session.run("EXPLAIN " + query, parameters).consume().plan
    assert plan is not None, query
    found = []
    for operator, details in operators(plan):
        label = details.split(":")[-1]
        vocabulary_index = any(f":{v}(name)" in details for v in VOCABULARY_LABELS)
        if (
            operator == "AllNodesScan"
            or (operator == "NodeByLabelScan" and label not in VOCABULARY_LABELS)
            # a page in creation order walks this index in order and stops after `first`
            or (
                "Scan" in operator
                and operator != "NodeByLabelScan"
                and "Measurement(created)" not in details
                and not vocabulary_index
            )
        ):
            found.append(f"{operator} {details}")
    return found


def check(store: Neo4jStore, statements: list[Statement], what: str) -> None:
    """Plan every statement sent; fail naming the ones that scan."""
    assert statements, f"{what}: no statement was sent"
    bad = {q[:120]: s for q, p in statements if (s := scans(store, (q, p)))}
    assert bad == {}, f"{what}: statements that scan: {bad}"


def test_the_hot_statements_seek_through_indexes(
    bare_store: GraphStore, sent: list[Statement]
) -> None:
    store = bare_store
    assert isinstance(store, Neo4jStore)
    store.create_user("alice", "alice@example.org", "Lab")
    # the check sees a scan where there is one: no index holds a measurement's method
    unindexed = ("MATCH (m:Measurement {method: $method}) RETURN m.id", {"method": "weigh"})
    assert scans(store, unindexed) == ["NodeByLabelScan m:Measurement"]
    docs = [legacy_shaped_document(i, object_count=20) for i in range(60)]
    sent.clear()
    store.write_measurements([UploadItem(d, sample_files(d)) for d in docs], "alice")
    check(store, list(sent), "the first uploads (new objects, setups and algorithms)")

    sent.clear()
    texts = []
    for i in range(3):
        doc = legacy_shaped_document(200 + 4 * i, object_count=20)  # the same kind each
        start = len(sent)
        store.write_measurement(doc, "alice", sample_files(doc))
        texts.append([q for q, _ in sent[start:]])
    check(store, list(sent), "uploads to known objects and setups")
    # parameterised: other documents send the same statement texts (one plan each, reused)
    assert texts[0] == texts[1] == texts[2]

    sent.clear()
    page = store.list_measurements(None, 50, None, "created", False)
    store.list_measurements(None, 50, page.end_cursor, "-created", True)
    for where in (
        MeasurementFilter(category="mug"),
        MeasurementFilter(property="mass", owner="alice"),
        MeasurementFilter(object_instance=page.items[0].object_instance.id),
    ):
        store.list_measurements(where, 50, None, "-created", False)
    check(store, list(sent), "pages of measurements")

    sent.clear()
    store.get_measurements([m.id for m in page.items[:3]], True)
    store.get_measurements([page.items[0].id], False)
    check(store, list(sent), "measurements by id")


def kinds_of_upload(index: int) -> list[dict[str, Any]]:
    """Documents of every shape: each kind of the 2022 uploads (an image and a categorical
    estimate, a recording and a material estimate, a short series and a density, three long
    series and an elasticity), one with no estimate at all, and one naming its object by id."""
    docs = [legacy_shaped_document(index + i, object_count=20, kind=k) for i, k in enumerate(KINDS)]
    bare = legacy_shaped_document(index + 10, object_count=20, kind="density")
    bare["estimates"] = []
    return [*docs, bare]


def test_every_statement_sends_one_map_and_uploads_of_any_shape_send_the_same_texts(
    bare_store: GraphStore, sent: list[Statement]
) -> None:
    """Neo4j caches a plan per text and per the types of the parameters, a list's or a
    string's type including a bucket of its length: so the texts must not depend on the
    document, and the parameters travel in one map, whose type does not depend on its
    content."""
    store = bare_store
    assert isinstance(store, Neo4jStore)
    alice = store.create_user("alice", "alice@example.org", "Lab")
    first = kinds_of_upload(0)
    store.write_measurements([UploadItem(d, sample_files(d)) for d in first], alice)
    object_id = store.list_measurements(None, 1, None, "created", False).items[0]
    by_id = legacy_shaped_document(50, object_count=20, kind="density")
    by_id["object_instance"] = {"id": object_id.object_instance.id}
    sent.clear()
    texts = []
    for doc in [*kinds_of_upload(100), by_id]:
        start = len(sent)
        store.write_measurement(doc, alice, sample_files(doc))
        texts.append([q for q, _ in sent[start:] if "ObjectInstance) WHERE o.id IN" not in q])
    start = len(sent)
    batch = kinds_of_upload(200)
    store.write_measurements([UploadItem(d, sample_files(d)) for d in batch], alice)
    texts.append([q for q, _ in sent[start:]])
    assert all(t == texts[0] for t in texts), "\n".join(
        " | ".join(q[:40] for q in t) for t in texts
    )
    writes = list(sent)
    assert writes and all(set(parameters) == {"p"} for _, parameters in writes), writes
    assert all("$p." in q or "$" not in q for q, _ in writes)
    # reads: lists and maps in the map, scalars typed on their own (an index seek on
    # ``o.id = $p.object`` was planned as a scan once the store held data)
    sent.clear()
    store.get_measurements([m.id for m in store.list_measurements(None, 30).items])
    store.get_measurements([object_id.id])
    store.list_measurements(MeasurementFilter(object_instance=object_id.object_instance.id))
    store.user_for_token("f" * 64)
    assert sent
    for q, parameters in sent:
        inner = parameters.get("p", {})
        outer = {k: v for k, v in parameters.items() if k != "p"}
        assert not any(isinstance(v, (list, tuple, dict)) for v in outer.values()), q
        assert all(isinstance(v, (list, tuple, dict)) for v in inner.values()), q
        assert all(f"$p.{k}" in q for k in inner) and all(f"${k}" in q for k in outer), q


def test_the_warm_up_sends_every_statement_of_the_hot_requests(
    bare_store: GraphStore, sent: list[Statement], tmp_path: Any
) -> None:
    """What a server's first requests send (an upload of any shape, to new or stored objects,
    setups and algorithms, its authentication, the versions the caches compare, pages and
    details), the warm-up has sent before, so that their plans are made when they come."""
    from ipalm.graph.files import FileStore

    store = bare_store
    assert isinstance(store, Neo4jStore)
    alice = store.create_user("alice", "alice@example.org", "Lab")
    # a fresh server process: nothing known about the stored setups and algorithms
    server = Neo4jStore(store.uri, FileStore(tmp_path / "files"))
    try:
        sent.clear()
        server.warm_up()
        warmed = {q for q, _ in sent}
        sent.clear()
        docs = kinds_of_upload(0)
        server.write_measurements([UploadItem(d, sample_files(d)) for d in docs], alice)
        page = server.list_measurements(None, 50, None, "-created", False)
        filling = legacy_shaped_document(300, object_count=20, kind="density")
        filling["object_instance"] = {"maker": "lab", "common_name": "cup"}
        later = dict(filling, upload_id="filled")
        later["object_instance"] = {"maker": "lab", "common_name": "cup", "category": "mug"}
        by_id = legacy_shaped_document(301, object_count=20, kind="mat-sound")
        by_id["object_instance"] = {"id": page.items[0].object_instance.id}
        for doc in (filling, later, by_id, kinds_of_upload(400)[4], docs[0]):
            server.write_measurement(doc, alice, sample_files(doc))
        server.write_measurements(
            [UploadItem(d, sample_files(d)) for d in kinds_of_upload(500)], alice
        )
        server.user_for_token("f" * 64)
        server.content_version()
        server.priors_version()
        for series in (True, False):
            for order in ("created", "-created"):
                found = server.list_measurements(None, 50, None, order, series)
                server.list_measurements(None, 50, found.end_cursor, order, series)
            server.get_measurements([m.id for m in found.items[:7]], series)
            server.get_measurement(found.items[0].id)
        hot = {q for q, _ in sent}
        assert hot - warmed == set(), [q[:100] for q in hot - warmed]
    finally:
        server.close()
