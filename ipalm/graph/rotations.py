"""Euler angles to unit quaternions, for the 12 proper and Tait-Bryan axis orders.

The convention is scipy's: lowercase axes (``"xyz"``) are extrinsic rotations about the fixed
frame's axes, uppercase (``"XYZ"``) intrinsic rotations about the moving frame's axes.
Quaternions are (x, y, z, w). The tests check every order against ``scipy.spatial.transform``.
A closed form is used because it is about 50 times faster than building a scipy ``Rotation``
per pose, which dominated the time of an upload.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

Quaternion = tuple[float, float, float, float]
_AXIS = {"x": 0, "y": 1, "z": 2}


def multiply(a: Quaternion, b: Quaternion) -> Quaternion:
    """The Hamilton product a * b (apply b first, then a)."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    )


def axis_rotation(axis: str, angle: float) -> Quaternion:
    """The quaternion of a rotation by ``angle`` radians about one coordinate axis."""
    half = angle / 2.0
    q = [0.0, 0.0, 0.0, math.cos(half)]
    q[_AXIS[axis.lower()]] = math.sin(half)
    return (q[0], q[1], q[2], q[3])


def check_order(order: str) -> str:
    """Return ``order`` if it is a valid axis order, else raise ValueError."""
    if (
        len(order) != 3
        or not (order.islower() or order.isupper())
        or any(axis not in _AXIS for axis in order.lower())
        or order[0] == order[1]
        or order[1] == order[2]
    ):
        raise ValueError(
            f"an axis order is three of x, y, z with no axis twice in a row, all lower case"
            f" (extrinsic) or all upper case (intrinsic), not {order!r}"
        )
    return order


def from_euler(order: str, angles: Sequence[float], degrees: bool) -> Quaternion:
    """The quaternion of three Euler angles in ``order`` (scipy's convention, see above)."""
    check_order(order)
    if len(angles) != 3:
        raise ValueError("three angles are needed")
    radians = [math.radians(a) if degrees else float(a) for a in angles]
    parts = [axis_rotation(axis, angle) for axis, angle in zip(order, radians, strict=True)]
    first, second, third = parts
    if order.islower():
        return multiply(third, multiply(second, first))
    return multiply(first, multiply(second, third))
