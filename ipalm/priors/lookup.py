"""Category priors, material priors and instance beliefs, from the stored statistics.

Every read starts from the sufficient statistics the store keeps per (instance, property,
source) (``ipalm.graph.evidence``): its cost grows with the number of instances in the
category, never with the number of measurements. The models are ``continuous`` (a grid-Bayes
random-effects model in log space) and ``categorical`` (a Dirichlet); ``docs/priors.md`` states
every rule used here:

- a category's instances are those of the category and of every category below it;
- a category with fewer than ``PARTIAL_POOLING_MAX_K`` instances borrows the spread of its
  parents' instances; one with none answers with the nearest ancestors that have data
  (``based_on`` names them), or, for density, with the mixture of its materials' densities;
  with nothing at all, ``no_data`` and no numbers;
- reference tables (the CTU P(material | category), density and elasticity per material) enter
  as an initial prior of ``weight`` instances;
- where a setup measured instances that other setups also measured, its bias (a factor in
  natural units) is estimated and reported, not corrected.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Callable, Collection, Hashable, Iterable, Mapping, Sequence
from dataclasses import dataclass, replace
from datetime import datetime
from typing import Any, TypeVar

import numpy as np
import numpy.typing as npt

from ipalm.graph.errors import DocumentError, FieldError, NotFound
from ipalm.graph.evidence import ContinuousStat, LabelStat, hard_label_counts, record_delta
from ipalm.graph.model import (
    CategoryRecord,
    MaterialRecord,
    MeasurementFilter,
    ObjectInstanceRecord,
    PropertyDef,
    ReferenceTableRecord,
)
from ipalm.graph.normalize import Vocabulary
from ipalm.graph.paging import MAX_PAGE_SIZE
from ipalm.graph.store import GraphStore
from ipalm.priors import reliability
from ipalm.priors.categorical import DirichletPrior
from ipalm.priors.continuous import (
    PARTIAL_POOLING_MAX_K,
    CategoryGrid,
    InstanceStats,
    PredictiveDistribution,
    new_category_predictive,
    robust_predictive,
    with_parent,
)

QUANTILES = (0.05, 0.5, 0.95)
#: Names of the reference tables the seed writes (``ipalm.priors.seed``).
MATERIAL_GIVEN_CATEGORY_TABLE = "ctu-material-given-category"
MATERIAL_TABLES = {
    "density": "ctu-density-given-material",
    "elasticity": "ctu-elasticity-given-material",
}
#: The share of an instance's prior a label its category's P(material | category) table does
#: not cover starts with: the table's own floor (its published zeros are floored at 0.001).
TABLE_FLOOR = 0.001
#: Properties a category without data of its own gets from its materials (elasticity is not
#: one: it is on each gripper's own squeeze scale).
MIXED_BY_MATERIAL = ("density",)
#: Draws of the category proportions used for a categorical belief's credible intervals (seeded).
BELIEF_DRAWS = 4000

T = TypeVar("T")
FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class LabelReading:
    """One classifier output of a categorical property on an instance (not a ground truth)."""

    object_id: str
    source: str
    probabilities: tuple[tuple[str, float], ...]

    def vector(self, labels: Sequence[str]) -> FloatArray | None:
        """The output over ``labels`` (renormalised), None when it gives them nothing."""
        index = {label: i for i, label in enumerate(labels)}
        vec = np.zeros(len(labels))
        for label, p in self.probabilities:
            if label in index:
                vec[index[label]] += max(p, 0.0)
        total = float(vec.sum())
        return vec / total if total > 0 else None


@dataclass(frozen=True)
class LabelProbability:
    """A label's posterior probability and its 90 % credible interval."""

    label: str
    p: float
    lower: float
    upper: float


@dataclass(frozen=True)
class SetupBias:
    """How a setup's estimates compare with other setups' estimates of the same instances.

    ``factor`` is ``exp(log_bias)``: 1.1 means the setup reads 10 % high. ``std`` is the
    standard error of ``log_bias``; ``instances`` how many shared instances it rests on.
    """

    setup_id: str
    log_bias: float
    factor: float
    std: float
    instances: int


@dataclass(frozen=True)
class PriorAnswer:
    """A prior or a belief of one property; ``no_data`` when there is nothing to go on."""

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
    #: Mean and sd of the natural log of the value: the log-normal with the predictive's
    #: log-moments, for consumers that want one distribution of a single family.
    log_mean: float | None = None
    log_std: float | None = None
    quantiles: tuple[tuple[float, float], ...] = ()
    probabilities: tuple[LabelProbability, ...] = ()
    flagged: tuple[tuple[str, str], ...] = ()
    sources: tuple[str, ...] = ()
    notes: tuple[str, ...] = ()
    updated: datetime | None = None
    based_on: str | None = None
    setup_biases: tuple[SetupBias, ...] = ()
    distribution: PredictiveDistribution | None = None
    alpha: tuple[float, ...] = ()

    def parameters(self) -> dict[str, list[float] | list[str]]:
        """The family's parameters: the log-space mixture components, or the Dirichlet's."""
        if self.distribution is not None:
            d = self.distribution
            return {
                "weights": d.weights.tolist(),
                "log_means": d.means.tolist(),
                "log_sds": d.sds.tolist(),
            }
        if self.alpha:
            return {"labels": [p.label for p in self.probabilities], "alpha": list(self.alpha)}
        return {}


# -- the store's reads ----------------------------------------------------------------------


