"""``bench/load.py`` runs end to end: clients against a real ``ipalm serve``, then its count
check (the store holds exactly the acknowledged uploads). Figures are not checked here."""

from __future__ import annotations

import os
import re
import subprocess
import sys

import pytest

from tests.conftest import NEO4J_URI
from tests.server_process import ROOT

pytestmark = pytest.mark.slow  # load runs of bench/load.py


@pytest.mark.parametrize("backend", ["sqlite", "neo4j"])
def test_a_short_load_run_passes_its_count_check(backend: str) -> None:
    if backend == "neo4j" and not NEO4J_URI:
        pytest.skip("no Neo4j configured")
    # a fresh Neo4j plans each statement on its first use (up to 2 s): the warm-up absorbs it
    args = ["--seconds", "5", "--warmup", "4", "--clients", "6", "--workers", "2"]
    args += ["--backend", backend]
    if backend == "neo4j":
        args += ["--neo4j-uri", str(NEO4J_URI)]
    run = subprocess.run(
        [sys.executable, "bench/load.py", *args, "--seed", "7"],
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert run.returncode == 0, run.stdout + run.stderr
    assert "unexpected errors: 0" in run.stdout
    check = re.search(r"stored (\d+), acknowledged (\d+) \+ preloaded (\d+)", run.stdout)
    assert check is not None, run.stdout
    stored, acknowledged, preloaded = map(int, check.groups())
    assert acknowledged > 0 and stored == acknowledged + preloaded
    assert "PASS" in run.stdout
    for op in ("upload", "page", "prior"):
        assert re.search(rf"^{op}\s+[1-9]\d*\s", run.stdout, re.M), run.stdout
