"""``ipalm demo``: the simulated lab end to end, through the same path as a real lab.

1. a server: the one given (``--server`` and ``--token``), or ``ipalm serve`` started on the
   embedded store (seeded with the reference data when empty, with a ``demo`` account);
2. the priors and beliefs of the chosen objects, read before;
3. the simulated lab (``ipalm.sim.lab``) records every action through Butler into experiment
   folders;
4. ``ipalm format`` and ``ipalm upload``'s code turn them into documents and upload them;
5. the priors and beliefs read after, and what moved.

Every stage is timed. Objects are named by YCB id, model name or table name (``025``,
``025_mug``, ``mug``: the same object), in a list separated by spaces or commas; a name that is no
YCB model is skipped with its reason, and a run where none is left is an error. Actions that cannot
be simulated (too wide to grasp, no mass, fell off the table) are reported as skipped with their
reason, and the run goes on. The first run builds the YCB models for PyBullet (a V-HACD
decomposition each; they are cached for later runs) and says so, with a progress bar.

The store of the embedded server is ``store_url``, else ``$IPALM_STORE``, else
``<work_dir>/ipalm.db`` (files: ``files_dir``, else ``$IPALM_FILES``, else ``<work_dir>/files``),
the order of every other command.
"""

from __future__ import annotations

import contextlib
import os
import re
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from ipalm.client import Client, ClientError, NotFoundError, PriorResult
from ipalm.graph.registry import open_store
from ipalm.ingest.sources import prepare
from ipalm.ingest.uploader import Uploader, UploadSummary
from ipalm.priors.seed import YCB_DATASET, seed_reference_data, ycb_reference_rows
from ipalm.schema import auth
from ipalm.server.launch import serve

DEMO_USER = "demo"
#: What the demo reads before and after, per object (the belief) and per category (the prior).
WATCHED = (("mass", None), ("stiffness", None), ("size", "z"), ("material", None))


@dataclass
class Change:
    """One prior or belief before and after the run (medians, or the top label's probability)."""

    what: str
    before: str
    after: str
    moved: bool


@dataclass
class DemoReport:
    """What a demo run did."""

    objects: list[str]
    accepted: int = 0
    present: int = 0
    rejected: int = 0
    failed: int = 0
    skipped: list[tuple[str, str]] = field(default_factory=list)
    changes: list[Change] = field(default_factory=list)
    seconds: dict[str, float] = field(default_factory=dict)
    experiment_dirs: list[Path] = field(default_factory=list)
    rejections: list[str] = field(default_factory=list)
    done: dict[str, int] = field(default_factory=dict)
    models_built: int = 0

    @property
    def uploaded(self) -> int:
        """Measurements the server holds from this run (stored now, or already present)."""
        return self.accepted + self.present

    @property
    def ok(self) -> bool:
        """True when something was uploaded and nothing was rejected or failed."""
        return self.uploaded > 0 and self.rejected == 0 and self.failed == 0


def split_names(words: Iterable[str]) -> list[str]:
    """The names of a list given as words, each of which may hold several separated by commas
    (``["025,061", "mug"]`` -> ``["025", "061", "mug"]``)."""
    return [name for word in words for name in re.split(r"[,\s]+", word) if name]


def resolve_objects(names: Sequence[str]) -> tuple[list[str], list[tuple[str, str]]]:
    """The YCB model names of ``names`` in order, each once, and the names that are not a YCB
    model with the reason (``ipalm.sim.assets.resolve_name``)."""
    from ipalm.sim.assets import UnknownObject, resolve_name

    models: list[str] = []
    unknown: list[tuple[str, str]] = []
    for name in names:
        try:
            model = resolve_name(name)
        except UnknownObject as exc:
            unknown.append((name, str(exc)))
            continue
        if model not in models:
            models.append(model)
    return models, unknown


def demo_store(work_dir: Path, store_url: str | None, files_dir: Path | None) -> tuple[str, Path]:
    """The embedded server's store URL and files folder: the arguments, else ``$IPALM_STORE``
    and ``$IPALM_FILES``, else ``ipalm.db`` and ``files/`` in ``work_dir``."""
    url = (
        store_url
        or os.environ.get("IPALM_STORE")
        or f"sqlite:///{(work_dir / 'ipalm.db').resolve()}"
    )
    files = files_dir or Path(os.environ.get("IPALM_FILES") or work_dir / "files")
    return url, files


