"""``ipalm load --jobs N``: measurements written by worker processes store what a load in one
process stores, on each backend; objects created with their file by their first measurement
across workers; a measurement a worker refuses stops the load naming its line."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from ipalm.graph.archive import dump_store, load_archive
from ipalm.graph.loading import parallel_possible
from ipalm.graph.portable import Loader, LoadError, logical_digest
from ipalm.graph.registry import open_store
from ipalm.graph.store import GraphStore, UploadItem
from tests.graph.test_archive import measurement_chunks, members, with_refused_measurement
from tests.portable_data import populate
from tests.samples import legacy_shaped_document, sample_files


def sqlite_store(root: Path) -> GraphStore:
    """An empty SQLite store under ``root``."""
    store = open_store(f"sqlite:///{root}/ipalm.db", str(root / "files"))
    store.setup()
    return store


@pytest.fixture(scope="module")
def source(tmp_path_factory: pytest.TempPathFactory) -> Iterator[GraphStore]:
    """One of every kind of entity (``tests/portable_data``)."""
    store = sqlite_store(tmp_path_factory.mktemp("source"))
    populate(store)
    yield store
    store.close()


@pytest.fixture(scope="module")
def archive(source: GraphStore, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The source in chunks of 10 entities: its measurements span several chunks."""
    path = tmp_path_factory.mktemp("archive") / "store.tar"
    dump_store(source, path, page=10)
    return path


def test_workers_write_what_one_process_writes(
    bare_store: GraphStore, source: GraphStore, archive: Path, tmp_path: Path
) -> None:
    assert parallel_possible(Loader(bare_store), 2)
    assert len(measurement_chunks(members(archive))) > 4
    alone = sqlite_store(tmp_path / "alone")
    try:
        expected = load_archive(alone, archive, jobs=1)
    finally:
        alone.close()
    report = load_archive(bare_store, archive, jobs=2)
    assert dict(report.written) == dict(expected.written)
    assert report.notes == expected.notes
    assert logical_digest(bare_store) == logical_digest(source)
    # the grasp outcomes found the measurements the workers wrote
    assert report.written["grasp_proposals"] == 5
    check = bare_store.rebuild_priors(apply=False)
    assert check.equal and check.max_difference < 1e-9
    again = load_archive(bare_store, archive, jobs=2)
    assert not any(again.written.values()), again.lines()
    assert again.present["measurements"] == source.counts()["measurements"]


def _with_object_file(index: int) -> tuple[dict[str, Any], dict[str, bytes]]:
    doc = legacy_shaped_document(index, object_count=3)
    doc["object_instance"]["file"] = "object.png"
    number = doc["object_instance"]["dataset_id"]
    return doc, sample_files(doc) | {"object.png": f"picture of {number}".encode()}


def test_an_object_with_a_file_is_created_by_its_first_measurement_across_workers(
    bare_store: GraphStore, tmp_path: Path
) -> None:
    first = sqlite_store(tmp_path / "first")
    try:
        first.create_user("alice", "alice@example.org", "CTU")
        items = [UploadItem(*_with_object_file(i)) for i in range(15)]
        first.write_measurements(items, "alice")
        path = tmp_path / "objects.tar"
        dump_store(first, path, page=2)  # the first measurement of each object in chunk 1 or 2
        report = load_archive(bare_store, path, jobs=2)
        assert report.written["objects"] == 3 and report.written["measurements"] == 15
        assert not report.notes, report.notes
        assert logical_digest(bare_store) == logical_digest(first)
        for n in range(3):
            obj = bare_store.find_object_instance(dataset="sample", dataset_id=f"obj_{n:04d}")
            assert obj is not None and obj.file is not None
            assert bare_store.files.read(obj.file.sha256) == f"picture of obj_{n:04d}".encode()
    finally:
        first.close()


def test_a_measurement_a_worker_refuses_names_its_line_and_writes_nothing_of_its_chunk(
    archive: Path, source: GraphStore, tmp_path: Path
) -> None:
    items, chunks, name = with_refused_measurement(archive, tmp_path / "bad.tar")
    lines = items[chunks[2]][1].splitlines()
    target = sqlite_store(tmp_path / "target")
    try:
        with pytest.raises(LoadError, match=f"{name} line 4 \\(upload '[^']+'\\): .*property"):
            load_archive(target, tmp_path / "bad.tar", jobs=2)
        stored = {
            (m.owner, m.upload_id) for m in target.list_measurements(first=500, series=False).items
        }
        refused = {(json.loads(line)["owner"], json.loads(line)["upload_id"]) for line in lines}
        before = {
            (json.loads(line)["owner"], json.loads(line)["upload_id"])
            for i in chunks[:2]
            for line in items[i][1].splitlines()
        }
        assert before <= stored and not refused & stored
        load_archive(target, archive, jobs=2)  # the good archive completes the load
        assert logical_digest(target) == logical_digest(source)
    finally:
        target.close()


def _children(pid: int) -> list[int]:
    found = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        found += [int(c) for c in (task / "children").read_text().split()]
    return found


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="reads /proc (Linux)")
def test_a_killed_parallel_load_leaves_whole_chunks_no_workers_and_resumes(
    tmp_path: Path,
) -> None:
    first = sqlite_store(tmp_path / "first")
    try:
        first.create_user("alice", "alice@example.org", "CTU")
        docs = [legacy_shaped_document(i, object_count=40, seed=3) for i in range(3000)]
        for start in range(0, len(docs), 500):
            batch = docs[start : start + 500]
            first.write_measurements([UploadItem(d, sample_files(d)) for d in batch], "alice")
        path = tmp_path / "big.tar"
        dump_store(first, path, page=100)
        expected = logical_digest(first)
    finally:
        first.close()
    target = sqlite_store(tmp_path / "target")  # set up, so that it can be counted at once
    url, files = target.url, str(target.files.root)
    command = [sys.executable, "-m", "ipalm", "load", str(path), "--jobs", "2"]
    process = subprocess.Popen(
        [*command, "--store", url, "--files", files],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and process.poll() is None:
            if target.counts()["measurements"] >= 300:  # the workers are writing
                break
            time.sleep(0.05)
        workers = [c for c in _children(process.pid) if _alive(c)]
        assert process.poll() is None, "the load ended before it could be killed"
        assert len(workers) == 2
        os.kill(process.pid, signal.SIGKILL)
        process.wait()
        deadline = time.monotonic() + 10
        while any(_alive(w) for w in workers) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not any(_alive(w) for w in workers), "worker processes outlived the load"
        stored = target.counts()["measurements"]
        assert 300 <= stored < len(docs) and stored % 100 == 0  # whole chunks of 100
        report = load_archive(target, path, jobs=2)
        assert report.present["measurements"] == stored
        assert logical_digest(target) == expected
    finally:
        if process.poll() is None:
            process.kill()
        target.close()
