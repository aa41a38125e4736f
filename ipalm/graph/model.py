"""The domain model: what the store holds and returns, as immutable records.

Input documents live in ``ipalm.graph.documents`` (pydantic, validated at the boundary); these
records are what reads return, the same for every backend. Units are canonical SI; rotations are
unit quaternions (x, y, z, w); times are timezone-aware UTC datetimes.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from datetime import datetime
from importlib import resources
from typing import Any, Generic, Literal, TypeVar

T = TypeVar("T")
PropertyKind = Literal["continuous", "categorical"]
LabelKind = Literal["category", "material"]
JsonObject = dict[str, Any]


@dataclass(frozen=True, slots=True)
class PropertyDef:
    """A property definition: its kind, canonical SI unit, positivity and element names.

    ``aliases`` maps other names (the 2022 entry names such as ``mat-vision``) onto this
    property, each with the sensing modality the name implies (or None).
    """

    name: str
    kind: PropertyKind
    unit: str = ""
    positive: bool = False
    elements: tuple[str, ...] = ()
    label_kind: LabelKind | None = None
    default_unit: str | None = None
    aliases: dict[str, str | None] = field(default_factory=dict)
    description: str = ""

    def to_json(self) -> JsonObject:
        """The definition as a JSON-ready dict (the inverse of ``from_json``)."""
        return {
            "name": self.name,
            "kind": self.kind,
            "unit": self.unit,
            "positive": self.positive,
            "elements": list(self.elements),
            "label_kind": self.label_kind,
            "default_unit": self.default_unit,
            "aliases": dict(self.aliases),
            "description": self.description,
        }

    @classmethod
    def from_json(cls, data: JsonObject) -> PropertyDef:
        """Build a definition from its JSON form (as in ``data/properties.json``)."""
        return cls(
            name=data["name"],
            kind=data["kind"],
            unit=data.get("unit", ""),
            positive=bool(data.get("positive", False)),
            elements=tuple(data.get("elements", ())),
            label_kind=data.get("label_kind"),
            default_unit=data.get("default_unit"),
            aliases=dict(data.get("aliases", {})),
            description=data.get("description", ""),
        )


def builtin_properties() -> list[PropertyDef]:
    """The property definitions shipped with ipalm (``ipalm/graph/data/properties.json``)."""
    text = resources.files("ipalm.graph").joinpath("data/properties.json").read_text("utf-8")
    return [PropertyDef.from_json(item) for item in json.loads(text)["properties"]]


@dataclass(frozen=True, slots=True)
class UserRecord:
    """A user account. ``password_hash`` is an argon2 hash, never a password."""

    id: str
    username: str
    email: str
    organization: str
    is_admin: bool
    created: datetime
    password_hash: str | None = None
    active: bool = True


@dataclass(frozen=True, slots=True)
class TokenRecord:
    """An API token's metadata; the token itself is shown once and stored only as a hash."""

    id: str
    username: str
    name: str | None
    created: datetime
    revoked: datetime | None


@dataclass(frozen=True, slots=True)
class FileRecord:
    """A stored file: its content address, size and media type, and the label it was given."""

    sha256: str
    size: int
    media_type: str | None
    name: str | None = None


@dataclass(frozen=True, slots=True)
class ObjectInstanceRecord:
    """One physical object instance (a YCB banana, a lab's own sponge)."""

    id: str
    dataset: str | None
    dataset_id: str | None
    maker: str | None
    common_name: str | None
    category: str | None
    other: JsonObject | None
    file: FileRecord | None
    created: datetime
    owner: str | None = None


@dataclass(frozen=True, slots=True)
class SetupElementRecord:
    """A device or algorithm of a setup."""

    id: str
    type: str
    name: str
    parameters: JsonObject | None
    output_quantities: tuple[str, ...]


@dataclass(frozen=True, slots=True)
class SetupRecord:
    """A setup: identified by its set of elements."""

    id: str
    elements: tuple[SetupElementRecord, ...]
    created: datetime | None = None


@dataclass(frozen=True, slots=True)
class SensorOutputRecord:
    """One quantity recorded by one element in one measurement: inline values or a file.

    ``sample_count`` is the number of inline values (None for a file); ``values`` is None for
    a file and also when the record was read without its series (``series=False``).
    """

    id: str
    sensor_id: str
    sensor_name: str
    quantity: str
    unit: str | None
    values: tuple[float, ...] | None
    file: FileRecord | None
    parameters: JsonObject | None
    sample_count: int | None = None


