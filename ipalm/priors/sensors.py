"""Sensor models: what a source's reading says about a property (``docs/exploration.md``).

A model belongs to an *action*: a setup with one of its methods (its algorithms merged), for one
property.

- **Categorical**: a confusion matrix ``M[i, j] = P(reported label i | true label j)`` over the
  property's labels, each column the mean of a Dirichlet ``alpha_j = w_j base_j + counts_j``.
  ``counts_j`` are the action's expected counts on the objects whose label is known (ground
  truth, or for the category the stated category): an object of known label ``j`` (shares
  ``t``) adds ``t_j`` times the sum of its probability vectors. ``base_j`` is the CTU lab's
  measured column (``data/ctu_sensor_models.json``, weight ``CTU_WEIGHT``) for the 2022
  methods (``mat-vision``, ``mat-sound``, ``cat-vision``) on the labels it covers, else the
  default column of ``ipalm.priors.reliability`` (right with probability ``1 - e``, else
  uniform: ``(1 - e) delta_ij + e / L``, weight ``reliability.PRIOR_OBJECTS``).
- **Continuous**: the reading's noise in the log domain (its relative std): the median of
  the estimates' reported stds, checked against the instances other sources measured too (the
  spread of the differences, the setup bias the priors estimate removed); the larger of the
  two is used. The CTU density and elasticity errors (223 kg/m^3, 10 kPa) seed the 2022
  methods as absolute stds; with no estimate, ``DEFAULT_REL_STD``.
"""

from __future__ import annotations

import functools
import json
import math
from collections import defaultdict
from collections.abc import Collection, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from ipalm.graph.errors import DocumentError, FieldError, NotFound
from ipalm.graph.evidence import (
    DEFAULT_REL_STD,
    MIN_REL_STD,
    ContinuousStat,
    LabelStat,
    hard_label_counts,
)
from ipalm.graph.model import PropertyDef
from ipalm.priors import reliability
from ipalm.priors.lookup import _property, _Reads, setup_biases

FloatArray = npt.NDArray[np.float64]

CTU_FILE = Path(__file__).with_name("data") / "ctu_sensor_models.json"
#: Pseudo-objects per true label of a CTU-measured column (the lab's matrices rest on dozens of
#: trials per label; 10 lets a handful of ipalm's own labelled objects move them).
CTU_WEIGHT = 10.0
#: Fewer labelled objects than this and the model says that it rests mostly on its seed.
SCARCE_OBJECTS = 5
#: Units of the CTU continuous errors, as factors to the canonical SI unit.
CTU_UNITS = {"kg.m^{-3}": 1.0, "kPa": 1000.0}
#: The property each CTU action reads (its continuous actions also classify material).
CTU_PROPERTY = {
    "mat-vision": "material",
    "mat-sound": "material",
    "cat-vision": "category",
    "density": "density",
    "elasticity": "elasticity",
}


@dataclass(frozen=True)
class CtuAction:
    """One of the CTU lab's measured actions: its labels, confusion matrix and error."""

    name: str
    target: str
    kind: str
    labels: tuple[str, ...]
    confusion: FloatArray
    error: float | None
    unit: str


@functools.cache
def ctu_actions() -> dict[str, CtuAction]:
    """The CTU lab's measured actions (``data/ctu_sensor_models.json``), errors in SI units."""
    data: dict[str, Any] = json.loads(CTU_FILE.read_text())
    out = {}
    for name, a in data["actions"].items():
        error = a["error"]
        factor = CTU_UNITS.get(a["units"], 1.0)
        out[name] = CtuAction(
            name,
            a["target"],
            a["type"],
            tuple(a["labels"]),
            np.array(a["cfm"], dtype=np.float64),
            float(error) * factor if error is not None else None,
            a["units"],
        )
    return out


