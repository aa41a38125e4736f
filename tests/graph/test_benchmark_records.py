"""The benchmark on both backends: tasks, submissions, leaderboards, the API and the CLI."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import pytest

from ipalm.benchmark import leaderboard as lb
from ipalm.benchmark import seed_benchmark
from ipalm.benchmark.service import submit_file
from ipalm.benchmark.tasks import install_tasks, load_task, ycb_tasks
from ipalm.cli import main
from ipalm.graph.errors import DocumentError
from ipalm.graph.store import GraphStore
from ipalm.priors.seed import SYSTEM_USER, seed_reference_data
from tests.api_client import Api
from tests.schema.test_api import make_api

HEADER = "dataset,dataset_id,trial,mean,std,unit,time_s\n"
GOOD = HEADER + "ycb,011_banana,0,66,2,g,0.5\nycb,003_cracker_box,0,0.41,0.01,kg,0.5\n"
BAD_ROWS = GOOD + "ycb,nope,0,1,1,kg,\nycb,004_sugar_box,0,0.5,-1,kg,\n"


def _submit(store: GraphStore, text: str, setup: str, modality: str = "force-torque") -> None:
    submit_file(
        store,
        task="ycb-mass",
        setup=setup,
        algorithm=f"https://example.org/{setup.replace(' ', '-')}",
        modality=modality,
        text=text,
        owner="alice",
    )


def test_submissions_are_stored_scored_and_idempotent(store: GraphStore) -> None:
    install_tasks(store)
    assert [t.name for t in store.benchmark_tasks()] == [
        "ycb-category",
        "ycb-mass",
        "ycb-material",
        "ycb-size",
    ]
    done = submit_file(
        store,
        task="ycb-mass",
        setup="lab",
        algorithm="https://example.org/a",
        modality="force/torque",
        text=BAD_ROWS,
        owner="alice",
    )
    assert done.created and done.submission.modality == "force-torque"
    assert [r["path"] for r in done.submission.rejected] == ["line 4.dataset_id", "line 5.std"]
    again = submit_file(
        store,
        task="ycb-mass",
        setup="lab",
        algorithm="https://example.org/a",
        modality="force-torque",
        text=BAD_ROWS,
        owner="alice",
    )
    assert not again.created and again.submission.id == done.submission.id
    (stored,) = store.submissions("ycb-mass", with_estimates=True)
    assert stored.score == done.submission.score and stored.score["n"] == 2
    assert stored.score["rejected"] == 2 and stored.score["missing"] == 72
    assert stored.estimates is not None and len(stored.estimates) == 2
    # Scoring again from the stored estimates gives the same numbers.
    from ipalm.benchmark.scoring import score

    task = load_task(store, "ycb-mass")
    assert stored.score["filled_by_baseline"] == 0  # no baseline in this store to fill with
    assert stored.score["own"] == {
        k: v
        for k, v in stored.score.items()
        if k not in ("ci", "kind", "own", "filled_by_baseline")
    }
    rescored = score(task, list(stored.estimates), rejected=2)
    assert {k: v for k, v in stored.score.items() if k in rescored} == rescored


def test_bad_submissions_store_nothing(store: GraphStore) -> None:
    install_tasks(store)
    with pytest.raises(DocumentError) as info:
        submit_file(
            store, task="nope", setup="", algorithm="a", modality="smell", text=GOOD, owner="alice"
        )
    assert {e.path for e in info.value.errors} == {"task", "setup", "algorithm", "modality"}
    with pytest.raises(DocumentError) as info:
        _submit(store, HEADER + "ycb,nope,0,1,1,kg,\n", "lab")
    assert [e.path for e in info.value.errors] == ["file.line 2.dataset_id"]
    assert store.submissions("ycb-mass") == []


def truth_csv(factor: float, rel_std: float, objects: int) -> str:
    """A ycb-mass file of the task's first ``objects`` objects: each true mass times ``factor``."""
    (task,) = [t for t in ycb_tasks() if t.name == "ycb-mass"]
    rows = [
        f"{o.dataset},{o.dataset_id},0,{o.value * factor},{o.value * factor * rel_std},kg,"
        for o in task.objects[:objects]
        if o.value is not None
    ]
    return HEADER + "\n".join(rows) + "\n"