class _Reads:
    """The store reads of one lookup, each made once however often the lookup needs it.

    A prior reads the categories, the materials and the reference tables more than once (a
    category without data of its own, once more per material), and the same statistics
    again; a lookup's answer rests on one reading of each, so it never mixes two versions of
    the categories either. A filter that can match nothing (no object ids) asks nothing.
    """

    def __init__(self, store: GraphStore) -> None:
        self.store = store
        self._memo: dict[Hashable, Any] = {}

    def _once(self, key: Hashable, read: Callable[[], T]) -> T:
        if key not in self._memo:
            self._memo[key] = read()
        found: T = self._memo[key]
        return found

    def vocabulary(self) -> Vocabulary:
        """The store's vocabulary (the store keeps it)."""
        return self.store.vocabulary()

    def categories(self) -> list[CategoryRecord]:
        """Every category."""
        return self._once("categories", self.store.categories)

    def materials(self) -> list[MaterialRecord]:
        """Every material."""
        return self._once("materials", self.store.materials)

    def reference_tables(self) -> list[ReferenceTableRecord]:
        """Every reference table."""
        return self._once("tables", self.store.reference_tables)

    def same_object(self) -> Mapping[str, str]:
        """Each instance linked to others as one physical object, mapped to the smallest id of
        its group (union-find over every link): the key its evidence counts under."""

        def read() -> dict[str, str]:
            parent: dict[str, str] = {}

            def root(x: str) -> str:
                while parent.setdefault(x, x) != x:
                    parent[x] = parent[parent[x]]
                    x = parent[x]
                return x

            for a, b in self.store.same_object_links():
                ra, rb = root(a), root(b)
                if ra != rb:
                    parent[max(ra, rb)] = min(ra, rb)
            return {x: root(x) for x in parent}

        return self._once("same-object", read)

    def group(self, object_id: str) -> tuple[str, ...]:
        """``object_id`` and every instance linked to it as the same object, sorted."""
        same = self.same_object()
        key = same.get(object_id, object_id)
        return tuple(sorted({object_id, *(x for x, r in same.items() if r == key)}))

    def get_object_instances(self, ids: Sequence[str]) -> list[ObjectInstanceRecord | None]:
        """Objects by id (not kept: a lookup reads its object once)."""
        return self.store.get_object_instances(ids)

    def continuous_stats(
        self,
        property: str,
        *,
        element: str | None = None,
        categories: Sequence[str] | None = None,
        object_ids: Sequence[str] | None = None,
    ) -> list[ContinuousStat]:
        """``GraphStore.continuous_stats``."""
        if object_ids is not None and not object_ids:
            return []
        return self._once(
            ("continuous", property, element, _key(categories), _key(object_ids)),
            lambda: self.store.continuous_stats(
                property, element=element, categories=categories, object_ids=object_ids
            ),
        )

    def label_stats(
        self,
        property: str,
        *,
        categories: Sequence[str] | None = None,
        object_ids: Sequence[str] | None = None,
    ) -> list[LabelStat]:
        """``GraphStore.label_stats``."""
        if object_ids is not None and not object_ids:
            return []
        return self._once(
            ("labels", property, _key(categories), _key(object_ids)),
            lambda: self.store.label_stats(property, categories=categories, object_ids=object_ids),
        )

    def label_readings(self, prop: PropertyDef, object_ids: Sequence[str]) -> list[LabelReading]:
        """Every classifier output of ``prop`` on ``object_ids``, one per estimate, oldest first
        (ground-truth labels are in ``label_stats``' ``hard`` counts, not here)."""

        def read() -> list[LabelReading]:
            out = []
            properties = {prop.name: prop}
            for oid in object_ids:
                after = None
                while True:
                    page = self.store.list_measurements(
                        MeasurementFilter(object_instance=oid, property=prop.name),
                        first=MAX_PAGE_SIZE,
                        after=after,
                        series=False,
                    )
                    for record in page.items:
                        for change in record_delta(record, properties, 1).labels:
                            if change.hard is None:
                                out.append(LabelReading(oid, change.source, change.probabilities))
                    if not page.has_next_page:
                        break
                    after = page.end_cursor
            return out

        return self._once(("readings", prop.name, tuple(object_ids)), read)


def _key(names: Sequence[str] | None) -> tuple[str, ...] | None:
    return None if names is None else tuple(names)


# -- the vocabulary -----------------------------------------------------------------------------


class _Tree:
    """The is-a hierarchy of categories (a DAG: drinkware is a container and kitchenware)."""

    def __init__(self, categories: Iterable[CategoryRecord]) -> None:
        self.parents = {c.name: c.parents for c in categories}
        self.children: dict[str, list[str]] = defaultdict(list)
        for name, parents in self.parents.items():
            for parent in parents:
                self.children[parent].append(name)

    def below(self, names: Iterable[str]) -> list[str]:
        """The categories given and every category below them, sorted."""
        seen: set[str] = set()
        todo = list(names)
        while todo:
            name = todo.pop()
            if name not in seen:
                seen.add(name)
                todo.extend(self.children.get(name, ()))
        return sorted(seen)

    def above(self, names: Iterable[str]) -> list[str]:
        """The parents of the categories given, sorted."""
        return sorted({p for name in names for p in self.parents.get(name, ())})


def _property(store: _Reads, name: str) -> PropertyDef:
    prop = store.vocabulary().resolve(name)
    if prop is None:
        raise NotFound(f"no property {name!r}")
    return prop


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


def _tables(store: _Reads) -> dict[str, ReferenceTableRecord]:
    return {t.name: t for t in store.reference_tables()}


def _labels(store: _Reads, prop: PropertyDef) -> list[str]:
    if prop.label_kind == "material":
        return [m.name for m in store.materials()]
    return [c.name for c in store.categories()]


def _answer(
    dist: PredictiveDistribution | None, base: PriorAnswer, **changes: object
) -> PriorAnswer:
    """``base`` with the numbers of ``dist`` (or ``no_data`` when there is none)."""
    if dist is None:
        return replace(base, no_data=True, **changes)  # type: ignore[arg-type]
    quantiles = tuple(zip(QUANTILES, dist.quantiles(QUANTILES), strict=True))
    return replace(
        base,
        no_data=False,
        mean=dist.mean(),
        std=dist.std(),
        log_mean=dist.log_mean(),
        log_std=dist.log_std(),
        quantiles=quantiles,
        distribution=dist,
        **changes,  # type: ignore[arg-type]
    )


