"""Upload documents as they arrive, validated with pydantic at the boundary.

A ``MeasurementDocument`` is ipalm's own upload format (the 2022 format is converted into it by
``ipalm.ingest``). Validation here checks structure, types and local rules (finite numbers,
probabilities in [0, 1], 3-vectors, unit quaternions, identity of the object). Rules that need the
store's vocabulary (known properties and their units) are checked in ``ipalm.graph.normalize``.
Every problem is reported, each with its field path; see ``parse_measurement_document``.
"""

from __future__ import annotations

import math
import re
from collections import Counter
from collections.abc import Mapping
from datetime import datetime
from typing import Annotated, Any, Literal

from pydantic import (
    AfterValidator,
    AllowInfNan,
    BaseModel,
    ConfigDict,
    Discriminator,
    Field,
    JsonValue,
    StrictBool,
    StrictFloat,
    StringConstraints,
    Tag,
    ValidationError,
    field_validator,
    model_validator,
)

from ipalm.graph.errors import DocumentError, FieldError
from ipalm.graph.globalids import store_id
from ipalm.graph.names import check_name, normalize_name
from ipalm.graph.rotations import check_order
from ipalm.graph.timestamps import time_range_problem

MAX_SERIES_LENGTH = 1_000_000
"""Most samples one inline sensor series may hold; longer series belong in a file."""

MAX_LIST_LENGTH = 10_000
"""Most estimates, elements, probabilities or sensor outputs one document may hold."""

QUATERNION_TOLERANCE = 1e-3
"""How far from 1 a rotation quaternion's norm may be."""


MAX_MAGNITUDE = 1e100
"""Largest absolute value of any number in a document: its square (in variances and the
priors' sums of squares) stays finite. 2022 accepted 1e308, whose square is infinite."""


def magnitude_problem(value: float) -> str | None:
    """Why a number (an int or a float) is not one ipalm takes: not finite, or beyond
    ±MAX_MAGNITUDE; None if it is. The one cap of every number the API takes."""
    try:
        if math.isfinite(value) and abs(value) <= MAX_MAGNITUDE:
            return None
    except OverflowError:  # an int too large for a float
        pass
    if isinstance(value, float) and not math.isfinite(value):
        return "must be a finite number (NaN and infinity are not stored)"
    return f"must lie within ±{MAX_MAGNITUDE:g}"


Number = Annotated[StrictFloat, AllowInfNan(False), Field(ge=-MAX_MAGNITUDE, le=MAX_MAGNITUDE)]
"""A finite JSON number within ±MAX_MAGNITUDE (an int or a float, never a string, a bool, NaN
or infinity)."""


def _non_negative(value: float) -> float:
    if value < 0:
        raise ValueError("must not be negative")
    return value


def _probability(value: float) -> float:
    if not 0.0 <= value <= 1.0:
        raise ValueError("a probability must lie in [0, 1]")
    return value


NonNegative = Annotated[Number, AfterValidator(_non_negative)]
Probability = Annotated[Number, AfterValidator(_probability)]
Name = Annotated[
    str,
    StringConstraints(min_length=1, max_length=200, strict=True),
    AfterValidator(normalize_name),
]
"""A name (object, category, label, setup element, ...): NFC, no control or invisible
characters (``ipalm.graph.names``)."""
Text = Annotated[str, StringConstraints(max_length=2000, strict=True)]
UnitText = Annotated[
    str, StringConstraints(max_length=100, strict=True), AfterValidator(normalize_name)
]
FileKey = Annotated[
    str, StringConstraints(min_length=1, max_length=255, strict=True), AfterValidator(check_name)
]
"""The name a document gives one of its files: only ever a label, never a path to open; kept
as written (not NFC), since it must match the name the file was sent under."""

MAX_OBJECT_KEYS = 1000
"""Most keys one free-form object (``parameters``, ``other``) may hold, nested ones included."""
MAX_OBJECT_DEPTH = 8
"""Deepest nesting of objects and lists in a free-form object."""
MAX_KEY_LENGTH = 200
"""Longest key of a free-form object (as a Name)."""
MAX_TEXT_LENGTH = 2000
"""Longest string in a free-form object (as a Text)."""


