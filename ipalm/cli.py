"""The ``ipalm`` command."""

from __future__ import annotations

import argparse
import getpass
import json
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from ipalm import __version__

if TYPE_CHECKING:
    from ipalm.graph.store import GraphStore


#: The hint after a store that does not answer.
STORE_HINT = "check that its server runs and that --store (or $IPALM_STORE) names it"


def _store_arg(
    parser: argparse.ArgumentParser,
    store_default: str = "sqlite:///./ipalm-data/ipalm.db",
    files_default: str = "./ipalm-data/files",
) -> None:
    parser.add_argument(
        "--store",
        default=None,
        help=f"store URL (default: $IPALM_STORE, else {store_default})",
    )
    parser.add_argument(
        "--files",
        default=None,
        help=f"file store directory (default: $IPALM_FILES, else {files_default})",
    )


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every ``ipalm`` subcommand."""
    parser = argparse.ArgumentParser(
        prog="ipalm",
        description="ipalm: a knowledge graph of physical object properties for robot"
        " manipulation.",
    )
    parser.add_argument("--version", action="version", version=f"ipalm {__version__}")
    commands = parser.add_subparsers(dest="command", metavar="COMMAND")

    serve = commands.add_parser("serve", help="run the GraphQL service (uvicorn)")
    serve.add_argument(
        "--host", default="127.0.0.1", help="address to listen on (default: %(default)s)"
    )
    serve.add_argument("--port", type=int, default=8000, help="TCP port (default: %(default)s)")
    serve.add_argument(
        "--workers",
        type=int,
        default=1,
        help="worker processes, each with its own connection to the store; the parent"
        " accepts the connections and deals them to the workers in turn (default: 1)",
    )
    serve.add_argument("--log-level", default="info", help="uvicorn's (default: %(default)s)")
    serve.add_argument(
        "--trusted-proxies",
        help="comma-separated addresses of reverse proxies whose X-Forwarded-For and"
        " X-Forwarded-Proto are believed (default: $IPALM_TRUSTED_PROXIES, else none)",
    )
    _store_arg(serve)

    demo = commands.add_parser(
        "demo",
        help="run the simulated lab on YCB objects, upload everything, show what moved",
    )
    demo.add_argument(
        "--objects",
        nargs="+",
        help="YCB ids or names, separated by spaces or commas, such as 025, 025_mug or mug"
        " (default: the 21 YCB-Video objects)",
    )
    demo.add_argument(
        "--actions",
        nargs="+",
        help="among weigh, squeeze, look, measure_size, separated by spaces or commas"
        " (default: all)",
    )
    demo.add_argument("--repeats", type=int, default=1)
    demo.add_argument("--seed", type=int, default=0)
    demo.add_argument("--server", help="a running server (default: start one)")
    demo.add_argument("--token", help="a token for --server (default: $IPALM_TOKEN)")
    demo.add_argument(
        "--out", type=Path, default=Path("ipalm-demo"), help="work folder (default ./ipalm-demo)"
    )
    _store_arg(demo, "sqlite:///OUT/ipalm.db in the --out folder", "OUT/files")

    dataset = commands.add_parser("dataset", help="build a dataset release (docs/datasets.md)")
    dataset_commands = dataset.add_subparsers(
        dest="dataset_command", metavar="RELEASE", required=True
    )
    pilot = dataset_commands.add_parser(
        "pilot",
        help="the pilot release: the simulated lab over the 78 YCB models, every action, 3"
        " repeats, with its benchmark entries, as a deterministic ipalm dump archive",
    )
    pilot.add_argument("archive", type=Path, help="the archive to write (.tar.gz, or .tar)")
    pilot.add_argument(
        "--work",
        type=Path,
        default=None,
        help="where the build's store and lab folders go, kept afterwards (default: a"
        " temporary folder, removed)",
    )
    pilot.add_argument(
        "--objects",
        nargs="+",
        default=None,
        help="only these YCB models (a smaller archive by the same recipe, not the release)",
    )
    pilot.add_argument(
        "--repeats", type=int, default=None, help="repeats (default 3; another is not the release)"
    )

    grasp = commands.add_parser("grasp", help="grasp proposals from simulated depth views")
    grasp_commands = grasp.add_subparsers(dest="grasp_command", metavar="ACTION", required=True)
    propose = grasp_commands.add_parser(
        "propose",
        help="propose grasps of an object (simulated views) and store them in the graph, or"
        " of the object in a lab's files (--depth or --point-cloud; JSON on stdout)",
    )
    propose.add_argument(
        "object",
        nargs="?",
        help="an object instance id, or a YCB id such as 005 (with files: optional; its mass"
        " belief sets the grip force and the proposals are stored with it)",
    )
    propose.add_argument(
        "--gripper", default="robotiq_2f85", help="a registered gripper (default robotiq_2f85)"
    )
    propose.add_argument(
        "--depth", type=Path, help="a depth image: 16-bit PNG (sensor units) or .npy (metres)"
    )
    propose.add_argument(
        "--intrinsics", type=Path, help="JSON {fx, fy, cx, cy, width, height, depth_scale}"
    )
    propose.add_argument("--mask", type=Path, help="the object's mask (PNG or .npy)")
    propose.add_argument("--bbox", help="the object's box in pixels: x0,y0,x1,y1")
    propose.add_argument(
        "--camera-pose", type=Path, help='JSON {"world_from_camera": 4x4} or position+quaternion'
    )
    propose.add_argument("--point-cloud", type=Path, help="a PLY or PCD point cloud (metres)")
    propose.add_argument("--views", type=int, default=1, help="depth views fused (default 1)")
    propose.add_argument("--scorer", default="learned", choices=("learned", "geometric", "random"))
    propose.add_argument("--keep", type=int, default=20, help="proposals stored (default 20)")
    propose.add_argument("--evaluate", action="store_true", help="execute the top ones in sim")
    propose.add_argument("--top-k", type=int, default=5, help="how many --evaluate executes")
    propose.add_argument("--seed", type=int, default=0)
    propose.add_argument("--user", default="ipalm", help="who owns the proposals (ipalm)")
    _store_arg(propose)
    for name, text in (
        ("generate", "execute sampled grasps in simulation: the learned scorer's data"),
        ("train", "train the learned scorer on generated data"),
    ):
        grasp_commands.add_parser(name, help=f"{text} (ipalm grasp {name} --help)")

    seed = commands.add_parser("seed", help="load the reference data (YCB); idempotent")
    _store_arg(seed)

    commands.add_parser("schema", help="print the GraphQL schema (SDL)")

    user = commands.add_parser("user", help="manage accounts (administrators)")
    user_commands = user.add_subparsers(dest="user_command", metavar="ACTION", required=True)
    create = user_commands.add_parser("create", help="create an account")
    create.add_argument("name")
    create.add_argument("--email", required=True)
    create.add_argument("--organization", required=True)
    create.add_argument("--admin", action="store_true", help="make it an administrator")
    create.add_argument(
        "--password-stdin",
        action="store_true",
        help="read the password from standard input instead of a prompt",
    )
    _store_arg(create)
    for action, text in (
        ("deactivate", "deactivate an account (its tokens stop working)"),
        ("activate", "activate a deactivated account"),
    ):
        sub = user_commands.add_parser(action, help=text)
        sub.add_argument("name")
        _store_arg(sub)

    token = commands.add_parser("token", help="manage API tokens (administrators)")
    token_commands = token.add_subparsers(dest="token_command", metavar="ACTION", required=True)
    token_create = token_commands.add_parser("create", help="print a new API token for a user")
    token_create.add_argument("name", help="the user's username")
    token_create.add_argument("--label", default="cli", help="what the token is for")
    _store_arg(token_create)

    fmt = commands.add_parser("format", help="experiment folders into upload documents")
    fmt.add_argument(
        "dirs",
        nargs="+",
        type=Path,
        metavar="DIR",
        help="experiment folders, or folders holding experiment_* folders",
    )
    fmt.add_argument(
        "--out",
        type=Path,
        default=Path("upload_dicts"),
        help="where to write the documents (default ./upload_dicts)",
    )
    fmt.add_argument(
        "--skip-invalid-estimates",
        action="store_true",
        help="drop estimates with invalid values (NaN), keep the rest",
    )

    upload = commands.add_parser(
        "upload", help="upload experiment folders, formatted documents or 2022 upload files"
    )
    upload.add_argument("paths", nargs="+", type=Path, metavar="PATH")
    upload.add_argument(
        "--server", default=None, help="default: $IPALM_SERVER, else http://127.0.0.1:8000"
    )
    upload.add_argument("--token", default=None, help="default: $IPALM_TOKEN")
    upload.add_argument(
        "--ledger",
        type=Path,
        default=Path(".ipalm/uploaded.jsonl"),
        help="the record of accepted uploads (default .ipalm/uploaded.jsonl)",
    )
    upload.add_argument("--batch-size", type=int, default=20)
    upload.add_argument(
        "--skip-invalid-estimates",
        action="store_true",
        help="drop estimates with invalid values (NaN), keep the rest",
    )
    upload.add_argument("--quiet", action="store_true", help="no progress bar")

    from ipalm.benchmark.commands import add_parser as add_bench_parser

    add_bench_parser(commands, _store_arg)

    priors = commands.add_parser("priors", help="category priors")
    priors_commands = priors.add_subparsers(dest="priors_command", metavar="ACTION", required=True)
    show = priors_commands.add_parser("show", help="print a category's prior of every property")
    show.add_argument("category")
    _store_arg(show)
    rebuild = priors_commands.add_parser(
        "rebuild",
        help="recompute the priors' statistics from every measurement and compare them with"
        " the stored ones (run it when no one uploads)",
    )
    rebuild.add_argument(
        "--check", action="store_true", help="only compare; exit 1 when they differ"
    )
    _store_arg(rebuild)
    export = priors_commands.add_parser(
        "export", help="write the priors for the CTU action-selection code, or as JSON"
    )
    export.add_argument("directory", type=Path, help="where to write (configs/ for actsel)")
    export.add_argument("--format", choices=("actsel", "json"), default="actsel")
    export.add_argument("--setup", help="a setup id: its elasticity scale and sensor models")
    export.add_argument(
        "--context",
        default="all",
        help="the category base rates: all (default), a dataset name, or uniform",
    )
    _store_arg(export)

    explore = commands.add_parser("explore", help="which action next (docs/exploration.md)")
    explore_commands = explore.add_subparsers(
        dest="explore_command", metavar="ACTION", required=True
    )
    nxt = explore_commands.add_parser(
        "next", help="rank the actions by expected information gain on a goal per second"
    )
    nxt.add_argument("object", help="an object instance id, or a YCB id such as 011_banana")
    nxt.add_argument(
        "--goal", required=True, help="goal properties, comma-separated (material,mass)"
    )
    nxt.add_argument("--actions", help="only these actions, comma-separated (ctu:density,...)")
    nxt.add_argument("--first", type=int, default=20, help="how many to list (default 20)")
    _store_arg(nxt)
    run = explore_commands.add_parser(
        "run",
        help="explore a YCB object in the simulated lab: ask nextActions, act, upload, re-ask",
    )
    run.add_argument("object", help="a YCB model, such as 005_tomato_soup_can, 005 or mug")
    run.add_argument(
        "--goal", required=True, help="goal properties, comma-separated (material,mass)"
    )
    run.add_argument("--budget", type=int, default=6, help="at most this many actions (1-100)")
    run.add_argument("--policy", choices=("eig", "random", "fixed"), default="eig")
    run.add_argument("--seed", type=int, default=0)
    run.add_argument(
        "--no-stop", action="store_true", help="spend the whole budget (ignore the stop hint)"
    )
    run.add_argument("--server", help="a running server (default: start one)")
    run.add_argument("--token", help="a token for --server (default: $IPALM_TOKEN)")
    run.add_argument(
        "--out",
        type=Path,
        default=Path("ipalm-explore"),
        help="work folder (default ./ipalm-explore)",
    )
    _store_arg(run, "sqlite:///OUT/ipalm.db in the --out folder", "OUT/files")

    store = commands.add_parser("store", help="set up or inspect the store")
    store_commands = store.add_subparsers(dest="store_command", metavar="ACTION", required=True)
    setup = store_commands.add_parser("setup", help="create or migrate the schema (idempotent)")
    _store_arg(setup)
    stats = store_commands.add_parser("stats", help="print how many nodes of each kind exist")
    _store_arg(stats)
    copy = store_commands.add_parser(
        "copy", help="copy everything of one store into another, of any backend (no archive)"
    )
    copy.add_argument("source", help="the store URL to copy from")
    copy.add_argument("target", help="the store URL to copy into (empty or populated)")
    copy.add_argument("--source-files", help="file store of the source (default: $IPALM_FILES)")
    copy.add_argument("--target-files", help="file store of the target (default: $IPALM_FILES)")
    _map_user_arg(copy)
    _jobs_arg(copy)

    dump = commands.add_parser("dump", help="write the store's content to a portable archive")
    dump.add_argument("archive", type=Path, help="the archive to write (.tar, or .tar.gz)")
    dump.add_argument(
        "--dataset",
        action="append",
        default=[],
        help="only the objects and measurements of this dataset (repeatable)",
    )
    dump.add_argument(
        "--since",
        help="only measurements, grasp proposals and submissions created at or after this"
        " ISO 8601 time (with its time zone)",
    )
    _store_arg(dump)
    load = commands.add_parser(
        "load", help="load an archive of ipalm dump into the store (idempotent, resumable)"
    )
    load.add_argument("archive", type=Path, help="the archive to load")
    _map_user_arg(load)
    _jobs_arg(load)
    _store_arg(load)
    return parser


def _map_user_arg(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--map-user",
        action="append",
        default=[],
        metavar="OLD=NEW",
        help="store what OLD owns in the archive as NEW's, an existing user (repeatable);"
        " other missing users are created inactive",
    )


def _job_count(text: str) -> int:
    try:
        jobs = int(text)
    except ValueError:
        jobs = 0
    if not 1 <= jobs <= 64:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of processes from 1 to 64")
    return jobs


def _jobs_arg(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--jobs",
        type=_job_count,
        default=None,
        metavar="N",
        help="worker processes writing the measurements (default: one per CPU, at most 4;"
        " 1 writes everything in this process)",
    )


def _user_map(pairs: Sequence[str]) -> dict[str, str]:
    mapping = {}
    for pair in pairs:
        old, sep, new = pair.partition("=")
        if not sep or not old or not new:
            raise ValueError(f"--map-user {pair!r}: give OLD=NEW")
        mapping[old] = new
    return mapping


def _portable(args: argparse.Namespace) -> int:
    """``ipalm dump``, ``ipalm load`` and ``ipalm store copy``."""
    from contextlib import ExitStack

    from rich.progress import Progress

    from ipalm.graph import open_store
    from ipalm.graph.archive import dump_store, load_archive
    from ipalm.graph.loading import copy_store, default_jobs
    from ipalm.graph.portable import DumpFilter
    from ipalm.graph.timestamps import check_time

    jobs = getattr(args, "jobs", None) or default_jobs()
    with ExitStack() as stack:
        progress = stack.enter_context(Progress(disable=not sys.stderr.isatty(), transient=True))
        task = progress.add_task("entities", total=None)

        def advance(kind: str, count: int) -> None:
            progress.update(task, description=kind)
            progress.advance(task, count)

        if args.command == "store":
            source = stack.enter_context(open_store(args.source, args.source_files))
            target = stack.enter_context(open_store(args.target, args.target_files))
            for store in (source, target):
                store.check_reachable()
                store.setup()
            report = copy_store(source, target, _user_map(args.map_user), advance, jobs=jobs)
        else:
            store = stack.enter_context(open_store(args.store, args.files))
            store.check_reachable()
            store.setup()
            if args.command == "load":
                report = load_archive(store, args.archive, _user_map(args.map_user), advance, jobs)
            else:
                from datetime import datetime

                since = None
                if args.since is not None:
                    since = check_time(datetime.fromisoformat(args.since), "--since")
                where = DumpFilter(tuple(args.dataset), since)
                manifest = dump_store(store, args.archive, where, advance)
                counts = ", ".join(f"{k} {n}" for k, n in manifest["counts"].items() if n)
                print(f"wrote {args.archive}: {counts}")
                return 0
    for line in report.lines():
        print(line)
    return 0


def _serve(args: argparse.Namespace) -> int:
    import uvicorn

    from ipalm.server.workers import APP, bind_listener, serve_options, serve_workers

    if args.store:
        os.environ["IPALM_STORE"] = args.store
    if args.files:
        os.environ["IPALM_FILES"] = args.files
    if args.trusted_proxies is not None:
        os.environ["IPALM_TRUSTED_PROXIES"] = args.trusted_proxies
    try:
        bind_listener(args.host, args.port).close()
    except OSError as exc:
        print(
            f"ipalm serve: cannot listen on {args.host}:{args.port} ({exc.strerror or exc}):"
            " choose another port with --port (or another address with --host)",
            file=sys.stderr,
        )
        return 1
    from ipalm.graph import StoreUnavailable, open_store

    store = open_store(args.store, args.files)
    try:
        store.check_reachable()
    except StoreUnavailable as exc:
        print(f"ipalm serve: {_one_line(exc)}; {STORE_HINT}", file=sys.stderr)
        return 1
    finally:
        store.close()
    if args.workers > 1:
        return serve_workers(args.host, args.port, args.workers, args.log_level)
    uvicorn.run(APP, **serve_options(args.host, args.port, args.log_level))
    return 0


def _format(args: argparse.Namespace) -> int:
    from ipalm.ingest.formatting import format_experiments
    from ipalm.ingest.sources import write_bundle

    report = format_experiments(args.dirs, skip_invalid_estimates=args.skip_invalid_estimates)
    for doc in report.documents:
        print(f"{doc.source} -> {write_bundle(doc, args.out)}")
        for note in doc.notes:
            print(f"  note: {note}")
    for source, problems in report.problems:
        print(f"cannot format {source}:", file=sys.stderr)
        for problem in problems:
            print(f"  {problem}", file=sys.stderr)
    print(f"formatted {len(report.documents)}, could not format {len(report.problems)}")
    return 0 if not report.problems else 1


def _upload(args: argparse.Namespace) -> int:
    from rich.progress import Progress

    from ipalm.ingest.sources import prepare
    from ipalm.ingest.uploader import Uploader, UploadSummary

    prepared = prepare(args.paths, skip_invalid_estimates=args.skip_invalid_estimates)
    summary = UploadSummary(list(prepared.refused))
    with (
        Uploader(args.server, args.token, args.ledger, batch_size=args.batch_size) as uploader,
        Progress(disable=args.quiet, transient=True) as progress,
    ):
        task = progress.add_task("uploading", total=len(prepared.documents))
        done = uploader.upload(prepared.documents, lambda n: progress.advance(task, n))
    summary.outcomes += done.outcomes
    for line in summary.lines():
        print(line)
    return 0 if summary.ok else 1


def _needs_sim(command: str, exc: ImportError) -> int:
    """Refuse ``command`` for want of the sim extra, naming what failed to import; exit 1."""
    print(
        f"ipalm {command} needs the sim extra (pip install -e '.[sim]' in the repository): {exc}",
        file=sys.stderr,
    )
    return 1


def _demo(args: argparse.Namespace) -> int:
    try:
        import ipalm.sim.lab  # noqa: F401
        from ipalm.demo import print_report, run_demo
    except ImportError as exc:
        return _needs_sim("demo", exc)
    from ipalm.client import ClientError
    from ipalm.graph import StoreUnavailable

    try:
        report = run_demo(
            work_dir=args.out,
            objects=args.objects,
            actions=args.actions,
            repeats=args.repeats,
            seed=args.seed,
            server=args.server,
            token=args.token if args.token is not None else os.environ.get("IPALM_TOKEN"),
            store_url=args.store,
            files_dir=Path(args.files) if args.files else None,
        )
    except StoreUnavailable as exc:
        print(f"ipalm demo: {_one_line(exc)}; {STORE_HINT}", file=sys.stderr)
        return 1
    except (ValueError, ClientError) as exc:
        print(f"ipalm demo: {exc}", file=sys.stderr)
        return 1
    print_report(report)
    return 0 if report.ok else 1


def _dataset(args: argparse.Namespace) -> int:
    """``ipalm dataset pilot``: build the release, print where it is and its checksum."""
    try:
        import ipalm.sim.lab  # noqa: F401
        from ipalm.datasets import PILOT, build_in
    except ImportError as exc:
        return _needs_sim("dataset", exc)
    from dataclasses import replace

    from ipalm.demo import split_names
    from ipalm.graph import IpalmError

    recipe = PILOT
    if args.objects:
        recipe = replace(recipe, objects=tuple(split_names(args.objects)))
    if args.repeats is not None:
        recipe = replace(recipe, repeats=args.repeats)
    try:
        report = build_in(recipe, args.archive, args.work)
    except (IpalmError, ValueError, OSError) as exc:
        print(f"ipalm dataset: {exc}", file=sys.stderr)
        return 1
    for line in report.lines():
        print(line)
    return 0


def _explore_run(args: argparse.Namespace) -> int:
    try:
        from ipalm.sim.exploration import (
            ExplorationError,
            check_request,
            explore,
            print_run,
            resolve_object,
        )
    except ImportError as exc:
        return _needs_sim("explore run", exc)
    import contextlib

    from ipalm.client import Client, ClientError
    from ipalm.demo import demo_store, local_server
    from ipalm.graph import StoreUnavailable
    from ipalm.ingest.uploader import Uploader

    server = args.server
    token = args.token if args.token is not None else os.environ.get("IPALM_TOKEN")
    try:
        goal = check_request(args.goal.split(","), args.budget, args.policy)
        resolve_object(args.object)
        if server is not None and not token:
            raise ExplorationError(f"a server ({server}) needs a token: --token or $IPALM_TOKEN")
        args.out.mkdir(parents=True, exist_ok=True)
        with contextlib.ExitStack() as stack:
            if server is None:
                url, files = demo_store(
                    args.out, args.store, Path(args.files) if args.files else None
                )
                server, token = stack.enter_context(local_server(url, files))
            client = stack.enter_context(Client(server, token, max_age=0.0))
            uploader = stack.enter_context(Uploader(server, token, args.out / "uploaded.jsonl"))
            run = explore(
                client,
                uploader,
                args.object,
                goal,
                budget=args.budget,
                policy=args.policy,
                seed=args.seed,
                work_dir=args.out,
                stop_at_hint=not args.no_stop,
            )
    except StoreUnavailable as exc:
        print(f"ipalm explore run: {_one_line(exc)}; {STORE_HINT}", file=sys.stderr)
        return 1
    except (ValueError, ClientError) as exc:
        print(f"ipalm explore run: {exc}", file=sys.stderr)
        return 1
    print_run(run)
    return 0


def _priors(store: GraphStore, args: argparse.Namespace) -> int:
    if args.priors_command == "show":
        _show_priors(store, args.category)
        return 0
    if args.priors_command == "rebuild":
        report = store.rebuild_priors(apply=not args.check)
        print(
            f"{report.measurements} measurements: {report.rebuilt_rows} statistics rows rebuilt,"
            f" {report.stored_rows} stored; largest difference {report.max_difference:.3g}"
        )
        for problem in report.mismatches[:20]:
            print(f"  differs: {problem}")
        if len(report.mismatches) > 20:
            print(f"  ... and {len(report.mismatches) - 20} more")
        print("replaced the stored statistics" if report.applied else "nothing written")
        return 1 if args.check and report.mismatches else 0
    from ipalm.priors import export

    if args.format == "json":
        if args.context != export.CONTEXT_ALL:
            raise ValueError("--context applies to --format actsel only")
        paths = export.write_json(store, args.directory, args.setup)
    else:
        priors = export.actsel_priors(store, args.setup, args.context)
        from ipalm.priors import actsel

        paths = actsel.write_actsel(args.directory, priors)
        for note in priors.notes:
            print(f"note: {note}")
    for path in paths:
        print(f"wrote {path}")
    return 0


def _explore_next(store: GraphStore, args: argparse.Namespace) -> int:
    from ipalm.graph.errors import NotFound
    from ipalm.priors.exploration import ActionKey, next_actions, parse_action

    (obj,) = store.get_object_instances([args.object])
    if obj is None:
        obj = store.find_object_instance(dataset="ycb", dataset_id=args.object)
    if obj is None:
        raise NotFound(f"no object instance {args.object!r} (an id or a YCB id)")
    goal = [g.strip() for g in args.goal.split(",") if g.strip()]
    actions = None
    if args.actions:
        actions = [ActionKey(*parse_action(a.strip())) for a in args.actions.split(",") if a]
    result = next_actions(store, obj.id, goal, actions, args.first)
    for state in result.goals:
        print(f"{state.property}: {state.note}{' (reached)' if state.reached else ''}")
    for i, a in enumerate(result.ranking, 1):
        name = (
            f"ctu:{a.action.method}"
            if a.action.setup_id is None
            else (f"{a.action.method}@{a.action.setup_id}")
        )
        vias = ", ".join(f"{g.property} {g.gain:.3f} ({g.via})" for g in a.goals)
        print(
            f"{i:2d}. {name}: {a.gain:.3f} nats in {a.cost_seconds:g} s"
            f" = {a.gain_per_second:.4f} nats/s [{vias}]"
        )
    for note in result.notes:
        print(f"note: {note}")
    return 0


def _show_priors(store: GraphStore, category: str) -> None:
    from ipalm.priors.lookup import category_prior

    for prop in store.properties():
        elements = prop.elements if prop.kind == "continuous" else (None,)
        for element in elements or (None,):
            answer = category_prior(store, category, prop.name, element)
            label = prop.name if element in (None, prop.name) else f"{prop.name}.{element}"
            if answer.no_data:
                print(f"{label:14} no data")
                continue
            if answer.based_on:
                label += f" (from {answer.based_on})"
            if answer.family == "dirichlet":
                top = sorted(answer.probabilities, key=lambda x: -x.p)[:4]
                shown = ", ".join(
                    f"{x.label} {x.p:.2f} [{x.lower:.2f}, {x.upper:.2f}]" for x in top
                )
                print(
                    f"{label:14} {shown}  ({answer.instance_count} instances,"
                    f" {answer.measurement_count} measurements)"
                )
            else:
                q = dict(answer.quantiles)
                print(
                    f"{label:14} median {q[0.5]:.4g} {answer.unit}, 90 % of new instances in"
                    f" [{q[0.05]:.4g}, {q[0.95]:.4g}]  ({answer.instance_count} instances,"
                    f" {answer.measurement_count} measurements, {len(answer.flagged)}"
                    " flagged)"
                )


def _one_line(exc: BaseException) -> str:
    """The first line of an error's message (a driver's may run to several)."""
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def _read_password(from_stdin: bool) -> str:
    if from_stdin:
        return sys.stdin.readline().rstrip("\n")
    no_prompt = ValueError(
        "no terminal to ask for the password: give it on standard input with --password-stdin"
    )
    if not sys.stdin.isatty():
        raise no_prompt
    try:
        first = getpass.getpass("password: ")
        again = getpass.getpass("again: ")
    except EOFError:
        raise no_prompt from None
    if again != first:
        raise ValueError("the two passwords differ")
    return first


def _store_command(args: argparse.Namespace) -> int:
    from ipalm.graph import open_store
    from ipalm.schema import auth

    with open_store(args.store, args.files) as store:
        store.check_reachable()
        store.setup()
        if args.command == "seed":
            from ipalm.priors.seed import seed_reference_data

            print(seed_reference_data(store))
        elif args.command == "store":
            if args.store_command == "setup":
                print(f"{store.backend} store is set up")
            else:
                print(json.dumps(store.counts(), indent=2))
        elif args.command == "user" and args.user_command == "create":
            from ipalm.graph.errors import DocumentError
            from ipalm.schema.mutations import RegisterInput, registration_problems

            password = _read_password(args.password_stdin)
            problems = registration_problems(
                RegisterInput(
                    username=args.name,
                    email=args.email,
                    organization=args.organization,
                    password=password,
                )
            )
            if problems:
                raise DocumentError(problems)
            user = store.create_user(
                args.name,
                args.email,
                args.organization,
                auth.hash_password(password),
                is_admin=args.admin,
            )
            print(f"created {'administrator' if user.is_admin else 'user'} {user.username}")
        elif args.command == "user":
            store.set_user_active(args.name, args.user_command == "activate")
            print(
                f"{args.name} is {'active' if args.user_command == 'activate' else 'deactivated'}"
            )
        elif args.command == "priors":
            return _priors(store, args)
        elif args.command == "explore":
            return _explore_next(store, args)
        elif args.command == "grasp" and (args.depth or args.point_cloud):
            return _grasp_from_files(store, args)
        elif args.command == "grasp":
            from ipalm.grasping.pipeline import print_report, propose_for_object

            if args.object is None:
                raise ValueError("name an object, or give --depth or --point-cloud")
            report = propose_for_object(
                store,
                args.object,
                owner=args.user,
                views=args.views,
                seed=args.seed,
                scorer=args.scorer,
                keep=args.keep,
                evaluate=args.evaluate,
                top_k=args.top_k,
                gripper=args.gripper,
            )
            print_report(report)
            return 0 if report.reason is None else 1
        elif args.command == "token":
            token = auth.new_token()
            store.create_token(args.name, auth.token_hash(token), args.label)
            print(token)
    return 0


#: The command line's option of each argument ``proposeGrasps`` names in its errors.
GRASP_FILE_OPTIONS = {
    "depth": "--depth",
    "intrinsics": "--intrinsics",
    "mask": "--mask",
    "bbox": "--bbox",
    "cameraPose": "--camera-pose",
    "pointCloud": "--point-cloud",
    "gripper": "--gripper",
    "scorer": "--scorer",
    "keep": "--keep",
    "objectInstance": "OBJECT",
}


def _grasp_from_files(store: GraphStore, args: argparse.Namespace) -> int:
    """``ipalm grasp propose --depth ...``: the lab-file proposals as JSON on stdout."""
    from ipalm.graph.errors import DocumentError, FieldError
    from ipalm.grasping.labproposals import LabInput, propose_from_files

    def read(path: Path | None, option: str) -> bytes | None:
        if path is None:
            return None
        try:
            return path.read_bytes()
        except OSError as exc:
            raise DocumentError(
                [FieldError(option, f"cannot read {path}: {exc.strerror}")]
            ) from None

    lab = LabInput(
        depth=read(args.depth, "depth"),
        intrinsics=read(args.intrinsics, "intrinsics"),
        mask=read(args.mask, "mask"),
        bbox=args.bbox,
        camera_pose=read(args.camera_pose, "cameraPose"),
        point_cloud=read(args.point_cloud, "pointCloud"),
    )
    try:
        answer = propose_from_files(
            store,
            lab,
            gripper=args.gripper,
            scorer=args.scorer,
            seed=args.seed,
            keep=args.keep,
            object_ref=args.object,
            owner=args.user if args.object is not None else None,
        )
    except DocumentError as exc:
        for e in exc.errors:
            head, dot, rest = e.path.partition(".")
            print(f"{GRASP_FILE_OPTIONS.get(head, head)}{dot}{rest}: {e.message}", file=sys.stderr)
        return 2
    print(json.dumps(answer.to_json(), indent=2))
    return 0 if answer.reason is None else 1


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``ipalm`` command; returns the process exit code."""
    words = list(sys.argv[1:] if argv is None else argv)
    if words[:2] in (["grasp", "train"], ["grasp", "generate"]):
        # The learned scorer's own command line (its options are not ipalm's).
        from ipalm.grasping.learned import main as learned_main

        return learned_main([words[1], *words[2:]])
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    if args.command == "serve":
        return _serve(args)
    if args.command == "format":
        return _format(args)
    if args.command == "upload":
        return _upload(args)
    if args.command == "demo":
        return _demo(args)
    if args.command == "dataset":
        return _dataset(args)
    if args.command == "explore" and args.explore_command == "run":
        return _explore_run(args)
    from ipalm.graph import IpalmError, StoreUnavailable

    if args.command == "bench":
        from ipalm.benchmark.commands import run as run_bench

        try:
            return run_bench(args)
        except (IpalmError, ValueError, OSError) as exc:
            print(f"ipalm bench: {exc}", file=sys.stderr)
            return 1
    if args.command == "schema":
        from ipalm.schema.schema import schema_sdl

        sys.stdout.write(schema_sdl())
        return 0
    try:
        if args.command in ("dump", "load") or getattr(args, "store_command", None) == "copy":
            return _portable(args)
        return _store_command(args)
    except StoreUnavailable as exc:
        print(f"ipalm {args.command}: {_one_line(exc)}; {STORE_HINT}", file=sys.stderr)
        return 1
    except (IpalmError, ValueError) as exc:
        print(f"ipalm {args.command}: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
