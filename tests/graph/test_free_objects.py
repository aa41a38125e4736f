"""Free-form objects of a document (``parameters``, ``other``) keep the documents' caps."""

from __future__ import annotations

import copy
from typing import Any

import pytest

from ipalm.graph.documents import MAX_OBJECT_KEYS, MAX_TEXT_LENGTH
from ipalm.graph.errors import DocumentError
from ipalm.graph.store import GraphStore
from tests.samples import legacy_shaped_document, sample_files


def document(**changes: Any) -> dict[str, Any]:
    """A sample document with its setup's first element and its object changed."""
    doc = copy.deepcopy(legacy_shaped_document(0, object_count=3))
    doc["setup"][0].update(changes.get("element", {}))
    doc["object_instance"].update(changes.get("object", {}))
    return doc


@pytest.mark.parametrize(
    ("changes", "path", "phrase"),
    [
        ({"element": {"parameters": {"k" * 1_000_000: 1}}}, "setup[0].parameters", "key longer"),
        (
            {"object": {"other": {f"k{i}": i for i in range(MAX_OBJECT_KEYS + 1)}}},
            "object_instance.other",
            f"more than {MAX_OBJECT_KEYS} keys",
        ),
        (
            {"object": {"other": {"note": "x" * (MAX_TEXT_LENGTH + 1)}}},
            "object_instance.other",
            "string longer",
        ),
        ({"object": {"other": {"a": [1e308]}}}, "object_instance.other.a[0]", "within ±1e+100"),
        (
            {"element": {"parameters": {"a": [[[[[[[[[1]]]]]]]]]}}},
            "setup[0].parameters",
            "deeper",
        ),
    ],
)
def test_free_objects_over_the_caps_are_refused(
    store: GraphStore, changes: dict[str, Any], path: str, phrase: str
) -> None:
    doc = document(**changes)
    with pytest.raises(DocumentError) as caught:
        store.write_measurement(doc, "alice", sample_files(doc))
    problems = [(e.path, e.message) for e in caught.value.errors]
    assert any(p == path and phrase in m for p, m in problems), problems
    assert store.counts()["measurements"] == 0


def test_free_objects_within_the_caps_are_stored(store: GraphStore) -> None:
    doc = document(object={"other": {"notes": "fine", "nested": {"a": [1, 2, {"b": None}]}}})
    assert store.write_measurement(doc, "alice", sample_files(doc)).created
