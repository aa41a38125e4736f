"""The SQLite backend's connection: one file, per-thread connections, write transactions
serialised across processes, the schema's migrations, and the inspection of what is stored."""

from __future__ import annotations

import contextlib
import os
import sqlite3
import threading
from abc import abstractmethod
from collections.abc import Iterator, Mapping, Sequence
from datetime import datetime
from importlib import resources
from pathlib import Path
from typing import Any

from ipalm.graph.errors import FieldError
from ipalm.graph.evidence import EvidenceDelta
from ipalm.graph.model import FileRecord, ObjectInstanceRecord, SetupRecord, UserRecord
from ipalm.graph.normalize import ObjectSpec
from ipalm.graph.paging import decode_cursor, encode_cursor

try:
    import fcntl

    _HAS_FLOCK = True
except ImportError:  # Windows: writers of different processes meet in SQLite's busy handler
    _HAS_FLOCK = False

from ipalm.graph.errors import StoreUnavailable
from ipalm.graph.files import FileStore
from ipalm.graph.grippers import builtin_grippers
from ipalm.graph.model import builtin_properties
from ipalm.graph.normalize import canonical_json
from ipalm.graph.store import GraphStore
from ipalm.graph.timestamps import format_time, utc_now

CONTENT_TABLES = (
    "users",
    "api_tokens",
    "properties",
    "datasets",
    "categories",
    "category_is_a",
    "materials",
    "label_aliases",
    "files",
    "object_instances",
    "same_object",
    "setup_elements",
    "setups",
    "setup_members",
    "algorithms",
    "measurements",
    "poses",
    "grasps",
    "sensor_outputs",
    "estimates",
    "estimate_elements",
    "estimate_probabilities",
    "prior_continuous",
    "prior_labels",
    "reference_tables",
    "grasp_proposals",
    "benchmark_tasks",
    "submissions",
    "scores",
    "grippers",
)


COUNTED = {
    "users": "users",
    "objectInstances": "object_instances",
    "datasets": "datasets",
    "categories": "categories",
    "materials": "materials",
    "properties": "properties",
    "setups": "setups",
    "setupElements": "setup_elements",
    "measurements": "measurements",
    "sensorOutputs": "sensor_outputs",
    "estimates": "estimates",
    "grasps": "grasps",
    "files": "files",
    "algorithms": "algorithms",
    "graspProposals": "grasp_proposals",
    "continuousEvidence": "prior_continuous",
    "labelEvidence": "prior_labels",
    "referenceTables": "reference_tables",
    "benchmarkTasks": "benchmark_tasks",
    "submissions": "submissions",
    "grippers": "grippers",
    "sameObjectLinks": "same_object",
}


def sqlite_path(url: str) -> str:
    """The file path of a ``sqlite:///path`` URL (``sqlite:////abs`` for an absolute path)."""
    if not url.startswith("sqlite:///"):
        raise ValueError(f"not a sqlite URL: {url!r} (expected sqlite:///path/to/file.db)")
    path = url.removeprefix("sqlite:///")
    if not path or path == ":memory:":
        raise ValueError("the SQLite store needs a file path, not an in-memory database")
    return path


#: A migration script holding this line runs with foreign keys off (a table rebuild), checked
#: before it commits.
FOREIGN_KEYS_OFF = "-- ipalm: foreign_keys=off"


#: The migration that added the priors' statistics (0003_priors.sql).
PRIORS_VERSION = 3


def migrations() -> list[tuple[int, str]]:
    """The schema's migrations as (version, SQL script), in version order."""
    folder = resources.files("ipalm.graph").joinpath("migrations")
    found = []
    for entry in folder.iterdir():
        if entry.name.endswith(".sql"):
            found.append((int(entry.name.split("_", 1)[0]), entry.read_text("utf-8")))
    return sorted(found)


