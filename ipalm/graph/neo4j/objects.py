"""The Neo4j backend's object instances, their same-object links, and setups."""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Mapping, Sequence
from typing import Any

from neo4j import ManagedTransaction

from ipalm.graph.errors import DocumentError, FieldError, NotFound
from ipalm.graph.model import (
    FileRecord,
    ObjectFilter,
    ObjectInstanceRecord,
    Page,
    SetupRecord,
    UserRecord,
)
from ipalm.graph.neo4j.connection import Neo4jConnection
from ipalm.graph.neo4j.rows import (
    CREATE_OBJECTS,
    FILL_OBJECTS,
    IN_CATEGORY,
    LOOKUP,
    OBJECT_PARTS,
    OBJECT_RETURN,
    PAGE_RETURN,
    READ_SETUPS,
    SETUP,
    file_param,
    filled,
    object_record,
    page_info,
    setup_records,
)
from ipalm.graph.normalize import (
    MeasurementPlan,
    ObjectSpec,
    SetupSpec,
    canonical_json,
    dumps_or_none,
)
from ipalm.graph.store import PlannedUpload
from ipalm.graph.timestamps import format_time, new_id, parse_time, utc_now
from ipalm.graph.validation import object_fill_and_warnings


class Neo4jObjects(Neo4jConnection):
    """Object instances and setups."""

    def get_object_instances(self, ids: Sequence[str]) -> list[ObjectInstanceRecord | None]:
        """Objects by id, in the order asked (None where unknown), in one query."""
        rows = self._query(
            "MATCH (o:ObjectInstance) WHERE o.id IN $ids " + OBJECT_RETURN,
            ids=list(dict.fromkeys(ids)),
        )
        found = {
            r["o"]["id"]: object_record(r["o"], r["category"], r["file"], r["owner"]) for r in rows
        }
        return [found.get(i) for i in ids]

    def _object_by_identity_key(self, key: str) -> ObjectInstanceRecord | None:
        rows = self._query(
            "MATCH (o:ObjectInstance {identity_key: $key}) " + OBJECT_RETURN, key=key
        )
        if not rows:
            return None
        r = rows[0]
        return object_record(r["o"], r["category"], r["file"], r["owner"])

    def _upsert_object(self, spec: ObjectSpec, owner: UserRecord) -> tuple[str, bool, list[str]]:
        plan = MeasurementPlan(
            "", spec, SetupSpec("", ()), (), (), None, None, None, False, None, None, None
        )
        todo = [(0, PlannedUpload(plan, {}), "")]

        def work(tx: ManagedTransaction) -> tuple[str, bool, list[str]]:
            existed = spec.identity_key is not None and bool(
                self._run(
                    tx, "MATCH (o:ObjectInstance {identity_key: $k}) RETURN 1", k=spec.identity_key
                )
            )
            ids, warnings, _ = self._objects_for(tx, todo, owner, format_time(utc_now()))
            return ids[0], existed, [w.removeprefix("[0].") for w in warnings[0]]

        return self._write(work)

    def _link_same_objects(self, a: str, b: str, by_id: str | None) -> None:
        def work(tx: ManagedTransaction) -> None:
            rows = self._run(
                tx, "MATCH (o:ObjectInstance) WHERE o.id IN [$a, $b] RETURN o.id AS id", a=a, b=b
            )
            present = {r["id"] for r in rows}
            for oid in (a, b):
                if oid not in present:
                    raise NotFound(f"no object instance {oid!r}")
            low, high = sorted((a, b))
            self._run(
                tx,
                "MATCH (x:ObjectInstance {id: $low}), (y:ObjectInstance {id: $high})"
                " MERGE (x)-[r:SAME_AS]->(y) ON CREATE SET r.created = $now, r.created_by = $by",
                low=low,
                high=high,
                now=format_time(utc_now()),
                by=by_id,
            )
            self._bump_priors_version(tx)

        self._write(work)

    def same_object_link(self, a: str, b: str) -> tuple[bool, str | None]:
        """Whether the two are linked directly, and by whom."""
        low, high = sorted((a, b))
        rows = self._query(
            "MATCH (:ObjectInstance {id: $low})-[r:SAME_AS]->(:ObjectInstance {id: $high})"
            " OPTIONAL MATCH (u:User {id: r.created_by}) RETURN u.username AS by",
            low=low,
            high=high,
        )
        return (True, rows[0]["by"]) if rows else (False, None)

    def unmark_same_object(self, a: str, b: str) -> bool:
        """Delete the direct link of the two."""
        low, high = sorted((a, b))

        def work(tx: ManagedTransaction) -> bool:
            rows = self._run(
                tx,
                "MATCH (:ObjectInstance {id: $low})-[r:SAME_AS]->(:ObjectInstance {id: $high})"
                " DELETE r RETURN count(*) AS n",
                low=low,
                high=high,
            )
            if not rows or rows[0]["n"] == 0:
                return False
            self._bump_priors_version(tx)
            return True

        return self._write(work)

    def same_objects(self, object_id: str) -> list[str]:
        """Ids of every instance linked to this one, directly or through others, sorted."""
        rows = self._query(
            "MATCH (o:ObjectInstance {id: $id})-[:SAME_AS*1..]-(x:ObjectInstance)"
            " WHERE x.id <> $id RETURN DISTINCT x.id AS id ORDER BY id",
            id=object_id,
        )
        return [r["id"] for r in rows]

    def same_object_links(self) -> list[tuple[str, str]]:
        """Every stored same-object link as its sorted pair of ids, sorted (one query)."""
        rows = self._query(
            "MATCH (x:ObjectInstance)-[:SAME_AS]->(y:ObjectInstance)"
            " RETURN x.id AS a, y.id AS b ORDER BY a, b"
        )
        return [(r["a"], r["b"]) for r in rows]

    def _list_object_instances(
        self, where: ObjectFilter, first: int, after: str | None
    ) -> Page[ObjectInstanceRecord]:
        clauses: list[str] = []
        params: dict[str, Any] = {}
        if where.dataset is not None:
            clauses.append("o.dataset = $dataset")
            params["dataset"] = where.dataset
        if where.category is not None:
            params["category"] = where.category
        if where.search:
            clauses.append(
                "toLower(coalesce(o.dataset, '') + ' ' + coalesce(o.dataset_id, '') + ' ' +"
                " coalesce(o.maker, '') + ' ' + coalesce(o.common_name, '')) CONTAINS $search"
            )
            params["search"] = where.search.lower()
        if where.has_measurements is not None:
            clauses.append(
                ("" if where.has_measurements else "NOT ")
                + "EXISTS { MATCH (:Measurement)-[:OF]->(o) }"
            )

        match = IN_CATEGORY if where.category is not None else "MATCH (o:ObjectInstance)"
        query, params = self._keyset(match, "o", clauses, params, first, after)
        (row,) = self._query(
            query + " CALL (page) { UNWIND page AS o" + OBJECT_PARTS + " RETURN collect("
            "{o: o {.*}, category: c.name, file: f {.*}, owner: ou.username}) AS rows }"
            + PAGE_RETURN,
            **params,
        )
        found = {
            r["o"]["id"]: object_record(r["o"], r["category"], r["file"], r["owner"])
            for r in row["rows"]
        }
        ids = row["ids"]
        return Page(tuple(found[i] for i in ids if i in found), *page_info(row))

    def get_setups(self, ids: Sequence[str]) -> list[SetupRecord | None]:
        """Setups by id with their elements, in the order asked (None where unknown)."""
        rows = self._query(READ_SETUPS, ids=list(dict.fromkeys(ids)))
        found = setup_records([r["s"] for r in rows])
        return [found.get(i) for i in ids]

    def _list_setups(self, first: int, after: str | None) -> Page[SetupRecord]:
        query, params = self._keyset("MATCH (s:Setup)", "s", [], {}, first, after)
        (row,) = self._query(
            query
            + " CALL (page) { UNWIND page AS s RETURN collect("
            + SETUP
            + ") AS rows }"
            + PAGE_RETURN,
            **params,
        )
        found = setup_records(row["rows"])
        return Page(tuple(found[i] for i in row["ids"]), *page_info(row))

    def _objects_for(
        self,
        tx: ManagedTransaction,
        todo: Sequence[tuple[int, PlannedUpload, str]],
        owner: UserRecord,
        now: str,
        rows: list[Mapping[str, Any]] | None = None,
    ) -> tuple[dict[int, str], dict[int, list[str]], dict[int, str | None]]:
        """Find or create the objects of ``todo``; ``rows`` are the stored ones, if looked up.

        Returns each upload's object id, its warnings and its object's owner's username.
        """
        if rows is None:
            specs = [u.plan.object for _, u, _ in todo]
            rows = self._run(
                tx,
                LOOKUP,
                owner=owner.id,
                uploads=[],
                keys=sorted({s.identity_key for s in specs if s.identity_key is not None}),
                ids=sorted({s.id for s in specs if s.id is not None}),
            )[0]["objects"]
        found: dict[str, ObjectInstanceRecord] = {}
        by_key: dict[str, str] = {}
        for r in rows:
            record = object_record(r["o"], r["category"], r["file"], r["owner"])
            found[record.id] = record
            by_key[r["o"]["identity_key"]] = record.id
        errors: list[FieldError] = []
        creates: list[dict[str, Any]] = []
        fills: dict[str, dict[str, Any]] = {}
        object_ids: dict[int, str] = {}
        warnings: dict[int, list[str]] = defaultdict(list)
        owners: dict[int, str | None] = {}
        for i, upload, mid in todo:
            spec = upload.plan.object
            path = f"[{i}].object_instance"
            if spec.id is not None:
                by_id = found.get(spec.id)
                if by_id is None:
                    errors.append(FieldError(f"{path}.id", f"no object instance {spec.id!r}"))
                    continue
                record = by_id
            else:
                assert spec.identity_key is not None
                existing_id = by_key.get(spec.identity_key)
                if existing_id is None:
                    new = self._object_create_param(spec, upload.files, owner, mid, now)
                    creates.append(new)
                    by_key[spec.identity_key] = new["props"]["id"]
                    found[new["props"]["id"]] = ObjectInstanceRecord(
                        new["props"]["id"],
                        spec.dataset,
                        spec.dataset_id,
                        spec.maker,
                        spec.common_name,
                        spec.category,
                        spec.other,
                        None,
                        parse_time(now),
                        owner.username,
                    )
                    object_ids[i] = new["props"]["id"]
                    owners[i] = owner.username
                    continue
                record = found[existing_id]
            fill, new_warnings = object_fill_and_warnings(record, spec, owner, path)
            warnings[i].extend(new_warnings)
            if fill:
                fills.setdefault(record.id, {}).update(fill)
                found[record.id] = filled(record, fill)
            object_ids[i] = record.id
            owners[i] = record.owner
        if errors:
            raise DocumentError(errors)
        if creates:
            self._run(tx, CREATE_OBJECTS, objects=creates, owner=owner.id, now=now)
        if fills:
            self._run(
                tx,
                FILL_OBJECTS,
                owner=owner.id,
                now=now,
                fills=[
                    {
                        "id": oid,
                        "category": f.get("category"),
                        "dataset": f.get("dataset"),
                        "dataset_id": f.get("dataset_id"),
                        "props": {
                            k: (canonical_json(v) if k == "other" else v)
                            for k, v in f.items()
                            if k != "category"
                        },
                    }
                    for oid, f in fills.items()
                ],
            )
            moved = sorted(oid for oid, f in fills.items() if f.get("category") is not None)
            if moved:
                # The instances' evidence now counts for another category: the priors changed.
                self._run(
                    tx,
                    "UNWIND $ids AS id MATCH (p:PriorEvidence {object_id: id}) SET p.updated = $now"
                    " WITH count(*) AS touched UNWIND $ids AS id"
                    " MATCH (q:LabelEvidence {object_id: id}) SET q.updated = $now",
                    ids=moved,
                    now=now,
                )
                self._bump_priors_version(tx)
        return object_ids, warnings, owners

    @staticmethod
    def _object_create_param(
        spec: ObjectSpec,
        files: Mapping[str, FileRecord],
        owner: UserRecord,
        mid: str | None,
        now: str,
    ) -> dict[str, Any]:
        f = files.get(spec.file_key) if spec.file_key else None
        return {
            "props": {
                "id": new_id(),
                "identity_key": spec.identity_key,
                "dataset": spec.dataset,
                "dataset_id": spec.dataset_id,
                "maker": spec.maker,
                "common_name": spec.common_name,
                "other": dumps_or_none(spec.other),
                "file_name": spec.file_key,
                "owner_id": owner.id,
                "created": now,
            },
            "dataset": spec.dataset,
            "dataset_id": spec.dataset_id,
            "category": spec.category,
            "file": file_param(f) if f else None,
            "mid": mid,
        }
