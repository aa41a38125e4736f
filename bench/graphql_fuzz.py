"""Probe ``/graphql`` of a real ``ipalm serve`` with schemathesis-generated requests.

Fills a temporary SQLite store with the explorer's test data (the reference data, 12 uploads,
grasp proposals, the benchmark's tasks and three entries: ``tests/explorer_data.py``), creates
a user with a token through the store API, starts ``ipalm serve`` on it, loads the schema with
``schemathesis.graphql.from_url`` and sends every query and mutation field ``--examples``
generated requests per generation mode (positive, negative), each with its arguments as
literals and again as variables, anonymously and then with the token
(``tests/graphql_fuzz.py``). Prints per operation, as it is done, the requests, HTTP 5xx
answers, ``INTERNAL_SERVER_ERROR`` errors, the time of the requests and the answers by first
error code; exits 1 if there was any 5xx or internal error (the first failing requests and
the server log's tracebacks are printed).

    python bench/graphql_fuzz.py [--examples 200] [--seed 20211] [--only Query.prior,...]
        [--auth both|anonymous|token]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import httpx
import schemathesis

# tests/graphql_fuzz.py and tests/explorer_data.py are shared with the tests; the repository
# root is not on sys.path when this script runs as bench/<name>.py.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from ipalm.graph import open_store
from ipalm.schema import auth
from ipalm.server.launch import serve
from tests import graphql_fuzz
from tests.explorer_data import populate, seed_leaderboards

USER = "alice"


def fill(url: str, files: Path) -> None:
    """The explorer's data and the leaderboards, in the store at ``url``."""
    store = open_store(url, str(files))
    try:
        store.setup()
        populate(store, uploads=12, user=USER)
        seed_leaderboards(store)
    finally:
        store.close()


def token_minter(url: str, files: Path) -> graphql_fuzz.Mint:
    """Make a new token of ``USER`` in the store at ``url`` (the server reads the same file)."""

    def mint() -> str:
        store = open_store(url, str(files))
        try:
            token = auth.new_token()
            store.create_token(USER, auth.token_hash(token), "graphql-fuzz")
            return token
        finally:
            store.close()

    return mint


HEADER = f"{'operation':34} {'requests':>8} {'5xx':>5} {'internal':>8} {'time s':>7}  answers"


def print_result(r: graphql_fuzz.OperationResult) -> None:
    """One line: the operation's requests, 5xx, internal errors, time and answers by code."""
    answers = ", ".join(f"{code} {n}" for code, n in r.outcomes.most_common())
    print(
        f"{r.label:34} {r.requests:8} {r.server_errors:5} {r.internal_errors:8}"
        f" {r.seconds:7.2f}  {answers}",
        flush=True,
    )


def print_totals(results: list[graphql_fuzz.OperationResult], seconds: float) -> None:
    """The sums over the operations, and the wall time of the run."""
    print(
        f"{'total':34} {sum(r.requests for r in results):8}"
        f" {sum(r.server_errors for r in results):5}"
        f" {sum(r.internal_errors for r in results):8}"
        f" {sum(r.seconds for r in results):7.2f}  (wall {seconds:.1f} s with generation)",
        flush=True,
    )


def main() -> int:
    """Run the probe; 1 if any request got a 5xx or an internal error."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--examples", type=int, default=200, help="per operation and mode")
    parser.add_argument("--seed", type=int, default=graphql_fuzz.DEFAULT_SEED)
    parser.add_argument("--only", default="", help="comma-separated labels (Query.prior, ...)")
    parser.add_argument(
        "--auth",
        choices=["both", "anonymous", "token"],
        default="both",
        help="anonymous requests, with a token, or both (one after the other)",
    )
    args = parser.parse_args()
    only = [label for label in args.only.split(",") if label]
    with tempfile.TemporaryDirectory(prefix="ipalm-graphql-fuzz-") as scratch:
        root = Path(scratch)
        url, files = f"sqlite:///{root}/ipalm.db", root / "files"
        fill(url, files)
        with serve(url, files) as base, httpx.Client(base_url=base, timeout=60) as client:

            def post(body: dict[str, object], token: str | None) -> tuple[int, bytes]:
                headers = {"Authorization": f"Bearer {token}"} if token else {}
                response = client.post("/graphql", json=body, headers=headers)
                return response.status_code, response.content

            mint = token_minter(url, files)
            probe = graphql_fuzz.Probe(
                post,
                mint,
                lambda config: schemathesis.graphql.from_url(f"{base}/graphql", config=config),
            )
            print(
                f"{len(probe.operations)} operations, {args.examples} examples per operation and"
                f" mode (positive, negative), seed {args.seed}; {len(probe.known_ids)} known ids,"
                f" {sum(map(len, probe.vocabulary.values()))} known names"
            )
            failed = False
            runs = [("anonymous", None), (f"with a token of {USER}", mint)]
            if args.auth != "both":
                runs = runs[:1] if args.auth == "anonymous" else runs[1:]
            for title, minter in runs:
                print(f"\n{title}\n{HEADER}", flush=True)
                started = time.perf_counter()
                results = probe.run(minter, args.examples, args.seed, only, print_result)
                print_totals(results, time.perf_counter() - started)
                for r in results:
                    for failure in r.failures:
                        print(f"\n{r.label}: {failure}")
                failed = failed or any(r.failed for r in results)
            if failed:
                for log in root.glob("serve-*.log"):
                    print(f"\n{log.name}:\n{log.read_text()[-20000:]}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
