"""The Neo4j backend's connection: the driver, read and write transactions retried over
brief outages, the schema's constraints and indexes, and the inspection of what is stored."""

from __future__ import annotations

import contextlib
import functools
import logging
import random
import re
import threading
import time
from abc import abstractmethod
from collections.abc import Callable, Mapping, Sequence
from datetime import datetime
from functools import partial
from typing import Any, TypeVar
from urllib.parse import parse_qs, unquote, urlsplit

import neo4j
from neo4j import GraphDatabase, ManagedTransaction
from neo4j.exceptions import (
    DriverError,
    Neo4jError,
    ServiceUnavailable,
    SessionExpired,
)

from ipalm.graph.errors import StoreUnavailable
from ipalm.graph.evidence import EvidenceDelta
from ipalm.graph.files import FileStore
from ipalm.graph.grippers import builtin_grippers
from ipalm.graph.model import (
    UserRecord,
    builtin_properties,
)
from ipalm.graph.neo4j.rows import Evidence
from ipalm.graph.normalize import canonical_json
from ipalm.graph.paging import decode_cursor
from ipalm.graph.store import GraphStore, PlannedUpload
from ipalm.graph.timestamps import format_time, utc_now
from ipalm.graph.validation import name_key

# The driver logs a failed connection at ERROR and has no handler of its own, so without one
# Python's last-resort handler would print it beside the StoreUnavailable that reports it.
# Handlers an application configures (uvicorn's, a test's) still receive its records.
logging.getLogger("neo4j").addHandler(logging.NullHandler())

T = TypeVar("T")


#: Seconds before the first retry of a failed auto-commit read, doubled for each next one (with
#: 20 % jitter), as the driver does for managed transactions.
FIRST_RETRY_DELAY = 1.0


#: Version 2 added the priors' statistics (PriorEvidence, LabelEvidence, ReferenceTable);
#: version 3 the benchmark (BenchmarkTask, Submission, Score; constraints only); version 4 its
#: counter (BenchmarkVersion, the token of the leaderboards' cache; a constraint only); version
#: 5 makes an upload id unique per owner (Measurement.owner_id, filled in from UPLOADED);
#: version 6 usernames and emails unique case-insensitively (User.username_key, .email_key,
#: filled in for the oldest of any case-variants) and the shared attempt counters (Attempts);
#: version 7 their expiry (Attempts.expires, indexed; counters stored before expire at once).
SCHEMA_VERSION = 7


#: Stores older than this have measurements without statistics: setup rebuilds them.
PRIORS_SCHEMA_VERSION = 2


UNIQUE = [
    ("User", "id"),
    ("User", "username"),
    ("User", "email"),
    ("ObjectInstance", "id"),
    ("ObjectInstance", "identity_key"),
    ("Dataset", "name"),
    ("Category", "name"),
    ("Material", "name"),
    ("Property", "name"),
    ("LabelAlias", "key"),
    ("Setup", "id"),
    ("Setup", "key"),
    ("SetupElement", "id"),
    ("SetupElement", "key"),
    ("Algorithm", "id"),
    ("Algorithm", "key"),
    ("Measurement", "id"),
    ("SensorOutput", "id"),
    ("Estimate", "id"),
    ("File", "sha256"),
    ("PriorEvidence", "key"),
    ("LabelEvidence", "key"),
    ("ReferenceTable", "name"),
    ("PriorsVersion", "id"),
    ("GraspProposal", "id"),
    ("Gripper", "name"),
    ("BenchmarkTask", "id"),
    ("BenchmarkTask", "name"),
    ("Submission", "id"),
    ("Submission", "key"),
    ("Score", "submission_id"),
    ("BenchmarkVersion", "id"),
    ("ApiToken", "token_hash"),
    ("User", "username_key"),
    ("User", "email_key"),
    ("Attempts", "key"),
    ("SchemaVersion", "version"),
    ("ContentVersion", "shard"),
]


