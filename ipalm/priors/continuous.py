"""Continuous category priors: a grid-Bayes random-effects model in log space.

The model (``docs/priors.md`` has the full page): for instance ``j`` of a category,
``theta_j ~ N(mu, tau^2)`` in log units, and its measurements ``x_ij ~ N(theta_j, sigma_ij^2)``
with ``x = log(value)`` and ``sigma = std / value`` (the delta method). ``mu`` has a flat prior and
``tau`` a half-normal(0.5) prior truncated at 1.25, on a fixed log-spaced grid. What a robot needs
for a new object is the *predictive* distribution of ``theta_new``, a mixture of normals in log
space, i.e. a mixture of log-normals in natural units (:class:`PredictiveDistribution`).

The tau prior (``TAU_PRIOR_SCALE``, ``TAU_MAX``): half-normal with scale 0.5 log units, truncated
at 1.25. A log-normal component of log-sd ``s`` has a natural-units variance growing like
``exp(2 s^2)``, so a prior with mass at spreads no category has (the former half-Cauchy on a grid
up to 8) makes the predictive's mean and std meaningless: the seeded mug's mass had mean 3,100 kg
for a median of 0.118 kg. The YCB masses (``ipalm/priors/data/ycb_objects.csv``) of the 8 KG
categories with at least 3 YCB objects have sample log-sds 0.34 (bottle), 0.38 (cup), 0.40
(can), 0.48 (fruit), 0.66 (ball), 0.76 (box), 1.03 (clamp) and 2.0 (block, a few very different
objects): the half-normal(0.5) has its median at 0.34 and its 90th percentile at 0.82, and the
bound 1.25 (a factor 3.5 per sd) is above every one-kind category's spread. Measured 90 %
coverage (``tests/priors/test_models.py``, tau = 0.3, 1,000 categories): K = 3: 90.8 / 94.2 /
93.8 % for noise 0.1 / 1 / 3 tau; K = 10: 91.5 / 88.3 / 95.9 %; K = 30: 90.5 / 87.8 / 93.7 %;
K = 100: 89.9 / 89.1 / 87.7 %; with tau drawn from this prior (4,000 categories, noise 0.2):
91.0 / 89.6 / 89.1 % at K = 3 / 10 / 30. ``docs/priors.md`` has the table. A property family
whose spreads differ should pass its own ``tau_prior_scale``.

Everything here is pure and store-independent:

- :class:`InstanceStats`: the sufficient statistics of one instance (``n``, ``W``, ``S``).
- :class:`CategoryGrid`: the four additive per-grid sums of one (category, property); adding or
  removing an instance is O(G) and exact up to float rounding; JSON-serialisable.
- :func:`predictive`, :func:`robust_predictive`, :func:`with_parent`: the reads;
  :func:`new_category_predictive`: a category without data, from its sibling categories.

Randomness only ever comes from a passed :class:`numpy.random.Generator`.
"""

from __future__ import annotations

import math
from collections.abc import Hashable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from ipalm.graph.evidence import LogObservation, to_log
from ipalm.priors import mixture

FloatArray = npt.NDArray[np.float64]

#: Default grid of the between-instance spread tau (log units); ``TAU_MAX`` also bounds the prior
#: (see the module docstring).
TAU_MIN = 1e-3
TAU_MAX = 1.25
TAU_GRID_SIZE = 96
#: Default scale of the half-normal prior on tau (log units); see the module docstring.
TAU_PRIOR_SCALE = 0.5
#: Robust screen: Iglewicz-Hoaglin modified z-score threshold, and the predictive tail probability
#: under which a candidate is flagged.
SCREEN_Z = 3.5
SCREEN_TAIL_P = 1e-3
#: Below this many instances the robust screen is not run (a median/MAD of two numbers says
#: nothing about which one is wrong).
SCREEN_MIN_INSTANCES = 3
#: ``with_parent`` borrows the parent's tau posterior below this many instances.
PARTIAL_POOLING_MAX_K = 3
#: Between-category spread omega (log units) of the category means below an ancestor, for a
#: category with no data of its own (:func:`new_category_predictive`): its grid's upper bound and
#: its half-normal prior's scale (see the module docstring).
OMEGA_MAX = 1.5
OMEGA_PRIOR_SCALE = 1.0
#: The within-category spread's posterior enters a new category's predictive in this many
#: equal-mass bins (each keeps its mass and mean tau^2), so the mixture stays small.
WITHIN_BINS = 12
#: Grid points whose posterior mass is below this are dropped from a predictive: they change
#: its CDF by less than ~1e-7 but would otherwise dominate the natural-units mean and std.
PRUNE_MASS = 1e-9


