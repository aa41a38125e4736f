"""Shared pieces of the input-hardening tests: a small valid document and raw store writes."""

from __future__ import annotations

import copy
from typing import Any

from ipalm.graph.store import GraphStore

DOCUMENT: dict[str, Any] = {
    "upload_id": "hardening-1",
    "object_instance": {
        "dataset": "lab",
        "dataset_id": "obj-1",
        "common_name": "a mug",
        "category": "mug",
    },
    "setup": [{"type": "scale", "name": "kern_pcb"}],
    "estimates": [{"property": "mass", "elements": [{"mean": 0.3, "std": 0.01, "unit": "kg"}]}],
}


def document(**changes: Any) -> dict[str, Any]:
    """A copy of ``DOCUMENT`` with top-level keys replaced."""
    doc = copy.deepcopy(DOCUMENT)
    doc.update(changes)
    return doc


def set_stored_measured_at(store: GraphStore, measurement_id: str, text: str) -> None:
    """Overwrite a measurement's stored ``measured_at`` text as an older store may hold it."""
    if store.backend == "sqlite":
        with store._write() as conn:  # type: ignore[attr-defined]
            conn.execute(
                "UPDATE measurements SET measured_at = ? WHERE id = ?", (text, measurement_id)
            )
    else:
        store._write(  # type: ignore[attr-defined]
            lambda tx: tx.run(
                "MATCH (m:Measurement {id: $id}) SET m.measured_at = $t", id=measurement_id, t=text
            ).consume()
        )