def _free_json_problem(value: JsonValue, depth: int, budget: list[int]) -> str | None:
    """Why a free-form JSON value breaks the caps (None: it keeps them); ``budget`` counts
    down the keys and items left."""
    if depth > MAX_OBJECT_DEPTH:
        return f"nests deeper than {MAX_OBJECT_DEPTH} levels"
    if isinstance(value, str):
        if len(value) > MAX_TEXT_LENGTH:
            return f"holds a string longer than {MAX_TEXT_LENGTH} characters"
    # Numbers beyond the cap are refused with their own path (``magnitude_problem``, in the
    # store's check of free-form JSON).
    elif isinstance(value, dict | list):
        budget[0] -= len(value)
        if budget[0] < 0:
            return f"holds more than {MAX_OBJECT_KEYS} keys and items"
        items = value.items() if isinstance(value, dict) else enumerate(value)
        for key, item in items:
            if isinstance(key, str) and len(key) > MAX_KEY_LENGTH:
                return f"has a key longer than {MAX_KEY_LENGTH} characters: {key[:40]!r}..."
            problem = _free_json_problem(item, depth + 1, budget)
            if problem is not None:
                return problem
    return None


def _free_object(value: dict[str, JsonValue]) -> dict[str, JsonValue]:
    problem = _free_json_problem(value, 1, [MAX_OBJECT_KEYS])
    if problem is not None:
        raise ValueError(problem)
    return value


FreeObject = Annotated[dict[str, JsonValue], AfterValidator(_free_object)]
"""A free-form JSON object within the caps: at most MAX_OBJECT_KEYS keys and items, keys of at
most MAX_KEY_LENGTH characters, strings of at most MAX_TEXT_LENGTH, nested at most
MAX_OBJECT_DEPTH deep (numbers within ±MAX_MAGNITUDE are checked with their own path)."""

UPLOAD_ID_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._:\-]{0,127}$")


def _upload_id(value: str) -> str:
    if not UPLOAD_ID_PATTERN.match(value):
        raise ValueError("an upload id is 1-128 characters of letters, digits and . _ : -")
    return value


UploadId = Annotated[str, StringConstraints(strict=True), AfterValidator(_upload_id)]


def _vector3(values: list[float]) -> list[float]:
    if len(values) != 3:
        raise ValueError(f"must be a list of exactly 3 numbers, got {len(values)}")
    return values


Vector3 = Annotated[list[Number], AfterValidator(_vector3)]


def _aware(value: datetime) -> datetime:
    problem = time_range_problem(value)
    if problem is not None:
        raise ValueError(problem)
    return value


AwareTime = Annotated[datetime, AfterValidator(_aware)]


class Document(BaseModel):
    """Base of every document part: unknown keys are errors, never silently ignored."""

    model_config = ConfigDict(extra="forbid", frozen=True)


class QuaternionRotation(Document):
    """A rotation as a unit quaternion in (x, y, z, w) order."""

    quaternion: list[Number]

    @model_validator(mode="after")
    def _unit_length(self) -> QuaternionRotation:
        if len(self.quaternion) != 4:
            raise ValueError(
                f"quaternion must have 4 components (x, y, z, w), got {len(self.quaternion)}"
            )
        norm = math.sqrt(sum(c * c for c in self.quaternion))
        if abs(norm - 1.0) > QUATERNION_TOLERANCE:
            raise ValueError(f"quaternion must have unit length, its norm is {norm:.6g}")
        return self


AngleUnit = Literal["deg", "degree", "degrees", "rad", "radian", "radians"]


class EulerRotation(Document):
    """A rotation as three Euler angles with an explicit unit and axis order."""

    euler: Vector3
    unit: AngleUnit
    order: Annotated[str, StringConstraints(strict=True), AfterValidator(check_order)] = "xyz"


def _rotation_kind(value: Any) -> str | None:
    if isinstance(value, Mapping):
        if "quaternion" in value:
            return "quaternion"
        if "euler" in value:
            return "euler"
    elif isinstance(value, QuaternionRotation):
        return "quaternion"
    elif isinstance(value, EulerRotation):
        return "euler"
    return None


Rotation = Annotated[
    Annotated[QuaternionRotation, Tag("quaternion")] | Annotated[EulerRotation, Tag("euler")],
    Discriminator(
        _rotation_kind,
        custom_error_type="rotation",
        custom_error_message="a rotation is {'quaternion': [x, y, z, w]} or"
        " {'euler': [a, b, c], 'unit': 'deg' or 'rad', 'order': 'xyz'}",
    ),
]


class Pose(Document):
    """A pose: translation in metres and a rotation."""

    translation: Vector3
    rotation: Rotation


class GripperPose(Pose):
    """The gripper's pose during a measurement, and whether it held the object."""

    grasped: StrictBool | None = None


