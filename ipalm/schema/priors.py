"""GraphQL types and the query of category priors."""

from __future__ import annotations

from collections.abc import Callable
from datetime import datetime
from typing import TypeVar

import strawberry

from ipalm.graph.storecalls import store_call
from ipalm.priors.joint import joint_belief
from ipalm.priors.lookup import (
    PriorAnswer,
    category_prior,
    instance_belief,
    material_prior,
    prior_updated,
)
from ipalm.schema.ids import given_id, to_global_id
from ipalm.schema.scalars import JSONObject
from ipalm.schema.types import Ctx

T = TypeVar("T")


@strawberry.type(description="A quantile of a continuous prior.")
class Quantile:
    """The value below which a fraction ``p`` of new instances lie."""

    p: float
    value: float


@strawberry.type(description="A label's probability with its 90 % credible interval.")
class LabelInterval:
    """One label of a categorical prior."""

    label: str
    p: float
    lower: float
    upper: float


@strawberry.type(description="An instance left out of a prior as an outlier, and why.")
class FlaggedInstance:
    """A flagged instance."""

    object_instance_id: strawberry.ID
    reason: str


@strawberry.type(
    description="How one setup's estimates compare with other setups' of the same instances."
)
class SetupBias:
    """A setup's estimated bias (reported, not corrected)."""

    setup_id: strawberry.ID
    factor: float = strawberry.field(description="exp(logBias): 1.1 means it reads 10 % high.")
    log_bias: float
    std: float = strawberry.field(description="Standard error of logBias.")
    instances: int = strawberry.field(description="Instances measured by it and by others.")


@strawberry.type(description="A category's distribution of a property for a new instance.")
class Prior:
    """A category prior (the predictive of a new instance)."""

    category: str
    property: str
    element: str | None
    family: str = strawberry.field(description="lognormal-mixture or dirichlet.")
    parameters: JSONObject = strawberry.field(
        description="The family's parameters: weights, logMeans and logSds of the log-space"
        " mixture (natural log of the canonical unit), or the Dirichlet's labels and alpha."
    )
    unit: str = strawberry.field(description="The canonical SI unit of the numbers.")
    no_data: bool = strawberry.field(description="True when nothing was measured: no numbers.")
    mean: float | None
    std: float | None
    log_mean: float | None = strawberry.field(
        description="Mean of the natural log of the value (in the canonical unit): with logStd,"
        " the log-normal that has the distribution's log-space mean and variance."
    )
    log_std: float | None = strawberry.field(
        description="Standard deviation of the natural log of the value (see logMean)."
    )
    median: float | None
    quantiles: list[Quantile]
    probabilities: list[LabelInterval]
    instance_count: int
    measurement_count: int
    flagged: list[FlaggedInstance]
    sources: list[str]
    notes: list[str]
    updated: datetime | None
    based_on: str | None = strawberry.field(
        description="Set when the category had no data: whose prior this is instead."
    )
    setup_biases: list[SetupBias]


def prior_type(answer: PriorAnswer) -> Prior:
    """The GraphQL type of a prior."""
    quantiles = dict(answer.quantiles)
    return Prior(
        category=answer.category,
        property=answer.property,
        element=answer.element,
        family=answer.family,
        parameters=JSONObject(
            {
                {"log_means": "logMeans", "log_sds": "logSds"}.get(k, k): v
                for k, v in answer.parameters().items()
            }
        ),
        unit=answer.unit,
        no_data=answer.no_data,
        mean=answer.mean,
        std=answer.std,
        log_mean=answer.log_mean,
        log_std=answer.log_std,
        median=quantiles.get(0.5),
        quantiles=[Quantile(p=p, value=v) for p, v in answer.quantiles],
        probabilities=[
            LabelInterval(label=x.label, p=x.p, lower=x.lower, upper=x.upper)
            for x in answer.probabilities
        ],
        instance_count=answer.instance_count,
        measurement_count=answer.measurement_count,
        flagged=[
            FlaggedInstance(
                object_instance_id=strawberry.ID(to_global_id("ObjectInstance", key)), reason=reason
            )
            for key, reason in answer.flagged
        ],
        sources=list(answer.sources),
        notes=list(answer.notes),
        updated=answer.updated,
        based_on=answer.based_on,
        setup_biases=[
            SetupBias(
                setup_id=strawberry.ID(to_global_id("Setup", b.setup_id)),
                factor=b.factor,
                log_bias=b.log_bias,
                std=b.std,
                instances=b.instances,
            )
            for b in answer.setup_biases
        ],
    )


async def _cached(info: Ctx, key: tuple[str | None, ...], compute: Callable[[], T]) -> T:
    """Through the app's cache of computed priors: a current entry at once, else ``compute()``
    (and the store's counter) in a worker thread."""
    hit = info.context.priors.peek(key)
    if hit is not None:
        return hit  # type: ignore[return-value]
    return await store_call(info.context.store, info.context.priors.get, key, compute)


async def resolve_prior(
    info: Ctx, category: str, property: str, element: str | None = None
) -> Prior:
    """The prior of ``property`` for ``category`` (NOT_FOUND for unknown names)."""
    store = info.context.store
    answer = await _cached(
        info,
        ("prior", category, property, element),
        lambda: category_prior(store, category, property, element),
    )
    return prior_type(answer)


async def resolve_belief(
    info: Ctx, object_instance: strawberry.ID, property: str, element: str | None = None
) -> Prior:
    """An instance's belief: its category's prior updated with its own estimates."""
    raw = given_id(object_instance, "ObjectInstance", "objectInstance")
    store = info.context.store
    answer = await _cached(
        info,
        ("belief", raw, property, element),
        lambda: instance_belief(store, raw, property, element),
    )
    return prior_type(answer)


async def resolve_joint_belief(info: Ctx, object_instance: strawberry.ID) -> list[Prior]:
    """An instance's joint belief: the marginal of each coupled property."""
    raw = given_id(object_instance, "ObjectInstance", "objectInstance")
    store = info.context.store
    answers = await _cached(info, ("joint", raw), lambda: tuple(joint_belief(store, raw).answers()))
    return [prior_type(a) for a in answers]


async def resolve_material_prior(
    info: Ctx, material: str, property: str, setup: strawberry.ID | None = None
) -> Prior:
    """A material's distribution of a property (density, elasticity)."""
    raw = given_id(setup, "Setup", "setup") if setup is not None else None
    store = info.context.store
    answer = await _cached(
        info,
        ("material", material, property, raw),
        lambda: material_prior(store, material, property, raw),
    )
    return prior_type(answer)


async def resolve_prior_updated(info: Ctx, category: str | None, property: str) -> datetime | None:
    """When the evidence behind a prior last changed."""
    store = info.context.store
    return await _cached(
        info,
        ("updated", category, property),
        lambda: prior_updated(store, category, property),
    )
