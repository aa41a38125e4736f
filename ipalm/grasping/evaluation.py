"""The grasp benchmark in simulation: top-1 and any-of-top-k success of each scorer.

``evaluate_scene(object, scene_seed, views)`` builds the scene exactly as the training data
does (``dataset.label_scene``: the YCB model dropped in a random orientation on the table and
settled, ``views`` noisy D435 depth frames, the fused cloud, ``sample_candidates`` with the
object's true mass and friction 0.5), ranks the same candidates with every scorer (random
among the collision-free candidates, geometric, learned), and executes the union of their
top ``k`` in PyBullet from one saved state (each candidate once, however many rankings hold
it). A scene with no candidate counts as a failure for every scorer.

``evaluate_object(object, poses, views=(1, 3))`` walks the object's scene seeds in order
(``first_seed``, ``first_seed + 1``, ...) and keeps the first ``poses`` usable ones: a seed
whose object falls off the table or is still moving is replaced by the next (how many were
replaced is reported). Every kept pose is evaluated with each number of views; the pose is
the same, since the scene's generator is used for the drop before the cameras.

``weights`` (``evaluate_scene``, ``evaluate_object``): the learned scorer's weights file (None:
the shipped weights), so that a candidate model is benchmarked exactly as the shipped one.

``extra_scorers`` (both): more ``Scorer`` objects by name, ranked alongside the named ones on
the same candidates (``bench/grasp_variants.py`` compares trained variants this way).

``wilson_interval(successes, n)`` is the 95 % Wilson score interval (scipy's
``binomtest(...).proportion_ci(method="wilson")``).
"""

from __future__ import annotations

import os
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

__all__ = [
    "SCORER_NAMES",
    "ObjectEvaluation",
    "SceneEvaluation",
    "builtin_geometry",
    "evaluate_for_gripper",
    "evaluate_object",
    "evaluate_scene",
    "wilson_interval",
]

SCORER_NAMES = ("random", "geometric", "learned")
DEFAULT_GRIPPER = "robotiq_2f85"


def builtin_geometry(name: str) -> Any:
    """The ``GripperGeometry`` of a gripper shipped in the registry's data (the benchmark
    needs no store); ValueError naming the shipped ones for another name."""
    from ipalm.graph.grippers import builtin_grippers
    from ipalm.grasping.candidates import GripperGeometry

    specs = {g.name: g for g in builtin_grippers()}
    if name not in specs:
        raise ValueError(f"unknown gripper {name!r}: choose among {sorted(specs)}")
    return GripperGeometry.from_spec(specs[name])


