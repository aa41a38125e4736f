"""The Mutation type: accounts, uploads, objects. Writing needs a bearer token."""

from __future__ import annotations

import contextlib
import re
import unicodedata
from collections import defaultdict
from typing import Any

import strawberry
from email_validator import EmailNotValidError, validate_email
from starlette.concurrency import run_in_threadpool
from strawberry.file_uploads import Upload

from ipalm.graph.documents import unwrap_bundle
from ipalm.graph.errors import DocumentError, FieldError, NotFound, PayloadTooLarge
from ipalm.graph.model import UserRecord, WriteResult
from ipalm.graph.names import USERNAME_PATTERN, USERNAME_RULE, name_problem
from ipalm.graph.store import UploadItem
from ipalm.graph.storecalls import store_call
from ipalm.schema import auth
from ipalm.schema.benchmark import (
    SubmitBenchmarkPayload,
    WithdrawSubmissionPayload,
    resolve_submit_benchmark,
    resolve_withdraw_submission,
)
from ipalm.schema.errors import Forbidden, RateLimited, Unauthenticated
from ipalm.schema.grasps import (
    GraspProposal,
    ProposeGraspsPayload,
    resolve_propose_grasps,
    resolve_record_grasp_outcome,
)
from ipalm.schema.grippers import GripperInput, UpsertGripperPayload, resolve_upsert_gripper
from ipalm.schema.ids import store_id, to_global_id
from ipalm.schema.scalars import JSONObject
from ipalm.schema.types import (
    Ctx,
    FieldProblem,
    Measurement,
    ObjectInstance,
    User,
    measurement_type,
    object_type,
    user_type,
)
from ipalm.schema.uploads import expect_upload


@strawberry.input(description="A new account.")
class RegisterInput:
    """Registration details."""

    username: str
    email: str
    organization: str
    password: str


@strawberry.type(description="A new token and its user. The token is shown only this once.")
class LoginPayload:
    """The result of a login."""

    token: str
    user: User


@strawberry.input(description="A file sent with a document; the document refers to it by name.")
class FileInput:
    """One uploaded file."""

    name: str
    file: Upload


@strawberry.input(description="One document of a batch upload, with its files.")
class UploadInput:
    """One upload of a batch."""

    document: JSONObject
    files: list[FileInput] | None = None


@strawberry.type(description="What became of one uploaded document.")
class UploadResult:
    """The outcome of one document."""

    index: int
    upload_id: str | None
    accepted: bool
    created: bool = strawberry.field(description="False when the upload id was already stored.")
    warnings: list[str]
    errors: list[FieldProblem]
    _measurement_id: strawberry.Private[str | None] = None

    @strawberry.field(description="The stored measurement's ID (costs no read).")
    def measurement_id(self) -> strawberry.ID | None:
        """The global ID of the stored measurement."""
        if self._measurement_id is None:
            return None
        return strawberry.ID(to_global_id("Measurement", self._measurement_id))

    @strawberry.field(description="The stored measurement (read only when asked for).")
    async def measurement(self, info: Ctx) -> Measurement | None:
        """The measurement, through the request's loader (one read for a whole batch)."""
        if self._measurement_id is None:
            return None
        record = await info.context.loaders.measurements.load(self._measurement_id)
        return measurement_type(record) if record else None


@strawberry.type(description="An object instance found or created, and what was kept as stored.")
class UpsertObjectPayload:
    """The result of upsertObjectInstance."""

    object_instance: ObjectInstance
    created: bool
    warnings: list[str]


@strawberry.type(description="The outcome of a delete.")
class DeletePayload:
    """The result of deleteMeasurement."""

    id: strawberry.ID
    deleted: bool


#: Registrations per client address (the store counts them for every worker).
REGISTRATIONS = auth.RegistrationLimiter()


def client_address(info: Ctx) -> str:
    """The address of the client of a request ("-" when unknown)."""
    client = info.context.request.client
    return client.host if client else "-"


