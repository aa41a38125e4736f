"""Antipodal grasp candidates for a parallel-jaw gripper from an object cloud (GPD-like).

Conventions (those of ``ipalm.sim.gripper.Gripper``): a grasp is the pose of the gripper's
tool frame (TCP), midway between the two pads' centres, with **+z the approach direction**
(palm towards fingertips), **+y the closing axis** (the "left" jaw at +y moves towards -y) and
**+x = y x z** along the pads' width. Positions are in metres in the world frame, orientations
xyzw quaternions.

The sampler (``sample_candidates``), fully vectorised over all seeds x closing axes x
approaches x depths:

1. **Seeds**: ``n_seeds`` observed object points drawn with the config's seeded generator.
2. **Closing axis**: -n at the seed (into the object), plus ``n_tilts - 1`` random tilts of up
   to ``tilt_fraction`` x the friction cone's half-angle atan(mu). Only the seed contact has to
   be observed; the far contact is wherever the observed extent ends.
3. **Approaches**: perpendicular to the closing axis, at ``approach_angles_deg`` from the
   most downward such direction (default -90, -60, -30, 0, 30, 60, 90 deg: from above,
   oblique, and from the side, horizontal at +-90), so none comes from below (approach . up
   <= 0). A tilted or side approach is kept only where the table allows: the ``table`` check
   below rejects any pose whose pads, phalanges or palm would come within
   ``table_clearance`` of the table plane, and the ``collision`` check any whose swept
   fingers or palm would meet the object's other points.
4. **Depths**: the TCP ``depth_offsets`` metres along the approach from the seed (the seed
   always lies within the pads' length).
5. **Centring**: in the fingers' swept column (|x| <= pad width / 2, from ``pregrasp`` metres
   back to the fingertips), the points between y = -5 mm and the stroke + 2 cm give the
   observed extent [y_min, y_max] along the closing axis; the TCP is moved to its middle,
   ``width`` = y_max - y_min, and the jaws open to ``opening`` = min(stroke, width + 2
   ``finger_clearance``).
6. **Checks** (a failing candidate is dropped and counted in ``rejected``):
   ``too_wide`` (width > stroke - 2 ``min_clearance``); ``table`` (a pad, proximal phalanx or
   the palm comes within ``table_clearance`` of the table plane); ``collision`` (a cloud or
   obstacle point inside a pad's or phalanx's volume swept from the pre-grasp pose, or inside
   the palm's); ``empty`` (fewer than ``min_points_between`` points between the pads);
   ``unseen`` (``occ`` > ``max_occ`` or ``occ_inside`` > ``max_occ_inside``).
7. **Unseen space**, from the views' depth images: ``occ`` is the share of the pads' volume
   (3 x 2 x 4 sample points per pad) that no camera saw to be free (behind every camera's
   observed depth surface, or outside its image); ``occ_inside`` the share that is unseen
   *and* inside the object's support hull (the convex hull of the observed points and their
   shadows on the table), i.e. most likely inside the object: under its visible top, in its
   hidden bottom. A pad there would land in the object instead of beside it, the commonest
   single-view failure.

Bad input never raises: ``GraspCandidates.reason`` says why the result is empty (no object
points, too few points or too small for the gripper, wider than the stroke everywhere, ...).

Properties: ``ObjectProperties`` (mass, friction) is what a proposal assumes;
``required_grip_force`` and ``friction_cone_half_angle`` turn it into the grip force and the
cone (the formula is in ``required_grip_force``'s docstring and ``docs/grasping.md``).
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from ipalm.graph.grippers import GripperSpec
from ipalm.grasping.cloud import ObjectCloud

__all__ = [
    "DEFAULT_MASS_KG",
    "DEFAULT_SHAKE_ACCELERATION",
    "FEATURES",
    "GRAVITY",
    "MAX_GRIP_FORCE",
    "MIN_GRIP_FORCE",
    "PAD_TORSION_RADIUS",
    "REJECTIONS",
    "SIM_MAX_GRIP_FORCE",
    "Candidate",
    "GraspCandidates",
    "GripperGeometry",
    "ObjectProperties",
    "SamplerConfig",
    "candidate_features",
    "describe",
    "friction_cone_half_angle",
    "grip_force_for",
    "pad_sample_points",
    "quaternions_from_matrices",
    "required_grip_force",
    "sample_candidates",
    "shake_acceleration",
    "support_hull",
]

GRAVITY = 9.81
"""Standard gravity (m/s^2), as simulated by ``ipalm.sim.scene``."""

DEFAULT_MASS_KG = 0.5
"""The mass assumed for the grip force when none is known (a typical YCB object)."""

MIN_GRIP_FORCE = 20.0
MAX_GRIP_FORCE = 235.0
"""The Robotiq 2F-85's grip-force range (N per jaw)."""

SIM_MAX_GRIP_FORCE = 100.0
"""The default upper clamp of ``grip_force_for``: above about 100 N per jaw PyBullet's joint
limits give way under the simulated gripper's force control (a 209 N grip closed the jaws
156 mm past their limit), and a grasp needing that much is a bad grasp anyway."""

PAD_TORSION_RADIUS = 0.0133
"""Mean distance (m) of a pad's 2 x 3 contact points (``ipalm.sim.gripper.pad_contact_grid``:
x = +-7 mm, z = -15, 0, 15 mm) from the pad's centre: a pad pressing with F resists a torque
about the closing axis of up to mu F times this radius."""


def shake_acceleration(
    *,
    amplitude_m: float = 0.03,
    frequency_hz: float = 1.5,
    rock_deg: float = 20.0,
    rock_hz: float = 1.0,
    lever_m: float = 0.05,
) -> float:
    """Peak acceleration (m/s^2) of a sinusoidal shake: translation A (2 pi f)^2 plus the
    tangential acceleration of rocking, theta (2 pi f_r)^2 at ``lever_m`` from the axis."""
    translation = amplitude_m * (2 * math.pi * frequency_hz) ** 2
    rocking = math.radians(rock_deg) * (2 * math.pi * rock_hz) ** 2 * lever_m
    return translation + rocking


DEFAULT_SHAKE_ACCELERATION = shake_acceleration()
"""The peak acceleration of ``execute``'s default shake (+-3 cm at 1.5 Hz, +-20 deg at 1 Hz
5 cm from the axis): 3.35 m/s^2."""


