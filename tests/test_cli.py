"""The ``ipalm`` command: once as a real subprocess (the entry point), then in-process."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from tests.cli_runner import run_ipalm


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


def test_schema_prints_the_sdl() -> None:
    result = ipalm("schema")
    assert result.returncode == 0
    assert "type Query {" in result.stdout and "uploadMeasurement(" in result.stdout


def test_user_and_token_create(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path}/cli.db"
    common = ["--store", url, "--files", str(tmp_path / "files")]
    user = ["user", "create"]
    created = run_ipalm(
        *user, "admin", "--email", "admin@example.org", "--organization", "CTU", "--admin",
        "--password-stdin", *common, stdin="a long enough passphrase\n",
    )  # fmt: skip
    assert created.returncode == 0, created.stderr
    assert "created administrator admin" in created.stdout
    weak = run_ipalm(
        *user, "weak", "--email", "weak@example.org", "--organization", "CTU",
        "--password-stdin", *common, stdin="short\n",
    )  # fmt: skip
    assert weak.returncode == 1 and "input.password" in weak.stderr
    token = run_ipalm("token", "create", "admin", *common)
    assert token.returncode == 0 and token.stdout.startswith("ipalm_")
    missing = run_ipalm("token", "create", "nobody", *common)
    assert missing.returncode == 1 and "no user" in missing.stderr


def test_store_setup_and_stats(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path}/cli.db"
    setup = run_ipalm("store", "setup", "--store", url, "--files", str(tmp_path / "files"))
    assert setup.returncode == 0, setup.stderr
    stats = run_ipalm("store", "stats", "--store", url, "--files", str(tmp_path / "files"))
    assert stats.returncode == 0, stats.stderr
    counts = json.loads(stats.stdout)
    assert counts["properties"] >= 9 and counts["measurements"] == 0


def test_a_bad_store_url_is_a_clear_error() -> None:
    result = run_ipalm("store", "setup", "--store", "mysql://x")
    assert result.returncode == 1
    assert "unsupported store URL" in result.stderr


def test_priors_show(tmp_path: Path) -> None:
    common = ["--store", f"sqlite:///{tmp_path}/cli.db", "--files", str(tmp_path / "files")]
    assert run_ipalm("seed", *common).returncode == 0
    shown = run_ipalm("priors", "show", "mug", *common)
    assert shown.returncode == 0, shown.stderr
    mass = next(line for line in shown.stdout.splitlines() if line.startswith("mass "))
    assert "(1 instances, 1 measurements, 0 flagged)" in mass
    assert float(mass.split()[2]) == pytest.approx(0.118, rel=0.2)
    assert "elasticity     no data" in shown.stdout
    density = next(line for line in shown.stdout.splitlines() if line.startswith("density "))
    assert "(from P(material | mug))" in density and "kg/m^3" in density
    unknown = run_ipalm("priors", "show", "teapot", *common)
    assert unknown.returncode == 1 and "no category 'teapot'" in unknown.stderr


def test_explore_next(tmp_path: Path) -> None:
    common = ["--store", f"sqlite:///{tmp_path}/cli.db", "--files", str(tmp_path / "files")]
    assert run_ipalm("seed", *common).returncode == 0
    shown = run_ipalm("explore", "next", "011_banana", "--goal", "material", *common)
    assert shown.returncode == 0, shown.stderr
    lines = shown.stdout.splitlines()
    assert lines[0].startswith("material: entropy ")
    # the seeded store has no setup: the CTU lab's actions, ranked by gain per second
    ranked = [line for line in lines if line[:3].strip().rstrip(".").isdigit()]
    assert {line.split(":")[1].strip() for line in ranked} >= {"mat-vision", "density"}
    restricted = run_ipalm(
        "explore", "next", "011_banana", "--goal", "material", "--actions", "ctu:density", *common
    )
    assert restricted.returncode == 0, restricted.stderr
    assert " 1. ctu:density: " in restricted.stdout and " 2. " not in restricted.stdout
    unknown = run_ipalm("explore", "next", "011_banana", "--goal", "karma", *common)
    assert unknown.returncode == 1 and "goal[0]: no property 'karma'" in unknown.stderr
    missing = run_ipalm("explore", "next", "999_nothing", "--goal", "material", *common)
    assert missing.returncode == 1 and "999_nothing" in missing.stderr
