"""The joint belief over an object's coupled properties, exact given its inputs.

Category → material → density, elasticity and stiffness; volume (or size) and density → mass,
as in the CTU network. For one object instance, in log space (natural logs of SI values):

- **material** ``m``: the prior of its per-property belief (``lookup.label_prior``: its
  category's proportions without it). When it states no category but has category readings,
  the prior is ``Σ_c p(c) p(m | c)`` over its category belief's labels of probability at least
  ``CATEGORY_MIN`` (at most ``MAX_CATEGORIES``; the rest of the mass keeps the prior of every
  category). Times the likelihood of its own material readings (``lookup.readings_likelihood``);
  a ground-truth material settles it.
- **density** ``d | m``: a mixture of two branches. *Solid* (probability ``SOLID_SHARE``): the
  material's density prior (``material_prior``; a material without one takes the pooled
  density of the others). *Not solid* (hollow, filled, or made of several materials): the
  density of such objects, ``CONTAINER_DENSITY``, the same for every material. A soup can
  weighs what its soup weighs, not what its tin would.
- **volume** ``v``: the object's volume belief (a mixture); without one, from its size
  beliefs, ``log v = log x + log y + log z + log f``, each size belief moment-matched to one
  normal and the fill factor of the bounding box ``f`` log-normal (``FILL_FACTOR``).
- **mass** ``log M = d + v``; the object's own mass readings combined into one reading (the
  same combination as its per-property belief), and its density readings likewise.
- **elasticity**, **stiffness** ``| m``: the material's prior of it, for each of the object's
  readings of it, when some material has such a prior.

Given the material, the density branch and the volume component, ``(d, v)`` is a normal with
independent coordinates and every reading is linear in it, so the posterior is a normal and
the evidence a normal density (a Kalman update, exact). The joint posterior is the mixture of
those normals over (material, branch, volume component). It agrees with the per-property
beliefs where they overlap: with no mass, density, elasticity or stiffness readings and no
category readings, its material marginal is the per-property material belief, and with no
mass or density readings its volume marginal is the per-property volume belief.
"""

from __future__ import annotations

import math
import weakref
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from ipalm.graph.errors import NotFound
from ipalm.graph.store import GraphStore
from ipalm.priors.continuous import PredictiveDistribution
from ipalm.priors.lookup import (
    LabelProbability,
    PriorAnswer,
    _answer,
    _instance_belief,
    _instances,
    _labels,
    _material_prior,
    _property,
    _Reads,
    floored_category_prior,
    label_prior,
    readings_likelihood,
)

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

#: The prior probability that an object is solid (its density is its material's).
SOLID_SHARE = 0.5
#: The density of an object that is not solid: log-normal of median 500 kg/m³ and log-sd 1.2
#: (95 % between 50 and 5,000 kg/m³): filled and hollow containers, assemblies.
CONTAINER_DENSITY = (math.log(500.0), 1.2)
#: The share of its bounding box an object fills: log-normal of median 0.6 and log-sd 0.35
#: (a box fills 1, a cylinder 0.79, a sphere 0.52, a banana about 0.3).
FILL_FACTOR = (math.log(0.6), 0.35)
#: Categories of the category belief below this probability are not expanded into their own
#: material proportions (their mass keeps the prior of every category); at most this many are.
CATEGORY_MIN = 0.02
MAX_CATEGORIES = 8
#: Properties that depend on the material only (besides density).
MATERIAL_COUPLED = ("elasticity", "stiffness")
SOLID, CONTAINER = 0, 1


@dataclass(frozen=True)
class Reading:
    """An object's readings of one property combined: log value ``y`` and its variance."""

    y: float
    var: float
    count: int