def friction_cone_half_angle(mu: float) -> float:
    """The friction cone's half-angle atan(mu) (radians) for a Coulomb coefficient mu > 0."""
    if not mu > 0:
        raise ValueError(f"the friction coefficient must be positive, got {mu}")
    return math.atan(mu)


def required_grip_force(
    mass_kg: float,
    mu: float,
    *,
    acceleration: float = DEFAULT_SHAKE_ACCELERATION,
    safety: float = 1.5,
    com_offset_m: float = 0.0,
    torsion_radius_m: float = PAD_TORSION_RADIUS,
    g: float = GRAVITY,
) -> float:
    """The normal force per jaw (N) a parallel-jaw grasp needs to hold an object.

    Two pads each press with F; Coulomb friction gives at most 2 mu F of tangential force and
    at most 2 mu F rho of torque about the closing axis (rho ``torsion_radius_m``, the pad's
    contact spread). Holding against gravity plus a peak shake acceleration a needs a
    tangential force m (g + a), and a centre of mass ``com_offset_m`` = d off the closing axis
    adds a torque m (g + a) d. With the linear (conservative) combination of the two friction
    limits, |f| / (2 mu F) + |tau| / (2 mu F rho) <= 1:

        F >= safety * m (g + a) / (2 mu) * (1 + d / rho)

    With d = 0 this is the textbook F >= m (g + a) / (2 mu) times the safety factor.
    """
    if mass_kg < 0:
        raise ValueError(f"the mass must not be negative, got {mass_kg}")
    if not mu > 0:
        raise ValueError(f"the friction coefficient must be positive, got {mu}")
    if not torsion_radius_m > 0:
        raise ValueError("the torsion radius must be positive")
    factor = 1.0 + max(com_offset_m, 0.0) / torsion_radius_m
    return safety * mass_kg * (g + acceleration) / (2.0 * mu) * factor


@dataclass(frozen=True)
class ObjectProperties:
    """The physical properties a grasp proposal assumes (and records).

    ``mass_kg`` None means unknown (``DEFAULT_MASS_KG`` is used for the force); ``friction``
    the Coulomb coefficient between pad and object (PyBullet multiplies the two bodies'
    coefficients: the YCB models' 0.5 x the pads' 1.0 = 0.5); ``source`` where the values come
    from (e.g. ``"default"``, ``"prior"``, ``"measured"``).
    """

    mass_kg: float | None = None
    friction: float = 0.5
    source: str = "default"

    def cone_half_angle(self) -> float:
        """atan(friction), radians."""
        return friction_cone_half_angle(self.friction)


def grip_force_for(
    properties: ObjectProperties,
    *,
    com_offset_m: float = 0.0,
    acceleration: float = DEFAULT_SHAKE_ACCELERATION,
    safety: float = 1.5,
    min_force: float = MIN_GRIP_FORCE,
    max_force: float = SIM_MAX_GRIP_FORCE,
) -> float:
    """``required_grip_force`` for the properties (default mass when unknown), clamped to the
    gripper's range [``min_force``, ``max_force``]."""
    mass = properties.mass_kg if properties.mass_kg is not None else DEFAULT_MASS_KG
    force = required_grip_force(
        mass,
        properties.friction,
        acceleration=acceleration,
        safety=safety,
        com_offset_m=com_offset_m,
    )
    return float(min(max(force, min_force), max_force))


@dataclass(frozen=True)
class GripperGeometry:
    """The parallel jaw's geometry in its tool frame, and its force limits (defaults:
    ``ipalm.sim.gripper``'s 2F-85, which is the registry's ``robotiq_2f85``; ``from_spec``
    builds one from any registered gripper).

    Pads: ``pad_width`` along x, ``pad_thickness`` outward along y from the inner face,
    ``pad_length`` along z centred on the TCP. Proximal phalanges: ``proximal_length`` above
    the pads (towards the palm), recessed ``proximal_recess`` outward, as thick as a pad. Palm:
    ``palm_size`` (x, y, z), its underside ``pad_length / 2 + proximal_length`` behind the TCP.
    Forces (N per jaw): ``min_force`` the smallest the jaws can grip with, ``holding_force``
    the largest a planner may ask them to hold (``force_limits``).
    """

    stroke: float = 0.085
    pad_width: float = 0.022
    pad_length: float = 0.038
    pad_thickness: float = 0.008
    proximal_length: float = 0.020
    proximal_recess: float = 0.010
    palm_size: tuple[float, float, float] = (0.075, 0.150, 0.060)
    name: str = "robotiq_2f85"
    min_force: float = MIN_GRIP_FORCE
    holding_force: float = MAX_GRIP_FORCE

    @classmethod
    def from_spec(cls, spec: GripperSpec) -> GripperGeometry:
        """The geometry of a registered gripper: its stroke, pads (``pad_height_m`` is the
        pad's length along the approach), fingers (the proximal part is ``finger_depth_m``
        less the pad, rounded to the nanometre), palm and forces; pad thickness and recess are
        the simulated model's."""
        x, y, z = spec.palm_size_m
        return cls(
            stroke=spec.stroke_m,
            pad_width=spec.pad_width_m,
            pad_length=spec.pad_height_m,
            proximal_length=round(spec.finger_depth_m - spec.pad_height_m, 9),
            palm_size=(x, y, z),
            name=spec.name,
            min_force=spec.min_force_n if spec.min_force_n is not None else 0.0,
            holding_force=spec.holding_force_n,
        )

    def force_limits(self) -> tuple[float, float]:
        """The range ``grip_force_for`` clamps to for this gripper: from its minimum force to
        its holding force, capped at ``SIM_MAX_GRIP_FORCE`` (what the simulation holds)."""
        high = min(self.holding_force, SIM_MAX_GRIP_FORCE)
        return min(self.min_force, high), high

    @property
    def finger_depth(self) -> float:
        """From the fingertips to the palm's underside (m): how deep an object can go in."""
        return self.pad_length + self.proximal_length

    @property
    def palm_offset(self) -> float:
        """Distance from the TCP back to the palm's underside (m)."""
        return self.pad_length / 2 + self.proximal_length


REJECTIONS = ("too_wide", "table", "collision", "empty", "unseen")
"""The sampler's rejection causes, in the order they are tested."""


