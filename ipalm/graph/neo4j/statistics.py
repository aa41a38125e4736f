"""The Neo4j backend's priors' statistics, reference tables and the priors' version."""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from datetime import datetime
from typing import Any

from neo4j import ManagedTransaction

from ipalm.graph.evidence import ContinuousStat, EvidenceDelta, LabelStat, apply_delta
from ipalm.graph.model import ReferenceTableRecord
from ipalm.graph.neo4j.connection import (
    BUMP_PRIORS_VERSION,
    Neo4jConnection,
)
from ipalm.graph.neo4j.rows import Evidence
from ipalm.graph.normalize import canonical_json
from ipalm.graph.timestamps import format_time, parse_time, utc_now

#: Write-locks the existing statistics nodes of ``$ckeys`` and ``$lkeys`` in key order, then
#: returns them as ``c`` and ``l`` (alone, or after a query's ``WITH``). Locking before
#: reading means two transactions updating one instance never lose an update; two creating
#: the same node meet the uniqueness constraint, and the loser is retried.
LOCK_EVIDENCE = (
    "CALL () { UNWIND $ckeys AS k MATCH (p:PriorEvidence {key: k}) SET p._LOCK_ = true"
    " RETURN collect(p {.*}) AS c }"
    " CALL () { UNWIND $lkeys AS k MATCH (q:LabelEvidence {key: k}) SET q._LOCK_ = true"
    " RETURN collect(q {.*}) AS l }"
    " RETURN c, l"
)


def evidence_keys(delta: EvidenceDelta) -> dict[str, list[str]]:
    """The ``LOCK_EVIDENCE`` parameters of a delta (keys sorted: the order locks are taken)."""
    return {"ckeys": delta.continuous_keys(), "lkeys": delta.label_keys()}


