"""A cache of GraphQL responses to repeated reads, kept while the store's content is unchanged.

An explorer's page, a dashboard or an action-selection loop asks the same query again and
again; while nothing was written, the answer is the same bytes. Entries are keyed by

- the query *normalised* (parsed and printed again: whitespace, commas and comments do not
  matter), the operation's name and the variables (canonical JSON);
- the *viewer class*: ``anonymous``, ``signed-in`` (a query that reads nothing only its viewer
  may see, so one answer serves every signed-in user: it differs from the anonymous one only
  in its cost budget), or, for a query that reads a viewer-dependent field
  (``schema.auth.VIEWER_DEPENDENT_FIELDS``), ``user:<id>``: such answers are cached only when
  ``Settings.response_cache_private`` is on, and never shared between users;
- the store's ``content_version``, which every committed write transaction increments.

The version is watched as the priors' cache watches its own (``ipalm.priors.cache``): re-read
at most every ``version_ttl`` seconds, and at once after any write of this process, so a client
reads its own writes at once and other processes' within ``version_ttl``. Only queries are
cached (never a mutation), only complete answers (no errors, HTTP 200, a JSON body), and only
bodies up to an eighth of the cache's byte budget; the least recently used entries go first.
"""

from __future__ import annotations

import functools
import hashlib
import time
from collections.abc import Callable, Hashable
from dataclasses import dataclass

import orjson
from graphql import (
    DocumentNode,
    FieldNode,
    GraphQLError,
    GraphQLSchema,
    OperationDefinitionNode,
    OperationType,
    TypeInfo,
    TypeInfoVisitor,
    Visitor,
    parse,
    print_ast,
    visit,
)
from starlette.requests import Request

from ipalm.graph.model import UserRecord
from ipalm.graph.store import GraphStore
from ipalm.priors.cache import VERSION_TTL, PriorCache
from ipalm.schema.auth import VIEWER_DEPENDENT_FIELDS

#: A request body longer than this is not read for a cache key (queries are short; long
#: bodies are uploads, which are never cached).
MAX_KEYED_BODY_BYTES = 256 * 1024


@dataclass(frozen=True)
class QueryShape:
    """What the cache needs to know of one query text: its normal form, whether its
    operation is a query, and whether it reads a viewer-dependent field."""

    normal: str
    is_query: bool
    viewer_dependent: bool


@dataclass(frozen=True)
class Lookup:
    """A request's cache key and the version token it was looked up under; ``body`` is the
    cached answer, None on a miss."""

    key: Hashable
    token: tuple[int, int]
    body: bytes | None


class _FieldFinder(Visitor):
    """Finds whether a document selects any of ``fields`` ((type name, field name) pairs)."""

    def __init__(self, type_info: TypeInfo, fields: frozenset[tuple[str, str]]) -> None:
        super().__init__()
        self.type_info = type_info
        self.fields = fields
        self.found = False

    def enter_field(self, node: FieldNode, *_: object) -> None:
        parent = self.type_info.get_parent_type()
        if parent is not None and (parent.name, node.name.value) in self.fields:
            self.found = True


def query_shape(
    schema: GraphQLSchema, document: DocumentNode, operation_name: str | None
) -> QueryShape | None:
    """The shape of ``document``'s operation ``operation_name`` (None when that names no single
    operation: execution reports why)."""
    operations = [d for d in document.definitions if isinstance(d, OperationDefinitionNode)]
    if operation_name is None:
        chosen = operations if len(operations) == 1 else []
    else:
        chosen = [o for o in operations if o.name is not None and o.name.value == operation_name]
    if len(chosen) != 1:
        return None
    type_info = TypeInfo(schema)
    finder = _FieldFinder(type_info, VIEWER_DEPENDENT_FIELDS)
    visit(document, TypeInfoVisitor(type_info, finder))
    return QueryShape(
        normal=print_ast(document),
        is_query=chosen[0].operation == OperationType.QUERY,
        viewer_dependent=finder.found,
    )


@functools.lru_cache(maxsize=1024)
def _shape_of_text(
    schema: GraphQLSchema, query: str, operation_name: str | None, max_tokens: int
) -> QueryShape | None:
    try:
        document = parse(query, max_tokens=max_tokens)
    except GraphQLError:
        return None
    return query_shape(schema, document, operation_name)


