"""``ipalm dataset pilot``: the pilot release's code path on three YCB models and two repeats
(the full release, 78 models and 3 repeats, takes minutes: ``docs/datasets.md``).

The archive is deterministic, holds every repeat, loads into a fresh store of either backend
with ``ipalm load``, where the simulated tasks' leaderboards and the scores of the loaded
measurements equal the original store's; loading it twice adds nothing."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

import pytest

pytest.importorskip("pybullet")

from ipalm.benchmark import leaderboard as lb
from ipalm.benchmark.derive import derived_groups
from ipalm.benchmark.scoring import score
from ipalm.benchmark.tasks import BenchmarkTask
from ipalm.datasets import PILOT, SIM_USER, ReleaseReport, build_release, file_sha256
from ipalm.graph.model import JsonObject, MeasurementFilter
from ipalm.graph.portable import logical_digest
from ipalm.graph.registry import open_store
from ipalm.graph.store import GraphStore
from tests.cli_runner import run_ipalm
from tests.conftest import NEO4J_URI, make_store

pytestmark = pytest.mark.slow  # the simulated lab, twice

#: A can (every action), the foam brick (soft) and the mug (too wide to weigh or squeeze).
RECIPE = replace(PILOT, objects=("005", "061", "025"), repeats=2)


@dataclass
class Built:
    archive: Path
    work: Path
    report: ReleaseReport


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory) -> Built:
    root = tmp_path_factory.mktemp("release")
    archive = root / "pilot-small.tar.gz"
    report = build_release(RECIPE, archive, root / "work", echo=lambda _: None)
    return Built(archive, root / "work", report)


def _original(built: Built) -> GraphStore:
    return open_store(f"sqlite:///{built.work / 'ipalm.db'}", str(built.work / "files"))


def _sim_tasks(store: GraphStore) -> list[BenchmarkTask]:
    return [
        BenchmarkTask.from_record(r) for r in store.benchmark_tasks() if r.name.startswith("sim-")
    ]


def _metrics(store: GraphStore) -> dict[tuple[str, int], JsonObject]:
    """Each simulated task's leaderboard entries: their rank and scored numbers."""
    out: dict[tuple[str, int], JsonObject] = {}
    for task in _sim_tasks(store):
        for entry in lb.board(store, task.name).entries:
            row = entry.to_json()
            for volatile in ("submission", "created", "setup_id"):
                row.pop(volatile)
            out[(task.name, entry.rank)] = row
    return out


def _derived_scores(store: GraphStore) -> dict[tuple[str, str], JsonObject]:
    """The stored measurements' estimates of each simulated task, scored (not stored)."""
    out = {}
    for task in _sim_tasks(store):
        for (_, algorithm, version, modality), group in derived_groups(store, task).items():
            key = (task.name, f"{group['setup']} {algorithm} {version} {modality}")
            out[key] = score(task, group["estimates"])
    return out


def assert_close(a: object, b: object, where: str = "") -> None:
    """Equal, numbers to 1e-9 (relative), recursively."""
    if isinstance(a, float) and isinstance(b, float):
        assert math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-12) or a == b, where
    elif isinstance(a, dict) and isinstance(b, dict):
        assert a.keys() == b.keys(), where
        for key in a:
            assert_close(a[key], b[key], f"{where}.{key}")
    elif isinstance(a, list | tuple) and isinstance(b, list | tuple):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_close(x, y, f"{where}[{i}]")
    else:
        assert a == b, where


def test_the_same_recipe_builds_the_same_bytes(built: Built, tmp_path: Path) -> None:
    again = build_release(RECIPE, tmp_path / "again.tar.gz", tmp_path / "work", echo=lambda _: None)
    assert again.sha256 == built.report.sha256 == file_sha256(built.archive)
    assert again.counts == built.report.counts


