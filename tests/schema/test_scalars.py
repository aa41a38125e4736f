"""The custom scalars read only what they stand for."""

from __future__ import annotations

from typing import Any

import pytest

from ipalm.schema.scalars import _parse_float_array


def test_a_float_array_is_read_from_a_list_of_numbers() -> None:
    assert _parse_float_array([1, 2.5, -1e100]) == (1.0, 2.5, -1e100)
    assert _parse_float_array([]) == ()


@pytest.mark.parametrize("value", ["123", [True], [1, "2"], {"a": 1}, None, [None]])
def test_anything_else_is_not_a_float_array(value: Any) -> None:
    with pytest.raises(ValueError, match="array of numbers"):
        _parse_float_array(value)
