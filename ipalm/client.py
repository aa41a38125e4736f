"""A Python client of the ipalm GraphQL API: priors and beliefs as scipy.stats distributions.

    from ipalm.client import Client

    with Client() as kg:  # $IPALM_SERVER (default http://127.0.0.1:8000) and $IPALM_TOKEN
        mass = kg.prior("mug", "mass")  # a PriorResult: quantiles, counts, sources, ...
        dist = mass.dist()  # a frozen scipy.stats distribution, in kg
        grip = dist.ppf(0.95)

Answers of ``prior``, ``belief`` and ``material_prior`` are cached in memory, per client, keyed
by the query and its arguments. An entry younger than ``max_age`` seconds is returned without
any request. An older prior is revalidated with the cheap ``priorUpdated(property, category)``
query: when the server's timestamp equals the cached prior's ``updated``, the entry is kept
(and its age reset); otherwise the prior is fetched again. Priors that depend on more than their
own category's evidence (no data, ``basedOn`` set, or fewer than 3 instances, whose spread is
borrowed from the parent categories), beliefs and material priors are revalidated by fetching
them again. ``Client.invalidate()`` empties the cache; a change of the category hierarchy alone
is not seen by the cheap check (invalidate after one).

Every failure is a :class:`ClientError` with the server's ``extensions.code`` (a subclass per
code: :class:`NotFoundError`, :class:`UnauthenticatedError`, ...), also for HTTP errors and for
a server that cannot be reached.
"""

from __future__ import annotations

import math
import os
import threading
import time
from collections.abc import Callable, Collection, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import datetime
from types import MappingProxyType, TracebackType
from typing import TYPE_CHECKING, Any, Final

import httpx

if TYPE_CHECKING:
    from ipalm.priors.mixture import LogNormalMixture

__all__ = [
    "BadUserInputError",
    "Client",
    "ClientError",
    "ConnectionFailedError",
    "FlaggedInstance",
    "ForbiddenError",
    "GraphQLRequestError",
    "InternalServerError",
    "LabelInterval",
    "LogNormalMixture",
    "NoDataError",
    "NotFoundError",
    "PriorResult",
    "RateLimitedError",
    "ServiceUnavailableError",
    "SetupBias",
    "StoreUnavailableError",
    "UnauthenticatedError",
    "is_retryable",
]


def __getattr__(name: str) -> Any:
    """``LogNormalMixture``, imported on first use (it needs scipy, a second to import)."""
    if name == "LogNormalMixture":
        from ipalm.priors.mixture import LogNormalMixture

        return LogNormalMixture
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


DEFAULT_SERVER: Final = "http://127.0.0.1:8000"
USER_AGENT: Final = "ipalm-client/0.1"
#: Below this many instances the server borrows a prior's spread from the parent categories
#: (``docs/priors.md``, partial pooling), so the category's own timestamp does not cover it.
MIN_SELF_CONTAINED_INSTANCES: Final = 3

PRIOR_FIELDS: Final = """category property element family parameters unit noData mean std
  logMean logStd median quantiles { p value } probabilities { label p lower upper } instanceCount
  measurementCount flagged { objectInstanceId reason } sources notes updated basedOn
  setupBiases { setupId factor logBias std instances }"""
PRIOR_QUERY: Final = f"""query Prior($category: String!, $property: String!, $element: String) {{
  prior(category: $category, property: $property, element: $element) {{ {PRIOR_FIELDS} }} }}"""
