"""Categorical category priors: a Dirichlet per (category, categorical property).

``alpha = alpha0 + hard counts + capped soft evidence``:

- every label starts at ``alpha0`` (default 0.5, the Jeffreys prior);
- a hard (ground-truth) label counts 1;
- classifier outputs (probability vectors) are soft evidence: per (source, instance) their mean
  vector counts with weight ``min(n * w, cap)`` (default ``w = 0.25``, ``cap = 0.5``: an instance
  never weighs more than half a ground-truth label, however often it is classified), and a
  source's total soft weight is capped at ``source_cap`` (default 50) by scaling all its
  contributions down. A classifier already carries its training prior, so without the source cap
  a biased classifier makes the prior confidently wrong.

Uploads are O(L) (L labels) and ``add``/``remove`` are exact inverses: the state is integer hard
counts and, per (source, instance), the count and sum of its vectors; the capped weights are
applied at read time (O(number of (source, instance) entries)). JSON-serialisable.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy import stats

FloatArray = npt.NDArray[np.float64]

ALPHA0 = 0.5
SOFT_WEIGHT = 0.25
SOFT_INSTANCE_CAP = 0.5
SOFT_SOURCE_CAP = 50.0


@dataclass
class _SoftEntry:
    n: int
    total: list[float]


@dataclass(frozen=True)
class LabelSummary:
    """One label of a categorical prior: posterior mean and an equal-tailed credible interval."""

    label: str
    probability: float
    lower: float
    upper: float


@dataclass
class DirichletPrior:
    """The Dirichlet state of one (category, categorical property) over fixed ``labels``."""

    labels: list[str]
    alpha0: float = ALPHA0
    soft_weight: float = SOFT_WEIGHT
    soft_instance_cap: float = SOFT_INSTANCE_CAP
    soft_source_cap: float = SOFT_SOURCE_CAP
    hard: list[int] = field(default_factory=list)
    soft: dict[str, dict[str, _SoftEntry]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if len(set(self.labels)) != len(self.labels) or len(self.labels) < 2:
            raise ValueError("need at least two distinct labels")
        if not self.hard:
            self.hard = [0] * len(self.labels)
        if len(self.hard) != len(self.labels):
            raise ValueError("hard counts and labels differ in length")
        if not (self.alpha0 > 0 and self.soft_weight >= 0 and self.soft_instance_cap >= 0):
            raise ValueError("alpha0 must be > 0 and the soft weights >= 0")
        if not self.soft_source_cap >= 0:
            raise ValueError("soft_source_cap must be >= 0")
        self._index = {label: i for i, label in enumerate(self.labels)}

    def _label_index(self, label: str) -> int:
        try:
            return self._index[label]
        except KeyError:
            raise KeyError(f"unknown label {label!r}") from None

    # -- evidence --------------------------------------------------------------------------
    def add_hard(self, label: str) -> None:
        """Add one ground-truth label (counts 1)."""
        self.hard[self._label_index(label)] += 1

    def remove_hard(self, label: str) -> None:
        """Remove a ground-truth label added before."""
        i = self._label_index(label)
        if self.hard[i] <= 0:
            raise ValueError(f"no hard label {label!r} to remove")
        self.hard[i] -= 1

    def _vector(self, probs: Mapping[str, float] | Sequence[float]) -> list[float]:
        if isinstance(probs, Mapping):
            vec = [0.0] * len(self.labels)
            for label, p in probs.items():
                vec[self._label_index(label)] = float(p)
        else:
            vec = [float(p) for p in probs]
            if len(vec) != len(self.labels):
                raise ValueError("probability vector and labels differ in length")
        if any(not (math.isfinite(p) and p >= 0.0) for p in vec):
            raise ValueError("probabilities must be finite and >= 0")
        total = sum(vec)
        if total <= 0.0:
            raise ValueError("probability vector sums to 0")
        return [p / total for p in vec]

    def add_soft(
        self, source: str, instance: str, probs: Mapping[str, float] | Sequence[float]
    ) -> None:
        """Add one classifier output for ``instance`` from ``source`` (normalised to sum 1)."""
        vec = self._vector(probs)
        entry = self.soft.setdefault(source, {}).setdefault(
            instance, _SoftEntry(0, [0.0] * len(self.labels))
        )
        entry.n += 1
        entry.total = [t + p for t, p in zip(entry.total, vec, strict=True)]

    def remove_soft(
        self, source: str, instance: str, probs: Mapping[str, float] | Sequence[float]
    ) -> None:
        """Remove a classifier output added before; the entry disappears with its last vector."""
        vec = self._vector(probs)
        entry = self.soft.get(source, {}).get(instance)
        if entry is None or entry.n <= 0:
            raise ValueError(f"no soft evidence from {source!r} for {instance!r}")
        entry.n -= 1
        if entry.n == 0:
            del self.soft[source][instance]
            if not self.soft[source]:
                del self.soft[source]
        else:
            entry.total = [t - p for t, p in zip(entry.total, vec, strict=True)]

    # -- reads -----------------------------------------------------------------------------
    def soft_counts(self) -> FloatArray:
        """The capped soft pseudo-counts per label, summed over sources."""
        out = np.zeros(len(self.labels))
        for entries in self.soft.values():
            src = np.zeros(len(self.labels))
            weight = 0.0
            for e in entries.values():
                w = min(e.n * self.soft_weight, self.soft_instance_cap)
                src += w * np.asarray(e.total) / e.n
                weight += w
            if weight > self.soft_source_cap:
                src *= self.soft_source_cap / weight
            out += src
        return out

    def alpha(self) -> FloatArray:
        """Posterior Dirichlet parameters."""
        out: FloatArray = self.alpha0 + np.asarray(self.hard, dtype=np.float64) + self.soft_counts()
        return out

    def mean(self) -> dict[str, float]:
        """Posterior mean probability of each label."""
        a = self.alpha()
        return {label: float(x) for label, x in zip(self.labels, a / a.sum(), strict=True)}

    def intervals(self, confidence: float = 0.9) -> list[LabelSummary]:
        """Per-label posterior mean and equal-tailed credible interval (Beta marginals)."""
        if not 0.0 < confidence < 1.0:
            raise ValueError("confidence must be in (0, 1)")
        a = self.alpha()
        total = float(a.sum())
        lo, hi = stats.beta.interval(confidence, a, total - a)
        return [
            LabelSummary(label, float(a[i] / total), float(lo[i]), float(hi[i]))
            for i, label in enumerate(self.labels)
        ]

    def dirichlet(self) -> Any:
        """A frozen ``scipy.stats.dirichlet`` of the posterior."""
        return stats.dirichlet(self.alpha())

    def rvs(self, size: int, random_state: np.random.Generator) -> FloatArray:
        """Draws of the label probabilities; randomness only from ``random_state``."""
        out: FloatArray = random_state.dirichlet(self.alpha(), size=size)
        return out

    # -- persistence -----------------------------------------------------------------------
    def to_json(self) -> dict[str, Any]:
        """Plain-JSON state; :meth:`from_json` restores it exactly."""
        return {
            "labels": list(self.labels),
            "alpha0": self.alpha0,
            "soft_weight": self.soft_weight,
            "soft_instance_cap": self.soft_instance_cap,
            "soft_source_cap": self.soft_source_cap,
            "hard": list(self.hard),
            "soft": {
                src: {inst: {"n": e.n, "total": list(e.total)} for inst, e in entries.items()}
                for src, entries in self.soft.items()
            },
        }

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> DirichletPrior:
        """Inverse of :meth:`to_json`."""
        soft = {
            str(src): {
                str(inst): _SoftEntry(int(e["n"]), [float(t) for t in e["total"]])
                for inst, e in entries.items()
            }
            for src, entries in data["soft"].items()
        }
        return cls(
            labels=[str(x) for x in data["labels"]],
            alpha0=float(data["alpha0"]),
            soft_weight=float(data["soft_weight"]),
            soft_instance_cap=float(data["soft_instance_cap"]),
            soft_source_cap=float(data["soft_source_cap"]),
            hard=[int(x) for x in data["hard"]],
            soft=soft,
        )
