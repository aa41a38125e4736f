"""Import of the 2022 upload documents (Butler's formatter, the Django server's upload format).

A 2022 document is ``{"measurement": {...}, "entry": {...}}`` (or ``"entries": [...]``), as the
Butler formatter wrote it to ``upload_dicts/upload_dict_<ts>_<prop>_<k>.json`` and as the 2022
server read it from its ``measurement`` form field. ``convert_legacy`` turns one into ipalm's own
upload document (``ipalm.graph.documents.MeasurementDocument``) plus the files to send with it:

- every problem is collected and raised as one ``DocumentError`` whose paths point into the
  *legacy* document (``entry.values[0].mean``,
  ``measurement.sensor_outputs.robotiq_2f85.current[3]``);
- what was assumed (a property's default unit for null units, degrees for rotations, a missing
  file left out) is listed in ``LegacyConversion.notes``, never done silently;
- nothing is renormalised, invented or dropped without a note: the silent alterations of the
  2022 server's upload validation become errors or notes here;
- the upload id is derived from the content, so importing the same file twice writes nothing new.

The tables below are the key groups and type names that the 2022 server's upload validation
and the 2022 formatter used; everything not in them is refused with its path (the 2022 server
ignored unknown keys).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

from ipalm.graph.documents import MAX_LIST_LENGTH, MAX_SERIES_LENGTH, parse_measurement_document
from ipalm.graph.errors import DocumentError, FieldError
from ipalm.graph.model import JsonObject, PropertyDef, PropertyKind, builtin_properties
from ipalm.graph.normalize import Vocabulary, plan_measurement
from ipalm.graph.units import UnitError, conversion_factor

# -- the 2022 format (the server's upload validation, the formatter and the example data files) --

TOP_LEVEL_KEYS = ("measurement", "entry", "entries")
"""Keys of a 2022 upload document (as the 2022 server read its ``measurement`` form field)."""

MEASUREMENT_KEYS = (
    "object_instance",
    "setup",
    "sensor_outputs",
    "grasp",
    "object_pose",
    "gripper_pose",
    "consider_this_ground_truth",
    "ground_truth",
    "method",
    "png",
)
"""Keys of ``measurement`` the 2022 formatter writes or the 2022 server's upload validation
reads."""

REQUIRED_MEASUREMENT_KEYS = ("object_instance", "setup")
"""Keys ``measurement`` must have; ``sensor_outputs`` (required in 2022) may be absent here."""

OBJECT_INSTANCE_KEYS = ("dataset", "dataset_id", "maker", "common_name", "other", "category")
"""Keys of ``measurement.object_instance`` in the 2022 format; ``category`` is ipalm's own
extension."""

OBJECT_NAME_KEYS = ("dataset", "dataset_id", "maker", "common_name", "category")
"""The string fields of ``object_instance``."""

GROUND_TRUTH_KEYS = ("consider_this_ground_truth", "ground_truth")
"""The two names of the measurement's ground-truth flag (in the 2022 server and formatter)."""

POSE_KEYS: dict[str, tuple[str, ...]] = {
    "object_pose": ("rotation", "translation", "position", "rotation_unit"),
    "gripper_pose": ("rotation", "translation", "position", "rotation_unit", "grasped"),
    "grasp": ("rotation", "translation", "position", "rotation_unit", "grasped"),
}
"""Keys of each pose; ``position`` is the 2022 formatter's old name of ``translation`` (the
formatter renamed ``position`` to ``translation``); ``rotation_unit`` is ipalm's extension."""

TRANSLATION_SYNONYM = "position"

ROTATION_UNITS = ("deg", "rad")
"""Values of ``rotation_unit``; without it a legacy rotation is taken as degrees, as in the 2022
example data files."""

DEFAULT_ROTATION_UNIT = "deg"
DEFAULT_ROTATION_ORDER = "xyz"

ENTRY_KEYS = ("type", "name", "repository", "values", "ground_truth")
"""Keys of an entry (the 2022 data model's Entry and the 2022 server's upload validation: type,
repository, values and name)."""

REQUIRED_ENTRY_KEYS = ("type", "name", "values")
"""Keys an entry must have (``repository`` may be absent or null)."""

ENTRY_TYPES: dict[str, PropertyKind] = {
    "categorical": "categorical",
    "continuous": "continuous",
    "size": "continuous",
    "other": "continuous",
}
"""The 2022 entry types (the 2022 data model's Entry: continuous/size/categorical/other) and the
kind of estimate each gives."""

CATEGORICAL_VALUE_KEYS = ("name", "probability")
"""The key group of a categorical value (in the 2022 server's upload validation)."""

CONTINUOUS_VALUE_KEYS = ("name", "mean", "value", "std", "units", "other")
"""The key groups {name, mean, std, units} and {name, value, std, units} of a continuous value
(in the 2022 server's upload validation), plus the ``other`` of the 2022 data model's
PropertyElement."""

MEAN_KEYS = ("mean", "value")
"""The two names of a continuous value's mean (in the 2022 server and formatter)."""

PROBABILITY_TOLERANCE = 1e-3
"""How far from 1 a categorical estimate's probabilities may sum."""

MAX_NAME_LENGTH = 200
MAX_FILE_KEY_LENGTH = 255
MAX_REPOSITORY_LENGTH = 500
MAX_SETUP_ELEMENTS = 100
MAX_ERRORS_PER_SERIES = 10
"""Most problems reported for one raw series before the rest are summarised."""

