"""Primitive bodies on a scene's table, for the simulation tests."""

from __future__ import annotations

import pybullet as p

from ipalm.sim.scene import Scene


def add_box(scene: Scene, half: tuple[float, float, float], yaw: float, mass: float = 0.2) -> int:
    """A box of half-extents ``half`` standing on the table at the origin, turned by ``yaw``
    (friction 0.5), settled; its body id."""
    c = scene.client
    shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=c)
    visual = p.createVisualShape(p.GEOM_BOX, halfExtents=half, physicsClientId=c)
    body = int(
        p.createMultiBody(
            mass,
            shape,
            visual,
            basePosition=(0.0, 0.0, scene.table_top + half[2] + 0.001),
            baseOrientation=p.getQuaternionFromEuler((0.0, 0.0, yaw)),
            physicsClientId=c,
        )
    )
    p.changeDynamics(body, -1, lateralFriction=0.5, physicsClientId=c)
    scene.settle()
    return body
