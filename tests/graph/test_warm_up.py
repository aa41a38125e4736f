"""Warming up a store at start runs the hot statements and stores nothing."""

from __future__ import annotations

from ipalm.graph.neo4j import Neo4jStore
from ipalm.graph.neo4j.warmup import DOCUMENT_FILES, DOCUMENTS
from ipalm.graph.store import GraphStore, UploadItem
from tests.samples import legacy_shaped_document, sample_files


def test_warming_up_stores_nothing(store: GraphStore) -> None:
    doc = legacy_shaped_document(3, object_count=10, seed=1)
    store.write_measurements([UploadItem(doc, sample_files(doc))], "alice")
    digest, counts = store.digest(), store.counts()
    trips = getattr(store, "round_trips", 0)
    known = [dict(getattr(store, f"_known_{k}", {})) for k in ("setups", "algorithms", "elements")]
    took = store.warm_up()
    assert store.digest() == digest and store.counts() == counts
    if isinstance(store, Neo4jStore):
        assert took > 0
        # the upload's statements ran (lookup, objects, setups, algorithms, measurements,
        # evidence) besides the reads, all inside the rolled-back transaction
        assert store.round_trips - trips >= 10
        # what the rolled-back transaction learnt is not remembered as stored
        after = [store._known_setups, store._known_algorithms, store._known_elements]
        assert after == known
    else:
        assert took == 0.0
    # the documents it plans are valid uploads: stored for real, they are accepted
    items = [
        UploadItem(d, {name: name.encode() for name in names})
        for d, names in zip(DOCUMENTS, DOCUMENT_FILES, strict=True)
    ]
    results = store.write_measurements(items, "alice")
    assert [r.created for r in results] == [True] * len(DOCUMENTS)
    assert store.counts()["measurements"] == counts["measurements"] + len(DOCUMENTS)
