#!/usr/bin/env python3
"""Generate the lock files in ``locks/`` from ``pyproject.toml``, or check that they are current.

Command line::

    python tools/lock.py             # re-lock after editing pyproject.toml (keeps current pins)
    python tools/lock.py --upgrade   # move every pin to the newest version inside the ranges
    python tools/lock.py --check     # exit 1, with one line, if pyproject.toml changed since

Every lock is resolved by ``uv pip compile`` for CPython 3.11 on Linux x86_64 (glibc 2.35 or
newer) with the SHA-256 of every distribution file, so ``pip install --require-hashes`` installs
exactly the locked set. The locks are:

- ``locks/build.txt``: the build backend (``[build-system] requires``), installed first so that
  ipalm and the one source distribution among the dependencies build without fetching an
  unpinned setuptools;
- ``locks/service.txt``: what ``ipalm serve`` needs;
- ``locks/test-sim-grasp.txt``: the service with the ``test``, ``sim`` and ``grasp`` extras.

Each lock starts with a line holding the fingerprint of the inputs it was resolved from (the
Python range, the dependencies, the extras and the build requirements of ``pyproject.toml``, and
the target platform). ``--check`` recomputes it with the standard library alone, so ``.ci/run``
can run it before any venv exists.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import shutil
import subprocess
import sys
import tempfile
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

REPO_ROOT = Path(__file__).resolve().parent.parent
PYPROJECT = REPO_ROOT / "pyproject.toml"
LOCK_DIR = REPO_ROOT / "locks"
PYTHON_VERSION = "3.11"
PLATFORM = "x86_64-manylinux_2_35"
FINGERPRINT_PREFIX = "# ipalm-lock-input-sha256: "
LOCK_COMMAND = "python tools/lock.py"


@dataclass(frozen=True)
class Lock:
    """One lock file and the extras of ipalm it resolves (``None``: the build backend alone)."""

    name: str
    extras: tuple[str, ...] | None

    @property
    def path(self) -> Path:
        """Where the lock file lives."""
        return LOCK_DIR / self.name


BUILD = Lock("build.txt", None)
LOCKS = (BUILD, Lock("service.txt", ()), Lock("test-sim-grasp.txt", ("test", "sim", "grasp")))


def lock_inputs(pyproject: dict[str, Any]) -> dict[str, Any]:
    """The parts of ``pyproject.toml`` (and the target) that decide what a lock holds."""
    project = pyproject["project"]
    return {
        "requires-python": project.get("requires-python"),
        "dependencies": project.get("dependencies", []),
        "optional-dependencies": project.get("optional-dependencies", {}),
        "build-requires": pyproject.get("build-system", {}).get("requires", []),
        "python": PYTHON_VERSION,
        "platform": PLATFORM,
    }


def fingerprint(pyproject_path: Path = PYPROJECT) -> str:
    """The SHA-256 of the lock inputs, as canonical JSON."""
    inputs = lock_inputs(tomllib.loads(pyproject_path.read_text(encoding="utf-8")))
    canonical = json.dumps(inputs, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(canonical.encode()).hexdigest()


def recorded_fingerprint(path: Path) -> str | None:
    """The fingerprint a lock file was written with, or ``None`` if it has none."""
    if not path.is_file():
        return None
    with path.open(encoding="utf-8") as lines:
        first = lines.readline().rstrip("\n")
    return first[len(FINGERPRINT_PREFIX) :] if first.startswith(FINGERPRINT_PREFIX) else None


def stale_locks(pyproject_path: Path = PYPROJECT, lock_dir: Path = LOCK_DIR) -> list[str]:
    """The names of the lock files that are missing or were not resolved from these inputs."""
    current = fingerprint(pyproject_path)
    return [lock.name for lock in LOCKS if recorded_fingerprint(lock_dir / lock.name) != current]


def find_uv() -> str:
    """The ``uv`` beside this interpreter (the locked one in the venv), else the one on PATH."""
    beside = Path(sys.executable).parent / "uv"
    if beside.is_file():
        return str(beside)
    found = shutil.which("uv")
    if found is None:
        sys.exit("uv not found: install the test lock first, or `pip install uv`")
    return found


def compile_lock(uv: str, lock: Lock, upgrade: bool) -> None:
    """Resolve one lock with uv and write it with its fingerprint line."""
    pyproject = tomllib.loads(PYPROJECT.read_text(encoding="utf-8"))
    build_requires = "\n".join(pyproject["build-system"]["requires"]) + "\n"
    with tempfile.TemporaryDirectory() as scratch:
        build_in = Path(scratch) / "build-system.in"
        build_in.write_text(build_requires, encoding="utf-8")
        sources = [str(build_in)] if lock.extras is None else [str(PYPROJECT), str(build_in)]
        command = [
            uv, "pip", "compile", *sources,
            "--generate-hashes",
            "--python-version", PYTHON_VERSION,
            "--python-platform", PLATFORM,
            "--custom-compile-command", LOCK_COMMAND,
            "--output-file", str(lock.path),
            "--quiet",
        ]  # fmt: skip
        for extra in lock.extras or ():
            command += ["--extra", extra]
        if lock is BUILD:
            # The build backend at the version the other locks hold, so that one setuptools is
            # installed and nothing is replaced later.
            command += ["--constraint", str(LOCKS[-1].path)]
        if upgrade and lock is not BUILD:
            command.append("--upgrade")
        subprocess.run(command, check=True, cwd=REPO_ROOT)
    body = lock.path.read_text(encoding="utf-8")
    body = body.replace(str(build_in), "pyproject.toml [build-system]")
    lock.path.write_text(f"{FINGERPRINT_PREFIX}{fingerprint()}\n{body}", encoding="utf-8")


def main(argv: list[str] | None = None) -> int:
    """Re-lock, upgrade the locks, or check that they are current."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--check", action="store_true", help="only check the locks are current")
    group.add_argument("--upgrade", action="store_true", help="newest versions in the ranges")
    args = parser.parse_args(argv)
    if args.check:
        stale = stale_locks()
        if stale:
            print(
                f"locks/{', locks/'.join(stale)} out of date with pyproject.toml's dependencies:"
                f" run `{LOCK_COMMAND}` (or `{LOCK_COMMAND} --upgrade`) and commit locks/",
                file=sys.stderr,
            )
            return 1
        return 0
    LOCK_DIR.mkdir(exist_ok=True)
    uv = find_uv()
    # The build lock is constrained by the full lock, so it comes last.
    for lock in (*LOCKS[1:], BUILD):
        compile_lock(uv, lock, args.upgrade)
        print(f"wrote {lock.path.relative_to(REPO_ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