def build_models(models: Sequence[str], echo: Callable[[str], None] = print) -> int:
    """Build the PyBullet models of ``models`` that are not cached yet, with a progress bar on
    standard error; how many were built."""
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from ipalm.sim.assets import ModelError, cache_root, is_cached, load_model

    missing = [m for m in models if not is_cached(m)]
    if not missing:
        return 0
    echo(
        f"building the PyBullet models of {len(missing)} YCB objects (a convex decomposition"
        f" each, 1-10 s; once: they are cached in {cache_root()} for later runs)"
    )
    columns = (
        TextColumn("{task.description}"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total}"),
        TimeElapsedColumn(),
    )
    with Progress(*columns, console=Console(stderr=True), transient=True) as progress:
        task = progress.add_task("models", total=len(missing))
        for model in missing:
            progress.update(task, description=f"model {model}")
            with contextlib.suppress(ModelError):  # the lab skips it with the reason
                load_model(model)
            progress.advance(task)
    return len(missing)


def default_objects() -> list[str]:
    """The 21 YCB-Video objects (``in_ycbv`` in the YCB table), by their 3-digit id."""
    return [row.ycb_id for row in ycb_reference_rows() if row.in_ycbv]


@contextlib.contextmanager
def local_server(store_url: str, files_dir: Path) -> Iterator[tuple[str, str]]:
    """A server on the embedded store, seeded when empty, with a fresh token of ``demo``."""
    store = open_store(store_url, str(files_dir))
    try:
        store.check_reachable()
        store.setup()
        if store.counts()["objectInstances"] == 0:
            seed_reference_data(store)
        if store.get_user(DEMO_USER) is None:
            store.create_user(DEMO_USER, "demo@localhost", "ipalm demo")
        token = auth.new_token()
        store.create_token(DEMO_USER, auth.token_hash(token), "ipalm demo")
    finally:
        store.close()
    with serve(store_url, files_dir) as base:
        yield base, token


def _summary(result: PriorResult | None) -> str:
    if result is None or result.no_data:
        return "no data"
    if result.family == "dirichlet":
        best = max(result.probabilities.items(), key=lambda kv: kv[1].p)
        return f"{best[0]} {best[1].p:.2f}"
    median = result.quantiles.get(0.5)
    return f"{median:.4g} {result.unit}" if median is not None else "no data"


def _object_ids(client: Client, objects: Sequence[str]) -> dict[str, tuple[str, str | None]]:
    """Global id and category of each YCB model the store has, by the id the lab records."""
    from ipalm.sim.assets import dataset_id

    out: dict[str, tuple[str, str | None]] = {}
    for name in objects:
        ycb_id = dataset_id(name)
        try:
            data = client.query(
                "query($d: String!, $i: String!) { objectInstance(dataset: $d, datasetId: $i)"
                " { id category { name } } }",
                {"d": YCB_DATASET, "i": ycb_id},
            )
        except NotFoundError:  # not a YCB object of the store: the lab says why it skips it
            continue
        node = data["objectInstance"]
        out[ycb_id] = (node["id"], (node.get("category") or {}).get("name"))
    return out


def _snapshot(client: Client, ids: dict[str, tuple[str, str | None]]) -> dict[str, str]:
    values: dict[str, str] = {}
    client.invalidate()
    for ycb_id, (gid, category) in ids.items():
        for prop, element in WATCHED:
            label = prop if element is None else f"{prop}.{element}"
            try:
                values[f"belief of {ycb_id} {label}"] = _summary(client.belief(gid, prop, element))
                if category is not None:
                    values[f"prior of {category} {label}"] = _summary(
                        client.prior(category, prop, element)
                    )
            except ClientError as exc:
                values[f"belief of {ycb_id} {label}"] = f"error: {exc.message}"
    return values


