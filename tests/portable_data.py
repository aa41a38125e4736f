"""A store holding one of every kind of entity ``ipalm dump`` writes, for the archive tests."""

from __future__ import annotations

from datetime import UTC, datetime

from ipalm.benchmark.baselines import submit_baseline
from ipalm.benchmark.tasks import install_tasks, ycb_tasks
from ipalm.graph.model import AlgorithmRecord, GraspOutcome, GraspProposalInput, GraspProposalRecord
from ipalm.graph.store import GraphStore, UploadItem
from ipalm.priors.seed import seed_reference_data
from ipalm.schema import auth
from tests.graph.test_store_contract import FULL_FILES, full_document
from tests.samples import legacy_shaped_document, sample_files

#: The token ``populate`` gives alice: it must never be in an archive, nor its hash.
ALICE_TOKEN = "ipalm_archive_test_token_never_dumped"


def write_sample_grasps(
    store: GraphStore, object_id: str, measurement_id: str, owner: str
) -> list[GraspProposalRecord]:
    """Five grasp proposals for ``object_id`` (some with an algorithm), the second with a
    successful outcome executed as ``measurement_id``."""
    grasps = store.write_grasp_proposals(
        object_id,
        "robotiq_2f85",
        [
            GraspProposalInput(
                [0.0, 0.01 * i, 0.02],
                [0.0, 0.0, 0.7071068, -0.7071068],
                0.03,
                [0.0, 0.0, -2.0],
                0.1 * (i % 3),
                {"geometric": 0.5},
                AlgorithmRecord("https://example.org/weigh", "1.2") if i % 2 else None,
                {"mass": {"value": 0.12, "unit": "kg", "source": "belief"}},
            )
            for i in range(5)
        ],
        owner,
    )
    when = datetime(2026, 3, 1, tzinfo=UTC)
    store.record_grasp_outcome(
        grasps[1].id, GraspOutcome(True, 0.1, "lifted", when), measurement_id, owner
    )
    return grasps


def populate(store: GraphStore, documents: int = 24) -> None:
    """The seeded reference data, then users (one with a token, one inactive), uploads with
    files, new vocabulary, grasp proposals with an outcome, a same-object link, benchmark
    tasks and a baseline submission."""
    seed_reference_data(store)
    store.create_user("alice", "alice@example.org", "CTU")
    store.create_token("alice", auth.token_hash(ALICE_TOKEN))
    store.create_user("bob", "bob@example.org", "TUM")
    store.set_user_active("bob", False)
    docs = [legacy_shaped_document(i, object_count=6) for i in range(documents)]
    store.write_measurements([UploadItem(d, sample_files(d)) for d in docs[::2]], "alice")
    store.write_measurements([UploadItem(d, sample_files(d)) for d in docs[1::2]], "bob")
    full = store.write_measurement(full_document(), "alice", FULL_FILES)
    store.upsert_category("plantain", parents=["fruit"], introduced_by="bob")
    store.upsert_material("bamboo", parent="wood", introduced_by="alice")
    banana = store.find_object_instance(dataset="ycb", dataset_id="011_banana")
    assert banana is not None
    write_sample_grasps(store, banana.id, full.measurement_id, "alice")
    a = store.find_object_instance(dataset="sample", dataset_id="obj_0000")
    b = store.find_object_instance(dataset="sample", dataset_id="obj_0001")
    assert a is not None and b is not None
    store.mark_same_object(a.id, b.id, "bob")
    install_tasks(store)
    (task,) = [t for t in ycb_tasks() if t.name == "ycb-mass"]
    submit_baseline(store, task)