def sql_statements(script: str) -> Iterator[str]:
    """The statements of a migration script, one by one; ValueError for an unfinished one."""
    buffer = ""
    for line in script.splitlines(keepends=True):
        buffer += line
        if sqlite3.complete_statement(buffer):
            statement = buffer.strip()
            buffer = ""
            if statement.strip(";").strip():
                yield statement
    if buffer.strip() and not all(
        part.strip().startswith("--") or not part.strip() for part in buffer.splitlines()
    ):
        raise ValueError(f"incomplete SQL statement in migration: {buffer[:80]!r}")


class SQLiteConnection(GraphStore):
    """The SQLite file: connections, write transactions, the schema's migrations and inspection."""

    backend = "sqlite"

    inline_calls = True

    def __init__(self, url: str, files: FileStore) -> None:
        super().__init__(files)
        self.path = Path(sqlite_path(url))
        self._local = threading.local()
        self._connections: list[sqlite3.Connection] = []
        self._lock = threading.Lock()
        self._write_lock = threading.Lock()
        # The processes writing this file take turns on an flock of a file next to it (opened
        # at the first write, and again in a forked child: a fork shares the open file).
        self._process_lock_path = self.path.with_name(self.path.name + "-writelock")
        self._process_lock: int | None = None
        self._process_lock_pid = 0
        # Facts that are never deleted once committed, cached to spare queries on hot writes.
        self._known_setups: dict[str, str] = {}
        self._known_elements: dict[str, tuple[str, frozenset[str]]] = {}
        self._known_algorithms: dict[str, str] = {}
        self._known_names: set[tuple[str, str]] = set()

    def _conn(self) -> sqlite3.Connection:
        conn: sqlite3.Connection | None = getattr(self._local, "conn", None)
        if conn is None:
            try:
                self.path.parent.mkdir(parents=True, exist_ok=True)
                conn = sqlite3.connect(
                    self.path, timeout=30, isolation_level=None, check_same_thread=False
                )
                conn.execute("PRAGMA journal_mode=WAL")
                conn.execute("PRAGMA synchronous=NORMAL")
                conn.execute("PRAGMA foreign_keys=ON")
                conn.execute("PRAGMA busy_timeout=30000")
            except (sqlite3.Error, OSError) as exc:
                raise StoreUnavailable(
                    f"cannot open the SQLite store at {self.path}: {exc}"
                ) from exc
            self._local.conn = conn
            with self._lock:
                self._connections.append(conn)
        return conn

    def _q(self, sql: str, params: Sequence[Any] = ()) -> list[sqlite3.Row | tuple[Any, ...]]:
        self.round_trips += 1
        try:
            return self._conn().execute(sql, params).fetchall()
        except sqlite3.OperationalError as exc:
            raise StoreUnavailable(f"the SQLite store failed: {exc}") from exc

    def _many(self, sql: str, rows: Sequence[Sequence[Any]]) -> None:
        if rows:
            self.round_trips += 1
            self._conn().executemany(sql, rows)

    @contextlib.contextmanager
    def _write(self, counted: bool = True) -> Iterator[sqlite3.Connection]:
        """A write transaction that also bumps ``content_version`` (``counted=False``: a
        migration, which may run before that counter's table exists)."""
        conn = self._conn()
        # Threads of this process take turns on a lock before asking SQLite for its write
        # lock: SQLite's busy handler makes a waiting writer sleep in growing steps (up to
        # 100 ms), so under 32 concurrent uploads some waited seconds while others went first.
        # Processes then take turns too (``_process_turn``).
        with self._write_lock, self._process_turn():
            try:
                conn.execute("BEGIN IMMEDIATE")
            except sqlite3.OperationalError as exc:
                raise StoreUnavailable(f"the SQLite store is not writable: {exc}") from exc
            try:
                yield conn
                if counted:
                    conn.execute("UPDATE content_version SET n = n + 1")
            except BaseException:
                conn.execute("ROLLBACK")
                raise
            conn.execute("COMMIT")
            self.local_writes += 1

    @contextlib.contextmanager
    def _process_turn(self) -> Iterator[None]:
        """This process's turn among the processes writing the file (ipalm serve --workers N):
        an exclusive flock of the sidecar file <db>-writelock, taken under ``_write_lock``.
        SQLite's lock stays the truth: a process without the flock (an older ipalm, the sqlite3
        shell) still waits through the busy timeout, and where the sidecar cannot be opened or
        locked (or there is no fcntl) this process does too."""
        if _HAS_FLOCK and self._process_lock_pid != os.getpid():
            try:
                fd: int | None = os.open(self._process_lock_path, os.O_RDWR | os.O_CREAT)
            except OSError:
                fd = None
            self._process_lock, self._process_lock_pid = fd, os.getpid()
        lock = self._process_lock
        if lock is not None:
            try:
                fcntl.flock(lock, fcntl.LOCK_EX)
            except OSError:  # e.g. ENOLCK: no turn-taking, SQLite's lock still holds
                lock = None
        try:
            yield
        finally:
            if lock is not None:
                fcntl.flock(lock, fcntl.LOCK_UN)

    def close(self) -> None:
        """Close every connection this store opened."""
        with self._lock:
            for conn in self._connections:
                conn.close()
            self._connections.clear()
        self._local = threading.local()
        with self._write_lock:
            if self._process_lock is not None and self._process_lock_pid == os.getpid():
                os.close(self._process_lock)
            self._process_lock, self._process_lock_pid = None, 0

    def ping(self) -> None:
        """Raise StoreUnavailable unless the database file answers a query."""
        try:
            self._q("SELECT count(*) FROM schema_version")
        except sqlite3.Error as exc:
            raise StoreUnavailable(f"the SQLite store does not answer: {exc}") from exc

    def schema_version(self) -> int:
        """The highest migration applied (0 for a new file)."""
        self._conn().execute(
            "CREATE TABLE IF NOT EXISTS schema_version (version INTEGER PRIMARY KEY,"
            " applied TEXT NOT NULL)"
        )
        rows = self._q("SELECT coalesce(max(version), 0) FROM schema_version")
        return int(rows[0][0])

    @property
    def url(self) -> str:
        """The URL ``open_store`` takes to open this same store (credentials left out)."""
        return f"sqlite:///{self.path.resolve()}"

    def reopen(self) -> GraphStore:
        """The same file and file store, with connections of the new object's own."""
        return type(self)(self.url, FileStore(self.files.root, self.files.max_bytes))

    def setup(self) -> None:
        """Apply pending migrations in order, each in its own transaction, and load properties."""
        self.schema_version()
        migrated_to_priors = False
        for version, script in migrations():
            # SQLite ignores this pragma inside a transaction: it is set before the migration's.
            keys_off = FOREIGN_KEYS_OFF in script
            if keys_off:
                self._conn().execute("PRAGMA foreign_keys=OFF")
            try:
                with self._write(counted=False) as conn:
                    current = conn.execute(
                        "SELECT coalesce(max(version), 0) FROM schema_version"
                    ).fetchone()[0]
                    if version <= current:
                        continue
                    migrated_to_priors |= version == PRIORS_VERSION and current > 0
                    for statement in sql_statements(script):
                        conn.execute(statement)
                    if keys_off and conn.execute("PRAGMA foreign_key_check").fetchone():
                        raise StoreUnavailable(
                            f"migration {version} would break foreign keys; not applied"
                        )
                    conn.execute(
                        "INSERT INTO schema_version VALUES (?, ?)",
                        (version, format_time(utc_now())),
                    )
            finally:
                if keys_off:
                    self._conn().execute("PRAGMA foreign_keys=ON")
        with self._write():
            self._many(
                "INSERT OR IGNORE INTO properties VALUES (?, ?)",
                [(p.name, canonical_json(p.to_json())) for p in builtin_properties()],
            )
            now = format_time(utc_now())
            self._many(
                "INSERT OR IGNORE INTO grippers (name, spec, builtin, owner_id, created, updated)"
                " VALUES (?, ?, 1, NULL, ?, ?)",
                [(g.name, canonical_json(g.to_json()), now, now) for g in builtin_grippers()],
            )
        self._vocabulary = None
        if migrated_to_priors and self._q("SELECT 1 FROM measurements LIMIT 1"):
            # Measurements written before version 3 had no statistics: compute them now.
            self.rebuild_priors()

    def content_version(self) -> int:
        """The counter of committed write transactions (``GraphStore.content_version``)."""
        return int(self._q("SELECT n FROM content_version")[0][0])

    def counts(self) -> dict[str, int]:
        """How many rows of each kind are stored."""
        sql = " UNION ALL ".join(
            f"SELECT '{name}', count(*) FROM {table}" for name, table in COUNTED.items()
        )
        return {r[0]: int(r[1]) for r in self._q(sql)}

    def content(self) -> list[str]:
        """Every row of every table as canonical JSON, sorted."""
        lines: list[str] = []
        for table in CONTENT_TABLES:
            for row in self._q(f"SELECT * FROM {table}"):
                values = [v.hex() if isinstance(v, bytes) else v for v in row]
                lines.append(canonical_json([table, values]))
        return sorted(lines)

    def _keyset_page(
        self,
        table: str,
        alias: str,
        clauses: list[str],
        params: list[Any],
        first: int,
        after: str | None,
        descending: bool = False,
    ) -> tuple[list[str], int, str | None, bool]:
        """Ids of one page ordered by (created, id), the total count, the end cursor, more?"""
        where_sql = (" WHERE " + " AND ".join(clauses)) if clauses else ""
        total = int(self._q(f"SELECT count(*) FROM {table}{where_sql}", params)[0][0])
        page_clauses, page_params = list(clauses), list(params)
        if after is not None:
            created, item_id = decode_cursor(after)
            page_clauses.append(
                f"({alias}.created, {alias}.id) {'<' if descending else '>'} (?, ?)"
            )
            page_params += [created, item_id]
        page_where = (" WHERE " + " AND ".join(page_clauses)) if page_clauses else ""
        direction = "DESC" if descending else "ASC"
        rows = self._q(
            f"SELECT {alias}.id, {alias}.created FROM {table}{page_where}"
            f" ORDER BY {alias}.created {direction}, {alias}.id {direction} LIMIT ?",
            [*page_params, first + 1],
        )
        has_next = len(rows) > first
        rows = rows[:first]
        end = encode_cursor(rows[-1][1], rows[-1][0]) if rows else None
        return [r[0] for r in rows], total, end, has_next

    def _bump_priors_version(self) -> None:
        """Inside a write transaction: the evidence of the priors changed."""
        self._q("UPDATE priors_version SET n = n + 1")

    # -- what one concern provides the others (implemented in the module named) ----------

    @abstractmethod
    def _ensure_names(
        self,
        kind: str,
        names: Sequence[str],
        introduced_by: str | None,
        introduced_in: str | None,
        now: str,
    ) -> None:
        """Inside a write: add the category, material or dataset names not yet stored
        (``vocabulary``)."""

    @abstractmethod
    def _setups(self, setup_ids: Sequence[str]) -> dict[str, SetupRecord]:
        """The setups of these ids with their elements (``objects``)."""

    @abstractmethod
    def _prefetch_objects(self, specs: Sequence[ObjectSpec]) -> dict[str, ObjectInstanceRecord]:
        """The stored objects the specs name, keyed by identity key and by id, in one query
        (``objects``)."""

    @abstractmethod
    def _object_for(
        self,
        spec: ObjectSpec,
        owner: UserRecord,
        now: str,
        known: dict[str, ObjectInstanceRecord],
        warnings: list[str],
        files: Mapping[str, FileRecord],
        measurement_id: str | None,
        path: str,
        errors: list[FieldError],
    ) -> str:
        """Find or create the object of ``spec`` inside the current write transaction
        (``objects``)."""

    @abstractmethod
    def _apply_evidence(self, delta: EvidenceDelta, now: datetime) -> None:
        """Update the statistics rows a delta touches, inside the caller's transaction
        (``statistics``)."""

    @abstractmethod
    def _algorithm_for(self, algorithm: tuple[str, str | None], pending: dict[str, str]) -> str:
        """Inside a write: the id of an (url, version) algorithm, stored if new
        (``measurements``)."""
