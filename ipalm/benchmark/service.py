"""Submitting to the benchmark: validate, score and store one submission atomically."""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass
from urllib.parse import urlsplit

from ipalm.benchmark.scoring import score
from ipalm.benchmark.submissions import ParsedSubmission, parse_submission
from ipalm.benchmark.tasks import BenchmarkTask, task_and_modality
from ipalm.graph.algorithms import is_invented, is_own_form, own_path
from ipalm.graph.errors import DocumentError, FieldError
from ipalm.graph.model import JsonObject, LabelKind, SubmissionRecord
from ipalm.graph.normalize import canonical_json
from ipalm.graph.store import GraphStore
from ipalm.graph.timestamps import new_id, utc_now


@dataclass(frozen=True)
class SubmitResult:
    """A stored submission, whether it is new, and the rows it refused."""

    submission: SubmissionRecord
    created: bool
    parsed: ParsedSubmission | None


#: The longest setup name and version (a document's Name) and algorithm URL (an Algorithm's
#: repository) a submission may give.
MAX_NAME_LENGTH = 200
MAX_URL_LENGTH = 500
#: The most refused rows a submission stores and reports one by one (the rest are counted).
MAX_STORED_PROBLEMS = 100


def _text(value: str | None, path: str, errors: list[FieldError], limit: int) -> str:
    if value is None or not value.strip():
        errors.append(FieldError(path, "must not be empty"))
        return ""
    if len(value.strip()) > limit:
        errors.append(FieldError(path, f"must have at most {limit} characters"))
        return ""
    return value.strip()


def _url(value: str | None, path: str, errors: list[FieldError]) -> str:
    text = _text(value, path, errors, MAX_URL_LENGTH)
    if not text:
        return ""
    if is_own_form(text):  # ipalm's own code, by its package URL (ipalm.graph.algorithms)
        return text
    parts = urlsplit(text)
    if parts.scheme.lower() not in ("http", "https") or not parts.netloc:
        errors.append(
            FieldError(
                path,
                "must be an http:// or https:// URL (or ipalm's own code as"
                " pkg:pypi/ipalm@VERSION#PATH)",
            )
        )
        return ""
    if any(c.isspace() or not c.isprintable() for c in text):
        errors.append(FieldError(path, "must not contain spaces or control characters"))
        return ""
    return text


def stored_problems(rejected: Sequence[JsonObject]) -> list[JsonObject]:
    """The refused rows a submission keeps: the first ``MAX_STORED_PROBLEMS``, then one line
    counting the others."""
    if len(rejected) <= MAX_STORED_PROBLEMS:
        return list(rejected)
    more = len(rejected) - MAX_STORED_PROBLEMS
    return [
        *rejected[:MAX_STORED_PROBLEMS],
        {"line": 0, "path": "file", "message": f"{more} more refused rows are not listed"},
    ]


def label_aliases(store: GraphStore, task: BenchmarkTask) -> dict[str, str]:
    """The alias table of a categorical task's labels (category or material)."""
    if task.property not in ("category", "material"):
        return {}
    kind: LabelKind = "category" if task.property == "category" else "material"
    return store.label_aliases(kind)


def submit_estimates(
    store: GraphStore,
    task: BenchmarkTask,
    estimates: Sequence[JsonObject],
    *,
    setup: str,
    algorithm: str,
    version: str | None,
    modality: str,
    owner: str | None,
    source: str,
    key: str,
    baseline: bool = False,
    setup_id: str | None = None,
    rejected: Sequence[JsonObject] = (),
) -> tuple[SubmissionRecord, bool]:
    """Score already validated estimates and store them (idempotent by ``key``).

    An entry other than a baseline is scored on the whole task: each task object it did not
    estimate is scored with the task's baseline estimate of it (``filled_by_baseline`` counts
    them, ``own`` holds the metrics of its own estimates alone); ``objects`` and ``missing``
    keep what the entry itself covers.
    """
    own = score(task, estimates, rejected=len(rejected))
    total = dict(own)
    if not baseline:
        filled, fill_count = filled_by_baseline(store, task, estimates)
        if fill_count:
            total = score(task, filled, rejected=len(rejected))
            for count in ("n", "objects", "missing", "point_only", "time_per_estimate"):
                total[count] = own.get(count)
        total["filled_by_baseline"] = fill_count
        total["own"] = {k: v for k, v in own.items() if k not in ("ci", "kind")}
    _supersede_invented(store, task, key, algorithm)
    record = SubmissionRecord(
        id=new_id(),
        key=key,
        task=task.name,
        setup=setup,
        setup_id=setup_id,
        algorithm=algorithm,
        version=version,
        modality=modality,
        baseline=baseline,
        source=source,
        owner=owner,
        created=utc_now(),
        rejected=tuple(stored_problems(rejected)),
        score=total,
        estimates=tuple(estimates),
    )
    return store.write_submission(record)


