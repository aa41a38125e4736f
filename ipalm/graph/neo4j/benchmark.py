"""The Neo4j backend's benchmark tasks and submissions."""

from __future__ import annotations

import json
from dataclasses import replace
from datetime import datetime

import neo4j
from neo4j import ManagedTransaction

from ipalm.graph.errors import NotFound
from ipalm.graph.model import (
    BenchmarkTaskRecord,
    SubmissionRecord,
)
from ipalm.graph.neo4j.connection import Neo4jConnection
from ipalm.graph.normalize import canonical_json
from ipalm.graph.timestamps import format_time, parse_time, utc_now


class Neo4jBenchmark(Neo4jConnection):
    """Benchmark tasks and submissions."""

    def put_benchmark_task(self, task: BenchmarkTaskRecord) -> bool:
        """Store a task unless one of that name exists."""
        rows = self._write(
            lambda tx: self._run(
                tx,
                "MERGE (t:BenchmarkTask {name: $name}) ON CREATE SET t.property = $property,"
                " t.kind = $kind, t.body = $body, t.created = $created, t.new = true"
                " WITH t, coalesce(t.new, false) AS created REMOVE t.new"
                " FOREACH (x IN CASE WHEN created THEN [1] ELSE [] END |"
                " MERGE (v:BenchmarkVersion {id: 1}) ON CREATE SET v.n = 0 SET v.n = v.n + 1)"
                " RETURN created",
                name=task.name,
                property=task.property,
                kind=task.kind,
                body=canonical_json(task.body),
                created=format_time(task.created),
            )
        )
        return bool(rows[0]["created"])

    def benchmark_tasks(self) -> list[BenchmarkTaskRecord]:
        """Every task, by name."""
        return [
            BenchmarkTaskRecord(
                r["name"], r["property"], r["kind"], json.loads(r["body"]), parse_time(r["created"])
            )
            for r in self._query(
                "MATCH (t:BenchmarkTask) RETURN t.name AS name, t.property AS property,"
                " t.kind AS kind, t.body AS body, t.created AS created ORDER BY name"
            )
        ]

    def benchmark_task(self, name: str) -> BenchmarkTaskRecord | None:
        """The task of that name, if any (one query of that node only)."""
        rows = self._query(
            "MATCH (t:BenchmarkTask {name: $name}) RETURN t.name AS name, t.property AS property,"
            " t.kind AS kind, t.body AS body, t.created AS created",
            name=name,
        )
        if not rows:
            return None
        r = rows[0]
        return BenchmarkTaskRecord(
            r["name"], r["property"], r["kind"], json.loads(r["body"]), parse_time(r["created"])
        )

    def benchmark_task_created(self, name: str) -> datetime | None:
        """When the task was stored (its definition not read)."""
        rows = self._query(
            "MATCH (t:BenchmarkTask {name: $name}) RETURN t.created AS created", name=name
        )
        return parse_time(rows[0]["created"]) if rows else None

    def benchmark_version(self) -> int:
        """The counter of changes to the leaderboards."""
        rows = self._query("MATCH (v:BenchmarkVersion {id: 1}) RETURN v.n AS n")
        return int(rows[0]["n"]) if rows else 0

    _SUBMISSION_RETURN = (
        " OPTIONAL MATCH (s)-[:SUBMITTED_BY]->(u:User) OPTIONAL MATCH (s)-[:ON]->(setup:Setup)"
        " RETURN s {.id, .key, .task, .setup, .algorithm, .version, .modality, .baseline,"
        " .source, .created, .rejected} AS s, c.metrics AS metrics, u.username AS owner,"
        " setup.id AS setup_id, $ESTIMATES AS estimates"
    )

    @staticmethod
    def _submission_record(r: neo4j.Record) -> SubmissionRecord:
        s = r["s"]
        return SubmissionRecord(
            id=s["id"],
            key=s["key"],
            task=s["task"],
            setup=s["setup"],
            setup_id=r["setup_id"],
            algorithm=s["algorithm"],
            version=s["version"],
            modality=s["modality"],
            baseline=bool(s["baseline"]),
            source=s["source"],
            owner=r["owner"],
            created=parse_time(s["created"]),
            rejected=tuple(json.loads(s["rejected"])),
            score=json.loads(r["metrics"]),
            estimates=None if r["estimates"] is None else tuple(json.loads(r["estimates"])),
        )

    def write_submission(self, submission: SubmissionRecord) -> tuple[SubmissionRecord, bool]:
        """Create the Submission and its Score in one transaction (idempotent by key)."""
        ret = self._SUBMISSION_RETURN.replace("$ESTIMATES", "null")

        def work(tx: ManagedTransaction) -> tuple[SubmissionRecord, bool]:
            existing = self._run(
                tx,
                "MATCH (s:Submission {key: $key})-[:HAS_SCORE]->(c:Score)" + ret,
                key=submission.key,
            )
            if existing:
                return self._submission_record(existing[0]), False
            rows = self._run(
                tx,
                "MATCH (t:BenchmarkTask {name: $task})"
                " OPTIONAL MATCH (u:User {username: $owner})"
                " OPTIONAL MATCH (setup:Setup {id: $setup_id})"
                " RETURN u IS NOT NULL AS user, setup IS NOT NULL AS setup",
                task=submission.task,
                owner=submission.owner,
                setup_id=submission.setup_id,
            )
            if not rows:
                raise NotFound(f"no benchmark task {submission.task!r}")
            if submission.owner is not None and not rows[0]["user"]:
                raise NotFound(f"no user {submission.owner!r}")
            setup_id = submission.setup_id if rows[0]["setup"] else None
            self._run(
                tx,
                "MATCH (t:BenchmarkTask {name: $task})"
                " CREATE (s:Submission {id: $id, key: $key, task: $task, setup: $setup,"
                " algorithm: $algorithm, version: $version, modality: $modality,"
                " baseline: $baseline, source: $source, created: $created,"
                " rejected: $rejected, estimates: $estimates})-[:FOR]->(t)"
                " CREATE (s)-[:HAS_SCORE]->(:Score {submission_id: $id, metrics: $metrics,"
                " scored: $now})"
                " WITH s OPTIONAL MATCH (u:User {username: $owner})"
                " FOREACH (x IN CASE WHEN u IS NULL THEN [] ELSE [u] END |"
                " CREATE (s)-[:SUBMITTED_BY]->(x))"
                " WITH s OPTIONAL MATCH (setup:Setup {id: $setup_id})"
                " FOREACH (x IN CASE WHEN setup IS NULL THEN [] ELSE [setup] END |"
                " CREATE (s)-[:ON]->(x))",
                task=submission.task,
                id=submission.id,
                key=submission.key,
                setup=submission.setup,
                algorithm=submission.algorithm,
                version=submission.version,
                modality=submission.modality,
                baseline=submission.baseline,
                source=submission.source,
                created=format_time(submission.created),
                rejected=canonical_json(list(submission.rejected)),
                estimates=canonical_json(list(submission.estimates or ())),
                metrics=canonical_json(submission.score),
                now=format_time(utc_now()),
                owner=submission.owner,
                setup_id=setup_id,
            )
            self._run(
                tx,
                "MERGE (v:BenchmarkVersion {id: 1}) ON CREATE SET v.n = 0 SET v.n = v.n + 1",
            )
            return replace(submission, setup_id=setup_id), True

        return self._write(work)

    def submissions(
        self,
        task: str,
        modality: str | None = None,
        with_estimates: bool = False,
        baselines_only: bool = False,
    ) -> list[SubmissionRecord]:
        """A task's submissions, oldest first (one query)."""
        ret = self._SUBMISSION_RETURN.replace(
            "$ESTIMATES", "s.estimates" if with_estimates else "null"
        )
        rows = self._query(
            "MATCH (s:Submission {task: $task})-[:HAS_SCORE]->(c:Score)"
            " WHERE ($modality IS NULL OR s.modality = $modality)"
            " AND (NOT $baselines_only OR s.baseline)" + ret + " ORDER BY s.created, s.id",
            task=task,
            modality=modality,
            baselines_only=baselines_only,
        )
        return [self._submission_record(r) for r in rows]

    def submission(self, submission_id: str) -> SubmissionRecord | None:
        """The submission of that id, without its estimates (one query)."""
        ret = self._SUBMISSION_RETURN.replace("$ESTIMATES", "null")
        rows = self._query(
            "MATCH (s:Submission {id: $id})-[:HAS_SCORE]->(c:Score)" + ret, id=submission_id
        )
        return self._submission_record(rows[0]) if rows else None

    def delete_submission(self, submission_id: str) -> bool:
        """Delete the Submission and its Score; bump the leaderboards' counter."""
        rows = self._write(
            lambda tx: self._run(
                tx,
                "MATCH (s:Submission {id: $id}) OPTIONAL MATCH (s)-[:HAS_SCORE]->(c:Score)"
                " DETACH DELETE s, c"
                " WITH count(*) AS n WHERE n > 0"
                " MERGE (v:BenchmarkVersion {id: 1}) ON CREATE SET v.n = 0 SET v.n = v.n + 1"
                " RETURN n",
                id=submission_id,
            )
        )
        return bool(rows)
