"""Exploratory actions in the simulated lab: weigh, squeeze, look and measure the size.

Every action computes its estimate from simulated *sensor signals* (the wrist F/T sensor, the
jaw encoders and pad forces, a simulated classifier's output, depth images), never from the
simulation's ground truth. Each returns a result dataclass with

* ``estimate`` and ``std`` (the property as ipalm names it: ``"mass"`` in kg, ``"stiffness"``
  in N/m, ``"category"``/``"material"`` probability dicts, ``"size"`` with x/y/z in m);
* ``signals``: the raw series, ``{group: {name: numpy array}}``, with their units in
  ``units`` (same keys), e.g. ``signals["wrist"]["torque_y"]`` in ``units["wrist"]["torque_y"]``;
* ``ground_truth``: what configured the simulation (the body's simulated mass, its configured
  contact stiffness, the true labels, the mesh's extents), kept apart for tests and the
  benchmark and never used to compute the estimate;
* ``noise``: the sensor-noise parameters used (noise is drawn from ``scene.rng`` unless an
  ``rng`` is given).

An action that cannot produce an honest number raises ``ActionFailed`` (the object fell off the
table, the grasp failed, the camera sees nothing of it) rather than returning a wrong one.
The models behind each action (geometry, noise, uncertainty formulas, measured accuracy) are
described in ``docs/sim.md``, section "Gripper and exploratory actions".
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import cache
from importlib import resources
from typing import Any, ClassVar, Protocol

import numpy as np
import pybullet as p

from ipalm.sim.gripper import (
    PAD_GRID,
    PAD_LENGTH,
    PROXIMAL_LENGTH,
    STROKE,
    Gripper,
)

__all__ = [
    "GRAVITY",
    "SQUEEZE_MODEL_REL_STD",
    "SQUEEZE_POINTS_PER_PAD",
    "SQUEEZE_STIFF_REL_STD",
    "WRIST_SOLVER_TORQUE_PER_N",
    "ActionFailed",
    "ActionResult",
    "Confusion",
    "GraspPlan",
    "LookResult",
    "MassResult",
    "SizeResult",
    "StiffnessResult",
    "default_confusions",
    "look",
    "measure_size",
    "plan_grasp",
    "set_stiffness",
    "squeeze",
    "squeeze_model_rel_std",
    "true_size",
    "true_stiffness",
    "upright_size",
    "weigh",
    "world_vertices",
]

GRAVITY = 9.81
"""Standard gravity used by ``weigh`` (m/s^2); the scene must simulate the same value."""

WRIST_SOLVER_TORQUE_PER_N = 2e-5
"""Systematic error of the simulated wrist torque while the jaws grip, per newton of grip force
(N*m/N): PyBullet's solver leaves residual internal forces between the squeezing jaws.
Measured noise-free at 20 N: up to 0.4 mN*m on the 28 g foam brick (1.5 %); at 60 N 6 %."""

SQUEEZE_POINTS_PER_PAD = PAD_GRID[0] * PAD_GRID[1]
"""Contact points of a pad pressed flat on an object: one per contact sphere of the pad."""

SQUEEZE_MODEL_REL_STD = 0.02
"""Relative model error of ``squeeze`` for soft objects: PyBullet's soft contact reproduces the
configured squeeze stiffness within 0.5 % up to 10 kN/m (box and foam brick, 10 mm/s)."""

SQUEEZE_STIFF_REL_STD = 0.15
"""Added relative error at 40 kN/m, growing as (k / 40 kN/m)^2: the soft contact overshoots
for stiff objects (measured on a box at 5-10 mm/s: +3 % at 20 kN/m, +11 to +14 % at 40 kN/m,
+27 % at 80 kN/m)."""


def squeeze_model_rel_std(stiffness: float) -> float:
    """The relative model error of ``squeeze`` at a stiffness (N/m)."""
    return math.hypot(SQUEEZE_MODEL_REL_STD, SQUEEZE_STIFF_REL_STD * (stiffness / 40e3) ** 2)


class ActionFailed(RuntimeError):
    """An action could not produce an estimate; the message names the object and the cause."""


class SceneLike(Protocol):
    """What the actions need of ``ipalm.sim.scene.Scene``."""

    @property
    def client(self) -> int:
        """The PyBullet client id."""
        ...

    @property
    def rng(self) -> np.random.Generator:
        """The scene's seeded random generator."""
        ...

    def step(self, n: int = 1) -> None:
        """Advance the simulation by ``n`` steps."""
        ...

    def on_table(self, body: int) -> bool:
        """Whether ``body`` rests on (or above) the table."""
        ...


# -- results --------------------------------------------------------------------------------

Signals = dict[str, dict[str, np.ndarray]]
Units = dict[str, dict[str, str]]


@dataclass(kw_only=True)
class ActionResult:
    """What every action returns besides its estimate (see the module docstring)."""

    action: str
    property: str
    object_name: str
    signals: Signals = field(default_factory=dict)
    units: Units = field(default_factory=dict)
    ground_truth: dict[str, Any] = field(default_factory=dict)
    noise: dict[str, float] = field(default_factory=dict)
    details: dict[str, Any] = field(default_factory=dict)


@dataclass(kw_only=True)
class ScalarResult(ActionResult):
    """A result with one continuous estimate and its standard deviation, scored against the
    simulated truth under ``TRUTH_KEY``."""

    TRUTH_KEY: ClassVar[str] = ""
    estimate: float
    std: float
    unit: str = ""

    @property
    def z_score(self) -> float | None:
        """``(estimate - truth) / std`` against the simulated truth (None without one)."""
        truth = self.ground_truth.get(self.TRUTH_KEY)
        return None if truth is None else (self.estimate - float(truth)) / self.std


@dataclass(kw_only=True)
class MassResult(ScalarResult):
    """``weigh``'s result: the mass (kg) and its standard deviation."""

    TRUTH_KEY: ClassVar[str] = "mass"
    unit: str = "kg"


