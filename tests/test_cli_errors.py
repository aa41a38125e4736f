"""The ``ipalm`` command's errors a newcomer meets first: one line each, quickly, and a start-up
that does not import the store or the web stack before it has parsed its arguments."""

from __future__ import annotations

import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

#: Modules ``import ipalm.cli`` and building its parser must not import (``bench/cli_startup.py``
#: measures what they cost).
HEAVY = (
    "ipalm.graph",
    "ipalm.graph.store",
    "ipalm.benchmark.metrics",
    "ipalm.priors",
    "ipalm.schema",
    "ipalm.server",
    "pint",
    "numpy",
    "scipy",
    "neo4j",
    "strawberry",
    "starlette",
    "uvicorn",
    "pydantic",
)


def ipalm(*args: str, timeout: float = 60) -> subprocess.CompletedProcess[str]:
    """``python -m ipalm ARGS`` with no terminal (its own session) and an empty stdin."""
    return subprocess.run(
        [sys.executable, "-m", "ipalm", *args],
        capture_output=True,
        text=True,
        stdin=subprocess.DEVNULL,
        start_new_session=True,
        timeout=timeout,
        check=False,
    )


def closed_port() -> int:
    """A local TCP port nothing listens on (just released by the OS)."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port: int = sock.getsockname()[1]
    return port


@pytest.fixture
def busy_port() -> Iterator[int]:
    """A local TCP port something listens on."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        sock.listen()
        yield sock.getsockname()[1]


def test_importing_the_command_line_leaves_the_heavy_modules_alone() -> None:
    code = (
        "import sys, ipalm.cli\n"
        "ipalm.cli.build_parser()\n"
        f"print(sorted(m for m in {HEAVY!r} if m in sys.modules))\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=60
    )
    assert done.stdout.strip() == "[]"


@pytest.mark.parametrize("module", ["ipalm.client", "ipalm.ingest.uploader"])
def test_the_client_and_the_uploader_import_no_store_no_pint_no_scipy(module: str) -> None:
    code = (
        f"import sys, {module}\n"
        "heavy = ('ipalm.graph.store', 'pint', 'scipy', 'strawberry', 'neo4j')\n"
        "print(sorted(m for m in heavy if m in sys.modules))\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=60
    )
    assert done.stdout.strip() == "[]"


def test_user_create_without_a_terminal_names_password_stdin(tmp_path: Path) -> None:
    done = ipalm(
        "user", "create", "ada", "--email", "ada@example.org", "--organization", "CTU",
        "--store", f"sqlite:///{tmp_path}/cli.db", "--files", str(tmp_path / "files"),
    )  # fmt: skip
    assert done.returncode == 1
    assert "Traceback" not in done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "--password-stdin" in lines[0], done.stderr


def test_store_stats_on_a_missing_neo4j_is_one_quick_line() -> None:
    url = f"neo4j://127.0.0.1:{closed_port()}"
    start = time.monotonic()
    done = ipalm("store", "stats", "--store", url)
    assert time.monotonic() - start < 5
    assert done.returncode == 1
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr
    assert url in lines[0] and "--store" in lines[0]


def test_serve_on_a_missing_neo4j_is_one_quick_line() -> None:
    url = f"neo4j://127.0.0.1:{closed_port()}"
    start = time.monotonic()
    done = ipalm("serve", "--store", url, "--port", str(closed_port()))
    assert time.monotonic() - start < 5
    assert done.returncode == 1
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr
    assert url in lines[0] and "--store" in lines[0]


def test_serve_on_a_port_in_use_names_port(tmp_path: Path, busy_port: int) -> None:
    done = ipalm(
        "serve", "--port", str(busy_port), "--store", f"sqlite:///{tmp_path}/s.db",
        "--files", str(tmp_path / "files"),
    )  # fmt: skip
    assert done.returncode == 1
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr
    assert f"127.0.0.1:{busy_port}" in lines[0] and "--port" in lines[0]


def test_serve_help_shows_the_host_and_port_defaults() -> None:
    done = ipalm("serve", "--help")
    assert done.returncode == 0
    text = " ".join(done.stdout.split())
    assert "(default: 127.0.0.1)" in text and "(default: 8000)" in text


def test_the_demo_help_names_its_own_store_default() -> None:
    done = ipalm("demo", "--help")
    text = " ".join(done.stdout.split())
    assert "$IPALM_STORE, else sqlite:///OUT/ipalm.db" in text
