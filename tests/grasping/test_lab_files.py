"""Proposals from a lab's files: a rendered scene saved as depth, mask, intrinsics and pose
files gives, through ``proposeGrasps`` and through ``ipalm grasp propose --depth``, the same
candidates and ranking as the internal pipeline on the same frame (same seed); every bad file
is a BAD_USER_INPUT naming it."""

from __future__ import annotations

import io
import json
import math
import subprocess
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from ipalm.grasping import o3d as o3d_loader

o3d_loader.preload_libusb()
pytest.importorskip("open3d")
pytest.importorskip("pybullet")

from PIL import Image  # noqa: E402

from ipalm.graph import open_store  # noqa: E402
from ipalm.graph.grippers import builtin_grippers  # noqa: E402
from ipalm.graph.store import GraphStore  # noqa: E402
from ipalm.grasping import ObjectProperties, SamplerConfig, propose  # noqa: E402
from ipalm.grasping.candidates import GripperGeometry  # noqa: E402
from ipalm.grasping.cloud import CloudConfig  # noqa: E402
from ipalm.grasping.labfiles import LabFrame, parse_intrinsics  # noqa: E402
from ipalm.grasping.labproposals import mask_target  # noqa: E402
from ipalm.grasping.learned import LearnedScorer  # noqa: E402
from ipalm.schema.ids import to_global_id  # noqa: E402
from ipalm.sim.camera import Camera, CameraPose, DepthNoise, Frame  # noqa: E402
from ipalm.sim.scene import Scene  # noqa: E402
from tests.api_client import Api  # noqa: E402
from tests.grasping.test_proposals import add_sphere  # noqa: E402
from tests.schema.test_api import make_api  # noqa: E402
from tests.sim_shapes import add_box  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
SPECS = {g.name: g for g in builtin_grippers()}

PROPOSE = """mutation($gripper: String!, $depth: Upload, $intrinsics: JSONObject, $mask: Upload,
  $bbox: [Float!], $pose: JSONObject, $cloud: Upload, $object: ID) {
  proposeGrasps(gripper: $gripper, depth: $depth, intrinsics: $intrinsics, mask: $mask,
    bbox: $bbox, cameraPose: $pose, pointCloud: $cloud, objectInstance: $object) {
    gripper scorer seed candidates gripForce assumedProperties reason warnings
    proposals { rank score width opening
      camera { position quaternion approach closing } world { position quaternion approach } }
    stored { id gripper score width }
  } }"""


def png(array: np.ndarray) -> bytes:
    out = io.BytesIO()
    Image.fromarray(array).save(out, format="PNG")
    return out.getvalue()


def npy(array: np.ndarray) -> bytes:
    out = io.BytesIO()
    np.save(out, array, allow_pickle=False)
    return out.getvalue()


@dataclass
class Saved:
    """A rendered frame and its files, as a lab would write them."""

    frame: Frame
    mask: np.ndarray
    folder: Path
    intrinsics: dict[str, Any]
    pose: dict[str, Any]

    def file(self, name: str) -> bytes:
        return (self.folder / name).read_bytes()


def render_and_save(
    folder: Path, half: tuple[float, float, float], seed: int, sphere: float | None = None
) -> Saved:
    """A box of half-extents ``half`` (or a sphere of radius ``sphere``) on the table, one
    noisy view, saved as a lab's files."""
    with Scene(seed, renderer="tiny") as scene:
        scene.add_table()
        if sphere is not None:
            body = add_sphere(scene, sphere, mass=0.2)
        else:
            body = add_box(scene, half, float(scene.rng.uniform(0.0, math.pi)))
        camera = Camera(noise=DepthNoise(scene.rng))
        frame = camera.render(
            scene,
            CameraPose.on_sphere(
                tuple(scene.center_of_mass(body).tolist()), 0.6, 0.7, math.radians(50)
            ),
        )
    mask = frame.segmentation == body
    k = frame.intrinsics
    intrinsics = {
        "fx": k.fx,
        "fy": k.fy,
        "cx": k.cx,
        "cy": k.cy,
        "width": k.width,
        "height": k.height,
        "depth_scale": 0.001,
    }
    pose = {"world_from_camera": np.asarray(frame.world_from_camera).tolist()}
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "depth.npy").write_bytes(npy(np.asarray(frame.depth_m, dtype=np.float32)))
    (folder / "depth.png").write_bytes(png(frame.depth_mm_uint16()))
    (folder / "mask.png").write_bytes(png(mask.astype(np.uint8) * 255))
    (folder / "intrinsics.json").write_text(json.dumps(intrinsics))
    (folder / "pose.json").write_text(json.dumps(pose))
    return Saved(frame, mask, folder, intrinsics, pose)