def test_leaderboards_order_group_and_flag_baselines(store: GraphStore) -> None:
    seed_reference_data(store)
    seed_benchmark(store)
    _submit(store, truth_csv(1.02, 0.03, 40), "good")
    _submit(store, truth_csv(3.0, 0.01, 74), "bad", modality="rgb")
    _submit(store, GOOD, "two objects")
    task = load_task(store, "ycb-mass")
    info = lb.metric_info("continuous", None)
    entries = lb.rank(store.submissions("ycb-mass"), info, len(task.objects))
    assert [e.submission.setup for e in entries][:2] == ["good", "category prior (no sensing)"]
    assert [e.rank for e in entries] == [1, 2, 3, 0]
    # two objects of 74: scored on the task (72 filled by the baseline), listed last, unranked
    assert entries[-1].submission.setup == "two objects"
    assert entries[-1].submission.score["filled_by_baseline"] == 72
    crps = [e.metric("crps") for e in entries if e.rank]
    assert crps == sorted(crps)  # type: ignore[type-var]
    baseline = [e for e in entries if e.submission.baseline]
    assert len(baseline) == 1 and baseline[0].submission.modality == "reference"
    (only,) = store.submissions("ycb-mass", with_estimates=True, baselines_only=True)
    assert only.id == baseline[0].submission.id and only.estimates
    assert store.submissions("ycb-mass", "rgb", baselines_only=True) == []
    # Ordered the other way for a higher-is-better metric.
    cov = lb.rank(store.submissions("ycb-mass"), lb.metric_info("continuous", "coverage95"))
    values = [e.metric("coverage95") for e in cov]
    assert values == sorted(values, reverse=True)  # type: ignore[type-var]
    groups = lb.groups(entries, info, len(task.objects))
    assert [(g.modality, g.setup) for g in groups] == [
        ("force-torque", "good"),
        ("force-torque", "two objects"),
        ("reference", "category prior (no sensing)"),
        ("rgb", "bad"),
    ]
    assert [e.rank for e in groups[1].entries] == [0]
    assert [e.submission.setup for e in lb.rank(store.submissions("ycb-mass", "rgb"), info)] == [
        "bad"
    ]
    assert len(task.objects) == 74


def test_ties_share_a_rank(store: GraphStore) -> None:
    install_tasks(store)
    _submit(store, GOOD, "one")
    _submit(store, GOOD + "\n", "two")
    _submit(store, HEADER + "ycb,011_banana,0,1,1,kg,\n", "three")
    entries = lb.rank(store.submissions("ycb-mass"), lb.metric_info("continuous", "mae"))
    assert [(e.rank, e.submission.setup) for e in entries] == [
        (1, "one"),
        (1, "two"),
        (3, "three"),
    ]


# -- the API -------------------------------------------------------------------------------


@pytest.fixture
def api(bare_store: GraphStore) -> Iterator[Api]:
    install_tasks(bare_store)
    yield from make_api(bare_store)


SUBMIT = """mutation($file: Upload, $csv: String, $task: String!, $modality: String!) {
  submitBenchmark(task: $task, setup: "lab", algorithm: "https://example.org/a",
                  modality: $modality, version: "1", file: $file, csv: $csv) {
    created accepted errors { line path message }
    entry { n rejected mae crps setup algorithm modality baseline } } }"""
BOARD = """query($task: String!, $m: String, $o: String) {
  leaderboard(task: $task, modality: $m, orderBy: $o) {
    orderBy lowerIsBetter task { name kind unit objectCount }
    entries { rank setup algorithm modality n rejected covered filledByBaseline mae crps
              coverage68 baseline }
    groups { modality setup entries { rank } } } }"""


