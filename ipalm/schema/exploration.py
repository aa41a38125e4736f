"""GraphQL types and resolvers of exploration: sensor models and the next actions."""

from __future__ import annotations

import json

import strawberry

from ipalm.graph.errors import DocumentError, FieldError, NotFound
from ipalm.priors.exploration import (
    CTU_PREFIX,
    ActionGain,
    ActionKey,
    GoalGain,
    NextActions,
    next_actions,
    parse_action,
)
from ipalm.priors.lookup import _Reads
from ipalm.priors.sensors import ConfusionModel, NoiseModel, SensorModel, sensor_models
from ipalm.schema.ids import expect_global_id, to_global_id
from ipalm.schema.priors import _cached
from ipalm.schema.types import Ctx

#: Most goal properties and actions one query may name.
MAX_NAMES = 50
#: Most ranked actions one query may ask for.
MAX_FIRST = 100


@strawberry.type(description="A column of a confusion matrix: P(reported label | this label).")
class ConfusionColumn:
    """The reports' probabilities when the true label is ``label``."""

    label: str
    probabilities: list[float] = strawberry.field(
        description="P(reported labels[i] | true label), in the order of the model's labels."
    )


@strawberry.type(
    name="SensorModel",
    description="What a setup's method says about a property: a confusion matrix (categorical)"
    " or its noise (continuous), with where it came from.",
)
class SensorModelType:
    """One sensor model."""

    setup_id: strawberry.ID | None
    method: str
    property: str
    kind: str = strawberry.field(description="confusion or noise.")
    source: str = strawberry.field(description="ctu-measured, graph or default.")
    objects: int = strawberry.field(
        description="Objects of known label (confusion) or instances measured (noise) behind it."
    )
    estimates: int
    labels: list[str]
    columns: list[ConfusionColumn] = strawberry.field(
        description="Per true label, P(report | it) (confusion models only)."
    )
    accuracy: float | None = strawberry.field(
        description="Mean of the diagonal: P(right report), labels equally likely."
    )
    ctu_labels: list[str] = strawberry.field(description="Labels the CTU seed covers.")
    unit: str | None
    rel_std: float | None = strawberry.field(
        description="The reading's sd in the log domain (relative std) used."
    )
    abs_std: float | None = strawberry.field(
        description="An absolute sd in the unit (the CTU density and elasticity errors)."
    )
    reported_rel_std: float | None = strawberry.field(
        description="The median relative std the estimates reported."
    )
    checked_rel_std: float | None = strawberry.field(
        description="The relative std implied by the differences from other sources."
    )
    bias_factor: float | None = strawberry.field(
        description="The setup's bias against other setups (reported, not corrected)."
    )
    notes: list[str]


def sensor_model_type(model: SensorModel) -> SensorModelType:
    """The GraphQL type of a sensor model."""
    setup = strawberry.ID(to_global_id("Setup", model.setup_id)) if model.setup_id else None
    if isinstance(model, ConfusionModel):
        return SensorModelType(
            setup_id=setup,
            method=model.method,
            property=model.property,
            kind="confusion",
            source=model.source,
            objects=model.objects,
            estimates=model.estimates,
            labels=list(model.labels),
            columns=[
                ConfusionColumn(label=label, probabilities=[float(x) for x in model.matrix[:, j]])
                for j, label in enumerate(model.labels)
            ],
            accuracy=model.accuracy(),
            ctu_labels=list(model.ctu_labels),
            unit=None,
            rel_std=None,
            abs_std=None,
            reported_rel_std=None,
            checked_rel_std=None,
            bias_factor=None,
            notes=list(model.notes),
        )
    assert isinstance(model, NoiseModel)
    return SensorModelType(
        setup_id=setup,
        method=model.method,
        property=model.property,
        kind="noise",
        source=model.source,
        objects=model.objects,
        estimates=model.estimates,
        labels=[],
        columns=[],
        accuracy=None,
        ctu_labels=[],
        unit=model.unit,
        rel_std=model.rel_std,
        abs_std=model.abs_std,
        reported_rel_std=model.reported_rel_std,
        checked_rel_std=model.checked_rel_std,
        bias_factor=model.bias_factor,
        notes=list(model.notes),
    )


@strawberry.type(description="A possible report of an action and the belief it would leave.")
class PredictedOutcome:
    """One of the likeliest reports."""

    report: str
    probability: float
    top_label: str = strawberry.field(description="The posterior's likeliest label after it.")
    top_probability: float


@strawberry.type(name="GoalGain", description="An action's expected gain on one goal property.")
class GoalGainType:
    """The gain and the predicted belief after the action."""

    property: str
    gain: float = strawberry.field(description="Expected information gain, nats.")
    via: str = strawberry.field(
        description="direct, ctu-matrix:<action> or coupled:<property> (through density)."
    )
    entropy_before: float | None
    expected_entropy_after: float | None
    log_std_before: float | None
    log_std_after: float | None
    cv_before: float | None
    cv_after: float | None
    outcomes: list[PredictedOutcome]


