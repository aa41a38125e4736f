"""A simulated parallel-jaw gripper with the Robotiq 2F-85's geometry and a wrist F/T sensor.

Geometry (approximate public specifications of the Robotiq 2F-85, from Robotiq's product sheet
and instruction manual; the real finger is a four-bar linkage, modelled here as two prismatic
jaws that stay parallel):

* stroke 85 mm (each jaw travels 42.5 mm), grip force 20-235 N, closing speed 20-150 mm/s,
  mass about 0.9 kg (here 0.92 kg: palm 0.6, bracket 0.15, fingers 2 x 0.05, wrist and
  sensor plate 0.12);
* finger pads about 22 mm wide and 38 mm long (``PAD_WIDTH``, ``PAD_LENGTH``), drawn as boxes
  8 mm thick; a pad's *collision* surface is a 2 x 3 grid of 4 mm spheres whose inner
  surfaces lie in the pad's face (``pad_contact_grid``), so a pad touches anything it presses
  flat at exactly six points whatever the object's triangulation; a 20 mm proximal phalanx
  sits above each pad, recessed 10 mm so that only the pads touch what is grasped;
* a palm (the gripper body) of 75 x 150 x 60 mm (``PALM_SIZE``).

The tool frame (TCP) sits midway between the two pads' centres: +z points from the palm toward
the fingertips (the approach direction), +y is the closing axis (the "left" jaw sits at +y and
moves toward -y), +x runs along the pads' width. ``DOWN`` points the fingers straight down.

**L-shaped wrist.** The gripper hangs from its wrist through an L-shaped bracket: the wrist
and its force/torque sensor sit ``lever_arm`` metres (default 0.1) from the TCP along the
tool's +x axis and ``WRIST_HEIGHT`` (0.14 m) above it. A load m at the TCP, with the tool
pointing down, adds ``m g lever_arm`` to the torque about the sensor's y axis. The wrist is
the base link of a free-floating multibody, held by a fixed constraint (``JOINT_FIXED``,
maximal force ``CONSTRAINT_FORCE`` = 300 N) whose pivot is the TCP; ``move_to`` moves it
with ``changeConstraint``.

**The F/T sensor** is PyBullet's joint force/torque sensor (``enableJointForceTorqueSensor``) on
the fixed joint ``ft_sensor`` between the wrist and a 20 g sensor plate, to which the bracket
is fixed. PyBullet reports a joint's reaction wrench about the child link's centre of mass, so
the plate's centre of mass is put at the sensor origin. ``wrist_wrench`` returns the negated
``jointReactionForces``, i.e. the wrench the tool side (plate, bracket, palm, fingers and
whatever they hold) exerts on the wrist, about the sensor origin, in the sensor frame (axes
parallel to the tool's), in N and N·m: what a real sensor between wrist and tool reads, with
a hanging load giving +Fz along the tool axis. Empty and pointing down it reads Fz = 0.87 kg g
and My = 0.85 kg g lever_arm (everything but the plate hangs at the TCP's x).

**Jaw control.** ``close`` drives each jaw along a speed-limited position ramp with the motor
force limited to the grip force, and once both jaws touch something switches them to force
control (``TORQUE_CONTROL``, the grip force exactly): PyBullet's position and velocity motors
deliver only about half their force limit when both push on a rigid body (the solver splits
the load and the pair drifts sideways). The force is re-applied before every step, so advance
time with ``Gripper.step`` (or its blocking methods) while it grips, not ``Scene.step``.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import pybullet as p

STROKE = 0.085
"""Maximal opening between the pads (m)."""
JAW_TRAVEL = STROKE / 2
PAD_WIDTH = 0.022
PAD_LENGTH = 0.038
PAD_THICKNESS = 0.008
PAD_SPHERE_RADIUS = PAD_THICKNESS / 2
PAD_GRID = (2, 3)
"""Contact spheres per pad across its width and along its length (see ``pad_contact_grid``)."""
PROXIMAL_LENGTH = 0.020
PROXIMAL_RECESS = 0.010
PALM_SIZE = (0.075, 0.150, 0.060)
WRIST_HEIGHT = 0.14
"""Height of the sensor origin above the TCP, along -z of the tool frame (m)."""
DEFAULT_LEVER_ARM = 0.10
CONSTRAINT_FORCE = 300.0
FINGER_FRICTION = 1.0
PALM_MASS = 0.6
BRACKET_MASS = 0.15
FINGER_MASS = 0.05
WRIST_MASS = 0.1
SENSOR_PLATE_MASS = 0.02

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]


@dataclass(frozen=True)
class Jaw:
    """The dimensions of a simulated parallel jaw (m), by default the 2F-85's constants above.

    Any other gripper of the registry is simulated with its own stroke, pads, fingers and palm
    (``ipalm.grasping.candidates.GripperGeometry`` carries the same field names, and
    ``Jaw.like`` copies them); masses, wrist and pad thickness stay the 2F-85's.
    """

    stroke: float = STROKE
    pad_width: float = PAD_WIDTH
    pad_length: float = PAD_LENGTH
    pad_thickness: float = PAD_THICKNESS
    proximal_length: float = PROXIMAL_LENGTH
    proximal_recess: float = PROXIMAL_RECESS
    palm_size: tuple[float, float, float] = PALM_SIZE

    @property
    def travel(self) -> float:
        """How far each jaw moves from open to closed (m): half the stroke."""
        return self.stroke / 2

    @classmethod
    def like(cls, geometry: Any) -> Jaw:
        """A jaw with the dimensions of any object carrying this class's field names."""
        return cls(
            stroke=float(geometry.stroke),
            pad_width=float(geometry.pad_width),
            pad_length=float(geometry.pad_length),
            pad_thickness=float(geometry.pad_thickness),
            proximal_length=float(geometry.proximal_length),
            proximal_recess=float(geometry.proximal_recess),
            palm_size=tuple(float(v) for v in geometry.palm_size),  # type: ignore[arg-type]
        )


