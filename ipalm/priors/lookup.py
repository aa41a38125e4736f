"""Category priors computed from the stored measurements when asked for (read time).

This round computes a prior from every measurement of the category (and the categories below
it) on each lookup: O(measurements) per read. The incremental form (sufficient statistics
kept in the store and updated in the upload's transaction) comes with the rest of the priors
issue; the numbers are the same, since ``continuous`` and ``categorical`` are the models both
use.
"""

from __future__ import annotations

import math
from collections.abc import Hashable
from dataclasses import dataclass, field, replace
from datetime import datetime

import numpy as np
import numpy.typing as npt

from ipalm.graph.errors import DocumentError, FieldError, NotFound
from ipalm.graph.model import EstimateRecord, MeasurementFilter, MeasurementRecord, PropertyDef
from ipalm.graph.store import GraphStore
from ipalm.priors.categorical import DirichletPrior
from ipalm.priors.continuous import (
    CategoryGrid,
    InstanceStats,
    NoData,
    PredictiveDistribution,
    robust_predictive,
)

QUANTILES = (0.05, 0.5, 0.95)


@dataclass(frozen=True)
class LabelProbability:
    """A label's posterior probability and its 90 % credible interval."""

    label: str
    p: float
    lower: float
    upper: float


@dataclass(frozen=True)
class PriorAnswer:
    """A category's prior of one property; ``no_data`` when nothing was measured."""

    category: str
    property: str
    element: str | None
    family: str
    unit: str
    instance_count: int
    measurement_count: int
    no_data: bool
    mean: float | None = None
    std: float | None = None
    quantiles: tuple[tuple[float, float], ...] = ()
    probabilities: tuple[LabelProbability, ...] = ()
    flagged: tuple[tuple[str, str], ...] = ()
    sources: tuple[str, ...] = ()
    notes: tuple[str, ...] = ()
    updated: datetime | None = None


@dataclass
class _Evidence:
    measurements: list[tuple[MeasurementRecord, EstimateRecord]] = field(default_factory=list)


def _gather(store: GraphStore, category: str | None, prop: PropertyDef) -> _Evidence:
    """Every estimate of ``prop`` of the category and below (of everything when None)."""
    evidence = _Evidence()
    after = None
    while True:
        page = store.list_measurements(
            MeasurementFilter(category=category, property=prop.name), first=500, after=after
        )
        for m in page.items:
            for estimate in m.estimates:
                if estimate.property == prop.name:
                    evidence.measurements.append((m, estimate))
        if not page.has_next_page:
            return evidence
        after = page.end_cursor


def _element(prop: PropertyDef, element: str | None) -> str:
    """The element of a continuous property asked for (the only one when there is one)."""
    elements = prop.elements or (prop.name,)
    if element is None and len(elements) == 1:
        return elements[0]
    if element not in elements:
        raise DocumentError(
            [FieldError("element", f"{prop.name} has elements {list(elements)}: name one")]
        )
    return element


def _robust(
    instances: dict[str, InstanceStats],
) -> tuple[PredictiveDistribution, list[tuple[Hashable, str]]]:
    """The robust predictive of a new instance from these instances (keyed by object id)."""
    keys = sorted(instances)
    grid = CategoryGrid.from_instances(
        instances[keys[0]].c, [instances[k].y for k in keys], [instances[k].v for k in keys]
    )
    return robust_predictive(grid, [(instances[k].y, instances[k].v, k) for k in keys])


def _source(m: MeasurementRecord, e: EstimateRecord) -> str:
    algorithm = e.algorithm.repository if e.algorithm else None
    parts = [f"setup {m.setup.id}", f"method {e.method or e.property}"]
    if algorithm:
        parts.append(f"algorithm {algorithm}")
    return ", ".join(parts)


def category_prior(
    store: GraphStore, category: str, property_name: str, element: str | None = None
) -> PriorAnswer:
    """The prior of ``property_name`` for a new instance of ``category``.

    NotFound for an unknown category or property; DocumentError for a missing or unknown
    element of a multi-element property (``size``). A category with no measurement of the
    property gives an answer with ``no_data`` and no numbers.
    """
    prop = store.vocabulary().resolve(property_name)
    if prop is None:
        raise NotFound(f"no property {property_name!r}")
    if category not in {c.name for c in store.categories()}:
        raise NotFound(f"no category {category!r}")
    if prop.kind == "continuous":
        element = _element(prop, element)
    evidence = _gather(store, category, prop)
    sources = tuple(sorted({_source(m, e) for m, e in evidence.measurements}))
    updated = max((m.created for m, _ in evidence.measurements), default=None)
    if prop.kind == "categorical":
        vocabulary = (
            [m.name for m in store.materials()]
            if prop.label_kind == "material"
            else [c.name for c in store.categories()]
        )
        return _categorical(category, prop, evidence, vocabulary, sources, updated)
    assert element is not None
    return _continuous(category, prop, element, evidence, sources, updated)