@dataclass(frozen=True)
class JointBelief:
    """The joint posterior: a mixture over (material, density branch, volume component) of
    normals over (log density, log volume), with the per-material coupled properties."""

    object_id: str
    materials: tuple[str, ...]
    #: Component weights (materials, 2 branches, volume components), summing to 1.
    weights: FloatArray
    mean_d: FloatArray
    mean_v: FloatArray
    var_d: FloatArray
    cov_dv: FloatArray
    var_v: FloatArray
    #: False when nothing is known of the object's volume: no volume or mass marginal.
    has_volume: bool
    material_answer: PriorAnswer
    coupled: dict[str, PriorAnswer]
    notes: tuple[str, ...]

    @property
    def material(self) -> FloatArray:
        """The material marginal, over ``materials``."""
        out: FloatArray = self.weights.sum(axis=(1, 2))
        return out

    @property
    def solid_probability(self) -> float:
        """The posterior probability that the object is solid."""
        return float(self.weights[:, SOLID, :].sum())

    def _mixture(self, means: FloatArray, variances: FloatArray) -> PredictiveDistribution:
        w = self.weights.ravel()
        keep = w > 0.0
        return PredictiveDistribution(
            w[keep], means.ravel()[keep], np.sqrt(np.maximum(variances.ravel()[keep], 0.0))
        )

    def density(self) -> PredictiveDistribution:
        """The marginal of the density (kg/m³)."""
        return self._mixture(self.mean_d, self.var_d)

    def volume(self) -> PredictiveDistribution | None:
        """The marginal of the volume (m³), None when nothing is known of it."""
        return self._mixture(self.mean_v, self.var_v) if self.has_volume else None

    def mass(self) -> PredictiveDistribution | None:
        """The marginal of the mass (kg), None when nothing is known of the volume."""
        if not self.has_volume:
            return None
        return self._mixture(self.mean_d + self.mean_v, self.var_d + 2.0 * self.cov_dv + self.var_v)

    def predictive(
        self, reads: str, noise_var: float
    ) -> tuple[IntArray, FloatArray, FloatArray, FloatArray] | None:
        """A new reading of ``reads`` (``mass`` or ``density``) of log-variance ``noise_var``:
        per component its material's index, its weight, the reading's mean and variance.
        None for mass when nothing is known of the volume."""
        if reads == "mass" and not self.has_volume:
            return None
        index: IntArray = np.broadcast_to(
            np.arange(len(self.materials))[:, None, None], self.weights.shape
        ).ravel()
        if reads == "mass":
            mean = self.mean_d + self.mean_v
            var = self.var_d + 2.0 * self.cov_dv + self.var_v
        else:
            mean, var = self.mean_d, self.var_d
        return index, self.weights.ravel(), mean.ravel(), var.ravel() + noise_var

    def answers(self) -> list[PriorAnswer]:
        """Every node's marginal as a belief: material, density, volume and mass (when the
        volume is known), then the coupled properties the object has readings of."""
        base = self.material_answer
        probs = tuple(
            LabelProbability(label, float(p), float(p), float(p))
            for label, p in zip(self.materials, self.material, strict=True)
        )
        out = [replace(base, probabilities=probs, family="joint", notes=self.notes, alpha=())]
        continuous = [("density", "kg/m^3", self.density())]
        volume, mass = self.volume(), self.mass()
        if volume is not None and mass is not None:
            continuous += [("volume", "m^3", volume), ("mass", "kg", mass)]
        for name, unit, dist in continuous:
            shell = PriorAnswer(
                base.category, name, name, "joint", unit, 0, 0, False, notes=self.notes
            )
            out.append(_answer(dist, shell))
        out.extend(self.coupled.values())
        return out


#: Per store, its priors version and each property's per-material (log mean, log sd).
_MOMENTS: weakref.WeakKeyDictionary[
    GraphStore, tuple[int, dict[str, dict[str, tuple[float, float]]]]
] = weakref.WeakKeyDictionary()


def material_moments(store: _Reads, property_name: str) -> dict[str, tuple[float, float]]:
    """Each material's prior of a property as one log-normal (materials without one left
    out), kept per priors version: they change only with the evidence."""
    version = store.store.priors_version()
    hit = _MOMENTS.get(store.store)
    if hit is None or hit[0] != version:
        hit = (version, {})
        _MOMENTS[store.store] = hit
    found = hit[1].get(property_name)
    if found is None:
        found = {}
        for m in store.materials():
            prior = _material_prior(store, m.name, property_name)
            if not prior.no_data and prior.log_mean is not None and prior.log_std is not None:
                found[m.name] = (prior.log_mean, prior.log_std)
        hit[1][property_name] = found
    return found


def _per_material(
    labels: Sequence[str], moments: dict[str, tuple[float, float]]
) -> tuple[FloatArray, FloatArray, bool]:
    """Means and variances over ``labels``; the labels without a prior take the pooled
    normal of the others (third value True when some did)."""
    means = np.array([moments[x][0] if x in moments else np.nan for x in labels])
    var = np.array([moments[x][1] ** 2 if x in moments else np.nan for x in labels])
    known = ~np.isnan(means)
    pooled_mean = float(np.mean(means[known]))
    pooled_var = float(np.mean(var[known] + (means[known] - pooled_mean) ** 2))
    means[~known], var[~known] = pooled_mean, pooled_var
    return means, var, bool((~known).any())


def own_reading(store: _Reads, object_id: str, property_name: str, element: str) -> Reading | None:
    """The object's readings of a property's element combined (log space), None without any."""
    group = store.group(object_id)
    rows = store.continuous_stats(property_name, element=element, object_ids=group)
    own = _instances(rows, same={x: object_id for x in group}).get(object_id)
    if own is None or own.n == 0:
        return None
    return Reading(own.y, own.v, own.n)