class Grasp(Pose):
    """The grasp used in a measurement."""

    grasped: StrictBool | None = None
    closing_speed: NonNegative | None = Field(default=None, description="metres per second")
    max_effort: Number | None = None
    effort_unit: UnitText | None = None

    @model_validator(mode="after")
    def _effort_has_unit(self) -> Grasp:
        if self.max_effort is not None and not self.effort_unit:
            raise ValueError("max_effort needs effort_unit (for example 'N' or '%')")
        return self


class ObjectInstanceRef(Document):
    """The object measured: found by id, by (dataset, dataset_id) or by (maker, common_name)."""

    id: Name | None = None
    dataset: Name | None = None
    dataset_id: Name | None = None
    maker: Name | None = None
    common_name: Name | None = None
    category: Name | None = None
    other: FreeObject | None = None
    file: FileKey | None = None

    @field_validator("id")
    @classmethod
    def _store_id(cls, value: str | None) -> str | None:
        """The store id, also when the API's global ID of the object was given."""
        if value is None:
            return None
        try:
            return store_id(value, "ObjectInstance")
        except DocumentError as exc:
            raise ValueError(exc.errors[0].message) from None

    @model_validator(mode="after")
    def _identifiable(self) -> ObjectInstanceRef:
        if self.dataset_id is not None and self.dataset is None:
            raise ValueError("dataset_id needs dataset")
        if self.id is None and self.dataset_id is None and not (self.maker and self.common_name):
            raise ValueError(
                "the object is not identified: give id, or dataset and dataset_id,"
                " or maker and common_name"
            )
        return self


class SetupElement(Document):
    """One device or algorithm of a setup (arm, gripper, camera, microphone, sensor, ...)."""

    type: Name
    name: Name
    parameters: FreeObject | None = None
    output_quantities: Annotated[list[Name], Field(max_length=1000)] = []


class SensorOutput(Document):
    """One quantity recorded by one setup element: inline values or a file, not both."""

    sensor: Name
    quantity: Name
    values: Annotated[list[Number], Field(max_length=MAX_SERIES_LENGTH)] | None = None
    file: FileKey | None = None
    unit: UnitText | None = None
    parameters: FreeObject | None = None

    @model_validator(mode="after")
    def _values_or_file(self) -> SensorOutput:
        if (self.values is None) == (self.file is None):
            raise ValueError("give either values or file")
        return self


class Algorithm(Document):
    """The code that produced an estimate."""

    repository: Annotated[
        str,
        StringConstraints(min_length=1, max_length=500, strict=True),
        AfterValidator(normalize_name),
    ]
    version: Name | None = None


class EstimateElement(Document):
    """One component of a continuous estimate (the x of a size, or the single value)."""

    name: Name | None = None
    mean: Number
    std: NonNegative | None = None
    unit: UnitText | None = None
    other: FreeObject | None = None
    file: FileKey | None = None


class LabelProbability(Document):
    """The probability of one label in a categorical estimate."""

    label: Name
    p: Probability


class Estimate(Document):
    """A property estimate: continuous (elements) or categorical (probabilities)."""

    property: Name
    kind: Literal["continuous", "categorical"] | None = None
    method: Name | None = None
    ground_truth: StrictBool = False
    algorithm: Algorithm | None = None
    elements: Annotated[list[EstimateElement], Field(max_length=MAX_LIST_LENGTH)] | None = None
    probabilities: Annotated[list[LabelProbability], Field(max_length=MAX_LIST_LENGTH)] | None = (
        None
    )
    other: FreeObject | None = None

    @model_validator(mode="after")
    def _one_kind(self) -> Estimate:
        if (self.elements is None) == (self.probabilities is None):
            raise ValueError("give either elements (continuous) or probabilities (categorical)")
        if self.elements is not None and not self.elements:
            raise ValueError("elements must not be empty")
        if self.probabilities is not None:
            problems = []
            if not self.probabilities:
                problems.append("probabilities must not be empty")
            total = sum(p.p for p in self.probabilities)
            if self.probabilities and abs(total - 1.0) > 1e-3:
                problems.append(
                    f"probabilities must sum to 1 (within 1e-3), they sum to {total:.6g}"
                )
            counts = Counter(p.label for p in self.probabilities)
            duplicates = sorted(label for label, n in counts.items() if n > 1)
            if duplicates:
                problems.append(f"labels appear more than once in probabilities: {duplicates}")
            if problems:
                raise ValueError("; ".join(problems))
        return self


