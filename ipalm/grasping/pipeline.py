"""``ipalm grasp propose``: from an object in the graph to grasp proposals stored beside it.

1. the object instance (by id, or by its YCB id) and its simulation model;
2. the properties the grasp assumes: the mass of the instance's belief (its own measurements and
   its category's prior), else its category's prior, else none (a default force); the friction
   coefficient of the simulated pads on the YCB models (0.5);
3. a seeded scene (the object upright with a random yaw on the table), ``views`` depth frames
   from cameras around it;
4. ``scoring.propose``: the cloud, the candidates, the ranking (learned, geometric or random);
5. the best ``keep`` candidates stored as ``GraspProposal`` nodes in the object's frame, with the
   scores, the algorithm and version, the assumed properties;
6. with ``evaluate``, the top ``top_k`` executed in the same scene (its state restored between
   tries), each execution uploaded as a measurement of the object (``executed_grasp_document``)
   and its outcome recorded on the proposal with a link to that measurement.

Nothing here raises for an object that cannot be grasped: the report says why.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ipalm.graph.algorithms import ipalm_version, own_algorithm
from ipalm.graph.errors import DocumentError, FieldError, NotFound
from ipalm.graph.model import AlgorithmRecord, GraspOutcome, GraspProposalInput
from ipalm.graph.store import GraphStore
from ipalm.priors.seed import ycb_dataset_id

GRIPPER = "robotiq_2f85"
SCORERS = ("learned", "geometric", "random")
#: The friction coefficient of the simulated pads on the YCB models (0.5 x 1.0, see docs).
SIM_FRICTION = 0.5
CAMERA_RADIUS_M = 0.6
CAMERA_ELEVATION = math.radians(50)


#: The proposals' algorithm: this package's grasping code (a package URL), at this version.
ALGORITHM = AlgorithmRecord(own_algorithm("ipalm/grasping"), ipalm_version())
#: The module of each scorer, the algorithm of the proposals it scores.
SCORER_MODULES = {
    "learned": "ipalm/grasping/learned.py",
    "geometric": "ipalm/grasping/scoring.py",
    "random": "ipalm/grasping/scoring.py",
}


@dataclass
class ProposeReport:
    """What ``propose_for_object`` did."""

    object_id: str
    model: str | None
    stored: list[str] = field(default_factory=list)
    reason: str | None = None
    assumed: dict[str, Any] = field(default_factory=dict)
    outcomes: list[tuple[str, bool, str | None]] = field(default_factory=list)
    seconds: dict[str, float] = field(default_factory=dict)


def registered_gripper(store: GraphStore, name: str, path: str = "gripper") -> Any:
    """The ``GripperGeometry`` of the registry's gripper ``name``; DocumentError at ``path``
    naming the registered ones when there is none of that name."""
    from ipalm.grasping.candidates import GripperGeometry

    record = store.gripper(name)
    if record is None:
        known = [g.name for g in store.grippers()]
        raise DocumentError([FieldError(path, f"unknown gripper {name!r}: registered are {known}")])
    return GripperGeometry.from_spec(record.spec)


def _object(store: GraphStore, ref: str) -> Any:
    (found,) = store.get_object_instances([ref])
    if found is None:
        found = store.find_object_instance(dataset="ycb", dataset_id=ycb_dataset_id(ref))
    if found is None:
        raise NotFound(f"no object instance {ref!r} (an id, or a YCB id such as 005)")
    return found


def assumed_properties(store: GraphStore, object_id: str) -> tuple[Any, dict[str, Any]]:
    """The ``ObjectProperties`` a grasp of the instance assumes, and their JSON record."""
    from ipalm.grasping.candidates import ObjectProperties
    from ipalm.priors.lookup import instance_belief

    belief = instance_belief(store, object_id, "mass")
    median = dict(belief.quantiles).get(0.5)
    if belief.no_data or median is None:
        mass = None
        source = "none: the default grip force"
    else:
        mass = float(median)
        source = "belief" if belief.measurement_count else f"prior of {belief.category}"
    record: dict[str, Any] = {
        "mass": {"value": mass, "unit": "kg", "source": source},
        "friction": {"value": SIM_FRICTION, "unit": "", "source": "simulated pads on YCB models"},
    }
    return ObjectProperties(mass_kg=mass, friction=SIM_FRICTION, source=source), record


def _scorer(name: str, seed: int) -> Any:
    from ipalm.grasping.scoring import GeometricScorer, RandomScorer

    if name == "geometric":
        return GeometricScorer()
    if name == "random":
        return RandomScorer(seed)
    from ipalm.grasping.learned import LearnedScorer

    return LearnedScorer()


def _object_frame(
    position: np.ndarray, orientation: np.ndarray, candidate: Any
) -> tuple[list[float], list[float], list[float]]:
    """A world-frame candidate's TCP position, quaternion and approach in the object's frame."""
    from scipy.spatial.transform import Rotation

    to_object = Rotation.from_quat(orientation).inv()
    translation = to_object.apply(np.asarray(candidate.position) - position)
    rotation = (to_object * Rotation.from_quat(candidate.orientation)).as_quat()
    approach = to_object.apply(np.asarray(candidate.approach))
    return translation.tolist(), rotation.tolist(), approach.tolist()


def executed_grasp_document(
    object_id: str, proposal_id: str, candidate: Any, outcome: Any
) -> dict[str, Any]:
    """The upload document of one grasp executed in simulation: the simulated lab's arm and
    gripper, the grasp in the world frame (held or not, the grip force), the object's rise and
    the jaw width once closed as sensor outputs. Its upload id derives from the proposal, so
    recording the same execution twice stores one measurement."""
    from ipalm.sim.lab import SETUP

    outputs: list[dict[str, Any]] = [
        {
            "sensor": SETUP["arm"],
            "quantity": "lifted_height",
            "values": [float(outcome.lifted_m)],
            "unit": "m",
        }
    ]
    if outcome.width_closed_m is not None:
        outputs.append(
            {
                "sensor": SETUP["gripper"],
                "quantity": "jaw_width",
                "values": [float(outcome.width_closed_m)],
                "unit": "m",
            }
        )
    return {
        "upload_id": f"sim-grasp-{proposal_id}",
        "object_instance": {"id": object_id},
        "setup": [
            {"type": "arm", "name": SETUP["arm"]},
            {"type": "gripper", "name": SETUP["gripper"]},
            {"type": "camera", "name": SETUP["camera"]},
        ],
        "method": "grasp",
        "grasp": {
            "translation": [float(x) for x in candidate.position],
            "rotation": {"quaternion": [float(q) for q in candidate.orientation]},
            "grasped": bool(outcome.success),
            "max_effort": float(outcome.grip_force),
            "effort_unit": "N",
        },
        "sensor_outputs": outputs,
    }


def propose_for_object(
    store: GraphStore,
    ref: str,
    *,
    owner: str,
    views: int = 1,
    seed: int = 0,
    scorer: str = "learned",
    keep: int = 20,
    evaluate: bool = False,
    top_k: int = 5,
    gripper: str = GRIPPER,
) -> ProposeReport:
    """Propose grasps of one object by the registry's ``gripper`` and store them (see the
    module docstring); sampling, scoring, the grip force and the execution all use that
    gripper's geometry and limits."""
    import pybullet as p

    from ipalm.grasping.candidates import SamplerConfig
    from ipalm.grasping.execute import execute
    from ipalm.grasping.scoring import propose
    from ipalm.sim.assets import ModelError, UnknownObject, load_model
    from ipalm.sim.camera import Camera, CameraPose, DepthNoise
    from ipalm.sim.scene import Scene

    if scorer not in SCORERS:
        raise ValueError(f"unknown scorer {scorer!r}: choose among {list(SCORERS)}")
    if views < 1:
        raise ValueError("views must be at least 1")
    geometry = registered_gripper(store, gripper)
    obj = _object(store, ref)
    report = ProposeReport(obj.id, None)
    try:
        model = load_model(obj.dataset_id or ref)
    except (UnknownObject, ModelError) as exc:
        report.reason = f"no simulation model: {exc}"
        return report
    report.model = model.name
    properties, record = assumed_properties(store, obj.id)
    report.assumed = record
    start = time.perf_counter()
    with Scene(seed) as scene:
        scene.add_table()
        body = scene.drop(model, random_orientation=False, random_yaw=True)
        scene.settle()
        if not scene.on_table(body):
            report.reason = f"{model.name} fell off the table"
            return report
        camera = Camera(noise=DepthNoise(scene.rng))
        target = scene.center_of_mass(body)
        start_azimuth = float(scene.rng.uniform(0.0, 2.0 * math.pi))
        frames = [
            camera.render(
                scene,
                CameraPose.on_sphere(
                    tuple(target.tolist()),
                    CAMERA_RADIUS_M,
                    start_azimuth + 2.0 * math.pi * k / views,
                    CAMERA_ELEVATION,
                ),
            )
            for k in range(views)
        ]
        report.seconds["render"] = time.perf_counter() - start
        result = propose(
            frames,
            properties=properties,
            scorer=_scorer(scorer, seed),
            target=target,
            sampler_config=SamplerConfig(gripper=geometry),
        )
        report.seconds.update(result.timings)
        if not len(result.candidates):
            report.reason = result.reason or "no candidate"
            return report
        obj_position, obj_orientation = scene.pose(body)
        chosen = [result.candidates[i] for i in range(min(keep, len(result.candidates)))]
        inputs = []
        for c in chosen:
            translation, rotation, approach = _object_frame(obj_position, obj_orientation, c)
            inputs.append(
                GraspProposalInput(
                    translation=translation,
                    rotation=rotation,
                    width=float(c.opening),
                    approach=approach,
                    score=float(c.score if c.score is not None else 0.0),
                    scores={scorer: float(c.score if c.score is not None else 0.0)},
                    algorithm=AlgorithmRecord(
                        own_algorithm(SCORER_MODULES[scorer]), ALGORITHM.version
                    ),
                    assumed_properties={
                        **record,
                        "grip_force": {"value": result.grip_force, "unit": "N"},
                    },
                )
            )
        stored = store.write_grasp_proposals(obj.id, gripper, inputs, owner)
        report.stored = [r.id for r in stored]
        if evaluate:
            state = p.saveState(physicsClientId=scene.client)
            t = time.perf_counter()
            for candidate, proposal in zip(chosen[:top_k], stored[:top_k], strict=False):
                p.restoreState(stateId=state, physicsClientId=scene.client)
                outcome = execute(
                    scene, body, candidate, grip_force=result.grip_force, geometry=geometry
                )
                written = store.write_measurement(
                    executed_grasp_document(obj.id, proposal.id, candidate, outcome), owner
                )
                store.record_grasp_outcome(
                    proposal.id,
                    GraspOutcome(outcome.success, outcome.lifted_m, outcome.reason),
                    written.measurement_id,
                    owner,
                )
                report.outcomes.append((proposal.id, outcome.success, outcome.reason))
            report.seconds["execution"] = time.perf_counter() - t
    return report


def print_report(report: ProposeReport, echo: Any = print) -> None:
    """The report as text."""
    if report.reason is not None:
        echo(f"no proposal for {report.model or report.object_id}: {report.reason}")
        return
    echo(f"stored {len(report.stored)} grasp proposals of {report.model} ({report.object_id})")
    mass = report.assumed.get("mass", {})
    echo(f"  assumed mass {mass.get('value')} kg ({mass.get('source')})")
    for pid, success, reason in report.outcomes:
        echo(f"  executed {pid}: {'held' if success else 'failed: ' + str(reason)}")
    echo("  seconds: " + ", ".join(f"{k} {v:.2f}" for k, v in report.seconds.items()))
