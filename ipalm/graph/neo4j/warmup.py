"""Compiling the Neo4j query plans of the service's hot statements before the first request.

Neo4j plans a statement the first time it sees its text and the types of its parameters: the
first uploads and pages after a server start took 0.4-1.8 s where later ones take tens of
milliseconds. A write's statements send their parameters as one map, a read's its lists and
maps (``connection.packed``), so a text has one plan whatever the document's shape, and running
each text once plans it for every later document. ``warm_up`` runs, at start, the statements of
an upload inside a transaction that is then rolled back (nothing is stored, the in-process
caches of known setups are not touched), for documents that take every branch of the write (new
objects of both identities, one filled in and moved to a category, new setups, elements and
algorithms, estimates of both kinds, outputs with values and files, poses and a grasp), and the
reads of a request: the token's user, objects by id, the content and priors versions, a page
and a measurement by id, with and without series."""

from __future__ import annotations

import contextlib
import logging
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from neo4j import ManagedTransaction

from ipalm.graph.documents import parse_measurement_document
from ipalm.graph.model import FileRecord, MeasurementFilter, UserRecord
from ipalm.graph.neo4j.connection import BUMP_CONTENT_VERSION
from ipalm.graph.neo4j.measurements import PendingEntries
from ipalm.graph.normalize import plan_measurement
from ipalm.graph.paging import encode_cursor
from ipalm.graph.store import PlannedUpload
from ipalm.graph.timestamps import format_time, utc_now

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
    {
        # the object of the document before, filled in with a category (and so moved to it),
        # with a grasp, a recording file and a material estimate
        "upload_id": "ipalm-warm-up-3",
        "object_instance": {
            "maker": "ipalm",
            "common_name": "warm-up sponge",
            "category": "sponge",
            "file": "ipalm-warm-up.ply",
        },
        "setup": [
            {
                "type": "microphone",
                "name": "ipalm-warm-up-microphone",
                "output_quantities": ["recording"],
            }
        ],
        "method": "mat-sound",
        "image": "ipalm-warm-up.png",
        "grasp": {
            "translation": [0.4, 0.0, 0.16],
            "rotation": {"quaternion": [1.0, 0.0, 0.0, 0.0]},
            "grasped": True,
        },
        "sensor_outputs": [
            {
                "sensor": "ipalm-warm-up-microphone",
                "quantity": "recording",
                "file": "ipalm-warm-up.wav",
            }
        ],
        "estimates": [
            {
                "property": "material",
                "probabilities": [{"label": "foam", "p": 0.5}, {"label": "plastic", "p": 0.5}],
            },
            {
                "property": "size",
                "elements": [
                    {"name": "x", "mean": 10.0, "std": 1.0, "unit": "cm"},
                    {"name": "y", "mean": 6.0, "std": 1.0, "unit": "cm"},
                    {"name": "z", "mean": 4.0, "std": 1.0, "unit": "cm"},
                ],
            },
        ],
    },
)

#: The files the documents name, as records of blobs (never written: the transaction that
#: refers to them is rolled back).
FILES = {
    name: FileRecord("0" * 64, 1, media, name)
    for name, media in (
        ("ipalm-warm-up.ply", "application/octet-stream"),
        ("ipalm-warm-up.png", "image/png"),
        ("ipalm-warm-up.wav", "audio/wav"),
    )
}

#: The files each of ``DOCUMENTS`` names.
DOCUMENT_FILES: tuple[tuple[str, ...], ...] = ((), (), tuple(FILES))

#: The uploads' owner: never stored (the statements that match it find nothing, which plans
#: them all the same), so that a store without users is warmed up too and no user's data is
#: touched.
OWNER = UserRecord(
    "ipalm-warm-up", "ipalm-warm-up", "ipalm-warm-up@invalid", "ipalm", False, utc_now()
)


class _RollBack(Exception):
    """Ends the warm-up's transaction without committing it."""


def _rolled_back(
    store: Neo4jStore, work: Callable[[ManagedTransaction], None], counted: bool = True
) -> None:
    """Run ``work``, which ends by raising _RollBack, in a write transaction rolled back."""
    with contextlib.suppress(_RollBack):
        store._write(work, counted=counted)


def warm_up(store: Neo4jStore) -> float:
    """Run the hot statements once (the writes rolled back); the seconds it took."""
    started = time.perf_counter()
    vocabulary = store.vocabulary()
    uploads = [
        PlannedUpload(
            plan_measurement(parse_measurement_document(d), vocabulary, names),
            {name: FILES[name] for name in names},
        )
        for d, names in zip(DOCUMENTS, DOCUMENT_FILES, strict=True)
    ]

    sent: dict[str, dict[str, Any]] = {}
    run = store._run

    def recorded(tx: ManagedTransaction, query: str, **params: Any) -> list[Any]:
        sent.setdefault(query, params)
        return run(tx, query, **params)

    def work(tx: ManagedTransaction) -> None:
        store._write_batch(tx, uploads, OWNER, PendingEntries())
        # the content version's own statement, which every other write ends with
        store._run(tx, BUMP_CONTENT_VERSION, shard=0)
        raise _RollBack

    def alone(query: str, params: dict[str, Any]) -> Callable[[ManagedTransaction], None]:
        def work_alone(tx: ManagedTransaction) -> None:
            run(tx, query, **params)
            raise _RollBack

        return work_alone

    try:
        store._run = recorded  # type: ignore[method-assign]
        try:
            _rolled_back(store, work)
        finally:
            del store._run
        # Neo4j appears to key a plan by whether the transaction has changed anything yet, too
        # (measured: after the upload above alone, four statements were planned again on the
        # first upload; Neo4j's documentation does not say so). In the transaction above every
        # statement after the first write saw changes, but in an upload to stored objects,
        # setups and algorithms the creating statement is the first to change anything. Each
        # text again, alone in a transaction of its own, plans it without changes as well.
        for query, params in sent.items():
            _rolled_back(store, alone(query, params), counted=False)
    except Exception:  # a warm-up that fails leaves the plans to the first request
        log.warning("warming up the Neo4j upload statements failed", exc_info=True)
    store.user_for_token("0" * 64)
    store.get_object_instances(["ipalm-warm-up"])
    store.content_version()
    store.priors_version()
    later = encode_cursor(format_time(utc_now()), "ipalm-warm-up")
    for series in (True, False):
        for order in ("created", "-created"):
            for after in (None, later):  # the first page, and one after it
                store.list_measurements(MeasurementFilter(), 50, after, order, series)
        store.get_measurements(["ipalm-warm-up"], series)
    return time.perf_counter() - started
