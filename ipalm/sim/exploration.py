"""The closed exploration loop in the simulated lab (``ipalm explore run``).

Each step asks the server which action is next (``nextActions``, through :class:`Client`), runs
the chosen action on the YCB model in the simulated lab, records it through Butler, formats and
uploads it (``ipalm.ingest``), and reads the goal's belief again; until the goal's stopping hint
(``stop``) or the budget. ``docs/exploration.md`` ("The closed loop") states every rule:

- ``eig``: the best-ranked action (gain per second) that the simulated lab can run: the lab's
  setup's methods map to its actions (:data:`METHOD_ACTION`); the CTU lab's actions and other
  setups' are not in this lab and are passed over. A continuous goal with no belief yet (nothing
  measured: its gain is unbounded) is read first by the action that reads it (:data:`GOAL_ACTION`);
- ``random``: one of the lab's actions drawn uniformly (seeded);
- ``fixed``: actsel's order (:data:`FIXED_ORDER`), cycled.

Every policy passes over an action that already failed on this object (it would fail again: the
object is too wide to grasp, its mass is unknown). A failed action is recorded by Butler with its
reason (``status.json`` "failed"), which the formatter refuses, so it is never uploaded.

The explored object is a fresh instance (dataset :data:`EXPLORE_DATASET`, no category), so that
its beliefs start from nothing rather than from the YCB table's values of the reference
instance; ``onto_reference`` records onto the seeded YCB instance instead.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import time
import uuid
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from ipalm.client import Client, ClientError, NotFoundError, PriorResult
from ipalm.ingest.recorder import Butler
from ipalm.ingest.sources import prepare
from ipalm.ingest.uploader import PreparedDocument, Uploader
from ipalm.sim.lab import (
    ACTIONS,
    ALGORITHM,
    SETUP,
    Recorder,
    act,
    action_seed,
    model_truth,
    record_result,
)

POLICIES = ("eig", "random", "fixed")
#: The ``fixed`` policy's order: actsel's, the order of its action templates
#: (``templates/action_templates.json``: mat-vision, mat-sound, cat-vision, density,
#: elasticity) in this lab's actions: look (both vision classifiers), weigh (density; the lab
#: has no microphone), squeeze (elasticity); measure_size, which actsel has no action of, last.
FIXED_ORDER = ("look", "weigh", "squeeze", "measure_size")
#: The simulated lab's action behind each method its setup records (``measurement.json``'s
#: ``property_name`` becomes the estimate's method).
METHOD_ACTION = {
    "mat-vision": "look",
    "cat-vision": "look",
    "mass": "weigh",
    "stiffness": "squeeze",
    "size": "measure_size",
}
#: The goal property whose belief is read from the joint belief (``jointBelief``).
JOINT_GOAL = "material"
#: The action that reads a goal property directly (a continuous goal with no belief yet).
GOAL_ACTION = {
    "material": "look",
    "category": "look",
    "mass": "weigh",
    "stiffness": "squeeze",
    "size": "measure_size",
}
MAX_BUDGET = 100
EXPLORE_DATASET = "ipalm-explore"
#: The YCB objects the lab's sensors are calibrated on when the store has no estimate of the
#: simulated setup yet (any three of known material; the explored object is left out).
#: How the lab states its calibration objects' true materials (reference data, not an action).
CALIBRATION_METHOD = "reference:calibration"
CALIBRATION_LABELS = "the simulated lab's list of its calibration objects"
CALIBRATION_OBJECTS = ("061_foam_brick", "005_tomato_soup_can", "011_banana", "077_rubiks_cube")
SETUPS_QUERY = """
query($after: String) { setups(first: 50, after: $after) {
  edges { node { id elements { type name } } } pageInfo { hasNextPage endCursor } } }
