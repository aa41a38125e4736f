"""A store's content as portable entities: what ``ipalm dump`` writes and ``ipalm load`` reads.

The entities come in a fixed order of kinds (``KINDS``), each kind in chunks of at most one page,
as JSON objects in which the store's own surrogate ids are replaced by stable identities: an
object by its identity key, a measurement by (owner, upload id), a user by username, a setup by
its elements. ``iter_chunks`` walks a store page by page (memory bounded by one page);
``Loader`` checks chunks (``check``, writing nothing) and then writes them (``load``) through
the store's own write path, so that loading is idempotent and resumable: upload ids, object
identity, names and keys decide what is already there. ``logical_digest`` hashes the entities,
whatever the backend.
"""

from __future__ import annotations

import hashlib
from collections import defaultdict
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field, replace
from datetime import datetime
from typing import Any

import orjson

from ipalm.graph.documents import parse_measurement_document
from ipalm.graph.errors import DocumentError, IpalmError
from ipalm.graph.files import FileStore
from ipalm.graph.model import (
    BenchmarkTaskRecord,
    FileRecord,
    GraspOutcome,
    GraspProposalInput,
    GraspProposalRecord,
    GraspRecord,
    MeasurementFilter,
    MeasurementRecord,
    ObjectFilter,
    ObjectInstanceRecord,
    PoseRecord,
    SubmissionRecord,
    UserRecord,
)
from ipalm.graph.normalize import (
    MeasurementPlan,
    canonical_json,
    identity_key,
    plan_object_instance,
)
from ipalm.graph.normalize import plan_measurement as plan_document
from ipalm.graph.paging import MAX_PAGE_SIZE
from ipalm.graph.store import GraphStore, PlannedUpload
from ipalm.graph.timestamps import format_time, parse_time
from ipalm.graph.validation import category_from_ground_truth, plan_grasp_proposals

#: The kinds of entities, in the order they are written and loaded: users first, since the
#: vocabulary names who introduced it; measurements before what refers to them.
KINDS = (
    "users",
    "properties",
    "categories",
    "materials",
    "label_aliases",
    "reference_tables",
    "objects",
    "measurements",
    "same_object_links",
    "grasp_proposals",
    "benchmark_tasks",
    "submissions",
)

#: The fields a load assigns anew (the store's own creation times): left out of the digest.
VOLATILE = {
    "objects": ("created",),
    "measurements": ("created",),
    "reference_tables": ("created",),
}

#: The fields every entity of a kind has.
REQUIRED: dict[str, tuple[str, ...]] = {
    "users": ("username", "organization"),
    "properties": ("name", "kind"),
    "categories": ("name", "parents", "introduced_by"),
    "materials": ("name", "parent", "introduced_by"),
    "label_aliases": ("kind", "alias", "target"),
    "reference_tables": ("name", "body", "source", "weight"),
    "objects": ("key", "dataset", "dataset_id", "maker", "common_name", "owner"),
    "measurements": ("owner", "upload_id", "object", "setup"),
    "same_object_links": ("a", "b", "by"),
    "grasp_proposals": ("id", "object", "gripper", "owner", "created"),
    "benchmark_tasks": ("name", "property", "kind", "body", "created"),
    "submissions": ("id", "key", "task", "owner", "created"),
}

#: Most entities one chunk may hold (a chunk is one page of the store, MAX_PAGE_SIZE).
MAX_CHUNK_LINES = 10_000

JsonObject = dict[str, Any]


class LoadError(IpalmError):
    """An archive or a copy cannot be loaded; the message names the entity or member."""

    code = "BAD_USER_INPUT"


@dataclass(frozen=True, slots=True)
class DumpFilter:
    """What to dump: measurements (and their objects) of these datasets (all if empty), and
    measurements, grasp proposals and submissions created at or after ``since``."""

    datasets: tuple[str, ...] = ()
    since: datetime | None = None


#: What a dump or a load reports as it goes: the kind and the number of entities just done.
ProgressCallback = Callable[[str, int], None]


@dataclass(slots=True)
class Chunk:
    """Entities of one kind, at most one page of them, and the files they refer to."""

    kind: str
    lines: list[JsonObject]
    files: list[FileRecord] = field(default_factory=list)


@dataclass(frozen=True, slots=True)
class EncodedChunk:
    """A chunk's entities as JSON Lines, one object a line, parsed only where they are written
    (a worker process of a parallel load gets the bytes, which cost far less to send)."""

    kind: str
    data: bytes

    @classmethod
    def encode(cls, chunk: Chunk) -> EncodedChunk:
        """The entities of ``chunk`` as JSON Lines (its file list is not carried)."""
        return cls(chunk.kind, b"".join(orjson.dumps(line) + b"\n" for line in chunk.lines))

    @property
    def count(self) -> int:
        """The number of entities (lines)."""
        return len(self.data.splitlines())

    def decode(self, where: str = "") -> Chunk:
        """The entities parsed; LoadError naming ``where`` (the member) and the line that is
        not JSON."""
        lines = []
        for n, text in enumerate(self.data.splitlines(), 1):
            try:
                lines.append(orjson.loads(text))
            except ValueError:
                raise LoadError(f"member {where!r} line {n}: not JSON") from None
        return Chunk(self.kind, lines)


@dataclass(slots=True)
class CheckSummary:
    """What checking one chunk's entities on their own found (``Loader.summarise``): each
    entity's key, in order, and (line, object key) of each measurement of an object with a
    file."""

    keys: list[str]
    file_objects: list[tuple[int, str]]


@dataclass(slots=True)
class ChunkOutcome:
    """What writing one chunk of measurements did, sent back from a worker process of a
    parallel load (``Loader.write_measurement_chunk`` and ``Loader.merge``)."""

    written: dict[str, int]
    present: dict[str, int]
    notes: list[str]
    measurement_ids: dict[tuple[str, str], str]
    created_objects: list[str]


