"""Object point clouds from depth views: table removal, clustering, normals, what was seen.

``build_cloud(frames)`` turns one or several depth frames (``ipalm.sim.camera.Frame``, or
anything with ``depth_m``, ``intrinsics`` and ``world_from_camera``) into an ``ObjectCloud``:

1. back-projection of every pixel with depth closer than ``max_range`` (optionally cropped to a
   sphere around ``target``), all views merged in the world frame;
2. the table: the RANSAC plane (``fit_table_plane``, seeded numpy, fitted on a sample of
   ``plane_sample`` points) with the most inliers among those whose normal is within
   ``max_table_tilt_deg`` of world +z; what lies less than ``table_margin`` above it, below
   it, or more than ``max_height`` above it is removed;
3. a voxel grid on what is left (``voxel_size``, 3 mm; Open3D ``voxel_down_sample``);
4. DBSCAN clustering (Open3D ``cluster_dbscan``); the object is the cluster nearest ``target``
   when one is given, else the largest; the other clusters are kept as ``obstacles``;
5. statistical outlier removal on the object;
6. normals (Open3D, radius ``normal_radius``), each oriented towards a camera that saw its
   point (the first view in which the point lies on the observed depth surface; the nearest
   camera when none does).

Every view's depth image, intrinsics and pose are kept (``View``), so that a grasp's finger
volume can be tested against the space no camera observed (``View.unseen``).

The object frame (``ObjectCloud.object_from_world``): z along the table normal (world +z when
no table was found), x along the long side of the minimum-area rectangle around the points'
footprint on the table, origin at the centre of that gravity-aligned box, reaching from the
table up to the highest point (``extents`` are its sides). Its origin is the estimated centre
of mass (``com_estimate``): a uniform-density guess that, unlike the points' centroid, does
not lean towards the cameras.

Bad input never raises: an ``ObjectCloud`` with no points carries a ``reason``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from ipalm.grasping.o3d import open3d

__all__ = [
    "CloudConfig",
    "FrameLike",
    "IntrinsicsLike",
    "ObjectCloud",
    "View",
    "build_cloud",
    "cloud_from_points",
    "cloud_from_scan",
    "fit_table_plane",
    "object_frame",
    "orient_normals",
]


class IntrinsicsLike(Protocol):
    """Pinhole intrinsics in pixels (``ipalm.sim.camera.Intrinsics`` is one)."""

    @property
    def width(self) -> int:
        """Image width (px)."""
        ...

    @property
    def height(self) -> int:
        """Image height (px)."""
        ...

    @property
    def fx(self) -> float:
        """Focal length along u (px)."""
        ...

    @property
    def fy(self) -> float:
        """Focal length along v (px)."""
        ...

    @property
    def cx(self) -> float:
        """Principal point u (px, pixel centres at integers)."""
        ...

    @property
    def cy(self) -> float:
        """Principal point v (px)."""
        ...


class FrameLike(Protocol):
    """A depth frame: ``ipalm.sim.camera.Frame`` is one."""

    @property
    def depth_m(self) -> np.ndarray:
        """(H, W) metric depth along the optical axis, NaN where there is none."""
        ...

    @property
    def intrinsics(self) -> IntrinsicsLike:
        """The camera's intrinsics."""
        ...

    @property
    def world_from_camera(self) -> np.ndarray:
        """4 x 4 transform from the OpenCV camera frame (x right, y down, z forward)."""
        ...