"""
UPSERT_QUERY = """
mutation($input: JSONObject!) { upsertObjectInstance(input: $input) { objectInstance { id } } }
"""
FIND_QUERY = """
query($d: String!, $i: String!) { objectInstance(dataset: $d, datasetId: $i) { id } }
"""


def quiet() -> contextlib.redirect_stdout[io.StringIO]:
    """Swallow what the recorded actions print (Butler reads their ``[INFO]`` lines; the loop
    prints its own line per step)."""
    return contextlib.redirect_stdout(io.StringIO())


class ExplorationError(ValueError):
    """A request the loop refuses before anything runs; the message names what is wrong."""


@dataclass(frozen=True)
class GoalBelief:
    """One goal property's belief: label probabilities, or the log-normal's parameters."""

    property: str
    probabilities: Mapping[str, float] = field(default_factory=dict)
    median: float | None = None
    log_mean: float | None = None
    log_std: float | None = None
    weights: tuple[float, ...] = ()
    log_means: tuple[float, ...] = ()
    log_sds: tuple[float, ...] = ()
    unit: str = ""

    @classmethod
    def from_result(cls, prop: str, result: PriorResult) -> GoalBelief:
        """The belief of a ``belief`` answer (nothing known: empty)."""
        if result.no_data:
            return cls(prop, unit=result.unit)
        if result.family == "dirichlet" or result.probabilities:
            return cls(prop, {k: v.p for k, v in result.probabilities.items()})
        params = result.parameters
        return cls(
            prop,
            median=result.median,
            log_mean=result.log_mean,
            log_std=result.log_std,
            weights=tuple(float(w) for w in params.get("weights", ())),
            log_means=tuple(float(m) for m in params.get("logMeans", ())),
            log_sds=tuple(float(s) for s in params.get("logSds", ())),
            unit=result.unit,
        )

    def known(self) -> bool:
        """Whether anything is believed."""
        return bool(self.probabilities) or self.median is not None

    def summary(self) -> str:
        """The top label with its probability, or the median with its coefficient of variation."""
        if self.probabilities:
            label, p = max(self.probabilities.items(), key=lambda kv: kv[1])
            return f"{label} {p:.2f}"
        if self.median is None:
            return "nothing known"
        cv = math.sqrt(math.expm1(min((self.log_std or 0.0) ** 2, 700.0)))
        return f"{self.median:.4g} {self.unit} (cv {cv:.3f})"


@dataclass(frozen=True)
class Step:
    """One step of the loop."""

    index: int
    action: str
    why: str
    predicted_gain: float | None
    before: tuple[GoalBelief, ...]
    after: tuple[GoalBelief, ...]
    seconds: float
    failed: str | None = None
    uploaded: int = 0


@dataclass
class ExplorationRun:
    """What one run of the loop did, with the simulated truth to score it against."""

    object_name: str
    object_id: str
    goal: tuple[str, ...]
    policy: str
    seed: int
    budget: int
    truth: Mapping[str, Any]
    start: tuple[GoalBelief, ...] = ()
    steps: list[Step] = field(default_factory=list)
    stopped: str = ""
    notes: list[str] = field(default_factory=list)
    experiment_dir: Path | None = None

    def belief_after(self, k: int) -> tuple[GoalBelief, ...]:
        """The goal's belief after ``k`` steps (the last one when the run stopped earlier)."""
        if k <= 0 or not self.steps:
            return self.start
        return self.steps[min(k, len(self.steps)) - 1].after


def check_request(goal: Sequence[str], budget: int, policy: str) -> tuple[str, ...]:
    """The goal as a tuple; ExplorationError for an empty or repeated goal, a budget outside
    1..``MAX_BUDGET`` or an unknown policy."""
    names = tuple(g.strip() for g in goal if g.strip())
    if not names:
        raise ExplorationError("goal: name at least one property (--goal material,mass)")
    if len(set(names)) != len(names):
        raise ExplorationError(f"goal: a property is named twice in {list(names)}")
    if isinstance(budget, bool) or not isinstance(budget, int) or not 1 <= budget <= MAX_BUDGET:
        raise ExplorationError(
            f"budget: must be a whole number from 1 to {MAX_BUDGET}, got {budget!r}"
        )
    if policy not in POLICIES:
        raise ExplorationError(f"policy: no policy {policy!r}: choose among {list(POLICIES)}")
    return names


def resolve_object(name: str) -> str:
    """The YCB model name of ``name`` (a model name, id or table name); ExplorationError
    naming it otherwise. Cheap: no model is built."""
    from ipalm.sim.assets import UnknownObject, resolve_name

    try:
        return resolve_name(name)
    except UnknownObject as exc:
        raise ExplorationError(f"object: {exc}") from None


def check_goal(client: Client, model: Any, goal: Sequence[str]) -> None:
    """Ask ``nextActions`` of the object's YCB reference instance (when the store has it) so
    that an unknown goal property is refused before anything is created or run."""
    from ipalm.sim.assets import dataset_id

    try:
        ref = _object_id(client, {"dataset": "ycb", "dataset_id": dataset_id(model.name)})
    except NotFoundError:
        return
    try:
        client.next_actions(ref, goal, first=1)
    except ClientError as exc:
        raise ExplorationError(f"{exc.code}: {exc.message}") from None


