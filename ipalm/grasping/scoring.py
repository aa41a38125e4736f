"""Scoring and ranking grasp candidates: a geometric score, a random baseline, a protocol.

A scorer is anything with ``score(candidates, context) -> np.ndarray`` (one float per
candidate, higher is better): ``Scorer``. ``rank(candidates, scorer)`` sorts by it.

``GeometricScorer`` is a weighted sum of normalised features (``GeometricWeights``, defaults
documented there and in ``docs/grasping.md``):

    score =   w_antipodal  * antipodality                 (mean cos at near and far contact)
            + w_fc         * clip(fc_margin, -1, 1)       (force-closure margin / atan(mu))
            + w_centre     * (1 - min(com_distance / centre_scale, 1))
            + w_above      * approach_up                  (1: straight down, 0: horizontal)
            + w_depth      * min(depth / pad_length, 1)
            + w_points     * min(points_between / points_scale, 1)
            - w_occ        * occ                          (share of the pads in unseen space)

``RandomScorer(seed)`` draws uniform scores from its own seeded generator (the baseline: a
uniformly random valid candidate).

For a learned scorer: ``closing_region_points(cloud, candidate, n)`` gives the points between
the pads in the gripper frame as an (n, 3) array (``closing_region_batch`` for all candidates
at once, (K, n, 3)), the input of a PointNet-like model.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from ipalm.grasping.candidates import (
    Candidate,
    GraspCandidates,
    ObjectProperties,
    SamplerConfig,
    grip_force_for,
    sample_candidates,
)
from ipalm.grasping.cloud import CloudConfig, FrameLike, ObjectCloud, build_cloud

__all__ = [
    "GeometricScorer",
    "GeometricWeights",
    "GraspProposal",
    "RandomScorer",
    "Scorer",
    "ScoringContext",
    "closing_region_batch",
    "closing_region_points",
    "propose",
    "rank",
]


@dataclass(frozen=True)
class ScoringContext:
    """What a scorer may use besides the candidates: the cloud and the assumed properties."""

    cloud: ObjectCloud | None = None
    properties: ObjectProperties = field(default_factory=ObjectProperties)


@runtime_checkable
class Scorer(Protocol):
    """Scores candidates: one float per candidate, higher is better."""

    def score(self, candidates: GraspCandidates, context: ScoringContext) -> np.ndarray:
        """(K,) scores of the K candidates."""
        ...


@dataclass(frozen=True)
class GeometricWeights:
    """The weights and scales of ``GeometricScorer`` (see the module docstring).

    Calibrated in simulation (``docs/grasping.md``): on 766 executed random candidates of 60
    single-view scenes (17 YCB objects, seeds 100-103) the centring term separated successes
    from failures most (mean 0.30 against 0.04), so it weighs most; the unseen share of the
    pads (``occ``) is the next strongest signal. Antipodality from the observed normals is
    noisy on thin walls and edges (normals smoothed over 8 mm) and gets a small weight; the
    force-closure margin, depth, approach from above and points between the pads break ties.
    """

    antipodal: float = 0.25
    fc_margin: float = 0.5
    centre: float = 2.0
    above: float = 0.3
    depth: float = 0.5
    points: float = 0.25
    occ: float = 1.0
    centre_scale: float = 0.05
    """com_distance (m) at which the centring term reaches 0."""
    points_scale: float = 30.0
    pad_length: float = 0.038


@dataclass(frozen=True)
class GeometricScorer:
    """The weighted geometric score of ``GeometricWeights``."""

    weights: GeometricWeights = field(default_factory=GeometricWeights)

    def terms(self, candidates: GraspCandidates) -> dict[str, np.ndarray]:
        """The weighted terms (K,) whose sum is the score, by name."""
        w = self.weights
        f = candidates.features
        return {
            "antipodal": w.antipodal * f["antipodality"],
            "fc_margin": w.fc_margin * np.clip(f["fc_margin"], -1.0, 1.0),
            "centre": w.centre * (1.0 - np.minimum(f["com_distance"] / w.centre_scale, 1.0)),
            "above": w.above * np.clip(f["approach_up"], 0.0, 1.0),
            "depth": w.depth * np.minimum(f["depth"] / w.pad_length, 1.0),
            "points": w.points * np.minimum(f["points_between"] / w.points_scale, 1.0),
            "occ": -w.occ * f["occ"],
        }

    def score(self, candidates: GraspCandidates, context: ScoringContext) -> np.ndarray:
        """The sum of ``terms`` per candidate."""
        if len(candidates) == 0:
            return np.zeros(0)
        return np.asarray(np.sum(list(self.terms(candidates).values()), axis=0), dtype=float)


class RandomScorer:
    """Uniform random scores from a generator seeded once: the same seed gives the same
    sequence of scores."""

    def __init__(self, seed: int = 0) -> None:
        self.seed = seed
        self.rng = np.random.default_rng(seed)

    def score(self, candidates: GraspCandidates, context: ScoringContext) -> np.ndarray:
        """(K,) uniform draws in [0, 1)."""
        return np.asarray(self.rng.random(len(candidates)), dtype=float)


def rank(
    candidates: GraspCandidates,
    scorer: Scorer | None = None,
    context: ScoringContext | None = None,
) -> GraspCandidates:
    """The candidates sorted by descending score (``scores`` set); default scorer geometric.

    The context defaults to the candidates' own cloud and assumed properties. Ties keep the
    sampler's order (a stable sort).
    """
    s = scorer if scorer is not None else GeometricScorer()
    ctx = context or ScoringContext(cloud=candidates.cloud, properties=candidates.properties)
    scores = np.asarray(s.score(candidates, ctx), dtype=float).reshape(-1)
    if len(scores) != len(candidates):
        raise ValueError(f"the scorer returned {len(scores)} scores for {len(candidates)}")
    order = np.argsort(-scores, kind="stable")
    out = candidates.subset(order)
    out.scores = scores[order]
    return out


def _cloud_points(cloud: ObjectCloud | np.ndarray) -> np.ndarray:
    if isinstance(cloud, ObjectCloud):
        pts = cloud.points
        if len(cloud.obstacles):
            pts = np.concatenate([pts, cloud.obstacles])
        return np.asarray(pts, dtype=np.float64)
    return np.asarray(cloud, dtype=np.float64).reshape(-1, 3)


def _region_mask(
    local: np.ndarray, opening: np.ndarray, pad_width: float, pad_length: float, margin: float
) -> np.ndarray:
    """(K, N) whether local points lie in the closing region of each candidate."""
    return np.asarray(
        (np.abs(local[..., 0]) <= pad_width / 2 + margin)
        & (np.abs(local[..., 1]) <= opening[:, None] / 2 + margin)
        & (np.abs(local[..., 2]) <= pad_length / 2 + margin)
    )


def closing_region_batch(
    cloud: ObjectCloud | np.ndarray,
    candidates: GraspCandidates,
    n: int = 128,
    *,
    margin: float = 0.0,
    rng: np.random.Generator | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The points inside each candidate's closing region, in its gripper frame.

    The closing region is the box between the pads: |x| <= pad width / 2, |y| <= opening / 2,
    |z| <= pad length / 2 (plus ``margin``), in the tool frame (x along the pads, y closing,
    z approach, origin at the TCP). Returns ``(points, counts)``: (K, n, 3) float32, each row
    ``n`` points drawn from the region (without replacement when it holds at least ``n``,
    with replacement otherwise; zeros when it is empty), and (K,) the number of points in
    the region. ``cloud`` is an ``ObjectCloud`` (object and obstacle points) or an (N, 3)
    array of world points. Draws come from ``rng`` (default ``default_rng(0)``).
    """
    gen = rng if rng is not None else np.random.default_rng(0)
    pts = _cloud_points(cloud)
    k = len(candidates)
    out = np.zeros((k, n, 3), dtype=np.float32)
    counts = np.zeros(k, dtype=np.int64)
    if k == 0 or len(pts) == 0 or n <= 0:
        return out, counts
    g = candidates.config.gripper
    half_x = g.pad_width / 2 + margin
    half_z = g.pad_length / 2 + margin
    chunk = max(1, 2_000_000 // len(pts))
    for start in range(0, k, chunk):
        stop = min(k, start + chunk)
        rot = candidates.rotation[start:stop]
        pos = candidates.position[start:stop]
        # (p - t) . r_i for each tool axis r_i: one (k, 3) x (3, N) product per axis, about
        # three times faster than the batched (k, N, 3) x (3, 3) product
        lx, ly, lz = (
            rot[:, :, i] @ pts.T - np.sum(pos * rot[:, :, i], axis=1)[:, None] for i in range(3)
        )
        half_y = candidates.opening[start:stop, None] / 2 + margin
        mask = (np.abs(lx) <= half_x) & (np.abs(ly) <= half_y) & (np.abs(lz) <= half_z)
        for j in range(stop - start):
            idx = np.flatnonzero(mask[j])
            counts[start + j] = len(idx)
            if len(idx) == 0:
                continue
            pick = idx[gen.choice(len(idx), size=n, replace=len(idx) < n)]
            out[start + j] = np.stack([lx[j, pick], ly[j, pick], lz[j, pick]], axis=1)
    return out, counts


def closing_region_points(
    cloud: ObjectCloud | np.ndarray,
    candidate: Candidate,
    n: int = 128,
    *,
    pad_width: float = 0.022,
    pad_length: float = 0.038,
    margin: float = 0.0,
    rng: np.random.Generator | None = None,
) -> np.ndarray:
    """(n, 3) float32 points inside one candidate's closing region, in its gripper frame.

    As ``closing_region_batch`` for a single ``Candidate`` (pad sizes default to the 2F-85's);
    zeros when the region is empty.
    """
    gen = rng if rng is not None else np.random.default_rng(0)
    pts = _cloud_points(cloud)
    out = np.zeros((n, 3), dtype=np.float32)
    if len(pts) == 0 or n <= 0:
        return out
    rot = candidate.rotation()
    local = (pts - np.asarray(candidate.position)) @ rot
    mask = _region_mask(local[None], np.array([candidate.opening]), pad_width, pad_length, margin)[
        0
    ]
    inside = local[mask]
    if len(inside) == 0:
        return out
    pick = gen.choice(len(inside), size=n, replace=len(inside) < n)
    return np.asarray(inside[pick], dtype=np.float32)


@dataclass
class GraspProposal:
    """The result of ``propose``: the ranked candidates, the cloud, the grip force to use,
    the properties assumed and the seconds per stage (``cloud``, ``sampling``, ``scoring``)."""

    candidates: GraspCandidates
    cloud: ObjectCloud
    grip_force: float
    properties: ObjectProperties
    timings: dict[str, float]

    @property
    def best(self) -> Candidate | None:
        """The top-ranked candidate, or None when there is none (see ``reason``)."""
        return self.candidates[0] if len(self.candidates) else None

    @property
    def reason(self) -> str | None:
        """Why there is no candidate (None when there is one)."""
        return self.candidates.reason


def propose(
    frames: FrameLike | Sequence[FrameLike],
    *,
    properties: ObjectProperties | None = None,
    scorer: Scorer | None = None,
    cloud_config: CloudConfig | None = None,
    sampler_config: SamplerConfig | None = None,
    target: Sequence[float] | np.ndarray | None = None,
) -> GraspProposal:
    """Depth frames -> cloud -> candidates -> ranking -> grip force, in one call.

    The grip force is ``grip_force_for(properties, com_offset_m=...)`` with the top
    candidate's ``com_distance`` (``MIN_GRIP_FORCE`` when there is no candidate).
    """
    t0 = time.perf_counter()
    cloud = build_cloud(frames, cloud_config, target=target)
    t1 = time.perf_counter()
    result = propose_cloud(
        cloud, properties=properties, scorer=scorer, sampler_config=sampler_config
    )
    result.timings = {"cloud": t1 - t0, **result.timings, "total": time.perf_counter() - t0}
    return result


def propose_cloud(
    cloud: ObjectCloud,
    *,
    properties: ObjectProperties | None = None,
    scorer: Scorer | None = None,
    sampler_config: SamplerConfig | None = None,
) -> GraspProposal:
    """An object cloud -> candidates -> ranking -> grip force (``propose`` without the cloud
    stage): the grip force is clamped to the candidates' gripper's ``force_limits``."""
    props = properties or ObjectProperties()
    t1 = time.perf_counter()
    candidates = sample_candidates(cloud, sampler_config, props)
    t2 = time.perf_counter()
    ranked = rank(candidates, scorer)
    t3 = time.perf_counter()
    offset = float(ranked.features["com_distance"][0]) if len(ranked) else 0.0
    low, high = candidates.config.gripper.force_limits()
    force = grip_force_for(props, com_offset_m=offset, min_force=low, max_force=high)
    ranked.assumed["grip_force_n"] = force
    ranked.assumed["com_offset_m"] = offset
    return GraspProposal(
        candidates=ranked,
        cloud=cloud,
        grip_force=force,
        properties=props,
        timings={"sampling": t2 - t1, "scoring": t3 - t2, "total": t3 - t1},
    )
