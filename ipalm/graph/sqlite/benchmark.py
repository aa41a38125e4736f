"""The SQLite backend's benchmark tasks and submissions."""

from __future__ import annotations

import json
from dataclasses import replace
from datetime import datetime
from typing import Any

from ipalm.graph.errors import NotFound
from ipalm.graph.model import (
    BenchmarkTaskRecord,
    SubmissionRecord,
)
from ipalm.graph.normalize import canonical_json
from ipalm.graph.sqlite.connection import SQLiteConnection
from ipalm.graph.timestamps import format_time, parse_time, utc_now


class SQLiteBenchmark(SQLiteConnection):
    """Benchmark tasks and submissions."""

    def put_benchmark_task(self, task: BenchmarkTaskRecord) -> bool:
        """Store a task unless one of that name exists."""
        with self._write() as conn:
            self.round_trips += 1
            cursor = conn.execute(
                "INSERT OR IGNORE INTO benchmark_tasks VALUES (?, ?, ?, ?, ?)",
                (
                    task.name,
                    task.property,
                    task.kind,
                    canonical_json(task.body),
                    format_time(task.created),
                ),
            )
            if cursor.rowcount > 0:
                conn.execute("UPDATE benchmark_version SET n = n + 1")
            return cursor.rowcount > 0

    def benchmark_tasks(self) -> list[BenchmarkTaskRecord]:
        """Every task, by name."""
        return [
            BenchmarkTaskRecord(r[0], r[1], r[2], json.loads(r[3]), parse_time(r[4]))
            for r in self._q(
                "SELECT name, property, kind, body, created FROM benchmark_tasks ORDER BY name"
            )
        ]

    def benchmark_task(self, name: str) -> BenchmarkTaskRecord | None:
        """The task of that name, if any (one query of that row only)."""
        rows = self._q(
            "SELECT name, property, kind, body, created FROM benchmark_tasks WHERE name = ?",
            (name,),
        )
        if not rows:
            return None
        r = rows[0]
        return BenchmarkTaskRecord(r[0], r[1], r[2], json.loads(r[3]), parse_time(r[4]))

    def benchmark_task_created(self, name: str) -> datetime | None:
        """When the task was stored (its definition not read)."""
        rows = self._q("SELECT created FROM benchmark_tasks WHERE name = ?", (name,))
        return parse_time(rows[0][0]) if rows else None

    def benchmark_version(self) -> int:
        """The counter of changes to the leaderboards."""
        return int(self._q("SELECT n FROM benchmark_version")[0][0])

    _SUBMISSION_SELECT = (
        "SELECT s.id, s.key, s.task, s.setup, s.setup_id, s.algorithm, s.version, s.modality,"
        " s.baseline, s.source, u.username, s.created, s.rejected, c.metrics, {estimates}"
        " FROM submissions s JOIN scores c ON c.submission_id = s.id"
        " LEFT JOIN users u ON u.id = s.owner_id"
    )

    @staticmethod
    def _submission_record(r: Any) -> SubmissionRecord:
        return SubmissionRecord(
            id=r[0],
            key=r[1],
            task=r[2],
            setup=r[3],
            setup_id=r[4],
            algorithm=r[5],
            version=r[6],
            modality=r[7],
            baseline=bool(r[8]),
            source=r[9],
            owner=r[10],
            created=parse_time(r[11]),
            rejected=tuple(json.loads(r[12])),
            score=json.loads(r[13]),
            estimates=None if r[14] is None else tuple(json.loads(r[14])),
        )

    def write_submission(self, submission: SubmissionRecord) -> tuple[SubmissionRecord, bool]:
        """Insert the submission and its score in one transaction (idempotent by key)."""
        select = self._SUBMISSION_SELECT.format(estimates="NULL")
        with self._write() as conn:
            existing = self._q(f"{select} WHERE s.key = ?", (submission.key,))
            if existing:
                return self._submission_record(existing[0]), False
            if not self._q("SELECT 1 FROM benchmark_tasks WHERE name = ?", (submission.task,)):
                raise NotFound(f"no benchmark task {submission.task!r}")
            owner_id = self._user_id(submission.owner)
            setup_id = submission.setup_id
            if setup_id is not None and not self._q(
                "SELECT 1 FROM setups WHERE id = ?", (setup_id,)
            ):
                setup_id = None
            self.round_trips += 2
            conn.execute(
                "INSERT INTO submissions VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (
                    submission.id,
                    submission.key,
                    submission.task,
                    submission.setup,
                    setup_id,
                    submission.algorithm,
                    submission.version,
                    submission.modality,
                    int(submission.baseline),
                    submission.source,
                    owner_id,
                    canonical_json(list(submission.rejected)),
                    canonical_json(list(submission.estimates or ())),
                    format_time(submission.created),
                ),
            )
            conn.execute(
                "INSERT INTO scores VALUES (?, ?, ?)",
                (submission.id, canonical_json(submission.score), format_time(utc_now())),
            )
            conn.execute("UPDATE benchmark_version SET n = n + 1")
        return replace(submission, setup_id=setup_id), True

    def submissions(
        self,
        task: str,
        modality: str | None = None,
        with_estimates: bool = False,
        baselines_only: bool = False,
    ) -> list[SubmissionRecord]:
        """A task's submissions, oldest first (one query)."""
        select = self._SUBMISSION_SELECT.format(
            estimates="s.estimates" if with_estimates else "NULL"
        )
        clauses, params = ["s.task = ?"], [task]
        if modality is not None:
            clauses.append("s.modality = ?")
            params.append(modality)
        if baselines_only:
            clauses.append("s.baseline = 1")
        rows = self._q(f"{select} WHERE {' AND '.join(clauses)} ORDER BY s.created, s.id", params)
        return [self._submission_record(r) for r in rows]

    def submission(self, submission_id: str) -> SubmissionRecord | None:
        """The submission of that id, without its estimates (one query)."""
        select = self._SUBMISSION_SELECT.format(estimates="NULL")
        rows = self._q(f"{select} WHERE s.id = ?", (submission_id,))
        return self._submission_record(rows[0]) if rows else None

    def delete_submission(self, submission_id: str) -> bool:
        """Delete the submission and its score; bump the leaderboards' counter."""
        with self._write() as conn:
            self.round_trips += 2
            conn.execute("DELETE FROM scores WHERE submission_id = ?", (submission_id,))
            deleted = conn.execute("DELETE FROM submissions WHERE id = ?", (submission_id,))
            if deleted.rowcount == 0:
                return False
            conn.execute("UPDATE benchmark_version SET n = n + 1")
            return True