class BlobBuffer:
    """Files on their way into a file store, kept in memory up to ``budget`` bytes and stored
    together (``FileStore.put_many``: two file-system syncs for all of them rather than two a
    file); a file larger than the budget is stored alone, streamed."""

    def __init__(self, files: FileStore, budget: int = 64 << 20) -> None:
        self.files = files
        self.budget = budget
        self._pending: dict[str, bytes] = {}
        self._size = 0

    def add(self, sha256: str, read: Callable[[], bytes]) -> None:
        """Store the file ``sha256`` unless it is stored; ``read`` gives its bytes. Raises
        LoadError, storing nothing of it, if its bytes have another SHA-256."""
        if sha256 in self._pending or self.files.exists(sha256):
            return
        data = read()
        if hashlib.sha256(data).hexdigest() != sha256:
            raise LoadError(f"file {sha256}: its content has another SHA-256")
        self._pending[sha256] = data
        self._size += len(data)
        if self._size >= self.budget:
            self.flush()

    def flush(self) -> None:
        """Store every file held (before the entities that refer to them are written)."""
        if self._pending:
            self.files.put_many(list(self._pending.values()))
        self._pending.clear()
        self._size = 0


# -- from records to entities ----------------------------------------------------------------


def _order(value: Any) -> bytes:
    """A sort key of an entity's part: its canonical JSON (orjson, sorted keys; fast)."""
    return orjson.dumps(value, option=orjson.OPT_SORT_KEYS)


def _canonical(parts: Iterable[JsonObject]) -> list[JsonObject]:
    """Parts in the order of their canonical JSON; one part needs no key (most measurements
    have one estimate, whose JSON with its elements is the dearest key to make)."""
    items = list(parts)
    return sorted(items, key=_order) if len(items) > 1 else items


def _file(record: FileRecord | None) -> JsonObject | None:
    if record is None:
        return None
    return {
        "sha256": record.sha256,
        "size": record.size,
        "media_type": record.media_type,
        "name": record.name,
    }


def _time(value: datetime | None) -> str | None:
    return None if value is None else format_time(value)


def _object_key(record: ObjectInstanceRecord) -> str:
    key = identity_key(record.dataset, record.dataset_id, record.maker, record.common_name)
    if key is None:
        raise LoadError(f"object instance {record.id} has no identity (dataset or maker)")
    return key


def _pose(pose: PoseRecord | None) -> JsonObject | None:
    if pose is None:
        return None
    return {
        "translation": list(pose.translation),
        "rotation": list(pose.rotation),
        "grasped": pose.grasped,
    }


def _grasp(grasp: GraspRecord | None) -> JsonObject | None:
    if grasp is None:
        return None
    return {
        "translation": list(grasp.translation),
        "rotation": list(grasp.rotation),
        "grasped": grasp.grasped,
        "closing_speed": grasp.closing_speed,
        "max_effort": grasp.max_effort,
        "effort_unit": grasp.effort_unit,
    }


def object_entity(record: ObjectInstanceRecord) -> JsonObject:
    """The entity of an object instance."""
    return {
        "key": _object_key(record),
        "dataset": record.dataset,
        "dataset_id": record.dataset_id,
        "maker": record.maker,
        "common_name": record.common_name,
        "category": record.category,
        "other": record.other,
        "file": _file(record.file),
        "owner": record.owner,
        "created": _time(record.created),
    }


def measurement_entity(record: MeasurementRecord) -> JsonObject:
    """The entity of a measurement: its parts in a canonical order, no surrogate ids."""
    setup = _canonical(
        {
            "type": e.type,
            "name": e.name,
            "parameters": e.parameters,
            "output_quantities": list(e.output_quantities),
        }
        for e in record.setup.elements
    )
    outputs = sorted(
        (
            {
                "sensor": o.sensor_name,
                "quantity": o.quantity,
                "unit": o.unit,
                "values": None if o.values is None else list(o.values),
                "file": _file(o.file),
                "parameters": o.parameters,
            }
            for o in record.sensor_outputs
        ),
        key=lambda o: (o["sensor"], o["quantity"]),
    )
    estimates = _canonical(
        {
            "property": e.property,
            "kind": e.kind,
            "method": e.method,
            "ground_truth": e.ground_truth,
            "algorithm": None
            if e.algorithm is None
            else {"repository": e.algorithm.repository, "version": e.algorithm.version},
            "elements": sorted(
                (
                    {
                        "name": el.name,
                        "mean": el.mean,
                        "std": el.std,
                        "unit": el.unit,
                        "input_unit": el.input_unit,
                        "other": el.other,
                        "file": _file(el.file),
                    }
                    for el in e.elements
                ),
                key=lambda el: str(el["name"]),
            ),
            "probabilities": sorted(
                ({"label": p.label, "p": p.p} for p in e.probabilities),
                key=lambda p: str(p["label"]),
            ),
            "other": e.other,
        }
        for e in record.estimates
    )
    return {
        "owner": record.owner,
        "upload_id": record.upload_id,
        "created": _time(record.created),
        "measured_at": _time(record.measured_at),
        "object": _object_key(record.object_instance),
        "ground_truth": record.ground_truth,
        "method": record.method,
        "setup": setup,
        "sensor_outputs": outputs,
        "estimates": estimates,
        "grasp": _grasp(record.grasp),
        "object_pose": _pose(record.object_pose),
        "gripper_pose": _pose(record.gripper_pose),
        "image": _file(record.image),
    }


def entity_files(kind: str, line: Mapping[str, Any]) -> list[JsonObject]:
    """The file references of an entity (objects and measurements have them)."""
    if kind == "objects":
        return [line["file"]] if line.get("file") else []
    if kind != "measurements":
        return []
    found = [line.get("image")]
    found += [o.get("file") for o in line.get("sensor_outputs") or ()]
    for est in line.get("estimates") or ():
        found += [el.get("file") for el in est.get("elements") or ()]
    return [f for f in found if f]