@dataclass(frozen=True)
class SamplerConfig:
    """Parameters of ``sample_candidates`` (lengths in metres, angles in degrees)."""

    n_seeds: int = 100
    n_tilts: int = 2
    tilt_fraction: float = 0.5
    approach_angles_deg: tuple[float, ...] = (-90.0, -60.0, -30.0, 0.0, 30.0, 60.0, 90.0)
    """Approach directions, degrees from the most downward direction perpendicular to the
    closing axis: 0 from above (straight down when the closing axis is horizontal), +-90
    horizontal (a side grasp); never from below."""
    depth_offsets: tuple[float, ...] = (-0.015, 0.0, 0.015)
    finger_clearance: float = 0.012
    min_clearance: float = 0.003
    table_clearance: float = 0.003
    column_margin: float = 0.002
    """Added to the pads' half-width for the swept column (noise and voxel size)."""
    pregrasp: float = 0.10
    min_points_between: int = 5
    max_collision_points: int = 0
    max_occ: float = 0.45
    unseen_tolerance: float = 0.004
    max_occ_inside: float = 0.1
    hull_margin: float = 0.002
    """A pad point counts as inside the support hull when it is this far inside every facet."""
    far_band: float = 0.006
    """Points within this of y_min / y_max between the pads are the near / far contact."""
    min_points: int = 20
    min_object_size: float = 0.005
    chunk_elements: int = 1_000_000
    max_geometry_points: int = 2500
    """Above this many object and obstacle points the geometry checks run on a coarser voxel
    grid (spacing grown until at most this many remain, never above ``max_voxel``); seeds are
    still drawn from every point. The cost of the sampler grows with the points."""
    max_voxel: float = 0.005
    seed: int = 0
    gripper: GripperGeometry = field(default_factory=GripperGeometry)


@dataclass(frozen=True)
class Candidate:
    """One grasp: the TCP pose (world), its axes, the jaws' width and opening, the features.

    ``width`` is the observed extent between the pads along the closing axis (m), ``opening``
    the jaw opening to approach with (m). ``features`` are those of ``GraspCandidates``;
    ``score`` is set once ranked. ``index`` is the position in the ``GraspCandidates`` it came
    from.
    """

    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float]
    approach: tuple[float, float, float]
    closing: tuple[float, float, float]
    width: float
    opening: float
    features: dict[str, float]
    score: float | None = None
    index: int = -1

    def rotation(self) -> np.ndarray:
        """The 3 x 3 rotation whose columns are the tool x, y (closing) and z (approach)."""
        y = np.asarray(self.closing)
        z = np.asarray(self.approach)
        return np.column_stack([np.cross(y, z), y, z])

    def world_from_gripper(self) -> np.ndarray:
        """The 4 x 4 pose of the tool frame in the world."""
        t = np.eye(4)
        t[:3, :3] = self.rotation()
        t[:3, 3] = self.position
        return t

    def pregrasp_position(self, distance: float = 0.10) -> tuple[float, float, float]:
        """The TCP ``distance`` metres back along the approach."""
        p = np.asarray(self.position) - distance * np.asarray(self.approach)
        return (float(p[0]), float(p[1]), float(p[2]))


@dataclass
class GraspCandidates:
    """A set of candidates as arrays (K rows), the cloud they came from and what was assumed.

    ``position`` (K, 3) TCP, ``orientation`` (K, 4) xyzw, ``rotation`` (K, 3, 3) (columns: tool
    x, closing y, approach z), ``width``/``opening`` (K,), ``features`` name -> (K,) float
    arrays (see ``docs/grasping.md``), ``scores`` (K,) once ranked (descending then).
    ``reason`` says why the set is empty (None otherwise), ``rejected`` counts the dropped
    samples per cause, ``properties`` and ``assumed`` the property values used,
    ``timings`` seconds per stage.
    """

    position: np.ndarray
    orientation: np.ndarray
    rotation: np.ndarray
    width: np.ndarray
    opening: np.ndarray
    features: dict[str, np.ndarray]
    cloud: ObjectCloud | None = None
    properties: ObjectProperties = field(default_factory=ObjectProperties)
    assumed: dict[str, float] = field(default_factory=dict)
    config: SamplerConfig = field(default_factory=SamplerConfig)
    reason: str | None = None
    rejected: dict[str, int] = field(default_factory=dict)
    sampled: int = 0
    scores: np.ndarray | None = None
    timings: dict[str, float] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.position)

    def __bool__(self) -> bool:
        return len(self) > 0

    def __iter__(self) -> Iterator[Candidate]:
        for i in range(len(self)):
            yield self[i]

    def __getitem__(self, i: int) -> Candidate:
        n = len(self)
        if not -n <= i < n:
            raise IndexError(f"candidate {i} of {n}")
        i = i % n
        p, q, r = self.position[i], self.orientation[i], self.rotation[i]
        return Candidate(
            position=(float(p[0]), float(p[1]), float(p[2])),
            orientation=(float(q[0]), float(q[1]), float(q[2]), float(q[3])),
            approach=(float(r[0, 2]), float(r[1, 2]), float(r[2, 2])),
            closing=(float(r[0, 1]), float(r[1, 1]), float(r[2, 1])),
            width=float(self.width[i]),
            opening=float(self.opening[i]),
            features={k: float(v[i]) for k, v in self.features.items()},
            score=None if self.scores is None else float(self.scores[i]),
            index=i,
        )

    @property
    def approach(self) -> np.ndarray:
        """(K, 3) approach directions (tool +z)."""
        return np.asarray(self.rotation[:, :, 2])

    @property
    def closing(self) -> np.ndarray:
        """(K, 3) closing axes (tool +y)."""
        return np.asarray(self.rotation[:, :, 1])

    def subset(self, index: np.ndarray | Sequence[int]) -> GraspCandidates:
        """The candidates at ``index`` (an integer array or a boolean mask), in that order."""
        idx = np.asarray(index)
        return replace(
            self,
            position=self.position[idx],
            orientation=self.orientation[idx],
            rotation=self.rotation[idx],
            width=self.width[idx],
            opening=self.opening[idx],
            features={k: v[idx] for k, v in self.features.items()},
            scores=None if self.scores is None else self.scores[idx],
        )

    def top(self, k: int) -> GraspCandidates:
        """The first ``k`` candidates (the best ``k`` once ranked)."""
        return self.subset(np.arange(min(k, len(self))))