def _continuous(
    category: str,
    prop: PropertyDef,
    element: str,
    evidence: _Evidence,
    sources: tuple[str, ...],
    updated: datetime | None,
) -> PriorAnswer:
    """The robust predictive of a new instance from the category's instances."""
    instances, notes, count = _log_stats(evidence, element)
    empty = PriorAnswer(
        category, prop.name, element, "lognormal-mixture", prop.unit, 0, 0, True, sources=sources
    )
    if not instances:
        return empty
    try:
        dist, flagged = _robust(instances)
    except NoData:
        return empty
    quantiles = tuple(zip(QUANTILES, dist.quantiles(QUANTILES), strict=True))
    return PriorAnswer(
        category,
        prop.name,
        element,
        "lognormal-mixture",
        prop.unit,
        len(instances),
        count,
        False,
        mean=dist.mean(),
        std=dist.std(),
        quantiles=quantiles,
        flagged=tuple((str(k), reason) for k, reason in flagged),
        sources=sources,
        notes=tuple(sorted(notes)),
        updated=updated,
    )


def _categorical(
    category: str,
    prop: PropertyDef,
    evidence: _Evidence,
    vocabulary: list[str],
    sources: tuple[str, ...],
    updated: datetime | None,
) -> PriorAnswer:
    """A Dirichlet over every known label of the property (materials or categories)."""
    labels = sorted(
        set(vocabulary) | {p.label for _, e in evidence.measurements for p in e.probabilities}
    )
    instances = {m.object_instance.id for m, _ in evidence.measurements}
    if len(labels) < 2:
        raise NotFound(f"{prop.name} has fewer than two known labels")
    prior = DirichletPrior(labels)
    for m, e in evidence.measurements:
        probs = {p.label: p.p for p in e.probabilities}
        certain = [label for label, p in probs.items() if p == 1.0]
        if (e.ground_truth or m.ground_truth) and len(certain) == 1:
            prior.add_hard(certain[0])
        else:
            source = _source(m, e)
            prior.add_soft(source, m.object_instance.id, probs)
    summaries = prior.intervals(0.9)
    return PriorAnswer(
        category,
        prop.name,
        None,
        "dirichlet",
        "",
        len(instances),
        len(evidence.measurements),
        not evidence.measurements,
        probabilities=tuple(
            LabelProbability(s.label, s.probability, s.lower, s.upper) for s in summaries
        )
        if evidence.measurements
        else (),
        sources=sources,
        updated=updated,
    )


def _log_stats(evidence: _Evidence, element: str) -> tuple[dict[str, InstanceStats], set[str], int]:
    """Per-instance log-space statistics of one element, with notes and the estimate count."""
    instances: dict[str, InstanceStats] = {}
    notes: set[str] = set()
    count = 0
    reference = 0.0
    for m, e in evidence.measurements:
        for el in e.elements:
            if el.name != element:
                continue
            if not instances:
                reference = math.log(el.mean)
            stats = instances.setdefault(m.object_instance.id, InstanceStats(c=reference))
            obs = stats.add(el.mean, el.std)
            count += 1
            if obs.floored:
                notes.add("a std below 0.1 % of the value (or 0) was raised to 0.1 %")
            if obs.assumed:
                notes.add("an estimate without a std was taken with a relative std of 25 %")
    return instances, notes, count


def instance_belief(
    store: GraphStore, object_id: str, property_name: str, element: str | None = None
) -> PriorAnswer:
    """What is believed about one instance's property.

    Its category's robust prior, computed without the instance itself, updated with the
    instance's own estimates (a conjugate update of each mixture component in log space). An
    instance of unknown category gets the prior of every instance measured (the root).
    Continuous properties only, this round; NotFound for an unknown object or property.
    """
    (obj,) = store.get_object_instances([object_id])
    if obj is None:
        raise NotFound(f"no object instance {object_id!r}")
    prop = store.vocabulary().resolve(property_name)
    if prop is None:
        raise NotFound(f"no property {property_name!r}")
    if prop.kind != "continuous":
        raise DocumentError(
            [FieldError("property", "beliefs of categorical properties are not available yet")]
        )
    element = _element(prop, element)
    evidence = _gather(store, obj.category, prop)
    instances, notes, _ = _log_stats(evidence, element)
    own = instances.pop(object_id, None)
    sources = tuple(sorted({_source(m, e) for m, e in evidence.measurements}))
    answer = PriorAnswer(
        obj.category or "(every category)",
        prop.name,
        element,
        "lognormal-mixture",
        prop.unit,
        len(instances),
        own.n if own else 0,
        True,
        sources=sources,
        notes=tuple(sorted(notes)),
    )
    components: tuple[npt.NDArray[np.float64], ...] | None = None
    flagged: list[tuple[Hashable, str]] = []
    if instances:
        prior, flagged = _robust(instances)
        components = (prior.weights, prior.means, prior.sds)
    if own is not None and own.n > 0:
        x, v = own.c + own.y, own.v
        if components is None:
            components = (np.ones(1), np.array([x]), np.array([math.sqrt(v)]))
        else:
            w, mu, sd = components
            var = sd**2
            post_var = 1.0 / (1.0 / var + 1.0 / v)
            post_mean = post_var * (mu / var + x / v)
            log_w = np.log(w) - 0.5 * np.log(var + v) - 0.5 * (x - mu) ** 2 / (var + v)
            components = (np.exp(log_w - log_w.max()), post_mean, np.sqrt(post_var))
    if components is None:
        return answer
    dist = PredictiveDistribution(*components)
    quantiles = tuple(zip(QUANTILES, dist.quantiles(QUANTILES), strict=True))
    return replace(
        answer,
        no_data=False,
        mean=dist.mean(),
        std=dist.std(),
        quantiles=quantiles,
        flagged=tuple((str(k), r) for k, r in flagged),
    )