# -- continuous evidence ------------------------------------------------------------------------


def _instances(
    rows: Iterable[ContinuousStat],
    exclude: Collection[str] = (),
    same: Mapping[str, str] | None = None,
) -> dict[str, InstanceStats]:
    """Per instance, its estimates from every source combined (log space, reference 0).

    Instances linked as the same object (``same``: id to its group's key) count as one, under
    the group's key."""
    out: dict[str, InstanceStats] = {}
    same = same or {}
    for r in rows:
        if r.n == 0 or r.object_id in exclude:
            continue
        stats = out.setdefault(same.get(r.object_id, r.object_id), InstanceStats(c=0.0))
        stats.n += r.n
        stats.W += r.w
        stats.S += r.s
    return out


def _grid(instances: Mapping[str, InstanceStats]) -> CategoryGrid:
    keys = sorted(instances)
    return CategoryGrid.from_instances(
        0.0, [instances[k].y for k in keys], [instances[k].v for k in keys]
    )


def _robust(
    instances: Mapping[str, InstanceStats],
) -> tuple[PredictiveDistribution, list[tuple[Hashable, str]]]:
    """The robust predictive of a new instance from these instances (keyed by object id)."""
    keys = sorted(instances)
    return robust_predictive(_grid(instances), [(instances[k].y, instances[k].v, k) for k in keys])


def _notes(rows: Iterable[ContinuousStat]) -> tuple[str, ...]:
    notes = set()
    for r in rows:
        if r.floored > 0:
            notes.add("a std below 0.1 % of the value (or 0) was raised to 0.1 %")
        if r.assumed > 0:
            notes.add("an estimate without a std was taken with a relative std of 25 %")
    return tuple(sorted(notes))


def setup_biases(rows: Iterable[ContinuousStat]) -> tuple[SetupBias, ...]:
    """Each setup's bias against the other setups, over the instances both measured.

    For setup ``s`` and instance ``j`` measured by ``s`` and by others: ``d_j = y_sj - y_oj``
    (log values, each the precision-weighted mean of its estimates) with variance
    ``v_sj + v_oj``; the bias is their precision-weighted mean (a fixed-effect estimate).
    """
    per: dict[str, dict[str, list[float]]] = defaultdict(lambda: defaultdict(lambda: [0.0, 0.0]))
    for r in rows:
        if r.n > 0:
            sums = per[r.object_id][r.setup_id]
            sums[0] += r.w
            sums[1] += r.s
    shared: dict[str, list[tuple[float, float]]] = defaultdict(list)
    for by_setup in per.values():
        if len(by_setup) < 2:
            continue
        total_w = sum(w for w, _ in by_setup.values())
        total_s = sum(s for _, s in by_setup.values())
        for setup, (w, s) in by_setup.items():
            ow, os_ = total_w - w, total_s - s
            shared[setup].append((s / w - os_ / ow, 1.0 / w + 1.0 / ow))
    out = []
    for setup in sorted(shared):
        pairs = shared[setup]
        precision = sum(1.0 / v for _, v in pairs)
        bias = sum(d / v for d, v in pairs) / precision
        out.append(SetupBias(setup, bias, math.exp(bias), math.sqrt(1.0 / precision), len(pairs)))
    return tuple(out)


@dataclass
class _Pool:
    """The evidence of one group of categories (a category and all below it)."""

    rows: list[ContinuousStat]
    instances: dict[str, InstanceStats]


def _pool(
    store: _Reads,
    prop: PropertyDef,
    element: str,
    categories: Sequence[str] | None,
    exclude: Collection[str] = (),
) -> _Pool:
    rows = store.continuous_stats(prop.name, element=element, categories=categories)
    return _Pool(rows, _instances(rows, exclude, store.same_object()))


def _continuous_prior(
    store: _Reads,
    category: str | None,
    prop: PropertyDef,
    element: str,
    exclude: Collection[str] = (),
    tree: _Tree | None = None,
) -> PriorAnswer:
    """The prior of a new instance of ``category`` (None: of any instance), without ``exclude``."""
    tree = tree or _Tree(store.categories())
    names = tree.below([category]) if category is not None else None
    pool = _pool(store, prop, element, names, exclude)
    base = PriorAnswer(
        category or "(every category)",
        prop.name,
        element,
        "lognormal-mixture",
        prop.unit,
        len(pool.instances),
        sum(s.n for s in pool.instances.values()),
        True,
        sources=tuple(sorted({r.source for r in pool.rows if r.n > 0})),
        notes=_notes(pool.rows),
        updated=max((r.updated for r in pool.rows if r.updated), default=None),
        setup_biases=setup_biases(r for r in pool.rows if r.object_id not in exclude),
    )
    if pool.instances:
        parents = tree.above([category]) if category is not None else []
        if len(pool.instances) < PARTIAL_POOLING_MAX_K and parents:
            parent = _pool(store, prop, element, tree.below(parents), exclude)
            if len(parent.instances) > len(pool.instances):
                dist = with_parent(_grid(pool.instances), _grid(parent.instances))
                note = f"the spread is partly borrowed from {', '.join(parents)}"
                return _answer(dist, base, notes=(*base.notes, note))
        dist, flagged = _robust(pool.instances)
        return _answer(dist, base, flagged=tuple((str(k), r) for k, r in flagged))
    if category is None:
        return base
    if prop.name in MIXED_BY_MATERIAL:
        mixture = _material_mixture(store, category, prop, element, exclude)
        if mixture is not None:
            return mixture

    def root() -> _Pool:
        return _pool(store, prop, element, None, exclude)  # read once: _Reads keeps it

    level = [category]
    while True:
        level = tree.above(level)
        if not level:
            break
        upper = _pool(store, prop, element, tree.below(level), exclude)
        if upper.instances:
            return _borrowed(
                store,
                tree,
                base,
                upper,
                root,
                level,
                f"no instance of {category} has a {prop.name}: this is the prior of a new kind"
                f" of {', '.join(level)}",
            )
    everything = root()
    if not everything.instances:
        return base
    return _borrowed(
        store,
        tree,
        base,
        everything,
        root,
        (),
        f"no instance of {category} or its ancestors has a {prop.name}:"
        " this is the prior of a new kind of object",
    )