def run_demo(
    *,
    work_dir: Path,
    objects: Sequence[str] | None = None,
    actions: Sequence[str] | None = None,
    repeats: int = 1,
    seed: int = 0,
    server: str | None = None,
    token: str | None = None,
    store_url: str | None = None,
    files_dir: Path | None = None,
    echo: Callable[[str], None] = print,
) -> DemoReport:
    """Run the simulated lab over ``objects`` and upload everything; see the module docstring.

    Raises ValueError, before anything runs, for an unknown action, no object that is a YCB
    model, or a ``server`` without a ``token``.
    """
    from ipalm.sim.lab import ACTIONS, run_lab, timed

    names = split_names(objects) if objects else default_objects()
    wanted = split_names(actions) if actions else list(ACTIONS)
    unknown = [a for a in wanted if a not in ACTIONS]
    if unknown:
        raise ValueError(f"unknown actions {unknown}: choose among {list(ACTIONS)}")
    if not wanted:
        raise ValueError(f"no action given: choose among {list(ACTIONS)}")
    if repeats < 1:
        raise ValueError("repeats must be at least 1")
    if not names:
        raise ValueError("no object given: name YCB objects such as 025, 025_mug or mug")
    if server is not None and not token:
        raise ValueError(f"a server ({server}) needs a token: --token or $IPALM_TOKEN")
    chosen, not_models = resolve_objects(names)
    if not chosen:
        raise ValueError("no object to run: " + "; ".join(reason for _, reason in not_models))
    report = DemoReport(chosen, skipped=list(not_models))
    work_dir.mkdir(parents=True, exist_ok=True)
    with contextlib.ExitStack() as stack:
        with timed(report.seconds, "server"):
            if server is None:
                url, files = demo_store(work_dir, store_url, files_dir)
                server, token = stack.enter_context(local_server(url, files))
        echo(f"server {server}")
        client = stack.enter_context(Client(server, token, max_age=0.0))
        with timed(report.seconds, "read before"):
            ids = _object_ids(client, chosen)
            before = _snapshot(client, ids)
        # After the server and the first reads: a store or a token that does not work is
        # reported before minutes of building models.
        with timed(report.seconds, "models"):
            report.models_built = build_models(chosen, echo)
        with timed(report.seconds, "simulate"):
            # Skips are listed once, by the report (print_report), not as they happen.
            run = run_lab(
                chosen,
                wanted,
                repeats=repeats,
                seed=seed,
                out_dir=work_dir / "lab",
                echo=lambda _: None,
            )
        report.skipped += run.skipped
        report.done = dict(run.done)
        report.experiment_dirs = list(run.experiment_dirs)
        for stage, seconds in run.seconds.items():
            report.seconds[f"simulate: {stage}"] = seconds
        with timed(report.seconds, "format and upload"):
            prepared = prepare(run.experiment_dirs)
            summary = UploadSummary(list(prepared.refused))
            with Uploader(server, token, work_dir / "uploaded.jsonl") as uploader:
                summary.outcomes += uploader.upload(prepared.documents).outcomes
        report.accepted = summary.count("accepted")
        report.present = summary.count("present")
        report.rejected = summary.count("rejected")
        report.failed = summary.count("failed")
        report.rejections = summary.lines()[1:]  # each rejection or failure with its reasons
        with timed(report.seconds, "read after"):
            after = _snapshot(client, ids)
    for key in sorted(before.keys() | after.keys()):
        old, new = before.get(key, "no data"), after.get(key, "no data")
        report.changes.append(Change(key, old, new, old != new))
    return report


def print_report(report: DemoReport, echo: Callable[[str], None] = print) -> None:
    """The report as text: uploads, rejections and skips with their reasons, what moved,
    timings (and, on a run that built models, how long that took)."""
    echo(
        f"uploaded {report.accepted} measurements ({report.present} already present,"
        f" {report.rejected} rejected, {report.failed} failed) of {len(report.objects)} objects"
    )
    for line in report.rejections:
        echo(f"  {line}")
    if report.skipped:
        echo(f"skipped {len(report.skipped)}:")
    for what, reason in report.skipped:
        echo(f"  {what}: {reason}")
    moved = [c for c in report.changes if c.moved]
    echo(f"{len(moved)} priors and beliefs moved:")
    for c in moved:
        echo(f"  {c.what}: {c.before} -> {c.after}")
    total = sum(v for k, v in report.seconds.items() if not k.startswith("simulate: "))
    echo("seconds: " + ", ".join(f"{k} {v:.1f}" for k, v in report.seconds.items()))
    echo(f"total {total:.1f} s")
    if report.models_built:
        echo(
            f"({report.seconds.get('models', 0.0):.0f} s of it built {report.models_built}"
            " models, once: later runs read them from the cache)"
        )
    if report.uploaded == 0:
        echo("nothing was uploaded (the reasons are above)")
