"""Benchmark entries from the simulated lab: its recorded estimates scored against the
simulation's own truth (``truth.json``, source ``simulation``), one entry per property and noise
level (``docs/benchmark.md``, "Entries from the simulated lab").

A lab run (``ipalm.sim.lab.run_lab``, or ``ipalm demo``'s folders) leaves one experiment folder
per object and repeat: ``<property>_<k>/data/measurement.json`` (what the lab estimated, as any
lab's folders) beside ``truth.json`` (what the simulation was configured with, and the run's
``noise_scale``). Each simulated property becomes a task ``sim-<property>-<hash>`` over the
objects that have an estimate of it (the hash names that set and its truths, so that runs over
the same objects at different noise levels land on the same task), and each noise level an
entry of it.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections import defaultdict
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ipalm.benchmark.ground_truth import SIMULATION, GroundTruth, simulation
from ipalm.benchmark.service import submit_estimates
from ipalm.benchmark.tasks import BenchmarkTask, install_tasks
from ipalm.graph.algorithms import canonical_algorithm, own_algorithm
from ipalm.graph.errors import DocumentError, FieldError
from ipalm.graph.model import JsonObject, SubmissionRecord
from ipalm.graph.normalize import canonical_json
from ipalm.graph.store import GraphStore
from ipalm.graph.units import UnitError, conversion_factor


@dataclass(frozen=True)
class SimProperty:
    """How a recorded property of the lab is benchmarked."""

    task_property: str
    kind: str
    unit: str | None
    element: str | None
    modality: str
    action: str


#: The lab's recorded property names (``measurement.json``'s ``property_name``).
SIM_PROPERTIES = {
    "mass": SimProperty("mass", "continuous", "kg", None, "force-torque", "weigh"),
    "stiffness": SimProperty("stiffness", "continuous", "N/m", None, "gripper", "squeeze"),
    "size": SimProperty("size", "continuous", "m", "x", "depth", "measure_size"),
    "cat-vision": SimProperty("category", "categorical", None, None, "rgb", "look"),
    "mat-vision": SimProperty("material", "categorical", None, None, "rgb", "look"),
}
SIM_SETUP = "simulated lab (sim_panda, sim_robotiq_2f85, sim_d435)"


def _material(label: str) -> str:
    from ipalm.priors.seed import reference_vocabulary

    return reference_vocabulary().resolve("material", label) or label


@dataclass
class _Recorded:
    """The estimates of one lab run's noise level, by recorded property name."""

    noise_scale: float
    algorithm: str | None = None
    estimates: dict[str, list[JsonObject]] = field(default_factory=lambda: defaultdict(list))


