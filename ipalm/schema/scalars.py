"""Custom scalars: raw sensor series as one array, and free-form JSON objects.

Declared as ``NewType``s mapped to scalar definitions in ``SCALARS`` (strawberry's
``scalar_map``), so that type checkers see ordinary types.
"""

from __future__ import annotations

from typing import Any, NewType

import strawberry
from strawberry.types.scalar import ScalarDefinition

FloatArray = NewType("FloatArray", tuple[float, ...])
"""A series of numbers, serialised as one JSON array."""

JSONObject = NewType("JSONObject", dict[str, Any])
"""A free-form JSON object."""


def _parse_float_array(value: object) -> tuple[float, ...]:
    if not isinstance(value, list) or any(
        isinstance(v, bool) or not isinstance(v, int | float) for v in value
    ):
        raise ValueError("must be a JSON array of numbers")
    return tuple(float(v) for v in value)


def _parse_object(value: object) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise ValueError("must be a JSON object")
    return value


SCALARS: dict[object, ScalarDefinition] = {
    FloatArray: strawberry.scalar(
        name="FloatArray",
        description="A series of numbers as one JSON array (raw sensor samples).",
        serialize=lambda value: value,
        parse_value=_parse_float_array,
    ),
    JSONObject: strawberry.scalar(
        name="JSONObject",
        description="A JSON object (free-form parameters, upload documents).",
        serialize=lambda value: value,
        parse_value=_parse_object,
    ),
}