JAW_2F85 = Jaw()
"""The Robotiq 2F-85's jaw (the registry's ``robotiq_2f85``)."""

DOWN: Quat = (1.0, 0.0, 0.0, 0.0)
"""Tool orientation with the fingers pointing straight down (rotation of pi about world x)."""


class SceneLike(Protocol):
    """What the gripper needs of ``ipalm.sim.scene.Scene``."""

    @property
    def client(self) -> int:
        """The PyBullet client id."""
        ...

    def step(self, n: int = 1) -> None:
        """Advance the simulation by ``n`` steps."""
        ...


def _box_inertia(mass: float, size: Sequence[float]) -> tuple[float, float, float]:
    x, y, z = size
    return (
        mass * (y * y + z * z) / 12,
        mass * (x * x + z * z) / 12,
        mass * (x * x + y * y) / 12,
    )


def _fmt(values: Sequence[float]) -> str:
    return " ".join(f"{v:.6f}" for v in values)


def _box(origin: Sequence[float], size: Sequence[float], collide: bool) -> str:
    geometry = f'<geometry><box size="{_fmt(size)}"/></geometry>'
    xml = f'<visual><origin xyz="{_fmt(origin)}"/>{geometry}</visual>'
    if collide:
        xml += f'<collision><origin xyz="{_fmt(origin)}"/>{geometry}</collision>'
    return xml


def _inertial(mass: float, origin: Sequence[float], size: Sequence[float]) -> str:
    ixx, iyy, izz = _box_inertia(mass, size)
    return (
        f'<inertial><origin xyz="{_fmt(origin)}"/><mass value="{mass}"/>'
        f'<inertia ixx="{ixx:.8f}" iyy="{iyy:.8f}" izz="{izz:.8f}" ixy="0" ixz="0" iyz="0"/>'
        "</inertial>"
    )


