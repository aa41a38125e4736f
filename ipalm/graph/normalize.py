"""Turn a validated upload document into a write plan in canonical form.

This is the second half of validation, the part that needs the store's vocabulary: property
names (and their aliases), canonical units, element names, file references. It also converts
units to SI, rotations to unit quaternions and computes identity keys, so that every backend
writes exactly the same thing. It never touches the store; problems are collected and raised
together as one ``DocumentError``.
"""

from __future__ import annotations

import hashlib
import json
import math
import uuid
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from datetime import datetime
from typing import Any

from pydantic import ValidationError

from ipalm.graph import documents as d
from ipalm.graph.errors import DocumentError, FieldError
from ipalm.graph.model import GraspRecord, JsonObject, LabelKind, PoseRecord, PropertyDef
from ipalm.graph.rotations import from_euler
from ipalm.graph.units import UnitError, check_unit, conversion_factor


class Vocabulary:
    """Property definitions indexed by name and by alias."""

    def __init__(self, properties: Iterable[PropertyDef]) -> None:
        self.properties: dict[str, PropertyDef] = {}
        self._by_alias: dict[str, PropertyDef] = {}
        for prop in properties:
            self.properties[prop.name] = prop
        for prop in self.properties.values():
            self._by_alias[prop.name] = prop
            for alias in prop.aliases:
                self._by_alias.setdefault(alias, prop)

    def resolve(self, name: str) -> PropertyDef | None:
        """The property called ``name`` or having it as an alias, if any."""
        return self._by_alias.get(name)


@dataclass(frozen=True, slots=True)
class ObjectSpec:
    """The object a measurement is of: an existing id, or an identity key to find or create."""

    id: str | None
    identity_key: str | None
    dataset: str | None
    dataset_id: str | None
    maker: str | None
    common_name: str | None
    category: str | None
    other: JsonObject | None
    file_key: str | None


@dataclass(frozen=True, slots=True)
class ElementSpec:
    """A setup element, with the key that identifies it: (type, name, parameters)."""

    key: str
    type: str
    name: str
    parameters: JsonObject | None
    output_quantities: tuple[str, ...]


@dataclass(frozen=True, slots=True)
class SetupSpec:
    """A setup: its key is the digest of its elements' keys."""

    key: str
    elements: tuple[ElementSpec, ...]


@dataclass(frozen=True, slots=True)
class SensorOutputSpec:
    """A sensor output to write; ``element_key`` points into the setup's elements."""

    element_key: str
    quantity: str
    unit: str | None
    values: tuple[float, ...] | None
    file_key: str | None
    parameters: JsonObject | None


@dataclass(frozen=True, slots=True)
class ElementValueSpec:
    """One element of a continuous estimate, converted to the canonical unit."""

    name: str
    mean: float
    std: float | None
    unit: str
    input_unit: str | None
    other: JsonObject | None
    file_key: str | None


@dataclass(frozen=True, slots=True)
class EstimateSpec:
    """An estimate to write, with its property resolved (aliases mapped, kind checked)."""

    property: str
    kind: str
    label_kind: LabelKind | None
    method: str | None
    ground_truth: bool
    algorithm: tuple[str, str | None] | None
    elements: tuple[ElementValueSpec, ...]
    probabilities: tuple[tuple[str, float], ...]
    other: JsonObject | None


@dataclass(frozen=True, slots=True)
class MeasurementPlan:
    """Everything one measurement write needs, in canonical form."""

    upload_id: str
    object: ObjectSpec
    setup: SetupSpec
    sensor_outputs: tuple[SensorOutputSpec, ...]
    estimates: tuple[EstimateSpec, ...]
    grasp: GraspRecord | None
    object_pose: PoseRecord | None
    gripper_pose: PoseRecord | None
    ground_truth: bool
    method: str | None
    image_key: str | None
    measured_at: datetime | None


#: The largest std an estimate of a positive quantity may have, relative to its mean. A std is
#: a relative std in the priors' log space (``sigma = std / mean``); above 100 the estimate
#: spans many orders of magnitude and is refused rather than modelled.
MAX_REL_STD = 100.0


def canonical_json(value: Any) -> str:
    """JSON with sorted keys and no spaces: equal values give equal strings."""
    if value is None:
        return "null"
    return json.dumps(value, sort_keys=True, separators=(",", ":"), ensure_ascii=False)