@pytest.fixture(scope="module")
def saved(tmp_path_factory: pytest.TempPathFactory) -> Saved:
    return render_and_save(tmp_path_factory.mktemp("lab"), (0.025, 0.04, 0.05), 5)


@pytest.fixture
def api(bare_store: GraphStore) -> Iterator[Api]:
    yield from make_api(bare_store)


def internal(frame: Any, mask: np.ndarray, seed: int = 0) -> Any:
    """The internal pipeline on the same frame: ``scoring.propose`` with the 2F-85 of the
    registry, its pads' friction, the default mass, the learned scorer, the given seed."""
    spec = SPECS["robotiq_2f85"]
    return propose(
        frame,
        properties=ObjectProperties(friction=spec.pad_friction, source="default"),
        scorer=LearnedScorer(),
        cloud_config=CloudConfig(seed=seed),
        sampler_config=SamplerConfig(gripper=GripperGeometry.from_spec(spec), seed=seed),
        target=mask_target(frame, mask),
    )


def assert_same(result: Any, proposals: list[dict[str, Any]], keep: int = 20) -> None:
    """The answer's world-frame poses, scores and order are the internal pipeline's."""
    ranked = result.candidates
    assert len(proposals) == min(keep, len(ranked)) > 0
    for i, p in enumerate(proposals):
        c = ranked[i]
        assert p["rank"] == i
        assert p["score"] == pytest.approx(c.score, abs=1e-9)
        assert p["opening"] == pytest.approx(c.opening, abs=1e-12)
        assert p["world"]["position"] == pytest.approx(list(c.position), abs=1e-9)
        assert p["world"]["approach"] == pytest.approx(list(c.approach), abs=1e-9)
        q = np.asarray(c.orientation)
        q = -q if q[3] < 0 else q
        assert p["world"]["quaternion"] == pytest.approx(list(q), abs=1e-7)
        # the camera frame is the world pose seen from the camera
        cam = np.linalg.inv(np.asarray(result.cloud.views[0].world_from_camera))
        expected = cam[:3, :3] @ np.asarray(c.position) + cam[:3, 3]
        assert p["camera"]["position"] == pytest.approx(list(expected), abs=1e-9)


# -- point 3 of the issue: the same answer through both paths -------------------------------


def test_the_api_and_the_cli_give_the_internal_pipelines_answer(
    saved: Saved, api: Api, tmp_path: Path
) -> None:
    reference = internal(saved.frame, saved.mask)
    assert len(reference.candidates) > 3
    variables = {
        "gripper": "robotiq_2f85",
        "depth": None,
        "mask": None,
        "intrinsics": saved.intrinsics,
        "pose": saved.pose,
    }
    files = {
        "variables.depth": ("depth.npy", saved.file("depth.npy")),
        "variables.mask": ("mask.png", saved.file("mask.png")),
    }
    answer = api.gql(PROPOSE, variables, None, files)["proposeGrasps"]
    assert answer["reason"] is None and answer["candidates"] == len(reference.candidates)
    assert answer["gripForce"] == pytest.approx(reference.grip_force)
    assert answer["stored"] == []
    assert_same(reference, answer["proposals"])

    store_url = f"sqlite:///{tmp_path}/cli.db"
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "ipalm",
            "grasp",
            "propose",
            "--depth",
            str(saved.folder / "depth.npy"),
            "--intrinsics",
            str(saved.folder / "intrinsics.json"),
            "--mask",
            str(saved.folder / "mask.png"),
            "--camera-pose",
            str(saved.folder / "pose.json"),
            "--gripper",
            "robotiq_2f85",
            "--store",
            store_url,
            "--files",
            str(tmp_path / "files"),
        ],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=300,
    )
    assert run.returncode == 0, run.stderr
    printed = json.loads(run.stdout)
    assert printed["candidates"] == len(reference.candidates)
    assert_same(reference, printed["proposals"])
    # the API and the CLI agree with each other field by field
    for a, b in zip(answer["proposals"], printed["proposals"], strict=True):
        assert a["camera"]["quaternion"] == pytest.approx(b["camera"]["quaternion"], abs=1e-12)