def quaternions_from_matrices(rot: np.ndarray) -> np.ndarray:
    """xyzw unit quaternions (K, 4) of rotation matrices (K, 3, 3), vectorised (Shepperd)."""
    m = np.asarray(rot, dtype=np.float64).reshape(-1, 3, 3)
    tr = m[:, 0, 0] + m[:, 1, 1] + m[:, 2, 2]
    cand = np.stack([tr, m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]], axis=1)
    k = np.argmax(cand, axis=1)
    q = np.empty((len(m), 4))
    for case in range(4):
        s = k == case
        if not s.any():
            continue
        a = m[s]
        if case == 0:
            r = np.sqrt(1.0 + tr[s]) * 2
            q[s] = np.stack(
                [
                    (a[:, 2, 1] - a[:, 1, 2]) / r,
                    (a[:, 0, 2] - a[:, 2, 0]) / r,
                    (a[:, 1, 0] - a[:, 0, 1]) / r,
                    r / 4,
                ],
                axis=1,
            )
        elif case == 1:
            r = np.sqrt(1.0 + a[:, 0, 0] - a[:, 1, 1] - a[:, 2, 2]) * 2
            q[s] = np.stack(
                [
                    r / 4,
                    (a[:, 0, 1] + a[:, 1, 0]) / r,
                    (a[:, 0, 2] + a[:, 2, 0]) / r,
                    (a[:, 2, 1] - a[:, 1, 2]) / r,
                ],
                axis=1,
            )
        elif case == 2:
            r = np.sqrt(1.0 + a[:, 1, 1] - a[:, 0, 0] - a[:, 2, 2]) * 2
            q[s] = np.stack(
                [
                    (a[:, 0, 1] + a[:, 1, 0]) / r,
                    r / 4,
                    (a[:, 1, 2] + a[:, 2, 1]) / r,
                    (a[:, 0, 2] - a[:, 2, 0]) / r,
                ],
                axis=1,
            )
        else:
            r = np.sqrt(1.0 + a[:, 2, 2] - a[:, 0, 0] - a[:, 1, 1]) * 2
            q[s] = np.stack(
                [
                    (a[:, 0, 2] + a[:, 2, 0]) / r,
                    (a[:, 1, 2] + a[:, 2, 1]) / r,
                    r / 4,
                    (a[:, 1, 0] - a[:, 0, 1]) / r,
                ],
                axis=1,
            )
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 3] < 0] *= -1
    return q


FEATURES = (
    "antipodal_seed",
    "antipodal_near",
    "antipodal_far",
    "far_observed",
    "antipodality",
    "fc_margin",
    "com_distance",
    "approach_up",
    "depth",
    "points_between",
    "occ",
    "occ_inside",
    "table_clearance",
    "height",
    "seed_index",
)
"""The feature names of every ``GraspCandidates`` (each a (K,) float array)."""


def _empty(
    reason: str,
    cloud: ObjectCloud | None,
    properties: ObjectProperties,
    config: SamplerConfig,
    *,
    rejected: dict[str, int] | None = None,
    sampled: int = 0,
    timings: dict[str, float] | None = None,
) -> GraspCandidates:
    return GraspCandidates(
        position=np.zeros((0, 3)),
        orientation=np.zeros((0, 4)),
        rotation=np.zeros((0, 3, 3)),
        width=np.zeros(0),
        opening=np.zeros(0),
        features={k: np.zeros(0) for k in FEATURES},
        cloud=cloud,
        properties=properties,
        assumed=_assumed(properties),
        config=config,
        reason=reason,
        rejected=rejected or {k: 0 for k in REJECTIONS},
        sampled=sampled,
        timings=timings or {},
    )


def _assumed(properties: ObjectProperties) -> dict[str, float]:
    mass = properties.mass_kg if properties.mass_kg is not None else DEFAULT_MASS_KG
    valid = properties.friction > 0 and mass >= 0
    return {
        "mass_kg": float(mass),
        "mass_known": float(properties.mass_kg is not None),
        "friction": float(properties.friction),
        "cone_half_angle_rad": (
            friction_cone_half_angle(properties.friction) if properties.friction > 0 else math.nan
        ),
        "grip_force_n": grip_force_for(properties) if valid else math.nan,
    }


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return np.asarray(v / np.maximum(n, 1e-12), dtype=np.float64)


def _closing_axes(
    normals: np.ndarray, n_tilts: int, max_tilt: float, rng: np.random.Generator
) -> np.ndarray:
    """(S, T, 3): -n, then T - 1 random tilts of up to ``max_tilt`` radians."""
    c0 = _unit(-normals)
    out = [c0]
    for _ in range(max(n_tilts, 1) - 1):
        w = rng.standard_normal(c0.shape)
        w = _unit(w - c0 * np.sum(w * c0, axis=1, keepdims=True))
        angle = rng.uniform(0.0, max_tilt, (len(c0), 1))
        out.append(_unit(c0 * np.cos(angle) + np.cross(w, c0) * np.sin(angle)))
    return np.stack(out, axis=1)


