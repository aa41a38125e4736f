"""The simulated lab: exploratory actions on YCB objects, recorded through Butler.

Every action runs in a fresh seeded scene (a table, the object dropped in a random stable pose)
and is recorded by the Butler decorator exactly as a real lab's would be: one experiment folder
per object and repeat, with ``setup.json`` naming the simulated setup (:data:`SETUP`), one
``<property>_<k>/`` folder per action with ``measurement.json``, the raw sensor series in
``data/data.json`` (keyed by setup element: the wrist torque under ``arm``, jaw positions and pad
forces under ``gripper``), the depth images as 16-bit PNG files (millimetres) and the object's
identity (dataset ``ycb``, its 3-digit id). ``ipalm format`` and ``ipalm upload`` then take them
like any lab's folders.

What the simulation was configured with (the true mass, the contact stiffness set from the
material, the true labels, the size) is written beside, in ``truth.json`` of each experiment
folder, never into the measurements: the benchmark's simulated ground truth. ``model`` holds the
object's (``model_truth``), written even when every action failed; ``truth`` one entry per
action that ran, with the same values.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import io
import json
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ipalm.graph.algorithms import own_algorithm
from ipalm.ingest.recorder import Butler, add_object_context, add_tmp_files

ACTIONS = ("weigh", "squeeze", "look", "measure_size")


#: The algorithm that computed every estimate: this package's actions, at this version (a
#: package URL: ``ipalm.graph.algorithms``).
ALGORITHM = own_algorithm("ipalm/sim/actions.py")
#: The setup of the simulated lab, as Butler's setup.json.
SETUP = {
    "arm": "sim_panda",
    "gripper": "sim_robotiq_2f85",
    "camera": "sim_d435",
    "microphone": "",
    "algorithm": ALGORITHM,
}
#: Which setup element each group of an action's signals belongs to.
SIGNAL_ELEMENT = {
    "wrist": "arm",
    "wrist_empty": "arm",
    "jaws": "gripper",
    "pads": "gripper",
    "camera": "camera",
    "views": "camera",
}
#: Signal groups derived from others (the merged point cloud, from the depth images): not
#: recorded, since the raw images are.
DERIVED_SIGNALS = frozenset({"cloud"})
#: The squeeze stiffness (N/m) the simulation gives an object of each material (a simulation
#: setting, not a measurement; unknown materials take the default). Stiff solids are capped
#: at what PyBullet's soft contact integrates stably at 240 Hz.
STIFFNESS_BY_MATERIAL = {
    "foam": 800.0,
    "soft-plastic": 4000.0,
    "plastic": 8000.0,
    "paper": 6000.0,
    "cardboard": 6000.0,
    "hard-plastic": 15000.0,
    "wood": 25000.0,
    "enamel": 30000.0,
    "ceramic": 30000.0,
    "metal": 30000.0,
    "steel": 30000.0,
    "aluminium": 20000.0,
    "glass": 30000.0,
}
DEFAULT_STIFFNESS = 10000.0
#: The material the simulation gives a YCB object whose table row names none (a simulation
#: setting, as the stiffness is: what the objects are known to be made of, not a measurement;
#: objects of mixed or unclear make, such as the tools, keep none).
SIM_MATERIALS = {
    **dict.fromkeys(("002", "005", "007", "010", "028", "038"), "metal"),
    **dict.fromkeys(("042", "059"), "steel"),
    **dict.fromkeys(("003", "004", "008", "009"), "cardboard"),
    **dict.fromkeys(("006", "021", "022", "019", "024", "029", "040", "062", "077"), "plastic"),
    **dict.fromkeys(("011", "012", "013", "014", "015", "016", "017", "018"), "plastic"),
    **dict.fromkeys(("030", "031", "032", "033", "050", "051", "052"), "plastic"),
    **dict.fromkeys(tuple(f"065-{c}" for c in "abcdefghij"), "plastic"),
    "035": "hard-plastic",
    "026": "foam",
    "056": "rubber",
    "057": "rubber",
    "058": "hard-plastic",
}
#: How often the simulated vision classifiers of ``look`` name the true label.
CLASSIFIER_ACCURACY = 0.8


@dataclass
class LabRun:
    """What a run of the lab produced."""

    experiment_dirs: list[Path] = field(default_factory=list)
    recorded: int = 0
    skipped: list[tuple[str, str]] = field(default_factory=list)
    seconds: dict[str, float] = field(default_factory=dict)
    z_scores: dict[str, list[float]] = field(default_factory=dict)
    done: dict[str, int] = field(default_factory=dict)


def action_seed(seed: int, *parts: object) -> int:
    """The scene seed of one action, derived from the run's ``seed`` and what names it."""
    text = json.dumps([seed, *[str(p) for p in parts]])
    return int.from_bytes(hashlib.sha256(text.encode()).digest()[:8], "big")


