"""GraphQL types and resolvers of grasp proposals.

The ``graspProposals`` query, ``ObjectInstance.graspProposals``, the ``recordGraspOutcome``
mutation and ``proposeGrasps`` (a lab's files in, ranked proposals out) all end here;
proposals are written through the store (``ipalm grasp``, ``proposeGrasps``), whose
``write_grasp_proposals`` validates them.
"""

from __future__ import annotations

import threading
from datetime import datetime
from typing import Any

import strawberry
from starlette.concurrency import run_in_threadpool
from strawberry.file_uploads import Upload

from ipalm.graph import model as m
from ipalm.graph.errors import DocumentError, FieldError, NotFound
from ipalm.graph.paging import encode_score_cursor
from ipalm.graph.storecalls import store_call
from ipalm.schema.errors import RateLimited
from ipalm.schema.ids import given_id, store_id, to_global_id
from ipalm.schema.scalars import JSONObject
from ipalm.schema.types import (
    Algorithm,
    Connection,
    Ctx,
    Measurement,
    Node,
    ObjectInstance,
    User,
    connection,
    load_user,
    measurement_type,
    object_type,
)
from ipalm.schema.uploads import expect_upload


@strawberry.type(description="What became of a grasp proposal when it was executed.")
class GraspOutcome:
    """The outcome of an executed proposal."""

    success: bool
    lifted_height: float | None = strawberry.field(
        description="How far the object's centre of mass rose, metres (negative: it fell)."
    )
    reason: str | None = strawberry.field(description="Why it failed, or a note.")
    evaluated: datetime


@strawberry.type(
    description="A proposed grasp of an object instance by a gripper, in the object's frame."
)
class GraspProposal(Node):
    """A grasp proposal."""

    gripper: str = strawberry.field(description="The gripper's name (robotiq_2f85).")
    position: list[float] = strawberry.field(description="The grasp's translation, metres.")
    rotation: list[float] = strawberry.field(description="Unit quaternion (x, y, z, w), w >= 0.")
    approach: list[float] = strawberry.field(description="The approach direction, a unit vector.")
    width: float = strawberry.field(description="The gripper opening, metres.")
    score: float = strawberry.field(description="What the proposals are ranked by.")
    scores: JSONObject = strawberry.field(description="Named scores ({geometric: 0.8, ...}).")
    algorithm: Algorithm | None
    assumed_properties: JSONObject = strawberry.field(
        description="The object properties the planner assumed ({mass: {value, unit, source}})."
    )
    outcome: GraspOutcome | None = strawberry.field(description="Null until it was executed.")
    created: datetime
    _record: strawberry.Private[m.GraspProposalRecord]

    @strawberry.field
    async def object_instance(self, info: Ctx) -> ObjectInstance:
        """The object to grasp."""
        record = await info.context.loaders.objects.load(self._record.object_instance_id)
        if record is None:
            raise LookupError(f"the object of grasp proposal {self._record.id} is missing")
        return object_type(record)

    @strawberry.field(description="The measurement that executed it (null if none is linked).")
    async def measurement(self, info: Ctx) -> Measurement | None:
        """The executing measurement."""
        if self._record.measurement_id is None:
            return None
        record = await info.context.loaders.measurements.load(self._record.measurement_id)
        return measurement_type(record) if record else None

    @strawberry.field
    async def owner(self, info: Ctx) -> User | None:
        """Who wrote the proposal (and may record its outcome)."""
        return await load_user(info, self._record.owner)


def grasp_proposal_type(record: m.GraspProposalRecord) -> GraspProposal:
    """The GraphQL type of a grasp proposal record."""
    o = record.outcome
    return GraspProposal(
        id=strawberry.ID(to_global_id("GraspProposal", record.id)),
        gripper=record.gripper,
        position=list(record.pose.translation),
        rotation=list(record.pose.rotation),
        approach=list(record.approach),
        width=record.width,
        score=record.score,
        scores=JSONObject(dict(record.scores)),
        algorithm=Algorithm(
            repository=record.algorithm.repository, version=record.algorithm.version
        )
        if record.algorithm
        else None,
        assumed_properties=JSONObject(record.assumed_properties),
        outcome=GraspOutcome(
            success=o.success, lifted_height=o.lifted_height, reason=o.reason, evaluated=o.evaluated
        )
        if o is not None and o.evaluated is not None
        else None,
        created=record.created,
        _record=record,
    )


