"""A cache of computed priors, kept while the evidence behind them is unchanged.

Fitting a prior takes a query of its category's statistics and a grid fit (about 1 ms for a
hundred instances, more for thousands); asking whether anything changed takes one tiny query of
the store's ``priors_version`` counter, which every write that changes what priors are computed
from increments. Entries are kept per (lookup, arguments) and dropped when the counter moves.

To spare even that query on every request, the counter is re-read at most every
``version_ttl`` seconds (default 0.2 s), and at once whenever this process has committed a write
through the store (``GraphStore.local_writes``): a client always reads its own writes, and
writes made through other processes show within ``version_ttl``.
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict
from collections.abc import Callable, Hashable
from typing import TypeVar

from ipalm.graph.store import GraphStore

T = TypeVar("T")

#: Seconds a read of the store's counter is trusted (writes of this process never wait for it).
VERSION_TTL = 0.2
MAX_ENTRIES = 4096


class PriorCache:
    """Computed priors of one store, keyed by the lookup and its arguments. Thread-safe."""

    def __init__(
        self,
        store: GraphStore,
        version_ttl: float = VERSION_TTL,
        max_entries: int = MAX_ENTRIES,
        clock: Callable[[], float] = time.monotonic,
        version: Callable[[], int] | None = None,
    ) -> None:
        self.store = store
        #: The store's counter this cache is keyed on (default: ``priors_version``).
        self._version = version if version is not None else store.priors_version
        self.version_ttl = version_ttl
        self.max_entries = max_entries
        self._clock = clock
        self._lock = threading.Lock()
        self._entries: OrderedDict[Hashable, tuple[tuple[int, int], object]] = OrderedDict()
        self._token: tuple[int, int] | None = None
        self._checked = float("-inf")
        self.hits = 0
        self.misses = 0

    def token(self) -> tuple[int, int]:
        """The current (store counter, local writes) pair, re-read when stale."""
        local = self.store.local_writes
        now = self._clock()
        with self._lock:
            token = self._token
            if token is not None and token[1] == local and now - self._checked < self.version_ttl:
                return token
        fresh = (self._version(), local)
        with self._lock:
            self._token, self._checked = fresh, now
        return fresh

    def known_token(self) -> tuple[int, int] | None:
        """The current token if it is known without asking the store (the counter was read
        less than ``version_ttl`` ago and this process wrote nothing since), else None. Never
        blocks on I/O: safe on an event loop."""
        local = self.store.local_writes
        now = self._clock()
        with self._lock:
            token = self._token
            if token is None or token[1] != local or now - self._checked >= self.version_ttl:
                return None
            return token

    def peek(self, key: Hashable) -> object | None:
        """The entry of ``key`` if it is known to be current without asking the store (see
        ``known_token``), else None. Never blocks on I/O: safe on an event loop."""
        token = self.known_token()
        if token is None:
            return None
        with self._lock:
            entry = self._entries.get(key)
            if entry is None or entry[0] != token:
                return None
            self._entries.move_to_end(key)
            self.hits += 1
            return entry[1]

    def get(self, key: Hashable, compute: Callable[[], T]) -> T:
        """The cached value of ``key``, or ``compute()`` (cached when nothing changed meanwhile).

        Errors raised by ``compute`` are not cached.
        """
        token = self.token()
        with self._lock:
            entry = self._entries.get(key)
            if entry is not None and entry[0] == token:
                self._entries.move_to_end(key)
                self.hits += 1
                return entry[1]  # type: ignore[return-value]
            self.misses += 1
        value = compute()
        with self._lock:
            self._entries[key] = (token, value)
            self._entries.move_to_end(key)
            while len(self._entries) > self.max_entries:
                self._entries.popitem(last=False)
        return value

    def clear(self) -> None:
        """Forget every entry."""
        with self._lock:
            self._entries.clear()
            self._token = None