def test_a_png_depth_in_millimetres_is_the_rounded_frame(saved: Saved, api: Api) -> None:
    k = parse_intrinsics(saved.intrinsics)
    mm = saved.frame.depth_mm_uint16()
    depth = (mm.astype(np.float64) * 0.001).astype(np.float32)
    depth[mm == 0] = np.nan
    rounded = LabFrame(depth, k, np.asarray(saved.frame.world_from_camera))
    reference = internal(rounded, saved.mask)
    variables: dict[str, Any] = {"gripper": "robotiq_2f85", "depth": None, "mask": None}
    variables |= {"intrinsics": saved.intrinsics, "pose": saved.pose}
    files = {
        "variables.depth": ("depth.png", saved.file("depth.png")),
        "variables.mask": ("mask.png", saved.file("mask.png")),
    }
    answer = api.gql(PROPOSE, variables, None, files)["proposeGrasps"]
    assert_same(reference, answer["proposals"])


def test_without_a_pose_the_table_gives_the_frame_and_a_box_the_object(
    saved: Saved, api: Api
) -> None:
    rows, cols = np.nonzero(saved.mask)
    box = [cols.min() - 3.0, rows.min() - 3.0, cols.max() + 4.0, rows.max() + 4.0]
    variables: dict[str, Any] = {"gripper": "robotiq_2f85", "depth": None}
    variables |= {"intrinsics": saved.intrinsics, "bbox": box}
    files = {"variables.depth": ("depth.npy", saved.file("depth.npy"))}
    answer = api.gql(PROPOSE, variables, None, files)["proposeGrasps"]
    assert answer["reason"] is None and answer["warnings"] == []
    best = answer["proposals"][0]
    assert best["world"] is None
    # the best grasp is on the box: its TCP, seen from the camera, is near the mask's centre
    target = mask_target(saved.frame, saved.mask)
    cam = np.linalg.inv(np.asarray(saved.frame.world_from_camera))
    in_camera = cam[:3, :3] @ target + cam[:3, 3]
    assert np.linalg.norm(np.asarray(best["camera"]["position"]) - in_camera) < 0.06
    # the table was found without a pose: no grasp approaches from below it (world down, seen
    # from the camera; side grasps are horizontal to within the estimate's tilt), and some
    # come from above
    down = cam[:3, :3] @ np.array([0.0, 0.0, -1.0])
    along_down = [float(np.dot(p["camera"]["approach"], down)) for p in answer["proposals"]]
    assert min(along_down) > -0.05
    assert max(along_down) > 0.25


def test_an_object_instance_sets_the_force_and_stores_the_proposals(saved: Saved, api: Api) -> None:
    token = api.user("alice")
    record, _, _ = api.store.upsert_object_instance(
        {"dataset": "lab", "dataset_id": "box-1", "common_name": "a box"}, "alice"
    )
    oid = record.id

    variables = {
        "gripper": "franka_hand",
        "depth": None,
        "mask": None,
        "intrinsics": saved.intrinsics,
        "pose": saved.pose,
        "object": to_global_id("ObjectInstance", oid),
    }
    files = {
        "variables.depth": ("depth.npy", saved.file("depth.npy")),
        "variables.mask": ("mask.png", saved.file("mask.png")),
    }
    assert api.error(PROPOSE, variables, None, files)["extensions"]["code"] == "UNAUTHENTICATED"
    answer = api.gql(PROPOSE, variables, token, files)["proposeGrasps"]
    assert answer["gripper"] == "franka_hand"
    assert len(answer["stored"]) == len(answer["proposals"]) > 0
    assert {s["gripper"] for s in answer["stored"]} == {"franka_hand"}
    assert answer["gripForce"] <= 70.0
    page = api.store.grasp_proposals(oid, "franka_hand", first=100)
    assert len(page.items) == len(answer["stored"])


# -- bad input: each a BAD_USER_INPUT naming the problem -----------------------------------


def bad(
    api: Api, saved: Saved, path: str, words: str, files: dict[str, bytes], **changes: Any
) -> None:
    variables: dict[str, Any] = {
        "gripper": "robotiq_2f85",
        "intrinsics": saved.intrinsics,
        "pose": saved.pose,
        **{name: None for name in files},
        **changes,
    }
    parts = {f"variables.{name}": (name, data) for name, data in files.items()}
    before = api.store.digest()
    error = api.error(PROPOSE, variables, None, parts)
    assert error["extensions"]["code"] == "BAD_USER_INPUT", error
    fields = error["extensions"]["fields"]
    assert any(f["path"] == path and words in f["message"] for f in fields), fields
    assert api.store.digest() == before


