"""Which action next: every available action ranked by its expected information gain on a goal.

An *action* is a setup with one of its methods that has estimated a goal property (or one
coupled to it), or one of the CTU lab's measured actions (``ctu:<name>``) that no stored setup
offers. For each, per goal property (``docs/exploration.md`` states every rule):

- categorical goal, the action reads it: the exact mutual information of the instance's belief
  (``instance_belief``) and the action's confusion model (``ipalm.priors.sensors``);
- categorical goal ``material``, the action is a CTU density or elasticity action: through
  the CTU matrix of classifying its reading into materials (exact);
- categorical goal ``material``, the action reads density or mass: through the object's
  joint belief (``ipalm.priors.joint``: each material's density, solid or not, and for mass the
  object's volume), the reading predicted per material as a mixture of normals, the mutual
  information by quadrature (``information.grouped_mixture_gain``); the material goal's
  belief is the joint belief's material marginal;
- continuous goal the action reads: ``0.5 ln(1 + s^2 / sigma^2)`` in the log domain.

The gains of several goals are summed (treated as independent: a weighing's gain on
``material,mass`` counts the mass twice, once directly and once through the material). An
action that holds the object in a gripper gains that sum only when its grasp succeeds: its
expected gain is the sum times its chance of success (``ipalm.priors.grasp``: the object's
size belief against the gripper's stroke). The cost is a declared default per method
(``DEFAULT_COSTS``). Ranked by expected gain per second, then expected gain.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import cast

import numpy as np
import numpy.typing as npt

from ipalm.graph.errors import DocumentError, FieldError, NotFound
from ipalm.graph.evidence import ContinuousStat, LabelStat
from ipalm.graph.model import PropertyDef, SetupRecord
from ipalm.graph.store import GraphStore
from ipalm.priors import information
from ipalm.priors.continuous import PredictiveDistribution
from ipalm.priors.grasp import GraspChance, grasp_chance, needs_grasp, size_beliefs
from ipalm.priors.joint import JointBelief, _joint_belief
from ipalm.priors.lookup import _instance_belief, _property, _Reads
from ipalm.priors.sensors import (
    CTU_PROPERTY,
    ConfusionModel,
    NoiseModel,
    confusion_model,
    ctu_actions,
    method_of,
    noise_model,
    property_labels,
)

FloatArray = npt.NDArray[np.float64]

#: Declared cost (seconds) of an action, by a word of its method; ``DEFAULT_COST`` otherwise.
DEFAULT_COSTS = {
    "vision": 2.0,
    "look": 2.0,
    "measure_size": 5.0,
    "size": 5.0,
    "sound": 10.0,
    "weigh": 15.0,
    "mass": 15.0,
    "squeeze": 20.0,
    "elasticity": 20.0,
    "density": 30.0,
}
DEFAULT_COST = 10.0
#: Stop exploring a categorical goal at an entropy at or below this (nats: about 0.9 on one
#: label among a few), a continuous one at a coefficient of variation at or below ``STOP_CV``.
STOP_ENTROPY = 0.35
STOP_CV = 0.05
#: Reports of a categorical outcome listed per goal (the likeliest).
OUTCOMES = 3
#: Labels of a belief below this probability are left out of the coupled integrals.
MIN_BELIEF = 1e-9
CTU_PREFIX = "ctu:"
Row = ContinuousStat | LabelStat
#: Methods of reference data (the YCB table): not actions a robot can take.
REFERENCE_PREFIX = "reference"


@dataclass(frozen=True)
class ActionKey:
    """A setup (None for a CTU action) and one of its methods."""

    setup_id: str | None
    method: str


@dataclass(frozen=True)
class Outcome:
    """A possible report: its probability and the posterior's likeliest label."""

    report: str
    probability: float
    top_label: str
    top_probability: float


