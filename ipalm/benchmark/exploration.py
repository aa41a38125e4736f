"""The exploration benchmark: policies of the closed loop (``ipalm explore run``) scored against
the simulated truth, and their entries on a task of kind ``exploration``.

Per run and step k (after k actions; a run that stopped earlier keeps its last belief):

- ``log loss`` of the material belief at the true material, ``-ln p_k(true)`` (nats; clipped at
  ``LOG_LOSS_EPS`` as the categorical metrics are), ``p_k(true)`` counting the materials below
  the true one (a truth of ``plastic`` is met by a belief in hard-plastic);
- ``CRPS`` of the mass belief (a log-normal, or a mixture of them) against the true mass, kg,
  by quadrature of ``∫ (F(x) - 1{x >= y})^2 dx`` in log space;
- ``steps to 0.9``: the first k with ``p_k(true) >= 0.9``, ``budget + 1`` when never (censored,
  the share reached is reported beside).

A policy's entry holds the mean of each over every (object, seed) run, with a percentile
bootstrap interval (``metrics.bootstrap_ci``) in ``ci``.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from scipy import stats

from ipalm.benchmark.ground_truth import GroundTruth
from ipalm.benchmark.metrics import LOG_LOSS_EPS, bootstrap_ci
from ipalm.benchmark.tasks import BenchmarkTask, install_tasks
from ipalm.graph.algorithms import own_algorithm
from ipalm.graph.model import JsonObject, SubmissionRecord
from ipalm.graph.normalize import canonical_json
from ipalm.graph.store import GraphStore
from ipalm.graph.timestamps import new_id, utc_now
from ipalm.sim.exploration import ExplorationRun, GoalBelief

KIND = "exploration"
TASK_NAME = "sim-exploration-material-mass"
#: The budgets at which an entry's metrics are stored (k actions).
STORED_STEPS = (1, 2, 4, 6)
REACH = 0.9
SOURCE = "simulation"


@dataclass(frozen=True)
class RunScore:
    """One run's metrics after each step k = 0..budget (index k)."""

    object_name: str
    seed: int
    log_loss: tuple[float, ...]
    crps: tuple[float, ...]
    steps_to_reach: int | None


def truth_probability(
    belief: GoalBelief, truth: str, kinds: Mapping[str, Collection[str]] | None = None
) -> float:
    """The belief's probability of the true material: of it and of every material below it
    (``kinds``: a material to itself and the materials below it), since a truth of ``plastic``
    says only that (a belief in hard-plastic agrees with it)."""
    names = (kinds or {}).get(truth) or (truth,)
    return float(sum(belief.probabilities.get(name, 0.0) for name in set(names) | {truth}))


def material_log_loss(
    belief: GoalBelief, truth: str, kinds: Mapping[str, Collection[str]] | None = None
) -> float:
    """``-ln p(truth)`` of a material belief (``truth_probability``), clipped at
    ``LOG_LOSS_EPS``."""
    p = truth_probability(belief, truth, kinds)
    return -math.log(min(max(p, LOG_LOSS_EPS), 1.0))


def lognormal_mixture_crps(
    weights: Sequence[float], log_means: Sequence[float], log_sds: Sequence[float], y: float
) -> float:
    """The CRPS of a mixture of log-normals against ``y`` > 0 (same unit), by the trapezoid
    rule over ``u = ln x`` (``dx = e^u du``), split at ``ln y`` (where the step is), on 4,000
    points spanning every component ± 9 sd and 2,000 more across each component."""
    w = np.asarray(weights, float)
    mu = np.asarray(log_means, float)
    sd = np.maximum(np.asarray(log_sds, float), 1e-9)
    w = w / w.sum()
    ly = math.log(y)
    lo = min(float(np.min(mu - 9 * sd)), ly - 1.0)
    hi = max(float(np.max(mu + 9 * sd)), ly + 1.0)

    def cdf(u: np.ndarray) -> np.ndarray:
        z = (u[None, :] - mu[:, None]) / sd[:, None]
        return np.asarray((w[:, None] * stats.norm.cdf(z)).sum(axis=0), float)

    grid = np.concatenate(
        [
            np.linspace(lo, hi, 4000),
            *(np.linspace(m - 9 * d, m + 9 * d, 2000) for m, d in zip(mu, sd, strict=True)),
        ]
    )
    below = np.unique(np.append(grid[grid < ly], [lo, ly]))
    above = np.unique(np.append(grid[grid > ly], [ly, hi]))
    # Below lo the CDF is ~0, above hi ~1: the tails left out are below 1e-19 of the scale.
    left = np.trapezoid(cdf(below) ** 2 * np.exp(below), below)
    right = np.trapezoid((1.0 - cdf(above)) ** 2 * np.exp(above), above)
    return float(left + right)


def mass_crps(belief: GoalBelief, truth_kg: float) -> float:
    """The CRPS (kg) of a mass belief against the true mass; NaN when nothing is believed."""
    if belief.weights and belief.log_means and belief.log_sds:
        return lognormal_mixture_crps(belief.weights, belief.log_means, belief.log_sds, truth_kg)
    if belief.log_mean is None or belief.log_std is None:
        return math.nan
    return lognormal_mixture_crps([1.0], [belief.log_mean], [belief.log_std], truth_kg)


