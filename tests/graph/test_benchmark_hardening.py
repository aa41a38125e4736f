"""The benchmark against hostile submissions: values whose metrics overflow, withdrawal."""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from ipalm.benchmark import metrics
from ipalm.benchmark.scoring import score
from ipalm.benchmark.service import MAX_STORED_PROBLEMS
from ipalm.benchmark.submissions import MAX_ROWS, parse_submission
from ipalm.benchmark.tasks import install_tasks, ycb_tasks
from ipalm.cli import main
from ipalm.graph.store import GraphStore
from tests.api_client import Api
from tests.graph.test_benchmark_records import GOOD, HEADER
from tests.schema.test_api import make_api


@pytest.fixture
def api(bare_store: GraphStore) -> Iterator[Api]:
    install_tasks(bare_store)
    yield from make_api(bare_store)


SUBMIT = """mutation($csv: String!) {
  submitBenchmark(task: "ycb-mass", setup: "lab", algorithm: "https://example.org/a",
                  modality: "rgb", csv: $csv) {
    accepted errors { path message } entry { id rmse crps nll } } }"""
BOARD = """{ leaderboard(task: "ycb-mass") { entries { id setup rmse crps nll mae } } }"""
WITHDRAW = """mutation($id: ID!) { withdrawSubmission(id: $id) { id withdrawn } }"""


def test_values_whose_metrics_cannot_be_finite_are_refused(api: Api) -> None:
    token = api.user("bob")
    hostile = GOOD + (
        "ycb,001_chips_can,0,1e308,1e308,kg,1\n"  # beyond the ±1e100 cap
        "ycb,005_tomato_soup_can,0,1e100,,t,1\n"  # within the cap in t, not in kg
    )
    data = api.gql(SUBMIT, {"csv": hostile}, token)["submitBenchmark"]
    assert data["accepted"] == 2
    assert [e["path"] for e in data["errors"]] == [
        "line 4.mean",
        "line 4.std",
        "line 5.unit",
    ]
    assert "1e+100" in data["errors"][0]["message"]
    entries = api.gql(BOARD)["leaderboard"]["entries"]
    assert all(e["rmse"] is not None and np.isfinite(e["rmse"]) for e in entries)
    assert api.client.get("/benchmark/ycb-mass").status_code == 200
    only_bad = api.error(SUBMIT, {"csv": HEADER + "ycb,001_chips_can,0,1e308,1e308,kg,1\n"}, token)
    assert only_bad["extensions"]["code"] == "BAD_USER_INPUT"
    assert only_bad["extensions"]["fields"][0]["path"] == "file.line 2.mean"


def test_a_std_too_small_for_the_error_of_an_exact_truth_is_refused() -> None:
    (mass,) = [t for t in ycb_tasks() if t.name == "ycb-mass"]
    exact = replace(mass, objects=tuple(replace(o, std=0.0) for o in mass.objects))
    text = HEADER + "ycb,004_sugar_box,0,1e99,1e-300,kg,1\nycb,011_banana,0,66,1e-3,g,\n"
    parsed = parse_submission(text, exact)
    assert [(e.path, "not be finite" in e.message) for e in parsed.rejected] == [
        ("line 2.std", True)
    ]
    assert [e["line"] for e in parsed.estimates] == [3]
    scored = score(exact, parsed.estimates)
    assert all(np.isfinite(scored[k]) for k in ("nll", "crps", "rmse"))


def test_large_finite_values_are_averaged_without_overflow() -> None:
    big = np.array([1.5e308, 1.5e308, 1.0e308])
    assert np.isfinite(metrics.summarise({"mae": big})["mae"])  # type: ignore[arg-type]
    assert metrics.summarise({"mae": big})["mae"] == pytest.approx(1.5e308 / 3 * 2 + 1e308 / 3)
    interval = metrics.bootstrap_ci(big, np.random.default_rng(0), resamples=50)
    assert interval is not None and all(np.isfinite(v) for v in interval)


def test_the_submitter_or_an_admin_withdraws_a_submission(api: Api) -> None:
    bob, alice, admin = api.user("bob"), api.user("alice"), api.user("root", admin=True)
    first = api.gql(SUBMIT, {"csv": GOOD}, bob)["submitBenchmark"]["entry"]["id"]
    other = GOOD.replace("66,2", "67,2")
    second = api.gql(SUBMIT, {"csv": other}, bob)["submitBenchmark"]["entry"]["id"]
    assert {e["id"] for e in api.gql(BOARD)["leaderboard"]["entries"]} == {first, second}
    refused = api.error(WITHDRAW, {"id": first}, alice)
    assert refused["extensions"]["code"] == "FORBIDDEN"
    assert api.error(WITHDRAW, {"id": first})["extensions"]["code"] == "UNAUTHENTICATED"
    done = api.gql(WITHDRAW, {"id": first}, bob)["withdrawSubmission"]
    assert done == {"id": first, "withdrawn": True}
    assert [e["id"] for e in api.gql(BOARD)["leaderboard"]["entries"]] == [second]
    assert api.error(WITHDRAW, {"id": first}, bob)["extensions"]["code"] == "NOT_FOUND"
    assert api.gql(WITHDRAW, {"id": second}, admin)["withdrawSubmission"]["withdrawn"]
    assert api.gql(BOARD)["leaderboard"]["entries"] == []
    wrong = api.error(WITHDRAW, {"id": "bm90IGFuIGlk"}, bob)
    assert wrong["extensions"]["code"] == "BAD_USER_INPUT"


