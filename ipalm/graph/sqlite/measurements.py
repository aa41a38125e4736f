"""The SQLite backend's measurements: an upload's rows written in one transaction, and read back."""

from __future__ import annotations

import json
from collections import defaultdict
from collections.abc import Mapping, Sequence
from typing import Any

from ipalm.graph.errors import DocumentError, FieldError
from ipalm.graph.evidence import EvidenceDelta
from ipalm.graph.model import (
    AlgorithmRecord,
    EstimateElementRecord,
    EstimateRecord,
    FileRecord,
    GraspRecord,
    LabelProbabilityRecord,
    MeasurementFilter,
    MeasurementRecord,
    Page,
    PoseRecord,
    SensorOutputRecord,
    SortOrder,
    UserRecord,
    WriteResult,
)
from ipalm.graph.normalize import (
    MeasurementPlan,
    SetupSpec,
    canonical_json,
    dumps_or_none,
    loads_or_none,
)
from ipalm.graph.sqlite.connection import SQLiteConnection
from ipalm.graph.sqlite.rows import (
    IN_CATEGORY_OR_BELOW,
    blob_to_samples,
    bool_or_none,
    chunks,
    file_record,
    placeholders,
    samples_to_blob,
)
from ipalm.graph.store import PlannedUpload
from ipalm.graph.timestamps import format_time, new_id, parse_time, read_stored_time, utc_now
from ipalm.graph.validation import ground_truth_of_owner