def _instance_categories(store: _Reads, keys: Iterable[str]) -> dict[str, str]:
    """The category of each instance (``""`` for none), in one read."""
    ordered = sorted(keys)
    return {
        key: (obj.category if obj is not None else None) or ""
        for key, obj in zip(ordered, store.get_object_instances(ordered), strict=True)
    }


def _category_grids(
    instances: Mapping[str, InstanceStats], categories: Mapping[str, str]
) -> tuple[dict[str, CategoryGrid], list[tuple[str, str]]]:
    """``instances`` grouped by their category, each group's grid without the outliers its own
    prior's robust screen flags, and those flags."""
    groups: dict[str, dict[str, InstanceStats]] = defaultdict(dict)
    for key in sorted(instances):
        groups[categories[key]][key] = instances[key]
    grids: dict[str, CategoryGrid] = {}
    flagged: list[tuple[str, str]] = []
    for name in sorted(groups):
        _, outliers = _robust(groups[name])
        flagged.extend((str(k), r) for k, r in outliers)
        out = {str(k) for k, _ in outliers}
        grids[name] = _grid({k: s for k, s in groups[name].items() if k not in out})
    return grids, flagged


def _borrowed(
    store: _Reads,
    tree: _Tree,
    base: PriorAnswer,
    pool: _Pool,
    root: Callable[[], _Pool],
    level: Sequence[str],
    note: str,
) -> PriorAnswer:
    """``base`` answered for a category without data from ``pool``, the instances of the
    ancestors ``level`` (every category when empty) and of the categories below them.

    The instances are taken by category. When they are all of the ancestors themselves, a new
    kind of them is like them: the answer is the ancestors' own prior. Otherwise it is
    :func:`new_category_predictive` of those categories, the other categories with data
    (``root()``'s, in families of one parent set) informing both spreads: it carries the spread
    between categories, not only between their instances.
    """
    categories = _instance_categories(store, pool.instances)
    siblings, flagged = _category_grids(pool.instances, categories)
    if len(siblings) == 1 and next(iter(siblings)) in level:
        dist, outliers = _robust(pool.instances)
        flagged = [(str(k), r) for k, r in outliers]
    else:
        everything = root().instances
        categories.update(_instance_categories(store, everything.keys() - categories.keys()))
        elsewhere = {k: v for k, v in everything.items() if categories[k] not in siblings}
        families: dict[tuple[str, ...], list[CategoryGrid]] = defaultdict(list)
        for name, grid in _category_grids(elsewhere, categories)[0].items():
            families[tree.parents.get(name, ())].append(grid)
        dist = new_category_predictive(list(siblings.values()), list(families.values()))
        note += f" (the spread between its {len(siblings)} categories with data, and within them)"
    return _answer(
        dist,
        base,
        instance_count=len(pool.instances),
        measurement_count=sum(s.n for s in pool.instances.values()),
        sources=tuple(sorted({r.source for r in pool.rows if r.n > 0})),
        flagged=tuple(flagged),
        based_on=", ".join(level) if level else "(every category)",
        notes=(*_notes(pool.rows), note),
    )


# -- materials ------------------------------------------------------------------------------


def _lognormal_from_moments(mean: float, std: float) -> tuple[float, float]:
    """The log-space (mu, sigma) of the log-normal with this mean and std."""
    sigma2 = math.log1p((std / mean) ** 2)
    return math.log(mean) - 0.5 * sigma2, math.sqrt(sigma2)


def _hard_materials(store: _Reads) -> dict[str, dict[str, float]]:
    """Per instance with ground-truth material labels: each label's share (summing to 1)."""
    return {
        oid: {label: n / sum(by_label.values()) for label, n in by_label.items()}
        for oid, by_label in hard_label_counts(store.label_stats("material")).items()
    }


def _materials_below(store: _Reads, material: str) -> set[str]:
    """The material and every material below it (metal: steel, aluminium)."""
    return material_kinds(store.materials(), material)


def material_kinds(materials: Iterable[MaterialRecord], material: str) -> set[str]:
    """``material`` and every material below it in ``materials`` (metal: steel, aluminium)."""
    children: dict[str, list[str]] = defaultdict(list)
    for m in materials:
        if m.parent:
            children[m.parent].append(m.name)
    found: set[str] = set()
    todo = [material]
    while todo:
        name = todo.pop()
        if name not in found:
            found.add(name)
            todo.extend(children.get(name, ()))
    return found


def material_prior(
    store: GraphStore,
    material: str,
    property_name: str,
    setup: str | None = None,
) -> PriorAnswer:
    """The distribution of a property (density, elasticity, ...) over instances of a material.

    Instances count when their material is known from ground-truth labels (mostly this
    material or one below it: steel counts for metal). With a reference table entry (mean
    ``m``, std ``s`` in natural units, weight ``w``), the prior is the log-normal of those
    moments; instances move its location as in a normal model with known spread:
    ``tau0^2 = sigma0^2 w / (w + 1)`` between instances and a location prior
    ``N(mu0, sigma0^2 / (w + 1))``, so that with no instance the answer is the table's own
    distribution. Without one, the random-effects model of the instances. ``setup`` keeps only
    that setup's estimates (elasticity is on a per-gripper scale); NotFound if there is no
    such setup.
    """
    if setup is not None and store.get_setups([setup]) == [None]:
        raise NotFound(f"no setup {setup!r}")
    return _material_prior(_Reads(store), material, property_name, setup)