class Recorder:
    """What the Butler decorator reads: ``self.data`` (the signals by setup element)."""

    def __init__(self) -> None:
        self.data: dict[str, dict[str, Any]] = {}

    def measure(self, measurement: dict[str, Any]) -> dict[str, Any]:
        """Return the measurement (the decorated call: Butler records it)."""
        print(f"[INFO] {measurement['property_name']}: {_shown(measurement)}")
        return measurement


def _shown(measurement: Mapping[str, Any]) -> str:
    """What the log line of a measurement shows: its parameters, or a prediction's three most
    probable labels."""
    prediction = measurement.get("prediction")
    if isinstance(prediction, Mapping) and prediction:
        top = sorted(prediction.items(), key=lambda kv: -kv[1])
        shown = ", ".join(f"{label} {p:.2f}" for label, p in top[:3])
        return shown + (f" (and {len(top) - 3} more labels)" if len(top) > 3 else "")
    return str(measurement.get("params") or "")


def _png16(depth_m: np.ndarray, path: Path) -> None:
    """Write a depth image as a 16-bit PNG in millimetres (0 where there is no depth)."""
    from PIL import Image

    mm = np.nan_to_num(np.asarray(depth_m, dtype=np.float64) * 1000.0, nan=0.0)
    mm = np.clip(np.rint(mm), 0, 65535).astype(np.uint16)
    buffer = io.BytesIO()
    Image.fromarray(mm).save(buffer, format="PNG")
    path.write_bytes(buffer.getvalue())


def _signals(result: Any, scratch: Path, prefix: str) -> tuple[dict[str, Any], list[Path]]:
    """An action's signals as data.json content by setup element, and image files to attach.

    Series are in SI units (``docs/sim.md`` lists each signal's unit): the 2022 sensor-output
    format has no field for them."""
    data: dict[str, dict[str, Any]] = {}
    files: list[Path] = []
    for group, series in result.signals.items():
        if group in DERIVED_SIGNALS:
            continue
        element = SIGNAL_ELEMENT.get(group, "gripper")
        for name, values in series.items():
            array = np.asarray(values)
            if array.dtype.kind not in "fiub":
                continue  # labels (the classifier's raw prediction): the estimate holds them
            key = f"{group}_{name}"
            if array.ndim >= 2:
                path = scratch / f"{prefix}_{group}_{name}.png"
                _png16(array, path)
                files.append(path)
                data.setdefault(element, {})[key] = path.name
            else:
                data.setdefault(element, {})[key] = array.tolist()
    return data, files


def _measurement(action: str, result: Any) -> dict[str, Any]:
    """The measurement.json of one action's result."""
    if action == "weigh":
        params: Any = {"mean": result.estimate, "std": result.std}
        return {
            "property_name": "mass",
            "measurement_type": "continuous",
            "params": params,
            "units": result.unit,
            "repository": ALGORITHM,
        }
    if action == "squeeze":
        return {
            "property_name": "stiffness",
            "measurement_type": "continuous",
            "params": {"mean": result.estimate, "std": result.std},
            "units": result.unit,
            "repository": ALGORITHM,
        }
    if action == "measure_size":
        # ipalm's size convention: x the longest side of the box, z the shortest.
        sides = sorted(((result.estimate[a], result.std[a]) for a in ("x", "y", "z")), reverse=True)
        return {
            "property_name": "size",
            "measurement_type": "continuous",
            "params": [
                {"name": axis, "mean": mean, "std": std, "units": "m"}
                for axis, (mean, std) in zip(("x", "y", "z"), sides, strict=True)
            ],
            "units": "m",
            "repository": ALGORITHM,
        }
    raise ValueError(action)


