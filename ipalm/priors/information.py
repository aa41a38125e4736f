"""Expected information gain of one observation, in nats (pure numpy; ``docs/exploration.md``).

- **Categorical**: a belief ``b`` over ``L`` true labels and a sensor's confusion matrix ``M``
  (``M[i, j] = P(reported i | true j)``, every column summing to 1). The gain is the mutual
  information ``I(T; R) = H(b) - sum_i r_i H(b | i)`` with ``r = M b`` and
  ``b(j | i) = M[i, j] b_j / r_i``: exact, O(L_r * L).
- **Continuous**, Gaussian in the log domain: a belief of log-sd ``s`` and a reading of log-sd
  ``sigma`` gain ``0.5 ln(1 + s^2 / sigma^2)``; the posterior log-sd is
  ``(s^-2 + sigma^-2)^-1/2``.
- **Through a coupled node**: a categorical belief ``b`` whose labels each predict the reading as
  a Gaussian ``N(m_j, v_j)`` in the log domain (a material's density, say, plus the reading's
  noise). ``I(T; Y) = H(Y) - sum_j b_j H(Y | j)``, with the mixture's entropy ``H(Y)`` by
  trapezoidal quadrature on a grid of ``QUADRATURE_POINTS`` points over +-``QUADRATURE_SDS``
  component sds (the components' entropies are closed-form).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

#: Points of the quadrature grid of a Gaussian mixture's entropy.
QUADRATURE_POINTS = 2001
#: How far the grid reaches beyond the outermost components, in their sds.
QUADRATURE_SDS = 8.0


def entropy(p: npt.ArrayLike) -> float:
    """The Shannon entropy (nats) of a probability vector (0 log 0 = 0)."""
    q = np.asarray(p, dtype=np.float64)
    q = q[q > 0.0]
    return float(max(0.0, -np.sum(q * np.log(q))))


def _check_belief(belief: npt.ArrayLike) -> FloatArray:
    b = np.asarray(belief, dtype=np.float64)
    if b.ndim != 1 or b.size == 0 or not np.all(np.isfinite(b)) or np.any(b < 0.0):
        raise ValueError("a belief is a non-empty vector of finite probabilities >= 0")
    total = float(b.sum())
    if total <= 0.0:
        raise ValueError("a belief must have positive mass")
    out: FloatArray = b / total
    return out


@dataclass(frozen=True)
class CategoricalOutcome:
    """One possible report of a sensor: its predictive probability and the posterior after it."""

    report: int
    probability: float
    posterior: FloatArray


@dataclass(frozen=True)
class CategoricalGain:
    """The expected information gain of a categorical observation, and what may follow it."""

    gain: float
    entropy_before: float
    expected_entropy_after: float
    outcomes: tuple[CategoricalOutcome, ...]


def categorical_gain(belief: npt.ArrayLike, confusion: npt.ArrayLike) -> CategoricalGain:
    """The mutual information between the true label (``belief``) and a report of a sensor
    of ``confusion`` matrix (reports x true labels, columns summing to 1), with every report's
    probability and posterior. The gain is in ``[0, H(belief)]``."""
    b = _check_belief(belief)
    m = np.asarray(confusion, dtype=np.float64)
    if m.ndim != 2 or m.shape[1] != b.size or not np.all(np.isfinite(m)) or np.any(m < 0.0):
        raise ValueError(f"a confusion matrix of {b.size} columns of finite entries >= 0")
    cols = m.sum(axis=0)
    if np.any(cols <= 0.0):
        raise ValueError("every column of a confusion matrix needs positive mass")
    m = m / cols
    joint = m * b  # joint[i, j] = P(report i, true j)
    r = joint.sum(axis=1)
    h_before = entropy(b)
    outcomes = []
    after = 0.0
    for i in np.flatnonzero(r > 0.0):
        post = joint[i] / r[i]
        after += float(r[i]) * entropy(post)
        outcomes.append(CategoricalOutcome(int(i), float(r[i]), post))
    gain = min(max(h_before - after, 0.0), h_before)
    return CategoricalGain(gain, h_before, max(h_before - gain, 0.0), tuple(outcomes))


@dataclass(frozen=True)
class GaussianGain:
    """The gain of a Gaussian reading of a Gaussian (log-domain) belief, and the log-sd after."""

    gain: float
    log_std_before: float
    log_std_after: float


def gaussian_gain(prior_log_std: float, noise_log_std: float) -> GaussianGain:
    """``0.5 ln(1 + s^2 / sigma^2)`` for a belief of log-sd ``s`` read with log-sd ``sigma``.

    A noise of 0 (a perfect reading of a continuous quantity) has no finite gain and is a
    ValueError; a belief of sd 0 gains 0."""
    s, sigma = float(prior_log_std), float(noise_log_std)
    if not (math.isfinite(s) and s >= 0.0):
        raise ValueError(f"a belief's log-sd must be finite and >= 0, got {s!r}")
    if not (math.isfinite(sigma) and sigma > 0.0):
        raise ValueError(f"a reading's log-sd must be finite and > 0, got {sigma!r}")
    gain = 0.5 * math.log1p((s / sigma) ** 2)
    after = 1.0 / math.sqrt(1.0 / sigma**2 + (1.0 / s**2 if s > 0.0 else math.inf))
    return GaussianGain(gain, s, after)


def _normal_entropy(var: FloatArray) -> FloatArray:
    out: FloatArray = 0.5 * np.log(2.0 * math.pi * math.e * var)
    return out


def mixture_gain(
    belief: npt.ArrayLike,
    means: Sequence[float] | FloatArray,
    variances: Sequence[float] | FloatArray,
) -> float:
    """``I(T; Y)`` for a label ``T`` of ``belief`` and a reading ``Y | T = j ~ N(means[j],
    variances[j])``: the mixture's entropy by quadrature minus the components' mean entropy,
    clipped to ``[0, H(belief)]``. Labels of zero belief are left out."""
    b = _check_belief(belief)
    mu = np.asarray(means, dtype=np.float64)
    var = np.asarray(variances, dtype=np.float64)
    if mu.shape != b.shape or var.shape != b.shape:
        raise ValueError("one mean and one variance per label")
    if not (np.all(np.isfinite(mu)) and np.all(np.isfinite(var)) and np.all(var > 0.0)):
        raise ValueError("finite means and positive finite variances")
    keep = b > 0.0
    b, mu, var = b[keep], mu[keep], var[keep]
    sd = np.sqrt(var)
    lo = float(np.min(mu - QUADRATURE_SDS * sd))
    hi = float(np.max(mu + QUADRATURE_SDS * sd))
    y = np.linspace(lo, hi, QUADRATURE_POINTS)
    log_comp = -0.5 * (y[None, :] - mu[:, None]) ** 2 / var[:, None] - 0.5 * np.log(
        2.0 * math.pi * var[:, None]
    )
    log_mix = np.logaddexp.reduce(np.log(b)[:, None] + log_comp, axis=0)
    dens = np.exp(log_mix)
    h_mix = -float(np.trapezoid(dens * log_mix, y))
    h_cond = float(np.sum(b * _normal_entropy(var)))
    return min(max(h_mix - h_cond, 0.0), entropy(b))


def grouped_mixture_gain(
    belief: npt.ArrayLike,
    label_of: npt.ArrayLike,
    weights: npt.ArrayLike,
    means: npt.ArrayLike,
    variances: npt.ArrayLike,
) -> float:
    """``I(T; Y)`` for a label ``T`` of ``belief`` and a reading ``Y`` whose law given ``T = j``
    is a mixture of normals: the components ``c`` with ``label_of[c] == j``, of joint weights
    ``weights[c]`` (``P(T = j, component c)``; summing over ``j``'s components to
    ``belief[j]``). By quadrature, clipped to ``[0, H(belief)]``; ``mixture_gain`` is the
    case of one component per label."""
    b = _check_belief(belief)
    index = np.asarray(label_of, dtype=np.int64)
    w = np.asarray(weights, dtype=np.float64)
    mu = np.asarray(means, dtype=np.float64)
    var = np.asarray(variances, dtype=np.float64)
    if not (index.shape == w.shape == mu.shape == var.shape and index.ndim == 1):
        raise ValueError("one label, weight, mean and variance per component")
    if np.any((index < 0) | (index >= len(b))):
        raise ValueError("a component's label is outside the belief")
    if not (np.all(np.isfinite(mu)) and np.all(np.isfinite(var)) and np.all(var > 0.0)):
        raise ValueError("finite means and positive finite variances")
    keep = w > 0.0
    index, w, mu, var = index[keep], w[keep], mu[keep], var[keep]
    if len(w) == 0:
        return 0.0
    sd = np.sqrt(var)
    y = np.linspace(
        float(np.min(mu - QUADRATURE_SDS * sd)),
        float(np.max(mu + QUADRATURE_SDS * sd)),
        QUADRATURE_POINTS,
    )
    comp = (
        w[:, None]
        * np.exp(-0.5 * (y[None, :] - mu[:, None]) ** 2 / var[:, None])
        / np.sqrt(2.0 * math.pi * var[:, None])
    )
    joint = np.zeros((len(b), len(y)))
    np.add.at(joint, index, comp)
    total = joint.sum(axis=0)
    mass = joint.sum(axis=1) / max(float(joint.sum()), 1e-300)
    present = mass > 0.0
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(joint > 0.0, joint / (mass[:, None] * total[None, :]), 1.0)
        integrand = np.where(joint > 0.0, joint * np.log(ratio), 0.0)
    gain = float(np.trapezoid(integrand[present].sum(axis=0), y)) / float(np.trapezoid(total, y))
    return min(max(gain, 0.0), entropy(b))
