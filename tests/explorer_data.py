"""What the explorer's tests browse: the reference data plus uploaded measurements, files,
grasp proposals and a same-object link."""

from __future__ import annotations

import io
import struct
import wave
import zlib
from dataclasses import dataclass

from ipalm.graph.model import GraspOutcome, GraspProposalInput
from ipalm.graph.samples import legacy_shaped_document, sample_files
from ipalm.graph.store import GraphStore, UploadItem
from ipalm.priors.seed import seed_reference_data

#: A name with every character that must be escaped, in HTML and inside a <script>.
NASTY_NAME = "<b>mug</b></script><script>alert('x')</script> & \"quoted\""


def png(width: int = 8, height: int = 8) -> bytes:
    """A small valid PNG (a grey gradient)."""
    raw = b"".join(
        b"\x00" + bytes((x * 30 + y * 10) % 256 for x in range(width)) for y in range(height)
    )

    def chunk(kind: bytes, data: bytes) -> bytes:
        body = kind + data
        return struct.pack(">I", len(data)) + body + struct.pack(">I", zlib.crc32(body))

    header = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", header)
        + chunk(b"IDAT", zlib.compress(raw))
        + chunk(b"IEND", b"")
    )


def wav(samples: int = 800) -> bytes:
    """A short valid WAV (silence)."""
    out = io.BytesIO()
    with wave.open(out, "wb") as w:
        w.setnchannels(1)
        w.setsampwidth(2)
        w.setframerate(8000)
        w.writeframes(b"\x00\x00" * samples)
    return out.getvalue()


@dataclass(frozen=True)
class Browsed:
    """Ids of what the tests look at."""

    banana: str
    sample: str
    nasty: str
    image_measurement: str
    audio_measurement: str
    series_measurement: str


def populate(store: GraphStore, uploads: int = 40, user: str = "alice") -> Browsed:
    """Seed the reference data and upload ``uploads`` sample documents (with real image and
    audio files), a document for an object with a nasty name, and grasp proposals."""
    seed_reference_data(store)
    if store.get_user(user) is None:
        store.create_user(user, f"{user}@example.org", "CTU")
    items = []
    for i in range(uploads):
        doc = legacy_shaped_document(i, object_count=8)
        files = sample_files(doc)
        files = {k: png() if k.endswith(".png") else wav() for k in files}
        items.append(UploadItem(doc, files, {}))
    nasty = legacy_shaped_document(2, object_count=8)
    nasty["upload_id"] = "nasty-1"
    nasty["object_instance"] = {
        "dataset": "sample",
        "dataset_id": "nasty",
        "common_name": NASTY_NAME,
        "category": "mug",
    }
    items.append(UploadItem(nasty, {}, {}))
    results = store.write_measurements(items, user)
    banana = store.find_object_instance(dataset="ycb", dataset_id="011_banana")
    sample = store.find_object_instance(dataset="sample", dataset_id="obj_0000")
    nasty_obj = store.find_object_instance(dataset="sample", dataset_id="nasty")
    assert banana is not None and sample is not None and nasty_obj is not None
    store.mark_same_object(sample.id, banana.id)
    proposals = store.write_grasp_proposals(
        banana.id,
        "robotiq_2f85",
        [
            GraspProposalInput(
                translation=(0.0, 0.0, 0.01 * k),
                rotation=(0.0, 0.0, 0.0, 1.0),
                width=0.04,
                approach=(0.0, 0.0, -1.0),
                score=0.9 - 0.1 * k,
            )
            for k in range(3)
        ],
        user,
    )
    store.record_grasp_outcome(
        proposals[0].id, GraspOutcome(success=True, lifted_height=0.2), None, user
    )
    ids = [r.measurement_id for r in results]
    # legacy_shaped_document cycles cat-vision (image), mat-sound (audio), density, elasticity
    return Browsed(banana.id, sample.id, nasty_obj.id, ids[0], ids[1], ids[3])
