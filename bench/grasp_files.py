"""Seconds per ``proposeGrasps`` request from a lab's files, per registered gripper.

Renders ``--scenes`` seeded scenes (a YCB object on the table, one D435-like view 0.6 m away at
50 degrees), writes each as a lab would (depth ``.npy`` in metres and 16-bit PNG in mm, the
object's mask PNG, intrinsics and pose JSON), then times ``labproposals.propose_from_files``
on the files (reading and checking them, the cloud, sampling, learned scoring; rendering
excluded) for every gripper of a fresh store's registry. Printed per gripper: the median and
the largest seconds per request, the median candidates, and how many scenes had none.

    python bench/grasp_files.py [--scenes 5] [--objects 005 025_mug ...] [--scorer learned]
"""

from __future__ import annotations

import argparse
import io
import json
import math
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def _png(array: np.ndarray) -> bytes:
    from PIL import Image

    out = io.BytesIO()
    Image.fromarray(array).save(out, format="PNG")
    return out.getvalue()


def _npy(array: np.ndarray) -> bytes:
    out = io.BytesIO()
    np.save(out, array, allow_pickle=False)
    return out.getvalue()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=5)
    parser.add_argument("--objects", nargs="*", default=["005", "025_mug", "006", "019", "035"])
    parser.add_argument("--scorer", default="learned")
    args = parser.parse_args()

    from ipalm.graph import open_store
    from ipalm.grasping.labproposals import LabInput, propose_from_files
    from ipalm.sim.assets import load_model
    from ipalm.sim.camera import Camera, CameraPose, DepthNoise
    from ipalm.sim.scene import Scene

    folder = Path(tempfile.mkdtemp(prefix="ipalm-bench-files-"))
    store = open_store(f"sqlite:///{folder}/b.db", str(folder / "files"))
    store.setup()
    labs = []
    for i in range(args.scenes):
        model = load_model(args.objects[i % len(args.objects)])
        with Scene(i) as scene:
            scene.add_table()
            body = scene.drop(model, random_orientation=False, random_yaw=True)
            scene.settle()
            target = scene.center_of_mass(body)
            frame = Camera(noise=DepthNoise(scene.rng)).render(
                scene, CameraPose.on_sphere(tuple(target.tolist()), 0.6, 0.3 * i, math.radians(50))
            )
        k = frame.intrinsics
        labs.append(
            (
                model.name,
                LabInput(
                    depth=_npy(np.asarray(frame.depth_m, dtype=np.float32)),
                    intrinsics=json.dumps(
                        {
                            "fx": k.fx,
                            "fy": k.fy,
                            "cx": k.cx,
                            "cy": k.cy,
                            "width": k.width,
                            "height": k.height,
                        }
                    ),
                    mask=_png((frame.segmentation == body).astype(np.uint8) * 255),
                    camera_pose=json.dumps(
                        {"world_from_camera": np.asarray(frame.world_from_camera).tolist()}
                    ),
                ),
            )
        )
    # warm-up: torch, Open3D and the learned weights load once per process
    propose_from_files(store, labs[0][1], gripper="robotiq_2f85", scorer=args.scorer)
    print(f"{len(labs)} scenes ({', '.join(sorted({n for n, _ in labs}))}), scorer {args.scorer}")
    print(f"{'gripper':<16} {'median s':>9} {'max s':>7} {'candidates':>11} {'none':>5}")
    for g in store.grippers():
        seconds, counts, none = [], [], 0
        for _, lab in labs:
            t = time.perf_counter()
            answer = propose_from_files(store, lab, gripper=g.name, scorer=args.scorer)
            seconds.append(time.perf_counter() - t)
            counts.append(answer.candidates)
            none += answer.candidates == 0
        print(
            f"{g.name:<16} {statistics.median(seconds):>9.2f} {max(seconds):>7.2f}"
            f" {statistics.median(counts):>11.0f} {none:>5}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