class MeasurementDocument(Document):
    """One measurement of one object with one setup, as uploaded."""

    upload_id: UploadId | None = None
    object_instance: ObjectInstanceRef
    setup: Annotated[list[SetupElement], Field(min_length=1, max_length=100)]
    sensor_outputs: Annotated[list[SensorOutput], Field(max_length=MAX_LIST_LENGTH)] = []
    estimates: Annotated[list[Estimate], Field(max_length=MAX_LIST_LENGTH)] = []
    grasp: Grasp | None = None
    object_pose: Pose | None = None
    gripper_pose: GripperPose | None = None
    ground_truth: StrictBool = False
    method: Name | None = None
    image: FileKey | None = None
    measured_at: AwareTime | None = None


def format_location(location: tuple[int | str, ...]) -> str:
    """Turn a pydantic error location into a field path such as ``estimates[0].mean``."""
    path = ""
    for part, previous in zip(location, (None, *location), strict=False):
        if part in ("quaternion", "euler") and previous == part:
            continue  # the key after the union's tag of the same name: "rotation.quaternion[0]"
        if isinstance(part, int):
            path += f"[{part}]"
        elif part in ("QuaternionRotation", "EulerRotation") or str(part).startswith(
            ("function-after", "union[", "list[", "constrained-", "float", "int")
        ):
            continue
        else:
            path += f".{part}" if path else str(part)
    return path


def errors_from_pydantic(exc: ValidationError) -> list[FieldError]:
    """Every problem of a pydantic ValidationError, as field errors with readable paths."""
    seen: set[tuple[str, str]] = set()
    errors: list[FieldError] = []
    for err in exc.errors(include_url=False):
        path = format_location(tuple(err["loc"]))
        message = err["msg"].removeprefix("Value error, ")
        if (path, message) not in seen:
            seen.add((path, message))
            errors.append(FieldError(path, message))
    return errors


#: The version of the bundle ``ipalm format`` writes (``ipalm.ingest.sources.write_bundle``).
BUNDLE_VERSION = 1
#: The keys of a bundle: the document and what ``ipalm format`` wrote beside it.
BUNDLE_KEYS = ("ipalm_upload", "document", "files", "source", "notes")


def unwrap_bundle(data: Mapping[str, Any]) -> tuple[Any, str]:
    """The document of an ``ipalm format`` bundle and the path prefix of its problems
    (``"document"``); any other mapping is itself a document (prefix ``""``).

    A bundle is ``{"ipalm_upload": 1, "document": {...}, "files": {name: local path},
    "source": ..., "notes": [...]}``: only its document is uploaded (its ``files`` are paths on
    the machine that formatted it; the files themselves are sent beside the document). Raises
    DocumentError for a bundle of another version or with keys a bundle has not.
    """
    if "ipalm_upload" not in data:
        return data, ""
    problems: list[FieldError] = []
    if data["ipalm_upload"] != BUNDLE_VERSION:
        problems.append(
            FieldError(
                "ipalm_upload",
                f"an ipalm format bundle of version {data['ipalm_upload']!r}: this server reads"
                f" version {BUNDLE_VERSION}",
            )
        )
    for key in sorted(set(data) - set(BUNDLE_KEYS), key=str):
        problems.append(
            FieldError(str(key), f"not a key of a bundle (it has {', '.join(BUNDLE_KEYS)})")
        )
    if not isinstance(data.get("document"), Mapping):
        problems.append(FieldError("document", "a bundle's document must be a JSON object"))
    if problems:
        raise DocumentError(problems)
    return data["document"], "document"


def parse_measurement_document(
    data: Mapping[str, Any] | MeasurementDocument,
) -> MeasurementDocument:
    """Validate a decoded JSON document; raise DocumentError listing every problem with its path.

    An ``ipalm format`` bundle is read as its document (``unwrap_bundle``); the paths of its
    problems then start with ``document.``.
    """
    if isinstance(data, MeasurementDocument):
        return data
    if not isinstance(data, Mapping):
        raise DocumentError(
            [
                FieldError(
                    "", f"a measurement document must be a JSON object, got {type(data).__name__}"
                )
            ]
        )
    document, prefix = unwrap_bundle(data)
    try:
        return MeasurementDocument.model_validate(document)
    except ValidationError as exc:
        error = DocumentError(errors_from_pydantic(exc))
        raise (error.prefixed(prefix) if prefix else error) from None
