"""The rules every backend applies before it writes: ownership, grasp proposals and outcomes, an
object instance's fill-ins and an upload's warnings."""

from __future__ import annotations

import json
import math
import numbers
from collections.abc import Callable, Mapping, Sequence
from dataclasses import replace
from datetime import datetime
from typing import Any

from ipalm.graph.documents import QUATERNION_TOLERANCE, magnitude_problem
from ipalm.graph.errors import Conflict, DocumentError, FieldError, Forbidden, NotFound
from ipalm.graph.evidence import (
    DEFAULT_REL_STD,
    MIN_REL_STD,
    EstimateFacts,
    hard_label,
)
from ipalm.graph.grippers import MAX_GRIPPERS
from ipalm.graph.model import (
    AlgorithmRecord,
    GraspOutcome,
    GraspProposalInput,
    GraspProposalRecord,
    ObjectInstanceRecord,
    PoseRecord,
    UserRecord,
)
from ipalm.graph.names import name_problem
from ipalm.graph.normalize import (
    MeasurementPlan,
    ObjectSpec,
    canonical_json,
)
from ipalm.graph.timestamps import format_time, new_id, parse_time, time_range_problem


def check_may_change(owner: str | None, user: UserRecord, what: str) -> None:
    """Forbidden unless ``user`` owns the ``what`` (owned by ``owner``) or is an admin."""
    if not user.is_admin and (owner is None or owner != user.username):
        raise Forbidden(f"only the {what}'s owner or an admin may change it")


def check_gripper_change(
    name: str, exists: bool, owner: str | None, count: int, user: UserRecord
) -> None:
    """Forbidden unless ``user`` may change the gripper ``name`` (its owner or an admin; a
    built-in one, owned by nobody, only an admin); Conflict for a new one beyond the cap."""
    if exists:
        check_may_change(owner, user, f"gripper {name!r}")
    elif count >= MAX_GRIPPERS:
        raise Conflict(f"the registry already holds {MAX_GRIPPERS} grippers, its limit")


def check_outcome_may_be_recorded(
    proposal_id: str, owner: str | None, found: bool, user: UserRecord
) -> None:
    """NotFound for an unknown proposal; Forbidden unless ``user`` owns it or is an admin."""
    if not found:
        raise NotFound(f"no grasp proposal {proposal_id!r}")
    check_may_change(owner, user, "grasp proposal")


def check_executing_measurement(measurement_id: str, found: bool, same_object: bool) -> None:
    """NotFound for an unknown measurement; DocumentError when it is of another object instance
    than the proposal it executed (instances linked as the same object count as one)."""
    if not found:
        raise NotFound(f"no measurement {measurement_id!r}")
    if not same_object:
        raise DocumentError(
            [
                FieldError(
                    "measurement_id",
                    f"measurement {measurement_id!r} is of another object instance than the"
                    " proposal",
                )
            ]
        )


#: The most grasp proposals one ``write_grasp_proposals`` call takes.
MAX_GRASP_PROPOSALS = 10_000


def _number(value: Any, path: str, errors: list[FieldError]) -> float | None:
    """``value`` (any real number, numpy's too, but not a boolean) as a finite float within
    ±MAX_MAGNITUDE, or None with an error."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        errors.append(FieldError(path, f"must be a number, got {type(value).__name__}"))
        return None
    number = int(value) if isinstance(value, numbers.Integral) else float(value)
    problem = magnitude_problem(number)
    if problem is not None:
        errors.append(FieldError(path, problem))
        return None
    return float(number) + 0.0


def _vector(value: Any, n: int, path: str, errors: list[FieldError]) -> list[float] | None:
    """``value`` (a list, tuple or array) as ``n`` finite floats, or None with errors."""
    items: list[Any] | None = None
    if not isinstance(value, str | bytes | Mapping):
        try:
            items = list(value)
        except TypeError:
            items = None
    if items is None or len(items) != n:
        errors.append(FieldError(path, f"must be a list of {n} numbers"))
        return None
    before = len(errors)
    out = [_number(v, f"{path}[{i}]", errors) for i, v in enumerate(items)]
    if len(errors) > before:
        return None
    return [v for v in out if v is not None]


def unit_quaternion(
    value: Any, path: str, errors: list[FieldError]
) -> tuple[float, float, float, float] | None:
    """A quaternion (x, y, z, w) of unit length (within QUATERNION_TOLERANCE), normalised with
    w >= 0 as upload documents' rotations are (``normalize.py``); None with an error."""
    q = _vector(value, 4, path, errors)
    if q is None:
        return None
    norm = math.sqrt(sum(c * c for c in q))
    if abs(norm - 1.0) > QUATERNION_TOLERANCE:
        errors.append(FieldError(path, f"must have unit length, its norm is {norm:.6g}"))
        return None
    x, y, z, w = (c / norm for c in q)
    first = next((c for c in (w, x, y, z) if abs(c) > 1e-12), 1.0)
    if first < 0:
        x, y, z, w = -x, -y, -z, -w
    return (x + 0.0, y + 0.0, z + 0.0, w + 0.0)


