"""ipalm names its own algorithms by a package URL (issue 22), and entries stored under the
invented ``github.com/ipalm/ipalm`` addresses of older releases take it when seeded again."""

from __future__ import annotations

from typing import Any

import pytest

from ipalm.benchmark.baselines import BASELINE_ALGORITHM
from ipalm.benchmark.service import submit_estimates, submit_file
from ipalm.benchmark.tasks import BenchmarkTask, install_tasks, ycb_tasks
from ipalm.graph.algorithms import canonical_algorithm, ipalm_version, own_algorithm
from ipalm.graph.errors import DocumentError
from ipalm.graph.store import GraphStore
from ipalm.grasping.pipeline import ALGORITHM as GRASPING

OLD_BASELINE = "https://github.com/ipalm/ipalm/blob/main/ipalm/benchmark/baselines.py"
OLD_SIM = "https://github.com/ipalm/ipalm/tree/v0.1.0/ipalm/sim/actions.py"


def test_ipalms_own_algorithms_are_package_urls_not_invented_repositories() -> None:
    version = ipalm_version()
    assert f"pkg:pypi/ipalm@{version}#ipalm/benchmark/baselines.py" == BASELINE_ALGORITHM
    assert GRASPING.repository == f"pkg:pypi/ipalm@{version}#ipalm/grasping"
    assert own_algorithm("ipalm/sim/actions.py", "0.1.0") == (
        "pkg:pypi/ipalm@0.1.0#ipalm/sim/actions.py"
    )
    assert canonical_algorithm(OLD_SIM) == "pkg:pypi/ipalm@0.1.0#ipalm/sim/actions.py"
    assert canonical_algorithm(OLD_BASELINE) == "pkg:pypi/ipalm#ipalm/benchmark/baselines.py"
    assert canonical_algorithm(
        "https://github.com/ipalm/ipalm/tree/main/ipalm/grasping#learned"
    ) == ("pkg:pypi/ipalm#ipalm/grasping/learned")
    for other in ("https://github.com/hartvjir/detectron2", "https://example.org/ipalm/ipalm"):
        assert canonical_algorithm(other) == other


def test_the_sim_labs_algorithm_is_a_package_url() -> None:
    lab = pytest.importorskip("ipalm.sim.lab")
    assert own_algorithm("ipalm/sim/actions.py") == lab.ALGORITHM
    assert lab.SETUP["algorithm"] == lab.ALGORITHM


def ycb_mass(store: GraphStore) -> BenchmarkTask:
    install_tasks(store)
    (task,) = [t for t in ycb_tasks() if t.name == "ycb-mass"]
    return task


def estimate(task: BenchmarkTask) -> list[dict[str, Any]]:
    o = task.objects[0]
    return [
        {"dataset": o.dataset, "dataset_id": o.dataset_id, "trial": 0, "mean": 0.1, "std": 0.05}
    ]


def test_a_baseline_stored_under_an_invented_address_takes_the_package_url_on_reseed(
    store: GraphStore,
) -> None:
    task = ycb_mass(store)
    details: dict[str, Any] = {
        "setup": "category prior (no sensing)",
        "version": "3",
        "modality": "reference",
        "owner": None,
        "source": "baseline",
        "key": f"baseline:{task.name}:v3",
        "baseline": True,
    }
    old, _ = submit_estimates(store, task, estimate(task), algorithm=OLD_BASELINE, **details)
    new, created = submit_estimates(
        store, task, estimate(task), algorithm=BASELINE_ALGORITHM, **details
    )
    assert created and new.id != old.id
    (only,) = [s for s in store.submissions(task.name) if s.baseline]
    assert only.algorithm == BASELINE_ALGORITHM
    again, created = submit_estimates(
        store, task, estimate(task), algorithm=BASELINE_ALGORITHM, **details
    )
    assert not created and again.id == new.id
    # Someone else's entry under the same key is never touched.
    other: dict[str, Any] = {**details, "key": "sim:x", "baseline": False, "source": "simulation"}
    kept, _ = submit_estimates(
        store, task, estimate(task), algorithm="https://example.org/x", **other
    )
    submit_estimates(store, task, estimate(task), algorithm=own_algorithm("ipalm/sim"), **other)
    assert kept.id in {s.id for s in store.submissions(task.name)}


def test_a_submission_may_name_ipalms_own_code_by_its_package_url(store: GraphStore) -> None:
    task = ycb_mass(store)
    o = task.objects[0]
    header = "dataset,dataset_id,trial,mean,std,unit,time_s\n"
    csv = f"{header}{o.dataset},{o.dataset_id},0,0.1,0.05,kg,\n"
    common: dict[str, Any] = {
        "task": task.name,
        "setup": "sim",
        "modality": "reference",
        "text": csv,
    }
    done = submit_file(
        store, algorithm=own_algorithm("ipalm/sim/actions.py"), owner="alice", **common
    )
    assert done.submission.algorithm == own_algorithm("ipalm/sim/actions.py")
    for bad in ("pkg:npm/left-pad@1.0.0", "pkg:pypi/ipalm@1 #x", "javascript:alert(1)"):
        with pytest.raises(DocumentError) as caught:
            submit_file(store, algorithm=bad, owner="alice", **common)
        assert [e.path for e in caught.value.errors] == ["algorithm"]
