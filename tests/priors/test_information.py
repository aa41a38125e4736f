"""The information-gain math against hand-computed cases and scipy."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import integrate, stats

from ipalm.priors import information
from ipalm.priors.sensors import ctu_actions, ctu_confusion, default_column


def test_entropy_matches_scipy() -> None:
    p = np.array([0.5, 0.25, 0.25, 0.0])
    assert information.entropy(p) == pytest.approx(stats.entropy(p))


def test_a_certain_belief_gains_nothing() -> None:
    m = ctu_actions()["mat-vision"].confusion
    b = np.zeros(8)
    b[2] = 1.0
    g = information.categorical_gain(b, m)
    assert g.gain == 0.0 and g.entropy_before == 0.0


def test_a_useless_sensor_gains_nothing() -> None:
    b = np.array([0.2, 0.3, 0.5])
    g = information.categorical_gain(b, np.full((4, 3), 0.25))
    assert g.gain == pytest.approx(0.0, abs=1e-12)
    assert g.expected_entropy_after == pytest.approx(stats.entropy(b))


def test_a_perfect_sensor_gains_the_entropy() -> None:
    b = np.array([0.2, 0.3, 0.5])
    g = information.categorical_gain(b, np.eye(3))
    assert g.gain == pytest.approx(stats.entropy(b), abs=1e-12)
    assert g.expected_entropy_after == pytest.approx(0.0, abs=1e-12)


def test_binary_symmetric_channel_by_hand() -> None:
    # uniform binary belief through a channel right with 0.9: I = ln 2 - H(0.9, 0.1)
    m = np.array([[0.9, 0.1], [0.1, 0.9]])
    g = information.categorical_gain([0.5, 0.5], m)
    expected = math.log(2) + 0.9 * math.log(0.9) + 0.1 * math.log(0.1)
    assert g.gain == pytest.approx(expected, abs=1e-12)
    post = {o.report: o.posterior for o in g.outcomes}
    np.testing.assert_allclose(post[0], [0.9, 0.1])


def test_gain_equals_the_mutual_information_of_the_joint() -> None:
    rng = np.random.default_rng(3)
    b = rng.dirichlet(np.ones(5))
    m = rng.dirichlet(np.ones(6), size=5).T  # 6 reports x 5 labels, columns sum to 1
    joint = m * b
    r = joint.sum(axis=1)
    mi = float(np.sum(joint * np.log(joint / (r[:, None] * b[None, :]))))
    assert information.categorical_gain(b, m).gain == pytest.approx(mi, abs=1e-12)


def test_bad_confusion_is_refused() -> None:
    with pytest.raises(ValueError):
        information.categorical_gain([0.5, 0.5], np.eye(3))
    with pytest.raises(ValueError):
        information.categorical_gain([0.5, 0.5], [[np.nan, 0.0], [1.0, 1.0]])


def test_gaussian_gain_closed_form() -> None:
    g = information.gaussian_gain(0.4, 0.1)
    assert g.gain == pytest.approx(0.5 * math.log(1 + 16.0))
    assert g.log_std_after == pytest.approx(1 / math.sqrt(1 / 0.16 + 1 / 0.01))
    assert information.gaussian_gain(0.0, 0.1).gain == 0.0
    with pytest.raises(ValueError):
        information.gaussian_gain(0.4, 0.0)


def test_mixture_gain_against_scipy_quadrature() -> None:
    b = np.array([0.3, 0.7])
    mu = np.array([0.0, 1.5])
    var = np.array([0.25, 0.5])

    def mix(y: float) -> float:
        return float(np.sum(b * stats.norm.pdf(y, mu, np.sqrt(var))))

    h_mix, _ = integrate.quad(lambda y: -mix(y) * math.log(mix(y)), -15, 15, limit=200)
    h_cond = float(np.sum(b * stats.norm(mu, np.sqrt(var)).entropy()))
    assert information.mixture_gain(b, mu, var) == pytest.approx(h_mix - h_cond, abs=1e-6)


def test_mixture_gain_extremes() -> None:
    b = np.array([0.5, 0.5])
    # identical components: nothing to learn; far apart: the whole entropy
    assert information.mixture_gain(b, [1.0, 1.0], [0.1, 0.1]) == pytest.approx(0.0, abs=1e-9)
    far = information.mixture_gain(b, [0.0, 100.0], [0.01, 0.01])
    assert far == pytest.approx(math.log(2), abs=1e-6)


def test_ctu_matrices_are_columns_of_probabilities() -> None:
    for a in ctu_actions().values():
        np.testing.assert_allclose(a.confusion.sum(axis=0), 1.0, atol=1e-9)
    assert ctu_actions()["density"].error == 223.0
    assert ctu_actions()["elasticity"].error == 10_000.0  # 10 kPa in Pa


def test_ctu_confusion_over_ipalm_labels() -> None:
    labels = ["ceramic", "enamel", "foam", "glass", "metal", "paper", "wood"]
    found = ctu_confusion("mat-vision", labels)
    assert found is not None
    m, covered = found
    assert "enamel" not in covered and "soft-plastic" not in covered
    np.testing.assert_allclose(m.sum(axis=0), 1.0)
    # enamel is not a CTU label: its column says nothing (uniform)
    np.testing.assert_allclose(m[:, 1], 1.0 / len(labels))


def test_default_column() -> None:
    col = default_column(4, 1, 0.4)
    np.testing.assert_allclose(col, [0.1, 0.7, 0.1, 0.1])


def test_the_grouped_gain_with_one_component_per_label_is_the_mixture_gain() -> None:
    belief = np.array([0.5, 0.3, 0.2])
    means, variances = np.array([0.0, 1.0, 3.0]), np.array([0.4, 0.2, 1.0])
    one = information.mixture_gain(belief, means, variances)
    grouped = information.grouped_mixture_gain(belief, [0, 1, 2], belief, means, variances)
    assert grouped == pytest.approx(one, rel=1e-6)
    # splitting a label's normal into two identical halves changes nothing
    split = information.grouped_mixture_gain(
        belief,
        [0, 0, 1, 2],
        [0.25, 0.25, 0.3, 0.2],
        [0.0, 0.0, 1.0, 3.0],
        [0.4, 0.4, 0.2, 1.0],
    )
    assert split == pytest.approx(one, rel=1e-6)


def test_the_grouped_gain_against_monte_carlo() -> None:
    # label 0: a two-component mixture at -2 and +2; label 1: one normal at 0
    belief = np.array([0.6, 0.4])
    label_of, weights = [0, 0, 1], [0.3, 0.3, 0.4]
    means, variances = [-2.0, 2.0, 0.0], [0.5, 0.5, 0.5]
    gain = information.grouped_mixture_gain(belief, label_of, weights, means, variances)
    rng = np.random.default_rng(1)
    n = 400_000
    comp = rng.choice(3, size=n, p=weights)
    y = rng.normal(np.take(means, comp), np.sqrt(np.take(variances, comp)))
    dens = np.array(weights)[:, None] * stats.norm.pdf(
        y[None, :], np.array(means)[:, None], np.sqrt(np.array(variances))[:, None]
    )
    p_label = np.stack([dens[:2].sum(axis=0), dens[2]])
    truth = np.take(np.array(label_of), comp)
    # I = E[log p(t | y) - log p(t)]
    post = p_label[truth, np.arange(n)] / p_label.sum(axis=0)
    expected = float(np.mean(np.log(post) - np.log(belief[truth])))
    assert gain == pytest.approx(expected, abs=0.01)
    assert 0.0 < gain < information.entropy(belief)