def _score_cursor(record: m.GraspProposalRecord) -> str:
    return encode_score_cursor(record.score, record.id)


async def grasp_proposal_connection(
    info: Ctx, object_id: str, gripper: str | None, first: int, after: str | None
) -> Connection[GraspProposal]:
    """One page of an object's proposals as a connection, best score first."""
    page = await store_call(
        info.context.store, info.context.store.grasp_proposals, object_id, gripper, first, after
    )
    info.context.loaders.grasp_proposals.prime_many({g.id: g for g in page.items})
    return connection(page, [grasp_proposal_type(g) for g in page.items], after, _score_cursor)


async def resolve_grasp_proposals(
    info: Ctx,
    object_instance: strawberry.ID,
    gripper: str | None,
    first: int,
    after: str | None,
) -> Connection[GraspProposal]:
    """The ``graspProposals`` query: NOT_FOUND for an unknown object instance."""
    object_id = given_id(object_instance, "ObjectInstance", "objectInstance")
    if await info.context.loaders.objects.load(object_id) is None:
        raise NotFound("no such object instance")
    return await grasp_proposal_connection(info, object_id, gripper, first, after)


async def load_grasp_proposal(info: Ctx, raw_id: str) -> GraspProposal | None:
    """A proposal by store id through the request's loader (for ``node``)."""
    record = await info.context.loaders.grasp_proposals.load(raw_id)
    return grasp_proposal_type(record) if record else None


#: The store's field paths of an outcome, as the mutation's argument names.
_ARGUMENT_PATHS = {
    "outcome.success": "success",
    "outcome.lifted_height": "liftedHeight",
    "outcome.reason": "reason",
    "measurement_id": "measurement",
}


async def resolve_record_grasp_outcome(
    info: Ctx,
    proposal: strawberry.ID,
    success: bool,
    lifted_height: float | None,
    reason: str | None,
    measurement: strawberry.ID | None,
) -> GraspProposal:
    """The ``recordGraspOutcome`` mutation: the proposal's owner or an admin only."""
    user = info.context.require_user()
    proposal_id = given_id(proposal, "GraspProposal", "proposal")
    measurement_id = (
        store_id(measurement, "Measurement", "measurement") if measurement is not None else None
    )
    outcome = m.GraspOutcome(success=success, lifted_height=lifted_height, reason=reason)
    try:
        record = await store_call(
            info.context.store,
            info.context.store.record_grasp_outcome,
            proposal_id,
            outcome,
            measurement_id,
            user,
        )
    except DocumentError as exc:
        raise DocumentError(
            FieldError(_ARGUMENT_PATHS.get(e.path, e.path), e.message) for e in exc.errors
        ) from None
    info.context.loaders.grasp_proposals.prime(proposal_id, record, force=True)
    return grasp_proposal_type(record)


@strawberry.type(
    description="A grasp pose in one frame (metres; tool x along the pads, y closing, z approach)."
)
class GraspPose:
    """Position, orientation and axes of a proposed grasp."""

    position: list[float] = strawberry.field(description="The TCP, metres.")
    quaternion: list[float] = strawberry.field(description="Unit quaternion (x, y, z, w), w >= 0.")
    approach: list[float] = strawberry.field(description="The approach direction (tool z).")
    closing: list[float] = strawberry.field(description="The closing axis (tool y).")


@strawberry.type(description="One ranked proposal from a lab's own depth image or point cloud.")
class ProposedGrasp:
    """A proposal of ``proposeGrasps``."""

    rank: int = strawberry.field(description="0 for the best.")
    score: float
    width: float = strawberry.field(description="The object's observed width between the pads.")
    opening: float = strawberry.field(description="The jaw opening to approach with, metres.")
    camera: GraspPose = strawberry.field(description="The pose in the camera's (OpenCV) frame.")
    world: GraspPose | None = strawberry.field(
        description="The pose in the world frame (null unless a camera pose was given)."
    )


@strawberry.type(description="The result of proposeGrasps.")
class ProposeGraspsPayload:
    """Ranked proposals, the grip force and what it assumed, or why there is none."""

    gripper: str
    scorer: str
    seed: int
    candidates: int = strawberry.field(description="Candidates that passed every check.")
    grip_force: float | None = strawberry.field(description="Newtons per jaw.")
    assumed_properties: JSONObject = strawberry.field(
        description="The mass, friction and grip force the proposals assume."
    )
    reason: str | None = strawberry.field(description="Why there is no proposal (null if any).")
    warnings: list[str]
    proposals: list[ProposedGrasp]
    stored: list[GraspProposal] = strawberry.field(
        description="The proposals stored with the object instance, when one was named."
    )