@dataclass(frozen=True)
class ConfusionModel:
    """A categorical sensor model: ``matrix[i][j] = P(report labels[i] | true labels[j])``.

    ``source`` is ``ctu-measured`` (seeded by the CTU lab's matrix, then updated), ``graph``
    (the graph's labelled objects only, over the default) or ``default``; ``objects`` and
    ``estimates`` count the graph's evidence; ``ctu_labels`` the labels the CTU seed covers.
    """

    setup_id: str | None
    method: str
    property: str
    labels: tuple[str, ...]
    matrix: FloatArray
    source: str
    objects: int
    estimates: int
    ctu_labels: tuple[str, ...]
    notes: tuple[str, ...]

    def accuracy(self) -> float:
        """The mean of the diagonal (the probability of a right report, labels equally likely)."""
        return float(np.mean(np.diag(self.matrix)))


@dataclass(frozen=True)
class NoiseModel:
    """A continuous sensor model: the reading's log-domain sd (``rel_std``) or an absolute sd
    (``abs_std``, canonical unit: the CTU errors), with its setup bias and where it came from."""

    setup_id: str | None
    method: str
    property: str
    unit: str
    rel_std: float | None
    abs_std: float | None
    reported_rel_std: float | None
    checked_rel_std: float | None
    bias_factor: float | None
    source: str
    objects: int
    estimates: int
    notes: tuple[str, ...]

    def log_std_at(self, value: float) -> float:
        """The reading's sd in the log domain at ``value`` (an absolute sd divided by it)."""
        if self.rel_std is not None:
            return self.rel_std
        assert self.abs_std is not None
        return self.abs_std / value


SensorModel = ConfusionModel | NoiseModel


def method_of(source: str) -> str:
    """The method named in a source label (``setup S, method M[, algorithm A]``)."""
    return source.split("method ", 1)[-1].split(", algorithm ", 1)[0]


def property_labels(store: _Reads, prop: PropertyDef) -> list[str]:
    """The labels of a categorical property, sorted (as the beliefs order them)."""
    if prop.label_kind == "material":
        return sorted({m.name for m in store.materials()})
    return sorted({c.name for c in store.categories()})


def known_labels(
    store: _Reads, prop: PropertyDef, labels: Collection[str], rows: Sequence[LabelStat]
) -> dict[str, dict[str, float]]:
    """The objects whose label is known, with each label's share: ground-truth labels, and for
    the category, the stated category of the objects ``rows`` classified."""
    known = {
        oid: {label: n / sum(counts.values()) for label, n in counts.items()}
        for oid, counts in hard_label_counts(store.label_stats(prop.name)).items()
    }
    if prop.label_kind != "material":
        ids = sorted({r.object_id for r in rows if r.n} - known.keys())
        for oid, obj in zip(ids, store.get_object_instances(ids), strict=True):
            if obj is not None and obj.category is not None and obj.category in labels:
                known[oid] = {obj.category: 1.0}
    return known


def default_column(size: int, index: int, error: float) -> FloatArray:
    """The default sensor's column of a true label: right with ``1 - error``, else uniform."""
    col = np.full(size, error / size)
    col[index] += 1.0 - error
    return col