def _material_prior(
    store: _Reads,
    material: str,
    property_name: str,
    setup: str | None = None,
) -> PriorAnswer:
    prop = _property(store, property_name)
    if prop.kind != "continuous" or not prop.positive:
        raise DocumentError(
            [FieldError("property", f"{prop.name} is not a positive continuous property")]
        )
    if material not in {m.name for m in store.materials()}:
        raise NotFound(f"no material {material!r}")
    element = _element(prop, None)
    kinds = _materials_below(store, material)
    shares = _hard_materials(store)
    ids = sorted(oid for oid, by in shares.items() if sum(by.get(k, 0.0) for k in kinds) > 0.5)
    rows = [
        r
        for r in store.continuous_stats(prop.name, element=element, object_ids=ids)
        if setup is None or r.setup_id == setup
    ]
    instances = _instances(rows, same=store.same_object())
    table = _tables(store).get(MATERIAL_TABLES.get(prop.name, ""))
    entry = table.body.get("values", {}).get(material) if table is not None else None
    sources = tuple(sorted({r.source for r in rows if r.n > 0}))
    base = PriorAnswer(
        material,
        prop.name,
        element,
        "lognormal-mixture",
        prop.unit,
        len(instances),
        sum(s.n for s in instances.values()),
        True,
        sources=sources,
        notes=_notes(rows),
        updated=max((r.updated for r in rows if r.updated), default=None),
        setup_biases=setup_biases(rows),
    )
    flagged: list[tuple[Hashable, str]] = []
    if len(instances) >= 3:
        _, flagged = _robust(instances)
        for key, _ in flagged:
            instances.pop(str(key), None)
    if table is not None and isinstance(entry, Mapping):
        mu0, sigma0 = _lognormal_from_moments(float(entry["mean"]), float(entry["std"]))
        w = table.weight
        tau2 = sigma0**2 * w / (w + 1.0)
        precision = (w + 1.0) / sigma0**2
        weighted = mu0 * precision
        for stats in instances.values():
            precision += 1.0 / (stats.v + tau2)
            weighted += stats.y / (stats.v + tau2)
        location = weighted / precision
        dist = PredictiveDistribution([1.0], [location], [math.sqrt(tau2 + 1.0 / precision)])
        updated = max(filter(None, (base.updated, table.created)))
        return _answer(
            dist,
            base,
            sources=(*sources, f"table {table.name}: {table.source} (weight {w:g})"),
            updated=updated,
            flagged=tuple((str(k), r) for k, r in flagged),
        )
    if not instances:
        return base
    robust, _ = _robust(instances) if len(instances) >= 3 else (None, [])
    dist = robust if robust is not None else _robust(instances)[0]
    return _answer(dist, base, flagged=tuple((str(k), r) for k, r in flagged))


def _material_mixture(
    store: _Reads,
    category: str,
    prop: PropertyDef,
    element: str,
    exclude: Collection[str],
) -> PriorAnswer | None:
    """A category's prior of a material-determined property (density) with no own data:
    ``sum_m P(m | category) p(property | m)`` over the materials with a prior of it."""
    try:
        materials = _categorical_prior(store, category, "material", exclude=exclude)
    except NotFound:  # fewer than two materials known: nothing to mix
        return None
    if materials.no_data:
        return None
    weights: list[float] = []
    means: list[float] = []
    sds: list[float] = []
    used: list[str] = []
    mass = 0.0
    sources: set[str] = set(materials.sources)
    for label in materials.probabilities:
        if label.p <= 0.0:
            continue
        per = _material_prior(store, label.label, prop.name)
        if per.no_data or per.distribution is None:
            continue
        dist = per.distribution
        weights.extend((label.p * dist.weights).tolist())
        means.extend(dist.means.tolist())
        sds.extend(dist.sds.tolist())
        used.append(label.label)
        mass += label.p
        sources.update(per.sources)
    if not used:
        return None
    note = (
        f"no instance of {category} has a {prop.name}: the mixture of its materials' {prop.name}"
        f" weighted by P(material | {category}); the materials with a prior of it carry"
        f" {mass:.1%} of the probability"
    )
    base = PriorAnswer(
        category,
        prop.name,
        element,
        "lognormal-mixture",
        prop.unit,
        0,
        0,
        True,
        sources=tuple(sorted(sources)),
        notes=(note,),
        updated=materials.updated,
        based_on=f"P(material | {category})",
    )
    return _answer(PredictiveDistribution(weights, means, sds), base)


# -- categorical ----------------------------------------------------------------------------


def _dirichlet(
    labels: Sequence[str],
    rows: Iterable[LabelStat],
    exclude: Collection[str] = (),
    same: Mapping[str, str] | None = None,
) -> tuple[DirichletPrior, set[str], int]:
    """The Dirichlet of these rows: each instance's hard labels count 1 in all (split among
    them); classifier outputs of instances without a hard label are soft evidence. Instances
    linked as the same object (``same``) count as one."""
    prior = DirichletPrior(list(labels))
    same = same or {}
    by_object: dict[str, list[LabelStat]] = defaultdict(list)
    for row in rows:
        if not row.empty and row.object_id not in exclude:
            by_object[same.get(row.object_id, row.object_id)].append(row)
    count = 0
    for oid in sorted(by_object):
        object_rows = by_object[oid]
        hard: dict[str, int] = defaultdict(int)
        for by_label in hard_label_counts(object_rows).values():
            for label, n in by_label.items():
                hard[label] += n
        count += sum(sum(row.hard.values()) + row.n for row in object_rows)
        if hard:
            total = sum(hard.values())
            for label in sorted(hard):
                prior.add_hard(label, hard[label] / total)
            continue
        for row in object_rows:
            if row.n:
                mean = {label: t / row.n for label, t in row.total.items()}
                prior.add_soft(row.source, oid, mean, times=row.n)
    return prior, set(by_object), count


