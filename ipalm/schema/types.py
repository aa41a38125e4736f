"""GraphQL types of the graph's nodes, built from the store's records.

Scalar fields are copied from the record when the type is built; relations are resolved on
demand, through the request's DataLoaders (``info.context.loaders``) or one store call.
"""

from __future__ import annotations

from collections.abc import Callable
from datetime import datetime
from enum import Enum
from typing import TYPE_CHECKING, Annotated, Any, Generic, Protocol, TypeVar

import strawberry
from strawberry.types import Info

from ipalm.graph import model as m
from ipalm.graph.model import MeasurementFilter, ObjectFilter
from ipalm.graph.paging import encode_cursor
from ipalm.graph.storecalls import store_call
from ipalm.graph.timestamps import format_time
from ipalm.schema.context import Context
from ipalm.schema.ids import to_global_id
from ipalm.schema.scalars import FloatArray, JSONObject

if TYPE_CHECKING:
    from ipalm.schema.grasps import GraspProposal

T = TypeVar("T")
Ctx = Info[Context, None]


def json_object(value: dict[str, Any] | None) -> JSONObject | None:
    """A stored JSON object as the JSONObject scalar."""
    return JSONObject(value) if value is not None else None


@strawberry.interface(description="An object with a global ID.")
class Node:
    """The Relay node interface."""

    id: strawberry.ID


@strawberry.type(description="Where a page of a connection ends.")
class PageInfo:
    """Relay page info (forward pagination)."""

    has_next_page: bool
    has_previous_page: bool
    start_cursor: str | None
    end_cursor: str | None


@strawberry.type
class Edge(Generic[T]):
    """One item of a connection and its cursor."""

    cursor: str
    node: T


@strawberry.type
class Connection(Generic[T]):
    """A page of a list, with the total number of items the filters match."""

    edges: list[Edge[T]]
    page_info: PageInfo
    total_count: int


class Keyed(Protocol):
    """A record a page can be cut after: it has an id and a creation time."""

    @property
    def id(self) -> str:
        """The record's store id."""

    @property
    def created(self) -> datetime | None:
        """When it was created."""


R = TypeVar("R", bound=Keyed)


def _created_cursor(item: Keyed) -> str:
    return encode_cursor(format_time(item.created) if item.created else "", item.id)


def connection(
    page: m.Page[R],
    nodes: list[T],
    after: str | None,
    cursor: Callable[[R], str] | None = None,
) -> Connection[T]:
    """A Relay connection of ``nodes`` (built from ``page.items``, in the same order).

    ``cursor`` gives an item's cursor (default: the (created, id) cursor of listings by
    creation time); it must be the kind of cursor the listing's ``after`` takes.
    """
    cursor_of = cursor or _created_cursor
    edges = [
        Edge(cursor=cursor_of(item), node=node)
        for item, node in zip(page.items, nodes, strict=True)
    ]
    return Connection(
        edges=edges,
        page_info=PageInfo(
            has_next_page=page.has_next_page,
            has_previous_page=after is not None,
            start_cursor=edges[0].cursor if edges else None,
            end_cursor=page.end_cursor,
        ),
        total_count=page.total_count,
    )


@strawberry.enum(description="Order of a listing by creation time.")
class Sort(Enum):
    """Listing order."""

    CREATED_ASC = "created"
    CREATED_DESC = "-created"


@strawberry.enum
class PropertyKind(Enum):
    """Whether a property has values (continuous) or labels (categorical)."""

    CONTINUOUS = "continuous"
    CATEGORICAL = "categorical"


@strawberry.enum
class LabelKind(Enum):
    """What the labels of a categorical property are."""

    CATEGORY = "category"
    MATERIAL = "material"


#: The label kinds by value: a dict lookup, for the hundreds of probabilities of a page
#: (``LabelKind(value)`` goes through Enum's metaclass call, a microsecond each).
LABEL_KINDS = {kind.value: kind for kind in LabelKind}


@strawberry.type(description="A stored file, served at its URL.")
class File:
    """A content-addressed file."""

    sha256: str
    size: int
    media_type: str | None
    name: str | None = strawberry.field(description="The name the upload gave it (a label).")
    url: str