@dataclass
class SceneEvaluation:
    """One scene's results: the executed outcomes of each scorer's top ``k`` in its rank
    order (empty when there was no candidate), the reason when there was none, the number of
    candidates, and the seconds per stage (``render``, ``cloud``, ``sampling``,
    ``scoring_<scorer>``, ``execution`` for all executed grasps, ``executed`` their count)."""

    object_name: str
    scene_seed: int
    views: int
    candidates: int = 0
    reason: str | None = None
    outcomes: dict[str, list[bool]] = field(default_factory=dict)
    seconds: dict[str, float] = field(default_factory=dict)

    def top1(self, scorer: str) -> bool:
        """Whether the scorer's best candidate held the object (False without candidates)."""
        return bool(self.outcomes.get(scorer)) and self.outcomes[scorer][0]

    def any_of_top(self, scorer: str, k: int) -> bool:
        """Whether one of the scorer's best ``k`` candidates held the object."""
        return any(self.outcomes.get(scorer, [])[:k])

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict."""
        return asdict(self)


@dataclass
class ObjectEvaluation:
    """One object's scenes (for every kept pose and number of views) and the seeds it had to
    skip with their reasons."""

    object_name: str
    scenes: list[SceneEvaluation]
    skipped: list[tuple[int, str]]


def _scorers(
    names: Sequence[str], seed: int, weights: str | os.PathLike[str] | None = None
) -> dict[str, Any]:
    from ipalm.grasping.scoring import GeometricScorer, RandomScorer

    out: dict[str, Any] = {}
    for name in names:
        if name == "random":
            out[name] = RandomScorer(seed)
        elif name == "geometric":
            out[name] = GeometricScorer()
        elif name == "learned":
            from ipalm.grasping.learned import LearnedScorer

            out[name] = LearnedScorer(weights_path=weights)
        else:
            raise ValueError(f"unknown scorer {name!r}: choose among {list(SCORER_NAMES)}")
    return out


def evaluate_scene(
    object_name: str,
    scene_seed: int,
    views: int,
    *,
    top_k: int = 5,
    scorers: Sequence[str] = SCORER_NAMES,
    gripper: str = DEFAULT_GRIPPER,
    weights: str | os.PathLike[str] | None = None,
    extra_scorers: Mapping[str, Any] | None = None,
) -> SceneEvaluation:
    """Evaluate every scorer on one scene (module docstring) with the registry's ``gripper``
    (sampled, scored, forced and executed with its geometry). The reason is set, and nothing
    executed, when the pose is unusable (the caller then tries another seed) or there is no
    candidate (a failure for every scorer). ``weights``: the learned scorer's weights file (None:
    the shipped weights). ``extra_scorers``: more scorers by name, ranked and executed as the
    named ones."""
    import pybullet as p

    from ipalm.grasping.candidates import (
        ObjectProperties,
        SamplerConfig,
        grip_force_for,
        sample_candidates,
    )
    from ipalm.grasping.cloud import build_cloud
    from ipalm.grasping.dataset import drop_and_settle, render_views
    from ipalm.grasping.execute import execute
    from ipalm.grasping.scoring import ScoringContext
    from ipalm.sim.assets import load_model
    from ipalm.sim.scene import Scene

    geometry = builtin_geometry(gripper)
    model = load_model(object_name)
    result = SceneEvaluation(model.name, scene_seed, views)
    by_name = _scorers(scorers, scene_seed, weights)
    for name, scorer in (extra_scorers or {}).items():
        if name in by_name:
            raise ValueError(f"extra scorer {name!r} shadows a named scorer")
        by_name[name] = scorer
    props = ObjectProperties(
        mass_kg=model.true_mass_kg, source="truth" if model.mass_known else "default"
    )
    with Scene(scene_seed, renderer="tiny") as scene:
        body, unusable = drop_and_settle(scene, model)
        if unusable is not None:
            result.reason = f"unusable pose: {unusable}"
            return result
        t = time.perf_counter()
        frames, target = render_views(scene, body, views, scene.rng)
        result.seconds["render"] = time.perf_counter() - t
        t = time.perf_counter()
        cloud = build_cloud(frames, target=target)
        result.seconds["cloud"] = time.perf_counter() - t
        if cloud.is_empty:
            result.reason = f"no candidate: empty cloud ({cloud.reason})"
            return result
        t = time.perf_counter()
        candidates = sample_candidates(
            cloud, SamplerConfig(seed=scene_seed, gripper=geometry), props
        )
        result.seconds["sampling"] = time.perf_counter() - t
        result.candidates = len(candidates)
        if len(candidates) == 0:
            result.reason = f"no candidate: {candidates.reason}"
            return result
        context = ScoringContext(cloud=cloud, properties=props)
        tops: dict[str, list[int]] = {}
        for name, scorer in by_name.items():
            t = time.perf_counter()
            scores = np.asarray(scorer.score(candidates, context), dtype=float)
            result.seconds[f"scoring_{name}"] = time.perf_counter() - t
            tops[name] = [int(i) for i in np.argsort(-scores, kind="stable")[:top_k]]
        held: dict[int, bool] = {}
        state = p.saveState(physicsClientId=scene.client)
        t = time.perf_counter()
        try:
            low, high = geometry.force_limits()
            for index in sorted({i for top in tops.values() for i in top}):
                candidate = candidates[index]
                force = grip_force_for(
                    props,
                    com_offset_m=candidate.features["com_distance"],
                    min_force=low,
                    max_force=high,
                )
                p.restoreState(state, physicsClientId=scene.client)
                held[index] = execute(
                    scene, body, candidate, grip_force=force, geometry=geometry
                ).success
        finally:
            p.removeState(state, physicsClientId=scene.client)
        result.seconds["execution"] = time.perf_counter() - t
        result.seconds["executed"] = float(len(held))
        result.outcomes = {name: [held[i] for i in top] for name, top in tops.items()}
    return result


def evaluate_object(
    object_name: str,
    poses: int,
    *,
    views: Sequence[int] = (1, 3),
    first_seed: int = 0,
    top_k: int = 5,
    max_tries: int = 40,
    scorers: Sequence[str] = SCORER_NAMES,
    gripper: str = DEFAULT_GRIPPER,
    weights: str | os.PathLike[str] | None = None,
    extra_scorers: Mapping[str, Any] | None = None,
) -> ObjectEvaluation:
    """The first ``poses`` usable poses of the object from ``first_seed`` on, each evaluated
    with every number of ``views`` by ``gripper`` (module docstring); at most ``max_tries``
    seeds. ``weights``: the learned scorer's weights file (None: the shipped weights);
    ``extra_scorers`` as ``evaluate_scene``'s."""
    scenes: list[SceneEvaluation] = []
    skipped: list[tuple[int, str]] = []
    kept = 0
    name = object_name
    for seed in range(first_seed, first_seed + max_tries):
        if kept == poses:
            break
        options: dict[str, Any] = {
            "top_k": top_k,
            "scorers": scorers,
            "gripper": gripper,
            "weights": weights,
            "extra_scorers": extra_scorers,
        }
        first = evaluate_scene(object_name, seed, views[0], **options)
        name = first.object_name
        if first.reason is not None and first.reason.startswith("unusable pose"):
            skipped.append((seed, first.reason))
            continue
        kept += 1
        scenes.append(first)
        scenes.extend(evaluate_scene(object_name, seed, v, **options) for v in views[1:])
    return ObjectEvaluation(name, scenes, skipped)


def evaluate_for_gripper(object_name: str, gripper: str, **options: Any) -> ObjectEvaluation:
    """``evaluate_object(object_name, gripper=gripper, **options)``: the job of one (object,
    gripper) pair, as ``bench/grasp.py --gripper`` hands them to its worker processes."""
    return evaluate_object(object_name, gripper=gripper, **options)


def wilson_interval(successes: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion ((0, 1) when ``n`` is 0)."""
    from scipy.stats import binomtest

    if n == 0:
        return 0.0, 1.0
    ci = binomtest(successes, n).proportion_ci(confidence_level=confidence, method="wilson")
    return float(ci.low), float(ci.high)