def simulated_setup_id(client: Client) -> str | None:
    """The global ID of the simulated lab's setup (``lab.SETUP``), None when not stored yet."""
    wanted = {v for v in SETUP.values() if v}
    after: str | None = None
    while True:
        page = client.query(SETUPS_QUERY, {"after": after})["setups"]
        for edge in page["edges"]:
            names = {e["name"] for e in edge["node"]["elements"]}
            if wanted <= names and ALGORITHM in names:
                return str(edge["node"]["id"])
        if not page["pageInfo"]["hasNextPage"]:
            return None
        after = page["pageInfo"]["endCursor"]


def calibration_context(ycb_id: str) -> dict[str, str]:
    """The lab's own instance of a calibration object (dataset ``EXPLORE_DATASET``): the lab
    owns it, so it may state its true material (only an instance's owner may)."""
    return {"dataset": EXPLORE_DATASET, "dataset_id": f"calibration-{ycb_id}"}


def calibrate(
    client: Client,
    uploader: Uploader,
    work_dir: Path,
    exclude: str,
    seed: int = 0,
    echo: Callable[[str], None] = print,
) -> int:
    """Run ``look`` and ``weigh`` on the :data:`CALIBRATION_OBJECTS` (less ``exclude``), onto
    the lab's own instances of them (``calibration_context``), and upload them with the
    objects' true materials (``calibration_label``), so that the store holds the simulated
    setup's methods and their sensor models have labelled evidence; how many were uploaded."""
    from ipalm.sim.lab import run_lab

    objects = [o for o in CALIBRATION_OBJECTS if o != exclude][:3]
    echo(f"calibrating the simulated lab's sensors on {', '.join(objects)} (look, weigh)")
    with quiet():
        run = run_lab(
            objects,
            ("look", "weigh"),
            seed=seed,
            out_dir=work_dir / "calibration",
            echo=lambda _: None,
        )
    documents = []
    for prepared in prepare(run.experiment_dirs).documents:
        reference = prepared.document["object_instance"]
        own = calibration_context(str(reference["dataset_id"]))
        documents.append(replace(prepared, document={**prepared.document, "object_instance": own}))
    documents += [d for d in map(calibration_label, objects) if d is not None]
    contexts = {json.dumps(d.document["object_instance"], sort_keys=True) for d in documents}
    for context in sorted(contexts):
        client.query(UPSERT_QUERY, {"input": json.loads(context)})
    summary = uploader.upload(documents)
    return summary.count("accepted") + summary.count("present")


def calibration_label(name: str) -> PreparedDocument | None:
    """The true material of a calibration object, as the lab states it: a ground-truth
    estimate of method ``reference:calibration`` on the lab's own instance of it
    (``calibration_context``), so that the vision classifier's error rate is measured on it;
    None for an object of no material."""
    from ipalm.sim.assets import load_model
    from ipalm.sim.lab import simulated_material

    model = load_model(resolve_object(name))
    material = simulated_material(model)
    if material is None:
        return None
    ycb_id = model.row.ycb_id if model.row else model.name
    document = {
        "upload_id": f"calibration-material-{ycb_id}",
        "object_instance": calibration_context(ycb_id),
        "setup": [{"type": "algorithm", "name": CALIBRATION_LABELS}],
        "method": CALIBRATION_METHOD,
        "ground_truth": True,
        "estimates": [
            {
                "property": "material",
                "method": CALIBRATION_METHOD,
                "probabilities": [{"label": material, "p": 1.0}],
            }
        ],
    }
    return PreparedDocument(document, {}, f"calibration label of {ycb_id}")


def _instance(client: Client, model: Any, onto_reference: bool, run_id: str) -> dict[str, str]:
    """The object context the lab records onto (created on the server now)."""
    if onto_reference:
        context = {"dataset": "ycb", "dataset_id": model.row.ycb_id if model.row else model.name}
    else:
        context = {"dataset": EXPLORE_DATASET, "dataset_id": f"{model.name}-{run_id}"}
        client.query(UPSERT_QUERY, {"input": context})
    return context


