"""``ipalm dump``, ``ipalm load`` and ``ipalm store copy`` as commands."""

from __future__ import annotations

import json
import tarfile
from pathlib import Path

from ipalm.graph.portable import logical_digest
from ipalm.graph.registry import open_store
from tests.cli_runner import run_ipalm
from tests.portable_data import populate


def _store(root: Path) -> tuple[str, str]:
    return f"sqlite:///{root}/ipalm.db", str(root / "files")


def test_dump_then_load_then_copy(tmp_path: Path) -> None:
    url, files = _store(tmp_path / "a")
    source = open_store(url, files)
    try:
        source.setup()
        populate(source)
        expected = logical_digest(source)
    finally:
        source.close()
    archive = tmp_path / "a.tar.gz"
    dumped = run_ipalm("dump", str(archive), "--store", url, "--files", files)
    assert dumped.returncode == 0, dumped.stderr
    assert dumped.stdout.startswith(f"wrote {archive}: users 3,")
    with tarfile.open(archive) as tar:
        names = tar.getnames()
        handle = tar.extractfile("manifest.json")
        assert handle is not None
        manifest = json.loads(handle.read())
    assert names[0] == "format.json" and names[-1] == "manifest.json"
    assert f"measurements {manifest['counts']['measurements']}" in dumped.stdout

    burl, bfiles = _store(tmp_path / "b")
    loaded = run_ipalm("load", str(archive), "--store", burl, "--files", bfiles, "--jobs", "2")
    assert loaded.returncode == 0, loaded.stderr
    assert f"measurements: {manifest['counts']['measurements']} written, 0 present" in (
        loaded.stdout
    )
    again = run_ipalm("load", str(archive), "--store", burl, "--files", bfiles, "--jobs", "1")
    assert "measurements: 0 written" in again.stdout

    curl, cfiles = _store(tmp_path / "c")
    copied = run_ipalm(
        "store", "copy", burl, curl, "--source-files", bfiles, "--target-files", cfiles
    )
    assert copied.returncode == 0, copied.stderr
    for url_, files_ in ((burl, bfiles), (curl, cfiles)):
        store = open_store(url_, files_)
        try:
            assert logical_digest(store) == expected
        finally:
            store.close()


def test_bad_arguments_and_archives_are_one_line_errors(tmp_path: Path) -> None:
    url, files = _store(tmp_path)
    since = run_ipalm("dump", str(tmp_path / "x.tar"), "--since", "2026-01-01", "--store", url)
    assert since.returncode == 1 and "--since: needs a time zone" in since.stderr
    assert not (tmp_path / "x.tar").exists()
    mapping = run_ipalm("load", "x.tar", "--map-user", "alice", "--store", url, "--files", files)
    assert mapping.returncode == 1 and "--map-user 'alice': give OLD=NEW" in mapping.stderr
    for jobs in ("0", "many", "65"):
        bad = run_ipalm("load", "x.tar", "--jobs", jobs, "--store", url, "--files", files)
        assert bad.returncode == 2 and "--jobs" in bad.stderr and repr(jobs) in bad.stderr
    (tmp_path / "junk.tar").write_bytes(b"not a tar at all" * 100)
    junk = run_ipalm("load", str(tmp_path / "junk.tar"), "--store", url, "--files", files)
    assert junk.returncode == 1
    assert junk.stderr.startswith("ipalm load: ") and "not an ipalm archive" in junk.stderr
    assert "Traceback" not in junk.stderr
    missing = run_ipalm("load", str(tmp_path / "none.tar"), "--store", url, "--files", files)
    assert missing.returncode == 1 and "Traceback" not in missing.stderr