@dataclass(frozen=True)
class GoalGain:
    """An action's gain on one goal property and the belief it predicts after it."""

    property: str
    gain: float
    via: str
    entropy_before: float | None = None
    expected_entropy_after: float | None = None
    log_std_before: float | None = None
    log_std_after: float | None = None
    cv_before: float | None = None
    cv_after: float | None = None
    outcomes: tuple[Outcome, ...] = ()


@dataclass(frozen=True)
class ActionGain:
    """One ranked action: its expected gain on the goal (weighed by its chance of success),
    its cost, the per-goal details (each given success), the gain given success and the
    chance of success (``ipalm.priors.grasp``)."""

    action: ActionKey
    gain: float
    cost_seconds: float
    gain_per_second: float
    goals: tuple[GoalGain, ...]
    model_sources: tuple[str, ...]
    notes: tuple[str, ...]
    unconditional_gain: float = 0.0
    success_probability: float = 1.0


@dataclass(frozen=True)
class GoalState:
    """Where a goal property stands: its entropy (categorical) or CV against the threshold."""

    property: str
    kind: str
    value: float | None
    threshold: float
    reached: bool
    note: str


@dataclass(frozen=True)
class NextActions:
    """The ranking, the goal's state (the stopping hint) and notes."""

    object_id: str
    goal: tuple[str, ...]
    ranking: tuple[ActionGain, ...]
    goals: tuple[GoalState, ...]
    stop: bool
    notes: tuple[str, ...] = field(default_factory=tuple)


def lognormal_cv(log_std: float) -> float:
    """The coefficient of variation of a log-normal of log-sd ``log_std``."""
    return math.sqrt(math.expm1(min(log_std**2, 700.0)))


def declared_cost(method: str) -> float:
    """The declared cost of a method, in seconds."""
    lowered = method.lower()
    for word, cost in DEFAULT_COSTS.items():
        if word in lowered:
            return cost
    return DEFAULT_COST


@dataclass
class _Goal:
    prop: PropertyDef
    element: str | None
    labels: list[str]
    belief: FloatArray | None
    log_mean: float | None
    log_std: float | None
    median: float | None
    note: str | None = None


def _goal(store: _Reads, object_id: str, name: str, path: str, joint: JointBelief | None) -> _Goal:
    base, _, element = name.partition(".")
    try:
        prop = _property(store, base)
    except NotFound:
        raise NotFound(f"{path}: no property {name!r}") from None
    if prop.kind == "categorical":
        labels = property_labels(store, prop)
        if prop.name == "material" and joint is not None:
            by_label = dict(zip(joint.materials, joint.material.tolist(), strict=True))
            vec = np.array([by_label.get(label, 0.0) for label in labels])
            unknown = [n for n in joint.notes if n.startswith("material: nothing known")]
            note = unknown[0] if unknown else None
            return _Goal(prop, None, labels, vec / vec.sum(), None, None, None, note)
        answer = _instance_belief(store, object_id, prop.name)
        p = {x.label: x.p for x in answer.probabilities}
        note = None
        if answer.no_data or not p:
            vec = np.full(len(labels), 1.0 / len(labels))
            note = f"{prop.name}: nothing known: a uniform belief over its {len(labels)} labels"
        else:
            vec = np.array([p.get(label, 0.0) for label in labels])
        return _Goal(prop, None, labels, vec / vec.sum(), None, None, None, note)
    if not prop.positive:
        raise DocumentError([FieldError(path, f"{prop.name} is not a positive quantity")])
    elements = prop.elements or (prop.name,)
    chosen = element or (elements[0] if len(elements) == 1 else "")
    if chosen not in elements:
        raise DocumentError(
            [FieldError(path, f"{prop.name} has elements {list(elements)}: name one as size.x")]
        )
    answer = _instance_belief(store, object_id, prop.name, chosen)
    median = dict(answer.quantiles).get(0.5)
    return _Goal(prop, chosen, [], None, answer.log_mean, answer.log_std, median)


