"""The object page shows grasp proposals per gripper, on both backends."""

from __future__ import annotations

import re

from starlette.testclient import TestClient

from ipalm.graph.model import GraspProposalInput
from ipalm.graph.store import GraphStore
from tests.explorer.test_pages import browsed, client, populated, store  # noqa: F401
from tests.explorer_data import Browsed


def proposal(score: float) -> GraspProposalInput:
    return GraspProposalInput(
        translation=[0.0, 0.0, 0.05],
        rotation=[0.0, 0.0, 0.0, 1.0],
        width=0.05,
        approach=[0.0, 0.0, -1.0],
        score=score,
    )


def test_each_gripper_has_its_own_table(
    store: GraphStore,  # noqa: F811
    browsed: Browsed,  # noqa: F811
    client: TestClient,  # noqa: F811
) -> None:
    (banana,) = store.get_object_instances([browsed.banana])
    assert banana is not None and banana.owner is not None
    owner = banana.owner
    store.write_grasp_proposals(
        browsed.banana, "robotiq_2f140", [proposal(0.8), proposal(0.7)], owner
    )
    store.write_grasp_proposals(browsed.banana, "our_own_jaw", [proposal(0.6)], owner)
    html = client.get(f"/objects/{browsed.banana}").text
    assert "Grasp proposals (6)" in html
    captions = re.findall(r'<table class="grasps">\s*<caption>(.*?)</caption>', html, re.S)
    assert captions == [
        "our_own_jaw: best 1 of 1 by score",
        "Robotiq 2F-140 (0.14 m stroke): best 2 of 2 by score",
        "Robotiq 2F-85 (0.085 m stroke): best 3 of 3 by score",
    ]