def _object_id(client: Client, context: Mapping[str, str]) -> str:
    data = client.query(FIND_QUERY, {"d": context["dataset"], "i": context["dataset_id"]})
    return str(data["objectInstance"]["id"])


def _beliefs(client: Client, object_id: str, goal: Sequence[str]) -> tuple[GoalBelief, ...]:
    """The goal's beliefs: the material's from the joint belief (the one ``nextActions``
    ranks on, where weighing informs it), every other property's own belief."""
    client.invalidate()
    out = []
    for name in goal:
        prop, _, element = name.partition(".")
        if prop == JOINT_GOAL:
            result = client.joint_belief(object_id)[prop]
        else:
            result = client.belief(object_id, prop, element or None)
        out.append(GoalBelief.from_result(name, result))
    return tuple(out)


def _choose(
    policy: str,
    answer: Mapping[str, Any],
    setup_id: str | None,
    available: Sequence[str],
    step: int,
    rng: np.random.Generator,
) -> tuple[str, str, float | None] | None:
    """The action, why, and its predicted gain (summed over its methods); None: nothing to run."""
    gains: dict[str, float] = {}
    order: list[str] = []
    for row in answer["ranking"]:
        action = METHOD_ACTION.get(row["method"])
        if row["setupId"] != setup_id or action is None or action not in available:
            continue
        if action not in gains:
            order.append(action)
        gains[action] = gains.get(action, 0.0) + float(row["gain"])
    if policy == "eig":
        for state in answer["goals"]:
            base = state["property"].partition(".")[0]
            unread = state["kind"] == "cv" and state["value"] is None
            if unread and GOAL_ACTION.get(base) in available:
                action = GOAL_ACTION[base]
                return action, f"{state['property']} has no belief yet: a first reading", None
        if not order:
            return None
        best = order[0]
        return best, "the best-ranked action the lab can run", gains[best]
    if policy == "random":
        action = str(rng.choice(list(available)))
        return action, "drawn at random", gains.get(action)
    # The order cycled: step k takes its k-th action, or the next one that has not failed.
    start = (step - 1) % len(FIXED_ORDER)
    rotated = FIXED_ORDER[start:] + FIXED_ORDER[:start]
    action = next(a for a in rotated if a in available)
    return action, "the fixed order", gains.get(action)


def failed_measure(self: Recorder, measurement: dict[str, Any]) -> dict[str, Any]:
    """The action that failed, as Butler records it: it raises the failure's reason
    (``measurement["reason"]``), so Butler writes ``status.json`` "failed" with it."""
    from ipalm.sim.actions import ActionFailed

    raise ActionFailed(measurement["reason"])


def _record_failure(fail: Callable[[Any, dict[str, Any]], Any], reason: str) -> None:
    """Let Butler record a failed run (``status.json`` failed, with the reason)."""
    from ipalm.sim.actions import ActionFailed

    with contextlib.suppress(ActionFailed):
        fail(Recorder(), {"reason": reason})


