"""The learned grasp scorer: training, weights files, the shipped model, symmetry, the split.

Skipped without torch or Open3D (the ``grasp`` extra). Training runs on small synthetic data
(the label depends on the closing region's width and on one scalar); the shipped weights are
exercised on one simulated scene (one object, one view).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("pybullet")

from ipalm.grasping.o3d import open3d  # noqa: E402

try:
    open3d()
except ImportError as exc:  # pragma: no cover - depends on the machine
    pytest.skip(f"Open3D does not load: {exc}", allow_module_level=True)

from ipalm.grasping.candidates import FEATURES, GraspCandidates  # noqa: E402
from ipalm.grasping.cloud import ObjectCloud  # noqa: E402
from ipalm.grasping.dataset import (  # noqa: E402
    EXCLUDED_FEATURES,
    GEOMETRIC_FEATURES,
    GEOMETRIC_TERMS,
    GEOMETRIC_TRAINING_FEATURES,
    GRIPPER_FEATURES,
    SCALAR_FEATURES,
    TRAINING_FEATURES,
    GraspDataset,
    derive_features,
    generate,
    scalar_features,
)
from ipalm.grasping.learned import (  # noqa: E402
    DEFAULT_TRAINING_OBJECTS,
    EVALUATION_OBJECTS,
    FORMAT,
    LearnedModel,
    LearnedScorer,
    TrainReport,
    auc,
    blend,
    default_weights,
    flip_points,
    is_evaluation_object,
    load,
    main,
    pair_loss,
    ranking_by_gripper,
    save,
    scene_batches,
    scene_index,
    split_by_object,
    top1_by_scene,
    train,
)
from ipalm.grasping.scoring import GeometricScorer, ScoringContext, rank  # noqa: E402


def synthetic(n: int = 480, n_objects: int = 8, seed: int = 0) -> GraspDataset:
    """Grasps whose label is learnable: narrow regions and a high first scalar succeed."""
    rng = np.random.default_rng(seed)
    f = len(SCALAR_FEATURES)
    width = rng.uniform(0.005, 0.06, n)
    pts = rng.normal(0.0, 1.0, (n, 128, 3)).astype(np.float32) * np.float32(0.008)
    pts[:, :, 1] *= (width / 0.016)[:, None].astype(np.float32)
    feats = rng.normal(0.0, 1.0, (n, f)).astype(np.float32)
    labels = ((width < 0.03).astype(float) + 0.8 * feats[:, 0] + rng.normal(0, 0.3, n)) > 0.5
    return GraspDataset(
        points=pts,
        counts=np.full(n, 128, dtype=np.int64),
        features=feats,
        labels=labels.astype(np.uint8),
        objects=np.array([f"obj{i % n_objects}" for i in range(n)]),
        scene_seeds=np.arange(n, dtype=np.int64) % 3,
        stages=np.where(labels, "done", "close"),
        meta={"synthetic": True, "seed": seed},
    )


@pytest.fixture(scope="module")
def tiny_report() -> TrainReport:
    return train(synthetic(), epochs=6, seed=0, val_objects=2)


@pytest.fixture(scope="module")
def scene() -> tuple[GraspCandidates, ObjectCloud]:
    """Candidates of one simulated scene: the Rubik's cube (a training object), one view."""
    from ipalm.grasping.candidates import ObjectProperties, SamplerConfig, sample_candidates
    from ipalm.grasping.dataset import observe
    from ipalm.sim.assets import load_model
    from ipalm.sim.scene import Scene

    model = load_model("077_rubiks_cube")
    with Scene(11, renderer="tiny") as sc:
        sc.add_table()
        body = sc.drop(model)
        sc.settle()
        cloud = observe(sc, body, 1, sc.rng)
    cands = sample_candidates(cloud, SamplerConfig(seed=11), ObjectProperties(mass_kg=0.094))
    if len(cands) == 0:
        pytest.skip(f"the scene gave no candidates: {cands.reason}")
    return cands, cloud


# -- training --------------------------------------------------------------------------------