def dumps_or_none(value: Any) -> str | None:
    """``canonical_json(value)``, or None for None (a column or property left empty)."""
    return None if value is None else canonical_json(value)


def loads_or_none(text: str | None) -> Any:
    """The value of a JSON text, or None for None: the inverse of :func:`dumps_or_none`."""
    return None if text is None else json.loads(text)


def _digest(*parts: str) -> str:
    return hashlib.sha256("\x1f".join(parts).encode("utf-8")).hexdigest()


def identity_key(
    dataset: str | None, dataset_id: str | None, maker: str | None, common_name: str | None
) -> str | None:
    """The identity rule of an object instance: (dataset, dataset id), else (maker, common name)."""
    if dataset is not None and dataset_id is not None:
        return canonical_json(["dataset", dataset, dataset_id])
    if maker and common_name:
        return canonical_json(["maker", maker, common_name])
    return None


def _number_problems(value: Any, path: str) -> Iterable[tuple[str, str]]:
    """(path, problem) of every number in a JSON value that ipalm does not take."""
    if isinstance(value, int | float) and not isinstance(value, bool):
        problem = d.magnitude_problem(value)
        if problem is not None:
            yield path, problem
    elif isinstance(value, Mapping):
        for key, item in value.items():
            yield from _number_problems(item, f"{path}.{key}")
    elif isinstance(value, list):
        for i, item in enumerate(value):
            yield from _number_problems(item, f"{path}[{i}]")


def _rotation(
    rotation: d.QuaternionRotation | d.EulerRotation,
) -> tuple[float, float, float, float]:
    q: Sequence[float]
    if isinstance(rotation, d.QuaternionRotation):
        q = rotation.quaternion
    else:
        degrees = rotation.unit.startswith("deg")
        q = from_euler(rotation.order, rotation.euler, degrees=degrees)
    norm = math.sqrt(sum(float(c) * float(c) for c in q))
    x, y, z, w = (float(c) / norm for c in q)
    # q and -q are the same rotation; store the one with w >= 0 so that equal rotations are
    # stored equal (for w near 0, the first clearly non-zero component is made positive).
    first = next((c for c in (w, x, y, z) if abs(c) > 1e-12), 1.0)
    if first < 0:
        x, y, z, w = -x, -y, -z, -w
    return (x + 0.0, y + 0.0, z + 0.0, w + 0.0)


def _pose(pose: d.Pose | None, grasped: bool | None = None) -> PoseRecord | None:
    if pose is None:
        return None
    t = pose.translation
    return PoseRecord((t[0], t[1], t[2]), _rotation(pose.rotation), grasped)


