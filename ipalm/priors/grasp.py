"""Whether an action's grasp can succeed: P(the object fits the gripper) from its size belief.

An action that holds the object in a parallel-jaw gripper (a weighing on the wrist, a squeeze)
fails when the object is wider than the gripper can open. ``nextActions`` weighs such an
action's expected gain by its chance of success (``docs/exploration.md``, "Failure"):

- the action **needs a grasp** when its method names a handling word (``GRASP_WORDS``: weigh,
  mass, squeeze, stiffness, elasticity, density, grasp, lift) and its setup has a gripper
  element, or it is one of the CTU lab's actions (its density and elasticity were measured in
  its gripper); a setup without a gripper (a scale) does not grasp;
- the **gripper** is the registry's gripper of the setup element's name (or the registry name
  the element's name ends with: ``sim_robotiq_2f85`` is ``robotiq_2f85``); a CTU action, or a
  gripper the registry does not know, is assumed to be ``DEFAULT_GRIPPER`` (noted);
- the grasp takes an object up to ``stroke - CLEARANCE_M`` across (the open pads' clearance);
- the **span** the jaws close across is the object's middle side ``size.y`` when it rests on
  its largest face, its shortest side ``size.z`` when it stands on a smaller one: with the pose
  unknown, each with probability ``LYING_SHARE``, so

      P(success) = LYING_SHARE F_y(limit) + (1 - LYING_SHARE) F_z(limit)

  with ``F`` the CDF of the object's belief of that side (a log-normal mixture: its own
  readings on its category's prior; an object that states no category but has category
  readings takes its category belief's mixture of the categories' priors); with no belief of
  either side, ``UNKNOWN_SUCCESS`` (noted).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from ipalm.graph.grippers import GripperSpec, builtin_grippers
from ipalm.graph.model import SetupRecord
from ipalm.priors.continuous import PredictiveDistribution
from ipalm.priors.joint import CATEGORY_MIN, MAX_CATEGORIES, own_reading
from ipalm.priors.lookup import (
    _continuous_prior,
    _instance_belief,
    _property,
    _Reads,
    condition,
)

FloatArray = npt.NDArray[np.float64]

#: Words of a method whose action holds the object in the gripper.
GRASP_WORDS = ("weigh", "mass", "squeeze", "stiffness", "elasticity", "density", "grasp", "lift")
#: The gripper assumed for an action whose setup names none the registry knows (the CTU
#: lab's actions, a gripper element of another name): the Robotiq 2F-85, 85 mm stroke.
DEFAULT_GRIPPER = "robotiq_2f85"
#: What the open pads need beside the object (m): an object up to ``stroke - CLEARANCE_M``
#: across fits between them.
CLEARANCE_M = 0.012
#: P(the object rests on its largest face, so the jaws span its middle side): the pose is not
#: known, and either is as likely.
LYING_SHARE = 0.5
#: P(success) when nothing is believed of the object's size: no evidence either way.
UNKNOWN_SUCCESS = 0.5
GRIPPER_TYPE = "gripper"


@dataclass(frozen=True)
class GraspChance:
    """An action's chance of success and how it was found."""

    probability: float
    needs_grasp: bool
    gripper: str | None = None
    limit_m: float | None = None
    notes: tuple[str, ...] = ()


NO_GRASP = GraspChance(1.0, False)


def needs_grasp(method: str, setup: SetupRecord | None) -> bool:
    """Whether an action (``setup`` None: a CTU lab action) holds the object in a gripper."""
    lowered = method.lower()
    if not any(word in lowered for word in GRASP_WORDS):
        return False
    return setup is None or any(e.type == GRIPPER_TYPE for e in setup.elements)


def registry(store: _Reads) -> dict[str, GripperSpec]:
    """The store's gripper registry by name (the built-in grippers when it holds none)."""

    def read() -> dict[str, GripperSpec]:
        stored = {r.name: r.spec for r in store.store.grippers()}
        return stored or {g.name: g for g in builtin_grippers()}

    return store._once("grippers", read)


def setup_gripper(store: _Reads, setup: SetupRecord | None) -> tuple[GripperSpec, str | None]:
    """The gripper an action grasps with, and a note when it is assumed (``DEFAULT_GRIPPER``)."""
    known = registry(store)
    names = [e.name for e in setup.elements if e.type == GRIPPER_TYPE] if setup else []
    for name in names:
        ends = [k for k in known if name == k or name.endswith(f"_{k}")]
        if ends:
            return known[max(ends, key=len)], None
    default = known.get(DEFAULT_GRIPPER) or next(
        g for g in builtin_grippers() if g.name == DEFAULT_GRIPPER
    )
    why = f"gripper {names[0]!r} is not in the registry" if names else "no gripper is declared"
    return default, f"grasp: {why}: assumed {DEFAULT_GRIPPER} ({default.stroke_m * 1000:g} mm)"