async def request_operation(request: Request) -> tuple[str, str | None, object] | None:
    """The (query, operation name, variables) of a plain GraphQL read request: a ``GET`` with
    ``query``, or a ``POST`` of a JSON body of known length under ``MAX_KEYED_BODY_BYTES``;
    None for anything else (multipart, a malformed body: execution answers those)."""
    if request.method == "GET":
        params = request.query_params
        query = params.get("query")
        if query is None:
            return None
        raw = params.get("variables")
        try:
            variables = orjson.loads(raw) if raw else None
        except orjson.JSONDecodeError:
            return None
        return query, params.get("operationName"), variables
    content_type = request.headers.get("content-type", "").split(";")[0].strip().lower()
    length = request.headers.get("content-length")
    if content_type != "application/json" or length is None or not length.isdigit():
        return None
    if int(length) > MAX_KEYED_BODY_BYTES:
        return None
    try:
        body = orjson.loads(await request.body())
    except orjson.JSONDecodeError:
        return None
    if not isinstance(body, dict) or not isinstance(body.get("query"), str):
        return None
    name = body.get("operationName")
    if name is not None and not isinstance(name, str):
        return None
    return body["query"], name, body.get("variables")


class ResponseCache(PriorCache):
    """Encoded GraphQL answers of one store, within a byte budget; thread-safe."""

    def __init__(
        self,
        store: GraphStore,
        max_bytes: int,
        cache_private: bool = False,
        version_ttl: float = VERSION_TTL,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        super().__init__(
            store, version_ttl, max_entries=1 << 30, clock=clock, version=store.content_version
        )
        self.max_bytes = max_bytes
        self.max_entry_bytes = max_bytes // 8
        self.cache_private = cache_private
        self._bytes = 0

    @property
    def enabled(self) -> bool:
        """Whether anything is cached at all (a budget of 0 bytes turns the cache off)."""
        return self.max_bytes > 0

    @property
    def size_bytes(self) -> int:
        """The bytes of the answers held now."""
        return self._bytes

    def key(
        self,
        schema: GraphQLSchema,
        operation: tuple[str, str | None, object],
        user: UserRecord | None,
        max_tokens: int,
    ) -> Hashable | None:
        """The cache key of a request's operation by ``user`` (None: not cacheable)."""
        query, operation_name, variables = operation
        shape = _shape_of_text(schema, query, operation_name, max_tokens)
        if shape is None or not shape.is_query:
            return None
        if user is None:
            viewer = "anonymous"
        elif not shape.viewer_dependent:
            viewer = "signed-in"
        elif self.cache_private:
            viewer = f"user:{user.id}"
        else:
            return None
        try:
            encoded = orjson.dumps(variables, option=orjson.OPT_SORT_KEYS)
        except TypeError:
            return None
        digest = hashlib.sha256()
        for part in (shape.normal, operation_name or "", viewer):
            digest.update(part.encode("utf-8"))
            digest.update(b"\0")
        digest.update(encoded)
        return digest.digest()

    def lookup(self, key: Hashable, token: tuple[int, int]) -> bytes | None:
        """The answer cached for ``key`` under ``token``, or None (counted as a miss)."""
        with self._lock:
            entry = self._entries.get(key)
            if entry is not None and entry[0] == token:
                self._entries.move_to_end(key)
                self.hits += 1
                return entry[1]  # type: ignore[return-value]
            self.misses += 1
            return None

    def put(self, key: Hashable, token: tuple[int, int], body: bytes) -> bool:
        """Keep ``body`` as the answer of ``key`` under ``token``, unless it is over the
        entry limit; evicts the least recently used answers beyond the byte budget. True if
        it was kept."""
        if len(body) > self.max_entry_bytes:
            return False
        with self._lock:
            old = self._entries.pop(key, None)
            if old is not None:
                self._bytes -= len(old[1])  # type: ignore[arg-type]
            self._entries[key] = (token, body)
            self._bytes += len(body)
            while self._bytes > self.max_bytes:
                _, (_, evicted) = self._entries.popitem(last=False)
                self._bytes -= len(evicted)  # type: ignore[arg-type]
        return True

    def clear(self) -> None:
        """Forget every answer."""
        with self._lock:
            self._entries.clear()
            self._token = None
            self._bytes = 0
