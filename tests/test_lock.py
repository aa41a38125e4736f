"""The lock files: complete, hashed, current with ``pyproject.toml``, and drift is caught."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tools"))
import lock  # noqa: E402

PIN = re.compile(r"^([A-Za-z0-9._-]+)==([^\s\\]+)")


def pins(path: Path) -> dict[str, str]:
    """Package name (normalised) -> version of every requirement in a lock file."""
    found: dict[str, str] = {}
    for line in path.read_text().splitlines():
        match = PIN.match(line)
        if match:
            found[canonicalize_name(match.group(1))] = match.group(2)
    return found


def requirement_blocks(path: Path) -> list[str]:
    """Each requirement of a lock with its continuation lines (hashes), as one string."""
    body = "\n".join(line for line in path.read_text().splitlines() if not line.startswith("#"))
    return re.split(r"\n(?=[A-Za-z0-9])", body)


def test_the_committed_locks_are_current() -> None:
    assert lock.stale_locks() == []


@pytest.mark.parametrize("name", [entry.name for entry in lock.LOCKS])
def test_every_requirement_is_pinned_with_hashes(name: str) -> None:
    blocks = [b for b in requirement_blocks(lock.LOCK_DIR / name) if b.strip()]
    assert blocks
    for block in blocks:
        assert PIN.match(block), block[:80]
        assert "--hash=sha256:" in block, block[:80]


def test_the_test_lock_pins_the_checkers_and_holds_the_service_lock() -> None:
    service = pins(lock.LOCK_DIR / "service.txt")
    full = pins(lock.LOCK_DIR / "test-sim-grasp.txt")
    for tool in ("ruff", "mypy", "pytest", "pytest-xdist", "uv", "setuptools"):
        assert tool in full, tool
    # One environment: the service's packages at the same versions in the full lock.
    assert {name: full.get(name) for name in service} == service
    assert pins(lock.LOCK_DIR / "build.txt") == {"setuptools": full["setuptools"]}


def test_every_declared_dependency_is_locked() -> None:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    declared = list(project["dependencies"])
    for extra, requirements in project["optional-dependencies"].items():
        declared += [r for r in requirements if not r.startswith("ipalm[")]
        assert extra in ("sim", "grasp", "test")
    full = pins(lock.LOCK_DIR / "test-sim-grasp.txt")
    for requirement in declared:
        assert canonicalize_name(Requirement(requirement).name) in full, requirement


def copy_of_the_repo(tmp_path: Path) -> Path:
    copy = tmp_path / "repo"
    (copy / "tools").mkdir(parents=True)
    shutil.copy(ROOT / "tools" / "lock.py", copy / "tools" / "lock.py")
    shutil.copy(ROOT / "pyproject.toml", copy / "pyproject.toml")
    shutil.copytree(ROOT / "locks", copy / "locks")
    return copy


def check(repo: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, str(repo / "tools" / "lock.py"), "--check"],
        capture_output=True,
        text=True,
        timeout=60,
    )


def test_the_check_passes_on_a_copy_and_ignores_tool_settings(tmp_path: Path) -> None:
    repo = copy_of_the_repo(tmp_path)
    assert check(repo).returncode == 0
    pyproject = repo / "pyproject.toml"
    pyproject.write_text(pyproject.read_text().replace("line-length = 100", "line-length = 99"))
    assert check(repo).returncode == 0


@pytest.mark.parametrize(
    ("old", "new"),
    [
        ('"rich>=15,<16"', '"rich>=15,<17"'),  # a range of the service
        ('"pytest-xdist>=3.8,<4"', '"pytest-xdist>=3.8,<5"'),  # a range of an extra
        ('"jinja2>=3.1,<4",\n', '"jinja2>=3.1,<4",\n    "tqdm>=4",\n'),  # a new dependency
        ('requires = ["setuptools>=69,<81"]', 'requires = ["setuptools>=70,<81"]'),  # build
    ],
)
def test_a_dependency_edited_without_relocking_fails_with_one_line(
    tmp_path: Path, old: str, new: str
) -> None:
    repo = copy_of_the_repo(tmp_path)
    pyproject = repo / "pyproject.toml"
    text = pyproject.read_text()
    assert old in text
    pyproject.write_text(text.replace(old, new))
    result = check(repo)
    assert result.returncode == 1
    (line,) = result.stderr.splitlines()
    assert "out of date with pyproject.toml" in line and "python tools/lock.py" in line
    assert "locks/service.txt" in line and "locks/test-sim-grasp.txt" in line


def test_a_lock_without_its_fingerprint_is_stale(tmp_path: Path) -> None:
    repo = copy_of_the_repo(tmp_path)
    build = repo / "locks" / "build.txt"
    build.write_text(build.read_text().split("\n", 1)[1])
    result = check(repo)
    assert result.returncode == 1 and "locks/build.txt" in result.stderr