def _file_records(kind: str, lines: Sequence[JsonObject]) -> list[FileRecord]:
    seen: dict[str, FileRecord] = {}
    for line in lines:
        for f in entity_files(kind, line):
            seen.setdefault(f["sha256"], FileRecord(f["sha256"], f["size"], f["media_type"]))
    return list(seen.values())


def _chunk(kind: str, lines: list[JsonObject]) -> Chunk:
    return Chunk(kind, lines, _file_records(kind, lines))


def _setup_identity(elements: Sequence[Mapping[str, Any]]) -> str:
    """A setup's stable identity: its elements' (type, name, parameters), sorted."""
    return canonical_json(
        sorted(canonical_json([e["type"], e["name"], e.get("parameters")]) for e in elements)
    )


# -- walking a store -------------------------------------------------------------------------


def iter_chunks(
    store: GraphStore, where: DumpFilter | None = None, page: int = MAX_PAGE_SIZE
) -> Iterator[Chunk]:
    """Every entity the filter keeps, in the order of ``KINDS``, a page at a time.

    The same store gives the same chunks: every listing is in a fixed order (creation time,
    then id; names; keys), and each entity's parts are sorted.
    """
    where = where or DumpFilter()
    yield Chunk(
        "users",
        [{"username": u.username, "organization": u.organization} for u in store.users()],
    )
    yield Chunk("properties", [p.to_json() for p in store.properties()])
    yield Chunk(
        "categories",
        [
            {"name": c.name, "parents": sorted(c.parents), "introduced_by": c.introduced_by}
            for c in store.categories()
        ],
    )
    yield Chunk(
        "materials",
        [
            {"name": m.name, "parent": m.parent, "introduced_by": m.introduced_by}
            for m in store.materials()
        ],
    )
    yield Chunk(
        "label_aliases",
        [
            {"kind": kind, "alias": alias, "target": target}
            for kind in ("category", "material")
            for alias, target in sorted(store.label_aliases(kind).items())
        ],
    )
    yield Chunk(
        "reference_tables",
        [
            {
                "name": t.name,
                "body": t.body,
                "source": t.source,
                "weight": t.weight,
                "created": _time(t.created),
            }
            for t in store.reference_tables()
        ],
    )
    datasets: Sequence[str | None] = where.datasets or (None,)
    objects: dict[str, str] = {}  # id -> identity key, of the objects dumped
    for dataset in datasets:
        after = None
        while True:
            opage = store.list_object_instances(ObjectFilter(dataset=dataset), page, after)
            lines = [object_entity(r) for r in opage.items if r.id not in objects]
            objects.update((r.id, line["key"]) for r, line in zip(opage.items, lines, strict=False))
            if lines:
                yield _chunk("objects", lines)
            if not opage.has_next_page:
                break
            after = opage.end_cursor
    for dataset in datasets:
        after = None
        while True:
            mpage = store.list_measurements(
                MeasurementFilter(dataset=dataset, created_after=where.since), page, after
            )
            if mpage.items:
                yield _chunk("measurements", [measurement_entity(r) for r in mpage.items])
            if not mpage.has_next_page:
                break
            after = mpage.end_cursor
    links = []
    for a, b in store.same_object_links():
        if a in objects and b in objects:
            ka, kb = sorted((objects[a], objects[b]))
            links.append({"a": ka, "b": kb, "by": store.same_object_link(a, b)[1]})
    yield Chunk("same_object_links", sorted(links, key=canonical_json))
    yield from _proposal_chunks(store, objects, where, page)
    yield Chunk(
        "benchmark_tasks",
        [
            {
                "name": t.name,
                "property": t.property,
                "kind": t.kind,
                "body": t.body,
                "created": _time(t.created),
            }
            for t in store.benchmark_tasks()
        ],
    )
    for task in store.benchmark_tasks():
        subs = [
            s
            for s in store.submissions(task.name, with_estimates=True)
            if where.since is None or s.created >= where.since
        ]
        setups = {
            s.id: s
            for s in store.get_setups(sorted({s.setup_id for s in subs if s.setup_id}))
            if s is not None
        }
        lines = []
        for s in subs:
            setup = setups.get(s.setup_id) if s.setup_id else None
            lines.append(
                {
                    "id": s.id,
                    "key": s.key,
                    "task": s.task,
                    "setup": s.setup,
                    "setup_elements": None
                    if setup is None
                    else _setup_identity(
                        [
                            {"type": e.type, "name": e.name, "parameters": e.parameters}
                            for e in setup.elements
                        ]
                    ),
                    "algorithm": s.algorithm,
                    "version": s.version,
                    "modality": s.modality,
                    "baseline": s.baseline,
                    "source": s.source,
                    "owner": s.owner,
                    "created": _time(s.created),
                    "rejected": list(s.rejected),
                    "score": s.score,
                    "estimates": list(s.estimates or ()),
                }
            )
        if lines:
            yield Chunk("submissions", lines)


def _proposal_chunks(
    store: GraphStore, objects: Mapping[str, str], where: DumpFilter, page: int
) -> Iterator[Chunk]:
    lines: list[JsonObject] = []
    if not store.counts().get("graspProposals"):
        return  # one query rather than one per object
    for object_id, key in objects.items():
        after = None
        while True:
            ppage = store.grasp_proposals(object_id, first=page, after=after)
            records = [r for r in ppage.items if where.since is None or r.created >= where.since]
            measured = {
                m.id: m
                for m in store.get_measurements(
                    sorted({r.measurement_id for r in records if r.measurement_id}), series=False
                )
                if m is not None
            }
            for r in records:
                lines.append(_proposal_entity(r, key, measured))
            if len(lines) >= page:
                yield Chunk("grasp_proposals", lines)
                lines = []
            if not ppage.has_next_page:
                break
            after = ppage.end_cursor
    if lines:
        yield Chunk("grasp_proposals", lines)


