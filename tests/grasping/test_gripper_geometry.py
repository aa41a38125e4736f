"""The grasp pipeline takes its gripper from the registry: geometry, forces, simulation."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pybullet as p
import pytest

from ipalm.grasping import o3d as o3d_loader

o3d_loader.preload_libusb()
pytest.importorskip("open3d")

from ipalm.graph import open_store  # noqa: E402
from ipalm.graph.errors import DocumentError  # noqa: E402
from ipalm.graph.grippers import builtin_grippers  # noqa: E402
from ipalm.grasping import (  # noqa: E402
    ObjectProperties,
    SamplerConfig,
    build_cloud,
    grip_force_for,
    propose,
    sample_candidates,
)
from ipalm.grasping.candidates import SIM_MAX_GRIP_FORCE, GripperGeometry  # noqa: E402
from ipalm.grasping.dataset import GRIPPER_FEATURES, scalar_features  # noqa: E402
from ipalm.grasping.execute import execute  # noqa: E402
from ipalm.grasping.pipeline import registered_gripper  # noqa: E402
from ipalm.sim.gripper import JAW_2F85, Gripper, Jaw, gripper_urdf  # noqa: E402
from ipalm.sim.scene import Scene  # noqa: E402
from tests.grasping.test_proposals import add_sphere, render  # noqa: E402

SPECS = {g.name: g for g in builtin_grippers()}


def test_the_registered_2f85_is_the_simulated_gripper() -> None:
    g = GripperGeometry.from_spec(SPECS["robotiq_2f85"])
    assert g == GripperGeometry()
    assert Jaw.like(g) == JAW_2F85
    assert g.force_limits() == (20.0, SIM_MAX_GRIP_FORCE)


def test_each_registered_gripper_gives_its_own_geometry_and_forces() -> None:
    wide = GripperGeometry.from_spec(SPECS["robotiq_2f140"])
    assert (wide.stroke, wide.name) == (0.14, "robotiq_2f140")
    assert wide.finger_depth == pytest.approx(SPECS["robotiq_2f140"].finger_depth_m)
    franka = GripperGeometry.from_spec(SPECS["franka_hand"])
    # no minimum on the datasheet; it holds its continuous 70 N, less than the simulation's cap
    assert franka.force_limits() == (0.0, 70.0)
    heavy = ObjectProperties(mass_kg=5.0)
    assert grip_force_for(heavy, max_force=franka.force_limits()[1]) == 70.0
    assert 'upper="0.070000"' in gripper_urdf(jaw=Jaw.like(wide))
    assert 'upper="0.042500"' in gripper_urdf()


def test_the_simulated_gripper_opens_to_the_registered_stroke() -> None:
    with Scene(0, renderer="tiny") as scene:
        for name in ("robotiq_2f85", "robotiq_2f140", "franka_hand"):
            jaw = Jaw.like(GripperGeometry.from_spec(SPECS[name]))
            gripper = Gripper(scene, (0.0, 0.0, 0.5), jaw=jaw)
            gripper.open()
            assert gripper.width() == pytest.approx(SPECS[name].stroke_m, abs=1e-3)
            gripper.remove()


def test_a_wide_object_is_grasped_by_the_wide_gripper_only() -> None:
    with Scene(1, renderer="tiny") as scene:
        scene.add_table()
        body = add_sphere(scene, 0.05, mass=0.2)  # 10 cm across
        frames = render(scene, scene.center_of_mass(body), 3)
        cloud = build_cloud(frames)
        narrow = sample_candidates(cloud)
        assert len(narrow) == 0 and narrow.reason is not None and "stroke" in narrow.reason
        wide = GripperGeometry.from_spec(SPECS["robotiq_2f140"])
        result = propose(
            frames,
            properties=ObjectProperties(mass_kg=0.2),
            sampler_config=SamplerConfig(gripper=wide),
            target=scene.center_of_mass(body),
        )
        assert len(result.candidates) > 0
        assert float(np.max(result.candidates.opening)) > 0.085
        assert result.candidates.config.gripper == wide
        # the gripper's features as a model trained across grippers sees them
        feats = scalar_features(
            result.candidates, np.zeros(len(result.candidates)), GRIPPER_FEATURES
        )
        assert np.allclose(feats[:, 0], 0.14)
        assert np.allclose(feats[:, 4], result.candidates.opening / 0.14, atol=1e-6)
        state = p.saveState(physicsClientId=scene.client)
        held = []
        for i in range(min(3, len(result.candidates))):
            p.restoreState(state, physicsClientId=scene.client)
            outcome = execute(
                scene, body, result.candidates[i], grip_force=result.grip_force, geometry=wide
            )
            held.append(outcome.success)
        assert any(held), held


def test_an_unknown_gripper_names_the_registered_ones(tmp_path: Path) -> None:
    store = open_store(f"sqlite:///{tmp_path}/g.db", str(tmp_path / "files"))
    store.setup()
    assert registered_gripper(store, "franka_hand").stroke == 0.08
    with pytest.raises(DocumentError) as info:
        registered_gripper(store, "robotiq_3f")
    (error,) = info.value.errors
    assert error.path == "gripper" and "robotiq_2f140" in error.message


def test_propose_for_object_uses_the_named_gripper(tmp_path: Path) -> None:
    from ipalm.grasping.pipeline import propose_for_object
    from ipalm.priors.seed import SYSTEM_USER, seed_reference_data

    store = open_store(f"sqlite:///{tmp_path}/g.db", str(tmp_path / "files"))
    store.setup()
    seed_reference_data(store)
    report = propose_for_object(
        store, "005", owner=SYSTEM_USER, scorer="geometric", gripper="franka_hand", keep=5
    )
    assert report.reason is None and len(report.stored) == 5
    page = store.grasp_proposals(report.object_id, "franka_hand", first=10)
    assert [g.id for g in page.items] == report.stored
    assert all(g.width <= 0.08 for g in page.items)  # within the Franka Hand's stroke
    assert all(g.assumed_properties["grip_force"]["value"] <= 70.0 for g in page.items)
    assert store.grasp_proposals(report.object_id, "robotiq_2f85", first=10).items == ()
    with pytest.raises(DocumentError, match="unknown gripper"):
        propose_for_object(store, "005", owner=SYSTEM_USER, gripper="nope")


def test_the_benchmark_evaluates_a_named_gripper() -> None:
    from ipalm.grasping.evaluation import builtin_geometry, evaluate_scene

    assert builtin_geometry("robotiq_2f140").stroke == 0.14
    with pytest.raises(ValueError, match="unknown gripper 'nope'"):
        builtin_geometry("nope")
    with pytest.raises(ValueError, match="unknown gripper"):
        evaluate_scene("005", 0, 1, gripper="nope")
    franka = evaluate_scene("005", 0, 1, scorers=("geometric",), top_k=1, gripper="franka_hand")
    assert franka.reason is None and franka.candidates > 0
    assert len(franka.outcomes["geometric"]) == 1
