"""The HTTP app: GraphQL at /graphql, /healthz, /files/{sha256}, /export/actsel/*.json, the
playground's assets, and the explorer's pages (``ipalm.explorer``) at /."""

from __future__ import annotations

import asyncio
import contextlib
import functools
import gc
import logging
import time
from collections.abc import AsyncIterator
from typing import Any

import orjson
from cross_web import AsyncHTTPRequestAdapter, FormData, StarletteRequestAdapter
from cross_web import HTTPException as StrawberryHTTPException
from graphql import DocumentNode, GraphQLError, parse
from starlette.applications import Starlette
from starlette.concurrency import run_in_threadpool
from starlette.middleware import Middleware
from starlette.middleware.cors import CORSMiddleware
from starlette.requests import Request
from starlette.responses import HTMLResponse, JSONResponse, Response
from starlette.routing import Mount, Route
from starlette.staticfiles import StaticFiles
from starlette.types import ASGIApp, Message, Receive, Scope, Send
from strawberry.asgi import GraphQL
from strawberry.http import GraphQLHTTPResponse, GraphQLRequestData
from strawberry.schema.exceptions import InvalidOperationTypeError
from strawberry.types import ExecutionResult

from ipalm.benchmark.cache import BoardCache
from ipalm.explorer import explorer_routes, page_not_found
from ipalm.graph.errors import DocumentError, StoreUnavailable
from ipalm.graph.model import UserRecord
from ipalm.graph.registry import open_store
from ipalm.graph.store import GraphStore
from ipalm.graph.storecalls import store_call
from ipalm.priors.cache import PriorCache
from ipalm.schema import auth, cost, playground
from ipalm.schema.context import Context, Loaders
from ipalm.schema.errors import format_error
from ipalm.schema.schema import build_schema
from ipalm.schema.settings import Settings
from ipalm.server import accesslog, csrf, graphql_http, headers, hosts, jsonbody, multipart
from ipalm.server.export_routes import export_actsel
from ipalm.server.files_route import serve_file
from ipalm.server.offloop import run_off_loop
from ipalm.server.response_cache import Lookup, ResponseCache, request_operation
from ipalm.server.responses import error_response

log = logging.getLogger("ipalm.app")


class BodyTooLarge(Exception):
    """A request body exceeded the limit while it was being read."""


class BodyLimit:
    """ASGI middleware: refuse request bodies over ``max_bytes`` with 413 PAYLOAD_TOO_LARGE."""

    def __init__(self, app: ASGIApp, max_bytes: int) -> None:
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        """Pass the request on, counting its body's bytes."""
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        too_large = error_response(
            413, "PAYLOAD_TOO_LARGE", f"the request body is larger than {self.max_bytes} bytes"
        )
        length = dict(scope["headers"]).get(b"content-length")
        if length is not None and length.isdigit() and int(length) > self.max_bytes:
            await too_large(scope, receive, send)
            return
        received = 0
        started = False

        async def counted_receive() -> Message:
            nonlocal received
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > self.max_bytes:
                    raise BodyTooLarge
            return message

        async def tracked_send(message: Message) -> None:
            nonlocal started
            started = started or message["type"] == "http.response.start"
            await send(message)

        try:
            await self.app(scope, counted_receive, tracked_send)
        except BodyTooLarge:
            if not started:
                await too_large(scope, receive, send)


def refusal(request: Request) -> Response | None:
    """The answer to a request refused before anything else (None to go on): two
    ``Authorization`` headers, or a multipart POST that a cross-site form could forge."""
    if len(request.headers.getlist("authorization")) > 1:
        return error_response(400, "BAD_REQUEST", "send one Authorization header, not several")
    problem = csrf.preflight_problem(request.method, request.headers)
    if problem is not None:
        return error_response(400, "BAD_REQUEST", problem)
    return None


def http_error(request: Request, exc: StrawberryHTTPException) -> Response:
    """The answer to a request strawberry refused over HTTP: 405 (``Allow: POST``) for a
    mutation sent by GET, as GraphQL-over-HTTP asks, else its status with BAD_REQUEST."""
    if request.method == "GET" and isinstance(exc.__cause__, InvalidOperationTypeError):
        return error_response(405, "BAD_REQUEST", exc.reason, headers={"Allow": "POST"})
    return error_response(exc.status_code, "BAD_REQUEST", exc.reason)