NEXT_ACTIONS_QUERY: Final = """query Next($object: ID!, $goal: [String!]!, $actions: [String!],
  $first: Int!) {
  nextActions(objectInstance: $object, goal: $goal, actions: $actions, first: $first) {
    objectInstanceId goal stop notes
    goals { property kind value threshold reached note }
    ranking { action setupId method gain unconditionalGain successProbability costSeconds
              gainPerSecond modelSources notes
      goals { property gain via entropyBefore expectedEntropyAfter logStdBefore logStdAfter
              cvBefore cvAfter outcomes { report probability topLabel topProbability } } }
  }
}"""
BELIEF_QUERY: Final = f"""query Belief($object: ID!, $property: String!, $element: String) {{
  belief(objectInstance: $object, property: $property, element: $element) {{ {PRIOR_FIELDS} }}
}}"""
JOINT_BELIEF_QUERY: Final = f"""query JointBelief($object: ID!) {{
  jointBelief(objectInstance: $object) {{ {PRIOR_FIELDS} }}
}}"""
MATERIAL_PRIOR_QUERY: Final = f"""query MaterialPrior($material: String!, $property: String!,
  $setup: ID) {{ materialPrior(material: $material, property: $property, setup: $setup) {{
  {PRIOR_FIELDS} }} }}"""
PRIOR_UPDATED_QUERY: Final = """query PriorUpdated($property: String!, $category: String) {
  priorUpdated(property: $property, category: $category) }"""


# -- errors ---------------------------------------------------------------------------------


class ClientError(Exception):
    """A request that failed: a GraphQL error, an HTTP error or an unreachable server.

    ``code`` is the server's ``extensions.code`` (``NOT_FOUND``, ``BAD_USER_INPUT``, ...) or,
    for failures without a GraphQL answer, ``HTTP_ERROR``, ``SERVICE_UNAVAILABLE`` or
    ``CONNECTION_FAILED``. ``path`` is the GraphQL path of the failing field (empty when the
    whole request failed), ``status`` the HTTP status (None when there was no answer),
    ``extensions`` the error's extensions, ``fields`` the ``(path, message)`` problems of a
    refused input, and ``errors`` every error of the answer as sent.
    """

    default_code = "CLIENT_ERROR"

    def __init__(
        self,
        code: str,
        message: str,
        path: Sequence[str | int] = (),
        *,
        status: int | None = None,
        extensions: Mapping[str, Any] | None = None,
        errors: Sequence[Mapping[str, Any]] = (),
    ) -> None:
        self.code = code
        self.message = message
        self.path: tuple[str | int, ...] = tuple(path)
        self.status = status
        self.extensions: Mapping[str, Any] = dict(extensions or {})
        self.fields: tuple[tuple[str, str], ...] = tuple(
            (str(f.get("path", "")), str(f.get("message", "")))
            for f in self.extensions.get("fields", ())
            if isinstance(f, Mapping)
        )
        self.errors: tuple[Mapping[str, Any], ...] = tuple(errors)
        super().__init__(self._describe())

    def _describe(self) -> str:
        text = f"{self.code}: {self.message}"
        if self.path:
            text += f" (at {'.'.join(str(p) for p in self.path)})"
        if self.fields:
            text += "; " + "; ".join(f"{p}: {m}" if p else m for p, m in self.fields)
        if self.status is not None and self.status != 200:
            text += f" [HTTP {self.status}]"
        return text


class GraphQLRequestError(ClientError):
    """The request was not valid GraphQL for this schema (parse or validation failure)."""


class BadUserInputError(ClientError):
    """An argument or input was refused (``BAD_USER_INPUT``); ``fields`` lists the problems."""


class NotFoundError(ClientError):
    """An unknown name or id (``NOT_FOUND``): a category, property, object, material, ..."""


class UnauthenticatedError(ClientError):
    """No valid token (``UNAUTHENTICATED``): a bad token (HTTP 401) or a write without one."""


class ForbiddenError(ClientError):
    """The token's user may not do this (``FORBIDDEN``)."""


class RateLimitedError(ClientError):
    """Too many attempts (``RATE_LIMITED``); ``retry_after`` is in seconds (None if unknown)."""

    @property
    def retry_after(self) -> float | None:
        """Seconds until the server accepts the next attempt."""
        value = self.extensions.get("retryAfter")
        return float(value) if isinstance(value, int | float) else None


class InternalServerError(ClientError):
    """The server failed (``INTERNAL_SERVER_ERROR``); ``extensions['errorId']`` is in its log."""


class ServiceUnavailableError(ClientError):
    """The service cannot answer now (HTTP 502, 503 or 504): try again later."""


class StoreUnavailableError(ServiceUnavailableError):
    """The server's store does not answer (``STORE_UNAVAILABLE``, HTTP 503)."""