INDEXES = [
    ("Measurement", "created"),
    ("SetupElement", "name"),
    ("ObjectInstance", "dataset"),
    ("PriorEvidence", "object_id"),
    ("PriorEvidence", "property"),
    ("LabelEvidence", "object_id"),
    ("LabelEvidence", "property"),
    ("Submission", "task"),
    ("Attempts", "expires"),
]


COUNTED = {
    "users": "User",
    "objectInstances": "ObjectInstance",
    "datasets": "Dataset",
    "categories": "Category",
    "materials": "Material",
    "properties": "Property",
    "setups": "Setup",
    "setupElements": "SetupElement",
    "measurements": "Measurement",
    "sensorOutputs": "SensorOutput",
    "estimates": "Estimate",
    "grasps": "Grasp",
    "files": "File",
    "algorithms": "Algorithm",
    "graspProposals": "GraspProposal",
    "continuousEvidence": "PriorEvidence",
    "labelEvidence": "LabelEvidence",
    "referenceTables": "ReferenceTable",
    "benchmarkTasks": "BenchmarkTask",
    "submissions": "Submission",
    "grippers": "Gripper",
}


def parse_url(url: str) -> tuple[str, tuple[str, str] | None, str]:
    """A store URL as (driver URI without credentials, (user, password) or None, database)."""
    parts = urlsplit(url)
    auth = None
    if parts.username is not None:
        auth = (unquote(parts.username), unquote(parts.password or ""))
    host = parts.hostname or "127.0.0.1"
    port = f":{parts.port}" if parts.port else ""
    database = parse_qs(parts.query).get("database", ["neo4j"])[0]
    return f"{parts.scheme}://{host}{port}", auth, database


#: One more change to what priors are computed from: ``priors_version`` counts them. A node
#: created per change rather than one counter node incremented: that node's write lock, held
#: until the commit, serialized every upload and took part in deadlocks with the locks that
#: committing uploads take on the shared nodes they link to (their user, setup, elements).
BUMP_PRIORS_VERSION = "CREATE (:PriorsChange)"

#: ``content_version`` is the sum of the ContentVersion nodes' counters, one of which every
#: write transaction increments as its last statement. Spread over shards, two transactions
#: rarely wait for the same node; and since nothing is locked after it, the wait cannot take
#: part in a deadlock (a transaction holding a shard only commits).
CONTENT_VERSION_SHARDS = 64
BUMP_CONTENT_VERSION = (
    "MERGE (v:ContentVersion {shard: $shard}) ON CREATE SET v.n = 0 SET v.n = v.n + 1"
)


_PARAMETER = re.compile(r"\$([A-Za-z_][A-Za-z0-9_]*)")


@functools.lru_cache(maxsize=1024)
def packed(query: str, containers: frozenset[str]) -> tuple[str, frozenset[str]]:
    """``query`` with each parameter ``$name`` of ``containers`` read from one map parameter
    (``$p.name``), and every name it reads.

    Neo4j caches a plan per statement text and per the types of its parameters, and the type
    of a list includes a bucket of its length (empty, one, a few, tens, ...): an upload with
    one estimate more, a batch of another size or a page's loader with more ids was planned
    again, 0.1-1.2 s each for the upload's statements, though the text was the same. A map's
    type does not depend on what it holds, so lists and maps sent inside ``$p`` give one plan,
    made once (at start, by ``warm_up``) and reused for every document. Scalars stay
    parameters of their own: their types do not vary, and an index seek on ``n.id = $id``
    needs the planner to know the value's type (``n.id = $p.id`` was planned as an index
    scan on a store with data).
    """
    names = frozenset(_PARAMETER.findall(query))

    def name(match: re.Match[str]) -> str:
        return f"$p.{match.group(1)}" if match.group(1) in containers else match.group(0)

    return _PARAMETER.sub(name, query), names