def pad_contact_grid(jaw: Jaw = JAW_2F85) -> list[tuple[float, float]]:
    """The (x, z) centres, in the finger frame, of the spheres that make up a pad's surface.

    A pad's collision shape is a grid of ``PAD_GRID`` spheres of radius ``PAD_SPHERE_RADIUS``
    whose inner surfaces lie in the pad's face plane. Bullet gives one contact point per
    sphere, so a pad pressed on anything the spheres all reach touches at exactly
    ``PAD_GRID[0] * PAD_GRID[1]`` points, whatever the object's mesh; a flat box collision
    gave one to four points depending on the scan's faces, which made a soft object's
    squeeze stiffness depend on its triangulation.
    """
    nx, nz = PAD_GRID
    r = PAD_SPHERE_RADIUS
    xs = np.linspace(-(jaw.pad_width / 2 - r), jaw.pad_width / 2 - r, nx)
    zs = np.linspace(-(jaw.pad_length / 2 - r), jaw.pad_length / 2 - r, nz)
    return [(float(x), float(z)) for z in zs for x in xs]


def gripper_urdf(lever_arm: float = DEFAULT_LEVER_ARM, jaw: Jaw = JAW_2F85) -> str:
    """The gripper's URDF as a string, for a wrist ``lever_arm`` metres from the TCP along +x
    and the jaw's dimensions.

    Link frames: ``wrist`` (the base) and ``bracket`` have their origin at the sensor origin
    ``(lever_arm, 0, -WRIST_HEIGHT)`` in the tool frame; the fingers' origins sit at the TCP
    height on their own side. All axes are parallel to the tool frame's.
    """
    if not 0.0 <= lever_arm <= 0.5:
        raise ValueError(f"lever_arm must be in [0, 0.5] m, got {lever_arm}")
    sx = -lever_arm  # TCP x in the sensor frame
    sz = WRIST_HEIGHT  # TCP z in the sensor frame
    palm_size = jaw.palm_size
    palm_bottom = -jaw.pad_length / 2 - jaw.proximal_length
    palm_centre = (sx, 0.0, sz + palm_bottom - palm_size[2] / 2)
    palm_top = sz + palm_bottom - palm_size[2]
    post = (0.03, 0.03, max(palm_top, 0.01))
    arm_len = max(lever_arm, 0.01)
    arm = (arm_len, 0.03, 0.03)
    wrist = (0.06, 0.06, 0.03)
    plate = (0.06, 0.06, 0.01)
    bracket_xml = (
        _box(palm_centre, palm_size, collide=True)
        + _box((sx, 0.0, post[2] / 2), post, collide=False)
        + _box((sx / 2, 0.0, 0.015), arm, collide=False)
    )
    bracket_inertial = (
        f'<inertial><origin xyz="{_fmt(palm_centre)}"/><mass value="{PALM_MASS + BRACKET_MASS}"/>'
        + '<inertia ixx="{:.8f}" iyy="{:.8f}" izz="{:.8f}" ixy="0" ixz="0" iyz="0"/>'.format(
            *_box_inertia(PALM_MASS + BRACKET_MASS, palm_size)
        )
        + "</inertial>"
    )
    pad = (jaw.pad_width, jaw.pad_thickness, jaw.pad_length)
    prox = (jaw.pad_width, jaw.pad_thickness, jaw.proximal_length)
    prox_z = -jaw.pad_length / 2 - jaw.proximal_length / 2

    def spheres(side: float) -> str:
        return "".join(
            f'<collision><origin xyz="{_fmt((x, side * PAD_SPHERE_RADIUS, z))}"/>'
            f'<geometry><sphere radius="{PAD_SPHERE_RADIUS:.6f}"/></geometry></collision>'
            for x, z in pad_contact_grid(jaw)
        )

    def finger(name: str, side: float) -> str:
        # link origin: the pad's inner face centre when open; the pad extends outward (side).
        pad_c = (0.0, side * jaw.pad_thickness / 2, 0.0)
        prox_c = (0.0, side * (jaw.pad_thickness / 2 + jaw.proximal_recess), prox_z)
        return (
            f'<link name="{name}">{_inertial(FINGER_MASS, pad_c, pad)}'
            f'<visual><origin xyz="{_fmt(pad_c)}"/><geometry><box size="{_fmt(pad)}"/>'
            "</geometry></visual>"
            f"{spheres(side)}"
            f"{_box(prox_c, prox, collide=True)}</link>"
            f'<joint name="{name}_joint" type="prismatic"><parent link="bracket"/>'
            f'<child link="{name}"/><origin xyz="{_fmt((sx, side * jaw.travel, sz))}"/>'
            f'<axis xyz="0 {-side:.1f} 0"/>'
            f'<limit lower="0" upper="{jaw.travel:.6f}" effort="235" velocity="0.15"/></joint>'
        )

    return (
        '<?xml version="1.0"?>\n<robot name="ipalm_2f85">'
        f'<link name="wrist">{_inertial(WRIST_MASS, (0, 0, 0), wrist)}'
        f"{_box((0, 0, -wrist[2] / 2), wrist, collide=False)}</link>"
        f'<link name="bracket">{bracket_inertial}{bracket_xml}</link>'
        f'<link name="sensor_plate">{_inertial(SENSOR_PLATE_MASS, (0, 0, 0), plate)}</link>'
        '<joint name="ft_sensor" type="fixed"><parent link="wrist"/>'
        '<child link="sensor_plate"/><origin xyz="0 0 0"/></joint>'
        '<joint name="tool_flange" type="fixed"><parent link="sensor_plate"/>'
        '<child link="bracket"/><origin xyz="0 0 0"/></joint>'
        f"{finger('left_finger', 1.0)}{finger('right_finger', -1.0)}"
        "</robot>\n"
    )