class NoData(ValueError):
    """Raised for a predictive of a category with no instances: there is no number to give."""


@dataclass
class InstanceStats:
    """Sufficient statistics of one instance's measurements, in log space.

    ``n`` measurements, ``W = sum sigma^-2`` and ``S = sum sigma^-2 (x - c)`` where ``c`` is the
    category's fixed reference (its first value's log). The instance's combined estimate is
    ``y = S / W`` (relative to ``c``) with variance ``v = 1 / W``. Many precise measurements of one
    instance make ``v`` small but still count as one instance in :class:`CategoryGrid`.
    """

    c: float
    n: int = 0
    W: float = 0.0
    S: float = 0.0

    def add(self, value: float, std: float | None) -> LogObservation:
        """Add one estimate; returns its log form (with the ``floored``/``assumed`` flags)."""
        obs = to_log(value, std)
        w = 1.0 / (obs.sigma * obs.sigma)
        self.n += 1
        self.W += w
        self.S += w * (obs.x - self.c)
        return obs

    def remove(self, value: float, std: float | None) -> LogObservation:
        """Remove an estimate added before with the same ``(value, std)``: the inverse of ``add``.

        When the last measurement goes, the sums are reset to exactly 0.
        """
        if self.n <= 0:
            raise ValueError("no measurement to remove")
        obs = to_log(value, std)
        w = 1.0 / (obs.sigma * obs.sigma)
        self.n -= 1
        if self.n == 0:
            self.W = 0.0
            self.S = 0.0
        else:
            self.W -= w
            self.S -= w * (obs.x - self.c)
        return obs

    @property
    def y(self) -> float:
        """The instance's precision-weighted log value, relative to ``c``."""
        if self.n == 0:
            raise NoData("instance has no measurements")
        return self.S / self.W

    @property
    def v(self) -> float:
        """The variance of ``y`` (log units squared)."""
        if self.n == 0:
            raise NoData("instance has no measurements")
        return 1.0 / self.W

    def to_json(self) -> dict[str, Any]:
        """Plain-JSON state."""
        return {"c": self.c, "n": self.n, "W": self.W, "S": self.S}

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> InstanceStats:
        """Inverse of :meth:`to_json`."""
        return cls(c=float(data["c"]), n=int(data["n"]), W=float(data["W"]), S=float(data["S"]))


_DEFAULT_TAU = np.geomspace(TAU_MIN, TAU_MAX, TAU_GRID_SIZE)
_OMEGA_GRID = np.geomspace(TAU_MIN, OMEGA_MAX, TAU_GRID_SIZE)


def _logsumexp(x: FloatArray) -> float:
    """``log(sum(exp(x)))`` of a finite 1-d array (scipy's is ~10x slower on 96 values)."""
    top = float(np.max(x))
    return top + math.log(float(np.sum(np.exp(x - top))))


def half_normal_logpdf(tau: FloatArray, scale: float) -> FloatArray:
    """Log density of a half-normal(scale) prior at ``tau`` (up to a constant)."""
    out: FloatArray = -0.5 * (tau / scale) ** 2
    return out