def statement(
    query: str, params: Mapping[str, Any], scalars: bool = False
) -> tuple[str, dict[str, Any]]:
    """The text and parameters to send for ``query`` with ``params``: its lists and maps
    inside the map ``p`` (``packed``), and its scalars too when ``scalars`` (a write's
    statements, whose plans must not depend on a string's length; their lookups by id were
    checked to seek with ``$p.x``), else as they are; ValueError naming the parameters the
    text reads that ``params`` lacks (in a map they would silently be null)."""
    containers = frozenset(
        k for k, v in params.items() if scalars or isinstance(v, (list, tuple, dict))
    )
    text, names = packed(query, containers)
    missing = names.difference(params)
    if missing:
        raise ValueError(f"missing query parameters {sorted(missing)} for: {query[:80]}")
    sent = {k: v for k, v in params.items() if k not in containers}
    if "p" in sent:
        raise ValueError(f"a query parameter may not be named 'p' (the map of lists): {query[:80]}")
    sent["p"] = {k: params[k] for k in containers}
    return text, sent


def pipelined_begin(session: neo4j.Session) -> contextlib.AbstractContextManager[Any]:
    """Within it, a managed transaction's BEGIN is sent with its first statement rather than
    alone: one network round trip less per transaction, as the driver's own ``execute_query``
    does (its switch, a private attribute of the session; without it, BEGIN goes alone). The
    driver's retries and errors are the same: a BEGIN refused fails the first statement."""
    switch = getattr(session, "_pipelined_begin", None)
    if isinstance(switch, contextlib.AbstractContextManager):
        return switch
    return contextlib.nullcontext()


