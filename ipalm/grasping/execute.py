"""Execute a grasp candidate in the simulated lab and report whether it held.

``execute(scene, body, candidate, grip_force=...)`` with ``ipalm.sim.gripper.Gripper``:

1. **Pre-grasp**: a new gripper appears ``pregrasp`` (10 cm) back along the approach axis with
   its jaws pre-opened to the candidate's ``opening``; if it touches anything there (closest
   points within ``contact_tolerance``, 0.5 mm: PyBullet also reports near misses), abort.
2. **Approach**: a straight line to the grasp pose over ``approach_s`` (minimum-jerk); abort if
   the gripper touches the table on the way.
3. **Close** at ``close_speed`` with ``grip_force`` N per jaw; abort unless both pads touch the
   object.
4. **Lift** 20 cm straight up over ``lift_s``.
5. **Shake** (``ShakeProfile``): rock +-20 deg at 1 Hz about the horizontal direction of the
   closing axis (the torque the grip resists is then about the closing axis, the weakest
   direction of a parallel grasp) while moving +-3 cm at 1.5 Hz horizontally across it, for
   1.5 s.

**Success**: the object's centre of mass rose at least ``success_height`` (10 cm) above where
it started and both pads still touch it at the end. The gripper is removed afterwards (the
object falls back); wrap calls in ``pybullet.saveState``/``restoreState`` to try several
candidates on one scene.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
import pybullet as p

from ipalm.grasping.candidates import Candidate, GripperGeometry
from ipalm.sim.gripper import Gripper, Jaw
from ipalm.sim.scene import Scene

__all__ = ["ExecutionConfig", "Outcome", "ShakeProfile", "execute"]


@dataclass(frozen=True)
class ShakeProfile:
    """The hold's disturbance: rocking ``rock_deg`` at ``rock_hz`` and a horizontal shift of
    ``shift_m`` at ``shift_hz``, both sinusoidal, for ``duration_s``."""

    rock_deg: float = 20.0
    rock_hz: float = 1.0
    shift_m: float = 0.03
    shift_hz: float = 1.5
    duration_s: float = 1.5


@dataclass(frozen=True)
class ExecutionConfig:
    """Parameters of ``execute`` (metres, seconds, m/s)."""

    pregrasp: float = 0.10
    approach_s: float = 0.4
    close_speed: float = 0.1
    close_timeout: float = 1.0
    lift: float = 0.20
    lift_s: float = 1.0
    shake: ShakeProfile = field(default_factory=ShakeProfile)
    success_height: float = 0.10
    contact_tolerance: float = 0.0005


@dataclass(frozen=True)
class Outcome:
    """What happened: ``success``, how high the object's centre of mass rose (``lifted_m``),
    the failure ``reason`` (None on success) and the ``stage`` reached (``"pregrasp"``,
    ``"approach"``, ``"close"``, ``"lift"``, ``"shake"`` or ``"done"``), the simulated and wall
    time, the grip force used, the jaw width once closed and the pads' contact at the end."""

    success: bool
    lifted_m: float
    reason: str | None
    stage: str
    sim_time_s: float
    wall_time_s: float
    grip_force: float
    width_closed_m: float | None = None
    pads_touching: tuple[bool, bool] = (False, False)
    object_shift_m: float = 0.0
    """How far the object's centre of mass moved between the start and the closed grip."""


def _touching_others(
    scene: Scene, gripper: Gripper, bodies: Sequence[int], tolerance: float
) -> list[int]:
    """The bodies among ``bodies`` within ``tolerance`` of the gripper."""
    hits = []
    for other in bodies:
        pts = p.getClosestPoints(gripper.body, other, tolerance, physicsClientId=scene.client)
        if any(c[8] < tolerance for c in pts):
            hits.append(other)
    return hits


def _body_name(scene: Scene, body: int) -> str:
    if body == scene.table:
        return "the table"
    if body == scene.floor:
        return "the floor"
    model = scene.models.get(body)
    return model.name if model is not None else f"body {body}"


def _all_bodies(scene: Scene, exclude: int) -> list[int]:
    ids = [
        int(p.getBodyUniqueId(i, physicsClientId=scene.client))
        for i in range(p.getNumBodies(physicsClientId=scene.client))
    ]
    return [b for b in ids if b != exclude]


def _min_jerk(s: float) -> float:
    return float(10 * s**3 - 15 * s**4 + 6 * s**5)


def _horizontal(
    v: npt.NDArray[np.float64], fallback: npt.NDArray[np.float64]
) -> npt.NDArray[np.float64]:
    h: npt.NDArray[np.float64] = np.array([v[0], v[1], 0.0], dtype=np.float64)
    n = float(np.linalg.norm(h))
    if n < 0.2:
        h = np.array([fallback[0], fallback[1], 0.0], dtype=np.float64)
        n = float(np.linalg.norm(h))
    if n < 1e-6:
        return np.array([1.0, 0.0, 0.0])
    return h / n