def _proposal_entity(
    r: GraspProposalRecord, key: str, measured: Mapping[str, MeasurementRecord]
) -> JsonObject:
    m = measured.get(r.measurement_id) if r.measurement_id else None
    return {
        "id": r.id,
        "object": key,
        "gripper": r.gripper,
        "translation": list(r.pose.translation),
        "rotation": list(r.pose.rotation),
        "approach": list(r.approach),
        "width": r.width,
        "score": r.score,
        "scores": r.scores,
        "algorithm": None
        if r.algorithm is None
        else {"repository": r.algorithm.repository, "version": r.algorithm.version},
        "assumed_properties": r.assumed_properties,
        "outcome": None
        if r.outcome is None
        else {
            "success": r.outcome.success,
            "lifted_height": r.outcome.lifted_height,
            "reason": r.outcome.reason,
            "evaluated": _time(r.outcome.evaluated),
        },
        "measurement": None if m is None else {"owner": m.owner, "upload_id": m.upload_id},
        "owner": r.owner,
        "created": _time(r.created),
    }


def logical_digest(store: GraphStore) -> str:
    """SHA-256 over every entity of the store, by kind, without the fields a load assigns
    anew (``VOLATILE``): equal on two backends holding the same content.

    Within a kind the entities' hashes are sorted, so the order of the store's listings (two
    measurements created in the same instant, say) does not matter.
    """
    hashes: dict[str, list[bytes]] = defaultdict(list)
    for chunk in iter_chunks(store):
        volatile = VOLATILE.get(chunk.kind, ())
        for line in chunk.lines:
            kept = {k: v for k, v in line.items() if k not in volatile}
            hashes[chunk.kind].append(hashlib.sha256(canonical_json(kept).encode()).digest())
    h = hashlib.sha256()
    for kind in KINDS:
        items = sorted(hashes.get(kind, ()))
        h.update(f"{kind}:{len(items)}\n".encode())
        for item in items:
            h.update(item)
    return h.hexdigest()


# -- loading ---------------------------------------------------------------------------------


def _entity_key(kind: str, line: Mapping[str, Any]) -> str:
    """What identifies an entity of ``kind``: two entities with one key are duplicates."""
    fields = {
        "users": ("username",),
        "properties": ("name",),
        "categories": ("name",),
        "materials": ("name",),
        "label_aliases": ("kind", "alias"),
        "reference_tables": ("name",),
        "objects": ("key",),
        "measurements": ("owner", "upload_id"),
        "same_object_links": ("a", "b"),
        "grasp_proposals": ("id",),
        "benchmark_tasks": ("name",),
        "submissions": ("key",),
    }[kind]
    return canonical_json([line.get(f) for f in fields])


def _ref(line: Mapping[str, Any], full: bool) -> JsonObject:
    """The ``object_instance`` part of a document for an object entity: its identity, and
    with ``full`` everything an upload can give it (its file by name)."""
    ref = {k: line.get(k) for k in ("dataset", "dataset_id", "maker", "common_name")}
    if full:
        ref |= {"category": line.get("category"), "other": line.get("other")}
        if line.get("file"):
            ref["file"] = line["file"]["name"] or line["file"]["sha256"]
    return {k: v for k, v in ref.items() if v is not None}


def _pose_doc(pose: Mapping[str, Any] | None, extra: Sequence[str]) -> JsonObject | None:
    if pose is None:
        return None
    doc = {"translation": pose["translation"], "rotation": {"quaternion": pose["rotation"]}}
    return doc | {k: pose[k] for k in extra if pose.get(k) is not None}


class _Files:
    """The files of one document by the keys it refers to them with."""

    def __init__(self, where: str) -> None:
        self.where = where
        self.records: dict[str, FileRecord] = {}

    def key(self, ref: Mapping[str, Any] | None) -> str | None:
        if ref is None:
            return None
        key = ref.get("name") or ref["sha256"]
        record = FileRecord(ref["sha256"], ref["size"], ref.get("media_type"), key)
        known = self.records.setdefault(key, record)
        if known.sha256 != record.sha256:
            raise LoadError(f"{self.where}: two different files are named {key!r}")
        return str(key)


def measurement_document(
    line: Mapping[str, Any], obj: Mapping[str, Any], full_object: bool, where: str
) -> tuple[JsonObject, dict[str, FileRecord]]:
    """The upload document of a measurement entity and its files by key; ``obj`` is the
    entity of its object (given whole when the measurement is to create it)."""
    files = _Files(where)
    ref = _ref(obj, full_object)
    if full_object and obj.get("file"):
        ref["file"] = files.key(obj["file"])
    doc: JsonObject = {
        "upload_id": line["upload_id"],
        "object_instance": ref,
        "setup": [
            {k: v for k, v in e.items() if v is not None or k == "parameters"}
            for e in line["setup"]
        ],
        "sensor_outputs": [
            {
                "sensor": o["sensor"],
                "quantity": o["quantity"],
                "unit": o.get("unit"),
                "values": o.get("values"),
                "file": files.key(o.get("file")),
                "parameters": o.get("parameters"),
            }
            for o in line.get("sensor_outputs") or ()
        ],
        "estimates": [
            {
                "property": e["property"],
                "kind": e.get("kind"),
                "method": e.get("method"),
                "ground_truth": e.get("ground_truth", False),
                "algorithm": e.get("algorithm"),
                "elements": [
                    {
                        "name": el["name"],
                        "mean": el["mean"],
                        "std": el.get("std"),
                        "unit": el.get("unit") or None,
                        "other": el.get("other"),
                        "file": files.key(el.get("file")),
                    }
                    for el in e["elements"]
                ]
                if e.get("kind") == "continuous"
                else None,
                "probabilities": e.get("probabilities") if e.get("kind") != "continuous" else None,
                "other": e.get("other"),
            }
            for e in line.get("estimates") or ()
        ],
        "grasp": _pose_doc(
            line.get("grasp"), ("grasped", "closing_speed", "max_effort", "effort_unit")
        ),
        "object_pose": _pose_doc(line.get("object_pose"), ()),
        "gripper_pose": _pose_doc(line.get("gripper_pose"), ("grasped",)),
        "ground_truth": line.get("ground_truth", False),
        "method": line.get("method"),
        "image": files.key(line.get("image")),
        "measured_at": line.get("measured_at"),
    }
    return {k: v for k, v in doc.items() if v is not None}, files.records