def test_the_cli_withdraws_a_submission(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    where = ["--store", f"sqlite:///{tmp_path}/ipalm.db", "--files", str(tmp_path / "files")]
    assert main(["seed", *where]) == 0
    assert main(["bench", "seed", *where]) == 0
    capsys.readouterr()
    assert main(["bench", "leaderboard", "--task", "ycb-mass", "--json", *where]) == 0
    (entry,) = json.loads(capsys.readouterr().out)
    assert main(["bench", "withdraw", entry["submission"], *where]) == 0
    assert "withdrawn" in capsys.readouterr().out
    assert main(["bench", "leaderboard", "--task", "ycb-mass", "--json", *where]) == 0
    assert json.loads(capsys.readouterr().out) == []
    assert main(["bench", "withdraw", entry["submission"], *where]) == 1


SUBMIT_AS = """mutation($csv: String!, $setup: String!, $algorithm: String!, $version: String) {
  submitBenchmark(task: "ycb-mass", setup: $setup, algorithm: $algorithm, modality: "rgb",
                  version: $version, csv: $csv) {
    accepted errors { line path message } entry { rejected } } }"""


@pytest.mark.parametrize(
    ("setup", "algorithm", "version", "field"),
    [
        ("x" * 100_000, "https://example.org/a", None, "setup"),
        ("lab", "https://example.org/" + "a" * 100_000, None, "algorithm"),
        ("lab", "javascript:alert(1)", None, "algorithm"),
        ("lab", "ftp://example.org/a", None, "algorithm"),
        ("lab", "https://example.org/a b", None, "algorithm"),
        ("lab", "https://example.org/a", "v" * 201, "version"),
    ],
)
def test_submission_details_keep_the_documents_caps(
    api: Api, setup: str, algorithm: str, version: str | None, field: str
) -> None:
    token = api.user("bob")
    variables = {"csv": GOOD, "setup": setup, "algorithm": algorithm, "version": version}
    error = api.error(SUBMIT_AS, variables, token)
    assert error["extensions"]["code"] == "BAD_USER_INPUT"
    assert [f["path"] for f in error["extensions"]["fields"]] == [field]
    assert api.store.counts()["submissions"] == 0


def test_rows_and_stored_row_problems_are_capped(api: Api) -> None:
    token = api.user("bob")
    too_many = HEADER + "ycb,011_banana,0,66,2,g,0.5\n" * (MAX_ROWS + 1)
    error = api.error(
        SUBMIT_AS, {"csv": too_many, "setup": "lab", "algorithm": "https://a.org"}, token
    )
    assert error["extensions"]["fields"][0]["path"] == "file"
    assert f"more than {MAX_ROWS} rows" in error["extensions"]["fields"][0]["message"]
    bad = GOOD + "ycb,nope,0,1,1,kg,\n" * 150
    done = api.gql(SUBMIT_AS, {"csv": bad, "setup": "lab", "algorithm": "https://a.org"}, token)
    data = done["submitBenchmark"]
    assert data["accepted"] == 2 and data["entry"]["rejected"] == 150
    assert len(data["errors"]) == MAX_STORED_PROBLEMS + 1
    assert data["errors"][-1]["message"] == "50 more refused rows are not listed"
    (stored,) = api.store.submissions("ycb-mass")
    assert len(stored.rejected) == MAX_STORED_PROBLEMS + 1


def test_a_stored_score_that_is_not_finite_is_shown_unranked(api: Api) -> None:
    from ipalm.graph.model import SubmissionRecord
    from ipalm.graph.timestamps import new_id, utc_now

    token = api.user("bob")
    api.gql(SUBMIT, {"csv": GOOD}, token)
    # what a store written before the numbers were checked can hold
    api.store.write_submission(
        SubmissionRecord(
            id=new_id(),
            key="old-overflow",
            task="ycb-mass",
            setup="old",
            setup_id=None,
            algorithm="https://example.org/old",
            version=None,
            modality="rgb",
            baseline=False,
            source="file",
            owner="bob",
            created=utc_now(),
            rejected=(),
            score={
                "kind": "continuous",
                "n": 1,
                "objects": 1,
                "missing": 73,
                "rmse": float("inf"),
                "crps": float("inf"),
                "nll": float("nan"),
                "mae": 1e308,
            },
            estimates=(),
        )
    )
    entries = api.gql(BOARD)["leaderboard"]["entries"]
    old = next(e for e in entries if e["setup"] == "old")
    assert old["rmse"] is None and old["crps"] is None and old["nll"] is None
    assert old["mae"] == 1e308
    assert entries[-1]["setup"] == "old"  # no CRPS: listed after the entries with one
    page = api.client.get("/benchmark/ycb-mass")
    assert page.status_code == 200 and "old" in page.text