def _pose_type(pose: Any) -> GraspPose:
    return GraspPose(
        position=list(pose.position),
        quaternion=list(pose.quaternion),
        approach=list(pose.approach),
        closing=list(pose.closing),
    )


async def _read_upload(value: Upload | None, path: str) -> bytes | None:
    """The bytes of an uploaded file (at most the lab files' limit, checked after)."""
    from ipalm.grasping.labfiles import MAX_FILE_BYTES, check_size

    if value is None:
        return None
    data = await expect_upload(value, path).read(MAX_FILE_BYTES + 1)
    check_size(data, path)
    return data


#: Proposals computed at once by one server process; more are refused as RATE_LIMITED (each
#: takes about a core for seconds, up to the compute limit), so that a burst of requests cannot
#: take every thread of the server.
MAX_CONCURRENT_PROPOSALS = 2
PROPOSING = threading.BoundedSemaphore(MAX_CONCURRENT_PROPOSALS)


async def resolve_propose_grasps(
    info: Ctx,
    gripper: str,
    depth: Upload | None,
    intrinsics: JSONObject | None,
    mask: Upload | None,
    bbox: list[float] | None,
    camera_pose: JSONObject | None,
    point_cloud: Upload | None,
    object_instance: strawberry.ID | None,
    scorer: str,
    seed: int,
    keep: int,
) -> ProposeGraspsPayload:
    """The ``proposeGrasps`` mutation: read the files, propose off the event loop, store the
    proposals with the object instance when one is named (signed in only); RATE_LIMITED while
    ``MAX_CONCURRENT_PROPOSALS`` others are being computed."""
    if not PROPOSING.acquire(blocking=False):
        raise RateLimited(
            f"the server is already proposing grasps for {MAX_CONCURRENT_PROPOSALS} requests"
            " (each takes a core for seconds): send this one again in a moment",
            retry_after=1.0,
        )
    try:
        return await _propose_grasps(
            info, gripper, depth, intrinsics, mask, bbox, camera_pose, point_cloud,
            object_instance, scorer, seed, keep,
        )  # fmt: skip
    finally:
        PROPOSING.release()


async def _propose_grasps(
    info: Ctx,
    gripper: str,
    depth: Upload | None,
    intrinsics: JSONObject | None,
    mask: Upload | None,
    bbox: list[float] | None,
    camera_pose: JSONObject | None,
    point_cloud: Upload | None,
    object_instance: strawberry.ID | None,
    scorer: str,
    seed: int,
    keep: int,
) -> ProposeGraspsPayload:
    from ipalm.grasping.labproposals import LabInput, propose_from_files

    object_id = (
        given_id(object_instance, "ObjectInstance", "objectInstance")
        if object_instance is not None
        else None
    )
    owner = info.context.require_user().username if object_id is not None else None
    lab = LabInput(
        depth=await _read_upload(depth, "depth"),
        intrinsics=dict(intrinsics) if intrinsics is not None else None,
        mask=await _read_upload(mask, "mask"),
        bbox=list(bbox) if bbox is not None else None,
        camera_pose=dict(camera_pose) if camera_pose is not None else None,
        point_cloud=await _read_upload(point_cloud, "pointCloud"),
    )
    answer = await run_in_threadpool(
        lambda: propose_from_files(
            info.context.store,
            lab,
            gripper=gripper,
            scorer=scorer,
            seed=seed,
            keep=keep,
            object_ref=object_id,
            owner=owner,
        )
    )
    stored = []
    if answer.stored:
        records = await store_call(
            info.context.store, info.context.store.get_grasp_proposals, answer.stored
        )
        stored = [grasp_proposal_type(r) for r in records if r is not None]
    return ProposeGraspsPayload(
        gripper=answer.gripper,
        scorer=answer.scorer,
        seed=answer.seed,
        candidates=answer.candidates,
        grip_force=answer.grip_force,
        assumed_properties=JSONObject(answer.assumed),
        reason=answer.reason,
        warnings=list(answer.warnings),
        proposals=[
            ProposedGrasp(
                rank=p.rank,
                score=p.score,
                width=p.width,
                opening=p.opening,
                camera=_pose_type(p.camera),
                world=_pose_type(p.world) if p.world is not None else None,
            )
            for p in answer.proposals
        ],
        stored=stored,
    )
