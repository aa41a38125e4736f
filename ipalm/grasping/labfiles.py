"""A lab's own sensor files, read and checked: depth images, intrinsics, masks, boxes, camera
poses and point clouds, as ``proposeGrasps`` and ``ipalm grasp propose --depth`` receive them.

* depth: a 16-bit PNG (``uint16``, the sensor's units: metres = value x ``depth_scale``, 1 mm
  by default, 0 = no depth) or a ``.npy`` array of float metres (NaN or 0 = no depth);
* intrinsics: JSON ``{fx, fy, cx, cy, width, height, depth_scale}`` (pixels; ``depth_scale``
  metres per PNG unit, default 0.001);
* mask: a PNG (8-bit or 1-bit; non-zero = the object) or a ``.npy`` array of booleans or
  integers, the depth image's size; or a box ``x0,y0,x1,y1`` (pixels, x1 and y1 exclusive);
* camera pose: JSON ``{"world_from_camera": 4 x 4}`` or ``{"position": [x, y, z],
  "quaternion": [x, y, z, w]}``: the OpenCV camera frame (x right, y down, z forward) in the
  world, whose +z is up;
* point cloud: PLY or PCD (ASCII or binary; Open3D reads it), points in metres.

Every problem is a ``DocumentError`` naming the argument (``depth``, ``intrinsics.fx``, ...);
sizes are capped (``MAX_FILE_BYTES``, ``MAX_IMAGE_SIDE``, ``MAX_IMAGE_PIXELS``,
``MAX_CLOUD_POINTS``) before anything large is decoded.
"""

from __future__ import annotations

import io
import json
import math
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

import numpy as np
from pydantic import AllowInfNan, BaseModel, ConfigDict, Field, StrictInt, ValidationError

from ipalm.graph.documents import errors_from_pydantic
from ipalm.graph.errors import DocumentError, FieldError

MAX_FILE_BYTES = 64 * 1024 * 1024
"""The largest file accepted (bytes): a 4-megapixel float32 depth array is 16 MB."""
MAX_IMAGE_SIDE = 4096
"""The largest image width or height (px)."""
MAX_IMAGE_PIXELS = 4_194_304
"""The most pixels of one image (a 2048 x 2048 depth map; a D435 gives 1280 x 720)."""
MAX_CLOUD_POINTS = 2_000_000
"""The most points of an uploaded point cloud."""

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
NPY_MAGIC = b"\x93NUMPY"

Positive = Annotated[float, AllowInfNan(False), Field(gt=0.0, le=1e6)]
Finite = Annotated[float, AllowInfNan(False), Field(ge=-1e6, le=1e6)]
Side = Annotated[StrictInt, Field(ge=1, le=MAX_IMAGE_SIDE)]