def test_training_loss_falls_and_is_seeded(tiny_report: TrainReport) -> None:
    h = tiny_report.history
    assert len(h) == 6
    assert h[-1].train_loss < h[0].train_loss
    assert all(math.isfinite(e.val_loss) and 0.0 <= e.val_auc <= 1.0 for e in h)
    assert 0.0 <= tiny_report.final.val_accuracy <= 1.0
    again = train(synthetic(), epochs=6, seed=0, val_objects=2)
    assert [e.train_loss for e in again.history] == [e.train_loss for e in h]
    assert [e.val_auc for e in again.history] == [e.val_auc for e in h]


def test_split_by_object_never_mixes_objects(tiny_report: TrainReport) -> None:
    names = [f"o{i}" for i in range(17)]
    for seed in range(5):
        for val in (0.2, 3, 0.5, ["o1", "o7"]):
            tr, va = split_by_object(np.repeat(names, 3), val, seed)
            assert set(tr).isdisjoint(va)
            assert sorted(tr + va) == sorted(names)
            assert va and tr
    assert split_by_object(names, 4, 1) == split_by_object(names, 4, 1)
    assert split_by_object(names, 0, 1) == (sorted(names), [])
    with pytest.raises(ValueError):
        split_by_object(names, ["nope"], 0)
    with pytest.raises(ValueError):
        split_by_object(names, 17, 0)
    data = synthetic()
    assert set(tiny_report.train_objects).isdisjoint(tiny_report.val_objects)
    assert tiny_report.n_val == int(np.isin(data.objects, tiny_report.val_objects).sum())
    assert tiny_report.n_train + tiny_report.n_val == len(data)
    assert tiny_report.model.metadata["val_objects"] == tiny_report.val_objects


def test_training_refuses_evaluation_objects() -> None:
    data = synthetic(n=60, n_objects=3)
    data.objects = np.where(data.objects == "obj1", "025_mug", data.objects)
    with pytest.raises(ValueError, match="evaluation objects"):
        train(data, epochs=1, seed=0, val_objects=0)
    assert len(EVALUATION_OBJECTS) == 30
    assert is_evaluation_object("065-a") and is_evaluation_object("002_master_chef_can")
    assert not any(is_evaluation_object(o) for o in DEFAULT_TRAINING_OBJECTS)


def test_auc_rank_formula() -> None:
    assert auc(np.array([0, 0, 1, 1]), np.array([0.1, 0.4, 0.35, 0.8])) == 0.75
    assert auc(np.array([0, 1, 0, 1]), np.ones(4)) == 0.5
    assert math.isnan(auc(np.ones(3), np.arange(3.0)))


# -- weights files ---------------------------------------------------------------------------


def test_save_load_round_trip_gives_identical_scores(
    tiny_report: TrainReport, tmp_path: Path
) -> None:
    path = save(tiny_report.model, tmp_path / "m.pt")
    raw = torch.load(path, weights_only=True)
    assert raw["format"] == FORMAT and raw["feature_names"] == list(SCALAR_FEATURES)
    back = load(path)
    data = synthetic(n=50, seed=3)
    a = tiny_report.model.logits(data.points, data.features)
    b = back.logits(data.points, data.features)
    assert np.array_equal(a, b)
    assert back.metadata["train_objects"] == tiny_report.train_objects
    assert back.metadata["settings"]["seed"] == 0
    with pytest.raises(FileNotFoundError):
        LearnedScorer(weights_path=tmp_path / "missing.pt")


def test_flip_augmentation_is_a_symmetry_of_the_scores(tiny_report: TrainReport) -> None:
    pts = np.array([[[1.0, 2.0, 3.0], [-4.0, 5.0, -6.0]]], dtype=np.float32)
    assert np.array_equal(flip_points(pts), [[[-1.0, -2.0, 3.0], [4.0, -5.0, -6.0]]])
    assert np.array_equal(flip_points(flip_points(pts)), pts)
    data = synthetic(n=40, seed=5)
    model = tiny_report.model
    a = model.logits(data.points, data.features)
    b = model.logits(flip_points(data.points), data.features)
    assert np.allclose(a, b, atol=1e-5)
    # a point set that is its own flip scores the same with or without the symmetrisation
    half = data.points[:, :64]
    sym = np.concatenate([half, flip_points(half)], axis=1)
    assert np.allclose(
        model.logits(sym, data.features, symmetric=False),
        model.logits(sym, data.features, symmetric=True),
        atol=1e-5,
    )