@contextlib.contextmanager
def timed(seconds: dict[str, float], stage: str) -> Iterator[None]:
    """Add the time the block takes to ``seconds[stage]``."""
    start = time.perf_counter()
    try:
        yield
    finally:
        seconds[stage] = seconds.get(stage, 0.0) + time.perf_counter() - start


#: The sensor-noise settings of each action that ``noise_scale`` multiplies (their defaults are
#: scale 1): the wrist F/T noise of weigh, the pad-force and jaw-encoder noise of squeeze, the
#: depth camera's disparity error of measure_size. look's classifiers are not scaled.
NOISE_PARAMETERS = {
    "weigh": ("torque_noise", "force_noise"),
    "squeeze": ("force_noise", "position_noise"),
}


def noise_options(action: str, noise_scale: float) -> dict[str, Any]:
    """The keyword arguments that scale an action's sensor noise by ``noise_scale``."""
    import inspect

    from ipalm.sim import actions

    if noise_scale == 1.0 or action not in NOISE_PARAMETERS:
        return {}
    parameters = inspect.signature(getattr(actions, action)).parameters
    return {name: parameters[name].default * noise_scale for name in NOISE_PARAMETERS[action]}


def simulated_material(model: Any) -> str | None:
    """The material the simulation gives an object model: its table's, else
    :data:`SIM_MATERIALS`'s by its YCB id, else None."""
    if model.material:
        return str(model.material)
    return SIM_MATERIALS.get(str(model.name).split("_", 1)[0])


def contact_stiffness(model: Any) -> float:
    """The contact stiffness (N/m) the squeeze gives an object model, from its material."""
    return STIFFNESS_BY_MATERIAL.get(simulated_material(model) or "", DEFAULT_STIFFNESS)


def model_truth(model: Any) -> dict[str, Any]:
    """What the simulation knows of an object model whatever its actions give: the mass (None
    when the YCB table has none), the contact stiffness the squeeze sets, the true labels, the
    mesh's axis-aligned extents and its size (``actions.upright_size``, longest side first)."""
    from ipalm.sim import actions

    size = actions.upright_size(model)
    return {
        "mass_kg": model.mass_kg if model.mass_known else None,
        "stiffness_n_per_m": contact_stiffness(model),
        "category": model.category,
        "material": simulated_material(model),
        "extents_m": list(model.extents_m),
        "size_m": sorted(size.values(), reverse=True),
    }


def act(action: str, model: Any, seed: int, noise_scale: float = 1.0) -> list[tuple[str, Any]]:
    """Run one action in a fresh scene: [(recorded property name, result)]."""
    from ipalm.sim import actions
    from ipalm.sim.camera import D435_DISPARITY_SIGMA_PX, Camera, DepthNoise
    from ipalm.sim.gripper import Gripper
    from ipalm.sim.scene import Scene

    with Scene(seed) as scene:
        scene.add_table()
        # Upright (the scan's own pose) with a random yaw: dropped in any orientation, lying
        # cans roll off the table and boxes on end do not fit the gripper's stroke.
        body = scene.drop(model, random_orientation=False, random_yaw=True)
        if action == "squeeze":
            # Soft contacts only for the squeeze: under a 20 N grip the pads would sink
            # centimetres into a foam object and bias the wrist reading of a weigh.
            actions.set_stiffness(scene, body, contact_stiffness(model))
        scene.settle()
        if not scene.on_table(body):
            raise actions.ActionFailed(f"{model.name} fell off the table")
        settled = _pose(scene, body)
        options = noise_options(action, noise_scale)
        result: Any
        if action == "weigh":
            prop, result = "mass", actions.weigh(scene, Gripper(scene), body, **options)
        elif action == "squeeze":
            prop, result = "stiffness", actions.squeeze(scene, Gripper(scene), body, **options)
        elif action == "measure_size":
            sigma = D435_DISPARITY_SIGMA_PX * noise_scale
            camera = Camera(noise=DepthNoise(scene.rng, disparity_sigma_px=sigma))
            # measure_size draws its own depth noise (``noise``), not the camera's.
            noise: Any = (
                True if noise_scale == 1.0 else DepthNoise(scene.rng, disparity_sigma_px=sigma)
            )
            prop, result = "size", actions.measure_size(scene, camera, body, noise=noise)
        elif action == "look":
            material = _canonical_material(simulated_material(model))
            prop = "look"
            result = actions.look(scene, body, model.category, material, confusion=classifiers())
        else:
            raise ValueError(action)
        result.details.setdefault("object_pose", settled)
        return [(prop, result)]


