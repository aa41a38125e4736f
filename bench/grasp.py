"""The grasp benchmark in simulation: success of each scorer with 1 and 3 views, and speed.

The 30 objects of ``ipalm.grasping.learned.EVALUATION_OBJECTS`` (fixed before any result was
looked at: the 17 objects of the reference probe plus 13 more that fit the stroke somewhere;
the learned scorer never trained or validated on them), ``--poses`` (10) usable seeded poses
each, from seed 0 on (a pose whose object falls off the table or keeps moving is replaced by
the next seed; seeds 100-103, where the geometric weights were calibrated, are never reached).
Each pose is evaluated with 1 and with 3 depth views by ``ipalm.grasping.evaluation``: the
same candidates ranked by random (among the collision-free candidates), geometric and learned
scores, and the union of their top 5 executed in PyBullet (approach, close, lift 20 cm,
shake). A scene with no candidate is a failure.

Printed: top-1 and any-of-top-5 success with 95 % Wilson intervals per scorer and number of
views, the scenes without a candidate, and the seconds per object pose of rendering, cloud
processing, sampling, scoring (vectorised, per scorer) and execution (per executed grasp),
with the proposing time (cloud + sampling + scoring, rendering excluded) per view.

``--gripper`` names the registry's grippers to evaluate (default the 2F-85); with several, each
gets its own table, and one summary table follows with a row per gripper and number of views:
the ceiling (some executed candidate held), top-1 and top-5 of each scorer with their Wilson
intervals, the learned scorer's lead over the geometric one, the scenes without a candidate
and the proposing time per view. The load average is printed at the start and at the end.
Each (object, gripper)'s results are appended to ``--out`` (JSON lines) as it finishes;
``--resume`` skips those already there, so an interrupted run can go on. ``--weights`` ranks
with another learned model's weights file (default the shipped ``scorer.pt``), e.g. a candidate
before it is shipped; its path is printed with the tables and stored in ``--out``'s rows
(``weights``, null for the shipped file).

    python bench/grasp.py [--objects 025_mug ...] [--poses 10] [--workers 2] [--out F]
        [--gripper robotiq_2f85 robotiq_2f140 franka_hand] [--weights scorer.pt]
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import statistics
import sys
import time
from pathlib import Path
from typing import Any

from ipalm.grasping.dataset import run_pinned
from ipalm.grasping.evaluation import (
    DEFAULT_GRIPPER,
    SCORER_NAMES,
    ObjectEvaluation,
    SceneEvaluation,
    builtin_geometry,
    evaluate_for_gripper,
    wilson_interval,
)
from ipalm.grasping.learned import EVALUATION_OBJECTS

TARGETS = (
    "learned top-1 >= 70 % (1 view), >= 85 % (3 views); learned >= geometric (+5 stretch);"
    " geometric >= random + 15; proposing <= 0.5 s per object per view (rendering excluded)"
)
GRIPPER_TARGETS = (
    "(issue 25, point 4) 2F-140: ceiling >= 80 % and learned top-1 >= 72 % from one view;"
    " 2F-85: learned top-1 >= 92 % of its ceiling; learned >= geometric + 3 points at every"
    " setting; proposing <= 0.5 s per view (rendering excluded)"
)


def _load(path: Path) -> dict[str, dict[str, Any]]:
    done: dict[str, dict[str, Any]] = {}
    if path.is_file():
        for line in path.read_text().splitlines():
            if line.strip():
                row = json.loads(line)
                done[row["request"]] = row
    return done


def _key(object_name: str, gripper: str) -> str:
    """The request key of an (object, gripper) pair: the object alone for the 2F-85, so that
    result files written before ``--gripper`` stay readable."""
    return object_name if gripper == DEFAULT_GRIPPER else f"{object_name}@{gripper}"


def _row(
    request: str, evaluation: ObjectEvaluation, gripper: str, weights: Path | None = None
) -> dict[str, Any]:
    return {
        "request": request,
        "gripper": gripper,
        "weights": None if weights is None else str(weights),
        "object": evaluation.object_name,
        "skipped": evaluation.skipped,
        "scenes": [s.to_dict() for s in evaluation.scenes],
    }


def _rate(hits: list[bool]) -> str:
    n, k = len(hits), sum(hits)
    if n == 0:
        return "-"
    low, high = wilson_interval(k, n)
    return f"{k}/{n} {100 * k / n:5.1f} % [{100 * low:4.1f}, {100 * high:4.1f}]"


def print_table(rows: list[dict[str, Any]], top_k: int) -> None:
    """The success table and the seconds per stage."""
    scenes = [SceneEvaluation(**s) for row in rows for s in row["scenes"]]
    views = sorted({s.views for s in scenes})
    objects = len(rows)
    poses = len([s for s in scenes if s.views == views[0]]) if views else 0
    replaced = sum(len(row["skipped"]) for row in rows)
    print(f"\n{objects} objects, {poses} poses ({replaced} seeds replaced: unusable poses)")
    header = f"| scorer | views | top-1 (95 % CI) | any of top-{top_k} (95 % CI) |"
    print("\n" + header)
    print("| --- | --- | --- | --- |")
    for v in views:
        these = [s for s in scenes if s.views == v]
        for name in SCORER_NAMES:
            if not any(name in s.outcomes for s in these if s.outcomes):
                continue
            top1 = [s.top1(name) for s in these]
            anyk = [s.any_of_top(name, top_k) for s in these]
            print(f"| {name} | {v} | {_rate(top1)} | {_rate(anyk)} |")
    for v in views:
        held = [any(any(o) for o in s.outcomes.values()) for s in scenes if s.views == v]
        print(
            f"\n{v} view(s), any executed grasp held (the ceiling of the candidates): {_rate(held)}"
        )
    for v in views:
        none = [s for s in scenes if s.views == v and s.candidates == 0]
        reasons: dict[str, int] = {}
        for s in none:
            key = (s.reason or "?").removeprefix("no candidate: ").split(" (")[0]
            reasons[key] = reasons.get(key, 0) + 1
        listed = "; ".join(f"{k}: {n}" for k, n in sorted(reasons.items()))
        print(f"\n{v} view(s): {len(none)} scenes without a candidate ({listed})", end="")
    print_per_object(scenes, views, top_k)
    columns = " | ".join(f"{v} view(s)" for v in views)
    print(f"\n\n| seconds (mean per object pose) | {columns} |")
    print("| --- |" + " --- |" * len(views))
    stages = ["render", "cloud", "sampling", *[f"scoring_{n}" for n in SCORER_NAMES]]
    for stage in stages:
        cells = []
        for v in views:
            values = [s.seconds[stage] for s in scenes if s.views == v and stage in s.seconds]
            cells.append(f"{statistics.fmean(values):.3f}" if values else "-")
        print(f"| {stage} | " + " | ".join(cells) + " |")
    for name in ("geometric", "learned"):
        cells = []
        for v in views:
            values = _proposing([s for s in scenes if s.views == v], name)
            if values:
                p95 = sorted(values)[int(0.95 * (len(values) - 1))]
                cells.append(f"{statistics.fmean(values):.3f} (p95 {p95:.3f})")
            else:
                cells.append("-")
        print(f"| proposing with {name}, per view | " + " | ".join(cells) + " |")
    cells = []
    for v in views:
        executed = [s for s in scenes if s.views == v and s.seconds.get("executed")]
        total = sum(s.seconds["execution"] for s in executed)
        count = sum(s.seconds["executed"] for s in executed)
        cells.append(f"{total / count:.3f} ({count:.0f} grasps)" if count else "-")
    print("| execution, per grasp | " + " | ".join(cells) + " |")
    print(f"\ntargets: {TARGETS}")


def _proposing(scenes: list[SceneEvaluation], scorer: str) -> list[float]:
    """Seconds per view of cloud + sampling + scoring with ``scorer``, one per scene."""
    return [
        (s.seconds["cloud"] + s.seconds["sampling"] + s.seconds[f"scoring_{scorer}"]) / s.views
        for s in scenes
        if f"scoring_{scorer}" in s.seconds
    ]


def print_summary(by_gripper: dict[str, list[dict[str, Any]]], top_k: int) -> None:
    """One row per gripper and number of views: the ceiling, each scorer's top-1 and
    top-``top_k`` with 95 % Wilson intervals, learned minus geometric (points), the scenes
    without a candidate and the proposing time per view with the learned scorer."""
    names = list(SCORER_NAMES)
    head = ["gripper", "views", "scenes", "ceiling"]
    for n in names:
        head += [f"{n} top-1", f"{n} top-{top_k}"]
    head += ["learned - geometric (top-1)", "no candidate", "proposing, learned, s/view"]
    print("\n| " + " | ".join(head) + " |")
    print("|" + " --- |" * len(head))
    for gripper, rows in by_gripper.items():
        scenes = [SceneEvaluation(**s) for row in rows for s in row["scenes"]]
        for v in sorted({s.views for s in scenes}):
            these = [s for s in scenes if s.views == v]
            held = [any(any(o) for o in s.outcomes.values()) for s in these]
            cells = [gripper, str(v), str(len(these)), _rate(held)]
            for n in names:
                cells += [
                    _rate([s.top1(n) for s in these]),
                    _rate([s.any_of_top(n, top_k) for s in these]),
                ]
            lead = (
                100
                * (sum(s.top1("learned") for s in these) - sum(s.top1("geometric") for s in these))
                / max(len(these), 1)
            )
            times = _proposing(these, "learned")
            p95 = sorted(times)[int(0.95 * (len(times) - 1))] if times else float("nan")
            mean = statistics.fmean(times) if times else float("nan")
            cells += [
                f"{lead:+.1f}",
                str(sum(s.candidates == 0 for s in these)),
                f"{mean:.2f} (p95 {p95:.2f})",
            ]
            print("| " + " | ".join(cells) + " |")
    print(f"\ntargets: {GRIPPER_TARGETS}")


def _load_average() -> str:
    one, five, fifteen = os.getloadavg()
    return f"{one:.2f}, {five:.2f}, {fifteen:.2f}"


def print_per_object(scenes: list[SceneEvaluation], views: list[int], top_k: int) -> None:
    """Learned top-1 and any-of-top-k per object and number of views, with the scenes that
    had candidates."""
    print(
        "\n\n| object | "
        + " | ".join(f"{v} view(s): learned top-1 / top-{top_k} / with candidates" for v in views)
        + " |"
    )
    print("| --- |" + " --- |" * len(views))
    for name in dict.fromkeys(s.object_name for s in scenes):
        cells = []
        for v in views:
            these = [s for s in scenes if s.object_name == name and s.views == v]
            top1 = sum(s.top1("learned") for s in these)
            anyk = sum(s.any_of_top("learned", top_k) for s in these)
            found = sum(s.candidates > 0 for s in these)
            cells.append(f"{top1} / {anyk} / {found} of {len(these)}")
        print(f"| {name} | " + " | ".join(cells) + " |")


def main(argv: list[str] | None = None) -> int:
    """Run (or resume) the benchmark and print its table."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--objects", nargs="+", default=list(EVALUATION_OBJECTS))
    parser.add_argument("--poses", type=int, default=10)
    parser.add_argument("--views", type=int, nargs="+", default=[1, 3])
    parser.add_argument("--top-k", type=int, default=5)
    parser.add_argument("--first-seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=2, help="processes, one CPU each")
    parser.add_argument("--out", type=Path, default=Path("bench-results/grasp.jsonl"))
    parser.add_argument("--resume", action="store_true", help="skip objects already in --out")
    parser.add_argument("--table-only", action="store_true", help="print --out's table only")
    parser.add_argument(
        "--gripper", nargs="+", default=[DEFAULT_GRIPPER], help="registered grippers to evaluate"
    )
    parser.add_argument(
        "--weights",
        type=Path,
        default=None,
        help="the learned scorer's weights file (default: the shipped scorer.pt)",
    )
    args = parser.parse_args(argv)
    if args.weights is not None and not args.weights.is_file():
        parser.error(f"--weights {args.weights}: no such file")
    for name in args.gripper:
        builtin_geometry(name)  # an unknown name fails before any work

    args.out.parent.mkdir(parents=True, exist_ok=True)
    done = _load(args.out) if (args.resume or args.table_only) else {}
    if not args.resume and not args.table_only:
        args.out.write_text("")
    # object by object, every gripper in turn: an interrupted run has all grippers on the same
    # objects so far (--resume goes on)
    jobs = [(o, g) for o in args.objects for g in args.gripper]
    todo = [job for job in jobs if _key(*job) not in done]
    t0 = time.perf_counter()
    print(f"load average at the start: {_load_average()}", file=sys.stderr, flush=True)
    if not args.table_only and todo:
        evaluate = functools.partial(
            evaluate_for_gripper,
            poses=args.poses,
            views=tuple(args.views),
            first_seed=args.first_seed,
            top_k=args.top_k,
            weights=args.weights,
        )

        def collect(job: tuple[Any, ...], evaluation: ObjectEvaluation) -> None:
            row = _row(_key(*job), evaluation, job[1], args.weights)
            done[_key(*job)] = row
            with args.out.open("a") as fh:
                fh.write(json.dumps(row) + "\n")
            held = sum(s.top1("learned") for s in evaluation.scenes)
            print(
                f"[{len(done)}/{len(jobs)}] {evaluation.object_name} ({job[1]}):"
                f" learned top-1 {held}/{len(evaluation.scenes)}"
                f" ({time.perf_counter() - t0:.0f} s elapsed)",
                file=sys.stderr,
                flush=True,
            )

        run_pinned(evaluate, todo, args.workers, collect)
    weights = "the shipped scorer.pt" if args.weights is None else str(args.weights)
    print(f"learned scorer: {weights}")
    by_gripper: dict[str, list[dict[str, Any]]] = {}
    for gripper in args.gripper:
        rows = [done[_key(o, gripper)] for o in args.objects if _key(o, gripper) in done]
        by_gripper[gripper] = rows
        if len(args.gripper) > 1 or gripper != DEFAULT_GRIPPER:
            print(f"\n## {gripper} ({builtin_geometry(gripper).stroke * 1000:.0f} mm stroke)")
        print_table(rows, args.top_k)
    if len(args.gripper) > 1:
        print("\n## per gripper")
        print_summary(by_gripper, args.top_k)
    if todo and not args.table_only:
        print(
            f"wall time {time.perf_counter() - t0:.0f} s with {args.workers} workers;"
            f" load average at the end: {_load_average()}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
