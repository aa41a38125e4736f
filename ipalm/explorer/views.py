"""The explorer's view models: what each page shows, read from the store and the priors.

Each function returns a plain dict for its template and raises ``PageNotFound`` for an unknown
id. Priors and beliefs go through the app's ``PriorCache`` with the same keys as the GraphQL
resolvers, so a page and a query share what was computed.
"""

from __future__ import annotations

import math
import mimetypes
from collections.abc import Callable, Hashable, Sequence
from dataclasses import dataclass
from functools import partial
from typing import Any, TypeVar
from urllib.parse import urlencode

from ipalm.explorer.plots import Plot, density_plot, fmt, probability_bars, series_plot
from ipalm.graph.algorithms import canonical_algorithm
from ipalm.graph.errors import DocumentError, IpalmError, NotFound
from ipalm.graph.globalids import store_id, to_global_id
from ipalm.graph.model import (
    CategoryRecord,
    FileRecord,
    MeasurementFilter,
    MeasurementRecord,
    ObjectFilter,
    ObjectInstanceRecord,
    PropertyDef,
)
from ipalm.graph.names import USERNAME_RULE
from ipalm.graph.paging import MAX_PAGE_SIZE
from ipalm.graph.store import GraphStore
from ipalm.priors.cache import PriorCache
from ipalm.priors.lookup import PriorAnswer, category_prior, instance_belief

T = TypeVar("T")
OBJECTS_PER_PAGE = 50
MEASUREMENTS_PER_PAGE = 25
LATEST_UPLOADS = 10
GRASPS_SHOWN = 20
#: Counts the home page shows, by the store's ``counts()`` key.
HOME_COUNTS = (
    ("objectInstances", "objects"),
    ("measurements", "measurements"),
    ("setups", "setups"),
    ("categories", "categories"),
    ("users", "users"),
)


class PageNotFound(Exception):
    """The page's subject does not exist (a 404 page, with a way back)."""

    def __init__(self, what: str, back: str, back_label: str) -> None:
        super().__init__(what)
        self.what = what
        self.back = back
        self.back_label = back_label


@dataclass(frozen=True)
class Explorer:
    """What the pages read from: the store and its cache of computed priors."""

    store: GraphStore
    priors: PriorCache

    def cached(self, key: Hashable, compute: Callable[[], T]) -> T:
        """Through the priors cache (dropped whenever the evidence changes)."""
        return self.priors.get(key, compute)


# -- small helpers --------------------------------------------------------------------------

#: The fewest characters of an id a table shows (its end: ids made close together share
#: their start, the time).
SHORT_ID = 8


def short_ids(ids: Sequence[str]) -> dict[str, str]:
    """Each id's shortest end, of at least ``SHORT_ID`` characters, that no other id of
    ``ids`` ends with: what a page shows of it (the whole id is copied)."""
    distinct = sorted(set(ids))
    out: dict[str, str] = {}
    for i in distinct:
        n = min(SHORT_ID, len(i))
        while n < len(i) and any(o != i and o.endswith(i[-n:]) for o in distinct):
            n += 1
        out[i] = i[-n:]
    return out