def _exact(plan: MeasurementPlan, line: Mapping[str, Any]) -> MeasurementPlan:
    """The plan with the entity's stored values put back where planning recomputes them (the
    input units of estimates, normalised rotations), so that a load stores them bit for bit."""
    estimates = []
    for spec, entity in zip(plan.estimates, line.get("estimates") or (), strict=True):
        sources = entity.get("elements") or ()
        pairs = list(zip(spec.elements, sources, strict=True))
        if any(el.input_unit != src.get("input_unit") for el, src in pairs):
            # (``dataclasses.replace`` costs more than the rest of this function: only where
            # the input unit differs)
            elements = tuple(replace(el, input_unit=src.get("input_unit")) for el, src in pairs)
            spec = replace(spec, elements=elements)
        estimates.append(spec)

    def pose(name: str) -> PoseRecord | None:
        p = line.get(name)
        if p is None:
            return None
        t, q = p["translation"], p["rotation"]
        return PoseRecord((t[0], t[1], t[2]), (q[0], q[1], q[2], q[3]), p.get("grasped"))

    grasp = plan.grasp
    g = line.get("grasp")
    if grasp is not None and g is not None:
        q = g["rotation"]
        grasp = replace(grasp, rotation=(q[0], q[1], q[2], q[3]))
    return replace(
        plan,
        estimates=tuple(estimates),
        grasp=grasp,
        object_pose=pose("object_pose"),
        gripper_pose=pose("gripper_pose"),
    )


@dataclass
class LoadReport:
    """What a load did: entities written or found already stored, by kind, and notes."""

    written: dict[str, int] = field(default_factory=lambda: defaultdict(int))
    present: dict[str, int] = field(default_factory=lambda: defaultdict(int))
    notes: list[str] = field(default_factory=list)

    def lines(self) -> list[str]:
        """The report as lines to print."""
        out = [
            f"{kind}: {self.written.get(kind, 0)} written, {self.present.get(kind, 0)} present"
            for kind in KINDS
            if self.written.get(kind) or self.present.get(kind)
        ]
        return out + [f"note: {n}" for n in self.notes]


#: The placeholder email of a user a load creates (emails are never in an archive).
PLACEHOLDER_EMAIL = "{username}@archive.invalid"