def test_proposals_beyond_the_concurrency_limit_are_refused_until_one_ends(
    saved: Saved, api: Api
) -> None:
    from ipalm.schema.grasps import MAX_CONCURRENT_PROPOSALS, PROPOSING

    variables = {"gripper": "robotiq_3f", "intrinsics": saved.intrinsics, "depth": None}
    files = {"variables.depth": ("depth", saved.file("depth.npy"))}
    for _ in range(MAX_CONCURRENT_PROPOSALS):  # as if that many were being computed
        assert PROPOSING.acquire(blocking=False)
    try:
        busy = api.error(PROPOSE, variables, None, files)
        assert busy["extensions"]["code"] == "RATE_LIMITED", busy
        assert busy["extensions"]["retryAfter"] > 0
    finally:
        for _ in range(MAX_CONCURRENT_PROPOSALS):
            PROPOSING.release()
    # free again: the request is computed (and its unknown gripper named)
    error = api.error(PROPOSE, variables, None, files)
    assert error["extensions"]["code"] == "BAD_USER_INPUT", error


def test_a_depth_that_is_not_an_image_or_array(saved: Saved, api: Api) -> None:
    bad(api, saved, "depth", "neither a PNG image nor a .npy", {"depth": b"just some text"})
    bad(api, saved, "depth", "not a readable PNG", {"depth": b"\x89PNG\r\n\x1a\n broken"})