def _urdf_file(lever_arm: float, jaw: Jaw = JAW_2F85) -> Path:
    """The URDF written once per geometry to ``<tmp>/ipalm-sim/gripper-<hash>.urdf``."""
    text = gripper_urdf(lever_arm, jaw)
    digest = hashlib.sha256(text.encode()).hexdigest()[:16]
    folder = Path(tempfile.gettempdir()) / "ipalm-sim"
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"gripper-{digest}.urdf"
    if not path.exists():
        fd, tmp = tempfile.mkstemp(prefix=".gripper-", suffix=".tmp", dir=folder)
        with os.fdopen(fd, "w") as handle:
            handle.write(text)
        os.replace(tmp, path)
    return path


class Gripper:
    """A free-floating parallel-jaw gripper (Robotiq 2F-85 geometry) with a wrist F/T sensor.

    ``position``/``orientation`` are the TCP's world pose (orientation as an xyzw quaternion);
    the default orientation points the fingers straight down (tool +z = world -z, tool +x =
    world +x). The gripper starts open.
    """

    SENSOR_JOINT = 0
    LEFT = 2
    RIGHT = 3

    def __init__(
        self,
        scene: SceneLike,
        position: Sequence[float] = (0.0, 0.0, 0.5),
        orientation: Sequence[float] | None = None,
        *,
        lever_arm: float = DEFAULT_LEVER_ARM,
        jaw: Jaw = JAW_2F85,
    ) -> None:
        self.scene = scene
        self.jaw = jaw
        self.client = scene.client
        self.lever_arm = float(lever_arm)
        self._tcp_in_wrist: Vec3 = (-self.lever_arm, 0.0, WRIST_HEIGHT)
        orn = tuple(orientation) if orientation is not None else DOWN
        pos = tuple(float(v) for v in position)
        wrist_pos, wrist_orn = p.multiplyTransforms(
            pos, orn, *p.invertTransform(self._tcp_in_wrist, (0, 0, 0, 1))
        )
        self.body: int = p.loadURDF(
            str(_urdf_file(self.lever_arm, jaw)),
            wrist_pos,
            wrist_orn,
            flags=p.URDF_USE_INERTIA_FROM_FILE,
            physicsClientId=self.client,
        )
        cid = self.client
        params: dict[str, Any] = p.getPhysicsEngineParameters(physicsClientId=cid)
        self._dt = float(params["fixedTimeStep"])
        p.enableJointForceTorqueSensor(self.body, self.SENSOR_JOINT, True, physicsClientId=cid)
        for link in range(-1, 4):
            p.changeDynamics(
                self.body, link, linearDamping=0.0, angularDamping=0.0, physicsClientId=cid
            )
        for link in (self.LEFT, self.RIGHT):
            p.changeDynamics(self.body, link, lateralFriction=FINGER_FRICTION, physicsClientId=cid)
        self.constraint: int = p.createConstraint(
            self.body,
            -1,
            -1,
            -1,
            p.JOINT_FIXED,
            (0, 0, 0),
            parentFramePosition=self._tcp_in_wrist,
            childFramePosition=pos,
            childFrameOrientation=orn,
            physicsClientId=cid,
        )
        p.changeConstraint(self.constraint, maxForce=CONSTRAINT_FORCE, physicsClientId=cid)
        self._target_pos: Vec3 = (float(pos[0]), float(pos[1]), float(pos[2]))
        self._target_orn: Quat = (float(orn[0]), float(orn[1]), float(orn[2]), float(orn[3]))
        self._force = 40.0
        self._speed = 0.05
        self._mode = "position"
        self._grip_on_contact = True
        self._ramp: dict[int, float] = {self.LEFT: 0.0, self.RIGHT: 0.0}
        self.open(wait=False)

    # -- time --------------------------------------------------------------------------------
    @property
    def dt(self) -> float:
        """The simulation time step (s), read from the physics client when the gripper was made."""
        return self._dt

    def _steps(self, seconds: float) -> int:
        return max(1, round(seconds / self.dt))

    # -- jaws --------------------------------------------------------------------------------
    # Jaw control, applied before every step by ``step``. PyBullet's position and velocity
    # motors do not deliver their force limit when both jaws push on a rigid body (the solver
    # splits the load and the pair drifts), so a closing jaw follows a moving position target
    # (a speed-limited ramp) until both jaws touch something, and then presses with exactly the
    # grip force (TORQUE_CONTROL, re-applied every step because PyBullet clears it).

    def _apply_controller(self) -> None:
        cid = self.client
        if self._mode == "ramp":
            rate = self._speed / 2 * self.dt
            left, right = self._touch_any()
            for joint in (self.LEFT, self.RIGHT):
                self._ramp[joint] = min(self._ramp[joint] + rate, self.jaw.travel)
            if self._grip_on_contact and left and right:
                self._mode = "force"
                for joint in (self.LEFT, self.RIGHT):
                    p.setJointMotorControl2(
                        self.body,
                        joint,
                        p.VELOCITY_CONTROL,
                        targetVelocity=0.0,
                        force=0.0,
                        physicsClientId=cid,
                    )
            else:
                for joint in (self.LEFT, self.RIGHT):
                    p.setJointMotorControl2(
                        self.body,
                        joint,
                        p.POSITION_CONTROL,
                        targetPosition=self._ramp[joint],
                        targetVelocity=self._speed / 2,
                        force=self._force,
                        positionGain=0.1,
                        velocityGain=1.0,
                        physicsClientId=cid,
                    )
        if self._mode == "force":
            for joint in (self.LEFT, self.RIGHT):
                p.setJointMotorControl2(
                    self.body, joint, p.TORQUE_CONTROL, force=self._force, physicsClientId=cid
                )

    def step(self, n: int = 1) -> None:
        """Advance the simulation ``n`` steps, applying the jaw controller before each.

        Use this (or the gripper's blocking methods) rather than ``scene.step`` while the jaws
        close or grip: the grip force is re-applied every step, and ``scene.step`` alone lets
        a gripping jaw go limp.
        """
        for _ in range(n):
            self._apply_controller()
            self.scene.step(1)

    def _touch_any(self) -> tuple[bool, bool]:
        out = []
        for link in (self.LEFT, self.RIGHT):
            contacts = p.getContactPoints(
                bodyA=self.body, linkIndexA=link, physicsClientId=self.client
            )
            out.append(any((c[8] <= 0.0 or c[9] > 0.0) and c[2] != self.body for c in contacts))
        return out[0], out[1]

    @property
    def mode(self) -> str:
        """The jaw controller: ``"position"`` (opening/holding), ``"ramp"`` or ``"force"``."""
        return self._mode

    def open(self, *, speed: float = 0.15, wait: bool = True, timeout: float = 1.5) -> float:
        """Open the jaws fully (``speed``: rate of change of the opening, m/s); returns width."""
        self._mode = "position"
        for joint in (self.LEFT, self.RIGHT):
            p.setJointMotorControl2(
                self.body,
                joint,
                p.POSITION_CONTROL,
                targetPosition=0.0,
                force=100.0,
                maxVelocity=speed / 2,
                physicsClientId=self.client,
            )
        if wait:
            self._wait_jaws(timeout)
        return self.width()

    def close(
        self,
        force: float = 40.0,
        speed: float = 0.05,
        *,
        wait: bool = True,
        timeout: float = 3.0,
        grip: bool = True,
    ) -> float:
        """Close the jaws at ``speed`` m/s (rate of change of the width) with ``force`` N per jaw.

        Each jaw follows a position target that moves inward at ``speed / 2`` with the motor
        force limited to ``force``; once both jaws touch something (and ``grip``), they switch
        to force control and each presses with exactly ``force`` (the grip force). With
        ``wait`` the simulation runs until the jaws stop moving (or ``timeout`` s); returns
        the width then. Without ``wait``, advance time with ``step``.
        """
        if force <= 0 or speed <= 0:
            raise ValueError("force and speed must be positive")
        self._force = float(force)
        self._speed = float(speed)
        self._grip_on_contact = grip
        self._mode = "ramp"
        left, right = self.jaw_positions()
        self._ramp = {self.LEFT: left, self.RIGHT: right}
        if wait:
            self._wait_jaws(timeout)
        return self.width()

    def _wait_jaws(self, timeout: float) -> None:
        still = 0
        for _ in range(self._steps(timeout)):
            self.step(1)
            v = max(abs(self._joint(j)[1]) for j in (self.LEFT, self.RIGHT))
            still = still + 1 if v < 1e-3 else 0
            if still >= 10:
                return

    def _joint(self, joint: int) -> tuple[float, float]:
        state = p.getJointState(self.body, joint, physicsClientId=self.client)
        return float(state[0]), float(state[1])

    def jaw_positions(self) -> tuple[float, float]:
        """How far each jaw (left, right) has travelled inward from fully open (m)."""
        return self._joint(self.LEFT)[0], self._joint(self.RIGHT)[0]

    def width(self) -> float:
        """The opening between the two pads (m): the jaw's stroke open, 0 closed."""
        left, right = self.jaw_positions()
        return self.jaw.stroke - left - right

    def motor_forces(self) -> tuple[float, float]:
        """The force each jaw's motor applied in the last step (N, positive = closing)."""
        out = []
        for joint in (self.LEFT, self.RIGHT):
            state = p.getJointState(self.body, joint, physicsClientId=self.client)
            out.append(float(state[3]))
        return out[0], out[1]

    # -- contacts ----------------------------------------------------------------------------
    def contacts(self, body: int) -> list[tuple[int, float, float]]:
        """Touching contacts between the fingers and ``body``: ``(finger link, normal force N,
        contact distance m)`` each.

        ``getContactPoints`` also reports near misses (points within the contact-breaking
        threshold, with a positive distance and no force). A point is touching when its distance
        is <= 0 or it carries a normal force: Bullet's solver already pushes at a few hundredths
        of a millimetre of separation, so "distance <= 0" alone misses loaded contacts.
        """
        out = []
        for link in (self.LEFT, self.RIGHT):
            for c in p.getContactPoints(
                self.body, body, linkIndexA=link, physicsClientId=self.client
            ):
                if c[8] <= 0.0 or c[9] > 0.0:
                    out.append((link, float(c[9]), float(c[8])))
        return out

    def finger_forces(self, body: int) -> float:
        """The sum of the normal forces of the touching contacts between the pads and ``body``."""
        return sum(force for _, force, _ in self.contacts(body))

    def touching(self, body: int) -> tuple[bool, bool]:
        """Whether the left and the right finger touch ``body`` (see ``contacts``)."""
        links = {link for link, _, _ in self.contacts(body)}
        return self.LEFT in links, self.RIGHT in links

    # -- motion ------------------------------------------------------------------------------
    def pose(self) -> tuple[Vec3, Quat]:
        """The TCP's current world pose (position, xyzw quaternion)."""
        wpos, worn = p.getBasePositionAndOrientation(self.body, physicsClientId=self.client)
        pos, orn = p.multiplyTransforms(wpos, worn, self._tcp_in_wrist, (0, 0, 0, 1))
        return (pos[0], pos[1], pos[2]), (orn[0], orn[1], orn[2], orn[3])

    def target(self) -> tuple[Vec3, Quat]:
        """The TCP pose the constraint currently holds."""
        return self._target_pos, self._target_orn

    def set_target(self, position: Sequence[float], orientation: Sequence[float]) -> None:
        """Move the constraint's target at once (no stepping)."""
        self._target_pos = (float(position[0]), float(position[1]), float(position[2]))
        o = orientation
        self._target_orn = (float(o[0]), float(o[1]), float(o[2]), float(o[3]))
        p.changeConstraint(
            self.constraint,
            jointChildPivot=self._target_pos,
            jointChildFrameOrientation=self._target_orn,
            maxForce=CONSTRAINT_FORCE,
            physicsClientId=self.client,
        )

    def move_to(
        self,
        position: Sequence[float],
        orientation: Sequence[float] | None = None,
        duration: float = 1.0,
        *,
        settle: float = 0.1,
    ) -> None:
        """Move the TCP to a world pose along a straight line (slerp for the orientation).

        The target follows a smooth (minimum-jerk) profile over ``duration`` s, then the
        simulation runs ``settle`` s more with the target at the goal.
        """
        start_pos, start_orn = self.target()
        goal_orn = tuple(orientation) if orientation is not None else start_orn
        n = self._steps(duration)
        a = np.asarray(start_pos)
        b = np.asarray(position, dtype=float)
        for i in range(1, n + 1):
            s = i / n
            s = 10 * s**3 - 15 * s**4 + 6 * s**5
            orn = p.getQuaternionSlerp(start_orn, goal_orn, s)
            self.set_target(tuple(a + (b - a) * s), orn)
            self.step(1)
        if settle > 0:
            self.step(self._steps(settle))

    # -- sensor ------------------------------------------------------------------------------
    def wrist_wrench(self) -> np.ndarray:
        """The wrist F/T sensor's reading ``[Fx, Fy, Fz, Mx, My, Mz]`` (N, N·m), sensor frame.

        Noise-free: the simulated sensor noise is added by the actions (``ipalm.sim.actions``).
        """
        state = p.getJointState(self.body, self.SENSOR_JOINT, physicsClientId=self.client)
        return -np.asarray(state[2], dtype=float)

    def remove(self) -> None:
        """Remove the gripper and its constraint from the simulation."""
        p.removeConstraint(self.constraint, physicsClientId=self.client)
        p.removeBody(self.body, physicsClientId=self.client)