@dataclass(frozen=True, slots=True)
class AlgorithmRecord:
    """The code that produced an estimate: a repository and an optional version."""

    repository: str
    version: str | None


@dataclass(frozen=True, slots=True)
class EstimateElementRecord:
    """One component of a continuous estimate, in the property's canonical unit.

    ``input_unit`` is the unit the upload gave (kept for provenance); ``mean`` and ``std`` are
    converted from it.
    """

    name: str
    mean: float
    std: float | None
    unit: str
    input_unit: str | None
    other: JsonObject | None
    file: FileRecord | None


@dataclass(frozen=True, slots=True)
class LabelProbabilityRecord:
    """The probability of one label (a category or a material) in a categorical estimate."""

    label: str
    label_kind: LabelKind
    p: float


@dataclass(frozen=True, slots=True)
class EstimateRecord:
    """A property estimate produced by a measurement."""

    id: str
    measurement_id: str
    property: str
    kind: PropertyKind
    method: str | None
    ground_truth: bool
    algorithm: AlgorithmRecord | None
    elements: tuple[EstimateElementRecord, ...]
    probabilities: tuple[LabelProbabilityRecord, ...]
    other: JsonObject | None


@dataclass(frozen=True, slots=True)
class PoseRecord:
    """A pose: translation in metres, rotation as a unit quaternion (x, y, z, w)."""

    translation: tuple[float, float, float]
    rotation: tuple[float, float, float, float]
    grasped: bool | None = None


@dataclass(frozen=True, slots=True)
class GraspRecord:
    """The grasp used in a measurement."""

    translation: tuple[float, float, float]
    rotation: tuple[float, float, float, float]
    grasped: bool | None
    closing_speed: float | None
    max_effort: float | None
    effort_unit: str | None


@dataclass(frozen=True, slots=True)
class MeasurementRecord:
    """A measurement with everything it owns, as one read returns it."""

    id: str
    upload_id: str
    created: datetime
    measured_at: datetime | None
    owner: str
    object_instance: ObjectInstanceRecord
    setup: SetupRecord
    sensor_outputs: tuple[SensorOutputRecord, ...]
    estimates: tuple[EstimateRecord, ...]
    grasp: GraspRecord | None
    object_pose: PoseRecord | None
    gripper_pose: PoseRecord | None
    ground_truth: bool
    method: str | None
    image: FileRecord | None


@dataclass(frozen=True, slots=True)
class WriteResult:
    """What writing one document did.

    ``created`` is False when the upload id was already stored: then nothing was written and
    ``measurement_id`` is the existing measurement's. ``warnings`` name what was kept as stored
    (a differing common name of an existing object, say), each with its field path.
    """

    measurement_id: str
    upload_id: str
    created: bool
    warnings: tuple[str, ...] = ()


@dataclass(frozen=True, slots=True)
class MeasurementFilter:
    """Filters of a measurement listing; None means no constraint.

    ``category`` matches instances of that category or of any category below it (is-a).
    ``setup_element`` is an element's name; ``owner`` a username; the time range is half-open,
    ``created_after <= created < created_before``.
    """

    dataset: str | None = None
    object_instance: str | None = None
    category: str | None = None
    property: str | None = None
    setup_element: str | None = None
    owner: str | None = None
    ground_truth: bool | None = None
    created_after: datetime | None = None
    created_before: datetime | None = None


SortOrder = Literal["created", "-created"]


@dataclass(frozen=True, slots=True)
class ObjectFilter:
    """Filters of an object listing; None means no constraint.

    ``category`` includes the categories below it; ``search`` matches a substring of the
    dataset, dataset id, maker or common name, ignoring case.
    """

    dataset: str | None = None
    category: str | None = None
    search: str | None = None
    has_measurements: bool | None = None


@dataclass(frozen=True, slots=True)
class Page(Generic[T]):
    """One page of a keyset-paginated listing."""

    items: tuple[T, ...]
    total_count: int
    end_cursor: str | None
    has_next_page: bool


