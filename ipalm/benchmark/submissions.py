"""Submission files: parsing and per-row validation of the benchmark's CSV formats.

Continuous tasks: ``dataset,dataset_id,trial,mean,std,unit,time_s``, one row per estimate;
categorical tasks: ``dataset,dataset_id,trial,label,p,time_s``, one row per label of an
estimate. A refused row (or, for a categorical estimate, every row of it) is reported with its
line number (the header is line 1) and is not scored; the rest is.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from ipalm.benchmark.metrics import continuous_losses
from ipalm.benchmark.tasks import BenchmarkTask
from ipalm.graph.documents import MAX_MAGNITUDE
from ipalm.graph.errors import DocumentError, FieldError
from ipalm.graph.model import JsonObject
from ipalm.graph.units import UnitError, conversion_factor

CONTINUOUS_COLUMNS = ("dataset", "dataset_id", "trial", "mean", "std", "unit", "time_s")
CATEGORICAL_COLUMNS = ("dataset", "dataset_id", "trial", "label", "p", "time_s")
#: Probabilities of one estimate must sum to 1 within this (the same tolerance as uploads).
PROBABILITY_TOLERANCE = 1e-3
#: The most rows a submission file may have.
MAX_ROWS = 10_000


@dataclass(frozen=True)
class RowError:
    """A refused row: its line number, the column at fault (None: the whole row)."""

    line: int
    column: str | None
    message: str

    @property
    def path(self) -> str:
        """``line 5.std``: the field path of the problem."""
        return f"line {self.line}" + (f".{self.column}" if self.column else "")

    def to_json(self) -> JsonObject:
        """As stored and reported."""
        return {"line": self.line, "path": self.path, "message": self.message}


@dataclass
class ParsedSubmission:
    """The accepted estimates (JSON, SI units) and the refused rows of a file."""

    estimates: list[JsonObject] = field(default_factory=list)
    rejected: list[RowError] = field(default_factory=list)
    rows: int = 0


def columns(task: BenchmarkTask) -> tuple[str, ...]:
    """The header a task's submission files have."""
    if task.kind == "exploration":  # scored runs of the loop, no file of estimates
        return ()
    return CONTINUOUS_COLUMNS if task.kind == "continuous" else CATEGORICAL_COLUMNS


def _finite(text: str, column: str, line: int, errors: list[RowError]) -> float | None:
    try:
        value = float(text)
    except ValueError:
        errors.append(RowError(line, column, f"{text!r} is not a number"))
        return None
    if not math.isfinite(value):
        errors.append(RowError(line, column, f"must be a finite number, got {text!r}"))
        return None
    if abs(value) > MAX_MAGNITUDE:
        errors.append(RowError(line, column, f"must lie within ±{MAX_MAGNITUDE:g}, got {text}"))
        return None
    return value


def _metric_problem(
    task: BenchmarkTask, obj: tuple[str, str], mean: float, std: float | None
) -> str | None:
    """Why an estimate's metrics against its object's truth would not be finite (None: they
    are): a std so small beside the error that the NLL or the CRPS overflows."""
    truth = task.truth(*obj)
    if truth is None or truth.value is None:
        return None
    with np.errstate(all="ignore"):  # the overflow is what this looks for
        losses = continuous_losses(
            np.array([truth.value]),
            np.array([truth.std or 0.0]),
            np.array([mean]),
            np.array([np.nan if std is None else std]),
        )
    applies = {"mae", "se"} | ({"mre"} if truth.value != 0 else set())
    if std is not None:
        applies |= {"nll", "crps", "coverage68", "coverage95"}
    bad = sorted(k for k in applies if not np.isfinite(losses[k][0]))
    if not bad:
        return None
    return (
        f"std {std:g} is too small for this estimate's error:"
        f" its {', '.join(bad)} would not be finite"
    )


def _optional_time(text: str, line: int, errors: list[RowError]) -> float | None:
    if not text.strip():
        return None
    value = _finite(text, "time_s", line, errors)
    if value is not None and value < 0:
        errors.append(RowError(line, "time_s", f"must not be negative, got {value:g}"))
        return None
    return value


def _trial(text: str, line: int, errors: list[RowError]) -> int | None:
    try:
        value = int(text)
    except ValueError:
        errors.append(RowError(line, "trial", f"must be a whole number >= 0, got {text!r}"))
        return None
    if value < 0:
        errors.append(RowError(line, "trial", f"must be a whole number >= 0, got {value}"))
        return None
    return value


def _object(
    task: BenchmarkTask, row: Mapping[str, str], line: int, errors: list[RowError]
) -> tuple[str, str] | None:
    dataset, dataset_id = row["dataset"].strip(), row["dataset_id"].strip()
    if not dataset or not dataset_id:
        column = "dataset" if not dataset else "dataset_id"
        errors.append(RowError(line, column, "must not be empty"))
        return None
    if task.truth(dataset, dataset_id) is None:
        errors.append(
            RowError(
                line,
                "dataset_id",
                f"unknown object ({dataset}, {dataset_id}): not an object of task {task.name}",
            )
        )
        return None
    return dataset, dataset_id


