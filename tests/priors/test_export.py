"""The priors' export for the CTU action-selection code (file, HTTP) and as JSON."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from starlette.testclient import TestClient

from ipalm.graph.store import GraphStore, UploadItem
from ipalm.priors import actsel
from ipalm.priors.export import actsel_files, priors_json
from ipalm.priors.seed import seed_reference_data
from ipalm.schema.settings import Settings
from ipalm.server.app import create_app
from tests.cli_runner import run_ipalm
from tests.snapshots import StoreSnapshots


def seed_with_lab(store: GraphStore) -> None:
    seed_reference_data(store)
    store.create_user("lab", "lab@example.org", "Lab")


@pytest.fixture(params=["sqlite", "neo4j"])
def seeded(
    request: pytest.FixtureRequest, tmp_path: Path, store_snapshots: StoreSnapshots
) -> GraphStore:
    """The reference data and the user ``lab``, restored from a snapshot."""
    store, _ = store_snapshots.restore(request.param, "lab", seed_with_lab, tmp_path, request)
    return store


def labelled(
    uid: str, name: str, category: str, material: str, density: float | None
) -> dict[str, Any]:
    estimates: list[dict[str, Any]] = [
        {
            "property": "material",
            "ground_truth": True,
            "probabilities": [{"label": material, "p": 1.0}],
        }
    ]
    if density is not None:
        estimates.append(
            {
                "property": "density",
                "elements": [{"mean": density, "std": 0.03 * density, "unit": "kg/m^3"}],
            }
        )
    return {
        "upload_id": uid,
        "object_instance": {"maker": "lab", "common_name": name, "category": category},
        "setup": [{"type": "sensor", "name": "scale"}],
        "estimates": estimates,
    }


def test_a_fresh_store_exports_the_published_ctu_tables(seeded: GraphStore) -> None:
    files = actsel_files(seeded)
    actsel.check_files(files)  # raises on any broken invariant
    nodes, transitions = files["nodes.json"], files["transitions.json"]
    assert list(nodes) == ["Material", "Category", "Density", "Elasticity", "Volume"]
    published = np.array(actsel.STOCK_MATERIAL_GIVEN_CATEGORY_TABLE).T
    exported = np.array(transitions["category-material"])
    # The published table, its four zeros floored at 0.001 and its columns renormalised:
    assert np.allclose(exported, actsel.stock_priors().material_given_category, atol=1e-6, rtol=0)
    assert np.abs(exported - published).max() < 0.0025
    density = nodes["Density"]["params"]
    assert np.allclose(density["means"], actsel.STOCK_DENSITY_MEANS, rtol=1e-6, atol=0)
    assert np.allclose(density["stds"], actsel.STOCK_DENSITY_STDS, rtol=1e-6, atol=0)
    elasticity = nodes["Elasticity"]["params"]
    assert elasticity["units"] == "kPa"
    assert np.allclose(elasticity["means"], actsel.STOCK_ELASTICITY_MEANS, rtol=1e-6, atol=0)
    assert np.allclose(elasticity["stds"], actsel.STOCK_ELASTICITY_STDS, rtol=1e-6, atol=0)
    rates = np.array(nodes["Category"]["params"]["probability"])
    assert abs(rates.sum() - 1) < 1e-9 and rates.min() > 0
    inverse = np.array(transitions["material-category"])
    assert np.allclose(inverse.sum(axis=0), 1.0)


def test_the_exported_numbers_move_with_the_priors(seeded: GraphStore) -> None:
    before = actsel_files(seeded)
    docs = [labelled(f"m{i}", f"metal mug {i}", "mug", "metal", None) for i in range(6)]
    docs += [labelled(f"c{i}", f"cup {i}", "bowl", "ceramic", 1900.0 + 10 * i) for i in range(8)]
    seeded.write_measurements([UploadItem(d) for d in docs], "lab")
    after = actsel_files(seeded)
    m, c = actsel.ACTSEL_MATERIALS.index("metal"), actsel.ACTSEL_CATEGORIES.index("mug")
    assert after["transitions.json"]["category-material"][m][c] > (
        before["transitions.json"]["category-material"][m][c] + 0.1
    )
    ceramic = actsel.ACTSEL_MATERIALS.index("ceramic")
    old = before["nodes.json"]["Density"]["params"]["means"][ceramic]
    new = after["nodes.json"]["Density"]["params"]["means"][ceramic]
    assert 1900 < new < old - 150
    actsel.check_files(after)


def test_the_export_is_served_over_http(seeded: GraphStore) -> None:
    app = create_app(Settings(seed_on_empty=False), store=seeded)
    with TestClient(app) as client:
        for name in ("nodes", "transitions", "actions"):
            response = client.get(f"/export/actsel/{name}.json")
            assert response.status_code == 200, response.text
            assert response.headers["content-type"].startswith("application/json")
            assert response.json() == json.loads(json.dumps(actsel_files(seeded)[f"{name}.json"]))
        uniform = client.get("/export/actsel/nodes.json", params={"context": "uniform"}).json()
        assert uniform["Category"]["params"]["probability"] == [0.1] * 10
        missing = client.get("/export/actsel/templates.json")
        assert missing.status_code == 404 and "nodes" in missing.text
        bad = client.get("/export/actsel/nodes.json", params={"context": "nowhere"})
        assert bad.status_code == 400
        assert "context" in bad.json()["errors"][0]["message"]
        unknown = client.get("/export/actsel/nodes.json", params={"setup": "nope"})
        assert unknown.status_code == 404 and "nope" in unknown.text


def test_the_cli_exports_actsel_files_and_json_and_checks_a_rebuild(
    tmp_path: Path,
) -> None:
    store = f"sqlite:///{tmp_path}/cli.db"
    env = ["--store", store, "--files", str(tmp_path / "files")]

    ipalm = run_ipalm
    assert ipalm("seed", *env).returncode == 0
    out = ipalm("priors", "export", str(tmp_path / "actsel"), *env)
    assert out.returncode == 0, out.stderr
    written = sorted(
        p.relative_to(tmp_path / "actsel").as_posix() for p in (tmp_path / "actsel").rglob("*.json")
    )
    assert written == sorted(f"configs/{name}" for name in actsel.FILE_NAMES)
    assert "note: mat-vision" in out.stdout
    as_json = ipalm("priors", "export", "--format", "json", str(tmp_path / "json"), *env)
    assert as_json.returncode == 0, as_json.stderr
    document = json.loads((tmp_path / "json" / "priors.json").read_text())
    assert document["format"] == "ipalm-priors/1"
    mug = document["categories"]["mug"]["mass"]
    assert mug["family"] == "lognormal-mixture" and 0.09 < mug["quantiles"]["0.5"] < 0.15
    assert abs(document["materials"]["ceramic"]["density"]["mean"] - 2300) < 1e-6
    check = ipalm("priors", "rebuild", "--check", *env)
    assert check.returncode == 0 and "nothing written" in check.stdout
    bad = ipalm("priors", "export", "--context", "nowhere", str(tmp_path / "x"), *env)
    assert bad.returncode == 1 and "context" in bad.stderr
    assert not (tmp_path / "x").exists()


def test_the_json_export_has_every_category(seeded: GraphStore) -> None:
    document = priors_json(seeded)
    assert set(document["categories"]) == {c.name for c in seeded.categories()}
    fruit = document["categories"]["fruit"]
    assert fruit["mass"]["instance_count"] >= 5 and not fruit["mass"]["no_data"]
    assert fruit["material"]["family"] == "dirichlet"
    drill_density = document["categories"]["drill"]["density"]
    assert drill_density["no_data"] or "based_on" in drill_density


def looked(
    uid: str, name: str, probabilities: dict[str, float] | None, method: str = "vision-material"
) -> dict[str, Any]:
    """A lab camera's material of a plank: ground truth (None) or its vision classifier's (a
    method the CTU lab has no matrix of, unless ``method`` is one: ``mat-vision``)."""
    estimate: dict[str, Any] = {"property": "material"}
    if probabilities is None:
        estimate.update(ground_truth=True, probabilities=[{"label": "wood", "p": 1.0}])
    else:
        estimate.update(
            method=method,
            probabilities=[{"label": k, "p": p} for k, p in probabilities.items()],
        )
    return {
        "upload_id": uid,
        "object_instance": {"maker": "lab", "common_name": name},
        "setup": [{"type": "camera", "name": "lab camera"}],
        **({} if probabilities is None else {"method": method}),
        "estimates": [estimate],
    }


def test_the_actsel_sensor_models_are_the_graphs_when_estimates_exist(seeded: GraphStore) -> None:
    from ipalm.priors.export import actsel_priors

    wood = actsel.ACTSEL_MATERIALS.index("wood")
    metal = actsel.ACTSEL_MATERIALS.index("metal")
    glass = actsel.ACTSEL_MATERIALS.index("glass")
    before = actsel_priors(seeded)
    assert np.allclose(before.mat_vision_cfm, 1 / actsel.N_MATERIALS)
    assert any(n.startswith("mat-vision: no estimates") for n in before.notes)
    for i in range(3):
        seeded.write_measurement(looked(f"gt-{i}", f"plank {i}", None), "lab")
        seeded.write_measurement(looked(f"v-{i}", f"plank {i}", {"wood": 0.8, "metal": 0.2}), "lab")
    after = actsel_priors(seeded)
    cfm = after.mat_vision_cfm  # [reported][true]
    assert np.allclose(cfm.sum(axis=0), 1.0)
    # The planks' classifier: wood mostly, metal next, the rest the default sensor's error.
    others = np.delete(cfm[:, wood], [wood, metal])
    assert cfm[wood, wood] > 0.6 and cfm[metal, wood] > others.max() * 2
    # A label no labelled object has keeps the sensor model's default, not a uniform column.
    assert cfm[glass, glass] > 2 / actsel.N_MATERIALS > cfm[wood, glass]
    (note,) = [n for n in after.notes if n.startswith("mat-vision:")]
    assert "vision-material of setup" in note and "(graph, 3 evaluated estimate(s) of 3" in note
    # The sound sensor has no estimates: uniform, said so; another setup's export has none.
    assert np.allclose(after.mat_sound_cfm, 1 / actsel.N_MATERIALS)
    other = next(
        s for s in seeded.list_setups(first=100).items if s.elements[0].name != "lab camera"
    )
    assert np.allclose(actsel_priors(seeded, other.id).mat_vision_cfm, 1 / actsel.N_MATERIALS)


def test_a_mat_vision_method_exports_the_ctu_seeded_model(seeded: GraphStore) -> None:
    from ipalm.priors.export import actsel_priors

    seeded.write_measurement(looked("v", "plank", {"wood": 1.0}, "mat-vision"), "lab")
    priors = actsel_priors(seeded)
    (note,) = [n for n in priors.notes if n.startswith("mat-vision:")]
    assert "(ctu-measured, 0 evaluated estimate(s)" in note
    # The CTU lab's vision reads most glass as soft plastic (its measured matrix), not uniform.
    glass = actsel.ACTSEL_MATERIALS.index("glass")
    soft = actsel.ACTSEL_MATERIALS.index("soft-plastic")
    assert priors.mat_vision_cfm[soft, glass] > 0.3 > priors.mat_vision_cfm[glass, glass]
