"""``GET /export/actsel/{nodes,transitions,actions}.json``: the priors for the CTU
action-selection code, over HTTP (``ipalm priors export --format actsel`` writes the same files).

Query parameters: ``setup`` (a Setup id, global or raw: its elasticity scale and sensor models)
and ``context`` (``all``, a dataset name or ``uniform``: the category base rates).
"""

from __future__ import annotations

from starlette.requests import Request
from starlette.responses import Response

from ipalm.graph.errors import DocumentError, NotFound, StoreUnavailable
from ipalm.graph.store import GraphStore
from ipalm.graph.storecalls import store_call
from ipalm.priors import actsel
from ipalm.priors.export import CONTEXT_ALL, actsel_files
from ipalm.schema.ids import parse_global_id

#: The files served, by the name in the URL.
SERVED = ("nodes", "transitions", "actions")


def _setup_id(value: str | None) -> str | None:
    if value is None:
        return None
    try:
        kind, raw = parse_global_id(value, "setup")
    except DocumentError:
        return value
    return raw if kind == "Setup" else value


async def export_actsel(request: Request) -> Response:
    """One actsel file, computed from the current priors and checked before it is sent."""
    from ipalm.server.responses import error_response

    name = request.path_params["name"]
    if name not in SERVED:
        return error_response(404, "NOT_FOUND", f"no actsel file {name}.json: {list(SERVED)}")
    store: GraphStore = request.app.state.store
    setup = _setup_id(request.query_params.get("setup"))
    context = request.query_params.get("context", CONTEXT_ALL)
    try:
        files = await store_call(
            request.app.state.store,
            request.app.state.priors.get,
            ("actsel", setup, context),
            lambda: actsel_files(store, setup, context),
        )
    except NotFound as exc:
        return error_response(404, "NOT_FOUND", str(exc))
    except DocumentError as exc:
        return error_response(
            400, "BAD_USER_INPUT", "; ".join(f"{e.path}: {e.message}" for e in exc.errors)
        )
    except actsel.ActselFormatError as exc:
        return error_response(
            409, "CONFLICT", "the priors do not make valid actsel files: " + "; ".join(exc.problems)
        )
    except StoreUnavailable as exc:
        return error_response(503, "STORE_UNAVAILABLE", str(exc))
    return Response(
        actsel.dumps(files[f"{name}.json"]),
        media_type="application/json",
        headers={"Cache-Control": "no-cache"},
    )