def file_type(record: m.FileRecord | None, info: Ctx) -> File | None:
    """The GraphQL type of a file record."""
    if record is None:
        return None
    return File(
        sha256=record.sha256,
        size=record.size,
        media_type=record.media_type,
        name=record.name,
        url=info.context.file_url(record.sha256),
    )


@strawberry.type(description="A user. The email is shown only to the user and to admins.")
class User(Node):
    """A user account."""

    username: str
    organization: str
    is_admin: bool
    created: datetime
    _email: strawberry.Private[str]

    @strawberry.field
    def email(self, info: Ctx) -> str | None:
        """The user's email, for the user themself and for admins only."""
        viewer = info.context.user
        if viewer is not None and (viewer.is_admin or viewer.username == self.username):
            return self._email
        return None


def user_type(record: m.UserRecord) -> User:
    """The GraphQL type of a user record (never with a password hash)."""
    return User(
        id=strawberry.ID(to_global_id("User", record.username)),
        username=record.username,
        organization=record.organization,
        is_admin=record.is_admin,
        created=record.created,
        _email=record.email,
    )


async def load_user(info: Ctx, username: str | None) -> User | None:
    """A user by username through the request's loader."""
    if username is None:
        return None
    record = await info.context.loaders.users.load(username)
    return user_type(record) if record else None


@strawberry.type(description="A property definition: kind, canonical SI unit, element names.")
class Property:
    """A property definition."""

    name: str
    kind: PropertyKind
    unit: str = strawberry.field(description="The canonical SI unit ('' if dimensionless).")
    positive: bool
    elements: list[str]
    label_kind: LabelKind | None
    aliases: list[str] = strawberry.field(description="Other names mapped onto it (mat-vision).")
    description: str


def property_type(record: m.PropertyDef) -> Property:
    """The GraphQL type of a property definition."""
    return Property(
        name=record.name,
        kind=PropertyKind(record.kind),
        unit=record.unit,
        positive=record.positive,
        elements=list(record.elements),
        label_kind=LabelKind(record.label_kind) if record.label_kind else None,
        aliases=sorted(record.aliases),
        description=record.description,
    )


@strawberry.type(description="A material, with its is-a parent.")
class Material:
    """A material."""

    name: str
    _parent: strawberry.Private[str | None]
    _introduced_by: strawberry.Private[str | None]

    @strawberry.field
    async def parent(self, info: Ctx) -> Material | None:
        """The more general material (plastic for soft-plastic)."""
        if self._parent is None:
            return None
        record = (await info.context.materials()).get(self._parent)
        return material_type(record) if record else None

    @strawberry.field
    async def introduced_by(self, info: Ctx) -> User | None:
        """Whose upload first named it (null for reference data)."""
        return await load_user(info, self._introduced_by)


def material_type(record: m.MaterialRecord) -> Material:
    """The GraphQL type of a material record."""
    return Material(name=record.name, _parent=record.parent, _introduced_by=record.introduced_by)


@strawberry.type(description="An object category, in an is-a hierarchy.")
class Category:
    """A category: its name, and its record when it was at hand (read when needed)."""

    name: str
    _record: strawberry.Private[m.CategoryRecord | None] = None

    async def _known(
        self, info: Ctx
    ) -> tuple[m.CategoryRecord | None, dict[str, m.CategoryRecord]]:
        known = await info.context.categories()
        return self._record or known.get(self.name), known

    @strawberry.field
    async def parents(self, info: Ctx) -> list[Category]:
        """The more general categories (drinkware for mug)."""
        record, known = await self._known(info)
        parents = record.parents if record else ()
        return [category_type(known[p]) for p in parents if p in known]

    @strawberry.field
    async def children(self, info: Ctx) -> list[Category]:
        """The categories directly below this one."""
        known = await info.context.categories()
        return [category_type(c) for c in known.values() if self.name in c.parents]

    @strawberry.field
    async def introduced_by(self, info: Ctx) -> User | None:
        """Whose upload first named it (null for reference data)."""
        record, _ = await self._known(info)
        return await load_user(info, record.introduced_by if record else None)

    @strawberry.field
    async def instances(
        self, info: Ctx, first: int = 50, after: str | None = None
    ) -> Connection[ObjectInstance]:
        """The object instances of this category and of the categories below it."""
        page = await store_call(
            info.context.store,
            info.context.store.list_object_instances,
            ObjectFilter(category=self.name),
            first,
            after,
        )
        return connection(page, [object_type(o) for o in page.items], after)


