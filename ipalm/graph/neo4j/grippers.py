"""The Neo4j backend's gripper registry: ``(:Gripper {name, spec, builtin, created, updated})``,
owned through ``(:User)-[:OWNS]->(:Gripper)`` (the built-in ones have no owner)."""

from __future__ import annotations

from datetime import datetime
from typing import Any

from neo4j import ManagedTransaction

from ipalm.graph.grippers import GripperRecord, GripperSpec, spec_from_json
from ipalm.graph.model import UserRecord
from ipalm.graph.neo4j.connection import Neo4jConnection
from ipalm.graph.normalize import canonical_json
from ipalm.graph.timestamps import format_time, parse_time
from ipalm.graph.validation import check_gripper_change

_RETURN = (
    " OPTIONAL MATCH (u:User)-[:OWNS]->(g)"
    " RETURN g.spec AS spec, g.builtin AS builtin, u.username AS owner,"
    " g.created AS created, g.updated AS updated"
)


def _record(r: Any) -> GripperRecord:
    return GripperRecord(
        spec_from_json(r["spec"]),
        bool(r["builtin"]),
        r["owner"],
        parse_time(r["created"]),
        parse_time(r["updated"]),
    )


class Neo4jGrippers(Neo4jConnection):
    """Registered parallel-jaw grippers."""

    def _upsert_gripper(
        self, spec: GripperSpec, user: UserRecord, now: datetime
    ) -> tuple[GripperRecord, bool]:
        stamp = format_time(now)
        text = canonical_json(spec.to_json())

        def work(tx: ManagedTransaction) -> tuple[GripperRecord, bool]:
            found = self._run(
                tx,
                "OPTIONAL MATCH (g:Gripper {name: $name}) OPTIONAL MATCH (u:User)-[:OWNS]->(g)"
                " RETURN g IS NOT NULL AS exists, u.username AS owner,"
                " COUNT { (:Gripper) } AS n",
                name=spec.name,
            )[0]
            check_gripper_change(spec.name, found["exists"], found["owner"], found["n"], user)
            if found["exists"]:
                self._run(
                    tx,
                    "MATCH (g:Gripper {name: $name}) SET g.spec = $spec, g.updated = $now",
                    name=spec.name,
                    spec=text,
                    now=stamp,
                )
            else:
                self._run(
                    tx,
                    "MATCH (u:User {id: $user}) CREATE (u)-[:OWNS]->(:Gripper {name: $name,"
                    " spec: $spec, builtin: false, created: $now, updated: $now})",
                    user=user.id,
                    name=spec.name,
                    spec=text,
                    now=stamp,
                )
            (row,) = self._run(tx, "MATCH (g:Gripper {name: $name})" + _RETURN, name=spec.name)
            return _record(row), not found["exists"]

        return self._write(work)

    def grippers(self) -> list[GripperRecord]:
        """Every registered gripper, by name."""
        rows = self._query("MATCH (g:Gripper) WITH g" + _RETURN)
        return sorted((_record(r) for r in rows), key=lambda g: g.name)

    def gripper(self, name: str) -> GripperRecord | None:
        """The gripper of that name, if registered."""
        rows = self._query("MATCH (g:Gripper {name: $name})" + _RETURN, name=name)
        return _record(rows[0]) if rows else None
