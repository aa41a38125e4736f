"""Export ipalm's priors: for the CTU action-selection code (actsel), and as ipalm's own JSON.

:func:`actsel_priors` gathers from the store what the actsel network needs (``docs/priors.md``,
"Export", states each rule; ``ipalm.priors.actsel`` writes and checks the files):

- **Category base rates** (its Category node): the share of object instances of each of actsel's
  10 categories (and the categories below them) in the *context*: ``all`` (every instance), a
  dataset name (``ycb``), or ``uniform`` (0.1 each, as the stock files); counts get +0.5
  (Jeffreys) so that none is 0.
- **P(material | category)**: ipalm's categorical prior of ``material`` for each of the 10
  categories, its labels mapped onto actsel's 8 materials by :data:`MATERIAL_MAP`; labels with no
  actsel counterpart have their mass dropped and the column renormalised (reported in the notes).
- **P(material)** = sum_c P(c) P(material | c); **P(category | material)** its Bayes inverse.
- **Density, elasticity per material**: ipalm's material priors (``material_prior``)
  moment-matched to one Gaussian (mean and std in natural units; elasticity in kPa on the
  setup's squeeze scale, with ``setup``).
- **Volume per category** (cm^3): the category's volume prior, moment-matched; where ipalm has no
  volume of the category (nor of its ancestors), the stock actsel value, with a note.
- **Sensor models** (actions' cfm): the sensor models of ``ipalm.priors.sensors`` (the CTU
  lab's measured matrices for its 2022 setups, updated by the graph's estimates of objects of
  known label, Dirichlet-smoothed over a stated default) of every setup and method whose
  estimates the sensor names (of the setup, with ``setup``), projected onto actsel's labels
  (:func:`project_confusion`) and averaged weighted by their estimates; uniform (an
  uninformative sensor) only when no such estimates exist, noted.
  The density and elasticity errors: the median std of the setup's estimates, else stock.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from ipalm.graph.errors import DocumentError, FieldError, NotFound
from ipalm.graph.evidence import LabelStat
from ipalm.graph.model import ObjectFilter
from ipalm.graph.store import GraphStore
from ipalm.priors import actsel
from ipalm.priors.lookup import (
    PriorAnswer,
    _property,
    _Reads,
    categorical_prior,
    category_prior,
    material_prior,
)
from ipalm.priors.sensors import ConfusionModel, confusion_model, method_of

FloatArray = npt.NDArray[np.float64]

#: ipalm materials onto actsel's 8: each label's mass goes to these actsel materials (split
#: evenly). Generic plastic splits between soft and hard plastic; enamel (a glass coating fused
#: onto steel, the YCB mug) looks, sounds and weighs like ceramic; rubber is a soft plastic.
MATERIAL_MAP: dict[str, tuple[str, ...]] = {
    "ceramic": ("ceramic",),
    "enamel": ("ceramic",),
    "glass": ("glass",),
    "metal": ("metal",),
    "steel": ("metal",),
    "aluminium": ("metal",),
    "soft-plastic": ("soft-plastic",),
    "rubber": ("soft-plastic",),
    "hard-plastic": ("hard-plastic",),
    "plastic": ("soft-plastic", "hard-plastic"),
    "other-plastic": ("soft-plastic", "hard-plastic"),
    "wood": ("wood",),
    "paper": ("paper",),
    "cardboard": ("paper",),
    "foam": ("foam",),
}
CONTEXT_ALL = "all"
CONTEXT_UNIFORM = "uniform"
#: Pseudo-count of each confusion-matrix cell and of each category's base rate.
SMOOTHING = 0.5
#: Exported probabilities below this are raised to it (and their column renormalised): the
#: format forbids zeros. Lower than the stock files' 0.001 so that a table already floored at
#: 0.001 and renormalised (its entries then sit just below 0.001) is exported unchanged.
EXPORT_FLOOR = 1e-4
#: Which estimate methods are which actsel sensor (matched in the source's method name).
SENSOR_METHODS = {
    "mat-vision": ("material", ("vision",)),
    "mat-sound": ("material", ("sound", "audio")),
    "cat-vision": ("category", ("vision",)),
}


@dataclass(frozen=True)
class Gaussian:
    """A mean and std in natural units, with where they came from."""

    mean: float
    std: float
    source: str


def _moments(answer: PriorAnswer, scale: float = 1.0) -> tuple[float, float] | None:
    if answer.no_data or answer.mean is None or answer.std is None:
        return None
    return answer.mean * scale, answer.std * scale


def _context_rates(store: GraphStore, context: str, notes: list[str]) -> FloatArray:
    if context == CONTEXT_UNIFORM:
        notes.append("P(category): uniform (context 'uniform'), as in the stock actsel files")
        return np.full(actsel.N_CATEGORIES, 1.0 / actsel.N_CATEGORIES)
    dataset = None if context == CONTEXT_ALL else context
    counts = np.array(
        [
            store.list_object_instances(
                ObjectFilter(dataset=dataset, category=c), first=1
            ).total_count
            for c in actsel.ACTSEL_CATEGORIES
        ],
        dtype=np.float64,
    )
    if (
        dataset is not None
        and not counts.any()
        and not store.list_object_instances(ObjectFilter(dataset=dataset), first=1).total_count
    ):
        raise DocumentError([FieldError("context", f"no dataset {dataset!r}")])
    shown = ", ".join(
        f"{c} {int(n)}" for c, n in zip(actsel.ACTSEL_CATEGORIES, counts, strict=True)
    )
    where = "every dataset" if dataset is None else dataset
    notes.append(f"P(category): instances of each category in {where} ({shown}), +{SMOOTHING} each")
    rates = counts + SMOOTHING
    out: FloatArray = rates / rates.sum()
    return out


def _map_materials(probabilities: Mapping[str, float], where: str, notes: list[str]) -> FloatArray:
    """A distribution over ipalm materials mapped onto actsel's 8 (renormalised)."""
    index = {m: i for i, m in enumerate(actsel.ACTSEL_MATERIALS)}
    out = np.zeros(actsel.N_MATERIALS)
    dropped = 0.0
    for label, p in probabilities.items():
        targets = MATERIAL_MAP.get(label)
        if targets is None:
            dropped += p
            continue
        for target in targets:
            out[index[target]] += p / len(targets)
    if dropped > 1e-12:
        notes.append(
            f"{where}: {dropped:.2%} of the probability is on materials actsel does not know;"
            " dropped and the rest renormalised"
        )
    total = out.sum()
    if total <= 0:
        raise ValueError(f"{where}: no probability on any actsel material")
    result: FloatArray = out / total
    return result