def _table_base(
    store: _Reads, category: str, prop: PropertyDef, labels: Sequence[str]
) -> tuple[npt.NDArray[np.float64] | None, ReferenceTableRecord | None]:
    """The reference table's pseudo-counts for this category (weight times its column)."""
    if prop.label_kind != "material":
        return None, None
    table = _tables(store).get(MATERIAL_GIVEN_CATEGORY_TABLE)
    column = table.body.get("values", {}).get(category) if table is not None else None
    if table is None or not isinstance(column, Mapping):
        return None, None
    base = np.array([float(column.get(label, 0.0)) for label in labels]) * table.weight
    return base, table


def categorical_prior(
    store: GraphStore, category: str, property_name: str, exclude: Collection[str] = ()
) -> PriorAnswer:
    """A category's distribution over the labels of a categorical property."""
    return _categorical_prior(_Reads(store), category, property_name, exclude)


def _categorical_prior(
    store: _Reads, category: str, property_name: str, exclude: Collection[str] = ()
) -> PriorAnswer:
    prop = _property(store, property_name)
    tree = _Tree(store.categories())
    if category not in tree.parents:
        raise NotFound(f"no category {category!r}")
    labels = sorted(set(_labels(store, prop)))
    if len(labels) < 2:
        raise NotFound(f"{prop.name} has fewer than two known labels")
    rows = store.label_stats(prop.name, categories=tree.below([category]))
    prior, instances, count = _dirichlet(labels, rows, exclude, store.same_object())
    base, table = _table_base(store, category, prop, labels)
    sources = {r.source for r in rows if not r.empty and r.object_id not in exclude}
    updated = max((r.updated for r in rows if r.updated), default=None)
    alpha = prior.alpha()
    if base is not None and table is not None:
        alpha = alpha - prior.alpha0 + base
        sources.add(f"table {table.name}: {table.source} (weight {table.weight:g})")
        updated = max(filter(None, (updated, table.created)))
    elif not instances:
        return PriorAnswer(category, prop.name, None, "dirichlet", "", 0, 0, True, updated=updated)
    return PriorAnswer(
        category,
        prop.name,
        None,
        "dirichlet",
        "",
        len(instances),
        count,
        False,
        probabilities=_label_intervals(labels, alpha),
        sources=tuple(sorted(sources)),
        updated=updated,
        alpha=tuple(float(a) for a in alpha),
    )


def _label_intervals(
    labels: Sequence[str], alpha: npt.NDArray[np.float64]
) -> tuple[LabelProbability, ...]:
    """Posterior means and 90 % equal-tailed intervals (Beta marginals) of a Dirichlet."""
    from scipy import stats

    total = float(alpha.sum())
    inner = (alpha > 0.0) & (total > alpha)
    # one vectorised call: per label it was 0.6 ms, most of a belief's time
    lows, highs = np.ones(len(alpha)), np.ones(len(alpha))
    if inner.any():
        a = alpha[inner]
        lows[inner], highs[inner] = stats.beta.ppf([[0.05], [0.95]], a, total - a)
    out = []
    for i, (label, a) in enumerate(zip(labels, alpha, strict=True)):
        if a <= 0.0:
            out.append(LabelProbability(label, 0.0, 0.0, 0.0))
            continue
        out.append(LabelProbability(label, float(a / total), float(lows[i]), float(highs[i])))
    return tuple(out)


def floored_category_prior(
    store: _Reads, category: str, prop_name: str, exclude: Collection[str]
) -> PriorAnswer:
    """A category's proportions of a categorical property without the instances ``exclude``,
    as an instance's prior, with every label the category's table leaves at 0 given a start
    that the instance's own readings can raise:

    - a label below one the table covers (cardboard under paper) shares that label's
      proportion: the nearest covered ancestor's share is split equally between it and the
      labels at 0 below it (a table that says "paper" says nothing of which paper);
    - any other label at 0 is raised to ``TABLE_FLOOR`` of the total, and so is a share split
      below it.
    """
    prior = _categorical_prior(store, category, prop_name, exclude=exclude)
    alpha = np.asarray(prior.alpha, dtype=np.float64)
    if not len(alpha) or not (alpha <= 0.0).any():
        return prior
    labels = [p.label for p in prior.probabilities]
    shared = _shared_with_children(alpha, _inherits(store, _property(store, prop_name), labels))
    # the floor also holds for a share split below it (a parent at the table's own floor)
    raised = (shared != alpha) | (alpha <= 0.0)
    alpha = np.where(raised, np.maximum(shared, TABLE_FLOOR * alpha.sum()), alpha)
    return replace(
        prior,
        alpha=tuple(float(a) for a in alpha),
        probabilities=_label_intervals(labels, alpha),
    )


def _shared_with_children(alpha: FloatArray, above: FloatArray) -> FloatArray:
    """``alpha`` with each covered label's share split equally between it and the uncovered
    labels (alpha 0) whose nearest covered ancestor it is; ``above[j, i]`` is 1 when ``i`` is
    ``j`` or above it (``_inherits``). The total is kept."""
    covered = alpha > 0.0
    depth = above.sum(axis=1)
    heirs: dict[int, list[int]] = {}
    for j in np.flatnonzero(~covered):
        ancestors = [int(i) for i in np.flatnonzero(above[j]) if i != j and covered[i]]
        if ancestors:
            heirs.setdefault(max(ancestors, key=lambda i: depth[i]), []).append(int(j))
    out = alpha.copy()
    for i, children in heirs.items():
        share = alpha[i] / (1 + len(children))
        out[i] = share
        out[children] = share
    return out


