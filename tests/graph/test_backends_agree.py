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
from ipalm.graph.store import UploadItem
from tests.conftest import NEO4J_URI, make_store
from tests.graph.test_store_contract import FULL_FILES, full_document
from tests.portable_data import write_sample_grasps
from tests.samples import legacy_shaped_document, sample_files

_VOLATILE = {"id", "created", "sensor_id", "measurement_id", "object_instance_id"}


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
        full = store.write_measurement(full_document(), "alice", FULL_FILES)
        store.upsert_category("banana", parents=["fruit"])
        banana = store.find_object_instance(dataset="ycb", dataset_id="011_banana")
        assert banana is not None
        write_sample_grasps(store, banana.id, full.measurement_id, "alice")
        page = store.grasp_proposals(banana.id)
        views.append(
            (
                everything(store),
                store.counts(),
                [(c.name, c.parents) for c in store.categories()],
                [(m.name, m.parent) for m in store.materials()],
                [(logical(g), g.measurement_id == full.measurement_id) for g in page.items],
            )
        )
    assert views[0] == views[1]
    assert views[0][1]["graspProposals"] == 5
    assert len(views[0][0]) == 25


@pytest.mark.slow
def test_a_configured_neo4j_that_does_not_answer_fails_the_run(tmp_path: Path) -> None:
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTEST_XDIST")}
    env["IPALM_TEST_NEO4J_URI"] = "bolt://127.0.0.1:1"
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "pytest",
            "-q",
            "-n0",
            "-p",
            "no:cacheprovider",
            "tests/graph/test_store_contract.py::test_setup_is_idempotent",
        ],
        cwd=Path(__file__).parents[2],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode != 0
    assert "1 passed, 1 error" in result.stdout, result.stdout[-2000:]


_BOARD_VOLATILE = {"submission", "created", "setup_id"}
_MASS_CSV = "dataset,dataset_id,trial,mean,std,unit,time_s\n"
_CATEGORY_CSV = "dataset,dataset_id,trial,label,p,time_s\n"


@pytest.mark.skipif(not NEO4J_URI, reason="no Neo4j configured: set IPALM_TEST_NEO4J_URI")
def test_sqlite_and_neo4j_give_the_same_leaderboards(
    tmp_path: Path, request: pytest.FixtureRequest
) -> None:
    from ipalm.benchmark import leaderboard as lb
    from ipalm.benchmark import seed_benchmark
    from ipalm.benchmark.cache import BoardCache
    from ipalm.benchmark.service import submit_file

    files = [
        (
            "ycb-mass",
            "force-torque",
            _MASS_CSV + "ycb,011_banana,0,66,2,g,0.5\n"
            "ycb,003_cracker_box,0,0.41,0.01,kg,0.5\nycb,nope,0,1,1,kg,\n",
        ),
        ("ycb-mass", "rgb", _MASS_CSV + "ycb,011_banana,0,0.2,,kg,\n"),
        (
            "ycb-mass",
            "depth",
            _MASS_CSV + "ycb,011_banana,0,66,2,g,0.5\nycb,003_cracker_box,0,0.41,0.01,kg,0.5\n",
        ),  # ties the first on the scored rows
        (
            "ycb-category",
            "rgb",
            _CATEGORY_CSV + "ycb,011_banana,0,fruit,0.7,\n"
            "ycb,011_banana,0,box,0.3,\nycb,003_cracker_box,0,box,1,\n",
        ),
    ]
    gt = {
        "upload_id": "gt-banana",
        "object_instance": {"dataset": "ycb", "dataset_id": "011_banana"},
        "setup": [{"type": "sensor", "name": "kern-pcb"}],
        "ground_truth": True,
        "estimates": [{"property": "mass", "elements": [{"mean": 70.0, "std": 0.4, "unit": "g"}]}],
    }
    lab = {
        "upload_id": "lab-banana",
        "object_instance": {"dataset": "ycb", "dataset_id": "011_banana"},
        "setup": [{"type": "arm", "name": "panda"}],
        "estimates": [
            {"property": "mass", "elements": [{"mean": 0.08, "std": 0.01, "unit": "kg"}]}
        ],
    }
    boards = []
    for backend in ("sqlite", "neo4j"):
        store = make_store(backend, tmp_path / backend, request)
        store.create_user("alice", "alice@example.org", "CTU")
        store.write_measurement(gt, "alice")
        store.write_measurement(lab, "alice")
        seed_benchmark(store)
        for task, modality, text in files:
            submit_file(
                store,
                task=task,
                setup=f"lab {modality}",
                algorithm="https://example.org/a",
                modality=modality,
                text=text,
                owner="alice",
            )
        cache = BoardCache(store)
        view: dict[tuple[str, str | None], list[Any]] = {}
        for record in store.benchmark_tasks():
            for only in (None, "rgb"):
                board = cache.board(record.name, only)
                view[(record.name, only)] = [
                    {k: v for k, v in e.to_json().items() if k not in _BOARD_VOLATILE}
                    for e in board.entries
                ] + [(g.modality, g.setup, [e.rank for e in g.entries]) for g in board.groups]
                assert board.entries == tuple(
                    lb.rank(
                        store.submissions(record.name, only), board.info, len(board.task.objects)
                    )
                )
        boards.append(view)
    sqlite_view, neo4j_view = boards
    assert sqlite_view.keys() == neo4j_view.keys()
    assert any(k[0].startswith("ycb-mass-measured-") for k in sqlite_view)
    for key in sqlite_view:
        assert sqlite_view[key] == neo4j_view[key], key
    mass = sqlite_view[("ycb-mass", None)]
    entries = [e for e in mass if isinstance(e, dict)]
    # the entries of one or two objects of 74 are listed, unranked; the two that tie on their
    # scored rows are listed oldest first
    lab_entries = [e for e in entries if e["source"] == "file"]
    assert lab_entries and all(e["rank"] == 0 for e in lab_entries)
    order = [e["modality"] for e in lab_entries]
    assert order.index("depth") == order.index("force-torque") + 1
    tied = [e["crps"] for e in lab_entries if e["modality"] in ("force-torque", "depth")]
    assert len(tied) == 2 and tied[0] == tied[1]
