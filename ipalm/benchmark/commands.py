"""``ipalm bench tasks|seed|submit|score|sim|leaderboard``."""

from __future__ import annotations

import argparse
import base64
import binascii
import json
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # ``ipalm --help`` builds this parser: the store's modules stay unimported
    from ipalm.graph.model import JsonObject

SUBMIT_MUTATION = """
mutation Submit($task: String!, $setup: String!, $algorithm: String!, $modality: String!,
                 $version: String, $file: Upload) {
  submitBenchmark(task: $task, setup: $setup, algorithm: $algorithm, modality: $modality,
                  version: $version, file: $file) {
    created accepted errors { line path message }
    entry { n rejected missing mae rmse mre nll crps coverage68 coverage95
            accuracy logLoss brier ece setup algorithm modality }
  }
}
"""


def add_parser(commands: Any, store_arg: Any) -> None:
    """Add ``ipalm bench`` and its actions to the top-level subparsers."""
    bench = commands.add_parser("bench", help="the property-estimation benchmark")
    actions = bench.add_subparsers(dest="bench_command", metavar="ACTION", required=True)
    tasks = actions.add_parser("tasks", help="list the benchmark tasks")
    tasks.add_argument("--json", action="store_true")
    store_arg(tasks)
    seed = actions.add_parser(
        "seed",
        help="store the YCB tasks, their baselines and entries derived from the graph's"
        " estimates (idempotent)",
    )
    store_arg(seed)
    submit = actions.add_parser("submit", help="submit a CSV file of estimates")
    submit.add_argument("file", type=Path, metavar="FILE")
    submit.add_argument("--task", required=True)
    submit.add_argument("--setup", required=True, help="the setup's name")
    submit.add_argument("--algorithm", required=True, help="the algorithm's URL")
    submit.add_argument("--version", default=None, help="the algorithm's version")
    submit.add_argument("--modality", required=True, help="rgb, rgb-d, depth, gripper, ...")
    submit.add_argument(
        "--server", default=None, help="default: $IPALM_SERVER, else http://127.0.0.1:8000"
    )
    submit.add_argument("--token", default=None, help="default: $IPALM_TOKEN")
    submit.add_argument(
        "--user", default=None, help="with --store: write directly to the store as this user"
    )
    submit.add_argument("--json", action="store_true")
    store_arg(submit)
    score = actions.add_parser(
        "score", help="score a CSV file against a task without storing it (a dry run)"
    )
    score.add_argument("file", type=Path, metavar="FILE")
    score.add_argument("--task", required=True)
    score.add_argument("--json", action="store_true")
    store_arg(score)
    sim = actions.add_parser(
        "sim",
        help="run the simulated lab at one or more noise levels (or read its folders) and"
        " store its entries, scored against the simulation's truth",
    )
    sim.add_argument("--objects", nargs="+", default=["061", "010", "005"], metavar="ID")
    sim.add_argument(
        "--actions",
        nargs="+",
        default=["weigh"],
        choices=["weigh", "squeeze", "look", "measure_size"],
    )
    sim.add_argument(
        "--noise",
        nargs="+",
        type=float,
        default=[1.0, 10.0],
        metavar="SCALE",
        help="noise scales: each multiplies the actions' sensor noise (1: the defaults)",
    )
    sim.add_argument("--repeats", type=int, default=1)
    sim.add_argument("--seed", type=int, default=0)
    sim.add_argument(
        "--std-scale",
        type=float,
        default=1.0,
        help="multiply every stated std (a deliberately mis-stated entry; default 1)",
    )
    sim.add_argument("--out", type=Path, default=None, help="where the lab folders go")
    sim.add_argument(
        "--from",
        dest="from_dirs",
        nargs="+",
        type=Path,
        default=None,
        metavar="DIR",
        help="submit these experiment folders (or folders holding them) instead of running",
    )
    sim.add_argument("--json", action="store_true")
    store_arg(sim)
    withdraw = actions.add_parser(
        "withdraw",
        help="withdraw a submission from every leaderboard (an operator's command on the store;"
        " users call the withdrawSubmission mutation)",
    )
    withdraw.add_argument("submission", metavar="ID", help="the submission's id or global ID")
    store_arg(withdraw)
    board = actions.add_parser("leaderboard", help="print a task's leaderboard")
    board.add_argument("--task", required=True)
    board.add_argument("--modality", default=None)
    board.add_argument("--order-by", default=None, help="a metric (default crps or log_loss)")
    board.add_argument("--json", action="store_true")
    store_arg(board)