@dataclass
class CategoryGrid:
    """Additive per-grid sums of one (category, property) for the random-effects model.

    On the grid ``tau_g`` (log-spaced, ``TAU_GRID_SIZE`` values over ``TAU_MIN..TAU_MAX``):
    ``A_g = sum 1/(v_j+tau_g^2)``, ``B_g = sum y_j/(v_j+tau_g^2)``,
    ``C_g = sum y_j^2/(v_j+tau_g^2)`` and ``D_g = sum log(v_j+tau_g^2)`` over instances ``j``
    (``y_j`` relative to the reference ``c``). ``k`` counts instances. The prior on tau is
    half-normal(``tau_prior_scale``) up to ``TAU_MAX``. ``add_instance``/``remove_instance`` are
    O(G) inverses.
    """

    c: float
    tau_prior_scale: float = TAU_PRIOR_SCALE
    tau: FloatArray = field(default_factory=lambda: _DEFAULT_TAU.copy())
    k: int = 0
    A: FloatArray = field(default_factory=lambda: np.zeros(TAU_GRID_SIZE))
    B: FloatArray = field(default_factory=lambda: np.zeros(TAU_GRID_SIZE))
    C: FloatArray = field(default_factory=lambda: np.zeros(TAU_GRID_SIZE))
    D: FloatArray = field(default_factory=lambda: np.zeros(TAU_GRID_SIZE))

    def __post_init__(self) -> None:
        self.tau = np.asarray(self.tau, dtype=np.float64)
        g = self.tau.shape[0]
        for name in ("A", "B", "C", "D"):
            arr = np.asarray(getattr(self, name), dtype=np.float64)
            if arr.shape != (g,):
                raise ValueError(f"{name} has shape {arr.shape}, grid has {g} points")
            setattr(self, name, arr.copy())
        if not self.tau_prior_scale > 0:
            raise ValueError("tau_prior_scale must be > 0")

    def copy(self) -> CategoryGrid:
        """An independent copy."""
        return CategoryGrid(
            c=self.c,
            tau_prior_scale=self.tau_prior_scale,
            tau=self.tau.copy(),
            k=self.k,
            A=self.A.copy(),
            B=self.B.copy(),
            C=self.C.copy(),
            D=self.D.copy(),
        )

    def _terms(self, y: float, v: float) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        if not (math.isfinite(y) and math.isfinite(v) and v > 0.0):
            raise ValueError(f"need finite y and v > 0, got y={y!r}, v={v!r}")
        d = v + self.tau * self.tau
        a = 1.0 / d
        return a, y * a, y * y * a, np.log(d)

    def add_instance(self, y: float, v: float) -> None:
        """Add one instance's ``(y, v)`` (``y`` relative to ``c``)."""
        a, b, cc, d = self._terms(y, v)
        self.A += a
        self.B += b
        self.C += cc
        self.D += d
        self.k += 1

    def remove_instance(self, y: float, v: float) -> None:
        """Remove an instance added before with the same ``(y, v)``.

        The inverse of :meth:`add_instance` up to float rounding; the sums are reset to exactly 0
        when the last instance goes.
        """
        if self.k <= 0:
            raise ValueError("no instance to remove")
        self.k -= 1
        if self.k == 0:
            for arr in (self.A, self.B, self.C, self.D):
                arr[:] = 0.0
            return
        a, b, cc, d = self._terms(y, v)
        self.A -= a
        self.B -= b
        self.C -= cc
        self.D -= d

    @classmethod
    def from_instances(
        cls,
        c: float,
        ys: npt.ArrayLike,
        vs: npt.ArrayLike,
        tau_prior_scale: float = TAU_PRIOR_SCALE,
        tau: npt.ArrayLike | None = None,
    ) -> CategoryGrid:
        """Build the sums from scratch (a rebuild), vectorised over instances; ``tau`` is the
        grid (the default one when None)."""
        grid = (
            cls(c=c, tau_prior_scale=tau_prior_scale)
            if tau is None
            else cls(
                c=c,
                tau_prior_scale=tau_prior_scale,
                tau=np.asarray(tau, dtype=np.float64),
                A=np.zeros(np.shape(tau)),
                B=np.zeros(np.shape(tau)),
                C=np.zeros(np.shape(tau)),
                D=np.zeros(np.shape(tau)),
            )
        )
        y = np.asarray(ys, dtype=np.float64).reshape(-1)
        v = np.asarray(vs, dtype=np.float64).reshape(-1)
        if y.shape != v.shape:
            raise ValueError("ys and vs differ in length")
        if y.size == 0:
            return grid
        if not (np.all(np.isfinite(y)) and np.all(np.isfinite(v)) and np.all(v > 0)):
            raise ValueError("need finite ys and vs > 0")
        d = v[:, None] + grid.tau[None, :] ** 2
        a = 1.0 / d
        grid.A = a.sum(axis=0)
        grid.B = (y[:, None] * a).sum(axis=0)
        grid.C = ((y * y)[:, None] * a).sum(axis=0)
        grid.D = np.log(d).sum(axis=0)
        grid.k = int(y.size)
        return grid

    def log_tau_prior_mass(self) -> FloatArray:
        """Log prior mass of each grid point: half-normal density times ``tau`` (the Jacobian of
        the log-spaced grid), normalised."""
        lp = half_normal_logpdf(self.tau, self.tau_prior_scale) + np.log(self.tau)
        out: FloatArray = lp - _logsumexp(lp)
        return out

    def tau_posterior(self, log_prior_mass: FloatArray | None = None) -> FloatArray:
        """Posterior probabilities of the grid points of tau (sum to 1).

        ``log p(tau_g | y) = log p(tau_g) + log tau_g - D_g/2 - (C_g - B_g^2/A_g)/2 - log(A_g)/2``
        (BDA3 section 5.4). ``log_prior_mass`` overrides the half-normal prior (a parent's
        posterior, see :func:`with_parent`); it already includes the grid Jacobian.
        """
        lp = self.log_tau_prior_mass() if log_prior_mass is None else log_prior_mass
        logpost = lp + self.log_tau_likelihood()
        w: FloatArray = np.exp(logpost - _logsumexp(logpost))
        return w

    def log_tau_likelihood(self) -> FloatArray:
        """The log marginal likelihood of each grid point of tau (``mu`` integrated out under its
        flat prior), up to a constant; 0 everywhere for one instance."""
        if self.k == 0:
            raise NoData("category has no instances")
        quad = np.maximum(self.C - self.B * self.B / self.A, 0.0)
        out: FloatArray = -0.5 * self.D - 0.5 * quad - 0.5 * np.log(self.A)
        return out

    def sums_close(self, other: CategoryGrid, rtol: float) -> bool:
        """True when ``k`` is equal and the sums agree with ``other``'s to relative ``rtol``."""
        if self.k != other.k or self.tau.shape != other.tau.shape:
            return False
        return all(
            bool(np.all(np.abs(x - y) <= rtol * np.maximum(np.abs(x), np.abs(y)) + 1e-300))
            for x, y in ((self.A, other.A), (self.B, other.B), (self.C, other.C), (self.D, other.D))
        )

    def to_json(self) -> dict[str, Any]:
        """Plain-JSON state (lists of floats); :meth:`from_json` restores it exactly."""
        return {
            "c": self.c,
            "tau_prior_scale": self.tau_prior_scale,
            "tau": self.tau.tolist(),
            "k": self.k,
            "A": self.A.tolist(),
            "B": self.B.tolist(),
            "C": self.C.tolist(),
            "D": self.D.tolist(),
        }

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> CategoryGrid:
        """Inverse of :meth:`to_json`."""
        return cls(
            c=float(data["c"]),
            tau_prior_scale=float(data["tau_prior_scale"]),
            tau=np.asarray(data["tau"], dtype=np.float64),
            k=int(data["k"]),
            A=np.asarray(data["A"], dtype=np.float64),
            B=np.asarray(data["B"], dtype=np.float64),
            C=np.asarray(data["C"], dtype=np.float64),
            D=np.asarray(data["D"], dtype=np.float64),
        )