class Neo4jStatistics(Neo4jConnection):
    """The priors' sufficient statistics and reference tables."""

    @staticmethod
    def _continuous_stat(p: Mapping[str, Any]) -> ContinuousStat:
        return ContinuousStat(
            p["object_id"],
            p["property"],
            p["element"],
            p["source"],
            p["setup_id"],
            p["n"],
            p["w"],
            p["s"],
            p["floored"],
            p["assumed"],
            parse_time(p["updated"]),
        )

    @staticmethod
    def _label_stat(p: Mapping[str, Any]) -> LabelStat:
        row = LabelStat(
            p["object_id"],
            p["property"],
            p["source"],
            p["setup_id"],
            updated=parse_time(p["updated"]),
        )
        row.load_state(p["state"])
        return row

    def _apply_evidence(self, tx: ManagedTransaction, delta: EvidenceDelta, now: datetime) -> None:
        """Update the statistics nodes a delta touches, inside ``tx`` (two queries)."""
        if not delta:
            return
        rows = self._run(tx, LOCK_EVIDENCE, **evidence_keys(delta))
        self._update_evidence(tx, delta, self._locked(rows[0]), now)

    def _locked(self, row: Mapping[str, Any]) -> Evidence:
        """The statistics read by ``LOCK_EVIDENCE``, by key."""
        return (
            {p["key"]: self._continuous_stat(p) for p in row["c"]},
            {q["key"]: self._label_stat(q) for q in row["l"]},
        )

    def _update_evidence(
        self,
        tx: ManagedTransaction,
        delta: EvidenceDelta,
        stored: Evidence,
        now: datetime,
        last: bool = False,
    ) -> None:
        """Apply ``delta`` to the ``stored`` statistics it touches, locked and read by
        ``LOCK_EVIDENCE``, write the changed ones and bump the priors' version (one query;
        ``last``: the transaction's last statement, which bumps the content version too)."""
        if not delta and not last:
            return
        # As the last statement it runs without a delta too (writing nothing, leaving the
        # priors' version): an upload then sends the same statements whatever it holds.
        changed_c, changed_l = apply_delta(delta, *stored, now) if delta else ([], [])
        self._write_stats(tx, changed_c, changed_l, bump=bool(delta), last=last)

    def priors_version(self) -> int:
        """The counter of changes to what priors are computed from.

        The changes counted by the PriorsVersion node of stores written before they were
        PriorsChange nodes, plus those nodes (from the count store: one lookup).
        """
        rows = self._query(
            "OPTIONAL MATCH (v:PriorsVersion {id: 1})"
            " RETURN coalesce(v.n, 0) + COUNT { (:PriorsChange) } AS n"
        )
        return int(rows[0]["n"])

    def _write_stats(
        self,
        tx: ManagedTransaction,
        continuous: Sequence[ContinuousStat],
        labels: Sequence[LabelStat],
        bump: bool = False,
        last: bool = False,
    ) -> None:
        """Write statistics rows (and, with ``bump``, bump the priors' version) in one query;
        ``last``: the transaction's last statement, which bumps the content version too
        (``_run_last``). One text either way (``bump`` is a parameter)."""
        (self._run_last if last else self._run)(
            tx,
            "CALL () { UNWIND $c AS r MERGE (p:PriorEvidence {key: r.key})"
            " SET p += r REMOVE p._LOCK_ }"
            " CALL () { UNWIND $l AS r MERGE (p:LabelEvidence {key: r.key})"
            " SET p += r REMOVE p._LOCK_ }"
            " FOREACH (_ IN CASE WHEN $bump THEN [1] ELSE [] END | " + BUMP_PRIORS_VERSION + ")",
            bump=bump,
            c=[
                {
                    "key": r.key,
                    "object_id": r.object_id,
                    "property": r.property_name,
                    "element": r.element,
                    "source": r.source,
                    "setup_id": r.setup_id,
                    "n": r.n,
                    "w": r.w,
                    "s": r.s,
                    "floored": r.floored,
                    "assumed": r.assumed,
                    "updated": format_time(r.updated or utc_now()),
                }
                for r in continuous
            ],
            l=[
                {
                    "key": r.key,
                    "object_id": r.object_id,
                    "property": r.property_name,
                    "source": r.source,
                    "setup_id": r.setup_id,
                    "state": r.state_json(),
                    "updated": format_time(r.updated or utc_now()),
                }
                for r in labels
            ],
        )

    def _stats_query(
        self,
        label: str,
        property: str,
        element: str | None,
        categories: Sequence[str] | None,
        object_ids: Sequence[str] | None,
    ) -> list[dict[str, Any]]:
        query = ""
        params: dict[str, Any] = {"property": property, "element": element}
        where = ["p.property = $property"]
        if element is not None:
            where.append("p.element = $element")
        if categories is not None:
            query += (
                "MATCH (o:ObjectInstance)-[:INSTANCE_OF]->(c:Category) WHERE c.name IN $categories"
                " WITH collect(o.id) AS ids "
            )
            where.append("p.object_id IN ids")
            params["categories"] = list(categories)
        if object_ids is not None:
            where.append("p.object_id IN $object_ids")
            params["object_ids"] = list(object_ids)
        query += f"MATCH (p:{label}) WHERE " + " AND ".join(where) + " RETURN p {.*} AS p"
        return [r["p"] for r in self._query(query, **params)]

    def continuous_stats(
        self,
        property: str,
        *,
        element: str | None = None,
        categories: Sequence[str] | None = None,
        object_ids: Sequence[str] | None = None,
    ) -> list[ContinuousStat]:
        """The stored statistics of a continuous property, in one query."""
        rows = self._stats_query("PriorEvidence", property, element, categories, object_ids)
        return [self._continuous_stat(p) for p in rows]

    def label_stats(
        self,
        property: str,
        *,
        categories: Sequence[str] | None = None,
        object_ids: Sequence[str] | None = None,
    ) -> list[LabelStat]:
        """The stored statistics of a categorical property, in one query."""
        rows = self._stats_query("LabelEvidence", property, None, categories, object_ids)
        return [self._label_stat(p) for p in rows]

    def _replace_prior_stats(
        self, continuous: Sequence[ContinuousStat], labels: Sequence[LabelStat]
    ) -> None:
        def work(tx: ManagedTransaction) -> None:
            self._run(tx, "MATCH (p:PriorEvidence) DELETE p")
            self._run(tx, "MATCH (p:LabelEvidence) DELETE p")
            self._write_stats(tx, continuous, labels, bump=True, last=True)

        self._write(work)

    def put_reference_table(
        self, name: str, body: Mapping[str, Any], source: str, weight: float
    ) -> bool:
        """Store a reference table unless one of that name exists."""
        rows = self._write(
            lambda tx: self._run(
                tx,
                "MERGE (t:ReferenceTable {name: $name}) ON CREATE SET t.body = $body,"
                " t.source = $source, t.weight = $weight, t.created = $now, t.new = true"
                " WITH t, coalesce(t.new, false) AS created REMOVE t.new"
                " WITH created CALL (created) { WITH created WHERE created"
                " " + BUMP_PRIORS_VERSION + " }"
                " RETURN created",
                name=name,
                body=canonical_json(dict(body)),
                source=source,
                weight=float(weight),
                now=format_time(utc_now()),
            )
        )
        return bool(rows[0]["created"])

    def reference_tables(self) -> list[ReferenceTableRecord]:
        """Every stored reference table, by name."""
        return [
            ReferenceTableRecord(
                r["t"]["name"],
                json.loads(r["t"]["body"]),
                r["t"]["source"],
                r["t"]["weight"],
                parse_time(r["t"]["created"]),
            )
            for r in self._query("MATCH (t:ReferenceTable) RETURN t {.*} AS t ORDER BY t.name")
        ]