def _rows_by_action(
    store: _Reads, prop: PropertyDef, element: str | None
) -> dict[ActionKey, list[Row]]:
    rows: Sequence[Row]
    if prop.kind == "categorical":
        rows = store.label_stats(prop.name)
    else:
        el = element or (prop.elements or (prop.name,))[0]
        rows = store.continuous_stats(prop.name, element=el)
    out: dict[ActionKey, list[Row]] = {}
    for r in rows:
        method = method_of(r.source)
        if r.n > 0 and not method.startswith(REFERENCE_PREFIX):
            key = ActionKey(r.setup_id, method)
            out.setdefault(key, []).append(r)
    return out


def _categorical(goal: _Goal, matrix: FloatArray, via: str) -> GoalGain:
    assert goal.belief is not None
    g = information.categorical_gain(goal.belief, matrix)
    ranked = sorted(g.outcomes, key=lambda o: -o.probability)[:OUTCOMES]
    outcomes = tuple(
        Outcome(
            goal.labels[o.report],
            o.probability,
            goal.labels[int(np.argmax(o.posterior))],
            float(np.max(o.posterior)),
        )
        for o in ranked
    )
    return GoalGain(
        goal.prop.name,
        g.gain,
        via,
        entropy_before=g.entropy_before,
        expected_entropy_after=g.expected_entropy_after,
        outcomes=outcomes,
    )


def _gaussian(goal: _Goal, noise: float, via: str) -> GoalGain:
    assert goal.log_std is not None
    g = information.gaussian_gain(goal.log_std, noise)
    return GoalGain(
        goal.prop.name
        + (f".{goal.element}" if goal.prop.elements and len(goal.prop.elements) > 1 else ""),
        g.gain,
        via,
        log_std_before=g.log_std_before,
        log_std_after=g.log_std_after,
        cv_before=lognormal_cv(g.log_std_before),
        cv_after=lognormal_cv(g.log_std_after),
    )


def _density_gain(
    goal: _Goal, joint: JointBelief, via: str, noise_var: float
) -> tuple[GoalGain | None, str | None]:
    """Material goal through the joint belief: a reading of ``via`` (density, or mass
    through the volume) predicted per material as a mixture over the density branches and the
    volume's components."""
    assert goal.belief is not None
    found = joint.predictive(via, noise_var)
    if found is None:
        return None, "material through mass needs a volume or size belief: none"
    index, weights, means, variances = found
    position = {label: i for i, label in enumerate(goal.labels)}
    label_of = np.array([position[joint.materials[i]] for i in index])
    gain = information.grouped_mixture_gain(goal.belief, label_of, weights, means, variances)
    h = information.entropy(goal.belief)
    return GoalGain(
        goal.prop.name,
        gain,
        f"coupled:{via}",
        entropy_before=h,
        expected_entropy_after=max(h - gain, 0.0),
    ), None


def _ctu_confusion_over(name: str, labels: Sequence[str]) -> FloatArray:
    from ipalm.priors.sensors import ctu_confusion

    found = ctu_confusion(name, labels)
    assert found is not None
    return found[0]


