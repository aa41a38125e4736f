"""Hard-example mining: the rows of a mined scene are the rankings' top candidates, labelled.

The ranking helpers run on plain arrays; one simulated scene (the Rubik's cube, a training
object, one view) checks ``generate(..., mine_top=k)`` end to end. Skipped without torch,
pybullet or Open3D (the ``grasp`` extra).
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("torch")
pytest.importorskip("pybullet")

from ipalm.grasping.o3d import open3d

try:
    open3d()
except ImportError as exc:  # pragma: no cover - depends on the machine
    pytest.skip(f"Open3D does not load: {exc}", allow_module_level=True)

from ipalm.grasping.dataset import (
    MINING_RANKERS,
    TRAINING_FEATURES,
    generate,
    mined_indices,
    mined_ranks,
)


def test_mined_indices_are_each_rankings_best_first_with_stable_ties() -> None:
    scores = {
        "learned": np.array([0.1, 0.9, 0.5, 0.9, 0.2]),
        "geometric": np.array([3.0, 1.0, 2.0, 0.0, 4.0]),
    }
    tops = mined_indices(scores, 2)
    assert tops["learned"].tolist() == [1, 3]  # the tie keeps the sampler's order
    assert tops["geometric"].tolist() == [4, 0]
    assert mined_indices(scores, 10)["learned"].tolist() == [1, 3, 2, 4, 0]
    ranks = mined_ranks(scores, np.array([0, 1, 3, 4]))
    assert ranks == {"learned": [4, 0, 1, 3], "geometric": [1, 3, 4, 0]}
    with pytest.raises(ValueError, match="top"):
        mined_indices(scores, 0)
    with pytest.raises(ValueError, match="lengths"):
        mined_indices({"a": np.zeros(3), "b": np.zeros(4)}, 1)


def test_a_mined_scene_executes_the_rankings_top_candidates_and_labels_them() -> None:
    k = 2
    data = generate(
        ["077_rubiks_cube"],
        1,
        seed=1000,
        workers=0,
        progress=None,
        gripper="franka_hand",
        feature_names=TRAINING_FEATURES,
        mine_top=k,
    )
    assert len(data), data.skipped
    assert data.meta["selection"] == "mined"
    assert data.meta["mine_top"] == k
    assert data.meta["mine_weights"]["path"] == "shipped"
    (scene,) = data.scenes
    ranks = scene["mined_ranks"]
    assert set(ranks) == set(MINING_RANKERS)
    # every ranking's top k is among the rows, and nothing else is
    for name in MINING_RANKERS:
        assert len(ranks[name]) == len(data)
        assert set(range(k)) <= set(ranks[name])
    assert all(min(r) < k for r in zip(*ranks.values(), strict=True))
    assert k <= len(data) <= k * len(MINING_RANKERS)
    assert scene["candidates"] > 10 * k  # so a uniform draw would not pass the checks above
    assert set(data.labels.tolist()) <= {0, 1}
    assert len(data.stages) == len(data)
    assert np.array_equal(data.labels == 1, data.stages == "done")