class ConnectionFailedError(ServiceUnavailableError):
    """The server could not be reached or did not answer in time (``CONNECTION_FAILED``)."""


class NoDataError(ValueError):
    """A prior without numbers (``noData``) has no distribution."""


ERROR_CLASSES: Final[Mapping[str, type[ClientError]]] = MappingProxyType(
    {
        "GRAPHQL_PARSE_FAILED": GraphQLRequestError,
        "GRAPHQL_VALIDATION_FAILED": GraphQLRequestError,
        "BAD_REQUEST": GraphQLRequestError,
        "BAD_USER_INPUT": BadUserInputError,
        "NOT_FOUND": NotFoundError,
        "UNAUTHENTICATED": UnauthenticatedError,
        "FORBIDDEN": ForbiddenError,
        "RATE_LIMITED": RateLimitedError,
        "INTERNAL_SERVER_ERROR": InternalServerError,
        "STORE_UNAVAILABLE": StoreUnavailableError,
        "SERVICE_UNAVAILABLE": ServiceUnavailableError,
        "CONNECTION_FAILED": ConnectionFailedError,
    }
)
"""The error class of each code; any other code is a plain :class:`ClientError`."""

_STATUS_CODES: Final[Mapping[int, str]] = MappingProxyType(
    {
        400: "BAD_REQUEST",
        401: "UNAUTHENTICATED",
        403: "FORBIDDEN",
        404: "NOT_FOUND",
        413: "PAYLOAD_TOO_LARGE",
        429: "RATE_LIMITED",
        500: "INTERNAL_SERVER_ERROR",
        502: "SERVICE_UNAVAILABLE",
        503: "SERVICE_UNAVAILABLE",
        504: "SERVICE_UNAVAILABLE",
    }
)


#: HTTP statuses of answers to try again later: rate limited, or the service or its store down.
RETRYABLE_STATUSES: Final = frozenset({429, 502, 503, 504})
#: Error codes of answers to try again later (a request that failed before changing anything).
RETRYABLE_CODES: Final = frozenset({"RATE_LIMITED", "STORE_UNAVAILABLE"})


def is_retryable(status: int, codes: Collection[str | None]) -> bool:
    """Whether an answer with HTTP ``status`` and the error codes ``codes`` may be retried:
    a retryable status, or errors whose codes are all retryable."""
    return status in RETRYABLE_STATUSES or (bool(codes) and set(codes) <= RETRYABLE_CODES)


def error_for(
    code: str,
    message: str,
    path: Sequence[str | int] = (),
    *,
    status: int | None = None,
    extensions: Mapping[str, Any] | None = None,
    errors: Sequence[Mapping[str, Any]] = (),
) -> ClientError:
    """The :class:`ClientError` subclass instance for ``code``."""
    cls = ERROR_CLASSES.get(code, ClientError)
    return cls(code, message, path, status=status, extensions=extensions, errors=errors)


def _graphql_error(errors: Sequence[Any], status: int) -> ClientError:
    """The error of an answer's first GraphQL error (the others are in ``errors``)."""
    first = errors[0] if isinstance(errors[0], Mapping) else {"message": str(errors[0])}
    extensions = first.get("extensions")
    extensions = extensions if isinstance(extensions, Mapping) else {}
    code = extensions.get("code")
    if not isinstance(code, str):
        code = _STATUS_CODES.get(status, "GRAPHQL_ERROR")
    raw_path = first.get("path")
    path = [p for p in raw_path if isinstance(p, str | int)] if isinstance(raw_path, list) else []
    message = str(first.get("message", "no message"))
    if len(errors) > 1:
        message += f" (and {len(errors) - 1} more error(s))"
    mappings = [e for e in errors if isinstance(e, Mapping)]
    return error_for(code, message, path, status=status, extensions=extensions, errors=mappings)