def _material_given_category(store: GraphStore, notes: list[str]) -> FloatArray:
    columns = []
    for category in actsel.ACTSEL_CATEGORIES:
        answer = categorical_prior(store, category, "material")
        if answer.no_data:
            raise DocumentError(
                [FieldError("material", f"no material prior of {category}: nothing to export")]
            )
        probs = {p.label: p.p for p in answer.probabilities}
        columns.append(_map_materials(probs, f"P(material | {category})", notes))
    return actsel.floor_columns(np.array(columns).T, EXPORT_FLOOR)


def _material_gaussians(
    store: GraphStore, prop: str, scale: float, setup: str | None, notes: list[str]
) -> actsel.ActselGaussians:
    means, stds = [], []
    for material in actsel.ACTSEL_MATERIALS:
        answer = material_prior(store, material, prop, setup if prop == "elasticity" else None)
        moments = _moments(answer, scale)
        if moments is None:
            raise DocumentError(
                [FieldError(prop, f"no {prop} prior of {material}: nothing to export")]
            )
        means.append(moments[0])
        stds.append(moments[1])
        if answer.instance_count:
            notes.append(
                f"{prop} of {material}: {answer.instance_count} instance(s) measured, with the"
                " reference table"
            )
    return actsel.ActselGaussians(np.array(means), np.array(stds))


def _volumes(store: GraphStore, notes: list[str]) -> actsel.ActselGaussians:
    means, stds = [], []
    for i, category in enumerate(actsel.ACTSEL_CATEGORIES):
        moments = _moments(category_prior(store, category, "volume"), 1e6)  # m^3 -> cm^3
        if moments is None:
            means.append(actsel.STOCK_VOLUME_MEANS[i])
            stds.append(actsel.STOCK_VOLUME_STDS[i])
            notes.append(f"volume of {category}: no data in ipalm, the stock actsel value")
        else:
            means.append(moments[0])
            stds.append(moments[1])
    return actsel.ActselGaussians(np.array(means), np.array(stds))


def _actsel_vector(label: str, prop: str) -> FloatArray | None:
    """An ipalm label as a distribution over actsel's labels (materials through
    :data:`MATERIAL_MAP`, categories by name); None when actsel has no counterpart."""
    if prop == "material":
        if label not in MATERIAL_MAP:
            return None
        return _map_materials({label: 1.0}, label, [])
    names = actsel.ACTSEL_CATEGORIES
    if label not in names:
        return None
    return np.array([1.0 if c == label else 0.0 for c in names])