def test_submit_and_query_over_graphql(api: Api) -> None:
    token = api.user("bob")
    tasks = api.gql("{ benchmarkTasks { name kind columns defaultMetric metrics { key } } }")
    assert [t["name"] for t in tasks["benchmarkTasks"]][1] == "ycb-mass"
    data = api.gql(
        SUBMIT,
        {"task": "ycb-mass", "modality": "depth", "file": None, "csv": None},
        token,
        files={"variables.file": ("s.csv", BAD_ROWS.encode())},
    )["submitBenchmark"]
    assert data["created"] and data["accepted"] == 2
    assert [e["line"] for e in data["errors"]] == [4, 5]
    assert data["entry"]["rejected"] == 2 and data["entry"]["modality"] == "depth"
    text = api.gql(SUBMIT, {"task": "ycb-mass", "modality": "rgb", "csv": GOOD}, token)
    assert text["submitBenchmark"]["errors"] == []
    board = api.gql(BOARD, {"task": "ycb-mass"})["leaderboard"]
    assert board["orderBy"] == "crps" and board["lowerIsBetter"]
    # two objects of 74 each: listed, unranked (a tie: oldest first)
    assert [e["modality"] for e in board["entries"]] == ["depth", "rgb"]
    assert [(e["rank"], e["covered"]) for e in board["entries"]] == [(0, 2), (0, 2)]
    for modality in ("force-torque", "audio"):
        full = truth_csv(1.0 if modality == "audio" else 1.1, 0.05, 74)
        api.gql(SUBMIT, {"task": "ycb-mass", "modality": modality, "csv": full}, token)
    board = api.gql(BOARD, {"task": "ycb-mass"})["leaderboard"]
    assert [(e["modality"], e["rank"]) for e in board["entries"]] == [
        ("audio", 1),
        ("force-torque", 2),
        ("depth", 0),
        ("rgb", 0),
    ]
    only = api.gql(BOARD, {"task": "ycb-mass", "m": "rgb"})["leaderboard"]
    assert [e["modality"] for e in only["entries"]] == ["rgb"]


def test_graphql_errors_name_the_field(api: Api) -> None:
    token = api.user("bob")
    unauth = api.error(SUBMIT, {"task": "ycb-mass", "modality": "rgb", "csv": GOOD})
    assert unauth["extensions"]["code"] == "UNAUTHENTICATED"
    bad = api.error(SUBMIT, {"task": "nope", "modality": "smell", "csv": GOOD}, token)
    assert bad["extensions"]["code"] == "BAD_USER_INPUT"
    assert {f["path"] for f in bad["extensions"]["fields"]} == {"task", "modality"}
    rows = api.error(
        SUBMIT, {"task": "ycb-mass", "modality": "rgb", "csv": HEADER + "a,b,c\n"}, token
    )
    assert rows["extensions"]["fields"][0]["path"] == "file.line 2"
    metric = api.error(BOARD, {"task": "ycb-mass", "o": "bogus"})
    assert metric["extensions"]["fields"][0]["path"] == "orderBy"
    assert api.gql(BOARD, {"task": "ycb-mass"})["leaderboard"]["entries"] == []


# -- the CLI -------------------------------------------------------------------------------