@dataclass(kw_only=True)
class StiffnessResult(ScalarResult):
    """``squeeze``'s result: the squeeze stiffness (N/m) against the configured stiffness."""

    TRUTH_KEY: ClassVar[str] = "stiffness"
    unit: str = "N/m"


@dataclass(kw_only=True)
class LookResult(ActionResult):
    """``look``'s result: posterior probability dicts of the category and the material."""

    category: dict[str, float] | None
    material: dict[str, float] | None
    predicted_category: str | None
    predicted_material: str | None

    @property
    def estimate(self) -> dict[str, dict[str, float] | None]:
        """``{"category": {...}, "material": {...}}``."""
        return {"category": self.category, "material": self.material}


@dataclass(kw_only=True)
class SizeResult(ActionResult):
    """``measure_size``'s result: the box sides ``{"x", "y", "z"}`` (m) and their stds."""

    estimate: dict[str, float]
    std: dict[str, float]
    unit: str = "m"


# -- helpers --------------------------------------------------------------------------------


def _name(scene: SceneLike, body: int) -> str:
    try:
        base, robot = p.getBodyInfo(body, physicsClientId=scene.client)
    except p.error as exc:
        raise ActionFailed(f"body {body} does not exist in the scene") from exc
    name = (robot or base).decode(errors="replace")
    return name if name and name != "link0" else f"body {body}"


def _check_on_table(scene: SceneLike, body: int, action: str) -> str:
    name = _name(scene, body)
    if not scene.on_table(body):
        raise ActionFailed(f"{action} {name}: the object is not on the table (it fell off)")
    return name


def world_vertices(scene: SceneLike, body: int) -> np.ndarray:
    """The world coordinates (N, 3) of the vertices of ``body``'s base collision shapes.

    Used to plan grasps (the object's model is known to the planner; the estimates never use
    it). Primitive boxes are turned into their 8 corners.
    """
    cid = scene.client
    pos, orn = p.getBasePositionAndOrientation(body, physicsClientId=cid)
    out = []
    for shape in p.getCollisionShapeData(body, -1, physicsClientId=cid):
        geom, dims, lpos, lorn = shape[2], shape[3], shape[5], shape[6]
        if geom == p.GEOM_BOX:
            half = np.asarray(dims) / 2
            local = (
                np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
                * half
            )
        elif geom == p.GEOM_MESH:
            local = np.asarray(p.getMeshData(body, -1, physicsClientId=cid)[1], dtype=float)
            if local.size == 0:
                continue
            local = local * np.asarray(dims)
        elif geom == p.GEOM_SPHERE:
            r = dims[0]
            local = np.array(
                [[sx * r, sy * r, sz * r] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]
            )
        else:
            continue
        if geom == p.GEOM_MESH:
            # getMeshData's vertices are already in the base's inertial frame (measured: the
            # local collision frame applied again puts a resting hull 2.6 mm into the table)
            lpos, lorn = (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)
        wpos, worn = p.multiplyTransforms(pos, orn, lpos, lorn)
        rot = np.asarray(p.getMatrixFromQuaternion(worn)).reshape(3, 3)
        out.append(local @ rot.T + np.asarray(wpos))
        if geom == p.GEOM_MESH:
            break  # getMeshData returns every part of the mesh (compound) at once
    if not out:
        raise ActionFailed(f"{_name(scene, body)}: no collision geometry to plan a grasp on")
    return np.vstack(out)


@dataclass(frozen=True)
class GraspPlan:
    """A top-down parallel grasp: TCP pose, the closing axis and the planned opening."""

    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float]
    closing_axis: tuple[float, float, float]
    width: float
    top_z: float
    bottom_z: float