def _pose(scene: Any, body: int) -> dict[str, Any]:
    """The object's settled pose as the 2022 format's ``object_pose`` (metres, radians)."""
    import pybullet as p

    position, quaternion = scene.pose(body)
    euler = p.getEulerFromQuaternion([float(q) for q in quaternion])
    return {
        "translation": [round(float(x), 6) for x in position],
        "rotation": [round(float(a), 6) for a in euler],
        "rotation_unit": "rad",
    }


def _object_context(model: Any) -> dict[str, str]:
    """The object's identity as the reference data seeds it (dataset ``ycb``, the YCB table's
    id such as ``061_foam_brick``), so that measurements attach to the seeded instance."""
    if model.row is not None:
        return {"dataset": "ycb", "dataset_id": model.row.ycb_id}
    return {"dataset": "ycb", "dataset_id": model.name}


def _canonical_material(material: str | None) -> str | None:
    """The knowledge graph's name of a material of the YCB table (through its aliases)."""
    from ipalm.priors.seed import reference_vocabulary

    return None if material is None else reference_vocabulary().resolve("material", material)


@functools.cache
def classifiers(accuracy: float = CLASSIFIER_ACCURACY) -> dict[str, Any]:
    """The simulated vision classifiers of ``look``: over the categories of the YCB table and
    the materials of the YCB table and of actsel, ``accuracy`` correct, errors uniform."""
    from ipalm.priors.actsel import ACTSEL_MATERIALS
    from ipalm.priors.seed import ycb_reference_rows
    from ipalm.sim.actions import Confusion

    rows = ycb_reference_rows()
    categories = sorted({r.category for r in rows})
    named = {r.material for r in rows if r.material} | set(SIM_MATERIALS.values())
    materials = {_canonical_material(m) for m in named}
    labels = sorted({m for m in materials if m} | set(ACTSEL_MATERIALS))
    return {
        "category": Confusion.uniform(categories, accuracy),
        "material": Confusion.uniform(labels, accuracy),
    }


def _look_measurements(result: Any) -> list[dict[str, Any]]:
    out = []
    for prop, probs in (("cat-vision", result.category), ("mat-vision", result.material)):
        if probs:
            out.append(
                {
                    "property_name": prop,
                    "measurement_type": "categorical",
                    "prediction": {label: p for label, p in probs.items() if p > 0},
                    "repository": ALGORITHM,
                }
            )
    return out


def record_result(
    measure: Callable[[Any, dict[str, Any]], Any],
    recorder: Any,
    action: str,
    prop: str,
    result: Any,
    context: Mapping[str, str],
    scratch: Path,
    prefix: str,
    *,
    with_pose: bool = False,
) -> int:
    """Record one action's result through the Butler-decorated ``measure`` (one property folder
    per measurement: a ``look`` makes two), attached to the object ``context``; how many.

    ``with_pose`` records the object's settled pose (``object_pose``) with each measurement: two
    looks that report the same labels are then two measurements, not one document twice."""
    measurements = _look_measurements(result) if prop == "look" else [_measurement(action, result)]
    pose = result.details.get("object_pose") if with_pose else None
    if pose is not None:
        measurements = [{**m, "object_pose": pose} for m in measurements]
    data, files = _signals(result, scratch, prefix)
    for measurement in measurements:
        recorder.data = data
        add_object_context(dict(context))
        if files:
            add_tmp_files(files, "data")
        measure(recorder, measurement)
        files = []
    return len(measurements)