class Intrinsics(BaseModel):
    """Pinhole intrinsics of a depth image (pixels) and the PNG depth unit (metres)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    fx: Positive
    fy: Positive
    cx: Finite
    cy: Finite
    width: Side
    height: Side
    depth_scale: Annotated[float, AllowInfNan(False), Field(gt=0.0, le=1.0)] = 0.001


@dataclass(frozen=True)
class LabFrame:
    """One depth view as ``ipalm.grasping.cloud.build_cloud`` takes it."""

    depth_m: np.ndarray
    intrinsics: Intrinsics
    world_from_camera: np.ndarray


def _problem(path: str, message: str) -> DocumentError:
    return DocumentError([FieldError(path, message)])


def check_size(data: bytes, path: str) -> None:
    """DocumentError unless ``data`` is non-empty and at most ``MAX_FILE_BYTES``."""
    if not data:
        raise _problem(path, "is empty")
    if len(data) > MAX_FILE_BYTES:
        raise _problem(path, f"is larger than the limit of {MAX_FILE_BYTES} bytes")


def _json(data: bytes | str | Any, path: str) -> Any:
    if isinstance(data, bytes | str):
        try:
            return json.loads(data)
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise _problem(path, f"is not JSON: {exc}") from None
    return data


def parse_intrinsics(data: bytes | str | Any, path: str = "intrinsics") -> Intrinsics:
    """Intrinsics from JSON text or an already parsed object; DocumentError at each field."""
    value = _json(data, path)
    if not isinstance(value, dict):
        raise _problem(path, "must be a JSON object {fx, fy, cx, cy, width, height}")
    try:
        k = Intrinsics.model_validate(value)
    except ValidationError as exc:
        raise DocumentError(
            FieldError(f"{path}.{e.path}" if e.path else path, e.message)
            for e in errors_from_pydantic(exc)
        ) from None
    if k.width * k.height > MAX_IMAGE_PIXELS:
        raise _problem(
            path, f"{k.width} x {k.height} is more than the limit of {MAX_IMAGE_PIXELS} pixels"
        )
    return k


def _image_array(data: bytes, path: str) -> np.ndarray:
    """The pixel array of a PNG or the array of a ``.npy`` file (no pickles)."""
    check_size(data, path)
    if data.startswith(NPY_MAGIC):
        try:
            array = np.load(io.BytesIO(data), allow_pickle=False)
        except (ValueError, OSError, EOFError) as exc:
            raise _problem(path, f"is not a readable .npy array: {exc}") from None
        return np.asarray(array)
    if data.startswith(PNG_MAGIC):
        from PIL import Image, UnidentifiedImageError

        try:
            with Image.open(io.BytesIO(data)) as image:
                w, h = image.size
                if w > MAX_IMAGE_SIDE or h > MAX_IMAGE_SIDE or w * h > MAX_IMAGE_PIXELS:
                    raise _problem(path, f"{w} x {h} is larger than the image limits")
                image.load()
                if image.mode in ("I;16", "I;16B", "I;16L"):
                    return np.asarray(image, dtype=np.uint16)
                if image.mode == "I":
                    return np.asarray(image).astype(np.int64)
                if image.mode in ("1", "L", "P"):
                    return np.asarray(image.convert("L"), dtype=np.uint8)
                return np.asarray(image)
        except (UnidentifiedImageError, OSError, ValueError, SyntaxError) as exc:
            raise _problem(path, f"is not a readable PNG image: {exc}") from None
    raise _problem(path, "is neither a PNG image nor a .npy array (unknown file signature)")


def _check_shape(array: np.ndarray, k: Intrinsics, path: str, what: str) -> None:
    if array.ndim != 2:
        raise _problem(path, f"must be a single-channel 2-D image, got shape {array.shape}")
    if array.shape[0] * array.shape[1] > MAX_IMAGE_PIXELS:
        raise _problem(path, f"{array.shape} is more than the limit of {MAX_IMAGE_PIXELS} pixels")
    if array.shape != (k.height, k.width):
        raise _problem(
            path,
            f"is {array.shape[1]} x {array.shape[0]} px but the {what} say {k.width} x {k.height}",
        )


def read_depth(data: bytes, k: Intrinsics, path: str = "depth") -> np.ndarray:
    """(H, W) float32 metres, NaN where there is no depth, from a 16-bit PNG (x
    ``depth_scale``) or a float ``.npy`` in metres; DocumentError for another kind of file,
    dtype or size."""
    array = _image_array(data, path)
    is_npy = data.startswith(NPY_MAGIC)
    if is_npy:
        if array.dtype.kind != "f":
            raise _problem(
                path,
                f"a .npy depth must hold float metres, not {array.dtype} (a 16-bit image in"
                " sensor units goes in a PNG)",
            )
    elif array.dtype != np.uint16:
        raise _problem(
            path,
            f"a PNG depth must be 16-bit single-channel (uint16 sensor units), not {array.dtype}"
            f"{'' if array.ndim == 2 else f' with {array.shape[-1]} channels'}",
        )
    _check_shape(array, k, path, "intrinsics")
    if is_npy:
        depth = np.asarray(array, dtype=np.float32)
        with np.errstate(invalid="ignore"):
            depth[~(np.isfinite(depth) & (depth > 0))] = np.nan
    else:
        depth = (array.astype(np.float64) * k.depth_scale).astype(np.float32)
        depth[array == 0] = np.nan
    return depth


def read_mask(data: bytes, k: Intrinsics, path: str = "mask") -> np.ndarray:
    """(H, W) booleans (True: the object) from a PNG or ``.npy``; DocumentError for another
    size than the depth's or a float array."""
    array = _image_array(data, path)
    if array.ndim == 3 and array.shape[-1] in (3, 4):
        array = array[..., 0]
    if array.dtype.kind not in "biu":
        raise _problem(
            path, f"must hold booleans or integers (non-zero: the object), not {array.dtype}"
        )
    _check_shape(array, k, path, "depth image and intrinsics")
    return np.asarray(array != 0)


