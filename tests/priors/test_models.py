"""Statistical tests of the pure priors models (issue 5, "Tests"); all seeded.

The coverage tests count, over simulated categories, how often a new instance's true log value
``theta_new ~ N(mu, tau^2)`` falls inside the 90 % predictive interval, i.e. ``0.05 < F < 0.95``
with ``F`` the predictive CDF at ``theta_new``.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from ipalm.graph.evidence import MIN_REL_STD, to_log
from ipalm.priors.categorical import DirichletPrior
from ipalm.priors.continuous import (
    TAU_PRIOR_SCALE,
    CategoryGrid,
    InstanceStats,
    NoData,
    PredictiveDistribution,
    new_category_predictive,
    predictive,
    robust_predictive,
    with_parent,
)
from ipalm.priors.mixture import LogNormalMixture

TAU = 0.3


def coverage(
    k: int,
    noise: float,
    n_categories: int,
    seed: int,
    taus: np.ndarray | None = None,
) -> float:
    """Mean coverage of the 90 % predictive interval; one measurement per instance."""
    rng = np.random.default_rng(seed)
    tau = np.full(n_categories, TAU) if taus is None else taus
    mu = rng.normal(0.0, 2.0, n_categories)
    theta = mu[:, None] + tau[:, None] * rng.standard_normal((n_categories, k))
    y = theta + noise * rng.standard_normal((n_categories, k))
    new = mu + tau * rng.standard_normal(n_categories)
    v = np.full(k, noise**2)
    hits = 0
    for i in range(n_categories):
        c = float(y[i, 0])
        grid = CategoryGrid.from_instances(c, y[i] - c, v)
        f = float(predictive(grid).log_cdf_at(new[i]))
        hits += 0.05 < f < 0.95
    return hits / n_categories


@pytest.mark.parametrize("k", [10, 30, 100])
@pytest.mark.parametrize("noise_factor", [0.1, 1.0])
def test_coverage_noise_at_most_tau(k: int, noise_factor: float) -> None:
    cov = coverage(k, noise_factor * TAU, 1000, seed=100 + k)
    assert 0.85 <= cov <= 0.95, cov


@pytest.mark.parametrize("k", [10, 20, 30, 100])
def test_coverage_noise_three_tau(k: int) -> None:
    cov = coverage(k, 3 * TAU, 1000, seed=200 + k)
    assert 0.80 <= cov <= 0.97, cov


def test_coverage_k3() -> None:
    for noise_factor in (0.1, 1.0, 3.0):
        cov = coverage(3, noise_factor * TAU, 1000, seed=3)
        assert cov >= 0.85, (noise_factor, cov)


@pytest.mark.parametrize("k", [3, 10, 30])
def test_coverage_tau_from_own_prior(k: int) -> None:
    # tau drawn from the model's own (grid) prior: the model is then exactly calibrated; 4,000
    # categories give a binomial sd of 0.47 %, so +-1.5 % is more than 3 sd. The template has the
    # default prior, the one `coverage` fits with.
    n = 4000
    rng = np.random.default_rng(300 + k)
    template = CategoryGrid(c=0.0)
    assert template.tau_prior_scale == TAU_PRIOR_SCALE
    mass = np.exp(template.log_tau_prior_mass())
    taus = template.tau[rng.choice(template.tau.size, size=n, p=mass)]
    cov = coverage(k, 0.2, n, seed=400 + k, taus=taus)
    assert abs(cov - 0.90) <= 0.015, cov


def test_repeated_measurements_count_as_one_instance() -> None:
    rng = np.random.default_rng(7)
    k = 10
    values = np.exp(rng.normal(math.log(2.0), TAU, k))
    c = math.log(values[0])
    stats = []
    for val in values:
        s = InstanceStats(c=c)
        s.add(float(val), 0.1 * float(val))
        stats.append(s)
    base = CategoryGrid.from_instances(c, [s.y for s in stats], [s.v for s in stats])

    # one more instance measured 1,000 times precisely (relative std 0.01) ...
    true_value = 3.0
    rep = InstanceStats(c=c)
    for x in true_value * np.exp(0.01 * rng.standard_normal(1000)):
        rep.add(float(x), 0.01 * float(x))
    assert rep.n == 1000
    many = base.copy()
    many.add_instance(rep.y, rep.v)
    # ... against that instance added once, exactly known (std 0: the documented floor)
    exact = InstanceStats(c=c)
    assert to_log(true_value, 0.0).floored
    exact.add(true_value, 0.0)
    once = base.copy()
    once.add_instance(exact.y, exact.v)
    assert many.k == once.k == k + 1
    qa = predictive(many).quantiles((0.05, 0.5, 0.95))
    qb = predictive(once).quantiles((0.05, 0.5, 0.95))
    for a, b in zip(qa, qb, strict=True):
        assert abs(a / b - 1.0) < 0.02, (qa, qb)

    # a design without instance identity (1,000 instances) collapses: the check can fail
    pooled = base.copy()
    for _ in range(1000):
        pooled.add_instance(rep.y, rep.v * 1000)
    lo, hi = predictive(pooled).interval(0.9)
    lo1, hi1 = predictive(once).interval(0.9)
    assert math.log(hi / lo) < 0.5 * math.log(hi1 / lo1)


def _outlier_trial(seed: int, k: int = 20, noise: float = 0.1) -> tuple[float, bool, int, bool]:
    rng = np.random.default_rng(seed)
    y = rng.normal(0.0, TAU, k) + rng.normal(0.0, noise, k)
    v = np.full(k, noise**2)
    clean = CategoryGrid.from_instances(0.0, y, v)
    clean_median = predictive(clean).median()
    _, clean_flags = robust_predictive(clean, [(y[j], v[j], j) for j in range(k)])
    yo = y.copy()
    yo[0] += math.log(1000.0)
    grid = CategoryGrid.from_instances(0.0, yo, v)
    pred, flags = robust_predictive(grid, [(yo[j], v[j], j) for j in range(k)])
    keys = [key for key, _ in flags]
    shift = abs(pred.median() / clean_median - 1.0)
    false_flags = len(clean_flags) + sum(1 for key in keys if key != 0)
    # the prior with the flagged outlier equals the prior without the flagged instance(s)
    equal = True
    if keys:
        kept = np.array([j not in keys for j in range(k)])
        without = CategoryGrid.from_instances(0.0, yo[kept], v[kept])
        ref = predictive(without)
        z = np.linspace(-2.0, 2.0, 41)
        qs = (0.05, 0.5, 0.95)
        equal = bool(
            np.allclose(pred.log_cdf_at(z), ref.log_cdf_at(z), rtol=0, atol=1e-9)
            and np.allclose(pred.quantiles(qs), ref.quantiles(qs), rtol=1e-9, atol=0)
        )
    return shift, 0 in keys, false_flags, equal


def test_outlier_screen() -> None:
    seeds = 1000
    results = [_outlier_trial(s) for s in range(seeds)]
    shifts = np.array([r[0] for r in results])
    assert np.mean(shifts < 0.05) >= 0.99, np.mean(shifts < 0.05)
    assert np.mean([r[1] for r in results]) >= 0.99
    clean_instances = seeds * (20 + 19)
    assert sum(r[2] for r in results) / clean_instances <= 0.005
    assert all(r[3] for r in results)


def test_outlier_without_screen_moves_median() -> None:
    # the screen is what keeps the median: without it a x1000 instance drags it far
    rng = np.random.default_rng(11)
    y = rng.normal(0.0, TAU, 20)
    v = np.full(20, 0.01)
    clean = predictive(CategoryGrid.from_instances(0.0, y, v)).median()
    y[0] += math.log(1000.0)
    dragged = predictive(CategoryGrid.from_instances(0.0, y, v)).median()
    assert abs(dragged / clean - 1.0) > 0.05


def test_flag_reason_and_order_independence() -> None:
    rng = np.random.default_rng(5)
    y = rng.normal(0.0, TAU, 25)
    y[3] += math.log(1000.0)
    v = np.full(25, 0.01)
    grid = CategoryGrid.from_instances(0.0, y, v)
    inst = [(float(y[j]), float(v[j]), f"i{j}") for j in range(25)]
    pred_a, flags_a = robust_predictive(grid, inst)
    pred_b, flags_b = robust_predictive(grid, inst[::-1])
    assert [k for k, _ in flags_a] == ["i3"] == [k for k, _ in flags_b]
    assert "modified z" in flags_a[0][1] and "tail probability" in flags_a[0][1]
    assert pred_a.median() == pytest.approx(pred_b.median(), rel=1e-12)


def test_add_remove_restores_sums_and_rebuild_agrees() -> None:
    rng = np.random.default_rng(21)
    grid = CategoryGrid(c=0.0)
    live: list[tuple[float, float]] = []
    for _ in range(4000):
        if live and rng.random() < 0.4:
            y, v = live.pop(int(rng.integers(len(live))))
            grid.remove_instance(y, v)
        else:
            item = (float(rng.normal(0, 1)), float(np.exp(rng.normal(-3, 2))))
            live.append(item)
            grid.add_instance(*item)
    rebuilt = CategoryGrid.from_instances(0.0, [a for a, _ in live], [b for _, b in live])
    assert grid.sums_close(rebuilt, 1e-9)
    snap = grid.copy()
    grid.add_instance(5.0, 1e-4)
    grid.remove_instance(5.0, 1e-4)
    assert grid.sums_close(snap, 1e-12)
    # removing everything gives exact zeros
    for y, v in live:
        grid.remove_instance(y, v)
    assert grid.k == 0 and not np.any(grid.A) and not np.any(grid.D)


def test_instance_stats_add_remove_inverse() -> None:
    s = InstanceStats(c=math.log(2.0))
    s.add(2.5, 0.1)
    w, ss = s.W, s.S
    s.add(3.0, 0.3)
    s.remove(3.0, 0.3)
    assert s.n == 1
    assert pytest.approx(w, rel=1e-12) == s.W and pytest.approx(ss, rel=1e-12) == s.S
    s.remove(2.5, 0.1)
    assert (s.n, s.W, s.S) == (0, 0.0, 0.0)


def test_std_floor_and_default() -> None:
    zero = to_log(0.5, 0.0)
    assert zero.floored and zero.sigma == MIN_REL_STD
    none = to_log(0.5, None)
    assert none.assumed and not none.floored and none.sigma == 0.25
    plain = to_log(0.5, 0.05)
    assert not plain.floored and plain.sigma == pytest.approx(0.1)
    with pytest.raises(ValueError):
        to_log(-1.0, 0.1)


def test_json_round_trip_exact() -> None:
    rng = np.random.default_rng(3)
    grid = CategoryGrid.from_instances(0.7, rng.normal(0, 0.3, 12), np.full(12, 0.02), 0.5)
    back = CategoryGrid.from_json(json.loads(json.dumps(grid.to_json())))
    assert back.k == grid.k and back.c == grid.c and back.tau_prior_scale == 0.5
    for name in ("tau", "A", "B", "C", "D"):
        assert np.array_equal(getattr(back, name), getattr(grid, name))
    s = InstanceStats(c=0.1)
    s.add(1.3, 0.2)
    assert InstanceStats.from_json(json.loads(json.dumps(s.to_json()))) == s


def test_no_data_and_single_instance() -> None:
    grid = CategoryGrid(c=0.0)
    with pytest.raises(NoData):
        predictive(grid)
    with pytest.raises(NoData):
        robust_predictive(grid, [])


def test_ycb_like_single_reference() -> None:
    obs = InstanceStats(c=math.log(0.118))
    obs.add(0.118, 0.05 * 0.118)
    grid = CategoryGrid(c=obs.c)
    grid.add_instance(obs.y, obs.v)
    pred = predictive(grid)
    assert abs(pred.median() / 0.118 - 1.0) < 0.20
    lo, hi = pred.interval(0.9)
    assert lo < 0.118 < hi


def test_distribution_api_consistent() -> None:
    rng = np.random.default_rng(9)
    grid = CategoryGrid.from_instances(0.0, rng.normal(0, TAU, 15), np.full(15, 0.01))
    pred = predictive(grid)
    q = pred.ppf([0.05, 0.5, 0.95])
    assert np.allclose(pred.cdf(q), [0.05, 0.5, 0.95], atol=1e-9)
    assert pred.interval(0.9) == pytest.approx((q[0], q[2]))
    assert pred.median() == pytest.approx(q[1])
    draws = pred.rvs(200_000, random_state=np.random.default_rng(1))
    assert np.median(draws) == pytest.approx(pred.median(), rel=0.01)
    assert np.mean(draws) == pytest.approx(pred.mean(), rel=0.02)
    assert np.std(draws) == pytest.approx(pred.std(), rel=0.05)
    xs = np.linspace(1e-3, 10, 20001)
    assert np.trapezoid(pred.pdf(xs), xs) == pytest.approx(float(pred.cdf(10.0)), abs=1e-3)
    mix = PredictiveDistribution([1.0], [0.0], [1.0])
    assert mix.median() == pytest.approx(1.0)
    assert mix.mean() == pytest.approx(math.exp(0.5))


def test_the_server_and_the_client_compute_the_same_mixture() -> None:
    weights, means, sds = [0.2, 0.5, 0.3], [-1.0, 0.3, 2.0], [0.2, 0.5, 1.1]
    server = PredictiveDistribution(weights, means, sds)
    client = LogNormalMixture(weights, means, sds)()
    xs = np.array([1e-3, 0.2, 1.0, 3.0, 40.0])
    assert client.cdf(xs) == pytest.approx(server.cdf(xs), abs=1e-14)
    assert client.sf(xs) == pytest.approx(1.0 - server.cdf(xs), abs=1e-12)
    assert client.pdf(xs) == pytest.approx(server.pdf(xs), rel=1e-12)
    qs = np.array([1e-6, 0.05, 0.5, 0.95, 1 - 1e-6])
    assert client.ppf(qs) == pytest.approx(server.ppf(qs), rel=1e-9)
    assert server.cdf(server.ppf(qs)) == pytest.approx(qs, abs=1e-10)
    assert client.mean() == pytest.approx(server.mean(), rel=1e-12)
    assert client.var() == pytest.approx(server.var(), rel=1e-12)
    assert (client.ppf(0.0), client.ppf(1.0)) == (0.0, math.inf)
    with pytest.raises(ValueError, match="q must be in"):
        server.log_ppf(1.0)


@pytest.mark.parametrize(
    ("weights", "means", "sds"),
    [
        ([], [], []),
        ([1.0], [0.0, 1.0], [1.0, 1.0]),
        ([0.0], [0.0], [1.0]),
        ([-1.0, 2.0], [0, 1], [1, 1]),
        ([1.0], [math.nan], [1.0]),
        ([1.0], [0.0], [0.0]),
        ([1.0], [0.0], [math.inf]),
    ],
)
def test_a_mixture_refuses_components_that_are_no_distribution(
    weights: list[float], means: list[float], sds: list[float]
) -> None:
    with pytest.raises(ValueError, match="weights"):
        PredictiveDistribution(weights, means, sds)
    with pytest.raises(ValueError, match="weights"):
        LogNormalMixture(weights, means, sds)


def test_a_mixture_drops_components_of_negligible_weight() -> None:
    mixture = PredictiveDistribution([1.0, 1e-12], [0.0, 50.0], [0.1, 0.1])
    assert mixture.weights.tolist() == [1.0] and mixture.means.tolist() == [0.0]
    assert math.isfinite(mixture.mean()) and mixture.mean() == pytest.approx(math.exp(0.005))


def test_with_parent_borrows_tau() -> None:
    rng = np.random.default_rng(13)
    parent = CategoryGrid.from_instances(0.0, rng.normal(0, 0.05, 50), np.full(50, 1e-4))
    child = CategoryGrid(c=0.0)
    child.add_instance(0.2, 1e-4)
    lo, hi = with_parent(child, parent).interval(0.9)
    lo0, hi0 = predictive(child).interval(0.9)
    assert math.log(hi / lo) < 0.5 * math.log(hi0 / lo0)
    for y in (0.1, 0.3):
        child.add_instance(y, 1e-4)
    assert with_parent(child, parent).median() == predictive(child).median()


def new_category_coverage(siblings: int, k: int, omega: float, seed: int, trials: int) -> float:
    """90 % coverage of a new category's instance, from ``siblings`` categories of ``k``
    instances each (and 6 families of 4 categories elsewhere), in a two-level world (tau
    0.4)."""
    rng = np.random.default_rng(seed)
    hits = 0
    for _ in range(trials):

        def category(centre: float) -> CategoryGrid:
            mu = centre + omega * rng.standard_normal()
            y = mu + 0.4 * rng.standard_normal(k) + 0.05 * rng.standard_normal(k)
            return CategoryGrid.from_instances(0.0, y, np.full(k, 0.05**2))

        centre = rng.normal(0.0, 1.0)
        near = [category(centre) for _ in range(siblings)]
        far = [[category(c) for _ in range(4)] for c in rng.normal(0.0, 1.0, 6)]
        new = centre + omega * rng.standard_normal() + 0.4 * rng.standard_normal()
        hits += 0.05 < float(new_category_predictive(near, far).log_cdf_at(new)) < 0.95
    return hits / trials


@pytest.mark.parametrize(("siblings", "omega"), [(2, 0.8), (5, 0.8), (5, 1.2), (12, 0.5)])
def test_a_new_category_carries_the_spread_between_categories(siblings: int, omega: float) -> None:
    assert 0.84 <= new_category_coverage(siblings, 3, omega, seed=siblings, trials=400) <= 0.97


def test_a_new_category_is_not_located_by_its_most_numerous_sibling() -> None:
    many = CategoryGrid.from_instances(0.0, np.full(30, -3.0), np.full(30, 0.01))
    few = CategoryGrid.from_instances(0.0, np.array([0.0, 0.1]), np.full(2, 0.01))
    pooled = CategoryGrid.from_instances(0.0, [*([-3.0] * 30), 0.0, 0.1], np.full(32, 0.01))
    two_level = new_category_predictive([many, few])
    # as one category, the 30 instances at -3 put its median near -3; as two categories the
    # median of a new one is between them
    assert predictive(pooled).log_median() < -2.5
    assert -2.5 < two_level.log_median() < -0.5
    assert two_level.log_std() > 1.0
    with pytest.raises(NoData):
        new_category_predictive([CategoryGrid(c=0.0)])


# -- categorical ---------------------------------------------------------------------------


def test_categorical_hard_labels() -> None:
    rng = np.random.default_rng(17)
    labels = ["plastic", "metal", "glass", "wood"]
    truth = np.array([0.5, 0.25, 0.15, 0.10])
    d = DirichletPrior(labels)
    for i in rng.choice(4, size=1000, p=truth):
        d.add_hard(labels[i])
    mean = d.mean()
    for label, p in zip(labels, truth, strict=True):
        assert abs(mean[label] - p) < 0.05
    for s in d.intervals(0.9):
        assert s.lower < s.probability < s.upper


def _symmetric(acc: float, n: int = 3) -> np.ndarray:
    m = np.full((n, n), (1 - acc) / (n - 1))
    np.fill_diagonal(m, acc)
    return m


#: A uniform-trained, overconfident classifier: right 80 % of the time (errors spread evenly),
#: always reporting 0.9 for its top label.
OVERCONFIDENT = (_symmetric(0.8), _symmetric(0.9))


def _classifier_coverage(
    cap: float,
    seed: int,
    n_categories: int = 300,
    n_hard: int = 100,
    classifier: tuple[np.ndarray, np.ndarray] = OVERCONFIDENT,
    conflict_discount: bool = True,
) -> float:
    """90 % credible-interval coverage of the true label proportions ``p ~ Dirichlet(1, 1, 1)``
    with ``n_hard`` ground-truth labels and 1,000 classified instances per category.

    ``classifier = (confusion, outputs)``: row ``y`` of ``confusion`` is the distribution of the
    predicted label when the truth is ``y``; row ``k`` of ``outputs`` is the vector the classifier
    reports when it predicts ``k``."""
    rng = np.random.default_rng(seed)
    labels = ["a", "b", "c"]
    conf, out = classifier
    hits = total = 0
    for _ in range(n_categories):
        p = rng.dirichlet([1.0, 1.0, 1.0])
        d = DirichletPrior(labels, soft_source_cap=cap, conflict_discount=conflict_discount)
        for i in rng.choice(3, size=n_hard, p=p):
            d.add_hard(labels[i])
        true = rng.choice(3, size=1000, p=p)
        pred = (rng.random(1000)[:, None] > np.cumsum(conf[true], axis=1)).sum(axis=1)
        for j, k in enumerate(pred):
            d.add_soft("clf", f"i{j}", out[k])
        for i, s in enumerate(d.intervals(0.9)):
            hits += s.lower < p[i] < s.upper
            total += 1
    return hits / total


def test_categorical_miscalibrated_classifier_coverage() -> None:
    # before the prior-shift EM and the conflict discount: 72 % (the caps alone)
    assert _classifier_coverage(50.0, seed=19) >= 0.85


def test_categorical_source_cap_helps() -> None:
    # without ground truth nothing can reveal the classifier's miscalibration: the source cap is
    # the only bound on its weight
    capped = _classifier_coverage(50.0, seed=23, n_categories=100, n_hard=0)
    uncapped = _classifier_coverage(math.inf, seed=23, n_categories=100, n_hard=0)
    assert capped >= 0.8 and capped > uncapped + 0.25, (capped, uncapped)


def test_categorical_conflict_discount_helps() -> None:
    # a confusion the prior-shift EM cannot undo (truth "a" read as "b" 40 % of the time): the
    # ground-truth labels reveal the conflict and the source is discounted
    conf = _symmetric(0.9)
    conf[0] = [0.55, 0.40, 0.05]
    biased = (conf, _symmetric(0.9))
    on = _classifier_coverage(50.0, seed=29, n_categories=100, classifier=biased)
    off = _classifier_coverage(
        50.0, seed=29, n_categories=100, classifier=biased, conflict_discount=False
    )
    assert on >= 0.85 and on > off + 0.1, (on, off)


def test_categorical_discount_keeps_agreeing_source() -> None:
    # a classifier that agrees with the ground truth keeps (nearly) its full weight
    rng = np.random.default_rng(31)
    labels = ["a", "b", "c"]
    p = np.array([0.6, 0.3, 0.1])
    d = DirichletPrior(labels)
    for i in rng.choice(3, size=200, p=p):
        d.add_hard(labels[i])
    for j, k in enumerate(rng.choice(3, size=400, p=p)):
        d.add_soft("clf", f"i{j}", np.eye(3)[k])
    (summary,) = d.soft_sources()
    assert summary.discount > 0.9 and summary.scale == pytest.approx(0.5)
    assert sum(summary.counts.values()) == pytest.approx(50.0 * summary.discount)
    # the same source against contradicting ground truth is discounted to (almost) nothing
    e = DirichletPrior.from_json({**d.to_json(), "hard": [0, 0, 0]})
    for _ in range(200):
        e.add_hard("c")
    assert e.soft_sources()[0].discount < 0.05


def test_categorical_prior_shift_em() -> None:
    # a calibrated classifier trained under the prior (0.7, 0.2, 0.1) reports its posteriors; in a
    # category with proportions (0.1, 0.3, 0.6) EM on outputs / training prior recovers them
    # (Saerens et al. 2002) while the raw mean of the outputs is pulled to the training prior
    rng = np.random.default_rng(37)
    train = np.array([0.7, 0.2, 0.1])
    conf = _symmetric(0.8)
    post = conf * train[:, None]
    post /= post.sum(axis=0)  # column k: P(truth | predicted k) under the training prior
    p = np.array([0.1, 0.3, 0.6])
    true = rng.choice(3, size=4000, p=p)
    pred = (rng.random(4000)[:, None] > np.cumsum(conf[true], axis=1)).sum(axis=1)
    labels = ["a", "b", "c"]
    d = DirichletPrior(labels, soft_instance_cap=0.25)
    for j, k in enumerate(pred):
        d.add_soft("clf", f"i{j}", post[:, k])
    raw = post[:, pred].mean(axis=1)
    assert np.max(np.abs(raw - p)) > 0.1
    undeclared = np.array(list(d.soft_sources()[0].proportions.values()))
    d.set_training_prior("clf", {"a": 0.7, "b": 0.2, "c": 0.1})
    (summary,) = d.soft_sources()
    q = np.array([summary.proportions[label] for label in labels])
    assert np.max(np.abs(q - p)) < 0.03, q
    assert np.max(np.abs(undeclared - p)) > 0.05, undeclared
    assert d.mean()["c"] == pytest.approx(0.6, abs=0.03)
    # the declared prior is part of the state
    back = DirichletPrior.from_json(json.loads(json.dumps(d.to_json())))
    assert back.training_priors == d.training_priors
    assert np.array_equal(back.alpha(), d.alpha())
    d.set_training_prior("clf", None)
    assert d.training_priors == {}


def test_categorical_fractional_hard_and_old_json() -> None:
    d = DirichletPrior(["a", "b", "c"])
    for label in ("a", "b", "c"):  # one instance with three ground-truth labels
        d.add_hard(label, 1 / 3)
    d.add_hard("a")
    assert d.hard == pytest.approx([4 / 3, 1 / 3, 1 / 3])
    assert sum(d.alpha()) == pytest.approx(1.5 + 2.0)
    state = json.dumps(d.to_json())
    d.add_hard("b", 0.5)
    d.remove_hard("b", 0.5)
    assert json.dumps(d.to_json()) == state
    for label in ("a", "b", "c"):
        d.remove_hard(label, 1 / 3)
    assert d.hard == [1.0, 0.0, 0.0]
    with pytest.raises(ValueError):
        d.remove_hard("b", 1 / 3)
    with pytest.raises(ValueError):
        d.add_hard("a", 0.0)
    back = DirichletPrior.from_json(json.loads(state))
    assert back.to_json() == json.loads(state)
    # the state stored before fractional weights: integer counts, no training priors
    old = {
        "labels": ["a", "b"],
        "alpha0": 0.5,
        "soft_weight": 0.25,
        "soft_instance_cap": 0.5,
        "soft_source_cap": 50.0,
        "hard": [3, 1],
        "soft": {"clf": {"x": {"n": 1, "total": [1.0, 0.0]}}},
    }
    prior = DirichletPrior.from_json(old)
    assert prior.hard == [3.0, 1.0] and all(isinstance(x, float) for x in prior.hard)
    assert prior.conflict_discount and prior.training_priors == {}
    assert prior.alpha()[1] == pytest.approx(1.5)


def test_prior_shift_em_remembers_its_inputs() -> None:
    """A second EM over the same classifier outputs is a lookup, and returns a fresh copy."""
    from ipalm.priors.categorical import _prior_shift_em, prior_shift_em

    means = [[0.9, 0.1, 0.0], [0.2, 0.7, 0.1], [0.05, 0.05, 0.9]]
    weights, prior = [0.25, 0.5, 0.25], [0.2, 0.3, 0.5]
    first = prior_shift_em(means, weights, prior)
    hits = _prior_shift_em.cache_info().hits
    first[0] = -1.0  # the caller's array is its own
    second = prior_shift_em(np.array(means), tuple(weights), prior)
    assert _prior_shift_em.cache_info().hits == hits + 1
    assert second[0] != -1.0 and second.sum() == pytest.approx(1.0)
    other = prior_shift_em(means, [0.25, 0.5, 0.26], prior)  # another input: computed
    assert _prior_shift_em.cache_info().hits == hits + 1
    assert not np.array_equal(other, second)


def test_categorical_repeated_outputs_at_once_equal_one_by_one() -> None:
    """``add_soft(..., times=n)`` leaves exactly the state of n calls (how a stored row of n
    outputs is read back), for vectors whose components are not binary fractions."""
    one_by_one, at_once = DirichletPrior(["a", "b", "c"]), DirichletPrior(["a", "b", "c"])
    for vector, n in (([1 / 3, 1 / 3, 1 / 3], 7), ([0.1, 0.2, 0.7], 300), ([2.0, 1.0, 0.0], 1)):
        for _ in range(n):
            one_by_one.add_soft("clf", "x", vector)
        at_once.add_soft("clf", "x", vector, times=n)
    assert json.dumps(at_once.to_json()) == json.dumps(one_by_one.to_json())
    assert at_once.alpha().tolist() == one_by_one.alpha().tolist()
    with pytest.raises(ValueError, match="times"):
        at_once.add_soft("clf", "x", [1.0, 0.0, 0.0], times=0)


def test_categorical_soft_weight_caps_and_inverse() -> None:
    d = DirichletPrior(["a", "b"])
    for _ in range(10):  # one instance classified 10 times counts at most 0.5
        d.add_soft("clf", "x", [1.0, 0.0])
    assert d.alpha().tolist() == [1.0, 0.5]
    d.add_soft("clf", "y", {"b": 1.0})  # once: 0.25
    assert d.alpha().tolist() == [1.0, 0.75]
    state = json.dumps(d.to_json())
    d.add_hard("b")
    d.add_soft("other", "x", [0.5, 0.5])
    d.remove_soft("other", "x", [0.5, 0.5])
    d.remove_hard("b")
    assert json.dumps(d.to_json()) == state
    # exact inverses also when the instance keeps other vectors (float sums would leave 4e-17)
    d.add_soft("other", "z", [0.3, 0.7])
    state = json.dumps(d.to_json())
    d.add_soft("other", "z", [0.1, 0.9])
    d.remove_soft("other", "z", [0.1, 0.9])
    assert json.dumps(d.to_json()) == state
    assert DirichletPrior.from_json(json.loads(state)).to_json() == d.to_json()
    big = DirichletPrior(["a", "b"])
    for j in range(1000):  # 1,000 instances x 0.25 = 250, capped at 50 for the source
        big.add_soft("clf", f"i{j}", [1.0, 0.0])
    assert big.alpha()[0] == pytest.approx(50.5)
    with pytest.raises(KeyError):
        big.add_hard("c")
