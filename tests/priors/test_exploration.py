"""nextActions' gains through coupled nodes and noise models, against hand computation."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from ipalm.graph.store import GraphStore
from ipalm.priors import information
from ipalm.priors.exploration import ActionKey, next_actions
from ipalm.priors.joint import CONTAINER_DENSITY, SOLID_SHARE
from ipalm.priors.lookup import instance_belief, material_prior
from ipalm.priors.seed import seed_reference_data


def doc(
    uid: str, name: str, setup: str, method: str, prop: str, value: float, std: float, unit: str
) -> dict[str, Any]:
    return {
        "upload_id": uid,
        "object_instance": {"maker": "lab", "common_name": name},
        "setup": [{"type": "sensor", "name": setup}],
        "method": method,
        "estimates": [
            {
                "property": prop,
                "method": method,
                "elements": [{"mean": value, "std": std, "unit": unit}],
            }
        ],
    }


@pytest.fixture
def lab(bare_store: GraphStore) -> GraphStore:
    seed_reference_data(bare_store)
    bare_store.create_user("lab", "lab@example.org", "Lab")
    for i in range(4):
        bare_store.write_measurement(
            doc(f"w{i}", f"box {i}", "scale", "weigh", "mass", 0.2 + 0.1 * i, 0.01, "kg"), "lab"
        )
    bare_store.write_measurement(
        doc("v", "thing", "ruler", "measure_volume", "volume", 4e-4, 2e-5, "m^3"), "lab"
    )
    return bare_store


def thing(store: GraphStore) -> str:
    found = store.list_object_instances(first=500).items
    return next(o.id for o in found if o.common_name == "thing")


@pytest.mark.parametrize("bare_store", ["sqlite"], indirect=True)
def test_weighing_informs_material_through_density_and_volume(lab: GraphStore) -> None:
    oid = thing(lab)
    result = next_actions(lab, oid, ["material"])
    weigh = next(a for a in result.ranking if a.action.method == "weigh")
    (g,) = weigh.goals
    assert g.via == "coupled:mass"
    # by hand: log mass | m ~ a mixture of N(mu_m + mu_v, s_m^2 + s_v^2 + sigma^2) (solid, the
    # material's density) and N(mu_c + mu_v, s_c^2 + s_v^2 + sigma^2) (not solid)
    belief = instance_belief(lab, oid, "material")
    labels = sorted(m.name for m in lab.materials())
    # nothing is known of its material: a uniform belief
    assert belief.no_data
    assert any("uniform prior over its" in n for n in result.notes)
    b = np.full(len(labels), 1.0 / len(labels))
    volume = instance_belief(lab, oid, "volume")
    assert volume.log_mean is not None and volume.log_std is not None
    means, variances, known = [], [], []
    for label in labels:
        prior = material_prior(lab, label, "density")
        ok = not prior.no_data and prior.log_mean is not None and prior.log_std is not None
        known.append(ok)
        means.append(prior.log_mean if ok else 0.0)
        variances.append(prior.log_std**2 if ok and prior.log_std is not None else 0.0)
    mu, var, k = np.array(means), np.array(variances), np.array(known, dtype=bool)
    pooled = float(np.mean(mu[k]))
    pooled_var = float(np.mean(var[k] + (mu[k] - pooled) ** 2))
    mu[~k], var[~k] = pooled, pooled_var
    # the scale's noise: the median reported relative variance of its four estimates
    rel = sorted(0.01 / (0.2 + 0.1 * i) for i in range(4))
    sigma2 = float(np.median(np.square(rel)))
    c_mu, c_sd = CONTAINER_DENSITY
    n = len(labels)
    expected = information.grouped_mixture_gain(
        b,
        np.concatenate([np.arange(n), np.arange(n)]),
        np.concatenate([b * SOLID_SHARE, b * (1 - SOLID_SHARE)]),
        np.concatenate([mu, np.full(n, c_mu)]) + volume.log_mean,
        np.concatenate([var, np.full(n, c_sd**2)]) + volume.log_std**2 + sigma2,
    )
    assert g.gain == pytest.approx(expected, rel=1e-9)
    assert 0.0 < g.gain <= information.entropy(b)


@pytest.mark.parametrize("bare_store", ["sqlite"], indirect=True)
def test_a_continuous_goal_gains_the_closed_form(lab: GraphStore) -> None:
    oid = thing(lab)
    result = next_actions(lab, oid, ["volume"])
    (action,) = result.ranking
    assert action.action.method == "measure_volume"
    (g,) = action.goals
    belief = instance_belief(lab, oid, "volume")
    assert belief.log_std is not None
    sigma = 2e-5 / 4e-4
    assert g.gain == pytest.approx(0.5 * math.log1p(belief.log_std**2 / sigma**2))
    assert g.log_std_after is not None and g.log_std_after < belief.log_std


@pytest.mark.parametrize("bare_store", ["sqlite"], indirect=True)
def test_an_action_of_another_setup_is_not_found(lab: GraphStore) -> None:
    from ipalm.graph.errors import NotFound

    oid = thing(lab)
    with pytest.raises(NotFound, match=r"actions\[0\].*weigh"):
        next_actions(lab, oid, ["volume"], [ActionKey(None, "weigh")])


def test_a_noise_model_never_claims_a_perfect_reading() -> None:
    from ipalm.graph.evidence import MIN_REL_STD, ContinuousStat
    from ipalm.graph.model import PropertyDef
    from ipalm.priors.sensors import noise_model

    def row(oid: str, source: str, setup: str, x: float, assumed: int) -> ContinuousStat:
        w = 1 / 0.25**2
        return ContinuousStat(oid, "mass", "mass", source, setup, 1, w, w * x, 0, assumed)

    mass = PropertyDef("mass", "continuous", "kg", True, ("mass",))
    # no reported std, and the two setups agree exactly on both shared instances
    mine = [row(f"o{i}", "setup a, method weigh", "a", 0.1 * i, 1) for i in range(2)]
    others = [row(f"o{i}", "setup b, method weigh", "b", 0.1 * i, 0) for i in range(2)]
    model = noise_model(None, mass, "a", "weigh", mine, mine + others)  # type: ignore[arg-type]
    assert model.checked_rel_std == 0.0
    assert model.rel_std is not None and model.rel_std >= MIN_REL_STD
    assert math.isfinite(information.gaussian_gain(0.5, model.rel_std).gain)
