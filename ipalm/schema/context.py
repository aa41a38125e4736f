"""The per-request context: the store, the settings, the user, and the request's DataLoaders."""

from __future__ import annotations

import asyncio
import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, TypeVar

from starlette.requests import Request
from starlette.responses import Response
from strawberry.dataloader import DataLoader

from ipalm.benchmark.cache import BoardCache
from ipalm.graph.model import (
    CategoryRecord,
    GraspProposalRecord,
    MaterialRecord,
    MeasurementRecord,
    ObjectInstanceRecord,
    PropertyDef,
    SetupRecord,
    UserRecord,
)
from ipalm.graph.store import GraphStore
from ipalm.graph.storecalls import store_call
from ipalm.priors.cache import PriorCache
from ipalm.schema.cost import ANONYMOUS, SampleMeter
from ipalm.schema.errors import Forbidden, Unauthenticated
from ipalm.schema.settings import Settings

K = TypeVar("K")
V = TypeVar("V")


def batch_loader(store: GraphStore, read: Callable[[Sequence[K]], list[V]]) -> DataLoader[K, V]:
    """A DataLoader whose batches go to one batched read of ``store``."""

    async def load(keys: list[K]) -> list[V]:
        return await store_call(store, read, keys)

    return DataLoader(load_fn=load)


def public_base(request: Request, settings: Settings) -> str:
    """The base of the service's absolute URLs: the configured public URL, else the scheme and
    address of the socket the request came in on ("" when there is none: relative URLs)."""
    if settings.public_url:
        return settings.public_url.rstrip("/")
    server = request.scope.get("server")
    if not server:
        return ""
    host, port = str(server[0]), server[1]
    if ":" in host:
        host = f"[{host}]"
    scheme = request.url.scheme
    default = {"http": 80, "https": 443}.get(scheme)
    return f"{scheme}://{host}" if port in (None, default) else f"{scheme}://{host}:{port}"


@dataclass
class Loaders:
    """One request's DataLoaders: each key is read at most once, each batch in one round trip."""

    measurements: DataLoader[str, MeasurementRecord | None]
    objects: DataLoader[str, ObjectInstanceRecord | None]
    setups: DataLoader[str, SetupRecord | None]
    users: DataLoader[str, UserRecord | None]
    grasp_proposals: DataLoader[str, GraspProposalRecord | None]

    @classmethod
    def for_store(cls, store: GraphStore, series: bool = True) -> Loaders:
        """Fresh loaders over ``store`` (measurements without their series' samples unless
        ``series``)."""
        return cls(
            measurements=batch_loader(
                store, functools.partial(store.get_measurements, series=series)
            ),
            objects=batch_loader(store, store.get_object_instances),
            setups=batch_loader(store, store.get_setups),
            users=batch_loader(store, store.get_users),
            grasp_proposals=batch_loader(store, store.get_grasp_proposals),
        )


@dataclass
class Context:
    """What every resolver can reach through ``info.context``."""

    request: Request
    response: Response
    store: GraphStore
    settings: Settings
    user: UserRecord | None
    token_hash: str | None
    loaders: Loaders
    priors: PriorCache
    cache: dict[str, Any] = field(default_factory=dict)
    #: The series samples this request has returned, against its budget.
    samples: SampleMeter = field(default_factory=lambda: SampleMeter(ANONYMOUS.samples))
    #: The leaderboards' cache (None: every leaderboard is read from the store).
    boards: BoardCache | None = None
    #: Whether the request selects any series (``SensorOutput.values``): only then do its
    #: reads of measurements fetch the samples.
    series: bool = True

    def require_user(self) -> UserRecord:
        """The signed-in user; UNAUTHENTICATED if the request has no valid token."""
        if self.user is None:
            raise Unauthenticated("this needs a valid token: send 'Authorization: Bearer <token>'")
        return self.user

    def require_admin(self) -> UserRecord:
        """The signed-in user, who must be an administrator (FORBIDDEN otherwise)."""
        user = self.require_user()
        if not user.is_admin:
            raise Forbidden("only an administrator may do this")
        return user

    def may_change(self, owner: str | None) -> bool:
        """Whether the signed-in user may change data owned by ``owner``."""
        user = self.user
        return user is not None and (user.is_admin or owner == user.username)

    def file_url(self, sha256: str) -> str:
        """The absolute URL of a stored file (never built from the request's ``Host``)."""
        return f"{public_base(self.request, self.settings)}/files/{sha256}"

    async def _once(self, key: str, read: Callable[[], Any]) -> Any:
        """The result of ``read`` (run once per request, however many resolvers ask)."""
        task = self.cache.get(key)
        if task is None:
            task = self.cache[key] = asyncio.ensure_future(store_call(self.store, read))
        return await task

    async def categories(self) -> dict[str, CategoryRecord]:
        """Every category by name, read once per request."""
        found: dict[str, CategoryRecord] = await self._once(
            "categories", lambda: {c.name: c for c in self.store.categories()}
        )
        return found

    async def materials(self) -> dict[str, MaterialRecord]:
        """Every material by name, read once per request."""
        found: dict[str, MaterialRecord] = await self._once(
            "materials", lambda: {m.name: m for m in self.store.materials()}
        )
        return found

    async def properties(self) -> dict[str, PropertyDef]:
        """Every property definition by name, read once per request."""
        found: dict[str, PropertyDef] = await self._once(
            "properties", lambda: dict(self.store.vocabulary().properties)
        )
        return found