def _open(args: argparse.Namespace) -> Any:
    from ipalm.graph.registry import open_store

    store = open_store(args.store, args.files)
    store.check_reachable()
    store.setup()
    return store


def _fmt(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def run(args: argparse.Namespace) -> int:
    """Run one ``ipalm bench`` action; the exit code."""
    if args.bench_command == "submit" and args.store is None:
        return _submit_http(args)
    from ipalm.benchmark import leaderboard as lb
    from ipalm.benchmark import seed_benchmark
    from ipalm.benchmark.scoring import score
    from ipalm.benchmark.service import label_aliases, submit_file
    from ipalm.benchmark.submissions import parse_submission
    from ipalm.benchmark.tasks import BenchmarkTask, load_task, resolve_modality

    with _open(args) as store:
        if args.bench_command == "tasks":
            tasks = [BenchmarkTask.from_record(r) for r in store.benchmark_tasks()]
            rows = [
                {
                    "name": t.name,
                    "property": t.property,
                    "kind": t.kind,
                    "unit": t.unit,
                    "element": t.element,
                    "objects": len(t.objects),
                    "ground_truth_source": t.ground_truth_source,
                    "description": t.description,
                }
                for t in tasks
            ]
            if args.json:
                print(json.dumps(rows, indent=1))
            else:
                for r in rows:
                    print(
                        f"{r['name']:14} {r['kind']:11} {r['objects']:4} objects"
                        f"  {r['description']}"
                    )
            return 0
        if args.bench_command == "seed":
            print(json.dumps(seed_benchmark(store)))
            return 0
        if args.bench_command == "score":
            task = load_task(store, args.task)
            parsed = parse_submission(
                args.file.read_text("utf-8"), task, label_aliases(store, task)
            )
            result: JsonObject = score(task, parsed.estimates, rejected=len(parsed.rejected))
            result["errors"] = [e.to_json() for e in parsed.rejected]
            if args.json:
                print(json.dumps(result, indent=1))
            else:
                _print_score(result)
            return 0 if not parsed.rejected else 1
        if args.bench_command == "submit":
            if args.user is None:
                print("ipalm bench submit: --store needs --user NAME", file=sys.stderr)
                return 2
            done = submit_file(
                store,
                task=args.task,
                setup=args.setup,
                algorithm=args.algorithm,
                modality=args.modality,
                text=args.file.read_text("utf-8"),
                owner=args.user,
                version=args.version,
            )
            entry = lb.Entry(0, done.submission).to_json()
            payload = {"created": done.created, "entry": entry}
            print(json.dumps(payload, indent=1) if args.json else _summary(entry, done.created))
            return 0 if not done.submission.rejected else 1
        if args.bench_command == "sim":
            return _sim(store, args)
        if args.bench_command == "withdraw":
            return _withdraw(store, args.submission)
        # leaderboard
        task = load_task(store, args.task)
        modality = None if args.modality is None else resolve_modality(args.modality)
        info = lb.metric_info(task.kind, args.order_by, "--order-by")
        entries = lb.rank(store.submissions(task.name, modality), info, len(task.objects))
        out = [e.to_json() for e in entries]
        if args.json:
            print(json.dumps(out, indent=1))
        else:
            arrow = "↓ lower is better" if info.lower_is_better else "↑ higher is better"
            print(f"{task.name}: ordered by {info.key} ({arrow})")
            keys = lb.METRIC_KEYS[task.kind]
            size = len(task.objects)
            print(
                f"every entry scored on all {size} objects (those it left out with the baseline's"
                " estimate); under half covered: unranked"
            )
            print(
                "rank    covers  "
                + "  ".join(f"{k:>10}" for k in keys)
                + "      n  rej  modality  setup"
            )
            for e in out:
                flag = " [baseline]" if e["baseline"] else ""
                covers = f"{e['covered'] or 0}/{size}"
                print(
                    f"{e['rank'] or '-':>4}  {covers:>8}  "
                    + "  ".join(f"{_fmt(e[k]):>10}" for k in keys)
                    + f"  {e['n']:>5}  {e['rejected']:>3}  {e['modality']:8}  {e['setup']}"
                    + f" ({e['algorithm']}){flag}"
                )
        return 0


def _sim(store: Any, args: argparse.Namespace) -> int:
    import tempfile

    from ipalm.benchmark.sim import run_and_submit, submit_lab_run

    if args.from_dirs:
        dirs = sorted({t.parent for d in args.from_dirs for t in d.rglob("truth.json")})
        if not dirs:
            print("ipalm bench sim: no truth.json under the folders given", file=sys.stderr)
            return 1
        entries = submit_lab_run(store, dirs, std_scale=args.std_scale)
    else:
        with tempfile.TemporaryDirectory() as tmp:
            entries = run_and_submit(
                store,
                args.objects,
                args.actions,
                args.noise,
                out_dir=args.out or Path(tmp),
                repeats=args.repeats,
                seed=args.seed,
                std_scale=args.std_scale,
                echo=lambda line: print(line, file=sys.stderr),
            )
    rows = [
        {
            "task": e.task,
            "noise_scale": e.noise_scale,
            "std_scale": e.std_scale,
            "created": e.created,
            **{k: e.submission.score.get(k) for k in ("n", "missing", "mae", "nll", "crps")},
            "coverage95": e.submission.score.get("coverage95"),
            "accuracy": e.submission.score.get("accuracy"),
            "setup": e.submission.setup,
        }
        for e in entries
    ]
    if args.json:
        print(json.dumps(rows, indent=1))
    else:
        for r in rows:
            print(
                f"{r['task']:22} noise x{r['noise_scale']:<5g} n {r['n']:>3}  mae {_fmt(r['mae'])}"
                f"  nll {_fmt(r['nll'])}  crps {_fmt(r['crps'])}  accuracy {_fmt(r['accuracy'])}"
                + ("" if r["created"] else "  (already stored)")
            )
    return 0 if entries else 1


def _print_score(result: JsonObject) -> None:
    for key, value in result.items():
        if key not in ("errors", "ci"):
            print(f"{key:18} {_fmt(value)}")
    for e in result["errors"]:
        print(f"refused {e['path']}: {e['message']}")


def _summary(entry: JsonObject, created: bool) -> str:
    what = "stored" if created else "already stored"
    return f"{what}: {entry['n']} estimates scored, {entry['rejected']} rows refused"


def submission_id(text: str) -> str:
    """The store id of a submission given by its store id or its global ID."""
    try:
        decoded = base64.urlsafe_b64decode(text.encode("ascii")).decode("utf-8")
    except (ValueError, UnicodeError, binascii.Error):
        return text
    return decoded.removeprefix("Submission:") if decoded.startswith("Submission:") else text


def _withdraw(store: Any, text: str) -> int:
    raw = submission_id(text)
    record = store.submission(raw)
    if record is None:
        print(f"ipalm bench withdraw: no submission {text!r}", file=sys.stderr)
        return 1
    store.delete_submission(raw)
    print(f"withdrawn: {record.task} {record.setup} {record.algorithm} (owner {record.owner})")
    return 0


def _submit_http(args: argparse.Namespace) -> int:
    import httpx

    server = (args.server or os.environ.get("IPALM_SERVER") or "http://127.0.0.1:8000").rstrip("/")
    token = args.token or os.environ.get("IPALM_TOKEN")
    if not token:
        print("ipalm bench submit: a token is needed (--token or $IPALM_TOKEN)", file=sys.stderr)
        return 2
    variables = {
        "task": args.task,
        "setup": args.setup,
        "algorithm": args.algorithm,
        "modality": args.modality,
        "version": args.version,
        "file": None,
    }
    operations = json.dumps({"query": SUBMIT_MUTATION, "variables": variables})
    files = {"0": (args.file.name, args.file.read_bytes(), "text/csv")}
    try:
        response = httpx.post(
            f"{server}/graphql",
            data={"operations": operations, "map": json.dumps({"0": ["variables.file"]})},
            files=files,
            # A multipart request needs a non-simple header (the server's CSRF check).
            headers={"Authorization": f"Bearer {token}", "GraphQL-Require-Preflight": "1"},
            timeout=120.0,
        )
    except httpx.HTTPError as exc:
        print(f"ipalm bench submit: cannot reach {server}: {exc}", file=sys.stderr)
        return 1
    body = response.json()
    if body.get("errors"):
        for error in body["errors"]:
            fields = (error.get("extensions") or {}).get("fields") or []
            print(f"ipalm bench submit: {error.get('message')}", file=sys.stderr)
            for f in fields:
                print(f"  {f['path']}: {f['message']}", file=sys.stderr)
        return 1
    payload = body["data"]["submitBenchmark"]
    if args.json:
        print(json.dumps(payload, indent=1))
    else:
        for e in payload["errors"]:
            print(f"refused {e['path']}: {e['message']}")
        entry = payload["entry"]
        print(_summary(entry, payload["created"]))
    return 0 if not payload["errors"] else 1