def _json_problems(value: Any, path: str) -> list[FieldError]:
    """What keeps ``value`` from being stored as JSON: non-finite numbers, other types."""
    if value is None or isinstance(value, bool | str):
        return []
    if isinstance(value, int | float):
        problem = magnitude_problem(value)
        return [] if problem is None else [FieldError(path, problem)]
    if isinstance(value, Mapping):
        problems = []
        for key, item in value.items():
            if not isinstance(key, str):
                problems.append(FieldError(path, f"keys must be strings, got {key!r}"))
            else:
                problems += _json_problems(item, f"{path}.{key}")
        return problems
    if isinstance(value, list | tuple):
        return [p for i, item in enumerate(value) for p in _json_problems(item, f"{path}[{i}]")]
    return [FieldError(path, f"not a JSON value: {type(value).__name__}")]


def _grasp_algorithm(value: Any, path: str, errors: list[FieldError]) -> AlgorithmRecord | None:
    if value is None:
        return None
    if not isinstance(value, AlgorithmRecord):
        errors.append(FieldError(path, "must be an AlgorithmRecord(repository, version)"))
        return None
    if not isinstance(value.repository, str) or not 1 <= len(value.repository) <= 500:
        errors.append(FieldError(f"{path}.repository", "must be a text of 1-500 characters"))
    if value.version is not None and (
        not isinstance(value.version, str) or not 1 <= len(value.version) <= 200
    ):
        errors.append(FieldError(f"{path}.version", "must be a text of 1-200 characters"))
    return value


def plan_grasp_proposals(
    object_id: str,
    gripper: str,
    proposals: Sequence[GraspProposalInput],
    owner: str,
    now: datetime,
) -> list[GraspProposalRecord]:
    """The records to store for ``proposals``: validated, in canonical form, with new ids.

    Rotations become unit quaternions with w >= 0, approach directions unit vectors. Raises
    one DocumentError naming every problem by its path (``proposals[3].width``).
    """
    errors: list[FieldError] = []
    if not isinstance(gripper, str) or not 1 <= len(gripper) <= 200:
        errors.append(FieldError("gripper", "must be a text of 1-200 characters"))
    elif (problem := name_problem(gripper)) is not None:
        errors.append(FieldError("gripper", problem))
    if len(proposals) > MAX_GRASP_PROPOSALS:
        errors.append(
            FieldError("proposals", f"at most {MAX_GRASP_PROPOSALS} a call, got {len(proposals)}")
        )
        raise DocumentError(errors)
    records: list[GraspProposalRecord] = []
    created = parse_time(format_time(now))
    for i, p in enumerate(proposals):
        path = f"proposals[{i}]"
        if not isinstance(p, GraspProposalInput):
            errors.append(FieldError(path, "must be a GraspProposalInput"))
            continue
        before = len(errors)
        t = _vector(p.translation, 3, f"{path}.translation", errors)
        q = unit_quaternion(p.rotation, f"{path}.rotation", errors)
        width = _number(p.width, f"{path}.width", errors)
        if width is not None and width < 0:
            errors.append(FieldError(f"{path}.width", f"must be >= 0, got {width!r}"))
        a = _vector(p.approach, 3, f"{path}.approach", errors)
        approach: tuple[float, float, float] | None = None
        if a is not None:
            norm = math.sqrt(sum(c * c for c in a))
            if norm < 1e-9:
                errors.append(FieldError(f"{path}.approach", "must be a non-zero vector"))
            else:
                approach = (a[0] / norm + 0.0, a[1] / norm + 0.0, a[2] / norm + 0.0)
        score = _number(p.score, f"{path}.score", errors)
        scores: dict[str, float] = {}
        if not isinstance(p.scores, Mapping):
            errors.append(FieldError(f"{path}.scores", "must be an object of named numbers"))
        else:
            for name, value in p.scores.items():
                if not isinstance(name, str) or not 1 <= len(name) <= 200 or name_problem(name):
                    errors.append(FieldError(f"{path}.scores", f"bad score name {name!r}"))
                    continue
                number = _number(value, f"{path}.scores.{name}", errors)
                if number is not None:
                    scores[name] = number
        algorithm = _grasp_algorithm(p.algorithm, f"{path}.algorithm", errors)
        assumed: dict[str, Any] = {}
        if not isinstance(p.assumed_properties, Mapping):
            errors.append(FieldError(f"{path}.assumed_properties", "must be a JSON object"))
        else:
            errors += _json_problems(p.assumed_properties, f"{path}.assumed_properties")
            assumed = dict(p.assumed_properties)
        if len(errors) > before:
            continue
        assert t is not None and q is not None and approach is not None
        assert width is not None and score is not None
        records.append(
            GraspProposalRecord(
                id=new_id(),
                object_instance_id=object_id,
                gripper=gripper,
                pose=PoseRecord((t[0], t[1], t[2]), q),
                approach=approach,
                width=width,
                score=score,
                scores=scores,
                algorithm=algorithm,
                # Stored as canonical JSON: what is returned is what a read gives back.
                assumed_properties=json.loads(canonical_json(assumed)),
                outcome=None,
                measurement_id=None,
                owner=owner,
                created=created,
            )
        )
    if errors:
        raise DocumentError(errors)
    return records


