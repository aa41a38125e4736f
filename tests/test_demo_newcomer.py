"""``ipalm demo`` as a newcomer meets it (issue 22): names and ids alike, lists with commas, a
run that does nothing is an error, every rejection with its reason, skips listed once, the
store of ``--store`` then ``$IPALM_STORE`` then its own."""

from __future__ import annotations

from pathlib import Path

import pytest

pytest.importorskip("pybullet")

from ipalm.demo import DemoReport, demo_store, print_report, split_names
from ipalm.graph import open_store
from ipalm.graph.model import MeasurementFilter
from ipalm.schema import auth
from ipalm.schema.settings import Settings
from tests.cli_runner import run_ipalm
from tests.live_server import serve_in_thread


def test_lists_split_on_commas_and_spaces() -> None:
    assert split_names(["025,061", "mug", " , ", "a, b"]) == ["025", "061", "mug", "a", "b"]


@pytest.mark.parametrize("objects", [["bogus_thing"], ["bogus_thing,nope"], ["nope", "bogus"]])
def test_objects_that_match_nothing_are_an_error_before_anything_runs(
    tmp_path: Path, objects: list[str]
) -> None:
    done = run_ipalm("demo", "--objects", *objects, "--out", str(tmp_path / "out"))
    assert done.returncode == 1
    assert "ipalm demo: no object to run:" in done.stderr
    for name in split_names(objects):
        assert f"{name!r} is not a YCB model" in done.stderr
    assert not (tmp_path / "out" / "ipalm.db").exists()


def test_a_server_without_a_token_is_an_error_before_anything_runs(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("IPALM_TOKEN", raising=False)
    done = run_ipalm(
        "demo", "--objects", "061", "--server", "http://127.0.0.1:9", "--out", str(tmp_path)
    )
    assert done.returncode == 1
    assert "needs a token: --token or $IPALM_TOKEN" in done.stderr


def test_the_store_is_the_argument_then_the_environment_then_the_work_folder(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("IPALM_STORE", raising=False)
    monkeypatch.delenv("IPALM_FILES", raising=False)
    own = demo_store(tmp_path, None, None)
    assert own == (f"sqlite:///{(tmp_path / 'ipalm.db').resolve()}", tmp_path / "files")
    monkeypatch.setenv("IPALM_STORE", "sqlite:///env.db")
    monkeypatch.setenv("IPALM_FILES", "env-files")
    assert demo_store(tmp_path, None, None) == ("sqlite:///env.db", Path("env-files"))
    given = demo_store(tmp_path, "sqlite:///arg.db", Path("arg-files"))
    assert given == ("sqlite:///arg.db", Path("arg-files"))


def test_the_report_lists_skips_once_and_says_when_nothing_was_uploaded() -> None:
    report = DemoReport(["024_bowl"], skipped=[("024_bowl weigh #0", "too wide")])
    lines: list[str] = []
    print_report(report, lines.append)
    assert sum("too wide" in line for line in lines) == 1
    assert lines[0] == (
        "uploaded 0 measurements (0 already present, 0 rejected, 0 failed) of 1 objects"
    )
    assert lines[-1] == "nothing was uploaded (the reasons are above)"
    assert not report.ok


@pytest.mark.slow
def test_a_name_uploads_to_the_store_of_the_environment_and_reports_what_moved(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    env_db = tmp_path / "env.db"
    monkeypatch.setenv("IPALM_STORE", f"sqlite:///{env_db}")
    monkeypatch.setenv("IPALM_FILES", str(tmp_path / "env-files"))
    out = tmp_path / "out"
    # "mug" and "025" name the same object, given once; the comma list works.
    done = run_ipalm(
        "demo", "--objects", "mug,025", "--actions", "look", "measure_size", "--out", str(out)
    )
    assert done.returncode == 0, done.stdout + done.stderr
    assert "uploaded 3 measurements (0 already present, 0 rejected, 0 failed) of 1 objects" in (
        done.stdout
    )
    assert "belief of 025_mug size.z:" in done.stdout
    moved = int(next(w for w in done.stdout.splitlines() if "priors and beliefs moved" in w)[0])
    assert moved >= 1
    assert "[INFO] cat-vision: mug 0.80" in done.stdout  # the log line shows the prediction
    assert not (out / "ipalm.db").exists()
    store = open_store(f"sqlite:///{env_db}", str(tmp_path / "env-files"))
    try:
        page = store.list_measurements(MeasurementFilter(), first=50)
        assert {m.object_instance.dataset_id for m in page.items} >= {"025_mug"}
    finally:
        store.close()


@pytest.mark.slow
def test_a_run_where_every_action_is_skipped_exits_1(tmp_path: Path) -> None:
    done = run_ipalm("demo", "--objects", "024", "--actions", "weigh", "--out", str(tmp_path))
    assert done.returncode == 1
    assert "nothing was uploaded" in done.stdout
    skips = [line for line in done.stdout.splitlines() if "024_bowl weigh #0" in line]
    assert len(skips) == 1 and "across at its narrowest" in skips[0]


@pytest.mark.slow
def test_a_rejected_upload_prints_the_servers_reason(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path}/server.db"
    store = open_store(url, str(tmp_path / "files"))
    store.setup()
    store.create_user("lab", "lab@example.org", "Lab")
    token = auth.new_token()
    store.create_token("lab", auth.token_hash(token))
    store.close()
    # Files of at most 100 bytes: the depth images of measure_size are refused.
    settings = Settings(seed_on_empty=False, max_file_bytes=100)
    common = ["--objects", "061", "--actions", "measure_size", "--out", str(tmp_path / "out")]
    with serve_in_thread(url, tmp_path / "files", settings=settings) as base:
        done = run_ipalm("demo", *common, "--server", base, "--token", token)
        unknown = run_ipalm("demo", *common, "--server", base, "--token", "ipalm_unknown")
    assert done.returncode == 1
    assert "(0 already present, 1 rejected, 0 failed)" in done.stdout
    rejected = done.stdout.split("  rejected: ", 1)[1].splitlines()
    assert "larger than the limit of 100 bytes" in rejected[1], done.stdout
    assert "nothing was uploaded" in done.stdout
    assert unknown.returncode == 1
    assert "UNAUTHENTICATED: the token is unknown" in unknown.stderr


def test_a_missing_neo4j_store_is_one_line_before_anything_runs(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from tests.test_cli_errors import closed_port

    url = f"neo4j://127.0.0.1:{closed_port()}"
    monkeypatch.setenv("IPALM_STORE", url)
    done = run_ipalm("demo", "--objects", "061", "--out", str(tmp_path / "out"))
    assert done.returncode == 1
    (line,) = done.stderr.strip().splitlines()
    assert line.startswith(f"ipalm demo: Neo4j at {url} does not answer") and "--store" in line
    assert not (tmp_path / "out" / "lab").exists()
