"""A simulated RealSense D435 depth camera: intrinsics, poses, rendering, noise, back-projection.

Conventions:

* Camera frame: OpenCV's (x right, y down, z forward along the optical axis).
  ``CameraPose.world_from_camera`` is the 4x4 transform from that frame to the world.
* Pixels: ``(u, v)`` = (column, row), row 0 at the top, pixel centres at integer coordinates,
  so a pixel ``(u, v)`` with depth ``z`` is the camera point
  ``((u - cx) z / fx, (v - cy) z / fy, z)``. The OpenGL frustum is built from the intrinsics
  with the same convention, so rendering and back-projection agree exactly.
* Depth: ``Frame.depth_m`` is metric depth along the optical axis (the camera z, not the
  range along the ray), float32, and **NaN** where nothing was hit (background beyond ``far``)
  or where the noise model dropped the pixel. ``Frame.depth_mm_uint16`` gives the sensor-style
  encoding (millimetres, 0 = no data).

The D435 depth intrinsics (``D435_DEPTH``): 640 x 480, fx = fy = 383 px, principal point at the
image centre (319.5, 239.5). The datasheet's depth field of view, 87 x 58 deg (+-3 deg), is that
of the 16:9 / 16:10 modes: at 1280 x 720 it gives fx = 640 / tan(43.5 deg) = 674 px and
fy = 360 / tan(29 deg) = 649 px, and calibrated units report about 640 px. The 640 x 480 mode is
the imager's full 800-row height cropped to 4:3 and scaled by 0.6, so fx = fy = 0.6 x 640 = 384
px; calibrations of real units at 640 x 480 report fx = fy = 380-390 px with the principal
point within a few pixels of the centre. 383 px is used, i.e. a 79.7 x 64.2 deg field of view.
A real unit's own intrinsics can be passed as an ``Intrinsics``.

The noise model (``DepthNoise``) is in its docstring and in ``docs/sim.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
import numpy.typing as npt
import pybullet as p

from ipalm.sim.scene import FLOOR_DEPTH_M, FLOOR_RGBA, TABLE_RGBA, Scene, Vector

__all__ = [
    "D435_BASELINE_M",
    "D435_DEPTH",
    "D435_DISPARITY_SIGMA_PX",
    "Camera",
    "CameraPose",
    "DepthNoise",
    "Frame",
    "Intrinsics",
    "back_project",
]

_GL_FROM_CV = np.diag([1.0, -1.0, -1.0, 1.0])
_FAR_TOLERANCE = 1e-4


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels (OpenCV convention: pixel centres at integer coordinates)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @property
    def matrix(self) -> np.ndarray:
        """The 3x3 camera matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def fov_deg(self) -> tuple[float, float]:
        """The horizontal and vertical field of view in degrees (for a centred principal point)."""
        return (
            math.degrees(2.0 * math.atan(self.width / (2.0 * self.fx))),
            math.degrees(2.0 * math.atan(self.height / (2.0 * self.fy))),
        )

    def scaled(self, width: int, height: int) -> Intrinsics:
        """The same camera at another resolution (each axis scaled by its own ratio)."""
        sx = width / self.width
        sy = height / self.height
        return Intrinsics(
            width,
            height,
            self.fx * sx,
            self.fy * sy,
            (self.cx + 0.5) * sx - 0.5,
            (self.cy + 0.5) * sy - 0.5,
        )

    def projection_matrix(self, near: float, far: float) -> np.ndarray:
        """The OpenGL projection matrix (4x4, row-major) of this camera's frustum.

        The image edges are the outer pixel edges at ``u = -0.5`` and ``u = width - 0.5`` (and
        the same in v), so a rendered pixel centre is exactly where ``back_project`` puts it.
        """
        left = -near * (self.cx + 0.5) / self.fx
        right = near * (self.width - 0.5 - self.cx) / self.fx
        top = near * (self.cy + 0.5) / self.fy
        bottom = -near * (self.height - 0.5 - self.cy) / self.fy
        return np.array(
            [
                [2 * near / (right - left), 0.0, (right + left) / (right - left), 0.0],
                [0.0, 2 * near / (top - bottom), (top + bottom) / (top - bottom), 0.0],
                [0.0, 0.0, -(far + near) / (far - near), -2.0 * far * near / (far - near)],
                [0.0, 0.0, -1.0, 0.0],
            ]
        )