@dataclass(frozen=True)
class View:
    """What one camera saw: its depth image, intrinsics and pose.

    ``depth_m`` (H, W) float32 metric depth along the optical axis, NaN where there is none;
    ``world_from_camera`` the 4 x 4 pose of the OpenCV camera frame (x right, y down, z
    forward); pixel ``(u, v)`` with depth z is the camera point ``((u - cx) z / fx,
    (v - cy) z / fy, z)``.
    """

    depth_m: np.ndarray
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    world_from_camera: np.ndarray

    @classmethod
    def from_frame(cls, frame: FrameLike) -> View:
        """The view of a rendered (or recorded) frame; the depth image is copied."""
        k = frame.intrinsics
        depth = np.asarray(frame.depth_m, dtype=np.float32).copy()
        if depth.shape != (k.height, k.width):
            raise ValueError(f"depth is {depth.shape}, the intrinsics {k.height} x {k.width}")
        pose = np.asarray(frame.world_from_camera, dtype=np.float64).copy()
        return cls(depth, int(k.width), int(k.height), k.fx, k.fy, k.cx, k.cy, pose)

    @property
    def camera_position(self) -> np.ndarray:
        """The camera centre in the world (3,)."""
        return np.asarray(self.world_from_camera[:3, 3], dtype=np.float64)

    def back_project(self, max_range: float = np.inf) -> np.ndarray:
        """World points (N, 3) float64 of the pixels with a finite depth in (0, max_range]."""
        d = self.depth_m
        with np.errstate(invalid="ignore"):
            valid = np.isfinite(d) & (d > 0) & (d <= max_range)
        v, u = np.nonzero(valid)
        z = d[v, u].astype(np.float64)
        x = (u - self.cx) * (z / self.fx)
        y = (v - self.cy) * (z / self.fy)
        r = self.world_from_camera[:3, :3]
        t = self.world_from_camera[:3, 3]
        # per component, no BLAS call: a threaded (N, 3) matmul competes for the cores with
        # Open3D's OpenMP threads and was measured 5-10x slower than this
        out = np.empty((len(z), 3))
        for i in range(3):
            out[:, i] = x * r[i, 0] + y * r[i, 1] + z * r[i, 2] + t[i]
        return out

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Pixel column, row (nearest integer pixel, int64) and camera depth of world points.

        Points outside the image or behind the camera get column and row -1.
        """
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        r = self.world_from_camera[:3, :3]
        cam = (pts - self.world_from_camera[:3, 3]) @ r
        z = cam[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uf = self.fx * cam[:, 0] / z + self.cx
            vf = self.fy * cam[:, 1] / z + self.cy
        u = np.rint(np.nan_to_num(uf, nan=-1.0, posinf=-1.0, neginf=-1.0))
        v = np.rint(np.nan_to_num(vf, nan=-1.0, posinf=-1.0, neginf=-1.0))
        inside = (z > 1e-6) & (u >= 0) & (u < self.width) & (v >= 0) & (v < self.height)
        ui = np.where(inside, u, -1).astype(np.int64)
        vi = np.where(inside, v, -1).astype(np.int64)
        return ui, vi, z

    def observed_depth(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The depth image's value at each point's pixel (NaN outside the image or where the
        image has none) and the point's own camera depth."""
        u, v, z = self.project(points)
        inside = u >= 0
        d = np.full(len(z), np.nan)
        d[inside] = self.depth_m[v[inside], u[inside]]
        return d, z

    def unseen(self, points: np.ndarray, tolerance: float = 0.003) -> np.ndarray:
        """Whether each world point lies in space this camera did not observe (bool (N,)).

        Unobserved: outside the image, behind the camera, on a pixel without depth (NaN is
        treated as unknown, not as free), or more than ``tolerance`` behind the observed depth
        surface. A point in front of the surface (or on it) was seen to be free (or occupied).
        """
        d, z = self.observed_depth(points)
        with np.errstate(invalid="ignore"):
            free = np.isfinite(d) & (z <= d + tolerance)
        return np.asarray(~free, dtype=bool)

    def on_surface(self, points: np.ndarray, tolerance: float) -> np.ndarray:
        """Whether each world point lies within ``tolerance`` of the observed depth surface."""
        d, z = self.observed_depth(points)
        with np.errstate(invalid="ignore"):
            return np.asarray(np.isfinite(d) & (np.abs(z - d) <= tolerance), dtype=bool)