def next_actions(
    store: GraphStore,
    object_id: str,
    goal: Sequence[str],
    actions: Sequence[ActionKey] | None = None,
    first: int | None = None,
) -> NextActions:
    """The available actions ranked by expected information gain on ``goal`` per second.

    NotFound for an unknown object, goal property or action (``actions`` restricts the
    ranking to those). A goal that no action informs gives an empty ranking with a note."""
    reads = _Reads(store)
    (obj,) = reads.get_object_instances([object_id])
    if obj is None:
        raise NotFound(f"objectInstance: no object instance {object_id!r}")
    if not goal:
        raise DocumentError([FieldError("goal", "name at least one property")])
    wants_material = any(name.partition(".")[0] == "material" for name in goal)
    joint = _joint_belief(reads, object_id) if wants_material else None
    goals = [_goal(reads, object_id, name, f"goal[{i}]", joint) for i, name in enumerate(goal)]
    notes: list[str] = [g.note for g in goals if g.note]
    if len(goals) > 1:
        notes.append("the gains of the goal properties are summed (treated as independent)")

    available: dict[ActionKey, dict[str, list[Row]]] = {}
    props = {g.prop.name: g for g in goals}
    wanted = {(g.prop.name, g.element) for g in goals}
    if "material" in props:
        wanted |= {("density", None), ("mass", None)}
    for name, element in sorted(wanted, key=lambda x: (x[0], x[1] or "")):
        prop = props[name].prop if name in props else _property(reads, name)
        for key, found in _rows_by_action(reads, prop, element).items():
            available.setdefault(key, {})[name] = found
    offered = {k.method for k in available}
    for name in ctu_actions():
        if name not in offered:
            available.setdefault(ActionKey(None, name), {})
    if actions is not None:
        chosen: dict[ActionKey, dict[str, list[Row]]] = {}
        for i, key in enumerate(actions):
            if key.setup_id is None and key.method not in ctu_actions():
                raise NotFound(f"actions[{i}]: no CTU action {key.method!r}")
            if key.setup_id is not None:
                (setup,) = store.get_setups([key.setup_id])
                if setup is None:
                    raise NotFound(f"actions[{i}]: no setup {key.setup_id!r}")
            if key not in available:
                raise NotFound(
                    f"actions[{i}]: no action {key.method!r} of that setup that estimated"
                    f" {', '.join(sorted(wanted_name for wanted_name, _ in wanted))}"
                )
            chosen[key] = available[key]
        available = chosen

    chance = _Chances(reads, object_id)
    ranking = []
    for key in sorted(available, key=lambda k: (k.setup_id or "", k.method)):
        by_prop = available[key]
        gains: list[GoalGain] = []
        sources: list[str] = []
        action_notes: list[str] = []
        for g in goals:
            rows = by_prop.get(g.prop.name)
            ctu = ctu_actions().get(key.method)
            if g.prop.kind == "categorical":
                if rows is not None or (
                    key.setup_id is None
                    and ctu is not None
                    and CTU_PROPERTY[key.method] == g.prop.name
                ):
                    model = confusion_model(
                        reads, g.prop, key.setup_id, key.method, cast("list[LabelStat]", rows or [])
                    )
                    gains.append(_categorical(g, model.matrix, "direct"))
                    sources.append(f"{g.prop.name}: {model.source}")
                    action_notes.extend(model.notes)
                elif g.prop.name == "material" and ctu is not None and ctu.kind == "continuous":
                    m = _ctu_confusion_over(key.method, g.labels)
                    gains.append(_categorical(g, m, f"ctu-matrix:{key.method}"))
                    sources.append("material: ctu-measured")
                    action_notes.append(
                        f"material through the CTU lab's matrix of classifying a {key.method}"
                        " reading into its 8 materials"
                    )
                elif g.prop.name == "material" and ("density" in by_prop or "mass" in by_prop):
                    via = "density" if "density" in by_prop else "mass"
                    dprop = _property(reads, via)
                    all_rows = reads.continuous_stats(via, element=via)
                    nm = noise_model(
                        reads,
                        dprop,
                        key.setup_id,
                        key.method,
                        cast("list[ContinuousStat]", by_prop[via]),
                        all_rows,
                    )
                    if nm.rel_std is None or joint is None:
                        continue
                    gain, note = _density_gain(g, joint, via, nm.rel_std**2)
                    if gain is not None:
                        gains.append(gain)
                        sources.append(f"{via}: {nm.source}")
                    if note:
                        action_notes.append(note)
            elif g.log_std is not None and g.median is not None:
                if rows is not None:
                    all_rows = reads.continuous_stats(g.prop.name, element=g.element)
                    nm = noise_model(
                        reads,
                        g.prop,
                        key.setup_id,
                        key.method,
                        cast("list[ContinuousStat]", rows),
                        all_rows,
                    )
                elif (
                    key.setup_id is None
                    and ctu is not None
                    and CTU_PROPERTY[key.method] == g.prop.name
                ):
                    nm = noise_model(reads, g.prop, None, key.method, [], [])
                else:
                    continue
                noise = nm.log_std_at(g.median)
                gains.append(_gaussian(g, noise, "direct"))
                sources.append(f"{g.prop.name}: {nm.source}")
                action_notes.extend(nm.notes)
        if not gains:
            continue
        total = float(sum(x.gain for x in gains))
        cost = declared_cost(key.method)
        action_notes.append(f"cost: the declared {cost:g} s of a {key.method!r} action")
        success = chance(key)
        action_notes.extend(success.notes)
        expected = success.probability * total
        ranking.append(
            ActionGain(
                key,
                expected,
                cost,
                expected / cost,
                tuple(gains),
                tuple(sources),
                tuple(dict.fromkeys(action_notes)),
                total,
                success.probability,
            )
        )
    for g in goals:
        if g.prop.kind == "continuous" and g.log_std is None:
            notes.append(f"{g.prop.name}: no belief (nothing measured): no gain can be computed")
    ranking.sort(
        key=lambda a: (-a.gain_per_second, -a.gain, a.action.setup_id or "", a.action.method)
    )
    if not ranking:
        notes.append(f"no available action informs {', '.join(goal)}")
    if first is not None:
        ranking = ranking[:first]
    states = tuple(_state(g) for g in goals)
    return NextActions(
        object_id,
        tuple(goal),
        tuple(ranking),
        states,
        all(s.reached for s in states),
        tuple(notes),
    )


