"""How far a categorical belief trusts each classifier source: its measured error rate.

A classifier's output ``p`` (a probability vector over ``L`` labels) enters an instance's
belief as the likelihood ``(1 - e) p + e / L``: with probability ``e`` the output says nothing
about the object (the classifier failed: a wrong detection, another object in view). So no
single source sets a label to exactly 0 or 1 (a label it gave 0 keeps ``e / L``; the
likelihood ratio between two labels is at most ``1 + L (1 - e) / e``), and two sources that
disagree each keep the other's labels alive instead of leaving a label neither ranked first.

``e`` is the source's error on the objects whose label is known (a ground-truth label, or for
the category its stated category): the mean of ``1 - p(true label)``, smoothed towards the
default with the weight of ``PRIOR_OBJECTS`` objects, and kept in [``MIN_ERROR``,
``MAX_ERROR``]. A source with no such object gets the default of its property's labels
(``DEFAULT_ERROR``): the error the CTU lab measured for its own classifiers of them
(``ctu-vras/actsel`` ``configs/actions.json``, the weighted mean of each confusion matrix's
diagonal): 1 - 0.634 for the category (cat-vision), 1 - 0.243 for the material (mat-vision;
mat-sound is right on 10 %).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from ipalm.graph.evidence import LabelStat

FloatArray = npt.NDArray[np.float64]

DEFAULT_ERROR = {"category": 1.0 - 0.634, "material": 1.0 - 0.243}
PRIOR_OBJECTS = 2.0
MIN_ERROR = 0.05
MAX_ERROR = 0.95


@dataclass(frozen=True)
class SourceReliability:
    """A source's error rate ``error`` and the ``objects`` of known label it was measured on."""

    source: str
    error: float
    objects: int

    def note(self) -> str:
        """One line saying how much the belief trusts the source, and why."""
        basis = (
            f"measured on {self.objects} object{'s' if self.objects != 1 else ''} of known label"
            if self.objects
            else "the default: no object of known label"
        )
        return f"{self.source}: error rate {self.error:.2f} ({basis})"


def output_vector(row: LabelStat, labels: Sequence[str]) -> FloatArray | None:
    """A row's mean classifier output over ``labels`` (renormalised), None without one."""
    if row.n == 0:
        return None
    index = {label: i for i, label in enumerate(labels)}
    vec = np.zeros(len(labels))
    for label, total in row.total.items():
        if label in index:
            vec[index[label]] = max(total / row.n, 0.0)
    total = float(vec.sum())
    return vec / total if total > 0 else None


def reliabilities(
    rows: Iterable[LabelStat],
    known: Mapping[str, Mapping[str, float]],
    labels: Sequence[str],
    sources: Iterable[str],
    default: float,
) -> dict[str, SourceReliability]:
    """The reliability of each of ``sources`` from ``rows`` on the objects of ``known`` label
    (object id to the label's shares, summing to 1); ``default`` is the error rate of a source
    measured on no such object."""
    wanted = set(sources)
    index = {label: i for i, label in enumerate(labels)}
    misses: dict[str, list[float]] = {s: [] for s in wanted}
    for row in rows:
        truth = known.get(row.object_id)
        if row.source not in wanted or not truth:
            continue
        vec = output_vector(row, labels)
        if vec is None:
            continue
        right = sum(share * vec[index[label]] for label, share in truth.items() if label in index)
        misses[row.source].append(1.0 - right)
    out = {}
    for source, values in misses.items():
        error = (sum(values) + PRIOR_OBJECTS * default) / (len(values) + PRIOR_OBJECTS)
        out[source] = SourceReliability(
            source, float(min(MAX_ERROR, max(MIN_ERROR, error))), len(values)
        )
    return out


def likelihood(vec: FloatArray, error: float) -> FloatArray:
    """The likelihood of each label given a source's output ``vec`` and its error rate."""
    out: FloatArray = (1.0 - error) * vec + error / len(vec)
    return out