def category_type(record: m.CategoryRecord) -> Category:
    """The GraphQL type of a category record."""
    return Category(name=record.name, _record=record)


@strawberry.type(description="One physical object instance (a YCB banana, a lab's own sponge).")
class ObjectInstance(Node):
    """An object instance."""

    dataset: str | None
    dataset_id: str | None
    maker: str | None
    common_name: str | None
    other: JSONObject | None
    created: datetime
    _record: strawberry.Private[m.ObjectInstanceRecord]

    @strawberry.field
    def file(self, info: Ctx) -> File | None:
        """A file describing the object (a scan, a photo)."""
        return file_type(self._record.file, info)

    @strawberry.field
    def category(self) -> Category | None:
        """What kind of object it is."""
        # Synchronous: a page of objects asking for their category's name needs no store
        # read (the store keeps every object's category); other fields read the record.
        name = self._record.category
        return None if name is None else Category(name=name)

    @strawberry.field
    async def owner(self, info: Ctx) -> User | None:
        """Who created the object (and may change it)."""
        return await load_user(info, self._record.owner)

    @strawberry.field(description="Instances recorded as the same physical object.")
    async def same_as(self, info: Ctx) -> list[ObjectInstance]:
        """Instances linked to this one, directly or through others."""
        ids = await store_call(info.context.store, info.context.store.same_objects, self._record.id)
        found = await info.context.loaders.objects.load_many(ids)
        return [object_type(o) for o in found if o is not None]

    @strawberry.field
    async def measurements(
        self, info: Ctx, first: int = 50, after: str | None = None, sort: Sort = Sort.CREATED_ASC
    ) -> Connection[Measurement]:
        """The measurements of this object."""
        where = MeasurementFilter(object_instance=self._record.id)
        return await measurement_connection(info, where, first, after, sort)

    @strawberry.field(description="Proposed grasps of this object (by one gripper), best first.")
    async def grasp_proposals(
        self, info: Ctx, gripper: str | None = None, first: int = 20, after: str | None = None
    ) -> Connection[  # the quotes stay: grasps.py imports this module
        Annotated["GraspProposal", strawberry.lazy("ipalm.schema.grasps")]  # noqa: UP037
    ]:
        """The object's grasp proposals, ordered by score (ties: newest first)."""
        from ipalm.schema.grasps import grasp_proposal_connection

        return await grasp_proposal_connection(info, self._record.id, gripper, first, after)


def object_type(record: m.ObjectInstanceRecord) -> ObjectInstance:
    """The GraphQL type of an object instance record."""
    return ObjectInstance(
        id=strawberry.ID(to_global_id("ObjectInstance", record.id)),
        dataset=record.dataset,
        dataset_id=record.dataset_id,
        maker=record.maker,
        common_name=record.common_name,
        other=json_object(record.other),
        created=record.created,
        _record=record,
    )


@strawberry.type(description="A device or algorithm of a setup.")
class SetupElement:
    """A setup element."""

    id: strawberry.ID
    type: str
    name: str
    parameters: JSONObject | None
    output_quantities: list[str]


def element_type(record: m.SetupElementRecord) -> SetupElement:
    """The GraphQL type of a setup element record."""
    return SetupElement(
        id=strawberry.ID(to_global_id("SetupElement", record.id)),
        type=record.type,
        name=record.name,
        parameters=json_object(record.parameters),
        output_quantities=list(record.output_quantities),
    )


@strawberry.type(description="A setup: a set of devices and algorithms.")
class Setup(Node):
    """A setup."""

    elements: list[SetupElement]


def setup_type(record: m.SetupRecord) -> Setup:
    """The GraphQL type of a setup record."""
    return Setup(
        id=strawberry.ID(to_global_id("Setup", record.id)),
        elements=[element_type(e) for e in record.elements],
    )


