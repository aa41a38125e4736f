"""What the explorer's tests browse: the reference data plus uploaded measurements, files,
grasp proposals and a same-object link."""

from __future__ import annotations

import io
import struct
import wave
import zlib
from dataclasses import dataclass

from ipalm.benchmark import seed_benchmark
from ipalm.benchmark.service import submit_estimates, submit_file
from ipalm.benchmark.submissions import parse_submission, scaled_truth_csv
from ipalm.benchmark.tasks import load_task
from ipalm.graph.model import GraspOutcome, GraspProposalInput
from ipalm.graph.store import GraphStore, UploadItem
from ipalm.priors.seed import seed_reference_data
from tests.samples import legacy_shaped_document, sample_files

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


def submit_mass(
    store: GraphStore, setup: str, modality: str, scale: float, rel_std: float, algorithm: str
) -> None:
    """A ycb-mass submission of the first 40 objects (of 74: enough to be ranked): each true
    mass times ``scale``, with a std of ``rel_std`` of it, through the benchmark's own CSV
    path."""
    task = load_task(store, "ycb-mass")
    text = scaled_truth_csv(task, scale, rel_std, objects=40) + "ycb,no-such-object,0,1.0,0.1,kg,\n"
    if not algorithm.startswith("https://"):
        # submitBenchmark refuses such an "URL" now; a store written before may hold one.
        parsed = parse_submission(text, task)
        submit_estimates(
            store,
            task,
            parsed.estimates,
            setup=setup,
            algorithm=algorithm,
            version="2",
            modality=modality,
            owner="alice",
            source="file",
            key=f"old:{setup}:{algorithm}",
            rejected=[e.to_json() for e in parsed.rejected],
        )
        return
    submit_file(
        store,
        task="ycb-mass",
        setup=setup,
        algorithm=algorithm,
        modality=modality,
        text=text,
        owner="alice",
        version="2",
    )


def seed_leaderboards(store: GraphStore) -> None:
    """The seeded tasks and baselines (as ``ipalm bench seed``) and three ycb-mass entries:
    ``exact-vague`` (rgb; the true means, a std of 50 %: the best MAE, a poor CRPS),
    ``close-sharp`` (force-torque; 3 % high, a std of 3 %: the best CRPS) and one with the
    nasty name and a javascript: "URL" (rgb; 40 % high, a std of 1 %)."""
    seed_benchmark(store)
    submit_mass(store, "exact-vague", "rgb", 1.0, 0.5, "https://example.org/vague")
    submit_mass(store, "close-sharp", "force-torque", 1.03, 0.03, "https://example.org/sharp")
    submit_mass(store, NASTY_NAME, "rgb", 1.4, 0.01, "javascript:alert('x')")