@dataclass(frozen=True)
class CloudConfig:
    """Parameters of ``build_cloud`` (lengths in metres)."""

    voxel_size: float = 0.003
    max_range: float = 1.5
    crop_radius: float = 0.35
    """Radius of the crop sphere around ``target`` (only when a target is given)."""
    plane_distance: float = 0.004
    plane_iterations: int = 300
    plane_sample: int = 20000
    """RANSAC runs on this many randomly drawn points of the merged views (all points are then
    tested against the plane): the table dominates the images, a sample finds it as well."""
    max_table_tilt_deg: float = 20.0
    table_margin: float = 0.006
    """Points less than this above the table plane are table (depth noise is ~1.5 mm at 0.6 m)."""
    max_height: float = 0.6
    cluster_eps: float = 0.012
    cluster_min_points: int = 10
    outlier_neighbors: int = 20
    outlier_std_ratio: float = 2.5
    normal_radius: float = 0.008
    normal_max_nn: int = 30
    visibility_tolerance: float = 0.008
    min_points: int = 20
    seed: int = 0
    """Seed of the table's RANSAC and its point sample."""


@dataclass
class ObjectCloud:
    """An object's points and normals in the world frame, the table, the views, the frame.

    ``points``/``normals`` (N, 3) float64, normals unit and oriented towards the cameras;
    ``obstacles``/``obstacle_normals`` the other clusters above the table (obstacles for the
    collision checks); ``table_plane`` ``(a, b, c, d)`` with ``(a, b, c)`` the unit upward normal
    and ``a x + b y + c z + d`` the height above the table (None when no table was found);
    ``object_from_world`` the 4 x 4 transform into the object frame (module docstring);
    ``extents`` the box sides in that frame; ``reason`` why the cloud is empty (None if not);
    ``timings`` seconds per stage.
    """

    points: np.ndarray
    normals: np.ndarray
    views: tuple[View, ...] = ()
    table_plane: np.ndarray | None = None
    obstacles: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    obstacle_normals: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    object_from_world: np.ndarray = field(default_factory=lambda: np.eye(4))
    extents: np.ndarray = field(default_factory=lambda: np.zeros(3))
    reason: str | None = None
    timings: dict[str, float] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.points)

    @property
    def is_empty(self) -> bool:
        """True when there are no object points (``reason`` says why)."""
        return len(self.points) == 0

    @property
    def centroid(self) -> np.ndarray:
        """The mean of the points (leans towards the cameras: the far side is not seen)."""
        if self.is_empty:
            return np.full(3, np.nan)
        return np.asarray(self.points.mean(axis=0), dtype=np.float64)

    @property
    def world_from_object(self) -> np.ndarray:
        """The object frame's pose in the world (4 x 4)."""
        return _inverse(self.object_from_world)

    @property
    def com_estimate(self) -> np.ndarray:
        """The estimated centre of mass: the object frame's origin (the box centre)."""
        return np.asarray(self.world_from_object[:3, 3], dtype=np.float64)

    def table_height(self, points: np.ndarray) -> np.ndarray:
        """Height of world points above the table plane (+inf everywhere without a table)."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if self.table_plane is None:
            return np.full(len(pts), np.inf)
        return np.asarray(pts @ self.table_plane[:3] + self.table_plane[3], dtype=np.float64)

    def in_object_frame(self, points: np.ndarray) -> np.ndarray:
        """World points expressed in the object frame."""
        t = self.object_from_world
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        return np.asarray(pts @ t[:3, :3].T + t[:3, 3], dtype=np.float64)

    def to_open3d(self, frame: str = "world") -> Any:
        """An ``open3d.geometry.PointCloud`` with the normals, in ``"world"`` or ``"object"``."""
        o3d = open3d()
        if frame == "world":
            pts, nrm = self.points, self.normals
        elif frame == "object":
            pts = self.in_object_frame(self.points)
            nrm = self.normals @ self.object_from_world[:3, :3].T
        else:
            raise ValueError(f"frame must be 'world' or 'object', not {frame!r}")
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(pts)))
        pcd.normals = o3d.utility.Vector3dVector(np.ascontiguousarray(nrm))
        return pcd

    def world_cloud(self) -> Any:
        """``to_open3d("world")``."""
        return self.to_open3d("world")

    def object_cloud(self) -> Any:
        """``to_open3d("object")``."""
        return self.to_open3d("object")


def _inverse(t: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    r = t[:3, :3]
    out[:3, :3] = r.T
    out[:3, 3] = -r.T @ t[:3, 3]
    return out


def _empty(views: tuple[View, ...], reason: str, timings: dict[str, float]) -> ObjectCloud:
    return ObjectCloud(
        points=np.zeros((0, 3)),
        normals=np.zeros((0, 3)),
        views=views,
        reason=reason,
        timings=timings,
    )


def fit_table_plane(
    points: np.ndarray,
    *,
    distance: float = 0.004,
    iterations: int = 300,
    max_tilt_deg: float = 20.0,
    sample: int = 5000,
    seed: int = 0,
) -> np.ndarray | None:
    """The table: the RANSAC plane with the most inliers among those whose normal is within
    ``max_tilt_deg`` of world +z; ``(a, b, c, d)`` with an upward unit normal, or None.

    Vectorised numpy RANSAC (``iterations`` seeded triples scored on ``sample`` points at once),
    then two least-squares refits on the inliers. Open3D's ``segment_plane`` is not used: its
    parallel RANSAC returns different planes from run to run even with
    ``open3d.utility.random.seed``, which made seeded scenes give different clouds.
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(pts) < 50:
        return None
    rng = np.random.default_rng(seed)
    sub = pts if len(pts) <= sample else pts[rng.choice(len(pts), sample, replace=False)]
    tri = sub[rng.integers(0, len(sub), (iterations, 3))]  # (I, 3, 3)
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(normal, axis=1)
    good = norm > 1e-9
    normal = normal[good] / norm[good, None]
    normal[normal[:, 2] < 0] *= -1
    level = normal[:, 2] >= math.cos(math.radians(max_tilt_deg))
    normal = normal[level]
    if len(normal) == 0:
        return None
    offset = -np.sum(normal * tri[good][level][:, 0], axis=1)
    counts = np.sum(np.abs(sub @ normal.T + offset) <= distance, axis=0)
    best = int(np.argmax(counts))
    if counts[best] < 50:
        return None
    plane = np.append(normal[best], offset[best])
    for _ in range(2):
        inliers = pts[np.abs(pts @ plane[:3] + plane[3]) <= distance]
        if len(inliers) < 3:
            break
        centre = inliers.mean(axis=0)
        _, _, vt = np.linalg.svd(inliers - centre, full_matrices=False)
        n = vt[2] if vt[2][2] >= 0 else -vt[2]
        plane = np.append(n, -float(n @ centre))
    return plane