def check_grasp_outcome(outcome: GraspOutcome, now: datetime) -> GraspOutcome:
    """A valid outcome in canonical form (``evaluated`` defaults to ``now``, times are UTC
    to the microsecond); DocumentError with paths under ``outcome``."""
    errors: list[FieldError] = []
    if not isinstance(outcome, GraspOutcome):
        raise DocumentError([FieldError("outcome", "must be a GraspOutcome")])
    if not isinstance(outcome.success, bool):
        errors.append(FieldError("outcome.success", "must be true or false"))
    height = None
    if outcome.lifted_height is not None:  # negative when the object sank or fell
        height = _number(outcome.lifted_height, "outcome.lifted_height", errors)
    if outcome.reason is not None and (
        not isinstance(outcome.reason, str) or len(outcome.reason) > 2000
    ):
        errors.append(FieldError("outcome.reason", "must be a text of at most 2000 characters"))
    evaluated = outcome.evaluated if outcome.evaluated is not None else now
    if not isinstance(evaluated, datetime) or evaluated.tzinfo is None:
        errors.append(FieldError("outcome.evaluated", "must be a time with a time zone"))
    elif (problem := time_range_problem(evaluated)) is not None:
        errors.append(FieldError("outcome.evaluated", problem))
    if errors:
        raise DocumentError(errors)
    return GraspOutcome(outcome.success, height, outcome.reason, parse_time(format_time(evaluated)))


def object_fill_and_warnings(
    existing: ObjectInstanceRecord,
    spec: ObjectSpec,
    writer: UserRecord,
    path: str = "object_instance",
) -> tuple[dict[str, Any], list[str]]:
    """Which empty fields of a stored object an upload fills, and which it leaves (with a warning).

    Identity fields are equal by construction. The object's owner (or an admin) fills empty
    fields; values that differ from stored ones are kept as stored, and so is everything when
    someone else writes: each case is named in a warning.
    """
    may_change = writer.is_admin or existing.owner == writer.username
    fill: dict[str, Any] = {}
    warnings: list[str] = []
    for name in ("dataset", "dataset_id", "maker", "common_name", "category", "other"):
        given = getattr(spec, name)
        stored = getattr(existing, name)
        if given is None or given == stored:
            continue
        if stored is None and may_change:
            fill[name] = given
        elif stored is None:
            warnings.append(
                f"{path}.{name}: {given!r} is not stored; only the object's owner"
                f" ({existing.owner}) may change it"
            )
        else:
            warnings.append(
                f"{path}.{name}: {given!r} differs from the stored {stored!r};"
                " the stored value is kept"
            )
    return fill, warnings


