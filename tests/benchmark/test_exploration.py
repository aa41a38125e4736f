"""The exploration benchmark: the metrics of a run, a policy's entry on a task of kind
``exploration``, its leaderboard (GraphQL, the explorer), and the SQLite migration."""

from __future__ import annotations

import math
import re
import sqlite3
from pathlib import Path

import numpy as np
import pytest
from scipy import stats
from starlette.testclient import TestClient

from ipalm.benchmark.exploration import (
    RunScore,
    exploration_task,
    lognormal_mixture_crps,
    mass_crps,
    material_log_loss,
    score_run,
    submit_policy,
    summarise_policy,
)
from ipalm.graph.errors import DocumentError
from ipalm.graph.registry import open_store
from ipalm.graph.sqlite import SQLiteStore
from ipalm.graph.store import GraphStore
from ipalm.schema.settings import Settings
from ipalm.server.app import create_app
from ipalm.sim.exploration import ExplorationRun, GoalBelief, Step
from tests.sqlite_versions import downgrade, latest_version

pytest.importorskip("pybullet")  # ipalm.sim.exploration's lab


def closed_form_crps(mu: float, sigma: float, y: float) -> float:
    """The log-normal CRPS in closed form (Baran and Lerch 2015)."""
    z = (math.log(y) - mu) / sigma
    phi = stats.norm.cdf
    return float(
        y * (2 * phi(z) - 1)
        - 2 * math.exp(mu + sigma**2 / 2) * (phi(z - sigma) + phi(sigma / math.sqrt(2)) - 1)
    )


@pytest.mark.parametrize(("mu", "sigma", "y"), [(0.0, 0.5, 1.3), (-1.05, 0.01, 0.349), (2, 1, 0.2)])
def test_the_crps_quadrature_matches_the_closed_form(mu: float, sigma: float, y: float) -> None:
    got = lognormal_mixture_crps([1.0], [mu], [sigma], y)
    assert got == pytest.approx(closed_form_crps(mu, sigma, y), rel=1e-4)


def test_a_mixture_crps_lies_between_a_sharp_and_a_wrong_component() -> None:
    right = lognormal_mixture_crps([1.0], [math.log(0.35)], [0.02], 0.35)
    wrong = lognormal_mixture_crps([1.0], [math.log(3.5)], [0.02], 0.35)
    mixed = lognormal_mixture_crps([0.5, 0.5], [math.log(0.35), math.log(3.5)], [0.02, 0.02], 0.35)
    assert right < mixed < wrong


def belief(material: dict[str, float], mass: float, log_std: float) -> tuple[GoalBelief, ...]:
    return (
        GoalBelief("material", material),
        GoalBelief("mass", median=mass, log_mean=math.log(mass), log_std=log_std, unit="kg"),
    )


def a_run(budget: int = 3) -> ExplorationRun:
    """Look (plastic), weigh, look (metal with 0.95): the truth is metal, 0.35 kg."""
    run = ExplorationRun(
        "005_tomato_soup_can",
        "id",
        ("material", "mass"),
        "eig",
        0,
        budget,
        {"material": "metal", "mass_kg": 0.35},
    )
    run.start = belief({"plastic": 0.5, "metal": 0.1}, 0.1, 2.0)
    beliefs = [
        belief({"plastic": 0.6, "metal": 0.2}, 0.1, 2.0),
        belief({"plastic": 0.6, "metal": 0.2}, 0.351, 0.01),
        belief({"plastic": 0.05, "metal": 0.95}, 0.351, 0.01),
    ]
    before = run.start
    for k, (action, after) in enumerate(zip(("look", "weigh", "look"), beliefs, strict=True), 1):
        run.steps.append(Step(k, action, "test", 0.5, before, after, 0.1))
        before = after
    return run


def test_a_run_is_scored_after_every_step() -> None:
    s = score_run(a_run())
    assert s.log_loss == pytest.approx(
        [-math.log(0.1), -math.log(0.2), -math.log(0.2), -math.log(0.95)]
    )
    assert s.steps_to_reach == 3
    assert s.crps[2] < s.crps[1] / 10  # the weighing
    assert s.crps[0] == pytest.approx(mass_crps(a_run().start[1], 0.35))
    assert material_log_loss(GoalBelief("material", {"metal": 0.0}), "metal") == pytest.approx(
        -math.log(1e-15)
    )


def test_a_run_that_stopped_early_keeps_its_last_belief_and_a_miss_is_censored() -> None:
    run = a_run(budget=6)
    run.steps = run.steps[:2]  # never reached 0.9
    s = score_run(run)
    assert len(s.log_loss) == 7 and s.log_loss[6] == s.log_loss[2]
    assert s.steps_to_reach is None
    summary = summarise_policy([s, score_run(a_run(budget=6))], 6)
    assert summary["steps_to_0_9"] == pytest.approx((7 + 3) / 2)
    assert summary["reached_0_9"] == 0.5
    assert summary["log_loss_2"] == pytest.approx(-math.log(0.2))
    assert [row["k"] for row in summary["by_step"]] == list(range(7))