def label_prior(
    store: _Reads, object_id: str, category: str | None, prop: PropertyDef
) -> PriorAnswer:
    """The prior of an instance's categorical property before its own evidence: its
    category's proportions without it (a label at 0 there given a start,
    ``floored_category_prior``), or, of no category, every instance's but its own."""
    group = store.group(object_id)
    if category is not None:
        return floored_category_prior(store, category, prop.name, group)
    labels = sorted(set(_labels(store, prop)))
    rows = store.label_stats(prop.name)
    dirichlet, instances, count = _dirichlet(labels, rows, group, store.same_object())
    return PriorAnswer(
        "(every category)",
        prop.name,
        None,
        "dirichlet",
        "",
        len(instances),
        count,
        not instances,
        probabilities=_label_intervals(labels, dirichlet.alpha()) if instances else (),
        alpha=tuple(float(a) for a in dirichlet.alpha()) if instances else (),
    )


def _categorical_belief(
    store: _Reads, object_id: str, category: str | None, prop: PropertyDef
) -> PriorAnswer:
    """An instance's label distribution: its category's proportions (without it) updated with
    its own evidence. A ground-truth label settles it, and so does, for the category, the
    object's stated category; every classifier output counts as one independent observation
    (``readings_likelihood``)."""
    labels = sorted(set(_labels(store, prop)))
    group = store.group(object_id)
    own = [r for r in store.label_stats(prop.name, object_ids=group) if not r.empty]
    prior = label_prior(store, object_id, category, prop)
    count = sum(sum(r.hard.values()) + r.n for r in own)
    answer = replace(
        prior,
        category=category or "(every category)",
        measurement_count=count,
        sources=tuple(sorted({r.source for r in own} | set(prior.sources))),
        updated=max(filter(None, [prior.updated, *(r.updated for r in own)]), default=None),
    )
    hard: dict[str, int] = defaultdict(int)
    for r in own:
        for label, n in r.hard.items():
            hard[label] += n
    if hard:
        total = sum(hard.values())
        probs = tuple(
            LabelProbability(label, hard.get(label, 0) / total, *(2 * [hard.get(label, 0) / total]))
            for label in labels
        )
        return replace(
            answer, no_data=False, probabilities=probs, notes=("a ground-truth label",), alpha=()
        )
    if prop.label_kind != "material" and category in labels:
        probs = tuple(
            LabelProbability(label, *(3 * [1.0 if label == category else 0.0])) for label in labels
        )
        return replace(
            answer,
            no_data=False,
            probabilities=probs,
            notes=(f"the object's stated category: {category}",),
            alpha=(),
        )
    if prior.no_data:
        if not own:
            return answer
        alpha = np.full(len(labels), DirichletPrior(list(labels)).alpha0)
    else:
        if not own:
            return replace(answer, no_data=False)
        alpha = np.array(prior.alpha)
    likelihood, trust = readings_likelihood(store, prop, labels, group)
    answer = replace(answer, notes=tuple(trust[s].note() for s in sorted(trust)))
    rng = np.random.default_rng(0)
    positive = alpha > 0
    draws = np.zeros((BELIEF_DRAWS, len(labels)))
    draws[:, positive] = rng.dirichlet(alpha[positive], size=BELIEF_DRAWS)
    post = draws * likelihood
    post /= post.sum(axis=1, keepdims=True)
    point = (alpha / alpha.sum()) * likelihood
    point /= point.sum()
    lo, hi = np.quantile(post, [0.05, 0.95], axis=0)
    probs = tuple(
        LabelProbability(label, float(point[i]), float(lo[i]), float(hi[i]))
        for i, label in enumerate(labels)
    )
    return replace(answer, no_data=False, probabilities=probs, alpha=())


def readings_likelihood(
    store: _Reads, prop: PropertyDef, labels: Sequence[str], group: Sequence[str]
) -> tuple[FloatArray, dict[str, reliability.SourceReliability]]:
    """The likelihood of each label given every classifier output on the instances of
    ``group`` (scaled to a maximum of 1), and the trust of each source behind it.

    The outputs are independent given the label: each enters as ``(1 - e) p + e / L`` with its
    source's error rate ``e`` (``ipalm.priors.reliability``), so two looks that agree count
    twice, and no single output sets a label to 0. An output on a label is also one on every
    label below it (``p_j`` plus the output on ``j``'s ancestors): a classifier that says
    plastic says nothing of which plastic."""
    readings = store.label_readings(prop, group)
    trust = _reliabilities(store, prop, labels, group, {r.source for r in readings})
    below = _inherits(store, prop, labels)
    log_likelihood = np.zeros(len(labels))
    for r in readings:
        vec = r.vector(labels)
        if vec is not None:
            log_likelihood += np.log(reliability.likelihood(below @ vec, trust[r.source].error))
    out: FloatArray = np.exp(log_likelihood - log_likelihood.max())
    return out, trust


def _inherits(store: _Reads, prop: PropertyDef, labels: Sequence[str]) -> FloatArray:
    """``A[j, i] = 1`` when label ``i`` is ``j`` or above it (a material's parent, a
    category's is-a ancestors): ``A @ p`` gives each label its own output and its ancestors'."""
    index = {label: i for i, label in enumerate(labels)}
    parents: dict[str, Sequence[str]]
    if prop.label_kind == "material":
        parents = {m.name: (m.parent,) if m.parent else () for m in store.materials()}
    else:
        parents = {c.name: c.parents for c in store.categories()}
    out = np.eye(len(labels))
    for label, j in index.items():
        seen: set[str] = set()
        todo = list(parents.get(label, ()))
        while todo:
            up = todo.pop()
            if up in seen:
                continue
            seen.add(up)
            if up in index:
                out[j, index[up]] = 1.0
            todo.extend(parents.get(up, ()))
    return out