def _data_of(response: httpx.Response) -> dict[str, Any]:
    """The ``data`` of a GraphQL answer; a :class:`ClientError` for any failure."""
    status = response.status_code
    try:
        body: Any = response.json()
    except ValueError:
        body = None
    if isinstance(body, Mapping):
        errors = body.get("errors")
        if isinstance(errors, list) and errors:
            raise _graphql_error(errors, status)
        data = body.get("data")
        if status == 200 and isinstance(data, dict):
            return data
    code = _STATUS_CODES.get(status, "HTTP_ERROR")
    text = response.text.strip().replace("\n", " ")
    snippet = f": {text[:200]}" if text else ""
    raise error_for(
        code,
        f"HTTP {status} {response.reason_phrase} from {response.request.url}"
        f" without a GraphQL answer{snippet}",
        status=status,
    )


# -- results --------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class LabelInterval:
    """A label's probability ``p`` with its 90 % credible interval ``[lower, upper]``."""

    p: float
    lower: float
    upper: float


@dataclass(frozen=True, slots=True)
class FlaggedInstance:
    """An instance the server left out of a prior as an outlier, and why."""

    object_instance_id: str
    reason: str


@dataclass(frozen=True, slots=True)
class SetupBias:
    """How one setup's estimates compare with other setups' of the same instances."""

    setup_id: str
    factor: float
    log_bias: float
    std: float
    instances: int


def _frozen_json(value: Any) -> Any:
    """A read-only copy of a JSON value: objects as mapping proxies, arrays as tuples."""
    if isinstance(value, Mapping):
        return MappingProxyType({str(k): _frozen_json(v) for k, v in value.items()})
    if isinstance(value, list | tuple):
        return tuple(_frozen_json(v) for v in value)
    return value


def _optional_float(value: Any) -> float | None:
    return None if value is None else float(value)


def _optional_datetime(value: Any) -> datetime | None:
    return None if value is None else datetime.fromisoformat(str(value))