def score_run(
    run: ExplorationRun,
    material_goal: str = "material",
    mass_goal: str = "mass",
    kinds: Mapping[str, Collection[str]] | None = None,
) -> RunScore:
    """The metrics of one run after k = 0..budget steps (NaN where the truth is unknown);
    ``kinds`` as ``truth_probability``."""
    index = {name: i for i, name in enumerate(run.goal)}
    material = run.truth.get("material")
    mass = run.truth.get("mass_kg")
    losses: list[float] = []
    crps: list[float] = []
    reached: int | None = None
    for k in range(run.budget + 1):
        beliefs = run.belief_after(k)
        loss = math.nan
        if material and material_goal in index:
            belief = beliefs[index[material_goal]]
            loss = material_log_loss(belief, str(material), kinds)
            if reached is None and k > 0 and truth_probability(belief, material, kinds) >= REACH:
                reached = k
        losses.append(loss)
        c = math.nan
        if mass and mass_goal in index:
            c = mass_crps(beliefs[index[mass_goal]], float(mass))
        crps.append(c)
    return RunScore(run.object_name, run.seed, tuple(losses), tuple(crps), reached)


def _ci(values: np.ndarray, rng: np.random.Generator) -> list[float] | None:
    interval = bootstrap_ci(values, rng)
    return None if interval is None else list(interval)


def summarise_policy(scores: Sequence[RunScore], budget: int, seed: int = 0) -> JsonObject:
    """A policy's metrics over its runs: the mean log loss and CRPS after each k = 0..budget
    with bootstrap intervals, the mean steps to ``REACH`` (censored at budget + 1) and the
    share of runs that reached it."""
    rng = np.random.default_rng(seed)
    out: JsonObject = {"kind": KIND, "n": len(scores), "budget": budget}
    ci: JsonObject = {}
    by_k: list[JsonObject] = []
    for k in range(budget + 1):
        loss = np.array([s.log_loss[k] for s in scores if k < len(s.log_loss)], float)
        crps = np.array([s.crps[k] for s in scores if k < len(s.crps)], float)
        row: JsonObject = {
            "k": k,
            "log_loss": _mean(loss),
            "log_loss_ci": _ci(loss, rng),
            "crps_mass": _mean(crps),
            "crps_mass_ci": _ci(crps, rng),
        }
        by_k.append(row)
        if k in STORED_STEPS:
            out[f"log_loss_{k}"] = row["log_loss"]
            out[f"crps_mass_{k}"] = row["crps_mass"]
            ci[f"log_loss_{k}"] = row["log_loss_ci"]
            ci[f"crps_mass_{k}"] = row["crps_mass_ci"]
    scored = [s for s in scores if not math.isnan(s.log_loss[0])]
    steps = np.array(
        [s.steps_to_reach if s.steps_to_reach is not None else budget + 1 for s in scored], float
    )
    out["steps_to_0_9"] = _mean(steps)
    ci["steps_to_0_9"] = _ci(steps, rng)
    out["reached_0_9"] = (
        sum(s.steps_to_reach is not None for s in scored) / len(scored) if scored else None
    )
    out["objects"] = len({s.object_name for s in scores})
    out["by_step"] = by_k
    out["ci"] = ci
    return out


def _mean(values: np.ndarray) -> float | None:
    kept = values[~np.isnan(values)]
    return float(kept.mean()) if kept.size else None


def exploration_task(objects: Mapping[str, str | None]) -> BenchmarkTask:
    """The task: explore each object (dataset ``ycb``, by model name; the value its simulated
    material) for material and mass."""
    truths = tuple(
        GroundTruth("ycb", name, "simulation", label=label)
        for name, label in sorted(objects.items())
    )
    return BenchmarkTask(
        TASK_NAME,
        "material",
        KIND,
        None,
        None,
        "Explore each simulated YCB object for its material and mass within a budget of"
        " actions (ipalm explore run); scored by the log loss at the true material and the"
        " CRPS of the mass after k actions, and the steps to 0.9 on the true material"
        " (bench/explore.py; docs/exploration.md).",
        "simulation",
        truths,
    )


def submit_policy(
    store: GraphStore,
    task: BenchmarkTask,
    policy: str,
    score: JsonObject,
    *,
    setup: str,
    modality: str = "multimodal",
) -> tuple[SubmissionRecord, bool]:
    """Store a policy's scored entry on ``task`` (installed when missing); idempotent by the
    policy and its score."""
    install_tasks(store, [task])
    digest = hashlib.sha256(canonical_json([task.name, policy, setup, score]).encode()).hexdigest()
    record = SubmissionRecord(
        id=new_id(),
        key=f"exploration:{task.name}:{policy}:{digest}",
        task=task.name,
        setup=f"{setup}, policy {policy}",
        setup_id=None,
        algorithm=own_algorithm("ipalm/sim/exploration.py"),
        version=policy,
        modality=modality,
        baseline=policy == "random",
        source=SOURCE,
        owner=None,
        created=utc_now(),
        rejected=(),
        score=score,
        estimates=None,
    )
    return store.write_submission(record)