def test_the_release_holds_every_repeat_and_its_entries(built: Built) -> None:
    recorded = len(list((built.work / "lab").glob("experiment_*/*/data/measurement.json")))
    store = _original(built)
    try:
        page = store.list_measurements(MeasurementFilter(), first=500)
        assert not page.has_next_page
        ours = [m for m in page.items if m.owner == SIM_USER]
        assert len(ours) == recorded > 0  # no repeat collapsed into another's upload id
        looks = [m for m in ours if m.estimates[0].property == "category"]
        assert len(looks) == 3 * RECIPE.repeats  # every object looked at, every repeat
        assert all(m.object_pose is not None for m in ours)
        tasks = {t.property for t in _sim_tasks(store)}
        assert tasks == {"mass", "stiffness", "size", "category", "material"}
    finally:
        store.close()
    counts = built.report.counts
    assert counts["submissions"] == built.report.entries == 5
    assert counts["benchmark_tasks"] == 5
    skipped = dict(built.report.skipped)
    assert "025_mug weigh #0" in skipped and "no grasp" in skipped["025_mug weigh #0"]


@pytest.mark.parametrize("backend", ["sqlite", "neo4j"])
def test_the_archive_loads_into_a_fresh_store_and_scores_the_same(
    built: Built, backend: str, tmp_path: Path, request: pytest.FixtureRequest
) -> None:
    target = make_store(backend, tmp_path / "target", request)
    url = f"sqlite:///{tmp_path}/target/ipalm.db" if backend == "sqlite" else NEO4J_URI
    assert url is not None
    files = str(tmp_path / "target" / "files")
    loaded = run_ipalm("load", str(built.archive), "--store", url, "--files", files)
    assert loaded.returncode == 0, loaded.stderr
    n = built.report.counts["measurements"]
    assert f"measurements: {n} written, 0 present" in loaded.stdout

    original = _original(built)
    try:
        expected, derived = _metrics(original), _derived_scores(original)
        assert len(expected) == 5 and len(derived) == 5
        assert_close(_metrics(target), expected, "leaderboard")
        assert_close(_derived_scores(target), derived, "derived")
        assert target.counts()["measurements"] == original.counts()["measurements"]
        # The stored measurements score as the entries the lab's folders gave.
        for task in _sim_tasks(original):
            (entry,) = lb.board(original, task.name).entries
            (mine,) = (v for k, v in derived.items() if k[0] == task.name)
            for metric in ("mae", "crps", "accuracy", "log_loss"):
                assert_close(mine.get(metric), entry.submission.score["own"].get(metric), metric)
    finally:
        original.close()

    digest, counts = logical_digest(target), target.counts()
    again = run_ipalm("load", str(built.archive), "--store", url, "--files", files)
    assert again.returncode == 0, again.stderr
    assert " written," in again.stdout and all(
        line.split(": ")[1].startswith("0 written") for line in again.stdout.splitlines()
    ), again.stdout
    assert logical_digest(target) == digest and target.counts() == counts


def test_a_bad_recipe_or_a_used_work_folder_is_refused(tmp_path: Path) -> None:
    bad = run_ipalm(
        "dataset",
        "pilot",
        str(tmp_path / "a.tar.gz"),
        "--objects",
        "bogus_thing",
        "--work",
        str(tmp_path / "w"),
    )
    assert bad.returncode == 1 and "objects: 'bogus_thing' is not a YCB model" in bad.stderr
    zero = run_ipalm("dataset", "pilot", str(tmp_path / "a.tar.gz"), "--repeats", "0")
    assert zero.returncode == 1 and "repeats: must be at least 1, got 0" in zero.stderr
    (tmp_path / "used" / "lab").mkdir(parents=True)
    used = run_ipalm(
        "dataset",
        "pilot",
        str(tmp_path / "a.tar.gz"),
        "--objects",
        "005",
        "--work",
        str(tmp_path / "used"),
    )
    assert used.returncode == 1 and "lab is there from an earlier build" in used.stderr
    assert not (tmp_path / "a.tar.gz").exists()
