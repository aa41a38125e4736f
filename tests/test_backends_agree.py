"""Both backends store the same logical graph: the same documents read back the same."""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from ipalm.graph.model import MeasurementRecord
from ipalm.graph.samples import legacy_shaped_document, sample_files
from ipalm.graph.store import UploadItem
from tests.conftest import NEO4J_URI, make_store
from tests.test_store_contract import FULL_FILES, full_document

_VOLATILE = {"id", "created", "sensor_id", "measurement_id"}


def logical(value: Any) -> Any:
    """A record as plain data without the ids and times each backend makes up."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {
            f.name: logical(getattr(value, f.name))
            for f in dataclasses.fields(value)
            if f.name not in _VOLATILE
        }
    if isinstance(value, tuple | list):
        return [logical(v) for v in value]
    return value


def everything(store: Any) -> list[Any]:
    page = store.list_measurements(first=500)
    records: list[MeasurementRecord] = list(page.items)
    return sorted((logical(m) for m in records), key=lambda m: m["upload_id"])


@pytest.mark.skipif(not NEO4J_URI, reason="no Neo4j configured: set IPALM_TEST_NEO4J_URI")
def test_sqlite_and_neo4j_return_the_same_records(
    tmp_path: Path, request: pytest.FixtureRequest
) -> None:
    docs = [legacy_shaped_document(i, object_count=6) for i in range(24)]
    views = []
    for backend in ("sqlite", "neo4j"):
        store = make_store(backend, tmp_path / backend, request)
        store.create_user("alice", "alice@example.org", "CTU")
        store.write_measurements([UploadItem(d, sample_files(d)) for d in docs], "alice")
        store.write_measurement(full_document(), "alice", FULL_FILES)
        store.upsert_category("banana", parents=["fruit"])
        views.append(
            (
                everything(store),
                store.counts(),
                [(c.name, c.parents) for c in store.categories()],
                [(m.name, m.parent) for m in store.materials()],
            )
        )
    assert views[0] == views[1]
    assert len(views[0][0]) == 25


def test_a_configured_neo4j_that_does_not_answer_fails_the_run(tmp_path: Path) -> None:
    env = {**os.environ, "IPALM_TEST_NEO4J_URI": "bolt://127.0.0.1:1"}
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "pytest",
            "-q",
            "-p",
            "no:cacheprovider",
            "tests/test_store_contract.py::test_setup_is_idempotent",
        ],
        cwd=Path(__file__).parent.parent,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode != 0
    assert "1 passed, 1 error" in result.stdout, result.stdout[-2000:]
