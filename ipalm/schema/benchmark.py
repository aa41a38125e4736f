"""GraphQL types and resolvers of the benchmark: ``benchmarkTasks``, ``leaderboard`` and the
``submitBenchmark`` mutation (a CSV file as a multipart upload, or its text)."""

from __future__ import annotations

from typing import cast

import strawberry
from strawberry.file_uploads import Upload

from ipalm.benchmark import leaderboard as lb
from ipalm.benchmark.metrics import DEFAULT_METRIC, metric_infos
from ipalm.benchmark.service import submit_file
from ipalm.benchmark.submissions import columns
from ipalm.benchmark.tasks import MODALITIES, BenchmarkTask
from ipalm.graph import model as m
from ipalm.graph.errors import DocumentError, FieldError, NotFound, PayloadTooLarge
from ipalm.graph.store import GraphStore
from ipalm.graph.storecalls import store_call
from ipalm.schema.errors import Forbidden
from ipalm.schema.ids import given_id, to_global_id
from ipalm.schema.scalars import JSONObject
from ipalm.schema.types import Ctx, Setup, setup_type
from ipalm.schema.uploads import expect_upload

#: The largest submission file accepted (bytes).
MAX_SUBMISSION_BYTES = 32 * 1024 * 1024


@strawberry.type(description="A metric of a task: its key and direction.")
class BenchmarkMetric:
    """A metric."""

    key: str
    lower_is_better: bool
    description: str


@strawberry.type(description="An input modality entries are grouped by.")
class Modality:
    """A modality."""

    key: str
    description: str


@strawberry.type(
    name="BenchmarkTask",
    description="A benchmark task: a property of a set of objects with ground truth.",
)
class BenchmarkTask_:
    """A task."""

    name: str
    property: str
    kind: str = strawberry.field(description="continuous or categorical.")
    unit: str | None = strawberry.field(description="The SI unit estimates are scored in.")
    element: str | None = strawberry.field(description="The element of a multi-element property.")
    description: str
    ground_truth_source: str
    object_count: int
    labels: list[str] = strawberry.field(description="The true labels of a categorical task.")
    columns: list[str] = strawberry.field(description="The header of its submission files.")
    metrics: list[BenchmarkMetric]
    default_metric: str
    modalities: list[Modality]


def task_type(task: BenchmarkTask) -> BenchmarkTask_:
    """The GraphQL type of a task."""
    return BenchmarkTask_(
        name=task.name,
        property=task.property,
        kind=task.kind,
        unit=task.unit,
        element=task.element,
        description=task.description,
        ground_truth_source=task.ground_truth_source,
        object_count=len(task.objects),
        labels=list(task.labels()),
        columns=list(columns(task)),
        metrics=[
            BenchmarkMetric(key=i.key, lower_is_better=i.lower_is_better, description=i.description)
            for i in metric_infos(task.kind)
        ],
        default_metric=DEFAULT_METRIC[task.kind],
        modalities=[Modality(key=k, description=d) for k, d in MODALITIES],
    )


@strawberry.type(description="A refused row of a submission file.")
class RowProblem:
    """A refused row."""

    line: int
    path: str = strawberry.field(description="line N.column")
    message: str


