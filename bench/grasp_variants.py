"""Choose between learned-scorer variants on held-out TRAINING objects (never the benchmark's).

The protocol of docs/grasping.md ("How the variants were chosen"): for each split seed s
(``--splits``, default 0 1 2), ``learned.split_by_object(DEFAULT_TRAINING_OBJECTS, 0.2, s)``
holds out 7 training objects; every variant trained on split s (``--variant
NAME=WEIGHTS[:GEOMETRIC_WEIGHT]``, ``{split}`` in WEIGHTS replaced by s) ranks the **full**
candidate set of each held-out object in its first ``--poses`` (5) usable poses from scene
seed 0, one view, for each ``--gripper``, alongside the geometric scorer; the union of every
ranking's top-1 is executed once per scene (``evaluation.evaluate_object`` with
``extra_scorers``). Printed: top-1 held per ranking and gripper, summed over the splits.
Evaluation objects are refused.

    python bench/grasp_variants.py --variant base=base-{split}.pt:2.0 \\
        --variant mined=mined-{split}.pt:2.0 --out variants.jsonl [--workers 2]
"""

from __future__ import annotations

import argparse
import functools
import json
import sys
import time
from pathlib import Path
from typing import Any

from ipalm.grasping.dataset import run_pinned
from ipalm.grasping.learned import (
    DEFAULT_TRAINING_OBJECTS,
    is_evaluation_object,
    split_by_object,
)

GRIPPERS = ("robotiq_2f85", "robotiq_2f140", "franka_hand")


def parse_variant(text: str) -> tuple[str, str, float | None]:
    """``NAME=WEIGHTS[:W]`` -> (name, weights path pattern, geometric weight or None: the
    file's own)."""
    name, sep, rest = text.partition("=")
    if not sep or not name or not rest:
        raise argparse.ArgumentTypeError(f"expected NAME=WEIGHTS[:W], got {text!r}")
    path, colon, weight = rest.rpartition(":")
    if colon and weight.replace(".", "", 1).isdigit():
        return name, path, float(weight)
    return name, rest, None


def evaluate_job(
    object_name: str,
    gripper: str,
    split: int,
    variants: tuple[tuple[str, str, float | None], ...],
    poses: int,
) -> list[dict[str, Any]]:
    """One (held-out object, gripper, split): each usable pose's top-1 outcome per ranking."""
    from ipalm.grasping.evaluation import evaluate_object
    from ipalm.grasping.learned import LearnedScorer

    scorers = {
        name: LearnedScorer(weights_path=path.format(split=split), geometric_weight=w)
        for name, path, w in variants
    }
    result = evaluate_object(
        object_name,
        poses,
        views=(1,),
        top_k=1,
        scorers=("geometric",),
        gripper=gripper,
        extra_scorers=scorers,
    )
    return [
        {
            "object": s.object_name,
            "gripper": gripper,
            "split": split,
            "scene_seed": s.scene_seed,
            "candidates": s.candidates,
            "reason": s.reason,
            "top1": {name: s.top1(name) for name in ("geometric", *scorers)},
        }
        for s in result.scenes
    ]


def table(rows: list[dict[str, Any]], rankers: list[str], grippers: list[str]) -> str:
    """Top-1 held per ranking (rows) and gripper (columns), with the total."""
    head = ["ranking", *grippers, f"all {len(rows)}"]
    lines = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    for r in rankers:
        per = [sum(1 for x in rows if x["gripper"] == g and x["top1"][r]) for g in grippers]
        lines.append(f"| {r} | " + " | ".join(str(v) for v in per) + f" | {sum(per)} |")
    n = {g: sum(1 for x in rows if x["gripper"] == g) for g in grippers}
    lines.append("scenes per gripper: " + ", ".join(f"{g} {n[g]}" for g in grippers))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Run the held-out comparison and print its table; returns the exit status."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--variant", type=parse_variant, action="append", required=True)
    ap.add_argument("--splits", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--poses", type=int, default=5)
    ap.add_argument("--gripper", nargs="+", default=list(GRIPPERS))
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", required=True, help="JSON lines, one per scene")
    args = ap.parse_args(argv)
    variants = tuple(args.variant)
    jobs: list[tuple[str, str, int]] = []
    for split in args.splits:
        _, held_out = split_by_object(list(DEFAULT_TRAINING_OBJECTS), 0.2, split)
        for name in held_out:
            if is_evaluation_object(name):
                raise SystemExit(f"{name} is an evaluation object")
            jobs.extend((name, g, split) for g in args.gripper)
    rows: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    out = Path(args.out)
    with out.open("w") as fh:

        def collect(job: tuple[Any, ...], result: list[dict[str, Any]]) -> None:
            rows.extend(result)
            for r in result:
                fh.write(json.dumps(r) + "\n")
            fh.flush()
            print(
                f"[{len(rows)} scenes] {job[0]} {job[1]} split {job[2]}"
                f" ({time.perf_counter() - t0:.0f} s)",
                file=sys.stderr,
                flush=True,
            )

        run_pinned(
            functools.partial(evaluate_job, variants=variants, poses=args.poses),
            jobs,
            args.workers,
            collect,
        )
    rankers = ["geometric", *(v[0] for v in variants)]
    print(table(rows, rankers, list(args.gripper)))
    for split in args.splits:
        part = [r for r in rows if r["split"] == split]
        print(f"split {split}:\n{table(part, rankers, list(args.gripper))}")
    print(f"{time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