def execute(
    scene: Scene,
    body: int,
    candidate: Candidate,
    *,
    grip_force: float,
    config: ExecutionConfig | None = None,
    geometry: GripperGeometry | None = None,
) -> Outcome:
    """Try ``candidate`` on ``body`` with a fresh simulated gripper (see the module docstring).

    ``grip_force`` is the force per jaw (N), e.g. ``candidates.grip_force_for(properties)``;
    ``geometry`` the gripper the candidate was sampled for (its ``GraspCandidates.config
    .gripper``; default the 2F-85), simulated with that stroke, pads, fingers and palm.
    Never raises for a failed grasp: the ``Outcome`` says where and why it failed.
    """
    cfg = config or ExecutionConfig()
    if not grip_force > 0:
        raise ValueError(f"grip_force must be positive, got {grip_force}")
    wall0 = time.perf_counter()
    steps0 = scene.steps
    start_com = scene.center_of_mass(body)
    pos = np.asarray(candidate.position, dtype=np.float64)
    orn = tuple(float(x) for x in candidate.orientation)
    approach = np.asarray(candidate.approach, dtype=np.float64)
    closing = np.asarray(candidate.closing, dtype=np.float64)
    pre = pos - cfg.pregrasp * approach
    jaw = Jaw.like(geometry or GripperGeometry())
    gripper = Gripper(scene, tuple(pre), orn, jaw=jaw)
    width_closed: float | None = None
    touching = (False, False)

    def outcome(success: bool, reason: str | None, stage: str) -> Outcome:
        lifted = float(scene.center_of_mass(body)[2] - start_com[2])
        gripper.remove()
        return Outcome(
            success=success,
            lifted_m=lifted,
            reason=reason,
            stage=stage,
            sim_time_s=(scene.steps - steps0) * gripper.dt,
            wall_time_s=time.perf_counter() - wall0,
            grip_force=float(grip_force),
            width_closed_m=width_closed,
            pads_touching=touching,
            object_shift_m=shift,
        )

    shift = 0.0
    # 1. pre-grasp: pre-open the jaws to the candidate's opening, check for contact
    travel = min(max((jaw.stroke - candidate.opening) / 2, 0.0), jaw.travel)
    for joint in (gripper.LEFT, gripper.RIGHT):
        p.resetJointState(gripper.body, joint, travel, physicsClientId=scene.client)
        p.setJointMotorControl2(
            gripper.body,
            joint,
            p.POSITION_CONTROL,
            targetPosition=travel,
            force=100.0,
            physicsClientId=scene.client,
        )
    p.performCollisionDetection(physicsClientId=scene.client)
    others = _all_bodies(scene, gripper.body)
    hits = _touching_others(scene, gripper, others, cfg.contact_tolerance)
    if hits:
        names = ", ".join(_body_name(scene, b) for b in hits)
        return outcome(False, f"the pre-grasp pose is in collision with {names}", "pregrasp")

    # 2. approach along a straight line, watching for the table
    n = max(1, round(cfg.approach_s / gripper.dt))
    ground = [b for b in (scene.table, scene.floor) if b is not None]
    for i in range(1, n + 1):
        s = _min_jerk(i / n)
        gripper.set_target(tuple(pre + (pos - pre) * s), orn)
        gripper.step(1)
        if i % 4 == 0 or i == n:
            hit = _touching_others(scene, gripper, ground, cfg.contact_tolerance)
            if hit:
                return outcome(False, "the gripper hit the table during the approach", "approach")
    gripper.step(round(0.05 / gripper.dt))

    # 3. close
    width_closed = gripper.close(force=grip_force, speed=cfg.close_speed, timeout=cfg.close_timeout)
    shift = float(np.linalg.norm(scene.center_of_mass(body) - start_com))
    touching = gripper.touching(body)
    if not all(touching):
        what = "one pad" if any(touching) else "neither pad"
        return outcome(
            False,
            f"the jaws closed to {width_closed * 1000:.1f} mm with {what} touching the object",
            "close",
        )

    # 4. lift straight up
    lifted_pos = pos + np.array([0.0, 0.0, cfg.lift])
    gripper.move_to(tuple(lifted_pos), orn, cfg.lift_s, settle=0.1)
    touching = gripper.touching(body)
    if not any(touching):
        return outcome(False, "the object slipped out during the lift", "lift")

    # 5. shake: rock about the closing axis's horizontal direction, shift across it
    sh = cfg.shake
    rock_axis = _horizontal(closing, np.cross(closing, approach))
    lateral = np.cross(np.array([0.0, 0.0, 1.0]), rock_axis)
    m = max(1, round(sh.duration_s / gripper.dt))
    for i in range(1, m + 1):
        t = i * gripper.dt
        angle = math.radians(sh.rock_deg) * math.sin(2 * math.pi * sh.rock_hz * t)
        offset = sh.shift_m * math.sin(2 * math.pi * sh.shift_hz * t)
        rock = p.getQuaternionFromAxisAngle(rock_axis.tolist(), angle)
        _, q = p.multiplyTransforms((0, 0, 0), rock, (0, 0, 0), orn)
        gripper.set_target(tuple(lifted_pos + offset * lateral), q)
        gripper.step(1)
    gripper.set_target(tuple(lifted_pos), orn)
    gripper.step(round(0.1 / gripper.dt))
    touching = gripper.touching(body)
    lifted = float(scene.center_of_mass(body)[2] - start_com[2])
    if lifted < cfg.success_height:
        return outcome(
            False,
            f"the object rose only {lifted * 100:.1f} cm (needs {cfg.success_height * 100:.0f})",
            "shake",
        )
    if not all(touching):
        return outcome(False, "the object is no longer held by both pads", "shake")
    return outcome(True, None, "done")