@dataclass(frozen=True)
class PriorResult:
    """A ``Prior`` of the API (a category prior, a belief or a material prior), read-only.

    The fields are the GraphQL fields in snake_case. Numbers are in ``unit``, the property's
    canonical SI unit. ``quantiles`` maps p to the value; ``probabilities`` maps a label to its
    :class:`LabelInterval`; ``parameters`` is the family's parameters as sent (read-only):
    ``weights``, ``logMeans`` and ``logSds`` of a ``lognormal-mixture`` (normals in the natural
    log of ``unit``), ``labels`` and ``alpha`` of a ``dirichlet``. :meth:`dist` gives the
    distribution. Results are shared by the cache: they and their mappings cannot be changed.
    """

    category: str
    property: str
    element: str | None
    family: str
    parameters: Mapping[str, Any]
    unit: str
    no_data: bool
    mean: float | None
    std: float | None
    median: float | None
    quantiles: Mapping[float, float]
    probabilities: Mapping[str, LabelInterval]
    instance_count: int
    measurement_count: int
    flagged: tuple[FlaggedInstance, ...]
    sources: tuple[str, ...]
    notes: tuple[str, ...]
    updated: datetime | None
    based_on: str | None
    setup_biases: tuple[SetupBias, ...]
    log_mean: float | None = None
    log_std: float | None = None
    _dist: list[Any] = field(default_factory=list, init=False, repr=False, compare=False)

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> PriorResult:
        """A result from a ``Prior`` object of a GraphQL answer (camelCase keys, as sent)."""
        return cls(
            category=str(data["category"]),
            property=str(data["property"]),
            element=data.get("element"),
            family=str(data["family"]),
            parameters=_frozen_json(data.get("parameters") or {}),
            unit=str(data["unit"]),
            no_data=bool(data["noData"]),
            mean=_optional_float(data.get("mean")),
            std=_optional_float(data.get("std")),
            log_mean=_optional_float(data.get("logMean")),
            log_std=_optional_float(data.get("logStd")),
            median=_optional_float(data.get("median")),
            quantiles=MappingProxyType(
                {float(q["p"]): float(q["value"]) for q in data.get("quantiles") or ()}
            ),
            probabilities=MappingProxyType(
                {
                    str(x["label"]): LabelInterval(
                        float(x["p"]), float(x["lower"]), float(x["upper"])
                    )
                    for x in data.get("probabilities") or ()
                }
            ),
            instance_count=int(data["instanceCount"]),
            measurement_count=int(data["measurementCount"]),
            flagged=tuple(
                FlaggedInstance(str(f["objectInstanceId"]), str(f["reason"]))
                for f in data.get("flagged") or ()
            ),
            sources=tuple(str(s) for s in data.get("sources") or ()),
            notes=tuple(str(n) for n in data.get("notes") or ()),
            updated=_optional_datetime(data.get("updated")),
            based_on=data.get("basedOn"),
            setup_biases=tuple(
                SetupBias(
                    str(b["setupId"]),
                    float(b["factor"]),
                    float(b["logBias"]),
                    float(b["std"]),
                    int(b["instances"]),
                )
                for b in data.get("setupBiases") or ()
            ),
        )

    def dist(self) -> Any:
        """The distribution as a frozen scipy.stats distribution (made once, then reused).

        ``lognormal-mixture`` of one component: ``scipy.stats.lognorm(s=sd, scale=exp(mean))``;
        of several: a frozen :class:`LogNormalMixture` (``pdf``, ``cdf``, ``sf``, ``ppf``,
        ``mean``, ``std``, ``median``, ``interval``, ``rvs(size, random_state)``, ...), in
        ``unit``. ``dirichlet``: ``scipy.stats.dirichlet(alpha)`` with a ``labels`` attribute
        naming its components (labels of probability 0 are left out: a Dirichlet needs
        alpha > 0). Raises :class:`NoDataError` for a prior with no data, and ``ValueError``
        when the answer has no parameters (a categorical belief settled by the instance's own
        labels: use ``probabilities``).
        """
        if self._dist:
            return self._dist[0]
        made = self._make_dist()
        self._dist.append(made)
        return made

    frozen = dist

    def _make_dist(self) -> Any:
        # scipy and numpy are imported here, on the first distribution asked for: importing
        # them takes about a second, which every `ipalm upload` would otherwise wait
        import numpy as np
        from scipy import stats

        from ipalm.priors.mixture import LogNormalMixture

        what = f"{self.family} of {self.property} for {self.category}"
        if self.no_data:
            raise NoDataError(f"no data: the {what} has no distribution")
        p = self.parameters
        if self.family == "lognormal-mixture":
            if not {"weights", "logMeans", "logSds"} <= p.keys():
                raise ValueError(f"the {what} came without its mixture parameters")
            weights = np.asarray(p["weights"], dtype=np.float64)
            means = np.asarray(p["logMeans"], dtype=np.float64)
            sds = np.asarray(p["logSds"], dtype=np.float64)
            if weights.size == 1:
                return stats.lognorm(s=float(sds[0]), scale=math.exp(float(means[0])))
            return LogNormalMixture(weights, means, sds)()
        if self.family == "dirichlet":
            if not {"labels", "alpha"} <= p.keys():
                raise ValueError(
                    f"the {what} has no Dirichlet parameters (a belief settled by the"
                    " instance's own labels): use its probabilities"
                )
            pairs = [(str(lab), float(a)) for lab, a in zip(p["labels"], p["alpha"], strict=True)]
            kept = [(lab, a) for lab, a in pairs if a > 0.0]
            frozen = stats.dirichlet(np.array([a for _, a in kept]))
            frozen.labels = tuple(lab for lab, _ in kept)
            return frozen
        raise ValueError(f"unknown prior family {self.family!r}")


# -- the client -----------------------------------------------------------------------------


@dataclass(slots=True)
class _Entry:
    """A cached answer, when it was last known current, and how to revalidate it."""

    result: PriorResult
    checked: float
    # True: revalidated with priorUpdated(property, category); False: by fetching it again.
    cheap_check: bool