class Neo4jConnection(GraphStore):
    """The Neo4j database: the driver, retried transactions, the schema and inspection."""

    backend = "neo4j"

    def __init__(self, url: str, files: FileStore, max_retry_time: float = 10.0) -> None:
        super().__init__(files)
        uri, auth, self.database = parse_url(url)
        self.uri = uri
        self._opened_with = url  # with its credentials, for ``reopen``
        self._max_retry_time = max_retry_time
        self._driver = GraphDatabase.driver(
            uri,
            auth=auth,
            max_transaction_retry_time=max_retry_time,
            # The driver's default; a pooled connection's reset can wait on a busy server.
            connection_acquisition_timeout=60.0,
            connection_timeout=5.0,
            notifications_min_severity="OFF",
        )
        self._down = False
        """Whether the last transaction found the server unreachable (``_check_if_down``)."""
        # Facts never deleted once committed, cached to spare queries on hot writes.
        self._known_setups: dict[str, str] = {}
        self._known_algorithms: dict[str, str] = {}
        self._known_elements: dict[str, frozenset[str]] = {}
        #: The transaction whose content version ``_run_last`` bumped, per thread.
        self._counted = threading.local()

    def _run(self, tx: ManagedTransaction, query: str, **params: Any) -> list[neo4j.Record]:
        self.round_trips += 1
        writing = getattr(self._counted, "writing", False)
        return list(tx.run(*statement(query, params, scalars=writing)))

    def _run_last(self, tx: ManagedTransaction, query: str, **params: Any) -> list[neo4j.Record]:
        """Run a write transaction's last statement with the content version's bump appended
        (one round trip instead of two; ``_write`` then sends no bump of its own). The
        statement's rows are aggregated away: it must return nothing."""
        rows = self._run(
            tx,
            query + " WITH count(*) AS done " + BUMP_CONTENT_VERSION,
            **params,
            shard=random.randrange(CONTENT_VERSION_SHARDS),
        )
        self._counted.tx = tx
        return rows

    def _check_if_down(self) -> None:
        """Fail fast while the server is known to be down.

        The driver retries a transaction on an unreachable server for ``max_retry_time``
        (10 s), which rides out a brief restart but would make every request of an outage
        wait that long. Once a transaction has failed so, each later one first pings the
        server (a refused connection answers in about a millisecond) and fails at once if it
        is still down; the first ping that succeeds ends the outage.
        """
        if self._down:
            self.ping()
            self._down = False

    def _unavailable(self, exc: Exception) -> StoreUnavailable:
        self._down = True
        return StoreUnavailable(f"Neo4j at {self.uri} does not answer: {exc}")

    def _session(self, mode: str) -> neo4j.Session:
        # Every result is read whole: fetching it in one PULL spares a round trip per 1000 rows.
        return self._driver.session(database=self.database, default_access_mode=mode, fetch_size=-1)

    def _read(self, work: Callable[[ManagedTransaction], T]) -> T:
        """Run ``work`` in a managed read transaction (for reads of several queries)."""
        self._check_if_down()
        try:
            with self._session(neo4j.READ_ACCESS) as session, pipelined_begin(session):
                return session.execute_read(work)
        except (ServiceUnavailable, SessionExpired, OSError) as exc:
            raise self._unavailable(exc) from exc

    def _write(self, work: Callable[[ManagedTransaction], T], counted: bool = True) -> T:
        """Run ``work`` in a managed write transaction that also bumps ``content_version``
        (``counted=False``: a schema statement, which Neo4j runs in a transaction of its own)."""
        self._check_if_down()

        def work_counted(tx: ManagedTransaction) -> T:
            self._counted.tx = None  # a retried transaction starts afresh
            result = work(tx)
            if self._counted.tx is not tx:
                shard = random.randrange(CONTENT_VERSION_SHARDS)
                bump = {"shard": shard}
                tx.run(*statement(BUMP_CONTENT_VERSION, bump, scalars=True)).consume()
            self._counted.tx = None
            return result

        self._counted.writing = True
        try:
            with self._session(neo4j.WRITE_ACCESS) as session, pipelined_begin(session):
                result = session.execute_write(work_counted if counted else work)
        except (ServiceUnavailable, SessionExpired, OSError) as exc:
            raise self._unavailable(exc) from exc
        finally:
            self._counted.writing = False
        self.local_writes += 1
        return result

    def _query(self, query: str, **params: Any) -> list[neo4j.Record]:
        """The rows of one read query, in an auto-commit transaction.

        One network round trip, where a managed transaction takes three (BEGIN, the query,
        COMMIT). The driver retries only managed transactions, so errors it would retry
        (transient ones, an unreachable server) are retried here in the same way, for up to
        ``max_retry_time``.
        """
        self._check_if_down()
        delay = FIRST_RETRY_DELAY
        started: float | None = None
        while True:
            try:
                with self._session(neo4j.READ_ACCESS) as session:
                    self.round_trips += 1
                    return list(session.run(*statement(query, params)))
            except (DriverError, Neo4jError) as exc:
                now = time.monotonic()
                started = now if started is None else started
                if not exc.is_retryable() or now - started > self._max_retry_time:
                    if isinstance(exc, (ServiceUnavailable, SessionExpired)):
                        raise self._unavailable(exc) from exc
                    raise
            except OSError as exc:
                raise self._unavailable(exc) from exc
            time.sleep(delay * random.uniform(0.8, 1.2))
            delay *= 2

    def close(self) -> None:
        """Close the driver and its connections."""
        self._driver.close()

    def ping(self) -> None:
        """Raise StoreUnavailable unless Neo4j answers."""
        try:
            self._driver.verify_connectivity()
        except (Neo4jError, ServiceUnavailable, SessionExpired, OSError) as exc:
            raise StoreUnavailable(f"Neo4j at {self.uri} does not answer: {exc}") from exc

    def check_reachable(self) -> None:
        """Raise StoreUnavailable unless Neo4j answers (``ping``: a refused connection fails
        in milliseconds, a host that does not answer after the driver's 5 s connection
        timeout)."""
        self.ping()

    @property
    def url(self) -> str:
        """The URL ``open_store`` takes to open this same store (credentials left out)."""
        return self.uri

    def reopen(self) -> GraphStore:
        """The same server and database with a driver of the new object's own."""
        return type(self)(
            self._opened_with,
            FileStore(self.files.root, self.files.max_bytes),
            self._max_retry_time,
        )

    def setup(self) -> None:
        """Create the constraints and indexes (idempotent) and load the built-in properties."""

        statements = [
            f"CREATE CONSTRAINT {label.lower()}_{prop}_unique IF NOT EXISTS"
            f" FOR (n:{label}) REQUIRE n.{prop} IS UNIQUE"
            for label, prop in UNIQUE
        ] + [
            f"CREATE INDEX {label.lower()}_{prop} IF NOT EXISTS FOR (n:{label}) ON (n.{prop})"
            for label, prop in INDEXES
        ]
        # Before version 5 an upload id was unique across users.
        statements.insert(0, "DROP CONSTRAINT measurement_upload_id_unique IF EXISTS")
        statements += [
            "CREATE CONSTRAINT measurement_owner_upload_unique IF NOT EXISTS"
            " FOR (n:Measurement) REQUIRE (n.owner_id, n.upload_id) IS UNIQUE"
        ]
        for statement in statements:
            self._write(partial(self._run, query=statement), counted=False)
        self._write(
            partial(
                self._run,
                query="MATCH (u:User)-[:UPLOADED]->(m:Measurement) WHERE m.owner_id IS NULL"
                " SET m.owner_id = u.id",
            )
        )
        self._fill_account_keys()
        self._write(
            partial(
                self._run,
                query="MATCH (a:Attempts) WHERE a.expires IS NULL SET a.expires = a.last",
            )
        )
        self._query("CALL db.awaitIndexes(60)")
        upgrade = bool(
            self._query(
                "MATCH (v:SchemaVersion) WITH max(v.version) AS v"
                " WHERE v < $version AND EXISTS { MATCH (:Measurement) } RETURN v",
                version=PRIORS_SCHEMA_VERSION,
            )
        )
        props = [
            {"name": p.name, "definition": canonical_json(p.to_json())}
            for p in builtin_properties()
        ]
        self._write(
            lambda tx: self._run(
                tx,
                "UNWIND $props AS p MERGE (n:Property {name: p.name})"
                " ON CREATE SET n.definition = p.definition"
                " WITH count(*) AS c MERGE (v:SchemaVersion {version: $version})"
                " ON CREATE SET v.applied = $now",
                props=props,
                version=SCHEMA_VERSION,
                now=format_time(utc_now()),
            )
        )
        now = format_time(utc_now())
        self._write(
            lambda tx: self._run(
                tx,
                "UNWIND $grippers AS g MERGE (n:Gripper {name: g.name})"
                " ON CREATE SET n.spec = g.spec, n.builtin = true, n.created = $now,"
                " n.updated = $now",
                grippers=[
                    {"name": g.name, "spec": canonical_json(g.to_json())}
                    for g in builtin_grippers()
                ],
                now=now,
            )
        )
        self._vocabulary = None
        if upgrade:
            # Measurements written before version 2 had no statistics: compute them now.
            self.rebuild_priors()

    def _fill_account_keys(self) -> None:
        """Give users stored before version 6 their username and email keys: the oldest of
        each group of case-variants gets the key, the later ones keep none (they still sign
        in by their exact name; no new variant can be registered)."""

        def work(tx: ManagedTransaction) -> None:
            rows = self._run(
                tx,
                "MATCH (u:User) RETURN u.id AS id, u.username AS username, u.email AS email,"
                " u.username_key AS uk, u.email_key AS ek ORDER BY u.created, u.id",
            )
            if all(r["uk"] is not None and r["ek"] is not None for r in rows):
                return
            taken = {("u", r["uk"]) for r in rows} | {("e", r["ek"]) for r in rows}
            updates = []
            for r in rows:
                keys: dict[str, str] = {}
                for kind, field, have in (("u", "username", r["uk"]), ("e", "email", r["ek"])):
                    key = name_key(r[field])
                    if have is None and (kind, key) not in taken:
                        taken.add((kind, key))
                        keys[f"{field}_key"] = key
                if keys:
                    updates.append({"id": r["id"], "props": keys})
            self._run(
                tx,
                "UNWIND $updates AS x MATCH (u:User {id: x.id}) SET u += x.props",
                updates=updates,
            )

        self._write(work)

    def content_version(self) -> int:
        """The counter of committed write transactions (``GraphStore.content_version``)."""
        rows = self._query("MATCH (v:ContentVersion) RETURN coalesce(sum(v.n), 0) AS n")
        return int(rows[0]["n"])

    def counts(self) -> dict[str, int]:
        """How many nodes of each kind are stored (from the count store, in one query)."""
        columns = [f"COUNT {{ (:{label}) }} AS {name}" for name, label in COUNTED.items()]
        columns.append("COUNT { ()-[:SAME_AS]->() } AS sameObjectLinks")
        (row,) = self._query("RETURN " + ", ".join(columns))
        return {name: int(row[name]) for name in (*COUNTED, "sameObjectLinks")}

    def content(self) -> list[str]:
        """Every node and relationship as canonical JSON, sorted, independent of internal ids."""

        def work(tx: ManagedTransaction) -> list[str]:
            nodes = {
                r["eid"]: canonical_json([sorted(r["labels"]), r["props"]])
                for r in self._run(
                    tx,
                    # The attempt counters and the write counter are bookkeeping, not
                    # content (as in SQLite).
                    "MATCH (n) WHERE NOT n:Attempts AND NOT n:ContentVersion"
                    " RETURN elementId(n) AS eid,"
                    " labels(n) AS labels, properties(n) AS props",
                )
            }
            lines = [f"node {line}" for line in nodes.values()]
            for r in self._run(
                tx,
                "MATCH (a)-[r]->(b) RETURN type(r) AS t, elementId(a) AS a,"
                " elementId(b) AS b, properties(r) AS props",
            ):
                lines.append(
                    "rel " + canonical_json([r["t"], nodes[r["a"]], nodes[r["b"]], r["props"]])
                )
            return sorted(lines)

        return self._read(work)

    def drop_everything(self, *, keep_query_plans: bool = False) -> None:
        """Delete every node and relationship (for tests and benchmarks on a scratch database).

        The server's cached query plans are cleared too, since plans made for the old data (an
        empty graph, say) would otherwise stay in use; ``keep_query_plans`` keeps them, for a
        caller that puts back data like the old (a test suite restoring the same snapshot).
        """
        self._drop(clear_query_plans=not keep_query_plans)
        self._known_setups.clear()
        self._known_algorithms.clear()
        self._known_elements.clear()
        self._vocabulary = None

    def _drop(self, clear_query_plans: bool) -> None:
        with self._driver.session(database=self.database) as session:
            # Relationships first, in batches: a node with 100,000 relationships (the setup of a
            # big bench) would not fit one transaction's memory pool.
            session.run(
                "MATCH ()-[r]->() CALL (r) { DELETE r } IN TRANSACTIONS OF 5000 ROWS"
            ).consume()
            # The content version stays and moves on: a cache of answers read before the drop
            # must not meet the same version number again.
            session.run(
                "MATCH (n) WHERE NOT n:ContentVersion"
                " CALL (n) { DETACH DELETE n } IN TRANSACTIONS OF 2000 ROWS"
            ).consume()
            session.run(*statement(BUMP_CONTENT_VERSION, {"shard": 0}, scalars=True)).consume()
            if clear_query_plans:
                session.run("CALL db.clearQueryCaches()").consume()

    def _bump_priors_version(self, tx: ManagedTransaction) -> None:
        """Inside ``tx``: the evidence of the priors changed (no lock taken)."""
        self._run(tx, BUMP_PRIORS_VERSION)

    @staticmethod
    def _keyset(
        match: str,
        alias: str,
        clauses: list[str],
        params: dict[str, Any],
        first: int,
        after: str | None,
        descending: bool = False,
        indexed: bool = False,
    ) -> tuple[str, dict[str, Any]]:
        """The start of one query of a page ordered by (created, id), and its parameters.

        It binds ``total`` (how many ``alias`` nodes match), ``page`` (the page's nodes, in
        order) and ``more`` (whether more follow); ``PAGE_RETURN`` ends it. ``indexed``: the
        nodes have an index on ``created``, and every one a ``created``.
        """
        params = {**params, "lim": first + 1, "first": first}
        page_clauses = list(clauses)
        if indexed and after is None:
            # Always true, but without a predicate on created the planner sorts every match
            # rather than walk the index in order.
            page_clauses.append(f"{alias}.created IS NOT NULL")
        if after is not None:
            created, item_id = decode_cursor(after)
            op = "<" if descending else ">"
            # The range on created alone lets the planner seek the index on it.
            page_clauses.append(
                f"{alias}.created {op}= $c_created AND ({alias}.created {op} $c_created"
                f" OR {alias}.id {op} $c_id)"
            )
            params.update(c_created=created, c_id=item_id)
        where_all = (" WHERE " + " AND ".join(clauses)) if clauses else ""
        where_page = (" WHERE " + " AND ".join(page_clauses)) if page_clauses else ""
        direction = "DESC" if descending else "ASC"
        query = (
            f"CALL () {{ {match}{where_all} RETURN count({alias}) AS total }}"
            f" CALL () {{ {match}{where_page} WITH {alias}"
            f" ORDER BY {alias}.created {direction}, {alias}.id {direction} LIMIT $lim"
            f" RETURN collect({alias}) AS found }}"
            " WITH total, found[..$first] AS page, size(found) > $first AS more"
        )
        return query, params

    # -- what one concern provides the others (implemented in the module named) ----------

    @abstractmethod
    def _objects_for(
        self,
        tx: ManagedTransaction,
        todo: Sequence[tuple[int, PlannedUpload, str]],
        owner: UserRecord,
        now: str,
        rows: list[Mapping[str, Any]] | None = None,
    ) -> tuple[dict[int, str], dict[int, list[str]], dict[int, str | None]]:
        """Find or create the objects of ``todo``; ``rows`` are the stored ones, if looked up
        (``objects``): each upload's object id, its warnings and its object's owner."""

    @abstractmethod
    def _apply_evidence(self, tx: ManagedTransaction, delta: EvidenceDelta, now: datetime) -> None:
        """Update the statistics nodes a delta touches, inside ``tx`` (``statistics``)."""

    @abstractmethod
    def _locked(self, row: Mapping[str, Any]) -> Evidence:
        """The statistics read by ``LOCK_EVIDENCE``, by key (``statistics``)."""

    @abstractmethod
    def _update_evidence(
        self,
        tx: ManagedTransaction,
        delta: EvidenceDelta,
        stored: Evidence,
        now: datetime,
        last: bool = False,
    ) -> None:
        """Apply ``delta`` to the ``stored`` statistics it touches (locked and read by
        ``LOCK_EVIDENCE``), write the changed ones and bump the priors' version; ``last``: as
        the transaction's last statement, with the content version's bump (``statistics``)."""

    @abstractmethod
    def _algorithm_ids(
        self,
        tx: ManagedTransaction,
        wanted: Mapping[str, tuple[str, str | None]],
        pending: dict[str, str],
    ) -> dict[str, str]:
        """The ids of the Algorithm nodes of ``wanted`` (key to (repository, version)), merged
        inside ``tx`` where not known yet and added to ``pending`` (``measurements``)."""