def with_short_ids(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Measurement rows with their ``short_id``, distinct among the rows."""
    shown = short_ids([r["id"] for r in rows])
    return [{**r, "short_id": shown[r["id"]]} for r in rows]


def page_id(value: str, type_name: str, back: str, back_label: str) -> str:
    """The store id a page's URL names, by store id or global ID; PageNotFound for the
    global ID of another type."""
    try:
        return store_id(value, type_name)
    except DocumentError as exc:
        raise PageNotFound(f"“{value}” {exc.errors[0].message}.", back, back_label) from None


def object_label(obj: ObjectInstanceRecord) -> str:
    """An object's name for people: its common name, else its dataset id, else its id."""
    return obj.common_name or obj.dataset_id or obj.id


def is_image(f: FileRecord | None) -> bool:
    """Whether a file is an image a browser shows."""
    return f is not None and _media(f).startswith("image/")


def _media(f: FileRecord) -> str:
    return f.media_type or mimetypes.guess_type(f.name or "")[0] or "application/octet-stream"


def file_view(f: FileRecord) -> dict[str, Any]:
    """A file for a template: its URL, kind (image, audio, other), name and size."""
    media = _media(f)
    kind = (
        "image" if media.startswith("image/") else "audio" if media.startswith("audio/") else "file"
    )
    return {
        "url": f"/files/{f.sha256}",
        "kind": kind,
        "media_type": media,
        "name": f.name or f.sha256[:12],
        "size": f.size,
    }


def _property_defs(ex: Explorer) -> list[PropertyDef]:
    return ex.cached(("explorer", "properties"), ex.store.properties)


def continuous_properties(ex: Explorer) -> list[tuple[PropertyDef, str]]:
    """(property, element) pairs that have priors: positive continuous ones."""
    return [
        (p, e)
        for p in _property_defs(ex)
        if p.kind == "continuous" and p.positive
        for e in (p.elements or (p.name,))
    ]


def _title(prop: PropertyDef, element: str) -> str:
    return (
        prop.name if element == prop.name or len(prop.elements) <= 1 else f"{prop.name} {element}"
    )


def estimate_text(m: MeasurementRecord) -> list[str]:
    """Each estimate of a measurement in one short line."""
    out: list[str] = []
    for e in m.estimates:
        if e.kind == "continuous":
            parts = [
                f"{el.name}={fmt(el.mean, el.unit)}" + (f" ± {fmt(el.std)}" if el.std else "")
                for el in e.elements
            ]
            out.append(f"{e.property}: " + ", ".join(parts))
        else:
            top = sorted(e.probabilities, key=lambda p: -p.p)[:2]
            out.append(f"{e.property}: " + ", ".join(f"{p.label} {p.p:.2f}" for p in top))
    return out


def measurement_row(m: MeasurementRecord) -> dict[str, Any]:
    """A measurement as one table row."""
    return {
        "id": m.id,
        "object_id": m.object_instance.id,
        "object": object_label(m.object_instance),
        "setup": ", ".join(
            canonical_algorithm(el.name) if el.type == "algorithm" else el.name
            for el in m.setup.elements
        ),
        "estimates": estimate_text(m),
        "time": (m.measured_at or m.created).strftime("%Y-%m-%d %H:%M UTC"),
        "owner": m.owner,
        "ground_truth": m.ground_truth,
    }


def _below(categories: Sequence[CategoryRecord], name: str) -> list[str]:
    children: dict[str, list[str]] = {}
    for c in categories:
        for parent in c.parents:
            children.setdefault(parent, []).append(c.name)
    seen = {name}
    todo = [name]
    while todo:
        for child in children.get(todo.pop(), []):
            if child not in seen:
                seen.add(child)
                todo.append(child)
    return sorted(seen)


def _all_objects(ex: Explorer) -> list[ObjectInstanceRecord]:
    def scan() -> list[ObjectInstanceRecord]:
        out: list[ObjectInstanceRecord] = []
        after = None
        while True:
            page = ex.store.list_object_instances(first=MAX_PAGE_SIZE, after=after)
            out.extend(page.items)
            if not page.has_next_page:
                return out
            after = page.end_cursor

    return ex.cached(("explorer", "all-objects"), scan)


def datasets(ex: Explorer) -> list[str]:
    """Every dataset an object is in."""
    return sorted({o.dataset for o in _all_objects(ex) if o.dataset})


# -- home -----------------------------------------------------------------------------------


def home_view(ex: Explorer) -> dict[str, Any]:
    """Counts and the latest uploads."""
    counts = ex.store.counts()
    latest = ex.store.list_measurements(first=LATEST_UPLOADS, order="-created", series=False)
    return {
        "counts": [(label, counts.get(key, 0)) for key, label in HOME_COUNTS],
        "latest": with_short_ids([measurement_row(m) for m in latest.items]),
    }


# -- get started ----------------------------------------------------------------------------

#: The playground's stand-in for a token in its header template (``schema/playground.py``).
TOKEN_PLACEHOLDER = "<paste your token here>"
REGISTER_EXAMPLE = (
    "mutation Register {\n"
    "  register(input: {\n"
    '    username: "your-name"\n'
    '    email: "you@example.org"\n'
    '    organization: "your lab"\n'
    '    password: "a long passphrase"\n'
    "  }) { username }\n"
    "}\n"
)
LOGIN_EXAMPLE = (
    'mutation Login {\n  login(username: "your-name", password: "a long passphrase") { token }\n}\n'
)


def get_started_view() -> dict[str, Any]:
    """The steps of the Get started page, with the playground links that open each query."""
    return {
        "register": REGISTER_EXAMPLE,
        "register_href": "/graphql?" + urlencode({"query": REGISTER_EXAMPLE}),
        "login": LOGIN_EXAMPLE,
        "login_href": "/graphql?" + urlencode({"query": LOGIN_EXAMPLE}),
        "headers": '{\n  "Authorization": "Bearer ' + TOKEN_PLACEHOLDER + '"\n}',
        "placeholder": TOKEN_PLACEHOLDER,
        "username_rule": USERNAME_RULE,
        "min_password": 10,
    }


# -- objects --------------------------------------------------------------------------------


def _material_objects(ex: Explorer, material: str) -> set[str]:
    """Objects whose material evidence favours ``material`` or a material below it."""

    def compute() -> set[str]:
        materials = ex.store.materials()
        below = {material}
        grew = True
        while grew:
            more = {m.name for m in materials if m.parent in below} - below
            below |= more
            grew = bool(more)
        votes: dict[str, dict[str, float]] = {}
        for row in ex.store.label_stats("material"):
            v = votes.setdefault(row.object_id, {})
            for label, count in row.hard.items():
                v[label] = v.get(label, 0.0) + 10.0 * count
            for label, total in row.total.items():
                v[label] = v.get(label, 0.0) + total
        return {oid for oid, v in votes.items() if v and max(v, key=lambda k: v[k]) in below}

    return ex.cached(("explorer", "material-objects", material), compute)


def objects_view(
    ex: Explorer,
    q: str | None,
    dataset: str | None,
    category: str | None,
    material: str | None,
    has_measurements: bool | None,
    after: str | None,
    offset: int,
) -> dict[str, Any]:
    """One page of the object list with its filters."""
    where = ObjectFilter(
        dataset=dataset, category=category, search=q, has_measurements=has_measurements
    )
    items: list[ObjectInstanceRecord]
    if material:
        wanted = _material_objects(ex, material)
        matching: list[ObjectInstanceRecord] = []
        cursor = None
        while True:
            page = ex.store.list_object_instances(where, first=MAX_PAGE_SIZE, after=cursor)
            matching.extend(o for o in page.items if o.id in wanted)
            if not page.has_next_page:
                break
            cursor = page.end_cursor
        total = len(matching)
        items = matching[offset : offset + OBJECTS_PER_PAGE]
        next_after = None
        next_offset = offset + OBJECTS_PER_PAGE if offset + OBJECTS_PER_PAGE < total else None
    else:
        try:
            page = ex.store.list_object_instances(where, first=OBJECTS_PER_PAGE, after=after)
        except (DocumentError, ValueError):
            page = ex.store.list_object_instances(where, first=OBJECTS_PER_PAGE)
        items = list(page.items)
        total = page.total_count
        next_after = page.end_cursor if page.has_next_page else None
        next_offset = None
    return {
        "objects": [
            {
                "id": o.id,
                "name": object_label(o),
                "dataset": o.dataset,
                "dataset_id": o.dataset_id,
                "maker": o.maker,
                "category": o.category,
                "image": file_view(o.file) if o.file is not None and is_image(o.file) else None,
            }
            for o in items
        ],
        "total": total,
        "next_after": next_after,
        "next_offset": next_offset,
        "paged": bool(after) or offset > 0,
        "filters": {
            "q": q or "",
            "dataset": dataset or "",
            "category": category or "",
            "material": material or "",
            "has_measurements": ""
            if has_measurements is None
            else ("yes" if has_measurements else "no"),
        },
        "datasets": datasets(ex),
        "categories": sorted(c.name for c in ex.store.categories()),
        "materials": sorted(m.name for m in ex.store.materials()),
    }


def _belief_plots(ex: Explorer, obj: ObjectInstanceRecord) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = []
    for prop, element in continuous_properties(ex):
        key_el = None if len(prop.elements) <= 1 else element
        try:
            belief = ex.cached(
                ("belief", obj.id, prop.name, key_el),
                partial(instance_belief, ex.store, obj.id, prop.name, key_el),
            )
            prior = (
                ex.cached(
                    ("prior", obj.category, prop.name, key_el),
                    partial(category_prior, ex.store, obj.category, prop.name, key_el),
                )
                if obj.category
                else None
            )
        except IpalmError:
            continue
        if belief.no_data or belief.distribution is None:
            continue
        title = _title(prop, element)
        prior_dist = prior.distribution if prior is not None and not prior.no_data else None
        band = _band(belief)
        plot = density_plot(
            f"belief-{prop.name}-{element}",
            title,
            belief.unit,
            prior_dist or belief.distribution,
            band,
            belief=belief.distribution if prior_dist is not None else None,
        )
        out.append(
            {
                "plot": plot,
                "title": title,
                "belief": _summary(belief),
                "prior": _summary(prior) if prior is not None else None,
                "own_measurements": belief.measurement_count,
            }
        )
    for name in ("material", "category"):
        try:
            belief = ex.cached(
                ("belief", obj.id, name, None), partial(instance_belief, ex.store, obj.id, name)
            )
        except IpalmError:
            continue
        if belief.no_data or not belief.probabilities:
            continue
        top = sorted(belief.probabilities, key=lambda p: -p.p)[:8]
        bars = [(p.label, p.p, p.lower, p.upper) for p in top]
        plot = probability_bars(f"belief-{name}", f"{name} belief", bars, series="belief")
        title = name
        reference = obj.category if name == "category" else None
        sensed = _sensed_labels(ex, obj, name) if reference is not None else None
        out.append(
            {
                "plot": plot,
                "title": title,
                "belief": _summary(belief),
                "prior": None,
                "own_measurements": belief.measurement_count,
                # The stored category is what the object is; the sensors' outputs are what
                # its measurements say, which may disagree (a vision model's guess).
                "reference": reference,
                "sensed": sensed,
                "disagrees": sensed is not None and sensed["top"] != reference,
            }
        )
    return out


def _sensed_labels(ex: Explorer, obj: ObjectInstanceRecord, name: str) -> dict[str, Any] | None:
    """The mean of the classifier outputs of ``name`` about ``obj`` (its top labels and their
    number), or None without any."""
    totals: dict[str, float] = {}
    n = 0
    for row in ex.store.label_stats(name, object_ids=[obj.id]):
        n += row.n
        for label, value in row.total.items():
            totals[label] = totals.get(label, 0.0) + value
    if n == 0 or not totals:
        return None
    ranked = sorted(totals.items(), key=lambda t: (-t[1], t[0]))
    return {
        "top": ranked[0][0],
        "text": ", ".join(f"{label} {value / n:.2f}" for label, value in ranked[:3]),
        "outputs": n,
    }


def _band(answer: PriorAnswer) -> tuple[float, float] | None:
    q = dict(answer.quantiles)
    if 0.05 in q and 0.95 in q:
        return q[0.05], q[0.95]
    return None


def _summary(answer: PriorAnswer) -> dict[str, Any]:
    q = dict(answer.quantiles)
    return {
        "median": fmt(q.get(0.5), answer.unit),
        "band": f"{fmt(q.get(0.05))} \u2013 {fmt(q.get(0.95), answer.unit)}" if q else "\u2013",
        "instances": answer.instance_count,
        "measurements": answer.measurement_count,
        "based_on": answer.based_on,
        "no_data": answer.no_data,
        "top": ", ".join(
            f"{p.label} {p.p:.2f}" for p in sorted(answer.probabilities, key=lambda p: -p.p)[:3]
        ),
    }


def _grasp_row(g: Any) -> dict[str, Any]:
    """One grasp proposal as a row of the object page."""
    return {
        "id": g.id,
        "gripper": g.gripper,
        "score": f"{g.score:.3f}",
        "width": fmt(g.width, "m"),
        "algorithm": canonical_algorithm(g.algorithm.repository) if g.algorithm else None,
        "outcome": None
        if g.outcome is None
        else ("success" if g.outcome.success else "failure")
        + (f" ({g.outcome.reason})" if g.outcome.reason else ""),
        "lifted": fmt(g.outcome.lifted_height, "m") if g.outcome else None,
        "measurement_id": g.measurement_id,
    }


def _grasps_per_gripper(ex: Any, object_id: str, first_page: Any) -> list[dict[str, Any]]:
    """The object's proposals grouped by gripper, best first in each: every registered
    gripper with proposals (by its display name) and any other gripper name the best page
    holds; one page of ``GRASPS_SHOWN`` per gripper."""
    registry = {g.name: g for g in ex.store.grippers()}
    names = sorted(set(registry) | {g.gripper for g in first_page.items})
    groups = []
    for name in names:
        page = ex.store.grasp_proposals(object_id, name, first=GRASPS_SHOWN)
        if not page.items:
            continue
        record = registry.get(name)
        groups.append(
            {
                "gripper": name,
                "label": record.spec.display_name if record and record.spec.display_name else name,
                "stroke": fmt(record.spec.stroke_m, "m") if record else None,
                "total": page.total_count,
                "rows": [_grasp_row(g) for g in page.items],
            }
        )
    return groups


def object_view(ex: Explorer, object_id: str, after: str | None) -> dict[str, Any]:
    """An object with its identifiers, images, measurements, beliefs and grasp proposals."""
    object_id = page_id(object_id, "ObjectInstance", "/objects", "all objects")
    (obj,) = ex.store.get_object_instances([object_id])
    if obj is None:
        raise PageNotFound(
            f"There is no object with the id “{object_id}”.", "/objects", "all objects"
        )
    same_ids = [i for i in ex.store.same_objects(obj.id) if i != obj.id]
    same = [o for o in ex.store.get_object_instances(same_ids) if o is not None]
    where = MeasurementFilter(object_instance=obj.id)
    try:
        page = ex.store.list_measurements(
            where, first=MEASUREMENTS_PER_PAGE, after=after, series=False
        )
    except (DocumentError, ValueError):
        page = ex.store.list_measurements(where, first=MEASUREMENTS_PER_PAGE, series=False)
    images: list[dict[str, Any]] = []
    seen: set[str] = set()
    candidates: list[FileRecord | None] = [obj.file]
    for m in page.items:
        candidates.append(m.image)
        candidates.extend(o.file for o in m.sensor_outputs)
    for f in candidates:
        if f is not None and is_image(f) and f.sha256 not in seen and len(images) < 12:
            seen.add(f.sha256)
            images.append(file_view(f))
    grasps = ex.store.grasp_proposals(obj.id, first=GRASPS_SHOWN)
    grasp_groups = _grasps_per_gripper(ex, obj.id, grasps)
    return {
        "object": {
            "id": obj.id,
            "name": object_label(obj),
            "identifiers": [
                ("dataset", obj.dataset),
                ("dataset id", obj.dataset_id),
                ("maker", obj.maker),
                ("common name", obj.common_name),
                ("reference category", obj.category),
                ("owner", obj.owner),
                ("created", obj.created.strftime("%Y-%m-%d %H:%M UTC")),
            ],
            "global_id": to_global_id("ObjectInstance", obj.id),
            "category": obj.category,
            "other": obj.other,
        },
        "same": [{"id": o.id, "name": object_label(o), "dataset": o.dataset} for o in same],
        "images": images,
        "measurements": with_short_ids([measurement_row(m) for m in page.items]),
        "measurement_total": page.total_count,
        "next_after": page.end_cursor if page.has_next_page else None,
        "paged": bool(after),
        "beliefs": _belief_plots(ex, obj),
        "grasp_groups": grasp_groups,
        "grasp_total": grasps.total_count,
    }


# -- categories -----------------------------------------------------------------------------


def categories_view(ex: Explorer) -> dict[str, Any]:
    """Every category with its parents and how many instances it (and those below) hold."""
    categories = ex.store.categories()

    def compute() -> dict[str, int]:
        own: dict[str, int] = {}
        for o in _all_objects(ex):
            if o.category:
                own[o.category] = own.get(o.category, 0) + 1
        return {c.name: sum(own.get(n, 0) for n in _below(categories, c.name)) for c in categories}

    counts = ex.cached(("explorer", "category-counts"), compute)
    rows = [
        {
            "name": c.name,
            "parents": list(c.parents),
            "instances": counts.get(c.name, 0),
            "introduced_by": c.introduced_by,
        }
        for c in sorted(categories, key=lambda c: c.name)
    ]
    return {"categories": rows, "with_instances": sum(1 for r in rows if r["instances"])}


def _instance_values(
    ex: Explorer, prop: PropertyDef, element: str, names: Sequence[str]
) -> list[tuple[str, float]]:
    def compute() -> list[tuple[str, float]]:
        rows = ex.store.continuous_stats(prop.name, element=element, categories=names)
        agg: dict[str, tuple[float, float]] = {}
        for r in rows:
            if r.n == 0 or r.w <= 0:
                continue
            w, s = agg.get(r.object_id, (0.0, 0.0))
            agg[r.object_id] = (w + r.w, s + r.s)
        labels = {
            o.id: object_label(o)
            for o in ex.store.get_object_instances(sorted(agg))
            if o is not None
        }
        return sorted(
            ((labels.get(oid, oid), math.exp(s / w)) for oid, (w, s) in agg.items()),
            key=lambda t: t[1],
        )

    return ex.cached(("explorer", "instance-values", prop.name, element, tuple(names)), compute)


def category_view(ex: Explorer, name: str) -> dict[str, Any]:
    """A category's priors: a density plot per continuous property, material bars."""
    categories = ex.store.categories()
    record = next((c for c in categories if c.name == name), None)
    if record is None:
        raise PageNotFound(
            f"There is no category called “{name}”.", "/categories", "all categories"
        )
    names = _below(categories, name)
    children = sorted(c.name for c in categories if name in c.parents)
    plots: list[dict[str, Any]] = []
    for prop, element in continuous_properties(ex):
        key_el = None if len(prop.elements) <= 1 else element
        try:
            prior = ex.cached(
                ("prior", name, prop.name, key_el),
                partial(category_prior, ex.store, name, prop.name, key_el),
            )
        except IpalmError:
            continue
        if prior.no_data or prior.distribution is None:
            continue
        title = _title(prop, element)
        values = _instance_values(ex, prop, element, names)
        plot = density_plot(
            f"prior-{prop.name}-{element}",
            title,
            prior.unit,
            prior.distribution,
            _band(prior),
            instances=values,
        )
        plots.append({"plot": plot, "title": title, "prior": _summary(prior)})
    material: dict[str, Any] | None = None
    try:
        mat = ex.cached(
            ("prior", name, "material", None), lambda: category_prior(ex.store, name, "material")
        )
    except (NotFound, DocumentError):
        mat = None
    if mat is not None and mat.probabilities:
        top = sorted(mat.probabilities, key=lambda p: -p.p)[:12]
        material = {
            "plot": probability_bars(
                "prior-material", "material", [(p.label, p.p, p.lower, p.upper) for p in top]
            ),
            "prior": _summary(mat),
        }
    members = [o for o in _all_objects(ex) if o.category in set(names)]
    return {
        "name": name,
        "parents": list(record.parents),
        "children": children,
        "plots": plots,
        "material": material,
        "instances": [
            {"id": o.id, "name": object_label(o), "category": o.category}
            for o in sorted(members, key=object_label)[:200]
        ],
        "instance_total": len(members),
    }


# -- measurements ---------------------------------------------------------------------------


def _pose(label: str, pose: Any) -> dict[str, Any] | None:
    if pose is None:
        return None
    return {
        "label": label,
        "translation": ", ".join(f"{v:.4g}" for v in pose.translation),
        "rotation": ", ".join(f"{v:.4g}" for v in pose.rotation),
        "grasped": getattr(pose, "grasped", None),
    }


def measurement_view(ex: Explorer, measurement_id: str) -> dict[str, Any]:
    """A measurement: its sensor outputs plotted, its files, estimates, setup and poses."""
    measurement_id = page_id(measurement_id, "Measurement", "/objects", "all objects")
    m = ex.store.get_measurement(measurement_id)
    if m is None:
        raise PageNotFound(
            f"There is no measurement with the id “{measurement_id}”.", "/objects", "all objects"
        )
    # A series named "time" of one sensor is the x axis of that sensor's other series.
    times: dict[str, Sequence[float]] = {
        o.sensor_id: o.values for o in m.sensor_outputs if o.quantity == "time" and o.values
    }
    plots: list[Plot] = []
    files: list[dict[str, Any]] = []
    outputs: list[dict[str, Any]] = []
    for i, o in enumerate(m.sensor_outputs):
        outputs.append(
            {
                "sensor": o.sensor_name,
                "quantity": o.quantity,
                "unit": o.unit,
                "samples": len(o.values) if o.values is not None else None,
                "download": f"/measurements/{m.id}/series/{i}.csv" if o.values else None,
                "file": file_view(o.file) if o.file is not None else None,
            }
        )
        if o.file is not None:
            files.append({**file_view(o.file), "label": f"{o.sensor_name}: {o.quantity}"})
        if o.values and o.quantity != "time":
            x = times.get(o.sensor_id)
            use_x = x if x is not None and len(x) == len(o.values) else None
            plots.append(
                series_plot(
                    f"series-{i}",
                    f"{o.sensor_name}: {o.quantity}",
                    {o.quantity: o.values},
                    o.unit,
                    x=use_x,
                    x_title="time (s)" if use_x is not None else "sample",
                )
            )
    if m.image is not None:
        files.insert(0, {**file_view(m.image), "label": "measurement image"})
    estimates = []
    for e in m.estimates:
        estimates.append(
            {
                "property": e.property,
                "kind": e.kind,
                "method": e.method,
                "ground_truth": e.ground_truth,
                "algorithm": f"{canonical_algorithm(e.algorithm.repository)}"
                f" {e.algorithm.version or ''}".strip()
                if e.algorithm
                else None,
                "elements": [
                    {
                        "name": el.name,
                        "mean": fmt(el.mean, el.unit),
                        "std": fmt(el.std, el.unit) if el.std is not None else "\u2013",
                        "input_unit": el.input_unit,
                    }
                    for el in e.elements
                ],
                "probabilities": [
                    (p.label, f"{p.p:.3f}") for p in sorted(e.probabilities, key=lambda p: -p.p)
                ],
                "plot": probability_bars(
                    f"estimate-{e.id}",
                    e.property,
                    [
                        (p.label, p.p, p.p, p.p)
                        for p in sorted(e.probabilities, key=lambda p: -p.p)[:10]
                    ],
                    series="estimate",
                )
                if e.probabilities
                else None,
            }
        )
    g = m.grasp
    poses = [
        p
        for p in (
            _pose("object pose", m.object_pose),
            _pose("gripper pose", m.gripper_pose),
            _pose("grasp", g),
        )
        if p is not None
    ]
    return {
        "m": measurement_row(m),
        "global_id": to_global_id("Measurement", m.id),
        "object": {
            "id": m.object_instance.id,
            "global_id": to_global_id("ObjectInstance", m.object_instance.id),
            "name": object_label(m.object_instance),
        },
        "method": m.method,
        "upload_id": m.upload_id,
        "setup": [
            {
                "type": el.type,
                "name": canonical_algorithm(el.name) if el.type == "algorithm" else el.name,
                "parameters": el.parameters,
            }
            for el in m.setup.elements
        ],
        "outputs": outputs,
        "plots": plots,
        "files": files,
        "estimates": estimates,
        "poses": poses,
        "grasp": None
        if g is None
        else {
            "closing_speed": fmt(g.closing_speed),
            "max_effort": fmt(g.max_effort, g.effort_unit or ""),
        },
    }
