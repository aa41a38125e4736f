"""The explorer's HTTP routes: server-side rendered HTML pages under ``/``.

Every handler reads its view model in a worker thread (the store is blocking) and renders a
Jinja2 template with autoescaping on. Unknown ids give a 404 page with a link back; a store
that does not answer gives a 503 page.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator
from functools import partial
from typing import Any

from jinja2 import Environment, PackageLoader, select_autoescape
from markupsafe import Markup
from starlette.requests import Request
from starlette.responses import HTMLResponse, JSONResponse, Response, StreamingResponse
from starlette.routing import BaseRoute, Route

from ipalm.explorer import leaderboard
from ipalm.explorer.docs import NAME as DOC_NAME
from ipalm.explorer.docs import doc_pages
from ipalm.explorer.plots import Plot
from ipalm.explorer.views import (
    Explorer,
    PageNotFound,
    categories_view,
    category_view,
    get_started_view,
    home_view,
    measurement_view,
    object_view,
    objects_view,
)
from ipalm.graph.errors import DocumentError, StoreUnavailable
from ipalm.graph.globalids import store_id
from ipalm.graph.storecalls import store_call

#: The longest query parameter value read; longer ones are cut (a search box, not a payload).
MAX_PARAM = 200


def _spec_json(plot: Plot) -> Markup:
    """A plot's spec as JSON that is safe inside a ``<script type="application/json">``."""
    text = json.dumps(plot.spec, separators=(",", ":"), allow_nan=False)
    text = text.replace("<", "\\u003c").replace(">", "\\u003e").replace("&", "\\u0026")
    return Markup(text)


def environment() -> Environment:
    """The Jinja2 environment of the explorer's templates (autoescape on for everything)."""
    env = Environment(
        loader=PackageLoader("ipalm.explorer", "templates"),
        autoescape=select_autoescape(default=True, default_for_string=True),
        trim_blocks=True,
        lstrip_blocks=True,
    )
    env.filters["spec_json"] = _spec_json
    return env


ENV = environment()


def render(template: str, status: int = 200, /, **context: Any) -> HTMLResponse:
    """A template rendered to an HTML response."""
    html = ENV.get_template(template).render(**context)
    return HTMLResponse(html, status_code=status)


def not_found(what: str, back: str, back_label: str) -> HTMLResponse:
    """The 404 page, with a link back."""
    return render("not_found.html", 404, what=what, back=back, back_label=back_label)


def _explorer(request: Request) -> Explorer:
    return Explorer(request.app.state.store, request.app.state.priors)


def _param(request: Request, name: str) -> str | None:
    value = request.query_params.get(name)
    if value is None:
        return None
    value = value.strip()[:MAX_PARAM]
    return value or None


async def _page(
    request: Request, template: str, compute: Callable[[], dict[str, Any]], **extra: Any
) -> HTMLResponse:
    try:
        context = await store_call(request.app.state.store, compute)
    except PageNotFound as exc:
        return not_found(exc.what, exc.back, exc.back_label)
    except StoreUnavailable as exc:
        return render("error.html", 503, message=f"The store does not answer: {exc}")
    return render(template, 200, **context, **extra)


async def home(request: Request) -> HTMLResponse:
    """``/``: what ipalm is, counts, the latest uploads, links."""
    return await _page(request, "home.html", partial(home_view, _explorer(request)))


async def objects(request: Request) -> HTMLResponse:
    """``/objects``: the searchable, filterable, paginated object list."""
    has = _param(request, "has_measurements")
    offset_text = _param(request, "offset") or "0"
    offset = int(offset_text) if offset_text.isdigit() and len(offset_text) < 9 else 0
    compute = partial(
        objects_view,
        _explorer(request),
        _param(request, "q"),
        _param(request, "dataset"),
        _param(request, "category"),
        _param(request, "material"),
        {"yes": True, "no": False}.get(has or ""),
        _param(request, "after"),
        offset,
    )
    return await _page(request, "objects.html", compute)


async def object_page(request: Request) -> HTMLResponse:
    """``/objects/{id}``: one object."""
    compute = partial(
        object_view, _explorer(request), request.path_params["id"], _param(request, "after")
    )
    return await _page(request, "object.html", compute)


async def categories(request: Request) -> HTMLResponse:
    """``/categories``: every category."""
    return await _page(request, "categories.html", partial(categories_view, _explorer(request)))


async def category_page(request: Request) -> HTMLResponse:
    """``/categories/{name}``: a category's priors."""
    compute = partial(category_view, _explorer(request), request.path_params["name"])
    return await _page(request, "category.html", compute)


async def measurement_page(request: Request) -> HTMLResponse:
    """``/measurements/{id}``: one measurement."""
    compute = partial(measurement_view, _explorer(request), request.path_params["id"])
    return await _page(request, "measurement.html", compute)