def _rows(text: str, task: BenchmarkTask) -> list[tuple[int, dict[str, str]]]:
    """The data rows with their line numbers; DocumentError for a wrong header."""
    reader = csv.reader(io.StringIO(text.lstrip("\ufeff")))
    try:
        header = next(reader)
    except StopIteration:
        raise DocumentError([FieldError("file", "the file is empty")]) from None
    except csv.Error as exc:
        raise DocumentError([FieldError("file", f"line 1: {exc}")]) from None
    want = columns(task)
    names = tuple(h.strip().lower() for h in header)
    if names != want:
        raise DocumentError(
            [
                FieldError(
                    "file",
                    f"line 1: the header must be {','.join(want)} (task {task.name} is"
                    f" {task.kind}), got {','.join(names)}",
                )
            ]
        )
    out: list[tuple[int, dict[str, str]]] = []
    start = 2
    try:
        for values in reader:
            line = start
            start = reader.line_num + 1
            if not values or all(not v.strip() for v in values):
                continue
            if len(values) != len(want):
                out.append((line, {"__width__": str(len(values))}))
                continue
            out.append((line, dict(zip(want, values, strict=True))))
            if len(out) > MAX_ROWS:
                raise DocumentError(
                    [FieldError("file", f"more than {MAX_ROWS} rows: split the submission")]
                )
    except csv.Error as exc:
        raise DocumentError([FieldError("file", f"line {start}: {exc}")]) from None
    return out


def parse_submission(
    text: str, task: BenchmarkTask, aliases: Mapping[str, str] | None = None
) -> ParsedSubmission:
    """Parse and validate a submission file for ``task``.

    ``aliases`` maps other names of labels onto the graph's (``plastic`` for a material
    alias, say) for categorical tasks. DocumentError (path ``file``) when the file as a whole
    is unusable: empty, the wrong header, not CSV; every other problem refuses its row only.
    """
    rows = _rows(text, task)
    if task.kind == "continuous":
        parsed = _continuous(rows, task)
    else:
        parsed = _categorical(rows, task, aliases or {})
    parsed.rows = len(rows)
    parsed.rejected.sort(key=lambda e: (e.line, e.column or ""))
    return parsed


def _width_error(row: Mapping[str, str], line: int, want: int) -> RowError | None:
    if "__width__" in row:
        return RowError(line, None, f"has {row['__width__']} fields, the header {want}")
    return None


def _continuous(rows: list[tuple[int, dict[str, str]]], task: BenchmarkTask) -> ParsedSubmission:
    out = ParsedSubmission()
    seen: dict[tuple[str, str, int], int] = {}
    canonical = task.unit or ""
    for line, row in rows:
        width = _width_error(row, line, len(CONTINUOUS_COLUMNS))
        if width is not None:
            out.rejected.append(width)
            continue
        errors: list[RowError] = []
        obj = _object(task, row, line, errors)
        trial = _trial(row["trial"], line, errors)
        mean = _finite(row["mean"], "mean", line, errors)
        std: float | None = None
        if row["std"].strip():
            std = _finite(row["std"], "std", line, errors)
            if std is not None and std < 0:
                errors.append(RowError(line, "std", f"must not be negative, got {std:g}"))
            elif std == 0:
                errors.append(
                    RowError(line, "std", "must be positive; leave it empty for a point estimate")
                )
        unit = row["unit"].strip() or canonical
        factor = 1.0
        try:
            factor = conversion_factor(unit, canonical)
        except UnitError as exc:
            errors.append(RowError(line, "unit", f"{exc} (task {task.name} is in {canonical})"))
        time_s = _optional_time(row["time_s"], line, errors)
        if obj is not None and trial is not None and not errors:
            key = (*obj, trial)
            if key in seen:
                errors.append(
                    RowError(
                        line,
                        "trial",
                        f"a second estimate of ({obj[0]}, {obj[1]}) trial {trial}"
                        f" (the first is on line {seen[key]})",
                    )
                )
            else:
                seen[key] = line
        if mean is not None and not errors:
            if abs(mean * factor) > MAX_MAGNITUDE or abs((std or 0.0) * factor) > MAX_MAGNITUDE:
                errors.append(
                    RowError(line, "unit", f"in {canonical} the values exceed ±{MAX_MAGNITUDE:g}")
                )
            elif obj is not None and (
                problem := _metric_problem(
                    task, obj, mean * factor, None if std is None else std * factor
                )
            ):
                errors.append(RowError(line, "std", problem))
        if errors or obj is None or trial is None or mean is None:
            out.rejected.extend(errors)
            continue
        out.estimates.append(
            {
                "dataset": obj[0],
                "dataset_id": obj[1],
                "trial": trial,
                "mean": mean * factor,
                "std": None if std is None else std * factor,
                "time_s": time_s,
                "line": line,
            }
        )
    return out


