"""Leave-one-out calibration of the continuous priors on the YCB reference data.

On a store holding the YCB reference data, for every YCB object with a reference value of a
property (mass, and each element of size): the prior of its category computed without that
object (``category_prior(..., exclude=...)``: the object's evidence and that of its
same-object links left out, which is what deleting its reference measurement leaves), and where
the object's value falls in it. Objects are counted when the category, or the ancestor the
lookup falls back to, has at least ``MIN_OTHERS`` other instances. Each is in one case:

- ``own``: the category has at least ``MIN_OTHERS`` other instances of its own;
- ``pooled``: it has 1 or 2 (their location, the parent's spread);
- ``ancestor``: none; the answer is an ancestor's (``based_on``).

Per property and case (and ``all``): the coverage of the central 50 % and 90 % intervals, the
mean log predictive density (of the log value, so comparable across units) and a 10-bin
histogram of the probability integral transform (PIT, ``F(value)``; a calibrated prior puts
about n/10 in each bin).
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ipalm.benchmark.baselines import left_out_instances
from ipalm.graph.store import GraphStore
from ipalm.priors.lookup import category_prior
from ipalm.priors.seed import YCB_DATASET, YcbRow, ycb_reference_rows

#: (property, element, the row's value of it in SI units).
PROPERTIES: tuple[tuple[str, str | None, Callable[[YcbRow], float | None]], ...] = (
    ("mass", None, lambda row: row.mass_kg),
    *(
        # ipalm's size convention, as the seed stores it: x the longest side, z the shortest
        ("size", e, lambda row, i=i: sorted(row.size_m, reverse=True)[i] if row.size_m else None)
        for i, e in enumerate("xyz")
    ),
)
MIN_OTHERS = 3
CASES = ("all", "own", "pooled", "ancestor")


@dataclass(frozen=True)
class Outcome:
    """Where one object's reference value fell in its leave-one-out prior."""

    dataset_id: str
    pit: float
    log_density: float


@dataclass(frozen=True)
class CalibrationRow:
    """The calibration of one property (``mass``, ``size.x``...) in one case."""

    property: str
    case: str
    n: int
    coverage_50: float
    coverage_90: float
    mean_log_density: float
    pit_histogram: tuple[int, ...]

    @classmethod
    def of(cls, name: str, case: str, outcomes: list[Outcome]) -> CalibrationRow:
        """The row of these outcomes."""
        pits = np.array([o.pit for o in outcomes])
        return cls(
            name,
            case,
            len(outcomes),
            float(np.mean((pits > 0.25) & (pits < 0.75))),
            float(np.mean((pits > 0.05) & (pits < 0.95))),
            float(np.mean([o.log_density for o in outcomes])),
            tuple(int(h) for h in np.histogram(pits, bins=10, range=(0.0, 1.0))[0]),
        )


def leave_one_out(
    store: GraphStore,
    dataset_id: str,
    left_out: frozenset[str],
    category: str,
    prop: str,
    element: str | None,
    value: float,
) -> tuple[str, Outcome] | None:
    """The case and outcome of one YCB object without the instances ``left_out`` (its own
    and those linked to it), None when too little else is known."""
    answer = category_prior(store, category, prop, element, exclude=left_out)
    dist = answer.distribution
    if answer.no_data or dist is None:
        return None
    if answer.based_on:
        if answer.instance_count < MIN_OTHERS:
            return None
        case = "ancestor"
    else:
        case = "own" if answer.instance_count >= MIN_OTHERS else "pooled"
    log_density = float(np.log(dist.pdf(value)[()] * value))  # the density of log(value)
    return case, Outcome(dataset_id, float(dist.cdf(value)[()]), log_density)


def calibration(store: GraphStore) -> list[CalibrationRow]:
    """The leave-one-out calibration table of a store holding the YCB reference data, sorted
    by property and case (``all`` first)."""
    results: dict[tuple[str, str], list[Outcome]] = defaultdict(list)
    for row in ycb_reference_rows():
        left_out = left_out_instances(store, YCB_DATASET, row.ycb_id)
        if not left_out or not row.category:
            continue
        for prop, element, value_of in PROPERTIES:
            value = value_of(row)
            if value is None:
                continue
            found = leave_one_out(store, row.ycb_id, left_out, row.category, prop, element, value)
            if found is not None:
                name = prop if element is None else f"{prop}.{element}"
                results[(name, found[0])].append(found[1])
                results[(name, "all")].append(found[1])
    return [
        CalibrationRow.of(name, case, outcomes)
        for (name, case), outcomes in sorted(
            results.items(), key=lambda item: (item[0][0], CASES.index(item[0][1]))
        )
    ]