def _supersede_invented(store: GraphStore, task: BenchmarkTask, key: str, algorithm: str) -> None:
    """Delete the entry stored under ``key`` when it names the same code of ipalm's by an
    invented address (an older release's): the entry is stored again with ``algorithm``."""
    path = own_path(algorithm)
    if path is None:
        return
    for old in store.submissions(task.name):
        if old.key == key and is_invented(old.algorithm) and own_path(old.algorithm) == path:
            store.delete_submission(old.id)


def filled_by_baseline(
    store: GraphStore, task: BenchmarkTask, estimates: Sequence[JsonObject]
) -> tuple[list[JsonObject], int]:
    """``estimates`` and, for each task object they leave out, the estimates of the task's
    newest baseline entry of it; with how many objects were filled (0 without a baseline)."""
    covered = {(e["dataset"], e["dataset_id"]) for e in estimates}
    baselines = store.submissions(task.name, with_estimates=True, baselines_only=True)
    if not baselines:
        return list(estimates), 0
    fill = [
        e for e in baselines[-1].estimates or () if (e["dataset"], e["dataset_id"]) not in covered
    ]
    return [*estimates, *fill], len({(e["dataset"], e["dataset_id"]) for e in fill})


def submit_file(
    store: GraphStore,
    *,
    task: str,
    setup: str,
    algorithm: str,
    modality: str,
    text: str,
    owner: str,
    version: str | None = None,
    setup_id: str | None = None,
) -> SubmitResult:
    """Validate a CSV submission, score it and store it in one transaction.

    DocumentError (nothing stored) for an unknown task or modality, an empty setup or
    algorithm, a file that is not a submission of the task, or one whose every row is refused
    (each with its path ``file.line N.column``). Otherwise refused rows are stored and counted
    and the rest is scored. Submitting the same file with the same details again returns the
    stored submission.
    """
    errors: list[FieldError] = []
    setup = _text(setup, "setup", errors, MAX_NAME_LENGTH)
    algorithm = _url(algorithm, "algorithm", errors)
    if version is not None:
        version = _text(version, "version", errors, MAX_NAME_LENGTH) or None
    the_task, modality = task_and_modality(store, task, modality, errors)
    if the_task.kind == "exploration":
        raise DocumentError(
            [
                FieldError(
                    "task",
                    f"{task!r} is an exploration task: its entries are scored runs of the"
                    " exploration loop (bench/explore.py), not files of estimates",
                )
            ]
        )
    parsed = parse_submission(text, the_task, label_aliases(store, the_task))
    if not parsed.estimates:
        problems = [FieldError(f"file.{e.path}", e.message) for e in parsed.rejected]
        raise DocumentError(problems or [FieldError("file", "the file has no estimates")])
    digest = hashlib.sha256(
        canonical_json([task, setup, algorithm, version, modality, owner, text]).encode()
    ).hexdigest()
    record, created = submit_estimates(
        store,
        the_task,
        parsed.estimates,
        setup=setup,
        algorithm=algorithm,
        version=version,
        modality=modality,
        owner=owner,
        source="file",
        key=f"file:{digest}",
        setup_id=setup_id,
        rejected=[e.to_json() for e in parsed.rejected],
    )
    return SubmitResult(record, created, parsed)