def _plane_basis(normal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors spanning the plane normal to ``normal`` (the first near world x)."""
    ref = np.array([1.0, 0.0, 0.0]) if abs(normal[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = ref - normal * float(ref @ normal)
    u /= np.linalg.norm(u)
    v = np.cross(normal, u)
    return u, v


def _min_area_rectangle(xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The minimum-area rectangle of 2-D points: centre (2,), long-side direction (2,), sides
    (long, short). Rotating calipers over the convex hull's edge directions, vectorised."""
    from scipy.spatial import ConvexHull, QhullError

    if len(xy) >= 3:
        try:
            hull = xy[ConvexHull(xy).vertices]
        except (QhullError, ValueError):
            hull = xy
    else:
        hull = xy
    if len(hull) < 2:
        c = hull.mean(axis=0) if len(hull) else np.zeros(2)
        return c, np.array([1.0, 0.0]), np.zeros(2)
    edges = np.roll(hull, -1, axis=0) - hull
    angles = np.mod(np.arctan2(edges[:, 1], edges[:, 0]), math.pi / 2)
    angles = np.unique(np.round(angles, 6))
    dirs = np.stack([np.cos(angles), np.sin(angles)], axis=1)  # (A, 2)
    perp = np.stack([-dirs[:, 1], dirs[:, 0]], axis=1)
    a = hull @ dirs.T  # (H, A)
    b = hull @ perp.T
    wa = a.max(axis=0) - a.min(axis=0)
    wb = b.max(axis=0) - b.min(axis=0)
    k = int(np.argmin(wa * wb))
    ca = (a[:, k].max() + a[:, k].min()) / 2
    cb = (b[:, k].max() + b[:, k].min()) / 2
    centre = ca * dirs[k] + cb * perp[k]
    if wa[k] >= wb[k]:
        return centre, dirs[k], np.array([wa[k], wb[k]])
    return centre, perp[k], np.array([wb[k], wa[k]])


def object_frame(
    points: np.ndarray, table_plane: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray]:
    """``object_from_world`` (4 x 4) and the box ``extents`` of a cloud (module docstring)."""
    if len(points) == 0:
        return np.eye(4), np.zeros(3)
    up = table_plane[:3] if table_plane is not None else np.array([0.0, 0.0, 1.0])
    u, v = _plane_basis(up)
    xy = np.stack([points @ u, points @ v], axis=1)
    centre2, long_dir, sides = _min_area_rectangle(xy)
    heights = points @ up
    top = float(heights.max())
    if table_plane is not None:
        bottom = -float(table_plane[3])
        bottom = min(bottom, float(heights.min()))
    else:
        bottom = float(heights.min())
    x_axis = long_dir[0] * u + long_dir[1] * v
    x_axis /= np.linalg.norm(x_axis)
    y_axis = np.cross(up, x_axis)
    origin = centre2[0] * u + centre2[1] * v + up * (top + bottom) / 2
    world_from_object = np.eye(4)
    world_from_object[:3, 0] = x_axis
    world_from_object[:3, 1] = y_axis
    world_from_object[:3, 2] = up
    world_from_object[:3, 3] = origin
    extents = np.array([sides[0], sides[1], top - bottom])
    return _inverse(world_from_object), extents


def orient_normals(
    points: np.ndarray,
    normals: np.ndarray,
    views: Sequence[View],
    tolerance: float = 0.008,
) -> np.ndarray:
    """Flip each normal to face a camera that saw its point (unit normals (N, 3)).

    The camera is the first view in which the point lies within ``tolerance`` of the observed
    depth surface; a point no view saw faces the nearest camera. Without views the normals
    point away from the points' centroid.
    """
    pts = np.asarray(points, dtype=np.float64)
    nrm = np.asarray(normals, dtype=np.float64).copy()
    if len(pts) == 0:
        return nrm
    if not views:
        outward = pts - pts.mean(axis=0)
        flip = np.einsum("ij,ij->i", nrm, outward) < 0
        nrm[flip] *= -1
        return nrm
    cams = np.stack([v.camera_position for v in views])  # (V, 3)
    chosen = np.full(len(pts), -1, dtype=np.int64)
    for i, view in enumerate(views):
        seen = view.on_surface(pts, tolerance) & (chosen < 0)
        chosen[seen] = i
    missing = chosen < 0
    if missing.any():
        dist = np.linalg.norm(pts[missing, None, :] - cams[None, :, :], axis=2)
        chosen[missing] = np.argmin(dist, axis=1)
    to_cam = cams[chosen] - pts
    flip = np.einsum("ij,ij->i", nrm, to_cam) < 0
    nrm[flip] *= -1
    return nrm


def _estimate_normals(o3d: Any, pts: np.ndarray, config: CloudConfig) -> np.ndarray:
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(pts)))
    pcd.estimate_normals(
        o3d.geometry.KDTreeSearchParamHybrid(
            radius=config.normal_radius, max_nn=config.normal_max_nn
        )
    )
    nrm = np.asarray(pcd.normals, dtype=np.float64)
    if len(nrm) != len(pts):  # pragma: no cover - Open3D always returns one per point
        nrm = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
    return nrm


