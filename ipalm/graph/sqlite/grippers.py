"""The SQLite backend's gripper registry."""

from __future__ import annotations

from collections.abc import Sequence
from datetime import datetime
from typing import Any

from ipalm.graph.grippers import GripperRecord, GripperSpec, spec_from_json
from ipalm.graph.model import UserRecord
from ipalm.graph.normalize import canonical_json
from ipalm.graph.sqlite.connection import SQLiteConnection
from ipalm.graph.timestamps import format_time, parse_time
from ipalm.graph.validation import check_gripper_change


class SQLiteGrippers(SQLiteConnection):
    """Registered parallel-jaw grippers."""

    _GRIPPER_SELECT = (
        "SELECT g.spec, g.builtin, u.username, g.created, g.updated FROM grippers g"
        " LEFT JOIN users u ON u.id = g.owner_id"
    )

    @staticmethod
    def _gripper_record(r: Sequence[Any]) -> GripperRecord:
        return GripperRecord(
            spec_from_json(r[0]), bool(r[1]), r[2], parse_time(r[3]), parse_time(r[4])
        )

    def _upsert_gripper(
        self, spec: GripperSpec, user: UserRecord, now: datetime
    ) -> tuple[GripperRecord, bool]:
        stamp = format_time(now)
        with self._write():
            rows = self._q(
                "SELECT u.username FROM grippers g LEFT JOIN users u ON u.id = g.owner_id"
                " WHERE g.name = ?",
                (spec.name,),
            )
            count = 0 if rows else int(self._q("SELECT count(*) FROM grippers")[0][0])
            check_gripper_change(spec.name, bool(rows), rows[0][0] if rows else None, count, user)
            if rows:
                self._q(
                    "UPDATE grippers SET spec = ?, updated = ? WHERE name = ?",
                    (canonical_json(spec.to_json()), stamp, spec.name),
                )
            else:
                self._q(
                    "INSERT INTO grippers (name, spec, builtin, owner_id, created, updated)"
                    " VALUES (?, ?, 0, ?, ?, ?)",
                    (spec.name, canonical_json(spec.to_json()), user.id, stamp, stamp),
                )
            record = self.gripper(spec.name)
        assert record is not None
        return record, not rows

    def grippers(self) -> list[GripperRecord]:
        """Every registered gripper, by name."""
        return [self._gripper_record(r) for r in self._q(f"{self._GRIPPER_SELECT} ORDER BY g.name")]

    def gripper(self, name: str) -> GripperRecord | None:
        """The gripper of that name, if registered."""
        rows = self._q(f"{self._GRIPPER_SELECT} WHERE g.name = ?", (name,))
        return self._gripper_record(rows[0]) if rows else None