def test_the_cli_scores_submits_and_prints_the_leaderboard(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    where = ["--store", f"sqlite:///{tmp_path}/ipalm.db", "--files", str(tmp_path / "files")]
    assert main(["seed", *where]) == 0
    capsys.readouterr()
    assert main(["bench", "seed", *where]) == 0
    assert json.loads(capsys.readouterr().out)["tasks"] == 4
    path = tmp_path / "s.csv"
    path.write_text(BAD_ROWS)
    assert main(["bench", "score", "--task", "ycb-mass", str(path), "--json", *where]) == 1
    scored = json.loads(capsys.readouterr().out)
    assert scored["n"] == 2 and [e["line"] for e in scored["errors"]] == [4, 5]
    assert main(["bench", "leaderboard", "--task", "ycb-mass", "--json", *where]) == 0
    (entry,) = json.loads(capsys.readouterr().out)
    for key in (
        "mae",
        "rmse",
        "mre",
        "nll",
        "crps",
        "coverage68",
        "coverage95",
        "n",
        "rejected",
        "setup",
        "algorithm",
        "modality",
    ):
        assert key in entry
    assert entry["baseline"] is True
    assert main(["bench", "leaderboard", "--task", "ycb-category", "--json", *where]) == 0
    (cat,) = json.loads(capsys.readouterr().out)
    assert {"accuracy", "log_loss", "brier", "ece"} <= cat.keys()
    submit = ["bench", "submit", "--task", "ycb-mass", "--setup", "lab", "--modality", "rgb"]
    submit += ["--algorithm", "https://example.org/a", "--user", SYSTEM_USER, "--json"]
    assert main([*submit, str(path), *where]) == 1  # stored, with rows refused
    stored = json.loads(capsys.readouterr().out)
    assert stored["created"] and stored["entry"]["rejected"] == 2
    assert (
        main(["bench", "leaderboard", "--task", "ycb-mass", "--modality", "rgb", "--json", *where])
        == 0
    )
    assert [e["setup"] for e in json.loads(capsys.readouterr().out)] == ["lab"]
    assert main(["bench", "tasks", "--json", *where]) == 0
    assert len(json.loads(capsys.readouterr().out)) == 4
    assert main(["bench", "leaderboard", "--task", "nope", *where]) == 1
    assert "unknown task" in capsys.readouterr().err


# -- the leaderboards' cache ---------------------------------------------------------------


def _other_store(store: GraphStore, tmp_path: Path) -> GraphStore:
    """A second store on the same data, as another process would open it."""
    from ipalm.graph.registry import open_store
    from ipalm.graph.sqlite import SQLiteStore

    if isinstance(store, SQLiteStore):
        other = open_store(f"sqlite:///{tmp_path}/ipalm.db", str(tmp_path / "files"))
    else:
        from ipalm.graph.neo4j import Neo4jStore
        from tests.conftest import NEO4J_URI

        assert isinstance(store, Neo4jStore) and NEO4J_URI
        other = Neo4jStore(NEO4J_URI, store.files)
    return other


def test_the_counter_moves_with_every_new_task_and_submission_only(
    store: GraphStore, tmp_path: Path
) -> None:
    start = store.benchmark_version()
    install_tasks(store)
    assert store.benchmark_version() == start + 4
    install_tasks(store)  # already stored: nothing changes
    assert store.benchmark_version() == start + 4
    _submit(store, GOOD, "one")
    assert store.benchmark_version() == start + 5
    _submit(store, GOOD, "one")  # the same submission again
    with pytest.raises(DocumentError):
        _submit(store, HEADER + "ycb,nope,0,1,1,kg,\n", "refused")
    assert store.benchmark_version() == start + 5


def test_the_cache_sees_this_and_other_processes_submissions(
    store: GraphStore, tmp_path: Path
) -> None:
    from ipalm.benchmark.cache import BoardCache

    install_tasks(store)
    cache = BoardCache(store, version_ttl=0.0)
    assert cache.board("ycb-mass").entries == ()
    first = cache.board("ycb-mass")
    assert cache.board("ycb-mass") is first  # nothing changed: the same object
    _submit(store, GOOD, "mine")  # this process's write
    assert [e.submission.setup for e in cache.board("ycb-mass").entries] == ["mine"]
    other = _other_store(store, tmp_path)
    try:
        submit_file(
            other,
            task="ycb-mass",
            setup="theirs",
            algorithm="https://example.org/theirs",
            modality="rgb",
            text=HEADER + "ycb,011_banana,0,0.2,0.01,kg,\n",
            owner="alice",
        )
    finally:
        other.close()
    board = cache.board("ycb-mass")
    assert [e.submission.setup for e in board.entries] == ["mine", "theirs"]
    assert [e.submission.setup for e in cache.board("ycb-mass", "rgb").entries] == ["theirs"]
    assert cache.task(store, "ycb-mass") is board.task  # the definition is parsed once
    with pytest.raises(DocumentError) as info:
        cache.board("nope", "smell")
    assert {e.path for e in info.value.errors} == {"task", "modality"}


def test_graphql_leaderboard_shows_a_submission_at_once(api: Api) -> None:
    token = api.user("bob")
    assert api.gql(BOARD, {"task": "ycb-mass"})["leaderboard"]["entries"] == []
    assert api.gql(BOARD, {"task": "ycb-mass"})["leaderboard"]["entries"] == []  # cached
    api.gql(SUBMIT, {"task": "ycb-mass", "modality": "rgb", "csv": GOOD}, token)
    (entry,) = api.gql(BOARD, {"task": "ycb-mass"})["leaderboard"]["entries"]
    assert entry["modality"] == "rgb" and entry["n"] == 2
