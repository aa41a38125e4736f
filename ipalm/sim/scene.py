"""A seeded PyBullet scene: a table, YCB objects dropped on it, and their poses.

``Scene(seed)`` owns one headless physics client (``pybullet.DIRECT``), gravity -9.81 m/s^2 and a
1/240 s time step. Every random choice (drop orientations, and whatever a caller draws from
``scene.rng``) comes from one ``numpy.random.Generator`` seeded with ``seed``, so a scene built
with the same calls and seed is the same scene.

Rendering: with ``renderer="auto"`` (the default) or ``"egl"`` the scene loads PyBullet's
``eglRenderer`` plugin (headless OpenGL; Mesa's llvmpipe on a machine without a GPU) *before*
any body, as it must be: bodies loaded before the plugin do not render. ``"auto"`` falls back
to the TinyRenderer (software, always available) when the plugin does not load; ``"egl"``
raises instead; ``"tiny"`` never tries. ``scene.renderer`` says which one is in use, and
``ipalm.sim.camera.Camera`` picks the matching ``getCameraImage`` renderer.

Poses: PyBullet reports and resets a base by its inertial frame, which for the YCB models of
``ipalm.sim.assets`` sits at the mesh origin but is rotated onto the principal axes of the
inertia tensor. ``pose`` and ``set_pose`` work in the body's URDF link frame (for those models,
the mesh frame) and undo the inertial offset; use them rather than the raw calls.
"""

from __future__ import annotations

import importlib.util
import math
from collections.abc import Iterable, Sequence
from types import TracebackType
from typing import Literal

import numpy as np
import pybullet as p

from ipalm.graph.rotations import multiply
from ipalm.sim.assets import URDF_FLAGS, ModelError, ObjectModel, silence_stdout

__all__ = [
    "FLOOR_DEPTH_M",
    "FLOOR_RGBA",
    "GRAVITY",
    "TABLE_FRICTION",
    "TABLE_RGBA",
    "TABLE_SIZE_M",
    "TIME_STEP",
    "Renderer",
    "Scene",
    "Vector",
]

GRAVITY = -9.81
TIME_STEP = 1.0 / 240.0
TABLE_SIZE_M = (1.0, 1.0)
"""The default table footprint (x, y), centred on the world origin."""
FLOOR_DEPTH_M = 0.75
"""How far below the table top the floor is (a typical table height)."""
TABLE_FRICTION = 1.0
"""The table's and floor's lateral friction: Bullet multiplies the two bodies' coefficients,
so with 1.0 the object's own coefficient (0.5 for the YCB models) is the contact's."""

TABLE_RGBA = (0.62, 0.50, 0.38, 1.0)
FLOOR_RGBA = (0.35, 0.35, 0.38, 1.0)
_PLANE_VISUAL_HALF_M = 20.0
_SLAB_HALF_THICKNESS_M = 0.05

Renderer = Literal["auto", "egl", "tiny"]
Vector = Sequence[float] | np.ndarray
"""A position (3) or quaternion (4, xyzw): a sequence of floats or a numpy array."""


def _load_egl(client: int) -> int | None:
    """Load the eglRenderer plugin into ``client``; its id, or None when it does not load."""
    spec = importlib.util.find_spec("eglRenderer")
    if spec is None or spec.origin is None:
        return None
    try:
        with silence_stdout():
            plugin = int(p.loadPlugin(spec.origin, "_eglRendererPlugin", physicsClientId=client))
    except p.error:
        return None
    return plugin if plugin >= 0 else None


def _quat_mul(a: Vector, b: Vector) -> tuple[float, float, float, float]:
    return multiply(
        (float(a[0]), float(a[1]), float(a[2]), float(a[3])),
        (float(b[0]), float(b[1]), float(b[2]), float(b[3])),
    )


def _rotate(q: Vector, v: Vector) -> np.ndarray:
    x, y, z, w = q
    u = np.array([x, y, z])
    vec = np.asarray(v, dtype=np.float64)
    return np.asarray(vec + 2.0 * np.cross(u, np.cross(u, vec) + w * vec), dtype=np.float64)