def build_cloud(
    frames: FrameLike | Sequence[FrameLike],
    config: CloudConfig | None = None,
    *,
    target: Sequence[float] | np.ndarray | None = None,
) -> ObjectCloud:
    """The object's cloud from one or several depth frames (see the module docstring).

    ``target``: a world point near the object (e.g. where the cameras look): the crop sphere's
    centre (radius ``config.crop_radius``) and the cluster chosen. Returns an empty cloud with
    a ``reason`` when nothing is left (no depth, no points above the table, no cluster, fewer
    than ``min_points`` points).
    """
    cfg = config or CloudConfig()
    open3d()  # imported before the clock starts
    t0 = time.perf_counter()
    timings: dict[str, float] = {}
    frame_list: list[FrameLike] = list(frames) if isinstance(frames, Sequence) else [frames]
    views = tuple(View.from_frame(f) for f in frame_list)
    if not views:
        return _empty(views, "no depth views were given", timings)
    parts = [v.back_project(cfg.max_range) for v in views]
    pts = np.concatenate(parts, axis=0) if parts else np.zeros((0, 3))
    centre = None if target is None else np.asarray(target, dtype=np.float64).reshape(3)
    if centre is not None and len(pts):
        pts = pts[np.sum((pts - centre) ** 2, axis=1) <= cfg.crop_radius**2]
    timings["backproject"] = time.perf_counter() - t0
    if len(pts) == 0:
        timings["total"] = time.perf_counter() - t0
        return _empty(views, "no depth pixels within range of the cameras", timings)
    return _segment(pts, views, cfg, centre, timings, t0)