class Loader:
    """Checks entity chunks against a target store, then writes them into it.

    Call ``check`` on every chunk first (it writes nothing and raises LoadError naming the
    first problem), then ``load`` on each in the same order and ``finish`` at the end. Each
    chunk is written in transactions of its own (one per owner), so a load stopped midway
    leaves whole chunks, and running it again writes only what is missing.
    """

    def __init__(self, store: GraphStore, map_user: Mapping[str, str] | None = None) -> None:
        self.store = store
        self.map_user = dict(map_user or {})
        self.report = LoadReport()
        self._kind_index = -1
        self._seen: set[bytes] = set()
        self._users: set[str] = set()
        self._objects: dict[str, JsonObject] = {}
        self._needed_measurements: set[tuple[str, str]] = set()
        self._measurement_ids: dict[tuple[str, str], str] = {}
        self._pending_objects: dict[str, JsonObject] = {}
        self._created_objects: set[str] = set()
        # An object with a file is created, with its file, by its first measurement in the
        # archive: (chunk, line) of that measurement by object, found by ``check``; and the
        # objects with a file each measurement chunk refers to.
        self._first_use: dict[str, tuple[str, int]] = {}
        self._file_refs: dict[str, set[str]] = defaultdict(set)
        self._started = False
        for old, new in self.map_user.items():
            if store.get_user(new) is None:
                raise LoadError(f"--map-user {old}={new}: no user {new!r} in the target store")

    def owner(self, username: str | None) -> str | None:
        """The target store's username for an archive's username."""
        return None if username is None else self.map_user.get(username, username)

    # -- checking ----------------------------------------------------------------------------

    def check(self, chunk: Chunk | EncodedChunk, where: str) -> None:
        """Check a chunk without writing anything; LoadError naming ``where`` and the entity."""
        if isinstance(chunk, EncodedChunk):
            chunk = chunk.decode(where)
        self.check_kind(chunk.kind, len(chunk.lines), where)
        self.add_summary(chunk.kind, where, self.summarise(chunk, where))

    def check_kind(self, kind: str, count: int, where: str) -> None:
        """Check that a chunk of ``count`` entities of ``kind`` may come next."""
        if kind not in KINDS:
            raise LoadError(f"{where}: unknown kind of entity {kind!r}")
        index = KINDS.index(kind)
        if index < self._kind_index:
            raise LoadError(f"{where}: {kind} after {KINDS[self._kind_index]}")
        self._kind_index = index
        if count > MAX_CHUNK_LINES:
            raise LoadError(f"{where}: more than {MAX_CHUNK_LINES} entities in one chunk")

    def summarise(self, chunk: Chunk, where: str) -> CheckSummary:
        """Check each entity of a chunk on its own (a worker process may do this for a chunk
        of measurements, with a copy of this loader); its keys and the objects with a file
        its measurements refer to, for ``add_summary``. Of a chunk of measurements it changes
        nothing in the loader (those of users and objects it notes)."""
        summary = CheckSummary([], [])
        for n, line in enumerate(chunk.lines, 1):
            at = f"{where} line {n}"
            if not isinstance(line, dict):
                raise LoadError(f"{at}: an entity is a JSON object")
            missing = [f for f in REQUIRED[chunk.kind] if f not in line]
            if missing:
                raise LoadError(f"{at}: {chunk.kind} entity without {', '.join(missing)}")
            summary.keys.append(_entity_key(chunk.kind, line))
            try:
                self._check_line(chunk.kind, line, at)
            except (DocumentError, KeyError, TypeError, ValueError, IndexError) as exc:
                if isinstance(exc, LoadError):
                    raise
                raise LoadError(f"{at}: {chunk.kind} entity refused: {exc}") from None
            if chunk.kind == "measurements" and self._objects[line["object"]].get("file"):
                summary.file_objects.append((n, line["object"]))
        return summary

    def add_summary(self, kind: str, where: str, summary: CheckSummary) -> None:
        """Check a summarised chunk against the chunks before it (no entity twice) and note
        what the load needs from it; LoadError naming the entity."""
        for n, key in enumerate(summary.keys, 1):
            digest = hashlib.sha256(f"{kind}\0{key}".encode()).digest()[:16]
            if digest in self._seen:
                raise LoadError(f"{where} line {n}: duplicated {kind} entity {key}")
            self._seen.add(digest)
        for n, key in summary.file_objects:
            self._first_use.setdefault(key, (where, n))
            self._file_refs[where].add(key)

    def _known_user(self, username: str | None, at: str) -> None:
        if username is None:
            return
        if username not in self._users and username not in self.map_user:
            raise LoadError(f"{at}: user {username!r} is not among the archive's users")

    def _check_line(self, kind: str, line: JsonObject, at: str) -> None:
        if kind == "users":
            if not isinstance(line["username"], str) or not line["username"]:
                raise LoadError(f"{at}: a username is a non-empty text")
            self._users.add(line["username"])
        elif kind == "properties":
            stored = self.store.vocabulary().properties.get(line["name"])
            if stored is None or canonical_json(stored.to_json()) != canonical_json(line):
                raise LoadError(
                    f"{at}: property {line['name']!r} is not defined the same in the target"
                    " store (an archive of another ipalm version?)"
                )
        elif kind in ("categories", "materials"):
            self._known_user(line["introduced_by"], at)
        elif kind == "objects":
            self._known_user(line["owner"], at)
            key = identity_key(
                line["dataset"], line["dataset_id"], line["maker"], line["common_name"]
            )
            if key != line["key"]:
                raise LoadError(f"{at}: object key {line['key']!r} is not its identity")
            self._objects[line["key"]] = {"file": line.get("file")}
        elif kind == "measurements":
            self._known_user(line["owner"], at)
            if line["object"] not in self._objects:
                raise LoadError(f"{at}: object {line['object']} is not among the archive's objects")
            for part in ("setup", "sensor_outputs", "estimates"):
                if not isinstance(line.get(part) or [], list):
                    raise LoadError(f"{at}: {part} of a measurement entity is a list")
            # The document itself is checked as it is written, a batch at a time (the
            # store's own write path, atomic per batch): checking it here as well would
            # parse every measurement twice.
        elif kind == "same_object_links":
            self._known_user(line["by"], at)
            for end in ("a", "b"):
                if line[end] not in self._objects:
                    raise LoadError(f"{at}: object {line[end]} is not among the archive's objects")
        elif kind == "grasp_proposals":
            self._known_user(line["owner"], at)
            if line["object"] not in self._objects:
                raise LoadError(f"{at}: object {line['object']} is not among the archive's objects")
            plan_grasp_proposals(
                "x", line["gripper"], [_proposal_input(line)], "x", parse_time(line["created"])
            )
            if line.get("measurement"):
                m = line["measurement"]
                self._needed_measurements.add((m["owner"], m["upload_id"]))
        elif kind == "submissions":
            self._known_user(line["owner"], at)
            parse_time(line["created"])
        elif kind == "benchmark_tasks":
            parse_time(line["created"])

    # -- loading -----------------------------------------------------------------------------

    def load(self, chunk: Chunk, where: str) -> None:
        """Write one chunk checked under the same ``where`` (its files must be in the target's
        file store already); a measurement the store refuses is a LoadError naming ``where``
        and the entity, and nothing of its chunk is written."""
        if chunk.kind not in ("objects", "measurements") and self._pending_objects:
            self._flush_objects()
        if chunk.kind == "measurements":
            self._load_measurements(chunk.lines, where)
        else:
            getattr(self, f"_load_{chunk.kind}")(chunk.lines)

    def write_measurement_chunk(self, chunk: Chunk, where: str) -> ChunkOutcome:
        """Write one checked chunk of measurements, as ``load`` does, and return what it did
        instead of adding it to this loader's report: a loader copied into a worker process
        writes, the loader it was copied from ``merge``s."""
        report, ids, pending = self.report, self._measurement_ids, set(self._pending_objects)
        self.report, self._measurement_ids = LoadReport(), {}
        try:
            self._load_measurements(chunk.lines, where)
            return ChunkOutcome(
                dict(self.report.written),
                dict(self.report.present),
                self.report.notes,
                self._measurement_ids,
                sorted(pending - set(self._pending_objects)),
            )
        finally:
            self.report, self._measurement_ids = report, ids

    def merge(self, outcome: ChunkOutcome) -> None:
        """Add what a chunk written elsewhere (``write_measurement_chunk``) did to this loader."""
        for kind, n in outcome.written.items():
            self.report.written[kind] += n
        for kind, n in outcome.present.items():
            self.report.present[kind] += n
        self.report.notes.extend(outcome.notes)
        self._measurement_ids.update(outcome.measurement_ids)
        for key in outcome.created_objects:
            self._pending_objects.pop(key, None)

    def waits_for(self, where: str) -> set[str]:
        """The measurement chunks that must be written before the chunk checked as ``where``:
        those whose measurement creates an object (with its file) that this chunk refers to."""
        return {
            self._first_use[key][0]
            for key in self._file_refs.get(where, ())
            if key in self._pending_objects
        } - {where}

    def finish(self) -> LoadReport:
        """Write what is left (objects with a file that no measurement created); the report."""
        self._flush_objects()
        return self.report

    def _count(self, kind: str, written: bool) -> None:
        (self.report.written if written else self.report.present)[kind] += 1

    def _load_users(self, lines: list[JsonObject]) -> None:
        for line in lines:
            name = line["username"]
            if name in self.map_user:
                continue
            if self.store.get_user(name) is not None:
                self._count("users", False)
                continue
            self.store.create_user(
                name, PLACEHOLDER_EMAIL.format(username=name), line["organization"]
            )
            self.store.set_user_active(name, False)
            self._count("users", True)

    def _load_properties(self, lines: list[JsonObject]) -> None:
        for _ in lines:
            self._count("properties", False)

    def _load_categories(self, lines: list[JsonObject]) -> None:
        stored = {c.name: set(c.parents) for c in self.store.categories()}
        for line in parents_first(lines, lambda line: line["parents"]):
            if line["name"] in stored and set(line["parents"]) <= stored[line["name"]]:
                self._count("categories", False)
                continue
            self.store.upsert_category(
                line["name"], line["parents"], self.owner(line["introduced_by"])
            )
            self._count("categories", True)

    def _load_materials(self, lines: list[JsonObject]) -> None:
        stored = {m.name: m.parent for m in self.store.materials()}
        for line in parents_first(lines, lambda line: [line["parent"]] if line["parent"] else []):
            if line["name"] in stored and stored[line["name"]] == line["parent"]:
                self._count("materials", False)
                continue
            self.store.upsert_material(
                line["name"], line["parent"], self.owner(line["introduced_by"])
            )
            self._count("materials", True)

    def _load_label_aliases(self, lines: list[JsonObject]) -> None:
        stored = {k: self.store.label_aliases(k) for k in ("category", "material")}
        for line in lines:
            if stored[line["kind"]].get(line["alias"]) == line["target"]:
                self._count("label_aliases", False)
                continue
            self.store.set_label_alias(line["kind"], line["alias"], line["target"])
            self._count("label_aliases", True)

    def _load_reference_tables(self, lines: list[JsonObject]) -> None:
        for line in lines:
            created = self.store.put_reference_table(
                line["name"], line["body"], line["source"], float(line["weight"])
            )
            self._count("reference_tables", created)

    def _load_objects(self, lines: list[JsonObject]) -> None:
        vocabulary = self.store.vocabulary()
        users: dict[str, UserRecord] = {}
        for line in lines:
            self._objects[line["key"]] = line
            if line.get("file"):
                if self._find(line["key"]) is not None:
                    self._count("objects", False)
                    self._created_objects.add(line["key"])
                else:
                    # Only an upload attaches a file to an object: its first measurement does.
                    self._pending_objects[line["key"]] = line
                continue
            owner = self.owner(line["owner"]) or ""
            if owner not in users:
                users[owner] = self.store.require_user(owner)
            # find or create in one transaction (what ``upsert_object_instance`` does, without
            # its reads before and after)
            spec = plan_object_instance(_ref(line, True), vocabulary)
            _, existed, _ = self.store._upsert_object(spec, users[owner])
            self._created_objects.add(line["key"])
            self._count("objects", not existed)

    def _find(self, key: str) -> ObjectInstanceRecord | None:
        return self.store.find_object_instance(**json_identity(key))

    def _flush_objects(self) -> None:
        for key, line in list(self._pending_objects.items()):
            self.store.upsert_object_instance(
                _ref(line, True) | {"file": None}, self.owner(line["owner"]) or ""
            )
            self.report.notes.append(
                f"object {key}: created without its file {line['file']['sha256']}"
                " (no measurement of it in the archive to attach it)"
            )
            self._count("objects", True)
            del self._pending_objects[key]

    def _plan(self, line: JsonObject, n: int, where: str, full: bool) -> PlannedUpload:
        at = f"{where} line {n} (upload {line['upload_id']!r})"
        key = line["object"]
        try:
            doc, files = measurement_document(line, self._objects[key], full, key)
            plan = plan_document(
                parse_measurement_document(doc), self.store.vocabulary(), files.keys()
            )
            plan, _ = category_from_ground_truth(plan, "")
            return PlannedUpload(_exact(plan, line), files)
        except DocumentError as exc:
            raise LoadError(f"{at}: {exc}") from None
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            raise LoadError(f"{at}: measurement entity refused: {exc!r}") from None

    def _load_measurements(self, lines: list[JsonObject], where: str) -> None:
        # Every document of the chunk is planned before any is written.
        by_owner: dict[str, list[tuple[JsonObject, PlannedUpload]]] = defaultdict(list)
        creating: dict[str, list[str]] = defaultdict(list)
        for n, line in enumerate(lines, 1):
            owner = self.owner(line["owner"]) or ""
            key = line["object"]
            # a pending object is created by its first measurement in the archive
            full = key in self._pending_objects and self._first_use.get(key) == (where, n)
            if full:
                creating[owner].append(key)
            by_owner[owner].append((line, self._plan(line, n, where, full)))
        for upload in (u for group in by_owner.values() for _, u in group):
            for record in upload.files.values():
                if not self.store.files.exists(record.sha256):
                    raise LoadError(f"{where}: file {record.sha256} is not in the archive")
        for username, planned in by_owner.items():
            user = self.store.require_user(username)
            group = [line for line, _ in planned]
            uploads = [upload for _, upload in planned]
            results = self.store.upload_commits.run((uploads, user))
            for line, result in zip(group, results, strict=True):
                self._count("measurements", result.created)
                ident = (line["owner"], line["upload_id"])
                if ident in self._needed_measurements:
                    self._measurement_ids[ident] = result.measurement_id
            for key in creating[username]:
                line = self._pending_objects.pop(key, {})
                if line:
                    self._count("objects", True)
                    if self.owner(line["owner"]) != username:
                        self.report.notes.append(
                            f"object {key}: owned by {username}, whose measurement created it"
                            f" with its file, not by {self.owner(line['owner'])}"
                        )

    def _load_same_object_links(self, lines: list[JsonObject]) -> None:
        for line in lines:
            a, b = self._find(line["a"]), self._find(line["b"])
            if a is None or b is None:
                raise LoadError(f"same-object link {line['a']} - {line['b']}: an object is missing")
            if self.store.same_object_link(a.id, b.id)[0]:
                self._count("same_object_links", False)
                continue
            self.store.mark_same_object(a.id, b.id, self.owner(line["by"]))
            self._count("same_object_links", True)

    def _load_grasp_proposals(self, lines: list[JsonObject]) -> None:
        stored = {
            r.id: r
            for r in self.store.get_grasp_proposals([line["id"] for line in lines])
            if r is not None
        }
        groups: dict[tuple[str, str, str, str], list[JsonObject]] = defaultdict(list)
        for line in lines:
            if line["id"] not in stored:
                owner = self.owner(line["owner"]) or ""
                groups[(line["object"], line["gripper"], owner, line["created"])].append(line)
        for (key, gripper, owner, created), group in groups.items():
            obj = self._find(key)
            if obj is None:
                raise LoadError(f"grasp proposal {group[0]['id']}: object {key} is missing")
            user = self.store.require_user(owner)
            planned = plan_grasp_proposals(
                obj.id, gripper, [_proposal_input(g) for g in group], owner, parse_time(created)
            )
            records = [
                replace(
                    r,
                    id=g["id"],
                    pose=PoseRecord(
                        tuple(g["translation"]),
                        tuple(g["rotation"]),
                    ),
                    approach=tuple(g["approach"]),
                )
                for r, g in zip(planned, group, strict=True)
            ]
            self.store._write_grasp_proposals(obj.id, records, user)
        for line in lines:
            self._count("grasp_proposals", line["id"] not in stored)
            outcome = line.get("outcome")
            if outcome is None:
                continue
            have = stored.get(line["id"])
            wanted = GraspOutcome(
                outcome["success"],
                outcome.get("lifted_height"),
                outcome.get("reason"),
                parse_time(outcome["evaluated"]) if outcome.get("evaluated") else None,
            )
            if have is not None and have.outcome == wanted:
                continue
            mid = None
            if line.get("measurement"):
                m = line["measurement"]
                mid = self._measurement_ids.get((m["owner"], m["upload_id"]))
                if mid is None:
                    self.report.notes.append(
                        f"grasp proposal {line['id']}: its measurement {m['upload_id']!r} is not"
                        " in the archive; its outcome is stored without it"
                    )
            self.store.record_grasp_outcome(
                line["id"], wanted, mid, self.owner(line["owner"]) or ""
            )

    def _load_benchmark_tasks(self, lines: list[JsonObject]) -> None:
        for line in lines:
            created = self.store.put_benchmark_task(
                BenchmarkTaskRecord(
                    line["name"],
                    line["property"],
                    line["kind"],
                    line["body"],
                    parse_time(line["created"]),
                )
            )
            self._count("benchmark_tasks", created)

    def _load_submissions(self, lines: list[JsonObject]) -> None:
        setups: dict[str, str] | None = None
        for line in lines:
            setup_id = None
            if line.get("setup_elements"):
                if setups is None:
                    setups = self._setup_ids()
                setup_id = setups.get(line["setup_elements"])
            _, created = self.store.write_submission(
                SubmissionRecord(
                    id=line["id"],
                    key=line["key"],
                    task=line["task"],
                    setup=line["setup"],
                    setup_id=setup_id,
                    algorithm=line["algorithm"],
                    version=line.get("version"),
                    modality=line["modality"],
                    baseline=bool(line["baseline"]),
                    source=line["source"],
                    owner=self.owner(line["owner"]),
                    created=parse_time(line["created"]),
                    rejected=tuple(line.get("rejected") or ()),
                    score=line["score"],
                    estimates=tuple(line.get("estimates") or ()),
                )
            )
            self._count("submissions", created)

    def _setup_ids(self) -> dict[str, str]:
        found: dict[str, str] = {}
        after = None
        while True:
            page = self.store.list_setups(MAX_PAGE_SIZE, after)
            for s in page.items:
                found[
                    _setup_identity(
                        [
                            {"type": e.type, "name": e.name, "parameters": e.parameters}
                            for e in s.elements
                        ]
                    )
                ] = s.id
            if not page.has_next_page:
                return found
            after = page.end_cursor