def _material_prior_vector(
    store: _Reads, object_id: str, category: str | None, labels: Sequence[str]
) -> tuple[FloatArray, PriorAnswer, list[str]]:
    """The material prior before the object's own material evidence, and notes."""
    prop = _property(store, "material")
    base = label_prior(store, object_id, category, prop)

    def vector(answer: PriorAnswer) -> FloatArray:
        if answer.no_data or not answer.alpha:
            return np.full(len(labels), 1.0 / len(labels))
        alpha = np.asarray(answer.alpha, dtype=np.float64)
        out: FloatArray = alpha / alpha.sum()
        return out

    prior = vector(base)
    notes: list[str] = []
    if base.no_data or not base.alpha:
        notes.append(f"material: nothing known: a uniform prior over its {len(labels)} labels")
    if category is not None:
        return prior, base, notes
    cat_prop = _property(store, "category")
    group = store.group(object_id)
    if not store.label_readings(cat_prop, group):
        return prior, base, notes
    cat_belief = _instance_belief(store, object_id, "category")
    ranked = sorted(cat_belief.probabilities, key=lambda p: -p.p)
    chosen = [p for p in ranked if p.p >= CATEGORY_MIN][:MAX_CATEGORIES]
    mixed = np.zeros(len(labels))
    for p in chosen:
        mixed += p.p * vector(floored_category_prior(store, p.label, "material", group))
    rest = 1.0 - sum(p.p for p in chosen)
    mixed += max(rest, 0.0) * prior
    notes.append(
        "material prior through the category belief: "
        + ", ".join(f"{p.label} {p.p:.2f}" for p in chosen)
        + (f", the rest ({rest:.2f}) every category's" if rest > 1e-9 else "")
    )
    return mixed / mixed.sum(), base, notes


def _volume_components(
    store: _Reads, object_id: str
) -> tuple[FloatArray, FloatArray, FloatArray, str | None]:
    """The volume belief's components (weights, log means, log variances) and a note; empty
    arrays when nothing is known of the volume or the size."""
    volume = _instance_belief(store, object_id, "volume")
    if volume.distribution is not None:
        d = volume.distribution
        return d.weights, d.means, d.sds**2, None
    size = _property(store, "size")
    mean, var = FILL_FACTOR[0], FILL_FACTOR[1] ** 2
    for element in size.elements:
        b = _instance_belief(store, object_id, "size", element)
        if b.no_data or b.log_mean is None or b.log_std is None:
            empty = np.zeros(0)
            return empty, empty, empty, "no volume or size belief: mass is not coupled"
        mean += b.log_mean
        var += b.log_std**2
    note = (
        "volume from the size beliefs (each one normal in log space) times a fill factor of"
        f" median {math.exp(FILL_FACTOR[0]):g} (log-sd {FILL_FACTOR[1]:g})"
    )
    return np.ones(1), np.array([mean]), np.array([var]), note


def _update(state: list[FloatArray], h_v: float, y: float, noise: float) -> FloatArray:
    """Condition ``state`` = [md, mv, Pdd, Pdv, Pvv] in place on the reading
    ``y = d + h_v v + noise``; returns the log evidence of each component."""
    md, mv, pdd, pdv, pvv = state
    ph_d = pdd + h_v * pdv
    ph_v = pdv + h_v * pvv
    s = ph_d + h_v * ph_v + noise
    r = y - (md + h_v * mv)
    log_ev: FloatArray = np.asarray(-0.5 * (np.log(2.0 * math.pi * s) + r * r / s))
    state[0] = md + ph_d * r / s
    state[1] = mv + ph_v * r / s
    state[2] = pdd - ph_d * ph_d / s
    state[3] = pdv - ph_d * ph_v / s
    state[4] = pvv - ph_v * ph_v / s
    return log_ev


def joint_belief(store: GraphStore, object_id: str) -> JointBelief:
    """The joint belief over one object instance's coupled properties (module docstring).

    NotFound for an unknown object instance."""
    return _joint_belief(_Reads(store), object_id)