def cloud_from_scan(
    points: np.ndarray,
    config: CloudConfig | None = None,
    *,
    target: Sequence[float] | np.ndarray | None = None,
) -> ObjectCloud:
    """The object's cloud from a scanned point cloud (world frame, e.g. a PLY of a depth
    camera), segmented as ``build_cloud`` segments back-projected views: crop around
    ``target``, table plane, voxels, clusters, outliers, normals (away from the centroid:
    there are no views, so no space is known to be unseen)."""
    cfg = config or CloudConfig()
    t0 = time.perf_counter()
    timings: dict[str, float] = {}
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    centre = None if target is None else np.asarray(target, dtype=np.float64).reshape(3)
    if centre is not None and len(pts):
        pts = pts[np.sum((pts - centre) ** 2, axis=1) <= cfg.crop_radius**2]
    if len(pts) == 0:
        return _empty((), "no finite points in the scan (within the crop)", timings)
    return _segment(pts, (), cfg, centre, timings, t0)


def _segment(
    pts: np.ndarray,
    views: tuple[View, ...],
    cfg: CloudConfig,
    centre: np.ndarray | None,
    timings: dict[str, float],
    t0: float,
) -> ObjectCloud:
    """Steps 2-6 of the module docstring on merged world points: table, voxels, clusters,
    outliers, normals, the object frame."""
    o3d = open3d()
    t = time.perf_counter()
    rng = np.random.default_rng(cfg.seed)
    sample = pts if len(pts) <= cfg.plane_sample else pts[rng.choice(len(pts), cfg.plane_sample)]
    plane = fit_table_plane(
        sample,
        distance=cfg.plane_distance,
        iterations=cfg.plane_iterations,
        max_tilt_deg=cfg.max_table_tilt_deg,
        seed=cfg.seed,
    )
    if plane is not None:
        h = pts @ plane[:3] + plane[3]
        pts = pts[(h > cfg.table_margin) & (h < cfg.max_height)]
    timings["table"] = time.perf_counter() - t
    if len(pts) == 0:
        timings["total"] = time.perf_counter() - t0
        return _empty(views, "no points above the table after removing its plane", timings)

    t = time.perf_counter()
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(pts)))
    above = np.asarray(pcd.voxel_down_sample(cfg.voxel_size).points, dtype=np.float64)
    timings["voxel"] = time.perf_counter() - t

    t = time.perf_counter()
    apcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(above)))
    labels = np.asarray(
        apcd.cluster_dbscan(eps=cfg.cluster_eps, min_points=cfg.cluster_min_points),
        dtype=np.int64,
    )
    clustered = labels >= 0
    timings["cluster"] = time.perf_counter() - t
    if not clustered.any():
        timings["total"] = time.perf_counter() - t0
        return _empty(views, "no cluster above the table (DBSCAN found only noise)", timings)
    ids, counts = np.unique(labels[clustered], return_counts=True)
    if centre is not None:
        dist = np.array([np.min(np.linalg.norm(above[labels == i] - centre, axis=1)) for i in ids])
        chosen = int(ids[int(np.argmin(dist))])
    else:
        chosen = int(ids[int(np.argmax(counts))])
    obj = above[labels == chosen]
    others = above[clustered & (labels != chosen)]

    t = time.perf_counter()
    if len(obj) > cfg.outlier_neighbors:
        opcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(obj)))
        _, kept = opcd.remove_statistical_outlier(
            nb_neighbors=cfg.outlier_neighbors, std_ratio=cfg.outlier_std_ratio
        )
        obj = obj[np.asarray(kept, dtype=np.int64)]
    timings["outliers"] = time.perf_counter() - t
    if len(obj) < cfg.min_points:
        timings["total"] = time.perf_counter() - t0
        return _empty(
            views,
            f"only {len(obj)} object points after segmentation (fewer than {cfg.min_points})",
            timings,
        )

    t = time.perf_counter()
    normals = orient_normals(obj, _estimate_normals(o3d, obj, cfg), views, cfg.visibility_tolerance)
    if len(others):
        other_normals = orient_normals(
            others, _estimate_normals(o3d, others, cfg), views, cfg.visibility_tolerance
        )
    else:
        other_normals = np.zeros((0, 3))
    timings["normals"] = time.perf_counter() - t
    object_from_world, extents = object_frame(obj, plane)
    timings["total"] = time.perf_counter() - t0
    return ObjectCloud(
        points=obj,
        normals=normals,
        views=views,
        table_plane=plane,
        obstacles=others,
        obstacle_normals=other_normals,
        object_from_world=object_from_world,
        extents=extents,
        timings=timings,
    )


