"""The reason a grasp is not planned states the limit the planner applies (issue 22: "75 mm wide
... more than the 85 mm stroke allows" contradicted itself)."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

pytest.importorskip("pybullet")

from ipalm.sim import actions
from ipalm.sim.actions import ActionFailed
from ipalm.sim.scene import Scene
from tests.sim_shapes import add_box


@pytest.fixture
def scene() -> Iterator[Scene]:
    with Scene(0, renderer="tiny") as s:
        s.add_table()
        yield s


def test_a_box_narrower_than_the_stroke_but_too_wide_to_grasp_says_why(scene: Scene) -> None:
    body = add_box(scene, (0.0375, 0.075, 0.03), yaw=0.3)  # 75 x 150 mm
    with pytest.raises(ActionFailed) as failed:
        actions.plan_grasp(scene, body, action="weigh")
    message = str(failed.value)
    assert "75 mm across at its narrowest" in message
    assert "more than the 73 mm a grasp may take" in message
    assert "85 mm stroke less 12 mm of clearance" in message
    assert "more than the 85 mm" not in message


def test_a_box_within_the_limit_is_planned(scene: Scene) -> None:
    body = add_box(scene, (0.035, 0.075, 0.03), yaw=0.3)  # 70 x 150 mm
    plan = actions.plan_grasp(scene, body, action="weigh")
    assert plan.width == pytest.approx(0.070, abs=0.002)