def parents_first(
    lines: Sequence[JsonObject], parents: Callable[[JsonObject], Sequence[str]]
) -> list[JsonObject]:
    """Vocabulary entities ordered so that each comes after its parents in ``lines``, so
    that a load stores each parent as the archive has it (who introduced it) rather than as
    the bare parent its child's upsert would make."""
    by_name = {line["name"]: line for line in lines}
    ordered: list[JsonObject] = []
    done: set[str] = set()

    def visit(name: str, path: frozenset[str]) -> None:
        if name in done or name not in by_name or name in path:
            return
        for parent in parents(by_name[name]):
            visit(parent, path | {name})
        done.add(name)
        ordered.append(by_name[name])

    for line in lines:
        visit(line["name"], frozenset())
    return ordered


def json_identity(key: str) -> dict[str, str | None]:
    """The identity fields of an object's identity key (``normalize.identity_key``)."""
    import json

    kind, first, second = json.loads(key)
    if kind == "dataset":
        return {"dataset": first, "dataset_id": second}
    return {"maker": first, "common_name": second}


def _proposal_input(line: Mapping[str, Any]) -> GraspProposalInput:
    algorithm = line.get("algorithm")
    from ipalm.graph.model import AlgorithmRecord

    return GraspProposalInput(
        translation=line["translation"],
        rotation=line["rotation"],
        width=line["width"],
        approach=line["approach"],
        score=line["score"],
        scores=line.get("scores") or {},
        algorithm=None
        if algorithm is None
        else AlgorithmRecord(algorithm["repository"], algorithm.get("version")),
        assumed_properties=line.get("assumed_properties") or {},
    )


__all__ = [
    "KINDS",
    "BlobBuffer",
    "CheckSummary",
    "Chunk",
    "ChunkOutcome",
    "DumpFilter",
    "EncodedChunk",
    "LoadError",
    "LoadReport",
    "Loader",
    "iter_chunks",
    "logical_digest",
]