class PredictiveDistribution:
    """A mixture of normals in log space, exposed in natural units as a log-normal mixture.

    ``weights`` (sum 1), ``means`` and ``sds`` are the components' parameters in log units;
    components of negligible weight (``PRUNE_MASS``) are dropped. The scipy.stats-like methods
    (``pdf``, ``cdf``, ``ppf``, ``mean``, ``std``, ``median``, ``interval``, ``rvs``) are in
    natural units; ``log_cdf_at`` and ``log_median`` work in log units. The math is
    ``ipalm.priors.mixture``'s, the same as the client's scipy distribution.
    ``mean`` and ``std`` can be dominated by the upper tail when ``tau`` is uncertain (a category
    with few instances): prefer the median and quantiles.
    """

    def __init__(self, weights: npt.ArrayLike, means: npt.ArrayLike, sds: npt.ArrayLike) -> None:
        w, m, s = mixture.check_components(weights, means, sds)
        keep = w > PRUNE_MASS
        self.weights: FloatArray = w[keep] / w[keep].sum()
        self.means: FloatArray = m[keep]
        self.sds: FloatArray = s[keep]

    # -- log space -------------------------------------------------------------------------
    def log_cdf_at(self, z: npt.ArrayLike) -> FloatArray:
        """CDF at log value(s) ``z``."""
        return mixture.log_cdf(z, self.weights, self.means, self.sds)

    def log_sf_at(self, z: npt.ArrayLike) -> FloatArray:
        """Survival function (1 - CDF) at log value(s) ``z``, accurate in the upper tail."""
        return mixture.log_sf(z, self.weights, self.means, self.sds)

    def log_ppf(self, q: float) -> float:
        """Quantile in log units, by root finding (brentq) on the mixture CDF."""
        return mixture.log_ppf(q, self.weights, self.means, self.sds)

    def log_median(self) -> float:
        """Median in log units."""
        return self.log_ppf(0.5)

    def log_mean(self) -> float:
        """Mean in log units."""
        return float(self.weights @ self.means)

    def log_std(self) -> float:
        """Standard deviation in log units."""
        m = self.log_mean()
        var = float(self.weights @ (self.sds**2 + (self.means - m) ** 2))
        return math.sqrt(var)

    def two_sided_tail(self, z: float, extra_var: float = 0.0) -> float:
        """Two-sided tail probability ``2 min(F, 1 - F)`` of log value ``z``; ``extra_var`` widens
        every component (a candidate's own measurement variance)."""
        s = np.sqrt(self.sds**2 + extra_var)
        lower = float(mixture.log_cdf(z, self.weights, self.means, s))
        upper = float(mixture.log_sf(z, self.weights, self.means, s))
        return min(1.0, 2.0 * min(lower, upper))

    # -- natural units ---------------------------------------------------------------------
    def pdf(self, x: npt.ArrayLike) -> FloatArray:
        """Density in natural units (0 for x <= 0)."""
        return mixture.pdf(x, self.weights, self.means, self.sds)

    def cdf(self, x: npt.ArrayLike) -> FloatArray:
        """CDF in natural units (0 for x <= 0)."""
        xx = np.asarray(x, dtype=np.float64)
        z = np.log(np.where(xx > 0, xx, 1.0))
        out: FloatArray = np.where(xx > 0, self.log_cdf_at(z), 0.0)
        return out

    def ppf(self, q: npt.ArrayLike) -> FloatArray:
        """Quantile(s) in natural units."""
        qq = np.asarray(q, dtype=np.float64)
        flat = [math.exp(self.log_ppf(float(v))) for v in qq.reshape(-1)]
        return np.asarray(flat, dtype=np.float64).reshape(qq.shape)

    def median(self) -> float:
        """Median in natural units."""
        return math.exp(self.log_median())

    def mean(self) -> float:
        """Mean in natural units: ``sum w exp(m + s^2/2)`` (heavy-tailed when tau is uncertain)."""
        return mixture.mean(self.weights, self.means, self.sds)

    def var(self) -> float:
        """Variance in natural units."""
        return mixture.var(self.weights, self.means, self.sds)

    def std(self) -> float:
        """Standard deviation in natural units."""
        return math.sqrt(self.var())

    def interval(self, confidence: float) -> tuple[float, float]:
        """Equal-tailed interval with the given probability, in natural units."""
        if not 0.0 < confidence < 1.0:
            raise ValueError("confidence must be in (0, 1)")
        a = (1.0 - confidence) / 2.0
        return math.exp(self.log_ppf(a)), math.exp(self.log_ppf(1.0 - a))

    def quantiles(self, qs: Sequence[float] = (0.05, 0.5, 0.95)) -> tuple[float, ...]:
        """Several quantiles in natural units."""
        return tuple(math.exp(self.log_ppf(q)) for q in qs)

    def rvs(self, size: int | tuple[int, ...], random_state: np.random.Generator) -> FloatArray:
        """Draws in natural units; randomness only from ``random_state``."""
        shape = (size,) if isinstance(size, int) else tuple(size)
        return mixture.draws(shape, self.weights, self.means, self.sds, random_state)