def cloud_from_points(
    points: np.ndarray,
    normals: np.ndarray | None = None,
    *,
    views: Sequence[View] = (),
    table_plane: Sequence[float] | np.ndarray | None = None,
    obstacles: np.ndarray | None = None,
    config: CloudConfig | None = None,
) -> ObjectCloud:
    """An ``ObjectCloud`` from given object points (world frame), without segmentation.

    Normals are estimated (and oriented towards the views, or away from the centroid) when not
    given; ``table_plane`` is ``(a, b, c, d)`` (normalised here, normal made upward). An empty
    or too small input gives an empty cloud with a reason.
    """
    cfg = config or CloudConfig()
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    view_tuple = tuple(views)
    plane = None
    if table_plane is not None:
        plane = np.asarray(table_plane, dtype=np.float64).reshape(4)
        plane = plane / np.linalg.norm(plane[:3])
        if plane[2] < 0:
            plane = -plane
    if len(pts) < cfg.min_points:
        cloud = _empty(
            view_tuple, f"only {len(pts)} object points (fewer than {cfg.min_points})", {}
        )
        cloud.table_plane = plane
        return cloud
    if normals is None:
        nrm = _estimate_normals(open3d(), pts, cfg)
    else:
        nrm = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
        nrm = nrm / np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
    nrm = orient_normals(pts, nrm, view_tuple, cfg.visibility_tolerance)
    obs = np.zeros((0, 3)) if obstacles is None else np.asarray(obstacles, dtype=np.float64)
    obs_n = (
        orient_normals(obs, _estimate_normals(open3d(), obs, cfg), view_tuple)
        if len(obs)
        else np.zeros((0, 3))
    )
    object_from_world, extents = object_frame(pts, plane)
    return ObjectCloud(
        points=pts,
        normals=nrm,
        views=view_tuple,
        table_plane=plane,
        obstacles=obs,
        obstacle_normals=obs_n,
        object_from_world=object_from_world,
        extents=extents,
    )
