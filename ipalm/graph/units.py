"""Unit parsing and conversion to each property's canonical SI unit, with pint."""

from __future__ import annotations

from functools import lru_cache
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import pint


@lru_cache(maxsize=1)
def unit_registry() -> pint.UnitRegistry[float]:
    """pint's unit registry, built on first use (importing pint and building it take about
    0.4 s, which a command that converts no unit should not wait for).

    pint keeps its parsed definition files in the user's cache directory (``:auto:``), which
    makes building the registry about ten times faster from the second process on; where that
    directory cannot be written, the registry is built without it."""
    import pint

    try:
        return pint.UnitRegistry(autoconvert_offset_to_baseunit=False, cache_folder=":auto:")
    except OSError:
        return pint.UnitRegistry(autoconvert_offset_to_baseunit=False)


class UnitError(ValueError):
    """A unit string that pint cannot parse, or one of the wrong dimension."""


@lru_cache(maxsize=4096)
def parse_unit(text: str) -> pint.Unit:
    """Parse ``text`` as a unit; the empty string is dimensionless. Raises UnitError."""
    import pint

    registry = unit_registry()
    try:
        unit = registry.Unit(text) if text.strip() else registry.dimensionless
    except (
        pint.errors.UndefinedUnitError,
        pint.errors.DefinitionSyntaxError,
        ValueError,
        TypeError,
        AttributeError,
        AssertionError,
        ArithmeticError,  # "1/0" divides by zero, "m**1e999" overflows
        RecursionError,
    ) as exc:
        raise UnitError(f"unknown unit {text!r}") from exc
    return unit


@lru_cache(maxsize=4096)
def conversion_factor(unit: str, canonical: str) -> float:
    """The factor f such that a value in ``unit`` times f is in ``canonical``.

    Raises UnitError for an unknown unit, for one whose dimension differs from the canonical
    unit's, and for offset units (degrees Celsius), which no property here uses.
    """
    source = parse_unit(unit)
    target = parse_unit(canonical)
    if not source.is_compatible_with(target):
        raise UnitError(
            f"unit {unit!r} ({source.dimensionality}) cannot be converted to {canonical!r}"
            f" ({target.dimensionality})"
        )
    quantity = unit_registry().Quantity(1.0, source)
    if not quantity._is_multiplicative:  # offset units such as degC
        raise UnitError(f"unit {unit!r} has an offset and cannot be used here")
    return float(quantity.to(target).magnitude)


def check_unit(text: str) -> None:
    """Raise UnitError unless ``text`` is a unit pint knows."""
    parse_unit(text)