class Client:
    """A keep-alive client of one ipalm server, with a cache of priors (thread-safe).

    ``server`` defaults to ``$IPALM_SERVER`` (else ``http://127.0.0.1:8000``), ``token`` to
    ``$IPALM_TOKEN`` (none: anonymous, which may read everything); an empty token means
    anonymous. ``timeout`` is per request (seconds); ``max_age`` is how long a cached answer is
    used without asking the server (0: revalidate on every call). ``transport`` replaces httpx's
    (tests, proxies); ``clock`` replaces ``time.monotonic`` (tests). Use it as a context manager
    or call :meth:`close`.
    """

    def __init__(
        self,
        server: str | None = None,
        token: str | None = None,
        *,
        timeout: float = 10.0,
        max_age: float = 5.0,
        transport: httpx.BaseTransport | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not max_age >= 0.0:
            raise ValueError(f"max_age must be >= 0, got {max_age!r}")
        self.server = (server or os.environ.get("IPALM_SERVER") or DEFAULT_SERVER).rstrip("/")
        self.token = (token if token is not None else os.environ.get("IPALM_TOKEN")) or None
        self.max_age = float(max_age)
        headers = {"User-Agent": USER_AGENT, "Accept": "application/json"}
        if self.token:
            headers["Authorization"] = f"Bearer {self.token}"
        self.http = httpx.Client(
            base_url=self.server, headers=headers, timeout=timeout, transport=transport
        )
        """The underlying ``httpx.Client`` (its ``event_hooks`` can observe every request)."""
        self._clock = clock
        self._lock = threading.Lock()
        self._cache: dict[tuple[str | None, ...], _Entry] = {}

    # -- lifecycle ------------------------------------------------------------------------

    def close(self) -> None:
        """Close the HTTP connections (the cache stays usable for reads of fresh entries)."""
        self.http.close()

    def __enter__(self) -> Client:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"Client({self.server!r}, token={'set' if self.token else 'none'})"

    # -- raw GraphQL ----------------------------------------------------------------------

    def query(
        self,
        query: str,
        variables: Mapping[str, Any] | None = None,
        operation_name: str | None = None,
    ) -> dict[str, Any]:
        """Run one GraphQL operation and return its ``data`` (never cached).

        Raises a :class:`ClientError` subclass for the first GraphQL error of the answer
        (its ``extensions.code``, message and path), for an HTTP error without a GraphQL
        answer (``SERVICE_UNAVAILABLE`` for 502/503/504, ``HTTP_ERROR``, ...) and for a server
        that cannot be reached or does not answer in time (``CONNECTION_FAILED``).
        """
        payload: dict[str, Any] = {"query": query, "variables": dict(variables or {})}
        if operation_name is not None:
            payload["operationName"] = operation_name
        try:
            response = self.http.post("/graphql", json=payload)
        except httpx.TimeoutException as exc:
            raise ConnectionFailedError(
                "CONNECTION_FAILED", f"{self.server} did not answer in time ({exc!r})"
            ) from exc
        except httpx.TransportError as exc:
            raise ConnectionFailedError(
                "CONNECTION_FAILED", f"cannot reach {self.server}: {exc!r}"
            ) from exc
        return _data_of(response)

    # -- priors ---------------------------------------------------------------------------

    def prior(self, category: str, property: str, element: str | None = None) -> PriorResult:
        """The prior of ``property`` for a new instance of ``category`` (cached).

        ``element`` names the element of a multi-element property (``size``: x, y or z).
        NotFoundError for an unknown category or property.
        """
        key = ("prior", category, property, element)
        cached = self._fresh(key)
        if cached is not None:
            return cached
        return self._revalidated(key, property, category) or self._fetch_prior(
            key, category, property, element
        )

    def belief(
        self, object_instance_id: str, property: str, element: str | None = None
    ) -> PriorResult:
        """What is believed about one instance's ``property`` (cached; revalidated by refetching).

        ``object_instance_id`` is the instance's global ID (``objectInstance { id }``).
        NotFoundError for an unknown instance or property.
        """
        key = ("belief", object_instance_id, property, element)
        cached = self._fresh(key)
        if cached is not None:
            return cached
        started = self._clock()
        data = self.query(
            BELIEF_QUERY,
            {"object": object_instance_id, "property": property, "element": element},
        )
        return self._store(key, PriorResult.from_json(data["belief"]), False, started)

    def joint_belief(self, object_instance_id: str) -> dict[str, PriorResult]:
        """The instance's joint belief, each coupled property's marginal by its name
        (``material``, ``density``, ``volume``, ``mass``, ...; not cached: every upload of
        one of them changes it). NotFoundError for an unknown instance."""
        data = self.query(JOINT_BELIEF_QUERY, {"object": object_instance_id})
        return {x["property"]: PriorResult.from_json(x) for x in data["jointBelief"]}

    def next_actions(
        self,
        object_instance_id: str,
        goal: Sequence[str],
        actions: Sequence[str] | None = None,
        first: int = 20,
    ) -> dict[str, Any]:
        """The actions ranked by expected information gain on ``goal`` per second (not
        cached: every upload changes it); the ``nextActions`` answer as a dict
        (``docs/exploration.md``). NotFoundError for an unknown object, goal or action."""
        data = self.query(
            NEXT_ACTIONS_QUERY,
            {
                "object": object_instance_id,
                "goal": list(goal),
                "actions": list(actions) if actions is not None else None,
                "first": first,
            },
        )
        found: dict[str, Any] = data["nextActions"]
        return found

    def material_prior(self, material: str, property: str, setup: str | None = None) -> PriorResult:
        """A material's distribution of ``property`` (density, elasticity), optionally of the
        estimates of one setup (its global ID); cached, revalidated by refetching."""
        key = ("materialPrior", material, property, setup)
        cached = self._fresh(key)
        if cached is not None:
            return cached
        started = self._clock()
        data = self.query(
            MATERIAL_PRIOR_QUERY, {"material": material, "property": property, "setup": setup}
        )
        return self._store(key, PriorResult.from_json(data["materialPrior"]), False, started)

    def prior_updated(self, property: str, category: str | None = None) -> datetime | None:
        """When the evidence behind ``prior(category, property)`` last changed (never cached).

        None: never; ``category=None``: over every instance.
        """
        data = self.query(PRIOR_UPDATED_QUERY, {"property": property, "category": category})
        return _optional_datetime(data["priorUpdated"])

    def invalidate(self) -> None:
        """Forget every cached answer."""
        with self._lock:
            self._cache.clear()

    # -- the cache ------------------------------------------------------------------------

    def _fresh(self, key: tuple[str | None, ...]) -> PriorResult | None:
        """The cached result of ``key`` if younger than ``max_age`` (no request, no copy)."""
        with self._lock:
            entry = self._cache.get(key)
        if entry is not None and self._clock() - entry.checked < self.max_age:
            return entry.result
        return None

    def _revalidated(
        self, key: tuple[str | None, ...], property: str, category: str
    ) -> PriorResult | None:
        """The cached prior of ``key`` if the server's priorUpdated says it is still current.

        None when there is no entry, when it cannot be checked cheaply, or when it changed.
        """
        with self._lock:
            entry = self._cache.get(key)
        if entry is None or not entry.cheap_check:
            return None
        started = self._clock()
        if self.prior_updated(property, category) != entry.result.updated:
            return None
        with self._lock:
            if self._cache.get(key) is entry:
                entry.checked = max(entry.checked, started)
        return entry.result

    def _fetch_prior(
        self, key: tuple[str | None, ...], category: str, property: str, element: str | None
    ) -> PriorResult:
        """Fetch a prior and cache it, with the cheap check when its own category covers it."""
        started = self._clock()
        data = self.query(
            PRIOR_QUERY, {"category": category, "property": property, "element": element}
        )
        result = PriorResult.from_json(data["prior"])
        cheap = (
            not result.no_data
            and result.based_on is None
            and result.updated is not None
            and result.instance_count >= MIN_SELF_CONTAINED_INSTANCES
        )
        return self._store(key, result, cheap, started)

    def _store(
        self,
        key: tuple[str | None, ...],
        result: PriorResult,
        cheap_check: bool,
        started: float,
    ) -> PriorResult:
        """Cache ``result`` as current since ``started`` (before its request) and return it."""
        entry = _Entry(result, started, cheap_check)
        with self._lock:
            self._cache[key] = entry
        return result