def negotiate_media_type(request: Request, response: Response) -> None:
    """Answer in ``application/graphql-response+json`` to a client that asks for it, with 400
    for a request error (GraphQL-over-HTTP)."""
    if not graphql_http.wants_graphql_response(request.headers):
        return
    if response.headers.get("content-type", "").startswith("application/json"):
        response.headers["Content-Type"] = graphql_http.GRAPHQL_RESPONSE
    if getattr(request.state, "request_error", False) and response.status_code == 200:
        response.status_code = 400


def playground_html() -> str:
    """The GraphiQL page, whose scripts and styles ipalm serves itself (before its JSON block
    of the example is written: ``ipalm.schema.playground.page``)."""
    return playground.template()


class RequestAdapter(StarletteRequestAdapter):
    """Strawberry's request adapter, with multipart text parts (``operations``) allowed up to
    the body limit (Starlette's default of 1 MiB refused documents of a few 100,000 samples)."""

    async def get_form_data(self) -> FormData:
        """The multipart parts, each text part up to the app's body limit."""
        settings = getattr(self._request.app.state, "settings", None)
        limit = settings.max_body_bytes if settings is not None else 1024 * 1024
        data = await self._request.form(max_part_size=limit)
        return FormData(files=data, form=data)


class IpalmGraphQL(GraphQL[Context, None]):
    """Strawberry's ASGI view with ipalm's auth, error format and playground."""

    request_adapter_class = RequestAdapter

    def __init__(self, store: GraphStore, settings: Settings) -> None:
        super().__init__(
            build_schema(settings), graphql_ide="graphiql", multipart_uploads_enabled=True
        )
        self.store = store
        self.settings = settings
        self.priors = PriorCache(store)
        self.boards = BoardCache(store)
        self.responses = ResponseCache(
            store, settings.response_cache_bytes, settings.response_cache_private
        )
        self._playground = playground_html()
        self.playground_csp = headers.playground_csp(self._playground)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        """Authenticate, then run the GraphQL request; failures outside GraphQL are JSON."""
        if scope["type"] != "http":
            await error_response(400, "BAD_REQUEST", "only HTTP is served here")(
                scope, receive, send
            )
            return
        request = Request(scope, receive=receive)
        refused = refusal(request)
        if refused is not None:
            await refused(scope, receive, send)
            return
        try:
            user, hashed = await self.authenticate(request)
        except StoreUnavailable as exc:
            await error_response(503, "STORE_UNAVAILABLE", str(exc))(scope, receive, send)
            return
        if hashed is not None and user is None:
            response: Response = error_response(
                401,
                "UNAUTHENTICATED",
                "the token is unknown, revoked, or its account is deactivated",
                headers={"WWW-Authenticate": 'Bearer realm="ipalm", error="invalid_token"'},
            )
        else:
            request.state.user = user
            request.state.token_hash = hashed
            try:
                lookup = await self.cache_lookup(request, user)
                if lookup is not None and lookup.body is not None:
                    response = Response(lookup.body, media_type="application/json")
                    response.headers["X-Ipalm-Cache"] = "hit"
                else:
                    response = await self.run(request)
                    if lookup is not None:
                        self.remember(request, lookup, response)
            except StrawberryHTTPException as exc:
                response = http_error(request, exc)
            except jsonbody.JSONBodyError as exc:
                fields = [{"path": exc.path, "message": exc.message}] if exc.path else None
                response = error_response(400, exc.code, str(exc), fields)
            except StoreUnavailable as exc:
                response = error_response(503, "STORE_UNAVAILABLE", str(exc))
            if getattr(request.state, "store_unavailable", False):
                response.status_code = 503  # a resolver could not reach the store: retryable
        if response.status_code == 503:
            response.headers["Retry-After"] = "1"
        negotiate_media_type(request, response)
        await response(scope, receive, send)

    async def cache_lookup(self, request: Request, user: UserRecord | None) -> Lookup | None:
        """The request's entry in the response cache (None: the request is not cacheable)."""
        if not self.responses.enabled or self.should_render_graphql_ide(request):
            return None
        operation = await request_operation(request)
        if operation is None:
            return None
        graphql_schema = self.schema._schema  # type: ignore[attr-defined]
        key = self.responses.key(graphql_schema, operation, user, self.settings.max_tokens)
        if key is None:
            return None
        token = self.responses.known_token()
        if token is None:
            token = await store_call(self.store, self.responses.token)
        return Lookup(key, token, self.responses.lookup(key, token))

    def remember(self, request: Request, lookup: Lookup, response: Response) -> None:
        """Keep ``response`` as the answer of ``lookup`` if it is a complete one (HTTP 200, a
        JSON body with data and no errors)."""
        body = getattr(response, "body", None)
        kept = (
            response.status_code == 200
            and isinstance(body, bytes)
            and body.startswith(b'{"data":')
            and not getattr(request.state, "has_errors", False)
            and self.responses.put(lookup.key, lookup.token, body)
        )
        response.headers["X-Ipalm-Cache"] = "miss" if kept else "bypass"

    async def authenticate(self, request: Request) -> tuple[UserRecord | None, str | None]:
        """The user of the request's bearer token and the token's hash (None, None if none).

        A header that is not ``Bearer <token>`` counts as a bad token.
        """
        header = request.headers.get("authorization")
        if header is None:
            return None, None
        scheme, _, token = header.partition(" ")
        if scheme.lower() != "bearer" or not token.strip():
            return None, auth.token_hash(header)
        hashed = auth.token_hash(token.strip())
        return await store_call(self.store, self.store.user_for_token, hashed), hashed

    async def get_context(self, request: Request, response: Any) -> Context:  # type: ignore[override]
        """A fresh context per request, with new DataLoaders."""
        return Context(
            request=request,
            response=response,
            store=self.store,
            settings=self.settings,
            user=request.state.user,
            token_hash=request.state.token_hash,
            loaders=Loaders.for_store(self.store),
            priors=self.priors,
            boards=self.boards,
        )

    async def execute_single(
        self,
        request: Request,
        request_adapter: Any,
        sub_response: Any,
        context: Context,
        root_value: Any,
        request_data: GraphQLRequestData,
    ) -> ExecutionResult:
        """One operation, within its budget: refused when its estimated cost is over the
        budget, run in a worker thread under the time limit when it is not cheap (so the
        event loop keeps serving), else run here."""
        budget = cost.budget_for(context.user is not None)
        context.samples = cost.SampleMeter(budget.samples)
        try:
            found = self.estimate(request_data)
        except DocumentError as exc:
            return ExecutionResult(data=None, errors=[GraphQLError(str(exc), original_error=exc)])
        if found is not None and not found.series:
            # no series selected anywhere in the operation: its measurements are read without
            # their samples (the loaders are made again: none has been used yet)
            context.series = False
            context.loaders = Loaders.for_store(self.store, series=False)
        if found is not None and found.nodes > budget.nodes:
            return _refused(
                "QUERY_TOO_COSTLY",
                f"the query's estimated cost is {found.nodes:,}, over the budget of"
                f" {budget.nodes:,} for {'a signed-in' if context.user else 'an anonymous'}"
                " request: ask for fewer items per page (first) or fewer nested lists",
                estimate=found.nodes,
                budget=budget.nodes,
            )
        run = super().execute_single
        if found is None or (found.nodes <= cost.INLINE_MAX and not found.series):
            return await run(
                request, request_adapter, sub_response, context, root_value, request_data
            )

        limit = self.settings.max_query_seconds

        async def limited() -> ExecutionResult:
            started = time.monotonic()
            task = asyncio.ensure_future(
                run(request, request_adapter, sub_response, context, root_value, request_data)
            )
            done, _ = await asyncio.wait({task}, timeout=limit)
            if not done:
                # stopped at its next await; graphql-core may still finish a cancelled field
                task.cancel()
                with contextlib.suppress(BaseException):
                    await task
                raise TimeoutError
            if time.monotonic() - started > limit:
                raise TimeoutError  # finished between two checks of the clock, but too late
            result = task.result()
            if result.data is not None:
                if context.samples.used >= _ENCODE_IN_WORKER:
                    result.data = _encoded_series(result.data)
                # Encoded (and freed) by the thread that made it, while its objects are still
                # in that CPU's cache: the event loop then only copies the bytes.
                result.data = orjson.Fragment(orjson.dumps(result.data))  # type: ignore[assignment]
            return result

        try:
            return await run_off_loop(limited())
        except TimeoutError:
            return _refused(
                "QUERY_TIMEOUT",
                f"the query ran longer than {self.settings.max_query_seconds:g} s and was"
                " stopped: ask for fewer items per page (first) or fewer nested lists",
                estimate=found.nodes,
            )

    def estimate(self, request_data: GraphQLRequestData) -> cost.CostEstimate | None:
        """The operation's estimated cost (``ipalm.schema.cost``); None when the query does
        not parse (execution then reports why)."""
        if not isinstance(request_data.query, str):
            return None
        try:
            document = _parse(request_data.query, self.settings.max_tokens)
        except GraphQLError:
            return None
        variables = request_data.variables if isinstance(request_data.variables, dict) else {}
        graphql_schema = self.schema._schema  # type: ignore[attr-defined]
        return cost.estimate(graphql_schema, document, request_data.operation_name, variables)

    def should_render_graphql_ide(self, request: Any) -> bool:
        """Whether to answer with the playground: a ``GET`` a browser makes for a page
        (``Accept: text/html``), also with ``?query=...``, which the playground opens; any
        other ``GET`` with a query is run."""
        if request.method != "GET":
            return False
        accept = request.headers.get("accept", "")
        if "text/html" in accept:
            return True
        return request.query_params.get("query") is None and "*/*" in accept

    async def render_graphql_ide(self, request: Request) -> HTMLResponse:
        """The playground, with assets served from /static and its example query."""
        try:
            found = await store_call(
                self.store,
                lambda: self.store.find_object_instance(
                    dataset=playground.EXAMPLE_OBJECT[0], dataset_id=playground.EXAMPLE_OBJECT[1]
                ),
            )
        except StoreUnavailable:
            found = None
        return HTMLResponse(playground.page(self._playground, found.id if found else None))

    async def process_result(
        self, request: Request, result: ExecutionResult
    ) -> GraphQLHTTPResponse:
        """The response body, with ipalm's error format (codes, field paths, masking)."""
        data: GraphQLHTTPResponse = {"data": result.data}
        if graphql_http.is_request_error(result.data, result.errors):
            del data["data"]  # GraphQL-over-HTTP: a request error has no data
            request.state.request_error = True
        if result.errors:
            request.state.has_errors = True
            data["errors"] = [format_error(e) for e in result.errors]
            if any(isinstance(e.original_error, StoreUnavailable) for e in result.errors):
                request.state.store_unavailable = True
        return data

    async def parse_multipart(self, request: AsyncHTTPRequestAdapter) -> dict[str, str]:
        """A multipart request's operations with its files in place (bad ``map`` paths are
        400 BAD_REQUEST naming the path)."""
        try:
            form_data = await request.get_form_data()
        except ValueError as exc:
            raise StrawberryHTTPException(400, "Unable to parse the multipart body") from exc
        operations = form_data.form.get("operations", "{}")
        files_map = form_data.form.get("map", "{}")
        if isinstance(operations, bytes | str):
            operations = self.parse_json(operations)
        if isinstance(files_map, bytes | str):
            files_map = self.parse_json(files_map)
        placed: dict[str, str] = multipart.place_files(operations, files_map, form_data.files)
        return placed

    def parse_json(self, data: str | bytes) -> Any:
        """A request body (or its multipart ``operations``/``map``): strict JSON, an object."""
        value = jsonbody.loads(data)
        if not isinstance(value, dict | list):
            raise jsonbody.JSONBodyError("BAD_REQUEST", "the request body must be a JSON object")
        return value

    def encode_json(self, data: object) -> bytes:
        """JSON with orjson (fast for long float arrays); a body over the response limit is
        replaced by a RESPONSE_TOO_LARGE error."""
        body = orjson.dumps(data)
        limit = self.settings.max_response_bytes
        if len(body) > limit:
            return orjson.dumps(
                {
                    "errors": [
                        {
                            "message": f"the response would be {len(body):,} bytes, over the"
                            f" limit of {limit:,}: ask for fewer items per page or fewer series",
                            "extensions": {"code": "RESPONSE_TOO_LARGE", "limit": limit},
                        }
                    ]
                }
            )
        return body