def parse_bbox(
    value: str | list[float] | tuple[float, ...], k: Intrinsics, path: str = "bbox"
) -> np.ndarray:
    """The (H, W) mask of a box ``x0,y0,x1,y1`` (pixels, the ends exclusive) inside the image."""
    try:
        parts = [float(v) for v in (value.split(",") if isinstance(value, str) else value)]
    except (TypeError, ValueError):
        raise _problem(path, "must be four numbers x0,y0,x1,y1") from None
    if len(parts) != 4 or not all(math.isfinite(v) for v in parts):
        raise _problem(path, "must be four finite numbers x0,y0,x1,y1")
    x0, y0, x1, y1 = (round(v) for v in parts)
    if not (0 <= x0 < x1 <= k.width and 0 <= y0 < y1 <= k.height):
        raise _problem(
            path,
            f"({x0}, {y0}, {x1}, {y1}) must satisfy 0 <= x0 < x1 <= {k.width} and"
            f" 0 <= y0 < y1 <= {k.height} (the image)",
        )
    mask = np.zeros((k.height, k.width), dtype=bool)
    mask[y0:y1, x0:x1] = True
    return mask


def parse_camera_pose(data: bytes | str | Any, path: str = "cameraPose") -> np.ndarray:
    """The 4 x 4 ``world_from_camera`` of a pose file (module docstring); DocumentError for a
    matrix that is not a rigid transform or a quaternion that is not a unit one."""
    from scipy.spatial.transform import Rotation

    value = _json(data, path)
    if not isinstance(value, dict):
        raise _problem(path, 'must be {"world_from_camera": 4x4} or {"position", "quaternion"}')
    try:
        if "world_from_camera" in value:
            t = np.asarray(value["world_from_camera"], dtype=np.float64)
            if t.shape != (4, 4) or not np.all(np.isfinite(t)):
                raise _problem(f"{path}.world_from_camera", "must be a 4 x 4 matrix of numbers")
            r = t[:3, :3]
            if not np.allclose(r.T @ r, np.eye(3), atol=1e-4) or np.linalg.det(r) < 0:
                raise _problem(f"{path}.world_from_camera", "its 3 x 3 part must be a rotation")
            if not np.allclose(t[3], [0, 0, 0, 1]):
                raise _problem(f"{path}.world_from_camera", "its last row must be 0 0 0 1")
            return t
        position = np.asarray(value.get("position"), dtype=np.float64)
        quaternion = np.asarray(value.get("quaternion"), dtype=np.float64)
    except (TypeError, ValueError):
        raise _problem(path, "must hold numbers only") from None
    if position.shape != (3,) or not np.all(np.isfinite(position)):
        raise _problem(f"{path}.position", "must be three numbers (metres)")
    if quaternion.shape != (4,) or not np.all(np.isfinite(quaternion)):
        raise _problem(f"{path}.quaternion", "must be four numbers x, y, z, w")
    if abs(float(np.linalg.norm(quaternion)) - 1.0) > 1e-3:
        raise _problem(f"{path}.quaternion", "must be a unit quaternion (x, y, z, w)")
    t = np.eye(4)
    t[:3, :3] = Rotation.from_quat(quaternion).as_matrix()
    t[:3, 3] = position
    return t


def read_point_cloud(data: bytes, path: str = "pointCloud") -> np.ndarray:
    """(N, 3) float64 points of a PLY or PCD file (metres); DocumentError for another kind of
    file, no points, or more than ``MAX_CLOUD_POINTS``."""
    from ipalm.grasping.o3d import open3d

    check_size(data, path)
    head = data[:512].lstrip()
    if head.startswith(b"ply"):
        suffix = ".ply"
    elif head.startswith((b"# .PCD", b"VERSION", b"FIELDS")):
        suffix = ".pcd"
    else:
        raise _problem(path, "is neither a PLY nor a PCD point cloud (unknown header)")
    o3d = open3d()
    with tempfile.TemporaryDirectory(prefix="ipalm-cloud-") as folder:
        file = Path(folder) / f"cloud{suffix}"
        file.write_bytes(data)
        cloud = o3d.io.read_point_cloud(str(file), format=suffix[1:])
    points = np.asarray(cloud.points, dtype=np.float64)
    if len(points) == 0:
        raise _problem(path, f"holds no readable points (a {suffix[1:].upper()} file)")
    if len(points) > MAX_CLOUD_POINTS:
        raise _problem(path, f"holds {len(points)} points, more than the limit {MAX_CLOUD_POINTS}")
    return points


def transform(t: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Points (N, 3) moved by the 4 x 4 transform ``t``."""
    moved: np.ndarray = np.asarray(points, dtype=np.float64) @ t[:3, :3].T + t[:3, 3]
    return moved