def _conj(q: Vector) -> tuple[float, float, float, float]:
    return (-q[0], -q[1], -q[2], q[3])


class Scene:
    """One headless PyBullet world with a seeded generator; a context manager that disconnects.

    ``client`` is the physics client id (pass it as ``physicsClientId`` to raw PyBullet calls),
    ``rng`` the generator all randomness comes from, ``renderer`` ``"egl"`` or ``"tiny"``,
    ``models`` the ``ObjectModel`` of every body added with ``add`` or ``drop``.
    """

    def __init__(self, seed: int, *, renderer: Renderer = "auto") -> None:
        if renderer not in ("auto", "egl", "tiny"):
            raise ValueError(f"renderer must be 'auto', 'egl' or 'tiny', not {renderer!r}")
        self.seed = seed
        self.rng: np.random.Generator = np.random.default_rng(seed)
        self.client: int = int(p.connect(p.DIRECT))
        self._plugin: int | None = None
        # "auto" is TinyRenderer: with the camera's analytic table it renders 32-36 depth
        # frames/s here against 8-18 for the EGL plugin on llvmpipe (bench/sim.py).
        if renderer == "egl":
            self._plugin = _load_egl(self.client)  # before any body, or they do not render
            if self._plugin is None and renderer == "egl":
                p.disconnect(self.client)
                raise RuntimeError("the eglRenderer plugin of pybullet does not load here")
        self.renderer: Literal["egl", "tiny"] = "egl" if self._plugin is not None else "tiny"
        p.setGravity(0.0, 0.0, GRAVITY, physicsClientId=self.client)
        p.setTimeStep(TIME_STEP, physicsClientId=self.client)
        self.table: int | None = None
        self.floor: int | None = None
        self.floor_z: float | None = None
        self.table_top: float = 0.0
        self.table_center: tuple[float, float] = (0.0, 0.0)
        self.table_size: tuple[float, float] | None = None
        self.models: dict[int, ObjectModel] = {}
        self.steps = 0
        self.last_settle_steps = 0
        self.last_settled = False
        self._inertial: dict[int, tuple[np.ndarray, tuple[float, float, float, float]]] = {}
        self._closed = False

    # -- lifetime ---------------------------------------------------------------------------

    def close(self) -> None:
        """Disconnect the physics client (idempotent)."""
        if self._closed:
            return
        self._closed = True
        with silence_stdout():  # the EGL plugin says goodbye on stdout
            if self._plugin is not None:
                p.unloadPlugin(self._plugin, physicsClientId=self.client)
            p.disconnect(self.client)

    def __enter__(self) -> Scene:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    @property
    def pybullet_renderer(self) -> int:
        """The ``getCameraImage`` renderer constant matching ``renderer``."""
        if self.renderer == "egl":
            return int(p.ER_BULLET_HARDWARE_OPENGL)
        return int(p.ER_TINY_RENDERER)

    @property
    def time(self) -> float:
        """Simulated seconds since the scene was made (steps x the time step)."""
        return self.steps * TIME_STEP

    # -- building ---------------------------------------------------------------------------

    def add_table(
        self,
        height: float = 0.0,
        *,
        size: tuple[float, float] | None = TABLE_SIZE_M,
        center: tuple[float, float] = (0.0, 0.0),
    ) -> int:
        """Add the table whose top is at z = ``height``; its body id.

        With ``size`` (x, y in metres; default 1 x 1 m centred on ``center``) the table is a
        static box reaching from the top down to a floor, an infinite static plane
        ``FLOOR_DEPTH_M`` (0.75 m) below the top, on which whatever falls off lands and comes to
        rest. With ``size=None`` the table is an infinite plane at ``height`` and nothing can
        fall off. Both have lateral friction ``TABLE_FRICTION``. One table per scene; the
        table body's origin is the centre of its top face.

        Visuals are boxes (the EGL plugin draws no plane): the table box, a 40 x 40 m slab for
        a plane. ``ipalm.sim.camera.Camera`` draws the table and floor of a TinyRenderer scene
        analytically instead of rasterising them (see its ``fast_table``).
        """
        if self.table is not None:
            raise RuntimeError("the scene already has a table")
        c = self.client
        cx, cy = float(center[0]), float(center[1])
        far = _PLANE_VISUAL_HALF_M
        t = _SLAB_HALF_THICKNESS_M
        if size is None:
            table = self._static(
                p.createCollisionShape(p.GEOM_PLANE, physicsClientId=c),
                [((far, far, t), (0.0, 0.0, -t))],
                TABLE_RGBA,
                (cx, cy, height),
            )
        else:
            if not (size[0] > 0 and size[1] > 0):
                raise ValueError(f"the table size must be positive, got {size}")
            hx, hy, hz = size[0] / 2.0, size[1] / 2.0, FLOOR_DEPTH_M / 2.0
            box = p.createCollisionShape(
                p.GEOM_BOX,
                halfExtents=(hx, hy, hz),
                collisionFramePosition=(0.0, 0.0, -hz),
                physicsClientId=c,
            )
            table = self._static(
                box, [((hx, hy, hz), (0.0, 0.0, -hz))], TABLE_RGBA, (cx, cy, height)
            )
            self.floor = self._static(
                p.createCollisionShape(p.GEOM_PLANE, physicsClientId=c),
                [((far, far, t), (0.0, 0.0, -t))],
                FLOOR_RGBA,
                (cx, cy, height - FLOOR_DEPTH_M),
            )
            self.floor_z = height - FLOOR_DEPTH_M
            p.changeDynamics(self.floor, -1, lateralFriction=TABLE_FRICTION, physicsClientId=c)
        self.table = table
        p.changeDynamics(self.table, -1, lateralFriction=TABLE_FRICTION, physicsClientId=c)
        self.table_top = float(height)
        self.table_center = (cx, cy)
        self.table_size = None if size is None else (float(size[0]), float(size[1]))
        return self.table

    def _static(
        self,
        shape: int,
        boxes: Sequence[tuple[tuple[float, float, float], tuple[float, float, float]]],
        rgba: tuple[float, float, float, float],
        position: tuple[float, float, float],
    ) -> int:
        """A static body: a collision shape and visual boxes (half extents, offset) at position.

        Boxes, because the EGL plugin draws no plane and no mesh given as vertices; at least
        10 cm thick, because it draws a 2 mm box 1 mm too low.
        """
        c = self.client
        visual = p.createVisualShapeArray(
            shapeTypes=[p.GEOM_BOX] * len(boxes),
            halfExtents=[list(half) for half, _ in boxes],
            visualFramePositions=[list(offset) for _, offset in boxes],
            rgbaColors=[list(rgba)] * len(boxes),
            physicsClientId=c,
        )
        return int(p.createMultiBody(0.0, shape, visual, basePosition=position, physicsClientId=c))

    def add(
        self,
        model: ObjectModel,
        position: Vector,
        orientation: Vector = (0.0, 0.0, 0.0, 1.0),
        *,
        fixed: bool = False,
    ) -> int:
        """Load ``model``'s URDF with its link (mesh) frame at ``position``/``orientation`` (xyzw).

        Uses ``URDF_FLAGS`` (the URDF's computed inertia). Raises ``ModelError`` naming the
        object when PyBullet cannot load it.
        """
        try:
            body = int(
                p.loadURDF(
                    str(model.urdf_path),
                    basePosition=[float(x) for x in position],
                    baseOrientation=[float(x) for x in orientation],
                    useFixedBase=fixed,
                    flags=URDF_FLAGS,
                    physicsClientId=self.client,
                )
            )
        except p.error as exc:
            raise ModelError(
                f"{model.name}: PyBullet cannot load {model.urdf_path}: {exc}"
            ) from exc
        if body < 0:
            raise ModelError(f"{model.name}: PyBullet cannot load {model.urdf_path}")
        self.models[body] = model
        return body

    def random_orientation(self) -> tuple[float, float, float, float]:
        """A rotation drawn uniformly from SO(3) with ``rng``, as a unit quaternion (xyzw)."""
        q = self.rng.standard_normal(4)
        q /= float(np.linalg.norm(q))
        return (float(q[0]), float(q[1]), float(q[2]), float(q[3]))

    def drop(
        self,
        model: ObjectModel,
        xy: tuple[float, float] = (0.0, 0.0),
        *,
        random_orientation: bool = True,
        random_yaw: bool = False,
        clearance: float = 0.01,
    ) -> int:
        """Load ``model`` above the table at ``xy`` and let go; its body id.

        The orientation is drawn uniformly with ``rng``; or, when ``random_orientation`` is
        False, it is the scan's own (upright), turned about the vertical by a yaw drawn
        uniformly with ``rng`` when ``random_yaw``. The centre of mass starts
        ``bounding_radius_m + clearance`` above the table top (z = 0 without a table), so no
        orientation starts in contact. Call ``settle`` to let it come to rest.
        """
        if random_orientation:
            orientation = self.random_orientation()
        elif random_yaw:
            yaw = float(self.rng.uniform(0.0, 2.0 * math.pi))
            orientation = (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))
        else:
            orientation = (0.0, 0.0, 0.0, 1.0)
        z = self.table_top + model.bounding_radius_m + clearance
        return self.add(model, (xy[0], xy[1], z), orientation)

    def remove(self, body: int) -> None:
        """Remove a body from the world."""
        p.removeBody(body, physicsClientId=self.client)
        self.models.pop(body, None)
        self._inertial.pop(body, None)

    # -- stepping ---------------------------------------------------------------------------

    def step(self, n: int = 1) -> None:
        """Advance the simulation by ``n`` time steps of 1/240 s."""
        for _ in range(n):
            p.stepSimulation(physicsClientId=self.client)
        self.steps += n

    def _dynamic_bodies(self) -> list[int]:
        bodies = []
        for i in range(p.getNumBodies(physicsClientId=self.client)):
            body = int(p.getBodyUniqueId(i, physicsClientId=self.client))
            if p.getDynamicsInfo(body, -1, physicsClientId=self.client)[0] > 0:
                bodies.append(body)
        return bodies

    def settle(
        self,
        max_steps: int = 2000,
        *,
        bodies: Iterable[int] | None = None,
        linear_tol: float = 2e-3,
        angular_tol: float = 2e-2,
    ) -> None:
        """Step until every moving body is at rest, or ``max_steps`` steps have passed.

        At rest: every base (of ``bodies``, by default every body with a mass) moved slower
        than ``linear_tol`` m/s and turned slower than ``angular_tol`` rad/s over each of three
        10-step windows in a row (so the top of a bounce does not count). Speeds are measured
        from the change of pose, not from PyBullet's velocities, which keep their last value
        when Bullet puts a body to sleep. Sets ``last_settle_steps`` and ``last_settled``
        (False when ``max_steps`` ran out). Bullet's contact solver can keep a light body
        rocking on an edge in a tiny limit cycle (seen once in 96 drops: the foam brick,
        3 mrad and 0.08 mm every 20 steps); settle then runs to ``max_steps`` although the body
        goes nowhere.
        """
        watched = list(bodies) if bodies is not None else self._dynamic_bodies()
        c = self.client

        def poses() -> list[tuple[np.ndarray, np.ndarray]]:
            out = []
            for body in watched:
                pos, orn = p.getBasePositionAndOrientation(body, physicsClientId=c)
                out.append((np.asarray(pos), np.asarray(orn)))
            return out

        calm = 0
        taken = 0
        self.last_settled = False
        before = poses()
        while taken < max_steps:
            n = min(10, max_steps - taken)
            self.step(n)
            taken += n
            after = poses()
            dt = n * TIME_STEP
            still = True
            for (p0, q0), (p1, q1) in zip(before, after, strict=True):
                turned = 2.0 * math.acos(min(1.0, abs(float(np.dot(q0, q1)))))
                if float(np.linalg.norm(p1 - p0)) > linear_tol * dt or turned > angular_tol * dt:
                    still = False
                    break
            before = after
            calm = calm + 1 if still else 0
            if calm >= 3:
                self.last_settled = True
                break
        self.last_settle_steps = taken

    # -- state ------------------------------------------------------------------------------

    def _local_inertial(self, body: int) -> tuple[np.ndarray, tuple[float, float, float, float]]:
        cached = self._inertial.get(body)
        if cached is None:
            info = p.getDynamicsInfo(body, -1, physicsClientId=self.client)
            q = tuple(float(x) for x in info[4])
            cached = (np.asarray(info[3], dtype=np.float64), (q[0], q[1], q[2], q[3]))
            self._inertial[body] = cached
        return cached

    def pose(self, body: int) -> tuple[np.ndarray, np.ndarray]:
        """The body's URDF link frame in the world: position (3,) and quaternion xyzw (4,).

        For a YCB model the link frame is the mesh frame and its origin the centre of mass.
        """
        pos, orn = p.getBasePositionAndOrientation(body, physicsClientId=self.client)
        local_pos, local_orn = self._local_inertial(body)
        # world_inertial = world_link * local_inertial, so world_link = world_inertial * inv
        link_orn = _quat_mul(orn, _conj(local_orn))
        link_pos = np.asarray(pos, dtype=np.float64) - _rotate(link_orn, local_pos)
        q = np.asarray(link_orn, dtype=np.float64)
        return link_pos, q / np.linalg.norm(q)

    def set_pose(
        self,
        body: int,
        position: Vector,
        orientation: Vector = (0.0, 0.0, 0.0, 1.0),
        *,
        zero_velocity: bool = True,
    ) -> None:
        """Put the body's URDF link frame at ``position``/``orientation`` (xyzw); stop it."""
        local_pos, local_orn = self._local_inertial(body)
        link_orn = tuple(float(x) for x in orientation)
        orn = _quat_mul(link_orn, local_orn)
        pos = np.asarray(position, dtype=np.float64) + _rotate(link_orn, local_pos)
        p.resetBasePositionAndOrientation(
            body, pos.tolist(), list(orn), physicsClientId=self.client
        )
        if zero_velocity:
            p.resetBaseVelocity(body, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], physicsClientId=self.client)

    def center_of_mass(self, body: int) -> np.ndarray:
        """The base's centre of mass in the world (PyBullet's base position)."""
        pos, _ = p.getBasePositionAndOrientation(body, physicsClientId=self.client)
        return np.asarray(pos, dtype=np.float64)

    def aabb(self, body: int) -> tuple[np.ndarray, np.ndarray]:
        """The world axis-aligned bounding box (min, max) of all the body's links.

        PyBullet's box of a rotated compound is conservative (up to centimetres): it bounds
        each convex part's own box, so it is no measure of the object's size.
        """
        lo = np.full(3, np.inf)
        hi = np.full(3, -np.inf)
        for link in range(-1, p.getNumJoints(body, physicsClientId=self.client)):
            a, b = p.getAABB(body, link, physicsClientId=self.client)
            lo = np.minimum(lo, a)
            hi = np.maximum(hi, b)
        return lo, hi

    def on_table(self, body: int) -> bool:
        """Whether the body's centre of mass is above the table top and over its footprint.

        False when it fell off (onto the floor) or sank below the top. Raises RuntimeError in a
        scene without a table.
        """
        if self.table is None:
            raise RuntimeError("the scene has no table: call add_table first")
        com = self.center_of_mass(body)
        if not com[2] > self.table_top:
            return False
        if self.table_size is None:
            return True
        dx = abs(com[0] - self.table_center[0])
        dy = abs(com[1] - self.table_center[1])
        return bool(dx <= self.table_size[0] / 2.0 and dy <= self.table_size[1] / 2.0)