def registration_problems(data: RegisterInput) -> list[FieldError]:
    """Every problem of a registration, each with its path under ``input``."""
    problems: list[FieldError] = []
    if not USERNAME_PATTERN.match(data.username):
        problems.append(FieldError("input.username", USERNAME_RULE))
    try:
        validate_email(data.email, check_deliverability=False)
    except EmailNotValidError as exc:
        problems.append(FieldError("input.email", str(exc)))
    if not 1 <= len(data.organization.strip()) <= 150:
        problems.append(FieldError("input.organization", "must have 1-150 characters"))
    elif (problem := name_problem(unicodedata.normalize("NFC", data.organization))) is not None:
        problems.append(FieldError("input.organization", problem))
    problems += auth.password_problems(data.password, data.username, data.email, "input.password")
    return problems


async def read_files(
    files: list[FileInput] | None, limit: int, path: str = "files"
) -> dict[str, bytes]:
    """The uploaded files by name; duplicate names and files over the limit are refused."""
    found: dict[str, bytes] = {}
    for i, item in enumerate(files or []):
        if item.name in found:
            raise DocumentError(
                [FieldError(f"{path}[{i}].name", f"a second file named {item.name!r}")]
            )
        upload = expect_upload(item.file, f"{path}[{i}].file")
        data = await upload.read(limit + 1)
        if len(data) > limit:
            raise PayloadTooLarge(
                f"{path}[{i}] ({item.name!r}) is larger than the limit of {limit} bytes"
            )
        found[item.name] = data
    return found


def accepted(index: int, result: WriteResult) -> UploadResult:
    """The result of a stored (or already present) document."""
    return UploadResult(
        index=index,
        upload_id=result.upload_id,
        accepted=True,
        created=result.created,
        warnings=list(result.warnings),
        errors=[],
        _measurement_id=result.measurement_id,
    )


def rejected(index: int, document: Any, errors: list[FieldError]) -> UploadResult:
    """The result of a refused document (an ``ipalm format`` bundle: its document's id)."""
    if isinstance(document, dict):
        with contextlib.suppress(DocumentError):
            document = unwrap_bundle(document)[0]
    upload_id = document.get("upload_id") if isinstance(document, dict) else None
    return UploadResult(
        index=index,
        upload_id=upload_id if isinstance(upload_id, str) else None,
        accepted=False,
        created=False,
        warnings=[],
        errors=[FieldProblem(path=e.path, message=e.message) for e in errors],
    )


def _split_by_document(errors: tuple[FieldError, ...]) -> dict[int, list[FieldError]]:
    """Errors of a batch (paths start with ``[i]``) grouped by document, prefix removed."""
    grouped: dict[int, list[FieldError]] = defaultdict(list)
    for e in errors:
        match = re.match(r"^\[(\d+)\]\.?(.*)$", e.path)
        if match is None:
            raise DocumentError([e])
        grouped[int(match.group(1))].append(FieldError(match.group(2), e.message))
    return grouped


def _object_pair(a: strawberry.ID, b: strawberry.ID) -> list[str]:
    """The store ids of the two objects of a same-object link (raw or global IDs)."""
    return [store_id(a, "ObjectInstance", "a"), store_id(b, "ObjectInstance", "b")]


async def _same_object_group(info: Ctx, object_id: str) -> list[ObjectInstance]:
    """The object and every object linked to it as the same one (itself first)."""
    store = info.context.store
    group = await store_call(store, store.same_objects, object_id)
    records = await store_call(store, store.get_object_instances, [object_id, *group])
    return [object_type(r) for r in records if r is not None]