@strawberry.type(description="A pose: translation in metres, rotation as a unit quaternion.")
class Pose:
    """A pose."""

    translation: list[float]
    rotation: list[float] = strawberry.field(description="Unit quaternion (x, y, z, w), w >= 0.")
    grasped: bool | None


@strawberry.type(description="The grasp used in a measurement.")
class Grasp:
    """A grasp."""

    translation: list[float]
    rotation: list[float] = strawberry.field(description="Unit quaternion (x, y, z, w), w >= 0.")
    grasped: bool | None
    closing_speed: float | None = strawberry.field(description="Metres per second.")
    max_effort: float | None
    effort_unit: str | None


def pose_type(record: m.PoseRecord | None) -> Pose | None:
    """The GraphQL type of a pose record."""
    if record is None:
        return None
    return Pose(
        translation=list(record.translation), rotation=list(record.rotation), grasped=record.grasped
    )


@strawberry.type(description="The code that produced an estimate.")
class Algorithm:
    """An algorithm."""

    repository: str
    version: str | None


@strawberry.type(description="One component of a continuous estimate, in the canonical unit.")
class EstimateElement:
    """An estimate element."""

    name: str
    mean: float
    std: float | None
    unit: str
    input_unit: str | None = strawberry.field(description="The unit the upload gave.")
    other: JSONObject | None
    file: File | None


@strawberry.type(description="The probability of one label.")
class LabelProbability:
    """A label's probability."""

    label: str
    kind: LabelKind
    p: float


@strawberry.interface(description="A property estimate produced by a measurement.")
class Estimate:
    """An estimate."""

    id: strawberry.ID
    method: str | None
    ground_truth: bool
    algorithm: Algorithm | None
    other: JSONObject | None
    _property: strawberry.Private[str]

    @strawberry.field
    def property(self, info: Ctx) -> Property:
        """The property estimated."""
        # The vocabulary is cached by the store (read once, at start-up): synchronous, so
        # that a page of estimates does not schedule one task per estimate.
        return property_type(info.context.store.vocabulary().properties[self._property])


@strawberry.type(description="An estimate with values (mean, std, unit) per element.")
class ContinuousEstimate(Estimate):
    """A continuous estimate."""

    elements: list[EstimateElement]


@strawberry.type(description="An estimate as probabilities over labels.")
class CategoricalEstimate(Estimate):
    """A categorical estimate."""

    probabilities: list[LabelProbability]


def estimate_type(record: m.EstimateRecord, info: Ctx) -> Estimate:
    """The GraphQL type of an estimate record: continuous or categorical."""
    algorithm = (
        Algorithm(repository=record.algorithm.repository, version=record.algorithm.version)
        if record.algorithm
        else None
    )
    estimate_id = strawberry.ID(record.id)
    other = json_object(record.other)
    if record.kind == "categorical":
        return CategoricalEstimate(
            id=estimate_id,
            method=record.method,
            ground_truth=record.ground_truth,
            algorithm=algorithm,
            other=other,
            _property=record.property,
            probabilities=[
                LabelProbability(label=p.label, kind=LABEL_KINDS[p.label_kind], p=p.p)
                for p in record.probabilities
            ],
        )
    return ContinuousEstimate(
        id=estimate_id,
        method=record.method,
        ground_truth=record.ground_truth,
        algorithm=algorithm,
        other=other,
        _property=record.property,
        elements=[
            EstimateElement(
                name=e.name,
                mean=e.mean,
                std=e.std,
                unit=e.unit,
                input_unit=e.input_unit,
                other=json_object(e.other),
                file=file_type(e.file, info),
            )
            for e in record.elements
        ],
    )


