"""Vega-Lite specifications of the explorer's plots, as plain JSON-ready dicts.

The server only builds the specification (cheap); the browser draws it with the vendored
Vega-Lite (``static/vega/``, see ``tools/vendor_vega.sh``) as SVG. Every plot also carries
a text description (the figure's accessible name) and its data, which the page shows as a
table for readers that do not see the plot.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ipalm.priors.continuous import PredictiveDistribution

SCHEMA = "https://vega.github.io/schema/vega-lite/v6.json"
#: Points of a density curve.
CURVE_POINTS = 120
#: Colours with at least 4.5:1 contrast on white (Okabe-Ito blue and vermillion, darkened).
PRIOR_COLOUR = "#0a5a8c"
BELIEF_COLOUR = "#a33c00"
BAND_COLOUR = "#9ecae1"
POINT_COLOUR = "#222222"

JsonDict = dict[str, Any]


@dataclass(frozen=True)
class Plot:
    """A plot: its Vega-Lite spec, a one-sentence description, and its data as a table."""

    id: str
    title: str
    description: str
    spec: JsonDict
    columns: tuple[str, ...] = ()
    rows: tuple[tuple[str, ...], ...] = field(default_factory=tuple)


def fmt(value: float | None, unit: str = "") -> str:
    """A number for people: 4 significant digits, with its unit."""
    if value is None or not math.isfinite(value):
        return "\u2013"
    text = f"{value:.4g}"
    return f"{text} {unit}".strip()


def _base(
    title: str, description: str, width: int | str = "container", height: int = 180
) -> JsonDict:
    return {
        "$schema": SCHEMA,
        "title": title,
        "description": description,
        "width": width,
        "height": height,
        "config": {"font": "system-ui, sans-serif", "axis": {"labelFontSize": 12}},
    }


def _curve(dist: PredictiveDistribution, lo: float, hi: float) -> tuple[list[float], list[float]]:
    """x on a log grid between lo and hi, and the density per unit of log10(x)."""
    xs = np.geomspace(lo, hi, CURVE_POINTS)
    ys = dist.pdf(xs) * xs * math.log(10.0)
    return xs.tolist(), [float(y) for y in ys]


def _range(dists: Sequence[PredictiveDistribution], points: Sequence[float]) -> tuple[float, float]:
    lows = [float(d.ppf(0.005)) for d in dists] + [p for p in points if p > 0]
    highs = [float(d.ppf(0.995)) for d in dists] + [p for p in points if p > 0]
    lo, hi = min(lows), max(highs)
    if not lo < hi:
        lo, hi = lo / 2, hi * 2
    return lo / 1.05, hi * 1.05


def density_plot(
    plot_id: str,
    title: str,
    unit: str,
    prior: PredictiveDistribution,
    band: tuple[float, float] | None,
    instances: Sequence[tuple[str, float]] = (),
    belief: PredictiveDistribution | None = None,
) -> Plot:
    """A predictive density on a log axis, its 5-95 % band, and instance values as points.

    With ``belief``, the instance's belief is drawn over its category's prior.
    """
    dists = [prior] + ([belief] if belief is not None else [])
    lo, hi = _range(dists, [v for _, v in instances])
    values: list[JsonDict] = []
    for name, dist in (("prior", prior), ("belief", belief)):
        if dist is None:
            continue
        xs, ys = _curve(dist, lo, hi)
        values.extend({"x": x, "density": y, "curve": name} for x, y in zip(xs, ys, strict=True))
    x_title = f"{title} ({unit})" if unit else title
    x_enc = {"field": "x", "type": "quantitative", "scale": {"type": "log"}, "title": x_title}
    layers: list[JsonDict] = []
    if band is not None:
        layers.append(
            {
                "data": {"values": [{"lo": band[0], "hi": band[1]}]},
                "mark": {"type": "rect", "color": BAND_COLOUR, "opacity": 0.45},
                "encoding": {
                    "x": {**x_enc, "field": "lo"},
                    "x2": {"field": "hi"},
                },
            }
        )
    colours = ["prior", "belief"] if belief is not None else ["prior"]
    layers.append(
        {
            "data": {"values": values},
            "mark": {"type": "line", "strokeWidth": 2},
            "encoding": {
                "x": x_enc,
                "y": {
                    "field": "density",
                    "type": "quantitative",
                    "title": "density per log10 unit",
                },
                "color": {
                    "field": "curve",
                    "type": "nominal",
                    "title": None,
                    "scale": {
                        "domain": colours,
                        "range": [PRIOR_COLOUR, BELIEF_COLOUR][: len(colours)],
                    },
                },
            },
        }
    )
    if instances:
        layers.append(
            {
                "data": {"values": [{"x": v, "instance": n} for n, v in instances]},
                "mark": {"type": "point", "filled": True, "color": POINT_COLOUR, "size": 40},
                "encoding": {
                    "x": x_enc,
                    "y": {"datum": 0, "type": "quantitative"},
                    "tooltip": [
                        {"field": "instance", "title": "instance"},
                        {"field": "x", "title": unit or "value", "format": ".4g"},
                    ],
                },
            }
        )
    what = "belief over the category prior" if belief is not None else "predictive density"
    band_text = f", 5\u201395 % band {fmt(band[0], unit)} to {fmt(band[1], unit)}" if band else ""
    description = f"{title}: {what}{band_text}; {len(instances)} instance values shown as points."
    spec = _base(title, description)
    spec["layer"] = layers
    rows = tuple((n, fmt(v, unit)) for n, v in instances)
    return Plot(plot_id, title, description, spec, ("instance", "value"), rows)


def probability_bars(
    plot_id: str,
    title: str,
    bars: Sequence[tuple[str, float, float, float]],
    series: str = "prior",
    extra: Sequence[tuple[str, float, float, float]] | None = None,
    extra_series: str = "belief",
) -> Plot:
    """Bars of label probabilities (label, p, lower, upper) with their 90 % intervals."""
    values = [
        {"label": label, "p": p, "lower": lo, "upper": hi, "series": series}
        for label, p, lo, hi in bars
    ]
    if extra is not None:
        values += [
            {"label": label, "p": p, "lower": lo, "upper": hi, "series": extra_series}
            for label, p, lo, hi in extra
        ]
    domain = [series] + ([extra_series] if extra is not None else [])
    order = [label for label, *_ in sorted(bars, key=lambda b: -b[1])]
    y = {"field": "label", "type": "nominal", "sort": order, "title": None}
    colour = {
        "field": "series",
        "type": "nominal",
        "title": None,
        "scale": {"domain": domain, "range": [PRIOR_COLOUR, BELIEF_COLOUR][: len(domain)]},
    }
    spec = _base(title, "", height=max(60, 18 * len(bars) * len(domain)))
    layer_enc: JsonDict = {"y": y, "yOffset": {"field": "series"}, "color": colour}
    spec["data"] = {"values": values}
    spec["layer"] = [
        {
            "mark": {"type": "bar"},
            "encoding": {
                **layer_enc,
                "x": {
                    "field": "p",
                    "type": "quantitative",
                    "title": "probability",
                    "scale": {"domain": [0, 1]},
                },
                "tooltip": [
                    {"field": "label"},
                    {"field": "p", "format": ".3f"},
                    {"field": "lower", "format": ".3f"},
                    {"field": "upper", "format": ".3f"},
                ],
            },
        },
        {
            "mark": {"type": "rule", "color": POINT_COLOUR},
            "encoding": {
                **layer_enc,
                "x": {"field": "lower", "type": "quantitative"},
                "x2": {"field": "upper"},
            },
        },
    ]
    top = sorted(bars, key=lambda b: -b[1])[:3]
    description = f"{title}: " + ", ".join(f"{label} {p:.2f}" for label, p, *_ in top) + "."
    spec["description"] = description
    rows = tuple((label, f"{p:.3f}", f"{lo:.3f}\u2013{hi:.3f}") for label, p, lo, hi in bars)
    return Plot(plot_id, title, description, spec, ("label", "p", "90 % interval"), rows)


def series_plot(
    plot_id: str,
    title: str,
    series: Mapping[str, Sequence[float]],
    unit: str | None,
    x: Sequence[float] | None = None,
    x_title: str = "sample",
) -> Plot:
    """Time series (one line per name) against time or the sample index. A series longer than
    ``SERIES_PLOT_POINTS`` is drawn as the minimum and maximum of each of
    ``SERIES_PLOT_POINTS / 2`` equal runs of samples, so the page stays small and peaks show."""
    values = [
        {"x": x[i] if x is not None else i, "value": ys[i], "series": name}
        for name, ys in series.items()
        for i in _envelope(ys)
    ]
    y_title = f"{title} ({unit})" if unit else title
    spec = _base(title, "")
    spec["data"] = {"values": values}
    spec["mark"] = {"type": "line", "point": len(values) <= 60, "strokeWidth": 1.5}
    spec["encoding"] = {
        "x": {"field": "x", "type": "quantitative", "title": x_title},
        "y": {"field": "value", "type": "quantitative", "title": y_title},
        "color": {"field": "series", "type": "nominal", "title": None},
    }
    n = sum(len(v) for v in series.values())
    lo = min((min(v) for v in series.values() if v), default=float("nan"))
    hi = max((max(v) for v in series.values() if v), default=float("nan"))
    description = f"{title}: {n} samples from {fmt(lo)} to {fmt(hi)} {unit or ''}".rstrip() + "."
    if len(values) < n:
        description += (
            f" Drawn as the minimum and maximum of {SERIES_PLOT_POINTS // 2} runs of samples"
            f" ({len(values)} points); the full series is a download."
        )
    spec["description"] = description
    return Plot(plot_id, title, description, spec)


#: At most this many points of one series go into a plot (and its data table).
SERIES_PLOT_POINTS = 2_000


def _envelope(ys: Sequence[float]) -> list[int]:
    """The indices of the samples a plot draws: every one of a short series; of a long one,
    the minimum and the maximum of each of ``SERIES_PLOT_POINTS / 2`` equal runs, in order."""
    n = len(ys)
    if n <= SERIES_PLOT_POINTS:
        return list(range(n))
    runs = SERIES_PLOT_POINTS // 2
    array = np.asarray(ys, dtype=np.float64)
    out: list[int] = []
    for k in range(runs):
        start, stop = k * n // runs, (k + 1) * n // runs
        run = array[start:stop]
        low, high = start + int(np.argmin(run)), start + int(np.argmax(run))
        out.extend(sorted({low, high}))
    return out


def interval_plot(
    plot_id: str,
    title: str,
    metric: str,
    unit: str | None,
    entries: Sequence[tuple[str, float, float | None, float | None, bool]],
) -> Plot:
    """One point per entry (label, value, lower, upper, baseline) with its 95 % interval as an
    error bar, entries top to bottom in the order given; baselines in a second colour."""
    values = [
        {
            "entry": label,
            "value": value,
            "lower": lower,
            "upper": upper,
            "kind": "baseline" if baseline else "entry",
        }
        for label, value, lower, upper, baseline in entries
    ]
    order = [label for label, *_ in entries]
    x_title = f"{metric} ({unit})" if unit else metric
    y = {"field": "entry", "type": "nominal", "sort": order, "title": None}
    x = {"field": "value", "type": "quantitative", "title": x_title, "scale": {"zero": False}}
    colour = {
        "field": "kind",
        "type": "nominal",
        "title": None,
        "scale": {"domain": ["entry", "baseline"], "range": [PRIOR_COLOUR, BELIEF_COLOUR]},
    }
    spec = _base(title, "", height=max(60, 26 * len(entries)))
    spec["data"] = {"values": values}
    spec["layer"] = [
        {
            "transform": [{"filter": "datum.lower != null && datum.upper != null"}],
            "mark": {"type": "errorbar", "ticks": True, "color": POINT_COLOUR},
            "encoding": {
                "y": y,
                "x": {**x, "field": "lower"},
                "x2": {"field": "upper"},
            },
        },
        {
            "mark": {"type": "point", "filled": True, "size": 70},
            "encoding": {
                "y": y,
                "x": x,
                "color": colour,
                "shape": {
                    "field": "kind",
                    "type": "nominal",
                    "title": None,
                    "scale": {"domain": ["entry", "baseline"], "range": ["circle", "diamond"]},
                },
                "tooltip": [
                    {"field": "entry"},
                    {"field": "value", "format": ".4g", "title": metric},
                    {"field": "lower", "format": ".4g", "title": "95 % lower"},
                    {"field": "upper", "format": ".4g", "title": "95 % upper"},
                ],
            },
        },
    ]
    best = entries[0]
    with_ci = sum(1 for e in entries if e[2] is not None and e[3] is not None)
    description = (
        f"{title}: {len(entries)} entries, {with_ci} with a 95 % bootstrap interval; first"
        f" {best[0]} at {fmt(best[1], unit or '')}"
        + (f" ({fmt(best[2])} to {fmt(best[3])})" if best[2] is not None else "")
        + "."
    )
    spec["description"] = description
    rows = tuple(
        (
            label + (" [baseline]" if baseline else ""),
            fmt(value, unit or ""),
            "\u2013" if lower is None or upper is None else f"{fmt(lower)} to {fmt(upper)}",
        )
        for label, value, lower, upper, baseline in entries
    )
    return Plot(plot_id, title, description, spec, ("entry", metric, "95 % interval"), rows)
