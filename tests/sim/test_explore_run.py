"""``ipalm explore run``: the closed exploration loop in the simulated lab, on both backends.

Each test explores one object for 2-3 steps through a real uvicorn over the store (SQLite, then
Neo4j): ask ``nextActions``, run the action, record it through Butler, upload, re-ask.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

pytest.importorskip("pybullet")

from ipalm.client import Client
from ipalm.graph.model import MeasurementFilter, MeasurementRecord
from ipalm.graph.store import GraphStore
from ipalm.ingest.uploader import Uploader
from ipalm.priors.seed import seed_reference_data
from ipalm.schema import auth
from ipalm.sim.exploration import (
    EXPLORE_DATASET,
    ExplorationError,
    check_request,
    explore,
    format_step,
    simulated_setup_id,
)
from ipalm.sim.lab import ACTIONS
from tests.cli_runner import run_ipalm
from tests.live_server import serve_in_thread
from tests.snapshots import StoreSnapshots

pytestmark = pytest.mark.slow  # the simulated lab end to end


@dataclass
class Lab:
    """A served store with the reference data, a client and an uploader of ``explorer``."""

    store: GraphStore
    client: Client
    uploader: Uploader
    work: Path


def _seed(store: GraphStore) -> str:
    store.create_user("explorer", "explorer@example.org", "CTU")
    seed_reference_data(store)
    token = auth.new_token()
    store.create_token("explorer", auth.token_hash(token), "test")
    return token


@pytest.fixture(params=["sqlite", "neo4j"])
def lab(
    request: pytest.FixtureRequest, tmp_path: Path, store_snapshots: StoreSnapshots
) -> Iterator[Lab]:
    store, token = store_snapshots.restore(request.param, "explore", _seed, tmp_path, request)
    with (
        serve_in_thread(store.url, tmp_path / "files") as base,
        Client(base, token, max_age=0.0) as client,
        Uploader(base, token, tmp_path / "uploaded.jsonl") as uploader,
    ):
        yield Lab(store, client, uploader, tmp_path / "work")


def _explored(store: GraphStore, dataset_id_prefix: str) -> list[MeasurementRecord]:
    page = store.list_measurements(MeasurementFilter(), first=200)
    return [
        m
        for m in page.items
        if m.object_instance.dataset == EXPLORE_DATASET
        and (m.object_instance.dataset_id or "").startswith(dataset_id_prefix)
    ]


def test_the_eig_loop_acts_uploads_and_narrows_the_goal(lab: Lab) -> None:
    lines: list[str] = []
    run = explore(
        lab.client,
        lab.uploader,
        "005_tomato_soup_can",
        ["mass"],
        budget=2,
        policy="eig",
        seed=1,
        work_dir=lab.work,
        stop_at_hint=False,
        echo=lines.append,
    )
    assert run.stopped == "the budget" and len(run.steps) == 2
    steps = [line for line in lines if line.startswith("step ")]
    assert len(steps) == 2 and steps[0].startswith("step 1: ")
    actions = [s.action for s in run.steps]
    assert set(actions) <= set(ACTIONS) and all(s.failed is None for s in run.steps)
    # Weighing is the only action of the lab that reads mass, and the can (70 mm across) fits
    # the stroke: the loop takes it within two steps.
    assert "weigh" in actions
    weighed = run.steps[actions.index("weigh")]
    mass_before = weighed.before[0]
    mass_after = weighed.after[0]
    assert mass_after.median is not None and mass_before.log_std is not None
    assert mass_after.median == pytest.approx(run.truth["mass_kg"], rel=0.05)
    assert (mass_after.log_std or 0.0) < mass_before.log_std / 10
    assert weighed.predicted_gain is not None and weighed.predicted_gain > 0
    # Every step's reading is stored once, on the explored instance, and nowhere else.
    measured = _explored(lab.store, "005_tomato_soup_can-eig-s1-")
    assert len(measured) == sum(s.uploaded for s in run.steps) >= 2
    assert len({m.object_instance.id for m in measured}) == 1
    # The calibration objects' true materials were stated by their owner, the lab: the
    # simulated look's material model is measured on them, not the default alone.
    setup_id = simulated_setup_id(lab.client)
    assert setup_id is not None
    models = lab.client.query(
        'query($s: ID!) { sensorModel(setup: $s, property: "material") { source objects } }',
        {"s": setup_id},
    )["sensorModel"]
    assert models and all(m["objects"] >= 2 for m in models), models


def test_the_eig_loop_looks_rather_than_weigh_an_object_it_believes_too_wide(lab: Lab) -> None:
    # The mug (105 x 93 x 81 mm) does not fit the 73 mm the 2F-85 takes. Before any reading the
    # size belief is every category's; the first look's category reading makes it the mug's.
    run = explore(
        lab.client,
        lab.uploader,
        "025_mug",
        ["material", "mass"],
        budget=2,
        policy="eig",
        seed=2,
        work_dir=lab.work,
        stop_at_hint=False,
        echo=lambda _: None,
    )
    assert [s.action for s in run.steps] == ["look", "look"]
    assert all(s.failed is None for s in run.steps)
    answer = lab.client.next_actions(run.object_id, ["material", "mass"], first=100)
    setup_id = simulated_setup_id(lab.client)
    rows = {r["method"]: r for r in answer["ranking"] if r["setupId"] == setup_id}
    weigh, look = rows["mass"], rows["mat-vision"]
    # given success the weighing would rank first; its chance of failing ranks it below a look
    assert weigh["unconditionalGain"] / weigh["costSeconds"] > look["gainPerSecond"]
    assert weigh["gainPerSecond"] < look["gainPerSecond"]
    assert 0.0 < weigh["successProbability"] < 0.5 and look["successProbability"] == 1.0


def test_a_failed_action_is_recorded_with_its_reason_and_never_uploaded(lab: Lab) -> None:
    # The mug is wider than the gripper's stroke: the fixed order is look, weigh, squeeze.
    run = explore(
        lab.client,
        lab.uploader,
        "025_mug",
        ["material"],
        budget=2,
        policy="fixed",
        seed=0,
        work_dir=lab.work,
        stop_at_hint=False,
        echo=lambda _: None,
    )
    looked, weighed = run.steps
    assert looked.action == "look" and looked.failed is None and looked.uploaded == 2
    assert weighed.action == "weigh" and weighed.uploaded == 0
    assert weighed.failed is not None and "stroke" in weighed.failed
    assert "FAILED" in format_step(weighed) and "not uploaded" in format_step(weighed)
    assert run.experiment_dir is not None
    statuses = [json.loads(p.read_text()) for p in run.experiment_dir.glob("*/status.json")]
    failed = [s for s in statuses if s.get("status") == "failed"]
    assert len(failed) == 1 and "stroke" in failed[0]["error"]
    measured = _explored(lab.store, "025_mug-fixed-s0-")
    assert len(measured) == 2  # the look's two labels; nothing of the weighing
    assert not any(e.property == "mass" for m in measured for e in m.estimates)


def test_an_unknown_goal_property_is_not_found_before_anything_runs(lab: Lab) -> None:
    with pytest.raises(ExplorationError, match=r"NOT_FOUND.*wetness"):
        explore(
            lab.client,
            lab.uploader,
            "061_foam_brick",
            ["wetness"],
            budget=2,
            work_dir=lab.work,
            echo=lambda _: None,
        )
    assert _explored(lab.store, "061_foam_brick") == []


@pytest.mark.parametrize(
    ("goal", "budget", "policy", "message"),
    [
        (["material"], 0, "eig", "budget: must be a whole number from 1 to 100, got 0"),
        (["material"], 101, "eig", "budget: must be a whole number from 1 to 100, got 101"),
        ([], 3, "eig", "goal: name at least one property"),
        (["mass", "mass"], 3, "eig", "goal: a property is named twice"),
        (["mass"], 3, "greedy", "policy: no policy 'greedy'"),
    ],
)
def test_bad_requests_are_refused(goal: list[str], budget: int, policy: str, message: str) -> None:
    with pytest.raises(ExplorationError, match=message.replace("(", r"\(").replace(")", r"\)")):
        check_request(goal, budget, policy)


def test_the_command_refuses_a_budget_out_of_range_before_starting_a_server(
    tmp_path: Path,
) -> None:
    done = run_ipalm(
        "explore",
        "run",
        "005",
        "--goal",
        "material,mass",
        "--budget",
        "101",
        "--out",
        str(tmp_path),
    )
    assert done.returncode == 1
    assert "budget: must be a whole number from 1 to 100, got 101" in done.stderr
    assert not (tmp_path / "ipalm.db").exists()


def test_the_command_refuses_an_unknown_object(tmp_path: Path) -> None:
    done = run_ipalm("explore", "run", "no_such_thing", "--goal", "mass", "--out", str(tmp_path))
    assert done.returncode == 1
    assert "object:" in done.stderr and "no_such_thing" in done.stderr


def test_the_command_explores_on_its_own_server(tmp_path: Path) -> None:
    done = run_ipalm(
        "explore",
        "run",
        "061",
        "--goal",
        "mass",
        "--budget",
        "2",
        "--no-stop",
        "--out",
        str(tmp_path),
    )
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    steps = [line for line in lines if line.startswith("step ")]
    assert len(steps) == 2 and steps[0].startswith("step 1: weigh")
    assert "stopped after 2 steps: the budget" in lines
    assert any(line.startswith("simulated truth: material foam, mass 0.028") for line in lines)
    assert (tmp_path / "ipalm.db").exists()  # its own store, seeded, in the work folder