def ground_truth_of_owner(
    plan: MeasurementPlan, object_owner: str | None, writer: UserRecord, path: str
) -> tuple[MeasurementPlan, list[str]]:
    """A plan whose ground-truth flags stand only if ``writer`` may state the object's ground
    truth: its owner (``object_owner``) or an admin. Anyone else's flags (on the measurement
    or on an estimate) are dropped, so that their estimates count as ordinary ones, and each
    dropped flag is named in a warning."""
    if writer.is_admin or (object_owner is not None and object_owner == writer.username):
        return plan, []
    reason = (
        f"stored as an ordinary estimate; only the object's owner ({object_owner})"
        " or an admin may state its ground truth"
    )
    warnings = [f"{path}.ground_truth: {reason}"] if plan.ground_truth else []
    estimates = []
    for j, est in enumerate(plan.estimates):
        if est.ground_truth:
            warnings.append(f"{path}.estimates[{j}].ground_truth: {reason}")
            est = replace(est, ground_truth=False)
        estimates.append(est)
    if not warnings:
        return plan, []
    return replace(plan, ground_truth=False, estimates=tuple(estimates)), warnings


def category_from_ground_truth(
    plan: MeasurementPlan, path: str
) -> tuple[MeasurementPlan, list[str]]:
    """A plan whose object names no category takes the one a ground-truth estimate states.

    The object's category is then filled like any other empty field (by its owner only; see
    ``object_fill_and_warnings``), and the upload says so.
    """
    if plan.object.category is not None:
        return plan, []
    for j, est in enumerate(plan.estimates):
        if est.label_kind != "category":
            continue
        label = hard_label(EstimateFacts.from_spec(est, plan.ground_truth))
        if label is not None:
            note = (
                f"{path}.object_instance.category: {label!r}, from the ground-truth estimate"
                f" estimates[{j}]"
            )
            return replace(plan, object=replace(plan.object, category=label)), [note]
    return plan, []


def std_warnings(plan: MeasurementPlan, path: str, positive: set[str]) -> list[str]:
    """What the priors will make of the stds of a plan's estimates, when not what was given
    (``positive``: the properties modelled in log space)."""
    out = []
    for j, est in enumerate(plan.estimates):
        if est.kind != "continuous" or est.property not in positive:
            continue
        for k, el in enumerate(est.elements):
            where = f"{path}.estimates[{j}].elements[{k}].std"
            if el.std is None:
                out.append(
                    f"{where}: no std; the priors take a relative std of {DEFAULT_REL_STD:.0%}"
                )
            elif el.mean > 0 and el.std / el.mean < MIN_REL_STD:
                out.append(
                    f"{where}: {el.std!r} is below {MIN_REL_STD:.1%} of the value; the priors"
                    f" take {MIN_REL_STD:.1%} (an infinitely precise estimate would outweigh"
                    " everything else)"
                )
    return out


def check_is_a(name: str, parent: str, path: str, is_ancestor: Callable[[str, str], bool]) -> None:
    """DocumentError at ``path`` if ``name`` is-a ``parent`` would close a cycle.

    It would when ``parent`` is ``name`` itself or ``name`` is already one of ``parent``'s
    ancestors; ``is_ancestor(ancestor, name)`` is the backend's query of the stored hierarchy.
    """
    if parent == name or is_ancestor(name, parent):
        raise DocumentError([FieldError(path, f"{name!r} is-a {parent!r} would make a cycle")])


_ASCII_LOWER = str.maketrans("ABCDEFGHIJKLMNOPQRSTUVWXYZ", "abcdefghijklmnopqrstuvwxyz")


def name_key(text: str) -> str:
    """The key a username or an email is unique by: ASCII letters lowercased (as SQLite's
    ``lower``), so ``VICTIM1`` and ``victim1`` are one name."""
    return text.translate(_ASCII_LOWER)


def username_taken(user: UserRecord, taken_username: str) -> Conflict:
    """The Conflict of a new ``user`` whose username or email is already another user's: the
    same message either way, so that it never confirms that an email is registered."""
    del taken_username
    return Conflict("this username or email is already registered")