_SEPARATORS = re.compile(r"[\\/]")


# -- public API -------------------------------------------------------------------------------


@dataclass(frozen=True)
class LegacyConversion:
    """The result of converting one 2022 document.

    ``document`` is a native upload document (a JSON-ready dict); ``files`` maps each file key it
    refers to onto the local file to send; ``notes`` say what was assumed; ``skipped`` lists the
    estimates dropped under ``skip_invalid_estimates``, with their legacy paths and reasons.
    """

    document: JsonObject
    files: dict[str, Path]
    notes: list[str]
    skipped: list[FieldError]
    upload_id: str


class FilesBeside(dict[str, Path]):
    """Files found next to a document, by base name; ``ambiguous`` names the shared base names.

    A base name carried by several files is not a key (the document cannot say which one it
    meant); ``convert_legacy`` notes it where the document refers to it.
    """

    def __init__(
        self,
        files: Mapping[str, Path] | None = None,
        ambiguous: Mapping[str, Sequence[Path]] | None = None,
    ) -> None:
        super().__init__(files or {})
        self.ambiguous: dict[str, tuple[Path, ...]] = {
            name: tuple(paths) for name, paths in (ambiguous or {}).items()
        }


def load_legacy_json(path: Path | str) -> JsonObject:
    """Read a 2022 upload file: its ``NaN`` tokens are accepted, and so are its wrapped forms.

    The wrapped forms are those of the 2022 server's form field: the whole document as a JSON
    string holding JSON, or ``{"measurement": "<JSON string of the whole document>"}``. Raises
    DocumentError (path ``""``, with the file name, line and column) for a file that is not JSON
    or not a JSON object.
    """
    path = Path(path)
    raw = path.read_bytes()
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise _load_error(path, f"is not UTF-8 text (byte {exc.start})") from None
    value = _decode(text, path, "")
    # A document saved as a JSON string (the form field's value): decode it again.
    for _ in range(2):
        if not isinstance(value, str):
            break
        value = _decode(value, path, " (inside the JSON string)")
    if (
        isinstance(value, dict)
        and list(value) == ["measurement"]
        and isinstance(value["measurement"], str)
    ):
        inner = _decode(value["measurement"], path, " (inside the measurement string)")
        value = (
            inner if isinstance(inner, dict) and "measurement" in inner else {"measurement": inner}
        )
    if not isinstance(value, dict):
        raise _load_error(path, f"must hold a JSON object, not {_type_name(value)}")
    return value


#: Every regular file of a folder tree by base name: each resolved target with the path found.
FolderListing = dict[str, dict[Path, Path]]


def list_folder(folder: Path | str) -> FolderListing:
    """Every regular file in ``folder`` and its subfolders, by base name (``find_files_beside``
    rules: symbolic links are not followed out of the folder, linked folders not entered)."""
    folder = Path(folder)
    root = folder.resolve()
    found: FolderListing = {}
    for dirpath, dirnames, filenames in os.walk(folder, followlinks=False):
        dirnames.sort()
        for name in sorted(filenames):
            candidate = Path(dirpath) / name
            try:
                target = candidate.resolve(strict=True)
            except (OSError, RuntimeError):
                continue
            if not target.is_relative_to(root) or not target.is_file():
                continue
            found.setdefault(name, {}).setdefault(target, candidate)
    return found


def find_files_beside(
    document_path: Path | str, listing: FolderListing | None = None
) -> FilesBeside:
    """Every regular file in the document's folder and its subfolders, keyed by base name.

    Symbolic links are not followed out of the folder (a linked file is kept only if it lies
    inside it; linked folders are not entered); the document itself is left out. A base name
    shared by several files is kept by neither, and listed in the result's ``ambiguous``.
    ``listing`` is ``list_folder`` of the document's folder when the caller has it already
    (many documents in one folder are then not listed again each).
    """
    document_path = Path(document_path)
    if listing is None:
        listing = list_folder(document_path.parent)
    document = document_path.resolve()
    for name in {document_path.name, document.name}:  # only its own names can hold it
        own = listing.get(name)
        if own is not None and document in own:
            listing = {**listing, name: {t: c for t, c in own.items() if t != document}}
    files = {name: next(iter(p.values())) for name, p in listing.items() if len(p) == 1}
    ambiguous = {name: list(p.values()) for name, p in listing.items() if len(p) > 1}
    return FilesBeside(files, ambiguous)


def convert_legacy(
    data: Mapping[str, Any],
    files_beside: Mapping[str, Path] | None = None,
    *,
    skip_invalid_estimates: bool = False,
    vocabulary: Vocabulary | None = None,
) -> LegacyConversion:
    """Convert a decoded 2022 upload document into a native upload document and its files.

    ``files_beside`` maps base names onto local files (``find_files_beside`` builds it): a file
    path in the document is matched by its base name; a file that is not there is left out of
    the document, with a note. With ``skip_invalid_estimates``, an estimate whose values cannot
    be stored (NaN, infinity, a negative std, probabilities that do not sum to 1, ...) is
    dropped and listed in ``skipped``, and the rest of the measurement is kept; structural
    problems are errors either way. Raises DocumentError listing every problem with its path in
    the legacy document. The result is checked with ``parse_measurement_document`` and
    ``plan_measurement`` before it is returned.
    """
    if vocabulary is None:
        vocabulary = _builtin_vocabulary()
    converter = _Converter(vocabulary, files_beside, skip_invalid_estimates)
    document = converter.convert(data)
    if converter.errors:
        raise DocumentError(converter.errors)
    upload_id = legacy_upload_id(data, converter.files)
    document = {"upload_id": upload_id, **document}
    plan_measurement(parse_measurement_document(document), vocabulary, converter.files.keys())
    return LegacyConversion(
        document=document,
        files=dict(sorted(converter.files.items())),
        notes=converter.notes,
        skipped=converter.skipped,
        upload_id=upload_id,
    )