@dataclass(frozen=True, slots=True)
class CategoryRecord:
    """An object category, with its is-a parents and who introduced it (``ipalm`` if seeded)."""

    name: str
    parents: tuple[str, ...]
    introduced_by: str | None


@dataclass(frozen=True, slots=True)
class ReferenceTableRecord:
    """A published table seeded as an initial prior (the CTU P(material | category), say).

    ``body`` is the table as JSON, ``source`` its citation, ``weight`` how many instances' worth
    of evidence it counts as (see ``docs/priors.md``).
    """

    name: str
    body: JsonObject
    source: str
    weight: float
    created: datetime


@dataclass(frozen=True, slots=True)
class MaterialRecord:
    """A material, with its is-a parent (``plastic`` for ``soft-plastic``)."""

    name: str
    parent: str | None
    introduced_by: str | None


# The records below are computed above the store (priors, grasping, benchmark) and kept in it.


@dataclass(frozen=True, slots=True)
class GraspOutcome:
    """What became of a grasp proposal when it was executed (in simulation or on a robot).

    ``lifted_height`` is how far the object's centre of mass rose, in metres (negative if it
    sank or fell); ``reason`` says why it failed (``slipped``, ``collision``) or anything else
    worth keeping; ``evaluated`` is when (None: when it is recorded).
    """

    success: bool
    lifted_height: float | None = None
    reason: str | None = None
    evaluated: datetime | None = None


@dataclass(frozen=True, slots=True)
class GraspProposalInput:
    """A grasp proposal to store, in the object's frame (see ``write_grasp_proposals``).

    ``translation`` in metres; ``rotation`` a unit quaternion (x, y, z, w); ``width`` the
    gripper opening in metres; ``approach`` the direction the gripper moves in along the
    grasp (any non-zero 3-vector, stored normalised). ``score`` ranks the proposals;
    ``scores`` keeps the named scores it was made from (``{"geometric": 0.8}``).
    ``assumed_properties`` are the object properties the planner assumed, as JSON (``{"mass":
    {"value": 0.35, "unit": "kg", "source": "belief"}}``).
    """

    translation: Sequence[float]
    rotation: Sequence[float]
    width: float
    approach: Sequence[float]
    score: float
    scores: Mapping[str, float] = field(default_factory=dict)
    algorithm: AlgorithmRecord | None = None
    assumed_properties: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class GraspProposalRecord:
    """A proposed grasp of an object by a gripper, in the object's frame.

    ``pose`` holds the translation (m) and the unit quaternion (x, y, z, w, with w >= 0);
    ``approach`` is a unit vector; ``outcome`` and ``measurement_id`` are set once the proposal
    was executed (the measurement that executed it, if it was uploaded). ``owner`` is the
    username of whoever wrote it.
    """

    id: str
    object_instance_id: str
    gripper: str
    pose: PoseRecord
    approach: tuple[float, float, float]
    width: float
    score: float
    scores: dict[str, float]
    algorithm: AlgorithmRecord | None
    assumed_properties: JsonObject
    outcome: GraspOutcome | None
    measurement_id: str | None
    owner: str | None
    created: datetime


@dataclass(frozen=True, slots=True)
class BenchmarkTaskRecord:
    """A benchmark task as stored: its name, property, kind and the whole definition as JSON
    (objects with their ground truth, unit, element; see ``ipalm.benchmark.tasks``)."""

    name: str
    property: str
    kind: str
    body: JsonObject
    created: datetime


@dataclass(frozen=True, slots=True)
class SubmissionRecord:
    """A benchmark submission with its score, as stored.

    ``key`` makes writing it idempotent; ``setup`` is the setup's name as the submitter gave
    it and ``setup_id`` the graph's Setup when known; ``algorithm`` the algorithm's URL.
    ``estimates`` (the accepted rows, as JSON) is None when read without them.
    ``rejected`` lists the refused rows ({line, path, message}); ``score`` holds the metrics.
    """

    id: str
    key: str
    task: str
    setup: str
    setup_id: str | None
    algorithm: str
    version: str | None
    modality: str
    baseline: bool
    source: str
    owner: str | None
    created: datetime
    rejected: tuple[JsonObject, ...]
    score: JsonObject
    estimates: tuple[JsonObject, ...] | None = None