def fit_probability(
    lying: PredictiveDistribution | None, standing: PredictiveDistribution | None, limit: float
) -> float | None:
    """P(the span fits ``limit`` m): the pose mixture of the middle side's (``lying``) and the
    shortest side's (``standing``) CDFs at ``limit``; one side alone when the other is unknown;
    None when neither is."""
    parts = [(LYING_SHARE, lying), (1.0 - LYING_SHARE, standing)]
    known = [(w, d) for w, d in parts if d is not None]
    if not known:
        return None
    total = sum(w for w, _ in known)
    p = sum(w * float(d.cdf(limit)) for w, d in known) / total
    return min(max(p, 0.0), 1.0)


def size_beliefs(
    store: _Reads, object_id: str
) -> tuple[PredictiveDistribution | None, PredictiveDistribution | None]:
    """The object's beliefs of its middle (``size.y``) and shortest (``size.z``) sides."""
    lying, standing = (side_belief(store, object_id, element) for element in ("y", "z"))
    return lying, standing


def side_belief(store: _Reads, object_id: str, element: str) -> PredictiveDistribution | None:
    """The object's belief of one side of its size: its own readings on its category's prior;
    an object that states no category but has category readings takes the mixture of the
    categories' priors by its category belief (as the joint belief's material prior does);
    None when nothing is known."""
    own = _instance_belief(store, object_id, "size", element)
    mixed = _category_mixture(store, object_id, element)
    if mixed is None:
        return None if own.no_data else own.distribution
    w, mu, sd = mixed
    reading = own_reading(store, object_id, "size", element)
    if reading is not None:
        w, mu, sd = condition(w, mu, sd, reading.y, reading.var)
    return PredictiveDistribution(w, mu, sd)


def _category_mixture(
    store: _Reads, object_id: str, element: str
) -> tuple[FloatArray, FloatArray, FloatArray] | None:
    """``Σ_c p(c) prior_c`` of a side over the object's category belief (labels of at least
    ``CATEGORY_MIN``, at most ``MAX_CATEGORIES``; the rest, and a category with no size
    prior, keep the prior of every category); None when the object states its category or
    has no category reading."""
    (obj,) = store.get_object_instances([object_id])
    if obj is None or obj.category is not None:
        return None
    group = store.group(object_id)
    if not store.label_readings(_property(store, "category"), group):
        return None
    belief = _instance_belief(store, object_id, "category")
    ranked = sorted(belief.probabilities, key=lambda p: -p.p)
    prop = _property(store, "size")
    parts: list[tuple[float, PredictiveDistribution]] = []
    for p in [p for p in ranked if p.p >= CATEGORY_MIN][:MAX_CATEGORIES]:
        d = _continuous_prior(store, p.label, prop, element, exclude=group).distribution
        if d is not None:
            parts.append((p.p, d))
    rest = 1.0 - sum(w for w, _ in parts)
    every = _continuous_prior(store, None, prop, element, exclude=group).distribution
    if every is not None and rest > 1e-9:
        parts.append((rest, every))
    if not parts:
        return None
    return (
        np.concatenate([w * d.weights for w, d in parts]),
        np.concatenate([d.means for _, d in parts]),
        np.concatenate([d.sds for _, d in parts]),
    )


def grasp_chance(
    store: _Reads,
    method: str,
    setup: SetupRecord | None,
    sizes: tuple[PredictiveDistribution | None, PredictiveDistribution | None],
) -> GraspChance:
    """An action's chance of success (1 for an action that needs no grasp); ``sizes`` is
    ``size_beliefs`` of the object."""
    if not needs_grasp(method, setup):
        return NO_GRASP
    spec, assumed = setup_gripper(store, setup)
    limit = spec.stroke_m - CLEARANCE_M
    notes = [assumed] if assumed else []
    p = fit_probability(*sizes, limit)
    if p is None:
        p = UNKNOWN_SUCCESS
        notes.append(f"grasp: nothing is known of the object's size: P(success) {p:g} assumed")
    else:
        notes.append(
            f"grasp: P(success) {p:.3f}: the object's middle or shortest side (pose unknown)"
            f" against {spec.name}'s {spec.stroke_m * 1000:g} mm stroke less"
            f" {CLEARANCE_M * 1000:g} mm clearance"
        )
    return GraspChance(p, True, spec.name, limit, tuple(notes))