def _number(value: Any, path: str, errors: list[FieldError], positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        errors.append(FieldError(path, f"must be a finite number, got {value!r}"))
        return math.nan
    if positive and value <= 0:
        errors.append(FieldError(path, f"must be positive, got {value!r}"))
        return math.nan
    return float(value)


def _estimate(
    doc: JsonObject, prop: SimProperty, path: str, errors: list[FieldError]
) -> JsonObject | None:
    """One measurement.json as a scored estimate (SI units), or None (errors appended)."""
    if prop.kind == "categorical":
        prediction = doc.get("prediction")
        if not isinstance(prediction, dict) or not prediction:
            errors.append(FieldError(f"{path}.prediction", "must be an object of label: p"))
            return None
        probs: dict[str, float] = defaultdict(float)
        for label, p in prediction.items():
            value = _number(p, f"{path}.prediction.{label}", errors)
            if value < 0 or value > 1:
                errors.append(FieldError(f"{path}.prediction.{label}", "must lie in [0, 1]"))
            name = _material(label) if prop.task_property == "material" else label
            probs[name] += value
        total = sum(probs.values())
        if not math.isclose(total, 1.0, abs_tol=1e-3):
            errors.append(FieldError(f"{path}.prediction", f"sums to {total:.6g}, not 1"))
            return None
        return {"probabilities": {k: v / total for k, v in sorted(probs.items()) if v > 0}}
    params = doc.get("params")
    unit = doc.get("units") or prop.unit
    if prop.element is not None:
        items = params if isinstance(params, list) else []
        chosen = [i for i in items if isinstance(i, dict) and i.get("name") == prop.element]
        if len(chosen) != 1:
            errors.append(FieldError(f"{path}.params", f"needs one element {prop.element!r}"))
            return None
        params = chosen[0]
        unit = params.get("units") or unit
    if not isinstance(params, dict):
        errors.append(FieldError(f"{path}.params", "must be an object with mean and std"))
        return None
    try:
        factor = conversion_factor(str(unit), str(prop.unit))
    except UnitError as exc:
        errors.append(FieldError(f"{path}.units", str(exc)))
        return None
    mean = _number(params.get("mean"), f"{path}.params.mean", errors)
    std = _number(params.get("std"), f"{path}.params.std", errors, positive=True)
    if math.isnan(mean) or math.isnan(std):
        return None
    return {"mean": mean * factor, "std": std * factor}


def read_lab_run(experiment_dirs: Sequence[Path]) -> tuple[list[JsonObject], list[_Recorded]]:
    """The truth documents and the recorded estimates, by noise level, of lab folders.

    DocumentError naming every unusable file (``<folder>/truth.json``, ``<folder>/<property>_<k>
    /data/measurement.json.params.std``...): nothing is scored from a run with a bad file.
    """
    errors: list[FieldError] = []
    truths: list[JsonObject] = []
    levels: dict[float, _Recorded] = {}
    trials: dict[tuple[float, str, str], int] = defaultdict(int)
    for folder in experiment_dirs:
        folder = Path(folder)
        truth_path = folder / "truth.json"
        try:
            truth = json.loads(truth_path.read_text("utf-8"))
            name = str(truth["object"])
        except (OSError, ValueError, KeyError, TypeError) as exc:
            errors.append(FieldError(str(truth_path), f"not a truth.json of the lab: {exc}"))
            continue
        truths.append(truth)
        scale = _number(truth.get("noise_scale", 1.0), f"{truth_path}.noise_scale", errors, True)
        level = levels.setdefault(scale, _Recorded(scale))
        for measurement in sorted(folder.glob("*/data/measurement.json")):
            path = str(measurement)
            try:
                doc = json.loads(measurement.read_text("utf-8"))
                context = json.loads((measurement.parent / "object_context.json").read_text())
            except (OSError, ValueError) as exc:
                errors.append(FieldError(path, f"cannot be read: {exc}"))
                continue
            prop = SIM_PROPERTIES.get(str(doc.get("property_name")))
            if prop is None:
                continue
            value = _estimate(doc, prop, path, errors)
            dataset, dataset_id = context.get("dataset"), context.get("dataset_id")
            if not dataset or not dataset_id:
                errors.append(FieldError(f"{path}: object_context", "names no dataset object"))
                continue
            if value is None:
                continue
            key = (scale, doc["property_name"], str(dataset_id))
            value.update(
                {
                    "dataset": str(dataset),
                    "dataset_id": str(dataset_id),
                    "trial": trials[key],
                    "time_s": None,
                    "object": name,
                }
            )
            trials[key] += 1
            repository = doc.get("repository")
            if level.algorithm is None and isinstance(repository, str):
                level.algorithm = canonical_algorithm(repository)
            level.estimates[str(doc["property_name"])].append(value)
    if errors:
        raise DocumentError(errors)
    return truths, [levels[k] for k in sorted(levels)]


def sim_task(recorded: str, truths: Sequence[JsonObject]) -> BenchmarkTask:
    """The task of one recorded property over every object of ``truths`` that the simulation
    has a value of, with that value; named ``sim-<property>-<8 hex of its ground truth>``.

    An object whose action failed at one noise level (a squeeze that slipped) stays in the
    task and counts as missing in that level's entry, so that every level of one run is an
    entry of the same task."""
    prop = SIM_PROPERTIES[recorded]
    objects = simulation(truths, prop.task_property)
    if prop.task_property == "material":
        objects = [
            GroundTruth(g.dataset, g.dataset_id, SIMULATION, label=_material(g.label or ""))
            for g in objects
        ]
    digest = hashlib.sha256(canonical_json([o.to_json() for o in objects]).encode()).hexdigest()
    what = f"{prop.task_property}" + (f" (element {prop.element})" if prop.element else "")
    return BenchmarkTask(
        f"sim-{prop.task_property}-{digest[:8]}",
        prop.task_property,
        prop.kind,
        prop.unit,
        prop.element,
        f"The {what} of {len(objects)} objects of the simulated lab, against the values the"
        f" simulation was configured with (exact). Entries: the lab's {prop.action} at each"
        " noise level.",
        SIMULATION,
        tuple(objects),
    )


@dataclass(frozen=True)
class SimEntry:
    """A stored entry of the simulated lab."""

    task: str
    noise_scale: float
    std_scale: float
    submission: SubmissionRecord
    created: bool


def submit_lab_run(
    store: GraphStore,
    experiment_dirs: Sequence[Path],
    *,
    std_scale: float = 1.0,
    seconds: Mapping[str, float] | None = None,
) -> list[SimEntry]:
    """Turn lab folders into benchmark entries: one per recorded property and noise level.

    Tasks are installed as needed. ``std_scale`` multiplies every stated std (1: as the lab
    stated them; another value makes a deliberately mis-stated entry, named so, to check that
    the metrics see it). ``seconds`` (action: seconds per estimate) fills ``time_s``.
    Idempotent: the same folders give the same entries. DocumentError (nothing stored) for an
    unusable file or a non-positive ``std_scale``.
    """
    if not (std_scale > 0 and math.isfinite(std_scale)):
        raise DocumentError([FieldError("std_scale", f"must be positive, got {std_scale!r}")])
    truths, levels = read_lab_run(experiment_dirs)
    recorded_properties = {recorded for level in levels for recorded in level.estimates}
    tasks = {recorded: sim_task(recorded, truths) for recorded in sorted(recorded_properties)}
    install_tasks(store, [t for t in tasks.values() if t.objects])
    out: list[SimEntry] = []
    for level in levels:
        for recorded, items in sorted(level.estimates.items()):
            task = tasks[recorded]
            prop = SIM_PROPERTIES[recorded]
            estimates = []
            for e in items:
                if task.truth(e["dataset"], e["dataset_id"]) is None:
                    continue  # a truth the simulation has no value of (an unknown mass)
                e = {k: v for k, v in e.items() if k != "object"}
                if "std" in e:
                    e["std"] = e["std"] * std_scale
                if seconds and prop.action in seconds:
                    e["time_s"] = seconds[prop.action]
                estimates.append(e)
            if not estimates:
                continue
            setup = f"{SIM_SETUP}, noise x{level.noise_scale:g}"
            if std_scale != 1.0:
                setup += f", std x{std_scale:g} (mis-stated on purpose)"
            # Keyed by what the lab recorded (not the timing): the same folders, the same entry.
            recorded_values = [{k: v for k, v in e.items() if k != "time_s"} for e in estimates]
            digest = hashlib.sha256(canonical_json(recorded_values).encode()).hexdigest()
            record, created = submit_estimates(
                store,
                task,
                estimates,
                setup=setup,
                algorithm=level.algorithm or own_algorithm("ipalm/sim/actions.py"),
                version=f"noise-x{level.noise_scale:g}",
                modality=prop.modality,
                owner=None,
                source="simulation",
                key=f"sim:{task.name}:{level.noise_scale!r}:{std_scale!r}:{digest}",
            )
            out.append(SimEntry(task.name, level.noise_scale, std_scale, record, created))
    return out


def run_and_submit(
    store: GraphStore,
    objects: Sequence[str],
    actions: Sequence[str],
    noise_scales: Sequence[float],
    *,
    out_dir: Path,
    repeats: int = 1,
    seed: int = 0,
    std_scale: float = 1.0,
    echo: Callable[[str], None] = print,
) -> list[SimEntry]:
    """Run the simulated lab once per noise level (the same objects, actions and seed; folders
    under ``out_dir/noise-<s>``) and submit every run's entries."""
    from ipalm.sim.lab import run_lab

    out: list[SimEntry] = []
    for scale in noise_scales:
        run = run_lab(
            objects,
            actions,
            repeats=repeats,
            seed=seed,
            out_dir=out_dir / f"noise-{scale:g}",
            echo=echo,
            noise_scale=scale,
        )
        seconds = {a: run.seconds[a] / n for a, n in run.done.items() if n and a in run.seconds}
        out.extend(submit_lab_run(store, run.experiment_dirs, std_scale=std_scale, seconds=seconds))
    return out
