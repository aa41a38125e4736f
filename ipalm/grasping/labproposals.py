"""Grasp proposals from a lab's own files: ``proposeGrasps`` and ``ipalm grasp propose --depth``.

1. the registry's gripper (``pipeline.registered_gripper``): the geometry the sampler, the
   scorer's features and the grip force use;
2. the files, read and checked (``labfiles``): a depth image with its intrinsics, optionally a
   mask or a box around the object and the camera's pose; or a point cloud;
3. the world frame: the given camera pose, else one estimated from the table (the dominant
   plane facing the camera becomes z = 0, +z up; ``estimate_world_from_camera``);
4. the object cloud (``cloud.build_cloud`` with the mask's median point as its target, or
   ``cloud.cloud_from_scan`` for a point cloud), then ``scoring.propose_cloud``: candidates,
   ranking (learned, geometric or random, seeded), the grip force for the assumed mass;
5. the best ``keep`` proposals in the camera frame (and the world frame when a pose was
   given); with an object instance, its mass belief sets the grip force and the proposals are
   stored with it in the object frame estimated from the cloud.

Every bad input is a ``DocumentError`` naming the argument (BAD_USER_INPUT through the API); an
object no registered gripper can span is one too. An empty result always carries a reason.
Each request is bounded: the files' sizes (``labfiles``), the sampler's geometry points, and
``MAX_COMPUTE_SECONDS``, checked after each stage.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ipalm.graph.errors import DocumentError, FieldError
from ipalm.graph.model import AlgorithmRecord, GraspProposalInput
from ipalm.graph.store import GraphStore
from ipalm.grasping.labfiles import (
    LabFrame,
    parse_bbox,
    parse_camera_pose,
    parse_intrinsics,
    read_depth,
    read_mask,
    read_point_cloud,
    transform,
)

MAX_COMPUTE_SECONDS = 30.0
"""The longest a request may compute (s), checked after the cloud, sampling and scoring."""
MAX_KEEP = 100
"""The most proposals one request returns (and stores)."""
UP_GUESS_CAMERA = np.array([0.0, -1.0, -1.0]) / np.sqrt(2.0)
"""World up in the OpenCV camera frame of a camera looking down at 45 degrees, unrolled: the
centre of the directions searched for the table's normal when no pose is given."""
UP_SEARCH_DEG = 60.0
"""How far from ``UP_GUESS_CAMERA`` the table's normal may be (cameras level to straight down,
rolled up to 15 degrees)."""


@dataclass
class LabInput:
    """The files of one request (bytes as uploaded; JSON files may be given parsed)."""

    depth: bytes | None = None
    intrinsics: bytes | str | dict[str, Any] | None = None
    mask: bytes | None = None
    bbox: str | list[float] | None = None
    camera_pose: bytes | str | dict[str, Any] | None = None
    point_cloud: bytes | None = None


@dataclass(frozen=True)
class PoseOut:
    """A grasp pose in one frame: TCP position (m), xyzw quaternion of the tool frame (x along
    the pads, y the closing axis, z the approach), the approach and closing unit vectors."""

    position: tuple[float, float, float]
    quaternion: tuple[float, float, float, float]
    approach: tuple[float, float, float]
    closing: tuple[float, float, float]

    def to_json(self) -> dict[str, Any]:
        """The pose as plain JSON."""
        return {
            "position": list(self.position),
            "quaternion": list(self.quaternion),
            "approach": list(self.approach),
            "closing": list(self.closing),
        }


@dataclass(frozen=True)
class LabProposal:
    """One ranked proposal: rank (0 best), score, observed width and jaw opening (m), the pose
    in the camera frame and, when a camera pose was given, in the world frame."""

    rank: int
    score: float
    width: float
    opening: float
    camera: PoseOut
    world: PoseOut | None

    def to_json(self) -> dict[str, Any]:
        """The proposal as plain JSON."""
        return {
            "rank": self.rank,
            "score": self.score,
            "width": self.width,
            "opening": self.opening,
            "camera": self.camera.to_json(),
            "world": None if self.world is None else self.world.to_json(),
        }


