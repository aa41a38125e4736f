"""The Neo4j backend's measurements: an upload's nodes written in one transaction, and read back."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

from neo4j import ManagedTransaction
from neo4j.exceptions import (
    ConstraintError,
    ResultFailedError,
)

from ipalm.graph.errors import DocumentError, FieldError
from ipalm.graph.evidence import EvidenceDelta
from ipalm.graph.model import (
    FileRecord,
    MeasurementFilter,
    MeasurementRecord,
    Page,
    SortOrder,
    UserRecord,
    WriteResult,
)
from ipalm.graph.neo4j.connection import Neo4jConnection
from ipalm.graph.neo4j.rows import (
    CREATE_MEASUREMENTS,
    IN_CATEGORY,
    LOOKUP,
    MEASUREMENT_PARTS,
    PAGE_RETURN,
    PAGE_SETUPS,
    READ_MEASUREMENTS,
    READ_MEASUREMENTS_WITHOUT_SERIES,
    Evidence,
    file_param,
    file_record,
    measurement_map,
    measurement_records,
    page_info,
)
from ipalm.graph.neo4j.statistics import (
    LOCK_EVIDENCE,
    evidence_keys,
)
from ipalm.graph.normalize import (
    canonical_json,
    dumps_or_none,
)
from ipalm.graph.store import PlannedUpload
from ipalm.graph.timestamps import format_time, new_id, parse_time, utc_now
from ipalm.graph.validation import ground_truth_of_owner


@dataclass
class PendingEntries:
    """Cache entries learnt inside a write transaction, kept only once it commits."""

    setups: dict[str, str] = field(default_factory=dict)
    algorithms: dict[str, str] = field(default_factory=dict)
    elements: dict[str, frozenset[str]] = field(default_factory=dict)

    def clear(self) -> None:
        """Forget them (the transaction is retried or failed)."""
        self.setups.clear()
        self.algorithms.clear()
        self.elements.clear()


class Neo4jMeasurements(Neo4jConnection):
    """Writing an upload's rows and reading measurements back."""

    def _write_plans(
        self, uploads: Sequence[PlannedUpload], owner: UserRecord
    ) -> list[WriteResult]:
        pending = PendingEntries()

        def work(tx: ManagedTransaction) -> list[WriteResult]:
            pending.clear()  # a retried transaction starts afresh
            return self._write_batch(tx, uploads, owner, pending)

        for attempt in range(3):
            try:
                results = self._write(work)
                break
            except (ConstraintError, ResultFailedError):
                # A concurrent writer created the same upload id, object or vocabulary node
                # first, or the connection died under the transaction (which then rolled
                # back): running again finds what exists instead of creating it, and the
                # upload ids make a second run of a committed batch write nothing.
                if attempt == 2:
                    raise
        self._known_setups.update(pending.setups)
        self._known_algorithms.update(pending.algorithms)
        self._known_elements.update(pending.elements)
        return results

    def _write_batch(
        self,
        tx: ManagedTransaction,
        uploads: Sequence[PlannedUpload],
        owner: UserRecord,
        pending: PendingEntries,
    ) -> list[WriteResult]:
        now = format_time(utc_now())
        specs = [u.plan.object for u in uploads]
        lookup = self._run(
            tx,
            LOOKUP,
            owner=owner.id,
            uploads=[u.plan.upload_id for u in uploads],
            keys=sorted({s.identity_key for s in specs if s.identity_key is not None}),
            ids=sorted({s.id for s in specs if s.id is not None}),
        )[0]
        existing = {row["u"]: row["id"] for row in lookup["existing"]}
        results: list[WriteResult | None] = []
        todo: list[tuple[int, PlannedUpload, str]] = []
        for i, upload in enumerate(uploads):
            uid = upload.plan.upload_id
            if uid in existing:
                results.append(WriteResult(existing[uid], uid, False))
            else:
                mid = new_id()
                existing[uid] = mid
                todo.append((i, upload, mid))
                results.append(None)
        if not todo:
            return [r for r in results if r is not None]
        object_ids, warnings, owners = self._objects_for(tx, todo, owner, now, lookup["objects"])
        checked = []
        for i, upload, mid in todo:
            plan, notes = ground_truth_of_owner(upload.plan, owners[i], owner, f"[{i}]")
            warnings[i].extend(notes)
            checked.append((i, replace(upload, plan=plan), mid))
        todo = checked
        setup_keys = self._setups_for(tx, todo, now, pending.setups, pending.elements)
        algorithm_ids = self._algorithms_for(tx, todo, pending.algorithms)
        evidence = EvidenceDelta()
        for i, upload, _ in todo:
            key = setup_keys[i]
            setup_id = pending.setups.get(key) or self._known_setups[key]
            evidence.extend(self._plan_delta(upload.plan, object_ids[i], setup_id))
        stored = self._create_measurements(
            tx, todo, object_ids, setup_keys, algorithm_ids, owner, now, evidence
        )
        # the transaction's last statement: it bumps the content version too
        self._update_evidence(tx, evidence, stored, parse_time(now), last=True)
        for i, upload, mid in todo:
            results[i] = WriteResult(mid, upload.plan.upload_id, True, tuple(warnings[i]))
        return [r for r in results if r is not None]

    def _setups_for(
        self,
        tx: ManagedTransaction,
        todo: Sequence[tuple[int, PlannedUpload, str]],
        now: str,
        pending: dict[str, str],
        pending_elements: dict[str, frozenset[str]],
    ) -> dict[int, str]:
        elements: dict[str, dict[str, Any]] = {}
        setups: dict[str, list[str]] = {}
        for _, upload, _ in todo:
            setup = upload.plan.setup
            for e in setup.elements:
                entry = elements.setdefault(
                    e.key,
                    {
                        "key": e.key,
                        "id": new_id(),
                        "type": e.type,
                        "name": e.name,
                        "parameters": dumps_or_none(e.parameters),
                        "quantities": [],
                    },
                )
                entry["quantities"] += [
                    q for q in e.output_quantities if q not in entry["quantities"]
                ]
            if setup.key not in self._known_setups:
                setups[setup.key] = [e.key for e in setup.elements]
        # Elements already stored with all these output quantities need no query.
        needed = [
            e
            for e in elements.values()
            if e["key"] not in self._known_elements
            or not set(e["quantities"]) <= self._known_elements[e["key"]]
        ]
        if needed:
            self._run(
                tx,
                "UNWIND $elements AS e MERGE (x:SetupElement {key: e.key})"
                " ON CREATE SET x.id = e.id, x.type = e.type, x.name = e.name,"
                " x.parameters = e.parameters, x.output_quantities = []"
                " WITH x, e, [q IN e.quantities WHERE NOT q IN x.output_quantities] AS add"
                " SET x.output_quantities = x.output_quantities + add",
                elements=needed,
            )
            pending_elements.update({e["key"]: frozenset(e["quantities"]) for e in needed})
        if setups:
            rows = self._run(
                tx,
                "UNWIND $setups AS s MERGE (st:Setup {key: s.key})"
                " ON CREATE SET st.id = s.id, st.created = $now"
                " WITH st, s UNWIND s.elements AS ek MATCH (x:SetupElement {key: ek})"
                " MERGE (st)-[:HAS]->(x) RETURN DISTINCT s.key AS key, st.id AS id",
                setups=[{"key": k, "id": new_id(), "elements": v} for k, v in setups.items()],
                now=now,
            )
            pending.update({r["key"]: r["id"] for r in rows})
        return {i: u.plan.setup.key for i, u, _ in todo}

    def _algorithms_for(
        self,
        tx: ManagedTransaction,
        todo: Sequence[tuple[int, PlannedUpload, str]],
        pending: dict[str, str],
    ) -> dict[str, str]:
        wanted: dict[str, tuple[str, str | None]] = {}
        for _, upload, _ in todo:
            for est in upload.plan.estimates:
                if est.algorithm is not None:
                    wanted[canonical_json(list(est.algorithm))] = est.algorithm
        return self._algorithm_ids(tx, wanted, pending)

    def _algorithm_ids(
        self,
        tx: ManagedTransaction,
        wanted: Mapping[str, tuple[str, str | None]],
        pending: dict[str, str],
    ) -> dict[str, str]:
        """The ids of the Algorithm nodes of ``wanted`` (key to (repository, version)), merged
        inside ``tx`` where not known yet; new ones are added to ``pending``."""
        ids = {k: self._known_algorithms[k] for k in wanted if k in self._known_algorithms}
        missing = [
            {"key": k, "id": new_id(), "repository": a[0], "version": a[1]}
            for k, a in wanted.items()
            if k not in ids
        ]
        if missing:
            rows = self._run(
                tx,
                "UNWIND $algs AS a MERGE (n:Algorithm {key: a.key})"
                " ON CREATE SET n.id = a.id, n.repository = a.repository,"
                " n.version = a.version RETURN a.key AS key, n.id AS id",
                algs=missing,
            )
            found = {r["key"]: r["id"] for r in rows}
            pending.update(found)
            ids.update(found)
        return ids

    def _create_measurements(
        self,
        tx: ManagedTransaction,
        todo: Sequence[tuple[int, PlannedUpload, str]],
        object_ids: Mapping[int, str],
        setup_keys: Mapping[int, str],
        algorithm_ids: Mapping[str, str],
        owner: UserRecord,
        now: str,
        evidence: EvidenceDelta,
    ) -> Evidence:
        """Create the measurements with all their parts, then lock and read the statistics
        ``evidence`` touches (as ``_lock_evidence``), in one query."""
        measurements = [
            self._measurement_param(upload, mid, object_ids[i], setup_keys[i], algorithm_ids)
            for i, upload, mid in todo
        ]
        # One text whatever the documents hold (no evidence: nothing is locked), so that one
        # plan serves every upload.
        rows = self._run(
            tx,
            CREATE_MEASUREMENTS + " WITH count(*) AS created " + LOCK_EVIDENCE,
            measurements=measurements,
            owner=owner.id,
            now=now,
            **evidence_keys(evidence),
        )
        return self._locked(rows[0])

    @staticmethod
    def _measurement_param(
        upload: PlannedUpload,
        mid: str,
        object_id: str,
        setup_key: str,
        algorithm_ids: Mapping[str, str],
    ) -> dict[str, Any]:
        plan = upload.plan

        def files(key: str | None) -> list[dict[str, Any]]:
            record = upload.files.get(key) if key else None
            return [file_param(record)] if record else []

        props: dict[str, Any] = {
            "id": mid,
            "upload_id": plan.upload_id,
            "measured_at": format_time(plan.measured_at) if plan.measured_at else None,
            "ground_truth": plan.ground_truth,
            "method": plan.method,
            "image_name": plan.image_key,
        }
        for kind, pose in (("object_pose", plan.object_pose), ("gripper_pose", plan.gripper_pose)):
            if pose is not None:
                props[f"{kind}_translation"] = list(pose.translation)
                props[f"{kind}_rotation"] = list(pose.rotation)
                props[f"{kind}_grasped"] = pose.grasped
        grasps = []
        if plan.grasp is not None:
            g = plan.grasp
            grasps.append(
                {
                    "translation": list(g.translation),
                    "rotation": list(g.rotation),
                    "grasped": g.grasped,
                    "closing_speed": g.closing_speed,
                    "max_effort": g.max_effort,
                    "effort_unit": g.effort_unit,
                }
            )
        outputs = [
            {
                "element_key": out.element_key,
                "files": files(out.file_key),
                "props": {
                    "id": new_id(),
                    "position": position,
                    "quantity": out.quantity,
                    "unit": out.unit,
                    "values": list(out.values) if out.values is not None else None,
                    "has_values": out.values is not None,
                    "file_name": out.file_key,
                    "parameters": dumps_or_none(out.parameters),
                },
            }
            for position, out in enumerate(plan.sensor_outputs)
        ]
        estimates = []
        for position, est in enumerate(plan.estimates):
            labels = [
                {"label": label, "p": p, "position": j}
                for j, (label, p) in enumerate(est.probabilities)
            ]
            algorithm = (
                algorithm_ids[canonical_json(list(est.algorithm))] if est.algorithm else None
            )
            estimates.append(
                {
                    "property": est.property,
                    "algorithms": [algorithm] if algorithm else [],
                    "categories": labels if est.label_kind == "category" else [],
                    "materials": labels if est.label_kind == "material" else [],
                    "elements": [
                        {
                            "files": files(el.file_key),
                            "props": {
                                "position": j,
                                "name": el.name,
                                "mean": el.mean,
                                "std": el.std,
                                "unit": el.unit,
                                "input_unit": el.input_unit,
                                "other": dumps_or_none(el.other),
                                "file_name": el.file_key,
                            },
                        }
                        for j, el in enumerate(est.elements)
                    ],
                    "props": {
                        "id": new_id(),
                        "position": position,
                        "kind": est.kind,
                        "method": est.method,
                        "ground_truth": est.ground_truth,
                        "other": dumps_or_none(est.other),
                    },
                }
            )
        return {
            "props": props,
            "object_id": object_id,
            "setup_key": setup_key,
            "grasps": grasps,
            "images": files(plan.image_key),
            "outputs": outputs,
            "estimates": estimates,
        }

    def get_file(self, sha256: str) -> FileRecord | None:
        """The record of a stored file, if the graph refers to it."""
        rows = self._query("MATCH (f:File {sha256: $sha}) RETURN f {.*} AS f", sha=sha256)
        return file_record(rows[0]["f"]) if rows else None

    def delete_measurement(self, measurement_id: str) -> bool:
        """Delete a measurement with everything it owns, and its evidence from the priors'
        statistics; shared nodes stay."""

        def work(tx: ManagedTransaction) -> bool:
            (record,) = self._get_measurements(tx, [measurement_id])
            if record is None:
                return False
            self._apply_evidence(tx, self._record_delta(record, -1), utc_now())
            self._run(
                tx,
                "MATCH (m:Measurement {id: $id})"
                " OPTIONAL MATCH (m)-[:HAS_OUTPUT|PRODUCED|USED]->(x)"
                " OPTIONAL MATCH (x)-[:HAS_ELEMENT]->(el)"
                " WITH m, collect(DISTINCT x) + collect(DISTINCT el) AS parts"
                " FOREACH (p IN parts | DETACH DELETE p) DETACH DELETE m",
                id=measurement_id,
            )
            return True

        return self._write(work)

    def get_measurements(
        self, ids: Sequence[str], series: bool = True
    ) -> list[MeasurementRecord | None]:
        """Measurements by id with all nested parts, in one query."""
        unique = list(dict.fromkeys(ids))
        if not unique:
            return []
        (row,) = self._query(
            READ_MEASUREMENTS if series else READ_MEASUREMENTS_WITHOUT_SERIES, ids=unique
        )
        records = measurement_records(row["rows"], row["setups"])
        return [records.get(i) for i in ids]

    def _get_measurements(
        self, tx: ManagedTransaction, ids: Sequence[str]
    ) -> list[MeasurementRecord | None]:
        """``get_measurements`` inside ``tx``."""
        (row,) = self._run(tx, READ_MEASUREMENTS, ids=list(dict.fromkeys(ids)))
        records = measurement_records(row["rows"], row["setups"])
        return [records.get(i) for i in ids]

    def _list_measurements(
        self,
        where: MeasurementFilter,
        first: int,
        after: str | None,
        order: SortOrder,
        series: bool = True,
    ) -> Page[MeasurementRecord]:
        clauses, params = self._filter_cypher(where)
        # Only the patterns a filter needs: an unfiltered count is then answered from the
        # count store, and an unfiltered page walks the index on Measurement.created.
        if where.category is not None:
            match = IN_CATEGORY + " MATCH (m:Measurement)-[:OF]->(o)"
            params["category"] = where.category
        elif where.dataset is not None or where.object_instance is not None:
            match = "MATCH (m:Measurement)-[:OF]->(o:ObjectInstance)"
        else:
            match = "MATCH (m:Measurement)"
        if where.owner is not None:
            match += " MATCH (u:User)-[:UPLOADED]->(m)"
        query, params = self._keyset(
            match, "m", clauses, params, first, after, descending=order == "-created", indexed=True
        )
        (row,) = self._query(
            query
            + " CALL (page) { UNWIND page AS m"
            + MEASUREMENT_PARTS
            + " RETURN collect("
            + measurement_map(series)
            + ") AS rows }"
            + PAGE_SETUPS
            + PAGE_RETURN
            + ", setups",
            **params,
        )
        found = measurement_records(row["rows"], row["setups"])
        items = (found.get(i) for i in row["ids"])
        return Page(tuple(x for x in items if x is not None), *page_info(row))

    def _filter_cypher(self, where: MeasurementFilter) -> tuple[list[str], dict[str, Any]]:
        clauses: list[str] = []
        params: dict[str, Any] = {}
        if where.dataset is not None:
            clauses.append("o.dataset = $dataset")
            params["dataset"] = where.dataset
        if where.object_instance is not None:
            clauses.append("o.id = $object")
            params["object"] = where.object_instance
        if where.property is not None:
            prop = self.vocabulary().resolve(where.property)
            if prop is None:
                raise DocumentError(
                    [FieldError("where.property", f"unknown property {where.property!r}")]
                )
            clauses.append(
                "EXISTS { MATCH (m)-[:PRODUCED]->(:Estimate)-[:OF_PROPERTY]->"
                "(:Property {name: $property}) }"
            )
            params["property"] = prop.name
        if where.setup_element is not None:
            clauses.append(
                "EXISTS { MATCH (m)-[:ON]->(:Setup)-[:HAS]->(:SetupElement {name: $element}) }"
            )
            params["element"] = where.setup_element
        if where.owner is not None:
            clauses.append("u.username = $owner")
            params["owner"] = where.owner
        if where.ground_truth is not None:
            clauses.append("m.ground_truth = $gt")
            params["gt"] = where.ground_truth
        if where.created_after is not None:
            clauses.append("m.created >= $created_after")
            params["created_after"] = format_time(where.created_after)
        if where.created_before is not None:
            clauses.append("m.created < $created_before")
            params["created_before"] = format_time(where.created_before)
        return clauses, params