class _Planner:
    """Collects the problems of one document while building its plan."""

    def __init__(self, vocabulary: Vocabulary, file_keys: Iterable[str]) -> None:
        self.vocabulary = vocabulary
        self.supplied_files = set(file_keys)
        self.referenced_files: set[str] = set()
        self.errors: list[FieldError] = []

    def error(self, path: str, message: str) -> None:
        self.errors.append(FieldError(path, message))

    def file(self, key: str | None, path: str) -> str | None:
        if key is None:
            return None
        self.referenced_files.add(key)
        if key not in self.supplied_files:
            self.error(path, f"refers to file {key!r}, which was not supplied with the document")
        return key

    def json_field(self, value: JsonObject | None, path: str) -> JsonObject | None:
        for bad, problem in _number_problems(value, path):
            self.error(bad, problem)
        return value

    def object_spec(self, ref: d.ObjectInstanceRef) -> ObjectSpec:
        return ObjectSpec(
            id=ref.id,
            identity_key=identity_key(ref.dataset, ref.dataset_id, ref.maker, ref.common_name),
            dataset=ref.dataset,
            dataset_id=ref.dataset_id,
            maker=ref.maker,
            common_name=ref.common_name,
            category=ref.category,
            other=self.json_field(ref.other, "object_instance.other"),
            file_key=self.file(ref.file, "object_instance.file"),
        )

    def setup_spec(self, elements: Sequence[d.SetupElement]) -> SetupSpec:
        specs: list[ElementSpec] = []
        seen: dict[str, int] = {}
        for i, element in enumerate(elements):
            if element.name in seen:
                self.error(
                    f"setup[{i}].name",
                    f"{element.name!r} is already the name of setup[{seen[element.name]}]",
                )
                continue
            seen[element.name] = i
            parameters = self.json_field(element.parameters, f"setup[{i}].parameters")
            key = _digest(element.type, element.name, canonical_json(parameters))
            specs.append(
                ElementSpec(
                    key,
                    element.type,
                    element.name,
                    parameters,
                    tuple(dict.fromkeys(element.output_quantities)),
                )
            )
        specs.sort(key=lambda e: e.key)
        return SetupSpec(_digest(*(e.key for e in specs)), tuple(specs))

    def sensor_outputs(
        self, outputs: Sequence[d.SensorOutput], setup: SetupSpec
    ) -> tuple[SensorOutputSpec, ...]:
        by_name = {e.name: e for e in setup.elements}
        seen: set[tuple[str, str]] = set()
        specs: list[SensorOutputSpec] = []
        for i, out in enumerate(outputs):
            path = f"sensor_outputs[{i}]"
            element = by_name.get(out.sensor)
            if element is None:
                self.error(
                    f"{path}.sensor",
                    f"{out.sensor!r} is not the name of an element of this setup"
                    f" (elements: {sorted(by_name)})",
                )
                continue
            if (out.sensor, out.quantity) in seen:
                self.error(
                    f"{path}.quantity", f"a second output of {out.quantity!r} from {out.sensor!r}"
                )
            seen.add((out.sensor, out.quantity))
            if out.unit is not None:
                try:
                    check_unit(out.unit)
                except UnitError as exc:
                    self.error(f"{path}.unit", str(exc))
            specs.append(
                SensorOutputSpec(
                    element.key,
                    out.quantity,
                    out.unit,
                    tuple(out.values) if out.values is not None else None,
                    self.file(out.file, f"{path}.file"),
                    self.json_field(out.parameters, f"{path}.parameters"),
                )
            )
        return tuple(specs)

    def estimate(self, est: d.Estimate, path: str) -> EstimateSpec | None:
        prop = self.vocabulary.resolve(est.property)
        if prop is None:
            known = ", ".join(sorted(self.vocabulary.properties))
            self.error(f"{path}.property", f"unknown property {est.property!r} (known: {known})")
            return None
        kind = "continuous" if est.elements is not None else "categorical"
        if kind != prop.kind:
            self.error(
                path,
                f"{prop.name} is a {prop.kind} property, but the estimate gives"
                f" {'elements' if kind == 'continuous' else 'probabilities'}",
            )
            return None
        if est.kind is not None and est.kind != prop.kind:
            self.error(f"{path}.kind", f"{prop.name} is {prop.kind}, not {est.kind}")
        method = (
            est.method
            if est.method is not None
            else (est.property if est.property != prop.name else None)
        )
        algorithm = (est.algorithm.repository, est.algorithm.version) if est.algorithm else None
        other = self.json_field(est.other, f"{path}.other")
        if est.probabilities is not None:
            return EstimateSpec(
                prop.name,
                kind,
                prop.label_kind,
                method,
                est.ground_truth,
                algorithm,
                (),
                tuple((p.label, p.p) for p in est.probabilities),
                other,
            )
        elements = self.elements(est.elements or [], prop, path)
        return EstimateSpec(
            prop.name, kind, None, method, est.ground_truth, algorithm, elements, (), other
        )

    def elements(
        self, elements: Sequence[d.EstimateElement], prop: PropertyDef, path: str
    ) -> tuple[ElementValueSpec, ...]:
        specs: list[ElementValueSpec] = []
        names: set[str] = set()
        allowed = prop.elements or (prop.name,)
        for j, el in enumerate(elements):
            epath = f"{path}.elements[{j}]"
            name = el.name
            if name is None:
                if len(allowed) != 1:
                    self.error(
                        f"{epath}.name",
                        f"{prop.name} has elements {list(allowed)}: name which one this is",
                    )
                    continue
                name = allowed[0]
            elif name not in allowed and not (len(allowed) == 1 and name in prop.aliases):
                self.error(
                    f"{epath}.name",
                    f"{name!r} is not an element of {prop.name} (elements: {list(allowed)})",
                )
                continue
            elif len(allowed) == 1:
                name = allowed[0]
            if name in names:
                self.error(f"{epath}.name", f"element {name!r} is given twice")
                continue
            names.add(name)
            factor = self._factor(el.unit, prop, f"{epath}.unit")
            if factor is None:
                continue
            mean = el.mean * factor
            if prop.positive and mean <= 0:
                self.error(f"{epath}.mean", f"{prop.name} must be positive, got {el.mean}")
            std = el.std * factor if el.std is not None else None
            if not math.isfinite(mean) or (std is not None and not math.isfinite(std)):
                self.error(f"{epath}.mean", "out of range once converted to the canonical unit")
                continue
            if prop.positive and std is not None and mean > 0 and std > MAX_REL_STD * mean:
                self.error(
                    f"{epath}.std",
                    f"{el.std!r} is more than {MAX_REL_STD:g} times the mean {el.mean!r}: an"
                    " estimate this vague says nothing about the value and would swamp a prior",
                )
                continue
            specs.append(
                ElementValueSpec(
                    name,
                    mean,
                    std,
                    prop.unit,
                    el.unit,
                    self.json_field(el.other, f"{epath}.other"),
                    self.file(el.file, f"{epath}.file"),
                )
            )
        return tuple(specs)

    def _factor(self, unit: str | None, prop: PropertyDef, path: str) -> float | None:
        if unit is None:
            if prop.unit == "":
                return 1.0
            self.error(path, f"a unit is required for {prop.name} (canonical unit {prop.unit})")
            return None
        try:
            return conversion_factor(unit, prop.unit)
        except UnitError as exc:
            self.error(path, str(exc))
            return None

    def grasp(self, grasp: d.Grasp | None) -> GraspRecord | None:
        if grasp is None:
            return None
        if grasp.effort_unit is not None:
            try:
                check_unit(grasp.effort_unit)
            except UnitError as exc:
                self.error("grasp.effort_unit", str(exc))
        t = grasp.translation
        return GraspRecord(
            (t[0], t[1], t[2]),
            _rotation(grasp.rotation),
            grasp.grasped,
            grasp.closing_speed,
            grasp.max_effort,
            grasp.effort_unit,
        )

    def check_unreferenced_files(self) -> None:
        for key in sorted(self.supplied_files - self.referenced_files):
            self.error(f"files.{key}", "supplied but not referenced by the document")


