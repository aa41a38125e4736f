"""The store interface: one abstract class whose methods are the whole contract.

Backends (``ipalm.graph.sqlite``, ``ipalm.graph.neo4j``) implement the abstract methods; the
shared write path (validate, plan, store files, write in one transaction) and the rules every
backend applies live here and in ``validation``, so that both backends accept and reject exactly
the same documents. ``ipalm.graph.registry.open_store`` picks a backend from a URL.
"""

from __future__ import annotations

import mimetypes
from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from datetime import datetime
from typing import Any, ClassVar

from ipalm.graph.documents import (
    MeasurementDocument,
    parse_measurement_document,
)
from ipalm.graph.errors import DocumentError, FieldError, NotFound, PayloadTooLarge
from ipalm.graph.evidence import (
    ContinuousStat,
    EstimateFacts,
    EvidenceDelta,
    LabelStat,
    RebuildReport,
    apply_delta,
    compare_stats,
    measurement_delta,
    record_delta,
)
from ipalm.graph.files import FileStore
from ipalm.graph.grippers import GripperRecord, GripperSpec
from ipalm.graph.group_commit import GroupCommit
from ipalm.graph.model import (
    BenchmarkTaskRecord,
    CategoryRecord,
    FileRecord,
    GraspOutcome,
    GraspProposalInput,
    GraspProposalRecord,
    LabelKind,
    MaterialRecord,
    MeasurementFilter,
    MeasurementRecord,
    ObjectFilter,
    ObjectInstanceRecord,
    Page,
    PropertyDef,
    ReferenceTableRecord,
    SetupRecord,
    SortOrder,
    SubmissionRecord,
    TokenRecord,
    UserRecord,
    WriteResult,
    builtin_properties,
)
from ipalm.graph.names import checked_account
from ipalm.graph.normalize import (
    MeasurementPlan,
    ObjectSpec,
    Vocabulary,
    identity_key,
    plan_measurement,
    plan_object_instance,
)
from ipalm.graph.paging import MAX_PAGE_SIZE, check_page_size
from ipalm.graph.timestamps import check_time, new_id, utc_now
from ipalm.graph.validation import (
    category_from_ground_truth,
    check_grasp_outcome,
    plan_grasp_proposals,
    std_warnings,
)


@dataclass(frozen=True, slots=True)
class UploadItem:
    """One document to write and the files it refers to (file name to bytes).

    ``media_types`` optionally gives the media type of a file; otherwise it is guessed from
    the name, which is only ever a label.
    """

    document: Mapping[str, Any] | MeasurementDocument
    files: Mapping[str, bytes] = field(default_factory=dict)
    media_types: Mapping[str, str] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class PlannedUpload:
    """A planned document with its files already stored: what a backend writes."""

    plan: MeasurementPlan
    files: Mapping[str, FileRecord]


#: One caller's planned uploads and their owner: a job of the uploads' group commit.
UploadJob = tuple[Sequence[PlannedUpload], UserRecord]


#: What ``GraphStore.counts`` counts, by the names ``ipalm store stats`` prints.
COUNTED_KINDS = (
    "users",
    "objectInstances",
    "datasets",
    "categories",
    "materials",
    "properties",
    "setups",
    "setupElements",
    "measurements",
    "sensorOutputs",
    "estimates",
    "grasps",
    "files",
    "algorithms",
    "graspProposals",
    "continuousEvidence",
    "labelEvidence",
    "referenceTables",
    "benchmarkTasks",
    "submissions",
    "grippers",
    "sameObjectLinks",
)


#: How many expired attempt counters one ``record_attempt`` deletes at most: an attempt adds
#: at most one counter, so expired ones never pile up, and an attempt stays quick.
ATTEMPT_PURGE_BATCH = 100