def predictive(
    grid: CategoryGrid, log_prior_mass: FloatArray | None = None
) -> PredictiveDistribution:
    """The predictive distribution of a new instance of the category.

    ``sum_g pi_g N(c + B_g/A_g, tau_g^2 + 1/A_g)`` in log space, with ``pi`` the tau posterior.
    With no instances it raises :class:`NoData` (never a made-up number). With one instance the
    data say nothing about tau (``C - B^2/A = 0`` and the other terms cancel), so the tau prior
    alone sets the spread.
    """
    pi = grid.tau_posterior(log_prior_mass)
    means = grid.c + grid.B / grid.A
    sds = np.sqrt(grid.tau**2 + 1.0 / grid.A)
    return PredictiveDistribution(pi, means, sds)


def with_parent(grid: CategoryGrid, parent: CategoryGrid) -> PredictiveDistribution:
    """Partial pooling: the predictive of ``grid`` with the parent's tau posterior as its prior.

    Used when the category has fewer than ``PARTIAL_POOLING_MAX_K`` instances (and the parent has
    at least one); otherwise this is :func:`predictive` of ``grid`` alone. The parent only informs
    the spread tau, not the location (a child category may sit elsewhere). Raises
    :class:`NoData` when ``grid`` has no instances (ask the parent's predictive instead).
    """
    if grid.k == 0:
        raise NoData("category has no instances; use the parent's predictive")
    if grid.k >= PARTIAL_POOLING_MAX_K or parent.k == 0:
        return predictive(grid)
    if not np.array_equal(grid.tau, parent.tau):
        raise ValueError("parent and child grids differ")
    log_mass = np.log(np.maximum(parent.tau_posterior(), 1e-300))
    return predictive(grid, log_mass)