def explore(
    client: Client,
    uploader: Uploader,
    object_name: str,
    goal: Sequence[str],
    *,
    budget: int = 6,
    policy: str = "eig",
    seed: int = 0,
    work_dir: Path,
    onto_reference: bool = False,
    stop_at_hint: bool = True,
    echo: Callable[[str], None] = print,
) -> ExplorationRun:
    """Explore ``object_name`` (a YCB model) in the simulated lab; see the module docstring.

    ExplorationError, before any action runs, for an unknown object, goal property or policy
    or a budget outside 1..100."""
    from ipalm.sim.actions import ActionFailed
    from ipalm.sim.assets import ModelError, UnknownObject, load_model
    from ipalm.sim.lab import _canonical_material

    names = check_request(goal, budget, policy)
    try:
        model = load_model(resolve_object(object_name))
    except (UnknownObject, ModelError) as exc:
        raise ExplorationError(f"object: {object_name}: {exc}") from None
    check_goal(client, model, names)
    truth = dict(model_truth(model))
    truth["material"] = _canonical_material(truth["material"])
    run_id = f"{policy}-s{seed}-{uuid.uuid4().hex[:8]}"
    work_dir.mkdir(parents=True, exist_ok=True)
    setup_id = simulated_setup_id(client)
    if setup_id is None:
        calibrate(client, uploader, work_dir, model.name, seed, echo)
        setup_id = simulated_setup_id(client)
    context = _instance(client, model, onto_reference, run_id)
    object_id = _object_id(client, context)
    try:
        answer = client.next_actions(object_id, names, first=100)
    except ClientError as exc:
        raise ExplorationError(f"{exc.code}: {exc.message}") from None
    run = ExplorationRun(model.name, object_id, names, policy, seed, budget, truth)
    run.start = _beliefs(client, object_id, names)
    out_dir = work_dir / "explore" / run_id
    out_dir.mkdir(parents=True, exist_ok=True)
    setup_file = out_dir / "setup.json"
    setup_file.write_text(json.dumps(SETUP, indent=1), "utf-8")
    scratch = out_dir / "scratch"
    scratch.mkdir(exist_ok=True)
    butler = Butler(
        keywords=("[INFO]",),
        setup_file=setup_file,
        session_parent_dir=out_dir,
        data_variables=("self.data",),
        create_new_exp_on_run=False,
    )
    run.experiment_dir = butler.experiment_dir
    measure = butler(Recorder.measure)
    fail = butler(failed_measure)
    recorder = Recorder()
    rng = np.random.default_rng(action_seed(seed, model.name, "policy"))
    failed: dict[str, str] = {}
    reported: set[str] = set()
    before = run.start
    for k in range(1, budget + 1):
        if k > 1:
            answer = client.next_actions(object_id, names, first=100)
        if stop_at_hint and answer["stop"]:
            run.stopped = "the goal's stopping hint"
            break
        available = [a for a in ACTIONS if a not in failed]
        choice = _choose(policy, answer, setup_id, available, k, rng) if available else None
        if choice is None:
            run.stopped = "no action the lab can run informs the goal"
            break
        action, why, predicted = choice
        started = time.perf_counter()
        reason = None
        if action == "weigh" and not model.mass_known:
            reason = "its mass is not known: nothing to compare with"
        else:
            try:
                results = act(action, model, action_seed(seed, model.name, action, k))
            except ActionFailed as exc:
                reason = str(exc)
        uploaded = 0
        if reason is not None:
            failed[action] = reason
            with quiet():
                _record_failure(fail, reason)
        else:
            for prop, result in results:
                with quiet():
                    record_result(
                        measure,
                        recorder,
                        action,
                        prop,
                        result,
                        context,
                        scratch,
                        f"{action}_{k}",
                        with_pose=True,
                    )
        assert butler.experiment_dir is not None
        prepared = prepare([butler.experiment_dir])
        for outcome in prepared.refused:
            if outcome.source in reported:
                continue
            reported.add(outcome.source)
            if reason is None:  # a refusal other than the recorded failure: say it
                run.notes.append(f"{outcome.source}: refused: {'; '.join(outcome.reasons)}")
        summary = uploader.upload(prepared.documents)
        uploaded = summary.count("accepted")
        for line in summary.lines()[1:]:
            run.notes.append(line)
        after = _beliefs(client, object_id, names)
        step = Step(
            k,
            action,
            why,
            predicted,
            before,
            after,
            time.perf_counter() - started,
            reason,
            uploaded,
        )
        run.steps.append(step)
        echo(format_step(step))
        before = after
    else:
        run.stopped = "the budget"
    return run


def format_step(step: Step) -> str:
    """One line per step: the action, why, predicted gain, the goal before and after, time."""
    gain = "" if step.predicted_gain is None else f", predicted gain {step.predicted_gain:.3f} nats"
    moves = "; ".join(
        f"{b.property} {b.summary()} -> {a.summary()}"
        for b, a in zip(step.before, step.after, strict=True)
    )
    head = f"step {step.index}: {step.action} ({step.why}{gain})"
    if step.failed:
        head += f" FAILED: {step.failed} (recorded, not uploaded)"
    return f"{head}; {moves}; {step.seconds:.2f} s; uploaded {step.uploaded}"


def print_run(run: ExplorationRun, echo: Callable[[str], None] = print) -> None:
    """The run's end: why it stopped, the final belief against the simulated truth, notes."""
    echo(f"stopped after {len(run.steps)} steps: {run.stopped}")
    final = run.belief_after(len(run.steps))
    echo("belief: " + "; ".join(f"{b.property} {b.summary()}" for b in final))
    mass = run.truth.get("mass_kg")
    echo(
        f"simulated truth: material {run.truth.get('material')}"
        + (f", mass {mass:.4g} kg" if mass is not None else "")
    )
    for note in run.notes:
        echo(f"  {note}")