@strawberry.type(description="A scored submission on a leaderboard.")
class LeaderboardEntry:
    """An entry."""

    rank: int = strawberry.field(
        description="1 is best; equal values share a rank; 0: unranked (no value of the metric,"
        " or fewer than half of the task's objects estimated)."
    )
    setup: str
    algorithm: str = strawberry.field(description="The algorithm's URL.")
    version: str | None
    modality: str
    baseline: bool
    source: str = strawberry.field(description="file, graph (derived) or baseline.")
    n: int = strawberry.field(description="Estimates scored.")
    rejected: int = strawberry.field(description="Rows of the submission refused.")
    missing: int = strawberry.field(description="Objects of the task without an estimate.")
    covered: int = strawberry.field(description="Objects of the task the entry estimated itself.")
    filled_by_baseline: int = strawberry.field(
        description="Objects of the task scored with the baseline's estimate (the entry is"
        " scored on the whole task); an entry covering less than half of it is unranked."
    )
    point_only: int = strawberry.field(description="Estimates without a std (point metrics).")
    mae: float | None
    rmse: float | None
    mre: float | None
    nll: float | None
    crps: float | None
    coverage68: float | None
    coverage95: float | None
    accuracy: float | None
    log_loss: float | None
    brier: float | None
    ece: float | None
    time_per_estimate: float | None
    ci: JSONObject = strawberry.field(description="95 % bootstrap intervals, by metric.")
    metrics: JSONObject = strawberry.field(
        description="Every metric of the task's kind by key (its task's metrics list names"
        " them; an exploration task's are only here), null where undefined."
    )
    row_problems: list[RowProblem]
    _record: strawberry.Private[m.SubmissionRecord]

    @strawberry.field(description="The submission's global ID.")
    def id(self) -> strawberry.ID:
        """The submission's ID."""
        return strawberry.ID(to_global_id("Submission", self._record.id))

    @strawberry.field(description="The graph's setup, when the entry is linked to one.")
    async def setup_node(self, info: Ctx) -> Setup | None:
        """The linked Setup."""
        if self._record.setup_id is None:
            return None
        record = await info.context.loaders.setups.load(self._record.setup_id)
        return setup_type(record) if record else None


def entry_type(entry: lb.Entry) -> LeaderboardEntry:
    """The GraphQL type of a ranked submission."""
    s = entry.submission
    score = s.score

    def f(key: str) -> float | None:
        return lb.finite_metric(score.get(key))

    return LeaderboardEntry(
        rank=entry.rank,
        setup=s.setup,
        algorithm=s.algorithm,
        version=s.version,
        modality=s.modality,
        baseline=s.baseline,
        source=s.source,
        n=int(score.get("n", 0)),
        rejected=int(score.get("rejected", 0)),
        missing=int(score.get("missing", 0)),
        covered=int(score.get("objects", 0)),
        filled_by_baseline=int(score.get("filled_by_baseline") or 0),
        point_only=int(score.get("point_only", 0)),
        mae=f("mae"),
        rmse=f("rmse"),
        mre=f("mre"),
        nll=f("nll"),
        crps=f("crps"),
        coverage68=f("coverage68"),
        coverage95=f("coverage95"),
        accuracy=f("accuracy"),
        log_loss=f("log_loss"),
        brier=f("brier"),
        ece=f("ece"),
        time_per_estimate=f("time_per_estimate"),
        ci=cast(JSONObject, score.get("ci") or {}),
        metrics=cast(
            JSONObject,
            {i.key: f(i.key) for i in metric_infos(str(score.get("kind", "continuous")))},
        ),
        row_problems=[
            RowProblem(line=int(r["line"]), path=str(r["path"]), message=str(r["message"]))
            for r in s.rejected
        ],
        _record=s,
    )


@strawberry.type(description="The entries of one modality and setup.")
class LeaderboardGroup:
    """A group."""

    modality: str
    setup: str
    entries: list[LeaderboardEntry]


@strawberry.type(description="A task's entries ordered by a metric, and grouped.")
class Leaderboard:
    """A leaderboard."""

    task: BenchmarkTask_
    modality: str | None
    order_by: str
    lower_is_better: bool
    entries: list[LeaderboardEntry]
    groups: list[LeaderboardGroup]


def _leaderboard(
    store: GraphStore, task: str, modality: str | None, order_by: str | None
) -> Leaderboard:
    """The ``leaderboard`` query's answer, read from the store (uncached)."""
    return leaderboard_type(lb.board(store, task, modality, order_by))


def leaderboard_type(board: lb.Board) -> Leaderboard:
    """The GraphQL type of a leaderboard."""
    return Leaderboard(
        task=task_type(board.task),
        modality=board.modality,
        order_by=board.info.key,
        lower_is_better=board.info.lower_is_better,
        entries=[entry_type(e) for e in board.entries],
        groups=[
            LeaderboardGroup(
                modality=g.modality, setup=g.setup, entries=[entry_type(e) for e in g.entries]
            )
            for g in board.groups
        ],
    )