@strawberry.type(description="One action of the ranking.")
class RankedAction:
    """An action with its expected gain and cost."""

    action: str = strawberry.field(
        description="<method>@<setup id>, or ctu:<name> for a CTU lab action: what actions takes."
    )
    setup_id: strawberry.ID | None
    method: str
    gain: float = strawberry.field(
        description="Expected information gain on the goal, nats: the gain given success times"
        " successProbability."
    )
    unconditional_gain: float = strawberry.field(
        description="The information gain on the goal if the action succeeds, nats (the sum of"
        " the goals' gains)."
    )
    success_probability: float = strawberry.field(
        description="P(the action succeeds), in [0, 1]: for an action that grasps the object,"
        " the object's size belief against the gripper's stroke; 1 for any other."
    )
    cost_seconds: float
    gain_per_second: float = strawberry.field(description="gain / costSeconds.")
    goals: list[GoalGainType]
    model_sources: list[str]
    notes: list[str]


@strawberry.type(
    name="GoalState", description="Where a goal property stands against its stopping threshold."
)
class GoalStateType:
    """The stopping hint of one goal property."""

    property: str
    kind: str = strawberry.field(description="entropy (nats) or cv.")
    value: float | None
    threshold: float
    reached: bool
    note: str


@strawberry.type(
    name="NextActions", description="The actions ranked by expected information gain per second."
)
class NextActionsType:
    """The ranking and the stopping hint."""

    object_instance_id: strawberry.ID
    goal: list[str]
    ranking: list[RankedAction]
    goals: list[GoalStateType]
    stop: bool = strawberry.field(description="True when every goal is at its threshold.")
    notes: list[str]


def action_name(key: ActionKey) -> str:
    """The name of an action as the API spells it."""
    if key.setup_id is None:
        return CTU_PREFIX + key.method
    return f"{key.method}@{to_global_id('Setup', key.setup_id)}"


def _goal_type(g: GoalGain) -> GoalGainType:
    return GoalGainType(
        property=g.property,
        gain=g.gain,
        via=g.via,
        entropy_before=g.entropy_before,
        expected_entropy_after=g.expected_entropy_after,
        log_std_before=g.log_std_before,
        log_std_after=g.log_std_after,
        cv_before=g.cv_before,
        cv_after=g.cv_after,
        outcomes=[
            PredictedOutcome(
                report=o.report,
                probability=o.probability,
                top_label=o.top_label,
                top_probability=o.top_probability,
            )
            for o in g.outcomes
        ],
    )


def _ranked(a: ActionGain) -> RankedAction:
    return RankedAction(
        action=action_name(a.action),
        setup_id=strawberry.ID(to_global_id("Setup", a.action.setup_id))
        if a.action.setup_id
        else None,
        method=a.action.method,
        gain=a.gain,
        unconditional_gain=a.unconditional_gain,
        success_probability=a.success_probability,
        cost_seconds=a.cost_seconds,
        gain_per_second=a.gain_per_second,
        goals=[_goal_type(g) for g in a.goals],
        model_sources=list(a.model_sources),
        notes=list(a.notes),
    )


def next_actions_type(result: NextActions) -> NextActionsType:
    """The GraphQL type of a ranking."""
    return NextActionsType(
        object_instance_id=strawberry.ID(to_global_id("ObjectInstance", result.object_id)),
        goal=list(result.goal),
        ranking=[_ranked(a) for a in result.ranking],
        goals=[
            GoalStateType(
                property=s.property,
                kind=s.kind,
                value=s.value,
                threshold=s.threshold,
                reached=s.reached,
                note=s.note,
            )
            for s in result.goals
        ],
        stop=result.stop,
        notes=list(result.notes),
    )


def parse_actions(actions: list[str]) -> list[ActionKey]:
    """The actions named, their setups' global IDs decoded; NOT_FOUND for a malformed name."""
    out = []
    for i, text in enumerate(actions):
        try:
            setup, method = parse_action(text)
        except NotFound as e:
            raise NotFound(f"actions[{i}]: {e}") from None
        raw = expect_global_id(setup, "Setup", f"actions[{i}]") if setup is not None else None
        out.append(ActionKey(raw, method))
    return out


async def resolve_sensor_model(
    info: Ctx, setup: strawberry.ID, property: str, method: str | None = None
) -> list[SensorModelType]:
    """The sensor models of a setup's methods for a property."""
    raw = expect_global_id(setup, "Setup", "setup")
    store = info.context.store
    models = await _cached(
        info,
        ("sensorModel", raw, property, method),
        lambda: sensor_models(_Reads(store), raw, property, method),
    )
    return [sensor_model_type(m) for m in models]


async def resolve_next_actions(
    info: Ctx,
    object_instance: strawberry.ID,
    goal: list[str],
    actions: list[str] | None = None,
    first: int = 20,
) -> NextActionsType:
    """The ranking of the next actions for an object and a goal."""
    raw = expect_global_id(object_instance, "ObjectInstance", "objectInstance")
    if not goal:
        raise DocumentError([FieldError("goal", "name at least one property")])
    if len(goal) > MAX_NAMES or (actions is not None and len(actions) > MAX_NAMES):
        raise DocumentError([FieldError("goal", f"at most {MAX_NAMES} goals and actions")])
    for i, name in enumerate(goal):
        if name in goal[:i]:
            raise DocumentError([FieldError(f"goal[{i}]", f"{name!r} is named twice")])
    if not 1 <= first <= MAX_FIRST:
        raise DocumentError([FieldError("first", f"must be between 1 and {MAX_FIRST}")])
    keys = parse_actions(actions) if actions is not None else None
    store = info.context.store
    key = json.dumps([raw, goal, actions, first])
    result = await _cached(
        info,
        ("nextActions", key),
        lambda: next_actions(store, raw, goal, keys, first),
    )
    return next_actions_type(result)