def _within_posterior(grids: Sequence[CategoryGrid]) -> FloatArray:
    """The posterior of one within-category spread tau shared by ``grids`` (each with its own
    mean): the tau prior times every grid's likelihood."""
    first = grids[0]
    if any(g.c != first.c or not np.array_equal(g.tau, first.tau) for g in grids):
        raise ValueError("category grids differ in reference or tau grid")
    log_post = first.log_tau_prior_mass() + sum(
        (g.log_tau_likelihood() for g in grids), np.zeros_like(first.tau)
    )
    out: FloatArray = np.exp(log_post - _logsumexp(log_post))
    return out


def _between(grids: Sequence[CategoryGrid], rho: FloatArray) -> CategoryGrid:
    """The grid of the between-category spread omega whose instances are the means of
    ``grids``: each mean's posterior mean and variance with tau (posterior ``rho``) integrated
    out."""
    centre = np.array([float(rho @ (g.B / g.A)) for g in grids])
    second = np.array([float(rho @ (1.0 / g.A + (g.B / g.A) ** 2)) for g in grids])
    variance = np.maximum(second - centre**2, 1e-12)
    return CategoryGrid.from_instances(0.0, centre, variance, OMEGA_PRIOR_SCALE, _OMEGA_GRID)


def new_category_predictive(
    siblings: Sequence[CategoryGrid], families: Sequence[Sequence[CategoryGrid]] = ()
) -> PredictiveDistribution:
    """The predictive of an instance of a category with no data, from its sibling categories.

    Two levels in log space: ``theta_j ~ N(mu_c, tau^2)`` within category ``c``, and
    ``mu_c ~ N(m_f, omega^2)`` between the categories of one family ``f`` (the siblings, and
    each of ``families``: the other groups of categories under one parent in the graph). One
    ``tau`` is shared by every category and one ``omega`` by every family, each family with its
    own flat ``m_f``: ``tau``'s posterior is the tau prior times every category's likelihood,
    ``omega``'s (on its own grid up to ``OMEGA_MAX``, half-normal(``OMEGA_PRIOR_SCALE``) prior)
    the prior times every family's, so that a few siblings do not leave either spread to a
    vague prior. Each category enters its family's level as its mean's posterior (mean and
    variance, ``tau`` integrated out). The answer is
    ``sum_{h,g} pi_h rho_g N(m_h, s_h^2 + tau_g^2)``: the predictive of a new sibling's mean,
    widened by the within-category spread. Pooling the siblings' instances instead would let
    the category with most instances set the location and lose the spread between categories.
    Every grid shares one ``c`` and tau grid.
    """
    grids = [g for g in siblings if g.k > 0]
    if not grids:
        raise NoData("no sibling category has instances")
    others = [[g for g in family if g.k > 0] for family in families]
    others = [family for family in others if family]
    rho = _within_posterior([*grids, *(g for family in others for g in family)])
    between = _between(grids, rho)
    log_omega = between.log_tau_prior_mass() + sum(
        (_between(family, rho).log_tau_likelihood() for family in others),
        np.zeros_like(between.tau),
    )
    top = predictive(between, log_omega - _logsumexp(log_omega))
    mass, tau2 = _equal_mass_bins(rho, grids[0].tau ** 2, WITHIN_BINS)
    weights = np.outer(top.weights, mass)
    means = np.broadcast_to(grids[0].c + top.means[:, None], weights.shape)
    sds = np.sqrt(top.sds[:, None] ** 2 + tau2[None, :])
    return PredictiveDistribution(weights.ravel(), means.ravel(), sds.ravel())


