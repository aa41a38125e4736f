"""The ``ipalm`` command, run as a real subprocess."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path


def ipalm(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "ipalm.cli", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=120,
    )


def test_help_lists_the_commands() -> None:
    result = ipalm("--help")
    assert result.returncode == 0
    assert "serve" in result.stdout and "store" in result.stdout


def test_serve_says_it_is_not_implemented_yet() -> None:
    result = ipalm("serve")
    assert result.returncode != 0
    assert "not implemented yet" in result.stderr


def test_store_setup_and_stats(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path}/cli.db"
    setup = ipalm("store", "setup", "--store", url, "--files", str(tmp_path / "files"))
    assert setup.returncode == 0, setup.stderr
    stats = ipalm("store", "stats", "--store", url, "--files", str(tmp_path / "files"))
    assert stats.returncode == 0, stats.stderr
    counts = json.loads(stats.stdout)
    assert counts["properties"] >= 9 and counts["measurements"] == 0


def test_a_bad_store_url_is_a_clear_error() -> None:
    result = ipalm("store", "setup", "--store", "mysql://x")
    assert result.returncode == 1
    assert "unsupported store URL" in result.stderr
