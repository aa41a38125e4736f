"""The benchmark's metrics, vectorised over estimates (numpy, scipy).

Continuous estimates are Gaussians N(mu, sigma^2) against a ground truth y with its own
uncertainty s (0 for exact values); the probabilistic scores use the combined variance
sigma^2 + s^2, the variance of the difference of two independent Gaussians. An estimate without
a std (``sigma`` NaN) counts in the point metrics (MAE, RMSE, mean relative error) only.
Categorical estimates are probability vectors; each metric is a mean of one loss per estimate,
so a bootstrap resamples the losses.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import special

FloatArray = NDArray[np.float64]

#: Central intervals whose coverage is reported, as (key, probability).
COVERAGE_LEVELS = (("coverage68", 0.682689492137086), ("coverage95", 0.95))
#: The probability a categorical estimate gives its true label is clipped at this (log-loss).
LOG_LOSS_EPS = 1e-15
#: Equal-width bins of the top-label confidence for the expected calibration error.
ECE_BINS = 10
#: Bootstrap resamples and confidence level of the ranking metric's interval.
BOOTSTRAP_RESAMPLES = 1000
BOOTSTRAP_LEVEL = 0.95

_SQRT_PI = np.sqrt(np.pi)


@dataclass(frozen=True)
class MetricInfo:
    """A metric: its key, whether lower is better, what it measures."""

    key: str
    lower_is_better: bool
    description: str

    @property
    def direction(self) -> str:
        """``asc`` (lower is better) or ``desc``."""
        return "asc" if self.lower_is_better else "desc"


CONTINUOUS_METRICS = (
    MetricInfo("crps", True, "continuous ranked probability score, SI unit (Gaussian closed form)"),
    MetricInfo("nll", True, "Gaussian negative log-likelihood, nats (density per SI unit)"),
    MetricInfo("mae", True, "mean absolute error, SI unit"),
    MetricInfo("rmse", True, "root mean squared error, SI unit"),
    MetricInfo("mre", True, "mean relative error |mu - y| / |y|"),
    MetricInfo("coverage68", False, "share of truths inside mu ± 1 sd (ideal 0.683)"),
    MetricInfo("coverage95", False, "share of truths inside mu ± 1.96 sd (ideal 0.95)"),
    MetricInfo("time_per_estimate", True, "mean time_s per estimate, seconds"),
)
CATEGORICAL_METRICS = (
    MetricInfo("log_loss", True, "mean -log p(true label), nats"),
    MetricInfo("brier", True, "multiclass Brier score: sum_k (p_k - y_k)^2, mean"),
    MetricInfo("accuracy", False, "share of estimates whose top label is the true one"),
    MetricInfo("ece", True, f"expected calibration error of the top label ({ECE_BINS} bins)"),
    MetricInfo("time_per_estimate", True, "mean time_s per estimate, seconds"),
)
#: An exploration policy's metrics (``ipalm.benchmark.exploration``), after k actions.
EXPLORATION_METRICS = (
    MetricInfo("log_loss_2", True, "mean -ln p(true material) after 2 actions, nats"),
    MetricInfo("log_loss_1", True, "mean -ln p(true material) after 1 action, nats"),
    MetricInfo("log_loss_4", True, "mean -ln p(true material) after 4 actions, nats"),
    MetricInfo("log_loss_6", True, "mean -ln p(true material) after 6 actions, nats"),
    MetricInfo("crps_mass_2", True, "mean CRPS of the mass belief after 2 actions, kg"),
    MetricInfo("crps_mass_6", True, "mean CRPS of the mass belief after 6 actions, kg"),
    MetricInfo(
        "steps_to_0_9", True, "mean actions until p(true material) >= 0.9 (budget + 1: never)"
    ),
    MetricInfo("reached_0_9", False, "share of runs that put >= 0.9 on the true material"),
)
#: The metric a leaderboard is ordered by unless asked otherwise.
DEFAULT_METRIC = {"continuous": "crps", "categorical": "log_loss", "exploration": "log_loss_2"}


def metric_infos(kind: str) -> tuple[MetricInfo, ...]:
    """The metrics of a task kind (``continuous``, ``categorical`` or ``exploration``)."""
    if kind == "exploration":
        return EXPLORATION_METRICS
    return CONTINUOUS_METRICS if kind == "continuous" else CATEGORICAL_METRICS


def gaussian_nll(y: FloatArray, mu: FloatArray, sigma: FloatArray) -> FloatArray:
    """½ log(2pi sigma²) + (y - mu)² / (2sigma²), per estimate."""
    var = sigma**2
    return 0.5 * np.log(2.0 * np.pi * var) + (y - mu) ** 2 / (2.0 * var)


def gaussian_crps(y: FloatArray, mu: FloatArray, sigma: FloatArray) -> FloatArray:
    """CRPS of N(mu, sigma^2) at y: sigma [z(2 Phi(z) - 1) + 2 phi(z) - 1/sqrt(pi)],
    z = (y - mu)/sigma (Gneiting & Raftery 2007).

    sigma = 0 gives |y - mu|, the CRPS of a point forecast.
    """
    with np.errstate(divide="ignore", invalid="ignore"):
        z = (y - mu) / sigma
        pdf = np.exp(-0.5 * z**2) / np.sqrt(2.0 * np.pi)
        cdf = special.ndtr(z)
        out = sigma * (z * (2.0 * cdf - 1.0) + 2.0 * pdf - 1.0 / _SQRT_PI)
    return np.where(sigma > 0, out, np.abs(y - mu))


def continuous_losses(
    y: FloatArray, y_std: FloatArray, mu: FloatArray, sigma: FloatArray
) -> dict[str, FloatArray]:
    """One loss per estimate for each continuous metric; NaN where it does not apply.

    ``sigma`` NaN marks an estimate without a std: NaN in nll, crps and the coverages.
    """
    err = mu - y
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = np.abs(err) / np.abs(y)
    total = np.sqrt(sigma**2 + y_std**2)  # NaN where sigma is NaN
    has_std = ~np.isnan(sigma)
    losses: dict[str, FloatArray] = {
        "mae": np.abs(err),
        "se": err**2,
        "mre": np.where(y != 0, rel, np.nan),
        "nll": np.where(has_std, gaussian_nll(y, mu, np.where(has_std, total, 1.0)), np.nan),
        "crps": np.where(has_std, gaussian_crps(y, mu, np.where(has_std, total, 1.0)), np.nan),
    }
    for key, level in COVERAGE_LEVELS:
        half = special.ndtri(0.5 + level / 2.0) * total
        losses[key] = np.where(has_std, (np.abs(err) <= half).astype(float), np.nan)
    return losses


def categorical_losses(probs: FloatArray, truth: NDArray[np.int64]) -> dict[str, FloatArray]:
    """One loss per estimate for each categorical metric.

    ``probs`` is (estimates x labels), each row a probability vector over the union of the
    submitted labels and the true labels; ``truth`` the column of each row's true label.
    Accuracy gives 1/m when the true label is one of m labels tied at the top.
    """
    rows = np.arange(probs.shape[0])
    p_true = probs[rows, truth]
    top = probs.max(axis=1)
    tied = np.isclose(probs, top[:, None], rtol=0.0, atol=1e-12)
    correct = np.where(tied[rows, truth], 1.0 / tied.sum(axis=1), 0.0)
    return {
        "log_loss": -np.log(np.clip(p_true, LOG_LOSS_EPS, 1.0)),
        "brier": (probs**2).sum(axis=1) - 2.0 * p_true + 1.0,
        "accuracy": correct,
        "confidence": top,
    }


def expected_calibration_error(confidence: FloatArray, correct: FloatArray) -> float | None:
    """ECE of the top label: sum_b |B_b|/n · |accuracy(B_b) - confidence(B_b)| over
    ``ECE_BINS`` equal-width bins of the confidence ((0, 0.1], ..., (0.9, 1]; 0 in the first)."""
    n = confidence.size
    if n == 0:
        return None
    bins = np.clip(np.ceil(confidence * ECE_BINS).astype(np.int64) - 1, 0, ECE_BINS - 1)
    conf_sum = np.bincount(bins, weights=confidence, minlength=ECE_BINS)
    acc_sum = np.bincount(bins, weights=correct, minlength=ECE_BINS)
    return float(np.abs(acc_sum - conf_sum).sum() / n)


def safe_mean(values: FloatArray, axis: int | None = None) -> FloatArray:
    """The mean of finite ``values`` without overflow: summed after scaling by the largest
    magnitude (a plain sum of values near the float limit is infinite)."""
    scale = np.max(np.abs(values), axis=axis, keepdims=axis is not None, initial=0.0)
    scale = np.where(scale > 0, scale, 1.0)
    mean: FloatArray = np.mean(values / scale, axis=axis, keepdims=axis is not None) * scale
    return mean if axis is None else np.squeeze(mean, axis=axis)


def _nanmean(values: FloatArray) -> float | None:
    kept = values[~np.isnan(values)]
    return float(safe_mean(kept)) if kept.size else None


def summarise(losses: Mapping[str, FloatArray]) -> dict[str, float | None]:
    """The metrics of a set of estimates from their per-estimate losses."""
    out: dict[str, float | None] = {}
    for key, values in losses.items():
        if key == "confidence":
            continue
        if key == "se":
            mean = _nanmean(values)
            out["rmse"] = None if mean is None else float(np.sqrt(mean))
        else:
            out[key] = _nanmean(values)
    return out


def bootstrap_ci(
    losses: FloatArray,
    rng: np.random.Generator,
    resamples: int = BOOTSTRAP_RESAMPLES,
    level: float = BOOTSTRAP_LEVEL,
    sqrt: bool = False,
) -> tuple[float, float] | None:
    """A percentile bootstrap interval of the mean of ``losses`` (NaN losses left out).

    Estimates are resampled with replacement ``resamples`` times in one vectorised draw;
    ``sqrt`` takes the root of each resampled mean (RMSE from squared errors). None when
    fewer than two losses are defined.
    """
    values = losses[~np.isnan(losses)]
    n = values.size
    if n < 2:
        return None
    index = rng.integers(0, n, size=(resamples, n), dtype=np.int32)
    means = safe_mean(values[index], axis=1)
    if sqrt:
        means = np.sqrt(means)
    tail = (1.0 - level) / 2.0
    low, high = np.quantile(means, [tail, 1.0 - tail])
    return float(low), float(high)