def confusion_model(
    store: _Reads,
    prop: PropertyDef,
    setup_id: str | None,
    method: str,
    rows: Sequence[LabelStat],
    exclude: Collection[str] = (),
) -> ConfusionModel:
    """The confusion model of ``method`` on ``setup_id`` (None: the CTU action alone) from its
    ``rows`` (this action's label statistics); ``exclude`` names objects left out."""
    labels = property_labels(store, prop)
    index = {label: i for i, label in enumerate(labels)}
    size = len(labels)
    default_error = reliability.DEFAULT_ERROR.get(prop.label_kind or "category", 0.5)
    weights = np.full(size, reliability.PRIOR_OBJECTS)
    base = np.stack([default_column(size, j, default_error) for j in range(size)], axis=1)
    ctu = ctu_actions().get(method)
    ctu_labels: tuple[str, ...] = ()
    notes: list[str] = []
    if ctu is not None and ctu.kind == "categorical" and CTU_PROPERTY.get(method) == prop.name:
        covered = [label for label in ctu.labels if label in index]
        ctu_labels = tuple(covered)
        rows_idx = [index[label] for label in ctu.labels if label in index]
        for j_ctu, label in enumerate(ctu.labels):
            if label not in index:
                continue
            col = np.zeros(size)
            col[rows_idx] = [
                ctu.confusion[i, j_ctu] for i, lab in enumerate(ctu.labels) if lab in index
            ]
            base[:, index[label]] = col / col.sum()
            weights[index[label]] = CTU_WEIGHT
        missing = sorted(set(labels) - set(covered))
        notes.append(
            f"seeded by the CTU lab's measured {method} matrix on {len(covered)} labels"
            f" ({', '.join(covered)}); the other {len(missing)} labels use the default"
            f" (error rate {default_error:.3f})"
        )
    known = known_labels(store, prop, labels, rows)
    counts = np.zeros((size, size))
    objects: set[str] = set()
    estimates = 0
    for r in rows:
        truth = known.get(r.object_id)
        if r.n == 0 or not truth or r.object_id in exclude:
            continue
        total = np.zeros(size)
        for label, v in r.total.items():
            if label in index:
                total[index[label]] = max(v, 0.0)
        if total.sum() <= 0.0:
            continue
        total *= r.n / total.sum()
        for label, share in truth.items():
            if label in index:
                counts[:, index[label]] += share * total
        objects.add(r.object_id)
        estimates += r.n
    alpha = base * weights + counts
    matrix = alpha / alpha.sum(axis=0)
    if ctu_labels:
        source = "ctu-measured"
    elif objects:
        source = "graph"
    else:
        source = "default"
    if objects:
        notes.append(
            f"updated with {estimates} estimate(s) of {len(objects)} object(s) of known label"
        )
    if len(objects) < SCARCE_OBJECTS:
        basis = "the CTU seed" if ctu_labels else f"the default (error rate {default_error:.3f})"
        notes.append(
            f"scarce data: {len(objects)} object(s) of known label (< {SCARCE_OBJECTS}):"
            f" the model rests mostly on {basis}"
        )
    return ConfusionModel(
        setup_id,
        method,
        prop.name,
        tuple(labels),
        matrix,
        source,
        len(objects),
        estimates,
        ctu_labels,
        tuple(notes),
    )


def noise_model(
    store: _Reads,
    prop: PropertyDef,
    setup_id: str | None,
    method: str,
    rows: Sequence[ContinuousStat],
    all_rows: Sequence[ContinuousStat],
) -> NoiseModel:
    """The noise model of ``method`` on ``setup_id`` from its ``rows``, checked against the
    other sources' estimates of the same instances in ``all_rows``."""
    mine = [r for r in rows if r.n > 0]
    reported = [r.n / r.w for r in mine if r.assumed == 0 and r.w > 0]
    reported_rel = math.sqrt(float(np.median(reported))) if reported else None
    sources = {r.source for r in mine}
    others: dict[str, list[float]] = defaultdict(lambda: [0.0, 0.0])
    for r in all_rows:
        if r.n > 0 and r.source not in sources:
            acc = others[r.object_id]
            acc[0] += r.w
            acc[1] += r.s
    diffs = []
    for r in mine:
        other = others.get(r.object_id)
        if other and other[0] > 0:
            diffs.append((r.s / r.w - other[1] / other[0], 1.0 / other[0], r.n))
    notes: list[str] = []
    checked = None
    if len(diffs) >= 2:
        d = np.array([x for x, _, _ in diffs])
        var = float(np.var(d, ddof=1)) - float(np.mean([v for _, v, _ in diffs]))
        # per-estimate variance: a row's mean of n estimates has variance sigma^2 / n
        n_mean = float(np.mean([n for _, _, n in diffs]))
        checked = math.sqrt(max(var, 0.0) * n_mean) if var > 0 else 0.0
        notes.append(
            f"checked against {len(diffs)} instance(s) other sources measured: the spread of"
            f" the differences (setup bias removed) gives a log-sd of {checked:.3g}"
        )
    bias = None
    if setup_id is not None:
        for b in setup_biases(all_rows):
            if b.setup_id == setup_id:
                bias = b.factor
                notes.append(
                    f"setup bias: reads x{b.factor:.3g} (log-sd {b.std:.2g}) against other setups"
                    f" on {b.instances} instance(s): reported, not corrected"
                )
    ctu = ctu_actions().get(method)
    candidates = [x for x in (reported_rel, checked) if x is not None]
    rel: float | None
    abs_std = None
    if candidates:
        rel = max(candidates)
        source = "graph"
        if rel < MIN_REL_STD:
            # no reading is exact: a perfect one would have an infinite gain
            notes.append(f"the log-sd {rel:.3g} is raised to the store's floor {MIN_REL_STD:g}")
            rel = MIN_REL_STD
        if reported_rel is not None and checked is not None and checked > reported_rel:
            notes.append("the spread against other sources exceeds the reported std: it is used")
    elif ctu is not None and ctu.error is not None and CTU_PROPERTY.get(method) == prop.name:
        rel = None
        abs_std = ctu.error
        source = "ctu-measured"
        notes.append(f"the CTU lab's measured {method} error: {ctu.error:g} {prop.unit}")
    else:
        rel = DEFAULT_REL_STD
        source = "default"
        notes.append(
            f"no estimate with a reported std: the default relative std {DEFAULT_REL_STD:g}"
        )
    if len(mine) < SCARCE_OBJECTS:
        notes.append(f"scarce data: {len(mine)} instance(s) measured (< {SCARCE_OBJECTS})")
    return NoiseModel(
        setup_id,
        method,
        prop.name,
        prop.unit,
        rel,
        abs_std,
        reported_rel,
        checked,
        bias,
        source,
        len(mine),
        sum(r.n for r in mine),
        tuple(notes),
    )