D435_DEPTH = Intrinsics(width=640, height=480, fx=383.0, fy=383.0, cx=319.5, cy=239.5)
"""The D435 depth stream at 640 x 480 (see the module docstring for the derivation)."""

D435_BASELINE_M = 0.050
"""The D435's stereo baseline (50 mm, datasheet)."""

D435_DISPARITY_SIGMA_PX = 0.08
"""A typical subpixel disparity RMS of the D400 series (Intel's depth-tuning white paper gives
0.08 px as typical for a textured, well-lit scene; 0.05-0.1 px for good conditions)."""


def _normalized(v: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    n = float(np.linalg.norm(v))
    if n < 1e-12:
        raise ValueError("a zero-length direction")
    return v / n


@dataclass
class CameraPose:
    """Where the camera is: ``world_from_camera``, a 4x4 transform of the OpenCV camera frame."""

    world_from_camera: np.ndarray = field(default_factory=lambda: np.eye(4))

    @classmethod
    def look_at(
        cls,
        eye: Vector,
        target: Vector,
        up: Vector = (0.0, 0.0, 1.0),
    ) -> CameraPose:
        """A camera at ``eye`` looking at ``target``, with ``up`` pointing up in the image.

        When the view is parallel to ``up`` (e.g. straight down with up = +z), +y is used as
        ``up`` instead (+x if the view is along y), so a camera looking straight down has +x
        to the right and +y up in the image.
        """
        e = np.asarray(eye, dtype=np.float64)
        forward = _normalized(np.asarray(target, dtype=np.float64) - e)
        u = np.asarray(up, dtype=np.float64)
        right = np.cross(forward, u)
        if float(np.linalg.norm(right)) < 1e-9 * max(1.0, float(np.linalg.norm(u))):
            u = np.array([0.0, 1.0, 0.0]) if abs(forward[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
            right = np.cross(forward, u)
        right = _normalized(right)
        down = np.cross(forward, right)
        m = np.eye(4)
        m[:3, 0] = right
        m[:3, 1] = down
        m[:3, 2] = forward
        m[:3, 3] = e
        return cls(m)

    @classmethod
    def on_sphere(
        cls,
        target: Vector,
        radius: float,
        azimuth: float,
        elevation: float,
        up: Vector = (0.0, 0.0, 1.0),
    ) -> CameraPose:
        """A camera ``radius`` m from ``target``, looking at it, at the given angles (radians).

        ``azimuth`` is measured in the world xy plane from +x towards +y, ``elevation`` up from
        that plane (pi/2 is straight down onto the target).
        """
        t = np.asarray(target, dtype=np.float64)
        direction = np.array(
            [
                math.cos(elevation) * math.cos(azimuth),
                math.cos(elevation) * math.sin(azimuth),
                math.sin(elevation),
            ]
        )
        return cls.look_at(t + radius * direction, t, up)

    @property
    def position(self) -> np.ndarray:
        """The camera centre in the world."""
        return np.asarray(self.world_from_camera[:3, 3], dtype=np.float64)

    @property
    def rotation(self) -> np.ndarray:
        """The 3x3 rotation from camera (OpenCV) to world axes."""
        return np.asarray(self.world_from_camera[:3, :3], dtype=np.float64)

    @property
    def camera_from_world(self) -> np.ndarray:
        """The inverse transform (world to OpenCV camera frame)."""
        r = self.rotation
        m = np.eye(4)
        m[:3, :3] = r.T
        m[:3, 3] = -r.T @ self.position
        return m

    @property
    def view_matrix(self) -> np.ndarray:
        """The OpenGL view matrix (4x4, row-major): world to the camera looking along -z."""
        return np.asarray(_GL_FROM_CV @ self.camera_from_world, dtype=np.float64)


@dataclass
class Frame:
    """One rendered frame.

    ``rgb`` (H, W, 3) uint8; ``depth_m`` (H, W) float32, metric along the optical axis, NaN
    where there is no depth; ``segmentation`` (H, W) int32 body ids, -1 for the background
    (all -1 when the camera was made with ``segmentation=False``); ``depth_true_m`` the
    noise-free depth when a noise model was applied, else None. ``view_matrix`` and
    ``projection_matrix`` are the OpenGL matrices used (row-major); ``world_from_camera`` is
    ``pose.world_from_camera``.
    """

    rgb: np.ndarray
    depth_m: np.ndarray
    segmentation: np.ndarray
    intrinsics: Intrinsics
    pose: CameraPose
    view_matrix: np.ndarray
    projection_matrix: np.ndarray
    near: float
    far: float
    depth_true_m: np.ndarray | None = None

    @property
    def world_from_camera(self) -> np.ndarray:
        """The camera's pose as a 4x4 transform from the OpenCV camera frame to the world."""
        return self.pose.world_from_camera

    def depth_mm_uint16(self) -> np.ndarray:
        """The depth as a sensor encodes it: uint16 millimetres, 0 where there is no depth."""
        d = np.nan_to_num(self.depth_m, nan=0.0) * 1000.0
        return np.asarray(np.clip(np.round(d), 0, 65535), dtype=np.uint16)

    def points(self, mask: np.ndarray | None = None) -> np.ndarray:
        """``back_project(self, mask)``: the world points of the valid (masked) pixels."""
        return back_project(self, mask)


@dataclass
class DepthNoise:
    """A stereo depth-noise model of the D435, seeded by the generator passed in.

    Per pixel with true depth z (metres), in order:

    1. **Axial noise**: z + N(0, sigma_z^2) with sigma_z = z^2 sigma_d / (f b), the error of a
       disparity d = f b / z measured with a subpixel error sigma_d: f the focal length in
       pixels (the intrinsics' fx unless ``focal_px`` is set), b the baseline
       (``D435_BASELINE_M``, 50 mm), sigma_d ``D435_DISPARITY_SIGMA_PX`` (0.08 px). At 1 m
       with f = 383 px that is 4.2 mm; at 0.5 m 1.0 mm; it grows with z^2.
    2. **Quantisation** to ``quantization_m`` (1 mm, the D435's default depth unit).
    3. **Dropout at depth discontinuities** (off unless ``edge_dropout`` > 0): pixels within
       ``edge_width_px`` of a jump larger than ``edge_threshold_m`` between 4-neighbours (or of
       a pixel without depth) become NaN with probability ``edge_dropout``, which mimics the
       invalid bands stereo matching leaves along object silhouettes.

    Lateral noise, the stereo shadow's one-sidedness and texture dependence are not modelled.
    """

    rng: np.random.Generator
    disparity_sigma_px: float = D435_DISPARITY_SIGMA_PX
    baseline_m: float = D435_BASELINE_M
    quantization_m: float = 0.001
    edge_dropout: float = 0.0
    edge_threshold_m: float = 0.02
    edge_width_px: int = 1
    focal_px: float | None = None

    def sigma_z(self, z: np.ndarray | float, focal_px: float) -> np.ndarray:
        """The axial standard deviation (m) at depth ``z`` (m) for a focal length in pixels."""
        f = self.focal_px if self.focal_px is not None else focal_px
        zz = np.asarray(z, dtype=np.float64)
        return np.asarray(zz * zz * self.disparity_sigma_px / (f * self.baseline_m))

    def edges(self, depth_m: np.ndarray) -> np.ndarray:
        """The pixels near a depth discontinuity (a boolean (H, W) mask)."""
        d = np.asarray(depth_m, dtype=np.float64)
        finite = np.isfinite(d)
        jump = np.zeros(d.shape, dtype=bool)
        for axis in (0, 1):
            a = np.take(d, np.arange(d.shape[axis] - 1), axis=axis)
            b = np.take(d, np.arange(1, d.shape[axis]), axis=axis)
            fa = np.take(finite, np.arange(d.shape[axis] - 1), axis=axis)
            fb = np.take(finite, np.arange(1, d.shape[axis]), axis=axis)
            with np.errstate(invalid="ignore"):
                step = (fa != fb) | (fa & fb & (np.abs(a - b) > self.edge_threshold_m))
            pad_lo = [(0, 0), (0, 0)]
            pad_hi = [(0, 0), (0, 0)]
            pad_lo[axis] = (1, 0)
            pad_hi[axis] = (0, 1)
            jump |= np.pad(step, pad_lo) | np.pad(step, pad_hi)
        grown = jump.copy()
        for _ in range(max(0, self.edge_width_px - 1)):
            g = grown
            grown = g.copy()
            grown[1:, :] |= g[:-1, :]
            grown[:-1, :] |= g[1:, :]
            grown[:, 1:] |= g[:, :-1]
            grown[:, :-1] |= g[:, 1:]
        return grown & finite

    def apply(self, depth_m: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
        """A noisy copy of a metric depth image (float32, NaN kept and dropped pixels NaN)."""
        z = np.asarray(depth_m, dtype=np.float32)
        f = self.focal_px if self.focal_px is not None else intrinsics.fx
        scale = np.float32(self.disparity_sigma_px / (f * self.baseline_m))
        noise = self.rng.standard_normal(z.shape, dtype=np.float32)
        noisy = z + (z * z * scale) * noise
        if self.quantization_m > 0:
            q = np.float32(self.quantization_m)
            noisy = np.round(noisy / q) * q
        if self.edge_dropout > 0:
            near_edge = self.edges(z)
            drop = near_edge & (self.rng.random(z.shape) < self.edge_dropout)
            noisy[drop] = np.nan
        return np.asarray(noisy, dtype=np.float32)


class Camera:
    """A depth camera rendering a ``Scene`` with the scene's renderer (EGL or TinyRenderer).

    ``near``/``far`` (m) bound what is seen; nothing beyond ``far`` has depth. ``noise``, when
    given, is applied to every rendered depth image (the clean one is kept in
    ``Frame.depth_true_m``). ``segmentation=False`` skips the segmentation pass (faster with
    EGL; TinyRenderer computes it anyway).

    ``fast_table`` (default True) applies to TinyRenderer scenes: the scene's table and floor
    are hidden while the objects are rasterised and drawn analytically instead (ray-plane and
    ray-box intersections per pixel, composited by depth), because TinyRenderer spends about
    130 ns on every pixel of every surface it covers: a table filling the view costs 40-60 ms
    a frame, the analytic table 5 ms. Depth and segmentation are exact; the colour is the
    table's flat colour shaded like TinyRenderer's (top faces x0.935, sides x0.65). EGL scenes
    always rasterise everything.
    """

    def __init__(
        self,
        intrinsics: Intrinsics = D435_DEPTH,
        near: float = 0.1,
        far: float = 3.0,
        noise: DepthNoise | None = None,
        *,
        segmentation: bool = True,
        fast_table: bool = True,
    ) -> None:
        if not 0 < near < far:
            raise ValueError(f"need 0 < near < far, got near={near}, far={far}")
        self.intrinsics = intrinsics
        self.near = near
        self.far = far
        self.noise = noise
        self.segmentation = segmentation
        self.fast_table = fast_table
        self.projection_matrix = intrinsics.projection_matrix(near, far)
        # TinyRenderer samples pixel (u, v) at (u - 0.5, v + 0.5) of the frustum it is given
        # (measured: a tilted plane is off by up to 13 mm at 1.8 m otherwise, and right to
        # 6 um with this shift); OpenGL (EGL) samples pixel centres.
        tiny = Intrinsics(
            intrinsics.width,
            intrinsics.height,
            intrinsics.fx,
            intrinsics.fy,
            intrinsics.cx - 0.5,
            intrinsics.cy + 0.5,
        )
        # the depth-buffer value at (1 - _FAR_TOLERANCE) far: at or beyond it, no depth
        z = far * (1.0 - _FAR_TOLERANCE)
        self._d_missing = np.float32((far / (far - near)) * (1.0 - near / z))
        self._projection_lists = {
            "egl": _gl_list(self.projection_matrix),
            "tiny": _gl_list(tiny.projection_matrix(near, far)),
        }

    def render(self, scene: Scene, pose: CameraPose) -> Frame:
        """Render the scene from ``pose``: RGB, metric depth and segmentation."""
        k = self.intrinsics
        view = pose.view_matrix
        flags = 0 if self.segmentation else p.ER_NO_SEGMENTATION_MASK
        backdrop = self.fast_table and scene.renderer == "tiny" and scene.table is not None
        hidden = _backdrop_bodies(scene) if backdrop else []
        for body, rgba_color in hidden:
            p.changeVisualShape(
                body, -1, rgbaColor=[*rgba_color[:3], 0.0], physicsClientId=scene.client
            )
        try:
            _, _, rgba, depth_buffer, seg = p.getCameraImage(
                k.width,
                k.height,
                viewMatrix=_gl_list(view),
                projectionMatrix=self._projection_lists[scene.renderer],
                renderer=scene.pybullet_renderer,
                flags=flags,
                shadow=0,
                physicsClientId=scene.client,
            )
        finally:
            for body, rgba_color in hidden:
                p.changeVisualShape(
                    body, -1, rgbaColor=list(rgba_color), physicsClientId=scene.client
                )
        shape = (k.height, k.width)
        rgb = np.asarray(rgba, dtype=np.uint8).reshape(k.height, k.width, 4)[:, :, :3].copy()
        d = np.asarray(depth_buffer, dtype=np.float32).reshape(shape)
        # TinyRenderer does not clip at the far plane: it clamps what lies beyond to ``far``.
        missing = d >= self._d_missing
        with np.errstate(divide="ignore"):
            depth32 = np.float32(self.far * self.near) / (
                np.float32(self.far) - np.float32(self.far - self.near) * d
            )
        depth32[missing] = np.nan
        if self.segmentation:
            segmentation = np.array(seg, dtype=np.int32).reshape(shape)
            segmentation[missing] = -1
        else:
            segmentation = np.full(shape, -1, dtype=np.int32)
        if backdrop:
            self._draw_backdrop(scene, pose, depth32, segmentation, rgb)
        true_depth: np.ndarray | None = None
        if self.noise is not None:
            true_depth = depth32
            depth32 = self.noise.apply(depth32, k)
        return Frame(
            rgb=rgb,
            depth_m=depth32,
            segmentation=segmentation,
            intrinsics=k,
            pose=pose,
            view_matrix=view,
            projection_matrix=self.projection_matrix,
            near=self.near,
            far=self.far,
            depth_true_m=true_depth,
        )

    def _draw_backdrop(
        self,
        scene: Scene,
        pose: CameraPose,
        depth: np.ndarray,
        segmentation: np.ndarray,
        rgb: np.ndarray,
    ) -> None:
        """Draw the scene's table and floor analytically into the frame's arrays, by depth."""
        assert scene.table is not None
        xr, yr = _rays(self.intrinsics)
        r = pose.rotation.astype(np.float32)
        o = pose.position
        # world direction of each pixel's ray, scaled so that its camera z is 1: t = depth
        d = [xr * r[i, 0] + yr * r[i, 1] + r[i, 2] for i in range(3)]
        inf = np.float32(np.inf)
        top = scene.table_top
        with np.errstate(divide="ignore", invalid="ignore"):
            if scene.table_size is None:
                best = _plane_t(o, d, top)
                kind = np.zeros(depth.shape, dtype=np.int8)  # 0 table top, 1 side, 2 floor
            else:
                cx, cy = scene.table_center
                hx, hy = scene.table_size[0] / 2.0, scene.table_size[1] / 2.0
                lo = (cx - hx, cy - hy, top - FLOOR_DEPTH_M)
                hi = (cx + hx, cy + hy, top)
                best, side = _box_t(o, d, lo, hi)
                kind = side.astype(np.int8)
                if scene.floor_z is not None:
                    floor = _plane_t(o, d, scene.floor_z)
                    nearer = floor < best
                    best = np.where(nearer, floor, best)
                    kind = np.where(nearer, np.int8(2), kind)
            limit = np.float32(self.far * (1.0 - _FAR_TOLERANCE))
            best = np.where((best >= np.float32(self.near)) & (best < limit), best, inf)
            use = best < np.where(np.isnan(depth), inf, depth)
        if not use.any():
            return
        np.copyto(depth, best, where=use)
        if self.segmentation:
            ids = np.array([scene.table, scene.table, scene.floor or -1], dtype=np.int32)
            np.copyto(segmentation, ids[kind], where=use)
        palette = np.array(
            [
                np.asarray(TABLE_RGBA[:3]) * _TOP_SHADE,
                np.asarray(TABLE_RGBA[:3]) * _SIDE_SHADE,
                np.asarray(FLOOR_RGBA[:3]) * _TOP_SHADE,
            ]
        )
        colors = np.clip(np.round(palette * 255.0), 0, 255).astype(np.uint8)
        np.copyto(rgb, colors[kind], where=use[:, :, None])


def _backdrop_bodies(scene: Scene) -> list[tuple[int, tuple[float, float, float, float]]]:
    out = []
    if scene.table is not None:
        out.append((scene.table, TABLE_RGBA))
    if scene.floor is not None:
        out.append((scene.floor, FLOOR_RGBA))
    return out


_TOP_SHADE = 0.935
_SIDE_SHADE = 0.65


def _plane_t(o: np.ndarray, d: list[np.ndarray], z: float) -> np.ndarray:
    """The depth of each ray's hit with the horizontal plane at height z (inf if none)."""
    t = np.float32(z - o[2]) / d[2]
    return np.where(t > 0, t, np.float32(np.inf))


def _box_t(
    o: np.ndarray,
    d: list[np.ndarray],
    lo: tuple[float, float, float],
    hi: tuple[float, float, float],
) -> tuple[np.ndarray, np.ndarray]:
    """Each ray's entry depth into an axis-aligned box (inf if none; slab method), and
    whether it enters through a side face (x or y) rather than the top or bottom."""
    enter: np.ndarray | None = None
    leave: np.ndarray | None = None
    side = np.zeros(d[0].shape, dtype=bool)
    for i in (2, 0, 1):
        t1 = np.float32(lo[i] - o[i]) / d[i]
        t2 = np.float32(hi[i] - o[i]) / d[i]
        t_in = np.fmin(t1, t2)
        t_out = np.fmax(t1, t2)
        if enter is None or leave is None:
            enter, leave = t_in, t_out
            continue
        later = t_in > enter
        side |= later
        enter = np.fmax(enter, t_in)
        leave = np.fmin(leave, t_out)
    assert enter is not None and leave is not None
    hit = (enter <= leave) & (enter > 0)
    return np.where(hit, enter, np.float32(np.inf)), side


def _gl_list(matrix: np.ndarray) -> list[float]:
    """A row-major 4x4 matrix as the column-major list of 16 floats PyBullet takes."""
    return [float(x) for x in matrix.T.reshape(-1)]


@lru_cache(maxsize=8)
def _rays(intrinsics: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
    u = (np.arange(intrinsics.width, dtype=np.float64) - intrinsics.cx) / intrinsics.fx
    v = (np.arange(intrinsics.height, dtype=np.float64) - intrinsics.cy) / intrinsics.fy
    xr, yr = np.meshgrid(u.astype(np.float32), v.astype(np.float32))
    xr.setflags(write=False)
    yr.setflags(write=False)
    return xr, yr


def back_project(frame: Frame, mask: np.ndarray | None = None) -> np.ndarray:
    """The world points (N, 3) of a frame's pixels with depth (and in ``mask``), float32.

    A pixel counts when its depth is finite and positive and, if ``mask`` (a boolean (H, W)
    array, e.g. ``frame.segmentation == body``) is given, when the mask is set. Points are in
    row-major pixel order. The per-pixel rays are computed once per ``Intrinsics``.
    """
    depth = frame.depth_m
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(depth) & (depth > 0)
    if mask is not None:
        if mask.shape != depth.shape:
            raise ValueError(f"the mask is {mask.shape}, the depth image {depth.shape}")
        valid &= mask.astype(bool)
    xr, yr = _rays(frame.intrinsics)
    z = depth[valid].astype(np.float32)
    x = xr[valid]
    y = yr[valid]
    world = frame.pose.world_from_camera
    r = world[:3, :3].astype(np.float32)
    t = world[:3, 3].astype(np.float32)
    # world = R (x z, y z, z) + t, per component (no BLAS call: a threaded matmul of an (N, 3)
    # array competes for the cores with the renderer's threads)
    out = np.empty((len(z), 3), dtype=np.float32)
    for i in range(3):
        out[:, i] = (x * r[i, 0] + y * r[i, 1] + r[i, 2]) * z + t[i]
    return out