def project_confusion(model: ConfusionModel) -> tuple[FloatArray, int]:
    """A sensor model's ``[reported][true]`` matrix over ipalm's labels as one over actsel's:
    each actsel true label's column is the mean of the columns of the ipalm labels that map
    onto it, its reports mapped onto actsel's labels (reports with no counterpart dropped, the
    column renormalised); a label no ipalm label maps onto gets a uniform column. Returns the
    matrix and how many actsel labels were covered."""
    n = actsel.N_MATERIALS if model.property == "material" else actsel.N_CATEGORIES
    vectors = [_actsel_vector(label, model.property) for label in model.labels]
    report = np.zeros((n, len(model.labels)))  # actsel reported x ipalm reported
    for i, v in enumerate(vectors):
        if v is not None:
            report[:, i] = v
    out = np.full((n, n), 1.0 / n)
    weights = np.zeros(n)
    columns = np.zeros((n, n))
    for j, v in enumerate(vectors):
        if v is None:
            continue
        col = report @ model.matrix[:, j]
        if col.sum() <= 0.0:
            continue
        columns += np.outer(col / col.sum(), v)
        weights += v
    covered = weights > 0
    out[:, covered] = columns[:, covered] / columns[:, covered].sum(axis=0)
    return out, int(covered.sum())


def _confusion(store: GraphStore, sensor: str, setup: str | None, notes: list[str]) -> FloatArray:
    """The actsel confusion matrix of ``sensor``: the sensor models (``ipalm.priors.sensors``)
    of every (setup, method) whose estimates the sensor's words name (of ``setup`` only, when
    given), projected onto actsel's labels and averaged weighted by their estimates; uniform
    (an uninformative sensor) when no setup has such estimates."""
    prop, words = SENSOR_METHODS[sensor]
    names = actsel.ACTSEL_MATERIALS if prop == "material" else actsel.ACTSEL_CATEGORIES
    n = len(names)
    reads = _Reads(store)
    rows = reads.label_stats(prop)
    groups: dict[tuple[str, str], list[LabelStat]] = {}
    for r in rows:
        if r.n == 0 or (setup is not None and r.setup_id != setup):
            continue
        method = method_of(r.source)
        if method.startswith("reference") or not any(word in method for word in words):
            continue
        groups.setdefault((r.setup_id, method), []).append(r)
    if not groups:
        notes.append(
            f"{sensor}: no estimates of a {'/'.join(words)} method"
            f"{' of the setup' if setup else ''}: a uniform, uninformative confusion matrix"
        )
        return np.full((n, n), 1.0 / n)
    definition = _property(reads, prop)
    total = np.zeros((n, n))
    weight = 0.0
    described = []
    for (setup_id, method), group in sorted(groups.items()):
        model = confusion_model(reads, definition, setup_id, method, group)
        matrix, covered = project_confusion(model)
        estimates = float(sum(r.n for r in group))
        total += estimates * matrix
        weight += estimates
        described.append(
            f"{method} of setup {setup_id} ({model.source}, {model.estimates} evaluated"
            f" estimate(s) of {model.objects} object(s) of known label, {covered} of {n}"
            " actsel labels covered)"
        )
    notes.append(f"{sensor}: the sensor model of " + "; ".join(described))
    return actsel.floor_columns(total / weight, actsel.PROBABILITY_FLOOR)


def _error(
    store: GraphStore, prop: str, setup: str | None, scale: float, stock: float, notes: list[str]
) -> float:
    if setup is not None:
        sigmas = []
        for r in store.continuous_stats(prop):
            if r.setup_id == setup and r.n > 0 and r.assumed == 0:
                value = math.exp(r.s / r.w)
                sigmas.append(math.sqrt(r.n / r.w) * value * scale)
        if sigmas:
            notes.append(f"{prop} error: the median std of the setup's {len(sigmas)} estimate rows")
            return float(np.median(sigmas))
    notes.append(f"{prop} error: the stock actsel value ({stock:g})")
    return stock


def actsel_priors(
    store: GraphStore, setup: str | None = None, context: str = CONTEXT_ALL
) -> actsel.ActselPriors:
    """The actsel network's priors and sensor models from the store (rules: module docstring).

    ``setup`` (a setup id) selects the elasticity scale, the sensor models and the errors of one
    setup; ``context`` the category base rates. DocumentError (with the field) for an unknown
    setup or dataset, or when a prior the format needs has no data.
    """
    if setup is not None and store.get_setups([setup])[0] is None:
        raise NotFound(f"no setup {setup!r}")
    notes: list[str] = []
    rates = _context_rates(store, context, notes)
    given_category = _material_given_category(store, notes)
    material_rates = given_category @ rates
    return actsel.ActselPriors(
        category_probability=rates,
        material_probability=material_rates / material_rates.sum(),
        material_given_category=given_category,
        category_given_material=actsel.bayes_inverse(given_category, rates),
        density=_material_gaussians(store, "density", 1.0, setup, notes),
        elasticity=_material_gaussians(store, "elasticity", 1e-3, setup, notes),  # Pa -> kPa
        volume=_volumes(store, notes),
        mat_vision_cfm=_confusion(store, "mat-vision", setup, notes),
        mat_sound_cfm=_confusion(store, "mat-sound", setup, notes),
        cat_vision_cfm=_confusion(store, "cat-vision", setup, notes),
        density_error=_error(store, "density", setup, 1.0, actsel.STOCK_DENSITY_ERROR, notes),
        elasticity_error=_error(
            store, "elasticity", setup, 1e-3, actsel.STOCK_ELASTICITY_ERROR, notes
        ),
        notes=tuple(notes),
    )