def legacy_upload_id(data: Mapping[str, Any], files: Mapping[str, Path]) -> str:
    """The upload id of a legacy document: a digest of its content and of its files' bytes.

    ``"legacy-"`` and the first 32 hex digits of the SHA-256 of the canonical JSON of ``data``
    (sorted keys, no spaces, NaN as the string ``"NaN"``) followed by each file's key and
    SHA-256, in key order.
    """
    digest = hashlib.sha256(_canonical_legacy_json(data).encode("utf-8"))
    for key in sorted(files):
        with files[key].open("rb") as handle:
            file_sha = hashlib.file_digest(handle, "sha256").hexdigest()
        digest.update(f"\x1f{key}\x1f{file_sha}".encode())
    return "legacy-" + digest.hexdigest()[:32]


# -- helpers ----------------------------------------------------------------------------------


@lru_cache(maxsize=1)
def _builtin_vocabulary() -> Vocabulary:
    return Vocabulary(builtin_properties())


def _load_error(path: Path, message: str) -> DocumentError:
    return DocumentError([FieldError("", f"{path.name} {message}")])


def _decode(text: str, path: Path, where: str) -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise _load_error(
            path, f"is not valid JSON{where}: {exc.msg} at line {exc.lineno} column {exc.colno}"
        ) from None


def _type_name(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, int | float):
        return "a number"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, Mapping):
        return "an object"
    if isinstance(value, list | tuple):
        return "a list"
    return type(value).__name__