@dataclass
class LabProposals:
    """The answer: the gripper and scorer, the ranked proposals, the grip force (N per jaw)
    and what it assumed, why there is none (``reason``), warnings, the stored proposals' ids
    (with an object instance), how many candidates passed, and the seconds per stage."""

    gripper: str
    scorer: str
    seed: int
    proposals: list[LabProposal] = field(default_factory=list)
    candidates: int = 0
    grip_force: float | None = None
    assumed: dict[str, Any] = field(default_factory=dict)
    reason: str | None = None
    warnings: list[str] = field(default_factory=list)
    stored: list[str] = field(default_factory=list)
    world_frame: str = "camera"
    timings: dict[str, float] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        """The answer as plain JSON (what the CLI prints)."""
        return {
            "gripper": self.gripper,
            "scorer": self.scorer,
            "seed": self.seed,
            "candidates": self.candidates,
            "grip_force": self.grip_force,
            "assumed": self.assumed,
            "reason": self.reason,
            "warnings": self.warnings,
            "stored": self.stored,
            "world_frame": self.world_frame,
            "proposals": [p.to_json() for p in self.proposals],
        }


def _problem(path: str, message: str) -> DocumentError:
    return DocumentError([FieldError(path, message)])


def _rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation taking unit vector ``a`` to unit vector ``b``."""
    from scipy.spatial.transform import Rotation

    axis = np.cross(a, b)
    s, c = float(np.linalg.norm(axis)), float(np.dot(a, b))
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        perpendicular = np.cross(a, [1.0, 0.0, 0.0])
        if np.linalg.norm(perpendicular) < 1e-6:
            perpendicular = np.cross(a, [0.0, 1.0, 0.0])
        return np.asarray(
            Rotation.from_rotvec(np.pi * perpendicular / np.linalg.norm(perpendicular)).as_matrix()
        )
    return np.asarray(Rotation.from_rotvec(axis / s * np.arctan2(s, c)).as_matrix())


def estimate_world_from_camera(camera_points: np.ndarray, seed: int = 0) -> np.ndarray | None:
    """A world frame for camera-frame points without a pose: the rotation that turns the
    dominant plane facing the camera (the table) horizontal, +z up, origin at the camera; None
    when no such plane is found."""
    from ipalm.grasping.cloud import CloudConfig, fit_table_plane

    cfg = CloudConfig()
    pts = np.asarray(camera_points, dtype=np.float64)
    if len(pts) < 3:
        return None
    rng = np.random.default_rng(seed)
    if len(pts) > cfg.plane_sample:
        pts = pts[rng.choice(len(pts), cfg.plane_sample)]
    r0 = _rotation_between(UP_GUESS_CAMERA, np.array([0.0, 0.0, 1.0]))
    plane = fit_table_plane(
        pts @ r0.T,
        distance=cfg.plane_distance,
        iterations=cfg.plane_iterations,
        max_tilt_deg=UP_SEARCH_DEG,
        seed=seed,
    )
    if plane is None:
        return None
    r1 = _rotation_between(np.asarray(plane[:3]), np.array([0.0, 0.0, 1.0]))
    t = np.eye(4)
    t[:3, :3] = r1 @ r0
    return t


def mask_target(frame: Any, mask: np.ndarray) -> np.ndarray:
    """The world point the cloud is cropped around and its object chosen by: the median of the
    masked pixels' back-projected points (a frame with ``depth_m``, ``intrinsics`` and
    ``world_from_camera``; at least one masked pixel must have depth)."""
    from ipalm.grasping.cloud import View

    masked = np.where(mask, frame.depth_m, np.nan).astype(np.float32)
    view = View.from_frame(LabFrame(masked, frame.intrinsics, frame.world_from_camera))
    median: np.ndarray = np.median(view.back_project(), axis=0)
    return median


def _pose(t: np.ndarray, c: Any) -> PoseOut:
    """Candidate ``c`` (world frame) moved by ``t`` (4 x 4)."""
    from scipy.spatial.transform import Rotation

    r = t[:3, :3]
    rot = r @ c.rotation()
    q = Rotation.from_matrix(rot).as_quat()
    if q[3] < 0:
        q = -q
    p = transform(t, np.asarray(c.position).reshape(1, 3))[0]
    return PoseOut(
        position=(float(p[0]), float(p[1]), float(p[2])),
        quaternion=(float(q[0]), float(q[1]), float(q[2]), float(q[3])),
        approach=tuple(float(v) for v in r @ np.asarray(c.approach)),  # type: ignore[arg-type]
        closing=tuple(float(v) for v in r @ np.asarray(c.closing)),  # type: ignore[arg-type]
    )


def _check_time(start: float, limit: float, stage: str, path: str) -> None:
    if time.perf_counter() - start > limit:
        raise _problem(
            path,
            f"the proposal took longer than the limit of {limit:.0f} s (after {stage}): send a"
            " smaller image or cloud, or a mask or box around the object",
        )


def _inputs(lab: LabInput) -> str:
    """Which kind of request it is (``depth`` or ``pointCloud``); DocumentError otherwise."""
    if (lab.depth is None) == (lab.point_cloud is None):
        raise _problem("depth", "give exactly one of depth (with intrinsics) and pointCloud")
    if lab.depth is not None and lab.intrinsics is None:
        raise _problem("intrinsics", "is required with a depth image")
    if lab.mask is not None and lab.bbox is not None:
        raise _problem("mask", "give at most one of mask and bbox")
    if lab.point_cloud is not None and (lab.mask is not None or lab.bbox is not None):
        raise _problem("mask", "a mask or box applies to a depth image, not to a point cloud")
    return "depth" if lab.depth is not None else "pointCloud"


def _too_wide(store: GraphStore, extents: np.ndarray, kind: str) -> None:
    """DocumentError when the object is wider, at its narrowest, than every registered
    stroke."""
    narrowest = float(np.min(extents))
    strokes = {g.name: g.spec.stroke_m for g in store.grippers()}
    widest = max(strokes, key=lambda n: strokes[n])
    if narrowest > strokes[widest]:
        raise _problem(
            kind,
            f"the object is {narrowest * 1000:.0f} mm across at its narrowest, wider than every"
            f" registered gripper's stroke (the widest: {widest}, {strokes[widest] * 1000:.0f}"
            " mm)",
        )


def propose_from_files(
    store: GraphStore,
    lab: LabInput,
    *,
    gripper: str,
    scorer: str = "learned",
    seed: int = 0,
    keep: int = 20,
    object_ref: str | None = None,
    owner: str | None = None,
    time_limit: float = MAX_COMPUTE_SECONDS,
) -> LabProposals:
    """Ranked grasp proposals of the object in a lab's files (see the module docstring)."""
    from ipalm.grasping.candidates import ObjectProperties, SamplerConfig, required_grip_force
    from ipalm.grasping.cloud import CloudConfig, View, build_cloud, cloud_from_scan
    from ipalm.grasping.pipeline import (
        SCORERS,
        _object,
        _scorer,
        assumed_properties,
        registered_gripper,
    )
    from ipalm.grasping.scoring import propose_cloud

    start = time.perf_counter()
    if scorer not in SCORERS:
        raise _problem("scorer", f"unknown scorer {scorer!r}: choose among {list(SCORERS)}")
    if not 1 <= keep <= MAX_KEEP:
        raise _problem("keep", f"must be between 1 and {MAX_KEEP}")
    kind = _inputs(lab)
    geometry = registered_gripper(store, gripper)
    record = store.gripper(gripper)
    assert record is not None
    obj = _object(store, object_ref) if object_ref is not None else None
    if obj is not None and owner is None:
        raise _problem("objectInstance", "storing proposals needs a signed-in user")
    pose = parse_camera_pose(lab.camera_pose) if lab.camera_pose is not None else None
    friction = record.spec.pad_friction
    if obj is not None:
        believed, assumed = assumed_properties(store, obj.id)
        properties = ObjectProperties(
            mass_kg=believed.mass_kg, friction=friction, source=believed.source
        )
    else:
        properties = ObjectProperties(friction=friction, source="default")
        assumed = {"mass": {"value": None, "unit": "kg", "source": "none: the default mass"}}
    assumed["friction"] = {"value": friction, "unit": "", "source": f"{gripper}'s pads"}
    answer = LabProposals(gripper=gripper, scorer=scorer, seed=seed, assumed=assumed)
    cloud_cfg = CloudConfig(seed=seed)

    if kind == "depth":
        assert lab.depth is not None
        k = parse_intrinsics(lab.intrinsics)
        depth = read_depth(lab.depth, k)
        mask = None
        if lab.mask is not None:
            mask = read_mask(lab.mask, k)
        elif lab.bbox is not None:
            mask = parse_bbox(lab.bbox, k)
        valid = np.isfinite(depth)
        if not valid.any():
            raise _problem("depth", "has no valid pixel (every value is 0, NaN or negative)")
        where = "mask" if lab.mask is not None else "bbox"
        if mask is not None and not (mask & valid).any():
            raise _problem(
                where,
                f"no valid depth pixel inside the {'mask' if where == 'mask' else 'box'}"
                f" ({int(mask.sum())} pixels selected, none with depth)",
            )
        if pose is None:
            pts = View.from_frame(LabFrame(depth, k, np.eye(4))).back_project(cloud_cfg.max_range)
            estimated = estimate_world_from_camera(pts, seed)
            if estimated is None:
                answer.warnings.append(
                    "no table plane found facing the camera: the world frame is the camera's"
                    " (give a camera pose for table checks)"
                )
                estimated = np.eye(4)
            world_from_camera = estimated
        else:
            world_from_camera = pose
        frame = LabFrame(depth, k, world_from_camera)
        target = mask_target(frame, mask) if mask is not None else None
        cloud = build_cloud([frame], cloud_cfg, target=target)
    else:
        assert lab.point_cloud is not None
        scan = read_point_cloud(lab.point_cloud)
        if pose is None:
            estimated = estimate_world_from_camera(scan, seed)
            if estimated is None:
                answer.warnings.append(
                    "no table plane found facing the camera: the world frame is the cloud's"
                )
                estimated = np.eye(4)
            world_from_camera = estimated
        else:
            world_from_camera = pose
        cloud = cloud_from_scan(transform(world_from_camera, scan), cloud_cfg)
    answer.world_frame = "world" if pose is not None else "camera"
    answer.timings["cloud"] = time.perf_counter() - start
    _check_time(start, time_limit, "the cloud", kind)
    if cloud.is_empty:
        answer.reason = f"no object cloud: {cloud.reason}"
        return answer
    _too_wide(store, cloud.extents, kind)

    result = propose_cloud(
        cloud,
        properties=properties,
        scorer=_scorer(scorer, seed),
        sampler_config=SamplerConfig(gripper=geometry, seed=seed),
    )
    answer.timings.update({k: v for k, v in result.timings.items() if k != "total"})
    answer.timings["total"] = time.perf_counter() - start
    _check_time(start, time_limit, "sampling and scoring", kind)
    ranked = result.candidates
    answer.candidates = len(ranked)
    answer.grip_force = float(result.grip_force)
    answer.assumed["grip_force"] = {"value": answer.grip_force, "unit": "N"}
    if not len(ranked):
        answer.reason = ranked.reason or "no candidate passed the checks"
        wider = [
            g.name
            for g in store.grippers()
            if g.spec.stroke_m > geometry.stroke and g.name != gripper
        ]
        if ranked.rejected.get("too_wide", 0) and wider:
            answer.reason += f"; grippers with a wider stroke: {', '.join(sorted(wider))}"
        return answer
    needed = required_grip_force(
        properties.mass_kg if properties.mass_kg is not None else 0.5, friction
    )
    if needed > geometry.force_limits()[1]:
        answer.warnings.append(
            f"the object needs about {needed:.0f} N per jaw, more than {gripper} holds"
            f" ({geometry.force_limits()[1]:.0f} N)"
        )
    camera_from_world = np.linalg.inv(world_from_camera)
    chosen = [ranked[i] for i in range(min(keep, len(ranked)))]
    for i, c in enumerate(chosen):
        answer.proposals.append(
            LabProposal(
                rank=i,
                score=float(c.score if c.score is not None else 0.0),
                width=float(c.width),
                opening=float(c.opening),
                camera=_pose(camera_from_world, c),
                world=_pose(np.eye(4), c) if pose is not None else None,
            )
        )
    if obj is not None:
        assert owner is not None
        _store(store, obj.id, gripper, scorer, chosen, cloud.object_from_world, answer, owner)
    return answer