async def series_csv(request: Request) -> Response:
    """``/measurements/{id}/series/{index}.csv``: one sensor output's samples, whole, as CSV
    (a download; the page plots at most ``SERIES_PLOT_POINTS`` of them)."""
    ex = _explorer(request)
    try:
        measurement_id = store_id(request.path_params["id"], "Measurement")
    except DocumentError as exc:
        return await page_not_found(request, exc)
    measurement = await store_call(ex.store, ex.store.get_measurement, measurement_id)
    index = request.path_params["index"]
    if measurement is None or not 0 <= index < len(measurement.sensor_outputs):
        return await page_not_found(request, LookupError("no such series"))
    output = measurement.sensor_outputs[index]
    if output.values is None:
        return await page_not_found(request, LookupError("no such series"))
    values = output.values

    def rows() -> Iterator[str]:
        yield f"sample,{output.quantity}\n"
        for start in range(0, len(values), 10_000):
            chunk = values[start : start + 10_000]
            yield "".join(f"{start + i},{v!r}\n" for i, v in enumerate(chunk))

    name = f"{measurement.upload_id}-{index}-{output.quantity}".replace('"', "")
    return StreamingResponse(
        rows(),
        media_type="text/csv; charset=utf-8",
        headers={"Content-Disposition": f'attachment; filename="{name}.csv"'},
    )


async def get_started(request: Request) -> HTMLResponse:
    """``/get-started``: register, get a token, put it in the playground's headers, run."""
    return render("get_started.html", **get_started_view())


async def docs_index(request: Request) -> HTMLResponse:
    """``/docs``: the documentation pages."""
    return render("docs_index.html", pages=list(doc_pages().values()))


async def doc_page(request: Request) -> HTMLResponse:
    """``/docs/{name}``: one documentation page."""
    name = request.path_params["name"]
    page = doc_pages().get(name) if DOC_NAME.match(name) else None
    if page is None:
        return not_found(f"There is no documentation page “{name}”.", "/docs", "the documentation")
    return render("doc.html", page=page, html=Markup(page.html))


async def benchmark(request: Request) -> HTMLResponse:
    """``/benchmark``: the benchmark tasks (see ``ipalm.explorer.leaderboard``)."""
    try:
        tasks = await store_call(
            request.app.state.store, leaderboard.benchmark_tasks, request.app.state.boards
        )
    except StoreUnavailable as exc:
        return render("error.html", 503, message=f"The store does not answer: {exc}")
    return render("benchmark.html", tasks=tasks)


async def benchmark_task(request: Request) -> HTMLResponse:
    """``/benchmark/{task}``: one task's leaderboard, by modality, ordered by a metric
    (``?modality=rgb&order=mae&dir=desc``)."""
    task = request.path_params["task"]
    compute = partial(
        leaderboard.leaderboard_view,
        request.app.state.boards,
        task,
        _param(request, "modality"),
        _param(request, "order"),
        _param(request, "dir"),
    )
    try:
        board = await store_call(request.app.state.store, compute)
    except leaderboard.BadParameter as exc:
        return render(
            "error.html",
            400,
            heading="Bad request",
            message=exc.message,
            back=exc.back,
            back_label=exc.back_label,
        )
    except StoreUnavailable as exc:
        return render("error.html", 503, message=f"The store does not answer: {exc}")
    if board is None:
        return not_found(f"There is no benchmark task “{task}”.", "/benchmark", "the benchmark")
    return render("leaderboard.html", board=board)


async def page_not_found(request: Request, exc: Exception) -> Response:
    """The app's handler of unmatched paths: the 404 page (JSON for clients asking for JSON)."""
    if "application/json" in request.headers.get("accept", ""):
        return JSONResponse(
            {"errors": [{"message": "no such path", "extensions": {"code": "NOT_FOUND"}}]},
            status_code=404,
        )
    return not_found("There is no page at this address.", "/", "the home page")


def explorer_routes() -> list[BaseRoute]:
    """The explorer's routes, to mount at the root of the app."""
    return [
        Route("/", home, methods=["GET"], name="home"),
        Route("/objects", objects, methods=["GET"]),
        Route("/objects/{id}", object_page, methods=["GET"]),
        Route("/categories", categories, methods=["GET"]),
        Route("/categories/{name:path}", category_page, methods=["GET"]),
        Route("/measurements/{id}", measurement_page, methods=["GET"]),
        Route("/measurements/{id}/series/{index:int}.csv", series_csv, methods=["GET"]),
        Route("/get-started", get_started, methods=["GET"]),
        Route("/docs", docs_index, methods=["GET"]),
        Route("/docs/{name}", doc_page, methods=["GET"]),
        Route("/benchmark", benchmark, methods=["GET"]),
        Route("/benchmark/{task}", benchmark_task, methods=["GET"]),
    ]