@strawberry.type
class Mutation:
    """Everything that changes the graph."""

    @strawberry.mutation(
        description="Submit a benchmark entry: a CSV file (multipart upload) or its text (csv)."
        " Refused rows are reported with their line numbers and not scored; the rest is."
    )
    async def submit_benchmark(
        self,
        info: Ctx,
        task: str,
        setup: str,
        algorithm: str,
        modality: str,
        version: str | None = None,
        file: Upload | None = None,
        csv: str | None = None,
    ) -> SubmitBenchmarkPayload:
        """Validate, score and store a submission; BAD_USER_INPUT (nothing stored) for an
        unknown task or modality or a file with no acceptable row."""
        return await resolve_submit_benchmark(
            info, task, setup, algorithm, modality, version, file, csv
        )

    @strawberry.mutation(
        description="Withdraw a benchmark submission (the submitter or an admin): it and its"
        " score are deleted and it leaves every leaderboard."
    )
    async def withdraw_submission(self, info: Ctx, id: strawberry.ID) -> WithdrawSubmissionPayload:
        """FORBIDDEN for someone else's submission; NOT_FOUND for an unknown one."""
        return await resolve_withdraw_submission(info, id)

    @strawberry.mutation(description="Create an account (then log in to get a token).")
    async def register(self, info: Ctx, input: RegisterInput) -> User:
        """Register a new user; CONFLICT if the username or email is taken (one message for
        both, case-insensitively), RATE_LIMITED after too many from one address."""
        store = info.context.store
        address = client_address(info)
        wait = await store_call(store, REGISTRATIONS.retry_after, store, address)
        if wait > 0:
            raise RateLimited(f"too many registrations; try again in {wait:.0f} s", wait)
        problems = registration_problems(input)
        if problems:
            raise DocumentError(problems)
        await store_call(store, REGISTRATIONS.record, store, address)
        password_hash = await run_in_threadpool(auth.hash_password, input.password)
        user = await store_call(
            info.context.store,
            info.context.store.create_user,
            input.username,
            input.email,
            input.organization.strip(),
            password_hash,
        )
        return user_type(user)

    @strawberry.mutation(description="Exchange a username and password for a new API token.")
    async def login(self, info: Ctx, username: str, password: str) -> LoginPayload:
        """Log in; failed attempts are limited per username and per client address."""
        limiter: auth.LoginLimiter = info.context.request.app.state.login_limiter
        store = info.context.store
        key = limiter.login_key(username, client_address(info))
        wait = await store_call(store, limiter.retry_after, store, *key)
        if wait > 0:
            raise RateLimited(f"too many failed logins; try again in {wait:.0f} s", wait)
        user = await store_call(store, store.get_user, username)
        ok = await run_in_threadpool(
            auth.verify_password, user.password_hash if user else None, password
        )
        if user is None or not ok:
            await store_call(store, limiter.record, store, *key)
            raise Unauthenticated("wrong username or password")
        if not user.active:
            raise Unauthenticated("this account is deactivated")
        await store_call(store, limiter.clear, store, *key)
        info.context.user = user  # the payload's user may see their own email
        token = auth.new_token()
        await store_call(store, store.create_token, user.username, auth.token_hash(token), "login")
        return LoginPayload(token=token, user=user_type(user))

    @strawberry.mutation(description="Revoke a token of yours (by default the one in use).")
    async def revoke_token(self, info: Ctx, token: str | None = None) -> bool:
        """Revoke a token; only its owner (or an admin) may."""
        user = info.context.require_user()
        hashed = auth.token_hash(token) if token is not None else info.context.token_hash
        assert hashed is not None
        owner = await store_call(info.context.store, info.context.store.user_for_token, hashed)
        if owner is None:
            raise NotFound("no such active token")
        if owner.username != user.username and not user.is_admin:
            raise Forbidden("this token is someone else's")
        return await store_call(info.context.store, info.context.store.revoke_token, hashed)

    @strawberry.mutation(description="Find or create an object instance.")
    async def upsert_object_instance(self, info: Ctx, input: JSONObject) -> UpsertObjectPayload:
        """Find (by the identity rule) or create an object; only its owner fills empty fields."""
        user = info.context.require_user()
        record, created, warnings = await store_call(
            info.context.store, info.context.store.upsert_object_instance, input, user.username
        )
        return UpsertObjectPayload(
            object_instance=object_type(record), created=created, warnings=warnings
        )

    @strawberry.mutation(description="Upload one measurement document with its files.")
    async def upload_measurement(
        self,
        info: Ctx,
        document: JSONObject,
        files: list[FileInput] | None = None,
    ) -> UploadResult:
        """Store one document (BAD_USER_INPUT with every problem if it is refused)."""
        user = info.context.require_user()
        data = await read_files(files, info.context.store.files.max_bytes)
        result = await store_call(
            info.context.store, info.context.store.write_measurement, document, user, data
        )
        return accepted(0, result)

    @strawberry.mutation(description="Upload many documents; each is accepted or refused alone.")
    async def upload_measurements(
        self, info: Ctx, uploads: list[UploadInput]
    ) -> list[UploadResult]:
        """Store every acceptable document (in one transaction) and report on each."""
        user = info.context.require_user()
        limit = info.context.store.files.max_bytes
        results: dict[int, UploadResult] = {}
        items: dict[int, UploadItem] = {}
        for i, upload in enumerate(uploads):
            try:
                items[i] = UploadItem(
                    upload.document, await read_files(upload.files, limit, f"uploads[{i}].files")
                )
            except (DocumentError, PayloadTooLarge) as exc:
                errors = (
                    list(exc.errors)
                    if isinstance(exc, DocumentError)
                    else [FieldError("files", str(exc))]
                )
                results[i] = rejected(i, upload.document, errors)
        written = await store_call(
            info.context.store, _write_acceptable, info.context.store, items, user
        )
        for i, outcome in written.items():
            if isinstance(outcome, WriteResult):
                results[i] = accepted(i, outcome)
            else:
                results[i] = rejected(i, uploads[i].document, outcome)
        return [results[i] for i in range(len(uploads))]

    @strawberry.mutation(description="Record that two object instances are one physical object.")
    async def mark_same_object(
        self, info: Ctx, a: strawberry.ID, b: strawberry.ID
    ) -> list[ObjectInstance]:
        """Link two objects; the user must own one of them (or be an admin)."""
        user = info.context.require_user()
        ids = _object_pair(a, b)
        found = await info.context.loaders.objects.load_many(ids)
        for name, record in zip(("a", "b"), found, strict=True):
            if record is None:
                raise NotFound(f"no object instance {name}")
        if not user.is_admin and all(r is not None and r.owner != user.username for r in found):
            raise Forbidden("you own neither of these objects")
        store = info.context.store
        await store_call(store, store.mark_same_object, ids[0], ids[1], user.username)
        return await _same_object_group(info, ids[0])

    @strawberry.mutation(
        description="Remove the direct same-object link of two object instances (the user who"
        " made it, the owner of either object, or an admin); links through other objects stay."
        " Answers the group ``a`` is still linked to (itself first)."
    )
    async def unmark_same_object(
        self, info: Ctx, a: strawberry.ID, b: strawberry.ID
    ) -> list[ObjectInstance]:
        """NOT_FOUND when the two are not linked directly; FORBIDDEN for anyone else."""
        user = info.context.require_user()
        ids = _object_pair(a, b)
        store = info.context.store
        linked, creator = await store_call(store, store.same_object_link, ids[0], ids[1])
        if not linked:
            raise NotFound("these objects are not linked directly")
        found = await info.context.loaders.objects.load_many(ids)
        owners = {r.owner for r in found if r is not None}
        if not (user.is_admin or creator == user.username or user.username in owners):
            raise Forbidden("only the link's creator, an owner of either object or an admin")
        await store_call(store, store.unmark_same_object, ids[0], ids[1])
        return await _same_object_group(info, ids[0])

    @strawberry.mutation(description="Delete a measurement of yours with everything it owns.")
    async def delete_measurement(self, info: Ctx, id: strawberry.ID) -> DeletePayload:
        """Delete a measurement; only its owner or an admin may."""
        info.context.require_user()
        raw = store_id(id, "Measurement")
        record = await info.context.loaders.measurements.load(raw)
        if record is None:
            raise NotFound("no such measurement")
        if not info.context.may_change(record.owner):
            raise Forbidden("only the measurement's owner or an admin may delete it")
        deleted = await store_call(info.context.store, info.context.store.delete_measurement, raw)
        info.context.loaders.measurements.clear(raw)
        return DeletePayload(id=strawberry.ID(to_global_id("Measurement", raw)), deleted=deleted)

    @strawberry.mutation(
        description="Record what became of an executed grasp proposal (replacing an earlier"
        " outcome) and link the measurement that executed it; the proposal's owner or an admin"
        " only."
    )
    async def record_grasp_outcome(
        self,
        info: Ctx,
        proposal: strawberry.ID,
        success: bool,
        lifted_height: float | None = None,
        reason: str | None = None,
        measurement: strawberry.ID | None = None,
    ) -> GraspProposal:
        """FORBIDDEN for someone else's proposal; NOT_FOUND for an unknown one."""
        return await resolve_record_grasp_outcome(
            info, proposal, success, lifted_height, reason, measurement
        )

    @strawberry.mutation(
        description="Ranked grasp proposals for the object in a lab's own files (multipart):"
        " a depth image (16-bit PNG in the sensor's units or .npy in metres) with its"
        " intrinsics, optionally a mask or box and the camera pose; or a PLY/PCD point cloud."
        " With an objectInstance its mass belief sets the grip force and the proposals are"
        " stored with it (signed in)."
    )
    async def propose_grasps(
        self,
        info: Ctx,
        gripper: str,
        depth: Upload | None = None,
        intrinsics: JSONObject | None = None,
        mask: Upload | None = None,
        bbox: list[float] | None = None,
        camera_pose: JSONObject | None = None,
        point_cloud: Upload | None = None,
        object_instance: strawberry.ID | None = None,
        scorer: str = "learned",
        seed: int = 0,
        keep: int = 20,
    ) -> ProposeGraspsPayload:
        """BAD_USER_INPUT naming the argument for every bad file or value."""
        return await resolve_propose_grasps(
            info,
            gripper,
            depth,
            intrinsics,
            mask,
            bbox,
            camera_pose,
            point_cloud,
            object_instance,
            scorer,
            seed,
            keep,
        )

    @strawberry.mutation(
        description="Register a parallel-jaw gripper, or change one (its owner or an admin;"
        " a built-in one an admin only)."
    )
    async def upsert_gripper(self, info: Ctx, input: GripperInput) -> UpsertGripperPayload:
        """BAD_USER_INPUT naming each bad field; FORBIDDEN for someone else's gripper."""
        return await resolve_upsert_gripper(info, input)


def _write_acceptable(
    store: Any, items: dict[int, UploadItem], user: UserRecord
) -> dict[int, WriteResult | list[FieldError]]:
    """Write every acceptable item in one transaction; the refused ones keep their errors."""
    outcome: dict[int, WriteResult | list[FieldError]] = {}
    pending = dict(items)
    while pending:
        order = sorted(pending)
        try:
            results = store.write_measurements([pending[i] for i in order], user)
        except DocumentError as exc:
            grouped = _split_by_document(exc.errors)
            for position, errors in grouped.items():
                index = order[position]
                outcome[index] = errors
                del pending[index]
            continue
        except PayloadTooLarge as exc:
            position = int(re.match(r"^\[(\d+)\]", str(exc)).group(1))  # type: ignore[union-attr]
            outcome[order[position]] = [FieldError("files", str(exc).split(": ", 1)[-1])]
            del pending[order[position]]
            continue
        outcome.update(zip(order, results, strict=True))
        break
    return outcome