def _reliabilities(
    store: _Reads,
    prop: PropertyDef,
    labels: Sequence[str],
    group: Collection[str],
    sources: Collection[str],
) -> dict[str, reliability.SourceReliability]:
    """The error rates of ``sources`` on the objects of known label outside ``group``: their
    ground-truth labels, and for the category, their stated categories."""
    if not sources:
        return {}
    rows = store.label_stats(prop.name)
    known: dict[str, dict[str, float]] = {
        oid: {label: n / sum(counts.values()) for label, n in counts.items()}
        for oid, counts in hard_label_counts(rows).items()
    }
    if prop.label_kind != "material":
        ids = sorted({r.object_id for r in rows if r.n and r.source in sources} - known.keys())
        for oid, obj in zip(ids, store.get_object_instances(ids), strict=True):
            if obj is not None and obj.category is not None and obj.category in labels:
                known[oid] = {obj.category: 1.0}
    for oid in group:
        known.pop(oid, None)
    default = reliability.DEFAULT_ERROR.get(prop.label_kind or "category", 0.5)
    return reliability.reliabilities(rows, known, labels, sources, default)


# -- the public lookups ---------------------------------------------------------------------


def category_prior(
    store: GraphStore,
    category: str,
    property_name: str,
    element: str | None = None,
    exclude: Collection[str] = (),
) -> PriorAnswer:
    """The prior of ``property_name`` for a new instance of ``category``.

    ``exclude`` names object instances whose evidence is left out (a leave-one-out prior).
    NotFound for an unknown category or property; DocumentError for a missing or unknown
    element of a multi-element property (``size``). A category with no data answers from its
    ancestors (``based_on``) or with ``no_data`` and no numbers.
    """
    return _category_prior(_Reads(store), category, property_name, element, exclude)


def _category_prior(
    store: _Reads,
    category: str,
    property_name: str,
    element: str | None = None,
    exclude: Collection[str] = (),
) -> PriorAnswer:
    prop = _property(store, property_name)
    if prop.kind == "categorical":
        return _categorical_prior(store, category, prop.name, exclude)
    if not prop.positive:
        raise DocumentError(
            [FieldError("property", f"{prop.name} is not a positive quantity: no prior")]
        )
    tree = _Tree(store.categories())
    if category not in tree.parents:
        raise NotFound(f"no category {category!r}")
    return _continuous_prior(
        store, category, prop, _element(prop, element), exclude=exclude, tree=tree
    )


def instance_belief(
    store: GraphStore, object_id: str, property_name: str, element: str | None = None
) -> PriorAnswer:
    """What is believed about one instance's property.

    Continuous: its category's robust prior, computed without the instance itself, updated with
    the instance's own estimates (a conjugate update of each mixture component in log space).
    Categorical: its category's proportions updated with its own labels. An instance of
    unknown category starts from the prior of every instance (the root). NotFound for an
    unknown object or property.
    """
    return _instance_belief(_Reads(store), object_id, property_name, element)


def _instance_belief(
    store: _Reads, object_id: str, property_name: str, element: str | None = None
) -> PriorAnswer:
    (obj,) = store.get_object_instances([object_id])
    if obj is None:
        raise NotFound(f"no object instance {object_id!r}")
    prop = _property(store, property_name)
    if prop.kind == "categorical":
        return _categorical_belief(store, object_id, obj.category, prop)
    if not prop.positive:
        raise DocumentError(
            [FieldError("property", f"{prop.name} is not a positive quantity: no belief")]
        )
    element = _element(prop, element)
    group = store.group(object_id)
    prior = _continuous_prior(store, obj.category, prop, element, exclude=group)
    own_rows = store.continuous_stats(prop.name, element=element, object_ids=group)
    own = _instances(own_rows, same={x: object_id for x in group}).get(object_id)
    answer = replace(
        prior,
        measurement_count=own.n if own else 0,
        sources=tuple(sorted(set(prior.sources) | {r.source for r in own_rows if r.n > 0})),
        notes=tuple(sorted(set(prior.notes) | set(_notes(own_rows)))),
        updated=max(filter(None, [prior.updated, *(r.updated for r in own_rows)]), default=None),
    )
    components: tuple[npt.NDArray[np.float64], ...] | None = None
    if prior.distribution is not None:
        d = prior.distribution
        components = (d.weights, d.means, d.sds)
    if own is not None and own.n > 0:
        x, v = own.y, own.v
        if components is None:
            components = (np.ones(1), np.array([x]), np.array([math.sqrt(v)]))
        else:
            w, mu, sd = components
            components = condition(w, mu, sd, x, v)
    if components is None:
        return replace(answer, no_data=True, distribution=None)
    return _answer(PredictiveDistribution(*components), answer)


def condition(
    w: npt.NDArray[np.float64],
    mu: npt.NDArray[np.float64],
    sd: npt.NDArray[np.float64],
    x: float,
    v: float,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """A mixture of normals (weights, means, sds; log space) conditioned on a reading ``x`` of
    variance ``v``: each component's normal posterior, reweighted by its evidence."""
    var = sd**2
    post_var = 1.0 / (1.0 / var + 1.0 / v)
    post_mean = post_var * (mu / var + x / v)
    log_w = np.log(w) - 0.5 * np.log(var + v) - 0.5 * (x - mu) ** 2 / (var + v)
    return np.exp(log_w - log_w.max()), post_mean, np.sqrt(post_var)


def prior_updated(store: GraphStore, category: str | None, property_name: str) -> datetime | None:
    """When the evidence behind a category's prior of a property last changed (None: never).

    Cheap (no model is fitted): what a client checks before it trusts a cached prior.
    """
    return _prior_updated(_Reads(store), category, property_name)


def _prior_updated(store: _Reads, category: str | None, property_name: str) -> datetime | None:
    prop = _property(store, property_name)
    tree = _Tree(store.categories())
    if category is not None and category not in tree.parents:
        raise NotFound(f"no category {category!r}")
    names = tree.below([category]) if category is not None else None
    rows: Sequence[ContinuousStat | LabelStat]
    if prop.kind == "categorical":
        rows = store.label_stats(prop.name, categories=names)
    else:
        rows = store.continuous_stats(prop.name, categories=names)
    return max((r.updated for r in rows if r.updated), default=None)
