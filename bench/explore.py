"""The exploration policies of ``ipalm explore run`` (eig, random, fixed) on simulated YCB objects.

Each (object, seed, policy) run explores a fresh instance of the object for ``material,mass``
with a budget of 6 actions in the simulated lab, through a real server over a fresh SQLite store
(the reference data; the lab's sensors calibrated once on 3 objects). After each step k = 1..6:
the log loss of the material belief at the true (simulated) material and the CRPS of the mass
belief, means over the runs with 95 % bootstrap intervals; the steps to put >= 0.9 on the true
material (budget + 1 when never). Targets (issue 24): EIG's log loss after 2 actions <= 0.7 x
random's; EIG's steps to 0.9 <= 60 % of random's. The three entries are stored on the benchmark
task of kind ``exploration`` (``sim-exploration-material-mass``), shown in the explorer.

    PYTHONPATH=. python bench/explore.py [--objects 20] [--seeds 5] [--budget 6] [--out DIR]

The policies of one (object, seed) run one after the other, in an order rotated from one
object to the next: what a run uploads moves the global priors the next run starts from (an
instance of no category starts from every instance's material labels, the classifier outputs of
earlier runs among them), so each policy goes first equally often.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from ipalm.benchmark.exploration import (
    RunScore,
    exploration_task,
    score_run,
    submit_policy,
    summarise_policy,
)
from ipalm.client import Client
from ipalm.demo import build_models, local_server
from ipalm.graph.model import MaterialRecord
from ipalm.graph.registry import open_store
from ipalm.ingest.uploader import Uploader
from ipalm.priors.lookup import material_kinds
from ipalm.sim.exploration import POLICIES, explore, quiet
from ipalm.sim.lab import _canonical_material, simulated_material

GOAL = ("material", "mass")
#: The candidate objects, in order: the YCB-Video objects, then others the lab knows the
#: material of (an object of no simulated material, or unknown mass, is passed over).
CANDIDATES = (
    "002", "003", "004", "005", "006", "007", "008", "009", "010", "011", "019", "021",
    "024", "025", "035", "036", "040", "061", "012", "013", "014", "026", "056", "077",
)  # fmt: skip


def pick_objects(count: int) -> list[tuple[str, str]]:
    """The first ``count`` candidates with a simulated material and a known mass, as (model
    name, canonical material)."""
    from ipalm.sim.assets import ModelError, load_model, resolve_name

    out: list[tuple[str, str]] = []
    for ycb in CANDIDATES:
        if len(out) == count:
            break
        name = resolve_name(ycb)
        try:
            with quiet():
                model = load_model(name)
        except ModelError:
            continue
        material = _canonical_material(simulated_material(model))
        if material and model.mass_known:
            out.append((name, material))
    return out


def _fmt(value: float | None, ci: list[float] | None = None, digits: int = 3) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    text = f"{value:.{digits}f}"
    return text + (f" [{ci[0]:.{digits}f}, {ci[1]:.{digits}f}]" if ci else "")


def print_table(summaries: dict[str, dict[str, Any]], budget: int) -> None:
    """Per policy and k: log loss and CRPS with intervals; steps to 0.9."""
    print(
        f"\n{'policy':8} {'k':>2}  {'log loss at true material [95 % CI]':38}"
        " CRPS mass, kg [95 % CI]"
    )
    for policy, s in summaries.items():
        for row in s["by_step"]:
            if row["k"] == 0:
                continue
            print(
                f"{policy:8} {row['k']:>2}  {_fmt(row['log_loss'], row['log_loss_ci']):38}"
                f" {_fmt(row['crps_mass'], row['crps_mass_ci'], 4)}"
            )
    print(f"\n{'policy':8} steps to p(true material) >= 0.9 [95 % CI]   reached within {budget}")
    for policy, s in summaries.items():
        print(
            f"{policy:8} {_fmt(s['steps_to_0_9'], s['ci']['steps_to_0_9'], 2):42}"
            f" {_fmt(s['reached_0_9'], None, 2)}"
        )


def print_targets(summaries: dict[str, dict[str, Any]]) -> None:
    """The issue's two targets, met or not, with the numbers."""
    eig, rnd = summaries.get("eig"), summaries.get("random")
    if not eig or not rnd:
        print("targets: need both the eig and random policies")
        return
    ll_e, ll_r = eig["log_loss_2"], rnd["log_loss_2"]
    if ll_e is not None and ll_r:
        ok = ll_e <= 0.7 * ll_r
        print(
            f"target: EIG log loss after 2 <= 0.7 x random's: {ll_e:.3f} vs 0.7 x {ll_r:.3f}"
            f" = {0.7 * ll_r:.3f} (ratio {ll_e / ll_r:.2f}): {'met' if ok else 'NOT met'}"
        )
    st_e, st_r = eig["steps_to_0_9"], rnd["steps_to_0_9"]
    if st_e is not None and st_r:
        ok = st_e <= 0.6 * st_r
        print(
            f"target: EIG steps to 0.9 <= 60 % of random's: {st_e:.2f} vs 0.6 x {st_r:.2f}"
            f" = {0.6 * st_r:.2f} (ratio {st_e / st_r:.2f}; censored at budget + 1):"
            f" {'met' if ok else 'NOT met'}"
        )