def test_a_depth_of_the_wrong_dtype(saved: Saved, api: Api) -> None:
    eight_bit = png((saved.frame.depth_mm_uint16() // 8).astype(np.uint8))
    bad(api, saved, "depth", "16-bit", {"depth": eight_bit})
    ints = npy(saved.frame.depth_mm_uint16().astype(np.int32))
    bad(api, saved, "depth", "float metres", {"depth": ints})


def test_no_valid_pixel_inside_the_mask(saved: Saved, api: Api) -> None:
    depth = np.asarray(saved.frame.depth_m, dtype=np.float32).copy()
    depth[saved.mask] = np.nan
    files = {"depth": npy(depth), "mask": saved.file("mask.png")}
    bad(api, saved, "mask", "no valid depth pixel inside the mask", files)


def test_intrinsics_that_do_not_match_the_image(saved: Saved, api: Api) -> None:
    wrong = {**saved.intrinsics, "width": saved.intrinsics["width"] // 2}
    files = {"depth": saved.file("depth.npy")}
    bad(api, saved, "depth", "the intrinsics say", files, intrinsics=wrong)
    bad(api, saved, "intrinsics.fx", "greater than 0", files, intrinsics={**wrong, "fx": -1.0})


def test_a_mask_of_another_size(saved: Saved, api: Api) -> None:
    small = png(np.ones((10, 12), dtype=np.uint8) * 255)
    files = {"depth": saved.file("depth.npy"), "mask": small}
    bad(api, saved, "mask", "12 x 10 px", files)


def test_an_unknown_gripper(saved: Saved, api: Api) -> None:
    files = {"depth": saved.file("depth.npy")}
    bad(api, saved, "gripper", "unknown gripper 'robotiq_3f'", files, gripper="robotiq_3f")


def test_an_object_wider_than_every_stroke(tmp_path: Path, api: Api) -> None:
    wide = render_and_save(tmp_path / "wide", (0.1, 0.1, 0.08), 2)
    files = {"depth": wide.file("depth.npy"), "mask": wide.file("mask.png")}
    variables = {"intrinsics": wide.intrinsics, "pose": wide.pose}
    bad(api, wide, "depth", "wider than every registered gripper's stroke", files, **variables)


def test_the_cli_names_the_option_of_a_bad_file(saved: Saved, tmp_path: Path) -> None:
    (tmp_path / "depth.txt").write_text("not a depth image")
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "ipalm",
            "grasp",
            "propose",
            "--depth",
            str(tmp_path / "depth.txt"),
            "--intrinsics",
            str(saved.folder / "intrinsics.json"),
            "--gripper",
            "robotiq_2f85",
            "--store",
            f"sqlite:///{tmp_path}/cli.db",
            "--files",
            str(tmp_path / "files"),
        ],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=300,
    )
    assert run.returncode == 2 and run.stdout == ""
    assert run.stderr.startswith("--depth: is neither a PNG image nor a .npy array"), run.stderr


def test_the_registry_store_holds_the_builtin_grippers(tmp_path: Path) -> None:
    store = open_store(f"sqlite:///{tmp_path}/g.db", str(tmp_path / "files"))
    store.setup()
    assert {g.name for g in store.grippers()} == set(SPECS)


# -- point clouds --------------------------------------------------------------------------


def cloud_file(saved: Saved, tmp_path: Path, suffix: str, ascii: bool) -> bytes:
    """The frame's points in the camera frame, written by Open3D as PLY or PCD."""
    from ipalm.grasping.cloud import View
    from ipalm.grasping.o3d import open3d

    o3d = open3d()
    k = parse_intrinsics(saved.intrinsics)
    points = View.from_frame(LabFrame(saved.frame.depth_m, k, np.eye(4))).back_project(1.5)
    path = tmp_path / f"cloud{suffix}"
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    assert o3d.io.write_point_cloud(str(path), cloud, write_ascii=ascii)
    return path.read_bytes()


@pytest.mark.parametrize(("suffix", "ascii"), [(".ply", False), (".ply", True), (".pcd", False)])
def test_a_point_cloud_instead_of_a_depth_image(
    saved: Saved, api: Api, tmp_path: Path, suffix: str, ascii: bool
) -> None:
    data = cloud_file(saved, tmp_path, suffix, ascii)
    variables = {"gripper": "robotiq_2f85", "cloud": None, "pose": saved.pose}
    answer = api.gql(PROPOSE, variables, None, {"variables.cloud": (f"c{suffix}", data)})
    result = answer["proposeGrasps"]
    assert result["reason"] is None and len(result["proposals"]) > 0
    target = mask_target(saved.frame, saved.mask)
    for p in result["proposals"][:5]:
        assert np.linalg.norm(np.asarray(p["world"]["position"]) - target) < 0.08


def test_a_bad_point_cloud_is_named(saved: Saved, api: Api, tmp_path: Path) -> None:
    bad(api, saved, "pointCloud", "neither a PLY nor a PCD", {"cloud": b"x y z\n1 2 3\n"})
    empty = b"ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\n"
    empty += b"property float z\nend_header\n"
    bad(api, saved, "pointCloud", "no readable points", {"cloud": empty})
    both = {"cloud": cloud_file(saved, tmp_path, ".ply", False), "depth": saved.file("depth.npy")}
    bad(api, saved, "depth", "exactly one of depth", both)


def test_the_compute_time_is_limited(saved: Saved, tmp_path: Path) -> None:
    from ipalm.graph.errors import DocumentError
    from ipalm.grasping.labproposals import LabInput, propose_from_files

    store = open_store(f"sqlite:///{tmp_path}/t.db", str(tmp_path / "files"))
    store.setup()
    lab = LabInput(
        depth=saved.file("depth.npy"), intrinsics=saved.intrinsics, mask=saved.file("mask.png")
    )
    with pytest.raises(DocumentError) as info:
        propose_from_files(store, lab, gripper="robotiq_2f85", time_limit=0.0)
    (error,) = info.value.errors
    assert error.path == "depth" and "longer than the limit of 0 s" in error.message


def test_too_wide_for_this_gripper_names_the_wider_ones(tmp_path: Path, api: Api) -> None:
    wide = render_and_save(tmp_path / "wide", (0.0, 0.0, 0.0), 1, sphere=0.06)  # 12 cm across
    variables: dict[str, Any] = {"gripper": "robotiq_2f85", "depth": None, "mask": None}
    variables |= {"intrinsics": wide.intrinsics, "pose": wide.pose}
    files = {
        "variables.depth": ("depth.npy", wide.file("depth.npy")),
        "variables.mask": ("mask.png", wide.file("mask.png")),
    }
    narrow = api.gql(PROPOSE, variables, None, files)["proposeGrasps"]
    assert narrow["proposals"] == [] and narrow["candidates"] == 0
    assert "stroke" in narrow["reason"] and "robotiq_2f140" in narrow["reason"]
    wider = api.gql(PROPOSE, {**variables, "gripper": "robotiq_2f140"}, None, files)
    assert wider["proposeGrasps"]["reason"] is None
    assert wider["proposeGrasps"]["proposals"][0]["opening"] > 0.085