class GraphStore(ABC):
    """The graph of objects, setups, measurements and their estimates, on one backend.

    Every method is safe to call from several threads. Writes are atomic: a document (or a
    batch) is either stored whole or not at all, and a rejected one leaves the store unchanged.
    ``round_trips`` counts the queries sent to the backend, so that tests can check that batched
    reads do not grow with the page size.
    """

    backend: ClassVar[str]
    #: Whether a server may run this store's calls on its event loop: they are short local
    #: work that never waits on a network (see ``ipalm.graph.storecalls``).
    inline_calls: ClassVar[bool] = False

    def __init__(self, files: FileStore) -> None:
        self.files = files
        self.round_trips = 0
        #: Write transactions this process has committed through this store (any kind).
        self.local_writes = 0
        self._vocabulary: Vocabulary | None = None
        #: Concurrent uploads share write transactions (see ``group_commit``).
        self.upload_commits: GroupCommit[UploadJob, list[WriteResult]] = GroupCommit(
            self._write_upload_jobs
        )

    # -- lifecycle -------------------------------------------------------------------------

    @property
    @abstractmethod
    def url(self) -> str:
        """The URL ``open_store`` takes to open this same store (credentials left out)."""

    @abstractmethod
    def setup(self) -> None:
        """Create or migrate the schema and load the built-in property definitions. Idempotent."""

    def warm_up(self) -> float:
        """Do at start what the first requests would otherwise wait for (Neo4j: plan the hot
        statements; SQLite: nothing); the seconds it took. Stores nothing."""
        return 0.0

    @abstractmethod
    def ping(self) -> None:
        """Raise StoreUnavailable unless the backend answers."""

    def check_reachable(self) -> None:
        """Raise StoreUnavailable, at once, when the store's server cannot be reached.

        Called before ``setup`` by the commands that open a store, so that a server that is
        not running is one clear error rather than a setup retried for seconds. A store
        without a server (a file) has nothing to reach: the default does nothing.
        """
        return None

    def reopen(self) -> GraphStore:
        """A new store object on the same data with connections of its own, for use in
        another process (the worker processes of a parallel load). NotImplementedError where
        a backend cannot; callers then do the work in this process."""
        raise NotImplementedError(f"{type(self).__name__} cannot be opened again")

    @abstractmethod
    def close(self) -> None:
        """Release connections."""

    def __enter__(self) -> GraphStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- users -----------------------------------------------------------------------------

    def create_user(
        self,
        username: str,
        email: str,
        organization: str,
        password_hash: str | None = None,
        is_admin: bool = False,
    ) -> UserRecord:
        """Create a user; Conflict if the username or the email is taken, DocumentError for a
        username or an organization that is not acceptable (``names.checked_account``)."""
        organization = checked_account(username, organization)
        user = UserRecord(
            new_id(), username, email, organization, is_admin, utc_now(), password_hash
        )
        self._insert_user(user)
        return user

    @abstractmethod
    def _insert_user(self, user: UserRecord) -> None:
        """Store a new user in one transaction; Conflict if its username or email is taken
        (``username_taken`` says which)."""

    @abstractmethod
    def get_user(self, username: str) -> UserRecord | None:
        """The user with this username, if any."""

    @abstractmethod
    def attempts(self, key: str) -> tuple[int, datetime] | None:
        """How many attempts (failed logins, registrations) ``key`` made and when the last
        was, as every process serving this store counts them (None: none counted)."""

    @abstractmethod
    def record_attempt(self, key: str, forget_after: float) -> int:
        """Count an attempt of ``key`` atomically, starting again from 1 when the last one is
        more than ``forget_after`` seconds old; the new count.

        The counter expires ``forget_after`` seconds after this attempt; the same transaction
        deletes up to ``ATTEMPT_PURGE_BATCH`` expired counters of any key, so the counters
        stay as many as the keys that made attempts recently."""

    @abstractmethod
    def clear_attempts(self, key: str) -> None:
        """Forget the attempts of ``key``."""

    def require_user(self, username: str) -> UserRecord:
        """The user with this username; NotFound if there is none."""
        user = self.get_user(username)
        if user is None:
            raise NotFound(f"no user {username!r}")
        return user

    def _user_id(self, username: str | None) -> str | None:
        """The store id of a username (None for None); NotFound for an unknown one."""
        return None if username is None else self.require_user(username).id

    @abstractmethod
    def get_users(self, usernames: Sequence[str]) -> list[UserRecord | None]:
        """Users by username, in the order asked (None where unknown), in one round trip."""

    @abstractmethod
    def users(self) -> list[UserRecord]:
        """Every user, sorted by username (one query): what ``ipalm dump`` writes of them."""

    @abstractmethod
    def set_user_active(self, username: str, active: bool) -> None:
        """Activate or deactivate an account (NotFound if none); a deactivated account's
        tokens stop working at once."""

    @abstractmethod
    def create_token(self, username: str, token_hash: str, name: str | None = None) -> TokenRecord:
        """Record a new API token by its hash (the token itself is never stored)."""

    @abstractmethod
    def user_for_token(self, token_hash: str) -> UserRecord | None:
        """The active user owning this unrevoked token, if any (one indexed lookup)."""

    @abstractmethod
    def revoke_token(self, token_hash: str) -> bool:
        """Revoke a token; False if no unrevoked token has this hash."""

    @abstractmethod
    def tokens(self, username: str) -> list[TokenRecord]:
        """The tokens of a user (metadata only), newest first."""

    # -- vocabulary ------------------------------------------------------------------------

    @abstractmethod
    def properties(self) -> list[PropertyDef]:
        """Every property definition, sorted by name."""

    @abstractmethod
    def upsert_category(
        self, name: str, parents: Sequence[str] = (), introduced_by: str | None = None
    ) -> None:
        """Create a category if new and add is-a links to ``parents`` (created if missing)."""

    @abstractmethod
    def categories(self) -> list[CategoryRecord]:
        """Every category, sorted by name."""

    @abstractmethod
    def upsert_material(
        self, name: str, parent: str | None = None, introduced_by: str | None = None
    ) -> None:
        """Create a material if new; set its parent when given (the parent is created too)."""

    @abstractmethod
    def materials(self) -> list[MaterialRecord]:
        """Every material, sorted by name."""

    @abstractmethod
    def set_label_alias(self, kind: LabelKind, alias: str, target: str) -> None:
        """Map a label (``plastic``, ``foodbox``) onto a category or material name."""

    @abstractmethod
    def label_aliases(self, kind: LabelKind) -> dict[str, str]:
        """The alias table of one label kind."""

    def vocabulary(self) -> Vocabulary:
        """The property vocabulary documents are checked against (cached per store)."""
        if self._vocabulary is None:
            self._vocabulary = Vocabulary(self.properties())
        return self._vocabulary

    # -- writes ----------------------------------------------------------------------------

    def write_measurement(
        self,
        document: Mapping[str, Any] | MeasurementDocument,
        owner: str | UserRecord,
        files: Mapping[str, bytes] | None = None,
        media_types: Mapping[str, str] | None = None,
    ) -> WriteResult:
        """Write one document with its files atomically; idempotent by upload id.

        Raises DocumentError (every problem with its field path), NotFound for an unknown
        owner, PayloadTooLarge for a file over the limit. Nothing is stored on any error.
        """
        item = UploadItem(document, files or {}, media_types or {})
        try:
            result = self.write_measurements([item], owner)[0]
            return replace(result, warnings=tuple(w.removeprefix("[0].") for w in result.warnings))
        except DocumentError as exc:
            raise DocumentError(
                FieldError(e.path.removeprefix("[0]").lstrip("."), e.message) for e in exc.errors
            ) from None

    def write_measurements(
        self, items: Sequence[UploadItem], owner: str | UserRecord
    ) -> list[WriteResult]:
        """Write several documents in one transaction: all are stored, or none.

        Error paths start with the document's position, as in ``[3].estimates[0].mean``.
        A repeated upload id (already stored, or earlier in the batch) writes nothing and
        returns the existing measurement with ``created=False``.
        """
        user = owner if isinstance(owner, UserRecord) else self.require_user(owner)
        vocabulary = self.vocabulary()
        plans: list[MeasurementPlan] = []
        errors: list[FieldError] = []
        notes: list[list[str]] = []
        for i, item in enumerate(items):
            try:
                doc = parse_measurement_document(item.document)
                plan, note = category_from_ground_truth(
                    plan_measurement(doc, vocabulary, item.files.keys()), f"[{i}]"
                )
                plans.append(plan)
                notes.append(note)
            except DocumentError as exc:
                errors.extend(exc.prefixed(f"[{i}]").errors)
        if errors:
            raise DocumentError(errors)
        for i, item in enumerate(items):
            for key, data in item.files.items():
                if len(data) > self.files.max_bytes:
                    raise PayloadTooLarge(
                        f"[{i}].files.{key}: the file has {len(data)} bytes,"
                        f" more than the limit of {self.files.max_bytes}"
                    )
        wanted = sorted({p.object.id for p in plans if p.object.id is not None})
        if wanted:
            found = {r.id for r in self.get_object_instances(wanted) if r is not None}
            missing = [
                FieldError(f"[{i}].object_instance.id", f"no object instance {p.object.id!r}")
                for i, p in enumerate(plans)
                if p.object.id is not None and p.object.id not in found
            ]
            if missing:
                raise DocumentError(missing)
        # Blobs are written before the transaction. Should it fail, they stay unreferenced:
        # invisible, harmless (content-addressed) and left for garbage collection, never
        # deleted here, since a concurrent upload may be referring to the same content.
        contents = [
            (i, key, data) for i, item in enumerate(items) for key, data in item.files.items()
        ]
        blobs = self.files.put_many([data for _, _, data in contents])
        records: list[dict[str, FileRecord]] = [{} for _ in items]
        for (i, key, _), blob in zip(contents, blobs, strict=True):
            media = items[i].media_types.get(key) or mimetypes.guess_type(key)[0]
            records[i][key] = FileRecord(blob.sha256, blob.size, media, key)
        uploads = [PlannedUpload(plan, recs) for plan, recs in zip(plans, records, strict=True)]
        results = self.upload_commits.run((uploads, user))
        positive = {p.name for p in vocabulary.properties.values() if p.positive}
        return [
            replace(r, warnings=(*notes[i], *r.warnings, *std_warnings(plan, f"[{i}]", positive)))
            if r.created
            else r
            for i, (r, plan) in enumerate(zip(results, plans, strict=True))
        ]

    def _write_upload_jobs(
        self, jobs: Sequence[UploadJob]
    ) -> list[list[WriteResult] | BaseException]:
        """Write one group commit's jobs: an owner's jobs in one transaction; should that
        fail, each of them in its own, so that one job's problem (an object id deleted
        meanwhile, a conflict) is reported to that job alone and never stores it partly."""
        outcomes: list[list[WriteResult] | BaseException] = [[] for _ in jobs]
        by_owner: dict[str, list[int]] = {}
        for i, (_, owner) in enumerate(jobs):
            by_owner.setdefault(owner.username, []).append(i)
        for indices in by_owner.values():
            if len(indices) > 1:
                try:
                    combined = self._write_plans(
                        [u for i in indices for u in jobs[i][0]], jobs[indices[0]][1]
                    )
                except Exception:  # rolled back: each job is retried alone
                    pass
                else:
                    start = 0
                    for i in indices:
                        outcomes[i] = combined[start : start + len(jobs[i][0])]
                        start += len(jobs[i][0])
                    continue
            for i in indices:
                try:
                    outcomes[i] = self._write_plans(*jobs[i])
                except Exception as exc:  # raised in that job's caller
                    outcomes[i] = exc
        return outcomes

    @abstractmethod
    def _write_plans(
        self, uploads: Sequence[PlannedUpload], owner: UserRecord
    ) -> list[WriteResult]:
        """Write planned documents in one transaction (the backend's half of a write).

        Raises DocumentError for problems only the store can see (an unknown object id).
        """

    @abstractmethod
    def get_file(self, sha256: str) -> FileRecord | None:
        """The record of a file some stored node refers to (None for unknown or orphan blobs)."""

    @abstractmethod
    def delete_measurement(self, measurement_id: str) -> bool:
        """Delete a measurement with everything it owns; False if there was none.

        Shared nodes (the object, the setup, files, vocabulary) stay.
        """

    # -- objects ---------------------------------------------------------------------------

    def find_object_instance(
        self,
        *,
        id: str | None = None,
        dataset: str | None = None,
        dataset_id: str | None = None,
        maker: str | None = None,
        common_name: str | None = None,
    ) -> ObjectInstanceRecord | None:
        """Find an object by id, by (dataset, dataset id) or by (maker, common name).

        Fields left empty never match anything (no loose equality of empty fields).
        """
        if id is not None:
            return self.get_object_instances([id])[0]
        key = identity_key(dataset, dataset_id, maker, common_name)
        return None if key is None else self._object_by_identity_key(key)

    @abstractmethod
    def _object_by_identity_key(self, key: str) -> ObjectInstanceRecord | None:
        """The object instance of an identity key (``normalize.identity_key``), if stored."""

    def upsert_object_instance(
        self, ref: Mapping[str, Any], owner: str
    ) -> tuple[ObjectInstanceRecord, bool, list[str]]:
        """Find or create an object instance from an ``object_instance`` document part.

        Returns the record, whether it was created, and warnings for values kept as stored.
        """
        spec = plan_object_instance(ref, self.vocabulary())
        object_id, existed, warnings = self._upsert_object(spec, self.require_user(owner))
        (record,) = self.get_object_instances([object_id])
        assert record is not None
        return record, spec.id is None and not existed, warnings

    @abstractmethod
    def _upsert_object(self, spec: ObjectSpec, owner: UserRecord) -> tuple[str, bool, list[str]]:
        """Find or create the object of ``spec`` in one transaction: its id, whether it was
        stored before, and the warnings of values kept as stored."""

    @abstractmethod
    def get_object_instances(self, ids: Sequence[str]) -> list[ObjectInstanceRecord | None]:
        """Objects by id, in the order asked (None where unknown), in one round trip."""

    def mark_same_object(self, a: str, b: str, by: str | None = None) -> None:
        """Record that two object instances are one physical object, made by the user ``by``
        (None: an operator). NotFound if either object (or the user) is unknown."""
        if a == b:
            raise DocumentError([FieldError("b", "an object is the same as itself already")])
        self._link_same_objects(a, b, self._user_id(by))

    @abstractmethod
    def _link_same_objects(self, a: str, b: str, by_id: str | None) -> None:
        """Store the same-object link of two different ids (as their sorted pair, with the id
        of the user who made it) and bump ``priors_version``, in one transaction; NotFound
        naming the first of ``a``, ``b`` that is unknown."""

    @abstractmethod
    def same_object_link(self, a: str, b: str) -> tuple[bool, str | None]:
        """Whether ``a`` and ``b`` are linked directly, and the username of who made the link
        (None: an operator, or a link stored before links recorded it)."""

    @abstractmethod
    def unmark_same_object(self, a: str, b: str) -> bool:
        """Remove the direct link of ``a`` and ``b`` and bump ``priors_version``, in one
        transaction (links through other objects stay); False if they were not linked."""

    @abstractmethod
    def same_objects(self, object_id: str) -> list[str]:
        """Ids of every instance linked to this one, directly or through others, sorted."""

    @abstractmethod
    def same_object_links(self) -> list[tuple[str, str]]:
        """Every stored same-object link as its sorted pair of ids, sorted (one query)."""

    def list_object_instances(
        self, where: ObjectFilter | None = None, first: int = 50, after: str | None = None
    ) -> Page[ObjectInstanceRecord]:
        """One page of object instances matching ``where``, by creation time."""
        check_page_size(first)
        return self._list_object_instances(where or ObjectFilter(), first, after)

    @abstractmethod
    def _list_object_instances(
        self, where: ObjectFilter, first: int, after: str | None
    ) -> Page[ObjectInstanceRecord]:
        """The backend's half of ``list_object_instances`` (``first`` already checked)."""

    @abstractmethod
    def get_setups(self, ids: Sequence[str]) -> list[SetupRecord | None]:
        """Setups by id with their elements, in the order asked (None where unknown)."""

    def list_setups(self, first: int = 50, after: str | None = None) -> Page[SetupRecord]:
        """One page of setups, by creation time."""
        check_page_size(first)
        return self._list_setups(first, after)

    @abstractmethod
    def _list_setups(self, first: int, after: str | None) -> Page[SetupRecord]:
        """The backend's half of ``list_setups`` (``first`` already checked)."""

    # -- reads -----------------------------------------------------------------------------

    def get_measurement(self, measurement_id: str) -> MeasurementRecord | None:
        """One measurement with all its parts, or None."""
        return self.get_measurements([measurement_id])[0]

    @abstractmethod
    def get_measurements(
        self, ids: Sequence[str], series: bool = True
    ) -> list[MeasurementRecord | None]:
        """Measurements by id, in the order asked, each with all its nested parts; without
        their sensor outputs' samples unless ``series`` (``values`` None, ``sample_count`` set).

        The number of round trips is bounded and does not depend on ``len(ids)``.
        """

    def list_measurements(
        self,
        where: MeasurementFilter | None = None,
        first: int = 50,
        after: str | None = None,
        order: SortOrder = "created",
        series: bool = True,
    ) -> Page[MeasurementRecord]:
        """One page of measurements matching ``where``, sorted by creation time (without the
        samples of their series unless ``series``, as ``get_measurements``).

        ``first`` is capped at MAX_PAGE_SIZE; ``after`` is the ``end_cursor`` of the previous page.
        """
        check_page_size(first)
        where = where or MeasurementFilter()
        check_time(where.created_after, "where.created_after")
        check_time(where.created_before, "where.created_before")
        return self._list_measurements(where, first, after, order, series)

    @abstractmethod
    def _list_measurements(
        self,
        where: MeasurementFilter,
        first: int,
        after: str | None,
        order: SortOrder,
        series: bool = True,
    ) -> Page[MeasurementRecord]:
        """The backend's half of ``list_measurements`` (``first`` already checked)."""

    # -- grasp proposals -------------------------------------------------------------------

    def write_grasp_proposals(
        self,
        object_id: str,
        gripper: str,
        proposals: Sequence[GraspProposalInput],
        owner: str | UserRecord,
    ) -> list[GraspProposalRecord]:
        """Store grasp proposals of one object instance by one gripper, in one transaction.

        Poses, widths and approach directions are in the object's frame; the algorithm is
        stored as the Algorithm (repository, version) estimates use. Returns the stored
        records, in the order given, owned by ``owner``. Raises DocumentError naming every
        problem by its path (``proposals[3].width``), NotFound for an unknown object or owner;
        nothing is stored on any error.
        """
        user = owner if isinstance(owner, UserRecord) else self.require_user(owner)
        records = plan_grasp_proposals(object_id, gripper, proposals, user.username, utc_now())
        self._write_grasp_proposals(object_id, records, user)
        return records

    @abstractmethod
    def _write_grasp_proposals(
        self, object_id: str, records: Sequence[GraspProposalRecord], owner: UserRecord
    ) -> None:
        """Write planned proposals in one transaction; NotFound (nothing written) if the
        object instance does not exist."""

    def grasp_proposals(
        self,
        object_id: str,
        gripper: str | None = None,
        first: int = 50,
        after: str | None = None,
    ) -> Page[GraspProposalRecord]:
        """One page of an object's proposals (of one gripper, if given), best score first.

        Ties are broken by id, newest first; cursors are score cursors
        (``encode_score_cursor``). An unknown object has no proposals.
        """
        check_page_size(first)
        return self._grasp_proposals(object_id, gripper, first, after)

    @abstractmethod
    def _grasp_proposals(
        self, object_id: str, gripper: str | None, first: int, after: str | None
    ) -> Page[GraspProposalRecord]:
        """The backend's half of ``grasp_proposals`` (``first`` already checked)."""

    @abstractmethod
    def get_grasp_proposals(self, ids: Sequence[str]) -> list[GraspProposalRecord | None]:
        """Proposals by id, in the order asked (None where unknown), in one round trip."""

    def record_grasp_outcome(
        self,
        proposal_id: str,
        outcome: GraspOutcome,
        measurement_id: str | None,
        by: str | UserRecord,
    ) -> GraspProposalRecord:
        """Record what became of a proposal when it was executed, replacing any earlier
        outcome, and link the measurement that executed it (None: no measurement).

        Only the proposal's owner or an admin (``by``) may: Forbidden otherwise. NotFound for
        an unknown proposal, measurement or user; DocumentError for an invalid outcome or a
        measurement of another object (instances linked as the same object count as one).
        Atomic: the check and the change are one transaction.
        """
        user = by if isinstance(by, UserRecord) else self.require_user(by)
        checked = check_grasp_outcome(outcome, utc_now())
        return self._record_grasp_outcome(proposal_id, checked, measurement_id, user)

    @abstractmethod
    def _record_grasp_outcome(
        self,
        proposal_id: str,
        outcome: GraspOutcome,
        measurement_id: str | None,
        user: UserRecord,
    ) -> GraspProposalRecord:
        """The backend's half of ``record_grasp_outcome``: check and write in one transaction."""

    # -- the gripper registry --------------------------------------------------------------

    def upsert_gripper(self, spec: GripperSpec, by: str | UserRecord) -> tuple[GripperRecord, bool]:
        """Create the gripper ``spec`` names, owned by ``by``, or replace its spec (its owner or
        an admin only; only an admin changes a built-in one). Returns the stored record and
        whether it was created. Forbidden for someone else's gripper, Conflict beyond
        ``MAX_GRIPPERS``, NotFound for an unknown user; the check and the write are one
        transaction."""
        user = by if isinstance(by, UserRecord) else self.require_user(by)
        return self._upsert_gripper(spec, user, utc_now())

    @abstractmethod
    def _upsert_gripper(
        self, spec: GripperSpec, user: UserRecord, now: datetime
    ) -> tuple[GripperRecord, bool]:
        """The backend's half of ``upsert_gripper``: check (``check_gripper_change``) and write
        in one transaction."""

    @abstractmethod
    def grippers(self) -> list[GripperRecord]:
        """Every registered gripper, by name (one round trip)."""

    @abstractmethod
    def gripper(self, name: str) -> GripperRecord | None:
        """The gripper of that name, if registered."""

    # -- the benchmark ---------------------------------------------------------------------

    @abstractmethod
    def put_benchmark_task(self, task: BenchmarkTaskRecord) -> bool:
        """Store a benchmark task unless one of that name exists; True if it was stored.

        A task's definition (its objects and their ground truth) never changes once stored,
        so that every score of it stays comparable; a new definition is a new task name.
        """

    @abstractmethod
    def benchmark_tasks(self) -> list[BenchmarkTaskRecord]:
        """Every benchmark task, by name."""

    def benchmark_task(self, name: str) -> BenchmarkTaskRecord | None:
        """The task of that name, if any."""
        return next((t for t in self.benchmark_tasks() if t.name == name), None)

    def benchmark_task_created(self, name: str) -> datetime | None:
        """When the task of that name was stored (None: no such task), without reading its
        definition: with the name, it identifies the definition, which never changes."""
        record = self.benchmark_task(name)
        return None if record is None else record.created

    @abstractmethod
    def benchmark_version(self) -> int:
        """A counter that every write changing a leaderboard increments (a new task, a new
        submission), in the same transaction; one cheap query. The token of the leaderboards'
        cache (``ipalm.benchmark.cache``)."""

    @abstractmethod
    def write_submission(self, submission: SubmissionRecord) -> tuple[SubmissionRecord, bool]:
        """Store a scored submission in one transaction; idempotent by ``key``.

        Returns the stored record and whether it was created (False: a submission with this
        key exists and is returned unchanged). NotFound (nothing stored) for an unknown task
        or owner; a ``setup_id`` that names no Setup is stored as None.
        """

    @abstractmethod
    def submissions(
        self,
        task: str,
        modality: str | None = None,
        with_estimates: bool = False,
        baselines_only: bool = False,
    ) -> list[SubmissionRecord]:
        """The submissions of a task (of one modality, if given; only its baseline entries
        with ``baselines_only``), oldest first, ties by id; their estimates only
        ``with_estimates`` (one query either way)."""

    @abstractmethod
    def submission(self, submission_id: str) -> SubmissionRecord | None:
        """The submission of that id (without its estimates), if any."""

    @abstractmethod
    def delete_submission(self, submission_id: str) -> bool:
        """Delete a submission with its score (it leaves every leaderboard) and bump the
        benchmark's counter, in one transaction; False if there is no such submission."""

    # -- the priors' sufficient statistics ---------------------------------------------------

    def _plan_delta(self, plan: MeasurementPlan, object_id: str, setup_id: str) -> EvidenceDelta:
        """The evidence a planned measurement adds to the priors' statistics."""
        return measurement_delta(
            object_id,
            setup_id,
            (EstimateFacts.from_spec(e, plan.ground_truth) for e in plan.estimates),
            self.vocabulary().properties,
            1,
        )

    def _record_delta(self, record: MeasurementRecord, sign: int) -> EvidenceDelta:
        """The evidence of a stored measurement (``sign=-1`` for its deletion)."""
        return record_delta(record, self.vocabulary().properties, sign)

    @abstractmethod
    def continuous_stats(
        self,
        property: str,
        *,
        element: str | None = None,
        categories: Sequence[str] | None = None,
        object_ids: Sequence[str] | None = None,
    ) -> list[ContinuousStat]:
        """The stored statistics of a continuous property, rows without evidence included.

        ``categories`` keeps instances whose own category is one of these (None: every
        instance, uncategorised ones included); ``object_ids`` keeps those instances.
        """

    @abstractmethod
    def label_stats(
        self,
        property: str,
        *,
        categories: Sequence[str] | None = None,
        object_ids: Sequence[str] | None = None,
    ) -> list[LabelStat]:
        """The stored statistics of a categorical property (filters as ``continuous_stats``)."""

    @abstractmethod
    def _replace_prior_stats(
        self, continuous: Sequence[ContinuousStat], labels: Sequence[LabelStat]
    ) -> None:
        """Replace every stored statistics row by these, in one transaction."""

    def rebuild_priors(self, apply: bool = True) -> RebuildReport:
        """Recompute the priors' statistics from every stored measurement.

        Compares them with the stored ones and, with ``apply``, stores them instead. Uploads
        made while it runs may be missed by it: run it when the service is quiet (or again).
        """
        continuous: dict[str, ContinuousStat] = {}
        labels: dict[str, LabelStat] = {}
        now = utc_now()
        after = None
        count = 0
        while True:
            page = self.list_measurements(first=MAX_PAGE_SIZE, after=after)
            for record in page.items:
                apply_delta(self._record_delta(record, 1), continuous, labels, now)
                count += 1
            if not page.has_next_page:
                break
            after = page.end_cursor
        stored_c = [
            row
            for prop in self.vocabulary().properties.values()
            if prop.kind == "continuous"
            for row in self.continuous_stats(prop.name)
        ]
        stored_l = [
            row
            for prop in self.vocabulary().properties.values()
            if prop.kind == "categorical"
            for row in self.label_stats(prop.name)
        ]
        rebuilt_c = [r for r in continuous.values() if r.n > 0]
        rebuilt_l = [r for r in labels.values() if not r.empty]
        worst, problems = compare_stats((stored_c, stored_l), (rebuilt_c, rebuilt_l))
        if apply:
            self._replace_prior_stats(rebuilt_c, rebuilt_l)
        return RebuildReport(
            count,
            sum(1 for r in stored_c if r.n > 0) + sum(1 for r in stored_l if not r.empty),
            len(rebuilt_c) + len(rebuilt_l),
            worst,
            tuple(problems),
            apply,
        )

    @abstractmethod
    def priors_version(self) -> int:
        """A counter that every write changing what priors are computed from increments: new
        or deleted evidence, an instance's category set, the category or material hierarchy, a
        reference table. One cheap query."""

    @abstractmethod
    def content_version(self) -> int:
        """A counter that every committed write transaction increments, in that transaction,
        whatever it wrote (an upload, an account, a token, a login attempt): it moves whenever
        anything a query can read may have changed. One cheap query; the token of the GraphQL
        response cache."""

    @abstractmethod
    def put_reference_table(
        self, name: str, body: Mapping[str, Any], source: str, weight: float
    ) -> bool:
        """Store a reference table unless one of that name exists; True if it was stored."""

    @abstractmethod
    def reference_tables(self) -> list[ReferenceTableRecord]:
        """Every stored reference table, by name."""

    @abstractmethod
    def counts(self) -> dict[str, int]:
        """How many of each kind of ``COUNTED_KINDS`` are stored, in that order."""

    @abstractmethod
    def content(self) -> list[str]:
        """Every stored fact as a canonical JSON line, sorted: what ``digest`` hashes."""

    def digest(self) -> str:
        """A SHA-256 over all stored content (files by their content address and size).

        Equal digests mean equal content, whatever order it was written in.
        """
        import hashlib

        h = hashlib.sha256()
        for line in self.content():
            h.update(line.encode("utf-8"))
            h.update(b"\n")
        return h.hexdigest()

    def logical_digest(self) -> str:
        """A SHA-256 over the store's content as ``ipalm dump`` writes it, the same on every
        backend: the entities with the store's own surrogate ids replaced by stable identities
        and without the times a load assigns anew (see ``ipalm.graph.portable``).

        Two stores of any backends have equal logical digests when ``ipalm store copy`` made
        one from the other; ``digest`` compares the backend's rows or nodes themselves.
        """
        from ipalm.graph.portable import logical_digest

        return logical_digest(self)


__all__ = [
    "COUNTED_KINDS",
    "GraphStore",
    "PlannedUpload",
    "UploadItem",
    "builtin_properties",
]