class SQLiteMeasurements(SQLiteConnection):
    """Writing an upload's rows and reading measurements back."""

    def _write_plans(
        self, uploads: Sequence[PlannedUpload], owner: UserRecord
    ) -> list[WriteResult]:
        now = format_time(utc_now())
        pending_setups: dict[str, str] = {}
        pending_elements: dict[str, tuple[str, frozenset[str]]] = {}
        pending_algorithms: dict[str, str] = {}
        pending_names: set[tuple[str, str]] = set()
        with self._write():
            existing: dict[str, str] = {}
            upload_ids = [u.plan.upload_id for u in uploads]
            for chunk in chunks(upload_ids):
                for row in self._q(
                    "SELECT upload_id, id FROM measurements WHERE owner_id = ? AND upload_id IN"
                    f" ({placeholders(len(chunk))})",
                    [owner.id, *chunk],
                ):
                    existing[row[0]] = row[1]
            rows: dict[str, list[tuple[Any, ...]]] = defaultdict(list)
            evidence = EvidenceDelta()
            results: list[WriteResult] = []
            objects = self._prefetch_objects(
                [u.plan.object for u in uploads if u.plan.upload_id not in existing]
            )
            errors: list[FieldError] = []
            for i, upload in enumerate(uploads):
                plan = upload.plan
                if plan.upload_id in existing:
                    results.append(WriteResult(existing[plan.upload_id], plan.upload_id, False))
                    continue
                mid = new_id()
                existing[plan.upload_id] = mid
                warnings: list[str] = []
                object_id = self._object_for(
                    plan.object,
                    owner,
                    now,
                    objects,
                    warnings,
                    upload.files,
                    mid,
                    f"[{i}].object_instance",
                    errors,
                )
                if object_id:
                    plan, notes = ground_truth_of_owner(
                        plan, objects[object_id].owner, owner, f"[{i}]"
                    )
                    warnings.extend(notes)
                setup_id, element_ids = self._setup_for(
                    plan.setup, now, pending_setups, pending_elements
                )
                self._measurement_rows(
                    plan,
                    upload.files,
                    mid,
                    object_id,
                    setup_id,
                    element_ids,
                    owner,
                    now,
                    rows,
                    pending_algorithms,
                )
                if object_id:
                    evidence.extend(self._plan_delta(plan, object_id, setup_id))
                for est in plan.estimates:
                    if est.label_kind is not None:
                        pending_names.update(
                            (est.label_kind, label) for label, _ in est.probabilities
                        )
                        for label, _ in est.probabilities:
                            rows[est.label_kind].append((label, mid))
                results.append(WriteResult(mid, plan.upload_id, True, tuple(warnings)))
            if errors:
                raise DocumentError(errors)
            self._insert_rows(rows, owner, now)
            self._apply_evidence(evidence, parse_time(now))
        self._known_setups.update(pending_setups)
        self._known_elements.update(pending_elements)
        self._known_algorithms.update(pending_algorithms)
        self._known_names.update(pending_names)
        return results

    def _insert_rows(
        self, rows: Mapping[str, list[tuple[Any, ...]]], owner: UserRecord, now: str
    ) -> None:
        for kind in ("category", "material"):
            first_use: dict[str, str] = {}
            for label, mid in rows.get(kind, []):
                first_use.setdefault(label, mid)
            new = [label for label in first_use if (kind, label) not in self._known_names]
            table = "categories" if kind == "category" else "materials"
            self._many(
                f"INSERT OR IGNORE INTO {table} (name, introduced_by, introduced_in,"
                " created) VALUES (?, ?, ?, ?)",
                [(label, owner.id, first_use[label], now) for label in new],
            )
        self._many("INSERT OR IGNORE INTO files VALUES (?, ?, ?, ?)", rows.get("files", []))
        self._many(
            "INSERT INTO measurements VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
            rows.get("measurements", []),
        )
        self._many("INSERT INTO poses VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)", rows.get("poses", []))
        self._many(
            "INSERT INTO grasps VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)", rows.get("grasps", [])
        )
        self._many(
            "INSERT INTO sensor_outputs VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
            rows.get("sensor_outputs", []),
        )
        self._many(
            "INSERT INTO estimates VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)", rows.get("estimates", [])
        )
        self._many(
            "INSERT INTO estimate_elements VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
            rows.get("estimate_elements", []),
        )
        self._many(
            "INSERT INTO estimate_probabilities VALUES (?, ?, ?, ?, ?)",
            rows.get("estimate_probabilities", []),
        )

    def _measurement_rows(
        self,
        plan: MeasurementPlan,
        files: Mapping[str, FileRecord],
        mid: str,
        object_id: str,
        setup_id: str,
        element_ids: Mapping[str, str],
        owner: UserRecord,
        now: str,
        rows: dict[str, list[tuple[Any, ...]]],
        pending_algorithms: dict[str, str],
    ) -> None:
        for record in files.values():
            rows["files"].append((record.sha256, record.size, record.media_type, now))
        image = files.get(plan.image_key) if plan.image_key else None
        rows["measurements"].append(
            (
                mid,
                plan.upload_id,
                object_id,
                setup_id,
                owner.id,
                now,
                format_time(plan.measured_at) if plan.measured_at else None,
                int(plan.ground_truth),
                plan.method,
                image.sha256 if image else None,
                plan.image_key,
            )
        )
        for kind, pose in (("object", plan.object_pose), ("gripper", plan.gripper_pose)):
            if pose is not None:
                rows["poses"].append(
                    (
                        mid,
                        kind,
                        *pose.translation,
                        *pose.rotation,
                        None if pose.grasped is None else int(pose.grasped),
                    )
                )
        if plan.grasp is not None:
            g = plan.grasp
            rows["grasps"].append(
                (
                    mid,
                    *g.translation,
                    *g.rotation,
                    None if g.grasped is None else int(g.grasped),
                    g.closing_speed,
                    g.max_effort,
                    g.effort_unit,
                )
            )
        for position, out in enumerate(plan.sensor_outputs):
            f = files.get(out.file_key) if out.file_key else None
            rows["sensor_outputs"].append(
                (
                    new_id(),
                    mid,
                    position,
                    element_ids[out.element_key],
                    out.quantity,
                    out.unit,
                    len(out.values) if out.values is not None else None,
                    samples_to_blob(out.values) if out.values is not None else None,
                    f.sha256 if f else None,
                    out.file_key,
                    dumps_or_none(out.parameters),
                )
            )
        for position, est in enumerate(plan.estimates):
            eid = new_id()
            algorithm_id = (
                self._algorithm_for(est.algorithm, pending_algorithms) if est.algorithm else None
            )
            rows["estimates"].append(
                (
                    eid,
                    mid,
                    position,
                    est.property,
                    est.kind,
                    est.method,
                    int(est.ground_truth),
                    algorithm_id,
                    dumps_or_none(est.other),
                )
            )
            for j, el in enumerate(est.elements):
                f = files.get(el.file_key) if el.file_key else None
                rows["estimate_elements"].append(
                    (
                        eid,
                        j,
                        el.name,
                        el.mean,
                        el.std,
                        el.unit,
                        el.input_unit,
                        dumps_or_none(el.other),
                        f.sha256 if f else None,
                        el.file_key,
                    )
                )
            for j, (label, p) in enumerate(est.probabilities):
                rows["estimate_probabilities"].append((eid, j, est.label_kind, label, p))

    def _algorithm_for(self, algorithm: tuple[str, str | None], pending: dict[str, str]) -> str:
        key = canonical_json(list(algorithm))
        known = self._known_algorithms.get(key) or pending.get(key)
        if known:
            return known
        self._q(
            "INSERT OR IGNORE INTO algorithms VALUES (?, ?, ?, ?)",
            (new_id(), key, algorithm[0], algorithm[1]),
        )
        algorithm_id = str(self._q("SELECT id FROM algorithms WHERE key = ?", (key,))[0][0])
        pending[key] = algorithm_id
        return algorithm_id

    def _setup_for(
        self,
        setup: SetupSpec,
        now: str,
        pending_setups: dict[str, str],
        pending_elements: dict[str, tuple[str, frozenset[str]]],
    ) -> tuple[str, dict[str, str]]:
        element_ids: dict[str, str] = {}
        for element in setup.elements:
            known = self._known_elements.get(element.key) or pending_elements.get(element.key)
            quantities = frozenset(element.output_quantities)
            if known is not None and quantities <= known[1]:
                element_ids[element.key] = known[0]
                continue
            self._q(
                "INSERT OR IGNORE INTO setup_elements VALUES (?, ?, ?, ?, ?, '[]')",
                (
                    new_id(),
                    element.key,
                    element.type,
                    element.name,
                    dumps_or_none(element.parameters),
                ),
            )
            row = self._q(
                "SELECT id, output_quantities FROM setup_elements WHERE key = ?", (element.key,)
            )[0]
            stored = json.loads(row[1])
            merged = stored + [q for q in element.output_quantities if q not in stored]
            if merged != stored:
                self._q(
                    "UPDATE setup_elements SET output_quantities = ? WHERE id = ?",
                    (canonical_json(merged), row[0]),
                )
            element_ids[element.key] = row[0]
            pending_elements[element.key] = (row[0], frozenset(merged))
        setup_id = self._known_setups.get(setup.key) or pending_setups.get(setup.key)
        if setup_id is None:
            self._q("INSERT OR IGNORE INTO setups VALUES (?, ?, ?)", (new_id(), setup.key, now))
            setup_id = str(self._q("SELECT id FROM setups WHERE key = ?", (setup.key,))[0][0])
            self._many(
                "INSERT OR IGNORE INTO setup_members VALUES (?, ?)",
                [(setup_id, eid) for eid in element_ids.values()],
            )
            pending_setups[setup.key] = setup_id
        return setup_id, element_ids

    def get_file(self, sha256: str) -> FileRecord | None:
        """The record of a stored file, if the graph refers to it."""
        rows = self._q("SELECT sha256, size, media_type FROM files WHERE sha256 = ?", (sha256,))
        return FileRecord(rows[0][0], rows[0][1], rows[0][2]) if rows else None

    def delete_measurement(self, measurement_id: str) -> bool:
        """Delete a measurement with everything it owns (cascading foreign keys) and its
        evidence from the priors' statistics."""
        with self._write() as conn:
            (record,) = self.get_measurements([measurement_id])
            if record is None:
                return False
            self._apply_evidence(self._record_delta(record, -1), utc_now())
            self.round_trips += 1
            cursor = conn.execute("DELETE FROM measurements WHERE id = ?", (measurement_id,))
            return cursor.rowcount > 0

    def get_measurements(
        self, ids: Sequence[str], series: bool = True
    ) -> list[MeasurementRecord | None]:
        """Measurements by id with all nested parts, in a fixed number of queries."""
        unique = list(dict.fromkeys(ids))
        if not unique:
            return []
        marks = placeholders(len(unique))
        base = self._q(
            "SELECT m.id, m.upload_id, m.created, m.measured_at, u.username, m.object_id,"
            " m.setup_id, m.ground_truth, m.method, m.image_sha, f.size, f.media_type,"
            f" m.image_name FROM measurements m JOIN users u ON u.id = m.owner_id"
            f" LEFT JOIN files f ON f.sha256 = m.image_sha WHERE m.id IN ({marks})",
            unique,
        )
        if not base:
            return [None] * len(ids)
        mids = [r[0] for r in base]
        objects = dict(
            zip([r[5] for r in base], self.get_object_instances([r[5] for r in base]), strict=True)
        )
        setups = self._setups(list({r[6] for r in base}))
        poses, grasps = self._poses(mids)
        outputs = self._sensor_outputs(mids, series)
        estimates = self._estimates(mids)
        records: dict[str, MeasurementRecord] = {}
        for r in base:
            obj = objects[r[5]]
            assert obj is not None
            mid = r[0]
            records[mid] = MeasurementRecord(
                id=mid,
                upload_id=r[1],
                created=parse_time(r[2]),
                measured_at=read_stored_time(r[3], f"measurement {r[0]}"),
                owner=r[4],
                object_instance=obj,
                setup=setups[r[6]],
                sensor_outputs=tuple(outputs.get(mid, ())),
                estimates=tuple(estimates.get(mid, ())),
                grasp=grasps.get(mid),
                object_pose=poses.get((mid, "object")),
                gripper_pose=poses.get((mid, "gripper")),
                ground_truth=bool(r[7]),
                method=r[8],
                image=file_record(r[9], r[10], r[11], r[12]),
            )
        return [records.get(i) for i in ids]

    def _poses(
        self, mids: Sequence[str]
    ) -> tuple[dict[tuple[str, str], PoseRecord], dict[str, GraspRecord]]:
        marks = placeholders(len(mids))
        poses = {
            (r[0], r[1]): PoseRecord(
                (r[2], r[3], r[4]), (r[5], r[6], r[7], r[8]), bool_or_none(r[9])
            )
            for r in self._q(f"SELECT * FROM poses WHERE measurement_id IN ({marks})", mids)
        }
        grasps = {
            r[0]: GraspRecord(
                (r[1], r[2], r[3]),
                (r[4], r[5], r[6], r[7]),
                bool_or_none(r[8]),
                r[9],
                r[10],
                r[11],
            )
            for r in self._q(f"SELECT * FROM grasps WHERE measurement_id IN ({marks})", mids)
        }
        return poses, grasps

    def _sensor_outputs(
        self, mids: Sequence[str], series: bool
    ) -> dict[str, list[SensorOutputRecord]]:
        out: dict[str, list[SensorOutputRecord]] = defaultdict(list)
        samples = "s.samples" if series else "NULL"
        rows = self._q(
            "SELECT s.measurement_id, s.id, s.element_id, e.name, s.quantity, s.unit,"
            f" {samples}, s.file_sha, f.size, f.media_type, s.file_name, s.parameters,"
            " s.sample_count FROM sensor_outputs s"
            " JOIN setup_elements e ON e.id = s.element_id LEFT JOIN files f"
            f" ON f.sha256 = s.file_sha WHERE s.measurement_id IN ({placeholders(len(mids))})"
            " ORDER BY s.measurement_id, s.position",
            mids,
        )
        for r in rows:
            out[r[0]].append(
                SensorOutputRecord(
                    r[1],
                    r[2],
                    r[3],
                    r[4],
                    r[5],
                    blob_to_samples(r[6]) if r[6] is not None else None,
                    file_record(r[7], r[8], r[9], r[10]),
                    loads_or_none(r[11]),
                    r[12],
                )
            )
        return out

    def _estimates(self, mids: Sequence[str]) -> dict[str, list[EstimateRecord]]:
        marks = placeholders(len(mids))
        elements: dict[str, list[EstimateElementRecord]] = defaultdict(list)
        for r in self._q(
            "SELECT el.estimate_id, el.name, el.mean, el.std, el.unit, el.input_unit,"
            " el.other, el.file_sha, f.size, f.media_type, el.file_name"
            " FROM estimate_elements el JOIN estimates e ON e.id = el.estimate_id"
            " LEFT JOIN files f ON f.sha256 = el.file_sha"
            f" WHERE e.measurement_id IN ({marks}) ORDER BY el.estimate_id, el.position",
            mids,
        ):
            elements[r[0]].append(
                EstimateElementRecord(
                    r[1],
                    r[2],
                    r[3],
                    r[4],
                    r[5],
                    loads_or_none(r[6]),
                    file_record(r[7], r[8], r[9], r[10]),
                )
            )
        probabilities: dict[str, list[LabelProbabilityRecord]] = defaultdict(list)
        for r in self._q(
            "SELECT p.estimate_id, p.label, p.label_kind, p.p FROM estimate_probabilities p"
            f" JOIN estimates e ON e.id = p.estimate_id WHERE e.measurement_id IN ({marks})"
            " ORDER BY p.estimate_id, p.position",
            mids,
        ):
            probabilities[r[0]].append(LabelProbabilityRecord(r[1], r[2], r[3]))
        out: dict[str, list[EstimateRecord]] = defaultdict(list)
        for r in self._q(
            "SELECT e.measurement_id, e.id, e.property, e.kind, e.method, e.ground_truth,"
            " a.repository, a.version, e.other FROM estimates e LEFT JOIN algorithms a"
            f" ON a.id = e.algorithm_id WHERE e.measurement_id IN ({marks})"
            " ORDER BY e.measurement_id, e.position",
            mids,
        ):
            out[r[0]].append(
                EstimateRecord(
                    r[1],
                    r[0],
                    r[2],
                    r[3],
                    r[4],
                    bool(r[5]),
                    AlgorithmRecord(r[6], r[7]) if r[6] is not None else None,
                    tuple(elements.get(r[1], ())),
                    tuple(probabilities.get(r[1], ())),
                    loads_or_none(r[8]),
                )
            )
        return out

    def _list_measurements(
        self,
        where: MeasurementFilter,
        first: int,
        after: str | None,
        order: SortOrder,
        series: bool = True,
    ) -> Page[MeasurementRecord]:
        clauses, params = self._filter_sql(where)
        # Only the joins a filter needs (every measurement has its object and owner: NOT NULL
        # foreign keys): the count of a page is then a scan of one index, not a three-way join.
        table = "measurements m"
        if where.dataset is not None or where.category is not None:
            table += " JOIN object_instances o ON o.id = m.object_id"
        if where.owner is not None:
            table += " JOIN users u ON u.id = m.owner_id"
        ids, total, end, has_next = self._keyset_page(
            table, "m", clauses, params, first, after, descending=order == "-created"
        )
        items = [r for r in self.get_measurements(ids, series) if r is not None]
        return Page(tuple(items), total, end, has_next)

    def _filter_sql(self, where: MeasurementFilter) -> tuple[list[str], list[Any]]:
        clauses: list[str] = []
        params: list[Any] = []
        if where.dataset is not None:
            clauses.append("o.dataset = ?")
            params.append(where.dataset)
        if where.object_instance is not None:
            clauses.append("m.object_id = ?")
            params.append(where.object_instance)
        if where.category is not None:
            clauses.append(IN_CATEGORY_OR_BELOW)
            params.append(where.category)
        if where.property is not None:
            clauses.append(
                "EXISTS (SELECT 1 FROM estimates e WHERE e.measurement_id = m.id"
                " AND e.property = ?)"
            )
            params.append(self._property_name(where.property))
        if where.setup_element is not None:
            clauses.append(
                "EXISTS (SELECT 1 FROM setup_members sm JOIN setup_elements se"
                " ON se.id = sm.element_id WHERE sm.setup_id = m.setup_id"
                " AND se.name = ?)"
            )
            params.append(where.setup_element)
        if where.owner is not None:
            clauses.append("u.username = ?")
            params.append(where.owner)
        if where.ground_truth is not None:
            clauses.append("m.ground_truth = ?")
            params.append(int(where.ground_truth))
        if where.created_after is not None:
            clauses.append("m.created >= ?")
            params.append(format_time(where.created_after))
        if where.created_before is not None:
            clauses.append("m.created < ?")
            params.append(format_time(where.created_before))
        return clauses, params

    def _property_name(self, name: str) -> str:
        prop = self.vocabulary().resolve(name)
        if prop is None:
            raise DocumentError([FieldError("where.property", f"unknown property {name!r}")])
        return prop.name