def _joint_belief(store: _Reads, object_id: str) -> JointBelief:
    (obj,) = store.get_object_instances([object_id])
    if obj is None:
        raise NotFound(f"no object instance {object_id!r}")
    mat_prop = _property(store, "material")
    labels = sorted(set(_labels(store, mat_prop)))
    group = store.group(object_id)
    notes: list[str] = []
    material = _instance_belief(store, object_id, "material")
    if any(r.hard for r in store.label_stats(mat_prop.name, object_ids=group)):
        by_label = {p.label: p.p for p in material.probabilities}
        shares = np.array([by_label.get(x, 0.0) for x in labels])
        with np.errstate(divide="ignore"):
            log_mat = np.log(shares)
        notes.append("material: a ground-truth label")
    else:
        prior, _, prior_notes = _material_prior_vector(store, object_id, obj.category, labels)
        notes.extend(prior_notes)
        likelihood, trust = readings_likelihood(store, mat_prop, labels, group)
        notes.extend(trust[s].note() for s in sorted(trust))
        with np.errstate(divide="ignore"):
            log_mat = np.log(prior) + np.log(likelihood)

    moments = material_moments(store, "density")
    if moments:
        mu, var, pooled = _per_material(labels, moments)
        if pooled:
            notes.append("materials without a density prior take the pooled density of the others")
    else:
        mu = np.full(len(labels), CONTAINER_DENSITY[0])
        var = np.full(len(labels), CONTAINER_DENSITY[1] ** 2)
        notes.append("no material has a density prior: every density is the container's")
    w_v, mu_v, var_v, volume_note = _volume_components(store, object_id)
    if volume_note:
        notes.append(volume_note)
    has_volume = len(w_v) > 0
    if not has_volume:
        w_v, mu_v, var_v = np.ones(1), np.zeros(1), np.ones(1)
    shape = (len(labels), 2, len(w_v))
    d_mean = np.stack([mu, np.full(len(labels), CONTAINER_DENSITY[0])], axis=1)
    d_var = np.stack([var, np.full(len(labels), CONTAINER_DENSITY[1] ** 2)], axis=1)
    state = [
        np.broadcast_to(d_mean[:, :, None], shape).copy(),
        np.broadcast_to(mu_v[None, None, :], shape).copy(),
        np.broadcast_to(d_var[:, :, None], shape).copy(),
        np.zeros(shape),
        np.broadcast_to(var_v[None, None, :], shape).copy(),
    ]
    log_w = (
        log_mat[:, None, None]
        + np.log([SOLID_SHARE, 1.0 - SOLID_SHARE])[None, :, None]
        + np.log(w_v)[None, None, :]
    )
    density_reading = own_reading(store, object_id, "density", "density")
    if density_reading is not None:
        log_w = log_w + _update(state, 0.0, density_reading.y, density_reading.var)
        notes.append(f"density: {density_reading.count} reading(s)")
    mass_reading = own_reading(store, object_id, "mass", "mass")
    if mass_reading is not None:
        if has_volume:
            log_w = log_w + _update(state, 1.0, mass_reading.y, mass_reading.var)
            notes.append(f"mass: {mass_reading.count} reading(s), coupled through the volume")
        else:
            notes.append("mass readings not coupled: nothing is known of the volume")

    coupled: dict[str, tuple[FloatArray, FloatArray]] = {}
    for name in MATERIAL_COUPLED:
        reading = own_reading(store, object_id, name, name)
        per_material = material_moments(store, name)
        if reading is None or not per_material:
            continue
        mu_p, var_p, _ = _per_material(labels, per_material)
        s = var_p + reading.var
        log_w = (
            log_w
            + (-0.5 * (np.log(2.0 * math.pi * s) + (reading.y - mu_p) ** 2 / s))[:, None, None]
        )
        post_var = 1.0 / (1.0 / var_p + 1.0 / reading.var)
        post_mean = post_var * (mu_p / var_p + reading.y / reading.var)
        coupled[name] = (post_mean, np.sqrt(post_var))
        notes.append(f"{name}: {reading.count} reading(s) against each material's prior")

    finite = np.isfinite(log_w)
    weights = np.zeros(shape)
    weights[finite] = np.exp(log_w[finite] - log_w[finite].max())
    weights /= weights.sum()
    mat_post = weights.sum(axis=(1, 2))
    coupled_answers = {}
    for name, (post_mean, post_sd) in coupled.items():
        keep = mat_post > 0.0
        dist = PredictiveDistribution(mat_post[keep], post_mean[keep], post_sd[keep])
        shell = PriorAnswer(
            obj.category or "(every category)",
            name,
            name,
            "joint",
            _property(store, name).unit,
            0,
            0,
            False,
            notes=tuple(notes),
        )
        coupled_answers[name] = _answer(dist, shell)
    return JointBelief(
        object_id,
        tuple(labels),
        weights,
        state[0],
        state[1],
        state[2],
        state[3],
        state[4],
        has_volume,
        material,
        coupled_answers,
        tuple(notes),
    )


__all__ = ["JointBelief", "joint_belief", "material_moments"]
