"""The formatter: experiment folders (the 2022 Butler layout) into upload documents.

An experiment folder holds ``setup.json`` and one folder per recorded property,
``<property>_<k>/`` with ``data/measurement.json``, one JSON per data variable,
``data/object_context.json`` and an optional ``data/img.<suffix>``. Each property folder becomes
one 2022-style upload dictionary, which ``ipalm.ingest.legacy`` turns into a native document.

The 2022 formatter matched keys with loose regular expressions and iterated sets; here every
field has an ordered list of accepted keys (``KEYS``), tried in that order, so the result is
the same on every run. A folder that cannot be formatted is reported with its reason; the
other folders still go through.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ipalm.graph.errors import DocumentError, FieldError
from ipalm.ingest.legacy import convert_legacy
from ipalm.ingest.recorder import PROPERTY_NAME_KEYS
from ipalm.ingest.uploader import PreparedDocument

# The accepted keys of measurement.json, in the order they are tried (the variations the 2022
# formatter accepted; the 2022 code matched them by substring and in arbitrary order).
KEYS: dict[str, tuple[str, ...]] = {
    "name": PROPERTY_NAME_KEYS,
    "type": ("measurement_type", "meas_type", "type"),
    "mean": ("mean", "value", "avg", "average"),
    "std": ("std", "sigma"),
    "units": ("units", "unit"),
    "repository": ("repository", "repo", "algorithm", "algo"),
    "prediction": (
        "prediction",
        "predictions",
        "pred",
        "probabilities",
        "estimate",
        "est",
        "output",
        "out",
    ),
    "sensors": ("values", "sensor_outputs", "sensor_values", "sensors", "outputs"),
    "params": ("params", "parameters", "param"),
}
POSE_KEYS = ("grasp", "object_pose", "gripper_pose")
SPECIAL_FILES = {"measurement.json", "object_context.json"}
PROPERTY_FOLDER = re.compile(r"^(?P<prop>.+)_(?P<k>\d+)$")


@dataclass
class FormatReport:
    """The documents of some experiment folders, and the folders that could not be formatted."""

    documents: list[PreparedDocument] = field(default_factory=list)
    problems: list[tuple[str, list[FieldError]]] = field(default_factory=list)


def _first(data: Mapping[str, Any], field_name: str) -> tuple[str | None, Any]:
    for key in KEYS[field_name]:
        if data.get(key) is not None:
            return key, data[key]
    return None, None


def _read_json(path: Path, label: str) -> Any:
    try:
        return json.loads(path.read_text("utf-8"))
    except FileNotFoundError:
        raise DocumentError([FieldError(label, f"{path.name} is missing")]) from None
    except (ValueError, UnicodeError) as exc:
        raise DocumentError([FieldError(label, f"{path.name} is not valid JSON: {exc}")]) from None


def _experiments_in(path: Path, depth: int) -> list[Path]:
    """The experiment folders of one path, looking ``depth`` folder levels further down."""
    if not path.is_dir():
        return []
    children = sorted(p for p in path.iterdir() if p.is_dir())
    sessions = [p for p in children if p.name.startswith("experiment_")]
    if sessions:  # a session folder (the simulated lab writes its setup.json beside them)
        return sessions
    if (path / "setup.json").is_file() and property_folders(path):
        return [path]
    if depth == 0:
        return []
    return [e for child in children for e in _experiments_in(child, depth - 1)]


def experiment_folders(paths: Iterable[Path]) -> list[Path]:
    """The experiment folders among ``paths``. Each path is an experiment folder (``setup.json``
    and ``<property>_<k>/data/`` folders), a session folder (``experiment_*`` folders), or a
    folder whose sub-folders are either (such as ``ipalm demo``'s work folder)."""
    found: list[Path] = []
    for path in paths:
        found += _experiments_in(path, 1)
    return found


def no_experiment_reason(path: Path) -> str:
    """Why ``experiment_folders`` finds no experiment under ``path``."""
    if not path.exists():
        return f"{path} does not exist"
    if not path.is_dir():
        return f"{path} is not a folder (ipalm upload takes formatted upload_*.json files)"
    what = (
        "an experiment folder holds setup.json and <property>_<k>/data/ folders, a session"
        " folder holds experiment_* folders"
    )
    if (path / "setup.json").is_file():
        return f"{path} has a setup.json but no <property>_<k>/data/ folder: {what}"
    return f"no experiment folder in {path} nor in its sub-folders: {what}"


def property_folders(experiment: Path) -> list[Path]:
    """The ``<property>_<k>`` folders of an experiment, in name order."""
    return sorted(
        p
        for p in experiment.iterdir()
        if p.is_dir() and PROPERTY_FOLDER.match(p.name) and (p / "data").is_dir()
    )


def _entry(measurement: Mapping[str, Any], folder: str) -> dict[str, Any]:
    """The 2022 ``entry`` of a measurement.json."""
    _, name = _first(measurement, "name")
    if name is None:
        match = PROPERTY_FOLDER.match(folder)
        name = match.group("prop") if match else None
    _, kind = _first(measurement, "type")
    _, repository = _first(measurement, "repository")
    _, prediction = _first(measurement, "prediction")
    if prediction is not None and kind in (None, "categorical"):
        if isinstance(prediction, Mapping):
            values = [{"name": label, "probability": p} for label, p in prediction.items()]
        else:
            values = prediction
        return {"type": "categorical", "name": name, "repository": repository, "values": values}
    _, mean = _first(measurement, "mean")
    _, std = _first(measurement, "std")
    _, units = _first(measurement, "units")
    _, params = _first(measurement, "params")
    if mean is None and isinstance(params, list) and all(isinstance(p, Mapping) for p in params):
        # One value per parameter dict, each with its own mean, std and units (the 2022
        # formatter read them all from the top-level params, a bug).
        values = [
            {
                "name": p.get("name", name),
                "mean": _first(p, "mean")[1],
                "std": _first(p, "std")[1],
                "units": _first(p, "units")[1] or units,
            }
            for p in params
        ]
        return {
            "type": kind or "continuous",
            "name": name,
            "repository": repository,
            "values": values,
        }
    if mean is None and isinstance(params, Mapping):
        mean = _first(params, "mean")[1]
        std = std if std is not None else _first(params, "std")[1]
        units = units if units is not None else _first(params, "units")[1]
    if isinstance(mean, Mapping):  # per element, e.g. the x, y, z of a size
        values = [
            {
                "name": element,
                "mean": value,
                "std": std.get(element) if isinstance(std, Mapping) else std,
                "units": units.get(element) if isinstance(units, Mapping) else units,
            }
            for element, value in mean.items()
        ]
    elif isinstance(mean, list) and all(isinstance(v, Mapping) for v in mean):
        values = list(mean)
    else:
        values = [{"name": name, "mean": mean, "std": std, "units": units}]
    return {"type": kind or "continuous", "name": name, "repository": repository, "values": values}


def _sensor_outputs(
    measurement: Mapping[str, Any], data_dir: Path, setup: Mapping[str, str]
) -> tuple[dict[str, dict[str, Any]], list[FieldError]]:
    """Sensor outputs from measurement.json's values and from every other data/*.json."""
    names = set(setup.values())
    outputs: dict[str, dict[str, Any]] = {}
    problems: list[FieldError] = []
    sources: list[tuple[str, Any]] = []
    key, values = _first(measurement, "sensors")
    if values is not None:
        sources.append((f"data/measurement.json:{key}", values))
    for path in sorted(data_dir.glob("*.json")):
        if path.name not in SPECIAL_FILES:
            sources.append((f"data/{path.name}", _read_json(path, f"data/{path.name}")))
    for label, content in sources:
        if not isinstance(content, Mapping):
            problems.append(
                FieldError(
                    label,
                    "must map a sensor (its name or its type in setup.json) to its quantities",
                )
            )
            continue
        for sensor, quantities in content.items():
            name = setup.get(sensor, sensor)
            if name not in names:
                problems.append(
                    FieldError(
                        f"{label}.{sensor}",
                        f"{sensor!r} is neither a type nor a name in setup.json ({sorted(setup)})",
                    )
                )
                continue
            if not isinstance(quantities, Mapping):
                problems.append(
                    FieldError(f"{label}.{sensor}", "must map quantities to values or file names")
                )
                continue
            outputs.setdefault(name, {}).update(quantities)
    return outputs, problems


def legacy_dict(folder: Path, setup: Mapping[str, str]) -> dict[str, Any]:
    """The 2022 upload dictionary of one property folder (what the 2022 formatter wrote)."""
    data_dir = folder / "data"
    measurement = _read_json(data_dir / "measurement.json", "data/measurement.json")
    if not isinstance(measurement, Mapping):
        raise DocumentError([FieldError("data/measurement.json", "must be a JSON object")])
    context_path = data_dir / "object_context.json"
    context = _read_json(context_path, "data/object_context.json") if context_path.exists() else {}
    # Butler's setup template writes "" for an element a lab does not use (no microphone).
    setup = {kind: name for kind, name in setup.items() if name != ""}
    outputs, problems = _sensor_outputs(measurement, data_dir, setup)
    if problems:
        raise DocumentError(problems)
    legacy_measurement: dict[str, Any] = {
        "object_instance": context,
        "setup": dict(setup),
        "sensor_outputs": outputs,
        **{key: measurement.get(key) for key in POSE_KEYS},
    }
    for key in ("ground_truth", "consider_this_ground_truth", "method"):
        if key in measurement:
            legacy_measurement[key] = measurement[key]
    images = sorted(data_dir.glob("img.*"))
    if images:
        legacy_measurement["png"] = images[0].name
    return {"measurement": legacy_measurement, "entry": _entry(measurement, folder.name)}


def files_of(folder: Path) -> dict[str, Path]:
    """The files of a property folder (data/, imgs/, figs/) by base name; ambiguous names out."""
    found: dict[str, Path] = {}
    seen_twice: set[str] = set()
    for sub in ("data", "imgs", "figs"):
        base = folder / sub
        if not base.is_dir():
            continue
        for path in sorted(base.rglob("*")):
            if path.is_file() and not path.is_symlink():
                if path.name in found:
                    seen_twice.add(path.name)
                found[path.name] = path
    for name in seen_twice:
        del found[name]
    return found


def format_experiment(path: Path, *, skip_invalid_estimates: bool = False) -> FormatReport:
    """Every property folder of one experiment folder as a prepared upload document."""
    report = FormatReport()
    try:
        setup = _read_json(path / "setup.json", "setup.json")
        if not isinstance(setup, Mapping) or not all(
            isinstance(k, str) and isinstance(v, str) for k, v in setup.items()
        ):
            raise DocumentError(
                [FieldError("setup.json", "must map element types to names (all strings)")]
            )
    except DocumentError as exc:
        report.problems.append((str(path), list(exc.errors)))
        return report
    for folder in property_folders(path):
        source = f"{path.name}/{folder.name}"
        status_path = folder / "status.json"
        if status_path.exists():
            status = json.loads(status_path.read_text("utf-8"))
            if status.get("status") == "failed":
                report.problems.append(
                    (
                        source,
                        [
                            FieldError(
                                "status.json", f"the recorded run failed: {status.get('error')}"
                            )
                        ],
                    )
                )
                continue
        try:
            legacy = legacy_dict(folder, setup)
            conversion = convert_legacy(
                legacy, files_of(folder), skip_invalid_estimates=skip_invalid_estimates
            )
        except DocumentError as exc:
            report.problems.append((source, list(exc.errors)))
            continue
        report.documents.append(
            PreparedDocument(
                conversion.document,
                dict(conversion.files),
                source,
                tuple(conversion.notes) + tuple(f"skipped {e}" for e in conversion.skipped),
            )
        )
    return report


def format_experiments(
    paths: Iterable[Path], *, skip_invalid_estimates: bool = False
) -> FormatReport:
    """Format every experiment folder found under ``paths`` (see ``experiment_folders``); a
    path holding none is a problem saying why (``no_experiment_reason``)."""
    report = FormatReport()
    for path in paths:
        experiments = experiment_folders([path])
        if not experiments:
            report.problems.append((str(path), [FieldError("", no_experiment_reason(path))]))
        for experiment in experiments:
            one = format_experiment(experiment, skip_invalid_estimates=skip_invalid_estimates)
            if not one.documents and not one.problems:
                one.problems.append(
                    (str(experiment), [FieldError("", no_experiment_reason(experiment))])
                )
            report.documents += one.documents
            report.problems += one.problems
    return report
