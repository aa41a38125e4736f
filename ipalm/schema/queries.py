"""The Query type: the read side of the GraphQL API (docs/api.md). Anyone may read."""

from __future__ import annotations

from datetime import datetime

import strawberry

from ipalm.graph.errors import NotFound
from ipalm.graph.model import MeasurementFilter, ObjectFilter
from ipalm.graph.storecalls import store_call
from ipalm.graph.timestamps import check_time
from ipalm.schema.benchmark import (
    BenchmarkTask_,
    Leaderboard,
    resolve_benchmark_tasks,
    resolve_leaderboard,
)
from ipalm.schema.exploration import (
    NextActionsType,
    SensorModelType,
    resolve_next_actions,
    resolve_sensor_model,
)
from ipalm.schema.grasps import GraspProposal, load_grasp_proposal, resolve_grasp_proposals
from ipalm.schema.grippers import Gripper, resolve_gripper, resolve_grippers
from ipalm.schema.ids import NODE_TYPES, any_id, given_id
from ipalm.schema.priors import (
    Prior,
    resolve_belief,
    resolve_joint_belief,
    resolve_material_prior,
    resolve_prior,
    resolve_prior_updated,
)
from ipalm.schema.types import (
    Category,
    Connection,
    Ctx,
    Material,
    Measurement,
    Node,
    ObjectInstance,
    Property,
    Setup,
    Sort,
    User,
    category_type,
    connection,
    material_type,
    measurement_connection,
    measurement_type,
    object_type,
    property_type,
    setup_type,
    user_type,
)


@strawberry.input(description="Filters of a measurement listing; all given ones must hold.")
class MeasurementFilterInput:
    """Measurement filters."""

    dataset: str | None = None
    object_instance: strawberry.ID | None = None
    category: str | None = strawberry.field(
        default=None, description="Includes the categories below it."
    )
    property: str | None = strawberry.field(
        default=None, description="Has an estimate of this property (or alias)."
    )
    setup_element: str | None = strawberry.field(
        default=None, description="The name of an element of the setup."
    )
    owner: str | None = strawberry.field(default=None, description="The uploader's username.")
    ground_truth: bool | None = None
    created_after: datetime | None = strawberry.field(default=None, description="Inclusive.")
    created_before: datetime | None = strawberry.field(default=None, description="Exclusive.")

    def to_store(self) -> MeasurementFilter:
        """The store's filter for these values."""
        object_id = (
            given_id(self.object_instance, "ObjectInstance", "filter.objectInstance")
            if self.object_instance is not None
            else None
        )
        return MeasurementFilter(
            dataset=self.dataset,
            object_instance=object_id,
            category=self.category,
            property=self.property,
            setup_element=self.setup_element,
            owner=self.owner,
            ground_truth=self.ground_truth,
            created_after=check_time(self.created_after, "filter.createdAfter"),
            created_before=check_time(self.created_before, "filter.createdBefore"),
        )


@strawberry.input(description="Filters of an object listing.")
class ObjectInstanceFilterInput:
    """Object filters."""

    dataset: str | None = None
    category: str | None = strawberry.field(
        default=None, description="Includes the categories below it."
    )
    search: str | None = strawberry.field(
        default=None, description="A substring of the dataset, dataset id, maker or name."
    )
    has_measurements: bool | None = None


#: The node types a store id is looked up in, most often meant first.
NODE_LOOKUP_ORDER = ("ObjectInstance", "Measurement", "Setup", "GraspProposal", "User")


async def _node(info: Ctx, type_name: str, raw_id: str) -> Node | None:
    """The ``type_name`` node of store id ``raw_id``, or None."""
    if type_name not in NODE_TYPES:  # a submission is a leaderboard entry, not a node
        return None
    loaders = info.context.loaders
    if type_name == "Measurement":
        found = await loaders.measurements.load(raw_id)
        return measurement_type(found) if found else None
    if type_name == "ObjectInstance":
        obj = await loaders.objects.load(raw_id)
        return object_type(obj) if obj else None
    if type_name == "Setup":
        setup = await loaders.setups.load(raw_id)
        return setup_type(setup) if setup else None
    if type_name == "GraspProposal":
        return await load_grasp_proposal(info, raw_id)
    user = await loaders.users.load(raw_id)
    return user_type(user) if user else None