def test_pair_loss_is_ranknet_within_scenes() -> None:
    z = torch.tensor([2.0, 0.0, 1.0, 5.0])
    y = torch.tensor([1.0, 0.0, 0.0, 1.0])
    scenes = torch.tensor([0, 0, 1, 2])
    # one (held, dropped) pair in scene 0; scenes 1 and 2 hold one class each
    assert float(pair_loss(z, y, scenes)) == pytest.approx(math.log1p(math.exp(-2.0)))
    assert float(pair_loss(z, y, torch.tensor([0, 1, 2, 3]))) == 0.0
    both = pair_loss(z, y, torch.zeros(4, dtype=torch.int64))
    pairs = [(0, 1), (0, 2), (3, 1), (3, 2)]
    expected = np.mean([math.log1p(math.exp(-(float(z[i]) - float(z[j])))) for i, j in pairs])
    assert float(both) == pytest.approx(expected)


def test_scene_batches_keep_scenes_whole() -> None:
    scenes = np.repeat(np.arange(20), np.arange(1, 21))
    batches = scene_batches(scenes, 16, np.random.default_rng(0))
    rows = np.concatenate(batches)
    assert sorted(rows.tolist()) == list(range(len(scenes)))
    for b in batches:
        for k in set(scenes[b].tolist()):
            assert set(np.flatnonzero(scenes == k)) <= set(b.tolist())
    assert all(len(b) >= 16 for b in batches[:-1])


def test_top1_counts_each_grippers_executions_as_a_scene() -> None:
    names = (*SCALAR_FEATURES, *GRIPPER_FEATURES)
    features = np.zeros((8, len(names)), dtype=np.float32)
    features[:, names.index("gripper_stroke")] = [0.085] * 4 + [0.08] * 4
    data = GraspDataset(
        points=np.zeros((8, 4, 3), dtype=np.float32),
        counts=np.zeros(8, dtype=np.int64),
        features=features,
        labels=np.array([1, 0, 0, 0, 0, 0, 1, 1], dtype=np.uint8),
        objects=np.full(8, "077_rubiks_cube"),
        scene_seeds=np.zeros(8, dtype=np.int64),
        stages=np.full(8, "close"),
        feature_names=names,
    )
    scores = np.array([0.9, 0.1, 0.2, 0.3, 0.8, 0.1, 0.2, 0.3])
    assert len(set(scene_index(data).tolist())) == 2
    t = top1_by_scene(data, scores)
    assert t["scenes"] == 2 and t["top1"] == 0.5 and t["ceiling"] == 1.0
    assert t["scene_auc"] == pytest.approx((1.0 + 0.5) / 2)  # the Franka scene: 2 of 4 pairs
    per = ranking_by_gripper(data, scores)
    assert set(per) == {"robotiq_2f85", "franka_hand"}
    assert per["robotiq_2f85"]["top1"] == 1.0 and per["franka_hand"]["top1"] == 0.0


def test_training_with_geometric_features_and_ranking_loss() -> None:
    data = synthetic()
    data.scene_seeds = np.arange(len(data), dtype=np.int64) // 12
    a = train(
        data,
        epochs=4,
        seed=0,
        val_objects=2,
        feature_names=(*SCALAR_FEATURES, *GEOMETRIC_FEATURES),
        rank_weight=1.0,
    )
    assert a.model.feature_names[-len(GEOMETRIC_FEATURES) :] == GEOMETRIC_FEATURES
    assert a.history[-1].train_loss < a.history[0].train_loss
    assert a.settings["rank_weight"] == 1.0 and a.settings["batches"] == "whole scenes"
    again = train(
        data,
        epochs=4,
        seed=0,
        val_objects=2,
        feature_names=a.model.feature_names,
        rank_weight=1.0,
    )
    assert [e.train_loss for e in again.history] == [e.train_loss for e in a.history]
    with pytest.raises(KeyError, match="cannot derive"):
        train(data, epochs=1, seed=0, val_objects=2, feature_names=("not_a_feature",))


