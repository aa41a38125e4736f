"""The SQLite backend's object instances, their same-object links, and setups."""

from __future__ import annotations

import json
from collections import defaultdict
from collections.abc import Mapping, Sequence
from dataclasses import replace
from typing import Any

from ipalm.graph.errors import DocumentError, FieldError, NotFound
from ipalm.graph.model import (
    FileRecord,
    ObjectFilter,
    ObjectInstanceRecord,
    Page,
    SetupElementRecord,
    SetupRecord,
    UserRecord,
)
from ipalm.graph.normalize import (
    ObjectSpec,
    canonical_json,
    dumps_or_none,
    loads_or_none,
)
from ipalm.graph.sqlite.connection import SQLiteConnection
from ipalm.graph.sqlite.rows import (
    IN_CATEGORY_OR_BELOW,
    OBJECT_SELECT,
    OBJECT_SELECT_KEYED,
    chunks,
    object_record,
    placeholders,
)
from ipalm.graph.timestamps import format_time, new_id, parse_time, utc_now
from ipalm.graph.validation import object_fill_and_warnings


class SQLiteObjects(SQLiteConnection):
    """Object instances and setups."""

    def get_object_instances(self, ids: Sequence[str]) -> list[ObjectInstanceRecord | None]:
        """Objects by id, in the order asked (None where unknown)."""
        found: dict[str, ObjectInstanceRecord] = {}
        unique = list(dict.fromkeys(ids))
        for chunk in chunks(unique):
            for r in self._q(f"{OBJECT_SELECT} WHERE o.id IN ({placeholders(len(chunk))})", chunk):
                found[r[0]] = object_record(r)
        return [found.get(i) for i in ids]

    def _object_by_identity_key(self, key: str) -> ObjectInstanceRecord | None:
        rows = self._q(f"{OBJECT_SELECT} WHERE o.identity_key = ?", (key,))
        return object_record(rows[0]) if rows else None

    def _upsert_object(self, spec: ObjectSpec, owner: UserRecord) -> tuple[str, bool, list[str]]:
        warnings: list[str] = []
        errors: list[FieldError] = []
        with self._write():
            known = self._prefetch_objects([spec])
            existed = spec.identity_key in known
            object_id = self._object_for(
                spec,
                owner,
                format_time(utc_now()),
                known,
                warnings,
                {},
                None,
                "object_instance",
                errors,
            )
            if errors:
                raise DocumentError(errors)
        return object_id, existed, warnings

    def _link_same_objects(self, a: str, b: str, by_id: str | None) -> None:
        with self._write():
            found = self.get_object_instances([a, b])
            for name, record in zip(("a", "b"), found, strict=True):
                if record is None:
                    raise NotFound(f"no object instance {a if name == 'a' else b!r}")
            low, high = sorted((a, b))
            self._q(
                "INSERT OR IGNORE INTO same_object (a, b, created, created_by) VALUES (?, ?, ?, ?)",
                (low, high, format_time(utc_now()), by_id),
            )
            self._bump_priors_version()

    def same_object_link(self, a: str, b: str) -> tuple[bool, str | None]:
        """Whether the two are linked directly, and by whom."""
        low, high = sorted((a, b))
        rows = self._q(
            "SELECT u.username FROM same_object s LEFT JOIN users u ON u.id = s.created_by"
            " WHERE s.a = ? AND s.b = ?",
            (low, high),
        )
        return (True, rows[0][0]) if rows else (False, None)

    def unmark_same_object(self, a: str, b: str) -> bool:
        """Delete the direct link of the two."""
        low, high = sorted((a, b))
        with self._write() as conn:
            self.round_trips += 1
            cursor = conn.execute("DELETE FROM same_object WHERE a = ? AND b = ?", (low, high))
            if cursor.rowcount == 0:
                return False
            self._bump_priors_version()
            return True

    def same_objects(self, object_id: str) -> list[str]:
        """Ids of every instance linked to this one, directly or through others, sorted."""
        rows = self._q(
            "WITH RECURSIVE edges(x, y) AS (SELECT a, b FROM same_object UNION ALL"
            " SELECT b, a FROM same_object), reach(n) AS (SELECT ? UNION"
            " SELECT y FROM edges JOIN reach ON x = reach.n) SELECT n FROM reach WHERE n != ?"
            " ORDER BY n",
            (object_id, object_id),
        )
        return [r[0] for r in rows]

    def same_object_links(self) -> list[tuple[str, str]]:
        """Every stored same-object link as its sorted pair of ids, sorted (one query)."""
        return [(r[0], r[1]) for r in self._q("SELECT a, b FROM same_object ORDER BY a, b")]

    def _list_object_instances(
        self, where: ObjectFilter, first: int, after: str | None
    ) -> Page[ObjectInstanceRecord]:
        clauses: list[str] = []
        params: list[Any] = []
        if where.dataset is not None:
            clauses.append("o.dataset = ?")
            params.append(where.dataset)
        if where.category is not None:
            clauses.append(IN_CATEGORY_OR_BELOW)
            params.append(where.category)
        if where.search:
            clauses.append(
                "instr(lower(coalesce(o.dataset, '') || ' ' || coalesce(o.dataset_id, '') || ' '"
                " || coalesce(o.maker, '') || ' ' || coalesce(o.common_name, '')), ?) > 0"
            )
            params.append(where.search.lower())
        if where.has_measurements is not None:
            clauses.append(
                ("" if where.has_measurements else "NOT ")
                + "EXISTS (SELECT 1 FROM measurements m WHERE m.object_id = o.id)"
            )
        rows, total, end, has_next = self._keyset_page(
            "object_instances o", "o", clauses, params, first, after
        )
        items = [r for r in self.get_object_instances(rows) if r is not None]
        return Page(tuple(items), total, end, has_next)

    def get_setups(self, ids: Sequence[str]) -> list[SetupRecord | None]:
        """Setups by id with their elements, in the order asked (None where unknown)."""
        unique = list(dict.fromkeys(ids))
        known = {
            r[0]
            for chunk in chunks(unique)
            for r in self._q(
                f"SELECT id FROM setups WHERE id IN ({placeholders(len(chunk))})", chunk
            )
        }
        setups = self._setups([i for i in unique if i in known]) if known else {}
        return [setups.get(i) for i in ids]

    def _list_setups(self, first: int, after: str | None) -> Page[SetupRecord]:
        ids, total, end, has_next = self._keyset_page("setups s", "s", [], [], first, after)
        setups = self._setups(ids) if ids else {}
        return Page(tuple(setups[i] for i in ids), total, end, has_next)

    def _setups(self, setup_ids: Sequence[str]) -> dict[str, SetupRecord]:
        elements: dict[str, list[SetupElementRecord]] = defaultdict(list)
        rows = self._q(
            "SELECT sm.setup_id, e.id, e.type, e.name, e.parameters, e.output_quantities"
            " FROM setup_members sm JOIN setup_elements e ON e.id = sm.element_id"
            f" WHERE sm.setup_id IN ({placeholders(len(setup_ids))}) ORDER BY e.type, e.name, e.id",
            setup_ids,
        )
        for r in rows:
            elements[r[0]].append(
                SetupElementRecord(r[1], r[2], r[3], loads_or_none(r[4]), tuple(json.loads(r[5])))
            )
        created = {
            r[0]: parse_time(r[1])
            for r in self._q(
                f"SELECT id, created FROM setups WHERE id IN ({placeholders(len(setup_ids))})",
                setup_ids,
            )
        }
        return {sid: SetupRecord(sid, tuple(elements[sid]), created.get(sid)) for sid in setup_ids}

    def _prefetch_objects(self, specs: Sequence[ObjectSpec]) -> dict[str, ObjectInstanceRecord]:
        """The stored objects the specs name, keyed by identity key and by id, in one query."""
        keys = sorted({s.identity_key for s in specs if s.identity_key is not None})
        ids = sorted({s.id for s in specs if s.id is not None})
        known: dict[str, ObjectInstanceRecord] = {}
        for column, values in (("identity_key", keys), ("id", ids)):
            for chunk in chunks(values):
                for r in self._q(
                    f"{OBJECT_SELECT_KEYED} WHERE o.{column} IN ({placeholders(len(chunk))})",
                    chunk,
                ):
                    record = object_record(r[1:])
                    known[r[0]] = known[record.id] = record
        return known

    def _object_for(
        self,
        spec: ObjectSpec,
        owner: UserRecord,
        now: str,
        known: dict[str, ObjectInstanceRecord],
        warnings: list[str],
        files: Mapping[str, FileRecord],
        measurement_id: str | None,
        path: str,
        errors: list[FieldError],
    ) -> str:
        """Find or create the object of ``spec`` inside the current write transaction.

        ``known`` holds the objects already read or written in this transaction (see
        ``_prefetch_objects``), keyed by identity key and by id; it is kept up to date.
        """
        key = spec.id if spec.id is not None else spec.identity_key
        assert key is not None
        existing = known.get(key)
        if existing is None:
            if spec.id is not None:
                errors.append(FieldError(f"{path}.id", f"no object instance {spec.id!r}"))
                return ""
            record = self._create_object(spec, owner, now, files, measurement_id)
            known[key] = known[record.id] = record
            return record.id
        fill, new_warnings = object_fill_and_warnings(existing, spec, owner, path)
        warnings.extend(new_warnings)
        if fill:
            if "category" in fill:
                self._ensure_names("category", [fill["category"]], owner.id, measurement_id, now)
                # The instance's evidence now counts for another category: the priors changed.
                for table in ("prior_continuous", "prior_labels"):
                    self._q(
                        f"UPDATE {table} SET updated = ? WHERE object_id = ?", (now, existing.id)
                    )
                self._bump_priors_version()
            if "dataset" in fill:
                self._ensure_names("dataset", [fill["dataset"]], None, None, now)
            values = [canonical_json(v) if k == "other" else v for k, v in fill.items()]
            assignments = ", ".join(f"{name} = ?" for name in fill)
            self._q(
                f"UPDATE object_instances SET {assignments} WHERE id = ?",
                (*values, existing.id),
            )
            filled = replace(existing, **fill)
            known[existing.id] = filled
            for other_key, record in list(known.items()):
                if record.id == existing.id:
                    known[other_key] = filled
        return existing.id

    def _create_object(
        self,
        spec: ObjectSpec,
        owner: UserRecord,
        now: str,
        files: Mapping[str, FileRecord],
        measurement_id: str | None,
    ) -> ObjectInstanceRecord:
        object_id = new_id()
        if spec.dataset:
            self._ensure_names("dataset", [spec.dataset], None, None, now)
        if spec.category:
            self._ensure_names("category", [spec.category], owner.id, measurement_id, now)
        f = files.get(spec.file_key) if spec.file_key else None
        if f is not None:
            self._q(
                "INSERT OR IGNORE INTO files VALUES (?, ?, ?, ?)",
                (f.sha256, f.size, f.media_type, now),
            )
        self._q(
            "INSERT INTO object_instances VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
            (
                object_id,
                spec.identity_key,
                spec.dataset,
                spec.dataset_id,
                spec.maker,
                spec.common_name,
                spec.category,
                dumps_or_none(spec.other),
                f.sha256 if f else None,
                spec.file_key,
                owner.id,
                now,
            ),
        )
        return ObjectInstanceRecord(
            object_id,
            spec.dataset,
            spec.dataset_id,
            spec.maker,
            spec.common_name,
            spec.category,
            spec.other,
            f,
            parse_time(now),
            owner.username,
        )