@strawberry.type
class Query:
    """Everything ipalm serves to read."""

    @strawberry.field(
        description="Any node by its global ID or its store id (null if there is none)."
    )
    async def node(self, info: Ctx, id: strawberry.ID) -> Node | None:
        """Relay's node lookup; a store id (as the pages show) is looked up in every type."""
        type_name, raw_id = any_id(id)
        if type_name is not None:
            return await _node(info, type_name, raw_id)
        for candidate in NODE_LOOKUP_ORDER:
            found = await _node(info, candidate, raw_id)
            if found is not None:
                return found
        return None

    @strawberry.field(description="Object instances, filtered and paginated.")
    async def object_instances(
        self,
        info: Ctx,
        first: int = 50,
        after: str | None = None,
        filter: ObjectInstanceFilterInput | None = None,
    ) -> Connection[ObjectInstance]:
        """A page of object instances."""
        f = filter or ObjectInstanceFilterInput()
        where = ObjectFilter(
            dataset=f.dataset,
            category=f.category,
            search=f.search,
            has_measurements=f.has_measurements,
        )
        page = await store_call(
            info.context.store, info.context.store.list_object_instances, where, first, after
        )
        return connection(page, [object_type(o) for o in page.items], after)

    @strawberry.field(description="One object: by id, or by dataset and dataset id.")
    async def object_instance(
        self,
        info: Ctx,
        id: strawberry.ID | None = None,
        dataset: str | None = None,
        dataset_id: str | None = None,
    ) -> ObjectInstance | None:
        """An object instance, or NOT_FOUND."""
        if id is not None:
            raw = given_id(id, "ObjectInstance")
            found = await info.context.loaders.objects.load(raw)
        elif dataset is not None and dataset_id is not None:
            found = await store_call(
                info.context.store,
                lambda: info.context.store.find_object_instance(
                    dataset=dataset, dataset_id=dataset_id
                ),
            )
        else:
            from ipalm.graph.errors import DocumentError, FieldError

            raise DocumentError([FieldError("id", "give id, or dataset and datasetId")])
        if found is None:
            raise NotFound("no such object instance")
        return object_type(found)

    @strawberry.field(description="Every category.")
    async def categories(self, info: Ctx) -> list[Category]:
        """All categories, by name."""
        return [category_type(c) for c in (await info.context.categories()).values()]

    @strawberry.field(description="One category by name (null if there is none).")
    async def category(self, info: Ctx, name: str) -> Category | None:
        """A category."""
        found = (await info.context.categories()).get(name)
        return category_type(found) if found else None

    @strawberry.field(description="Every material.")
    async def materials(self, info: Ctx) -> list[Material]:
        """All materials, by name."""
        return [material_type(x) for x in (await info.context.materials()).values()]

    @strawberry.field(description="Every property definition.")
    async def properties(self, info: Ctx) -> list[Property]:
        """All property definitions, by name."""
        return [property_type(p) for p in (await info.context.properties()).values()]

    @strawberry.field(description="Setups, paginated.")
    async def setups(
        self, info: Ctx, first: int = 50, after: str | None = None
    ) -> Connection[Setup]:
        """A page of setups."""
        page = await store_call(info.context.store, info.context.store.list_setups, first, after)
        return connection(page, [setup_type(s) for s in page.items], after)

    @strawberry.field(description="The benchmark's tasks.")
    async def benchmark_tasks(self, info: Ctx) -> list[BenchmarkTask_]:
        """Every benchmark task, by name."""
        return await resolve_benchmark_tasks(info)

    @strawberry.field(
        description="A task's entries, ordered by a metric (default: crps or log_loss) in its"
        " direction, of one input modality if given, with their groups by modality and setup."
    )
    async def leaderboard(
        self,
        info: Ctx,
        task: str,
        modality: str | None = None,
        order_by: str | None = None,
    ) -> Leaderboard:
        """A leaderboard; BAD_USER_INPUT for an unknown task, modality or metric."""
        return await resolve_leaderboard(info, task, modality, order_by)

    @strawberry.field(description="Measurements, filtered, sorted and paginated.")
    async def measurements(
        self,
        info: Ctx,
        first: int = 50,
        after: str | None = None,
        filter: MeasurementFilterInput | None = None,
        sort: Sort = Sort.CREATED_ASC,
    ) -> Connection[Measurement]:
        """A page of measurements with their parts (a fixed number of store round trips)."""
        where = (filter or MeasurementFilterInput()).to_store()
        return await measurement_connection(info, where, first, after, sort)

    @strawberry.field(description="One measurement by id.")
    async def measurement(self, info: Ctx, id: strawberry.ID) -> Measurement:
        """A measurement, or NOT_FOUND."""
        found = await info.context.loaders.measurements.load(given_id(id, "Measurement"))
        if found is None:
            raise NotFound("no such measurement")
        return measurement_type(found)

    @strawberry.field(description="A category's prior of a property, for a new instance of it.")
    async def prior(
        self, info: Ctx, category: str, property: str, element: str | None = None
    ) -> Prior:
        """Computed from the category's measurements (and those of the categories below it)."""
        return await resolve_prior(info, category, property, element)

    @strawberry.field(
        description="What is believed about one instance's property: its"
        " category's prior (without it) updated with its own estimates. Its"
        " measurementCount is the instance's; instanceCount, the prior's."
    )
    async def belief(
        self, info: Ctx, object_instance: strawberry.ID, property: str, element: str | None = None
    ) -> Prior:
        """An instance's belief."""
        return await resolve_belief(info, object_instance, property, element)

    @strawberry.field(
        description="An instance's joint belief over its coupled properties (category →"
        " material → density, elasticity, stiffness; volume or size and density → mass): the"
        " marginal of material, density, volume and mass (when its volume or size is"
        " believed), and of elasticity and stiffness when it has readings of them; family"
        " joint. Weighing informs the material through density here (docs/exploration.md)."
    )
    async def joint_belief(self, info: Ctx, object_instance: strawberry.ID) -> list[Prior]:
        """NOT_FOUND for an unknown object instance."""
        return await resolve_joint_belief(info, object_instance)

    @strawberry.field(
        description="A material's distribution of a property (density, elasticity) over the"
        " instances known to be of it, from its reference table and their estimates; setup"
        " keeps one setup's estimates (elasticity is on a per-gripper scale)."
    )
    async def material_prior(
        self, info: Ctx, material: str, property: str, setup: strawberry.ID | None = None
    ) -> Prior:
        """NOT_FOUND for an unknown material or property."""
        return await resolve_material_prior(info, material, property, setup)

    @strawberry.field(
        description="The sensor models of a setup's methods that estimated the property (one"
        " per method, or of method only): a confusion matrix P(report | true label) for a"
        " categorical property, the reading's noise for a continuous one (docs/exploration.md)."
    )
    async def sensor_model(
        self, info: Ctx, setup: strawberry.ID, property: str, method: str | None = None
    ) -> list[SensorModelType]:
        """NOT_FOUND for an unknown setup or property."""
        return await resolve_sensor_model(info, setup, property, method)

    @strawberry.field(
        description="The available actions (a setup's method that estimated the goal, or a CTU"
        " lab action) ranked by expected information gain on the goal properties per second,"
        " with the predicted belief after each and a stopping hint (docs/exploration.md)."
    )
    async def next_actions(
        self,
        info: Ctx,
        object_instance: strawberry.ID,
        goal: list[str],
        actions: list[str] | None = None,
        first: int = 20,
    ) -> NextActionsType:
        """NOT_FOUND for an unknown object, goal property or action."""
        return await resolve_next_actions(info, object_instance, goal, actions, first)

    @strawberry.field(
        description="When the evidence behind prior(category, property) last changed (null:"
        " never; category null: every instance). Cheap: what a client checks to keep a cached"
        " prior."
    )
    async def prior_updated(
        self, info: Ctx, property: str, category: str | None = None
    ) -> datetime | None:
        """The latest change of the evidence, without fitting the model."""
        return await resolve_prior_updated(info, category, property)

    @strawberry.field(
        description="An object instance's grasp proposals (by one gripper, if given), best score"
        " first (ties: newest first)."
    )
    async def grasp_proposals(
        self,
        info: Ctx,
        object_instance: strawberry.ID,
        gripper: str | None = None,
        first: int = 20,
        after: str | None = None,
    ) -> Connection[GraspProposal]:
        """NOT_FOUND for an unknown object instance."""
        return await resolve_grasp_proposals(info, object_instance, gripper, first, after)

    @strawberry.field(description="Every registered parallel-jaw gripper, by name.")
    async def grippers(self, info: Ctx) -> list[Gripper]:
        """The gripper registry."""
        return await resolve_grippers(info)

    @strawberry.field(description="The registered gripper of that name (null if none).")
    async def gripper(self, info: Ctx, name: str) -> Gripper | None:
        """One gripper of the registry."""
        return await resolve_gripper(info, name)

    @strawberry.field(description="The signed-in user (null when anonymous).")
    def me(self, info: Ctx) -> User | None:
        """Who the token belongs to."""
        return user_type(info.context.user) if info.context.user else None