def run_lab(
    objects: Sequence[str],
    actions: Sequence[str] = ACTIONS,
    *,
    repeats: int = 1,
    seed: int = 0,
    out_dir: Path,
    echo: Callable[[str], None] = print,
    noise_scale: float = 1.0,
    with_pose: bool = False,
) -> LabRun:
    """Run ``actions`` on each object ``repeats`` times; one experiment folder per object and
    repeat under ``out_dir``. Objects or actions that cannot run are skipped with a reason.

    ``noise_scale`` multiplies every sensor-noise setting of the actions (``NOISE_PARAMETERS``
    and the depth camera's disparity error; 1: the defaults) and is written to ``truth.json``.
    ``with_pose`` records each object's settled pose with its measurements (``record_result``):
    repeated looks that report the same labels are then measurements of their own, not one
    document uploaded again.
    """
    if not (noise_scale > 0 and np.isfinite(noise_scale)):
        raise ValueError(f"noise_scale must be a positive number, got {noise_scale!r}")
    from ipalm.sim.actions import ActionFailed
    from ipalm.sim.assets import ModelError, UnknownObject, load_model

    run = LabRun()
    out_dir.mkdir(parents=True, exist_ok=True)
    setup_file = out_dir / "setup.json"
    setup_file.write_text(json.dumps(SETUP, indent=1), "utf-8")
    scratch = out_dir / "scratch"
    scratch.mkdir(exist_ok=True)
    for name in objects:
        try:
            with timed(run.seconds, "models"):
                model = load_model(name)
                truth = model_truth(model)
        except (UnknownObject, ModelError) as exc:
            run.skipped.append((name, str(exc)))
            echo(f"skipped {name}: {exc}")
            continue
        for repeat in range(repeats):
            butler = Butler(
                keywords=("[INFO]",),
                setup_file=setup_file,
                session_parent_dir=out_dir,
                data_variables=("self.data",),
                create_new_exp_on_run=False,
            )
            recorder = Recorder()
            measure = butler(Recorder.measure)
            truths: list[dict[str, Any]] = []
            for action in actions:
                what = f"{model.name} {action} #{repeat}"
                if action == "weigh" and not model.mass_known:
                    reason = "its mass is not known: nothing to compare with"
                    run.skipped.append((what, reason))
                    echo(f"skipped {what}: {reason}")
                    continue
                try:
                    with timed(run.seconds, action):
                        results = act(
                            action,
                            model,
                            action_seed(seed, model.name, action, repeat),
                            noise_scale,
                        )
                except ActionFailed as exc:
                    run.skipped.append((what, str(exc)))
                    echo(f"skipped {what}: {exc}")
                    continue
                truths.append({"action": action, **truth})
                run.done[action] = run.done.get(action, 0) + 1
                for prop, result in results:
                    run.recorded += record_result(
                        measure,
                        recorder,
                        action,
                        prop,
                        result,
                        _object_context(model),
                        scratch,
                        f"{model.ycb_id}_{action}_{repeat}",
                        with_pose=with_pose,
                    )
                    z = getattr(result, "z_score", None)
                    if z is not None:
                        run.z_scores.setdefault(action, []).append(float(z))
            experiment = butler.experiment_dir
            if experiment is not None and experiment.exists():
                (experiment / "truth.json").write_text(
                    json.dumps(
                        {
                            "object": model.name,
                            "noise_scale": noise_scale,
                            "model": truth,
                            "truth": truths,
                        },
                        indent=1,
                    ),
                    "utf-8",
                )
                run.experiment_dirs.append(experiment)
    return run


def truths(experiment_dirs: Sequence[Path]) -> list[Mapping[str, Any]]:
    """The simulated ground truth written beside each experiment folder."""
    return [json.loads((d / "truth.json").read_text("utf-8")) for d in experiment_dirs]