def _frames(closing: np.ndarray, up: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """(C, A, 3, 3) tool rotations: columns x, y = closing, z = approach; the approaches are
    perpendicular to the closing axis at ``angles`` from its most downward direction."""
    c = closing
    down = -up
    d = down[None, :] - c * (c @ down)[:, None]
    dn = np.linalg.norm(d, axis=1)
    flat = dn < 1e-3  # closing axis vertical: every perpendicular direction is horizontal
    if flat.any():
        ref = np.array([1.0, 0.0, 0.0])
        alt = np.cross(c[flat], ref)
        bad = np.linalg.norm(alt, axis=1) < 1e-3
        alt[bad] = np.cross(c[flat][bad], np.array([0.0, 1.0, 0.0]))
        d[flat] = alt
    d = _unit(d)
    e = np.cross(c, d)
    ca = np.cos(angles)[None, :, None]
    sa = np.sin(angles)[None, :, None]
    z = ca * d[:, None, :] + sa * e[:, None, :]  # (C, A, 3)
    y = np.broadcast_to(c[:, None, :], z.shape)
    x = np.cross(y, z)
    return np.stack([x, y, z], axis=-1)


def sample_candidates(
    cloud: ObjectCloud,
    config: SamplerConfig | None = None,
    properties: ObjectProperties | None = None,
) -> GraspCandidates:
    """Sample, centre, check and describe antipodal grasps of the cloud's object.

    See the module docstring for the algorithm. ``properties.friction`` sets the friction cone
    (tilts, force-closure margin); the properties are recorded in the result (``assumed``).
    Never raises on bad input: an empty result carries a ``reason``.
    """
    cfg = config or SamplerConfig()
    props = properties or ObjectProperties()
    g = cfg.gripper
    t0 = time.perf_counter()
    if not props.friction > 0:
        return _empty(
            f"the friction coefficient must be positive, got {props.friction}", cloud, props, cfg
        )
    if props.mass_kg is not None and not props.mass_kg >= 0:
        return _empty(f"the mass must not be negative, got {props.mass_kg}", cloud, props, cfg)
    if cloud.is_empty:
        why = cloud.reason or "the cloud has no points"
        return _empty(f"no object points: {why}", cloud, props, cfg)
    pts = np.asarray(cloud.points, dtype=np.float64)
    nrm = _unit(np.asarray(cloud.normals, dtype=np.float64))
    if len(pts) < cfg.min_points:
        return _empty(
            f"too few object points to grasp ({len(pts)} < {cfg.min_points})", cloud, props, cfg
        )
    size = float(np.max(pts.max(axis=0) - pts.min(axis=0)))
    if size < cfg.min_object_size:
        return _empty(
            f"the object is {size * 1000:.1f} mm across, smaller than the gripper can grasp"
            f" (minimum {cfg.min_object_size * 1000:.0f} mm)",
            cloud,
            props,
            cfg,
        )
    alpha = friction_cone_half_angle(props.friction)

    rng = np.random.default_rng(cfg.seed)
    up = (
        np.asarray(cloud.table_plane[:3], dtype=np.float64)
        if cloud.table_plane is not None
        else np.array([0.0, 0.0, 1.0])
    )
    seeds = rng.choice(len(pts), size=min(cfg.n_seeds, len(pts)), replace=False)
    axes = _closing_axes(nrm[seeds], cfg.n_tilts, cfg.tilt_fraction * alpha, rng)  # (S, T, 3)
    t_count = axes.shape[1]
    angles = np.radians(np.asarray(cfg.approach_angles_deg, dtype=np.float64))
    rot = _frames(axes.reshape(-1, 3), up, angles)  # (S*T, A, 3, 3)
    rot = rot.reshape(-1, 3, 3)
    frame_seed = np.repeat(seeds, t_count * len(angles))
    origin = pts[frame_seed]
    depths = np.asarray(cfg.depth_offsets, dtype=np.float64)
    timings: dict[str, float] = {"setup": time.perf_counter() - t0}

    obstacles = np.asarray(cloud.obstacles, dtype=np.float64).reshape(-1, 3)
    obstacle_normals = np.asarray(cloud.obstacle_normals, dtype=np.float64).reshape(-1, 3)
    if len(obstacle_normals) != len(obstacles):
        obstacle_normals = np.zeros_like(obstacles)
    q_pts = np.concatenate([pts, obstacles]) if len(obstacles) else pts
    q_nrm = np.concatenate([nrm, _unit(obstacle_normals)]) if len(obstacles) else nrm
    t = time.perf_counter()
    # every frame's seed must be among the geometry points (its frame is never empty)
    q_pts, q_nrm = _thin(
        q_pts, q_nrm, cfg.max_geometry_points, pts[seeds], nrm[seeds], cfg.max_voxel
    )
    timings["thin"] = time.perf_counter() - t
    t = time.perf_counter()
    has_table = cloud.table_plane is not None
    h0 = cloud.table_height(origin) if has_table else None
    geo = _evaluate(q_pts, q_nrm, rot, origin, depths, cfg, up if has_table else None, h0)
    timings["geometry"] = time.perf_counter() - t
    yc, half_open = geo["yc"], geo["half_open"]  # (F, D)
    clearance = geo["clearance"]

    too_wide = geo["too_wide"]
    table_bad = ~too_wide & (clearance < cfg.table_clearance)
    collide = ~too_wide & ~table_bad & (geo["collisions"] > cfg.max_collision_points)
    empty = ~too_wide & ~table_bad & ~collide & (geo["between"] < max(cfg.min_points_between, 1))
    ok = ~(too_wide | table_bad | collide | empty)
    rejected = {
        "too_wide": int(too_wide.sum()),
        "table": int(table_bad.sum()),
        "collision": int(collide.sum()),
        "empty": int(empty.sum()),
        "unseen": 0,
    }
    fi, di = np.nonzero(ok)
    sampled = int(ok.size)

    # occupancy of the unseen space by the pads (only for the survivors)
    t = time.perf_counter()
    occ, occ_inside = _occupancy(
        cloud, rot[fi], origin[fi], yc[fi, di], half_open[fi, di], depths[di], cfg
    )
    timings["occ"] = time.perf_counter() - t
    seen_ok = (occ <= cfg.max_occ) & (occ_inside <= cfg.max_occ_inside)
    rejected["unseen"] = int((~seen_ok).sum())
    fi, di, occ, occ_inside = fi[seen_ok], di[seen_ok], occ[seen_ok], occ_inside[seen_ok]
    if len(fi) == 0:
        timings["total"] = time.perf_counter() - t0
        return _empty(
            _rejection_reason(rejected, sampled, g.stroke),
            cloud,
            props,
            cfg,
            rejected=rejected,
            sampled=sampled,
            timings=timings,
        )

    r = rot[fi]
    local_tcp = np.stack([np.zeros(len(fi)), yc[fi, di], depths[di]], axis=1)
    position = origin[fi] + np.einsum("kij,kj->ki", r, local_tcp)
    width = geo["width"][fi, di]
    opening = 2 * half_open[fi, di]
    closing = r[:, :, 1]
    approach = r[:, :, 2]
    com = cloud.com_estimate
    com_distance = np.linalg.norm(np.cross(com - position, closing), axis=1)
    near = geo["near_cos"][fi, di]
    far = geo["far_cos"][fi, di]
    far_seen = geo["far_count"][fi, di] > 0
    seed_cos = np.sum(closing * -nrm[frame_seed[fi]], axis=1)
    near = np.where(geo["near_count"][fi, di] > 0, near, seed_cos)
    far = np.where(far_seen, far, 0.0)
    theta_near = np.arccos(np.clip(near, -1.0, 1.0))
    theta_far = np.where(far_seen, np.arccos(np.clip(far, -1.0, 1.0)), theta_near)
    fc_margin = (alpha - np.maximum(theta_near, theta_far)) / alpha
    features = {
        "antipodal_seed": seed_cos,
        "antipodal_near": near,
        "antipodal_far": far,
        "far_observed": far_seen.astype(np.float64),
        "antipodality": (near + far) / 2,
        "fc_margin": fc_margin,
        "com_distance": com_distance,
        "approach_up": -(approach @ up),
        "depth": np.clip(depths[di] + g.pad_length / 2 - geo["z_first"][fi, di], 0.0, None),
        "points_between": geo["between"][fi, di].astype(np.float64),
        "occ": occ,
        "occ_inside": occ_inside,
        "table_clearance": clearance[fi, di],
        "height": cloud.table_height(position) if cloud.table_plane is not None else position[:, 2],
        "seed_index": frame_seed[fi].astype(np.float64),
    }
    timings["total"] = time.perf_counter() - t0
    return GraspCandidates(
        position=position,
        orientation=quaternions_from_matrices(r),
        rotation=r,
        width=width,
        opening=opening,
        features=features,
        cloud=cloud,
        properties=props,
        assumed=_assumed(props),
        config=cfg,
        rejected=rejected,
        sampled=sampled,
        timings=timings,
    )


def _rejection_reason(rejected: dict[str, int], sampled: int, stroke: float) -> str:
    """Why no sample survived, naming the dominant cause first."""
    if sampled == 0:
        return "no grasp could be sampled"
    words = {
        "too_wide": f"wider than the {stroke * 1000:.0f} mm stroke",
        "table": "the gripper would hit the table",
        "collision": "the fingers or palm would hit observed points",
        "empty": "too few points between the pads",
        "unseen": "a finger would go into space no camera observed",
    }
    parts = [f"{words[k]}: {v}" for k, v in sorted(rejected.items(), key=lambda kv: -kv[1]) if v]
    head = "no grasp"
    if rejected.get("too_wide", 0) == sampled:
        head = (
            f"no grasp: the object is wider than the {stroke * 1000:.0f} mm stroke in every "
            "sampled direction"
        )
    elif rejected.get("too_wide", 0) >= sampled / 2:
        head = f"no grasp: the object is mostly wider than the {stroke * 1000:.0f} mm stroke"
    return f"{head} ({sampled} sampled grasps rejected; " + ", ".join(parts) + ")"


def _evaluate(
    q_pts: np.ndarray,
    q_nrm: np.ndarray,
    rot: np.ndarray,
    origin: np.ndarray,
    depths: np.ndarray,
    cfg: SamplerConfig,
    up: np.ndarray | None,
    h0: np.ndarray | None,
) -> dict[str, np.ndarray]:
    """Per frame (F) and depth (D): centring, width, table clearance, collisions, points
    between the pads, contact normals.

    The points are put in every frame's coordinates in chunks of about ``chunk_elements``
    (frame, point) pairs, in float32, by one (f, 3) x (3, m) product per tool axis (six
    times faster than the componentwise sums it replaced, measured on 1,400 frames x 2,500
    points). Only two sparse sets of pairs are kept: those in the fingers'
    column (|x| <= pad half-width + margin) and those the palm can reach. Per depth, the
    extent (``reduceat``) gives the centring and width; the width and table tests (cheap, per
    frame) come first, and the collision and contact tests (per pair, ``bincount``) run only
    on the frames that passed them. ``up``/``h0``: the table normal and each frame origin's
    height above the table (None without a table).
    """
    g = cfg.gripper
    n_frames, n_depths = len(rot), len(depths)
    m = len(q_pts)
    shape = (n_frames, n_depths)
    out = {
        k: np.zeros(shape)
        for k in (
            "ymin",
            "ymax",
            "z_first",
            "clearance",
            "collisions",
            "between",
            "near_sum",
            "near_count",
            "far_sum",
            "far_count",
        )
    }
    f32 = np.float32
    hx = f32(g.pad_width / 2 + cfg.column_margin)
    pw2 = f32(g.pad_width / 2)
    px = f32(g.palm_size[0] / 2 + cfg.column_margin)
    py = f32(g.palm_size[1] / 2 + cfg.column_margin)
    pt = f32(g.pad_thickness)
    pl2 = g.pad_length / 2
    y_reach = f32(g.stroke + 0.02)  # the extent is measured up to here
    y_lo = f32(-0.005 - py)
    y_hi = f32(y_reach + py)
    d_min, d_max = float(depths.min()), float(depths.max())
    z_hi = f32(d_max + pl2)
    zc_lo = f32(d_min - pl2 - g.proximal_length - cfg.pregrasp)
    zp_hi = f32(d_max - g.palm_offset)
    zp_lo = f32(d_min - g.palm_offset - g.palm_size[2] - cfg.pregrasp)
    qf = q_pts.astype(np.float32)
    qf_t = np.ascontiguousarray(qf.T)
    qn = q_nrm.astype(np.float32)
    inf = f32(np.inf)
    band = f32(cfg.far_band)
    n_loc_all = None if up is None else np.einsum("fij,i->fj", rot, up)
    chunk = max(1, cfg.chunk_elements // max(m, 1))
    for start in range(0, n_frames, chunk):
        stop = min(n_frames, start + chunk)
        f = stop - start
        sl = slice(start, stop)
        r = rot[sl].astype(np.float32)  # (f, 3, 3)
        o = origin[sl].astype(np.float32)

        # (p - o) . r_i per tool axis: one (f, 3) x (3, m) float32 product each
        lx = r[:, :, 0] @ qf_t - np.sum(o * r[:, :, 0], axis=1)[:, None]
        ly = r[:, :, 1] @ qf_t - np.sum(o * r[:, :, 1], axis=1)[:, None]
        lz = r[:, :, 2] @ qf_t - np.sum(o * r[:, :, 2], axis=1)[:, None]
        alx = np.abs(lx)
        in_y = (ly >= y_lo) & (ly <= y_hi)
        colmask = (alx <= hx) & in_y & (lz >= zc_lo) & (lz <= z_hi)
        palmmask = (alx <= px) & in_y & (lz >= zp_lo) & (lz <= zp_hi)
        fc, pc = np.nonzero(colmask)
        xc, yq, zc = alx[fc, pc], ly[fc, pc], lz[fc, pc]
        # the normals along the closing axis, only for the pairs in the fingers' column
        nc = np.einsum("kj,kj->k", r[fc, :, 1], qn[pc])
        fp, pp = np.nonzero(palmmask)
        yp, zp = ly[fp, pp], lz[fp, pp]
        del lx, ly, lz, alx, colmask, palmmask, in_y, pc, pp
        starts = np.searchsorted(fc, np.arange(f))
        has = np.bincount(fc, minlength=f) > 0
        for k, t in enumerate(depths):
            tip = f32(t + pl2)
            swept = (zc <= tip) & (zc >= f32(t - pl2 - cfg.pregrasp))
            ext = swept & (yq >= f32(-0.005)) & (yq <= y_reach)
            ymin = _group_min(np.where(ext, yq, inf), starts, has, f)
            ymax = -_group_min(np.where(ext, -yq, inf), starts, has, f)
            zf = _group_min(np.where(ext, zc, inf), starts, has, f)
            ymin = np.where(np.isfinite(ymin), ymin, 0.0)
            ymax = np.where(np.isfinite(ymax), ymax, 0.0)
            width = ymax - ymin
            centre = (ymin + ymax) / 2
            half_open = np.minimum(g.stroke, width + 2 * cfg.finger_clearance) / 2
            out["ymin"][sl, k] = ymin
            out["ymax"][sl, k] = ymax
            out["z_first"][sl, k] = np.where(np.isfinite(zf), zf, t + pl2)
            if n_loc_all is not None and h0 is not None:
                clear = _table_clearance(
                    n_loc_all[sl],
                    h0[sl],
                    centre[:, None],
                    half_open[:, None],
                    depths[k : k + 1],
                    g,
                )[:, 0]
            else:
                clear = np.full(f, np.inf)
            out["clearance"][sl, k] = clear
            alive = (width <= g.stroke - 2 * cfg.min_clearance) & (clear >= cfg.table_clearance)
            if not alive.any():
                continue
            # per-pair tests on the frames still alive
            idx = np.flatnonzero(alive[fc])
            fs, xs, ys, zs, ns, sw = fc[idx], xc[idx], yq[idx], zc[idx], nc[idx], swept[idx]
            c32 = centre.astype(np.float32)
            h32 = half_open.astype(np.float32)
            ady = np.abs(ys - c32[fs])
            ho = h32[fs]
            pad = sw & (ady >= ho) & (ady <= ho + pt)
            ro = ho + f32(g.proximal_recess)
            prox = (
                (zs <= f32(t - pl2))
                & (zs >= f32(t - pl2 - g.proximal_length - cfg.pregrasp))
                & (ady >= ro)
                & (ady <= ro + pt)
            )
            hits = np.bincount(fs[pad | prox], minlength=f)
            pidx = np.flatnonzero(alive[fp])
            fps, yps, zps = fp[pidx], yp[pidx], zp[pidx]
            palm_top = f32(t - g.palm_offset)
            palm = (
                (zps <= palm_top)
                & (zps >= f32(t - g.palm_offset - g.palm_size[2] - cfg.pregrasp))
                & (np.abs(yps - c32[fps]) <= py)
            )
            hits += np.bincount(fps[palm], minlength=f)
            out["collisions"][sl, k] = hits
            in_band = (xs <= pw2) & (zs >= f32(t - pl2)) & (zs <= tip) & (ady < ho)
            near = in_band & (ys <= ymin.astype(np.float32)[fs] + band)
            far = in_band & (ys >= ymax.astype(np.float32)[fs] - band)
            out["between"][sl, k] = np.bincount(fs[in_band], minlength=f)
            out["near_sum"][sl, k] = np.bincount(fs[near], weights=-ns[near], minlength=f)
            out["near_count"][sl, k] = np.bincount(fs[near], minlength=f)
            out["far_sum"][sl, k] = np.bincount(fs[far], weights=ns[far], minlength=f)
            out["far_count"][sl, k] = np.bincount(fs[far], minlength=f)
    width = out["ymax"] - out["ymin"]
    with np.errstate(invalid="ignore", divide="ignore"):
        near_cos = out["near_sum"] / out["near_count"]
        far_cos = out["far_sum"] / out["far_count"]
    return {
        "width": width,
        "yc": (out["ymax"] + out["ymin"]) / 2,
        "half_open": np.minimum(g.stroke, width + 2 * cfg.finger_clearance) / 2,
        "too_wide": width > g.stroke - 2 * cfg.min_clearance,
        "clearance": out["clearance"],
        "z_first": out["z_first"],
        "collisions": out["collisions"],
        "between": out["between"],
        "near_cos": np.nan_to_num(near_cos),
        "near_count": out["near_count"],
        "far_cos": np.nan_to_num(far_cos),
        "far_count": out["far_count"],
    }


def _thin(
    pts: np.ndarray,
    nrm: np.ndarray,
    max_points: int,
    keep_pts: np.ndarray,
    keep_nrm: np.ndarray,
    max_voxel: float = 0.005,
) -> tuple[np.ndarray, np.ndarray]:
    """Voxel-average points and normals until at most ``max_points`` remain (voxel edge at
    most ``max_voxel``), then append ``keep_pts`` (the seeds) unchanged. Deterministic."""
    if len(pts) <= max_points:
        return pts, nrm
    lo = pts.min(axis=0)
    # a surface sampled at spacing s has about area / s^2 points: from the mean spacing of a
    # 3 mm cloud, grow the voxel until few enough remain
    voxel = min(max_voxel, 0.003 * math.sqrt(len(pts) / max_points))
    for _ in range(8):
        keys = np.floor((pts - lo) / voxel).astype(np.int64)
        _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
        if len(counts) <= max_points or voxel >= max_voxel:
            break
        voxel = min(max_voxel, voxel * max(1.1, math.sqrt(len(counts) / max_points)))
    inverse = inverse.reshape(-1)
    sums = np.zeros((len(counts), 3))
    np.add.at(sums, inverse, pts)
    nsum = np.zeros((len(counts), 3))
    np.add.at(nsum, inverse, nrm)
    thin_pts = sums / counts[:, None]
    thin_nrm = _unit(nsum)
    return np.concatenate([thin_pts, keep_pts]), np.concatenate([thin_nrm, keep_nrm])


def _group_min(values: np.ndarray, starts: np.ndarray, has: np.ndarray, f: int) -> np.ndarray:
    """Per-frame minimum of values sorted by frame; ``starts`` the first index of each frame
    (``searchsorted``), ``has`` whether it has any; inf for a frame with none."""
    out = np.full(f, np.inf)
    if len(values) == 0:
        return out
    # a trailing sentinel keeps every start a valid index (empty frames at the end)
    red = np.minimum.reduceat(np.append(values, np.float32(np.inf)), starts)
    out[has] = red[has]
    return out


def _table_clearance(
    n_loc: np.ndarray,
    h0: np.ndarray,
    yc: np.ndarray,
    half_open: np.ndarray,
    depths: np.ndarray,
    g: GripperGeometry,
) -> np.ndarray:
    """(F, D) lowest height above the table of the pads, phalanges and palm at the grasp.

    A box with centre c and half-sizes h (tool frame) reaches down to
    h0 + n . c - sum_i |n_i| h_i, with n the table normal in the tool frame.
    """
    an = np.abs(n_loc)  # (F, 3)
    t = depths[None, :]

    def box(cy: np.ndarray, cz: np.ndarray, half: tuple[float, float, float]) -> np.ndarray:
        reach = an[:, 0:1] * half[0] + an[:, 1:2] * half[1] + an[:, 2:3] * half[2]
        return np.asarray(h0[:, None] + n_loc[:, 1:2] * cy + n_loc[:, 2:3] * cz - reach)

    pad_half = (g.pad_width / 2, g.pad_thickness / 2, g.pad_length / 2)
    prox_half = (g.pad_width / 2, g.pad_thickness / 2, g.proximal_length / 2)
    palm_half = (g.palm_size[0] / 2, g.palm_size[1] / 2, g.palm_size[2] / 2)
    pad_off = half_open + g.pad_thickness / 2
    prox_off = half_open + g.proximal_recess + g.pad_thickness / 2
    prox_z = t - g.pad_length / 2 - g.proximal_length / 2
    palm_z = t - g.palm_offset - g.palm_size[2] / 2
    tz = np.broadcast_to(t, yc.shape)
    parts = [
        box(yc + pad_off, tz, pad_half),
        box(yc - pad_off, tz, pad_half),
        box(yc + prox_off, np.broadcast_to(prox_z, yc.shape), prox_half),
        box(yc - prox_off, np.broadcast_to(prox_z, yc.shape), prox_half),
        box(yc, np.broadcast_to(palm_z, yc.shape), palm_half),
    ]
    return np.asarray(np.minimum.reduce(parts))


def pad_sample_points(
    yc: np.ndarray, half_open: np.ndarray, depths: np.ndarray, g: GripperGeometry
) -> np.ndarray:
    """(K, 48, 3) sample points of both pads' volumes in each tool frame: 3 across the width,
    2 through the thickness, 4 along the length, per pad."""
    xs = np.array([-1.0, 0.0, 1.0]) * (g.pad_width / 2 - 0.003)
    ts = np.array([0.25, 0.75]) * g.pad_thickness
    zs = np.array([-0.375, -0.125, 0.125, 0.375]) * g.pad_length
    grid = np.array([(x, tt, z) for x in xs for tt in ts for z in zs])  # (24, 3)
    k = len(yc)
    out = np.empty((k, 2 * len(grid), 3))
    for side, sl in ((1.0, slice(0, len(grid))), (-1.0, slice(len(grid), 2 * len(grid)))):
        out[:, sl, 0] = grid[None, :, 0]
        out[:, sl, 1] = yc[:, None] + side * (half_open[:, None] + grid[None, :, 1])
        out[:, sl, 2] = depths[:, None] + grid[None, :, 2]
    return out


def support_hull(cloud: ObjectCloud) -> np.ndarray | None:
    """The object's support hull as facet equations (F, 4), outward normals: the convex hull of
    the observed points and their shadows on the table plane (None when it is degenerate).

    An object resting on the table fills (roughly) the space between what the cameras saw of
    it and the table; unseen space inside this hull is most likely the object itself.
    """
    from scipy.spatial import ConvexHull, QhullError

    pts = np.asarray(cloud.points, dtype=np.float64)
    if len(pts) < 4:
        return None
    if cloud.table_plane is not None:
        n = cloud.table_plane[:3]
        shadow = pts - np.outer(cloud.table_height(pts), n)
        pts = np.concatenate([pts, shadow])
    try:
        hull = ConvexHull(pts)
    except (QhullError, ValueError):
        return None
    return np.asarray(hull.equations, dtype=np.float64)


def _occupancy(
    cloud: ObjectCloud,
    rot: np.ndarray,
    origin: np.ndarray,
    yc: np.ndarray,
    half_open: np.ndarray,
    depths: np.ndarray,
    cfg: SamplerConfig,
) -> tuple[np.ndarray, np.ndarray]:
    """``occ`` and ``occ_inside`` of each candidate (both 0 without views).

    ``occ``: the share of the pads' sample points that no view saw to be free. ``occ_inside``:
    the share that is unseen *and* inside the object's ``support_hull``: most likely inside the
    object (under its visible top, in its hidden bottom), where a pad would land in the object
    rather than beside it, whereas unseen space outside the hull is often the free space
    beyond the object's hidden back.
    """
    k = len(rot)
    if k == 0 or not cloud.views:
        return np.zeros(k), np.zeros(k)
    local = pad_sample_points(yc, half_open, depths, cfg.gripper)  # (K, P, 3)
    world = origin[:, None, :] + np.einsum("kij,kpj->kpi", rot, local)
    flat = world.reshape(-1, 3)
    unseen = np.ones(len(flat), dtype=bool)
    for view in cloud.views:
        unseen &= view.unseen(flat, cfg.unseen_tolerance)
    occ = unseen.reshape(k, -1).mean(axis=1)
    inside = np.zeros(len(flat), dtype=bool)
    hull = support_hull(cloud)
    if hull is not None and unseen.any():
        cand = np.nonzero(unseen)[0]
        dist = flat[cand] @ hull[:, :3].T + hull[:, 3]
        inside[cand] = np.all(dist <= -cfg.hull_margin, axis=1)
    occ_inside = inside.reshape(k, -1).mean(axis=1)
    return np.asarray(occ, dtype=np.float64), np.asarray(occ_inside, dtype=np.float64)


def candidate_features() -> tuple[str, ...]:
    """The names of the features every candidate carries (``FEATURES``)."""
    return FEATURES


def describe(candidates: GraspCandidates) -> dict[str, Any]:
    """A JSON-friendly summary: counts, reason, rejections, assumed properties, timings."""
    return {
        "candidates": len(candidates),
        "sampled": candidates.sampled,
        "reason": candidates.reason,
        "rejected": dict(candidates.rejected),
        "assumed": dict(candidates.assumed),
        "timings": dict(candidates.timings),
    }