def test_cli_train_and_info(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    data_path = synthetic(n=120, n_objects=4).save(tmp_path / "d.npz")
    out = tmp_path / "s.pt"
    args = ["train", "--data", str(data_path), "--out", str(out), "--epochs", "2"]
    assert main([*args, "--val-objects", "1", "--report", str(tmp_path / "r.json")]) == 0
    assert isinstance(load(out), LearnedModel)
    assert (tmp_path / "r.json").exists()
    assert main(["info", str(out)]) == 0
    assert '"n_parameters"' in capsys.readouterr().out
    geo = tmp_path / "g.pt"
    extra = ["--geometric-features", "--rank-weight", "0.5", "--val-objects", "1"]
    assert (
        main(["train", "--data", str(data_path), "--out", str(geo), "--epochs", "1", *extra]) == 0
    )
    assert load(geo).feature_names == (*SCALAR_FEATURES, *GEOMETRIC_FEATURES)


# -- data ------------------------------------------------------------------------------------


def test_dataset_npz_round_trip(tmp_path: Path) -> None:
    data = synthetic(n=30)
    data.skipped = [("030_fork", 4, "no candidates: table")]
    path = data.save(tmp_path / "d.npz")
    back = GraspDataset.load(path)
    for name in ("points", "counts", "features", "labels", "objects", "scene_seeds", "stages"):
        assert np.array_equal(getattr(back, name), getattr(data, name)), name
    assert back.skipped == data.skipped and back.meta == data.meta
    assert back.feature_names == SCALAR_FEATURES
    assert len(back.select_objects(["obj1"])) == int((data.objects == "obj1").sum())


def test_scalar_features_follow_the_sampler(scene: tuple[GraspCandidates, ObjectCloud]) -> None:
    cands, _ = scene
    assert "seed" not in SCALAR_FEATURES and "seed_index" not in SCALAR_FEATURES
    assert {"occ", "com_distance", "width", "opening"} <= set(SCALAR_FEATURES)
    assert len(SCALAR_FEATURES) == len([f for f in FEATURES if f not in EXCLUDED_FEATURES]) + 3
    x = scalar_features(cands, np.full(len(cands), 10))
    assert x.shape == (len(cands), len(SCALAR_FEATURES)) and np.isfinite(x).all()
    with pytest.raises(KeyError, match="no feature"):
        scalar_features(cands, np.zeros(len(cands)), ("not_a_feature",))


def test_geometric_features_are_the_geometric_score_and_its_terms(
    scene: tuple[GraspCandidates, ObjectCloud],
) -> None:
    cands, _ = scene
    assert (
        "geometric_score",
        *(f"geometric_{t}" for t in GEOMETRIC_TERMS),
    ) == GEOMETRIC_FEATURES
    assert set(GEOMETRIC_TERMS) == set(GeometricScorer().terms(cands))
    assert (*TRAINING_FEATURES, *GEOMETRIC_FEATURES) == GEOMETRIC_TRAINING_FEATURES
    assert len(GEOMETRIC_TRAINING_FEATURES) == 30
    counts = np.full(len(cands), 10)
    x = scalar_features(cands, counts, GEOMETRIC_FEATURES).astype(np.float64)
    geo = GeometricScorer().score(cands, ScoringContext())
    assert np.allclose(x[:, 0], geo, atol=1e-5)
    assert np.allclose(x[:, 1:].sum(axis=1), geo, atol=1e-5)
    assert np.allclose(x[:, GEOMETRIC_FEATURES.index("geometric_occ")], -cands.features["occ"])
    # the same columns derived from a dataset's stored scalars, as for data saved without them
    stored = scalar_features(cands, counts, TRAINING_FEATURES)
    n = len(cands)
    data = GraspDataset(
        points=np.zeros((n, 4, 3), dtype=np.float32),
        counts=counts,
        features=stored,
        labels=np.zeros(n, dtype=np.uint8),
        objects=np.full(n, "077_rubiks_cube"),
        scene_seeds=np.zeros(n, dtype=np.int64),
        stages=np.full(n, "close"),
        feature_names=TRAINING_FEATURES,
    )
    derived = derive_features(data, GEOMETRIC_TRAINING_FEATURES)
    direct = scalar_features(cands, counts, GEOMETRIC_TRAINING_FEATURES)
    assert derived.feature_names == GEOMETRIC_TRAINING_FEATURES
    assert np.allclose(derived.features, direct, atol=1e-5)
    assert np.array_equal(derived.features[:, : len(TRAINING_FEATURES)], stored)


def test_generate_labels_a_small_scene(tmp_path: Path) -> None:
    data = generate(["077_rubiks_cube"], 1, seed=21, per_scene=3, workers=0, progress=None)
    assert len(data) + len(data.skipped) >= 1
    if len(data):
        assert data.points.shape == (len(data), 128, 3)
        assert set(data.labels.tolist()) <= {0, 1}
        assert set(data.objects.tolist()) == {"077_rubiks_cube"}
        assert data.scene_seeds.tolist() == [21] * len(data)
        back = GraspDataset.load(data.save(tmp_path / "g.npz"))
        assert np.array_equal(back.points, data.points)
    else:
        assert data.skipped[0][2]


# -- the shipped model -------------------------------------------------------------------------


def test_shipped_weights_score_a_scene(scene: tuple[GraspCandidates, ObjectCloud]) -> None:
    cands, cloud = scene
    assert default_weights().is_file()
    scorer = LearnedScorer()
    meta = scorer.model.metadata
    assert not any(is_evaluation_object(o) for o in meta["train_objects"] + meta["val_objects"])
    # the shipped file's inputs (MODEL_CARD.md): the 22 scalars, the gripper's last; it ranks
    # by the network's logit plus 1.0 x the geometric score (the weight stored in the file)
    assert scorer.model.feature_names == TRAINING_FEATURES
    assert len(TRAINING_FEATURES) == 22 and TRAINING_FEATURES[-5:] == GRIPPER_FEATURES
    assert scorer.model.net.n_features == 22 and scorer.model.geometric_weight == 1.0
    s = scorer.score(cands, ScoringContext(cloud=cloud))
    assert s.shape == (len(cands),)
    assert np.isfinite(s).all() and (s >= 0).all() and (s <= 1).all()
    assert np.array_equal(s, scorer.score(cands, ScoringContext(cloud=cloud)))
    assert np.array_equal(s, LearnedScorer().score(cands, ScoringContext()))


def test_geometric_weight_blends_the_geometric_score(
    scene: tuple[GraspCandidates, ObjectCloud], tmp_path: Path
) -> None:
    cands, cloud = scene
    ctx = ScoringContext(cloud=cloud)
    plain = LearnedScorer(geometric_weight=0.0)
    z = plain.model.logits(*plain.inputs(cands, ctx))
    assert np.allclose(plain.score(cands, ctx), 1 / (1 + np.exp(-z)))
    geo = GeometricScorer().score(cands, ctx)
    mixed = LearnedScorer(geometric_weight=2.0)
    expected = 1 / (1 + np.exp(-(z + 2.0 * geo)))
    assert np.allclose(mixed.score(cands, ctx), expected)
    assert np.array_equal(blend(z, geo, 0.0), z)
    # the weight travels with the weights file; a file without one (older) loads as 0
    path = save(mixed.model, tmp_path / "w.pt")
    assert load(path).geometric_weight == 2.0
    raw = torch.load(path, weights_only=True)
    del raw["geometric_weight"]
    torch.save(raw, tmp_path / "old.pt")
    assert load(tmp_path / "old.pt").geometric_weight == 0.0


def test_learned_scorer_plugs_into_rank(scene: tuple[GraspCandidates, ObjectCloud]) -> None:
    cands, _ = scene
    ranked = rank(cands, LearnedScorer())
    assert len(ranked) == len(cands) and ranked.scores is not None
    assert np.all(np.diff(ranked.scores) <= 0)
    best = ranked[0]
    assert best.score == pytest.approx(float(ranked.scores.max()))