def _equal_mass_bins(
    weights: FloatArray, values: FloatArray, bins: int
) -> tuple[FloatArray, FloatArray]:
    """A distribution on sorted ``values`` merged into about ``bins`` bins of equal mass, each
    with its mass and its mass-weighted mean value."""
    cumulative = np.cumsum(weights) - 0.5 * weights
    index = np.minimum((cumulative * bins).astype(int), bins - 1)
    mass: FloatArray = np.bincount(index, weights, bins).astype(np.float64)
    total: FloatArray = np.bincount(index, weights * values, bins).astype(np.float64)
    keep = mass > 0
    return mass[keep], total[keep] / mass[keep]


def robust_predictive(
    grid: CategoryGrid,
    instances: Sequence[tuple[float, float, Hashable]],
) -> tuple[PredictiveDistribution, list[tuple[Hashable, str]]]:
    """The predictive of ``grid`` after the read-time robust screen.

    ``instances`` are every instance in ``grid`` as ``(y, v, key)`` (``y`` relative to
    ``grid.c``). Candidates: ``|y_j - median| / sqrt(1.4826^2 MAD^2 + v_j) > 3.5``
    (Iglewicz-Hoaglin). The grid is refitted without all candidates; a candidate is flagged when
    its two-sided tail probability under that refit (widened by its own ``v_j``) is below
    ``1e-3``. The returned predictive uses the sums minus the flagged contributions, so it equals
    the predictive of the category without those instances. Order-independent; not run below
    ``SCREEN_MIN_INSTANCES`` instances. Returns ``(predictive, [(key, reason), ...])``.
    """
    if len(instances) != grid.k:
        raise ValueError(f"{len(instances)} instances given, grid holds {grid.k}")
    if grid.k == 0:
        raise NoData("category has no instances")
    if grid.k < SCREEN_MIN_INSTANCES:
        return predictive(grid), []
    y = np.array([float(t[0]) for t in instances])
    v = np.array([float(t[1]) for t in instances])
    med = float(np.median(y))
    mad = float(np.median(np.abs(y - med)))
    score = np.abs(y - med) / np.sqrt((1.4826 * mad) ** 2 + v)
    cand = np.flatnonzero(score > SCREEN_Z)
    if cand.size == 0:
        return predictive(grid), []
    refit = grid.copy()
    for j in cand:
        refit.remove_instance(float(y[j]), float(v[j]))
    if refit.k == 0:
        return predictive(grid), []
    ref = predictive(refit)
    flagged: list[tuple[Hashable, str]] = []
    final = grid.copy()
    for j in cand:
        p = ref.two_sided_tail(grid.c + float(y[j]), extra_var=float(v[j]))
        if p < SCREEN_TAIL_P:
            final.remove_instance(float(y[j]), float(v[j]))
            factor = math.exp(float(y[j]) - (ref.log_median() - grid.c))
            flagged.append(
                (
                    instances[int(j)][2],
                    f"robust outlier: modified z = {score[j]:.1f} > {SCREEN_Z} from the median of"
                    f" {grid.k} instances, and two-sided predictive tail probability {p:.2g}"
                    f" < {SCREEN_TAIL_P:g} under the fit without the {cand.size} candidate(s)"
                    f" ({factor:.3g} x the refitted median)",
                )
            )
    if not flagged:
        return predictive(grid), []
    return predictive(final), flagged