async def resolve_leaderboard(
    info: Ctx, task: str, modality: str | None, order_by: str | None
) -> Leaderboard:
    """The ``leaderboard`` query, from the leaderboards' cache when nothing changed."""
    boards = info.context.boards
    if boards is None:
        return await store_call(
            info.context.store, _leaderboard, info.context.store, task, modality, order_by
        )
    key = ("graphql", task, modality, order_by)
    hit = boards.peek(key)
    if isinstance(hit, Leaderboard):
        return hit
    return await store_call(
        info.context.store,
        boards.get,
        key,
        lambda: leaderboard_type(boards.board(task, modality, order_by)),
    )


async def resolve_benchmark_tasks(info: Ctx) -> list[BenchmarkTask_]:
    """The ``benchmarkTasks`` query."""
    records = await store_call(info.context.store, info.context.store.benchmark_tasks)
    return [task_type(BenchmarkTask.from_record(r)) for r in records]


@strawberry.type(description="A stored submission and the rows it refused.")
class SubmitBenchmarkPayload:
    """The result of submitBenchmark."""

    created: bool = strawberry.field(description="False when the same file was submitted before.")
    accepted: int = strawberry.field(description="Estimates scored.")
    entry: LeaderboardEntry
    errors: list[RowProblem]


async def resolve_submit_benchmark(
    info: Ctx,
    task: str,
    setup: str,
    algorithm: str,
    modality: str,
    version: str | None,
    file: Upload | None,
    csv: str | None,
) -> SubmitBenchmarkPayload:
    """The ``submitBenchmark`` mutation: exactly one of ``file`` and ``csv``."""
    user = info.context.require_user()
    if (file is None) == (csv is None):
        raise DocumentError([FieldError("file", "give exactly one of file and csv")])
    if file is not None:
        data = await expect_upload(file, "file").read(MAX_SUBMISSION_BYTES + 1)
        if len(data) > MAX_SUBMISSION_BYTES:
            raise PayloadTooLarge(f"file: larger than the limit of {MAX_SUBMISSION_BYTES} bytes")
        try:
            text = data.decode("utf-8")
        except UnicodeDecodeError:
            raise DocumentError([FieldError("file", "is not UTF-8 text")]) from None
    else:
        text = cast(str, csv)
        if len(text.encode()) > MAX_SUBMISSION_BYTES:
            raise PayloadTooLarge(f"csv: larger than the limit of {MAX_SUBMISSION_BYTES} bytes")
    result = await store_call(
        info.context.store,
        lambda: submit_file(
            info.context.store,
            task=task,
            setup=setup,
            algorithm=algorithm,
            modality=modality,
            text=text,
            owner=user.username,
            version=version,
        ),
    )
    rejected = [
        RowProblem(line=int(r["line"]), path=str(r["path"]), message=str(r["message"]))
        for r in result.submission.rejected
    ]
    return SubmitBenchmarkPayload(
        created=result.created,
        accepted=int(result.submission.score.get("n", 0)),
        entry=entry_type(lb.Entry(0, result.submission)),
        errors=rejected,
    )


@strawberry.type(description="The outcome of withdrawSubmission.")
class WithdrawSubmissionPayload:
    """A withdrawn submission: it left every leaderboard."""

    id: strawberry.ID
    withdrawn: bool = strawberry.field(description="False when it was already gone.")


async def resolve_withdraw_submission(info: Ctx, id: strawberry.ID) -> WithdrawSubmissionPayload:
    """The ``withdrawSubmission`` mutation: the submitter or an admin deletes a submission
    with its score (FORBIDDEN for anyone else, NOT_FOUND for an unknown one)."""
    info.context.require_user()
    raw = given_id(id, "Submission")
    store = info.context.store
    record = await store_call(store, store.submission, raw)
    if record is None:
        raise NotFound("no such submission")
    if not info.context.may_change(record.owner):
        raise Forbidden("only the submitter or an admin may withdraw a submission")
    withdrawn = await store_call(store, store.delete_submission, raw)
    return WithdrawSubmissionPayload(id=id, withdrawn=withdrawn)
