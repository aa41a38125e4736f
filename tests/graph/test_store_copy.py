"""``ipalm store copy``: SQLite to Neo4j and back, on the seeded store with the simulated lab's
uploads; the logical digests and the rebuilt priors are equal."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from ipalm.graph.loading import copy_store
from ipalm.graph.model import MeasurementFilter
from ipalm.graph.portable import logical_digest
from ipalm.graph.registry import open_store
from ipalm.graph.store import GraphStore
from ipalm.priors.lookup import category_prior
from tests.conftest import make_store
from tests.portable_data import populate

pytestmark = pytest.mark.slow  # the simulated lab, then a store written three times


@pytest.fixture(scope="module")
def lab_store(tmp_path_factory: pytest.TempPathFactory) -> Iterator[GraphStore]:
    """``ipalm demo`` on two YCB objects (the seeded store and the simulated lab's uploads),
    then one of every other kind of entity (``tests/portable_data``)."""
    pytest.importorskip("pybullet")
    from ipalm.demo import run_demo

    root = tmp_path_factory.mktemp("lab")
    report = run_demo(
        work_dir=root,
        objects=["005_tomato_soup_can", "061_foam_brick"],
        seed=3,
        echo=lambda _: None,
    )
    assert report.accepted > 0 and report.rejected == 0
    store = open_store(f"sqlite:///{root / 'ipalm.db'}", str(root / "files"))
    populate(store)
    yield store
    store.close()


def priors_of(store: GraphStore) -> dict[tuple[str, str], list[float]]:
    """Every category's prior of each measured property, as its quantiles or probabilities."""
    page = store.list_measurements(MeasurementFilter(), first=500)
    categories = sorted({c for m in page.items if (c := m.object_instance.category)})
    out: dict[tuple[str, str], list[float]] = {}
    for category in categories:
        for prop in ("mass", "density", "elasticity"):
            answer = category_prior(store, category, prop)
            out[(category, prop)] = [v for _, v in answer.quantiles]
        material = category_prior(store, category, "material")
        out[(category, "material")] = [p.p for p in material.probabilities]
    return out


def assert_same_priors(a: GraphStore, b: GraphStore) -> None:
    pa, pb = priors_of(a), priors_of(b)
    assert pa.keys() == pb.keys() and pa
    for key, values in pa.items():
        assert np.allclose(values, pb[key], rtol=1e-9, atol=0), key


def test_sqlite_to_neo4j_to_sqlite_keeps_everything(
    lab_store: GraphStore, tmp_path: Path, request: pytest.FixtureRequest
) -> None:
    neo4j = make_store("neo4j", tmp_path / "neo4j", request)
    first = copy_store(lab_store, neo4j, jobs=2)
    assert first.written["measurements"] == lab_store.counts()["measurements"]
    back = open_store(f"sqlite:///{tmp_path}/back.db", str(tmp_path / "back-files"))
    request.addfinalizer(back.close)
    back.setup()
    copy_store(neo4j, back)
    digest = logical_digest(lab_store)
    assert logical_digest(neo4j) == digest == logical_digest(back)
    for kind in ("measurements", "estimates", "sensorOutputs", "files", "graspProposals"):
        assert neo4j.counts()[kind] == back.counts()[kind] == lab_store.counts()[kind], kind
    for store in (neo4j, back):
        check = store.rebuild_priors(apply=False)
        assert check.equal and check.max_difference < 1e-9, check.mismatches[:3]
    assert_same_priors(lab_store, neo4j)
    assert_same_priors(lab_store, back)
    again = copy_store(lab_store, neo4j)
    assert not any(again.written.values()), again.lines()


def test_sqlite_to_sqlite_through_the_command(lab_store: GraphStore, tmp_path: Path) -> None:
    from tests.cli_runner import run_ipalm

    target = f"sqlite:///{tmp_path}/copy.db"
    result = run_ipalm(
        "store",
        "copy",
        source_url(lab_store),
        target,
        "--source-files",
        str(lab_store.files.root),
        "--target-files",
        str(tmp_path / "files"),
    )
    assert result.returncode == 0, result.stderr
    assert "measurements: " in result.stdout
    copy = open_store(target, str(tmp_path / "files"))
    try:
        assert logical_digest(copy) == logical_digest(lab_store)
        assert_same_priors(lab_store, copy)
    finally:
        copy.close()


def source_url(store: GraphStore) -> str:
    """The SQLite URL of a store opened from a file."""
    path = getattr(store, "path", None)
    assert path is not None
    return f"sqlite:///{path}"