class _Chances:
    """The chance of success of each action on one object: its size belief read once, on
    the first action that needs a grasp, and each setup once."""

    def __init__(self, store: _Reads, object_id: str) -> None:
        self.store = store
        self.object_id = object_id
        self._sizes: tuple[PredictiveDistribution | None, PredictiveDistribution | None] | None
        self._sizes = None
        self._setups: dict[str, SetupRecord | None] = {}

    def __call__(self, key: ActionKey) -> GraspChance:
        setup = None
        if key.setup_id is not None:
            if key.setup_id not in self._setups:
                (self._setups[key.setup_id],) = self.store.store.get_setups([key.setup_id])
            setup = self._setups[key.setup_id]
        if self._sizes is None and needs_grasp(key.method, setup):
            self._sizes = size_beliefs(self.store, self.object_id)
        return grasp_chance(self.store, key.method, setup, self._sizes or (None, None))


def _state(g: _Goal) -> GoalState:
    if g.prop.kind == "categorical":
        assert g.belief is not None
        h = information.entropy(g.belief)
        return GoalState(
            g.prop.name,
            "entropy",
            h,
            STOP_ENTROPY,
            h <= STOP_ENTROPY,
            f"entropy {h:.3f} nats against the threshold {STOP_ENTROPY:g}",
        )
    if g.log_std is None:
        return GoalState(g.prop.name, "cv", None, STOP_CV, False, "no belief: keep measuring")
    cv = lognormal_cv(g.log_std)
    return GoalState(
        g.prop.name,
        "cv",
        cv,
        STOP_CV,
        cv <= STOP_CV,
        f"coefficient of variation {cv:.3f} against the threshold {STOP_CV:g}",
    )


def parse_action(text: str) -> tuple[str | None, str]:
    """``ctu:<name>`` or ``<method>@<setup>``: the setup (None for a CTU action) and method."""
    if text.startswith(CTU_PREFIX):
        return None, text[len(CTU_PREFIX) :]
    method, sep, setup = text.rpartition("@")
    if not sep or not method or not setup:
        raise NotFound(f"no action {text!r}: name one as ctu:<name> or <method>@<setup id>")
    return setup, method


__all__ = ["ActionKey", "ConfusionModel", "NextActions", "NoiseModel", "next_actions"]