#: Series at least this long are encoded to JSON in the worker thread that resolved them.
_ENCODE_IN_WORKER = 10_000

#: Samples encoded per step: each step holds the GIL a few milliseconds, so encoding a long
#: series in the worker thread never stalls the event loop (``/healthz``) for longer.
_SAMPLES_PER_STEP = 100_000


def _encoded_series(value: Any) -> Any:
    """``value`` with every long series (a tuple of numbers) already encoded as JSON
    (``orjson.Fragment``, in steps), so that encoding the whole response only copies it."""
    if isinstance(value, dict):
        return {k: _encoded_series(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_encoded_series(v) for v in value]
    if isinstance(value, tuple) and len(value) >= _ENCODE_IN_WORKER:
        return orjson.Fragment(encode_series(value))
    return value


def encode_series(values: tuple[Any, ...]) -> bytes:
    """``values`` as a JSON array, the same bytes as ``orjson.dumps(values)``, encoded
    ``_SAMPLES_PER_STEP`` at a time."""
    if len(values) <= _SAMPLES_PER_STEP:
        return orjson.dumps(values)
    parts = (
        orjson.dumps(values[start : start + _SAMPLES_PER_STEP])[1:-1]
        for start in range(0, len(values), _SAMPLES_PER_STEP)
    )
    return b"[" + b",".join(parts) + b"]"


@functools.lru_cache(maxsize=256)
def _parse(query: str, max_tokens: int) -> DocumentNode:
    return parse(query, max_tokens=max_tokens)


def _refused(code: str, message: str, **extensions: int) -> ExecutionResult:
    """A result with one request error (no data) and its code."""
    return ExecutionResult(
        data=None, errors=[GraphQLError(message, extensions={"code": code, **extensions})]
    )


async def healthz(request: Request) -> JSONResponse:
    """200 when the store answers, 503 otherwise."""
    store: GraphStore = request.app.state.store
    try:
        await store_call(store, store.ping)
    except StoreUnavailable as exc:
        return JSONResponse(
            {"status": "unavailable", "store": store.backend, "error": str(exc)},
            status_code=503,
            headers={"Retry-After": "1"},
        )
    return JSONResponse({"status": "ok", "store": store.backend})


def prepare_store(store: GraphStore, settings: Settings) -> None:
    """Set up the schema; on an empty store, seed the reference data and the benchmark's
    tasks with their baselines."""
    store.setup()
    if settings.seed_on_empty and store.counts()["objectInstances"] == 0:
        from ipalm.benchmark import seed_benchmark
        from ipalm.priors.seed import seed_reference_data

        report = seed_reference_data(store)
        log.info("seeded the reference data: %s", report)
        log.info("seeded the benchmark: %s", seed_benchmark(store))
    store.vocabulary()  # cached from now on: resolvers read it without a store round trip
    took = store.warm_up()
    if took:
        log.info("warmed up the store's query plans in %.2f s", took)


def security_middleware(settings: Settings, playground_csp: str) -> list[Middleware]:
    """The outermost middleware: security headers on every response, untrusted hosts refused."""
    return [
        Middleware(
            headers.SecurityHeaders,
            graphql_page_csp=playground_csp,
            https_only=(settings.public_url or "").lower().startswith("https://"),
        ),
        Middleware(hosts.TrustedHosts, settings=settings),
    ]


def create_app(
    settings: Settings | None = None, store: GraphStore | None = None, tune_gc: bool = False
) -> Starlette:
    """The ipalm web app over ``store`` (default: the store of ``settings`` or $IPALM_STORE).

    ``tune_gc`` freezes the objects alive at start-up and makes collections rarer, for a
    server process (not for a test process that builds many apps).
    """
    settings = settings or Settings()
    owns_store = store is None
    store = store or open_store(settings.store_url, settings.files_dir, settings.max_file_bytes)

    @contextlib.asynccontextmanager
    async def lifespan(app: Starlette) -> AsyncIterator[None]:
        await run_in_threadpool(prepare_store, store, settings)
        if tune_gc:
            # Long-lived objects (schema, caches) leave the collector's view, and collections
            # are rarer: a page of 50 measurements makes thousands of short-lived objects.
            gc.collect()
            gc.freeze()
            gc.set_threshold(20_000, 20, 20)
        yield
        if owns_store:
            store.close()

    graphql = IpalmGraphQL(store, settings)
    accesslog.install()
    middleware = [
        *security_middleware(settings, graphql.playground_csp),
        Middleware(BodyLimit, max_bytes=settings.max_body_bytes),
    ]
    if settings.cors_origins:
        middleware.append(
            Middleware(
                CORSMiddleware,
                allow_origins=list(settings.cors_origins),
                allow_methods=["GET", "POST"],
                allow_headers=["Authorization", "Content-Type"],
            )
        )
    app = Starlette(
        routes=[
            Route("/graphql", graphql, methods=["GET", "POST"]),
            Route("/healthz", healthz, methods=["GET"]),
            Route("/files/{sha256}", serve_file, methods=["GET"]),
            Route("/export/actsel/{name}.json", export_actsel, methods=["GET"]),
            *explorer_routes(),
            Mount(
                "/static",
                StaticFiles(packages=[("ipalm.schema", "static"), ("ipalm.explorer", "static")]),
                name="static",
            ),
        ],
        middleware=middleware,
        lifespan=lifespan,
        exception_handlers={404: page_not_found},
    )
    app.state.store = store
    app.state.settings = settings
    app.state.priors = graphql.priors
    app.state.boards = graphql.boards
    app.state.responses = graphql.responses
    app.state.login_limiter = auth.LoginLimiter(
        settings.login_max_failures, settings.login_window_seconds
    )
    return app


def app_from_environment() -> Starlette:
    """The app configured by $IPALM_STORE and $IPALM_FILES (for ``uvicorn --factory``)."""
    return create_app(Settings(), tune_gc=True)