def _group(rows: Sequence[Any], setup_id: str) -> dict[str, list[Any]]:
    by: dict[str, list[Any]] = defaultdict(list)
    for r in rows:
        if r.setup_id == setup_id:
            by[method_of(r.source)].append(r)
    return by


def sensor_models(
    store: _Reads, setup_id: str, property_name: str, method: str | None = None
) -> list[SensorModel]:
    """The models of every method of ``setup_id`` that estimated ``property_name`` (or of
    ``method`` only), sorted by method. NotFound for an unknown setup or property."""
    (setup,) = store.store.get_setups([setup_id])
    if setup is None:
        raise NotFound(f"no setup {setup_id!r}")
    prop = _property(store, property_name)
    out: list[SensorModel] = []
    if prop.kind == "categorical":
        label_rows = store.label_stats(prop.name)
        for name, rows in sorted(_group(label_rows, setup_id).items()):
            if method is None or name == method:
                out.append(confusion_model(store, prop, setup_id, name, rows))
        return out
    if not prop.positive:
        raise DocumentError([FieldError("property", f"{prop.name} is not a positive quantity")])
    element = (prop.elements or (prop.name,))[0]
    cont = store.continuous_stats(prop.name, element=element)
    for name, rows in sorted(_group(cont, setup_id).items()):
        if method is None or name == method:
            out.append(noise_model(store, prop, setup_id, name, rows, cont))
    return out


def ctu_confusion(name: str, labels: Sequence[str]) -> tuple[FloatArray, tuple[str, ...]] | None:
    """The CTU action's confusion matrix over ``labels`` (columns of labels it does not cover
    are uniform: it says nothing of them), with the labels it covers; None for no such action."""
    ctu = ctu_actions().get(name)
    if ctu is None:
        return None
    index = {label: i for i, label in enumerate(labels)}
    covered = tuple(label for label in ctu.labels if label in index)
    size = len(labels)
    m = np.full((size, size), 1.0 / size)
    keep = [i for i, label in enumerate(ctu.labels) if label in index]
    rows = [index[ctu.labels[i]] for i in keep]
    for j in keep:
        col = np.zeros(size)
        col[rows] = ctu.confusion[keep, j]
        m[:, index[ctu.labels[j]]] = col / col.sum()
    return m, covered