def _finite_for_hashing(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return "NaN" if math.isnan(value) else ("Infinity" if value > 0 else "-Infinity")
    if isinstance(value, Mapping):
        return {str(k): _finite_for_hashing(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite_for_hashing(v) for v in value]
    return value


def _canonical_legacy_json(data: Mapping[str, Any]) -> str:
    return json.dumps(
        _finite_for_hashing(data),
        sort_keys=True,
        separators=(",", ":"),
        ensure_ascii=False,
        allow_nan=False,
        default=str,
    )


def _number(value: Any) -> float | None:
    """``value`` as a float if it is a JSON number (never a bool or a string), else None."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    return float(value)


def _show_number(value: float) -> str:
    """A number as the 2022 JSON wrote it (``NaN``, ``Infinity``), for messages."""
    if math.isnan(value):
        return "NaN"
    if math.isinf(value):
        return "Infinity" if value > 0 else "-Infinity"
    return repr(value)


def _base_name(reference: str) -> str:
    return _SEPARATORS.split(reference)[-1]


def _non_json_paths(value: Any, path: str) -> Iterable[tuple[str, str]]:
    """Paths in ``value`` that hold something other than finite JSON, with what is wrong."""
    if value is None or isinstance(value, bool | str | int):
        return
    if isinstance(value, float):
        if not math.isfinite(value):
            yield path, "must be a finite number (NaN and infinity are not stored)"
    elif isinstance(value, Mapping):
        for key, item in value.items():
            if not isinstance(key, str):
                yield path, f"has a key that is not a string: {key!r}"
            else:
                yield from _non_json_paths(item, f"{path}.{key}")
    elif isinstance(value, list):
        for i, item in enumerate(value):
            yield from _non_json_paths(item, f"{path}[{i}]")
    else:
        yield path, f"is not a JSON value ({type(value).__name__})"


@dataclass
class _EstimateProblems:
    """Problems of one estimate; ``soft`` ones are invalid values that skipping may drop."""

    problems: list[tuple[FieldError, bool]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    def hard(self, path: str, message: str) -> None:
        self.problems.append((FieldError(path, message), False))

    def soft(self, path: str, message: str) -> None:
        self.problems.append((FieldError(path, message), True))

    @property
    def structural(self) -> bool:
        return any(not soft for _, soft in self.problems)


class _Converter:
    """Converts one legacy document, collecting errors, notes and files on the way."""

    def __init__(
        self, vocabulary: Vocabulary, files_beside: Mapping[str, Path] | None, skip: bool
    ) -> None:
        self.vocabulary = vocabulary
        self.files_beside: Mapping[str, Path] = files_beside or {}
        self.ambiguous: Mapping[str, tuple[Path, ...]] = (
            files_beside.ambiguous if isinstance(files_beside, FilesBeside) else {}
        )
        self.skip = skip
        self.errors: list[FieldError] = []
        self.notes: list[str] = []
        self.skipped: list[FieldError] = []
        self.files: dict[str, Path] = {}
        self.references: dict[str, set[str]] = {}

    def error(self, path: str, message: str) -> None:
        self.errors.append(FieldError(path, message))

    def note(self, path: str, message: str) -> None:
        self.notes.append(f"{path}: {message}")

    def unknown_keys(self, value: Mapping[str, Any], known: Sequence[str], path: str) -> None:
        for key in value:
            if key not in known:
                self.error(
                    f"{path}.{key}" if path else str(key),
                    f"unknown key (known keys: {', '.join(known)})",
                )

    def name(self, value: Any, path: str, what: str = "a name") -> str | None:
        """``value`` if it is a usable name (a non-empty string of at most 200 characters)."""
        if not isinstance(value, str):
            self.error(path, f"{what} must be a string, got {_type_name(value)}")
            return None
        if not value:
            self.error(path, f"{what} must not be empty")
            return None
        if len(value) > MAX_NAME_LENGTH:
            self.error(path, f"{what} is longer than {MAX_NAME_LENGTH} characters")
            return None
        return value

    # -- the whole document -------------------------------------------------------------------

    def convert(self, data: Mapping[str, Any]) -> JsonObject:
        if not isinstance(data, Mapping):
            self.error("", f"a 2022 upload document is a JSON object, got {_type_name(data)}")
            return {}
        self.unknown_keys(data, TOP_LEVEL_KEYS, "")
        measurement = data.get("measurement")
        if "measurement" not in data:
            self.error(
                "measurement", "missing: a 2022 document is {measurement: {...}, entry: {...}}"
            )
            measurement = {}
        elif not isinstance(measurement, Mapping):
            self.error("measurement", f"must be an object, got {_type_name(measurement)}")
            measurement = {}
        else:
            self.unknown_keys(measurement, MEASUREMENT_KEYS, "measurement")
            for key in REQUIRED_MEASUREMENT_KEYS:
                if key not in measurement:
                    self.error(f"measurement.{key}", "missing")
        self.collect_references(measurement)

        document: JsonObject = {}
        obj = self.object_instance(measurement)
        if obj is not None:
            document["object_instance"] = obj
        errors_before = len(self.errors)
        setup = self.setup(measurement)
        # With a broken setup, which sensors exist is unknown: do not report every output too.
        setup_ok = "setup" in measurement and len(self.errors) == errors_before
        sensors = {e["name"] for e in setup} if setup_ok else None
        outputs, quantities = self.sensor_outputs(measurement, sensors)
        for element in setup:
            if quantities.get(element["name"]):
                element["output_quantities"] = sorted(quantities[element["name"]])
        document["setup"] = setup
        document["sensor_outputs"] = outputs
        ground_truth = self.ground_truth(measurement)
        document["estimates"] = self.estimates(data, ground_truth)
        document["ground_truth"] = ground_truth
        method = measurement.get("method")
        if method is not None:
            method = self.name(method, "measurement.method", "the method")
            if method is not None:
                document["method"] = method
        for key in ("grasp", "object_pose", "gripper_pose"):
            pose = self.pose(measurement, key)
            if pose is not None:
                document[key] = pose
        png = measurement.get("png")
        if png == "":
            self.note("measurement.png", "empty, taken as no image")
        elif png is not None:
            if isinstance(png, str):
                image = self.file_reference(png, "measurement.png", "image")
                if image is not None:
                    document["image"] = image
            else:
                self.error("measurement.png", f"must be a file path, got {_type_name(png)}")
        return document

    # -- files ---------------------------------------------------------------------------------

    def collect_references(self, measurement: Mapping[str, Any]) -> None:
        """Every file path the document names, by base name (to find clashing base names)."""
        strings: list[str] = []
        if isinstance(measurement.get("png"), str):
            strings.append(measurement["png"])
        outputs = measurement.get("sensor_outputs")
        if isinstance(outputs, Mapping):
            for quantities in outputs.values():
                if isinstance(quantities, Mapping):
                    strings.extend(v for v in quantities.values() if isinstance(v, str))
        for reference in strings:
            self.references.setdefault(_base_name(reference), set()).add(reference)

    def file_reference(self, reference: str, path: str, what: str) -> str | None:
        """The file key for ``reference`` (its base name) if the file is supplied, else None."""
        base = _base_name(reference)
        if not base or base in (".", ".."):
            self.error(path, f"{reference!r} does not end in a file name")
            return None
        if len(base) > MAX_FILE_KEY_LENGTH:
            self.error(path, f"the file name is longer than {MAX_FILE_KEY_LENGTH} characters")
            return None
        source = f" (from {reference})" if reference != base else ""
        if len(self.references.get(base, ())) > 1:
            others = sorted(self.references[base] - {reference})
            self.note(
                path,
                f"file {base!r}{source} shares its base name with {others} in this document,"
                f" so which local file is meant is ambiguous; the {what} was left out",
            )
            return None
        if base in self.ambiguous:
            found = ", ".join(str(p) for p in self.ambiguous[base])
            self.note(
                path,
                f"file {base!r}{source} is ambiguous: several files supplied have that name"
                f" ({found}); the {what} was left out",
            )
            return None
        local = self.files_beside.get(base)
        if local is None:
            self.note(
                path,
                f"file {base!r}{source} is not among the files supplied; the {what} was left out",
            )
            return None
        if not Path(local).is_file():
            self.note(
                path,
                f"file {base!r}{source} was supplied as {local}, which is not a readable file;"
                f" the {what} was left out",
            )
            return None
        self.files[base] = Path(local)
        return base

    # -- measurement parts --------------------------------------------------------------------

    def object_instance(self, measurement: Mapping[str, Any]) -> JsonObject | None:
        path = "measurement.object_instance"
        if "object_instance" not in measurement:
            return None
        value = measurement["object_instance"]
        if not isinstance(value, Mapping):
            self.error(path, f"must be an object, got {_type_name(value)}")
            return None
        self.unknown_keys(value, OBJECT_INSTANCE_KEYS, path)
        obj: JsonObject = {}
        errors_before = len(self.errors)
        for key in OBJECT_NAME_KEYS:
            item = value.get(key)
            if item is None:
                continue
            if isinstance(item, int) and not isinstance(item, bool):
                self.note(
                    f"{path}.{key}", f"the number {item} was taken as the string {str(item)!r}"
                )
                item = str(item)
            if item == "":
                self.note(f"{path}.{key}", "empty, taken as absent")
                continue
            name = self.name(item, f"{path}.{key}", key)
            if name is not None:
                obj[key] = name
        other = value.get("other")
        if other is not None:
            if not isinstance(other, Mapping):
                self.error(f"{path}.other", f"must be an object, got {_type_name(other)}")
            else:
                problems = list(_non_json_paths(other, f"{path}.other"))
                for bad, message in problems:
                    self.error(bad, message)
                if not problems:
                    obj["other"] = dict(other)
        if len(self.errors) > errors_before:
            return None
        if "dataset_id" in obj and "dataset" not in obj:
            self.error(f"{path}.dataset_id", "dataset_id needs dataset")
        elif "dataset_id" not in obj and not ("maker" in obj and "common_name" in obj):
            self.error(
                path,
                "the object is not identified: give dataset and dataset_id, or maker and"
                " common_name",
            )
        return obj

    def setup(self, measurement: Mapping[str, Any]) -> list[JsonObject]:
        path = "measurement.setup"
        if "setup" not in measurement:
            return []
        value = measurement["setup"]
        if not isinstance(value, Mapping):
            self.error(path, f"must be an object {{type: name}}, got {_type_name(value)}")
            return []
        if not value:
            self.error(path, "must name at least one element")
            return []
        if len(value) > MAX_SETUP_ELEMENTS:
            self.error(path, f"has more than {MAX_SETUP_ELEMENTS} elements")
            return []
        elements: list[JsonObject] = []
        owner: dict[str, str] = {}
        for kind in sorted(value):
            epath = f"{path}.{kind}"
            element_type = self.name(kind, epath, "an element type")
            item = value[kind]
            if item is None:
                self.error(epath, "the element has no name (null); every setup element needs one")
                continue
            name = self.name(item, epath, "an element name")
            if element_type is None or name is None:
                continue
            if name in owner:
                self.error(epath, f"{name!r} is also the name of the {owner[name]!r} element")
                continue
            owner[name] = kind
            elements.append({"type": element_type, "name": name})
        return elements

    def sensor_outputs(
        self, measurement: Mapping[str, Any], sensors: set[str] | None
    ) -> tuple[list[JsonObject], dict[str, set[str]]]:
        path = "measurement.sensor_outputs"
        value = measurement.get("sensor_outputs")
        outputs: list[JsonObject] = []
        quantities: dict[str, set[str]] = {}
        if value is None:
            return outputs, quantities
        if not isinstance(value, Mapping):
            self.error(
                path, f"must be an object {{sensor: {{quantity: values}}}}, got {_type_name(value)}"
            )
            return outputs, quantities
        for sensor in sorted(value):
            spath = f"{path}.{sensor}"
            per_sensor = value[sensor]
            if sensors is not None and sensor not in sensors:
                self.error(
                    spath,
                    f"{sensor!r} is not the name of an element of measurement.setup"
                    f" (names: {sorted(sensors)})",
                )
                continue
            if not isinstance(per_sensor, Mapping):
                self.error(
                    spath, f"must be an object {{quantity: values}}, got {_type_name(per_sensor)}"
                )
                continue
            for quantity in sorted(per_sensor):
                qpath = f"{spath}.{quantity}"
                if self.name(quantity, qpath, "a quantity") is None:
                    continue
                item = per_sensor[quantity]
                if isinstance(item, str):
                    quantities.setdefault(sensor, set()).add(quantity)
                    key = self.file_reference(item, qpath, "output")
                    if key is not None:
                        outputs.append({"sensor": sensor, "quantity": quantity, "file": key})
                elif isinstance(item, list):
                    series = self.series(item, qpath)
                    if series is not None:
                        quantities.setdefault(sensor, set()).add(quantity)
                        outputs.append({"sensor": sensor, "quantity": quantity, "values": series})
                else:
                    self.error(
                        qpath, f"must be a list of numbers or a file path, got {_type_name(item)}"
                    )
        return outputs, quantities

    def series(self, values: list[Any], path: str) -> list[float] | None:
        """A raw series: every sample a finite number. Raw data is never cut or skipped."""
        if len(values) > MAX_SERIES_LENGTH:
            self.error(path, f"has {len(values)} samples, more than {MAX_SERIES_LENGTH}")
            return None
        series: list[float] = []
        bad = 0
        for i, item in enumerate(values):
            number = _number(item)
            problem = None
            if number is None:
                problem = f"must be a number, got {_type_name(item)}"
            elif not math.isfinite(number):
                problem = "must be a finite number (NaN and infinity are not stored)"
            if problem is None and number is not None:
                series.append(number)
                continue
            bad += 1
            if bad <= MAX_ERRORS_PER_SERIES:
                self.error(f"{path}[{i}]", problem or "")
        if bad > MAX_ERRORS_PER_SERIES:
            self.error(path, f"{bad - MAX_ERRORS_PER_SERIES} more samples are not finite numbers")
        return series if not bad else None

    def ground_truth(self, measurement: Mapping[str, Any]) -> bool:
        flags: dict[str, bool] = {}
        for key in GROUND_TRUTH_KEYS:
            if key not in measurement:
                continue
            value = measurement[key]
            if value is None:
                self.note(f"measurement.{key}", "null, taken as false")
                flags[key] = False
            elif isinstance(value, bool):
                flags[key] = value
            else:
                self.error(f"measurement.{key}", f"must be true or false, got {_type_name(value)}")
        if len(set(flags.values())) > 1:
            self.error(
                "measurement.ground_truth",
                "contradicts measurement.consider_this_ground_truth",
            )
            return False
        return any(flags.values())

    def pose(self, measurement: Mapping[str, Any], key: str) -> JsonObject | None:
        path = f"measurement.{key}"
        value = measurement.get(key)
        if value is None:
            return None
        if not isinstance(value, Mapping):
            self.error(
                path, f"must be an object {{rotation, translation}}, got {_type_name(value)}"
            )
            return None
        known = POSE_KEYS[key]
        self.unknown_keys(value, known, path)
        translation_key = "translation"
        if TRANSLATION_SYNONYM in value:
            if "translation" in value:
                self.error(
                    f"{path}.{TRANSLATION_SYNONYM}", "give translation or position, not both"
                )
                return None
            translation_key = TRANSLATION_SYNONYM
        translation = value.get(translation_key)
        rotation = value.get("rotation")
        if translation == [] and rotation == []:
            self.note(path, "empty translation and rotation, taken as no pose; left out")
            return None
        vectors: dict[str, list[float]] = {}
        for part, item in ((translation_key, translation), ("rotation", rotation)):
            if part not in value:
                self.error(f"{path}.{part}", "missing")
                continue
            vector = self.vector3(item, f"{path}.{part}")
            if vector is not None:
                vectors[part] = vector
        ok = len(vectors) == 2
        unit = value.get("rotation_unit")
        if unit is None:
            unit = DEFAULT_ROTATION_UNIT
            if "rotation" in value:
                self.note(
                    f"{path}.rotation",
                    "no rotation_unit, taken as degrees (extrinsic xyz Euler angles, as in the"
                    " 2022 examples)",
                )
        elif unit not in ROTATION_UNITS:
            self.error(
                f"{path}.rotation_unit", f"must be one of {list(ROTATION_UNITS)}, got {unit!r}"
            )
            ok = False
        grasped = value.get("grasped")
        if grasped is not None and not isinstance(grasped, bool):
            self.error(f"{path}.grasped", f"must be true or false, got {_type_name(grasped)}")
            ok = False
        if not ok:
            return None
        if translation_key == TRANSLATION_SYNONYM:
            self.note(
                f"{path}.{TRANSLATION_SYNONYM}",
                "taken as translation (the 2022 formatter's old name for it)",
            )
        pose: JsonObject = {
            "translation": vectors[translation_key],
            "rotation": {
                "euler": vectors["rotation"],
                "unit": unit,
                "order": DEFAULT_ROTATION_ORDER,
            },
        }
        if grasped is not None:
            pose["grasped"] = grasped
        return pose

    def vector3(self, value: Any, path: str) -> list[float] | None:
        if not isinstance(value, list):
            self.error(path, f"must be a list of 3 numbers, got {_type_name(value)}")
            return None
        if len(value) != 3:
            self.error(path, f"must be a list of exactly 3 numbers, got {len(value)}")
            return None
        numbers: list[float] = []
        for i, item in enumerate(value):
            number = _number(item)
            if number is None:
                self.error(f"{path}[{i}]", f"must be a number, got {_type_name(item)}")
            elif not math.isfinite(number):
                self.error(f"{path}[{i}]", "must be a finite number")
            else:
                numbers.append(number)
        return numbers if len(numbers) == 3 else None

    # -- estimates ----------------------------------------------------------------------------

    def estimates(self, data: Mapping[str, Any], ground_truth: bool) -> list[JsonObject]:
        entries: list[tuple[Any, str]] = []
        if data.get("entry") is not None:
            entries.append((data["entry"], "entry"))
        listed = data.get("entries")
        if listed is not None:
            if isinstance(listed, list):
                entries.extend((item, f"entries[{i}]") for i, item in enumerate(listed))
            else:
                self.error("entries", f"must be a list of entries, got {_type_name(listed)}")
        if len(entries) > MAX_LIST_LENGTH:
            self.error("entries", f"more than {MAX_LIST_LENGTH} entries")
            return []
        estimates: list[JsonObject] = []
        for entry, path in entries:
            estimate = self.estimate(entry, path, ground_truth)
            if estimate is not None:
                estimates.append(estimate)
        return estimates

    def estimate(self, entry: Any, path: str, ground_truth: bool) -> JsonObject | None:
        if not isinstance(entry, Mapping):
            self.error(
                path,
                f"must be an object {{type, name, repository, values}}, got {_type_name(entry)}",
            )
            return None
        found = _EstimateProblems()
        for key in entry:
            if key not in ENTRY_KEYS:
                found.hard(f"{path}.{key}", f"unknown key (known keys: {', '.join(ENTRY_KEYS)})")
        for key in REQUIRED_ENTRY_KEYS:
            if key not in entry:
                found.hard(f"{path}.{key}", "missing")

        prop: PropertyDef | None = None
        legacy_name = entry.get("name")
        if "name" in entry:
            if not isinstance(legacy_name, str) or not legacy_name:
                found.hard(
                    f"{path}.name", f"must be a property name, got {_type_name(legacy_name)}"
                )
            else:
                prop = self.vocabulary.resolve(legacy_name)
                if prop is None:
                    known = sorted(
                        {
                            n
                            for p in self.vocabulary.properties.values()
                            for n in (p.name, *p.aliases)
                        }
                    )
                    found.hard(
                        f"{path}.name",
                        f"unknown property {legacy_name!r} (known: {', '.join(known)})",
                    )

        kind: PropertyKind | None = None
        entry_type = entry.get("type")
        if "type" in entry:
            if isinstance(entry_type, str) and entry_type in ENTRY_TYPES:
                kind = ENTRY_TYPES[entry_type]
                if prop is not None and kind != prop.kind:
                    found.hard(
                        f"{path}.type",
                        f"{prop.name} is a {prop.kind} property; entry type {entry_type!r} is"
                        f" {kind}",
                    )
            else:
                shown = repr(entry_type) if isinstance(entry_type, str) else _type_name(entry_type)
                found.hard(
                    f"{path}.type",
                    f"unknown entry type {shown} (known: {', '.join(ENTRY_TYPES)})",
                )

        algorithm: JsonObject | None = None
        repository = entry.get("repository")
        if repository is not None:
            if not isinstance(repository, str):
                found.hard(f"{path}.repository", f"must be a URL, got {_type_name(repository)}")
            elif not repository:
                found.notes.append(f"{path}.repository: empty, taken as absent")
            elif len(repository) > MAX_REPOSITORY_LENGTH:
                found.hard(f"{path}.repository", f"longer than {MAX_REPOSITORY_LENGTH} characters")
            else:
                algorithm = {"repository": repository}

        estimate_truth = ground_truth
        if entry.get("ground_truth") is not None:
            if isinstance(entry["ground_truth"], bool):
                estimate_truth = entry["ground_truth"]
            else:
                found.hard(
                    f"{path}.ground_truth",
                    f"must be true or false, got {_type_name(entry['ground_truth'])}",
                )

        values = entry.get("values")
        vpath = f"{path}.values"
        body: JsonObject = {}
        if "values" in entry:
            if not isinstance(values, list):
                found.hard(vpath, f"must be a list of objects, got {_type_name(values)}")
            elif not values:
                found.hard(vpath, "must not be empty")
            elif len(values) > MAX_LIST_LENGTH:
                found.hard(vpath, f"more than {MAX_LIST_LENGTH} values")
            elif prop is not None:
                if prop.kind == "categorical":
                    body["probabilities"] = self.probabilities(values, vpath, found)
                else:
                    body["elements"] = self.elements(values, vpath, prop, legacy_name, found)

        if found.problems:
            problems = [problem for problem, _ in found.problems]
            if self.skip and not found.structural:
                self.skipped.extend(problems)
                self.note(path, "an invalid estimate, left out (see skipped)")
            else:
                self.errors.extend(problems)
            return None
        assert prop is not None and isinstance(legacy_name, str)
        self.notes.extend(found.notes)
        estimate: JsonObject = {"property": prop.name, "method": legacy_name}
        if estimate_truth:
            estimate["ground_truth"] = True
        if algorithm is not None:
            estimate["algorithm"] = algorithm
        estimate.update(body)
        modality = prop.aliases.get(legacy_name)
        if modality is not None:
            estimate["other"] = {"modality": modality}
        return estimate

    def probabilities(
        self, values: list[Any], path: str, found: _EstimateProblems
    ) -> list[JsonObject]:
        probabilities: list[JsonObject] = []
        seen: dict[str, int] = {}
        total = 0.0
        complete = True
        for i, value in enumerate(values):
            vpath = f"{path}[{i}]"
            if not isinstance(value, Mapping):
                found.hard(
                    vpath, f"must be an object {{name, probability}}, got {_type_name(value)}"
                )
                complete = False
                continue
            for key in value:
                if key not in CATEGORICAL_VALUE_KEYS:
                    found.hard(
                        f"{vpath}.{key}",
                        "unknown key (a categorical value has"
                        f" {', '.join(CATEGORICAL_VALUE_KEYS)})",
                    )
            label = value.get("name")
            if not isinstance(label, str) or not label or len(label) > MAX_NAME_LENGTH:
                found.hard(
                    f"{vpath}.name", f"must be a label of 1-200 characters, got {_type_name(label)}"
                )
                label = None
            elif label in seen:
                found.hard(f"{vpath}.name", f"{label!r} is also values[{seen[label]}]")
            else:
                seen[label] = i
            if "probability" not in value:
                found.hard(f"{vpath}.probability", "missing")
                complete = False
                continue
            p = _number(value["probability"])
            if p is None:
                found.hard(
                    f"{vpath}.probability",
                    f"must be a number, got {_type_name(value['probability'])}",
                )
                complete = False
                continue
            if not math.isfinite(p):
                found.soft(f"{vpath}.probability", "must be a finite number")
                complete = False
                continue
            if not 0.0 <= p <= 1.0:
                found.soft(f"{vpath}.probability", f"a probability must lie in [0, 1], got {p}")
            total += p
            if label is not None:
                probabilities.append({"label": label, "p": p})
        if complete and abs(total - 1.0) > PROBABILITY_TOLERANCE:
            found.soft(
                path,
                f"the probabilities sum to {total:.6g}, not 1 (within {PROBABILITY_TOLERANCE});"
                " they are not renormalised",
            )
        return probabilities

    def elements(
        self,
        values: list[Any],
        path: str,
        prop: PropertyDef,
        legacy_name: Any,
        found: _EstimateProblems,
    ) -> list[JsonObject]:
        allowed = prop.elements or (prop.name,)
        single_names = {prop.name, *prop.aliases, *allowed}
        if isinstance(legacy_name, str):
            single_names.add(legacy_name)
        elements: list[JsonObject] = []
        seen: dict[str, int] = {}
        for i, value in enumerate(values):
            vpath = f"{path}[{i}]"
            if not isinstance(value, Mapping):
                found.hard(
                    vpath, f"must be an object {{name, mean, std, units}}, got {_type_name(value)}"
                )
                continue
            for key in value:
                if key not in CONTINUOUS_VALUE_KEYS:
                    found.hard(
                        f"{vpath}.{key}",
                        f"unknown key (a continuous value has {', '.join(CONTINUOUS_VALUE_KEYS)})",
                    )
            name = self.element_name(value.get("name"), f"{vpath}.name", prop, single_names, found)
            if name is not None:
                if name in seen:
                    found.hard(f"{vpath}.name", f"element {name!r} is also values[{seen[name]}]")
                seen[name] = i
            mean = self.mean(value, vpath, found)
            std = self.std(value.get("std"), f"{vpath}.std", found)
            unit, assumed = self.unit(value, vpath, prop, found)
            other: JsonObject = {}
            if value.get("other") is not None:
                if not isinstance(value["other"], Mapping):
                    found.hard(
                        f"{vpath}.other", f"must be an object, got {_type_name(value['other'])}"
                    )
                else:
                    for bad, message in _non_json_paths(value["other"], f"{vpath}.other"):
                        found.hard(bad, message)
                    other.update(value["other"])
            if assumed:
                other["unit_assumed"] = True
            if name is None or mean is None or unit is None:
                continue
            self.check_converted(mean, std, unit, prop, vpath, found)
            element: JsonObject = {"name": name, "mean": mean, "std": std, "unit": unit}
            if other:
                element["other"] = other
            elements.append(element)
        return elements

    @staticmethod
    def element_name(
        value: Any, path: str, prop: PropertyDef, single_names: set[str], found: _EstimateProblems
    ) -> str | None:
        allowed = prop.elements or (prop.name,)
        if value is None:
            if len(allowed) == 1:
                return allowed[0]
            found.hard(path, f"{prop.name} has elements {list(allowed)}: name which one this is")
            return None
        if not isinstance(value, str):
            found.hard(path, f"must be an element name, got {_type_name(value)}")
            return None
        if len(allowed) == 1 and value in single_names:
            return allowed[0]
        if value in allowed:
            return value
        found.hard(path, f"{value!r} is not an element of {prop.name} (elements: {list(allowed)})")
        return None

    @staticmethod
    def mean(value: Mapping[str, Any], path: str, found: _EstimateProblems) -> float | None:
        present = [key for key in MEAN_KEYS if key in value]
        if len(present) > 1:
            found.hard(f"{path}.value", "give mean or value, not both")
            return None
        if not present:
            found.hard(f"{path}.mean", "missing")
            return None
        key = present[0]
        mean = _number(value[key])
        if mean is None:
            found.hard(f"{path}.{key}", f"must be a number, got {_type_name(value[key])}")
            return None
        if not math.isfinite(mean):
            found.soft(f"{path}.{key}", f"must be a finite number, got {_show_number(mean)}")
            return None
        return mean

    @staticmethod
    def std(value: Any, path: str, found: _EstimateProblems) -> float | None:
        if value is None:
            return None
        std = _number(value)
        if std is None:
            found.hard(path, f"must be a number or null, got {_type_name(value)}")
        elif not math.isfinite(std):
            found.soft(path, f"must be a finite number, got {_show_number(std)}")
        elif std < 0:
            found.soft(path, f"must not be negative, got {std}")
        else:
            return std
        return None

    @staticmethod
    def unit(
        value: Mapping[str, Any], path: str, prop: PropertyDef, found: _EstimateProblems
    ) -> tuple[str | None, bool]:
        units = value.get("units")
        upath = f"{path}.units"
        if units is None:
            default = prop.default_unit if prop.default_unit is not None else prop.unit
            found.notes.append(f"{upath}: null, assumed the property's default unit {default!r}")
            return default, True
        if not isinstance(units, str) or len(units) > 100:
            found.hard(upath, f"must be a unit such as {prop.unit!r}, got {_type_name(units)}")
            return None, False
        try:
            conversion_factor(units, prop.unit)
        except UnitError as exc:
            found.hard(upath, str(exc))
            return None, False
        return units, False

    @staticmethod
    def check_converted(
        mean: float,
        std: float | None,
        unit: str,
        prop: PropertyDef,
        path: str,
        found: _EstimateProblems,
    ) -> None:
        factor = conversion_factor(unit, prop.unit)
        converted = mean * factor
        if not math.isfinite(converted) or (std is not None and not math.isfinite(std * factor)):
            found.soft(f"{path}.mean", f"out of range once converted to {prop.unit!r}")
        elif prop.positive and converted <= 0:
            found.soft(f"{path}.mean", f"{prop.name} must be positive, got {mean}")
