"""The gripper registry's rules: what a parallel-jaw gripper's record holds, and the built-in ones.

A gripper is a named, owned, *changeable* record (``upsertGripper`` updates it in place), which is
why it is not a setup element: setup elements are content-addressed (their key is a hash of type,
name and parameters), ownerless and immutable, so that every measurement keeps pointing at the
exact device it was taken with. A gripper's registry entry is what planners read to size their
grasps; a measurement still names its gripper as a setup element by the same name.

The grippers ipalm ships (``ipalm/graph/data/grippers.json``, every value with its source) are
stored by every store's ``setup`` without an owner: only an admin may change them.
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping
from dataclasses import dataclass
from datetime import datetime
from importlib import resources
from typing import Annotated, Any

from pydantic import (
    AllowInfNan,
    BaseModel,
    ConfigDict,
    Field,
    StrictFloat,
    ValidationError,
    model_validator,
)

from ipalm.graph.documents import errors_from_pydantic
from ipalm.graph.errors import DocumentError, FieldError
from ipalm.graph.names import name_problem

GRIPPER_NAME = re.compile(r"^[a-z0-9][a-z0-9_.\-]{1,63}$")
"""A gripper's name: 2-64 lowercase ASCII letters, digits, '_', '.' or '-' (``robotiq_2f85``)."""

GRIPPER_NAME_RULE = (
    "2-64 lowercase letters, digits, '_', '.' or '-', starting with one of the first two"
)

MAX_GRIPPERS = 1000
"""Most grippers a graph holds: every proposal request may be asked for any of them."""


Length = Annotated[StrictFloat, AllowInfNan(False), Field(gt=0.0, le=1.0)]
"""A positive length of a gripper part, metres (at most 1 m)."""
Force = Annotated[StrictFloat, AllowInfNan(False), Field(ge=0.0, le=10_000.0)]
"""A force, newtons (0-10 kN)."""
Text = Annotated[str, Field(min_length=1, max_length=500)]

#: The geometry and limit fields of a gripper, in the order they are shown.
GEOMETRY_FIELDS = (
    "stroke_m",
    "pad_width_m",
    "pad_height_m",
    "finger_depth_m",
    "palm_size_m",
    "min_force_n",
    "max_force_n",
    "continuous_force_n",
    "pad_friction",
)


class GripperSpec(BaseModel):
    """A parallel-jaw gripper: its stroke (largest opening between the pads), its pads' width
    (across, along the tool's x) and height (along the approach), how deep an object may go
    between the fingers (fingertips to palm), the palm's size (x, y = closing axis, z = approach),
    the grip-force range and the force it may hold continuously, the pads' friction coefficient
    against a typical object, and where each value comes from."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: Annotated[str, Field(min_length=2, max_length=64)]
    display_name: Annotated[str, Field(min_length=1, max_length=100)] | None = None
    stroke_m: Length
    pad_width_m: Length
    pad_height_m: Length
    finger_depth_m: Length
    palm_size_m: Annotated[list[Length], Field(min_length=3, max_length=3)]
    min_force_n: Force | None = None
    max_force_n: Force
    continuous_force_n: Force | None = None
    pad_friction: Annotated[StrictFloat, AllowInfNan(False), Field(gt=0.0, le=5.0)]
    sources: Annotated[dict[Annotated[str, Field(max_length=64)], Text], Field(max_length=20)] = (
        Field(default_factory=dict)
    )

    @model_validator(mode="after")
    def _consistent(self) -> GripperSpec:
        problems = []
        if not GRIPPER_NAME.match(self.name):
            problems.append(f"name: must be {GRIPPER_NAME_RULE}")
        if self.display_name is not None and (p := name_problem(self.display_name)):
            problems.append(f"display_name: {p}")
        if self.finger_depth_m < self.pad_height_m:
            problems.append(
                "finger_depth_m: must be at least pad_height_m (the pads are on the fingers)"
            )
        if self.min_force_n is not None and self.min_force_n > self.max_force_n:
            problems.append("min_force_n: must not exceed max_force_n")
        if self.continuous_force_n is not None and self.continuous_force_n > self.max_force_n:
            problems.append("continuous_force_n: must not exceed max_force_n")
        if self.max_force_n <= 0:
            problems.append("max_force_n: must be positive")
        unknown = sorted(set(self.sources) - set(GEOMETRY_FIELDS))
        if unknown:
            problems.append(
                f"sources: unknown fields {unknown}: name some of {list(GEOMETRY_FIELDS)}"
            )
        if problems:
            raise ValueError("; ".join(problems))
        return self

    @property
    def holding_force_n(self) -> float:
        """The largest force a planner may ask the jaws to hold: the continuous force when the
        datasheet gives one, else the maximum."""
        return self.continuous_force_n if self.continuous_force_n is not None else self.max_force_n

    def to_json(self) -> dict[str, Any]:
        """The spec as plain JSON (every field, None where absent)."""
        return self.model_dump(mode="json")


@dataclass(frozen=True, slots=True)
class GripperRecord:
    """A gripper as stored: its spec, whether it ships with ipalm, its owner (None for the
    built-in ones, which only an admin may change), and when it was created and last changed."""

    spec: GripperSpec
    builtin: bool
    owner: str | None
    created: datetime
    updated: datetime

    @property
    def name(self) -> str:
        """The gripper's name (``robotiq_2f85``)."""
        return self.spec.name


def _split(errors: list[FieldError], prefix: str) -> list[FieldError]:
    """Model-level messages ``field: text; field: text`` as one FieldError per field."""
    out: list[FieldError] = []
    for e in errors:
        if e.path:
            out.append(FieldError(f"{prefix}.{e.path}" if prefix else e.path, e.message))
            continue
        for part in e.message.split("; "):
            field, _, message = part.partition(": ")
            out.append(FieldError(f"{prefix}.{field}" if prefix else field, message))
    return out


def parse_gripper(data: Any, path: str = "input") -> GripperSpec:
    """A gripper spec from JSON; DocumentError naming every problem by its field path."""
    if not isinstance(data, Mapping):
        raise DocumentError([FieldError(path, "must be a JSON object")])
    try:
        return GripperSpec.model_validate(dict(data))
    except ValidationError as exc:
        raise DocumentError(_split(errors_from_pydantic(exc), path)) from None


def builtin_grippers() -> list[GripperSpec]:
    """The grippers shipped with ipalm (``ipalm/graph/data/grippers.json``), by name."""
    text = resources.files("ipalm.graph").joinpath("data/grippers.json").read_text("utf-8")
    specs = [parse_gripper(item, "grippers") for item in json.loads(text)["grippers"]]
    return sorted(specs, key=lambda s: s.name)


def spec_from_json(text: str) -> GripperSpec:
    """A stored spec (canonical JSON written by a store) back as a ``GripperSpec``."""
    return GripperSpec.model_validate(json.loads(text))