def main() -> None:
    """Run the policies, print the table and the targets, store the entries."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--objects", type=int, default=20, help="how many objects (default 20)")
    parser.add_argument("--seeds", type=int, default=5, help="seeds per object (default 5)")
    parser.add_argument("--budget", type=int, default=6)
    parser.add_argument("--policies", default=",".join(POLICIES))
    parser.add_argument("--out", type=Path, help="work folder (default: a temporary one)")
    args = parser.parse_args()
    policies = [p for p in args.policies.split(",") if p]
    work = args.out or Path(tempfile.mkdtemp(prefix="ipalm-explore-bench-"))
    work.mkdir(parents=True, exist_ok=True)
    url, files = f"sqlite:///{(work / 'ipalm.db').resolve()}", work / "files"
    started = time.perf_counter()
    objects = pick_objects(args.objects)
    build_models([name for name, _ in objects], lambda line: print(line, file=sys.stderr))
    print(
        f"explore bench: {len(objects)} objects x {args.seeds} seeds x {len(policies)} policies"
        f" ({', '.join(policies)}), goal {','.join(GOAL)}, budget {args.budget}; store {url}"
    )
    print("objects: " + ", ".join(f"{n} ({m})" for n, m in objects))
    scores: dict[str, list[RunScore]] = {p: [] for p in policies}
    seconds: dict[str, float] = dict.fromkeys(policies, 0.0)
    with (
        local_server(url, files) as (base, token),
        Client(base, token, max_age=0.0) as client,
        Uploader(base, token, work / "uploaded.jsonl") as uploader,
    ):
        materials = client.query("{ materials { name parent { name } } }")["materials"]
        records = [
            MaterialRecord(m["name"], (m["parent"] or {}).get("name"), None) for m in materials
        ]
        kinds = {m.name: material_kinds(records, m.name) for m in records}
        for seed in range(args.seeds):
            for i, (name, material) in enumerate(objects):
                line = []
                # Rotated from one object to the next: what one run uploads moves the global
                # priors the next run starts from, so each policy goes first equally often.
                turn = (i + seed) % len(policies)
                for policy in policies[turn:] + policies[:turn]:
                    t0 = time.perf_counter()
                    run = explore(
                        client,
                        uploader,
                        name,
                        GOAL,
                        budget=args.budget,
                        policy=policy,
                        seed=seed,
                        work_dir=work / "runs",
                        echo=lambda _: None,
                    )
                    seconds[policy] += time.perf_counter() - t0
                    s = score_run(run, kinds=kinds)
                    scores[policy].append(s)
                    actions = "".join(st.action[0] if not st.failed else "x" for st in run.steps)
                    ll2 = s.log_loss[min(2, len(s.log_loss) - 1)]
                    line.append(f"{policy} {actions} ll2 {ll2:.2f}")
                print(f"seed {seed} {name} ({material}): " + "; ".join(line), flush=True)
    summaries = {p: summarise_policy(scores[p], args.budget) for p in policies}
    print_table(summaries, args.budget)
    print()
    print_targets(summaries)
    runs = sum(len(v) for v in scores.values())
    total = time.perf_counter() - started
    print(
        f"\n{runs} runs in {total:.0f} s ("
        + ", ".join(f"{p} {seconds[p] / max(len(scores[p]), 1):.1f} s/run" for p in policies)
        + ")"
    )
    store = open_store(url, str(files))
    try:
        task = exploration_task(dict(objects))
        for policy in policies:
            record, created = submit_policy(
                store, task, policy, summaries[policy], setup="ipalm simulated lab"
            )
            print(f"entry {policy}: {record.id} ({'stored' if created else 'already stored'})")
    finally:
        store.close()
    (work / "explore-bench.json").write_text(json.dumps(summaries, indent=1), "utf-8")
    print(
        f"leaderboard: /benchmark/{task.name} of `ipalm serve --store {url}`;"
        f" json {work}/explore-bench.json"
    )
    print("legend: actions w weigh, s squeeze, l look, m measure_size, x failed")


if __name__ == "__main__":
    main()