@dataclass
class _Group:
    lines: list[int] = field(default_factory=list)
    probabilities: dict[str, float] = field(default_factory=dict)
    times: set[float | None] = field(default_factory=set)
    errors: list[RowError] = field(default_factory=list)


def _categorical(
    rows: list[tuple[int, dict[str, str]]], task: BenchmarkTask, aliases: Mapping[str, str]
) -> ParsedSubmission:
    out = ParsedSubmission()
    groups: dict[tuple[str, str, int], _Group] = {}
    for line, row in rows:
        width = _width_error(row, line, len(CATEGORICAL_COLUMNS))
        if width is not None:
            out.rejected.append(width)
            continue
        errors: list[RowError] = []
        obj = _object(task, row, line, errors)
        trial = _trial(row["trial"], line, errors)
        label = row["label"].strip()
        if not label:
            errors.append(RowError(line, "label", "must not be empty"))
        p = _finite(row["p"], "p", line, errors)
        if p is not None and not 0.0 <= p <= 1.0:
            errors.append(RowError(line, "p", f"must lie in [0, 1], got {p:g}"))
        time_s = _optional_time(row["time_s"], line, errors)
        if obj is None or trial is None:
            out.rejected.extend(errors)
            continue
        group = groups.setdefault((*obj, trial), _Group())
        group.lines.append(line)
        group.errors.extend(errors)
        if errors or p is None:
            continue
        name = aliases.get(label, label)
        if name in group.probabilities:
            group.errors.append(
                RowError(line, "label", f"{label!r} is a second row of label {name!r}")
            )
        group.probabilities[name] = group.probabilities.get(name, 0.0) + p
        group.times.add(time_s)
    for (dataset, dataset_id, trial), group in groups.items():
        what = f"({dataset}, {dataset_id}) trial {trial}"
        if group.errors:
            out.rejected.extend(group.errors)
            out.rejected.extend(
                RowError(line, None, f"refused with the other rows of {what}")
                for line in group.lines
                if line not in {e.line for e in group.errors}
            )
            continue
        total = sum(group.probabilities.values())
        if abs(total - 1.0) > PROBABILITY_TOLERANCE:
            out.rejected.extend(
                RowError(
                    line,
                    "p",
                    f"the probabilities of {what} (lines {', '.join(map(str, group.lines))})"
                    f" sum to {total:.6g}, not 1 ± {PROBABILITY_TOLERANCE:g}",
                )
                for line in group.lines
            )
            continue
        if len(group.times) > 1:
            out.rejected.extend(
                RowError(line, "time_s", f"the rows of {what} give different times")
                for line in group.lines
            )
            continue
        out.estimates.append(
            {
                "dataset": dataset,
                "dataset_id": dataset_id,
                "trial": trial,
                "probabilities": {k: v / total for k, v in sorted(group.probabilities.items())},
                "time_s": next(iter(group.times)),
                "lines": group.lines,
            }
        )
    return out


def to_csv(task: BenchmarkTask, estimates: list[JsonObject]) -> str:
    """Estimates (as ``parse_submission`` returns them) back as a submission file."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(columns(task))
    for e in estimates:
        time_s = "" if e.get("time_s") is None else repr(e["time_s"])
        if task.kind == "continuous":
            std = "" if e.get("std") is None else repr(e["std"])
            writer.writerow(
                [e["dataset"], e["dataset_id"], e["trial"], repr(e["mean"]), std, task.unit, time_s]
            )
        else:
            for label, p in e["probabilities"].items():
                writer.writerow([e["dataset"], e["dataset_id"], e["trial"], label, repr(p), time_s])
    return buffer.getvalue()


def scaled_truth_csv(
    task: BenchmarkTask, scale: float, rel_std: float, objects: int | None = None
) -> str:
    """A synthetic submission file of a continuous task, for demos, tests and benchmarks: the
    true value of each of the first ``objects`` objects (all by default) times ``scale``, with
    a std of ``rel_std`` of that value and 0.5 s per estimate. Objects without a value are left
    out."""
    if task.kind != "continuous":
        raise ValueError(f"task {task.name!r} is {task.kind}: scaled values need a continuous one")
    estimates: list[JsonObject] = [
        {
            "dataset": o.dataset,
            "dataset_id": o.dataset_id,
            "trial": 0,
            "mean": o.value * scale,
            "std": o.value * rel_std,
            "time_s": 0.5,
        }
        for o in task.objects[:objects]
        if o.value is not None
    ]
    return to_csv(task, estimates)
