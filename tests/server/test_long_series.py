"""Long series are converted and encoded in steps, with the same result as in one go."""

from __future__ import annotations

import random

import orjson
import pytest

from ipalm.graph.sqlite.rows import SAMPLES_PER_STEP, blob_to_samples, samples_to_blob
from ipalm.server.app import encode_series


def series(n: int) -> tuple[float, ...]:
    """``n`` samples of every magnitude the documents take, with both signs."""
    rng = random.Random(n)
    return tuple(rng.choice((-1, 1)) * 10 ** rng.uniform(-300, 100) for _ in range(n))


@pytest.mark.parametrize("n", [1, SAMPLES_PER_STEP, SAMPLES_PER_STEP + 1, 2 * SAMPLES_PER_STEP + 7])
def test_a_series_read_in_steps_is_the_series_stored(n: int) -> None:
    values = series(n)
    assert blob_to_samples(samples_to_blob(values)) == values


@pytest.mark.parametrize("n", [10_000, 100_000, 100_001, 250_003])
def test_a_series_encoded_in_steps_is_the_same_json(n: int) -> None:
    values = series(n)
    encoded = encode_series(values)
    assert encoded == orjson.dumps(values)
    assert orjson.loads(encoded) == list(values)