@strawberry.type(description="One quantity recorded by one setup element: values or a file.")
class SensorOutput:
    """A sensor output."""

    id: strawberry.ID
    quantity: str
    unit: str | None
    parameters: JSONObject | None
    _record: strawberry.Private[m.SensorOutputRecord]
    _setup: strawberry.Private[m.SetupRecord]

    @strawberry.field(description="How many samples the inline values hold.")
    def length(self) -> int | None:
        """The number of inline samples (null for a file)."""
        record = self._record
        return len(record.values) if record.values is not None else record.sample_count

    @strawberry.field(
        description="The raw samples, as one array (counted against the request's budget of"
        " series samples)."
    )
    def values(self, info: Ctx) -> FloatArray | None:
        """The inline samples."""
        values = self._record.values
        if values is None:
            if self._record.sample_count is not None:
                # the cost estimate found no series in the query, so none was read
                raise LookupError("the series was not read for this request")
            return None
        info.context.samples.charge(len(values))
        return FloatArray(values)

    @strawberry.field
    def file(self, info: Ctx) -> File | None:
        """The raw file (an image, a recording)."""
        return file_type(self._record.file, info)

    @strawberry.field
    def sensor(self) -> SetupElement:
        """The setup element that recorded it."""
        for element in self._setup.elements:
            if element.id == self._record.sensor_id:
                return element_type(element)
        raise LookupError(f"sensor {self._record.sensor_id} is not in setup {self._setup.id}")


@strawberry.type(description="A measurement of one object with one setup.")
class Measurement(Node):
    """A measurement."""

    upload_id: str
    created: datetime
    measured_at: datetime | None
    ground_truth: bool
    method: str | None
    _record: strawberry.Private[m.MeasurementRecord]

    @strawberry.field
    async def owner(self, info: Ctx) -> User:
        """Who uploaded it."""
        user = await load_user(info, self._record.owner)
        if user is None:
            raise LookupError(f"owner {self._record.owner!r} of a measurement is missing")
        return user

    @strawberry.field
    def object_instance(self) -> ObjectInstance:
        """The object measured."""
        return object_type(self._record.object_instance)

    @strawberry.field
    def setup(self) -> Setup:
        """The setup used."""
        return setup_type(self._record.setup)

    @strawberry.field
    def sensor_outputs(self) -> list[SensorOutput]:
        """The raw sensor outputs."""
        return [
            SensorOutput(
                id=strawberry.ID(s.id),
                quantity=s.quantity,
                unit=s.unit,
                parameters=json_object(s.parameters),
                _record=s,
                _setup=self._record.setup,
            )
            for s in self._record.sensor_outputs
        ]

    @strawberry.field
    def estimates(self, info: Ctx) -> list[Estimate]:
        """The property estimates derived from it."""
        return [estimate_type(e, info) for e in self._record.estimates]

    @strawberry.field
    def grasp(self) -> Grasp | None:
        """The grasp used."""
        g = self._record.grasp
        if g is None:
            return None
        return Grasp(
            translation=list(g.translation),
            rotation=list(g.rotation),
            grasped=g.grasped,
            closing_speed=g.closing_speed,
            max_effort=g.max_effort,
            effort_unit=g.effort_unit,
        )

    @strawberry.field
    def object_pose(self) -> Pose | None:
        """The object's pose."""
        return pose_type(self._record.object_pose)

    @strawberry.field
    def gripper_pose(self) -> Pose | None:
        """The gripper's pose."""
        return pose_type(self._record.gripper_pose)

    @strawberry.field
    def image(self, info: Ctx) -> File | None:
        """An image of the measurement."""
        return file_type(self._record.image, info)


async def measurement_connection(
    info: Ctx, where: MeasurementFilter, first: int, after: str | None, sort: Sort
) -> Connection[Measurement]:
    """One page of the measurements matching ``where`` (a fixed number of store round trips);
    the request's measurement loader learns them."""
    store = info.context.store
    page = await store_call(
        store, store.list_measurements, where, first, after, sort.value, info.context.series
    )
    info.context.loaders.measurements.prime_many({x.id: x for x in page.items})
    return connection(page, [measurement_type(x) for x in page.items], after)


def measurement_type(record: m.MeasurementRecord) -> Measurement:
    """The GraphQL type of a measurement record."""
    return Measurement(
        id=strawberry.ID(to_global_id("Measurement", record.id)),
        upload_id=record.upload_id,
        created=record.created,
        measured_at=record.measured_at,
        ground_truth=record.ground_truth,
        method=record.method,
        _record=record,
    )


@strawberry.type(description="A problem in an input, with its field path.")
class FieldProblem:
    """One problem of a rejected document."""

    path: str
    message: str
