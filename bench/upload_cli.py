"""Time ``ipalm upload`` end to end: a fresh process sending 2022 upload files to a local server.

Writes ``-n`` (default 300) upload files in the 2022 system's format, made from the three real
2022 documents of ``tests/data/legacy/`` (cat-vision, mat-sound, elasticity) with their object
pose moved a little per copy, so each is a new upload (the elasticity file's NaN estimate,
which ipalm refuses, replaced by a number). Starts ``ipalm
serve`` on a fresh SQLite store with one user and a token, then runs ``python -m ipalm upload
DIR --quiet`` as a new process ``--repeats`` times (each into a fresh ledger, the store emptied
of the previous run's uploads by using new upload files) and prints the wall time from the
process's start to its exit, documents per second (start-up included) against the target of
150/s, and the interpreter's start-up alone (``ipalm --version``). The store is checked to hold
every document once.

    python bench/upload_cli.py [-n 300] [--repeats 3]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from ipalm.graph import open_store
from ipalm.schema import auth
from ipalm.server.launch import serve

ROOT = Path(__file__).resolve().parents[1]
LEGACY = ROOT / "tests" / "data" / "legacy"
TARGET = 150.0  # documents/s, start-up included


def write_files(folder: Path, n: int, run: int) -> None:
    """``n`` 2022 upload files in ``folder``, each a distinct upload (its pose moved)."""
    sources = sorted(LEGACY.glob("upload_dict_*.json"))
    originals: list[dict[str, Any]] = [json.loads(p.read_text("utf-8")) for p in sources]
    folder.mkdir(parents=True)
    for i in range(n):
        data = json.loads(json.dumps(originals[i % len(originals)]))
        pose = data["measurement"]["object_pose"]["translation"]
        pose[0] = round(pose[0] + 1e-6 * (i + 1) + 0.01 * run, 9)
        for value in data["entry"].get("values", []):
            if isinstance(value.get("mean"), float) and math.isnan(value["mean"]):
                value["mean"] = 52_000.0  # the 2022 elasticity file's NaN, which ipalm refuses
        name = sources[i % len(sources)].name.replace(".json", f"_{run}_{i}.json")
        (folder / name).write_text(json.dumps(data), "utf-8")


def main() -> None:
    """Serve a fresh store, time the uploads, print the figures."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("-n", type=int, default=300, help="upload files per run")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        url, files = f"sqlite:///{tmp}/bench.db", tmp / "files"
        store = open_store(url, str(files))
        store.setup()
        store.create_user("bench", "bench@example.org", "bench")
        token = auth.new_token()
        store.create_token("bench", auth.token_hash(token), "bench")
        store.close()
        python = [sys.executable, "-m", "ipalm.cli"]
        env = {**os.environ, "PYTHONPATH": str(ROOT), "IPALM_TOKEN": token}
        starts = []
        for _ in range(5):
            began = time.perf_counter()
            subprocess.run([*python, "--version"], check=True, capture_output=True, env=env)
            starts.append(time.perf_counter() - began)
        walls = []
        with serve(url, files) as base:
            store = open_store(url, str(files))
            seeded = store.counts()["measurements"]  # the reference data seeded at start
            store.close()
            for run in range(args.repeats):
                folder = tmp / f"run{run}"
                write_files(folder, args.n, run)
                command = [*python, "upload", str(folder), "--server", base, "--quiet"]
                command += ["--ledger", str(tmp / f"ledger{run}.jsonl")]
                began = time.perf_counter()
                done = subprocess.run(command, capture_output=True, text=True, env=env)
                walls.append(time.perf_counter() - began)
                assert done.returncode == 0, done.stdout + done.stderr
        store = open_store(url, str(files))
        stored = store.counts()["measurements"] - seeded
        store.close()
        assert stored == args.n * args.repeats, (stored, args.n * args.repeats)
        wall = statistics.median(walls)
        rate = args.n / wall
        verdict = "met" if rate >= TARGET else "MISSED"
        print(
            f"ipalm upload of {args.n} 2022 upload files to ipalm serve (SQLite), {os.cpu_count()}"
            f" cores, median of {args.repeats}: {wall:.2f} s from process start to exit,"
            f" {rate:.0f} documents/s (target >= {TARGET:.0f}: {verdict});"
            f" interpreter and CLI start (ipalm --version) {statistics.median(starts):.2f} s;"
            f" {stored} documents stored, each once"
        )


if __name__ == "__main__":
    main()
