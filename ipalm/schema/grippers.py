"""GraphQL types and resolvers of the gripper registry: ``grippers``, ``gripper(name)`` and the
``upsertGripper`` mutation (its owner or an admin; the built-in grippers an admin only)."""

from __future__ import annotations

from datetime import datetime
from typing import Any

import strawberry

from ipalm.graph.errors import DocumentError, FieldError
from ipalm.graph.grippers import GripperRecord, parse_gripper
from ipalm.graph.storecalls import store_call
from ipalm.schema.scalars import JSONObject
from ipalm.schema.types import Ctx, User, load_user

#: The GraphQL field of each spec field (the spec's names carry their unit, the API's do not).
API_FIELDS = {
    "name": "name",
    "display_name": "displayName",
    "stroke_m": "stroke",
    "pad_width_m": "padWidth",
    "pad_height_m": "padHeight",
    "finger_depth_m": "fingerDepth",
    "palm_size_m": "palmSize",
    "min_force_n": "minForce",
    "max_force_n": "maxForce",
    "continuous_force_n": "continuousForce",
    "pad_friction": "padFriction",
    "sources": "sources",
}


@strawberry.type(
    description="A parallel-jaw gripper of the registry: its geometry and limits (metres,"
    " newtons) and where each value comes from."
)
class Gripper:
    """A registered gripper."""

    name: str = strawberry.field(description="Its registry name (robotiq_2f85).")
    display_name: str | None
    stroke: float = strawberry.field(description="Largest opening between the pads, metres.")
    pad_width: float = strawberry.field(description="A pad's width across the jaw, metres.")
    pad_height: float = strawberry.field(description="A pad's length along the approach, metres.")
    finger_depth: float = strawberry.field(
        description="How deep an object may go between the fingers (tips to palm), metres."
    )
    palm_size: list[float] = strawberry.field(
        description="The palm's size (x, y = closing axis, z = approach), metres."
    )
    min_force: float | None = strawberry.field(description="Smallest grip force, newtons.")
    max_force: float = strawberry.field(description="Largest grip force, newtons.")
    continuous_force: float | None = strawberry.field(
        description="The force it may hold continuously, newtons (null: not given)."
    )
    holding_force: float = strawberry.field(
        description="What a planner may ask it to hold: the continuous force, else the maximum."
    )
    pad_friction: float = strawberry.field(description="Pad-object friction coefficient.")
    sources: JSONObject = strawberry.field(description="Where each value comes from, by field.")
    builtin: bool = strawberry.field(description="Ships with ipalm (only an admin changes it).")
    created: datetime
    updated: datetime
    _owner: strawberry.Private[str | None]

    @strawberry.field(description="Who registered it (null for a built-in one).")
    async def owner(self, info: Ctx) -> User | None:
        """The owner's account."""
        return await load_user(info, self._owner) if self._owner else None


def gripper_type(record: GripperRecord) -> Gripper:
    """The GraphQL type of a gripper record."""
    s = record.spec
    return Gripper(
        name=s.name,
        display_name=s.display_name,
        stroke=s.stroke_m,
        pad_width=s.pad_width_m,
        pad_height=s.pad_height_m,
        finger_depth=s.finger_depth_m,
        palm_size=list(s.palm_size_m),
        min_force=s.min_force_n,
        max_force=s.max_force_n,
        continuous_force=s.continuous_force_n,
        holding_force=s.holding_force_n,
        pad_friction=s.pad_friction,
        sources=JSONObject({API_FIELDS.get(k, k): v for k, v in s.sources.items()}),
        builtin=record.builtin,
        created=record.created,
        updated=record.updated,
        _owner=record.owner,
    )


@strawberry.input(description="A gripper to register or change (lengths metres, forces newtons).")
class GripperInput:
    """The fields of ``upsertGripper``."""

    name: str
    display_name: str | None = None
    stroke: float
    pad_width: float
    pad_height: float
    finger_depth: float
    palm_size: list[float]
    max_force: float
    pad_friction: float
    min_force: float | None = None
    continuous_force: float | None = None
    sources: JSONObject | None = strawberry.field(
        default=None, description="Where each value comes from, by field name ({stroke: ...})."
    )


@strawberry.type(description="The result of upsertGripper.")
class UpsertGripperPayload:
    """The stored gripper and whether it is new."""

    created: bool
    gripper: Gripper


def _spec_data(value: GripperInput) -> dict[str, Any]:
    """The input as the registry's JSON (``GripperSpec`` field names)."""
    to_spec = {api: spec for spec, api in API_FIELDS.items()}
    sources = dict(value.sources) if value.sources is not None else {}
    data: dict[str, Any] = {
        "name": value.name,
        "display_name": value.display_name,
        "stroke_m": value.stroke,
        "pad_width_m": value.pad_width,
        "pad_height_m": value.pad_height,
        "finger_depth_m": value.finger_depth,
        "palm_size_m": list(value.palm_size),
        "min_force_n": value.min_force,
        "max_force_n": value.max_force,
        "continuous_force_n": value.continuous_force,
        "pad_friction": value.pad_friction,
        "sources": {to_spec.get(k, k): v for k, v in sources.items()},
    }
    return data


def _api_path(path: str) -> str:
    """``input.stroke_m`` -> ``input.stroke``: a spec's field path in the API's names."""
    head, _, rest = path.partition(".")
    field, dot, tail = rest.partition(".")
    return f"{head}.{API_FIELDS.get(field, field)}{dot}{tail}" if rest else path


async def resolve_grippers(info: Ctx) -> list[Gripper]:
    """Every registered gripper, by name."""
    records = await store_call(info.context.store, info.context.store.grippers)
    return [gripper_type(r) for r in records]


async def resolve_gripper(info: Ctx, name: str) -> Gripper | None:
    """The gripper of that name (null if none)."""
    record = await store_call(info.context.store, info.context.store.gripper, name)
    return gripper_type(record) if record else None


async def resolve_upsert_gripper(info: Ctx, value: GripperInput) -> UpsertGripperPayload:
    """Register or change a gripper: BAD_USER_INPUT naming each bad field, FORBIDDEN for
    someone else's (or, not an admin, a built-in one)."""
    user = info.context.require_user()
    try:
        spec = parse_gripper(_spec_data(value), "input")
    except DocumentError as exc:
        raise DocumentError(FieldError(_api_path(e.path), e.message) for e in exc.errors) from None
    record, created = await store_call(
        info.context.store, info.context.store.upsert_gripper, spec, user
    )
    return UpsertGripperPayload(created=created, gripper=gripper_type(record))