def actsel_files(
    store: GraphStore, setup: str | None = None, context: str = CONTEXT_ALL
) -> dict[str, Any]:
    """The actsel documents (file name to JSON), checked against every invariant."""
    files = actsel.build_files(actsel_priors(store, setup, context))
    actsel.check_files(files)
    return files


def write_actsel(
    store: GraphStore, directory: Path, setup: str | None = None, context: str = CONTEXT_ALL
) -> list[Path]:
    """Write ``configs/`` under ``directory`` (checked first: nothing is written if invalid)."""
    return actsel.write_actsel(directory, actsel_priors(store, setup, context))


# -- ipalm's own JSON -------------------------------------------------------------------------

JSON_FORMAT = "ipalm-priors/1"
#: The continuous properties (and elements) exported per category.
EXPORTED = (
    ("mass", None),
    ("volume", None),
    ("density", None),
    ("elasticity", None),
    ("size", "x"),
    ("size", "y"),
    ("size", "z"),
)


def answer_json(answer: PriorAnswer) -> dict[str, Any]:
    """One prior as JSON (the documented form of ``ipalm priors export --format json``)."""
    out: dict[str, Any] = {
        "property": answer.property,
        "family": answer.family,
        "no_data": answer.no_data,
        "unit": answer.unit,
        "instance_count": answer.instance_count,
        "measurement_count": answer.measurement_count,
        "sources": list(answer.sources),
        "notes": list(answer.notes),
        "updated": answer.updated.isoformat() if answer.updated else None,
    }
    if answer.element is not None:
        out["element"] = answer.element
    if answer.based_on is not None:
        out["based_on"] = answer.based_on
    if not answer.no_data:
        out["parameters"] = answer.parameters()
        if answer.family == "dirichlet":
            out["probabilities"] = {
                p.label: {"p": p.p, "lower": p.lower, "upper": p.upper}
                for p in answer.probabilities
            }
        else:
            out["mean"] = answer.mean
            out["std"] = answer.std
            out["quantiles"] = {f"{q:g}": v for q, v in answer.quantiles}
    if answer.flagged:
        out["flagged"] = [{"object_instance": k, "reason": r} for k, r in answer.flagged]
    if answer.setup_biases:
        out["setup_biases"] = [
            {"setup": b.setup_id, "factor": b.factor, "std": b.std, "instances": b.instances}
            for b in answer.setup_biases
        ]
    return out


def priors_json(store: GraphStore, setup: str | None = None) -> dict[str, Any]:
    """Every category's priors and every material's density and elasticity, as JSON."""
    if setup is not None and store.get_setups([setup])[0] is None:
        raise NotFound(f"no setup {setup!r}")
    categories: dict[str, Any] = {}
    for record in sorted(store.categories(), key=lambda c: c.name):
        entry: dict[str, Any] = {"parents": list(record.parents)}
        for prop, element in EXPORTED:
            key = prop if element is None else f"{prop}.{element}"
            entry[key] = answer_json(category_prior(store, record.name, prop, element))
        entry["material"] = answer_json(category_prior(store, record.name, "material"))
        categories[record.name] = entry
    materials: dict[str, Any] = {}
    for m in sorted(store.materials(), key=lambda m: m.name):
        materials[m.name] = {
            "parent": m.parent,
            "density": answer_json(material_prior(store, m.name, "density")),
            "elasticity": answer_json(material_prior(store, m.name, "elasticity", setup)),
        }
    return {
        "format": JSON_FORMAT,
        "created": datetime.now(UTC).isoformat(),
        "setup": setup,
        "categories": categories,
        "materials": materials,
    }


def write_json(store: GraphStore, directory: Path, setup: str | None = None) -> list[Path]:
    """Write ``priors.json`` under ``directory`` (atomically)."""
    document = priors_json(store, setup)
    directory.mkdir(parents=True, exist_ok=True)
    target = directory / "priors.json"
    fd, tmp = tempfile.mkstemp(dir=directory, prefix=".priors-", suffix=".json")
    with os.fdopen(fd, "w", encoding="utf-8") as out:
        json.dump(document, out, indent=1, allow_nan=False)
        out.write("\n")
    os.replace(tmp, target)
    return [target]