def _orientation(theta: float) -> tuple[float, float, float, float]:
    """Tool z down, tool y (closing) = (cos, sin, 0), tool x = y x z (the lever direction)."""
    y = np.array([math.cos(theta), math.sin(theta), 0.0])
    z = np.array([0.0, 0.0, -1.0])
    x = np.cross(y, z)
    m = np.column_stack([x, y, z])
    # rotation matrix -> quaternion (xyzw)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = ((m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, s / 4)
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        q = (s / 4, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s)
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        q = ((m[0, 1] + m[1, 0]) / s, s / 4, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s)
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        q = ((m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, s / 4, (m[1, 0] - m[0, 1]) / s)
    n = math.sqrt(sum(c * c for c in q))
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


def _candidate_angles(xy: np.ndarray) -> np.ndarray:
    """Closing directions to try: the normals of the footprint's convex-hull edges (the
    narrowest width of a convex polygon is across one of its edges), in [0, pi)."""
    from scipy.spatial import ConvexHull, QhullError

    try:
        hull = xy[ConvexHull(xy).vertices]
    except (QhullError, ValueError):
        return np.asarray(np.deg2rad(np.arange(0.0, 180.0, 3.0)), dtype=float)
    edges = np.roll(hull, -1, axis=0) - hull
    normals = np.arctan2(edges[:, 0], -edges[:, 1])
    return np.asarray(np.mod(normals, math.pi), dtype=float)


def plan_grasp(
    scene: SceneLike,
    body: int,
    *,
    height: str = "top",
    margin: float = 0.012,
    action: str = "grasp",
) -> GraspPlan:
    """Plan a top-down grasp of ``body`` across its narrowest horizontal direction.

    ``height="top"``: the pads go as deep as the palm allows (its underside 5 mm above the
    object's top) and no lower than 3 mm above the object's bottom; ``height="centre"``: the
    pads are centred on the centre of mass's height when the palm allows, else as for "top".
    The closing axis minimises the width of the part of the object the pads sweep (it is
    normal to an edge of that part's convex footprint, so pads meet flat faces squarely);
    along it the TCP sits midway between the two sides, across it at the centre of
    mass. Raises ``ActionFailed`` when no direction fits the stroke minus ``margin``.
    """
    name = _name(scene, body)
    v = world_vertices(scene, body)
    com = np.asarray(p.getBasePositionAndOrientation(body, physicsClientId=scene.client)[0])
    top, bottom = float(v[:, 2].max()), float(v[:, 2].min())
    half = PAD_LENGTH / 2
    deepest = top + 0.005 - (half + PROXIMAL_LENGTH)  # palm underside 5 mm above the top
    lowest = bottom + half + 0.003
    z = deepest if height == "top" else max(float(com[2]), deepest)
    z = max(z, lowest)
    swept = v[v[:, 2] >= z - half - 0.002]
    if len(swept) < 3:
        swept = v
    best: tuple[float, float, float] | None = None
    for theta in _candidate_angles(swept[:, :2]):
        u = np.array([math.cos(theta), math.sin(theta)])
        proj = swept[:, :2] @ u
        w = float(proj.max() - proj.min())
        if best is None or w < best[0] - 1e-9:
            best = (w, float(theta), float(proj.max() + proj.min()) / 2)
    assert best is not None
    width, theta, mid = best
    if width > STROKE - margin:
        raise ActionFailed(
            f"{action} {name}: no grasp: where the pads would hold it the object is"
            f" {width * 1000:.0f} mm across at its narrowest, more than the"
            f" {(STROKE - margin) * 1000:.0f} mm a grasp may take (the {STROKE * 1000:.0f} mm"
            f" stroke less {margin * 1000:.0f} mm of clearance for the open pads)"
        )
    u = np.array([math.cos(theta), math.sin(theta)])
    perp = np.array([-u[1], u[0]])
    xy = u * mid + perp * float(com[:2] @ perp)
    return GraspPlan(
        position=(float(xy[0]), float(xy[1]), float(z)),
        orientation=_orientation(theta),
        closing_axis=(float(u[0]), float(u[1]), 0.0),
        width=width,
        top_z=top,
        bottom_z=bottom,
    )


def _touches_other(scene: SceneLike, body: int, gripper: Gripper) -> bool:
    for c in p.getContactPoints(bodyA=body, physicsClientId=scene.client):
        if c[2] != gripper.body and (c[8] <= 0.0 or c[9] > 0.0):
            return True
    return False


def _series_se(x: np.ndarray, batches: int = 10) -> float:
    """Standard error of the mean of a series, robust to autocorrelation (batch means)."""
    n = len(x)
    white = float(np.std(x, ddof=1)) / math.sqrt(n)
    if n < 4 * batches:
        return white
    means = np.asarray([b.mean() for b in np.array_split(x, batches)])
    batch = float(np.std(means, ddof=1)) / math.sqrt(batches)
    return max(white, batch)


def _approach(gripper: Gripper, plan: GraspPlan, hover: float, duration: float) -> None:
    """Open, rise to a safe height, go above the grasp and descend onto it."""
    gripper.open(wait=False)
    pos, orn = gripper.target()
    safe = max(pos[2], plan.top_z + hover + 0.15)
    gripper.move_to((pos[0], pos[1], safe), orn, duration / 2, settle=0.0)
    above = (plan.position[0], plan.position[1], plan.position[2] + hover)
    gripper.move_to((above[0], above[1], safe), plan.orientation, duration, settle=0.0)
    gripper.move_to(above, plan.orientation, duration / 2, settle=0.1)


# -- weigh ----------------------------------------------------------------------------------


def weigh(
    scene: SceneLike,
    gripper: Gripper,
    body: int,
    *,
    lever_arm: float | None = None,
    torque_noise: float = 0.003,
    force_noise: float = 0.05,
    samples: int = 120,
    com_offset_std: float = 0.001,
    lift: float = 0.10,
    grip_force: float = 20.0,
    rng: np.random.Generator | None = None,
) -> MassResult:
    """Weigh ``body`` with the wrist F/T sensor: hold it still, lifted, and read the torque.

    Geometry: the sensor sits ``lever_arm`` metres from the TCP along the tool's x axis (the
    gripper's L-shaped wrist, ``Gripper.lever_arm``; passing another value raises
    ``ValueError``). The grasp points the tool down, so a mass m at the TCP adds ``m g l`` to
    the torque about the sensor's y axis. Procedure: the gripper hovers empty and still
    ``lift`` above the grasp pose and ``samples`` readings T0 are taken (one per step); it
    descends, grips with ``grip_force`` N per jaw, lifts back to the same pose, waits 0.4 s and
    takes ``samples`` readings T. ``m = (mean(T) - mean(T0)) / (l g)``.

    Noise: every reading gets white Gaussian noise (``torque_noise`` N·m on each torque axis,
    ``force_noise`` N on each force axis) from ``rng`` (default ``scene.rng``). Uncertainty:
    ``std^2 = (se(T)^2 + se(T0)^2) / (l g)^2 + (m com_offset_std / l)^2 + (c F / (l g))^2``:
    the standard errors of the two means (batch means, so correlated simulator ripple is not
    under-counted); a systematic term for the unknown horizontal offset of the centre of mass
    from the grasp along the lever (std ``com_offset_std``), which scales the lever arm; and the
    simulator's grip artefact, ``c = WRIST_SOLVER_TORQUE_PER_N`` times the grip force F.

    Raises ``ActionFailed`` (naming the object) when it is not on the table, no grasp fits the
    stroke, or the grasp fails (the jaws close on nothing, or the object is not lifted free or
    slips during the hold), detected from the pads' contacts and the jaw width.
    """
    name = _check_on_table(scene, body, "weigh")
    arm = gripper.lever_arm
    if lever_arm is not None and abs(lever_arm - arm) > 1e-9:
        raise ValueError(
            f"lever_arm {lever_arm} m differs from the gripper's wrist geometry ({arm} m): "
            "build the Gripper with lever_arm=... instead"
        )
    if arm <= 0:
        raise ValueError("weigh needs a gripper with a positive lever arm")
    if samples < 10:
        raise ValueError("samples must be at least 10")
    gen = rng if rng is not None else scene.rng
    plan = plan_grasp(scene, body, height="top", action="weigh")
    dt = gripper.dt
    hold = (plan.position[0], plan.position[1], plan.position[2] + lift)

    def record(n: int) -> np.ndarray:
        out = np.empty((n, 6))
        for i in range(n):
            gripper.step(1)
            out[i] = gripper.wrist_wrench()
        noise = np.concatenate(
            [gen.normal(0.0, force_noise, (n, 3)), gen.normal(0.0, torque_noise, (n, 3))], axis=1
        )
        return np.asarray(out + noise, dtype=float)

    _approach(gripper, plan, lift, 0.5)
    gripper.step(round(0.2 / dt))
    empty = record(samples)
    gripper.move_to(plan.position, plan.orientation, 0.5, settle=0.05)
    width = gripper.close(force=grip_force, speed=0.1, timeout=1.5)
    left, right = gripper.touching(body)
    if not (left and right) or width < 0.002:
        gripper.open()
        raise ActionFailed(
            f"weigh {name}: the grasp failed: the jaws closed to {width * 1000:.1f} mm "
            f"with {'one pad' if left or right else 'neither pad'} touching the object"
        )
    gripper.move_to(hold, plan.orientation, 0.8, settle=0.4)

    def held() -> tuple[bool, str]:
        pads = gripper.touching(body)
        other = _touches_other(scene, body, gripper)
        state = f"pad contacts {pads}, touching something else: {other}"
        return all(pads) and not other, state

    held_before, state_before = held()
    loaded = record(samples)
    held_after, state_after = held()
    width_held = gripper.width()
    # put the object back down and let go
    gripper.move_to(plan.position, plan.orientation, 0.6, settle=0.05)
    gripper.open()
    above = (plan.position[0], plan.position[1], plan.position[2] + lift)
    gripper.move_to(above, plan.orientation, 0.3, settle=0.0)
    if not held_before:
        raise ActionFailed(
            f"weigh {name}: the grasp failed: the object was not lifted free ({state_before})"
        )
    if not held_after:
        raise ActionFailed(
            f"weigh {name}: the grasp failed: the object slipped during the hold ({state_after},"
            f" jaw width {width_held * 1000:.1f} mm)"
        )
    t0 = empty[:, 4]
    t1 = loaded[:, 4]
    lg = arm * GRAVITY
    mass = (float(t1.mean()) - float(t0.mean())) / lg
    se0, se1 = _series_se(t0), _series_se(t1)
    stat = math.hypot(se0, se1) / lg
    solver = WRIST_SOLVER_TORQUE_PER_N * grip_force / lg
    systematic = math.hypot(abs(mass) * com_offset_std / arm, solver)
    std = math.hypot(stat, systematic)
    time0 = np.arange(samples) * dt
    axes = ("force_x", "force_y", "force_z", "torque_x", "torque_y", "torque_z")
    units_w = {a: ("N" if a.startswith("force") else "N*m") for a in axes} | {"time": "s"}
    sim_mass = float(p.getDynamicsInfo(body, -1, physicsClientId=scene.client)[0])
    return MassResult(
        action="weigh",
        property="mass",
        object_name=name,
        estimate=mass,
        std=std,
        signals={
            "wrist_empty": {a: empty[:, i].copy() for i, a in enumerate(axes)} | {"time": time0},
            "wrist": {a: loaded[:, i].copy() for i, a in enumerate(axes)} | {"time": time0},
        },
        units={"wrist_empty": dict(units_w), "wrist": dict(units_w)},
        ground_truth={"mass": sim_mass},
        noise={
            "torque_std": torque_noise,
            "force_std": force_noise,
            "com_offset_std": com_offset_std,
        },
        details={
            "lever_arm": arm,
            "gravity": GRAVITY,
            "torque_empty_mean": float(t0.mean()),
            "torque_loaded_mean": float(t1.mean()),
            "std_statistical": stat,
            "std_systematic": systematic,
            "std_solver": solver,
            "grasp_width": width_held,
            "closing_axis": plan.closing_axis,
            "force_z_delta": float(loaded[:, 2].mean() - empty[:, 2].mean()),
            "lever_from_forces": (float(t1.mean()) - float(t0.mean()))
            / float(loaded[:, 2].mean() - empty[:, 2].mean()),
        },
    )


# -- squeeze --------------------------------------------------------------------------------


def set_stiffness(scene: SceneLike, body: int, stiffness: float, *, damping: float = 1.0) -> float:
    """Make ``body`` soft, with the squeeze stiffness ``stiffness`` (N/m); returns the per-point
    contact stiffness set.

    Contact model (PyBullet's soft contact): every contact point of the body is a spring of
    stiffness ``k_c`` (``contactStiffness``) and damping ``damping`` (``contactDamping``). A pad
    pressing a face touches at its ``SQUEEZE_POINTS_PER_PAD`` (6) contact spheres, so one pad
    contact is ``6 k_c`` and the two pads in series ``3 k_c``: the squeeze stiffness (grip
    force per metre of closing after first contact) is ``k = SQUEEZE_POINTS_PER_PAD k_c / 2``,
    and this sets ``k_c = 2 k / SQUEEZE_POINTS_PER_PAD``. Keep ``damping`` small: PyBullet's
    implicit contact already damps by ``k_c dt``, and a large ``contactDamping`` inflates the
    measured slope (+34 % at 300 N s/m). On a face curved along the pad's length fewer spheres
    touch and the squeeze measures less than ``k`` (a lying soup can: 0.61-0.66 k).
    """
    if stiffness <= 0:
        raise ValueError("stiffness must be positive")
    k_c = 2.0 * stiffness / SQUEEZE_POINTS_PER_PAD
    p.changeDynamics(
        body, -1, contactStiffness=k_c, contactDamping=damping, physicsClientId=scene.client
    )
    return k_c


def true_stiffness(scene: SceneLike, body: int) -> float | None:
    """The squeeze stiffness the body was configured with (``set_stiffness``), or None."""
    info = p.getDynamicsInfo(body, -1, physicsClientId=scene.client)
    k_c = float(info[9])
    if k_c <= 0 or k_c > 1e12:
        return None
    return SQUEEZE_POINTS_PER_PAD * k_c / 2


def squeeze(
    scene: SceneLike,
    gripper: Gripper,
    body: int,
    *,
    speed: float = 0.01,
    max_force: float = 20.0,
    force_noise: float = 0.05,
    position_noise: float = 2e-5,
    load_range: tuple[float, float] = (0.15, 0.85),
    rng: np.random.Generator | None = None,
) -> StiffnessResult:
    """Squeeze ``body`` resting on the table and estimate its stiffness (N/m).

    The gripper comes from above, with the pads centred on the centre of mass's height when
    the palm allows (``plan_grasp(height="centre")``), across the object's narrowest
    horizontal direction. The jaws close fast to 6 mm outside the planned width, then at
    ``speed`` (m/s of width) under position control with the force limit ``max_force``; every
    step records the jaw width (encoders, noise ``position_noise`` m) and the normal force on
    each pad (sum of its contacts' normal forces, noise ``force_noise`` N). The grip force is
    the mean of the two pads. The stiffness is the slope of a least-squares line of grip force
    against closing (``-width``) over the loading part: the samples after first contact whose
    force lies within ``load_range`` of ``max_force``. ``std^2 = se(slope)^2 + (k
    squeeze_model_rel_std(k))^2``: the regression's standard error and the contact model's
    measured relative error (2 %, growing above 20 kN/m; see ``set_stiffness`` for the model).

    Raises ``ActionFailed`` when the object is not on the table, no grasp fits, the pads do
    not both touch it, or too few samples fall in the loading part (too stiff for the speed).
    """
    name = _check_on_table(scene, body, "squeeze")
    if speed <= 0 or max_force <= 0:
        raise ValueError("speed and max_force must be positive")
    gen = rng if rng is not None else scene.rng
    plan = plan_grasp(scene, body, height="centre", action="squeeze")
    dt = gripper.dt
    _approach(gripper, plan, 0.06, 0.4)
    gripper.move_to(plan.position, plan.orientation, 0.4, settle=0.05)
    target = min(plan.width + 0.006, STROKE)
    gripper.close(force=max_force, speed=0.1, wait=False, grip=False)
    for _ in range(round(1.0 / dt)):
        gripper.step(1)
        if gripper.width() <= target or any(gripper.touching(body)):
            break
    gripper.close(force=max_force, speed=speed, wait=False, grip=False)
    times, widths, f_left, f_right, motor = [], [], [], [], []
    limit = round((target / speed + 1.0) / dt)
    top_count = 0
    for i in range(limit):
        gripper.step(1)
        left = right = 0.0
        for link, force, _ in gripper.contacts(body):
            if link == gripper.LEFT:
                left += force
            else:
                right += force
        times.append(i * dt)
        widths.append(gripper.width())
        f_left.append(left)
        f_right.append(right)
        motor.append(float(np.mean(gripper.motor_forces())))
        if (left + right) / 2 >= 0.97 * max_force:
            top_count += 1
            if top_count >= 10:
                break
        if gripper.width() <= 0.001:
            break
    gripper.open()
    pos, orn = gripper.target()
    gripper.move_to((pos[0], pos[1], pos[2] + 0.06), orn, 0.3, settle=0.0)
    n = len(times)
    t = np.asarray(times)
    w = np.asarray(widths) + gen.normal(0.0, position_noise, n)
    fl = np.asarray(f_left) + gen.normal(0.0, force_noise, n)
    fr = np.asarray(f_right) + gen.normal(0.0, force_noise, n)
    grip = (fl + fr) / 2
    signals = {
        "jaws": {
            "time": t,
            "width": w,
            "force_left": fl,
            "force_right": fr,
            "force": grip,
            "motor_force": np.asarray(motor),
        },
    }
    units = {
        "jaws": {
            "time": "s",
            "width": "m",
            "force_left": "N",
            "force_right": "N",
            "force": "N",
            "motor_force": "N",
        }
    }
    noise = {"force_std": force_noise, "position_std": position_noise}
    if not (np.asarray(f_left).max(initial=0) > 0 and np.asarray(f_right).max(initial=0) > 0):
        raise ActionFailed(f"squeeze {name}: the pads did not both touch the object")
    onset_level = max(0.05 * max_force, 5 * force_noise)
    above = np.nonzero(grip > onset_level)[0]
    if len(above) == 0:
        raise ActionFailed(f"squeeze {name}: no contact force above {onset_level:.2f} N")
    first = int(above[0])
    lo, hi = load_range[0] * max_force, load_range[1] * max_force
    idx = np.arange(n)
    sel = (idx >= first) & (grip >= lo) & (grip <= hi)
    # the loading part ends where the force first exceeds the top of the range
    over = np.nonzero((idx >= first) & (grip > hi))[0]
    if len(over):
        sel &= idx < over[0]
    if sel.sum() < 8:
        raise ActionFailed(
            f"squeeze {name}: only {int(sel.sum())} samples in the loading part "
            f"({lo:.1f}-{hi:.1f} N): the object is too stiff for {speed * 1000:.0f} mm/s "
            "at this sampling rate; squeeze slower"
        )
    x = -w[sel]
    y = grip[sel]
    xm = x - x.mean()
    sxx = float(xm @ xm)
    slope = float(xm @ (y - y.mean())) / sxx
    intercept = float(y.mean()) - slope * float(x.mean())
    resid = y - (intercept + slope * x)
    dof = max(1, len(x) - 2)
    se = math.sqrt(float(resid @ resid) / dof / sxx)
    model_std = abs(slope) * squeeze_model_rel_std(abs(slope))
    std = math.hypot(se, model_std)
    if not slope > 3.0 * std:
        # The force did not grow with closing (the object slid or rolled away between the
        # pads): no stiffness can be read from this curve.
        raise ActionFailed(
            f"squeeze {name}: the grip force did not rise with closing (slope {slope:.4g} N/m,"
            f" std {std:.3g}): the object moved between the pads"
        )
    contact_width = float(-(intercept / slope)) if slope != 0 else float("nan")
    return StiffnessResult(
        action="squeeze",
        property="stiffness",
        object_name=name,
        estimate=slope,
        std=std,
        signals=signals,
        units=units,
        ground_truth={"stiffness": true_stiffness(scene, body)},
        noise=noise,
        details={
            "std_regression": se,
            "std_model": model_std,
            "loading_samples": int(sel.sum()),
            "first_contact_index": first,
            "contact_width": -contact_width,
            "speed": speed,
            "max_force": max_force,
            "planned_width": plan.width,
        },
    )


# -- look -----------------------------------------------------------------------------------


@cache
def _label_sets() -> tuple[tuple[str, ...], tuple[str, ...]]:
    data = resources.files("ipalm.priors") / "data"
    cats = json.loads((data / "categories.json").read_text())["label_sets"]["actsel"]
    mats = json.loads((data / "materials.json").read_text())["label_sets"]["actsel"]
    return tuple(cats), tuple(mats)


@dataclass(frozen=True)
class Confusion:
    """A classifier's confusion matrix ``matrix[i, j] = P(predicted = labels[j] | true =
    labels[i])`` (rows sum to 1)."""

    labels: tuple[str, ...]
    matrix: np.ndarray

    def __post_init__(self) -> None:
        m = np.asarray(self.matrix, dtype=float)
        n = len(self.labels)
        if m.shape != (n, n) or len(set(self.labels)) != n:
            raise ValueError("a confusion matrix needs n distinct labels and an n x n matrix")
        if np.any(m < 0) or not np.allclose(m.sum(axis=1), 1.0, atol=1e-9):
            raise ValueError("each row of a confusion matrix must be a probability vector")
        object.__setattr__(self, "matrix", m)

    @classmethod
    def uniform(
        cls, labels: Sequence[str], accuracy: float | Mapping[str, float] = 0.8
    ) -> Confusion:
        """``P(correct) = accuracy`` (one value, or one per label), errors spread uniformly."""
        labels = tuple(labels)
        n = len(labels)
        if n < 2:
            raise ValueError("a classifier needs at least two labels")
        m = np.empty((n, n))
        for i, label in enumerate(labels):
            a = accuracy[label] if isinstance(accuracy, Mapping) else accuracy
            if not 0.0 <= a <= 1.0:
                raise ValueError(f"accuracy of {label!r} must be in [0, 1]")
            m[i] = (1.0 - a) / (n - 1)
            m[i, i] = a
        return cls(labels, m)

    def posterior(self, predicted: str) -> dict[str, float]:
        """``P(true | predicted)`` under a uniform prior over the labels (Bayes' rule)."""
        j = self.labels.index(predicted)
        column = self.matrix[:, j]
        total = float(column.sum())
        if total <= 0:
            return {label: 1.0 / len(self.labels) for label in self.labels}
        return {label: float(c / total) for label, c in zip(self.labels, column, strict=True)}

    def draw(self, true: str, rng: np.random.Generator) -> str:
        """A predicted label for an object whose true label is ``true``."""
        if true not in self.labels:
            raise ValueError(f"{true!r} is not one of the classifier's labels {self.labels}")
        i = self.labels.index(true)
        return self.labels[int(rng.choice(len(self.labels), p=self.matrix[i]))]


def default_confusions(accuracy: float = 0.8) -> dict[str, Confusion]:
    """The default classifiers: ipalm's ``actsel`` category and material label sets, 80 %
    correct, errors spread uniformly."""
    cats, mats = _label_sets()
    return {
        "category": Confusion.uniform(cats, accuracy),
        "material": Confusion.uniform(mats, accuracy),
    }


def look(
    scene: SceneLike,
    body: int,
    true_category: str | None,
    true_material: str | None,
    *,
    confusion: Mapping[str, Confusion] | None = None,
    rng: np.random.Generator | None = None,
) -> LookResult:
    """A simulated visual classifier of the category and the material.

    For each of category and material with a true label: draw a predicted label from the
    confusion matrix row of the true label (``P(predicted | true)``), and report the
    calibrated posterior ``P(true | predicted)`` under a **uniform prior** over the labels,
    i.e. the predicted label's column of the matrix, normalised. ``confusion`` maps
    ``"category"``/``"material"`` to a ``Confusion`` (missing keys take the default,
    ``default_confusions()``: the ``actsel`` label sets, 80 % correct, errors uniform). A true
    label of None skips that property (its dict is None). Random draws use ``rng`` (default
    ``scene.rng``). Raises ``ActionFailed`` when the object is not on the table and
    ``ValueError`` when a true label is not among the classifier's labels.
    """
    name = _check_on_table(scene, body, "look")
    gen = rng if rng is not None else scene.rng
    defaults = default_confusions()
    chosen = {k: (confusion or {}).get(k, defaults[k]) for k in ("category", "material")}
    out: dict[str, tuple[str | None, dict[str, float] | None]] = {}
    for key, true in (("category", true_category), ("material", true_material)):
        if true is None:
            out[key] = (None, None)
            continue
        predicted = chosen[key].draw(true, gen)
        out[key] = (predicted, chosen[key].posterior(predicted))
    return LookResult(
        action="look",
        property="category+material",
        object_name=name,
        category=out["category"][1],
        material=out["material"][1],
        predicted_category=out["category"][0],
        predicted_material=out["material"][0],
        signals={
            "classifier": {
                "category_predicted": np.asarray([out["category"][0] or ""]),
                "material_predicted": np.asarray([out["material"][0] or ""]),
            }
        },
        units={"classifier": {"category_predicted": "label", "material_predicted": "label"}},
        ground_truth={"category": true_category, "material": true_material},
        noise={f"{k}_accuracy_mean": float(np.mean(np.diag(c.matrix))) for k, c in chosen.items()},
        details={"confusion": chosen, "prior": "uniform"},
    )


# -- measure_size ---------------------------------------------------------------------------


def _min_area_rectangle(xy: np.ndarray) -> tuple[float, float, float]:
    """The minimum-area bounding rectangle of 2-D points: (long side, short side, angle of the
    long side in radians)."""
    best: tuple[float, float, float] | None = None
    for theta in _candidate_angles(xy):
        u = np.array([math.cos(theta), math.sin(theta)])
        v = np.array([-u[1], u[0]])
        a = xy @ u
        b = xy @ v
        la, lb = float(a.max() - a.min()), float(b.max() - b.min())
        if best is None or la * lb < best[0] * best[1] - 1e-15:
            best = (la, lb, float(theta))
    assert best is not None
    la, lb, theta = best
    if lb > la:
        la, lb, theta = lb, la, theta + math.pi / 2
    return la, lb, float(np.mod(theta, math.pi))


MEDIAN_NOISE_FACTOR = 0.5
"""Depth noise left after ``measure_size``'s 3x3 masked median, as a fraction of sigma_z
(ideal for Gaussian noise: sqrt(pi / 2 / 9) = 0.42; 0.5 is used, conservatively)."""


MEDIAN_SIZE = 3

SIZE_BIAS_SIGMAS = {"side": 1.0, "top": 0.85}
"""The outward bias of the noisy extremes, in units of the depth noise sigma_z at the object's
distance, subtracted from each side and from the height (calibrated on YCB 003, 005 and 061 at
0.55 m and 50 degrees: sides +0.7 to +1.4 sigma_z, tops +0.6 to +1.15 sigma_z)."""
SIZE_BIAS_SPREAD_SIGMAS = 0.4
"""The calibration's spread across objects (in sigma_z), added to each side's variance."""


def _masked_median(depth: np.ndarray, mask: np.ndarray, size: int | None = None) -> np.ndarray:
    """A 3x3 median of ``depth`` over the pixels of ``mask`` only (NaN elsewhere), so the
    object's silhouette is not blurred into the background."""
    k = size if size is not None else MEDIAN_SIZE
    half = k // 2
    out = np.full(depth.shape, np.nan, dtype=np.float32)
    rows, cols = np.nonzero(mask)
    if len(rows) == 0:
        return out
    r0, r1 = max(rows.min() - 1, 0), min(rows.max() + 2, depth.shape[0])
    c0, c1 = max(cols.min() - 1, 0), min(cols.max() + 2, depth.shape[1])
    d = np.where(mask, depth, np.nan)[r0:r1, c0:c1].astype(np.float32)
    padded = np.pad(d, half, constant_values=np.nan)
    h, w = d.shape
    stack = np.stack([padded[i : i + h, j : j + w] for i in range(k) for j in range(k)], axis=0)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN windows outside the mask
        med = np.nanmedian(stack, axis=0)
    block = out[r0:r1, c0:c1]
    inside = mask[r0:r1, c0:c1]
    block[inside] = med[inside]
    return out


def _box_sides(points: np.ndarray, floor: float) -> tuple[float, float, float, float]:
    """Gravity-aligned box of points resting on a plane at height ``floor``: (x, y, z, angle)
    with x the long and y the short horizontal side, z the height above the plane."""
    la, lb, theta = _min_area_rectangle(points[:, :2])
    return la, lb, float(points[:, 2].max() - floor), theta


def upright_size(model: Any) -> dict[str, float]:
    """The size of an object model (``ipalm.sim.assets.ObjectModel``) standing upright as
    scanned, in any yaw: ``measure_size``'s box rule on its visual mesh, with the bottom at the
    lowest vertex. The simulated lab's ground truth of size: unlike the mesh's axis-aligned
    extents, it does not depend on how the scan's axes lie around a curved object (a banana's
    long side is 198 mm on this box, 178 mm on the extents)."""
    return dict(zip(("x", "y", "z"), _upright_sides(str(model.visual_path)), strict=True))


@cache
def _upright_sides(visual_path: str) -> tuple[float, float, float]:
    import trimesh

    v = np.asarray(trimesh.load_mesh(visual_path, process=False).vertices, dtype=float)
    x, y, z, _ = _box_sides(v, float(v[:, 2].min()))
    return x, y, z


def true_size(scene: SceneLike, body: int) -> dict[str, float]:
    """The size ``measure_size`` should find: the same box rule applied to the exact model.

    Uses the visual mesh of ``scene.models[body]`` (a YCB model) when the scene knows it, else
    the collision geometry, placed at the body's current pose; the bottom is the table top.
    """
    models = getattr(scene, "models", {})
    model = models.get(body)
    if model is not None:
        import trimesh

        mesh = trimesh.load_mesh(model.visual_path, process=False)
        pose = scene.pose(body)  # type: ignore[attr-defined]
        rot = np.asarray(p.getMatrixFromQuaternion(list(pose[1]))).reshape(3, 3)
        v = np.asarray(mesh.vertices) @ rot.T + np.asarray(pose[0])
    else:
        v = world_vertices(scene, body)
    floor = float(getattr(scene, "table_top", v[:, 2].min()))
    x, y, z, _ = _box_sides(v, floor)
    return {"x": x, "y": y, "z": z}


def measure_size(
    scene: Any,
    camera: Any,
    body: int,
    *,
    views: int = 4,
    noise: Any = True,
    radius: float = 0.55,
    elevation_deg: float = 50.0,
    rng: np.random.Generator | None = None,
) -> SizeResult:
    """Measure ``body``'s size from depth images taken around it.

    ``views`` cameras on a sphere of ``radius`` m around the object (aimed at its centre of
    mass, at ``elevation_deg`` above the table, azimuths evenly spaced from a random start)
    render depth and segmentation with ``camera`` (an ``ipalm.sim.camera.Camera``). The
    object's pixels (segmentation mask) are denoised with a 3x3 median over the object's own
    pixels (when there is depth noise), back-projected to world points and merged; the
    table's height is the median height of the table's pixels. The box is gravity-aligned: its
    footprint is the minimum-area rectangle of the points' horizontal coordinates (x the long
    side, y the short side) and z is the highest point above the table (the bottom is hidden,
    and the object rests on the table).

    ``noise``: True for ``DepthNoise(rng)`` (the D435 model of ``ipalm.sim.camera``), False
    for noise-free depth, or a ``DepthNoise``. ``rng`` defaults to ``scene.rng``.

    Uncertainty of each side (two edges, each located to within a pixel footprint and the depth
    noise): ``std = sqrt(2 (s^2 / 12 + (c sigma_z)^2 + q^2 / 12))``, with ``s = d / f`` the
    pixel footprint at the object's median distance d, ``sigma_z`` the depth noise there,
    ``c = MEDIAN_NOISE_FACTOR`` what the median leaves of it and q the depth quantisation;
    the height has one edge (the top) plus the standard error of the table's height.

    Raises ``ActionFailed`` when the object is not on the table or no view sees it.
    """
    from ipalm.sim.camera import CameraPose, DepthNoise, back_project

    name = _check_on_table(scene, body, "measure_size")
    if views < 1:
        raise ValueError("views must be at least 1")
    gen = rng if rng is not None else scene.rng
    depth_noise: DepthNoise | None
    if noise is True:
        depth_noise = DepthNoise(rng=gen)
    elif noise is False or noise is None:
        depth_noise = None
    else:
        depth_noise = noise
    target = np.asarray(
        p.getBasePositionAndOrientation(body, physicsClientId=scene.client)[0], dtype=float
    )
    start = float(gen.uniform(0.0, 2 * math.pi))
    elevation = math.radians(elevation_deg)
    saved = camera.noise
    camera.noise = depth_noise
    clouds: list[np.ndarray] = []
    depth_images: dict[str, np.ndarray] = {}
    table_z: list[np.ndarray] = []
    distances: list[float] = []
    per_view: list[int] = []
    try:
        for k in range(views):
            azimuth = start + 2 * math.pi * k / views
            pose = CameraPose.on_sphere(tuple(target.tolist()), radius, azimuth, elevation)
            frame = camera.render(scene, pose)
            depth_images[f"depth_{k}"] = frame.depth_m.copy()
            table = getattr(scene, "table", None)
            if table is not None:
                tmask = frame.segmentation == table
                if tmask.any():
                    table_z.append(back_project(frame, tmask)[:, 2].astype(np.float64))
            mask = (frame.segmentation == body) & np.isfinite(frame.depth_m)
            if depth_noise is not None and mask.any():
                frame.depth_m = _masked_median(frame.depth_m, mask)
            pts = back_project(frame, mask)
            per_view.append(len(pts))
            if len(pts):
                clouds.append(pts.astype(np.float64))
                distances.append(float(np.nanmedian(frame.depth_m[mask])))
    finally:
        camera.noise = saved
    if not clouds or sum(per_view) < 20:
        raise ActionFailed(
            f"measure_size {name}: the camera sees nothing of the object "
            f"({sum(per_view)} pixels in {views} views)"
        )
    cloud = np.vstack(clouds)
    if table_z and sum(len(t) for t in table_z) > 0:
        tz = np.concatenate(table_z)
        floor = float(np.median(tz))
        floor_se = float(np.std(tz)) / math.sqrt(max(len(tz), 1))
    else:
        floor = float(getattr(scene, "table_top", 0.0))
        floor_se = 0.0
    x, y, z, theta = _box_sides(cloud, floor)
    d = float(np.mean(distances))
    f = float(camera.intrinsics.fx)
    footprint = d / f
    sigma_z = float(depth_noise.sigma_z(d, f)) if depth_noise is not None else 0.0
    sigma_f = MEDIAN_NOISE_FACTOR * sigma_z
    q = float(depth_noise.quantization_m) if depth_noise is not None else 0.0
    edge_var = footprint**2 / 12 + sigma_f**2 + q**2 / 12
    spread = SIZE_BIAS_SPREAD_SIGMAS * sigma_z
    side_std = math.sqrt(2 * edge_var + spread**2)
    height_std = math.sqrt(edge_var + floor_se**2 + spread**2)
    raw = {"x": x, "y": y, "z": z}
    x -= SIZE_BIAS_SIGMAS["side"] * sigma_z
    y -= SIZE_BIAS_SIGMAS["side"] * sigma_z
    z -= SIZE_BIAS_SIGMAS["top"] * sigma_z
    noise_params = {"footprint_m": footprint, "distance_m": d}
    if depth_noise is not None:
        noise_params |= {
            "disparity_sigma_px": float(depth_noise.disparity_sigma_px),
            "baseline_m": float(depth_noise.baseline_m),
            "quantization_m": q,
            "edge_dropout": float(depth_noise.edge_dropout),
            "sigma_z_m": sigma_z,
            "sigma_filtered_m": sigma_f,
        }
    return SizeResult(
        action="measure_size",
        property="size",
        object_name=name,
        estimate={"x": x, "y": y, "z": z},
        std={"x": side_std, "y": side_std, "z": height_std},
        signals={
            "cloud": {"x": cloud[:, 0], "y": cloud[:, 1], "z": cloud[:, 2]},
            "views": {"pixels": np.asarray(per_view)},
            "camera": depth_images,
        },
        units={
            "cloud": {"x": "m", "y": "m", "z": "m"},
            "views": {"pixels": "count"},
            "camera": dict.fromkeys(depth_images, "m"),
        },
        ground_truth=true_size(scene, body),
        noise=noise_params,
        details={
            "table_height": floor,
            "footprint_angle": theta,
            "views": views,
            "uncorrected": raw,
        },
    )