def plan_measurement(
    doc: d.MeasurementDocument, vocabulary: Vocabulary, file_keys: Iterable[str] = ()
) -> MeasurementPlan:
    """Check ``doc`` against the vocabulary and the supplied file names; return its write plan.

    Raises DocumentError with every problem found.
    """
    planner = _Planner(vocabulary, file_keys)
    obj = planner.object_spec(doc.object_instance)
    setup = planner.setup_spec(doc.setup)
    outputs = planner.sensor_outputs(doc.sensor_outputs, setup)
    estimates = [planner.estimate(est, f"estimates[{i}]") for i, est in enumerate(doc.estimates)]
    grasp = planner.grasp(doc.grasp)
    image_key = planner.file(doc.image, "image")
    planner.check_unreferenced_files()
    if planner.errors:
        raise DocumentError(planner.errors)
    return MeasurementPlan(
        upload_id=doc.upload_id or f"auto-{uuid.uuid4().hex}",
        object=obj,
        setup=setup,
        sensor_outputs=outputs,
        estimates=tuple(e for e in estimates if e is not None),
        grasp=grasp,
        object_pose=_pose(doc.object_pose),
        gripper_pose=_pose(
            doc.gripper_pose, doc.gripper_pose.grasped if doc.gripper_pose else None
        ),
        ground_truth=doc.ground_truth,
        method=doc.method,
        image_key=image_key,
        measured_at=doc.measured_at,
    )


def plan_object_instance(
    ref: Mapping[str, Any] | d.ObjectInstanceRef, vocabulary: Vocabulary
) -> ObjectSpec:
    """Validate an ``object_instance`` part on its own (no files can come with it)."""
    if not isinstance(ref, d.ObjectInstanceRef):
        try:
            ref = d.ObjectInstanceRef.model_validate(ref)
        except ValidationError as exc:
            raise DocumentError(d.errors_from_pydantic(exc)).prefixed("object_instance") from None
    planner = _Planner(vocabulary, ())
    spec = planner.object_spec(ref)
    if planner.errors:
        raise DocumentError(planner.errors)
    return spec