def scores(offset: float) -> list[RunScore]:
    rng = np.random.default_rng(3)
    return [
        RunScore(f"obj{i}", 0, tuple(offset + rng.random(7)), tuple(0.01 * rng.random(7)), 3)
        for i in range(6)
    ]


def test_policy_entries_rank_on_the_exploration_leaderboard(store: GraphStore) -> None:
    task = exploration_task({f"obj{i}": "metal" for i in range(6)})
    good = summarise_policy(scores(0.0), 6)
    bad = summarise_policy(scores(1.0), 6)
    record, created = submit_policy(store, task, "eig", good, setup="sim lab")
    assert created and record.score["kind"] == "exploration"
    again, created_again = submit_policy(store, task, "eig", good, setup="sim lab")
    assert not created_again and again.id == record.id
    submit_policy(store, task, "random", bad, setup="sim lab")
    app = create_app(Settings(seed_on_empty=False), store=store)
    with TestClient(app) as client:
        query = """{ leaderboard(task: "sim-exploration-material-mass") {
          entries { rank setup baseline metrics ci } } }"""
        data = client.post("/graphql", json={"query": query}).json()
        assert "errors" not in data, data
        entries = data["data"]["leaderboard"]["entries"]
        assert [e["setup"] for e in entries] == ["sim lab, policy eig", "sim lab, policy random"]
        assert entries[0]["rank"] == 1 and entries[1]["baseline"]
        assert entries[0]["metrics"]["log_loss_2"] == pytest.approx(good["log_loss_2"])
        assert (
            entries[0]["ci"]["log_loss_2"][0]
            <= good["log_loss_2"]
            <= entries[0]["ci"]["log_loss_2"][1]
        )
        html = client.get("/benchmark/sim-exploration-material-mass").text
        for key in ("log_loss_2", "crps_mass_6", "steps_to_0_9", "reached_0_9"):
            assert re.search(rf'<th scope="col"[^>]*><a href="[^"]*order={key}', html), key
        assert html.index("policy eig") < html.index("policy random")
        listing = client.get("/benchmark").text
        assert "sim-exploration-material-mass" in listing


def test_a_file_is_refused_on_an_exploration_task(store: GraphStore) -> None:
    from ipalm.benchmark.service import submit_file

    task = exploration_task({"obj": "metal"})
    submit_policy(store, task, "eig", summarise_policy(scores(0.0), 6), setup="sim lab")
    with pytest.raises(DocumentError) as refused:
        submit_file(
            store,
            task=task.name,
            setup="mine",
            algorithm="https://example.org/a",
            modality="rgb",
            text="dataset,dataset_id,trial,label,p\n",
            owner="alice",
        )
    assert refused.value.errors[0].path == "task"
    assert "exploration task" in refused.value.errors[0].message


def test_an_older_sqlite_store_takes_exploration_tasks_after_the_upgrade(tmp_path: Path) -> None:
    from ipalm.benchmark.tasks import install_tasks

    store = open_store(f"sqlite:///{tmp_path}/old.db", str(tmp_path / "files"))
    assert isinstance(store, SQLiteStore)
    store.setup()
    assert install_tasks(store)  # the YCB tasks, stored before the upgrade
    store.close()
    downgrade(tmp_path / "old.db", 12)
    with sqlite3.connect(tmp_path / "old.db") as conn, pytest.raises(sqlite3.IntegrityError):
        conn.execute(
            "INSERT INTO benchmark_tasks VALUES ('x', 'material', 'exploration', '{}', 'now')"
        )
    store = open_store(f"sqlite:///{tmp_path}/old.db", str(tmp_path / "files"))
    store.setup()
    assert store.schema_version() == latest_version()  # type: ignore[attr-defined]
    assert {t.name for t in store.benchmark_tasks()} >= {"ycb-mass", "ycb-material"}
    task = exploration_task({"obj": "metal"})
    _, created = submit_policy(store, task, "eig", summarise_policy(scores(0.0), 6), setup="s")
    assert created and store.benchmark_task(task.name) is not None
    store.close()


def test_a_generic_truth_counts_the_materials_below_it() -> None:
    belief = GoalBelief("material", {"hard-plastic": 0.6, "plastic": 0.2, "metal": 0.2})
    kinds = {"plastic": {"plastic", "hard-plastic", "soft-plastic"}}
    assert material_log_loss(belief, "plastic", kinds) == pytest.approx(-math.log(0.8))
    # without the hierarchy only the label itself counts
    assert material_log_loss(belief, "plastic") == pytest.approx(-math.log(0.2))
    # a specific truth is not met by its parent
    assert material_log_loss(belief, "hard-plastic", kinds) == pytest.approx(-math.log(0.6))