def _store(
    store: GraphStore,
    object_id: str,
    gripper: str,
    scorer: str,
    chosen: list[Any],
    object_from_world: np.ndarray,
    answer: LabProposals,
    owner: str,
) -> None:
    """Store the proposals with the object, in the object frame estimated from the cloud."""
    from scipy.spatial.transform import Rotation

    from ipalm.graph.algorithms import own_algorithm
    from ipalm.grasping.pipeline import ALGORITHM, SCORER_MODULES, _object_frame

    world_from_object = np.linalg.inv(object_from_world)
    position = world_from_object[:3, 3]
    orientation = Rotation.from_matrix(world_from_object[:3, :3]).as_quat()
    frame = {
        "value": "estimated from the cloud: origin at the centre of the object's box on the"
        " table, z up, x along its long side",
        "world_from_object": world_from_object.tolist(),
        "world": answer.world_frame,
    }
    inputs = []
    for c in chosen:
        translation, rotation, approach = _object_frame(position, orientation, c)
        score = float(c.score if c.score is not None else 0.0)
        inputs.append(
            GraspProposalInput(
                translation=translation,
                rotation=rotation,
                width=float(c.opening),
                approach=approach,
                score=score,
                scores={scorer: score},
                algorithm=AlgorithmRecord(own_algorithm(SCORER_MODULES[scorer]), ALGORITHM.version),
                assumed_properties={**answer.assumed, "frame": frame},
            )
        )
    answer.stored = [r.id for r in store.write_grasp_proposals(object_id, gripper, inputs, owner)]
