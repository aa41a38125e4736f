"""Compiling the Neo4j query plans of the service's hot statements before the first request.

Neo4j plans a statement the first time it sees its text (and the types of its parameters):
the first uploads and pages after a server start took 0.4-1.8 s where later ones take tens
of milliseconds. ``warm_up`` runs, at start, the statements of an upload inside a transaction
that is then rolled back (nothing is stored, the in-process caches of known setups are not
touched), and the reads of a page and of a measurement by id, with and without series.
"""

from __future__ import annotations

import logging
import time
from typing import TYPE_CHECKING, Any

from neo4j import ManagedTransaction

from ipalm.graph.documents import parse_measurement_document
from ipalm.graph.model import MeasurementFilter
from ipalm.graph.neo4j.measurements import PendingEntries
from ipalm.graph.normalize import plan_measurement
from ipalm.graph.store import PlannedUpload

if TYPE_CHECKING:
    from ipalm.graph.neo4j.store import Neo4jStore

log = logging.getLogger("ipalm.store")

#: Documents shaped as real uploads: a categorical estimate from an image, a continuous one
#: with raw series and a grasp.
DOCUMENTS: tuple[dict[str, Any], ...] = (
    {
        "upload_id": "ipalm-warm-up-1",
        "object_instance": {"dataset": "ipalm-warm-up", "dataset_id": "1", "category": "mug"},
        "setup": [
            {"type": "camera", "name": "ipalm-warm-up-camera", "output_quantities": ["image"]},
            {"type": "algorithm", "name": "https://example.org/ipalm-warm-up"},
        ],
        "method": "cat-vision",
        "object_pose": {
            "translation": [0.4, 0.0, 0.1],
            "rotation": {"euler": [180.0, 0.0, 0.0], "unit": "deg"},
        },
        "estimates": [
            {
                "property": "category",
                "algorithm": {"repository": "https://example.org/ipalm-warm-up"},
                "probabilities": [{"label": "mug", "p": 0.75}, {"label": "bowl", "p": 0.25}],
            }
        ],
    },
    {
        "upload_id": "ipalm-warm-up-2",
        "object_instance": {"maker": "ipalm", "common_name": "warm-up sponge"},
        "setup": [
            {
                "type": "gripper",
                "name": "ipalm-warm-up-gripper",
                "output_quantities": ["position", "time"],
            }
        ],
        "method": "elasticity",
        "gripper_pose": {
            "translation": [0.4, 0.0, 0.16],
            "rotation": {"euler": [180.0, 0.0, 0.0], "unit": "deg"},
            "grasped": True,
        },
        "sensor_outputs": [
            {"sensor": "ipalm-warm-up-gripper", "quantity": "position", "values": [0.1, 0.2]},
            {"sensor": "ipalm-warm-up-gripper", "quantity": "time", "unit": "s", "values": [1, 2]},
        ],
        "estimates": [
            {"property": "elasticity", "elements": [{"mean": 5e4, "std": 4e3, "unit": "Pa"}]},
            {"property": "mass", "elements": [{"mean": 20.0, "std": 1.0, "unit": "g"}]},
        ],
    },
)


class _RollBack(Exception):
    """Ends the warm-up's transaction without committing it."""


def warm_up(store: Neo4jStore) -> float:
    """Run the hot statements once (the writes rolled back); the seconds it took. Does
    nothing to a store without users (nothing can be uploaded to it yet)."""
    started = time.perf_counter()
    users = store._query("MATCH (u:User) RETURN u.username AS name LIMIT 1")
    if users:
        owner = store.require_user(users[0]["name"])
        vocabulary = store.vocabulary()
        uploads = [
            PlannedUpload(plan_measurement(parse_measurement_document(d), vocabulary, ()), {})
            for d in DOCUMENTS
        ]

        def work(tx: ManagedTransaction) -> None:
            store._write_batch(tx, uploads, owner, PendingEntries())
            raise _RollBack

        try:
            store._write(work)
        except _RollBack:
            pass
        except Exception:  # a warm-up that fails leaves the plans to the first request
            log.warning("warming up the Neo4j upload statements failed", exc_info=True)
    for series in (True, False):
        for order in ("created", "-created"):
            store.list_measurements(MeasurementFilter(), 50, None, order, series)
        store.get_measurements(["ipalm-warm-up"], series)
    return time.perf_counter() - started
